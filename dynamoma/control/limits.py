"""Hard limits of the whole-body QP, as box bounds ``lower <= u <= upper`` or rows ``G u <= h``.

``u = [v, omega, qd_arm]``. Every limit has a ``name`` (used to report which limits are
active) and one of

* ``bounds(state, dt, previous) -> (lower, upper)`` (``is_box = True``; ``+-inf`` where it
  does not constrain), or
* ``inequalities(state, dt, previous) -> (G, h)`` (``is_box = False``),

where ``previous`` is the last command sent (for acceleration limits). Box limits are
intersected; :class:`ArmPositionLimit` and the velocity limits always leave ``u = 0`` or a
push-back velocity feasible, and an acceleration limit gives way where it conflicts with
them (``yields = True``), so the shipped limits can never make the QP infeasible.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = [
    "Limit",
    "ArmPositionLimit",
    "ArmVelocityLimit",
    "BaseVelocityLimit",
    "WheelSpeedLimit",
    "AccelerationLimit",
    "LinearInequality",
    "intersect_boxes",
]


class Limit:
    """Base class of a limit (see the module docstring)."""

    name = "limit"
    is_box = True
    #: A yielding box limit gives way where it conflicts with the other boxes.
    yields = False
    #: A constant limit does not depend on the state, dt or the previous command: the
    #: controller evaluates it once (call ``controller.refresh_limits()`` after changing it).
    constant = False

    def bounds(self, state, dt: float, previous: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def inequalities(self, state, dt: float, previous: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def row_names(self, n_rows: int) -> list[str]:
        """Names of the ``n_rows`` inequality rows (inequality limits only)."""
        return [f"{self.name}[{i}]" for i in range(n_rows)]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class ArmPositionLimit(Limit):
    """Arm joint position limits, turned into velocity bounds for one step of ``dt``.

    ``gain * (q_min + margin - q) / dt <= qd <= gain * (q_max - margin - q) / dt``, each bound
    clipped to the velocity limit ``+-qd_max`` (pink issue 206): inside the limits the box
    contains 0; at or outside a limit it contains a velocity back inside (at most
    ``qd_max``), so it is never empty and never conflicts with :class:`ArmVelocityLimit`.
    With ``gain <= 1`` a joint inside its limits stays inside after the step.
    """

    name = "arm_position"

    def __init__(self, robot, gain: float = 0.5, margin: float = 0.0, velocity_limit: np.ndarray | None = None) -> None:
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"ArmPositionLimit gain must be in (0, 1], got {gain}")
        if margin < 0 or np.any(robot.arm_upper - robot.arm_lower <= 2 * margin):
            raise ValueError(f"ArmPositionLimit margin {margin} must be >= 0 and leave a range")
        self.gain = float(gain)
        self.lower = robot.arm_lower + margin
        self.upper = robot.arm_upper - margin
        self.vmax = robot.arm_velocity_limit.copy() if velocity_limit is None else np.asarray(velocity_limit, float)
        self._sl = robot.arm_slice
        self._inf = np.full(robot.nu - robot.n_arm, np.inf)

    def bounds(self, state, dt, previous):
        q = state.q[self._sl]
        k = self.gain / dt
        vmax = self.vmax
        lo = np.concatenate([-self._inf, np.minimum(np.maximum(k * (self.lower - q), -vmax), vmax)])
        hi = np.concatenate([self._inf, np.minimum(np.maximum(k * (self.upper - q), -vmax), vmax)])
        return lo, hi


class ArmVelocityLimit(Limit):
    """``|qd_i| <= qd_max_i`` (rad/s)."""

    name = "arm_velocity"
    constant = True

    def __init__(self, robot, velocity_limit: np.ndarray | None = None) -> None:
        v = robot.arm_velocity_limit if velocity_limit is None else np.asarray(velocity_limit, float)
        if v.shape != (robot.n_arm,) or np.any(~np.isfinite(v)) or np.any(v <= 0):
            raise ValueError(f"arm velocity limit must be {robot.n_arm} positive numbers")
        self.lo = np.concatenate([[-np.inf, -np.inf], -v])
        self.hi = np.concatenate([[np.inf, np.inf], v])

    def bounds(self, state, dt, previous):
        return self.lo, self.hi


class BaseVelocityLimit(Limit):
    """``|v| <= v_max`` (m/s), ``|omega| <= omega_max`` (rad/s); zero for a locked base."""

    name = "base_velocity"
    constant = True

    def __init__(self, nu: int, v_max: float, omega_max: float) -> None:
        if not (v_max >= 0 and omega_max >= 0):
            raise ValueError("base velocity limits must be >= 0")
        self.hi = np.full(nu, np.inf)
        self.hi[:2] = v_max, omega_max
        self.lo = -self.hi

    def bounds(self, state, dt, previous):
        return self.lo, self.hi


class WheelSpeedLimit(Limit):
    """``|W [v, omega]| <= wheel_speed_max`` (rad/s): four rows ``G u <= h``.

    ``W`` is the diff-drive's wheel matrix (``DiffDriveParams.wheel_matrix()``): left and
    right wheel speeds are ``(v -+ omega * b / 2) / r``.
    """

    name = "wheel_speed"
    is_box = False
    constant = True

    def __init__(self, nu: int, wheel_matrix: np.ndarray, wheel_speed_max: float) -> None:
        W = np.asarray(wheel_matrix, dtype=float)
        if W.shape != (2, 2) or not wheel_speed_max > 0:
            raise ValueError("WheelSpeedLimit needs a 2x2 wheel matrix and a positive maximum")
        self.G = np.zeros((4, nu))
        self.G[:2, :2] = W
        self.G[2:, :2] = -W
        self.h = np.full(4, float(wheel_speed_max))
        self.W = W

    def inequalities(self, state, dt, previous):
        return self.G, self.h

    def row_names(self, n_rows: int) -> list[str]:
        return [f"{self.name}:{w}:{s}" for s in ("upper", "lower") for w in ("left", "right")]


class AccelerationLimit(Limit):
    """``|u - u_prev| <= a_max * dt`` per variable (base: (m/s^2, rad/s^2), arm: rad/s^2).

    Yields to the other box limits where they conflict (the bound is moved to the nearest
    edge of the other box), so that a position limit always wins.
    """

    name = "acceleration"
    yields = True

    def __init__(self, nu: int, base: Sequence[float] | None, arm: float | None) -> None:
        a = np.full(nu, np.inf)
        if base is not None:
            a[:2] = base
        if arm is not None:
            a[2:] = arm
        if np.any(a <= 0):
            raise ValueError("acceleration limits must be > 0")
        self.a = a

    def bounds(self, state, dt, previous):
        step = self.a * dt
        return previous - step, previous + step


class LinearInequality(Limit):
    """A user constraint ``G u <= h`` (e.g. a keep-out half-space, or a test of infeasibility)."""

    is_box = False

    def __init__(self, G: np.ndarray, h: np.ndarray, name: str = "custom") -> None:
        G = np.atleast_2d(np.asarray(G, dtype=float))
        h = np.atleast_1d(np.asarray(h, dtype=float))
        if G.ndim != 2 or h.shape != (G.shape[0],):
            raise ValueError(f"LinearInequality: G {G.shape} and h {h.shape} do not match")
        if not (np.all(np.isfinite(G)) and np.all(~np.isnan(h))):
            raise ValueError("LinearInequality: G must be finite and h not NaN")
        self.G, self.h, self.name = G, h, str(name)

    def inequalities(self, state, dt, previous):
        if self.G.shape[1] != state.robot.nu:
            raise ValueError(f"LinearInequality {self.name!r}: G has {self.G.shape[1]} columns, nu = {state.robot.nu}")
        return self.G, self.h


def intersect_boxes(
    lower: np.ndarray, upper: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray]], yielding: list[tuple[np.ndarray, np.ndarray]] = ()
) -> tuple[np.ndarray, np.ndarray]:
    """Intersect ``[lower, upper]`` with ``boxes``, then with the ``yielding`` boxes clipped
    into the result (a conflicting yielding bound moves to the nearest edge, so it cannot
    empty the box). Returns new arrays."""
    lo, hi = lower, upper
    for bl, bu in boxes:
        lo = np.maximum(lo, bl)
        hi = np.minimum(hi, bu)
    for yl, yu in yielding:
        nl = np.clip(yl, lo, hi)
        nh = np.clip(yu, lo, hi)
        lo, hi = np.maximum(lo, nl), np.minimum(hi, nh)
    return lo, hi
