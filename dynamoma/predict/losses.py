"""Training losses of the multi-mode predictors (paper eq. training_loss).

``L = mean_{B} [ |tau_gt - tau_pos|_1 / (T * 9) + lambda * cls(c, logits) ]``, ``cls`` either
``sum_k BCE(c_k, sigmoid(logit_k)) / K`` or (``cls_loss="focal"``, DiffusionDrive)
``sum_k FL(c_k, sigmoid(logit_k))``, with ``c = one_hot(cls_positive or pos)``; ``pos`` is, for the anchor (truncated) model, the mode whose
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
    cls_weight: float = 1.0, regress_all: bool = False, cls_positive: torch.Tensor | None = None,
    cls_loss: str = "bce", focal_gamma: float = 2.0, focal_alpha: float = 0.25,
) -> tuple[torch.Tensor, dict[str, float]]:
    """``pred`` (B, K, T, D), ``logits`` (B, K), ``gt`` (B, T, D), ``positive`` (B,) long.

    ``cls_positive`` (B,): the mode the confidences are trained to pick (default
    ``positive``). ``cls_loss``: ``"bce"`` (mean over the K logits) or ``"focal"``
    (DiffusionDrive's sigmoid focal loss, ``gamma`` 2, ``alpha`` 0.25, summed over K and
    averaged over the batch).

    Returns the loss and its parts (``l1`` of the positive mode, ``cls``, ``acc``: how often
    the most confident mode is the classification positive)."""
    B, K = logits.shape
    err = (pred - gt[:, None]).abs().mean(dim=(2, 3))  # B x K
    l1_pos = err.gather(1, positive[:, None]).squeeze(1).mean()
    l1 = err.mean() if regress_all else l1_pos
    loss = l1
    cls = torch.zeros((), device=pred.device)
    cpos = positive if cls_positive is None else cls_positive
    if K > 1:
        target = F.one_hot(cpos, K).to(logits.dtype)
        if cls_loss == "focal":
            ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
            p = torch.sigmoid(logits)
            p_t = p * target + (1 - p) * (1 - target)
            a_t = focal_alpha * target + (1 - focal_alpha) * (1 - target)
            cls = (a_t * (1 - p_t) ** focal_gamma * ce).sum(1).mean()
        elif cls_loss == "bce":
            cls = F.binary_cross_entropy_with_logits(logits, target, reduction="mean")
        else:
            raise ValueError(f"cls_loss must be 'bce' or 'focal', got {cls_loss!r}")
        loss = loss + cls_weight * cls
    acc = (logits.argmax(1) == cpos).float().mean()
    return loss, {"l1": float(l1_pos.detach()), "cls": float(cls.detach()), "acc": float(acc)}
