import numpy as np
import pytest

from dynamoma.kinematics import RobotModel
from dynamoma.kinematics.rotations import FLIP_Z, make_transform, so3_exp
from dynamoma.perception.grasps import GraspSet
from dynamoma.perception.matching import GraspMatcher
from dynamoma.sim.metrics import MetricConfig, effective_step, gaze_success, success_rate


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
    # An object half in view is observed; one with only 8 % of its points in view is not.
    inside = origin + 0.3 * axis + np.random.default_rng(0).normal(0, 0.01, (50, 3))
    outside = origin - 0.3 * axis + np.zeros((50, 3))
    assert gaze_success(T_cam, np.vstack([inside, outside]), cam, max_range=1.0)
    assert not gaze_success(T_cam, np.vstack([inside[:4], outside[:46]]), cam, max_range=1.0)


def test_grasp_success_thresholds_and_symmetry():
    rng = np.random.default_rng(0)
    T_all = np.stack([make_transform(so3_exp(rng.normal(size=3)), rng.normal(size=3)) for _ in range(50)])
    cfg = MetricConfig()
    tol = dict(pos_tol=cfg.grasp_pos_tol, rot_tol=np.radians(cfg.grasp_rot_tol_deg))
    matcher = GraspMatcher(GraspSet(T_all, np.ones(50), np.full(50, 0.05)), **tol)
    one = GraspMatcher(GraspSet(T_all[17:18], np.ones(1), np.full(1, 0.05)), **tol)
    T_obj = make_transform(so3_exp([0.1, 0.2, 0.3]), [1.0, 0.5, 0.8])
    T = T_obj @ T_all[17]
    assert matcher.success(T, T_obj) and matcher.match(T, T_obj).index == 17
    T_flip = T.copy()
    T_flip[:3, :3] = T[:3, :3] @ FLIP_Z
    assert matcher.success(T_flip, T_obj)
    far = T.copy()
    far[:3, 3] += [0.2, 0, 0]
    assert not one.success(far, T_obj)
    near = T.copy()
    near[:3, 3] += [0.05, 0, 0]
    assert one.success(near, T_obj) and one.match(near, T_obj).position_error == pytest.approx(0.05)
    assert not one.success(near, T_obj, pos_tol=cfg.strict_pos_tol)
    turned = T.copy()
    turned[:3, :3] = T[:3, :3] @ so3_exp([0, np.radians(12), 0])
    assert not one.success(turned, T_obj)
    assert not GraspMatcher(GraspSet.empty()).success(T, T_obj)


def test_estep_and_rates():
    assert effective_step([100, 300, 50], [True, False, True]) == pytest.approx((100 + 900 + 50) / 3)
    assert success_rate([True, False, True, True]) == 75.0
    with pytest.raises(ValueError):
        effective_step([], [])
