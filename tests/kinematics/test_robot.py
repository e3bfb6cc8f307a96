import numpy as np
import pytest

from dynamoma.kinematics import RobotModel
from dynamoma.kinematics.rotations import so3_log


@pytest.fixture(scope="module")
def robot():
    return RobotModel.shipped()


def test_layout_and_limits(robot):
    assert robot.nq == 10 and robot.nu == 8 and robot.n_arm == 6
    assert robot.gripper_max == pytest.approx(0.085)
    assert np.all(robot.arm_lower < robot.arm_upper)
    assert np.all(robot.arm_velocity_limit > 0)
    assert robot.base.v_max == 1.0 and robot.base.omega_max == 1.5
    ready = robot.ready()
    assert np.all(ready[robot.arm_slice] >= robot.arm_lower) and np.all(ready[robot.arm_slice] <= robot.arm_upper)
    # Ready: tcp ahead of the base, approach axis forward, camera axis sees ahead.
    T = robot.pose("tcp", ready)
    assert T[0, 3] > 0.5 and 0.4 < T[2, 3] < 1.0
    assert T[:3, 2] @ np.array([1.0, 0, 0]) > 0.99
    assert robot.pose("camera_optical", ready)[:3, 2] @ np.array([1.0, 0, 0]) > 0.9


def test_camera_intrinsics(robot):
    cam = robot.camera
    assert 84 < cam.fovx_deg < 90 and cam.fovy_deg == 58
    K = cam.matrix()
    # A point on the edge of the vertical field of view projects to the image border.
    y = np.tan(np.radians(cam.fovy_deg / 2))
    assert (K @ np.array([0.0, y, 1.0]))[1] == pytest.approx(cam.height)


def test_base_frame_pose_and_planar_state(robot):
    rng = np.random.default_rng(0)
    q = robot.random_configuration(rng)
    T = robot.pose("base_link", q)
    assert np.allclose(T[:2, 3], q[:2]) and T[2, 3] == 0
    assert np.isclose(np.arctan2(T[1, 0], T[0, 0]), np.arctan2(np.sin(q[2]), np.cos(q[2])))
    # The base-frame pose of the tcp does not depend on the base state.
    q2 = q.copy()
    q2[:3] = [5.0, -3.0, 2.0]
    assert np.allclose(robot.pose("tcp", q, "base"), robot.pose("tcp", q2, "base"))


def _fd_jacobian(robot, q, frame, h=1e-6):
    J = np.zeros((6, robot.nu))
    for i in range(robot.nu):
        e = np.zeros(robot.nu)
        e[i] = h
        Tp = robot.pose(frame, robot.integrate(q, e, 1.0))
        Tm = robot.pose(frame, robot.integrate(q, -e, 1.0))
        J[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        J[3:, i] = so3_log(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
    return J


@pytest.mark.parametrize("frame", ["tcp", "camera_optical", "tool0", "wrist_1_link", "base_link", "left_finger"])
def test_jacobians_match_finite_differences_through_drive_map(robot, frame):
    rng = np.random.default_rng(11)
    for _ in range(15):
        q = robot.random_configuration(rng)
        J = robot.jacobian(frame, q)
        assert np.abs(J - _fd_jacobian(robot, q, frame)).max() < 1e-5
        # Local-axes Jacobian is the same velocity seen in the frame's own axes.
        R = robot.pose(frame, q)[:3, :3]
        Jl = robot.jacobian(frame, reference="local")  # reuses the kinematics of q
        assert np.allclose(np.vstack([R @ Jl[:3], R @ Jl[3:]]), J, atol=1e-12)


def test_no_lateral_velocity_by_construction(robot):
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = robot.random_configuration(rng)
        u = rng.normal(size=robot.nu)
        qd = robot.qdot(q, u)
        heading = np.array([np.cos(q[2]), np.sin(q[2])])
        lateral = np.array([-np.sin(q[2]), np.cos(q[2])])
        assert abs(qd[:2] @ lateral) < 1e-12 and qd[:2] @ heading == pytest.approx(u[0])
        # Pinocchio's planar tangent (vx, vy, omega): vy = 0.
        v = robot.drive_map() @ u
        assert v[1] == 0 and v[0] == u[0] and v[2] == u[1]
        # The base frame moves along its heading only.
        J = robot.jacobian("base_link", q)
        assert abs(lateral @ (J[:2] @ u)) < 1e-12


def test_integrate_is_exact_arc(robot):
    q = robot.ready()
    q[2] = 0.3
    u = np.zeros(robot.nu)
    u[:2] = 0.5, 0.5  # radius 1 m circle
    q_end = q
    for _ in range(100):
        q_end = robot.integrate(q_end, u, 0.01)
    q_once = robot.integrate(q, u, 1.0)
    assert np.allclose(q_end, q_once)
    centre = q[:2] + np.array([-np.sin(0.3), np.cos(0.3)])
    assert np.linalg.norm(q_end[:2] - centre) == pytest.approx(1.0)
    assert robot.base.wheel_speeds(0.5, 0.5) @ np.array([1, 1]) / 2 * robot.base.wheel_radius == pytest.approx(0.5)


def test_bad_input(robot, tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.urdf"):
        RobotModel.from_urdf(tmp_path / "nowhere.urdf", arm_joints=["a"])
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'>")
    with pytest.raises(ValueError, match="bad.urdf"):
        RobotModel.from_urdf(bad, arm_joints=["a"])
    with pytest.raises(FileNotFoundError, match="missing.toml"):
        RobotModel.from_config(tmp_path / "missing.toml")
    with pytest.raises(ValueError, match="unknown frame 'tcpp'.*tcp"):
        robot.pose("tcpp", robot.ready())
    with pytest.raises(ValueError, match=r"shape \(10,\)"):
        robot.pose("tcp", np.zeros(9))
    q = robot.ready()
    q[4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        robot.jacobian("tcp", q)
    with pytest.raises(ValueError, match="command u"):
        robot.integrate(robot.ready(), np.zeros(3), 0.1)
    with pytest.raises(ValueError, match="reference"):
        robot.pose("tcp", robot.ready(), reference="camera")


def test_user_urdf_with_own_frame_names(robot, tmp_path):
    # A user's robot: same URDF under other role names, loaded without the sidecar.
    from dynamoma.kinematics import RobotFrames

    frames = RobotFrames(base="base_link", arm_base="arm_base_link", flange="wrist_3_link", tcp="tool0", camera="camera_link")
    other = RobotModel.from_urdf(robot.urdf_path, arm_joints=robot.arm_joints, gripper_joints=robot.gripper_joints, frames=frames)
    q = robot.ready()
    assert np.allclose(other.pose(other.frames.tcp, q), robot.pose("tool0", q))
    with pytest.raises(ValueError, match="'no_such_link'.*role 'tcp'"):
        RobotModel.from_urdf(robot.urdf_path, arm_joints=robot.arm_joints, frames=RobotFrames(tcp="no_such_link"))
    with pytest.raises(ValueError, match="arm joint 'elbow'"):
        RobotModel.from_urdf(robot.urdf_path, arm_joints=["elbow"])
