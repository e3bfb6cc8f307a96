"""Saving and loading a trained policy, and running it.

A checkpoint is one ``torch.save`` file holding: ``format`` (:data:`FORMAT`), ``version``,
the :class:`~dynamoma.policy.config.PolicyConfig`, the actor's observation groups and
their widths, the model's constructor arguments, its ``state_dict`` (weights and the
normalisation statistics) and ``meta`` (how it was trained). Loading checks each of them
and names the file in every error.

The shipped weights are package data (``dynamoma/policy/weights``, see
``models/policy/README.md``); ``$DYNAMOMA_POLICY`` points elsewhere.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from dynamoma.policy.actions import ACTION_DIM
from dynamoma.policy.config import PolicyConfig

__all__ = ["FORMAT", "VERSION", "Policy", "default_policy_path", "load_policy", "save_policy"]

FORMAT = "dynamoma-policy"
VERSION = 1
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def default_policy_path() -> Path:
    """``$DYNAMOMA_POLICY`` if set, else the shipped ``dynamoma/policy/weights/dynamoma_rl.pt``."""
    env = os.environ.get("DYNAMOMA_POLICY")
    return Path(env).expanduser() if env else WEIGHTS_DIR / "dynamoma_rl.pt"


def save_policy(path: str | os.PathLike, model, config: PolicyConfig, groups: list[str], dims: Mapping[str, int],
                model_kwargs: Mapping[str, Any], meta: Mapping[str, Any] | None = None) -> Path:
    """Write the actor ``model`` (a :class:`~dynamoma.policy.model.PolicyModel`) with what
    is needed to rebuild it; written beside and renamed, so no half file is left."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT, "version": VERSION, "config": config.to_dict(), "groups": list(groups),
        "dims": {g: int(dims[g]) for g in groups}, "model_kwargs": dict(model_kwargs),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}, "meta": dict(meta or {}),
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


class Policy:
    """A loaded policy: ``policy(features) -> action`` (9, float64), deterministic (the
    Gaussian's mean). ``features`` is the dict of groups from
    :class:`~dynamoma.policy.features.FeatureBuilder` (one step) or a dict of
    ``(batch, n)`` arrays (:meth:`batch`)."""

    def __init__(self, model, config: PolicyConfig, groups: list[str], dims: dict[str, int], meta: dict,
                 path: Path | None = None) -> None:
        self.model, self.config, self.groups, self.dims, self.meta, self.path = model, config, groups, dims, meta, path
        self.model.eval()

    def batch(self, features: Mapping[str, np.ndarray]) -> np.ndarray:
        import torch
        from tensordict import TensorDict

        missing = [g for g in self.groups if g not in features]
        if missing:
            raise ValueError(f"policy needs feature groups {missing} (it was trained on {self.groups})")
        arrays = {}
        for g in self.groups:
            a = np.asarray(features[g], np.float32)
            if a.ndim != 2 or a.shape[1] != self.dims[g]:
                raise ValueError(f"feature group {g!r} must be (batch, {self.dims[g]}), got {a.shape}")
            arrays[g] = torch.from_numpy(a)
        td = TensorDict(arrays, batch_size=[next(iter(arrays.values())).shape[0]])
        # One intra-op thread: a batch-1 pass gains nothing from more, and benchmark
        # workers, one per core, would otherwise oversubscribe the machine.
        old = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            with torch.inference_mode():
                out = self.model(td).numpy().astype(float)
        finally:
            torch.set_num_threads(old)
        return out

    def __call__(self, features: Mapping[str, np.ndarray]) -> np.ndarray:
        return self.batch({g: np.asarray(features[g])[None] for g in self.groups if g in features})[0]


def build_model(groups: list[str], dims: Mapping[str, int], model_kwargs: Mapping[str, Any]):
    """A fresh :class:`~dynamoma.policy.model.PolicyModel` for these groups and widths."""
    import torch
    from tensordict import TensorDict

    from dynamoma.policy.model import PolicyModel

    obs = TensorDict({g: torch.zeros(1, int(dims[g])) for g in groups}, batch_size=[1])
    return PolicyModel(obs, {"actor": list(groups)}, "actor", ACTION_DIM, **dict(model_kwargs))


def load_policy(path: str | os.PathLike | None = None) -> Policy:
    """Load a checkpoint (default :func:`default_policy_path`). A missing, corrupt or
    mismatched file raises (``FileNotFoundError`` / ``ValueError``) naming it."""
    import torch

    path = Path(path) if path is not None else default_policy_path()
    if not path.is_file():
        raise FileNotFoundError(f"policy checkpoint not found: {path} (train one with `dynamoma train-policy`)")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # truncated or not a torch file
        raise ValueError(f"corrupt policy checkpoint {path}: {type(e).__name__}: {e}") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise ValueError(f"{path} is not a dynamoma policy checkpoint (format {ck.get('format') if isinstance(ck, dict) else type(ck).__name__!r})")
    if ck.get("version") != VERSION:
        raise ValueError(f"{path}: checkpoint version {ck.get('version')}, this library reads {VERSION}")
    try:
        config = PolicyConfig.from_dict(ck["config"])
        model = build_model(ck["groups"], ck["dims"], ck["model_kwargs"])
        model.load_state_dict(ck["state_dict"], strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise ValueError(f"policy checkpoint {path} does not match this library's policy: {e}") from None
    return Policy(model, config, list(ck["groups"]), dict(ck["dims"]), dict(ck.get("meta", {})), path)
