"""The whole-body differential-IK controller: tasks + limits -> one small QP per step.

Decision variable ``u = [v, omega, qd_1 .. qd_n]`` (``RobotModel.nu``): the diff-drive's
forward speed and yaw rate and the arm joint velocities. The base therefore never moves
sideways in its own frame, by construction. Each step solves::

    min_u  sum_i ||W_i (J_i u - r_i)||^2 + sum_j rho_j u_j^2 + mu ||u||^2
    s.t.   lower <= u <= upper          (joint position / velocity, base, acceleration)
           G u <= h                     (wheel speeds, user rows)

with ``r_i = -gain_i e_i / dt (+ feed-forward)`` (see :mod:`dynamoma.control.tasks`) and
``rho`` the base/arm split of :class:`~dynamoma.control.config.RegularizationConfig`.
A solver failure returns ``status != "solved"`` and the hold command (all zeros); bad
input (NaN target, wrong shape, unknown name) raises ``ValueError`` before solving.
"""

from __future__ import annotations

import difflib
import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from dynamoma.control.config import ControllerConfig
from dynamoma.control.limits import (
    AccelerationLimit,
    ArmPositionLimit,
    ArmVelocityLimit,
    BaseVelocityLimit,
    Limit,
    WheelSpeedLimit,
    intersect_boxes,
)
from dynamoma.control.solvers import make_solver
from dynamoma.control.state import KinematicState
from dynamoma.control.tasks import BaseCommandTask, GazeTask, PostureTask, Task, TcpPoseTask

__all__ = ["Targets", "Command", "StepInfo", "WholeBodyController"]

_ACTIVE_TOL = 1e-7


def _vec(x: Any, n: int, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} contains NaN or inf: {a}")
    return a


@dataclass
class Targets:
    """What one control step tracks; every field is optional.

    * ``tcp``: 4x4 target pose of the tcp in the world.
    * ``tcp_twist``: the target's own velocity ``[v (m/s), w (rad/s)]`` in world axes
      (feed-forward for a moving target; ``None``: treated as static).
    * ``gaze_point``: world point (m) the wrist camera should keep on its optical axis.
    * ``gaze_velocity``: that point's velocity (m/s, world; feed-forward, optional).
    * ``base_command``: ``(v, omega)`` the base should softly follow (m/s, rad/s).
    * ``posture``: nominal arm posture for this step (rad), overriding the configured one.
    """

    tcp: np.ndarray | None = None
    tcp_twist: np.ndarray | None = None
    gaze_point: np.ndarray | None = None
    gaze_velocity: np.ndarray | None = None
    base_command: np.ndarray | None = None
    posture: np.ndarray | None = None

    @classmethod
    def coerce(cls, targets: "Targets | Mapping[str, Any] | None") -> "Targets":
        """A :class:`Targets` from itself, ``None`` or a mapping (unknown keys raise)."""
        if targets is None:
            return cls()
        if isinstance(targets, cls):
            return targets
        if isinstance(targets, Mapping):
            known = [f for f in cls.__dataclass_fields__]
            for k in targets:
                if k not in known:
                    close = difflib.get_close_matches(str(k), known, n=3)
                    hint = f"; did you mean {close}?" if close else ""
                    raise ValueError(f"unknown target {k!r}{hint} (known: {known})")
            return cls(**targets)
        raise ValueError(f"targets must be a Targets, a mapping or None, got {type(targets).__name__}")


@dataclass
class Command:
    """Velocity command of one step: base ``(v, omega)`` and arm joint velocities.

    ``u`` is ``[v, omega, arm...]`` (the layout of ``RobotModel.integrate``);
    ``wheel_speeds`` are the left/right wheel angular speeds (rad/s); ``hold`` is true for
    the safe stop command returned when the solver failed.
    """

    v: float
    omega: float
    arm: np.ndarray
    wheel_speeds: np.ndarray
    hold: bool = False

    @property
    def u(self) -> np.ndarray:
        return np.concatenate([[self.v, self.omega], self.arm])


@dataclass
class StepInfo:
    """Diagnostics of one step.

    * ``status``: ``"solved"`` or why not (then the command is the hold command).
    * ``errors``: task errors *before* the step: ``tcp_position`` (m), ``tcp_orientation``
      (rad), ``gaze`` (rad), ``posture`` (rad, norm), ``base_command`` (residual of the
      returned command, m/s and rad/s together).
    * ``active_limits``: names like ``"arm_position:elbow_joint:upper"`` or
      ``"wheel_speed:left:upper"`` of the limits at their bound in the solution.
    * ``solve_time`` (s, QP solve only), ``step_time`` (s, the whole step), ``iterations``.
    * ``base_blend``: 0 (arm does the motion) .. 1 (base does the long-range motion).
    * ``flipped``: the symmetric tcp task is tracking the target's 180-degree flip.
    * ``correction``: largest change made to the solver's answer to enforce the limits
      exactly (solver tolerance; about 1e-9 with ProxQP).
    * ``tcp_target``: the (smoothed) tcp target actually tracked this step.
    """

    status: str
    solver: str
    errors: dict[str, float] = field(default_factory=dict)
    active_limits: tuple[str, ...] = ()
    solve_time: float = 0.0
    step_time: float = 0.0
    iterations: int = 0
    base_blend: float = 0.0
    flipped: bool = False
    correction: float = 0.0
    tcp_target: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.status == "solved"


class WholeBodyController:
    """Differential IK over a diff-drive base and an arm (see the module docstring).

    ``controller.step(q, targets, dt)`` returns ``(Command, StepInfo)``. The tasks are
    :attr:`tasks` (``"tcp"``, ``"gaze"``, ``"base_command"``, ``"posture"``; reach one with
    :meth:`task`); the limits are :attr:`limits` (add a user limit with :meth:`add_limit`).
    """

    def __init__(self, robot, config: ControllerConfig | None = None) -> None:
        cfg = ControllerConfig() if config is None else config
        if not isinstance(cfg, ControllerConfig):
            raise ValueError(f"config must be a ControllerConfig, got {type(cfg).__name__}")
        self.robot = robot
        self.config = cfg
        nu, n_arm = robot.nu, robot.n_arm
        self.variable_names = ["v", "omega", *robot.arm_joints]

        t, gz, pc = cfg.tcp, cfg.gaze, cfg.posture
        self.tcp_frame = t.frame or robot.frames.tcp
        self.camera_frame = gz.frame or robot.frames.camera
        robot.frame_id(self.tcp_frame)
        robot.frame_id(self.camera_frame)
        nominal = robot.ready()[robot.arm_slice] if pc.nominal is None else np.asarray(pc.nominal, float)
        if nominal.shape != (n_arm,):
            raise ValueError(f"posture nominal has {nominal.size} joints, the arm has {n_arm}")
        self.tasks: dict[str, Task] = {
            "tcp": TcpPoseTask(
                self.tcp_frame, t.position_weight, t.orientation_weight, t.gain, t.lm_damping,
                t.symmetric, t.flip_hysteresis, t.max_linear_speed, t.max_angular_speed,
                t.orientation_far_scale, t.orientation_blend,
            ),
            "gaze": GazeTask(self.camera_frame, gz.weight, gz.gain, gz.lm_damping, gz.max_angular_speed),
            "base_command": BaseCommandTask(
                (cfg.base_command.weight, cfg.base_command.weight * cfg.base_command.omega_scale)
            ),
            "posture": PostureTask(nominal, pc.weight, pc.gain, max_speed=pc.max_speed),
        }
        self._nominal = nominal.copy()

        lim = cfg.limits
        b = robot.base
        vscale = lim.arm_velocity_scale * robot.arm_velocity_limit
        v_max = b.v_max if lim.v_max is None else lim.v_max
        w_max = b.omega_max if lim.omega_max is None else lim.omega_max
        if lim.lock_base:
            v_max = w_max = 0.0
        limits: list[Limit] = [
            ArmPositionLimit(robot, lim.position_gain, lim.position_margin, vscale),
            ArmVelocityLimit(robot, vscale),
            BaseVelocityLimit(nu, v_max, w_max),
            WheelSpeedLimit(nu, b.wheel_matrix(), b.wheel_speed_max if lim.wheel_speed_max is None else lim.wheel_speed_max),
        ]
        if lim.arm_acceleration is not None or lim.base_acceleration is not None:
            limits.append(AccelerationLimit(nu, lim.base_acceleration, lim.arm_acceleration))
        self._limits = limits

        r = cfg.regularization
        self._H0 = np.diag(np.full(nu, r.damping))
        self._reg_near = np.concatenate([r.base_near, [r.arm]])
        self._reg_far = np.concatenate([r.base_far, [r.arm_far]])
        # Where the tcp is at the nominal posture, in the base frame.
        q_nom = robot.neutral()
        q_nom[robot.arm_slice] = nominal
        self._tcp_nominal_base = robot.pose(self.tcp_frame, q_nom)[:3, 3].copy()

        s = cfg.solver
        self.solver = make_solver(s.name, eps_abs=s.eps_abs, eps_rel=s.eps_rel, max_iter=s.max_iter, warm_start=s.warm_start)
        self.smoother = None
        if cfg.smoothing is not None:
            from dynamoma.control.smoothing import TargetSmoother

            sm = cfg.smoothing
            self.smoother = TargetSmoother(
                cfg.dt, sm.max_linear_velocity, sm.max_linear_acceleration, sm.max_linear_jerk,
                sm.max_angular_velocity, sm.max_angular_acceleration, sm.max_angular_jerk, symmetric=t.symmetric,
            )
        self._prev = np.zeros(nu)
        self._arm_diag = np.arange(2, nu)
        self._wheel_matrix = b.wheel_matrix()
        self.refresh_limits()

    # ------------------------------------------------------------------ configuration
    @property
    def limits(self) -> tuple[Limit, ...]:
        """The limits, in order (change them with :meth:`add_limit` / :meth:`remove_limit`)."""
        return tuple(self._limits)

    def refresh_limits(self) -> None:
        """Re-evaluate the constant limits (after changing one in place)."""
        nu = self.robot.nu
        lo, hi = np.full(nu, -np.inf), np.full(nu, np.inf)
        self._static_boxes, self._dynamic_boxes, self._yielding = [], [], []
        static_G, static_h, self._static_rows, self._dynamic_ineq = [], [], [], []
        for lim in self._limits:
            if lim.is_box:
                if lim.constant:
                    bl, bu = lim.bounds(None, self.config.dt, np.zeros(nu))
                    bl, bu = np.asarray(bl, float), np.asarray(bu, float)
                    lo, hi = np.maximum(lo, bl), np.minimum(hi, bu)
                    self._static_boxes.append((lim, bl, bu))
                elif lim.yields:
                    self._yielding.append(lim)
                else:
                    self._dynamic_boxes.append(lim)
            elif lim.constant:
                G, h = lim.inequalities(None, self.config.dt, np.zeros(nu))
                static_G.append(np.asarray(G, float))
                static_h.append(np.asarray(h, float))
                self._static_rows.append((lim, len(h)))
            else:
                self._dynamic_ineq.append(lim)
        if np.any(lo > hi):
            raise ValueError("the constant limits are contradictory (some lower bound > upper bound)")
        self._static_lo, self._static_hi = lo, hi
        self._static_G = np.vstack(static_G) if static_G else None
        self._static_h = np.concatenate(static_h) if static_h else None
        self._wheel = next((lim for lim in self._limits if isinstance(lim, WheelSpeedLimit)), None)

    def task(self, name: str) -> Task:
        """The task called ``name`` (``ValueError`` naming the known ones otherwise)."""
        t = self.tasks.get(name)
        if t is None:
            close = difflib.get_close_matches(str(name), list(self.tasks), n=3)
            hint = f"; did you mean {close}?" if close else ""
            raise ValueError(f"unknown task {name!r}{hint} (tasks: {list(self.tasks)})")
        return t

    def set_weight(self, name: str, weight) -> None:
        """Change a task's weight (``"tcp"`` takes ``(position, orientation)``)."""
        t = self.task(name)
        if isinstance(t, TcpPoseTask):
            p, o = weight if np.ndim(weight) else (weight, weight)
            t.set_weights(p, o)
        else:
            t.set_weight(weight)

    def add_limit(self, limit: Limit) -> None:
        """Add a limit (e.g. a :class:`~dynamoma.control.limits.LinearInequality`)."""
        if not isinstance(limit, Limit):
            raise ValueError(f"add_limit needs a Limit, got {type(limit).__name__}")
        G = getattr(limit, "G", None)
        if G is not None and np.shape(G)[-1] != self.robot.nu:
            raise ValueError(f"limit {limit.name!r}: G has {np.shape(G)[-1]} columns, the command has {self.robot.nu}")
        self._limits.append(limit)
        try:
            self.refresh_limits()
        except Exception:
            self._limits.pop()
            self.refresh_limits()
            raise

    def remove_limit(self, name: str) -> None:
        """Remove every limit called ``name`` (``ValueError`` if there is none)."""
        keep = [lim for lim in self._limits if lim.name != name]
        if len(keep) == len(self._limits):
            raise ValueError(f"no limit called {name!r} (limits: {[lim.name for lim in self._limits]})")
        self._limits = keep
        self.refresh_limits()

    def reset(self, command: np.ndarray | None = None) -> None:
        """Forget the previous command (acceleration limits), the smoother and the solver's
        warm start; ``command`` sets the 'previous command' (zeros by default)."""
        self._prev = np.zeros(self.robot.nu) if command is None else self.robot.check_u(command).copy()
        self.tasks["tcp"].reset()
        if self.smoother is not None:
            self.smoother.reset()
        self.solver.reset()

    # ------------------------------------------------------------------ the step
    def _check_targets(self, tg: Targets) -> None:
        if tg.tcp is not None:
            T = np.asarray(tg.tcp, dtype=float)
            if T.shape != (4, 4):
                raise ValueError(f"tcp target must be a 4x4 pose, got shape {T.shape}")
            if not np.isfinite(T).all():
                raise ValueError("tcp target contains NaN or inf")
            self.tasks["tcp"].set_target(T)  # validates the rotation block
        elif tg.tcp_twist is not None:
            raise ValueError("tcp_twist given without a tcp target")
        if tg.tcp_twist is not None:
            _vec(tg.tcp_twist, 6, "tcp_twist")
        if tg.gaze_point is not None:
            _vec(tg.gaze_point, 3, "gaze_point")
        elif tg.gaze_velocity is not None:
            raise ValueError("gaze_velocity given without a gaze_point")
        if tg.gaze_velocity is not None:
            _vec(tg.gaze_velocity, 3, "gaze_velocity")
        if tg.base_command is not None:
            _vec(tg.base_command, 2, "base_command")
        if tg.posture is not None:
            _vec(tg.posture, self.robot.n_arm, "posture")

    def _gaze_scale(self) -> float:
        """Gaze weight factor: ``near_scale`` near the tcp target, 1 far from it."""
        ns = self.config.gaze.near_scale
        if ns == 1.0:
            return 1.0
        tcp = self.tasks["tcp"]
        z = tcp.far_factor(tcp.last_error)
        return ns ** (1.0 - z) if ns > 0 else z

    def _regularization(self, blend: float) -> list[float]:
        """``[rho_v, rho_omega, rho_arm]`` at this blend (geometric interpolation)."""
        out = []
        for a, b in zip(self._reg_near, self._reg_far):
            if blend == 0.0:
                out.append(a)
            elif a > 0 and b > 0:
                out.append(a ** (1.0 - blend) * b**blend)
            else:
                out.append(a + blend * (b - a))
        return out

    def _blend(self, q: np.ndarray, p_target: np.ndarray) -> float:
        """0 .. 1: distance from the target to the tcp's nominal position, smoothstepped."""
        c, s = math.cos(q[2]), math.sin(q[2])
        pn = self._tcp_nominal_base
        dx = p_target[0] - (q[0] + c * pn[0] - s * pn[1])
        dy = p_target[1] - (q[1] + s * pn[0] + c * pn[1])
        dz = p_target[2] - pn[2]
        rc = self.config.regularization
        z = (math.sqrt(dx * dx + dy * dy + dz * dz) - rc.d_near) / (rc.d_far - rc.d_near)
        z = min(max(z, 0.0), 1.0)
        return z * z * (3.0 - 2.0 * z)

    def step(self, q: np.ndarray, targets: Targets | Mapping[str, Any] | None = None, dt: float | None = None):
        """One control step at configuration ``q``: returns ``(Command, StepInfo)``.

        Raises ``ValueError`` for bad input (wrong shapes, NaN/inf, unknown target names,
        ``dt <= 0``); never for a solver failure (then ``info.status`` says why and the
        command is the hold command, all zeros).
        """
        t0 = time.perf_counter()
        robot = self.robot
        dt = self.config.dt if dt is None else dt
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        tg = Targets.coerce(targets)
        self._check_targets(tg)
        tasks = self.tasks
        tcp_task, gaze_task, base_task, posture = tasks["tcp"], tasks["gaze"], tasks["base_command"], tasks["posture"]
        use_gaze = tg.gaze_point is not None and gaze_task.weight.any()
        frames = (self.tcp_frame, self.camera_frame) if use_gaze else (self.tcp_frame,)
        state = KinematicState(robot, q, frames)  # validates q
        q = state.q

        tcp_target = None
        active: list[Task] = []
        if tg.tcp is not None:
            tcp_target, twist = np.asarray(tg.tcp, dtype=float), tg.tcp_twist
            if self.smoother is not None:
                if not self.smoother.initialized:
                    self.smoother.reset(state.pose(self.tcp_frame))
                tcp_target, sm_twist = self.smoother.update(tcp_target, twist)
                twist = sm_twist if self.config.smoothing.feedforward else None
            if twist is not None:
                twist = np.asarray(twist, dtype=float)
            tcp_task.set_target(tcp_target, twist, check=self.smoother is not None)
            active.append(tcp_task)
        if use_gaze:
            gaze_task.set_target(tg.gaze_point, tg.gaze_velocity)
            active.append(gaze_task)
        posture.set_target(self._nominal if tg.posture is None else tg.posture)
        if posture.weight.any():
            active.append(posture)

        # -- objective: H = sum A^T A + diag(rho) + mu I,  g = -sum A^T b ---------------
        nu = robot.nu
        blend = 0.0 if tcp_target is None else self._blend(q, tcp_target[:3, 3])
        H = self._H0.copy()
        rho = self._regularization(blend)
        H[0, 0] += rho[0]
        H[1, 1] += rho[1]
        idx = self._arm_diag
        H[idx, idx] += rho[2]
        g = np.zeros(nu)
        errors: dict[str, float] = {}
        mu = 0.0
        for task in active:
            if task is gaze_task and tcp_target is not None:
                e, m = task.accumulate(H, g, state, dt, self._gaze_scale())
            else:
                e, m = task.accumulate(H, g, state, dt)
            mu += m
            errors.update(task.error_summary(e))
        if tg.base_command is not None:
            base_task.set_target(tg.base_command)
            A, b, _ = base_task.compute_qp_objective(state, dt)
            H += A.T @ A
            g -= A.T @ b
        if mu:
            H[np.diag_indices(nu)] += mu

        # -- constraints --------------------------------------------------------------
        prev = self._prev
        boxes = [lim.bounds(state, dt, prev) for lim in self._dynamic_boxes]
        yielding = [lim.bounds(state, dt, prev) for lim in self._yielding]
        if len(boxes) == 1 and not yielding:
            lo = np.maximum(self._static_lo, boxes[0][0])
            hi = np.minimum(self._static_hi, boxes[0][1])
        else:
            lo, hi = intersect_boxes(self._static_lo, self._static_hi, boxes, yielding)
        G, h = self._static_G, self._static_h
        dyn = [lim.inequalities(state, dt, prev) for lim in self._dynamic_ineq]
        if dyn:
            Gs = ([G] if G is not None else []) + [np.asarray(d[0], float) for d in dyn]
            hs = ([h] if h is not None else []) + [np.asarray(d[1], float) for d in dyn]
            G, h = np.vstack(Gs), np.concatenate(hs)

        res = self.solver.solve(H, g, lo, hi, G, h)
        status, correction = res.status, 0.0
        x = res.x
        if x is not None:
            xc = np.minimum(np.maximum(x, lo), hi)
            wheel = self._wheel
            if wheel is not None:
                (a, b_), (c, d) = wheel.W.tolist()
                v, w = float(xc[0]), float(xc[1])
                ws = max(abs(a * v + b_ * w), abs(c * v + d * w))
                if ws > wheel.h[0]:
                    xc[:2] *= wheel.h[0] / ws
            correction = float(np.abs(xc - x).max())
            if dyn and (G @ xc - h > 1e-6 * (1.0 + np.abs(h))).any():
                # Rows other than the wheel limits (already enforced above) are violated:
                # the solver's answer is not trustworthy.
                status, x = "constraint_violation", None
            else:
                x = xc
        if x is None:
            u = np.zeros(nu)
            active_names: tuple[str, ...] = ()
        else:
            u = x
            active_names = self._active_names(u, lo, hi, boxes, yielding, G, h, dyn)
        self._prev = u

        if tg.base_command is not None:
            db = u[:2] - base_task.command
            errors["base_command"] = math.sqrt(float(db @ db))
        if posture not in active:
            errors.update(posture.error_summary(posture.compute_error(state)))
        cmd = Command(float(u[0]), float(u[1]), u[2:].copy(), self._wheel_matrix @ u[:2], hold=x is None)
        info = StepInfo(
            status=status,
            solver=self.solver.name,
            errors=errors,
            active_limits=active_names,
            solve_time=res.solve_time,
            step_time=0.0,
            iterations=res.iterations,
            base_blend=blend,
            flipped=tcp_task.flipped and tcp_target is not None,
            correction=correction,
            tcp_target=tcp_target,
        )
        info.step_time = time.perf_counter() - t0
        return cmd, info

    def _active_names(self, u, lo, hi, boxes, yielding, G, h, dyn) -> tuple[str, ...]:
        # A bound is active when the solution is within _ACTIVE_TOL (relative) of it.
        tol = _ACTIVE_TOL * (1.0 + np.abs(u))
        at_lo = u - lo <= tol
        at_hi = hi - u <= tol
        act_rows = None if G is None else (G @ u >= h - _ACTIVE_TOL * (1.0 + np.abs(h)))
        if not (at_lo.any() or at_hi.any()) and (act_rows is None or not act_rows.any()):
            return ()
        entries = [(lim, bl, bu) for lim, bl, bu in self._static_boxes]
        entries += [(lim, b[0], b[1]) for lim, b in zip(self._dynamic_boxes, boxes)]
        entries += [(lim, b[0], b[1]) for lim, b in zip(self._yielding, yielding)]
        names = []
        for side, mask, bound in (("lower", at_lo, lo), ("upper", at_hi, hi)):
            for i in np.nonzero(mask)[0]:
                # The limit whose own bound is (closest to) the combined one.
                best = min(entries, key=lambda e: abs((e[1] if side == "lower" else e[2])[i] - bound[i]))
                names.append(f"{best[0].name}:{self.variable_names[i]}:{side}")
        if act_rows is not None and act_rows.any():
            rows = list(self._static_rows) + [(lim, len(d[1])) for lim, d in zip(self._dynamic_ineq, dyn)]
            k = 0
            for lim, n in rows:
                rn = lim.row_names(n)
                names.extend(rn[j] for j in range(n) if act_rows[k + j])
                k += n
        return tuple(names)
