"""GAMMA-style sliding-window grasp fusion: the current grasp ``g_cur`` and ``S_grasp``.

Per frame, the detector's candidates (world frame) are moved into the object's frame with
the object's pose (motion compensation; without a pose they stay in the world frame), and
each one is merged into the nearest *node* (a fused grasp) within ``merge_distance`` and
``merge_angle_deg`` (180-degree symmetric), else starts a new node. A node keeps its
*contributions* (pose, score, width, frame) from the last ``window`` frames only; its
fused pose is the score-weighted mean position and the score-weighted chordal mean
rotation of them (contributions are flipped to the node's side of the symmetry first),
its score the sum of contribution scores divided by the number of frames in the window
(so a grasp seen in every frame with score 0.8 scores 0.8). Nodes whose contributions all
left the window are dropped (stale), nodes closer than half the merge bounds are merged,
and nodes with fewer than ``min_support`` contributions (isolated) are not output.

``g_cur`` is the best supported node by its mean contribution score times the square root
of the fraction of observed frames it appeared in (so detection drop-outs alone do not
move it), with hysteresis: it stays on the node it chose (even through a few missed frames) until
another supported node is ``switch_ratio`` times better or its node dies; then it prefers
a node near the previous ``g_cur``. Its rotation is the one of the two symmetric
representations closest to the previous output, so the 9-D target never flips by 180
degrees. In a frame with no candidates ``g_cur`` keeps its last estimate on the object
(moving with the object's pose) until its node ages out, ``window`` frames after its
last contribution.

``S_grasp`` is the top ``n_features`` supported nodes with score >= ``feature_min_score``,
each ``[position (3), 6-D rotation (6), score]`` in a reference frame (default world),
canonical symmetric representation, zero-padded with a boolean mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynamoma.kinematics.checks import all_finite
from dynamoma.kinematics.rotations import FLIP_Z, invert_transform
from dynamoma.perception.grasps import GraspSet, canonical_grasp_rotation

__all__ = ["FusionConfig", "FusionOutput", "GraspFusion"]

_COLUMNS = np.arange(15)


# The three helpers below compute exactly what ``rotations.invert_transform``,
# ``grasps.align_grasp_rotation`` and ``rotations.matrix_to_pose9`` compute (same
# operations, same rounding) without their input checks: fusion calls them several times
# a frame on arrays it has already checked.
def _inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of the rigid 4x4 transform ``T``."""
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros((4, 4))
    out[:3, :3] = Rt
    out[:3, 3] = -(Rt @ T[..., :3, 3:4])[..., 0]
    out[3, 3] = 1.0
    return out


def _align(R: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """Of ``R`` and ``R @ FLIP_Z`` (batch allowed), the one closer to ``R_ref``; ties keep ``R``."""
    c = np.sum(R * R_ref, axis=-2)
    flip = c[..., 2] - c[..., 0] - c[..., 1] > c.sum(-1)
    return np.where(flip[..., None, None], R @ FLIP_Z, R)


def _pose9(T: np.ndarray) -> np.ndarray:
    """9-D pose ``[x, y, z, r6]`` of one 4x4 transform."""
    out = np.empty(9)
    out[:3], out[3:6], out[6:9] = T[:3, 3], T[:3, 0], T[:3, 1]
    return out


@dataclass(frozen=True)
class FusionConfig:
    """Parameters of :class:`GraspFusion` (see the module docstring)."""

    window: int = 10
    merge_distance: float = 0.03
    merge_angle_deg: float = 45.0
    min_support: int = 3
    max_nodes: int = 256
    n_features: int = 64
    feature_min_score: float = 0.0
    switch_ratio: float = 1.5
    reacquire_distance: float = 0.05

    def __post_init__(self) -> None:
        if self.window < 1 or self.min_support < 1 or self.max_nodes < 1 or self.n_features < 0:
            raise ValueError("window, min_support, max_nodes must be >= 1 and n_features >= 0")
        if self.merge_distance <= 0 or not 0 < self.merge_angle_deg <= 180:
            raise ValueError("merge_distance must be > 0 and merge_angle_deg in (0, 180]")
        if self.switch_ratio < 1:
            raise ValueError("switch_ratio must be >= 1")


@dataclass
class FusionOutput:
    """One frame's fusion result.

    ``g_cur`` (4x4, world frame) and ``g_cur_pose9`` (9,) are ``None`` when there is no
    supported grasp; ``g_cur_score`` its fused score (0 if none), ``g_cur_id`` its node id
    (-1 if none); ``features`` (n_features, 10) and ``mask`` (n_features,) are
    ``S_grasp``; ``n_nodes`` the number of live nodes.
    """

    g_cur: np.ndarray | None
    g_cur_pose9: np.ndarray | None
    g_cur_score: float
    g_cur_id: int
    features: np.ndarray
    mask: np.ndarray
    n_nodes: int

    @property
    def valid(self) -> bool:
        """Whether ``g_cur`` exists."""
        return self.g_cur is not None


def _polar(M: np.ndarray) -> np.ndarray:
    """Nearest rotations (K, 3, 3) to ``M`` (chordal mean of rotations summed into M)."""
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[:, :, 2] *= d[:, None]
    return U @ Vt


def _sym_rot_dist(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Pairwise symmetric rotation distance (n, k) between (n,3,3) and (k,3,3)."""
    d = np.einsum("aij,bij->abj", Ra, Rb)  # column dots (n, k, 3)
    tr = np.maximum(d.sum(-1), d[..., 2] - d[..., 0] - d[..., 1])
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


class GraspFusion:
    """Sliding-window fusion of per-frame grasp candidates (see the module docstring)."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = config or FusionConfig()
        self.reset()

    def reset(self) -> None:
        """Forget everything (start of an episode)."""
        self._t = 0  # index of the next frame
        self._pos = np.zeros((0, 3))
        self._R = np.zeros((0, 3, 3))
        self._score = np.zeros(0)
        self._width = np.zeros(0)
        self._frame = np.zeros(0, int)
        self._node = np.zeros(0, int)
        self._next_id = 0
        self._nodes: dict[str, np.ndarray] = self._empty_nodes()
        self._cur_id = -1
        self._cur_established = False
        self._cur_T_obj: np.ndarray | None = None  # last g_cur in the object frame
        self._cur_R_world: np.ndarray | None = None  # last output rotation (symmetry side)
        self._T_wo = np.eye(4)
        self._frames_key: np.ndarray | None = None  # see _frames_with_obs
        self._frames_count = 0

    @staticmethod
    def _empty_nodes() -> dict[str, np.ndarray]:
        return dict(id=np.zeros(0, int), pos=np.zeros((0, 3)), R=np.zeros((0, 3, 3)), score=np.zeros(0),
                    width=np.zeros(0), support=np.zeros(0, int))

    # ----------------------------------------------------------------------------------
    @property
    def frame_index(self) -> int:
        """Number of frames fed since :meth:`reset`."""
        return self._t

    def _recompute_nodes(self) -> None:
        if len(self._node) == 0:
            self._nodes = self._empty_nodes()
            return
        # Node ids (sorted) and each contribution's index among them, as np.unique would
        # give them; ids are small non-negative integers, so a table lookup does it.
        present = np.bincount(self._node) > 0
        ids = np.flatnonzero(present)
        inv = (np.cumsum(present) - 1)[self._node]
        m, k = len(inv), len(ids)
        w = np.maximum(self._score, 1e-6)
        # Per contribution [w, w pos (3), w R (9), score, w width]: the per-node sums of all
        # columns in one bincount (each sum adds its terms in contribution order, as one
        # bincount per column or np.add.at would).
        cols = np.empty((m, 15))
        cols[:, 0] = w
        cols[:, 1:4] = w[:, None] * self._pos
        cols[:, 4:13] = (w[:, None, None] * self._R).reshape(m, 9)
        cols[:, 13] = self._score
        cols[:, 14] = w * self._width
        sums = np.bincount((inv[:, None] * 15 + _COLUMNS).ravel(), cols.ravel(), minlength=15 * k).reshape(k, 15)
        sw = sums[:, 0]
        frames_in_window = max(1, min(self._t + 1, self.config.window))
        self._nodes = dict(
            id=ids, pos=sums[:, 1:4] / sw[:, None], R=_polar(sums[:, 4:13].reshape(k, 3, 3)),
            score=sums[:, 13] / frames_in_window, width=sums[:, 14] / sw, support=np.bincount(inv, minlength=k),
        )

    def _assign(self, pos: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Node id for each new grasp (existing within the merge bounds, else new)."""
        cfg = self.config
        dmax, amax = cfg.merge_distance, np.radians(cfg.merge_angle_deg)
        nodes = self._nodes
        out = np.full(len(pos), -1, int)
        if len(nodes["id"]):
            dp = np.linalg.norm(pos[:, None, :] - nodes["pos"][None, :, :], axis=-1)
            dr = _sym_rot_dist(R, nodes["R"])
            norm = np.maximum(dp / dmax, dr / amax)
            j = np.argmin(norm, axis=1)
            hit = norm[np.arange(len(pos)), j] <= 1.0
            out[hit] = nodes["id"][j[hit]]
        # Unmatched grasps (already sorted by score) cluster among themselves.
        seeds_p, seeds_R, seeds_id = [], [], []
        for i in np.nonzero(out < 0)[0]:
            if seeds_p:
                dp = np.linalg.norm(np.asarray(seeds_p) - pos[i], axis=1)
                dr = _sym_rot_dist(R[i : i + 1], np.asarray(seeds_R))[0]
                norm = np.maximum(dp / dmax, dr / amax)
                j = int(np.argmin(norm))
                if norm[j] <= 1.0:
                    out[i] = seeds_id[j]
                    continue
            out[i] = self._next_id
            seeds_p.append(pos[i])
            seeds_R.append(R[i])
            seeds_id.append(self._next_id)
            self._next_id += 1
        return out

    def _reference_rotations(self, ids: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Per new grasp (node ``ids`` (n,), rotations ``R`` (n, 3, 3)): the rotation of its
        node, or for a node that does not exist yet the rotation of its first grasp."""
        node_ids = self._nodes["id"]
        _, first, inv = np.unique(ids, return_index=True, return_inverse=True)
        ref = R[first[inv]]
        if len(node_ids):
            at = np.minimum(np.searchsorted(node_ids, ids), len(node_ids) - 1)
            known = node_ids[at] == ids
            ref[known] = self._nodes["R"][at[known]]
        return ref

    def _frames_with_obs(self) -> int:
        """How many distinct frames have contributions in the window (cached until the
        contribution arrays are replaced)."""
        if self._frames_key is not self._frame:
            self._frames_key, self._frames_count = self._frame, len(np.unique(self._frame))
        return self._frames_count

    def _node_rotation(self, node_id: int, fallback: np.ndarray) -> np.ndarray:
        k = np.nonzero(self._nodes["id"] == node_id)[0]
        return self._nodes["R"][k[0]] if len(k) else fallback

    def _merge_duplicates(self) -> None:
        cfg = self.config
        n = self._nodes
        if len(n["id"]) < 2:
            return
        dp = np.linalg.norm(n["pos"][:, None] - n["pos"][None], axis=-1)
        dr = _sym_rot_dist(n["R"], n["R"])
        close = (dp <= cfg.merge_distance / 2) & (dr <= np.radians(cfg.merge_angle_deg) / 2)
        np.fill_diagonal(close, False)
        if not close.any():
            return
        order = np.argsort(-n["score"], kind="stable")
        target = {}
        for a in order:  # the better node absorbs its close, worse neighbours
            ida = int(n["id"][a])
            if ida in target:
                continue
            for b in np.nonzero(close[a])[0]:
                idb = int(n["id"][b])
                if idb not in target and idb != ida:
                    target[idb] = ida
        if not target:
            return
        for src, dst in target.items():
            sel = self._node == src
            self._node[sel] = dst
            self._R[sel] = _align(self._R[sel], self._node_rotation(dst, self._R[sel][0]))
        self._recompute_nodes()

    # ----------------------------------------------------------------------------------
    def update(self, grasps: GraspSet | None, T_world_object: np.ndarray | None = None) -> FusionOutput:
        """Feed one frame's candidates (world frame; ``None`` or empty for no detection).

        ``T_world_object``: the object's current pose (4x4) for motion compensation, or
        ``None`` to fuse in the world frame. Returns this frame's :class:`FusionOutput`.
        """
        cfg = self.config
        if T_world_object is not None:
            T_wo = np.asarray(T_world_object, float)
            if T_wo.shape != (4, 4) or not all_finite(T_wo):
                raise ValueError("T_world_object must be a finite 4x4 transform")
            self._T_wo = T_wo
        empty = grasps is None or len(grasps) == 0
        if empty and len(self._node) == 0:
            # Nothing in the window and nothing new: no nodes, no g_cur (what the general
            # path below returns then, without its work).
            self._nodes = self._empty_nodes()
            self._t += 1
            self._cur_id = -1
            M = cfg.n_features
            return FusionOutput(None, None, 0.0, -1, np.zeros((M, 10)), np.zeros(M, bool), 0)
        t = self._t

        # 1. age out contributions older than the window.
        keep = self._frame > t - cfg.window
        if not keep.all():
            for name in ("_pos", "_R", "_score", "_width", "_frame", "_node"):
                setattr(self, name, getattr(self, name)[keep])
        self._recompute_nodes()

        # 2. merge the new candidates (object frame).
        if not empty:
            order = np.argsort(-grasps.scores, kind="stable")  # as GraspSet.sorted()
            g_T, g_scores, g_widths = grasps.transforms[order], grasps.scores[order], grasps.widths[order]
            T = _inverse(self._T_wo) @ g_T
            pos, R = T[:, :3, 3], T[:, :3, :3]
            ids = self._assign(pos, R)
            # Flip each grasp to its node's side of the symmetry (a new node: its first grasp).
            R = _align(R, self._reference_rotations(ids, R))
            self._pos = np.concatenate([self._pos, pos])
            self._R = np.concatenate([self._R, R])
            self._score = np.concatenate([self._score, np.clip(g_scores, 0.0, None)])
            self._width = np.concatenate([self._width, g_widths])
            self._frame = np.concatenate([self._frame, np.full(len(order), t)])
            self._node = np.concatenate([self._node, ids])
            self._recompute_nodes()
            self._merge_duplicates()

        # 3. keep at most max_nodes (drop the lowest scored).
        n = self._nodes
        if len(n["id"]) > cfg.max_nodes:
            worst = n["id"][np.argsort(n["score"], kind="stable")[: len(n["id"]) - cfg.max_nodes]]
            keep = ~np.isin(self._node, worst)
            for name in ("_pos", "_R", "_score", "_width", "_frame", "_node"):
                setattr(self, name, getattr(self, name)[keep])
            self._recompute_nodes()

        self._t += 1
        return self._output(hold=empty)

    def _eligible(self) -> np.ndarray:
        """Supported (not isolated) nodes: at least ``min_support`` contributions, relaxed
        to half the observed frames during the first frames of a track."""
        n = self._nodes
        frames_with_obs = self._frames_with_obs()
        need = max(1, min(self.config.min_support, int(np.ceil(frames_with_obs / 2))))
        return n["support"] >= need

    def _selection_value(self) -> np.ndarray:
        """Per node: mean contribution score x sqrt(fraction of observed frames it was in).

        Unlike the windowed score, a good grasp missed in a few frames keeps its value, so
        detection drop-outs alone do not move ``g_cur``.
        """
        n = self._nodes
        frames_with_obs = max(1, self._frames_with_obs())
        mean = n["score"] * max(1, min(self._t, self.config.window)) / np.maximum(n["support"], 1)
        return mean * np.sqrt(np.minimum(1.0, n["support"] / frames_with_obs))

    def _select(self) -> int:
        """Index (into the node table) of g_cur, -1 if none."""
        cfg = self.config
        n = self._nodes
        elig = np.nonzero(self._eligible())[0]
        # The current node is sticky while alive once it has been fully supported (an
        # isolated detection picked in the first frames is not).
        prev = np.nonzero(n["id"] == self._cur_id)[0]
        if len(prev) and n["support"][prev[0]] >= cfg.min_support:
            self._cur_established = True
        sticky = len(prev) > 0 and (self._cur_established or prev[0] in elig)
        if len(elig) == 0 and not sticky:
            return -1
        value = self._selection_value()
        if len(elig) == 0:
            return int(prev[0])
        best = elig[np.argmax(value[elig])]
        if sticky:
            p = prev[0]
            return best if value[best] > cfg.switch_ratio * value[p] else p
        if self._cur_T_obj is not None:  # previous node died: prefer one near it
            dp = np.linalg.norm(n["pos"][elig] - self._cur_T_obj[:3, 3], axis=1)
            near = elig[(dp <= cfg.reacquire_distance) & (value[elig] >= 0.5 * value[best])]
            if len(near):
                return near[np.argmin(np.linalg.norm(n["pos"][near] - self._cur_T_obj[:3, 3], axis=1))]
        return best

    def _output(self, hold: bool = False) -> FusionOutput:
        n = self._nodes
        alive = np.nonzero(n["id"] == self._cur_id)[0]
        if hold and len(alive) and self._cur_T_obj is not None:
            # No candidates this frame: keep the last estimate on the object until it ages out.
            T = self._T_wo @ self._cur_T_obj
            self._cur_R_world = T[:3, :3].copy()
            feats, mask = self.features()
            return FusionOutput(T, _pose9(T), float(n["score"][alive[0]]), self._cur_id, feats, mask,
                                int(len(n["id"])))
        k = self._select()
        if k < 0:
            self._cur_id = -1
            g_cur = pose9 = None
            score, cid = 0.0, -1
        else:
            T_obj = np.eye(4)
            T_obj[:3, :3], T_obj[:3, 3] = n["R"][k], n["pos"][k]
            T = self._T_wo @ T_obj
            if self._cur_R_world is not None:
                T[:3, :3] = _align(T[:3, :3], self._cur_R_world)
            else:
                T[:3, :3] = canonical_grasp_rotation(T[:3, :3])
            if int(n["id"][k]) != self._cur_id:
                self._cur_established = bool(n["support"][k] >= self.config.min_support)
            self._cur_id = int(n["id"][k])
            self._cur_T_obj = _inverse(self._T_wo) @ T
            self._cur_R_world = T[:3, :3].copy()
            g_cur, pose9 = T, _pose9(T)
            score, cid = float(n["score"][k]), self._cur_id
        feats, mask = self.features()
        return FusionOutput(g_cur, pose9, score, cid, feats, mask, int(len(n["id"])))

    # ----------------------------------------------------------------------------------
    def fused(self, supported_only: bool = True) -> GraspSet:
        """The fused grasps (world frame, current object pose), best first."""
        T, scores, widths = self._fused_arrays(supported_only)
        return GraspSet(T, scores, widths) if len(T) else GraspSet.empty()

    def _fused_arrays(self, supported_only: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`fused` as arrays: transforms (K, 4, 4, world), scores (K,), widths (K,),
        best first (stable order among equal scores)."""
        n = self._nodes
        sel = self._eligible() if supported_only else np.ones(len(n["id"]), bool)
        k = int(np.count_nonzero(sel))
        if k == 0:
            return np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0)
        T = np.zeros((k, 4, 4))
        T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = n["R"][sel], n["pos"][sel], 1.0
        scores, widths = n["score"][sel], n["width"][sel]
        order = np.argsort(-scores, kind="stable")
        return (self._T_wo @ T)[order], scores[order], widths[order]

    def features(self, n_features: int | None = None, T_world_ref: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``S_grasp``: (M, 10) rows ``[pos, r6, score]`` in the frame ``T_world_ref`` (world
        if ``None``) and the (M,) validity mask; M = ``n_features`` (config default)."""
        M = self.config.n_features if n_features is None else int(n_features)
        feats = np.zeros((M, 10))
        mask = np.zeros(M, bool)
        if M == 0:
            return feats, mask
        T, scores, _ = self._fused_arrays()
        if len(T):
            keep = scores >= self.config.feature_min_score
            T, scores = T[keep][:M], scores[keep][:M]
        if len(T) == 0:
            return feats, mask
        if T_world_ref is not None:
            T = invert_transform(np.asarray(T_world_ref, float)) @ T
        R = canonical_grasp_rotation(T[:, :3, :3])
        k = len(T)
        feats[:k, :3] = T[:, :3, 3]
        feats[:k, 3:6] = R[:, :, 0]  # the 6-D rotation: the first two columns
        feats[:k, 6:9] = R[:, :, 1]
        feats[:k, 9] = scores
        mask[:k] = True
        return feats, mask
