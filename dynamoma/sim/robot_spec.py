"""Turn the robot's URDF (the one description Pinocchio also loads) into a MuJoCo model.

MuJoCo parses the URDF itself; we then add what a URDF cannot hold: the planar base joints
(``base_x``, ``base_y``, ``base_yaw``, in that order so that the body pose is
``translate(x, y) * Rz(theta)`` exactly as Pinocchio's planar joint), the wrist camera,
actuators, and a site at every frame with a role so tests and metrics can read them.
"""

from __future__ import annotations

import math

import re
from dataclasses import dataclass

import mujoco
import numpy as np

from dynamoma.kinematics.robot import RobotModel, resolve_package_uri

__all__ = ["ActuatorGains", "robot_spec", "BASE_JOINTS", "CAMERA_NAME"]

#: MuJoCo joints that carry the base's SE(2) state, in ``q`` order.
BASE_JOINTS = ("base_x", "base_y", "base_yaw")
#: Name of the MuJoCo camera attached to the robot's camera frame.
CAMERA_NAME = "wrist_camera"

# MuJoCo cameras look along -z with y up; the OpenCV optical frame looks along +z with y
# down: the two differ by a rotation of pi about x.
_OPTICAL_TO_MUJOCO_CAM = np.array([0.0, 1.0, 0.0, 0.0])  # wxyz


@dataclass(frozen=True)
class ActuatorGains:
    """Servo gains of the simulated arm and gripper (N m/rad, N m s/rad, N/m, N s/m, N, kg).

    Each finger is a position servo whose force saturates at ``gripper_force``: stiff
    enough (``gripper_kp``) to reach that force 6 mm past the contact, so that it squeezes
    thin and wide objects alike with the set force, as a real parallel gripper does
    (a Robotiq 2F-85 grips with 20-235 N). ``gripper_armature`` is the reflected inertia of
    each finger's drive. ``max_following_error`` (rad): how far an arm joint's servo
    target may run ahead of the measured joint (the drive's following-error bound).
    """

    arm_kp: float = 3000.0
    arm_kv: float = 150.0
    gripper_kp: float = 10000.0
    gripper_kv: float = 100.0
    gripper_force: float = 60.0  # N per finger
    gripper_armature: float = 0.1
    max_following_error: float = 0.1

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"ActuatorGains.{name} must be a positive finite number, got {value!r}")


def _urdf_for_mujoco(robot: RobotModel) -> str:
    """URDF text with every mesh URI made absolute (a missing mesh is named in the error)."""
    path = robot.urdf_path
    try:
        text = path.read_text()
    except OSError as exc:
        raise FileNotFoundError(f"cannot read robot description {path}: {exc}") from exc

    def absolute(match: re.Match) -> str:
        uri = match.group(1)
        if not (uri.startswith("package://") or uri.startswith("/") or uri.startswith("file://")):
            uri = str((path.parent / uri).resolve())
        return f'filename="{resolve_package_uri(uri, robot.package_dirs)}"'

    text = re.sub(r'filename="([^"]+)"', absolute, text)
    options = (
        '<mujoco><compiler strippath="false" fusestatic="false" discardvisual="false" '
        'balanceinertia="true" angle="radian"/></mujoco>'
    )
    text, n = re.subn(r"(<robot\b[^>]*>)", r"\1" + options, text, count=1)
    if n != 1:
        raise ValueError(f"{path}: no <robot> element")
    return text


def robot_spec(robot: RobotModel, gains: ActuatorGains = ActuatorGains()) -> mujoco.MjSpec:
    """A MuJoCo spec of ``robot``, built from its URDF, with base joints, camera and actuators.

    Actuators (in this order): position servos on each arm joint, and one force-limited
    position servo per finger joint whose control is the finger's share of the gripper
    opening (m). The base joints have no actuator: the simulator drives them as an ideal
    no-slip differential drive (see ``dynamoma.sim.world``).
    """
    try:
        spec = mujoco.MjSpec.from_string(_urdf_for_mujoco(robot))
    except ValueError as exc:
        raise ValueError(f"MuJoCo cannot load {robot.urdf_path}: {exc}") from exc
    base = spec.body(robot.frames.base)
    if base is None:
        raise ValueError(f"{robot.urdf_path.name}: base link {robot.frames.base!r} not found")
    # Insert the planar joints in front of any joint the URDF could have put there.
    for name, jtype, axis in (
        (BASE_JOINTS[0], mujoco.mjtJoint.mjJNT_SLIDE, [1, 0, 0]),
        (BASE_JOINTS[1], mujoco.mjtJoint.mjJNT_SLIDE, [0, 1, 0]),
        (BASE_JOINTS[2], mujoco.mjtJoint.mjJNT_HINGE, [0, 0, 1]),
    ):
        base.add_joint(name=name, type=jtype, axis=axis, damping=0.0)

    cam_body = spec.body(robot.frames.camera)
    cam = robot.camera
    cam_body.add_camera(
        name=CAMERA_NAME,
        quat=_OPTICAL_TO_MUJOCO_CAM,
        fovy=cam.fovy_deg,
        resolution=[cam.width, cam.height],
    )
    for role, frame in vars(robot.frames).items():
        spec.body(frame).add_site(name=f"site_{role}", size=[0.005, 0, 0], rgba=[1, 0, 0, 0.5], group=5)

    for name, lo, hi in zip(robot.arm_joints, robot.arm_lower, robot.arm_upper):
        _position_actuator(spec, name, gains.arm_kp, gains.arm_kv, lo, hi)
    finger_max = robot.gripper_max / max(len(robot.gripper_joints), 1)
    for name in robot.gripper_joints:
        spec.joint(name).armature = gains.gripper_armature
        _position_actuator(spec, name, gains.gripper_kp, gains.gripper_kv, 0.0, finger_max,
                           forcelimited=True, forcerange=[-gains.gripper_force, gains.gripper_force])
    return spec


def _position_actuator(spec: mujoco.MjSpec, joint: str, kp: float, kv: float, lo: float, hi: float, **extra) -> None:
    """A PD position servo ``act_<joint>`` on ``joint``: force ``kp (ctrl - q) - kv qdot``,
    the control clipped to ``[lo, hi]``."""
    spec.add_actuator(
        name=f"act_{joint}",
        target=joint,
        trntype=mujoco.mjtTrn.mjTRN_JOINT,
        gaintype=mujoco.mjtGain.mjGAIN_FIXED,
        biastype=mujoco.mjtBias.mjBIAS_AFFINE,
        gainprm=[kp] + [0] * 9,
        biasprm=[0, -kp, -kv] + [0] * 7,
        ctrllimited=True,
        ctrlrange=[lo, hi],
        **extra,
    )


def set_configuration(robot: RobotModel, model: mujoco.MjModel, data: mujoco.MjData, q: np.ndarray) -> None:
    """Write the ``dynamoma`` configuration ``q`` into MuJoCo's ``qpos`` (no forward call)."""
    q = robot.check_q(q)
    names = list(BASE_JOINTS) + list(robot.arm_joints)
    for name, value in zip(names, q[: 3 + robot.n_arm]):
        data.qpos[model.joint(name).qposadr[0]] = value
    for name in robot.gripper_joints:
        data.qpos[model.joint(name).qposadr[0]] = q[-1] / len(robot.gripper_joints)


def get_configuration(robot: RobotModel, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Read the ``dynamoma`` configuration ``q`` from MuJoCo's ``qpos``."""
    names = list(BASE_JOINTS) + list(robot.arm_joints)
    q = np.empty(robot.nq)
    for i, name in enumerate(names):
        q[i] = data.qpos[model.joint(name).qposadr[0]]
    q[-1] = sum(data.qpos[model.joint(n).qposadr[0]] for n in robot.gripper_joints)
    return q
