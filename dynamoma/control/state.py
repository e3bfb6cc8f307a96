"""A kinematic snapshot of the robot at one configuration, shared by every task of a step.

:class:`KinematicState` runs the forward kinematics and joint Jacobians once and caches the
pose and the command-space Jacobian (6 x nu, rows [linear; angular], world axes, columns
``u = [v, omega, qd_arm]``) of the frames it is asked for, so that the tasks of a step
reuse them.

It calls Pinocchio directly, with the configuration layout of
:meth:`RobotModel.to_pinocchio` and the column selection of :meth:`RobotModel.drive_map`
(both read from the model once, see :func:`_layout`): the same numbers as
``robot.update(q)`` / ``robot.pose`` / ``robot.jacobian`` (the tests check it), without
their per-call checks, which cost more than the kinematics on this 8-variable problem.
The robot's ``data`` is updated as by ``robot.update(q)``.
"""

from __future__ import annotations

import math
import weakref
from typing import Iterable

import numpy as np
import pinocchio as pin

__all__ = ["KinematicState"]


class _Layout:
    __slots__ = ("neutral", "arm_iq", "grip_iq", "grip_n", "cols", "n_arm")

    def __init__(self, robot) -> None:
        model = robot.model
        self.neutral = pin.neutral(model)
        self.arm_iq = np.array([model.joints[model.getJointId(j)].idx_q for j in robot.arm_joints], dtype=np.int64)
        self.grip_iq = np.array([model.joints[model.getJointId(j)].idx_q for j in robot.gripper_joints], dtype=np.int64)
        self.grip_n = len(robot.gripper_joints)
        # Column k of the drive map S (nv x nu) has a single 1: the tangent index of u_k.
        S = robot.drive_map()
        if not np.all(np.count_nonzero(S, axis=0) == 1):
            raise ValueError("KinematicState needs a drive map with one tangent index per command")
        self.cols = np.argmax(S != 0, axis=0).astype(np.int64)
        self.n_arm = robot.n_arm


_LAYOUTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _layout(robot) -> _Layout:
    try:
        return _LAYOUTS[robot]
    except KeyError:
        lay = _LAYOUTS[robot] = _Layout(robot)
        return lay


class KinematicState:
    """Poses and Jacobians of a robot at configuration ``q`` (see the module docstring).

    ``frames`` are computed eagerly with one forward-kinematics pass; any other frame
    asked for later is computed from ``q`` again (correct even if the robot model was
    updated elsewhere in between, only slower). Returned arrays must not be modified.
    """

    __slots__ = ("robot", "q", "_poses", "_jacs")

    def __init__(self, robot, q: np.ndarray, frames: Iterable[str] = ()) -> None:
        self.robot = robot
        q = np.asarray(q, dtype=float)
        if q.shape != (robot.nq,) or not np.isfinite(q).all():
            q = robot.check_q(q)  # raises ValueError with the details
        self.q = q
        self._poses: dict[str, np.ndarray] = {}
        self._jacs: dict[str, np.ndarray] = {}
        if frames:
            lay = _layout(robot)
            qp = lay.neutral.copy()
            qp[0], qp[1], qp[2], qp[3] = q[0], q[1], math.cos(q[2]), math.sin(q[2])
            qp[lay.arm_iq] = q[3 : 3 + lay.n_arm]
            if lay.grip_n:
                qp[lay.grip_iq] = q[-1] / lay.grip_n
            model, data = robot.model, robot.data
            pin.computeJointJacobians(model, data, qp)
            pin.updateFramePlacements(model, data)
            for f in frames:
                fid = robot.frame_id(f)
                self._poses[f] = data.oMf[fid].homogeneous
                self._jacs[f] = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED).take(lay.cols, axis=1)

    @property
    def base_pose(self) -> tuple[float, float, float]:
        """Planar base pose ``(x, y, theta)``."""
        return float(self.q[0]), float(self.q[1]), float(self.q[2])

    @property
    def arm(self) -> np.ndarray:
        """Arm joint positions (rad)."""
        return self.q[self.robot.arm_slice]

    def pose(self, frame: str) -> np.ndarray:
        """4x4 world pose of ``frame``."""
        T = self._poses.get(frame)
        if T is None:
            T = self._poses[frame] = self.robot.pose(frame, self.q)
            self._jacs[frame] = self.robot.jacobian(frame)
        return T

    def jacobian(self, frame: str) -> np.ndarray:
        """6 x nu Jacobian of ``frame`` w.r.t. ``u = [v, omega, arm]``: rows [linear; angular],
        world axes."""
        J = self._jacs.get(frame)
        if J is None:
            self.pose(frame)
            J = self._jacs[frame]
        return J
