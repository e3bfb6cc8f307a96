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
    """The true grasp now (9, world) and its true future (horizon x 9, world)."""

    def __init__(self, now: np.ndarray, future: np.ndarray) -> None:
        self.now, self.future = now, future

    def target(self, p_tcp: np.ndarray, cfg: AnticipationConfig = AnticipationConfig()) -> np.ndarray:
        """The true anticipation target ``g*`` (paper eqs. alpha, weights, target)."""
        return anticipation_target(p_tcp, self.now, self.future, cfg)[0]


def true_grasp(env, info: dict, reference: np.ndarray, horizon: int, dt: float) -> TrueGrasp:
    """The annotated grasp of ``env``'s object nearest to ``reference`` (4x4, world) on the
    true pose, and its future along the true motion."""
    T_obj = np.asarray(info["true_object_pose"], float)
    matcher = env.matcher(info["object"])
    m = matcher.match(reference, T_obj)
    g_obj = matcher.grasps.transforms[max(m.index, 0)] if len(matcher) else invert_transform(T_obj) @ reference
    motion, t = info["motion"], float(info["time"])
    offset = invert_transform(motion.pose(t)) @ T_obj  # motion (centre) frame -> mesh frame
    future = np.stack([motion.pose(t + dt * j) @ offset @ g_obj for j in range(1, horizon + 1)])
    return TrueGrasp(matrix_to_pose9(T_obj @ g_obj), matrix_to_pose9(future))


def privileged_features(obs: dict, info: dict, grasp: TrueGrasp, dt: float = 0.02) -> np.ndarray:
    """The privileged group (module docstring), float32."""
    q = np.asarray(obs["q"], float)
    R_bw = base_frame(q)[:3, :3].T
    p_tcp = np.asarray(obs["tcp_pose"], float)[:3, 3]
    T_obj = np.asarray(info["true_object_pose"], float)
    motion, t = info["motion"], float(info["time"])
    if info.get("object_held_by_hand", True):
        T0, T1 = motion.pose(t - dt), motion.pose(t + dt)
        v = (T1[:3, 3] - T0[:3, 3]) / (2 * dt)
        w = so3_log(T1[:3, :3] @ T0[:3, :3].T) / (2 * dt)
    else:  # let go: physics moves it, and the teacher sees it at rest in its plan
        v, w = np.zeros(3), np.zeros(3)
    out = np.concatenate([
        _relative(matrix_to_pose9(T_obj), R_bw, p_tcp), R_bw @ v, R_bw @ w,
        _relative(grasp.now, R_bw, p_tcp), _relative(grasp.future, R_bw, p_tcp).ravel(),
        [float(bool(info.get("object_held_by_hand", True)))],
    ])
    if not np.isfinite(out).all():
        raise ValueError("privileged features are not finite")
    return out.astype(np.float32)


def reference_pose(obs: dict, g_cur: np.ndarray | None) -> np.ndarray:
    """The pose whose nearest annotation is the true grasp: ``g_cur`` if any, else the tcp."""
    return pose9_to_matrix(g_cur) if g_cur is not None else np.asarray(obs["tcp_pose"], float)
