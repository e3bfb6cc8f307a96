"""The learned predictor's core: network + schedule + normaliser + anchors, with the
training objective and the batched sampler of each method.

Methods (``DiffusionConfig.method``):

* ``"truncated"`` (the paper's): training noises the K anchors with
  ``t ~ U{0 .. T_trunc - 1}``; inference noises the anchors at ``t = T_trunc - 1`` and runs
  ``infer_steps`` (2) DDIM steps ``infer_stride`` (1) training timesteps apart, e.g.
  ``49 -> 48 -> clean``. As in DiffusionDrive, whose scheduler runs on the full 1000-step
  grid, each step moves one training timestep: the truncated model has only ever seen
  noisy *anchors*, and a long DDIM jump (``49 -> 24``) feeds it a half-denoised input
  from outside that distribution (on the overfit test set this doubled the error);
* ``"vanilla"`` (ablation): the same network started from pure Gaussian noise; training
  noises K copies of the truth with ``t ~ U{0 .. 999}``; inference runs a
  ``vanilla_steps``-step DDIM schedule from ``t = 999``;
* ``"regression"`` (single mode, K = 1): one zero trajectory token at ``t = 0``, no noise,
  one forward pass.

Noisy inputs are clamped to ``[-clip, clip]`` (normalised units) in training and inference.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from dynamoma.predict.losses import closest_anchor_torch, multimode_loss
from dynamoma.predict.model import TrajectoryDenoiser
from dynamoma.predict.normalize import RangeNormalizer
from dynamoma.predict.schedule import NoiseSchedule
from dynamoma.predict.selection import confidences

__all__ = ["DiffusionConfig", "PredictorCore", "Sampler", "METHODS", "CONTEXT_KEYS"]

METHODS = ("truncated", "vanilla", "regression")
CONTEXT_KEYS = ("camera", "obj", "history_mask", "candidates", "candidates_mask")  # encode_context's order


@dataclass(frozen=True)
class DiffusionConfig:
    """Diffusion and loss settings: ``method`` (``truncated`` = anchor-based, ``vanilla`` =
    from pure noise, ``regression`` = single mode), the scaled-linear schedule (1000 steps,
    beta 1e-4 .. 0.02), ``trunc_steps`` = T_trunc, DDIM ``infer_steps``, and the loss terms."""

    method: str = "truncated"
    num_train_steps: int = 1000
    beta_start: float = 1e-4
    beta_end: float = 0.02
    trunc_steps: int = 50  # T_trunc
    infer_steps: int = 2
    infer_stride: int = 1
    vanilla_steps: int = 10
    clip: float = 2.0
    cls_weight: float = 1.0
    # positive-mode assignment (truncated): "full" = Euclidean over all normalised elements;
    # "position" = Euclidean over the positions in metres (what ADE measures)
    assign: str = "full"
    # what the confidences learn to pick: "anchor" = the assigned (positive) mode;
    # "prediction" = the mode whose *prediction* has the smallest position error (m)
    cls_target: str = "anchor"
    cls_loss: str = "bce"
    # which mode ``select`` returns: "argmax" = the most confident; "risk" = the mode with the
    # smallest expected position distance (m) to the others under the confidences (the
    # minimum-Bayes-risk choice; no ground truth involved)
    select: str = "argmax"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if not 1 <= self.trunc_steps <= self.num_train_steps:
            raise ValueError("trunc_steps must be in [1, num_train_steps]")
        if self.assign not in ("full", "position"):
            raise ValueError(f"assign must be 'full' or 'position', got {self.assign!r}")
        if self.cls_target not in ("anchor", "prediction"):
            raise ValueError(f"cls_target must be 'anchor' or 'prediction', got {self.cls_target!r}")
        if self.select not in ("argmax", "risk"):
            raise ValueError(f"select must be 'argmax' or 'risk', got {self.select!r}")
        if self.cls_loss not in ("bce", "focal"):
            raise ValueError(f"cls_loss must be 'bce' or 'focal', got {self.cls_loss!r}")

    def to_dict(self) -> dict:
        return asdict(self)


class PredictorCore:
    """Everything a learned predictor needs besides feature extraction. ``anchors`` are
    (K, T, 9) in normalised units (required for ``"truncated"``)."""

    def __init__(self, model: TrajectoryDenoiser, diffusion: DiffusionConfig, normalizer: RangeNormalizer,
                 anchors: torch.Tensor | None) -> None:
        self.model, self.cfg, self.normalizer = model, diffusion, normalizer
        self.schedule = NoiseSchedule(diffusion.num_train_steps, diffusion.beta_start, diffusion.beta_end)
        K, T = model.cfg.num_modes, model.cfg.horizon
        if diffusion.method == "truncated":
            if anchors is None or tuple(anchors.shape) != (K, T, 9):
                raise ValueError(f"the truncated method needs anchors of shape {(K, T, 9)}, got "
                                 f"{None if anchors is None else tuple(anchors.shape)}")
        if diffusion.method == "regression" and K != 1:
            raise ValueError("the regression method needs num_modes = 1")
        self.anchors = None if anchors is None else torch.as_tensor(anchors, dtype=torch.float32)
        # per-element weights (T, 9) that turn normalised differences into metres on the
        # positions and ignore the rotations (for "position" assignment / cls targets)
        scale = torch.as_tensor(normalizer.denormalize(np.ones((T, 9))) - normalizer.denormalize(np.zeros((T, 9))),
                                dtype=torch.float32)
        self.pos_weight = torch.zeros(T, 9)
        self.pos_weight[:, :3] = scale[:, :3]

    def position_error(self, pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
        """Mean position error (m) over the horizon (B, K) of normalised ``pred`` (B, K, T, 9)
        to normalised ``gt`` (B, T, 9)."""
        d = ((pred - gt[:, None]) * self.pos_weight)[..., :3]
        return d.norm(dim=-1).mean(-1)

    @staticmethod
    def confidences(logits, temperature: float = 1.0):
        """Confidences (B, K) summing to 1 (float64 tensor): :func:`dynamoma.predict.selection.confidences`."""
        return torch.from_numpy(confidences(torch.as_tensor(logits).double().numpy(), temperature))

    def select(self, traj: torch.Tensor, logits: torch.Tensor, rule: str | None = None) -> torch.Tensor:
        """Index (B,) of the selected mode of normalised ``traj`` (B, K, T, 9)."""
        rule = rule or self.cfg.select
        if rule == "argmax" or traj.shape[1] == 1:
            return logits.argmax(-1)
        p = self.confidences(logits).to(traj.dtype)
        pos = (traj * self.pos_weight)[..., :3]  # metres, up to a per-element offset
        d = (pos[:, :, None] - pos[:, None]).norm(dim=-1).mean(-1)  # B, K, K
        return (d * p[:, None, :]).sum(-1).argmin(-1)

    def assign_positive(self, gt: torch.Tensor) -> torch.Tensor:
        """Index (B,) of the positive anchor of each normalised ``gt`` (B, T, 9)."""
        if self.cfg.assign == "position":
            return closest_anchor_torch(gt * self.pos_weight, self.anchors * self.pos_weight)
        return closest_anchor_torch(gt, self.anchors)

    @property
    def method(self) -> str:
        return self.cfg.method

    def _clamp(self, x):
        return x.clamp(-self.cfg.clip, self.cfg.clip)

    # ------------------------------------------------------------------ training
    def loss(self, context: dict, gt: torch.Tensor, generator: torch.Generator | None = None):
        """Loss of a batch: ``gt`` (B, T, 9) normalised targets, ``context`` tensors."""
        B = gt.shape[0]
        K, T = self.model.cfg.num_modes, self.model.cfg.horizon
        m = self.cfg.method
        if m == "regression":
            noisy = torch.zeros(B, 1, T, 9)
            t = torch.zeros(B, dtype=torch.long)
            pred, logits = self.model(noisy, t, context)
            return multimode_loss(pred, logits, gt, torch.zeros(B, dtype=torch.long))
        hi = self.cfg.trunc_steps if m == "truncated" else self.cfg.num_train_steps
        t = torch.randint(0, hi, (B,), generator=generator)
        noise = torch.randn(B, K, T, 9, generator=generator)
        x0 = self.anchors[None].expand(B, K, T, 9) if m == "truncated" else gt[:, None].expand(B, K, T, 9)
        noisy = self._clamp(self.schedule.add_noise(x0, t[:, None], noise))
        pred, logits = self.model(noisy, t, context)
        if m == "truncated":
            pos = self.assign_positive(gt)
            cpos = self.position_error(pred.detach(), gt).argmin(1) if self.cfg.cls_target == "prediction" else None
            return multimode_loss(pred, logits, gt, pos, self.cfg.cls_weight, cls_positive=cpos,
                                  cls_loss=self.cfg.cls_loss)
        pos = (pred.detach() - gt[:, None]).abs().mean(dim=(2, 3)).argmin(1)
        return multimode_loss(pred, logits, gt, pos, self.cfg.cls_weight, regress_all=True, cls_loss=self.cfg.cls_loss)

    # ------------------------------------------------------------------ inference
    def initial_noise(self, batch: int, generator: torch.Generator | None = None) -> torch.Tensor | None:
        """The Gaussian noise (B, K, T, 9) that :meth:`sample` starts from (``None`` for
        the regression method, which draws none)."""
        if self.cfg.method == "regression":
            return None
        K, T = self.model.cfg.num_modes, self.model.cfg.horizon
        return torch.randn(batch, K, T, 9, generator=generator)

    @torch.no_grad()
    def sample(self, context: dict, generator: torch.Generator | None = None, noise: torch.Tensor | None = None):
        """Normalised trajectories (B, K, T, 9) and logits (B, K) for a batch of contexts,
        from ``noise`` (:meth:`initial_noise`; drawn with ``generator`` if not given)."""
        model = self.model
        B = next(iter(context.values())).shape[0]
        K, T = model.cfg.num_modes, model.cfg.horizon
        ctx = model.encode_context(**context)  # once for all denoising steps
        m = self.cfg.method
        if m == "regression":
            return model(torch.zeros(B, 1, T, 9), torch.zeros(B, dtype=torch.long), ctx)
        if noise is None:
            noise = self.initial_noise(B, generator)
        if m == "truncated":
            start, steps = self.cfg.trunc_steps - 1, self.cfg.infer_steps
            x = self._clamp(self.schedule.add_noise(self.anchors[None].expand(B, K, T, 9), start, noise))
            ts = [t for t in range(start, -1, -self.cfg.infer_stride)][:steps]
        else:
            start, steps = self.cfg.num_train_steps - 1, self.cfg.vanilla_steps
            x = self._clamp(noise)
            ts = self.schedule.ddim_timesteps(start, steps)
        for i, t in enumerate(ts):
            x0, logits = model(x, torch.full((B,), t, dtype=torch.long), ctx)
            t_prev = ts[i + 1] if i + 1 < len(ts) else -1
            x = self.schedule.ddim_step(x, x0, t, t_prev)
            if t_prev >= 0:
                x = self._clamp(x)
        return x, logits


class Sampler(torch.nn.Module):
    """:meth:`PredictorCore.sample` as one module, to trace: the context tensors (in
    :data:`CONTEXT_KEYS` order) and the initial noise -> (trajectories, logits). The
    timesteps and schedule coefficients become constants of the trace."""

    def __init__(self, core: PredictorCore) -> None:
        super().__init__()
        self.model = core.model  # registered, so a frozen trace folds its weights
        self._core = core

    def forward(self, camera, obj, history_mask, candidates, candidates_mask, noise):
        ctx = dict(zip(CONTEXT_KEYS, (camera, obj, history_mask, candidates, candidates_mask)))
        return self._core.sample(ctx, noise=noise)
