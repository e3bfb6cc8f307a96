import numpy as np
import pytest

from dynamoma.control.anticipation import (
    AnticipationConfig,
    anticipation_target,
    future_reward,
    future_weights,
    trust_alpha,
)
from dynamoma.kinematics.rotations import FLIP_Z, make_transform, matrix_to_r6, r6_to_matrix, so3_exp

CFG = AnticipationConfig(d_near=0.1, d_far=0.5)


def _g(p, R=np.eye(3)):
    return np.concatenate([p, matrix_to_r6(R)])


def test_alpha_is_the_clipped_ramp():
    assert trust_alpha([0, 0, 0], [0.05, 0, 0], CFG) == 0.0
    assert trust_alpha([0, 0, 0], [0.3, 0, 0], CFG) == pytest.approx(0.5)
    assert trust_alpha([0, 0, 0], [2.0, 0, 0], CFG) == 1.0


def test_future_weights_follow_the_paper():
    T = 8
    assert np.allclose(future_weights(1.0, T), np.full(T, 1 / T))  # far: uniform
    w = future_weights(0.0, T)  # near: softmax([T..1]) favours the first step
    assert np.all(np.diff(w) < 0) and w[0] == pytest.approx(np.exp(T) / np.exp(np.arange(T, 0, -1)).sum())
    assert np.isclose(w.sum(), 1.0)


def test_target_far_is_current_and_near_is_future():
    g_cur = _g([1.0, 0, 0.8])
    traj = np.stack([_g([1.0 + 0.02 * (j + 1), 0, 0.8]) for j in range(8)])
    g_far, a_far = anticipation_target([0.0, 0, 0.8], g_cur, traj, CFG)
    assert a_far == 1.0 and np.allclose(g_far, g_cur)
    g_near, a_near = anticipation_target([1.0, 0, 0.8], g_cur, traj, CFG)
    w = future_weights(0.0, 8)
    assert a_near == 0.0 and np.allclose(g_near[:3], w @ traj[:, :3])
    # Half way: the linear interpolation of the two.
    p_ee = [0.7, 0, 0.8]
    g_mid, a = anticipation_target(p_ee, g_cur, traj, CFG)
    g_fut = future_weights(a, 8) @ traj
    assert np.allclose(g_mid[:3], (1 - a) * g_fut[:3] + a * g_cur[:3])


def test_flipped_predictions_are_aligned_before_blending():
    R = so3_exp([0.2, -0.1, 0.4])
    g_cur = _g([0.5, 0, 0.8], R)
    traj = np.stack([_g([0.5, 0, 0.8], R @ FLIP_Z if j % 2 else R) for j in range(6)])
    g_star, _ = anticipation_target([0.5, 0, 0.8], g_cur, traj, CFG)
    assert np.allclose(r6_to_matrix(g_star[3:]), R, atol=1e-9)


def test_reward_is_one_on_target_and_decays():
    R = so3_exp([0.3, 0.2, -0.1])
    g = _g([0.4, 0.1, 0.9], R)
    assert future_reward(make_transform(R, [0.4, 0.1, 0.9]), g) == pytest.approx(1.0)
    assert future_reward(make_transform(R @ FLIP_Z, [0.4, 0.1, 0.9]), g) == pytest.approx(1.0)
    cfg = AnticipationConfig()
    r = future_reward(make_transform(R, [0.5, 0.1, 0.9]), g, cfg)
    assert r == pytest.approx(0.5 * (np.exp(-0.1 / cfg.lambda_pos) + 1.0))


def test_bad_input():
    with pytest.raises(ValueError, match="NaN"):
        anticipation_target([0, 0, 0], _g([np.nan, 0, 0]), np.zeros((3, 9)) + _g([0, 0, 0]))
    with pytest.raises(ValueError, match="9-D"):
        anticipation_target([0, 0, 0], np.zeros(7), np.zeros((3, 9)))
    with pytest.raises(ValueError, match="d_near"):
        AnticipationConfig(d_near=0.5, d_far=0.2)
