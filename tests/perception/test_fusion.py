"""Sliding-window grasp fusion: stability, merging, ageing, features."""

import numpy as np
import pytest

from dynamoma.kinematics.rotations import (
    FLIP_Z,
    grasp_distance,
    invert_transform,
    make_transform,
    matrix_to_r6,
    rotation_distance,
    so3_exp,
)
from dynamoma.perception.fusion import FusionConfig, GraspFusion
from dynamoma.perception.grasps import GraspSet

# Three true grasps in the object frame and their mean detector scores.
TRUE = np.stack([
    make_transform(so3_exp(np.array([np.pi, 0, 0])), [0.0, 0.0, 0.06]),     # from the top
    make_transform(so3_exp(np.array([0, np.pi / 2, 0])), [-0.03, 0.0, 0.0]),  # from the side
    make_transform(so3_exp(np.array([-np.pi / 2, 0, 0])), [0.0, 0.04, 0.02]),
])
SCORES = np.array([0.85, 0.55, 0.45])


def object_pose(t: int, dt: float = 0.05) -> np.ndarray:
    """A moving, slowly turning object: 0.3 m/s along x, wandering in z, 0.4 rad/s yaw."""
    s = t * dt
    return make_transform(so3_exp(np.array([0, 0, 0.4 * s])), [0.5 + 0.3 * s, 0.1, 0.8 + 0.02 * np.sin(3 * s)])


def noisy_candidates(T_wo, rng, p_detect=0.8, pos_noise=0.004, rot_noise_deg=4.0, n_outliers=3):
    T, s = [], []
    for Tg, sc in zip(TRUE, SCORES):
        if rng.random() < p_detect:
            R = so3_exp(rng.normal(scale=np.radians(rot_noise_deg), size=3)) @ Tg[:3, :3]
            if rng.random() < 0.5:
                R = R @ FLIP_Z  # detectors return either of the two symmetric poses
            T.append(T_wo @ make_transform(R, Tg[:3, 3] + rng.normal(scale=pos_noise, size=3)))
            s.append(np.clip(sc + rng.normal(scale=0.1), 0.05, 1.0))
    for _ in range(n_outliers):  # spurious detections around the object
        R = so3_exp(rng.normal(size=3))
        T.append(T_wo @ make_transform(R, rng.uniform(-0.08, 0.08, 3)))
        s.append(rng.uniform(0.1, 0.9))
    return GraspSet(np.array(T).reshape(-1, 4, 4), np.array(s), np.full(len(s), 0.05))


def test_g_cur_is_stable_on_one_grasp_of_a_moving_object():
    rng = np.random.default_rng(0)
    fusion = GraspFusion()
    locked, prev_world, prev_obj = None, None, None
    for t in range(80):
        T_wo = object_pose(t)
        out = fusion.update(noisy_candidates(T_wo, rng), T_wo)
        if t < 5:  # warm-up: min_support = 3 contributions
            continue
        assert out.valid
        g_obj = invert_transform(T_wo) @ out.g_cur
        dp, dr = grasp_distance(np.broadcast_to(g_obj, TRUE.shape), TRUE)
        k = int(np.argmin(dp + 0.05 * dr))
        locked = k if locked is None else locked
        assert k == locked  # always the same true grasp ...
        assert dp[k] < 0.01 and np.degrees(dr[k]) < 6  # ... within 1 cm and 6 degrees
        if prev_obj is not None:
            jp, jr = grasp_distance(g_obj, prev_obj)
            assert jp < 0.005 and np.degrees(jr) < 3  # small frame-to-frame jumps
            # No 180-degree flips of the 9-D target in the world frame: only the object's turn.
            assert np.degrees(rotation_distance(out.g_cur[:3, :3], prev_world[:3, :3])) < 4
        prev_world, prev_obj = out.g_cur, g_obj
    assert locked == 0  # the best-scored true grasp


def test_hysteresis_does_not_flip_between_two_similar_grasps():
    fusion = GraspFusion()
    ids = []
    for t in range(30):
        s = np.array([0.80, 0.74]) if t % 2 == 0 else np.array([0.74, 0.80])
        out = fusion.update(GraspSet(TRUE[:2], s, np.full(2, 0.05)))
        ids.append(out.g_cur_id)
    assert len(set(ids[3:])) == 1
    # A much better grasp is a cause to switch.
    for t in range(12):
        out = fusion.update(GraspSet(TRUE, np.array([0.3, 0.3, 0.95]), np.full(3, 0.05)))
    g = out.g_cur
    assert np.linalg.norm(g[:3, 3] - TRUE[2, :3, 3]) < 1e-9


def test_empty_frames_keep_the_estimate_then_age_it_out_after_window():
    W = 6
    fusion = GraspFusion(FusionConfig(window=W))
    rng = np.random.default_rng(1)
    for t in range(10):
        T_wo = object_pose(t)
        out = fusion.update(noisy_candidates(T_wo, rng, n_outliers=0, p_detect=1.0), T_wo)
    last_obj = invert_transform(object_pose(9)) @ out.g_cur
    for k in range(1, W + 1):
        T_wo = object_pose(9 + k)
        out = fusion.update(GraspSet.empty() if k % 2 else None, T_wo)
        if k < W:
            assert out.valid
            # Same grasp on the object, carried along with the object's motion.
            assert np.allclose(invert_transform(T_wo) @ out.g_cur, last_obj, atol=1e-9)
        else:
            assert not out.valid and out.g_cur is None and out.n_nodes == 0
            assert not out.mask.any()


def test_near_duplicates_merge_score_weighted_and_isolated_ones_are_not_output():
    fusion = GraspFusion(FusionConfig(min_support=3))
    base = TRUE[0]
    T = np.stack([base.copy() for _ in range(3)])
    T[0, 0, 3] += 0.01
    T[1, 0, 3] -= 0.01
    T[2] = T[2] @ make_transform(FLIP_Z, np.zeros(3))  # flipped duplicate
    far = make_transform(np.eye(3), [0.5, 0.5, 0.5])  # seen once: isolated
    dup = GraspSet(T, np.array([0.9, 0.3, 0.6]), np.full(3, 0.05))
    out = fusion.update(GraspSet.concatenate([dup, GraspSet(far[None], [0.95], [0.05])]))
    assert out.n_nodes == 2  # three near-duplicates merged into one node, plus the far one
    for _ in range(5):
        out = fusion.update(dup)
    assert out.n_nodes == 2
    fused = fusion.fused()
    assert len(fused) == 1  # the isolated node (support 1 < 3) is not output
    expected_x = (0.9 * 0.01 + 0.3 * -0.01 + 0.6 * 0.0) / 1.8 + base[0, 3]
    assert fused.positions[0, 0] == pytest.approx(expected_x)
    assert min(rotation_distance(fused.rotations[0], base[:3, :3]),
               rotation_distance(fused.rotations[0] @ FLIP_Z, base[:3, :3])) < 1e-6
    assert fused.scores[0] == pytest.approx(1.8)  # every frame in the window: sum / frames
    assert np.linalg.norm(out.g_cur[:3, 3] - fused.positions[0]) < 1e-12
    assert out.mask.sum() == 1


def test_features_are_fixed_size_sorted_canonical_and_masked():
    cfg = FusionConfig(n_features=8, min_support=1)
    fa, fb = GraspFusion(cfg), GraspFusion(cfg)
    g = GraspSet(TRUE, SCORES, np.full(3, 0.05))
    flipped = GraspSet(TRUE @ make_transform(FLIP_Z, np.zeros(3)), SCORES, np.full(3, 0.05))
    out_a, out_b = fa.update(g), fb.update(flipped)
    assert out_a.features.shape == (8, 10) and out_a.mask.dtype == bool
    assert out_a.mask.sum() == 3 and not out_a.features[3:].any()
    assert np.all(np.diff(out_a.features[:3, 9]) <= 0)
    assert np.allclose(out_a.features, out_b.features)  # symmetric inputs, same feature
    # Another reference frame moves the positions and rotations.
    T_ref = make_transform(so3_exp(np.array([0, 0, 0.5])), [1.0, 2.0, 0.0])
    feats, mask = fa.features(T_world_ref=T_ref)
    p = invert_transform(T_ref) @ np.r_[TRUE[0, :3, 3], 1.0]
    assert np.allclose(feats[0, :3], p[:3])
    r6 = feats[0, 3:9]
    R_ref = invert_transform(T_ref)[:3, :3] @ TRUE[0, :3, :3]
    assert np.allclose(r6, matrix_to_r6(R_ref)) or np.allclose(r6, matrix_to_r6(R_ref @ FLIP_Z))


def test_reset_and_bad_input():
    fusion = GraspFusion()
    fusion.update(GraspSet(TRUE, SCORES, np.full(3, 0.05)))
    fusion.reset()
    assert fusion.frame_index == 0 and not fusion.update(None).valid
    bad = np.eye(4)
    bad[1, 1] = np.nan
    with pytest.raises(ValueError):
        fusion.update(None, bad)
    with pytest.raises(ValueError):
        FusionConfig(window=0)
