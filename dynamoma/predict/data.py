"""Training sequences of the learned predictors: the on-disk format (loading needs no
simulator; they are collected by :mod:`dynamoma.train.collect`, ``dynamoma collect``).

Splits by episode: ``train`` and ``val`` on the training objects (disjoint episode seeds),
``test`` on the held-out test objects.

**Frames**: every ``frame_every``-th control step at which the agent has a fused grasp
``g_cur`` (the grasp the agent tracks: fused, committed or remembered). Per frame:

* ``times`` (H,): the history grid ``t - i * history_dt`` (s, oldest first);
* ``grasps``, ``object_poses`` (observed, noisy, mesh frame), ``camera_poses`` (H, 9):
  9-D world poses at the grid times; NaN rows where there was no ``g_cur`` or before the
  episode start;
* ``candidates`` (M, 10) + ``candidates_mask`` (M,): the raw grasp candidates of the frame
  (world, best by score first);
* ``target`` (T, 9), the **ground-truth future grasp trajectory**, world frame: the newest
  ``g_cur`` (world pose G at time t) carried rigidly along the object's *true* motion,
  ``G_j = C(t + j dt) C(t)^-1 G`` for ``j = 1 .. T`` where ``C`` is the true object pose
  (the motion's centre frame; the fixed mesh offset cancels);
* ``episode``, ``step``, ``setting`` (index into ``settings``), ``object`` (index into
  ``objects``), ``seed``.

**Format**: one compressed ``.npz`` per split (float32 arrays; ``format_version``
= :data:`DATA_FORMAT_VERSION`; ``meta``: a JSON string with the collection config, the
setting and object names).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dynamoma.predict.interface import History

__all__ = ["ARRAY_FIELDS", "DATA_FORMAT_VERSION", "SequenceData", "load_split", "save_split"]

DATA_FORMAT_VERSION = 1


@dataclass
class SequenceData:
    """One split in memory (see the module docstring for the fields)."""

    times: np.ndarray
    grasps: np.ndarray
    object_poses: np.ndarray
    camera_poses: np.ndarray
    candidates: np.ndarray
    candidates_mask: np.ndarray
    target: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    setting: np.ndarray
    object: np.ndarray
    seed: np.ndarray
    meta: dict

    def __len__(self) -> int:
        return len(self.target)

    @property
    def settings(self) -> list[str]:
        return list(self.meta["settings"])

    def history(self, i: int, drop_missing: bool = False) -> History:
        """The :class:`History` of frame ``i`` (NaN rows kept, or dropped with ``drop_missing``)."""
        t = self.times[i].astype(np.float64)
        g, o, c = (a[i].astype(np.float64) for a in (self.grasps, self.object_poses, self.camera_poses))
        if drop_missing:
            ok = np.all(np.isfinite(g), 1) & np.all(np.isfinite(o), 1) & np.all(np.isfinite(c), 1)
            t, g, o, c = t[ok], g[ok], o[ok], c[ok]
        cand = self.candidates[i][self.candidates_mask[i].astype(bool)].astype(np.float64)
        return History(times=t, grasps=g, object_poses=o, camera_poses=c, candidates=cand)

    def subset(self, idx: np.ndarray) -> "SequenceData":
        arrays = {k: getattr(self, k)[idx] for k in ARRAY_FIELDS}
        return SequenceData(**arrays, meta=self.meta)


ARRAY_FIELDS = ("times", "grasps", "object_poses", "camera_poses", "candidates", "candidates_mask", "target",
           "episode", "step", "setting", "object", "seed")


def save_split(path: Path, arrays: dict, meta: dict) -> Path:
    """Write one split (arrays + JSON ``meta`` + ``format_version``) atomically as ``.npz``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, format_version=np.int64(DATA_FORMAT_VERSION), meta=np.array(json.dumps(meta)), **arrays)
    tmp.replace(path)
    return path


def load_split(path: str | Path) -> SequenceData:
    """Read one split file; ``ValueError`` if it is not a predictor data file of this version."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no predictor data at {path}")
    try:
        z = np.load(path, allow_pickle=False)
        version = int(z["format_version"])
        meta = json.loads(str(z["meta"]))
        arrays = {k: z[k] for k in ARRAY_FIELDS}
    except Exception as exc:
        raise ValueError(f"{path}: not a predictor data file ({type(exc).__name__}: {exc})") from None
    if version != DATA_FORMAT_VERSION:
        raise ValueError(f"{path}: data format version {version}, this code reads {DATA_FORMAT_VERSION}")
    return SequenceData(**arrays, meta=meta)
