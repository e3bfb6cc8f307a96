"""Diffusion noise schedule: scaled-linear betas, the (truncated) forward process and the
deterministic DDIM step for a network that predicts the clean sample.

Scaled-linear schedule (Stable Diffusion / DiffusionDrive): ``beta_t = (sqrt(b0) + t/(N-1)
(sqrt(b1) - sqrt(b0)))^2`` for ``t = 0 .. N-1``, ``alpha_bar_t = prod_{s<=t} (1 - beta_s)``.
Defaults ``b0 = 1e-4``, ``b1 = 0.02``, ``N = 1000``.

Everything here is plain tensor arithmetic (torch), shape-agnostic: ``x`` is any
``(..., D)`` tensor and ``t`` an integer tensor broadcastable to ``x.shape[:-1]``, or an int.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["NoiseSchedule", "scaled_linear_betas"]


def scaled_linear_betas(n: int = 1000, beta_start: float = 1e-4, beta_end: float = 0.02) -> np.ndarray:
    """``n`` betas, linear in sqrt(beta) from ``beta_start`` to ``beta_end`` (float64)."""
    if n < 2 or not 0 < beta_start < beta_end < 1:
        raise ValueError("scaled_linear_betas needs n >= 2 and 0 < beta_start < beta_end < 1")
    return np.linspace(beta_start**0.5, beta_end**0.5, n, dtype=np.float64) ** 2


@dataclass
class NoiseSchedule:
    """A scaled-linear DDIM schedule over ``num_train_steps`` steps.

    ``alpha_bar(t)`` for ``t = -1`` is 1 (the clean sample), which is what the last DDIM
    step jumps to.
    """

    num_train_steps: int = 1000
    beta_start: float = 1e-4
    beta_end: float = 0.02

    def __post_init__(self) -> None:
        self.betas = scaled_linear_betas(self.num_train_steps, self.beta_start, self.beta_end)
        self.alphas_cumprod = np.cumprod(1.0 - self.betas)
        # index 0 <-> t = -1 (alpha_bar = 1); index t + 1 <-> t
        self._abar = torch.tensor(np.concatenate([[1.0], self.alphas_cumprod]), dtype=torch.float32)

    def alpha_bar(self, t: torch.Tensor | int) -> torch.Tensor:
        """``alpha_bar_t`` (t in -1 .. N-1), as a float32 tensor shaped like ``t``."""
        t = torch.as_tensor(t, dtype=torch.long)
        if torch.any(t < -1) or torch.any(t >= self.num_train_steps):
            raise ValueError(f"timestep out of range [-1, {self.num_train_steps - 1}]")
        return self._abar[t + 1]

    def add_noise(self, x0: torch.Tensor, t: torch.Tensor | int, noise: torch.Tensor) -> torch.Tensor:
        """Forward process ``sqrt(abar_t) x0 + sqrt(1 - abar_t) noise``; ``t`` broadcasts over
        ``x0.shape[:-1]``. At ``t = 0`` this is x0 up to a 1e-2 noise std; at ``t = -1`` exactly x0."""
        ab = self.alpha_bar(t).to(x0.dtype)
        while ab.dim() < x0.dim():
            ab = ab.unsqueeze(-1)
        return ab.sqrt() * x0 + (1.0 - ab).sqrt() * noise

    def ddim_timesteps(self, start: int, steps: int) -> list[int]:
        """``steps`` decreasing timesteps from ``start`` (inclusive), evenly spaced, ending
        above -1: e.g. ``start=49, steps=2 -> [49, 24]``; ``start=999, steps=10 -> [999, 899, ...]``."""
        if not 0 <= start < self.num_train_steps or steps < 1:
            raise ValueError("ddim_timesteps needs 0 <= start < num_train_steps and steps >= 1")
        ts = np.round(np.linspace(start, -1, steps + 1)[:-1]).astype(int)
        return [int(t) for t in ts]

    def ddim_step(self, x_t: torch.Tensor, x0_pred: torch.Tensor, t: int, t_prev: int) -> torch.Tensor:
        """Deterministic DDIM (eta = 0) update for prediction type "sample": the implied noise
        ``eps = (x_t - sqrt(abar_t) x0) / sqrt(1 - abar_t)`` is re-applied at ``t_prev``:
        ``x_prev = sqrt(abar_prev) x0 + sqrt(1 - abar_prev) eps``. ``t_prev = -1`` returns ``x0``."""
        if t_prev >= t:
            raise ValueError("ddim_step needs t_prev < t")
        if t_prev < 0:
            return x0_pred
        ab_t, ab_prev = self.alpha_bar(t).to(x_t.dtype), self.alpha_bar(t_prev).to(x_t.dtype)
        eps = (x_t - ab_t.sqrt() * x0_pred) / (1.0 - ab_t).sqrt()
        return ab_prev.sqrt() * x0_pred + (1.0 - ab_prev).sqrt() * eps
