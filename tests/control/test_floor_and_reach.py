"""Floor clearance rows hold the guarded points above the floor; an unreachable target is
reported (``StepInfo.unreachable``) with its remaining error, a reachable one never is."""

import numpy as np
import pytest

from dynamoma.control import ControllerConfig, Targets, WholeBodyController
from dynamoma.control.limits import FloorClearance, frame_distance_bound
from dynamoma.kinematics.rotations import make_transform, rot_z

DT = 0.02


def _targets_below_the_floor(robot):
    R = robot.pose(robot.frames.tcp, robot.ready())[:3, :3]
    return {
        "1_m_below_ahead": make_transform(R, np.array([1.0, 0.0, -1.0])),
        "1_m_below_behind": make_transform(rot_z(np.pi) @ R, np.array([-1.0, 0.3, -1.0])),
    }


@pytest.mark.parametrize("name", ["1_m_below_ahead", "1_m_below_behind"])
def test_a_target_below_the_floor_keeps_every_guarded_point_above_the_margin(robot, name):
    T = _targets_below_the_floor(robot)[name]
    ctrl = WholeBodyController(robot)
    floor = next(lim for lim in ctrl.limits if isinstance(lim, FloorClearance))
    ids = [robot.frame_id(f) for f in floor.frames]
    q = robot.ready()
    lowest, flagged = np.inf, None
    for k in range(500):
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        assert info.ok and not info.relaxed, (k, info.status, info.relaxed)
        if info.unreachable and flagged is None:
            flagged = k
        q = robot.integrate(q, cmd.u, DT)
        robot.update(q)
        lowest = min(lowest, min(robot.data.oMf[i].translation[2] for i in ids))
    # Measured: exactly at the margin (0.05 m) to 1e-4 m (first-order rows, gain 0.5).
    assert lowest >= floor.margin - 1e-3, lowest
    assert any(a.startswith("floor:") for a in info.active_limits), info.active_limits
    # The target is reported unreachable (measured: after 107 / 301 steps), with the
    # remaining error: the tcp stops at the margin, 1.05 m above the target.
    assert flagged is not None and info.unreachable
    assert info.errors["tcp_position"] == pytest.approx(1.0 + floor.margin, abs=0.01)


def test_without_floor_rows_the_tcp_goes_through_the_floor(robot):
    T = _targets_below_the_floor(robot)["1_m_below_ahead"]
    ctrl = WholeBodyController(robot, ControllerConfig(floor=None))
    q = robot.ready()
    for _ in range(300):
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        q = robot.integrate(q, cmd.u, DT)
    assert robot.pose(robot.frames.tcp, q)[2, 3] < -0.3  # what issue 14 found: z = -0.40


def test_a_target_10_m_up_is_reported_unreachable(robot):
    T = robot.pose(robot.frames.tcp, robot.ready())
    T[2, 3] = 10.0
    ctrl = WholeBodyController(robot)
    q = robot.ready()
    for _ in range(300):
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        q = robot.integrate(q, cmd.u, DT)
    assert info.ok and info.unreachable and info.stalled_steps >= ctrl.config.tcp.stall_steps
    assert info.errors["tcp_position"] > 8.0


def test_reachable_targets_are_never_reported_unreachable(robot, rng):
    q0 = robot.ready()
    T0 = robot.pose(robot.frames.tcp, q0)
    for _ in range(3):
        T = T0.copy()
        T[:3, 3] += rng.uniform([-0.5, -1.0, -0.3], [1.5, 1.0, 0.3])
        ctrl = WholeBodyController(robot)
        q = q0
        for _ in range(300):
            cmd, info = ctrl.step(q, Targets(tcp=T), DT)
            assert not info.unreachable, info.errors
            q = robot.integrate(q, cmd.u, DT)
        assert info.errors["tcp_position"] < 1e-3
    # Nor the moving target of bench-qp (0.3 m/s circle).
    from dynamoma.control.moving_targets import wandering_circle_target

    path, _ = wandering_circle_target(T0, 0)
    ctrl = WholeBodyController(robot)
    q = q0
    for k in range(400):
        cmd, info = ctrl.step(q, Targets(tcp=path(k * DT)[0]), DT)
        assert not info.unreachable
        q = robot.integrate(q, cmd.u, DT)


def test_frame_distance_bound_holds_over_random_configurations(robot, rng):
    frames = FloorClearance.default_frames(robot)
    tcp = robot.frame_id(robot.frames.tcp)
    bounds = [frame_distance_bound(robot.model, tcp, robot.frame_id(f)) for f in frames]
    assert bounds[frames.index(robot.frames.tcp)] == 0.0
    for _ in range(300):
        q = robot.random_configuration(rng)
        robot.update(q)
        p = robot.data.oMf[tcp].translation
        for f, b in zip(frames, bounds):
            assert np.linalg.norm(robot.data.oMf[robot.frame_id(f)].translation - p) <= b + 1e-12


def test_floor_rows_far_above_the_floor_change_nothing(robot):
    """On the bench-qp path (tcp about 0.6 m up) the default solver gives the same bits
    with and without the floor rows."""
    from dynamoma.control.moving_targets import wandering_circle_target

    T0 = robot.pose(robot.frames.tcp, robot.ready())
    path, _ = wandering_circle_target(T0, 0)
    runs = []
    for cfg in (ControllerConfig(), ControllerConfig(floor=None)):
        ctrl, q, us = WholeBodyController(robot, cfg), robot.ready(), []
        for k in range(200):
            cmd, _ = ctrl.step(q, Targets(tcp=path(k * DT)[0]), DT)
            us.append(cmd.u)
            q = robot.integrate(q, cmd.u, DT)
        runs.append(np.array(us))
    if ControllerConfig().solver.name == "auto" and WholeBodyController(robot).solver.name == "daqp":
        assert np.array_equal(runs[0], runs[1])
    else:
        np.testing.assert_allclose(runs[0], runs[1], atol=1e-9)
