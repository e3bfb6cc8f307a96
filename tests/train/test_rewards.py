"""The training reward's terms on hand-made cases."""

import numpy as np
import pytest

from dynamoma.control.anticipation import AnticipationConfig
from dynamoma.kinematics.rotations import make_transform, matrix_to_r6, so3_exp
from dynamoma.train.rewards import RewardConfig, step_reward


def test_r_fut_is_the_paper_formula():
    cfg = RewardConfig(w_fut=1.0, w_time=0.0, anticipation=AnticipationConfig(lambda_pos=0.1, lambda_rot=0.5))
    R = so3_exp([0.0, 0.3, 0.0])
    g = np.r_[0.5, 0.0, 0.8, matrix_to_r6(R)]
    T = make_transform(R @ so3_exp([0.2, 0.0, 0.0]), [0.5, 0.03, 0.84])  # 5 cm and 0.2 rad off
    r = step_reward(cfg, T, g, True, np.zeros(9), None, None, False)
    assert r.fut == pytest.approx(0.5 * (np.exp(-0.05 / 0.1) + np.exp(-0.2 / 0.5)), rel=1e-9)
    assert step_reward(cfg, T, g, False, np.zeros(9), None, None, False).fut == 0.0  # not approaching
    assert step_reward(cfg, T, None, True, np.zeros(9), None, None, False).fut == 0.0  # no target


def test_task_terms():
    cfg = RewardConfig()
    T = np.eye(4)
    a, b = np.zeros(9), np.r_[np.ones(3), np.zeros(6)]
    held = step_reward(cfg, T, None, False, a, b, "held", False, steps_left=100)
    assert held.hold == pytest.approx(cfg.w_hold + 100 * cfg.w_fut) and held.time == -cfg.w_time
    # holding now is never worth less than hovering on the target for the rest of the episode
    hover = sum(step_reward(cfg, T, np.r_[0, 0, 0, 1, 0, 0, 0, 1, 0], True, a, a, None, False).total for _ in range(100))
    assert held.total > hover
    assert held.action_rate == pytest.approx(-cfg.w_action_rate * 3.0)
    dropped = step_reward(cfg, T, None, False, a, None, "dropped", True)
    assert dropped.failure == pytest.approx(-cfg.w_failure - cfg.w_empty_close) and dropped.hold == 0.0
    assert held.total == pytest.approx(held.fut + held.hold + held.time + held.action_rate + held.failure)
    with pytest.raises(ValueError, match="target"):
        RewardConfig(target="future")
    with pytest.raises(ValueError, match="w_hold"):
        RewardConfig(w_hold=-1.0)
