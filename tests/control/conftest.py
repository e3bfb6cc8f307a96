"""Shared fixtures of the whole-body controller tests."""

import numpy as np
import pytest


@pytest.fixture(scope="session")
def robot():
    from dynamoma.kinematics.robot import RobotModel

    return RobotModel.shipped()


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def assert_accelerations_hold(robot):
    """``check(u, prev, a, dt, info, k)``: the acceleration limits ``a`` hold between the
    commands ``prev`` and ``u``, except where they yield (as documented) to a joint's
    position limit, which is then active."""
    names = ["v", "omega", *robot.arm_joints]

    def check(u, prev, a, dt, info, k=None):
        over = np.flatnonzero(np.abs(u - prev) > a * dt + 1e-9)
        at_limit = {n for n in names if any(x.startswith(f"arm_position:{n}:") for x in info.active_limits)}
        assert all(names[i] in at_limit for i in over), (k, np.abs(u - prev) / dt, info.active_limits)

    return check
