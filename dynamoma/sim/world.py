"""The simulated world: robot + one object in MuJoCo, stepped at the control rate.

Actuation, per control step of ``dt`` seconds split into physics sub-steps:

* base: an ideal differential drive. The planar joints are set kinematically from the
  command ``(v, omega)`` by exact unicycle integration, so the base never slips sideways
  (the controller already keeps ``v``, ``omega`` and wheel speeds within limits);
* arm: position servos (with gravity compensation of the links) tracking the integral of
  the commanded joint velocities, clipped to the joint limits and to
  ``ActuatorGains.max_following_error`` of the measured joints (a drive's following-error
  bound: a blocked joint does not wind its target up);
* gripper: one force-limited position servo per finger (saturating at the set force a few
  mm past the contact, see :class:`ActuatorGains`); the commanded opening is approached at
  most at ``HandConfig.gripper_speed`` (m/s), as a real gripper closes. Pad contacts are
  set by :class:`HandConfig` (friction, stiffness, elliptic friction cones).

The object is a free body held by a *hand*: a mocap body that follows the
:class:`ObjectMotion` and a stiff but compliant weld between the two (time constant
``HandConfig.hold_timeconst``; the object lags the motion by about ``2 * timeconst * speed``,
0.6 cm at 0.6 m/s). The hand lets go on a *stable grip* only: both fingers squeezing the
object toward each other with at least ``grip_force`` N each for ``grip_time`` s without a
break, the gripper within its stroke (an object pushed against a fingertip or the back of
a finger, or forced between open fingers past their stops, is no grip). From then on
the object moves under physics and contacts alone; a gripper that bumps the object before
that is resisted by the hand, as a person holding it would. :meth:`World.release_object`
lets go by hand (tests, scripted drops).

What a viewer sees of the hand is a separate, visual-only body (:data:`HAND_SHAPE_BODY`):
an open palm under the object with its fingers toward the robot, a thumb, a forearm and a
sleeve, drawn from capsules and boxes. It follows the hand's pose (placed under the
object's lowest point, the forearm pointing away from the robot's base) while the object
is held, then retreats away from the robot. Its geoms collide with nothing
(``contype = conaffinity = 0``), have no mass, and lie in geom group
:data:`HAND_SHAPE_GROUP`, which the wrist camera (depth, mask and RGB) does not see:
the perception pipeline, the physics and the metrics are the same as without it. Only the
third-person view draws it (:func:`dynamoma.sim.render.overview_option`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from dynamoma.kinematics.robot import RobotModel
from dynamoma.kinematics.rotations import matrix_to_quat, quat_wxyz_of, so3_log
from dynamoma.perception.pointcloud import PinholeIntrinsics
from dynamoma.sim.depth import RayCastCamera, housing_body
from dynamoma.sim.robot_spec import BASE_JOINTS, CAMERA_NAME, ActuatorGains, set_configuration
from dynamoma.sim.scene import build_scene

__all__ = [
    "World", "CameraFrame", "HandConfig", "OBJECT_BODY", "HAND_BODY", "HAND_SHAPE_BODY", "HAND_SHAPE_GROUP",
    "DEPTH_METHODS", "COLLISION_GROUP", "SimulationUnstable",
]

#: Name of the target object's body (its frame is the mesh file's frame).
OBJECT_BODY = "object"
#: Name of the mocap body that carries the object until the gripper holds it.
HAND_BODY = "hand"
#: Geom group of the object's collision parts: not drawn, not seen by the wrist camera.
COLLISION_GROUP = 3
#: Name of the visual-only mocap body that shows the hand (see the module docstring).
HAND_SHAPE_BODY = "hand_shape"
#: Geom group of the hand's shape: drawn by the third-person view only, never seen by the
#: wrist camera (which sees groups 0-2, see :data:`dynamoma.sim.depth.DEFAULT_GEOMGROUP`).
HAND_SHAPE_GROUP = 4
#: Colours of the hand's shape (RGBA): skin and sleeve.
SKIN_RGBA = (0.88, 0.69, 0.56, 1.0)
SLEEVE_RGBA = (0.22, 0.33, 0.52, 1.0)
#: After the release the hand's shape retreats at this speed (m/s) for this distance (m),
#: away from the robot and a little down.
HAND_RETREAT_SPEED = 0.5
HAND_RETREAT_DISTANCE = 0.45
#: How :meth:`World.render_wrist` can make depth and mask (see there).
DEPTH_METHODS = ("raycast", "egl")


def _as_slice(indices) -> slice | list[int]:
    """``indices`` as a slice when they are consecutive, else as a list."""
    idx = [int(i) for i in indices]
    if idx and idx == list(range(idx[0], idx[0] + len(idx))):
        return slice(idx[0], idx[0] + len(idx))
    return idx


def _add_hand_shape(spec: mujoco.MjSpec) -> None:
    """The hand's visual-only body: its frame is the palm's top centre, x pointing away
    from the robot (toward the person), z up; fingers toward -x, the forearm toward +x."""
    body = spec.worldbody.add_body(name=HAND_SHAPE_BODY, mocap=True, pos=[3.0, 0.0, 0.0])
    common = dict(contype=0, conaffinity=0, group=HAND_SHAPE_GROUP, density=0.0)
    skin = dict(rgba=list(SKIN_RGBA), **common)
    cap = mujoco.mjtGeom.mjGEOM_CAPSULE
    body.add_geom(name="hand_palm", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.048, 0.043, 0.011],
                  pos=[0.0, 0.0, -0.011], **skin)
    curl = math.radians(25.0)
    for i, (y, length) in enumerate(((-0.030, 0.040), (-0.010, 0.050), (0.010, 0.048), (0.030, 0.042))):
        x0, z0 = -0.044, -0.009
        body.add_geom(name=f"hand_finger{i}", type=cap, size=[0.0085, 0, 0],
                      fromto=[x0, y, z0, x0 - length * math.cos(curl), y, z0 + length * math.sin(curl)], **skin)
    body.add_geom(name="hand_thumb", type=cap, size=[0.0100, 0, 0],
                  fromto=[0.005, 0.040, -0.012, -0.030, 0.066, 0.010], **skin)
    down = math.radians(25.0)
    wrist = np.array([0.046, 0.0, -0.015])
    elbow = wrist + 0.24 * np.array([math.cos(down), 0.0, -math.sin(down)])
    cuff = wrist + 0.16 * np.array([math.cos(down), 0.0, -math.sin(down)])
    body.add_geom(name="hand_forearm", type=cap, size=[0.031, 0, 0], fromto=[*wrist, *elbow], **skin)
    body.add_geom(name="hand_sleeve", type=cap, size=[0.043, 0, 0],
                  fromto=[*cuff, *(elbow + 0.20 * (elbow - wrist) / 0.24)], rgba=list(SLEEVE_RGBA), **common)


#: MuJoCo's warnings of a diverged state (it resets the state after each of them).
_DIVERGED = {int(getattr(mujoco.mjtWarning, f"mjWARN_BAD{w}")): w.lower() for w in ("QPOS", "QVEL", "QACC")}


class SimulationUnstable(RuntimeError):
    """MuJoCo's physics diverged (a NaN, inf or huge position, velocity or acceleration).
    MuJoCo then resets its state to the model's rest pose and goes on, which would teleport
    the robot and the object in the middle of an episode: :meth:`World.step` raises this
    instead, and the episode cannot continue (the benchmark records the trial as crashed,
    the training env ends the episode)."""


@dataclass(frozen=True)
class HandConfig:
    """How the object is held before the grasp and let go on a stable grip, and how the
    gripper's pads touch it.

    ``hold_timeconst`` (s): weld stiffness (MuJoCo ``solref`` time constant, at least two
    physics steps); ``grip_force`` (N): how hard each finger must squeeze the object toward
    the other (see :meth:`World.squeeze_forces`); ``grip_time`` (s): how long both must
    without a break; ``gripper_speed`` (m/s): the fastest rate of change of the gripper
    opening (0.085 m closes in 0.43 s at 0.2, the fast end of real parallel grippers).

    Pad contacts (finger against object; the pads' parameters take precedence over the
    object's): ``pad_friction``, the sliding friction of rubber pads (torsional 0.02 m,
    condim 4); ``pad_timeconst`` (s), the contact's ``solref`` time constant (MuJoCo's
    default 0.02 s lets a light object squeezed at 60 N sink centimetres into the pads);
    ``impratio``, MuJoCo's ratio of frictional to normal constraint impedance, with
    elliptic friction cones (the setting MuJoCo recommends against slip in grasps: with
    pyramidal cones and impratio 1 a squeezed object creeps out of the fingers);
    ``noslip_iterations``, MuJoCo's no-slip post-processing of the friction forces (0:
    off). MuJoCo's soft friction constraint gives way a little under any sustained
    tangential load, even well inside the friction cone, so a squeezed object wedged
    between tilted contact normals creeps out of the fingers over a second or two; the
    no-slip pass removes that drift and leaves sliding outside the cone as it is.
    """

    hold_timeconst: float = 0.005
    grip_force: float = 5.0
    grip_time: float = 0.1
    gripper_speed: float = 0.2
    pad_friction: float = 1.2
    pad_timeconst: float = 0.01
    impratio: float = 10.0
    noslip_iterations: int = 0

    def __post_init__(self) -> None:
        n = self.noslip_iterations
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"HandConfig.noslip_iterations must be an integer >= 0, got {n!r}")
        for name in ("hold_timeconst", "grip_force", "grip_time", "gripper_speed", "pad_friction", "pad_timeconst",
                     "impratio"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"HandConfig.{name} must be a positive finite number, got {v!r}")


@dataclass
class CameraFrame:
    """One wrist-camera frame: RGB (H x W x 3 uint8, optional), depth (H x W, metres along
    the optical axis; 0 where nothing is within range) and the target's mask (H x W bool)."""

    depth: np.ndarray
    mask: np.ndarray
    rgb: np.ndarray | None = None


class World:
    """Robot and one object (mesh at ``object_mesh``, metres, density ``object_density``).

    The motion drives the object's *centre frame*: the mesh frame shifted to
    ``object_center`` (mesh coordinates, m; e.g. its bounding-box centre), so that
    heights and wander describe the middle of the object whatever the mesh origin.
    :meth:`object_pose` returns the mesh frame's pose, the frame grasp annotations use.

    ``collision_parts``: convex parts (each ``(n, 3)`` vertices, mesh frame, m; see
    :mod:`dynamoma.sim.collision`) through which the object collides, the mesh then being
    only seen and weighed; ``None`` collides through the mesh's convex hull.
    """

    def __init__(
        self,
        robot: RobotModel,
        object_mesh: str | Path,
        object_density: float = 400.0,
        physics_dt: float = 0.002,
        gains: ActuatorGains = ActuatorGains(),
        object_center: np.ndarray | None = None,
        render_size: tuple[int, int] | None = None,
        hand: HandConfig = HandConfig(),
        depth_method: str = "raycast",
        collision_parts: Sequence[np.ndarray] | None = None,
    ) -> None:
        if depth_method not in DEPTH_METHODS:
            raise ValueError(f"depth_method must be one of {DEPTH_METHODS}, got {depth_method!r}")
        path = Path(object_mesh)
        if not path.is_file():
            raise FileNotFoundError(f"object mesh not found: {path}")
        self.robot = robot
        self._T_center_mesh = np.eye(4)
        if object_center is not None:
            self._T_center_mesh[:3, 3] = -np.asarray(object_center, float)
        spec = build_scene(robot, gains)
        self._kv_over_kp = gains.arm_kv / gains.arm_kp
        self.gains = gains
        spec.option.timestep = physics_dt
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = hand.impratio
        spec.option.noslip_iterations = int(hand.noslip_iterations)
        for body in spec.bodies:  # the robot's links: compensate gravity as a real arm does
            if body.name != "world":
                body.gravcomp = 1.0
        if hand.pad_timeconst < 2 * physics_dt:
            raise ValueError(f"pad_timeconst {hand.pad_timeconst} s is below two physics steps ({2 * physics_dt} s)")
        for finger in ("left_finger", "right_finger"):  # the pads (collision geoms)
            for g in spec.body(finger).geoms:
                if g.contype or g.conaffinity:
                    g.friction = [hand.pad_friction, 0.02, 0.001]
                    g.solref = [hand.pad_timeconst, 1.0]
                    g.condim = 4
                    g.priority = 1
        spec.add_mesh(name="object_mesh", file=str(path))
        body = spec.worldbody.add_body(name=OBJECT_BODY, pos=[3.0, 0.0, 1.0])
        body.add_freejoint(name="object_free")
        contact = dict(friction=[1.0, 0.02, 0.001], condim=4)
        visual = body.add_geom(
            name="object_geom", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="object_mesh",
            density=object_density, rgba=[0.85, 0.45, 0.2, 1.0], **contact,
        )
        if collision_parts is not None:
            # The mesh stays what is seen and what weighs; the parts are what touches.
            visual.contype = visual.conaffinity = 0
            for i, V in enumerate(collision_parts):
                V = np.asarray(V, float)
                if V.ndim != 2 or V.shape[1] != 3 or len(V) < 4 or not np.isfinite(V).all():
                    raise ValueError(f"collision part {i} must be a finite (n >= 4, 3) vertex array, got {V.shape}")
                spec.add_mesh(name=f"object_part{i}", uservert=V.ravel())
                body.add_geom(name=f"object_part{i}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"object_part{i}",
                              density=0.0, group=COLLISION_GROUP, rgba=[0.3, 0.6, 0.9, 0.5], **contact)
        if hand.hold_timeconst < 2 * physics_dt:
            raise ValueError(f"hold_timeconst {hand.hold_timeconst} s is below two physics steps ({2 * physics_dt} s)")
        spec.worldbody.add_body(name=HAND_BODY, mocap=True, pos=[3.0, 0.0, 1.0])
        hold = spec.add_equality(
            name="hand_hold", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
            name1=HAND_BODY, name2=OBJECT_BODY,
        )
        hold.solref = [hand.hold_timeconst, 1.0]
        # anchor, relative position, relative quaternion (wxyz), torque scale: the object's
        # frame coincides with the hand's.
        hold.data = np.array([0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0], float)
        _add_hand_shape(spec)
        self.hand = hand
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.physics_dt = physics_dt
        m = self.model
        self._arm_act = [m.actuator(f"act_{j}").id for j in robot.arm_joints]
        self._grip_act = [m.actuator(f"act_{j}").id for j in robot.gripper_joints]
        self._base_qadr = [m.joint(j).qposadr[0] for j in BASE_JOINTS]
        self._base_vadr = [m.joint(j).dofadr[0] for j in BASE_JOINTS]
        self._obj_qadr = m.joint("object_free").qposadr[0]
        self._obj_vadr = m.joint("object_free").dofadr[0]
        self._obj_body = m.body(OBJECT_BODY).id
        self._obj_geom = m.geom("object_geom").id
        self._hand_mocap = m.body_mocapid[m.body(HAND_BODY).id]
        self._hold_eq = m.equality("hand_hold").id
        self._shape_mocap = m.body_mocapid[m.body(HAND_SHAPE_BODY).id]
        # A fixed subset of the object's vertices in its body (mesh) frame: where the
        # palm of the hand's shape goes (under the lowest of them).
        g = self._obj_geom
        mid = m.geom_dataid[g]
        V = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        R_geom = np.empty(9)
        mujoco.mju_quat2Mat(R_geom, m.geom_quat[g])
        self._shape_vertices = V[:: max(1, len(V) // 200)] @ R_geom.reshape(3, 3).T + m.geom_pos[g]
        self._shape_release_pose: tuple[np.ndarray, np.ndarray] | None = None
        self._finger_bodies = tuple(m.body(b).id for b in ("left_finger", "right_finger"))
        self._finger_joints = tuple(m.joint(j).id for j in robot.gripper_joints)
        self._cam = m.camera(CAMERA_NAME).id
        # qpos addresses of q = [base (3), arm, fingers]: World.q() reads them at once.
        self._q_qadr = np.array(self._base_qadr + [m.joint(j).qposadr[0] for j in robot.arm_joints], int)
        self._finger_qadr = [int(m.joint(j).qposadr[0]) for j in robot.gripper_joints]
        # Slices where the addresses are consecutive (a slice writes faster than a list).
        self._arm_ctrl = _as_slice(self._arm_act)
        self._grip_ctrl = _as_slice(self._grip_act)
        self._base_qpos = _as_slice(self._base_qadr)
        self._base_qvel = _as_slice(self._base_vadr)
        self._vertex_subsets: dict[int, np.ndarray] = {}  # see object_points
        self._renderer = None
        self._render_size = render_size or (robot.camera.width, robot.camera.height)
        self.depth_method = depth_method
        self._raycaster: RayCastCamera | None = None
        self.motion = None
        self.held = True
        self.release_time: float | None = None
        self._grip_since: float | None = None
        self.time = 0.0
        self._arm_target = np.zeros(robot.n_arm)
        self._width_target = robot.gripper_max
        self._q_base = np.zeros(3)

    # ------------------------------------------------------------------ state
    def reset(self, q: np.ndarray, motion) -> None:
        """Put the robot at ``q`` (at rest) and the object at ``motion.pose(0)``."""
        q = self.robot.check_q(q)
        mujoco.mj_resetData(self.model, self.data)
        set_configuration(self.robot, self.model, self.data, q)
        self._q_base = q[:3].copy()
        self._arm_target = q[self.robot.arm_slice].copy()
        self.data.ctrl[self._arm_act] = self._arm_target
        self._width_target = float(q[-1])
        self.data.ctrl[self._grip_act] = q[-1] / max(len(self._grip_act), 1)
        self.motion = motion
        self.held, self.release_time, self._grip_since = True, None, None
        self.data.eq_active[self._hold_eq] = 1
        self.time = 0.0
        self._place_object(0.0)
        self._move_hand(0.0)
        self._shape_release_pose = None
        self._place_hand_shape()
        mujoco.mj_forward(self.model, self.data)

    def q(self) -> np.ndarray:
        """The robot's measured configuration ``[x, y, theta, arm, gripper opening]``
        (m, rad; the opening is the sum of the finger joints, m)."""
        qpos = self.data.qpos
        q = np.empty(self.robot.nq)
        q[:-1] = qpos[self._q_qadr]
        q[-1] = sum(qpos[a] for a in self._finger_qadr)
        return q

    def object_pose(self) -> np.ndarray:
        """The object's true 4x4 world pose (its mesh frame)."""
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[self._obj_body].reshape(3, 3)
        T[:3, 3] = self.data.xpos[self._obj_body]
        return T

    @property
    def center_in_mesh(self) -> np.ndarray:
        """The object's centre in its mesh frame (m): what the motion drives."""
        return -self._T_center_mesh[:3, 3]

    def object_center(self) -> np.ndarray:
        """World position (m) of the object's centre frame (what the motion drives)."""
        T = self.object_pose()
        return T[:3, :3] @ self.center_in_mesh + T[:3, 3]

    def object_points(self, n: int = 200) -> np.ndarray:
        """``n`` of the object mesh's vertices (fixed subset), in the world frame (m)."""
        V = self._vertex_subsets.get(n)
        if V is None:  # the model's vertices never change: pick the subset once
            m = self.model
            mid = m.geom_dataid[self._obj_geom]
            V = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
            V = self._vertex_subsets[n] = V[:: max(1, len(V) // n)].copy()
        # Mesh vertices are stored in the geom's frame.
        R_g = self.data.geom_xmat[self._obj_geom].reshape(3, 3)
        return V @ R_g.T + self.data.geom_xpos[self._obj_geom]

    def site_pose(self, role: str) -> np.ndarray:
        """4x4 world pose of the robot's frame with ``role`` (``tcp``, ``camera``, ...)."""
        sid = self.model.site(f"site_{role}").id
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[sid].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[sid]
        return T

    def release_object(self) -> None:
        """The hand lets go now: from then on the object moves under physics and contacts."""
        if self.held:
            self.held = False
            self.release_time = self.time
            self.data.eq_active[self._hold_eq] = 0

    def _finger_contacts_forces(self):
        """Yield ``(finger index, force on the object (3, world, N), normal force (N))`` for
        every contact between a finger (0 left, 1 right) and the object now."""
        f6 = np.zeros(6)
        m, d = self.model, self.data
        for i in range(d.ncon):
            c = d.contact[i]
            if m.geom_bodyid[c.geom1] == self._obj_body:
                other, sign = m.geom_bodyid[c.geom2], -1.0  # the frame's normal points geom1 -> geom2
            elif m.geom_bodyid[c.geom2] == self._obj_body:
                other, sign = m.geom_bodyid[c.geom1], 1.0
            else:
                continue
            if other in self._finger_bodies:
                mujoco.mj_contactForce(m, d, i, f6)
                yield self._finger_bodies.index(other), sign * (c.frame.reshape(3, 3).T @ f6[:3]), abs(f6[0])

    def finger_forces(self) -> np.ndarray:
        """Normal force (N) of each finger (left, right) on the object now."""
        out = np.zeros(2)
        for k, _, normal in self._finger_contacts_forces():
            out[k] += normal
        return out

    def finger_contacts(self) -> int:
        """How many of the two fingers touch the object now."""
        return int(np.count_nonzero(self.finger_forces() > 0.0))

    def robot_touches_object(self) -> bool:
        """Whether any part of the robot (fingers included) touches the object now; the
        floor does not count, and the hand's shape has no collision geometry."""
        n = self.data.ncon
        if n == 0:
            return False
        bodies = self.model.geom_bodyid[self.data.contact.geom[:n]]  # (n, 2)
        on_obj = bodies == self._obj_body
        other = np.where(on_obj[:, 0], bodies[:, 1], bodies[:, 0])
        return bool(np.any(on_obj.any(axis=1) & ~on_obj.all(axis=1) & (other != 0)))

    def squeeze_forces(self) -> np.ndarray:
        """How hard each finger (left, right) squeezes the object toward the other finger
        now (N): the component of the finger's contact force on the object along the
        finger's closing direction. A finger that touches the object with its tip or the
        back of its pad squeezes nothing."""
        out = np.zeros(2)
        closing = [-self.data.xaxis[j] for j in self._finger_joints]  # joints open along +axis
        for k, f, _ in self._finger_contacts_forces():
            out[k] += float(f @ closing[k])
        return np.maximum(out, 0.0)

    def gripping(self) -> bool:
        """A two-finger grip now: both fingers squeeze the object toward each other with
        at least ``HandConfig.grip_force`` N, the gripper within its stroke (an object
        forced between open fingers, spreading them past their stops, is no grip)."""
        if self.q()[-1] > self.robot.gripper_max + 1e-3:
            return False
        return bool((self.squeeze_forces() >= self.hand.grip_force).all())

    def _update_grip(self) -> None:
        """Let go once both fingers have squeezed the object for ``grip_time`` s
        (checked at the end of each control step)."""
        if self.gripping():
            if self._grip_since is None:
                self._grip_since = self.time
            if self.time - self._grip_since >= self.hand.grip_time - 1e-9:
                self.release_object()
        else:
            self._grip_since = None

    # ------------------------------------------------------------------ stepping
    def step(self, u: np.ndarray, gripper_opening: float, dt: float) -> None:
        """Apply the command ``u = [v, omega, arm velocities]`` (m/s, rad/s, rad/s) and a
        gripper opening (m) for ``dt`` seconds (a whole number of physics steps). The
        opening is clipped to ``[0, gripper_max]`` and approached at
        ``HandConfig.gripper_speed``.

        Everything that does not depend on the simulated state (the base's unicycle arc,
        the arm servo ramp, the gripper's rate-limited target, the hand's path) is worked
        out for all sub-steps before the first one, with the same arithmetic as sub-step
        by sub-step; the loop then only writes it into MuJoCo and steps."""
        u = self.robot.check_u(u)
        if not np.isfinite(gripper_opening):
            raise ValueError(f"gripper opening must be finite, got {gripper_opening!r}")
        h = self.physics_dt
        n = int(round(dt / h))
        if n < 1 or abs(n * h - dt) > 1e-9:
            raise ValueError(f"dt = {dt} s is not a whole number of physics steps of {h} s")
        robot, data = self.robot, self.data
        arm_start = self._arm_target
        # The servo target follows the commanded velocities but stays within
        # max_following_error of the measured joints, as a real arm's drive does (it
        # would stop on a larger error): an arm blocked by a contact does not wind its
        # target up and push ever harder.
        q_arm = self.data.qpos[self._q_qadr[3:]]
        e = self.gains.max_following_error
        self._arm_target = np.clip(np.clip(self._arm_target + u[2:] * dt, q_arm - e, q_arm + e),
                                   robot.arm_lower, robot.arm_upper)
        # Velocity feed-forward: with ctrl = target + (kv / kp) qd_cmd the servo force is
        # kp (target - q) + kv (qd_cmd - qd), which tracks a ramp without lag.
        k1 = np.arange(1, n + 1, dtype=float)[:, None]  # sub-step k + 1
        arm_ctrl = arm_start + (self._arm_target - arm_start) * k1 / n + self._kv_over_kp * u[2:]
        grip_ctrl = self._gripper_ramp(float(np.clip(gripper_opening, 0.0, robot.gripper_max)), n)
        base_q, base_qd = self._base_arc(float(u[0]), float(u[1]), n)
        hand = self._hand_path(n) if self.held else None
        arm_i, grip_i, bq_i, bv_i = self._arm_ctrl, self._grip_ctrl, self._base_qpos, self._base_qvel
        ctrl, qpos, qvel = data.ctrl, data.qpos, data.qvel
        model, mocap_pos, mocap_quat, m = self.model, data.mocap_pos, data.mocap_quat, self._hand_mocap
        mj_step = mujoco.mj_step
        for k in range(n):
            ctrl[arm_i] = arm_ctrl[k]
            ctrl[grip_i] = grip_ctrl[k]
            qpos[bq_i] = base_q[k]
            qvel[bv_i] = base_qd[k]
            mj_step(model, data)
            if hand is not None:
                mocap_pos[m] = hand[0][k]
                mocap_quat[m] = hand[1][k]
        warnings = data.warning
        for w, what in _DIVERGED.items():
            if warnings[w].number:  # cleared by mj_resetData in reset()
                raise SimulationUnstable(self._diverged(w, what))
        for _ in range(n):
            self.time += h
        self._q_base = base_q[-1].copy()
        qpos[bq_i] = self._q_base
        self._place_hand_shape()
        mujoco.mj_forward(model, data)
        if self.held:
            self._update_grip()

    def _diverged(self, warning: int, what: str) -> str:
        """The error message of MuJoCo's ``warning`` (of a diverged ``what``)."""
        i, model = int(self.data.warning[warning].lastinfo), self.model
        if what == "qpos":  # lastinfo is a qpos address
            joint = int(np.searchsorted(model.jnt_qposadr, i, side="right")) - 1 if 0 <= i < model.nq else -1
        else:  # a DOF
            joint = int(model.dof_jntid[i]) if 0 <= i < model.nv else -1
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, joint) if joint >= 0 else None
        return (f"the physics diverged within the control step from t = {self.time:.4f} s (MuJoCo: NaN, inf or "
                f"huge {what} at index {i}, joint {name!r}) and MuJoCo reset its state: the episode cannot go on")

    def _gripper_ramp(self, width: float, n: int) -> list[float]:
        """Each finger's servo target (m) over the next ``n`` physics steps: the opening
        moves toward ``width`` (m) by at most ``gripper_speed * physics_dt`` per step."""
        max_change = self.hand.gripper_speed * self.physics_dt
        n_fingers = max(len(self._grip_act), 1)
        w = self._width_target
        out = []
        for _ in range(n):
            w += min(max(width - w, -max_change), max_change)
            out.append(w / n_fingers)
        self._width_target = w
        return out

    def _base_arc(self, v: float, w: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The base's planar pose ``(x, y, theta)`` (m, rad) after each of the next ``n``
        physics steps of the command ``(v, w)`` (m/s, rad/s), integrated step by step as
        :meth:`RobotModel.integrate` does (the exact unicycle arc), and its joint velocity
        ``(vx, vy, w)`` in the world frame at each of them; (n, 3) arrays."""
        h = self.physics_dt
        x, y, th = (float(c) for c in self._q_base)
        dth = w * h
        poses = np.empty((n, 3))
        for k in range(n):
            if abs(dth) < 1e-9:
                # Straight-line limit of the arc (second order in dth).
                x += v * h * (math.cos(th) - 0.5 * dth * math.sin(th))
                y += v * h * (math.sin(th) + 0.5 * dth * math.cos(th))
            else:
                r = v / w
                x += r * (math.sin(th + dth) - math.sin(th))
                y += r * (math.cos(th) - math.cos(th + dth))
            th = th + dth
            poses[k] = x, y, th
        vel = np.empty((n, 3))
        vel[:, 0] = v * np.cos(poses[:, 2])
        vel[:, 1] = v * np.sin(poses[:, 2])
        vel[:, 2] = w
        return poses, vel

    def _hand_path(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The hand's mocap position (n, 3) and unit quaternion (n, 4, wxyz) after each of
        the next ``n`` physics steps: the motion's pose at the end of the control step,
        sampled once, blended linearly from the hand's current pose (cheap, and close
        to the motion over one control step)."""
        T_end = self._mesh_pose(self.time + n * self.physics_dt)
        p0, p1 = self.data.mocap_pos[self._hand_mocap].copy(), T_end[:3, 3]
        q0, q1 = self.data.mocap_quat[self._hand_mocap].copy(), quat_wxyz_of(T_end[:3, :3])
        if q0 @ q1 < 0:
            q1 = -q1
        f = (np.arange(1, n + 1) / n)[:, None]
        pos = (1.0 - f) * p0 + f * p1
        quat = (1.0 - f) * q0 + f * q1
        for k in range(n):
            quat[k] /= math.sqrt(quat[k].dot(quat[k]))
        return pos, quat

    def _place_hand_shape(self) -> None:
        """Pose the hand's visual shape (module docstring): while held, its palm under the
        object's lowest point as the hand holds it, the forearm pointing away from the
        robot's base; after the release, from where it was then, away and down at
        ``HAND_RETREAT_SPEED`` for ``HAND_RETREAT_DISTANCE``."""
        d, s = self.data, self._shape_mocap
        if self.held:
            p = d.mocap_pos[self._hand_mocap]
            R = np.empty(9)
            mujoco.mju_quat2Mat(R, d.mocap_quat[self._hand_mocap])
            z = self._shape_vertices @ R.reshape(3, 3)[2] + p[2]
            centre = R.reshape(3, 3) @ self.center_in_mesh + p
            away = centre[:2] - self._q_base[:2]
            n = math.hypot(away[0], away[1])
            yaw = math.atan2(away[1], away[0]) if n > 1e-6 else 0.0
            d.mocap_pos[s] = centre[0], centre[1], float(z.min())
            d.mocap_quat[s] = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
            self._shape_release_pose = None
            return
        if self._shape_release_pose is None:
            self._shape_release_pose = (d.mocap_pos[s].copy(), d.mocap_quat[s].copy())
        p0, q0 = self._shape_release_pose
        dist = min(HAND_RETREAT_SPEED * max(self.time - self.release_time, 0.0), HAND_RETREAT_DISTANCE)
        yaw = 2.0 * math.atan2(q0[3], q0[0])
        direction = np.array([math.cos(yaw), math.sin(yaw), -0.5]) / math.sqrt(1.25)
        d.mocap_pos[s] = p0 + dist * direction

    def _mesh_pose(self, t: float) -> np.ndarray:
        return self.motion.pose(t) @ self._T_center_mesh

    def _move_hand(self, t: float) -> None:
        T = self._mesh_pose(t)
        self.data.mocap_pos[self._hand_mocap] = T[:3, 3]
        self.data.mocap_quat[self._hand_mocap] = matrix_to_quat(T[:3, :3], "wxyz")

    def _place_object(self, t: float) -> None:
        """Put the object exactly on its motion at ``t``, moving with it (episode start)."""
        T = self._mesh_pose(t)
        self.data.qpos[self._obj_qadr : self._obj_qadr + 3] = T[:3, 3]
        self.data.qpos[self._obj_qadr + 3 : self._obj_qadr + 7] = matrix_to_quat(T[:3, :3], "wxyz")
        # Free-joint velocity: linear in world, angular in the body frame.
        h = 1e-3
        Tn = self._mesh_pose(t + h)
        self.data.qvel[self._obj_vadr : self._obj_vadr + 3] = (Tn[:3, 3] - T[:3, 3]) / h
        self.data.qvel[self._obj_vadr + 3 : self._obj_vadr + 6] = so3_log(T[:3, :3].T @ Tn[:3, :3]) / h

    # ------------------------------------------------------------------ camera
    def render_wrist(self, rgb: bool = False, method: str | None = None) -> CameraFrame:
        """The wrist camera's frame at ``render_size``: depth (m along the optical axis, 0
        outside the camera's [near, far] range), the object's mask and optionally RGB.

        ``method`` (default: the world's ``depth_method``) makes depth and mask:
        ``"raycast"`` (:class:`dynamoma.sim.depth.RayCastCamera`, about 1.5 ms per frame
        at 160 x 96 on one CPU core) or ``"egl"`` (MuJoCo's OpenGL renderer, two passes,
        about 12 ms with Mesa on the same core; see ``docs/wrist_camera.md``). They agree to a micrometre in depth and
        to a pixel or two in the mask (OpenGL snaps vertices to a sub-pixel grid), except
        that OpenGL does not draw surfaces nearer than its clip plane (about 5 cm) where
        ray casting finds them (no depth there). RGB always comes from OpenGL.
        """
        method = self.depth_method if method is None else method
        if method == "raycast":
            frame = self._raycast_wrist()
            return CameraFrame(frame.depth, frame.mask, self._render_rgb() if rgb else None)
        if method != "egl":
            raise ValueError(f"method must be one of {DEPTH_METHODS}, got {method!r}")
        r = self._gl_renderer()
        cam = self.robot.camera
        # Shadows and reflections change no depth or label: skip them (a third faster).
        flags = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION)
        for f in flags:
            r.scene.flags[f] = 0
        r.enable_depth_rendering()
        r.update_scene(self.data, camera=self._cam)
        depth = r.render().astype(float).copy()
        r.disable_depth_rendering()
        depth[(depth < cam.near) | (depth > cam.far)] = 0.0
        r.enable_segmentation_rendering()
        r.update_scene(self.data, camera=self._cam)
        seg = r.render()
        r.disable_segmentation_rendering()
        # Channel 0 is the object id, channel 1 its type (mjOBJ_GEOM = 5).
        mask = (seg[..., 0] == self._obj_geom) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
        for f in flags:
            r.scene.flags[f] = 1
        return CameraFrame(depth=depth, mask=mask & (depth > 0), rgb=self._render_rgb() if rgb else None)

    def _gl_renderer(self):
        from dynamoma.sim.render import make_renderer

        if self._renderer is None:
            self._renderer = make_renderer(self.model, *self._render_size)
        return self._renderer

    def _render_rgb(self) -> np.ndarray:
        """The wrist camera's RGB image (H x W x 3 uint8) from OpenGL."""
        r = self._gl_renderer()
        r.update_scene(self.data, camera=self._cam)
        return r.render().copy()

    def _raycast_wrist(self) -> CameraFrame:
        """Depth and object mask by ray casting (built on the first call)."""
        T_cam = self.site_pose("camera")
        if self._raycaster is None:
            cam = self.robot.camera
            m = self.model
            self._raycaster = RayCastCamera(
                m, PinholeIntrinsics.from_fov(*self._render_size, cam.fovy_deg), cam.near, cam.far,
                camera_body=int(m.cam_bodyid[self._cam]),
                body_exclude=housing_body(m, self.data, T_cam[:3, 3]),
            )
        depth, geom = self._raycaster.render(self.data, T_cam)
        return CameraFrame(depth=depth, mask=geom == self._obj_geom)

    def close(self) -> None:
        """Free the renderer's GL context."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
