"""The policy's action decoding: bounded, validated, and a zero action is the base agent."""

import numpy as np
import pytest

from dynamoma.kinematics.rotations import make_transform, rotation_distance, so3_exp
from dynamoma.policy.actions import ACTION_DIM, ActionDecoder
from dynamoma.policy.config import ActionConfig, PolicyConfig


def _base_action():
    return {"tcp_target": make_transform(so3_exp([0.1, -0.2, 0.3]), [1.0, 0.2, 0.8]), "gaze_point": np.ones(3),
            "close": False}


def test_decoding_respects_every_bound():
    cfg = ActionConfig()
    dec = ActionDecoder(cfg)
    rng = np.random.default_rng(0)
    q = np.r_[0.3, -0.2, 0.7, np.zeros(6), 0.085]
    v_base = np.array([0.2, -0.1])
    for _ in range(200):
        a = rng.normal(scale=3.0, size=ACTION_DIM)  # far outside [-1, 1]: clipped
        out = dec.decode(_base_action(), a, q, v_base, "approach")
        T0, T = _base_action()["tcp_target"], out["tcp_target"]
        assert np.linalg.norm(T[:3, 3] - T0[:3, 3]) <= cfg.max_position * np.sqrt(3) + 1e-12
        assert rotation_distance(T[:3, :3], T0[:3, :3]) <= np.radians(cfg.max_rotation_deg) * np.sqrt(3) + 1e-9
        d = out["base_command"] - v_base
        assert abs(d[0]) <= cfg.max_base_v + 1e-12 and abs(d[1]) <= cfg.max_base_omega + 1e-12
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


def test_zero_action_keeps_the_base_targets_and_inactive_phases_pass_through():
    dec = ActionDecoder()
    q = np.r_[0.0, 0.0, 0.4, np.zeros(6), 0.085]
    out = dec.decode(_base_action(), np.zeros(ACTION_DIM), q, np.array([0.1, 0.2]), "approach")
    assert np.array_equal(out["tcp_target"], _base_action()["tcp_target"])
    assert np.array_equal(out["base_command"], [0.1, 0.2])  # keep the base's own velocity
    lift = dec.decode(_base_action(), np.ones(ACTION_DIM), q, np.zeros(2), "lift")
    assert np.array_equal(lift["tcp_target"], _base_action()["tcp_target"]) and "base_command" not in lift


def test_close_vote_follows_the_rule_at_zero_and_can_override_it():
    dec = ActionDecoder(ActionConfig(close_bias=0.5))
    z = np.zeros(ACTION_DIM)
    assert dec.close_vote(True, z) and not dec.close_vote(False, z)
    veto, force = z.copy(), z.copy()
    veto[8], force[8] = -0.8, 0.8
    assert not dec.close_vote(True, veto) and dec.close_vote(False, force)


def test_move_is_the_arm_residual_of_the_decoded_target():
    dec = ActionDecoder()
    q = np.r_[0.3, -0.2, 0.7, np.zeros(6), 0.085]
    a = np.random.default_rng(1).uniform(-1, 1, ACTION_DIM)
    T0 = _base_action()["tcp_target"]
    out = dec.decode(_base_action(), a, q, np.zeros(2), "approach")
    np.testing.assert_array_equal(dec.move(T0, a, q), out["tcp_target"])
    np.testing.assert_array_equal(dec.move(T0, np.zeros(ACTION_DIM), q), T0)


@pytest.mark.parametrize("bad", [np.full(ACTION_DIM, np.nan), np.zeros(ACTION_DIM - 1), [[0.0] * 9, [0.0] * 9]])
def test_bad_actions_raise(bad):
    with pytest.raises(ValueError, match="policy action"):
        ActionDecoder().clip(bad)


def test_configs_validate_and_round_trip():
    cfg = PolicyConfig(base="lin")
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="no privileged base"):
        PolicyConfig(base="oracle")
    with pytest.raises(ValueError, match="unknown PolicyConfig keys"):
        PolicyConfig.from_dict({"bsae": "kf"})
    with pytest.raises(ValueError, match="close_bias"):
        ActionConfig(close_bias=1.0)
