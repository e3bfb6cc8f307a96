"""Training losses of the multi-mode predictors (paper eq. training_loss).

``L = mean_{B} [ |tau_gt - tau_pos|_1 / (T * 9) + lambda * sum_k BCE(c_k, sigmoid(logit_k)) / K ]``

with ``c = one_hot(pos)``; ``pos`` is, for the anchor (truncated) model, the mode whose
*anchor* is closest to the ground truth (:func:`closest_anchor_torch`), and for the vanilla
diffusion model (no anchors; every mode denoises its own noisy copy of the truth, all
modes regressed) the mode whose *prediction* is closest. Trajectories are normalised.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["closest_anchor_torch", "multimode_loss"]


def closest_anchor_torch(gt: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Index (B,) of the anchor (K, T, D) with the smallest Euclidean distance to each
    ground-truth trajectory (B, T, D), over the flattened trajectories."""
    d = ((gt.flatten(1)[:, None, :] - anchors.flatten(1)[None]) ** 2).sum(-1)
    return d.argmin(1)


def multimode_loss(
    pred: torch.Tensor, logits: torch.Tensor, gt: torch.Tensor, positive: torch.Tensor,
    cls_weight: float = 1.0, regress_all: bool = False,
) -> tuple[torch.Tensor, dict[str, float]]:
    """``pred`` (B, K, T, D), ``logits`` (B, K), ``gt`` (B, T, D), ``positive`` (B,) long.

    Returns the loss and its parts (``l1`` of the positive mode, ``cls``, ``acc``: how often
    the most confident mode is the positive one)."""
    B, K = logits.shape
    err = (pred - gt[:, None]).abs().mean(dim=(2, 3))  # B x K
    l1_pos = err.gather(1, positive[:, None]).squeeze(1).mean()
    l1 = err.mean() if regress_all else l1_pos
    loss = l1
    cls = torch.zeros((), device=pred.device)
    if K > 1:
        target = F.one_hot(positive, K).to(logits.dtype)
        cls = F.binary_cross_entropy_with_logits(logits, target, reduction="mean")
        loss = loss + cls_weight * cls
    acc = (logits.argmax(1) == positive).float().mean()
    return loss, {"l1": float(l1_pos.detach()), "cls": float(cls.detach()), "acc": float(acc)}
