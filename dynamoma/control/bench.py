"""``dynamoma bench-qp``: time the whole-body QP against placo (and pink, mink) on one
moving-target task.

The task: the tcp target moves at 0.3 m/s round a horizontal circle (radius 0.8-1.2 m,
centre direction and a small vertical wander drawn from ``seed``), yawing with the path, so
that base and arm both move; ``steps`` control steps of 0.02 s from the ready posture.
Solved by

* ours (default config: DAQP, floor rows and self-clearance rows on):
  :class:`~dynamoma.control.WholeBodyController`;
* ours, ProxQP / OSQP: the same with ``solver.name = "proxqp"`` / ``"osqp"``;
* ours + feed-forward: the default with the target's twist passed as ``Targets.tcp_twist``;
* ours without the self-clearance rows (``clearance=None``; only when the robot names
  clearance shapes);
* placo: ``KinematicsSolver`` on a floating base with two hard no-slip ``WheelTask`` s and a
  hard no-pitch constraint (see :mod:`dynamoma.control.placo_reference`), a soft frame task
  with the same weights, regularisation 1e-5, joint and velocity limits on;
* the peers, when given (``dynamoma bench-qp --peers``: pink and mink, holonomic and with
  a no-slip constraint, from :mod:`dynamoma.sim.qp_peers`).

All run interleaved, step by step and in a new random (seeded) order every step, in one
process (each with its own robot model), so that they share the machine's load and none
always runs after the same neighbour; the whole run is repeated
``repeats`` times with fresh controllers, and every ratio is taken within one repeat.
Each contender has ``prepare(T, twist)`` (untimed: builds its target object), ``solve``
(timed), ``apply(dt)`` (untimed: integrates), ``tcp_pose()`` and ``base_velocity()``.
Timed: ours = ``controller.step`` (kinematics, QP build, solve, limits); placo = setting
the target, ``update_kinematics`` and ``solve(True)`` (placo integrates inside ``solve``);
pink / mink = their configuration update (kinematics), ``set_target`` and ``solve_ik``.
Tracking error = tcp versus the target at the time the command has been applied.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

__all__ = ["run_benchmark", "format_table", "main"]

DT = 0.02
REFERENCE = "ours"  # the row the "ratio to ours" column divides by


class _Ours:
    """Our controller as a contender."""

    def __init__(self, name: str, solver: str, feedforward: bool, **sections) -> None:
        from dynamoma.control import ControllerConfig, Targets, WholeBodyController
        from dynamoma.kinematics.robot import RobotModel

        self.name, self.feedforward, self._Targets = name, feedforward, Targets
        self.robot = robot = RobotModel.shipped()
        self.ctrl = WholeBodyController(robot, ControllerConfig.from_dict({"solver": {"name": solver}, **sections}))
        self.variables = robot.nu
        self.q = robot.ready()
        self.cmd = self.info = None

    def prepare(self, T, twist):
        return self._Targets(tcp=T, tcp_twist=twist if self.feedforward else None)

    def solve(self, targets, dt):
        self.cmd, self.info = self.ctrl.step(self.q, targets, dt)

    def apply(self, dt):
        self.q = self.robot.integrate(self.q, self.cmd.u, dt)

    def tcp_pose(self):
        return self.robot.pose(self.robot.frames.tcp, self.q)

    def base_velocity(self):
        return self.cmd.v, 0.0, self.cmd.omega  # no lateral variable exists


class _Placo:
    """placo's ``KinematicsSolver`` (:class:`~dynamoma.control.placo_reference.PlacoController`)."""

    name = "placo"

    def __init__(self) -> None:
        from dynamoma.control.placo_reference import PlacoController
        from dynamoma.kinematics.robot import RobotModel

        robot = RobotModel.shipped()
        self.pc = PlacoController(robot, "wheels", dt=DT, position_weight=1.0, orientation_weight=0.5, regularization=1e-5)
        self.pc.set_configuration(robot.ready())
        self.frame = robot.frames.tcp
        self.variables = len(self.pc.pr.state.qd)
        self.dq = None

    def prepare(self, T, twist):
        return T

    def solve(self, T, dt):
        try:
            self.dq = self.pc.step(T)
        except RuntimeError:
            self.dq = None

    def apply(self, dt):
        pass  # solve(True) integrated already

    def tcp_pose(self):
        self.pc.pr.update_kinematics()
        return self.pc.pr.get_T_world_frame(self.frame)

    def base_velocity(self):
        dq = self.dq
        return float(dq[0]) / DT, float(dq[1]) / DT, float(dq[5]) / DT


def _contenders(peers: Callable[[], Sequence] | None) -> tuple[list, str | None]:
    from dynamoma.control.clearance import SelfClearance

    runs = [
        _Ours("ours", "auto", False),
        _Ours("ours_proxqp", "proxqp", False),
        _Ours("ours_osqp", "osqp", False),
        _Ours("ours_feedforward", "auto", True),
    ]
    if any(isinstance(lim, SelfClearance) for lim in runs[0].ctrl.limits):
        # What the self-clearance rows cost (the only rows that change at every step here).
        runs.append(_Ours("ours_no_clearance", "auto", False, clearance=None))
    note = None
    try:
        runs.append(_Placo())
    except ImportError as exc:  # placo is optional
        note = f"placo not available: {exc}"
    if peers is not None:
        runs.extend(peers())
    return runs, note


def _one_run(steps: int, path, peers, order_seed: int = 0) -> tuple[dict, str | None]:
    """One interleaved run; per contender the raw per-step series."""
    from dynamoma.kinematics.rotations import rotation_distance

    runs, note = _contenders(peers)
    rec = {r.name: dict(times=[], solve=[], pos=[], rot=[], lateral=[], v=[], omega=[], wheel=[], failures=0) for r in runs}
    perf = time.perf_counter
    # A new random order every step (seeded): every contender runs after every other as
    # often, so none inherits the caches of always the same neighbour.
    rng = np.random.default_rng(order_seed)
    for k in range(steps):
        T, tw = path(k * DT)
        Tn, _ = path((k + 1) * DT)
        for i in rng.permutation(len(runs)):
            r = runs[i]
            d = rec[r.name]
            arg = r.prepare(T, tw)
            t0 = perf()
            r.solve(arg, DT)
            d["times"].append(perf() - t0)
            if isinstance(r, _Ours):
                info = r.info
                d["solve"].append(info.solve_time)
                d["failures"] += not info.ok
                d["wheel"].append(float(np.abs(r.cmd.wheel_speeds).max()))
            elif isinstance(r, _Placo) and r.dq is None:
                d["failures"] += 1
            r.apply(DT)
            if not (isinstance(r, _Placo) and r.dq is None):
                fwd, lat, om = r.base_velocity()
                d["lateral"].append(abs(lat))
                d["v"].append(abs(fwd))
                d["omega"].append(abs(om))
            Tc = r.tcp_pose()
            d["pos"].append(float(np.linalg.norm(Tc[:3, 3] - Tn[:3, 3])))
            d["rot"].append(float(rotation_distance(Tc[:3, :3], Tn[:3, :3])))
    for r in runs:
        rec[r.name]["variables"] = int(r.variables)
        if isinstance(r, _Ours):
            rec[r.name]["solver"] = r.ctrl.solver.name
        elif hasattr(r, "solver"):
            rec[r.name]["solver"] = r.solver
    return rec, note


def run_benchmark(steps: int = 2000, seed: int = 0, repeats: int = 3, peers: Callable[[], Sequence] | None = None) -> dict:
    """Run the benchmark ``repeats`` times; returns the figures as a JSON-ready dict.

    ``peers``: a function returning fresh peer contenders (see the module docstring), or
    ``None``. Per contender: the median over the repeats of each repeat's median step
    time, the range over the repeats of its ratios to ours and to placo, and the tracking
    figures of the first repeat (every repeat runs the same numbers)."""
    from dynamoma.control.moving_targets import wandering_circle_target
    from dynamoma.kinematics.robot import RobotModel

    if steps < 10:
        raise ValueError("bench-qp needs at least 10 steps")
    if repeats < 1:
        raise ValueError("bench-qp needs at least 1 repeat")
    probe = RobotModel.shipped()
    T0 = probe.pose(probe.frames.tcp, probe.ready())
    path, path_info = wandering_circle_target(T0, seed)
    reps, note = [], None
    for i in range(repeats):
        rec, note = _one_run(steps, path, peers, order_seed=i)
        reps.append(rec)

    skip = int(3.0 / DT) if steps > 2 * int(3.0 / DT) else 0  # steady state after 3 s
    cmd = f"dynamoma bench-qp --steps {steps} --seed {seed} --repeats {repeats}" + (" --peers" if peers else "")
    out = {
        "command": cmd,
        "steps": steps,
        "dt_s": DT,
        "seed": seed,
        "repeats": repeats,
        "path": {"shape": "circle yawing with the path", **path_info},
        "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
                    "system": platform.platform()},
        "timing_note": "ours: controller.step (kinematics + QP build + solve + limits); placo: set target + "
        "update_kinematics + solve(True); pink/mink: configuration update + set_target + solve_ik; all "
        "interleaved step by step in a random order each step, ratios within one repeat",
        "results": {},
    }
    medians = [{n: float(np.median(d["times"])) * 1e6 for n, d in rec.items()} for rec in reps]
    for name, d in reps[0].items():
        pos, rot = np.array(d["pos"]), np.array(d["rot"])
        t = np.array(d["times"]) * 1e6
        per_rep = [m[name] for m in medians]
        res = {
            "variables": d["variables"],
            "median_step_us": float(np.median(per_rep)),
            "median_step_us_per_repeat": per_rep,
            "p95_step_us": float(np.percentile(t, 95)),
            "mean_tracking_error_mm": float(pos[skip:].mean() * 1e3),
            "max_tracking_error_mm": float(pos[skip:].max() * 1e3),
            "max_tracking_error_incl_start_mm": float(pos.max() * 1e3),
            "mean_orientation_error_deg": float(np.degrees(rot[skip:].mean())),
            "max_orientation_error_deg": float(np.degrees(rot[skip:].max())),
            "max_lateral_base_velocity_mps": float(max(d["lateral"], default=0.0)),
            "max_v_mps": float(max(d["v"], default=0.0)),
            "max_omega_radps": float(max(d["omega"], default=0.0)),
            "failures": int(sum(r[name]["failures"] for r in reps)),
        }
        if d["wheel"]:
            res["max_wheel_speed_radps"] = float(max(d["wheel"]))
        if d["solve"]:
            res["median_qp_solve_us"] = float(np.median(d["solve"]) * 1e6)
        if "solver" in d:
            res["solver"] = d["solver"]
        for ref, key in ((REFERENCE, "ratio_to_ours"), ("placo", "ratio_to_placo")):
            if ref in medians[0]:
                ratios = [m[name] / m[ref] for m in medians]
                res[key] = float(np.median(ratios))
                res[key + "_range"] = [float(min(ratios)), float(max(ratios))]
        out["results"][name] = res
    if note:
        out["placo_error"] = note
    out["differences_from_placo"] = [
        "ours: 8 variables (v, omega, 6 arm velocities), no-slip by construction; placo: 6 floating-base + 2 wheel + "
        "6 arm (+2 masked finger) variables with hard wheel (no-slip) and no-pitch equalities",
        "ours adds a posture task, base/arm regularisation blend, tcp speed caps, floor rows and self-clearance "
        "rows (both on by default), base v/omega and wheel-speed limits; placo limits the wheel joints' speed "
        "only (no v/omega limit)",
        "ours is assembled in Python/numpy around pinocchio + DAQP; placo is one C++ call (eiquadprog)",
    ]
    if peers:
        out["differences_from_peers"] = [
            "pink / mink: planar base (x, y, yaw) + arm, fingers locked (9 variables), frame + posture tasks with our "
            "weights, damping 1e-5, position and velocity limits, DAQP through qpsolvers",
            "holonomic rows: the base may move sideways (neither library models a differential drive); _noslip rows: "
            "a hard lateral-velocity = 0 equality through the library's `constraints` argument",
        ]
    return out


def format_table(res: dict) -> str:
    """The benchmark's table as text."""

    def rng(r, key):
        if key not in r:
            return "-"
        lo, hi = r[key + "_range"]
        return f"{r[key]:.2f}" if len(r["median_step_us_per_repeat"]) == 1 else f"{r[key]:.2f} ({lo:.2f}-{hi:.2f})"

    rows = [
        f"dynamoma bench-qp: {res['steps']} steps of {res['dt_s']} s, target on a {res['path']['radius_m']:.2f} m circle "
        f"at {res['path']['speed_mps']} m/s (seed {res['seed']}), {res['repeats']} repeat(s); steady state after 3 s",
        f"{'controller':<18}{'vars':>5}{'median us':>10}{'p95 us':>9}{'/ ours':>18}{'/ placo':>18}{'QP us':>7}"
        f"{'mean mm':>9}{'max mm':>8}{'max deg':>9}{'lat m/s':>9}{'fail':>6}",
    ]
    for name, r in res["results"].items():
        rows.append(
            f"{name:<18}{r['variables']:>5d}{r['median_step_us']:>10.1f}{r['p95_step_us']:>9.1f}"
            f"{rng(r, 'ratio_to_ours'):>18}{rng(r, 'ratio_to_placo'):>18}"
            f"{(format(r['median_qp_solve_us'], '.1f') if 'median_qp_solve_us' in r else '-'):>7}"
            f"{r['mean_tracking_error_mm']:>9.2f}{r['max_tracking_error_mm']:>8.2f}{r['max_orientation_error_deg']:>9.3f}"
            f"{r['max_lateral_base_velocity_mps']:>9.1e}{r['failures']:>6d}"
        )
    if "placo_error" in res:
        rows.append(res["placo_error"])
    rows.append(
        "vars: QP variables; median/p95 us: time per control step (median over repeats of each repeat's median); "
        "/ ours, / placo: median ratio within a repeat (range over repeats); QP us: median QP solve alone; "
        "mean/max mm, max deg: tcp tracking error; lat: largest lateral base speed"
    )
    return "\n".join(rows)


def main(steps: int = 2000, json_path: str | None = None, seed: int = 0, repeats: int = 3,
         peers: Callable[[], Sequence] | None = None) -> int:
    """Entry point of ``dynamoma bench-qp``: print the table, write JSON if asked."""
    res = run_benchmark(steps=steps, seed=seed, repeats=repeats, peers=peers)
    print(format_table(res))
    if json_path:
        p = Path(json_path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(res, indent=2))
        print(f"wrote {p}")
    return 0
