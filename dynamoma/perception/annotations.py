"""Dense grasp annotations of an object mesh, graspnetAPI-style, cached on disk.

For each object, computed once from its full mesh, in the object (mesh) frame:

1. sample the surface densely (``point_spacing``) with face normals; a farthest-point
   subset of ``n_points`` of them are the *grasp points* (first contacts);
2. from each grasp point, march a ray along the inward normal through the dense samples
   to the opposite surface (first hit, and the last hit within the opening for hollow
   objects such as cups): this fixes the closing axis and the grasp centre;
3. around each closing axis, ``n_views`` approach directions (*views*) x
   ``in_plane_angles_deg`` (rotations of the gripper about its approach axis, which tilt
   the closing axis away from the surface normal, inside the friction cone) x ``depths``
   (tcp offset along the approach from the contact line);
4. keep a candidate when :func:`dynamoma.perception.gripper.evaluate_grasps` finds it
   antipodal under ``friction_coef`` (force closure), with both contacts on the pads and
   no gripper collision with the surface samples; its score comes from the smallest
   friction coefficient that closes it.

graspnetAPI enumerates the full grid points x 300 views x 12 angles x 4 depths and rejects
most of it; starting from the closing axis enumerates the same kind of grasps at a small
fraction of the cost (all grasps kept are antipodal by construction of the test, not of
the sampling).

The cache holds one ``.npz`` per object and configuration:
``<cache_dir>/<name>_<key>.npz``, where ``key`` hashes the mesh, the configuration, the
gripper and the seed. ``cache_dir`` defaults to ``$DYNAMOMA_GRASP_CACHE``, else
``$DYNAMOMA_CACHE/grasps``, else ``~/.cache/dynamoma/grasps``; :func:`check_cache_dir`
rejects one that is not a folder, or not writable when something must be built, before
any work. A cached file that cannot be read or disagrees with itself (say, 0 grasps but
marked graspable) is rebuilt.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from dynamoma.perception.grasps import GraspSet
from dynamoma.perception.gripper import GraspCheckConfig, GripperGeometry, evaluate_grasps, grasp_frames

__all__ = [
    "AnnotationConfig",
    "ObjectGrasps",
    "AnnotationSummary",
    "default_cache_dir",
    "check_cache_dir",
    "sample_surface",
    "farthest_point_sampling",
    "annotate_mesh",
    "load_annotations",
    "build_cache",
    "write_counts_table",
    "FORMAT_VERSION",
]

#: Bumped whenever the algorithm changes the grasps it produces (invalidates caches).
FORMAT_VERSION = 3


@dataclass(frozen=True)
class AnnotationConfig:
    """Parameters of :func:`annotate_mesh` (lengths in m).

    * ``n_points``: grasp points (first contacts) per object, farthest-point sampled.
    * ``n_views``: approach directions around each closing axis (30 degree steps at 12).
    * ``in_plane_angles_deg``: rotations about the approach axis (graspnetAPI's in-plane
      angles), relative to the closing axis along the surface normal.
    * ``depths``: tcp offsets along the approach from the contact line; the contacts then
      sit at tcp z = -depth, inside the pad range [-0.025, 0.015].
    * ``point_spacing``: target spacing of the dense surface samples (bounded by
      ``min_surface_points`` / ``max_surface_points``).
    * ``palm_voxel``: voxel size of the coarser cloud used for the palm collision test.
    * ``check``: the shared grasp-check tolerances (friction coefficient etc.).
    * ``min_grasps``: an object with fewer grasps is marked not graspable.
    * ``retry_points``: an object with fewer than ``min_grasps`` grasps is annotated again
      with this many grasp points (thin-walled containers only have grasps on their rims
      and handles, which 300 points sample too sparsely); 0 disables the retry.
    * ``max_grasps``: keep at most this many (a seeded random subset), ``None`` = all.
    """

    n_points: int = 300
    n_views: int = 12
    in_plane_angles_deg: tuple[float, ...] = (-24.0, -12.0, 0.0, 12.0, 24.0)
    depths: tuple[float, ...] = (-0.01, 0.0, 0.01, 0.02)
    point_spacing: float = 0.0035
    min_surface_points: int = 3000
    max_surface_points: int = 15000
    palm_voxel: float = 0.005
    check: GraspCheckConfig = field(default_factory=GraspCheckConfig)
    min_grasps: int = 50
    retry_points: int = 1200
    max_grasps: int | None = 10000

    def __post_init__(self) -> None:
        if self.n_points < 1 or self.n_views < 1 or not self.depths or not self.in_plane_angles_deg:
            raise ValueError("n_points, n_views must be >= 1, depths and in_plane_angles_deg non-empty")
        if self.point_spacing <= 0 or self.palm_voxel <= 0:
            raise ValueError("point_spacing and palm_voxel must be positive")


@dataclass
class ObjectGrasps:
    """Annotations of one object: ``grasps`` (object frame), force-closure ``mu`` per
    grasp, whether the object is ``graspable`` (and why not, ``reason``), how many
    candidates were checked, build time (s), ``seed``, the cache ``key`` and whether it
    was read ``from_cache``."""

    name: str
    grasps: GraspSet
    mu: np.ndarray
    graspable: bool
    reason: str
    n_candidates: int
    build_seconds: float
    seed: int
    key: str = ""
    from_cache: bool = False

    def __len__(self) -> int:
        return len(self.grasps)

    def save(self, path: str | os.PathLike) -> None:
        """Write to ``path`` (``.npz``) atomically."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = dict(name=self.name, graspable=self.graspable, reason=self.reason, n_candidates=self.n_candidates,
                    build_seconds=self.build_seconds, seed=self.seed, key=self.key, version=FORMAT_VERSION)
        tmp = path.with_name(path.name + f".tmp{os.getpid()}.npz")
        np.savez_compressed(tmp, mu=self.mu, meta=np.array(json.dumps(meta)), **self.grasps.to_arrays())
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ObjectGrasps":
        """Read a file written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            grasps = GraspSet.from_arrays(f)
            mu = np.asarray(f["mu"], float)
        return cls(name=meta["name"], grasps=grasps, mu=mu, graspable=bool(meta["graspable"]), reason=meta["reason"],
                   n_candidates=int(meta["n_candidates"]), build_seconds=float(meta["build_seconds"]),
                   seed=int(meta["seed"]), key=meta["key"], from_cache=True)


@dataclass(frozen=True)
class AnnotationSummary:
    """One row of the per-object counts table."""

    name: str
    n_grasps: int
    graspable: bool
    reason: str
    build_seconds: float
    from_cache: bool


def default_cache_dir() -> Path:
    """``$DYNAMOMA_GRASP_CACHE``, else ``$DYNAMOMA_CACHE/grasps``, else ``~/.cache/dynamoma/grasps``."""
    if os.environ.get("DYNAMOMA_GRASP_CACHE"):
        return Path(os.environ["DYNAMOMA_GRASP_CACHE"]).expanduser()
    if os.environ.get("DYNAMOMA_CACHE"):
        return Path(os.environ["DYNAMOMA_CACHE"]).expanduser() / "grasps"
    return Path("~/.cache/dynamoma/grasps").expanduser()


def check_cache_dir(cache_dir: str | os.PathLike | None = None, write: bool = True) -> Path:
    """The cache folder (``cache_dir`` or :func:`default_cache_dir`), checked before any work.

    Raises ``ValueError`` naming the folder (and the environment variable it came from)
    when it, or the nearest existing folder above it, is not a folder, or when ``write``
    and the folder could not be created or written. Creates nothing.
    """
    if cache_dir is not None:
        folder, source = Path(cache_dir).expanduser(), "grasp cache folder"
    else:
        folder = default_cache_dir()
        var = next((v for v in ("DYNAMOMA_GRASP_CACHE", "DYNAMOMA_CACHE") if os.environ.get(v)), None)
        source = f"grasp cache folder (from ${var}={os.environ[var]})" if var else "grasp cache folder"
    existing = folder
    while not existing.exists() and existing.parent != existing:
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"{source} {folder}: {existing} is a file, not a folder")
    if write and not os.access(existing, os.W_OK | os.X_OK):
        what = "is not writable" if existing == folder else f"cannot be created ({existing} is not writable)"
        raise ValueError(f"{source} {folder} {what}")
    return folder


def _check_stored(og: ObjectGrasps, key: str, cfg: AnnotationConfig) -> None:
    """Raise ``ValueError`` unless a loaded cache entry is consistent with its meta and key."""
    n = len(og.grasps)
    if og.key != key:
        raise ValueError(f"cache key {og.key!r} is not the file's {key!r}")
    if len(og.mu) != n:
        raise ValueError(f"{len(og.mu)} friction values for {n} grasps")
    if og.graspable and n < cfg.min_grasps:
        raise ValueError(f"marked graspable with {n} grasps (< min_grasps={cfg.min_grasps})")
    if n and not (np.isfinite(og.grasps.transforms).all() and np.isfinite(og.mu).all()):
        raise ValueError("non-finite grasp poses or friction values")


# --------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------
def sample_surface(mesh, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` area-uniform random points on ``mesh`` (a ``trimesh.Trimesh``) and their
    face normals, (count, 3) each, reproducible from ``rng``."""
    tri = np.asarray(mesh.triangles, float)
    area = np.asarray(mesh.area_faces, float)
    if tri.size == 0 or area.sum() <= 0:
        raise ValueError("mesh has no surface area")
    face = rng.choice(len(tri), size=int(count), p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    normals = np.asarray(mesh.face_normals, float)[face]
    return pts, normals


def farthest_point_sampling(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``k`` points spread by greedy farthest-point sampling (random start)."""
    n = len(points)
    k = min(int(k), n)
    if k <= 0:
        return np.zeros(0, int)
    idx = np.empty(k, int)
    idx[0] = rng.integers(n)
    d = np.sum((points - points[idx[0]]) ** 2, axis=1)
    for i in range(1, k):
        idx[i] = int(np.argmax(d))
        d = np.minimum(d, np.sum((points - points[idx[i]]) ** 2, axis=1))
    return idx


def _voxel_representatives(points: np.ndarray, voxel: float) -> np.ndarray:
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def _ray_hits(points: np.ndarray, normals: np.ndarray, tree: cKDTree, seeds: np.ndarray, max_t: float,
              spacing: float) -> list[tuple[int, np.ndarray, float]]:
    """For each seed, the surface crossings along its inward normal within ``max_t``.

    Returns (seed index, closing direction, distance) for the first crossing and, when
    distinct, the last one. Crossings are found by marching along the ray and looking for a
    dense surface sample within ``tol`` of the marching point whose normal faces along the
    ray (an exit through the opposite surface; this separates a thin wall's far side from
    the seed's own surface).
    """
    step = 0.5 * spacing
    tol = 0.75 * spacing + 0.5 * step
    t = np.arange(0.001, max_t + 1e-12, step)
    p0 = points[seeds]
    u = -normals[seeds]
    q = p0[:, None, :] + t[None, :, None] * u[:, None, :]
    dist, nn = tree.query(q.reshape(-1, 3), k=4, distance_upper_bound=tol)
    S, K = len(seeds), len(t)
    found = np.isfinite(dist)
    nn = np.where(found, nn, 0)
    facing = np.einsum("skj,sj->sk", normals[nn].reshape(S, K * 4, 3), u).reshape(S, K, 4) > 0.3
    proj = np.einsum("skj,sj->sk", points[nn].reshape(S, K * 4, 3) - p0[:, None, :], u).reshape(S, K, 4)
    good = found.reshape(S, K, 4) & facing & (proj > 1e-3)
    hit = good.any(2)
    out = []
    for i in np.nonzero(hit.any(1))[0]:
        js = np.nonzero(hit[i])[0]
        cands = [js[0]] if js[-1] - js[0] < 0.005 / step else [js[0], js[-1]]
        for j in cands:
            k = int(np.argmax(good[i, j]))
            out.append((int(seeds[i]), u[i], float(proj[i, j, k])))
    return out


# --------------------------------------------------------------------------------------
# Annotation
# --------------------------------------------------------------------------------------
def annotate_mesh(
    mesh,
    config: AnnotationConfig | None = None,
    geometry: GripperGeometry | None = None,
    seed: int | np.random.Generator = 0,
    name: str = "",
) -> ObjectGrasps:
    """Dense grasp annotations of ``mesh`` (a ``trimesh.Trimesh`` in metres), in its frame.

    Deterministic for a given ``seed`` (int or ``numpy.random.Generator``). No caching
    (see :func:`load_annotations`).
    """
    cfg = config or AnnotationConfig()
    g = geometry or GripperGeometry()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    seed_int = -1 if isinstance(seed, np.random.Generator) else int(seed)
    t0 = time.perf_counter()

    area = float(mesh.area)
    n_surf = int(np.clip(area / cfg.point_spacing**2, cfg.min_surface_points, cfg.max_surface_points))
    pts, nrm = sample_surface(mesh, n_surf, rng)
    spacing = float(np.sqrt(area / n_surf))
    tree = cKDTree(pts)
    palm_pts = pts[_voxel_representatives(pts, cfg.palm_voxel)]
    palm_tree = cKDTree(palm_pts)

    max_t = g.max_width - 2 * cfg.check.clearance
    depths = np.asarray(cfg.depths, float)
    nv, nd = cfg.n_views, len(depths)
    ip = np.radians(np.asarray(cfg.in_plane_angles_deg, float))
    ni = len(ip)
    r_f = g.finger_radius() + np.abs(depths).max() + cfg.check.collision_margin + 1e-3
    r_p = g.bounding_radius() + np.abs(depths).max() + cfg.check.collision_margin + 1e-3

    def grasps_from(n_points: int):
        seeds = farthest_point_sampling(pts, n_points, rng)
        hits = _ray_hits(pts, nrm, tree, seeds, max_t, spacing)
        kept_T, kept_w, kept_s, kept_mu = [], [], [], []
        n_cand = 0
        if not hits:
            return hits, kept_T, kept_w, kept_s, kept_mu, n_cand
        centers0 = np.array([pts[s] + u * tt / 2 for s, u, tt in hits])
        fine_nb = tree.query_ball_point(centers0, r_f, return_sorted=False)
        palm_nb = palm_tree.query_ball_point(centers0, r_p, return_sorted=False)
        for k, (s, u, tt) in enumerate(hits):
            # Views around the closing axis u, with a random phase per axis.
            e1 = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(u, e1)
            th = rng.uniform(0, 2 * np.pi / nv) + np.arange(nv) * (2 * np.pi / nv)
            a = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2  # (nv, 3) approach views
            # In-plane angles: rotate the closing axis about each approach (u is orthogonal to a).
            y = np.cos(ip)[None, :, None] * u + np.sin(ip)[None, :, None] * np.cross(a, u)[:, None, :]  # (nv, ni, 3)
            A = np.broadcast_to(a[:, None, None, :], (nv, ni, nd, 3)).reshape(-1, 3)
            Y = np.broadcast_to(y[:, :, None, :], (nv, ni, nd, 3)).reshape(-1, 3)
            D = np.broadcast_to(depths[None, None, :], (nv, ni, nd)).reshape(-1)
            R = grasp_frames(A, Y)
            c = centers0[k] + A * D[:, None]
            win = np.broadcast_to(tt / np.cos(ip)[None, :, None] + 2 * cfg.check.clearance, (nv, ni, nd)).reshape(-1)
            fi = np.asarray(fine_nb[k], int)
            pi = np.asarray(palm_nb[k], int)
            ev = evaluate_grasps(R, c, pts[fi], nrm[fi], windows=win,
                                 palm_points=palm_pts[pi], geometry=g, config=cfg.check)
            n_cand += len(ev)
            v = ev.valid
            if v.any():
                kept_T.append(ev.transforms[v])
                kept_w.append(ev.widths[v])
                kept_s.append(ev.scores[v])
                kept_mu.append(ev.mu[v])
        return hits, kept_T, kept_w, kept_s, kept_mu, n_cand

    hits, kept_T, kept_w, kept_s, kept_mu, n_cand = grasps_from(cfg.n_points)
    n_first = sum(len(w) for w in kept_w)
    if hits and n_first < cfg.min_grasps and cfg.retry_points > cfg.n_points:
        retry = grasps_from(cfg.retry_points)
        n_cand += retry[5]
        if sum(len(w) for w in retry[2]) > n_first:
            hits, kept_T, kept_w, kept_s, kept_mu = retry[:5]

    if kept_T:
        grasps = GraspSet(np.concatenate(kept_T), np.concatenate(kept_s), np.concatenate(kept_w))
        mu = np.concatenate(kept_mu)
    else:
        grasps, mu = GraspSet.empty(), np.zeros(0)
    if cfg.max_grasps is not None and len(grasps) > cfg.max_grasps:
        sel = np.sort(rng.choice(len(grasps), cfg.max_grasps, replace=False))
        grasps, mu = grasps[sel], mu[sel]

    n = len(grasps)
    if not hits:
        reason = f"too large: no opposite surfaces within {max_t:.3f} m along any normal"
    elif n == 0:
        reason = "no collision-free antipodal grasp (too large or too thin for the fingers)"
    elif n < cfg.min_grasps:
        reason = f"only {n} grasps (< min_grasps={cfg.min_grasps})"
    else:
        reason = ""
    return ObjectGrasps(name=name, grasps=grasps, mu=mu, graspable=n >= cfg.min_grasps, reason=reason,
                        n_candidates=n_cand, build_seconds=time.perf_counter() - t0, seed=seed_int)


def _cache_key(mesh_bytes: bytes, cfg: AnnotationConfig, g: GripperGeometry, seed: int) -> str:
    h = hashlib.sha1()
    h.update(mesh_bytes)
    h.update(json.dumps([FORMAT_VERSION, dataclasses.asdict(cfg), dataclasses.asdict(g), int(seed)],
                        sort_keys=True, default=str).encode())
    return h.hexdigest()[:12]


def load_annotations(
    obj,
    cache_dir: str | os.PathLike | None = None,
    seed: int = 0,
    config: AnnotationConfig | None = None,
    geometry: GripperGeometry | None = None,
    rebuild: bool = False,
    name: str | None = None,
) -> ObjectGrasps:
    """Annotations of ``obj`` from the cache, computing and storing them on a miss.

    ``obj`` is a registry name (``"025_mug"`` or ``"mug"``; unknown names raise
    ``KeyError`` with close matches) or a ``trimesh.Trimesh`` (then give ``name`` for the
    file name; the key hashes the vertices and faces). ``rebuild=True`` ignores the cache.
    """
    cfg = config or AnnotationConfig()
    g = geometry or GripperGeometry()
    if isinstance(obj, str):
        from dynamoma.perception.objects import get_object, load_mesh

        info = get_object(obj)
        name = info.name
        mesh_bytes = info.mesh_path.read_bytes() + repr(info.scale).encode()
        mesh = None
    else:
        mesh = obj
        name = name or "mesh"
        mesh_bytes = np.ascontiguousarray(mesh.vertices, float).tobytes() + np.ascontiguousarray(mesh.faces).tobytes()
    key = _cache_key(mesh_bytes, cfg, g, seed)
    folder = check_cache_dir(cache_dir, write=False)
    path = folder / f"{name}_{key}.npz"
    if path.exists() and not rebuild:
        try:
            og = ObjectGrasps.load(path)
            _check_stored(og, key, cfg)
            return og
        except Exception:  # a corrupt, truncated or inconsistent file: rebuild it
            pass
    check_cache_dir(cache_dir, write=True)  # before the build, not after it
    if mesh is None:
        mesh = load_mesh(name)
    out = annotate_mesh(mesh, cfg, g, seed=seed, name=name)
    out.key = key
    out.save(path)
    # What is stored differs from the fresh arrays in the last bit (the poses are rebuilt on
    # loading): hand out the stored form, so a cold and a warm cache give the same episode.
    stored = ObjectGrasps.load(path)
    stored.from_cache, stored.build_seconds = False, out.build_seconds
    return stored


def _build_one(args) -> AnnotationSummary:
    name, cache_dir, seed, config, geometry, rebuild = args
    og = load_annotations(name, cache_dir=cache_dir, seed=seed, config=config, geometry=geometry, rebuild=rebuild)
    return AnnotationSummary(og.name, len(og), og.graspable, og.reason, og.build_seconds, og.from_cache)


def build_cache(
    names: Iterable[str] | None = None,
    cache_dir: str | os.PathLike | None = None,
    seed: int = 0,
    workers: int = 1,
    config: AnnotationConfig | None = None,
    geometry: GripperGeometry | None = None,
    rebuild: bool = False,
    progress: bool = True,
) -> list[AnnotationSummary]:
    """Build (or reuse) the annotation cache of ``names`` (default: all 78 YCB objects).

    ``workers`` > 1 builds objects in parallel processes. Shows a tqdm progress bar
    unless ``progress=False``. Returns one :class:`AnnotationSummary` per object, in the
    order of ``names``; ``build_seconds`` is the original build time (also for cached
    objects).
    """
    from dynamoma.perception.objects import object_names, resolve_name

    names = [resolve_name(n) for n in (object_names() if names is None else names)]
    if workers < 1:
        raise ValueError("workers must be >= 1")
    check_cache_dir(cache_dir, write=True)
    jobs = [(n, cache_dir, seed, config, geometry, rebuild) for n in names]
    from tqdm.auto import tqdm

    bar = tqdm(total=len(jobs), desc="grasp annotations", unit="obj", disable=not progress)
    results: dict[str, AnnotationSummary] = {}
    if workers == 1:
        for job in jobs:
            bar.set_postfix_str(job[0])
            results[job[0]] = _build_one(job)
            bar.update()
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=workers) as ex:
            futs = {ex.submit(_build_one, job): job[0] for job in jobs}
            for f in as_completed(futs):
                results[futs[f]] = f.result()
                bar.set_postfix_str(futs[f])
                bar.update()
    bar.close()
    return [results[n] for n in names]


def write_counts_table(summaries: Sequence[AnnotationSummary], path: str | os.PathLike, total_seconds: float | None = None,
                       header: str = "") -> None:
    """Write the per-object counts table as Markdown (``.md``) or JSON (``.json``)."""
    path = Path(path)
    rows = [dataclasses.asdict(s) for s in summaries]
    if path.suffix == ".json":
        path.write_text(json.dumps({"total_seconds": total_seconds, "objects": rows}, indent=1) + "\n")
        return
    from dynamoma.perception.objects import get_object

    lines = [header] if header else []
    lines += ["| object | split | n_grasps | graspable | build s | note |", "|---|---|---:|:---:|---:|---|"]
    for s in summaries:
        try:
            split = get_object(s.name).split
        except KeyError:
            split = "-"
        lines.append(f"| {s.name} | {split} | {s.n_grasps} | {'yes' if s.graspable else 'no'} | "
                     f"{s.build_seconds:.2f} | {s.reason} |")
    counts = np.array([s.n_grasps for s in summaries])
    if len(counts):
        lines += ["", f"{len(summaries)} objects, {sum(s.graspable for s in summaries)} graspable; grasps per object: "
                  f"min {counts.min()}, median {int(np.median(counts))}, max {counts.max()}, total {counts.sum()}."]
        build = sum(s.build_seconds for s in summaries)
        lines.append(f"Sum of per-object build times: {build:.1f} s" +
                     (f"; wall time of the whole build: {total_seconds:.1f} s." if total_seconds else "."))
    path.write_text("\n".join(lines) + "\n")
