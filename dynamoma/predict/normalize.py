"""Affine normaliser of trajectories (or any feature array) to roughly [-1, 1].

``x_n = (x - offset) / scale`` elementwise over the trailing shape (e.g. T x 9). Fitted on
data as the centre and half-width of the [``lo_pct``, ``hi_pct``] percentile range of every
element (robust to outliers), with ``scale >= min_scale`` so near-constant elements do not
blow up. Saved in the checkpoint as two arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RangeNormalizer"]


@dataclass
class RangeNormalizer:
    """Affine map ``(x - offset) / scale`` of trajectory elements to about [-1, 1]."""

    offset: np.ndarray
    scale: np.ndarray

    def __post_init__(self) -> None:
        self.offset = np.asarray(self.offset, dtype=np.float32)
        self.scale = np.asarray(self.scale, dtype=np.float32)
        if self.offset.shape != self.scale.shape:
            raise ValueError("RangeNormalizer offset and scale shapes differ")
        if not (np.all(np.isfinite(self.offset)) and np.all(np.isfinite(self.scale)) and np.all(self.scale > 0)):
            raise ValueError("RangeNormalizer needs finite offsets and positive finite scales")

    @classmethod
    def fit(cls, data: np.ndarray, lo_pct: float = 1.0, hi_pct: float = 99.0, min_scale: float = 1e-3) -> "RangeNormalizer":
        """Fit on ``data`` shaped (N, *shape)."""
        data = np.asarray(data, dtype=np.float64)
        if data.ndim < 2 or len(data) == 0:
            raise ValueError("RangeNormalizer.fit needs (N, ...) data with N >= 1")
        lo, hi = np.percentile(data, lo_pct, axis=0), np.percentile(data, hi_pct, axis=0)
        return cls(offset=(hi + lo) / 2.0, scale=np.maximum((hi - lo) / 2.0, min_scale))

    @classmethod
    def identity(cls, shape: tuple[int, ...]) -> "RangeNormalizer":
        return cls(np.zeros(shape), np.ones(shape))

    def normalize(self, x):
        return (x - self._like(self.offset, x)) / self._like(self.scale, x)

    def denormalize(self, x):
        return x * self._like(self.scale, x) + self._like(self.offset, x)

    @staticmethod
    def _like(a: np.ndarray, x):
        if isinstance(x, np.ndarray):
            return a.astype(x.dtype, copy=False)
        import torch

        return torch.as_tensor(a, dtype=x.dtype, device=x.device)

    def state_dict(self) -> dict:
        return {"offset": self.offset.copy(), "scale": self.scale.copy()}

    @classmethod
    def from_state_dict(cls, d: dict) -> "RangeNormalizer":
        return cls(np.asarray(d["offset"]), np.asarray(d["scale"]))
