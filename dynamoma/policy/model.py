"""The policy's networks, as rsl-rl models (so its PPO and Distillation train them).

:class:`PolicyModel` is rsl-rl's ``MLPModel`` with two encoders in front of the MLP:

* a permutation-invariant set encoder of the ``grasp`` group (S_grasp): each valid row
  (position, 6-D rotation, score) goes through a shared two-layer MLP, and the rows are
  max-pooled under their mask (an empty set gives zeros);
* a small CNN of the ``vis`` group (the pooled wrist depth), trained with the policy.

Every other group (``prop``, ``pred``, ``object``, ``privileged``) is concatenated and normalised with
running statistics (rsl-rl's ``EmpiricalNormalization``); the grasp rows are normalised
per feature over the valid rows. The statistics live in the module's buffers, so they are
saved with the weights. The last layer starts at zero, so an untrained policy outputs a
zero residual (the base agent's own behaviour).
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.models import MLPModel
from rsl_rl.modules import EmpiricalNormalization
from tensordict import TensorDict

from dynamoma.policy.features import GRASP_ROW

__all__ = ["PolicyModel", "SetEncoder", "DepthEncoder"]


class SetEncoder(nn.Module):
    """Masked max-pooled encoder of a flat ``(batch, n * row)`` set whose last column in
    each row is the validity flag."""

    def __init__(self, row: int, width: int) -> None:
        super().__init__()
        self.row, self.width = row, width
        self.normalizer = EmpiricalNormalization(row - 1)
        self.net = nn.Sequential(nn.Linear(row - 1, width), nn.ELU(), nn.Linear(width, width), nn.ELU())

    def _rows(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        rows = x.reshape(x.shape[0], x.shape[1] // self.row, self.row)  # explicit: a batch may be empty
        return rows[..., :-1], rows[..., -1] > 0.5

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats, valid = self._rows(x)
        h = self.net(self.normalizer(feats))
        h = h.masked_fill(~valid[..., None], float("-inf")).amax(dim=1)
        return torch.where(torch.isfinite(h), h, torch.zeros_like(h))

    def update(self, x: torch.Tensor) -> None:
        feats, valid = self._rows(x)
        if valid.any():
            self.normalizer.update(feats[valid])


class DepthEncoder(nn.Module):
    """Two strided convolutions and a linear layer over a flat ``(batch, h * w)`` depth."""

    def __init__(self, size: tuple[int, int], width: int) -> None:
        super().__init__()
        self.size = tuple(size)
        self.net = nn.Sequential(
            nn.Conv2d(1, 16, 3, stride=2, padding=1), nn.ELU(), nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ELU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n = self.net(torch.zeros(1, 1, *self.size)).shape[1]
        self.head = nn.Sequential(nn.Linear(n, width), nn.ELU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.net(x.reshape(x.shape[0], 1, *self.size)))


class PolicyModel(MLPModel):
    """rsl-rl ``MLPModel`` with the S_grasp set encoder and the S_vis CNN (module doc).

    Extra arguments: ``set_width`` (width of both encoders), ``depth_size`` (h, w of the
    ``vis`` group), ``zero_init`` (start with a zero output).
    """

    SET_GROUP, VIS_GROUP = "grasp", "vis"

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 set_width: int = 64, depth_size: tuple[int, int] = (12, 20), zero_init: bool = True,
                 **kwargs) -> None:
        self._set_width, self._depth_size = int(set_width), tuple(depth_size)
        super().__init__(obs, obs_groups, obs_set, output_dim, **kwargs)
        groups = obs_groups[obs_set]
        self.set_encoder = SetEncoder(GRASP_ROW, self._set_width) if self.SET_GROUP in groups else None
        self.depth_encoder = DepthEncoder(self._depth_size, self._set_width) if self.VIS_GROUP in groups else None
        if zero_init:
            last = [m for m in self.mlp if isinstance(m, nn.Linear)][-1]
            nn.init.zeros_(last.weight[:output_dim])
            nn.init.zeros_(last.bias[:output_dim])

    def _flat_groups(self) -> list[str]:
        return [g for g in self.obs_groups if g not in (self.SET_GROUP, self.VIS_GROUP)]

    def _get_obs_dim(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str) -> tuple[list[str], int]:
        groups = list(obs_groups[obs_set])
        for g in groups:
            if obs[g].dim() != 2:
                raise ValueError(f"observation group {g!r} must be flat (batch, n), got {tuple(obs[g].shape)}")
        if self.SET_GROUP in groups and obs[self.SET_GROUP].shape[-1] % GRASP_ROW:
            raise ValueError(f"the grasp group's width must be a multiple of {GRASP_ROW}")
        # obs_dim is the width the normaliser sees: the flat groups only.
        return groups, sum(obs[g].shape[-1] for g in groups if g not in (self.SET_GROUP, self.VIS_GROUP))

    def _get_latent_dim(self) -> int:
        n = self.obs_dim
        n += self._set_width if self.SET_GROUP in self.obs_groups else 0
        n += self._set_width if self.VIS_GROUP in self.obs_groups else 0
        return n

    def get_latent(self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state=None) -> torch.Tensor:
        parts = []
        flat = self._flat_groups()
        if flat:
            parts.append(self.obs_normalizer(torch.cat([obs[g] for g in flat], dim=-1)))
        if self.set_encoder is not None:
            parts.append(self.set_encoder(obs[self.SET_GROUP]))
        if self.depth_encoder is not None:
            parts.append(self.depth_encoder(obs[self.VIS_GROUP]))
        return torch.cat(parts, dim=-1)

    def update_normalization(self, obs: TensorDict) -> None:
        if not self.obs_normalization:
            return
        flat = self._flat_groups()
        if flat:
            self.obs_normalizer.update(torch.cat([obs[g] for g in flat], dim=-1))
        if self.set_encoder is not None:
            self.set_encoder.update(obs[self.SET_GROUP])

    def as_jit(self) -> nn.Module:
        raise NotImplementedError("PolicyModel has no TorchScript export; load it with dynamoma.policy.checkpoint")

    def as_onnx(self, verbose: bool) -> nn.Module:
        raise NotImplementedError("PolicyModel has no ONNX export; load it with dynamoma.policy.checkpoint")
