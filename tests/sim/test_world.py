import dataclasses

import numpy as np
import pytest
import trimesh

from dynamoma.kinematics import RobotModel
from dynamoma.kinematics.rotations import invert_transform
from dynamoma.sim.motion import sample_motion
from dynamoma.sim.scenarios import preset
from dynamoma.sim.world import HandConfig, SimulationUnstable, World


@pytest.fixture(scope="module")
def robot():
    return RobotModel.shipped()


@pytest.fixture(scope="module")
def world(robot, tmp_path_factory):
    mesh = tmp_path_factory.mktemp("mesh") / "box.stl"
    trimesh.creation.box(extents=[0.06, 0.06, 0.12]).export(mesh)
    w = World(robot, mesh)
    yield w
    w.close()


def _still(motion, p):
    return dataclasses.replace(motion, start=np.asarray(p, float), speed=0.0, spin_rate=0.0, wander_amp=np.zeros(2))


def test_base_is_an_exact_no_slip_drive_and_arm_tracks_velocity(robot, world):
    motion = sample_motion(preset("frontal"), np.random.default_rng(0))
    q0 = robot.ready()
    world.reset(q0, motion)
    u = np.array([0.6, 0.4, 0.3, -0.2, 0.25, 0.1, -0.3, 0.2])
    q_ref = q0.copy()
    for _ in range(50):
        world.step(u, 0.085, 0.02)
        q_ref = robot.integrate(q_ref, u, 0.02)
        q = world.q()
        assert np.allclose(q[:3], q_ref[:3], atol=1e-9)
    assert np.abs(q[robot.arm_slice] - q_ref[robot.arm_slice]).max() < 2e-3
    assert q[-1] == pytest.approx(0.085, abs=1e-3)
    # MuJoCo's tcp site and Pinocchio's tcp at the measured q coincide.
    assert np.allclose(world.site_pose("tcp"), robot.pose("tcp", q), atol=1e-9)


def test_object_follows_its_motion_then_falls_when_released(robot, world):
    motion = sample_motion(preset("lateral"), np.random.default_rng(4))
    world.reset(robot.ready(), motion)
    for _ in range(25):
        world.step(np.zeros(robot.nu), 0.085, 0.02)
    # The hand's weld lags the motion by about 2 x 0.005 s x speed (<= 4 mm at 0.4 m/s).
    T, T_ref = world.object_pose(), motion.pose(0.5)
    assert np.linalg.norm(T[:3, 3] - T_ref[:3, 3]) < 2 * 0.005 * motion.speed + 1e-3
    assert np.allclose(T[:3, :3], T_ref[:3, :3], atol=5e-3)
    assert world.held
    world.release_object()
    assert not world.held and world.release_time == pytest.approx(0.5)
    z0 = world.object_pose()[2, 3]
    for _ in range(10):
        world.step(np.zeros(robot.nu), 0.085, 0.02)
    assert world.object_pose()[2, 3] < z0 - 0.02  # falls under gravity


def test_diverged_physics_raises_instead_of_teleporting_the_robot(robot, world, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning to MUJOCO_LOG.TXT here
    motion = sample_motion(preset("frontal"), np.random.default_rng(1))
    world.reset(robot.ready(), motion)
    world.step(np.zeros(robot.nu), 0.085, 0.02)
    t = world.time
    world.data.qfrc_applied[-1] = np.inf  # the object's last DOF
    with pytest.raises(SimulationUnstable, match="huge qacc at index .*joint .*episode cannot go on"):
        world.step(np.zeros(robot.nu), 0.085, 0.02)
    assert world.time == t  # the step did not count
    world.data.qfrc_applied[:] = 0.0
    with pytest.raises(SimulationUnstable):  # nor does any later one, until a reset
        world.step(np.zeros(robot.nu), 0.085, 0.02)
    world.reset(robot.ready(), motion)
    world.step(np.zeros(robot.nu), 0.085, 0.02)
    assert np.allclose(world.q()[:3], robot.ready()[:3], atol=1e-9)


def test_wrist_depth_and_mask_see_the_object_where_it_is(robot, world):
    q = robot.ready()
    T_cam = robot.pose("camera_optical", q)
    p = T_cam[:3, 3] + 0.4 * T_cam[:3, 2]
    world.reset(q, _still(sample_motion(preset("frontal"), np.random.default_rng(1)), p))
    frame = world.render_wrist()
    cam = robot.camera
    assert frame.depth.shape == (cam.height, cam.width) and frame.mask.any()
    # Back-project the masked pixels: they lie on the box (within its half-diagonal).
    v, u = np.nonzero(frame.mask)
    z = frame.depth[v, u]
    pts = np.stack([(u + 0.5 - cam.cx) * z / cam.fx, (v + 0.5 - cam.cy) * z / cam.fy, z, np.ones_like(z)])
    centre_cam = invert_transform(T_cam) @ np.append(world.object_pose()[:3, 3], 1.0)
    dist = np.linalg.norm(pts[:3].T - centre_cam[:3], axis=1)
    assert dist.max() < np.linalg.norm([0.03, 0.03, 0.06]) + 0.01
    assert np.median(np.abs(pts[0] / pts[2])) < 0.2  # near the image centre


def test_the_hand_lets_go_only_on_a_stable_two_finger_grip(robot, world):
    q0 = robot.ready()
    T = robot.pose("tcp", q0)
    still = _still(sample_motion(preset("frontal"), np.random.default_rng(0)), T[:3, 3])
    still = dataclasses.replace(still, R0=np.eye(3))  # the 6 cm faces across the fingers
    world.reset(q0, still)
    for _ in range(10):  # open: no contact, held
        world.step(np.zeros(robot.nu), robot.gripper_max, 0.02)
    assert world.held and world.finger_contacts() == 0
    for _ in range(10):  # closing at 0.2 m/s: the fingers meet the 6 cm box after about 0.12 s
        world.step(np.zeros(robot.nu), 0.0, 0.02)
    assert world.q()[-1] > 0.05  # the gripper's rate limit: still closing or just touching
    for _ in range(20):
        world.step(np.zeros(robot.nu), 0.0, 0.02)
    assert not world.held and (world.finger_forces() >= world.hand.grip_force).all()
    assert world.q()[-1] == pytest.approx(0.06, abs=0.005)  # stopped by the box
    u = np.zeros(robot.nu)
    u[3] = -0.3  # shoulder lift: the arm raises the box, which stays between the fingers
    z0 = world.object_pose()[2, 3]
    for _ in range(40):
        world.step(u, 0.0, 0.02)
    assert world.object_pose()[2, 3] > z0 + 0.05 and world.finger_contacts() == 2
    with pytest.raises(ValueError, match="finite"):
        world.step(np.zeros(robot.nu), float("nan"), 0.02)


def _box_world(robot, tmp_path, extents):
    mesh = tmp_path / "box.stl"
    trimesh.creation.box(extents=extents).export(mesh)
    return World(robot, mesh)


def test_a_thin_object_is_squeezed_with_the_set_force_and_lifted(robot, tmp_path):
    # 12 mm across the fingers: a proportional servo would press it with a few N only.
    w = _box_world(robot, tmp_path, [0.06, 0.012, 0.08])
    q0 = robot.ready()
    still = dataclasses.replace(_still(sample_motion(preset("frontal"), np.random.default_rng(0)), robot.pose("tcp", q0)[:3, 3]),
                                R0=np.eye(3))
    w.reset(q0, still)
    for _ in range(30):
        w.step(np.zeros(robot.nu), 0.0, 0.02)
    assert not w.held and (w.squeeze_forces() > 30.0).all()
    u = np.zeros(robot.nu)
    u[3] = -0.3
    z0 = w.object_pose()[2, 3]
    for _ in range(40):
        w.step(u, 0.0, 0.02)
    assert w.object_pose()[2, 3] > z0 + 0.05 and w.finger_contacts() == 2
    w.close()


def test_pressing_on_the_fingers_without_squeezing_is_no_grip(robot, tmp_path):
    q0 = robot.ready()
    T = robot.pose("tcp", q0)
    motion = sample_motion(preset("frontal"), np.random.default_rng(0))
    # Wider than the open gripper: the hand forces it between the fingers, past their stops.
    w = _box_world(robot, tmp_path, [0.06, 0.10, 0.06])
    w.reset(q0, dataclasses.replace(_still(motion, T[:3, 3]), R0=np.eye(3)))
    for _ in range(20):
        w.step(np.zeros(robot.nu), robot.gripper_max, 0.02)
    assert (w.finger_forces() > w.hand.grip_force).all() and w.q()[-1] > robot.gripper_max
    assert w.held and not w.gripping()
    w.close()
    # Held against the tips of the closed fingers (along the approach axis, +x here).
    w = _box_world(robot, tmp_path, [0.04, 0.06, 0.06])
    q1 = q0.copy()
    q1[-1] = 0.0
    w.reset(q1, dataclasses.replace(_still(motion, T[:3, 3] + [0.034, 0.0, 0.0]), R0=np.eye(3)))
    for _ in range(20):
        w.step(np.zeros(robot.nu), 0.0, 0.02)
    assert (w.finger_forces() > w.hand.grip_force).all()
    assert w.held and not w.gripping() and w.squeeze_forces().min() < w.hand.grip_force
    w.close()


def test_no_slip_keeps_a_ball_gripped_behind_its_equator_from_creeping_out(robot, tmp_path):
    # A 7.3 cm ball whose centre is 2.7 cm beyond the tcp: the pads touch it about 30 deg
    # off the closing axis, inside their friction cone (atan 1.2 = 50 deg), so it should
    # stay. MuJoCo's soft friction lets it creep out regardless; the no-slip pass does not.
    mesh = tmp_path / "ball.stl"
    trimesh.creation.icosphere(subdivisions=3, radius=0.0365).export(mesh)
    q0 = robot.ready()
    T = robot.pose("tcp", q0)
    motion = _still(sample_motion(preset("frontal"), np.random.default_rng(0)), T[:3, 3] + 0.027 * T[:3, 2])
    drift = {}
    for n in (0, 10):
        w = World(robot, mesh, hand=HandConfig(noslip_iterations=n))
        assert w.model.opt.noslip_iterations == n
        w.reset(q0, dataclasses.replace(motion, R0=np.eye(3)))
        for _ in range(20):
            w.step(np.zeros(robot.nu), 0.0, 0.02)
        assert not w.held  # a stable grip: the hand let go
        depth0 = (invert_transform(w.site_pose("tcp")) @ np.r_[w.object_center(), 1.0])[2]
        u = np.zeros(robot.nu)
        for i in range(100):  # lift for 0.5 s, then hold still for 1.5 s
            u[3] = -0.3 if i < 25 else 0.0
            w.step(u, 0.0, 0.02)
        drift[n] = (invert_transform(w.site_pose("tcp")) @ np.r_[w.object_center(), 1.0])[2] - depth0
        assert w.finger_contacts() == 2
        w.close()
    assert abs(drift[10]) < 1e-3 and drift[0] > 3e-3, drift


def test_hand_config_rejects_a_bad_no_slip_count():
    for bad in (-1, 2.5, True, "3"):
        with pytest.raises(ValueError, match="noslip_iterations"):
            HandConfig(noslip_iterations=bad)
