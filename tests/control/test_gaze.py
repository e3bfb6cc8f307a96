"""Gaze task: the wrist camera keeps a world point (the object) near its optical axis.

The camera is rigidly mounted on the gripper, so the gaze task can only act where the tcp
task leaves freedom: here a position-only tcp target (orientation weight 0), as during the
approach. With a full pose target the two compete, and near the target the tcp pose wins
(``GazeTaskConfig.near_scale``). Measured: a static point ends 0.005 deg off the axis with
the tcp within 0.26 mm of its target; a point moving at 0.3 m/s (its velocity given as
feed-forward) stays within 0.04 deg (0.02 deg mean) while the tcp tracks within 2.8 mm.
Without the gaze task the same point drifts 24-29 degrees off the axis.
"""

import numpy as np
import pytest

from dynamoma.control import ControllerConfig, Targets, WholeBodyController
from dynamoma.control.moving_targets import line_target

DT = 0.02
# Nothing competes with the gaze task here, so it keeps its full weight near the target.
POSITION_ONLY = ControllerConfig.from_dict({"tcp": {"orientation_weight": 0.0}, "gaze": {"near_scale": 1.0}})


def camera_angle(robot, q, p):
    C = robot.pose(robot.frames.camera, q)
    d = p - C[:3, 3]
    return np.arccos(np.clip(C[:3, 2] @ d / np.linalg.norm(d), -1.0, 1.0))


@pytest.mark.parametrize("use_gaze", [True, False])
def test_static_point_is_brought_onto_the_optical_axis(robot, use_gaze):
    q = robot.ready()
    T0 = robot.pose(robot.frames.tcp, q)
    P = T0[:3, 3] + [0.35, 0.25, 0.15]
    T = T0.copy()
    T[:3, 3] += [0.1, 0.1, 0.0]
    assert np.degrees(camera_angle(robot, q, P)) > 30
    ctrl = WholeBodyController(robot, POSITION_ONLY)
    for _ in range(250):
        cmd, info = ctrl.step(q, Targets(tcp=T, gaze_point=P if use_gaze else None), DT)
        q = robot.integrate(q, cmd.u, DT)
    assert info.errors["tcp_position"] < 1e-3
    angle = np.degrees(camera_angle(robot, q, P))
    if use_gaze:
        assert angle < 0.05
        assert info.errors["gaze"] == pytest.approx(camera_angle(robot, q, P), abs=2e-3)
    else:
        assert angle > 10


def test_moving_point_stays_near_the_optical_axis(robot):
    q = robot.ready()
    f = line_target(robot.pose(robot.frames.tcp, q), speed=0.3)
    offset = np.array([0.25, 0.0, 0.05])  # the object, ahead of the pre-grasp tcp target
    ctrl = WholeBodyController(robot, POSITION_ONLY)
    angles, pos = [], []
    for k in range(600):
        T, tw = f(k * DT)
        cmd, info = ctrl.step(q, Targets(tcp=T, tcp_twist=tw, gaze_point=T[:3, 3] + offset, gaze_velocity=tw[:3]), DT)
        q = robot.integrate(q, cmd.u, DT)
        Tn, _ = f((k + 1) * DT)
        angles.append(camera_angle(robot, q, Tn[:3, 3] + offset))
        pos.append(np.linalg.norm(robot.pose(robot.frames.tcp, q)[:3, 3] - Tn[:3, 3]))
    angles, pos = np.degrees(angles[50:]), np.array(pos[50:])
    assert angles.max() < 0.5, angles.max()
    # Measured 7.5 mm at worst with the camera 10 cm off the approach axis (the tcp gives
    # way a little to keep the point on the optical axis while the base drives).
    assert pos.max() < 1e-2, pos.max()
    # Well inside the camera's field of view (GazeSR needs the object in view).
    assert angles.max() < robot.camera.fovy_deg / 2


def test_degenerate_gaze_point_does_not_break_the_step(robot):
    q = robot.ready()
    C = robot.pose(robot.frames.camera, q)
    ctrl = WholeBodyController(robot)
    cmd, info = ctrl.step(q, Targets(tcp=robot.pose(robot.frames.tcp, q), gaze_point=C[:3, 3]), DT)
    assert info.ok and np.all(np.isfinite(cmd.u))
    assert info.errors["gaze"] == 0.0
    behind = C[:3, 3] - 0.5 * C[:3, 2]
    cmd, info = ctrl.step(q, Targets(gaze_point=behind), DT)
    assert info.ok and np.all(np.isfinite(cmd.u))
    assert info.errors["gaze"] == pytest.approx(np.pi, abs=1e-6)


@pytest.mark.parametrize("near_scale, tcp_bound_mm", [(0.1, 0.5), (1.0, None)])
def test_near_a_full_pose_target_the_tcp_pose_wins(robot, near_scale, tcp_bound_mm):
    q = robot.ready()
    T = robot.pose(robot.frames.tcp, q)
    T[:3, 3] += [1.5, 0.5, 0.0]
    P = T[:3, 3].copy()  # the object at the tcp: about 20 deg off the camera axis there
    ctrl = WholeBodyController(robot, ControllerConfig.from_dict({"gaze": {"near_scale": near_scale}}))
    for _ in range(300):
        cmd, info = ctrl.step(q, Targets(tcp=T, gaze_point=P), DT)
        q = robot.integrate(q, cmd.u, DT)
    if tcp_bound_mm is None:  # full gaze weight at the grasp: pulls the tcp off by cm
        assert info.errors["tcp_position"] > 5e-3
    else:
        assert info.errors["tcp_position"] < tcp_bound_mm * 1e-3
