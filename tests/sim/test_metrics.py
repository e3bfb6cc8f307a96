import numpy as np
import pytest

from dynamoma.kinematics import RobotModel
from dynamoma.kinematics.rotations import FLIP_Z, make_transform, so3_exp
from dynamoma.sim.metrics import MetricConfig, effective_step, gaze_success, grasp_success, success_rate


@pytest.fixture(scope="module")
def robot():
    return RobotModel.shipped()


def test_gaze_in_view_behind_far_and_outside_fov(robot):
    q = robot.ready()
    T_cam = robot.pose("camera_optical", q)
    axis, origin = T_cam[:3, 2], T_cam[:3, 3]
    cam = robot.camera
    assert gaze_success(T_cam, origin + 0.3 * axis, cam)
    assert not gaze_success(T_cam, origin - 0.3 * axis, cam)  # behind the camera
    assert not gaze_success(T_cam, origin + 0.6 * axis, cam)  # too far
    assert not gaze_success(T_cam, origin + 0.05 * axis, cam)  # closer than the near plane
    side = T_cam[:3, 1]  # image y: half field of view 29 deg
    assert gaze_success(T_cam, origin + 0.3 * axis + 0.3 * np.tan(np.radians(27)) * side, cam)
    assert not gaze_success(T_cam, origin + 0.3 * axis + 0.3 * np.tan(np.radians(31)) * side, cam)
    # The tcp of the ready posture is in view of the wrist camera.
    assert gaze_success(T_cam, robot.pose("tcp", q)[:3, 3] + 0.05 * robot.pose("tcp", q)[:3, 2], cam)


def test_grasp_success_thresholds_and_symmetry():
    rng = np.random.default_rng(0)
    grasps = np.stack([make_transform(so3_exp(rng.normal(size=3)), rng.normal(size=3)) for _ in range(50)])
    cfg = MetricConfig()
    T = grasps[17].copy()
    assert grasp_success(T, grasps, cfg.grasp_pos_tol, cfg.grasp_rot_tol_deg)
    T_flip = T.copy()
    T_flip[:3, :3] = T[:3, :3] @ FLIP_Z
    assert grasp_success(T_flip, grasps, cfg.grasp_pos_tol, cfg.grasp_rot_tol_deg)
    far = T.copy()
    far[:3, 3] += [0.2, 0, 0]
    assert not grasp_success(far, grasps[17:18], cfg.grasp_pos_tol, cfg.grasp_rot_tol_deg)
    near = T.copy()
    near[:3, 3] += [0.05, 0, 0]
    assert grasp_success(near, grasps[17:18], cfg.grasp_pos_tol, cfg.grasp_rot_tol_deg)
    assert not grasp_success(near, grasps[17:18], cfg.strict_pos_tol, cfg.grasp_rot_tol_deg)
    turned = T.copy()
    turned[:3, :3] = T[:3, :3] @ so3_exp([0, np.radians(12), 0])
    assert not grasp_success(turned, grasps[17:18], cfg.grasp_pos_tol, cfg.grasp_rot_tol_deg)
    assert not grasp_success(T, np.zeros((0, 4, 4)), 0.1, 10)


def test_estep_and_rates():
    assert effective_step([100, 300, 50], [True, False, True]) == pytest.approx((100 + 900 + 50) / 3)
    assert success_rate([True, False, True, True]) == 75.0
    with pytest.raises(ValueError):
        effective_step([], [])
