"""A blocked arm joint does not wind up its drive."""

import dataclasses

import numpy as np
import pytest
import trimesh

from dynamoma.kinematics import RobotModel
from dynamoma.sim.motion import sample_motion
from dynamoma.sim.robot_spec import ActuatorGains
from dynamoma.sim.scenarios import preset
from dynamoma.sim.world import World

@pytest.fixture(scope="module")
def robot():
    return RobotModel.shipped()


def _world(robot, tmp_path, **kwargs) -> World:
    mesh = tmp_path / "box.stl"
    trimesh.creation.box(extents=[0.05, 0.05, 0.05]).export(mesh)
    return World(robot, mesh, **kwargs)


def _still_motion():
    m = sample_motion(preset("frontal"), np.random.default_rng(0))
    return dataclasses.replace(m, start=np.array([3.0, 0.0, 0.8]), speed=0.0, spin_rate=0.0, wander_amp=np.zeros(2))


def test_a_joint_that_cannot_follow_keeps_its_servo_target_near(robot, tmp_path):
    # A servo far too weak to lift the arm: the commanded motion is not followed, and the
    # drive's target stays within the following-error bound of the joints as measured at
    # the start of each step (they move a little during the step).
    gains = ActuatorGains(arm_kp=1.0, arm_kv=0.1)
    w = _world(robot, tmp_path, gains=gains)
    w.reset(robot.ready(), _still_motion())
    u = np.zeros(robot.nu)
    u[2:] = 0.5
    for _ in range(100):
        w.step(u, 0.085, 0.02)
        lag = np.abs(w._arm_target - w.q()[robot.arm_slice])
        assert lag.max() <= gains.max_following_error + 0.01
    # Commanded 1 rad of motion per joint; the weak arm followed far less.
    assert np.abs(w.q()[robot.arm_slice] - robot.ready()[robot.arm_slice]).min() < 0.9
    w.close()


def test_bad_gains_are_refused():
    for bad in (dict(max_following_error=-0.1), dict(arm_kp=0.0), dict(gripper_force=float("nan"))):
        with pytest.raises(ValueError, match="ActuatorGains"):
            ActuatorGains(**bad)
