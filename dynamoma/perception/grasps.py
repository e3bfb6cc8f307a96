"""A set of parallel-jaw grasps: the one container every perception module returns.

A grasp is a tcp pose (4x4, frame convention of the project: origin midway between the
finger pads, +z = approach, +y = closing direction, x = y x z), a score in [0, 1] (higher
is better) and a width (m, distance between the two contacts). The frame the poses are
expressed in is the caller's business: annotations are in the object (mesh) frame, the
detector returns the frame of the input points, fusion returns the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynamoma.kinematics.checks import all_finite
from dynamoma.kinematics.rotations import FLIP_Z, align_grasp_flip, matrix_to_pose9, pose9_to_matrix

__all__ = ["GraspSet", "canonical_grasp_rotation", "align_grasp_rotation"]


def canonical_grasp_rotation(R: np.ndarray) -> np.ndarray:
    """Pick one of the two equivalent rotations ``R`` and ``R @ FLIP_Z`` (batch allowed).

    The representative has the x axis's last non-zero component (z first, then y, then x)
    positive, so the same physical grasp always gets the same 6-D rotation.
    """
    R = np.asarray(R, dtype=float)
    x = R[..., :, 0]
    key = np.where(np.abs(x[..., 2]) > 1e-9, x[..., 2], np.where(np.abs(x[..., 1]) > 1e-9, x[..., 1], x[..., 0]))
    flip = key < 0
    return np.where(flip[..., None, None], R @ FLIP_Z, R)


#: Of ``R`` and ``R @ FLIP_Z``, the one closer to a reference (see ``rotations``).
align_grasp_rotation = align_grasp_flip


@dataclass
class GraspSet:
    """``N`` grasps: ``transforms`` (N, 4, 4) tcp poses, ``scores`` (N,), ``widths`` (N,) m."""

    transforms: np.ndarray
    scores: np.ndarray
    widths: np.ndarray

    def __post_init__(self) -> None:
        T = np.asarray(self.transforms, dtype=float)
        if T.size == 0:
            T = T.reshape(0, 4, 4)
        if T.ndim != 3 or T.shape[1:] != (4, 4):
            raise ValueError(f"transforms must have shape (N, 4, 4), got {T.shape}")
        n = T.shape[0]
        s = np.asarray(self.scores, dtype=float).reshape(-1)
        w = np.asarray(self.widths, dtype=float).reshape(-1)
        if s.shape != (n,) or w.shape != (n,):
            raise ValueError(f"scores and widths must have shape ({n},), got {s.shape} and {w.shape}")
        for name, a in (("transforms", T), ("scores", s), ("widths", w)):
            if not all_finite(a):
                raise ValueError(f"GraspSet {name} contains NaN or inf")
        self.transforms, self.scores, self.widths = T, s, w

    # --- construction -------------------------------------------------------------
    @classmethod
    def empty(cls) -> "GraspSet":
        """A set with no grasps."""
        return cls(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0))

    @classmethod
    def from_poses9(cls, poses9: np.ndarray, scores: np.ndarray, widths: np.ndarray) -> "GraspSet":
        """From 9-D poses ``[x, y, z, r6]`` (N, 9)."""
        p = np.asarray(poses9, dtype=float).reshape(-1, 9)
        T = pose9_to_matrix(p) if len(p) else np.zeros((0, 4, 4))
        return cls(T, scores, widths)

    @classmethod
    def concatenate(cls, sets: "list[GraspSet]") -> "GraspSet":
        """All grasps of ``sets`` in order."""
        sets = [s for s in sets if len(s)]
        if not sets:
            return cls.empty()
        return cls(
            np.concatenate([s.transforms for s in sets]),
            np.concatenate([s.scores for s in sets]),
            np.concatenate([s.widths for s in sets]),
        )

    # --- access ---------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.transforms.shape[0])

    def __getitem__(self, index) -> "GraspSet":
        idx = np.arange(len(self))[index]
        idx = np.atleast_1d(idx)
        return GraspSet(self.transforms[idx], self.scores[idx], self.widths[idx])

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) tcp positions (m)."""
        return self.transforms[:, :3, 3]

    @property
    def rotations(self) -> np.ndarray:
        """(N, 3, 3) tcp rotations (columns x, y = closing, z = approach)."""
        return self.transforms[:, :3, :3]

    @property
    def approach(self) -> np.ndarray:
        """(N, 3) unit approach directions (tcp +z)."""
        return self.transforms[:, :3, 2]

    @property
    def closing(self) -> np.ndarray:
        """(N, 3) unit closing directions (tcp +y, sign arbitrary by symmetry)."""
        return self.transforms[:, :3, 1]

    @property
    def poses9(self) -> np.ndarray:
        """(N, 9) poses ``[x, y, z, r6]``."""
        if len(self) == 0:
            return np.zeros((0, 9))
        return matrix_to_pose9(self.transforms)

    # --- operations -------------------------------------------------------------------
    def transformed(self, T: np.ndarray) -> "GraspSet":
        """The same grasps expressed in another frame: ``T @ transforms`` (T is 4x4)."""
        T = np.asarray(T, dtype=float)
        if T.shape != (4, 4) or not all_finite(T):
            raise ValueError(f"T must be a finite 4x4 transform, got shape {T.shape}")
        return GraspSet(T @ self.transforms, self.scores.copy(), self.widths.copy())

    def sorted(self) -> "GraspSet":
        """Sorted by decreasing score (stable)."""
        return self[np.argsort(-self.scores, kind="stable")]

    def top(self, n: int) -> "GraspSet":
        """The ``n`` best-scored grasps."""
        return self.sorted()[: max(int(n), 0)]

    def canonical(self) -> "GraspSet":
        """The same grasps with the canonical one of the two symmetric rotations."""
        T = self.transforms.copy()
        if len(self):
            T[:, :3, :3] = canonical_grasp_rotation(T[:, :3, :3])
        return GraspSet(T, self.scores.copy(), self.widths.copy())

    # --- storage --------------------------------------------------------------------------
    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """Arrays for ``np.savez`` (``poses9``, ``scores``, ``widths``)."""
        return {prefix + "poses9": self.poses9, prefix + "scores": self.scores, prefix + "widths": self.widths}

    @classmethod
    def from_arrays(cls, arrays, prefix: str = "") -> "GraspSet":
        """Inverse of :meth:`to_arrays`."""
        return cls.from_poses9(arrays[prefix + "poses9"], arrays[prefix + "scores"], arrays[prefix + "widths"])

    def __repr__(self) -> str:
        if len(self) == 0:
            return "GraspSet(0 grasps)"
        return f"GraspSet({len(self)} grasps, best score {self.scores.max():.3f})"
