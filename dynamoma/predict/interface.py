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

__all__ = ["History", "Prediction", "Predictor"]


@dataclass
class History:
    """Observations up to now, oldest first (H entries each, world frame).

    ``times``: seconds; ``grasps``: the fused current grasp ``g_cur`` (H x 9) at each time;
    ``object_poses`` / ``camera_poses``: H x 4 x 4 observed poses, optional for the
    model-based baselines; ``candidates``: the raw grasp candidates of the last frame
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
    """``trajectories`` K x T x 9, ``confidences`` K (sum 1), ``selected`` index."""

    trajectories: np.ndarray
    confidences: np.ndarray
    selected: int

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
