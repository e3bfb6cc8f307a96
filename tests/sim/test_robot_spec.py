"""The MuJoCo model built from the URDF agrees with Pinocchio's kinematics."""

import mujoco
import numpy as np
import pytest

from dynamoma.kinematics import RobotModel
from dynamoma.kinematics.rotations import quat_to_matrix, rotation_distance
from dynamoma.sim.robot_spec import CAMERA_NAME, get_configuration, robot_spec, set_configuration


@pytest.fixture(scope="module")
def robot():
    return RobotModel.shipped()


@pytest.fixture(scope="module")
def mj(robot):
    model = robot_spec(robot).compile()
    return model, mujoco.MjData(model)


def test_forward_kinematics_match_for_100_random_configurations(robot, mj):
    model, data = mj
    rng = np.random.default_rng(2024)
    arm_links = ["shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link"]
    frames = arm_links + ["base_link", "tool0", "tcp", "camera_optical", "left_finger", "right_finger"]
    worst_p = worst_r = 0.0
    for _ in range(100):
        q = robot.random_configuration(rng, base_radius=3.0)
        set_configuration(robot, model, data, q)
        mujoco.mj_kinematics(model, data)
        assert np.allclose(get_configuration(robot, model, data), q)
        robot.update(q)
        for name in frames:
            T = robot.pose(name)
            body = model.body(name).id
            worst_p = max(worst_p, np.linalg.norm(data.xpos[body] - T[:3, 3]))
            R_mj = quat_to_matrix(data.xquat[body], "wxyz")
            worst_r = max(worst_r, float(rotation_distance(R_mj, T[:3, :3])))
        # The tcp site (what metrics read) sits on the tcp frame.
        site = model.site("site_tcp").id
        assert np.allclose(data.site_xpos[site], robot.pose("tcp")[:3, 3], atol=1e-9)
    assert worst_p < 1e-6 and worst_r < 1e-6


def test_mujoco_camera_is_the_optical_frame_flipped(robot, mj):
    model, data = mj
    q = robot.ready()
    set_configuration(robot, model, data, q)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    cam = model.camera(CAMERA_NAME).id
    R_cam = data.cam_xmat[cam].reshape(3, 3)
    R_opt = robot.pose("camera_optical", q)[:3, :3]
    # MuJoCo looks along its -z with y up; OpenCV looks along +z with y down.
    assert np.allclose(R_cam[:, 0], R_opt[:, 0], atol=1e-9)
    assert np.allclose(R_cam[:, 1], -R_opt[:, 1], atol=1e-9)
    assert np.allclose(R_cam[:, 2], -R_opt[:, 2], atol=1e-9)
    assert model.cam_fovy[cam] == pytest.approx(robot.camera.fovy_deg)
    assert tuple(model.cam_resolution[cam]) == (robot.camera.width, robot.camera.height)


def test_actuators_and_base_joints(robot, mj):
    model, _ = mj
    names = [model.actuator(i).name for i in range(model.nu)]
    assert names == [f"act_{j}" for j in (*robot.arm_joints, *robot.gripper_joints)]
    for j in ("base_x", "base_y", "base_yaw"):  # kinematic base joints, in q order
        assert model.joint(j).qposadr[0] == ["base_x", "base_y", "base_yaw"].index(j)


def test_missing_mesh_is_named(robot, tmp_path):
    text = robot.urdf_path.read_text().replace("collision/wrist2.stl", "collision/wrist2_missing.stl")
    urdf = tmp_path / "broken.urdf"
    urdf.write_text(text)
    broken = RobotModel.from_urdf(urdf, robot.arm_joints, gripper_joints=robot.gripper_joints)
    with pytest.raises(FileNotFoundError, match="wrist2_missing.stl"):
        robot_spec(broken)
