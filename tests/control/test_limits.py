"""Limits hold against unreachable targets, from inside or slightly outside the joint limits."""

import numpy as np
import pytest

from dynamoma.control import ControllerConfig, Targets, WholeBodyController
from dynamoma.control.limits import FloorClearance, RowLimit
from dynamoma.control.state import KinematicState
from dynamoma.kinematics.rotations import make_transform, rot_z

DT = 0.02
EPS = 1e-6


def unreachable_targets(robot):
    q = robot.ready()
    T = robot.pose(robot.frames.tcp, q)
    R = T[:3, :3]
    return {
        "behind_and_below_the_floor": make_transform(rot_z(np.pi) @ R, np.array([-1.0, 0.3, -0.5])),
        "10_m_away": make_transform(R, np.array([10.0, 4.0, 0.6])),
        "above_reach": make_transform(R, np.array([0.6, 0.0, 3.0])),
        "inside_the_base": make_transform(rot_z(2.0) @ R, np.array([0.0, 0.0, 0.1])),
        "below_the_floor_ahead": make_transform(R, np.array([1.2, 0.0, -0.6])),
    }


def check_command(robot, q, cmd, info):
    u = cmd.u
    b = robot.base
    assert info.ok, info.status
    assert np.all(np.abs(u[2:]) <= robot.arm_velocity_limit + 1e-9)
    assert abs(u[0]) <= b.v_max + 1e-9 and abs(u[1]) <= b.omega_max + 1e-9
    assert np.all(np.abs(cmd.wheel_speeds) <= b.wheel_speed_max + 1e-9)
    np.testing.assert_allclose(cmd.wheel_speeds, b.wheel_speeds(u[0], u[1]))
    # The base's velocity in its own frame has no lateral component.
    qd = robot.qdot(q, u)
    c, s = np.cos(q[2]), np.sin(q[2])
    assert abs(-s * qd[0] + c * qd[1]) <= 1e-15 * (1.0 + abs(u[0]))


@pytest.mark.parametrize("name", ["behind_and_below_the_floor", "10_m_away", "above_reach", "inside_the_base", "below_the_floor_ahead"])
def test_limits_hold_for_500_steps_towards_an_unreachable_target(robot, name):
    T = unreachable_targets(robot)[name]
    ctrl = WholeBodyController(robot)
    q = robot.ready()
    active = set()
    for _ in range(500):
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        check_command(robot, q, cmd, info)
        active.update(info.active_limits)
        q = robot.integrate(q, cmd.u, DT)
        arm = q[robot.arm_slice]
        assert np.all(arm >= robot.arm_lower - EPS) and np.all(arm <= robot.arm_upper + EPS), arm
    if name == "10_m_away":  # drives towards it at the tcp speed cap (0.8 m/s)
        assert np.hypot(q[0], q[1]) > 0.7 * 500 * DT


def test_a_far_target_saturates_the_base_and_wheel_limits(robot):
    cfg = ControllerConfig.from_dict({"tcp": {"max_linear_speed": None, "max_angular_speed": None}})
    ctrl = WholeBodyController(robot, cfg)
    q = robot.ready()
    T = unreachable_targets(robot)["10_m_away"]
    active = set()
    for _ in range(300):
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        check_command(robot, q, cmd, info)
        active.update(info.active_limits)
        q = robot.integrate(q, cmd.u, DT)
    assert "base_velocity:v:upper" in active
    assert any(a.startswith("wheel_speed") for a in active), active


def test_joint_position_limits_are_reached_but_not_crossed(robot):
    """Below the floor ahead, base locked, floor rows off (they would stop the arm first):
    shoulder_lift runs into its upper limit (0 rad)."""
    T = unreachable_targets(robot)["below_the_floor_ahead"]
    ctrl = WholeBodyController(robot, ControllerConfig.from_dict({"limits": {"lock_base": True}, "floor": None}))
    q = robot.ready()
    saw_position_limit = False
    for _ in range(500):
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        check_command(robot, q, cmd, info)
        saw_position_limit |= any(a.startswith("arm_position") for a in info.active_limits)
        q = robot.integrate(q, cmd.u, DT)
        arm = q[robot.arm_slice]
        assert np.all(arm >= robot.arm_lower - EPS) and np.all(arm <= robot.arm_upper + EPS)
    assert saw_position_limit
    assert q[3 + 1] == pytest.approx(robot.arm_upper[1], abs=1e-4)  # sits at the limit


@pytest.mark.parametrize("offset", [0.0, 1e-4, 0.05, 0.5])
def test_starting_at_or_outside_a_limit_stays_feasible_and_comes_back(robot, offset):
    """shoulder_lift's upper limit is 0 rad: start at it or beyond it, aim below the floor
    (which pulls the joint further out)."""
    T = unreachable_targets(robot)["below_the_floor_ahead"]
    ctrl = WholeBodyController(robot)
    q = robot.ready()
    j = 1  # shoulder_lift_joint
    q[3 + j] = robot.arm_upper[j] + offset
    inside = offset == 0.0
    for k in range(300):
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        check_command(robot, q, cmd, info)  # feasible every step, velocity limits hold
        if q[3 + j] > robot.arm_upper[j]:
            assert cmd.arm[j] < 0  # pushes back inside
        q = robot.integrate(q, cmd.u, DT)
        if q[3 + j] <= robot.arm_upper[j] + EPS:
            inside = True
        if inside:  # once inside (or at the limit), it stays inside
            assert q[3 + j] <= robot.arm_upper[j] + EPS
    assert inside


def test_acceleration_limits_hold(robot, assert_accelerations_hold):
    cfg = ControllerConfig.from_dict({"limits": {"arm_acceleration": 4.0, "base_acceleration": (1.0, 2.0)}})
    ctrl = WholeBodyController(robot, cfg)
    q = robot.ready()
    a = np.array([1.0, 2.0] + [4.0] * robot.n_arm)
    targets = unreachable_targets(robot)
    prev = np.zeros(robot.nu)
    for k in range(300):
        T = targets["10_m_away"] if (k // 60) % 2 == 0 else targets["behind_and_below_the_floor"]  # jumps
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        check_command(robot, q, cmd, info)
        assert_accelerations_hold(cmd.u, prev, a, DT, info, k)
        prev = cmd.u
        q = robot.integrate(q, cmd.u, DT)


def test_velocity_scaling_and_custom_base_limits(robot):
    cfg = ControllerConfig.from_dict({"limits": {"arm_velocity_scale": 0.5, "v_max": 0.3, "omega_max": 0.4}})
    ctrl = WholeBodyController(robot, cfg)
    q = robot.ready()
    T = unreachable_targets(robot)["10_m_away"]
    for _ in range(100):
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        assert abs(cmd.v) <= 0.3 + 1e-9 and abs(cmd.omega) <= 0.4 + 1e-9
        assert np.all(np.abs(cmd.arm) <= 0.5 * robot.arm_velocity_limit + 1e-9)
        q = robot.integrate(q, cmd.u, DT)
    assert cmd.v == pytest.approx(0.3, abs=1e-6)  # drives at the (reduced) limit


class _SlowBase(RowLimit):
    """A user row limit written in place: ``v <= 0.05`` once the tcp is below 0.9 m."""

    name = "slow_base"
    n_rows = 1

    def fill_inequalities(self, G, h, state, dt, previous):
        if state.pose(state.robot.frames.tcp)[2, 3] > 0.9:
            return False
        G[0, 0], h[0] = 1.0, 0.05
        return True


class _SlowBaseRows(FloorClearance):
    """A floor limit whose own ``inequalities`` returns one row (``v <= 0.05``): it is stacked
    as returned, not given a slot."""

    name = "slow_base"

    def inequalities(self, state, dt, previous):
        G = np.zeros((1, state.robot.nu))
        G[0, 0] = 1.0
        return G, np.array([0.05])


@pytest.mark.parametrize("limit", ["row_limit", "overridden"])
def test_user_row_limits_bind_and_are_named(robot, limit):
    ctrl = WholeBodyController(robot)
    lim = _SlowBase() if limit == "row_limit" else _SlowBaseRows(robot, ["tool0"])
    ctrl.add_limit(lim)
    q = robot.ready()
    T = robot.pose(robot.frames.tcp, q)
    T[0, 3] += 1.0  # ahead: the base drives forward
    cmd, info = ctrl.step(q, Targets(tcp=T), DT)
    assert info.ok and cmd.v == pytest.approx(0.05, abs=1e-6)
    assert any(a.startswith("slow_base") for a in info.active_limits), info.active_limits
    # Its (G, h) as a plain limit are its one row; without it the base goes faster.
    G, h = lim.inequalities(KinematicState(robot, q), DT, np.zeros(robot.nu))
    assert G.shape == (1, robot.nu) and h[0] == 0.05
    ctrl.remove_limit("slow_base")
    cmd, info = ctrl.step(q, Targets(tcp=T), DT)
    assert info.ok and cmd.v > 0.1


def test_a_row_limit_without_a_row_count_is_refused(robot):
    bad = _SlowBase()
    bad.n_rows = 1.5
    ctrl = WholeBodyController(robot)
    with pytest.raises(ValueError, match="'slow_base': RowLimit.n_rows must be an int >= 0"):
        ctrl.add_limit(bad)
    assert "slow_base" not in [lim.name for lim in ctrl.limits]  # the controller is unchanged
