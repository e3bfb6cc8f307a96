"""Grasp-pose matching for the GraspSR metric.

A tcp pose *matches* an object's dense annotations when some annotated grasp, moved by
the object's pose, is within ``pos_tol`` (m) and ``rot_tol`` (rad) of it, the rotation
distance being symmetric under the 180-degree flip about the approach axis
(:func:`dynamoma.kinematics.rotations.grasp_rotation_distance`).

The *nearest* annotated grasp is the one minimising ``max(dp / pos_tol, dr / rot_tol)``:
the pose matches exactly when that value is <= 1, and the reported ``position_error`` and
``rotation_error`` are that grasp's. One query computes the position distance to every
grasp and the rotation distance only to those that can still be the nearest (in the
training environment's queries, a median of 1 % of them); the answer is the full search's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynamoma.kinematics.checks import all_finite
from dynamoma.kinematics.rotations import grasp_rotation_distance, invert_transform
from dynamoma.perception.grasps import GraspSet

__all__ = ["GraspMatch", "GraspMatcher", "symmetric_rotation_distances"]

#: Grasps nearest in position whose full distance bounds :meth:`GraspMatcher.match`'s search.
PRUNE_SEED = 16


def symmetric_rotation_distances(R_set: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Geodesic distances (rad) from ``R`` (3, 3) to each of ``R_set`` (N, 3, 3), taking
    the smaller of ``R_i`` and ``R_i @ FLIP_Z``."""
    return grasp_rotation_distance(np.asarray(R_set, float), np.asarray(R, float)[None])


@dataclass(frozen=True)
class GraspMatch:
    """Result of :meth:`GraspMatcher.match`: ``index`` of the nearest annotated grasp
    (-1 if there are none), its ``position_error`` (m) and ``rotation_error`` (rad), the
    normalised distance ``max(dp/pos_tol, dr/rot_tol)`` and ``success`` (<= 1)."""

    index: int
    position_error: float
    rotation_error: float
    normalized: float
    success: bool


class GraspMatcher:
    """Nearest-annotated-grasp queries for one object.

    ``grasps``: the object's annotations in the object frame (e.g.
    ``load_annotations(name).grasps``).
    """

    def __init__(self, grasps: GraspSet, pos_tol: float = 0.10, rot_tol: float = np.radians(10.0)) -> None:
        if pos_tol <= 0 or rot_tol <= 0:
            raise ValueError("pos_tol and rot_tol must be positive")
        self.grasps = grasps
        self.pos_tol = float(pos_tol)
        self.rot_tol = float(rot_tol)
        self._p = np.ascontiguousarray(grasps.positions)
        self._R = np.ascontiguousarray(grasps.rotations)
        self._z = np.ascontiguousarray(self._R[:, :, 2])  # approach axes

    @classmethod
    def for_object(cls, name: str, cache_dir=None, seed: int = 0, **kwargs) -> "GraspMatcher":
        """Matcher over a registry object's cached annotations (built on a cache miss)."""
        from dynamoma.perception.annotations import load_annotations

        return cls(load_annotations(name, cache_dir=cache_dir, seed=seed).grasps, **kwargs)

    def __len__(self) -> int:
        return len(self.grasps)

    @staticmethod
    def _tcp_in_object(T_world_tcp: np.ndarray, T_world_object: np.ndarray | None) -> np.ndarray:
        T = np.asarray(T_world_tcp, float)
        if T.shape != (4, 4) or not all_finite(T):
            raise ValueError("T_world_tcp must be a finite 4x4 transform")
        if T_world_object is not None:
            T = invert_transform(np.asarray(T_world_object, float)) @ T
        return T

    def distances(self, T_world_tcp: np.ndarray, T_world_object: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Position (m) and symmetric rotation (rad) distances (N,) to every annotated grasp.

        ``T_world_tcp``: the tcp pose; ``T_world_object``: the object's pose (identity if
        ``None``, i.e. the tcp pose is already in the object frame).
        """
        T = self._tcp_in_object(T_world_tcp, T_world_object)
        dp = np.linalg.norm(self._p - T[:3, 3], axis=1)
        dr = symmetric_rotation_distances(self._R, T[:3, :3])
        return dp, dr

    def match(self, T_world_tcp: np.ndarray, T_world_object: np.ndarray | None = None,
              pos_tol: float | None = None, rot_tol: float | None = None) -> GraspMatch:
        """The nearest annotated grasp (see the module docstring) and whether it matches."""
        pt = self.pos_tol if pos_tol is None else float(pos_tol)
        rt = self.rot_tol if rot_tol is None else float(rot_tol)
        if len(self) == 0:
            T = np.asarray(T_world_tcp, float)
            if T.shape != (4, 4) or not all_finite(T):
                raise ValueError("T_world_tcp must be a finite 4x4 transform")
            return GraspMatch(-1, float("inf"), float("inf"), float("inf"), False)
        T = self._tcp_in_object(T_world_tcp, T_world_object)
        dp = np.linalg.norm(self._p - T[:3, 3], axis=1)
        # The rotation distances cost five times the positions: bound the nearest grasp's
        # normalised distance by the best of the PRUNE_SEED nearest in position, and
        # compute rotations only for grasps whose lower bound is within it: dp / pos_tol,
        # and the angle between the approach axes (no larger than the rotation distance,
        # flip included) over rot_tol. No other grasp can be nearer, so the answer (ties
        # to the first index included) is the full search's.
        sp = dp / pt
        seed = np.argpartition(dp, PRUNE_SEED)[:PRUNE_SEED] if len(dp) > PRUNE_SEED else slice(None)
        bound = float(np.maximum(sp[seed], symmetric_rotation_distances(self._R[seed], T[:3, :3]) / rt).min())
        keep = sp <= bound
        if bound * rt < np.pi:
            keep &= self._z @ T[:3, 2] >= np.cos(bound * rt) - 1e-9
        idx = np.flatnonzero(keep)
        dr = symmetric_rotation_distances(self._R[idx], T[:3, :3])
        norm = np.maximum(sp[idx], dr / rt)
        j = int(np.argmin(norm))
        i = int(idx[j])
        return GraspMatch(i, float(dp[i]), float(dr[j]), float(norm[j]), bool(norm[j] <= 1.0))

    def success(self, T_world_tcp: np.ndarray, T_world_object: np.ndarray | None = None,
                pos_tol: float | None = None, rot_tol: float | None = None) -> bool:
        """GraspSR test: some annotated grasp within ``pos_tol`` and ``rot_tol``."""
        return self.match(T_world_tcp, T_world_object, pos_tol, rot_tol).success
