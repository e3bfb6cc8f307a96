"""The trajectory denoiser network (PyTorch), shared by the truncated (anchor) diffusion,
the vanilla diffusion and the single-mode regression predictors.

Inputs (batch B, all in the reference frame of :mod:`dynamoma.predict.features`, the
trajectories normalised): ``noisy`` (B, K, T, 9) trajectory tokens, ``t`` (B,) integer
diffusion timesteps, and the context tensors of :func:`features.stack_features`.
Outputs: the clean trajectories (B, K, T, 9), predicted as a correction added to
``noisy`` (prediction type "sample"), and K confidence logits (B, K).

Architecture:

* three context encoders, each an MLP per token: camera-pose history (H tokens + a
  learned step embedding), object/grasp-pose history (H tokens + step embedding), grasp
  candidates (a set, no order); each history encoder also emits one summary token from
  an MLP over its whole flattened, masked history (differences such as velocities are
  then one linear layer away); a learned type embedding per source;
* trajectory tokens: an MLP over each flattened noisy trajectory;
* timestep: sinusoidal embedding -> MLP -> FiLM ``x * (1 + scale) + shift`` after each layer;
* ``n_layers`` decoder layers: self-attention among the K tokens, cross-attention from them
  to the context tokens (masked entries ignored), feed-forward; pre-norm residuals;
* heads: regression MLP -> T x 9 correction; classification MLP -> 1 logit (bias set for a
  prior of 1/K).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from dynamoma.predict.features import CAM_DIM, CAND_DIM, OBJ_DIM

__all__ = ["Attention", "ModelConfig", "TrajectoryDenoiser"]


@dataclass(frozen=True)
class ModelConfig:
    """Network size: K modes, horizon T, history length H, at most M candidates, width."""

    num_modes: int = 20  # K
    horizon: int = 8  # T
    history_len: int = 12  # H
    max_candidates: int = 16  # M
    d_model: int = 64
    n_heads: int = 4
    n_layers: int = 2
    ffn_dim: int = 128
    dropout: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def _mlp(i: int, h: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, h), nn.GELU(), nn.Linear(h, o))


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 1000.0) -> torch.Tensor:
    """Sinusoidal embedding (B, dim) of integer timesteps (B,)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class Attention(nn.Module):
    """Multi-head attention with the parameters (and state-dict keys) of
    ``nn.MultiheadAttention`` (batch first), written out over
    ``scaled_dot_product_attention``: fewer operations once traced, which is what a
    batch-1 call of this small network spends its time on (the frozen sampling graph:
    592 -> 505 nodes, 1.15 -> 0.95 ms, measured back to back)."""

    def __init__(self, d: int, heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        if d % heads:
            raise ValueError(f"d_model {d} is not a multiple of n_heads {heads}")
        self.heads, self.dropout = heads, dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * d, d))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * d))
        self.out_proj = nn.Linear(d, d)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def forward(self, x: torch.Tensor, kv: torch.Tensor | None = None,
                key_padding_mask: torch.Tensor | None = None) -> torch.Tensor:
        """``x`` (B, L, d) attends to ``kv`` (B, S, d; ``x`` itself if ``None``);
        ``key_padding_mask`` (B, S), True = ignore that key."""
        B, L, d = x.shape
        if kv is None:
            q, k, v = nn.functional.linear(x, self.in_proj_weight, self.in_proj_bias).chunk(3, dim=-1)
        else:
            q = nn.functional.linear(x, self.in_proj_weight[:d], self.in_proj_bias[:d])
            k, v = nn.functional.linear(kv, self.in_proj_weight[d:], self.in_proj_bias[d:]).chunk(2, dim=-1)
        h = self.heads
        q, k, v = (a.reshape(B, -1, h, d // h).transpose(1, 2) for a in (q, k, v))
        mask = None if key_padding_mask is None else ~key_padding_mask[:, None, None, :]
        out = nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=mask,
                                                         dropout_p=self.dropout if self.training else 0.0)
        return self.out_proj(out.transpose(1, 2).reshape(B, L, d))


class _DecoderLayer(nn.Module):
    def __init__(self, d: int, heads: int, ffn: int, dropout: float) -> None:
        super().__init__()
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.self_attn = Attention(d, heads, dropout)
        self.cross_attn = Attention(d, heads, dropout)
        self.ffn = nn.Sequential(nn.Linear(d, ffn), nn.GELU(), nn.Linear(ffn, d))
        self.film = nn.Linear(d, 2 * d)
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)

    def forward(self, x, ctx, ctx_pad, temb):
        x = x + self.self_attn(self.n1(x))
        x = x + self.cross_attn(self.n2(x), ctx, key_padding_mask=ctx_pad)
        x = x + self.ffn(self.n3(x))
        scale, shift = self.film(temb).unsqueeze(1).chunk(2, dim=-1)
        return x * (1.0 + scale) + shift


class TrajectoryDenoiser(nn.Module):
    """Encoders of the camera-pose history, object-pose history and candidate set; K noisy
    trajectory tokens cross-attend to them with FiLM timestep conditioning; heads give K
    trajectories (residuals on the noisy input) and K confidence logits."""

    def __init__(self, cfg: ModelConfig = ModelConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        d, H = cfg.d_model, cfg.history_len
        self.cam_enc = _mlp(CAM_DIM, d, d)
        self.obj_enc = _mlp(OBJ_DIM, d, d)
        self.cand_enc = _mlp(CAND_DIM, d, d)
        self.cam_summary = _mlp(H * (CAM_DIM + 1), 2 * d, d)
        self.obj_summary = _mlp(H * (OBJ_DIM + 1), 2 * d, d)
        self.step_emb = nn.Parameter(torch.zeros(H, d))
        self.type_emb = nn.Parameter(torch.zeros(5, d))
        nn.init.normal_(self.step_emb, std=0.02)
        nn.init.normal_(self.type_emb, std=0.02)
        self.ctx_norm = nn.LayerNorm(d)
        self.traj_emb = _mlp(cfg.horizon * 9, d, d)
        self.time_mlp = _mlp(d, d, d)
        self.layers = nn.ModuleList(_DecoderLayer(d, cfg.n_heads, cfg.ffn_dim, cfg.dropout) for _ in range(cfg.n_layers))
        self.out_norm = nn.LayerNorm(d)
        self.reg_head = _mlp(d, d, cfg.horizon * 9)
        self.cls_head = _mlp(d, d, 1)
        nn.init.zeros_(self.reg_head[-1].weight)
        nn.init.zeros_(self.reg_head[-1].bias)
        nn.init.constant_(self.cls_head[-1].bias, -math.log(max(cfg.num_modes - 1, 1)))

    def encode_context(self, camera, obj, history_mask, candidates, candidates_mask):
        """Context tokens (B, N, d) and their padding mask (B, N), True = ignore."""
        hm = history_mask.to(camera.dtype).unsqueeze(-1)
        B = camera.shape[0]
        cam_sum = self.cam_summary(torch.cat([camera * hm, hm], -1).reshape(B, -1))
        obj_sum = self.obj_summary(torch.cat([obj * hm, hm], -1).reshape(B, -1))
        te = self.type_emb
        tokens = torch.cat(
            [
                self.cam_enc(camera) + self.step_emb + te[0],
                self.obj_enc(obj) + self.step_emb + te[1],
                self.cand_enc(candidates) + te[2],
                (cam_sum + te[3]).unsqueeze(1),
                (obj_sum + te[4]).unsqueeze(1),
            ],
            dim=1,
        )
        ones = torch.ones(B, 2, dtype=torch.bool, device=camera.device)
        valid = torch.cat([history_mask.bool(), history_mask.bool(), candidates_mask.bool(), ones], dim=1)
        return self.ctx_norm(tokens), ~valid

    def forward(self, noisy, t, context):
        """``noisy`` (B, K, T, 9), ``t`` (B,), ``context`` a dict of tensors (or a
        precomputed ``(tokens, pad)`` pair from :meth:`encode_context`)."""
        B, K, T, D = noisy.shape
        ctx, pad = context if isinstance(context, tuple) else self.encode_context(**context)
        temb = self.time_mlp(timestep_embedding(t, self.cfg.d_model))
        x = self.traj_emb(noisy.reshape(B, K, T * D))
        for layer in self.layers:
            x = layer(x, ctx, pad, temb)
        x = self.out_norm(x)
        traj = noisy + self.reg_head(x).reshape(B, K, T, D)
        logits = self.cls_head(x).squeeze(-1)
        return traj, logits
