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
