"""Robot model, forward kinematics, Jacobians and rotation helpers (no simulator imports).

``rotations`` is pure numpy; ``RobotModel`` (Pinocchio) is imported on first use so that
``dynamoma.kinematics.rotations`` stays light.
"""

from dynamoma.kinematics import rotations

__all__ = ["rotations", "RobotModel", "DiffDriveParams", "CameraIntrinsics", "RobotFrames"]


def __getattr__(name: str):
    if name in ("RobotModel", "DiffDriveParams", "CameraIntrinsics", "RobotFrames", "SHIPPED_ROBOT"):
        from dynamoma.kinematics import robot

        return getattr(robot, name)
    raise AttributeError(f"module 'dynamoma.kinematics' has no attribute {name!r}")
