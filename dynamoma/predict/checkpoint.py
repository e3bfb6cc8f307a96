"""Save and load a learned predictor: one ``torch.save`` file holding a plain dict
(loadable with ``weights_only=True``: tensors, numbers, strings, lists and dicts only):

``format`` ("dynamoma.predictor"), ``format_version`` (:data:`FORMAT_VERSION`),
``model_config``, ``feature_config``, ``diffusion_config`` (dicts of the dataclasses),
``normalizer`` (``offset``/``scale`` tensors, T x 9), ``anchors`` (K x T x 9 normalised, or
``None``), ``state_dict`` (the network's weights) and ``meta`` (free-form: training
command, seed, data size, metrics).

Loading raises ``ValueError`` with the reason for a file that is not a torch file, not
a predictor checkpoint, of another format version, whose weights do not fit its
configuration, or whose ``feature_config`` disagrees in a value (say ``history_dt``) with
the collection config of the data it was trained on (``meta["data_meta"]["collect_config"]``,
when recorded): see :func:`check_feature_config`.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import torch

from dynamoma.predict.core import DiffusionConfig, PredictorCore
from dynamoma.predict.features import FeatureConfig
from dynamoma.predict.model import ModelConfig, TrajectoryDenoiser
from dynamoma.predict.normalize import RangeNormalizer

__all__ = ["FORMAT", "FORMAT_VERSION", "FEATURE_FIELDS", "save_checkpoint", "load_checkpoint",
           "check_feature_config", "training_data_config"]

FORMAT = "dynamoma.predictor"
FORMAT_VERSION = 1
#: Feature fields a data set's collection config fixes: a predictor must use the same values.
FEATURE_FIELDS = ("horizon", "dt", "history_len", "history_dt", "max_candidates")


def check_feature_config(features: FeatureConfig, data_config: dict | None, what: str) -> None:
    """Raise ``ValueError`` naming every field of :data:`FEATURE_FIELDS` whose value in
    ``features`` differs from ``data_config`` (a collection config; ``None`` or a missing
    field: not checked). ``what`` names the two sides in the message."""
    if not isinstance(data_config, dict):
        return
    bad = []
    for name in FEATURE_FIELDS:
        if name not in data_config:
            continue
        mine, theirs = getattr(features, name), data_config[name]
        try:
            same = abs(float(mine) - float(theirs)) <= 1e-9 * max(1.0, abs(float(theirs)))
        except (TypeError, ValueError):
            same = False
        if not same:
            bad.append(f"{name} = {mine!r} (data: {theirs!r})")
    if bad:
        raise ValueError(f"{what}: feature_config differs from the data's collection config: {'; '.join(bad)}")


def training_data_config(meta: dict | None) -> dict | None:
    """The collection config of the training data recorded in a checkpoint's ``meta``, or ``None``."""
    c = ((meta or {}).get("data_meta") or {}).get("collect_config")
    return c if isinstance(c, dict) else None


def save_checkpoint(path: str | Path, core: PredictorCore, features: FeatureConfig, meta: dict | None = None) -> Path:
    """Write the network, its configs, normaliser, anchors and ``meta`` with a format version."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from dataclasses import asdict

    blob = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model_config": core.model.cfg.to_dict(),
        "feature_config": asdict(features),
        "diffusion_config": core.cfg.to_dict(),
        "normalizer": {k: torch.as_tensor(v) for k, v in core.normalizer.state_dict().items()},
        "anchors": None if core.anchors is None else core.anchors.clone(),
        "state_dict": {k: v.detach().clone() for k, v in core.model.state_dict().items()},
        "meta": meta or {},
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)
    return path


def _dataclass_from(cls, d, what: str, path):
    if not isinstance(d, dict):
        raise ValueError(f"{path}: checkpoint field {what!r} is missing or not a mapping")
    names = {f.name for f in fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f"{path}: checkpoint {what} has unknown keys {sorted(unknown)}")
    try:
        return cls(**d)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: checkpoint {what} is invalid: {exc}") from None


def load_checkpoint(path: str | Path) -> tuple[PredictorCore, FeatureConfig, dict]:
    """``(core, feature_config, meta)`` of a checkpoint file; the network is in eval mode."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no predictor checkpoint at {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated / not a torch file / unsafe content
        raise ValueError(f"{path}: not a readable predictor checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{path}: not a dynamoma predictor checkpoint (format field missing or wrong)")
    if blob.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: checkpoint format version {blob.get('format_version')!r}, this code reads {FORMAT_VERSION}"
        )
    mcfg = _dataclass_from(ModelConfig, blob.get("model_config"), "model_config", path)
    fcfg = _dataclass_from(FeatureConfig, blob.get("feature_config"), "feature_config", path)
    dcfg = _dataclass_from(DiffusionConfig, blob.get("diffusion_config"), "diffusion_config", path)
    if fcfg.horizon != mcfg.horizon or fcfg.history_len != mcfg.history_len or fcfg.max_candidates != mcfg.max_candidates:
        raise ValueError(f"{path}: feature_config and model_config disagree on horizon / history_len / max_candidates")
    try:
        norm = RangeNormalizer(blob["normalizer"]["offset"].numpy(), blob["normalizer"]["scale"].numpy())
    except (KeyError, TypeError, AttributeError, ValueError) as exc:
        raise ValueError(f"{path}: checkpoint normalizer is invalid ({exc})") from None
    if norm.offset.shape != (mcfg.horizon, 9):
        raise ValueError(f"{path}: normalizer shape {norm.offset.shape} does not match horizon {mcfg.horizon} x 9")
    model = TrajectoryDenoiser(mcfg)
    try:
        model.load_state_dict(blob["state_dict"], strict=True)
    except (KeyError, RuntimeError, TypeError) as exc:
        raise ValueError(f"{path}: network weights do not match the configuration: {exc}") from None
    model.eval()
    core = PredictorCore(model, dcfg, norm, blob.get("anchors"))  # raises ValueError on bad anchors
    meta = dict(blob.get("meta") or {})
    check_feature_config(fcfg, training_data_config(meta), f"{path} (against its training data)")
    return core, fcfg, meta
