"""Analytic grasp-candidate detector for one partial point cloud (GraspNet's place).

Same interface a learned detector would have: points of the target (one frame) in,
up to ``max_grasps`` grasps (pose, score, width) out, in the frame of the points.

Algorithm (GPD-like, with one rule for what a single view cannot see):

1. drop non-finite points, voxel down-sample (``voxel_size``), cap at ``max_points``;
2. PCA normals over ``normal_neighbors`` neighbours, oriented toward the camera;
3. ``n_seeds`` random seed points; at each, approach along the inward normal, closing
   axes at ``n_angles`` in-plane angles in [0, pi), tcp ``depths`` past the surface;
4. check every candidate with the shared test
   :func:`dynamoma.perception.gripper.evaluate_grasps` against the visible points
   (closing region, re-centring, finger and palm collision, pads, force closure);
5. *occluded contacts*: a single view never sees both sides of a convex object. Where a
   contact lies on the silhouette of the cloud as seen from the camera (no visible point
   just beyond it along the closing axis), the hidden surface behind it is taken to run
   along the viewing ray (the object fills its own shadow). If the silhouette runs across
   the closing axis there (the cloud continues on both sides of the contact along the
   edge), the hidden surface's normal is the closing direction made orthogonal to the
   ray. Force closure
   is then tested with that normal, under the stricter ``occluded_friction_coef`` (the
   inferred normal is a guess: a closing axis must cross the silhouette squarely, a
   diagonal across a box's face fails). Estimated normals are weighted by their
   neighbourhood's planarity in the contact patches, since PCA normals at edges bisect
   the faces, and an observed contact whose patch has a mean (squared) planarity below
   ``min_contact_planarity`` (an edge or a corner) is rejected;
6. *distance from the centre* (``center_distance`` > 0; 0, the default, is off): each
   score is divided by ``1 + (d / center_distance)^2``, ``d`` the tcp's distance from
   the centroid of the visible (down-sampled) points. The antipodal test of step 4 sees
   no torque, but a grasp far from the object's centre of mass must hold the object's
   weight as a torque on the pads: a long object (a toy airplane, a clamp) gripped at
   one end twists out of the fingers as it is lifted;
7. non-maximum suppression (``nms_distance``, ``nms_angle_deg``, 180-degree symmetric)
   and the best ``max_grasps`` by score.

A cloud with fewer than ``min_points`` valid points gives an empty :class:`GraspSet`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from dynamoma.perception.grasps import GraspSet
from dynamoma.perception.gripper import GraspCheckConfig, GripperGeometry, evaluate_grasps, grasp_frames
from dynamoma.perception.pointcloud import PinholeIntrinsics, depth_to_points, estimate_normals, voxel_downsample

__all__ = ["DetectorConfig", "GraspDetector", "grasp_nms"]


@dataclass(frozen=True)
class DetectorConfig:
    """Parameters of :class:`GraspDetector` (lengths in m); see the module docstring."""

    max_grasps: int = 32
    voxel_size: float = 0.005
    max_points: int = 300
    min_points: int = 30
    n_seeds: int = 48
    n_angles: int = 6
    depths: tuple[float, ...] = (0.01, 0.02)
    normal_neighbors: int = 10
    check: GraspCheckConfig = field(default_factory=GraspCheckConfig)
    infer_occluded_normals: bool = True
    occluded_friction_coef: float = 0.3
    min_contact_planarity: float = 0.4
    nms_distance: float = 0.02
    nms_angle_deg: float = 30.0
    center_distance: float = 0.0

    def __post_init__(self) -> None:
        if self.max_grasps < 0 or self.n_seeds < 1 or self.n_angles < 1 or not self.depths:
            raise ValueError("max_grasps >= 0, n_seeds >= 1, n_angles >= 1 and non-empty depths required")
        if not (np.isfinite(self.center_distance) and self.center_distance >= 0):
            raise ValueError(f"center_distance must be >= 0 (0: off), got {self.center_distance!r}")
        if self.min_points < 3:
            raise ValueError("min_points must be >= 3 (normals need neighbours)")


def grasp_nms(transforms: np.ndarray, scores: np.ndarray, max_keep: int, distance: float, angle: float) -> np.ndarray:
    """Greedy non-maximum suppression; returns kept indices, best first.

    A grasp is suppressed by a better one within ``distance`` (m) and ``angle`` (rad) under
    the 180-degree symmetry about the approach axis.
    """
    order = np.argsort(-np.asarray(scores), kind="stable")
    T = np.asarray(transforms)[order]
    alive = np.ones(len(order), bool)
    keep = []
    cos_lim = np.cos(angle)
    for i in range(len(order)):
        if not alive[i]:
            continue
        keep.append(order[i])
        if len(keep) >= max_keep:
            break
        dp = np.linalg.norm(T[:, :3, 3] - T[i, :3, 3], axis=1)
        d = np.einsum("nij,ij->nj", T[:, :3, :3], T[i, :3, :3])  # column dots (n, 3)
        tr = np.maximum(d.sum(1), d[:, 2] - d[:, 0] - d[:, 1])
        close = (dp <= distance) & ((tr - 1) / 2 >= cos_lim)
        alive &= ~close
    return np.asarray(keep, int)


class GraspDetector:
    """Grasp candidates from one partial cloud of the target.

    ``seed`` (int or ``numpy.random.Generator``) drives the seed-point choice; the same
    seed and the same calls give the same grasps.
    """

    def __init__(self, config: DetectorConfig | None = None, geometry: GripperGeometry | None = None,
                 seed: int | np.random.Generator = 0) -> None:
        self.config = config or DetectorConfig()
        self.geometry = geometry or GripperGeometry()
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

    # ----------------------------------------------------------------------------------
    def detect(self, points: np.ndarray, normals: np.ndarray | None = None,
               viewpoint: np.ndarray | None = np.zeros(3), max_grasps: int | None = None) -> GraspSet:
        """Grasps on the cloud ``points`` (N, 3), in the frame of ``points``.

        ``viewpoint``: the camera centre in that frame (the origin for camera-frame
        points); ``None`` for a complete cloud with no viewpoint (normals then point away
        from the centroid and no occlusion reasoning is done). ``normals`` (N, 3) may be
        given (e.g. from a mesh) instead of estimated. Non-finite points are dropped.
        """
        cfg, g = self.config, self.geometry
        n_out = cfg.max_grasps if max_grasps is None else int(max_grasps)
        P = np.asarray(points, float).reshape(-1, 3)
        finite = np.all(np.isfinite(P), axis=1)
        Nrm = None
        if normals is not None:
            Nrm = np.asarray(normals, float).reshape(-1, 3)
            if Nrm.shape != P.shape:
                raise ValueError(f"normals {Nrm.shape} and points {P.shape} differ in shape")
            finite &= np.all(np.isfinite(Nrm), axis=1)
        P = P[finite]
        if len(P) < cfg.min_points or n_out == 0:
            return GraspSet.empty()
        idx = voxel_downsample(P, cfg.voxel_size, cfg.max_points, self.rng)
        P = P[idx]
        if len(P) < cfg.min_points:
            return GraspSet.empty()
        vp = None if viewpoint is None else np.asarray(viewpoint, float).reshape(3)
        tree = cKDTree(P)
        planarity = None
        if Nrm is None:
            N, planarity = estimate_normals(P, cfg.normal_neighbors, vp, tree=tree, return_planarity=True)
            planarity = planarity**2
        else:
            N = Nrm[finite][idx]
            N = N / np.linalg.norm(N, axis=1, keepdims=True)
            if vp is not None:
                N[np.sum(N * (vp - P), axis=1) < 0] *= -1

        # Candidates: seeds x in-plane closing angles x depths, approach = -normal.
        ns = min(cfg.n_seeds, len(P))
        seeds = self.rng.choice(len(P), size=ns, replace=False)
        a = -N[seeds]
        e1 = np.cross(a, np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(a, e1)
        na, nd = cfg.n_angles, len(cfg.depths)
        th = self.rng.uniform(0, np.pi / na, size=(ns, 1)) + np.arange(na)[None, :] * (np.pi / na)  # (ns, na)
        y = np.cos(th)[..., None] * e1[:, None, :] + np.sin(th)[..., None] * e2[:, None, :]  # (ns, na, 3)
        A = np.broadcast_to(a[:, None, None, :], (ns, na, nd, 3)).reshape(-1, 3)
        Y = np.broadcast_to(y[:, :, None, :], (ns, na, nd, 3)).reshape(-1, 3)
        depth = np.broadcast_to(np.asarray(cfg.depths, float)[None, None, :], (ns, na, nd)).reshape(-1)
        C0 = np.broadcast_to(P[seeds][:, None, None, :], (ns, na, nd, 3)).reshape(-1, 3) + A * depth[:, None]
        R = grasp_frames(A, Y)
        ev = evaluate_grasps(R, C0, P, N, normal_weights=planarity, geometry=g, config=cfg.check)
        inferred = np.zeros((len(ev), 2), bool)

        if cfg.infer_occluded_normals and vp is not None:
            ev, inferred = self._infer_occluded(ev, P, vp, tree)
        if planarity is not None:  # observed contacts on edges have no reliable normal
            weak = np.any((ev.contact_confidence < cfg.min_contact_planarity) & ~inferred, axis=1)
            ev.valid[weak] = False
            ev.scores[weak] = 0.0
        keep = np.nonzero(ev.valid)[0]
        if len(keep) == 0:
            return GraspSet.empty()
        if cfg.center_distance > 0:
            d = np.linalg.norm(ev.transforms[keep, :3, 3] - P.mean(0), axis=1)
            ev.scores[keep] /= 1.0 + (d / cfg.center_distance) ** 2
        sel = keep[grasp_nms(ev.transforms[keep], ev.scores[keep], n_out, cfg.nms_distance,
                             np.radians(cfg.nms_angle_deg))]
        return GraspSet(ev.transforms[sel], ev.scores[sel], ev.widths[sel])

    def _infer_occluded(self, ev, P: np.ndarray, vp: np.ndarray, tree: cKDTree):
        """Replace failing contact normals that sit on the cloud's silhouette (step 5).

        Returns the new evaluation and the (C, 2) mask of the inferred contacts.
        """
        inferred = np.zeros((len(ev), 2), bool)
        cand = np.nonzero(ev.geometric_ok & ~ev.collision & ~ev.valid)[0]
        if len(cand) == 0:
            return ev, inferred
        cp = ev.contact_points[cand]  # (K, 2, 3)
        cn = ev.contact_normals[cand]
        d = cp[:, 0] - cp[:, 1]
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        cos_lim = np.cos(np.arctan(self.config.check.friction_coef))
        fails = np.stack([np.sum(cn[:, 0] * d, 1) < cos_lim, -np.sum(cn[:, 1] * d, 1) < cos_lim], axis=1)
        if not fails.any():
            return ev, inferred
        ydir = ev.transforms[cand][:, :3, 1]
        side = np.stack([ydir, -ydir], axis=1)  # outward direction of each finger (K, 2, 3)
        # Silhouette test in ray space: is any visible point on the ray just beyond the contact?
        rays = P - vp
        rays_t = np.ascontiguousarray((rays / np.linalg.norm(rays, axis=1, keepdims=True)).T)  # (3, M) unit
        k, s = np.nonzero(fails)
        voxel = self.config.voxel_size

        def near_a_ray(q: np.ndarray, which: np.ndarray) -> np.ndarray:
            # Whether the ray of a visible point passes within the angle voxel / range of
            # each point ``q`` (``which`` of them): unit vectors within the chord
            # ``lim`` have a dot product of at least ``1 - lim^2 / 2``. One product over
            # all pairs is cheaper than tree queries on clouds this small.
            out = np.zeros(len(q), bool)
            if which.any():
                qv = q[which] - vp
                qn = np.linalg.norm(qv, axis=1, keepdims=True)
                lim = voxel / qn
                out[which] = np.any((qv / qn) @ rays_t >= 1.0 - 0.5 * lim * lim, axis=1)
            return out

        silhouette = ~near_a_ray(cp[k, s] + side[k, s] * (1.5 * voxel), np.ones(len(k), bool))
        # The silhouette edge must run across the closing axis: stepping along the edge
        # (orthogonal to the closing axis and the ray) on both sides stays on the object.
        # The hidden surface then has the closing direction, made orthogonal to the ray,
        # as its normal.
        c = cp[k, s]
        u = c - vp
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        tangent = np.cross(side[k, s], u)
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
        step = 2.5 * voxel
        for sign in (1.0, -1.0):
            silhouette &= near_a_ray(c + sign * step * tangent, silhouette)
        n_inf = side[k, s] - np.sum(side[k, s] * u, axis=1, keepdims=True) * u
        nn = np.linalg.norm(n_inf, axis=1, keepdims=True)
        silhouette &= nn[:, 0] > 0.5
        n_inf /= np.maximum(nn, 1e-12)
        new = ev.contact_normals.copy()
        kk, ss = cand[k[silhouette]], s[silhouette]
        new[kk, ss] = n_inf[silhouette]
        inferred[kk, ss] = True
        out = ev.with_contact_normals(new)
        # Inferred contacts must meet the stricter cone.
        cos_occ = np.cos(np.arctan(self.config.occluded_friction_coef))
        dk = d[np.searchsorted(cand, kk)]
        sign = np.where(ss == 0, 1.0, -1.0)
        bad = np.sum(n_inf[silhouette] * dk, axis=1) * sign < cos_occ
        if bad.any():
            out.valid[kk[bad]] = False
            out.scores[kk[bad]] = 0.0
        return out, inferred

    # ----------------------------------------------------------------------------------
    def detect_depth(self, depth: np.ndarray, intrinsics: PinholeIntrinsics, mask: np.ndarray | None = None,
                     T_world_camera: np.ndarray | None = None, max_depth: float = np.inf) -> GraspSet:
        """Grasps from a depth image (+ target mask): camera frame, or world frame when
        ``T_world_camera`` is given. Invalid depths and an empty mask are handled (an
        empty mask gives an empty set)."""
        pc = depth_to_points(depth, intrinsics, mask, max_depth=max_depth)
        grasps = self.detect(pc.points_camera, viewpoint=np.zeros(3))
        return grasps.transformed(T_world_camera) if T_world_camera is not None else grasps
