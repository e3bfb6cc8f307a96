"""Anticipation-guided target and reward (paper section 3.3, equations alpha, future weights,
target and r_fut), shared by the model-based controllers and the RL reward.

Grasp poses are 9-D ``[x, y, z, r6]`` in one frame (world, usually). The paper blends them
linearly in R^9; we do the same and project the blended 6-D rotation back onto SO(3) by
Gram-Schmidt. Because a parallel-jaw grasp equals its 180-degree flip about the approach
axis, every predicted pose is first replaced by whichever of itself and its flip is closer
to ``g_cur``, so that the blend never averages a rotation with its flipped twin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynamoma.kinematics.checks import all_finite
from dynamoma.kinematics.rotations import (
    align_grasp_flip,
    grasp_rotation_distance,
    matrix_to_r6,
    r6_to_matrix,
)

__all__ = ["AnticipationConfig", "trust_alpha", "future_weights", "anticipation_target", "future_reward"]


@dataclass(frozen=True)
class AnticipationConfig:
    """Parameters of the anticipation blend and reward.

    ``d_near``/``d_far`` (m): tcp-to-``g_cur`` distances where ``alpha`` is 0 / 1.
    ``lambda_pos`` (m) and ``lambda_rot`` (rad): length scales of ``r_fut``.
    """

    d_near: float = 0.15
    d_far: float = 0.60
    lambda_pos: float = 0.10
    lambda_rot: float = 0.50

    def __post_init__(self) -> None:
        if not 0.0 <= self.d_near < self.d_far:
            raise ValueError("AnticipationConfig needs 0 <= d_near < d_far")
        if self.lambda_pos <= 0 or self.lambda_rot <= 0:
            raise ValueError("AnticipationConfig lambdas must be positive")


def _pose9(g: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(g, dtype=float)
    if a.shape[-1:] != (9,):
        raise ValueError(f"{name} must be 9-D grasp poses [x, y, z, r6], got shape {a.shape}")
    if not all_finite(a):
        raise ValueError(f"{name} contains NaN or inf")
    return a


def trust_alpha(p_ee: np.ndarray, p_cur: np.ndarray, cfg: AnticipationConfig = AnticipationConfig()) -> float:
    """``alpha = clip((|p_ee - p_cur| - d_near) / (d_far - d_near), 0, 1)`` (eq. alpha)."""
    d = float(np.linalg.norm(np.asarray(p_ee, float) - np.asarray(p_cur, float)))
    return min(max((d - cfg.d_near) / (cfg.d_far - cfg.d_near), 0.0), 1.0)


def future_weights(alpha: float, horizon: int) -> np.ndarray:
    """``softmax((1 - alpha) * [T, T-1, ..., 1])`` over the ``horizon`` future steps."""
    if horizon < 1:
        raise ValueError("horizon must be at least 1")
    logits = (1.0 - alpha) * np.arange(horizon, 0, -1, dtype=float)
    w = np.exp(logits - logits.max())
    return w / w.sum()


def _align_to(reference_R: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Replace each pose's rotation by the closer of itself and its flip about +z."""
    out = g.copy()
    out[..., 3:] = matrix_to_r6(align_grasp_flip(r6_to_matrix(g[..., 3:]), reference_R))
    return out


def anticipation_target(
    p_ee: np.ndarray,
    g_cur: np.ndarray,
    trajectory: np.ndarray,
    cfg: AnticipationConfig = AnticipationConfig(),
) -> tuple[np.ndarray, float]:
    """Target ``g* = (1 - alpha) g_fut + alpha g_cur`` and ``alpha`` (eqs. future weights, target).

    ``p_ee``: tcp position (m); ``g_cur``: current fused grasp (9-D); ``trajectory``:
    predicted future grasps ``T_seq x 9`` (step 1 first), all in the same frame. The
    returned ``g*`` has an orthonormalised 6-D rotation.
    """
    g_cur = _pose9(g_cur, "g_cur")
    traj = _pose9(trajectory, "trajectory")
    if traj.ndim != 2 or traj.shape[0] < 1:
        raise ValueError(f"trajectory must be T_seq x 9 with T_seq >= 1, got {traj.shape}")
    alpha = trust_alpha(p_ee, g_cur[:3], cfg)
    R_cur = r6_to_matrix(g_cur[3:])
    traj = _align_to(R_cur, traj)
    g_fut = future_weights(alpha, traj.shape[0]) @ traj
    g_star = (1.0 - alpha) * g_fut + alpha * np.concatenate([g_cur[:3], matrix_to_r6(R_cur)])
    g_star[3:] = matrix_to_r6(r6_to_matrix(g_star[3:]))
    return g_star, alpha


def future_reward(T_ee: np.ndarray, g_star: np.ndarray, cfg: AnticipationConfig = AnticipationConfig()) -> float:
    """``r_fut = (exp(-|P_ee - P*| / lambda_pos) + exp(-d_rot(R_ee, R*) / lambda_rot)) / 2``.

    ``T_ee`` is the tcp's 4x4 pose; ``d_rot`` is the geodesic distance, taken to the
    closer of ``R*`` and its flip about the approach axis (the grasp symmetry).
    """
    g_star = _pose9(g_star, "g_star")
    T_ee = np.asarray(T_ee, dtype=float)
    R_star = r6_to_matrix(g_star[3:])
    d_pos = float(np.linalg.norm(T_ee[:3, 3] - g_star[:3]))
    d_rot = float(grasp_rotation_distance(T_ee[:3, :3], R_star))
    return 0.5 * (np.exp(-d_pos / cfg.lambda_pos) + np.exp(-d_rot / cfg.lambda_rot))
