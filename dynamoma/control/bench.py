"""``dynamoma bench-qp``: time the whole-body QP against placo on one moving-target task.

The task: the tcp target moves at 0.3 m/s round a horizontal circle (radius 0.8-1.2 m,
centre direction and a small vertical wander drawn from ``seed``), yawing with the path, so
that base and arm both move; ``steps`` control steps of 0.02 s from the ready posture.
Solved by

* ours (default config: DAQP when installed, floor rows on):
  :class:`~dynamoma.control.WholeBodyController`;
* ours, ProxQP / OSQP: the same with ``solver.name = "proxqp"`` / ``"osqp"``;
* ours + feed-forward: the default with the target's twist passed as ``Targets.tcp_twist``;
* placo: ``KinematicsSolver`` on a floating base with two hard no-slip ``WheelTask`` s and a
  hard no-pitch constraint (see :mod:`dynamoma.control.placo_reference`), a soft frame task
  with the same weights, regularisation 1e-5, joint and velocity limits on.

All run interleaved, step by step and in rotating order, in one process (each with its
own robot model), so that they share the machine's load. Time per step: ours = ``controller.step`` (forward
kinematics, Jacobians, QP build, solve, limits, diagnostics); placo = setting the target,
``update_kinematics`` and ``solve(True)`` (placo integrates inside ``solve``; ours
integrates outside the timed region, in ``RobotModel.integrate``). Tracking error = tcp
versus the target at the time the command has been applied.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import numpy as np

__all__ = ["run_benchmark", "main"]

DT = 0.02


def run_benchmark(steps: int = 2000, seed: int = 0) -> dict:
    """Run the benchmark; returns the figures as a JSON-ready dict."""
    from dynamoma.control import ControllerConfig, Targets, WholeBodyController
    from dynamoma.control.moving_targets import wandering_circle_target
    from dynamoma.kinematics.robot import RobotModel
    from dynamoma.kinematics.rotations import rotation_distance

    if steps < 10:
        raise ValueError("bench-qp needs at least 10 steps")
    probe = RobotModel.shipped()
    T0 = probe.pose(probe.frames.tcp, probe.ready())
    path, path_info = wandering_circle_target(T0, seed)

    runs: dict[str, dict] = {}

    def ours(name: str, solver: str, feedforward: bool):
        robot = RobotModel.shipped()
        cfg = ControllerConfig.from_dict({"solver": {"name": solver}})
        return {"kind": "ours", "robot": robot, "ctrl": WholeBodyController(robot, cfg), "q": robot.ready(), "ff": feedforward}

    runs["ours"] = ours("ours", "auto", False)
    runs["ours_proxqp"] = ours("ours_proxqp", "proxqp", False)
    runs["ours_osqp"] = ours("ours_osqp", "osqp", False)
    runs["ours_feedforward"] = ours("ours_feedforward", "auto", True)
    placo_error = None
    try:
        from dynamoma.control.placo_reference import PlacoController

        probe_p = RobotModel.shipped()
        pc = PlacoController(probe_p, "wheels", dt=DT, position_weight=1.0, orientation_weight=0.5, regularization=1e-5)
        pc.set_configuration(probe_p.ready())
        runs["placo"] = {"kind": "placo", "robot": probe_p, "pc": pc}
    except ImportError as exc:  # placo is optional
        placo_error = f"placo not available: {exc}"

    for r in runs.values():
        r.update(times=[], solve=[], pos=[], rot=[], lateral=[], failures=0, wheel=[], v=[], omega=[])

    perf = time.perf_counter
    order = list(runs.values())
    for k in range(steps):
        T, tw = path(k * DT)
        Tn, _ = path((k + 1) * DT)
        j = k % len(order)
        for r in order[j:] + order[:j]:
            robot = r["robot"]
            if r["kind"] == "ours":
                tg = Targets(tcp=T, tcp_twist=tw if r["ff"] else None)
                t0 = perf()
                cmd, info = r["ctrl"].step(r["q"], tg, DT)
                r["times"].append(perf() - t0)
                r["solve"].append(info.solve_time)
                r["failures"] += not info.ok
                r["q"] = robot.integrate(r["q"], cmd.u, DT)
                Tc = robot.pose(robot.frames.tcp, r["q"])
                r["lateral"].append(0.0)  # no lateral variable exists
                r["wheel"].append(float(np.abs(cmd.wheel_speeds).max()))
                r["v"].append(abs(cmd.v))
                r["omega"].append(abs(cmd.omega))
            else:
                pc = r["pc"]
                t0 = perf()
                try:
                    dq = pc.step(T)
                except RuntimeError:
                    dq = None
                r["times"].append(perf() - t0)
                if dq is None:
                    r["failures"] += 1
                    Tc = pc.pr.get_T_world_frame(robot.frames.tcp)
                else:
                    pc.pr.update_kinematics()
                    Tc = pc.pr.get_T_world_frame(robot.frames.tcp)
                    r["lateral"].append(abs(float(dq[1])) / DT)
                    r["v"].append(abs(float(dq[0])) / DT)
                    r["omega"].append(abs(float(dq[5])) / DT)
            r["pos"].append(float(np.linalg.norm(Tc[:3, 3] - Tn[:3, 3])))
            r["rot"].append(float(rotation_distance(Tc[:3, :3], Tn[:3, :3])))

    skip = int(3.0 / DT) if steps > 2 * int(3.0 / DT) else 0  # steady state after 3 s
    out = {
        "command": f"dynamoma bench-qp --steps {steps} --seed {seed}",
        "steps": steps,
        "dt_s": DT,
        "seed": seed,
        "path": {"shape": "circle yawing with the path", **path_info},
        "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine(), "system": platform.platform()},
        "timing_note": "ours: controller.step (kinematics + QP build + solve + limits + diagnostics); "
        "placo: set target + update_kinematics + solve(True); all runs interleaved step by step",
        "results": {},
    }
    for name, r in runs.items():
        t = np.array(r["times"]) * 1e6
        pos, rot = np.array(r["pos"]), np.array(r["rot"])
        res = {
            "median_step_us": float(np.median(t)),
            "p95_step_us": float(np.percentile(t, 95)),
            "mean_tracking_error_mm": float(pos[skip:].mean() * 1e3),
            "max_tracking_error_mm": float(pos[skip:].max() * 1e3),
            "max_tracking_error_incl_start_mm": float(pos.max() * 1e3),
            "mean_orientation_error_deg": float(np.degrees(rot[skip:].mean())),
            "max_orientation_error_deg": float(np.degrees(rot[skip:].max())),
            "max_lateral_base_velocity_mps": float(max(r["lateral"], default=0.0)),
            "max_v_mps": float(max(r["v"], default=0.0)),
            "max_omega_radps": float(max(r["omega"], default=0.0)),
            "failures": int(r["failures"]),
        }
        if r["wheel"]:
            res["max_wheel_speed_radps"] = float(max(r["wheel"]))
        if r["solve"]:
            res["median_qp_solve_us"] = float(np.median(r["solve"]) * 1e6)
        if r["kind"] == "ours":
            res["solver"] = r["ctrl"].solver.name
        out["results"][name] = res
    if "placo" in runs:
        pm = out["results"]["placo"]["median_step_us"]
        for name, res in out["results"].items():
            res["median_ratio_to_placo"] = res["median_step_us"] / pm
    else:
        out["placo_error"] = placo_error
    out["differences_from_placo"] = [
        "ours: 8 variables (v, omega, 6 arm velocities), no-slip by construction; placo: 6 floating-base + 2 wheel + "
        "6 arm (+2 masked finger) variables with hard wheel (no-slip) and no-pitch equalities",
        "ours adds a posture task, base/arm regularisation blend, tcp speed caps and base v/omega and wheel-speed "
        "limits; placo limits the wheel joints' speed only (no v/omega limit)",
        "ours is assembled in Python/numpy around pinocchio + proxsuite; placo is one C++ call (eiquadprog)",
    ]
    return out


def format_table(res: dict) -> str:
    rows = [
        f"dynamoma bench-qp: {res['steps']} steps of {res['dt_s']} s, target on a {res['path']['radius_m']:.2f} m circle "
        f"at {res['path']['speed_mps']} m/s (seed {res['seed']}); steady state after 3 s",
        f"{'controller':<26}{'median us':>10}{'p95 us':>9}{'ratio':>7}{'QP us':>7}{'mean mm':>9}{'max mm':>8}{'max deg':>9}{'lat m/s':>9}{'fail':>6}",
    ]
    for name, r in res["results"].items():
        ratio = r.get("median_ratio_to_placo")
        rows.append(
            f"{name:<26}{r['median_step_us']:>10.1f}{r['p95_step_us']:>9.1f}{(f'{ratio:.2f}' if ratio else '-'):>7}"
            f"{(format(r['median_qp_solve_us'], '.1f') if 'median_qp_solve_us' in r else '-'):>7}"
            f"{r['mean_tracking_error_mm']:>9.2f}{r['max_tracking_error_mm']:>8.2f}{r['max_orientation_error_deg']:>9.3f}"
            f"{r['max_lateral_base_velocity_mps']:>9.1e}{r['failures']:>6d}"
        )
    if "placo_error" in res:
        rows.append(res["placo_error"])
    rows.append(
        "median/p95 us: time per control step; ratio: median / placo's; QP us: median QP solve alone; "
        "mean/max mm, max deg: tcp tracking error; lat: largest lateral base velocity"
    )
    return "\n".join(rows)


def main(steps: int = 2000, json_path: str | None = None, seed: int = 0) -> int:
    """Entry point of ``dynamoma bench-qp``: print the table, write JSON if asked."""
    res = run_benchmark(steps=steps, seed=seed)
    print(format_table(res))
    if json_path:
        p = Path(json_path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(res, indent=2))
        print(f"wrote {p}")
    return 0
