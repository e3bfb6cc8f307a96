"""The closest placo (Rhoban/placo) equivalent of our controller, for tests and benchmarks.

placo is *not* a dependency of the controller: this module imports it lazily and is used by
``tests/control/test_placo_agreement.py`` and ``dynamoma bench-qp`` only.

What placo can express for our base: its ``RobotWrapper`` gives the URDF a 6-DoF floating
base; a ``WheelTask`` (hard) on a *revolute* wheel joint makes the wheel roll without
slipping on the floor (contact point fixed, wheel upright). Our URDF's wheels are fixed
joints, so :func:`placo_urdf` writes a copy with the two driven wheels as continuous joints
and without meshes. The two wheel tasks fix height, roll and lateral slip (the right wheel
is declared an omniwheel: both wheels' lateral no-slip rows are the same row for one axle,
and placo's QP needs full-rank equalities). The pitch about the axle is still free (placo
has no caster model), so a hard ``OrientationTask`` on the base, masked to its local y axis
and re-targeted to the base's own yaw every step, blocks it. (An ``AxisAlignTask`` there
returns NaN when already aligned; constraining the roll as well makes the equalities
rank-deficient.) The result moves like a differential drive, through a QP over 6 + 2 +
n_arm variables with equality constraints, where ours has 2 + n_arm variables and the
no-slip condition by construction. The wheel joints get the base's wheel-speed limit as
their velocity limit (placo's ``enable_velocity_limits``); placo has no direct limit on the
base's ``v`` or ``omega``.
"""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

__all__ = ["placo_urdf", "PlacoController"]


def placo_urdf(
    urdf_path: str | Path,
    out_dir: str | Path | None = None,
    wheels: tuple[str, str] = ("left_wheel_mount", "right_wheel_mount"),
    wheel_speed_max: float = 100.0,
) -> Path:
    """Copy of ``urdf_path`` for placo: no visual/collision elements; the joints ``wheels``
    turned into continuous joints about their z axis, with velocity limit
    ``wheel_speed_max`` (rad/s). Returns the new file's path."""
    tree = ET.parse(str(urdf_path))
    root = tree.getroot()
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    found = set()
    for joint in root.findall("joint"):
        if joint.get("name") in wheels:
            joint.set("type", "continuous")
            if joint.find("axis") is None:
                ET.SubElement(joint, "axis", {"xyz": "0 0 1"})
            if joint.find("limit") is None:
                ET.SubElement(joint, "limit", {"effort": "100", "velocity": repr(float(wheel_speed_max))})
            found.add(joint.get("name"))
    missing = set(wheels) - found
    if missing:
        raise ValueError(f"{urdf_path}: wheel joints {sorted(missing)} not found")
    out = Path(out_dir or tempfile.mkdtemp(prefix="dynamoma_placo_")) / "robot_placo.urdf"
    tree.write(str(out))
    return out


class PlacoController:
    """placo ``KinematicsSolver`` set up like our controller (see the module docstring).

    ``mode="wheels"``: floating base + two hard wheel tasks + hard no-pitch base.
    ``mode="fixed"``: base masked (arm-only problem).
    The tcp task is a soft ``FrameTask`` with our position/orientation weights; the
    regularisation is placo's ``add_regularization_task``.
    """

    def __init__(
        self,
        robot,
        mode: str = "wheels",
        dt: float = 0.02,
        position_weight: float = 1.0,
        orientation_weight: float = 0.5,
        regularization: float = 1e-5,
        velocity_limits: bool = True,
        joint_limits: bool = True,
        out_dir: str | Path | None = None,
    ) -> None:
        import placo

        if mode not in ("wheels", "fixed"):
            raise ValueError(f"unknown placo mode {mode!r}; use 'wheels' or 'fixed'")
        self.robot = robot
        self.mode = mode
        self.urdf = placo_urdf(robot.urdf_path, out_dir, wheel_speed_max=robot.base.wheel_speed_max)
        flags = placo.Flags.ignore_collisions
        self.pr = placo.RobotWrapper(str(self.urdf), flags)
        self.solver = placo.KinematicsSolver(self.pr)
        self.solver.dt = dt
        self.solver.enable_velocity_limits(velocity_limits)
        self.solver.enable_joint_limits(joint_limits)
        for j in robot.gripper_joints:
            self.solver.mask_dof(j)
        if mode == "fixed":
            self.solver.mask_fbase(True)
            self.wheel_tasks = []
            for j in ("left_wheel_mount", "right_wheel_mount"):
                self.solver.mask_dof(j)
        else:
            self.solver.mask_fbase(False)
            self.wheel_tasks = []
            # Both wheels' no-lateral-slip rows are the same row (one axle): the right
            # wheel is declared an omniwheel so that the hard equalities keep full rank.
            for j, omni in (("left_wheel_mount", False), ("right_wheel_mount", True)):
                wt = self.solver.add_wheel_task(j, robot.base.wheel_radius, omni)
                wt.configure(j, "hard", 1.0)
                self.wheel_tasks.append(wt)
            # Pitch about the axle is the one motion the wheels leave free: block it (hard).
            up = self.solver.add_orientation_task(robot.frames.base, np.eye(3))
            up.configure("base_no_pitch", "hard", 1.0)
            up.mask.set_axises("y", "local")
            self.no_pitch = up
        self.frame_task = self.solver.add_frame_task(robot.frames.tcp, np.eye(4))
        # placo weighs a soft task's squared error by `weight`: ours by weight^2.
        self.frame_task.configure("tcp", "soft", position_weight**2, orientation_weight**2)
        self.reg = self.solver.add_regularization_task(regularization)
        self.arm_joints = list(robot.arm_joints)

    def set_configuration(self, q: np.ndarray) -> None:
        """Put placo's robot at our configuration ``q`` (base on the floor)."""
        q = self.robot.check_q(q)
        c, s = np.cos(q[2]), np.sin(q[2])
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:2, 3] = q[:2]
        self.pr.set_T_world_fbase(T)
        for name, val in zip(self.arm_joints, q[self.robot.arm_slice]):
            self.pr.set_joint(name, float(val))
        half = 0.5 * q[-1] / max(len(self.robot.gripper_joints), 1)
        for j in self.robot.gripper_joints:
            self.pr.set_joint(j, float(half))
        self.pr.update_kinematics()
        for wt in self.wheel_tasks:
            # The floor under the wheel: z = 0 in the world.
            wt.T_world_surface = np.eye(4)

    def configuration(self) -> np.ndarray:
        """Our ``q`` of placo's current state (base yaw from its rotation)."""
        T = self.pr.get_T_world_fbase()
        q = self.robot.neutral()
        q[0], q[1] = T[0, 3], T[1, 3]
        q[2] = np.arctan2(T[1, 0], T[0, 0])
        q[self.robot.arm_slice] = [self.pr.get_joint(j) for j in self.arm_joints]
        return q

    def base_pose(self) -> np.ndarray:
        return self.pr.get_T_world_fbase()

    def step(self, target: np.ndarray, integrate: bool = True) -> np.ndarray:
        """One placo step towards the 4x4 ``target``; returns the delta ``dq`` (placo's
        tangent: floating base 6, then the joints in placo's order)."""
        self.frame_task.T_world_frame = target
        self.pr.update_kinematics()
        self._level_target()
        return self.solver.solve(integrate)

    def _level_target(self) -> None:
        # The no-pitch task's target: the base's own yaw, level (its error is then only
        # pitch; a fixed target would put the SO(3) log near its cut locus after a half turn).
        if self.mode == "wheels":
            R = self.pr.get_T_world_fbase()[:3, :3]
            yaw = np.arctan2(R[1, 0], R[0, 0])
            c, s = np.cos(yaw), np.sin(yaw)
            self.no_pitch.R_world_frame = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
