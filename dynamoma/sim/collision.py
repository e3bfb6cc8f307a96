"""Collision shapes of the objects: a convex decomposition of each YCB mesh.

MuJoCo collides a mesh geom through its convex hull, which fills a mug's handle, the
notch of a spray bottle and the gaps between an airplane's wings: fingers closing on an
annotated grasp there (annotations use the real mesh) would meet the hull first. Each
object therefore collides through a set of convex parts from an approximate convex
decomposition (CoACD, :data:`COACD_PARAMS`), while the real mesh stays the visual and
camera geometry and carries the mass.

The parts of the benchmark objects ship with the package (``dynamoma/sim/data/collision``,
made by ``dynamoma build-collision``, seeded, about 10 kB an object); any other mesh is
decomposed on first use and cached in ``$DYNAMOMA_CACHE/collision`` (default
``~/.cache/dynamoma/collision``). Every file is keyed by the mesh file's digest and the
parameters, so a changed mesh or setting is never served stale parts.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["COACD_PARAMS", "SHIPPED_DIR", "build_collision", "cache_dir", "collision_parts", "decompose", "parts_path"]

#: CoACD settings (concavity threshold, at most 12 parts of at most 64 vertices each, seeded).
COACD_PARAMS: dict = dict(threshold=0.05, max_convex_hull=12, preprocess_resolution=30, resolution=500,
                          mcts_iterations=40, mcts_max_depth=2, mcts_nodes=16, decimate=True, max_ch_vertex=64,
                          seed=0)
FORMAT_VERSION = 1
#: Where the parts of the benchmark objects ship.
SHIPPED_DIR = Path(__file__).resolve().parent / "data" / "collision"


def cache_dir() -> Path:
    """``$DYNAMOMA_CACHE/collision``, else ``~/.cache/dynamoma/collision``."""
    root = os.environ.get("DYNAMOMA_CACHE")
    return (Path(root).expanduser() if root else Path("~/.cache/dynamoma").expanduser()) / "collision"


def _key(mesh_path: Path, scale: float) -> str:
    h = hashlib.sha1(mesh_path.read_bytes())
    h.update(json.dumps([FORMAT_VERSION, COACD_PARAMS, float(scale)], sort_keys=True).encode())
    return h.hexdigest()[:12]


def parts_path(name: str, folder: Path | None = None) -> Path:
    """The file that holds (or would hold) object ``name``'s parts in ``folder``
    (default: the shipped folder)."""
    from dynamoma.perception.objects import get_object

    info = get_object(name)
    return (SHIPPED_DIR if folder is None else Path(folder)) / f"{info.name}_{_key(info.mesh_path, info.scale)}.npz"


def decompose(vertices: np.ndarray, faces: np.ndarray) -> list[np.ndarray]:
    """Convex parts (each an ``(n, 3)`` array of hull vertices, the mesh's frame and units)
    of a triangle mesh, by CoACD with :data:`COACD_PARAMS`."""
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(np.asarray(vertices, float), np.asarray(faces, int)), **COACD_PARAMS)
    out = [np.asarray(v, np.float32) for v, _ in parts if len(v) >= 4]
    if not out:
        raise RuntimeError("the convex decomposition returned no part with a volume")
    return out


def _save(path: Path, parts: list[np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    counts = np.array([len(p) for p in parts], np.int64)
    # Written beside and renamed: a run killed mid-write leaves no truncated file.
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz")
    os.close(fd)
    np.savez_compressed(tmp, vertices=np.concatenate(parts), counts=counts)
    os.replace(tmp, path)


def _load(path: Path) -> list[np.ndarray]:
    with np.load(path) as f:
        V, counts = f["vertices"], f["counts"]
    if counts.ndim != 1 or counts.sum() != len(V) or (counts < 4).any() or not np.isfinite(V).all():
        raise ValueError(f"corrupt collision file {path}")
    return np.split(V, np.cumsum(counts)[:-1])


def collision_parts(name: str, build: bool = True) -> list[np.ndarray]:
    """Convex parts of object ``name`` (mesh frame, m): the shipped file, else the cache,
    else (``build=True``) decomposed now and cached. A corrupt cached file is rebuilt;
    ``build=False`` and no file raise ``FileNotFoundError``."""
    from dynamoma.perception.objects import load_mesh

    shipped = parts_path(name)
    if shipped.is_file():
        return _load(shipped)
    cached = parts_path(name, cache_dir())
    if cached.is_file():
        try:
            return _load(cached)
        except (ValueError, OSError, KeyError):
            pass  # rebuilt below
    if not build:
        raise FileNotFoundError(f"no collision parts for {name!r} (run `dynamoma build-collision {name}`)")
    mesh = load_mesh(name)
    parts = decompose(mesh.vertices, mesh.faces)
    _save(cached, parts)
    return _load(cached)


def build_collision(names: list[str] | None = None, folder: Path | None = None, force: bool = False) -> list[Path]:
    """Decompose objects ``names`` (default: both benchmark splits) into ``folder``
    (default: the shipped folder), skipping those already there unless ``force``; the
    files written (or found)."""
    from tqdm import tqdm

    from dynamoma.perception.objects import benchmark_objects, get_object, load_mesh

    names = [get_object(n).name for n in names] if names else benchmark_objects("test") + benchmark_objects("train")
    folder = SHIPPED_DIR if folder is None else Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if not os.access(folder, os.W_OK):
        raise PermissionError(f"cannot write collision parts to {folder}")
    out = []
    for name in tqdm(names, desc="convex decomposition", unit="object"):
        path = parts_path(name, folder)
        if force or not path.is_file():
            mesh = load_mesh(name)
            _save(path, decompose(mesh.vertices, mesh.faces))
        out.append(path)
    return out
