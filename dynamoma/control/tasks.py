"""Tasks of the whole-body QP: each is an error ``e(q)``, its Jacobian and a weight.

The decision variable is the command ``u = [v, omega, qd_arm]`` (``RobotModel.nu`` entries).
Every task has

* ``compute_error(state)``: the error ``e`` (current minus target; zero when done);
* ``compute_jacobian(state)``: ``J = de/du``, so that ``e`` changes at ``J u`` under ``u``
  (dim x nu; the base columns are the diff-drive's ``v`` and ``omega``, so no lateral base
  velocity can appear);
* ``compute_qp_objective(state, dt)``: ``(A, b, mu)`` of its cost
  ``||A u - b||^2 + mu ||u||^2`` with ``A = W J``, ``b = W r``, where ``r`` is the wanted
  rate of change of ``e``: ``r = -gain * e / dt`` plus a feed-forward term when the target
  moves, and ``mu = lm_damping * ||W e||^2`` (Levenberg-Marquardt).

The velocity task :class:`BaseCommandTask` has no configuration error: its ``A`` selects
``(v, omega)`` and ``b`` is the command.

The controller does not add the tasks' costs one by one: each task writes its rows ``A`` and
``-b`` into one preallocated stack (:meth:`Task.fill_rows`), and the objective is one
product ``H = A^T A``, ``g = -A^T b`` over the stack (the rows are those of
:meth:`Task.compute_qp_objective`).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pinocchio as pin

from dynamoma.kinematics.checks import all_finite, is_rotation
from dynamoma.kinematics.rotations import FLIP_Z

__all__ = ["Task", "TcpPoseTask", "GazeTask", "BaseCommandTask", "PostureTask", "JointLimitAvoidance"]


def _weights(weight: float | Sequence[float], dim: int, name: str) -> np.ndarray:
    w = np.asarray(weight, dtype=float)
    if w.ndim == 0:
        w = np.full(dim, float(w))
    if w.shape != (dim,):
        raise ValueError(f"{name} weight must be a number or have shape ({dim},), got {w.shape}")
    if not all_finite(w) or np.any(w < 0):
        raise ValueError(f"{name} weight must be finite and >= 0, got {w}")
    w = w.copy()
    w.setflags(write=False)  # change a weight with set_weight (the controller caches rows of it)
    return w


def _finite(x, shape: tuple[int, ...], what: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{what} contains NaN or inf")
    return a


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v.tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))


def _scalar(x: float, what: str, lo: float = 0.0, hi: float = math.inf) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {x!r}") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"{what} must be in [{lo}, {hi}], got {x!r}")
    return v


def _far_factor(d: float, lo: float, hi: float) -> float:
    """0 (position error ``d`` under ``lo``) .. 1 (over ``hi``), smoothstep."""
    if d <= lo:
        return 0.0
    z = min((d - lo) / (hi - lo), 1.0)
    return z * z * (3.0 - 2.0 * z)


def _orientation_factor(far_scale: float, z: float) -> float:
    """Factor on the orientation weights at far factor ``z``: ``far_scale ** z`` (linear
    ``1 - z`` when ``far_scale`` is 0)."""
    return far_scale**z if far_scale > 0 else 1.0 - z


def _rate_scale(r0: float, r1: float, r2: float, r3: float, r4: float, r5: float,
                max_linear: float | None, max_angular: float | None) -> float:
    """The factor (<= 1) that brings a rate ``[r0 .. r5]`` (linear, then angular) under
    ``max_linear`` (norm of the linear part) and ``max_angular`` (of the angular part),
    both parts scaled together; ``None``: no cap. Plain floats: six numbers cost less
    than numpy's calls."""
    s = 1.0
    if max_linear is not None:
        n = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        if n > max_linear:
            s = max_linear / n
    if max_angular is not None:
        n = math.sqrt(r3 * r3 + r4 * r4 + r5 * r5)
        if n * s > max_angular:
            s = max_angular / n
    return s


class Task:
    """Base class (see the module docstring). Subclasses set ``name`` and ``dim``."""

    name = "task"
    dim = 0

    def __init__(self, weight: float | Sequence[float] = 1.0, gain: float = 1.0, lm_damping: float = 0.0) -> None:
        self.set_weight(weight)
        self.gain = _scalar(gain, f"{self.name} gain", 0.0, 1.0)
        self.lm_damping = _scalar(lm_damping, f"{self.name} lm_damping")

    def set_weight(self, weight: float | Sequence[float]) -> None:
        """Cost weight(s), a number or one per error component, >= 0. ``weight`` becomes a
        new read-only array: change it with this method, not in place."""
        self.weight = _weights(weight, self.dim, self.name)

    # -- to implement -------------------------------------------------------------------
    def compute_error(self, state) -> np.ndarray:
        raise NotImplementedError

    def compute_jacobian(self, state) -> np.ndarray:
        raise NotImplementedError

    # -- shared -------------------------------------------------------------------------
    def error_and_jacobian(self, state) -> tuple[np.ndarray, np.ndarray]:
        """Both at once (subclasses share work between them)."""
        return self.compute_error(state), self.compute_jacobian(state)

    def effective_weight(self, error: np.ndarray) -> np.ndarray:
        """The weights used at this error (``weight``, unless a task adapts them)."""
        return self.weight

    def feedforward(self, state) -> np.ndarray | None:
        """Rate of change of ``e`` that the target's own motion calls for (``None``: static)."""
        return None

    def target_rate(self, error: np.ndarray, dt: float, feedforward: np.ndarray | None = None) -> np.ndarray:
        """Wanted ``de/dt``: ``-gain * e / dt`` (+ feed-forward)."""
        r = (-self.gain / dt) * error
        return r if feedforward is None else r + feedforward

    def compute_qp_objective(self, state, dt: float) -> tuple[np.ndarray, np.ndarray, float]:
        """``(A, b, mu)``: this task's cost is ``||A u - b||^2 + mu ||u||^2``."""
        e, J = self.error_and_jacobian(state)
        r = self.target_rate(e, dt, self.feedforward(state))
        w = self.effective_weight(e)
        we = w * e
        return w[:, None] * J, w * r, self.lm_damping * float(we @ we)

    def fill_rows(self, A: np.ndarray, nb: np.ndarray, state, dt: float, weight_scale: float = 1.0) -> tuple[np.ndarray, float]:
        """Write this task's cost rows in place: ``A`` (dim x nu) ``= W J`` and ``nb`` (dim)
        ``= -W r`` (weights times ``weight_scale``), so that the cost is
        ``||A u + nb||^2``. Returns ``(error, mu)``, ``mu`` the Levenberg-Marquardt damping
        of :meth:`compute_qp_objective`."""
        e, J = self.error_and_jacobian(state)
        r = self.target_rate(e, dt, self.feedforward(state))
        w = self.effective_weight(e)
        if weight_scale != 1.0:
            w = w * weight_scale
        np.multiply(J, w[:, None], out=A)
        np.multiply(r, -w, out=nb)
        if self.lm_damping:
            we = w * e
            return e, self.lm_damping * float(we @ we)
        return e, 0.0

    def error_summary(self, error: np.ndarray) -> dict[str, float]:
        """Scalar diagnostics of an error (for ``StepInfo.errors``)."""
        return {self.name: _norm(error)}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(weight={self.weight.tolist()}, gain={self.gain}, lm_damping={self.lm_damping})"


class TcpPoseTask(Task):
    """Pose of a frame (the tcp) towards a target pose in the world.

    Error ``e = [p - p*, log(R R*^T)]`` (world axes; ``log`` is the SO(3) log map, so
    ``|e_rot|`` is the geodesic angle), Jacobian ``[J_lin; Jlog3(R R*^T)^T J_ang]``.
    With ``symmetric=True`` the target rotation used is whichever of ``R*`` and
    ``R* @ FLIP_Z`` (180 degrees about the approach axis +z) is closer to ``R``; the choice
    switches only when the other is closer by ``flip_hysteresis`` rad, so it cannot chatter.
    A target twist ``(v*, w*)`` (world) gives the feed-forward rate
    ``[v*, Jlog3(R R*^T) w*]``. The feedback part ``-gain e / dt`` is scaled down as a
    whole so that its linear part stays under ``max_linear_speed`` and its angular part
    under ``max_angular_speed``.

    Far from the target, orientation matters less than getting there: the orientation
    weight is multiplied by ``orientation_far_scale`` when the position error exceeds
    ``orientation_blend[1]`` (m), by 1 below ``orientation_blend[0]``, geometrically in
    between. This lets the base turn round towards a far target without the arm winding
    itself up to hold the tcp's orientation; it changes nothing once the tcp is close.
    """

    name = "tcp"
    dim = 6

    def __init__(
        self,
        frame: str = "tcp",
        position_weight: float = 1.0,
        orientation_weight: float = 0.5,
        gain: float = 1.0,
        lm_damping: float = 0.0,
        symmetric: bool = False,
        flip_hysteresis: float = 0.05,
        max_linear_speed: float | None = None,
        max_angular_speed: float | None = None,
        orientation_far_scale: float = 1.0,
        orientation_blend: tuple[float, float] = (0.3, 1.0),
    ) -> None:
        self.frame = frame
        self.orientation_far_scale = _scalar(orientation_far_scale, "orientation_far_scale", 0.0, 1.0)
        lo, hi = (float(x) for x in orientation_blend)
        if not 0 <= lo < hi:
            raise ValueError(f"orientation_blend must be (near, far) with 0 <= near < far, got {orientation_blend}")
        self.orientation_blend = (lo, hi)
        self.symmetric = bool(symmetric)
        self.flip_hysteresis = _scalar(flip_hysteresis, "tcp flip_hysteresis")
        self.max_linear_speed = None if max_linear_speed is None else _scalar(max_linear_speed, "max_linear_speed")
        self.max_angular_speed = None if max_angular_speed is None else _scalar(max_angular_speed, "max_angular_speed")
        super().__init__(1.0, gain, lm_damping)
        self.set_weights(position_weight, orientation_weight)
        self.target: np.ndarray | None = None
        self.target_twist: np.ndarray | None = None
        self.flipped = False
        self.last_error: np.ndarray | None = None
        self.last_far_factor = 1.0
        self.last_terms = None

    def set_weights(self, position_weight: float, orientation_weight: float) -> None:
        """Position (per m/s) and orientation (per rad/s) weights."""
        p = _scalar(position_weight, "tcp position_weight")
        o = _scalar(orientation_weight, "tcp orientation_weight")
        self.position_weight, self.orientation_weight = p, o
        self.weight = np.array([p, p, p, o, o, o])
        self.weight.setflags(write=False)

    def set_target(self, pose: np.ndarray, twist: np.ndarray | None = None, check: bool = True) -> None:
        """Target 4x4 world pose, and optionally its twist ``[v (m/s), w (rad/s)]`` (world).
        ``check=False`` skips the validation (for callers that validated already)."""
        if not check:
            self.target, self.target_twist = pose, twist
            return
        T = _finite(pose, (4, 4), "tcp target pose")
        if not is_rotation(*T[:3].tolist()):
            raise ValueError("tcp target pose: the rotation block is not a rotation matrix")
        self.target = T
        self.target_twist = None if twist is None else _finite(twist, (6,), "tcp target twist")

    def reset(self) -> None:
        self.flipped = False

    def far_factor(self, error: np.ndarray | None) -> float:
        """0 (position error under ``orientation_blend[0]``) .. 1 (over ``[1]``), smoothstep."""
        if error is None:
            return 1.0
        return _far_factor(_norm(error[:3]), *self.orientation_blend)

    def effective_weight(self, error: np.ndarray) -> np.ndarray:
        self.last_error = error
        if self.orientation_far_scale == 1.0:
            return self.weight
        z = self.far_factor(error)
        if z == 0.0:
            return self.weight
        w = self.weight.copy()
        w[3:] *= _orientation_factor(self.orientation_far_scale, z)
        return w

    def _target_rotation(self, R: np.ndarray) -> np.ndarray:
        Rt = self.target[:3, :3]
        if not self.symmetric:
            return Rt
        # Geodesic distances to R* and to its flip R* FLIP_Z (columns x and y negated) from
        # the traces tr(R^T R*) and tr(R^T R* FLIP_Z), column by column.
        c0, c1, c2 = (R * Rt).sum(axis=0).tolist()
        d0 = math.acos(min(max((c0 + c1 + c2 - 1.0) * 0.5, -1.0), 1.0))
        d1 = math.acos(min(max((c2 - c0 - c1 - 1.0) * 0.5, -1.0), 1.0))
        if self.flipped:
            if d0 < d1 - self.flip_hysteresis:
                self.flipped = False
        elif d1 < d0 - self.flip_hysteresis:
            self.flipped = True
        return Rt @ FLIP_Z if self.flipped else Rt

    def _parts(self, state) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.target is None:
            raise ValueError("TcpPoseTask has no target: call set_target(pose) first")
        T = state.pose(self.frame)
        R = T[:3, :3]
        E = R @ self._target_rotation(R).T
        e = np.empty(6)
        e[:3] = T[:3, 3] - self.target[:3, 3]
        e[3:] = pin.log3(E)
        return e, E, T

    def compute_error(self, state) -> np.ndarray:
        return self._parts(state)[0]

    def compute_jacobian(self, state) -> np.ndarray:
        return self.error_and_jacobian(state)[1]

    def error_and_jacobian(self, state) -> tuple[np.ndarray, np.ndarray]:
        e, E, _ = self._parts(state)
        J6 = state.jacobian(self.frame)
        J = np.empty_like(J6)
        J[:3] = J6[:3]
        J[3:] = pin.Jlog3(E).T @ J6[3:]
        self._E = E
        return e, J

    def fill_rows(self, A, nb, state, dt, weight_scale=1.0):
        # Task.fill_rows with the six error, rate and weight numbers as Python floats (for
        # six numbers numpy's per-call cost dominates) and Jlog3 evaluated once for the
        # rows and the feed-forward.
        if self.target is None:
            raise ValueError("TcpPoseTask has no target: call set_target(pose) first")
        T = state.pose(self.frame)
        R = T[:3, :3]
        E = R @ self._target_rotation(R).T
        Jl = pin.Jlog3(E)
        J6 = state.jacobian(self.frame)
        px, py, pz = T[:3, 3].tolist()
        tx, ty, tz = self.target[:3, 3].tolist()
        ex, ey, ez = px - tx, py - ty, pz - tz
        ea, eb, ec = pin.log3(E).tolist()
        e = np.array((ex, ey, ez, ea, eb, ec))
        self.last_error = e
        # Far factor (orientation_blend) and the weights.
        z = self.last_far_factor = _far_factor(math.sqrt(ex * ex + ey * ey + ez * ez), *self.orientation_blend)
        w0, w1, w2, w3, w4, w5 = self.weight.tolist()
        fs = self.orientation_far_scale
        if fs != 1.0 and z != 0.0:
            f = _orientation_factor(fs, z)
            w3, w4, w5 = w3 * f, w4 * f, w5 * f
        if weight_scale != 1.0:
            w0, w1, w2, w3, w4, w5 = (w * weight_scale for w in (w0, w1, w2, w3, w4, w5))
        # Wanted rate: -gain e / dt, scaled as a whole under the speed caps, + feed-forward.
        c = -self.gain / dt
        r0, r1, r2, r3, r4, r5 = c * ex, c * ey, c * ez, c * ea, c * eb, c * ec
        s = _rate_scale(r0, r1, r2, r3, r4, r5, self.max_linear_speed, self.max_angular_speed)
        if s < 1.0:
            r0, r1, r2, r3, r4, r5 = r0 * s, r1 * s, r2 * s, r3 * s, r4 * s, r5 * s
        tw = self.target_twist
        ff = None
        if tw is not None:
            f0, f1, f2 = tw[:3].tolist()
            f3, f4, f5 = (Jl @ tw[3:]).tolist()
            ff = (f0, f1, f2, f3, f4, f5)
            r0, r1, r2, r3, r4, r5 = r0 + f0, r1 + f1, r2 + f2, r3 + f3, r4 + f4, r5 + f5
        w = (w0, w1, w2, w3, w4, w5)
        #: (error, weights, feed-forward or None) of the last fill_rows, as floats.
        self.last_terms = (e, w, ff)
        # A = W [J_lin; Jlog3^T J_ang],  nb = -W r.
        if w0 == w1 == w2:
            np.multiply(J6[:3], w0, out=A[:3])
        else:
            np.multiply(J6[:3], ((w0,), (w1,), (w2,)), out=A[:3])
        np.dot(Jl.T, J6[3:], out=A[3:])
        A[3:] *= w3 if w3 == w4 == w5 else np.array(((w3,), (w4,), (w5,)))
        nb[:] = (-w0 * r0, -w1 * r1, -w2 * r2, -w3 * r3, -w4 * r4, -w5 * r5)
        if self.lm_damping:
            a, b_, c_, d_, e_, f_ = w0 * ex, w1 * ey, w2 * ez, w3 * ea, w4 * eb, w5 * ec
            return e, self.lm_damping * (a * a + b_ * b_ + c_ * c_ + d_ * d_ + e_ * e_ + f_ * f_)
        return e, 0.0

    def feedforward(self, state) -> np.ndarray | None:
        if self.target_twist is None:
            return None
        ff = np.empty(6)
        ff[:3] = self.target_twist[:3]
        ff[3:] = pin.Jlog3(self._E) @ self.target_twist[3:]
        return ff

    def target_rate(self, error: np.ndarray, dt: float, feedforward: np.ndarray | None = None) -> np.ndarray:
        r = (-self.gain / dt) * error
        if self.max_linear_speed is not None or self.max_angular_speed is not None:
            s = _rate_scale(*r.tolist(), self.max_linear_speed, self.max_angular_speed)
            if s < 1.0:
                r *= s
        return r if feedforward is None else r + feedforward

    def error_summary(self, error: np.ndarray) -> dict[str, float]:
        a, b, c, d, e, f = error.tolist()
        return {"tcp_position": math.sqrt(a * a + b * b + c * c), "tcp_orientation": math.sqrt(d * d + e * e + f * f)}


class GazeTask(Task):
    """Keep a world point near the optical axis (+z) of a camera frame.

    With ``n`` the unit direction to the point in the camera frame and
    ``theta = atan2(|n_xy|, n_z)`` its angle off the optical axis, the error is the 2-D
    tangent vector ``e = theta * n_xy / |n_xy|`` (about ``n_xy`` near the axis; ``|e|`` is
    the angle in radians, monotone up to 180 degrees, so a point behind the camera is
    brought round rather than pushed away). Jacobian analytic (chain rule through
    ``d = R_c^T (p - o_c)``), checked against finite differences in the tests. A point
    velocity (``set_target(point, velocity)``) adds the feed-forward rate that cancels the
    point's own motion.

    Degenerate cases: a point within ``min_distance`` of the camera centre has no
    direction: error and Jacobian are zero (``degenerate`` is set). Within 1e-3 rad of
    straight behind the camera, the direction ``n_xy / |n_xy|`` is frozen (or +x when
    undefined) and only the angle's own derivative is kept, which rotates the camera
    round towards the point.
    """

    name = "gaze"
    dim = 2
    min_distance = 1e-6

    def __init__(
        self,
        frame: str = "camera_optical",
        weight: float = 0.3,
        gain: float = 0.5,
        lm_damping: float = 0.0,
        max_angular_speed: float | None = None,
    ) -> None:
        super().__init__(weight, gain, lm_damping)
        self.frame = frame
        self.max_angular_speed = None if max_angular_speed is None else _scalar(max_angular_speed, "max_angular_speed")
        self.point: np.ndarray | None = None
        self.velocity: np.ndarray | None = None
        self.degenerate = False
        self._ff_map = np.zeros((2, 3))

    def set_target(self, point: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """World point (m) to look at, and optionally its velocity (m/s, feed-forward)."""
        self.point = _finite(point, (3,), "gaze point")
        self.velocity = None if velocity is None else _finite(velocity, (3,), "gaze point velocity")

    def _chain(self, state):
        """``(e, M, Rc)`` with ``de = M dd`` for a change ``dd`` of the point in camera axes
        (``None`` for M when degenerate)."""
        if self.point is None:
            raise ValueError("GazeTask has no target: call set_target(point) first")
        T = state.pose(self.frame)
        Rc = T[:3, :3]
        dw = self.point - T[:3, 3]
        d = Rc.T @ dw
        r = math.sqrt(float(d @ d))
        if r < self.min_distance:
            self.degenerate = True
            return np.zeros(2), None, Rc, dw
        self.degenerate = False
        n = d / r
        Pn = (np.eye(3) - np.outer(n, n)) / r  # dn = Pn dd
        nx, ny, c = n.tolist()
        s = math.hypot(nx, ny)
        theta = math.atan2(s, c)
        if theta >= math.pi - 1e-3:  # straight behind: freeze the direction, keep d(theta) only
            nhat = np.array([nx, ny]) / s if s > 1e-12 else np.array([1.0, 0.0])
            dtheta = c * (nhat @ Pn[:2]) - s * Pn[2]
            return theta * nhat, np.outer(nhat, dtheta), Rc, dw
        if theta < 1e-4:
            k, dk = 1.0 + theta * theta / 6.0, theta / 3.0
        else:
            k, dk = theta / s, (s - theta * c) / (s * s)
        nxy = n[:2]
        M = k * Pn[:2]
        if s > 1e-12:
            nhat = nxy / s
            dtheta = c * (nhat @ Pn[:2]) - s * Pn[2]
            M = M + np.outer(nxy, dk * dtheta)
        return k * nxy, M, Rc, dw

    def error_and_jacobian(self, state) -> tuple[np.ndarray, np.ndarray]:
        e, M, Rc, dw = self._chain(state)
        if M is None:
            return e, np.zeros((2, state.robot.nu))
        J6 = state.jacobian(self.frame)
        # d(d)/du = -Rc^T (J_lin - [dw]x J_ang)
        Jd = Rc.T @ (_skew(dw) @ J6[3:] - J6[:3])
        self._ff_map = M @ Rc.T  # de = (M Rc^T) dp for a motion dp of the point
        return e, M @ Jd

    def feedforward(self, state) -> np.ndarray | None:
        if self.velocity is None or self.degenerate:
            return None
        return -(self._ff_map @ self.velocity)

    def compute_error(self, state) -> np.ndarray:
        return self.error_and_jacobian(state)[0]

    def compute_jacobian(self, state) -> np.ndarray:
        return self.error_and_jacobian(state)[1]

    def target_rate(self, error: np.ndarray, dt: float, feedforward: np.ndarray | None = None) -> np.ndarray:
        r = (-self.gain / dt) * error
        if self.max_angular_speed is not None:
            n = float(np.linalg.norm(r))
            if n > self.max_angular_speed:
                r *= self.max_angular_speed / n
        return r if feedforward is None else r + feedforward

    def error_summary(self, error: np.ndarray) -> dict[str, float]:
        return {"gaze": _norm(error)}


class BaseCommandTask(Task):
    """Softly follow a commanded base velocity ``(v, omega)``.

    A velocity task: cost ``||W (S u - u_cmd)||^2`` with ``S`` selecting ``(v, omega)``;
    ``compute_jacobian`` returns ``S`` (the body-frame base twist ``(v, omega)`` produced by
    ``u``). ``compute_error(state, u)`` is the residual ``S u - u_cmd`` of a command ``u``
    (``u = 0`` if not given).
    """

    name = "base_command"
    dim = 2

    def __init__(self, weight: float | Sequence[float] = (0.3, 0.15)) -> None:
        super().__init__(weight, gain=1.0, lm_damping=0.0)
        self.command: np.ndarray | None = None

    def set_target(self, command: np.ndarray) -> None:
        """Commanded ``(v, omega)`` (m/s, rad/s)."""
        self.command = _finite(command, (2,), "base command")

    def compute_jacobian(self, state) -> np.ndarray:
        S = np.zeros((2, state.robot.nu))
        S[0, 0] = S[1, 1] = 1.0
        return S

    def error_and_jacobian(self, state):
        return self.compute_error(state), self.compute_jacobian(state)

    def compute_error(self, state, u: np.ndarray | None = None) -> np.ndarray:
        if self.command is None:
            raise ValueError("BaseCommandTask has no target: call set_target((v, omega)) first")
        base = np.zeros(2) if u is None else np.asarray(u, dtype=float)[:2]
        return base - self.command

    def compute_qp_objective(self, state, dt: float) -> tuple[np.ndarray, np.ndarray, float]:
        if self.command is None:
            raise ValueError("BaseCommandTask has no target: call set_target((v, omega)) first")
        w = self.weight
        return w[:, None] * self.compute_jacobian(state), w * self.command, 0.0

    def fill_rows(self, A, nb, state, dt, weight_scale=1.0):
        # A = [diag(w) | 0], nb = -w * command; the zero columns stay as the caller left them.
        if self.command is None:
            raise ValueError("BaseCommandTask has no target: call set_target((v, omega)) first")
        w0, w1 = self.weight.tolist()
        if weight_scale != 1.0:
            w0, w1 = w0 * weight_scale, w1 * weight_scale
        c0, c1 = self.command.tolist()
        A[0, 0], A[1, 1] = w0, w1
        nb[0], nb[1] = -w0 * c0, -w1 * c1
        return np.zeros(2), 0.0


class PostureTask(Task):
    """Arm joints towards a nominal posture: ``e = q_arm - q_nominal``, ``J = [0 | I]``.

    The wanted rate ``-gain * e / dt`` is capped at ``max_speed`` (rad/s, norm over the
    joints): a soft posture task biases the other tasks in proportion to the rate it asks
    for, so a far-off posture is recovered slowly rather than pulled hard.
    """

    name = "posture"

    def __init__(
        self,
        nominal: np.ndarray,
        weight: float | Sequence[float] = 0.03,
        gain: float = 0.02,
        lm_damping: float = 0.0,
        max_speed: float | None = None,
    ) -> None:
        nominal = np.asarray(nominal, dtype=float)
        self.dim = int(nominal.shape[0]) if nominal.ndim == 1 else 0
        super().__init__(weight, gain, lm_damping)
        self.max_speed = None if max_speed is None else _scalar(max_speed, "posture max_speed")
        self._J: np.ndarray | None = None
        self._rows_A = self._rows_key = self._rows_w = None  # fill_rows' constant part
        self._rows_scale = 1.0
        self.set_target(nominal)

    def target_rate(self, error: np.ndarray, dt: float, feedforward: np.ndarray | None = None) -> np.ndarray:
        r = (-self.gain / dt) * error
        if self.max_speed is not None:
            n = _norm(r)
            if n > self.max_speed:
                r *= self.max_speed / n
        return r if feedforward is None else r + feedforward

    def set_target(self, nominal: np.ndarray) -> None:
        """Nominal arm posture (rad, one per arm joint)."""
        self.nominal = _finite(nominal, (self.dim,), "posture nominal")

    def compute_error(self, state) -> np.ndarray:
        q = state.q[state.robot.arm_slice]
        if q.shape != self.nominal.shape:
            raise ValueError(f"posture nominal has {self.nominal.size} joints, the arm has {q.size}")
        return q - self.nominal

    def fill_rows(self, A, nb, state, dt, weight_scale=1.0):
        # A = [0 | diag(w)] (written only when the weights change), nb = -w * rate.
        e = self.compute_error(state)
        w = self.weight  # read-only: a new weight is a new array
        if self._rows_A is not A or self._rows_key is not w or self._rows_scale != weight_scale:
            A.fill(0.0)
            n, m = A.shape
            i = np.arange(n)
            A[i, m - n + i] = w * weight_scale
            self._rows_A, self._rows_key, self._rows_scale, self._rows_w = A, w, weight_scale, -(w * weight_scale)
        c = -self.gain / dt
        if self.max_speed is not None:
            n = -c * math.sqrt(float(e @ e))  # |rate|
            if n > self.max_speed:
                c *= self.max_speed / n
        np.multiply(e, self._rows_w, out=nb)
        nb *= c
        if self.lm_damping:
            we = w * weight_scale * e
            return e, self.lm_damping * float(we @ we)
        return e, 0.0

    def compute_jacobian(self, state) -> np.ndarray:
        nu = state.robot.nu
        J = self._J
        if J is None or J.shape[1] != nu:
            J = np.zeros((self.dim, nu))
            J[:, nu - self.dim :] = np.eye(self.dim)
            self._J = J
        return J


class JointLimitAvoidance:
    """A soft push of the arm joints away from their position limits, inside ``zone`` rad.

    For a joint at distance ``d < zone`` from its nearer limit, ``s = smoothstep(1 - d /
    zone)`` and the cost ``(weight * s)^2 * (qd - speed * s * sign)^2`` is added, ``sign``
    pointing away from that limit (``weight`` per rad/s, ``speed`` rad/s). It has no rows:
    it adds to the diagonal of ``H`` and to ``g`` (:meth:`add_to`), and only for joints in
    the zone, so a step with none there is unchanged bit for bit. The hard position limits
    (:class:`~dynamoma.control.limits.ArmPositionLimit`) stay what stops a joint; this term
    makes the QP unwind a joint that the tasks hold at a limit, through the redundancy
    (the base's yaw and the other joints).
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, zone: float, weight: float, speed: float) -> None:
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        if self.lower.shape != self.upper.shape or not np.all(self.upper > self.lower):
            raise ValueError("JointLimitAvoidance needs lower < upper, one pair per joint")
        for name, v in (("zone", zone), ("weight", weight), ("speed", speed)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"JointLimitAvoidance {name} must be a finite number > 0, got {v!r}")
        if not np.all(self.upper - self.lower > 2.0 * zone):
            raise ValueError(f"JointLimitAvoidance zone {zone} rad must be under half of every joint's range "
                             f"(the narrowest: {float(np.min(self.upper - self.lower)):.3f} rad)")
        self.zone, self.weight, self.speed = float(zone), float(weight), float(speed)
        self._lo_in, self._hi_in = self.lower + self.zone, self.upper - self.zone

    def add_to(self, H_diag: np.ndarray, g: np.ndarray, q_arm: np.ndarray, offset: int) -> bool:
        """Add the term of the joints in the zone to ``H_diag`` and ``g`` (arm joint ``i``
        is variable ``offset + i``); True when a joint was in the zone."""
        low, high = q_arm < self._lo_in, q_arm > self._hi_in
        if not (low.any() or high.any()):
            return False
        d = np.where(low, q_arm - self.lower, self.upper - q_arm)
        x = np.clip(1.0 - d / self.zone, 0.0, 1.0) * (low | high)
        s = x * x * (3.0 - 2.0 * x)
        w2 = (self.weight * s) ** 2
        n = len(q_arm)
        H_diag[offset : offset + n] += w2
        g[offset : offset + n] -= w2 * (self.speed * s * np.where(low, 1.0, -1.0))
        return True
