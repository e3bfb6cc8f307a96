"""A kinematic snapshot of the robot at one configuration, shared by every task of a step.

:class:`KinematicState` runs the forward kinematics and joint Jacobians once and caches the
pose and the command-space Jacobian (6 x nu, rows [linear; angular], world axes, columns
``u = [v, omega, qd_arm]``) of the frames it is asked for, so that the tasks of a step
reuse them.

Built as ``KinematicState(robot, q, frames)`` it validates ``q`` and uses the robot
model's own ``update`` / ``pose`` / ``jacobian``. The controller builds it with
:meth:`KinematicState.from_checked` instead: ``q`` already validated, and Pinocchio called
directly through a :class:`PinocchioLayout` (preallocated configuration buffer, frame ids
and Jacobian columns looked up once), with the same Pinocchio functions and therefore the
same numbers. Either way the robot's ``data`` is left as by ``robot.update(q)``.
"""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np
import pinocchio as pin

__all__ = ["KinematicState", "PinocchioLayout"]

_LWA = pin.LOCAL_WORLD_ALIGNED


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` as a slice when its entries are consecutive, else ``idx`` itself."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class PinocchioLayout:
    """Where ``q = [x, y, theta, arm..., gripper]`` and ``u = [v, omega, arm...]`` sit in the
    Pinocchio model of a :class:`~dynamoma.kinematics.robot.RobotModel`, worked out once
    from its public description (joint names, ``drive_map``).

    :meth:`update` writes ``q`` into a preallocated Pinocchio configuration
    ``[x, y, cos theta, sin theta, arm..., fingers]`` (the gripper opening split evenly
    over the finger joints) and runs ``computeJointJacobians`` + ``updateFramePlacements``
    on ``robot.data``, as ``RobotModel.update`` does.
    """

    def __init__(self, robot) -> None:
        model = robot.model
        self.robot, self.model, self.data = robot, model, robot.data
        self.arm_iq = np.array([model.joints[model.getJointId(n)].idx_q for n in robot.arm_joints], dtype=np.int64)
        self.grip_iq = np.array([model.joints[model.getJointId(n)].idx_q for n in robot.gripper_joints], dtype=np.int64)
        self.n_grip = len(self.grip_iq)
        self.u_columns = np.asarray(robot.drive_map().argmax(axis=0), dtype=np.int64)
        self.qpin = pin.neutral(model)
        self._arm = slice(3, 3 + robot.n_arm)
        self._fid: dict[str, int] = {}
        self._fids: dict[tuple[str, ...], tuple[tuple[str, int], ...]] = {}
        # Slices where the joints' configuration entries are contiguous (the usual case).
        self._arm_dst = _as_slice(self.arm_iq)
        self._grip_dst = _as_slice(self.grip_iq)

    def frame_id(self, frame: str) -> int:
        fid = self._fid.get(frame)
        if fid is None:
            fid = self._fid[frame] = self.robot.frame_id(frame)  # raises with close names
        return fid

    def frame_ids(self, frames: Iterable[str]) -> tuple[tuple[str, int], ...]:
        """``(name, id)`` of each frame (looked up once per tuple of names)."""
        key = frames if isinstance(frames, tuple) else tuple(frames)
        ids = self._fids.get(key)
        if ids is None:
            ids = self._fids[key] = tuple((f, self.frame_id(f)) for f in key)
        return ids

    def update(self, q: np.ndarray) -> None:
        """Forward kinematics and joint Jacobians at the (validated) configuration ``q``."""
        qp = self.qpin
        x, y, th = q[:3].tolist()
        qp[:4] = (x, y, math.cos(th), math.sin(th))
        qp[self._arm_dst] = q[self._arm]
        if self.n_grip:
            qp[self._grip_dst] = q[-1] / self.n_grip
        pin.computeJointJacobians(self.model, self.data, qp)
        pin.updateFramePlacements(self.model, self.data)

    def pose(self, fid: int) -> np.ndarray:
        """4x4 world pose of frame ``fid`` from the last :meth:`update`."""
        # updateFramePlacement returns the placement it recomputes (the same numbers as
        # data.oMf[fid], at less cost than indexing oMf).
        return pin.updateFramePlacement(self.model, self.data, fid).homogeneous

    def translation(self, fid: int) -> np.ndarray:
        """World position (m) of frame ``fid`` from the last :meth:`update`."""
        return pin.updateFramePlacement(self.model, self.data, fid).translation

    def jacobian(self, fid: int) -> np.ndarray:
        """6 x nu command-space Jacobian of frame ``fid`` (world axes) from the last update."""
        return pin.getFrameJacobian(self.model, self.data, fid, _LWA).take(self.u_columns, axis=1)


class KinematicState:
    """Poses and Jacobians of a robot at configuration ``q`` (see the module docstring).

    ``frames`` are computed eagerly with one forward-kinematics pass; any other frame
    asked for later is computed from ``q`` again (correct even if the robot model was
    updated elsewhere in between, only slower) -- except in a state made by
    :meth:`from_checked`, which reads the robot's current kinematics (valid until the
    robot model is updated at another configuration). Returned arrays must not be
    modified.
    """

    __slots__ = ("robot", "q", "_poses", "_jacs", "_layout")

    def __init__(self, robot, q: np.ndarray, frames: Iterable[str] = ()) -> None:
        self.robot = robot
        self.q = q = robot.check_q(q)
        self._poses: dict[str, np.ndarray] = {}
        self._jacs: dict[str, np.ndarray] = {}
        self._layout = None
        if frames:
            robot.update(q)
            for f in frames:
                self._poses[f] = robot.data.oMf[robot.frame_id(f)].homogeneous
                self._jacs[f] = robot.jacobian(f)

    @classmethod
    def from_checked(cls, layout: PinocchioLayout, q: np.ndarray, frames: Iterable[str] = ()) -> "KinematicState":
        """The state at an already validated ``q`` (float array of shape ``(nq,)``, finite),
        computed through ``layout``; ``frames`` are cached at once."""
        self = cls.__new__(cls)
        self.robot, self.q, self._layout = layout.robot, q, layout
        layout.update(q)
        poses, jacs = {}, {}
        for f, fid in layout.frame_ids(frames):
            poses[f] = layout.pose(fid)
            jacs[f] = layout.jacobian(fid)
        self._poses, self._jacs = poses, jacs
        return self

    @property
    def base_pose(self) -> tuple[float, float, float]:
        """Planar base pose ``(x, y, theta)``."""
        return float(self.q[0]), float(self.q[1]), float(self.q[2])

    @property
    def arm(self) -> np.ndarray:
        """Arm joint positions (rad)."""
        return self.q[self.robot.arm_slice]

    def _compute(self, frame: str) -> None:
        # Without a layout the robot model is updated at q again, so pose and Jacobian
        # are read together.
        self._poses[frame] = self.robot.pose(frame, self.q)
        self._jacs[frame] = self.robot.jacobian(frame)

    def pose(self, frame: str) -> np.ndarray:
        """4x4 world pose of ``frame``."""
        T = self._poses.get(frame)
        if T is None:
            lay = self._layout
            if lay is None:
                self._compute(frame)
                return self._poses[frame]
            T = self._poses[frame] = lay.pose(lay.frame_id(frame))  # the Jacobian only if asked for
        return T

    def translation(self, frame: str) -> np.ndarray:
        """World position (m) of ``frame``'s origin (no Jacobian computed for it)."""
        T = self._poses.get(frame)
        if T is not None:
            return T[:3, 3]
        lay = self._layout
        if lay is None:
            return self.pose(frame)[:3, 3]
        return lay.translation(lay.frame_id(frame))

    def translations(self, frames: tuple[str, ...]) -> np.ndarray:
        """World positions (m) of the frames' origins, ``len(frames) x 3`` (no Jacobians)."""
        lay = self._layout
        if lay is None:
            return np.array([self.translation(f) for f in frames])
        model, data, update = lay.model, lay.data, pin.updateFramePlacement
        return np.array([update(model, data, fid).translation for _, fid in lay.frame_ids(frames)])

    def jacobian(self, frame: str) -> np.ndarray:
        """6 x nu Jacobian of ``frame`` w.r.t. ``u = [v, omega, arm]``: rows [linear; angular],
        world axes."""
        J = self._jacs.get(frame)
        if J is None:
            lay = self._layout
            if lay is None:
                self._compute(frame)
                return self._jacs[frame]
            J = self._jacs[frame] = lay.jacobian(lay.frame_id(frame))  # the pose only if asked for
        return J
