"""Assemble the MuJoCo scene: the robot (from its URDF), a floor, lights and a viewpoint."""

from __future__ import annotations

import mujoco

from dynamoma.kinematics.robot import RobotModel
from dynamoma.sim.robot_spec import ActuatorGains, robot_spec

__all__ = ["build_scene", "PHYSICS_DT", "OVERVIEW_CAMERA"]

#: Physics step (s); the control step is a multiple of it (0.02 s by default).
PHYSICS_DT = 0.002
#: Name of the fixed third-person camera.
OVERVIEW_CAMERA = "overview"


def build_scene(
    robot: RobotModel,
    gains: ActuatorGains = ActuatorGains(),
    offscreen_size: tuple[int, int] = (1280, 960),
) -> mujoco.MjSpec:
    """A spec holding the robot on a floor, with a light and a third-person camera.

    Objects are added by the environment (``dynamoma.sim``) on top of this spec.
    ``offscreen_size`` (width, height, px) bounds the largest image that can be rendered.
    """
    spec = robot_spec(robot, gains)
    spec.option.timestep = PHYSICS_DT
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth, spec.visual.global_.offheight = offscreen_size
    spec.visual.headlight.ambient = [0.3, 0.3, 0.3]
    spec.add_texture(
        name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.82, 0.84, 0.86], rgb2=[0.72, 0.74, 0.77], width=512, height=512,
    )
    spec.add_material(name="floor", textures=["", "grid"], texrepeat=[8, 8], reflectance=0.0)
    world = spec.worldbody
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[20, 20, 0.1], material="floor")
    world.add_light(name="sun", pos=[0, 0, 6], dir=[0.2, 0.1, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, diffuse=[0.7, 0.7, 0.7])
    # Looks at the workspace in front of the robot, where objects are met.
    world.add_camera(name=OVERVIEW_CAMERA, pos=[1.2, -2.4, 1.5], xyaxes=[0.992, 0.124, 0, -0.045, 0.363, 0.931])
    return spec
