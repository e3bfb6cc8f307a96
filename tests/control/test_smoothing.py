"""Jerk-limited (Ruckig) smoothing of the tcp target."""

import numpy as np
import pytest

from dynamoma.control import ControllerConfig, Targets, TargetSmoother, WholeBodyController
from dynamoma.kinematics.rotations import FLIP_Z, make_transform, rotation_distance, so3_exp

DT = 0.02
LIM = dict(
    max_linear_velocity=1.0, max_linear_acceleration=4.0, max_linear_jerk=40.0,
    max_angular_velocity=2.0, max_angular_acceleration=8.0, max_angular_jerk=80.0,
)


def run(smoother, target, n, twist=None):
    poses = [smoother.update(target, twist)[0] for _ in range(n)]
    return poses


def test_a_jumping_target_is_followed_within_velocity_acceleration_and_jerk_limits():
    T0 = make_transform(np.eye(3), np.zeros(3))
    T1 = make_transform(so3_exp(np.array([0.0, 0.0, np.pi / 2])), np.array([0.5, -0.3, 0.2]))
    sm = TargetSmoother(DT, **LIM)
    sm.reset(T0)
    poses = [T0] + run(sm, T1, 150)
    p = np.array([P[:3, 3] for P in poses])
    v = np.diff(p, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    j = np.diff(a, axis=0) / DT
    assert np.linalg.norm(v, axis=1).max() <= np.sqrt(3) * LIM["max_linear_velocity"] * 1.01
    assert np.abs(v).max() <= LIM["max_linear_velocity"] * 1.01
    assert np.abs(a).max() <= LIM["max_linear_acceleration"] * 1.05
    assert np.abs(j).max() <= LIM["max_linear_jerk"] * 1.05
    # Angular motion about a fixed axis: the angle follows the angular limits.
    ang = np.array([rotation_distance(T0[:3, :3], P[:3, :3]) for P in poses])
    w = np.diff(ang) / DT
    assert np.abs(w).max() <= LIM["max_angular_velocity"] * 1.01
    assert np.abs(np.diff(w) / DT).max() <= LIM["max_angular_acceleration"] * 1.05
    # ... and it gets there, at rest.
    assert np.linalg.norm(poses[-1][:3, 3] - T1[:3, 3]) < 1e-9
    assert rotation_distance(poses[-1][:3, :3], T1[:3, :3]) < 1e-9
    np.testing.assert_allclose(sm.twist, 0.0, atol=1e-9)
    # The jump was not passed through: the first steps move only a little.
    assert np.linalg.norm(p[1] - p[0]) < 0.01


def test_the_filtered_pose_stays_a_rotation():
    sm = TargetSmoother(DT, **LIM)
    rng = np.random.default_rng(0)
    sm.reset(np.eye(4))
    for _ in range(300):
        P, _ = sm.update(make_transform(so3_exp(rng.normal(size=3)), rng.normal(size=3)))
        R = P[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) > 0


def test_a_moving_target_with_its_twist_is_caught_and_then_followed_without_lag():
    """Re-planned every step towards where the target is now, the filter closes in on a
    target moving at 0.3 m/s (about 1 cm behind after 1 s, 2 mm after 3 s) and then
    follows it exactly, neither behind nor ahead."""
    sm = TargetSmoother(DT, **LIM)
    sm.reset(np.eye(4))
    v = np.array([0.3, 0.1, 0.0])
    err = []
    for k in range(500):
        T = make_transform(np.eye(3), v * k * DT)
        P, tw = sm.update(T, np.concatenate([v, np.zeros(3)]))
        err.append(np.linalg.norm(P[:3, 3] - T[:3, 3]))
    assert err[150] < 5e-3
    assert max(err[400:]) < 1e-9
    np.testing.assert_allclose(tw[:3], v, atol=1e-9)


@pytest.mark.parametrize("symmetric", [True, False])
def test_symmetric_smoother_ignores_a_flip_about_the_approach_axis(symmetric):
    sm = TargetSmoother(DT, symmetric=symmetric, **LIM)
    T0 = np.eye(4)
    sm.reset(T0)
    flipped = T0.copy()
    flipped[:3, :3] = T0[:3, :3] @ FLIP_Z
    poses = run(sm, flipped, 5)
    moved = rotation_distance(poses[-1][:3, :3], T0[:3, :3])
    if symmetric:
        assert moved < 1e-12
    else:
        assert moved > 1e-3


def test_controller_with_smoothing_commands_smoother_motion(robot):
    q0 = robot.ready()
    T0 = robot.pose(robot.frames.tcp, q0)
    T1 = T0.copy()
    T1[:3, 3] += [0.25, 0.15, -0.1]
    # A turn that stays clear of the joint limits (at a limit the position bound stops
    # the joint within a step, smoothing or not).
    T1[:3, :3] = so3_exp(np.array([0.0, -0.3, 0.4])) @ T0[:3, :3]
    results = {}
    for smoothing in (None, {}):
        ctrl = WholeBodyController(robot, ControllerConfig.from_dict({"smoothing": smoothing}))
        q, us = q0.copy(), [np.zeros(robot.nu)]
        for _ in range(200):
            cmd, info = ctrl.step(q, Targets(tcp=T1), DT)
            us.append(cmd.u)
            q = robot.integrate(q, cmd.u, DT)
        results[smoothing is not None] = (np.abs(np.diff(us, axis=0)).max() / DT, info.errors)
    (acc_raw, err_raw), (acc_smooth, err_smooth) = results[False], results[True]
    assert acc_smooth < 0.4 * acc_raw  # the jump no longer reaches the joints as a step (measured 0.22)
    for err in (err_raw, err_smooth):  # both get there
        assert err["tcp_position"] < 1e-3 and err["tcp_orientation"] < np.radians(0.5)


def test_invalid_smoother_input_raises():
    with pytest.raises(ValueError):
        TargetSmoother(0.0)
    with pytest.raises(ValueError):
        TargetSmoother(DT, max_linear_jerk=-1.0)
    sm = TargetSmoother(DT)
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(ValueError):
        sm.update(T)
    sm.update(np.eye(4))
    with pytest.raises(ValueError):
        sm.update(np.eye(4), np.full(6, np.inf))
