"""The joint-limit avoidance term (``PostureConfig.limit_zone``): off by default, no effect
outside its zone, and inside it the QP unwinds a joint held at its limit through the
redundancy while the tcp stays on its target."""

import numpy as np
import pytest

from dynamoma.control import ControllerConfig, Targets, WholeBodyController
from dynamoma.control.tasks import JointLimitAvoidance

DT = 0.02
PAN = 0  # shoulder_pan_joint, limits +-pi


def _wound_up(robot) -> np.ndarray:
    """The ready posture with the shoulder pan 0.05 rad above its lower limit."""
    q = robot.ready()
    q[robot.arm_slice.start + PAN] = robot.arm_lower[PAN] + 0.05
    return q


def _controller(robot, zone: float) -> WholeBodyController:
    return WholeBodyController(robot, ControllerConfig.from_dict({"posture": {"limit_zone": zone}}))


def test_outside_the_zone_the_command_is_the_same_bit_for_bit(robot):
    q = robot.ready()
    T = robot.pose(robot.frames.tcp, q)
    T[:3, 3] += [0.1, -0.05, 0.02]
    shipped, zoned = WholeBodyController(robot), _controller(robot, 0.3)
    for _ in range(50):
        a, _ = shipped.step(q, Targets(tcp=T), DT)
        b, _ = zoned.step(q, Targets(tcp=T), DT)
        assert np.array_equal(a.u, b.u)
        q = robot.integrate(q, a.u, DT)


def test_a_joint_held_at_its_limit_is_unwound_through_the_base(robot):
    q0 = _wound_up(robot)
    T = robot.pose(robot.frames.tcp, q0)  # hold the tcp where it is
    runs = {}
    for zone in (0.0, 0.3):
        ctrl, q = _controller(robot, zone), q0.copy()
        for _ in range(100):
            cmd, info = ctrl.step(q, Targets(tcp=T), DT)
            assert info.ok
            q = robot.integrate(q, cmd.u, DT)
        runs[zone] = q
    pan = robot.arm_slice.start + PAN
    # Without the term only the weak posture task moves the pan off its limit (0.064 rad
    # after 2 s when written); with it, the pan leaves the zone's core (0.226).
    assert runs[0.0][pan] - robot.arm_lower[PAN] < 0.08
    assert runs[0.3][pan] - robot.arm_lower[PAN] > 0.15
    # ... while the base turned (the redundancy that carries it) and the tcp stayed put.
    assert abs(runs[0.3][2] - q0[2]) > 0.1
    tcp = robot.pose(robot.frames.tcp, runs[0.3])
    assert np.linalg.norm(tcp[:3, 3] - T[:3, 3]) < 0.01


def test_the_term_pushes_away_from_the_nearer_limit_only_inside_the_zone():
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    term = JointLimitAvoidance(lo, hi, zone=0.2, weight=0.5, speed=0.4)
    H, g = np.zeros(4), np.zeros(4)
    assert not term.add_to(H, g, np.array([0.0, 0.5]), 2)
    assert not H.any() and not g.any()
    assert term.add_to(H, g, np.array([-0.95, 0.99]), 2)
    assert H[0] == H[1] == 0.0 and H[2] > 0 and H[3] > H[2]
    # g = -w^2 * rate: the rate points up off the lower limit and down off the upper one.
    assert g[2] < 0 < g[3]


def test_a_zone_wider_than_half_a_joint_range_is_refused(robot):
    with pytest.raises(ValueError, match="half of every joint's range"):
        _controller(robot, 2.0)  # the shoulder lift spans 3.74 rad


@pytest.mark.parametrize("field, value", [("limit_zone", -0.1), ("limit_weight", float("nan")),
                                          ("limit_speed", "fast")])
def test_bad_settings_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        ControllerConfig.from_dict({"posture": {field: value}})
