"""Which of the K predicted modes to follow, over time: calibrated confidences and a
sticky selection.

A multi-mode predictor re-selects its mode at every call; when two modes are about as
confident the choice flips from one call to the next and the trajectory the controller
tracks zig-zags. The **sticky selection** keeps the mode selected at the previous call
while its confidence is at least ``keep_ratio`` times the best one's (``keep_ratio = 1``:
plain argmax). The anchors are fixed, so mode ``k`` means the same kind of motion at
every call and keeping its index is meaningful.

The confidences are ``sigmoid(logit / T)`` normalised over the modes; the temperature
``T`` is fitted on validation frames (:func:`fit_temperature`) so that they are
calibrated: the negative log-likelihood of the mode whose prediction is actually the
closest to the truth is minimal. ``keep_ratio`` is then chosen on the same frames
(:func:`fit_keep_ratio`). Both are stored in the checkpoint's ``meta``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["KEEP_RATIOS", "MAX_SWITCH_RATE", "TEMPERATURES", "confidences", "fit_keep_ratio", "fit_temperature",
           "previous_frames", "sticky_select", "sticky_selection"]

#: Temperatures tried by :func:`fit_temperature`.
TEMPERATURES = tuple(float(t) for t in np.round(np.geomspace(0.25, 4.0, 17), 4))
#: keep_ratio values tried by :func:`fit_keep_ratio`, least sticky first.
KEEP_RATIOS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2)
#: The switch rate (selected mode changes between consecutive frames) aimed at.
MAX_SWITCH_RATE = 0.10


def confidences(logits: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """Confidences (..., K) summing to 1: ``sigmoid(logits / temperature)``, normalised."""
    if not temperature > 0:
        raise ValueError(f"temperature must be positive, got {temperature}")
    c = 1.0 / (1.0 + np.exp(-np.asarray(logits, float) / temperature))
    s = c.sum(-1, keepdims=True)
    k = c.shape[-1]
    return np.where(s > 0, c / np.maximum(s, 1e-300), 1.0 / k)


def sticky_select(confs: np.ndarray, previous: int | None, keep_ratio: float) -> int:
    """The mode to follow now: ``previous`` while ``confs[previous] >= keep_ratio *
    max(confs)``, else the most confident."""
    best = int(np.argmax(confs))
    if previous is None or not 0 <= previous < len(confs) or keep_ratio >= 1.0:
        return best
    return int(previous) if confs[previous] >= keep_ratio * confs[best] else best


def previous_frames(episode: np.ndarray, step: np.ndarray, frame_every: int) -> np.ndarray:
    """For each frame of a data split, the index of the frame ``frame_every`` control steps
    earlier in the same episode, or -1 (no such frame: a gap, or the episode's first)."""
    key = {(int(e), int(s)): i for i, (e, s) in enumerate(zip(episode, step))}
    return np.array([key.get((int(e), int(s) - frame_every), -1) for e, s in zip(episode, step)], int)


def sticky_selection(confs: np.ndarray, previous: np.ndarray, keep_ratio: float) -> np.ndarray:
    """:func:`sticky_select` along sequences of frames: ``confs`` (N, K), ``previous`` (N,)
    from :func:`previous_frames` (each earlier in the array than its frame)."""
    sel = np.argmax(confs, axis=1)
    if keep_ratio >= 1.0:
        return sel
    for i in range(len(sel)):
        j = previous[i]
        if j >= 0:
            if j >= i:
                raise ValueError("sticky_selection needs each frame's previous frame earlier in the array")
            sel[i] = sticky_select(confs[i], int(sel[j]), keep_ratio)
    return sel


def fit_temperature(logits: np.ndarray, best: np.ndarray) -> float:
    """The temperature of :data:`TEMPERATURES` that minimises the mean negative
    log-likelihood of mode ``best`` (N,) under :func:`confidences` of ``logits`` (N, K)."""
    idx = np.arange(len(best))
    nll = [float(-np.log(np.maximum(confidences(logits, t)[idx, best], 1e-12)).mean()) for t in TEMPERATURES]
    return TEMPERATURES[int(np.argmin(nll))]


def fit_keep_ratio(confs: np.ndarray, errors: np.ndarray, previous: np.ndarray) -> tuple[float, list[dict]]:
    """The least sticky ``keep_ratio`` of :data:`KEEP_RATIOS` whose switch rate (over the
    frames with a previous one) is at most :data:`MAX_SWITCH_RATE`, else the stickiest;
    and the table tried (keep_ratio, ADE in cm of the selected modes, switch rate).
    ``errors`` (N, K): each mode's mean position error (m)."""
    pairs = previous >= 0
    rows = []
    for r in KEEP_RATIOS:
        sel = sticky_selection(confs, previous, r)
        switch = float(np.mean(sel[pairs] != sel[previous[pairs]])) if pairs.any() else 0.0
        rows.append({"keep_ratio": r, "ade_cm": 100 * float(errors[np.arange(len(sel)), sel].mean()),
                     "switch_rate": switch})
    ok = [row for row in rows if row["switch_rate"] <= MAX_SWITCH_RATE]
    return (ok[0] if ok else rows[-1])["keep_ratio"], rows
