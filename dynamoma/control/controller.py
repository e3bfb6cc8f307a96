"""The whole-body differential-IK controller: tasks + limits -> one small QP per step.

Decision variable ``u = [v, omega, qd_1 .. qd_n]`` (``RobotModel.nu``): the diff-drive's
forward speed and yaw rate and the arm joint velocities. The base therefore never moves
sideways in its own frame, by construction. Each step solves::

    min_u  sum_i ||W_i (J_i u - r_i)||^2 + sum_j rho_j u_j^2 + mu ||u||^2
    s.t.   lower <= u <= upper          (joint position / velocity, base, acceleration)
           G u <= h                     (wheel speeds, floor clearance, self-clearance, user rows)

with ``r_i = -gain_i e_i / dt (+ feed-forward)`` (see :mod:`dynamoma.control.tasks`) and
``rho`` the base/arm split of :class:`~dynamoma.control.config.RegularizationConfig`.
A solver failure returns ``status != "solved"`` and the hold command (all zeros); bad
input (NaN target, wrong shape, unknown name) raises ``ValueError`` before solving.

The per-step path validates ``q`` and the targets once, reuses preallocated buffers and
computes the diagnostics that nobody may read (``StepInfo.errors``,
``StepInfo.active_limits`` and ``StepInfo.correction``) only when they are first read.
"""

from __future__ import annotations

import difflib
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from dynamoma.kinematics.checks import all_finite, is_rotation
from dynamoma.control.config import ControllerConfig
from dynamoma.control.clearance import SelfClearance
from dynamoma.control.limits import (
    AccelerationLimit,
    ArmPositionLimit,
    ArmVelocityLimit,
    BaseVelocityLimit,
    FloorClearance,
    Limit,
    RowLimit,
    WheelSpeedLimit,
)
from dynamoma.control.solvers import make_solver
from dynamoma.control.state import KinematicState, PinocchioLayout
from dynamoma.control.tasks import BaseCommandTask, GazeTask, JointLimitAvoidance, PostureTask, Task, TcpPoseTask

__all__ = ["Targets", "Command", "StepInfo", "WholeBodyController"]

_ACTIVE_TOL = 1e-7


def _vec(x: Any, n: int, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got {a.shape}")
    if not all_finite(a):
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
      returned command, m/s and rad/s together). Computed when first read.
    * ``active_limits``: names like ``"arm_position:elbow_joint:upper"``,
      ``"wheel_speed:left:upper"`` or ``"floor:wrist_1_link"`` of the limits at their
      bound in the solution. Computed when first read.
    * ``solve_time`` (s, QP solves only), ``step_time`` (s, the whole step), ``iterations``.
    * ``base_blend``: 0 (arm does the motion) .. 1 (base does the long-range motion).
    * ``flipped``: the symmetric tcp task is tracking the target's 180-degree flip.
    * ``correction``: largest change made to the solver's answer to enforce the limits
      exactly (solver tolerance; about 1e-9 with ProxQP, 1e-15 with DAQP). Computed when
      first read.
    * ``tcp_target``: the (smoothed) tcp target actually tracked this step.
    * ``unreachable``: the tcp target has not been approached for
      ``TcpTaskConfig.stall_steps`` steps in a row although the tcp is not there (limits,
      floor or reach stop it); ``errors["tcp_position"]`` / ``["tcp_orientation"]`` are
      what remains. ``stalled_steps`` counts those steps.
    * ``relaxed``: limits relaxed to get a solution, in the documented order
      (``"floor"``: the floor and self-clearance rows made soft, then ``"acceleration"``:
      the acceleration limit left out as well); empty normally.
    * ``retried``: the solver's warm-started solve failed and a cold solve succeeded.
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
    unreachable: bool = False
    stalled_steps: int = 0
    relaxed: tuple[str, ...] = ()
    retried: bool = False

    @property
    def ok(self) -> bool:
        return self.status == "solved"


def _lazy(name: str) -> property:
    """A field that may be given as a zero-argument callable, evaluated on first read."""
    key = "_lazy_" + name

    def get(self):
        v = self.__dict__[key]
        if callable(v):
            v = self.__dict__[key] = v()
        return v

    def set(self, v) -> None:
        self.__dict__[key] = v

    return property(get, set)


StepInfo.errors = _lazy("errors")  # type: ignore[assignment]
StepInfo.active_limits = _lazy("active_limits")  # type: ignore[assignment]
StepInfo.correction = _lazy("correction")  # type: ignore[assignment]


def _violated(G: np.ndarray, u: np.ndarray, h: np.ndarray) -> bool:
    """Whether ``G u <= h`` is violated beyond ``1e-6 (1 + |h|)`` in some row."""
    r = G @ u
    r -= h
    # Rows with h = inf give -inf; the relative test only where the absolute one fails.
    return r.max() > 1e-6 and bool((r > 1e-6 * (1.0 + np.abs(h))).any())


def _correction_thunk(x: np.ndarray, xc: np.ndarray) -> Callable[[], float]:
    """``StepInfo.correction`` on first read: the largest change from the solver's ``x``
    to the command ``xc`` (both arrays of this step only)."""
    return lambda: float(np.abs(xc - x).max())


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
        self._limit_avoidance = None
        if pc.limit_zone > 0 and pc.limit_weight > 0 and pc.limit_speed > 0:
            self._limit_avoidance = JointLimitAvoidance(robot.arm_lower + lim.position_margin,
                                                        robot.arm_upper - lim.position_margin,
                                                        pc.limit_zone, pc.limit_weight, pc.limit_speed)
        b = robot.base
        vscale = lim.arm_velocity_scale * robot.arm_velocity_limit
        v_max = b.v_max if lim.v_max is None else lim.v_max
        w_max = b.omega_max if lim.omega_max is None else lim.omega_max
        if lim.lock_base:
            v_max = w_max = 0.0
        # The wheel matrix, also as four floats (wheel speeds of the command).
        self._wheel_matrix = b.wheel_matrix()
        self._wheel_mat = tuple(self._wheel_matrix.ravel().tolist())
        limits: list[Limit] = [
            ArmPositionLimit(robot, lim.position_gain, lim.position_margin, vscale),
            ArmVelocityLimit(robot, vscale),
            BaseVelocityLimit(nu, v_max, w_max),
            WheelSpeedLimit(nu, self._wheel_matrix, b.wheel_speed_max if lim.wheel_speed_max is None else lim.wheel_speed_max),
        ]
        if lim.arm_acceleration is not None or lim.base_acceleration is not None:
            limits.append(AccelerationLimit(nu, lim.base_acceleration, lim.arm_acceleration))
        if cfg.floor is not None:
            fl = cfg.floor
            frames = fl.frames or FloorClearance.default_frames(robot)
            limits.append(FloorClearance(robot, frames, fl.margin, fl.gain, fl.height, fl.activation, self.tcp_frame))
        spheres, capsules = robot.clearance.spheres, robot.clearance.capsules + robot.clearance.boxes
        if cfg.clearance is not None and bool(spheres) != bool(capsules):
            have, lack = ("spheres", "capsules") if spheres else ("capsules", "spheres")
            raise ValueError(
                f"the robot's [clearance] names {have} but no {lack}: self-clearance rows need both "
                "(declare both, or neither; ControllerConfig(clearance=None) switches the rows off)"
            )
        if cfg.clearance is not None and spheres:
            cl = cfg.clearance
            limits.append(SelfClearance(robot, cl.margin, cl.gain, cl.activation))
        self._limits = limits

        r = cfg.regularization
        self._reg_near = np.concatenate([r.base_near, [r.arm]])
        self._reg_far = np.concatenate([r.base_far, [r.arm_far]])
        # Where the tcp is at the nominal posture, in the base frame.
        q_nom = robot.neutral()
        q_nom[robot.arm_slice] = nominal
        self._tcp_nominal_base = robot.pose(self.tcp_frame, q_nom)[:3, 3].copy()
        self._tcp_nominal_base_f = tuple(self._tcp_nominal_base.tolist())
        self._reg_pairs = list(zip(self._reg_near.tolist(), self._reg_far.tolist()))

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
        self._stalled = 0
        # Preallocated per-step buffers and index sets.
        self._layout = PinocchioLayout(robot)
        self._frames_tcp = (self.tcp_frame,)
        self._frames_gaze = (self.tcp_frame, self.camera_frame)
        self._H = np.empty((nu, nu))
        self._H_diag = self._H.reshape(-1)[:: nu + 1]  # a view of H's diagonal
        self._g = np.empty(nu)
        self._damping = np.full(nu, r.damping)
        self._diag_blend, self._diag_vec = None, None
        # The stacked task rows: tcp, gaze, base command, posture (cost ||A u + nb||^2).
        k, blocks = 0, []
        for name in ("tcp", "gaze", "base_command", "posture"):
            n = self.tasks[name].dim
            blocks.append(slice(k, k + n))
            k += n
        self._A = np.zeros((k, nu))
        self._nb = np.zeros(k)
        # The same view objects every step (a task may cache rows it wrote into its view).
        self._A_blocks = tuple(self._A[sl] for sl in blocks)
        self._nb_blocks = tuple(self._nb[sl] for sl in blocks)
        self._on = (False, False, False)  # tcp, gaze, base command rows filled last step
        self._weight_any: dict[str, tuple[np.ndarray, bool]] = {}
        self._stall_limits = (t.stall_position**2, t.stall_orientation**2, t.stall_speed)
        self._arm_q = robot.arm_slice
        self._nq = robot.nq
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
        self._static_LH = np.stack([lo, hi])
        self._static_G = np.vstack(static_G) if static_G else None
        self._static_h = np.concatenate(static_h) if static_h else None
        # Row limits that write in place (RowLimit's own inequalities()) get a fixed slot
        # after the static rows, in a template of 0 / +inf rows; the other dynamic rows are
        # stacked after them every step. _dynamic_ineq is kept in that order.
        slotted = [lim for lim in self._dynamic_ineq
                   if isinstance(lim, RowLimit) and type(lim).inequalities is RowLimit.inequalities]
        for lim in slotted:
            if not (isinstance(lim.n_rows, int) and lim.n_rows >= 0):
                raise ValueError(f"limit {lim.name!r}: RowLimit.n_rows must be an int >= 0, got {lim.n_rows!r}")
        self._dynamic_ineq = slotted + [lim for lim in self._dynamic_ineq if lim not in slotted]
        n0 = 0 if self._static_h is None else len(self._static_h)
        m = n0 + sum(lim.n_rows for lim in slotted)
        Gt, ht = np.zeros((m, nu)), np.full(m, np.inf)
        if n0:
            Gt[:n0], ht[:n0] = self._static_G, self._static_h
        self._slots, k = [], n0
        for lim in slotted:
            self._slots.append((lim, slice(k, k + lim.n_rows), isinstance(lim, (FloorClearance, SelfClearance))))
            k += lim.n_rows
        Gt.setflags(write=False)
        ht.setflags(write=False)
        self._template = (Gt, ht) if m else (None, None)
        self._template_parts = [(Gt[sl], ht[sl]) for _, sl, _ in self._slots]
        self._wheel = next((lim for lim in self._limits if isinstance(lim, WheelSpeedLimit)), None)
        # The wheel limit's matrix as floats (the robot's own, unless a user limit has another).
        W = None if self._wheel is None else self._wheel.W
        self._wheel_w = None if W is None else self._wheel_mat if W is self._wheel_matrix else tuple(W.ravel().tolist())
        self._wheel_max = None if self._wheel is None else float(self._wheel.h[0])
        # Arm position limits whose bounds() is ArmPositionLimit's own: computed on the arm
        # block only (same numbers, no concatenation).
        self._box_plan = [(lim, type(lim).bounds is ArmPositionLimit.bounds) for lim in self._dynamic_boxes]
        # Floor and self-clearance rows are softened together (the "floor" relaxation).
        self._relaxable = [isinstance(lim, (FloorClearance, SelfClearance)) for lim in self._dynamic_ineq]
        # The dynamic row limits without a slot, with whether each is relaxable.
        self._others = list(zip(self._dynamic_ineq, self._relaxable))[len(self._slots):]
        self._rows_cache: tuple | None = None  # (other parts, G, h, finite, slots written) of the last step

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
        """Forget the previous command (acceleration limits), the smoother, the solver's
        warm start and the unreachable-target count; ``command`` sets the 'previous
        command' (zeros by default)."""
        self._prev = np.zeros(self.robot.nu) if command is None else self.robot.check_u(command).copy()
        self._stalled = 0
        self.tasks["tcp"].reset()
        if self.smoother is not None:
            self.smoother.reset()
        self.solver.reset()

    # ------------------------------------------------------------------ the step
    def _check_q(self, q) -> np.ndarray:
        a = np.asarray(q, dtype=float)
        if a.shape != (self._nq,):
            raise ValueError(f"configuration q must have shape ({self._nq},), got {a.shape}")
        if not all_finite(a):
            raise ValueError(f"configuration q contains NaN or inf: {a}")
        return a

    def _check_targets(self, tg: Targets):
        """Validated ``(tcp, tcp_twist, gaze_point, gaze_velocity, base_command, posture)``
        (each ``None`` when not given); raises ``ValueError`` before anything changes."""
        T = tw = gp = gv = bc = pos = None
        if tg.tcp is not None:
            T = np.asarray(tg.tcp, dtype=float)
            if T.shape != (4, 4):
                raise ValueError(f"tcp target must be a 4x4 pose, got shape {T.shape}")
            if not all_finite(T):
                raise ValueError("tcp target contains NaN or inf")
            r0, r1, r2, _ = T.tolist()
            if not is_rotation(r0, r1, r2):
                raise ValueError("tcp target pose: the rotation block is not a rotation matrix")
        elif tg.tcp_twist is not None:
            raise ValueError("tcp_twist given without a tcp target")
        if tg.tcp_twist is not None:
            tw = _vec(tg.tcp_twist, 6, "tcp_twist")
        if tg.gaze_point is not None:
            gp = _vec(tg.gaze_point, 3, "gaze_point")
        elif tg.gaze_velocity is not None:
            raise ValueError("gaze_velocity given without a gaze_point")
        if tg.gaze_velocity is not None:
            gv = _vec(tg.gaze_velocity, 3, "gaze_velocity")
        if tg.base_command is not None:
            bc = _vec(tg.base_command, 2, "base_command")
        if tg.posture is not None:
            pos = _vec(tg.posture, self.robot.n_arm, "posture")
        return T, tw, gp, gv, bc, pos

    def _gaze_scale(self) -> float:
        """Gaze weight factor: ``near_scale`` near the tcp target, 1 far from it."""
        ns = self.config.gaze.near_scale
        if ns == 1.0:
            return 1.0
        z = self.tasks["tcp"].last_far_factor  # of this step's tcp rows
        return ns ** (1.0 - z) if ns > 0 else z

    def _regularization(self, blend: float) -> list[float]:
        """``[rho_v, rho_omega, rho_arm]`` at this blend (geometric interpolation)."""
        out = []
        for a, b in self._reg_pairs:
            if blend == 0.0:
                out.append(a)
            elif a > 0 and b > 0:
                out.append(a ** (1.0 - blend) * b**blend)
            else:
                out.append(a + blend * (b - a))
        return out

    def _diagonal(self, blend: float) -> np.ndarray:
        """``damping + rho`` per variable at this blend (the last one is kept)."""
        if blend != self._diag_blend:
            rv, rw, ra = self._regularization(blend)
            d = self._damping.copy()
            d[0] += rv
            d[1] += rw
            d[2:] += ra
            self._diag_blend, self._diag_vec = blend, d
        return self._diag_vec

    def _blend(self, q: np.ndarray, p_target: np.ndarray) -> float:
        """0 .. 1: distance from the target to the tcp's nominal position, smoothstepped."""
        x, y, th = q[:3].tolist()
        px, py, pz = p_target.tolist()
        c, s = math.cos(th), math.sin(th)
        pn = self._tcp_nominal_base_f
        dx = px - (x + c * pn[0] - s * pn[1])
        dy = py - (y + s * pn[0] + c * pn[1])
        dz = pz - pn[2]
        rc = self.config.regularization
        z = (math.sqrt(dx * dx + dy * dy + dz * dz) - rc.d_near) / (rc.d_far - rc.d_near)
        z = min(max(z, 0.0), 1.0)
        return z * z * (3.0 - 2.0 * z)

    def _rows(self, state, dt: float, prev: np.ndarray, skip_relaxable: bool = False):
        """``(G, h, parts)``: the static rows, the row limits' slots, then the other dynamic
        rows; ``parts`` is each dynamic limit's ``(G, h)`` (views for the slotted ones;
        ``None`` for a skipped relaxable one that has no slot). When no row changed since
        the last step, the same arrays are returned (a solver tells changed rows by
        identity); otherwise new ones (the diagnostics keep them)."""
        G, h = self._template
        parts = self._template_parts
        written = False
        if self._slots:
            Gn, hn = G.copy(), h.copy()
            for lim, sl, relaxable in self._slots:
                if not (skip_relaxable and relaxable) and lim.fill_inequalities(Gn[sl], hn[sl], state, dt, prev):
                    written = True
            if written:
                G, h = Gn, hn
                parts = [(Gn[sl], hn[sl]) for _, sl, _ in self._slots]
        others = [None if skip_relaxable and rel else lim.inequalities(state, dt, prev) for lim, rel in self._others]
        if any(d is not None for d in others):
            c = self._rows_cache
            if (not written and c is not None and not c[4] and len(c[0]) == len(others)
                    and all(a is b if a is None or b is None else (a[0] is b[0] and a[1] is b[1]) for a, b in zip(others, c[0]))):
                self._rows_finite = c[3]
                return c[1], c[2], parts + others
            dyn = [d for d in others if d is not None]
            n0 = 0 if G is None else len(h)
            G = np.vstack(([] if G is None else [G]) + [np.asarray(d[0], float) for d in dyn])
            h = np.concatenate(([] if n0 == 0 else [h]) + [np.asarray(d[1], float) for d in dyn])
            finite = written or bool(np.minimum.reduce(h[n0:]) < np.inf)
            self._rows_cache = (others, G, h, finite, written)
            self._rows_finite = finite
            return G, h, parts + others
        self._rows_finite = written
        return G, h, parts + others

    def step(self, q: np.ndarray, targets: Targets | Mapping[str, Any] | None = None, dt: float | None = None):
        """One control step at configuration ``q``: returns ``(Command, StepInfo)``.

        Raises ``ValueError`` for bad input (wrong shapes, NaN/inf, unknown target names,
        ``dt <= 0``); never for a solver failure. When the solver fails (after its own cold
        retry), the step is solved again with the floor and self-clearance rows made soft,
        then also without the acceleration limit (``info.relaxed`` names what was relaxed;
        each only where it can be the conflict); if that fails too,
        ``info.status`` says why and the command is the hold command (all zeros). The
        shipped limits leave ``u = 0`` feasible whenever the joints are within their
        limits (see :mod:`dynamoma.control.limits`), so only user rows, or a push-back from
        beyond a joint limit, can get that far.
        """
        t0 = time.perf_counter()
        dt = self.config.dt if dt is None else dt
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        tg = Targets.coerce(targets)
        T_raw, twist, gaze_p, gaze_v, base_cmd, posture_target = self._check_targets(tg)
        q = self._check_q(q)
        tasks = self.tasks
        tcp_task, gaze_task, base_task, posture = tasks["tcp"], tasks["gaze"], tasks["base_command"], tasks["posture"]
        use_gaze = gaze_p is not None and self._weighted(gaze_task)
        state = KinematicState.from_checked(self._layout, q, self._frames_gaze if use_gaze else self._frames_tcp)

        tcp_target = None
        if T_raw is not None:
            tcp_target = T_raw
            if self.smoother is not None:
                if not self.smoother.initialized:
                    self.smoother.reset(state.pose(self.tcp_frame))
                tcp_target, sm_twist = self.smoother.update(tcp_target, twist)
                twist = sm_twist if self.config.smoothing.feedforward else None
                if twist is not None:
                    twist = np.asarray(twist, dtype=float)
                tcp_task.set_target(tcp_target, twist)
            else:
                tcp_task.set_target(tcp_target, twist, check=False)
        if use_gaze:
            gaze_task.point, gaze_task.velocity = gaze_p, gaze_v
        nominal = self._nominal if posture_target is None else posture_target
        if posture.nominal is not nominal:
            posture.set_target(nominal)

        # -- objective: the tasks' rows stacked in A (cost ||A u + nb||^2), then
        #    H = A^T A + diag(damping + rho) + mu I,  g = A^T nb ------------------------
        A, nb, (A_tcp, A_gaze, A_base, A_post), (nb_tcp, nb_gaze, nb_base, nb_post) = (
            self._A, self._nb, self._A_blocks, self._nb_blocks)
        task_errors: list[tuple[Task, np.ndarray]] = []
        mu = 0.0
        on = (tcp_target is not None, use_gaze, base_cmd is not None)
        if tcp_target is not None:
            e, m = tcp_task.fill_rows(A_tcp, nb_tcp, state, dt)
            mu += m
            task_errors.append((tcp_task, e))
        if use_gaze:
            e, m = gaze_task.fill_rows(A_gaze, nb_gaze, state, dt, self._gaze_scale() if tcp_target is not None else 1.0)
            mu += m
            task_errors.append((gaze_task, e))
        if base_cmd is not None:
            base_task.command = base_cmd
            base_task.fill_rows(A_base, nb_base, state, dt)
        if on != self._on:
            # A task left out this step contributes zero rows.
            for k in range(3):
                if self._on[k] and not on[k]:
                    self._A_blocks[k].fill(0.0)
                    self._nb_blocks[k].fill(0.0)
            self._on = on
        # Posture rows are always in (weight 0: zero rows).
        e, m = posture.fill_rows(A_post, nb_post, state, dt)
        mu += m
        posture_on = self._weighted(posture)
        if posture_on:
            task_errors.append((posture, e))
        blend = 0.0 if tcp_target is None else self._blend(q, tcp_target[:3, 3])
        H, g = self._H, self._g
        np.dot(A.T, A, out=H)
        Hd = self._H_diag
        Hd += self._diagonal(blend)
        if mu:
            Hd += mu
        np.dot(A.T, nb, out=g)
        if self._limit_avoidance is not None:
            self._limit_avoidance.add_to(Hd, g, q[self._arm_q], self.robot.nu - self.robot.n_arm)

        # -- constraints --------------------------------------------------------------
        prev = self._prev
        LH = self._static_LH.copy()  # [lower; upper], fresh: the diagnostics keep it
        lo, hi = LH[0], LH[1]
        entries: list[tuple[Limit, np.ndarray, np.ndarray, bool]] = []  # (limit, lower, upper, arm block only)
        q_arm = q[self._arm_q]
        for lim, fast in self._box_plan:
            if fast:
                b = lim.stacked_arm_bounds(q_arm, dt)
                a_lo, a_hi = lo[2:], hi[2:]
                np.maximum(a_lo, b[0], out=a_lo)
                np.minimum(a_hi, b[1], out=a_hi)
                entries.append((lim, b[0], b[1], True))
            else:
                bl, bu = lim.bounds(state, dt, prev)
                bl, bu = np.asarray(bl, float), np.asarray(bu, float)
                np.maximum(lo, bl, out=lo)
                np.minimum(hi, bu, out=hi)
                entries.append((lim, bl, bu, False))
        yielding = [lim.bounds(state, dt, prev) for lim in self._yielding]
        lo_firm, hi_firm = lo, hi
        if yielding:
            lo, hi = lo.copy(), hi.copy()
            for yl, yu in yielding:
                nl = np.clip(yl, lo, hi)
                nh = np.clip(yu, lo, hi)
                np.maximum(lo, nl, out=lo)
                np.minimum(hi, nh, out=hi)
        G, h, parts = self._rows(state, dt, prev)

        res = self.solver.solve(H, g, lo, hi, G, h)
        solve_time, iterations, retried = res.solve_time, res.iterations, getattr(res, "retried", False)
        relaxed: tuple[str, ...] = ()
        if res.x is None:
            # Floor and self-clearance rows can only be the conflict where one of them is
            # finite (near the floor, or a pair near each other).
            has_floor = any(rel and p is not None and bool(np.isfinite(p[1]).any()) for p, rel in zip(parts, self._relaxable))
            if yielding or has_floor:
                # Relax in the documented order: the floor and self-clearance rows become
                # soft (one slack),
                # then the acceleration limit is left out as well.
                plans = [("floor",)] if has_floor else []
                if yielding:
                    plans.append(("floor", "acceleration") if has_floor else ("acceleration",))
                for names in plans:
                    if "acceleration" in names:
                        lo, hi, yielding = lo_firm, hi_firm, []
                    if "floor" in names:
                        r2 = self._solve_soft_floor(H, g, lo, hi, G, h, parts)
                    else:
                        r2 = self.solver.solve(H, g, lo, hi, G, h)
                    solve_time += r2.solve_time
                    iterations += r2.iterations
                    if r2.x is not None:
                        res, relaxed = r2, names
                        break
                if "floor" in relaxed:  # the soft rows are not checked or reported as hard ones
                    G, h, parts = self._rows(state, dt, prev, skip_relaxable=True)
        status = res.status
        x = res.x
        a, b_, c, d = self._wheel_mat
        if x is not None:
            xc = np.minimum(np.maximum(x, lo), hi)
            v, w = xc[:2].tolist()
            wheel = self._wheel
            if wheel is not None:
                wa, wb, wc, wd = self._wheel_w
                ws = max(abs(wa * v + wb * w), abs(wc * v + wd * w))
                hmax = self._wheel_max
                if ws > hmax:
                    xc[:2] *= hmax / ws
                    v, w = xc[:2].tolist()
            if self._rows_finite and _violated(G, xc, h):
                # Rows other than the wheel limits (already enforced above) are violated:
                # the solver's answer is not trustworthy.
                status, x = "constraint_violation", None
                correction: Any = 0.0
            else:
                correction = _correction_thunk(x, xc)
                x = u = xc
        if x is None:
            u = np.zeros(self.robot.nu)
            v = w = 0.0
            correction = 0.0
        self._prev = u

        # -- unreachable target: no progress while the tcp is not there ------------------
        stalled_steps = self._stalled
        if tcp_target is not None and x is not None:
            e, (w0, w1, w2, w3, w4, w5), ff = tcp_task.last_terms
            e0, e1, e2, e3, e4, e5 = e.tolist()
            p2, o2, stall_speed = self._stall_limits
            if e0 * e0 + e1 * e1 + e2 * e2 > p2 or e3 * e3 + e4 * e4 + e5 * e5 > o2:
                # Closing speed of the task's own weighted error |W e| (m/s-equivalent):
                # -(W e) . (W (J u - ff)) / |W e|, with A = W J the task's rows.
                d0, d1, d2, d3, d4, d5 = (A_tcp @ u).tolist()
                if ff is not None:
                    f0, f1, f2, f3, f4, f5 = ff
                    d0, d1, d2, d3, d4, d5 = d0 - w0 * f0, d1 - w1 * f1, d2 - w2 * f2, d3 - w3 * f3, d4 - w4 * f4, d5 - w5 * f5
                e0, e1, e2, e3, e4, e5 = w0 * e0, w1 * e1, w2 * e2, w3 * e3, w4 * e4, w5 * e5
                nw = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2 + e3 * e3 + e4 * e4 + e5 * e5)
                closing = -(e0 * d0 + e1 * d1 + e2 * d2 + e3 * d3 + e4 * d4 + e5 * d5)
                stalled = nw == 0.0 or closing / nw < stall_speed
            else:
                stalled = False
            stalled_steps = self._stalled = self._stalled + 1 if stalled else 0
        elif tcp_target is None:
            stalled_steps = self._stalled = 0

        cmd = Command(v, w, u[2:].copy(), np.array((a * v + b_ * w, c * v + d * w)), hold=x is None)
        info = StepInfo(
            status=status,
            solver=self.solver.name,
            errors=self._errors_thunk(task_errors, None if posture_on else posture, state, base_cmd, u),
            active_limits=() if x is None else self._active_thunk(u, lo, hi, entries, yielding, G, h, parts),
            solve_time=solve_time,
            iterations=iterations,
            base_blend=blend,
            flipped=tcp_task.flipped and tcp_target is not None,
            correction=correction,
            tcp_target=tcp_target,
            unreachable=stalled_steps >= self.config.tcp.stall_steps,
            stalled_steps=stalled_steps,
            relaxed=relaxed,
            retried=retried,
        )
        info.step_time = time.perf_counter() - t0
        return cmd, info

    def _weighted(self, task: Task) -> bool:
        """Whether ``task`` has a nonzero weight (kept per weight array: weights are
        read-only and replaced, never changed in place)."""
        w = task.weight
        c = self._weight_any.get(task.name)
        if c is None or c[0] is not w:
            c = self._weight_any[task.name] = (w, bool(w.any()))
        return c[1]

    #: Weight (per (m/s)^2) of the slack of the floor and self-clearance rows once they
    #: are made soft.
    floor_slack_weight = 1e4

    def _solve_soft_floor(self, H, g, lo, hi, G, h, parts):
        """Solve with the floor and self-clearance rows softened: ``G_f u - s <= h_f``,
        ``s >= 0`` (m/s, one slack for all of them), cost ``floor_slack_weight * s^2 / 2``
        added; the other rows stay hard."""
        nu = H.shape[0]
        n_static = 0 if self._static_G is None else self._static_G.shape[0]
        slack_col = np.zeros(G.shape[0])
        k = n_static
        for p, rel in zip(parts, self._relaxable):
            if p is None:
                continue
            n = len(p[1])
            if rel:
                slack_col[k : k + n] = -1.0
            k += n
        Hs = np.zeros((nu + 1, nu + 1))
        Hs[:nu, :nu] = H
        Hs[nu, nu] = self.floor_slack_weight
        Gs = np.hstack([G, slack_col[:, None]])
        res = self.solver.solve(Hs, np.append(g, 0.0), np.append(lo, 0.0), np.append(hi, np.inf), Gs, h)
        if res.x is not None:
            res.x = res.x[:nu].copy()
        return res

    # ------------------------------------------------------------------ diagnostics
    def _errors_thunk(self, task_errors, posture, state, base_cmd, u) -> Callable[[], dict[str, float]]:
        # The errors of the tasks in the QP, the base command residual, then the posture
        # error when the posture task was off (``posture`` given; weight 0).
        extra = None if posture is None else posture.compute_error(state)

        def errors() -> dict[str, float]:
            out: dict[str, float] = {}
            for task, e in task_errors:
                out.update(task.error_summary(e))
            if base_cmd is not None:
                r = u[:2] - base_cmd
                out["base_command"] = math.sqrt(float(r @ r))
            if extra is not None:
                out.update(posture.error_summary(extra))
            return out

        return errors

    def _active_thunk(self, u, lo, hi, entries, yielding, G, h, parts) -> Callable[[], tuple[str, ...]]:
        # refresh_limits replaces these lists (never changes them): keeping them is enough.
        static_boxes, static_rows, dynamic_ineq = self._static_boxes, self._static_rows, self._dynamic_ineq
        yielding_limits = self._yielding if yielding else []
        names_u = self.variable_names

        def active() -> tuple[str, ...]:
            # A bound is active when the solution is within _ACTIVE_TOL (relative) of it.
            tol = _ACTIVE_TOL * (1.0 + np.abs(u))
            at_lo = u - lo <= tol
            at_hi = hi - u <= tol
            if G is None:
                act_rows = None
            else:
                with np.errstate(invalid="ignore"):  # h = inf: never active
                    act_rows = G @ u >= h - _ACTIVE_TOL * (1.0 + np.abs(h))
            if not (at_lo.any() or at_hi.any()) and (act_rows is None or not act_rows.any()):
                return ()
            inf2 = np.full(2, np.inf)
            boxes = [(lim, bl, bu) for lim, bl, bu in static_boxes]
            for lim, bl, bu, arm_only in entries:
                if arm_only:
                    bl, bu = np.concatenate([-inf2, bl]), np.concatenate([inf2, bu])
                boxes.append((lim, bl, bu))
            boxes += [(lim, b[0], b[1]) for lim, b in zip(yielding_limits, yielding)]
            names = []
            for side, mask, bound in (("lower", at_lo, lo), ("upper", at_hi, hi)):
                for i in np.nonzero(mask)[0]:
                    # The limit whose own bound is (closest to) the combined one.
                    best = min(boxes, key=lambda e: abs((e[1] if side == "lower" else e[2])[i] - bound[i]))
                    names.append(f"{best[0].name}:{names_u[i]}:{side}")
            if act_rows is not None and act_rows.any():
                rows = list(static_rows) + [(lim, len(d[1])) for lim, d in zip(dynamic_ineq, parts) if d is not None]
                k = 0
                for lim, n in rows:
                    rn = lim.row_names(n)
                    names.extend(rn[j] for j in range(n) if act_rows[k + j])
                    k += n
            return tuple(names)

        return active
