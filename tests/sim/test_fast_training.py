"""The training simplifications (``TRAINING_SIMPLIFICATIONS``): valid scenarios, off by
default, and the gripper, the grip/release rule and a closed-loop grasp still work with
the larger physics step."""

import dataclasses

import numpy as np
import pytest
import trimesh

from dynamoma.agents import make_agent
from dynamoma.kinematics import RobotModel
from dynamoma.sim.env import DommEnv
from dynamoma.sim.motion import sample_motion
from dynamoma.sim.records import scenario_digest
from dynamoma.sim.scenarios import PRESETS, TRAINING_SIMPLIFICATIONS, Scenario, load_scenario, preset, save_scenario
from dynamoma.sim.world import HandConfig, World


@pytest.fixture(scope="module")
def robot():
    return RobotModel.shipped()


def test_the_simplifications_are_off_by_default_and_valid_on_every_preset(tmp_path):
    assert Scenario().physics_dt == 0.002 and Scenario().hold_timeconst == 0.0 and Scenario().detector_period == 1
    for name, sc in PRESETS.items():
        fast = sc.replace(**TRAINING_SIMPLIFICATIONS)
        assert fast.substeps == 6 and fast.detector_period == 2
        # Digests of default scenarios do not see the new field; a training scenario's differs.
        assert "hold_timeconst" not in sc.to_dict() and fast.to_dict()["hold_timeconst"] == 0.007
        assert scenario_digest(fast.to_dict()) != scenario_digest(sc.to_dict())
    path = save_scenario(preset("lateral").replace(**TRAINING_SIMPLIFICATIONS), tmp_path / "fast.toml")
    assert load_scenario(path, check_episodes=2) == preset("lateral").replace(**TRAINING_SIMPLIFICATIONS)


def test_a_larger_physics_step_needs_a_softer_weld():
    with pytest.raises(ValueError, match="hold_timeconst"):
        preset("frontal").replace(physics_dt=0.004, hold_timeconst=0.005)
    with pytest.raises(ValueError, match="hold_timeconst"):
        DommEnv(preset("frontal").replace(physics_dt=0.004), grasp_source="annotations")
    env = DommEnv(preset("frontal").replace(physics_dt=0.004), grasp_source="annotations",
                  hand=HandConfig(hold_timeconst=0.01))
    assert env.hand.hold_timeconst == 0.01
    env = DommEnv(preset("frontal").replace(**TRAINING_SIMPLIFICATIONS), grasp_source="annotations")
    assert env.hand.hold_timeconst == 0.007 and env.hand.grip_force == HandConfig().grip_force


def _box_world(robot, tmp_path, extents, dt):
    mesh = tmp_path / f"box_{'_'.join(map(str, extents))}.stl"
    trimesh.creation.box(extents=extents).export(mesh)
    return World(robot, mesh, physics_dt=dt, hand=HandConfig(hold_timeconst=2 * dt))


def _still(robot, p):
    motion = sample_motion(preset("frontal"), np.random.default_rng(0))
    return dataclasses.replace(motion, start=np.asarray(p, float), speed=0.0, spin_rate=0.0, wander_amp=np.zeros(2),
                               R0=np.eye(3))


@pytest.mark.parametrize("dt", [0.02 / 6, 0.004])
def test_grip_release_and_lift_with_a_larger_physics_step(robot, tmp_path, dt):
    q0 = robot.ready()
    T = robot.pose("tcp", q0)
    lift = np.zeros(robot.nu)
    lift[3] = -0.3  # shoulder lift
    # A 6 cm box: no contact while open; the hand lets go on the squeeze; lifted between the fingers.
    w = _box_world(robot, tmp_path, [0.06, 0.06, 0.12], dt)
    w.reset(q0, _still(robot, T[:3, 3]))
    for _ in range(10):
        w.step(np.zeros(robot.nu), robot.gripper_max, 0.02)
    assert w.held and w.finger_contacts() == 0
    for _ in range(30):
        w.step(np.zeros(robot.nu), 0.0, 0.02)
    assert not w.held and (w.squeeze_forces() >= w.hand.grip_force).all()
    assert w.q()[-1] == pytest.approx(0.06, abs=0.005)
    z0 = w.object_pose()[2, 3]
    for _ in range(40):
        w.step(lift, 0.0, 0.02)
    assert w.object_pose()[2, 3] > z0 + 0.05 and w.finger_contacts() == 2
    w.close()
    # A 12 mm plate is squeezed with the set force, not a few N.
    w = _box_world(robot, tmp_path, [0.06, 0.012, 0.08], dt)
    w.reset(q0, _still(robot, T[:3, 3]))
    for _ in range(30):
        w.step(np.zeros(robot.nu), 0.0, 0.02)
    assert not w.held and (w.squeeze_forces() > 30.0).all()
    w.close()
    # Forced between open fingers past their stops, or pushed onto the fingertips: no grip.
    w = _box_world(robot, tmp_path, [0.06, 0.10, 0.06], dt)
    w.reset(q0, _still(robot, T[:3, 3]))
    for _ in range(20):
        w.step(np.zeros(robot.nu), robot.gripper_max, 0.02)
    assert (w.finger_forces() > w.hand.grip_force).all() and w.held and not w.gripping()
    w.close()
    w = _box_world(robot, tmp_path, [0.04, 0.06, 0.06], dt)
    q1 = q0.copy()
    q1[-1] = 0.0
    w.reset(q1, _still(robot, T[:3, 3] + [0.034, 0.0, 0.0]))
    for _ in range(20):
        w.step(np.zeros(robot.nu), 0.0, 0.02)
    assert w.finger_contacts() == 2 and w.held and not w.gripping()
    w.close()


def test_the_oracle_holds_an_object_in_the_training_configuration():
    # An apple (its annotations build in a few seconds) carried slowly toward the robot.
    sc = preset("frontal").replace(
        name="easy", speed=(0.1, 0.1), rotation_rate_deg=0.0, wander_lateral=0.0, wander_vertical=0.0,
        start_distance=(1.1, 1.3), height=(0.7, 0.9), objects=("013_apple",), episode_steps=300,
        **TRAINING_SIMPLIFICATIONS,
    )
    env = DommEnv(sc, grasp_source="annotations")
    results = []
    for seed in range(6):
        agent = make_agent("oracle")
        obs, info = env.reset(seed=seed)
        agent.reset()
        while True:
            obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
            if terminated or truncated:
                break
        results.append(info["result"])
    held = [r for r in results if r.hold]
    # Measured 3 of 6. No grip in one (the tcp, moving on to the grasp while the fingers
    # close, squeezes the apple out of them while the hand still holds it); never closed in
    # two, where the grasp asks the wrist to fold further toward the forearm than the
    # self-clearance shapes allow (the tcp 3-4 cm off it and 75 degrees turned away). Before
    # those shapes: 4 of 6, the two others no grip.
    assert len(held) >= 3, [(r.seed, r.outcome) for r in results]
    for r in held:  # gripped, let go by the hand, lifted 5 cm, still between both fingers 1 s later
        assert r.outcome == "held" and r.closed and r.steps < r.release_step < r.episode_steps, r
    env.close()
