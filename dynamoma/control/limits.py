"""Hard limits of the whole-body QP, as box bounds ``lower <= u <= upper`` or rows ``G u <= h``.

``u = [v, omega, qd_arm]``. Every limit has a ``name`` (used to report which limits are
active) and one of

* ``bounds(state, dt, previous) -> (lower, upper)`` (``is_box = True``; ``+-inf`` where it
  does not constrain), or
* ``inequalities(state, dt, previous) -> (G, h)`` (``is_box = False``; a
  :class:`RowLimit`, with a fixed number of rows, writes them in place instead),

where ``previous`` is the last command sent (for acceleration limits). Box limits are
intersected.

Why the shipped limits are compatible: with every arm joint inside its position limits,
``u = 0`` satisfies all of them -- the position, velocity and base boxes contain 0, the
wheel rows hold at ``(v, omega) = 0``, and the floor rows (:class:`FloorClearance`) never
ask a point to rise, only to descend no faster than its clearance allows, so 0 is
feasible for them too. A joint outside its limits makes the box ask for a push-back
velocity on that joint only (never an empty box). The acceleration limit gives way where
it conflicts with the other boxes (``yields = True``). What is left -- acceleration
against the wheel or floor rows, a push-back against the floor rows, user rows -- the
controller handles on a solver failure by relaxing, in this order: the acceleration limit,
then the floor rows; user rows are never relaxed (see
:meth:`~dynamoma.control.WholeBodyController.step`).
"""

from __future__ import annotations

from typing import Sequence

import math

import numpy as np

from dynamoma.kinematics.checks import all_finite

__all__ = [
    "Limit",
    "ArmPositionLimit",
    "ArmVelocityLimit",
    "BaseVelocityLimit",
    "WheelSpeedLimit",
    "AccelerationLimit",
    "LinearInequality",
    "RowLimit",
    "FloorClearance",
    "frame_distance_bound",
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
    ``lower``, ``upper`` and ``vmax`` are read-only arrays: assign new ones to change them.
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
        self.vmax = robot.arm_velocity_limit.copy() if velocity_limit is None else np.array(velocity_limit, dtype=float)
        self._sl = robot.arm_slice
        self._inf = np.full(robot.nu - robot.n_arm, np.inf)
        for a in (self.lower, self.upper, self.vmax):
            a.setflags(write=False)  # replace a limit rather than edit it (cached below)
        self._set_stacked()

    def _set_stacked(self) -> None:
        self._lu = np.stack([self.lower, self.upper])
        self._neg_vmax = -self.vmax
        self._lu_keep = (self.lower, self.upper, self.vmax)

    def arm_bounds(self, q_arm: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` of the arm joint velocities (rad/s) at arm posture ``q_arm``."""
        k = self.gain / dt
        vmax = self.vmax
        lo = np.minimum(np.maximum(k * (self.lower - q_arm), -vmax), vmax)
        hi = np.minimum(np.maximum(k * (self.upper - q_arm), -vmax), vmax)
        return lo, hi

    def stacked_arm_bounds(self, q_arm: np.ndarray, dt: float) -> np.ndarray:
        """:meth:`arm_bounds` as one new ``(2, n_arm)`` array ``[lower; upper]`` (the same
        numbers, in four numpy calls instead of eight)."""
        keep = self._lu_keep
        if keep[0] is not self.lower or keep[1] is not self.upper or keep[2] is not self.vmax:  # one was replaced
            self._set_stacked()
        b = np.subtract(self._lu, q_arm)
        b *= self.gain / dt
        np.maximum(b, self._neg_vmax, out=b)
        np.minimum(b, self.vmax, out=b)
        return b

    def bounds(self, state, dt, previous):
        lo, hi = self.arm_bounds(state.q[self._sl], dt)
        return np.concatenate([-self._inf, lo]), np.concatenate([self._inf, hi])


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
        if not (all_finite(G) and np.all(~np.isnan(h))):
            raise ValueError("LinearInequality: G must be finite and h not NaN")
        self.G, self.h, self.name = G, h, str(name)

    def inequalities(self, state, dt, previous):
        if self.G.shape[1] != state.robot.nu:
            raise ValueError(f"LinearInequality {self.name!r}: G has {self.G.shape[1]} columns, nu = {state.robot.nu}")
        return self.G, self.h


def frame_distance_bound(model, frame_a: int, frame_b: int) -> float:
    """An upper bound (m) on the distance between the origins of two frames of a Pinocchio
    ``model`` over every configuration. Both frames hang below their lowest common joint
    ``c``; the two offsets that leave ``c`` are fixed in ``c``'s frame, so their difference
    is exact; every further offset on the path adds its length, and every prismatic joint
    on it its travel (revolute joints rotate about an axis through their own origin, so
    they add nothing). Exact for two frames on the same joint."""

    def chain(fid: int) -> list[int]:
        j, out = model.frames[fid].parentJoint, []
        while j > 0:
            out.append(j)
            j = model.parents[j]
        out.append(0)
        return out

    def travel(j: int) -> float:
        jm = model.joints[j]
        name = jm.shortname()
        if not (name.startswith("JointModelP") and "Planar" not in name):
            return 0.0
        lo, hi = model.lowerPositionLimit[jm.idx_q], model.upperPositionLimit[jm.idx_q]
        return float(max(abs(lo), abs(hi))) if math.isfinite(lo) and math.isfinite(hi) else math.inf

    ca, cb = chain(frame_a), chain(frame_b)
    common = next(j for j in ca if j in cb)
    side_a, side_b = ca[: ca.index(common)], cb[: cb.index(common)]
    ta = np.asarray(model.frames[frame_a].placement.translation)
    tb = np.asarray(model.frames[frame_b].placement.translation)
    top_a = np.asarray(model.jointPlacements[side_a[-1]].translation) if side_a else ta
    top_b = np.asarray(model.jointPlacements[side_b[-1]].translation) if side_b else tb
    bound = float(np.linalg.norm(top_a - top_b))
    for side, t in ((side_a, ta), (side_b, tb)):
        if side:
            bound += float(np.linalg.norm(t))
            bound += sum(float(np.linalg.norm(model.jointPlacements[j].translation)) for j in side[:-1])
            bound += sum(travel(j) for j in side)
    return bound


class RowLimit(Limit):
    """An inequality limit with a fixed number of rows ``n_rows``, most of them usually
    inactive (``G`` row 0, ``h = +inf``).

    Subclasses implement :meth:`fill_inequalities`, which writes the active rows into
    arrays that the controller hands in already set to 0 and ``+inf``: the controller keeps
    one slot per such limit in its stacked rows, so nothing is allocated or copied per
    limit and step.
    """

    is_box = False
    n_rows = 0

    def fill_inequalities(self, G: np.ndarray, h: np.ndarray, state, dt: float, previous: np.ndarray) -> bool:
        """Write the active rows into ``G`` (``n_rows x nu``, zeros) and ``h`` (``n_rows``,
        ``+inf``), each row ``G[i] u <= h[i]`` on the command ``u = [v (m/s), omega (rad/s),
        qd_arm (rad/s)]``; return whether any row was written (a true value: the rows
        changed this step)."""
        raise NotImplementedError

    def inequalities(self, state, dt, previous):
        G, h = np.zeros((self.n_rows, state.robot.nu)), np.full(self.n_rows, np.inf)
        self.fill_inequalities(G, h, state, dt, previous)
        return G, h


class FloorClearance(RowLimit):
    """Guarded points of the robot stay above the floor: one linearised row per point.

    For a point at height ``z`` (world, m) with vertical Jacobian row ``J_z`` (1 x nu),
    ``-J_z u <= gain * max(z - floor_height - margin, 0) / dt``: in one step of ``dt`` the
    point may close at most the fraction ``gain`` of its clearance above
    ``floor_height + margin``, and a point at or below that height may not descend
    further. The rows never ask for an upward motion, so ``u = 0`` always satisfies them
    (see the module docstring); tasks bring a point back up.

    Rows of points more than ``activation`` (m) above ``floor_height + margin`` are left
    out (``G`` row 0, ``h = inf``): such a row could bind only at a descent faster than
    ``gain * activation / dt`` (3.75 m/s with the defaults), beyond what the speed-capped
    tasks ask for. A frame is not even looked at while the ``reference`` frame (the tcp,
    whose pose the step has already) is higher above that height than the frame's
    :func:`frame_distance_bound` from it plus ``activation``.
    """

    name = "floor"

    def __init__(
        self,
        robot,
        frames,
        margin: float = 0.05,
        gain: float = 0.5,
        floor_height: float = 0.0,
        activation: float = 0.15,
        reference: str | None = None,
    ) -> None:
        frames = tuple(frames)
        if not frames:
            raise ValueError("FloorClearance needs at least one frame")
        for f in frames:
            robot.frame_id(f)  # unknown names raise with close matches
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"FloorClearance gain must be in (0, 1], got {gain}")
        if not (math.isfinite(margin) and margin >= 0 and math.isfinite(activation) and activation >= 0):
            raise ValueError("FloorClearance margin and activation must be finite and >= 0")
        if not math.isfinite(floor_height):
            raise ValueError("FloorClearance floor_height must be finite")
        self.frames = frames
        self.margin, self.gain, self.floor_height, self.activation = float(margin), float(gain), float(floor_height), float(activation)
        self.reference = reference or robot.frames.tcp
        ref = robot.frame_id(self.reference)
        #: Upper bounds (m) on each guarded frame's distance from the reference frame.
        self.reach = tuple(frame_distance_bound(robot.model, ref, robot.frame_id(f)) for f in frames)
        self._by_reach = sorted(zip(range(len(frames)), frames, self.reach), key=lambda t: -t[2])
        self.n_rows = len(frames)
        self._names = [f"{self.name}:{f}" for f in frames]

    @classmethod
    def default_frames(cls, robot) -> tuple[str, ...]:
        """tcp, camera and flange frames, the links moved by the arm joints after the first
        two (forearm and wrist links of a UR arm) and the gripper's finger links."""
        model = robot.model
        names = [robot.frames.tcp, robot.frames.camera, robot.frames.flange]
        for jn in list(robot.arm_joints[2:]) + list(robot.gripper_joints):
            jid = model.getJointId(jn)
            body = next((f.name for f in model.frames if f.parentJoint == jid and f.type == pin_body()), None)
            if body is not None:
                names.append(body)
        out: list[str] = []
        for n in names:
            if n not in out and model.existFrame(n):
                out.append(n)
        return tuple(out)

    def clearance_floor(self) -> float:
        """Height (m, world) the guarded points are kept above: floor height + margin."""
        return self.floor_height + self.margin

    def fill_inequalities(self, G, h, state, dt, previous):
        z0 = self.floor_height + self.margin
        act = self.activation
        far = float(state.pose(self.reference)[2, 3]) - z0 - act
        wrote = False
        for i, f, reach in self._by_reach:
            if reach < far:
                break  # this one and the rest (closer to the reference) are high enough
            c = float(state.translation(f)[2]) - z0
            if c > act:
                continue
            np.negative(state.jacobian(f)[2], out=G[i])
            h[i] = self.gain / dt * c if c > 0.0 else 0.0
            wrote = True
        return wrote

    def row_names(self, n_rows: int) -> list[str]:
        return list(self._names)


def pin_body():
    import pinocchio as pin

    return pin.FrameType.BODY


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
