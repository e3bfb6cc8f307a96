"""Anchor trajectories: K-Means cluster centres of normalised ground-truth trajectories.

``fit_anchors(trajs_normalised (N, T, 9), k, seed) -> (k, T, 9)``: K-Means (scikit-learn,
k-means++ initialisation, ``n_init`` restarts, ``random_state=seed``) over the flattened
trajectories. The centres are sorted by cluster size (largest first) so that anchor 0 is
the most common motion. ``closest_anchor`` assigns a trajectory to the anchor at the
smallest Euclidean distance of the flattened (normalised) trajectories: the same rule the
loss uses to pick the positive mode.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fit_anchors", "closest_anchor"]


def fit_anchors(trajectories: np.ndarray, k: int = 20, seed: int = 0, n_init: int = 4,
                weights: np.ndarray | None = None) -> np.ndarray:
    """``weights`` (T, D), optional: cluster on ``trajectories * weights`` (e.g. metres on
    the positions, 0 on the rotations); each centre is then the mean of its cluster's
    (unweighted) trajectories."""
    from sklearn.cluster import KMeans

    x = np.asarray(trajectories, dtype=np.float64)
    if x.ndim != 3:
        raise ValueError(f"fit_anchors needs (N, T, D) trajectories, got {x.shape}")
    n, T, D = x.shape
    if n < k:
        raise ValueError(f"fit_anchors needs at least k={k} trajectories, got {n}")
    if weights is None:
        km = KMeans(n_clusters=k, n_init=n_init, random_state=seed).fit(x.reshape(n, -1))
        centres = km.cluster_centers_
    else:
        w = np.broadcast_to(np.asarray(weights, dtype=np.float64), (T, D))
        km = KMeans(n_clusters=k, n_init=n_init, random_state=seed).fit((x * w).reshape(n, -1))
        centres = np.stack([x[km.labels_ == j].mean(0) if np.any(km.labels_ == j) else km.cluster_centers_[j].reshape(T, D) / np.where(w == 0, 1, w)
                            for j in range(k)]).reshape(k, -1)
    counts = np.bincount(km.labels_, minlength=k)
    order = np.argsort(-counts, kind="stable")
    return centres[order].reshape(k, T, D).astype(np.float32)


def closest_anchor(trajectories: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Index (N,) of the closest anchor (k, T, D) to each trajectory (N, T, D)."""
    a = np.asarray(anchors, dtype=np.float64).reshape(len(anchors), -1)
    x = np.asarray(trajectories, dtype=np.float64).reshape(len(trajectories), -1)
    d = ((x[:, None, :] - a[None]) ** 2).sum(-1)
    return d.argmin(1)
