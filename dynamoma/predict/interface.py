"""The interface every grasp-trajectory predictor implements.

A predictor sees a short history of observations and returns K candidate future grasp
trajectories (K x T_seq x 9, 9-D poses ``[x, y, z, r6]`` in the world frame, step 1 =
one control step ahead), their confidences (K, summing to 1) and the index of the one
it selects. Model-based baselines return K = 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from dynamoma.kinematics.rotations import pose9_to_matrix

__all__ = ["History", "Prediction", "Predictor", "as_transforms"]


@dataclass
class History:
    """Observations up to now, oldest first (H entries each, world frame).

    ``times``: seconds; ``grasps``: the fused current grasp ``g_cur`` (H x 9) at each time;
    ``object_poses`` / ``camera_poses``: observed poses, H x 4 x 4 or 9-D H x 9 (see
    :func:`as_transforms`), needed by the learned predictors and the object-twist
    extrapolation; ``candidates``: the raw grasp candidates of the last frame
    (M x 10: 9-D pose + score), optional.
    """

    times: np.ndarray
    grasps: np.ndarray
    object_poses: np.ndarray | None = None
    camera_poses: np.ndarray | None = None
    candidates: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=float)
        self.grasps = np.asarray(self.grasps, dtype=float)
        if self.times.ndim != 1 or self.grasps.shape != (len(self.times), 9):
            raise ValueError(
                f"History needs times (H,) and grasps (H, 9); got {self.times.shape} and {self.grasps.shape}"
            )
        if len(self.times) and np.any(np.diff(self.times) <= 0):
            raise ValueError("History times must be strictly increasing")


@dataclass
class Prediction:
    """``trajectories`` K x T x 9, ``confidences`` K (sum 1), ``selected`` index; ``risks``
    (K, m): each mode's Bayes risk, from a predictor that selects by it (else ``None``)."""

    trajectories: np.ndarray
    confidences: np.ndarray
    selected: int
    risks: np.ndarray | None = None

    @property
    def best(self) -> np.ndarray:
        """The selected trajectory, T x 9."""
        return self.trajectories[self.selected]


class Predictor(Protocol):
    """Anything with ``horizon`` (T_seq), ``dt`` (s between predicted steps) and ``predict``."""

    horizon: int
    dt: float

    def predict(self, history: History) -> Prediction:  # pragma: no cover - protocol
        ...


def as_transforms(poses) -> np.ndarray:
    """History poses as (H, 4, 4) transforms, from (H, 4, 4) or 9-D (H, 9) rows; rows with
    NaN stay NaN."""
    poses = np.asarray(poses, dtype=float)
    if poses.ndim == 3 and poses.shape[1:] == (4, 4):
        return poses
    if poses.ndim == 2 and poses.shape[1] == 9:
        out = np.full((len(poses), 4, 4), np.nan)
        ok = np.all(np.isfinite(poses), axis=1)
        if ok.any():
            out[ok] = pose9_to_matrix(poses[ok])
        return out
    raise ValueError(f"poses must be (H, 4, 4) or (H, 9), got {poses.shape}")
