"""Tracking a tcp target moving at 0.3 m/s along a line and a circle (base + arm).

Measured with the defaults (dt = 0.02 s, tcp gain 1), steady state = after the first 3 s:

* without feed-forward the tcp lags about one control step behind the target: 6.24 mm
  mean / 6.42 mm max on the line (0.3 m/s * 0.02 s = 6 mm) and 6.04 / 6.39 mm on the
  circle, orientation 0.03 deg (line) and 0.36 deg max (circle, whose target yaws at
  0.3 rad/s);
* with the target's twist as feed-forward (``Targets.tcp_twist``): 0.29 mm mean /
  0.52 mm max (line) and 0.06 / 0.55 mm (circle), orientation under 0.03 deg.

The bounds below keep about 30 % headroom (about 2x for the small feed-forward errors).
"""

import numpy as np
import pytest

from dynamoma.control import Targets, WholeBodyController
from dynamoma.control.moving_targets import circle_target, line_target
from dynamoma.kinematics.rotations import rotation_distance

DT = 0.02


def track(robot, f, duration, feedforward):
    ctrl = WholeBodyController(robot)
    q = robot.ready()
    n = int(round(duration / DT))
    pos, rot = [], []
    for k in range(n):
        T, tw = f(k * DT)
        cmd, info = ctrl.step(q, Targets(tcp=T, tcp_twist=tw if feedforward else None), DT)
        assert info.ok
        q = robot.integrate(q, cmd.u, DT)
        Tn, _ = f((k + 1) * DT)  # where the target is when the command has been applied
        Tc = robot.pose(robot.frames.tcp, q)
        pos.append(np.linalg.norm(Tc[:3, 3] - Tn[:3, 3]))
        rot.append(rotation_distance(Tc[:3, :3], Tn[:3, :3]))
    steady = slice(int(3.0 / DT), None)
    return np.array(pos)[steady], np.array(rot)[steady], q


@pytest.mark.parametrize(
    "shape, feedforward, pos_mean, pos_max, rot_max_deg",
    [
        ("line", False, 8e-3, 8.5e-3, 0.05),
        ("line", True, 6e-4, 1e-3, 0.05),
        ("circle", False, 8e-3, 8.5e-3, 0.5),
        ("circle", True, 2e-4, 1e-3, 0.05),
    ],
)
def test_moving_target_is_tracked_with_a_bounded_error(robot, shape, feedforward, pos_mean, pos_max, rot_max_deg):
    T0 = robot.pose(robot.frames.tcp, robot.ready())
    if shape == "line":
        f, duration = line_target(T0, speed=0.3), 12.0
    else:
        f, duration = circle_target(T0, speed=0.3, radius=1.0), 2 * np.pi / 0.3 + 3.0  # one lap
    pos, rot, q = track(robot, f, duration, feedforward)
    assert pos.mean() < pos_mean and pos.max() < pos_max, (pos.mean(), pos.max())
    assert np.degrees(rot.max()) < rot_max_deg
    if shape == "line":  # 3.6 m travelled: the base drove
        assert np.hypot(q[0], q[1]) > 3.0
    else:  # one lap of a 1 m circle that yaws with the path: the base turned round
        assert abs(q[2]) > 1.5 * np.pi


def test_lag_without_feedforward_is_one_control_step(robot):
    """The feedback-only steady-state error is the distance the target moves in one step."""
    T0 = robot.pose(robot.frames.tcp, robot.ready())
    for speed in (0.1, 0.3):
        pos, _, _ = track(robot, line_target(T0, speed=speed), 8.0, feedforward=False)
        assert pos.mean() == pytest.approx(speed * DT, rel=0.1)
