"""The teacher's privileged observation and the true anticipation target (training only:
both read the environment's ground truth, which no deployed agent may).

The *true grasp* is the annotated grasp nearest to the base agent's ``g_cur`` (to the tcp
while there is none), on the object's true pose; its *true future* is that grasp carried
along the object's true motion ``dt``, ``2 dt``, ... ahead (what the oracle agent
predicts). The privileged group (:data:`PRIVILEGED_DIM` for the default horizon; base
frame, positions relative to the tcp, 6-D rotations, like :mod:`dynamoma.policy.features`):
the true object pose (9), its linear and angular velocity (6, m/s and rad/s), the true
grasp now (9), its true future (``horizon`` x 9), and whether the hand still holds the
object (1).
"""

from __future__ import annotations

import numpy as np

from dynamoma.control.anticipation import AnticipationConfig, anticipation_target
from dynamoma.kinematics.rotations import invert_transform, matrix_to_pose9, pose9_to_matrix, so3_log
from dynamoma.policy.features import _relative, base_frame

__all__ = ["TrueGrasp", "privileged_dim", "true_grasp", "privileged_features"]


def privileged_dim(horizon: int) -> int:
    return 9 + 6 + 9 + 9 * horizon + 1


class TrueGrasp:
    """The true grasp now (9, world), its true future (horizon x 9, world), and the object's
    true linear and angular velocity now (3 + 3, world; zero once the hand let go, when
    the motion no longer moves it)."""

    def __init__(self, now: np.ndarray, future: np.ndarray, velocity: np.ndarray, index: int) -> None:
        self.now, self.future, self.velocity, self.index = now, future, velocity, index

    def target(self, p_tcp: np.ndarray, cfg: AnticipationConfig = AnticipationConfig()) -> np.ndarray:
        """The true anticipation target ``g*`` (paper eqs. alpha, weights, target)."""
        return anticipation_target(p_tcp, self.now, self.future, cfg)[0]


def true_grasp(env, info: dict, reference: np.ndarray | None, horizon: int, dt: float, index: int | None = None,
               dt_velocity: float = 0.02) -> TrueGrasp:
    """The annotated grasp of ``env``'s object nearest to ``reference`` (4x4, world) on the
    true pose (or annotation ``index``, to skip the search), its future along the true
    motion at ``dt``, ``2 dt``, ... and the object's velocity (central differences over
    ``dt_velocity`` s)."""
    T_obj = np.asarray(info["true_object_pose"], float)
    matcher = env.matcher(info["object"])
    if index is None:
        index = max(matcher.match(reference, T_obj).index, 0) if len(matcher) else -1
    g_obj = matcher.grasps.transforms[index] if index >= 0 else invert_transform(T_obj) @ reference
    motion, t = info["motion"], float(info["time"])
    times = np.r_[t, t - dt_velocity, t + dt_velocity, t + dt * np.arange(1, horizon + 1)]
    M = motion.poses(times)
    offset = invert_transform(M[0]) @ T_obj  # motion (centre) frame -> mesh frame
    future = M[3:] @ (offset @ g_obj)
    if info.get("object_held_by_hand", True):
        vel = np.r_[(M[2, :3, 3] - M[1, :3, 3]), so3_log(M[2, :3, :3] @ M[1, :3, :3].T)] / (2 * dt_velocity)
    else:
        vel = np.zeros(6)
    return TrueGrasp(matrix_to_pose9(T_obj @ g_obj), matrix_to_pose9(future), vel, index)


def privileged_features(obs: dict, info: dict, grasp: TrueGrasp) -> np.ndarray:
    """The privileged group (module docstring), float32."""
    q = np.asarray(obs["q"], float)
    R_bw = base_frame(q)[:3, :3].T
    p_tcp = np.asarray(obs["tcp_pose"], float)[:3, 3]
    T_obj = np.asarray(info["true_object_pose"], float)
    out = np.concatenate([
        _relative(matrix_to_pose9(T_obj), R_bw, p_tcp), R_bw @ grasp.velocity[:3], R_bw @ grasp.velocity[3:],
        _relative(grasp.now, R_bw, p_tcp), _relative(grasp.future, R_bw, p_tcp).ravel(),
        [float(bool(info.get("object_held_by_hand", True)))],
    ])
    if not np.isfinite(out).all():
        raise ValueError("privileged features are not finite")
    return out.astype(np.float32)


def reference_pose(obs: dict, g_cur: np.ndarray | None) -> np.ndarray:
    """The pose whose nearest annotation is the true grasp: ``g_cur`` if any, else the tcp."""
    return pose9_to_matrix(g_cur) if g_cur is not None else np.asarray(obs["tcp_pose"], float)
