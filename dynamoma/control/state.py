"""A kinematic snapshot of the robot at one configuration, shared by every task of a step.

:class:`KinematicState` runs the forward kinematics and joint Jacobians once and caches the
pose and the command-space Jacobian (6 x nu, rows [linear; angular], world axes, columns
``u = [v, omega, qd_arm]``) of the frames it is asked for, so that the tasks of a step
reuse them.

It uses the robot model's own ``update`` / ``pose`` / ``jacobian``; the robot's ``data``
is left as by ``robot.update(q)``.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

__all__ = ["KinematicState"]


class KinematicState:
    """Poses and Jacobians of a robot at configuration ``q`` (see the module docstring).

    ``frames`` are computed eagerly with one forward-kinematics pass; any other frame
    asked for later is computed from ``q`` again (correct even if the robot model was
    updated elsewhere in between, only slower). Returned arrays must not be modified.
    """

    __slots__ = ("robot", "q", "_poses", "_jacs")

    def __init__(self, robot, q: np.ndarray, frames: Iterable[str] = ()) -> None:
        self.robot = robot
        self.q = q = robot.check_q(q)
        self._poses: dict[str, np.ndarray] = {}
        self._jacs: dict[str, np.ndarray] = {}
        if frames:
            robot.update(q)
            for f in frames:
                self._poses[f] = robot.data.oMf[robot.frame_id(f)].homogeneous
                self._jacs[f] = robot.jacobian(f)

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
