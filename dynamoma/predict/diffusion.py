"""The learned grasp-trajectory predictors behind the :class:`Predictor` interface.

* :class:`DiffusionPredictor`: the paper's anchor-based truncated diffusion;
* :class:`VanillaDiffusionPredictor`: the same network from pure Gaussian noise;
* :class:`RegressionPredictor`: a single-mode regressor.

All three are a :class:`~dynamoma.predict.core.PredictorCore` plus the feature
extraction of :mod:`dynamoma.predict.features`; :func:`load_predictor` gives the right one
for a checkpoint. ``predict(history)`` returns K trajectories (K x T x 9, world frame,
step j = j * dt s after the newest history time), confidences (the sigmoid of the logits,
normalised to sum to 1) and the index of the selected mode (the most confident one, or
with ``select = "risk"`` the minimum-Bayes-risk one: see :meth:`PredictorCore.select`).

Determinism: the initial noise of every call comes from a generator seeded with
``seed``, so the same history always gives the same prediction (no hidden state).
Bad input (see :mod:`features`): an empty history, missing camera / object poses or a
non-finite newest grasp, camera or object pose raise ``ValueError``; older history
entries with NaN/inf and non-finite candidates are ignored (masked). A history shorter
than ``history_len`` grid points is padded by masking.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from dynamoma.predict.checkpoint import check_feature_config, load_checkpoint, training_data_config
from dynamoma.predict.core import CONTEXT_KEYS, PredictorCore
from dynamoma.predict.features import FeatureConfig, encode_history, frame_to_world, stack_features
from dynamoma.predict.interface import History, Prediction

__all__ = [
    "LearnedPredictor", "DiffusionPredictor", "VanillaDiffusionPredictor", "RegressionPredictor",
    "load_predictor", "default_checkpoint",
]

#: The shipped checkpoints (package data; their provenance is in ``models/predictor``).
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def default_checkpoint() -> Path:
    """``$DYNAMOMA_PREDICTOR`` if set, else the shipped ``dynamoma/predict/weights/predictor.pt``."""
    env = os.environ.get("DYNAMOMA_PREDICTOR")
    return Path(env).expanduser() if env else WEIGHTS_DIR / "predictor.pt"


class LearnedPredictor:
    """A :class:`Predictor` over a :class:`PredictorCore`; ``horizon`` and ``dt`` come from
    the feature configuration the network was trained with."""

    method: str = ""

    def __init__(self, core: PredictorCore, features: FeatureConfig, seed: int = 0, meta: dict | None = None,
                 num_threads: int | None = 1, jit: bool = True) -> None:
        if self.method and core.method != self.method:
            raise ValueError(f"{type(self).__name__} needs a {self.method!r} checkpoint, got {core.method!r}")
        check_feature_config(features, training_data_config(meta), f"{type(self).__name__} (against its training data)")
        self.core, self.features, self.seed, self.meta = core, features, int(seed), meta or {}
        self.num_threads, self.jit = num_threads, jit
        self._traced = None  # TorchScript traces (encoder, denoiser) for batch 1 (half the CPU time)
        core.model.eval()

    @property
    def horizon(self) -> int:
        return self.features.horizon

    @property
    def dt(self) -> float:
        return self.features.dt

    @property
    def num_modes(self) -> int:
        return self.core.model.cfg.num_modes

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.core.model.parameters())

    @classmethod
    def load(cls, path: str | Path | None = None, seed: int = 0, **kwargs) -> "LearnedPredictor":
        core, fcfg, meta = load_checkpoint(path or default_checkpoint())
        return cls(core, fcfg, seed=seed, meta=meta, **kwargs)

    def predict(self, history: History) -> Prediction:
        return self.predict_batch([history])[0]

    def predict_batch(self, histories: list[History]) -> list[Prediction]:
        feats = [encode_history(h, self.features) for h in histories]
        ctx = {k: torch.from_numpy(v) for k, v in stack_features(feats).items()}
        gen = torch.Generator().manual_seed(self.seed)
        old = torch.get_num_threads()
        if self.num_threads:
            torch.set_num_threads(self.num_threads)
        try:
            with torch.inference_mode():
                encode, denoise = self._trace(ctx) if len(feats) == 1 and self.jit else (None, None)
                traj, logits = self.core.sample(ctx, generator=gen, denoise=denoise, encode=encode)
        finally:
            if self.num_threads:
                torch.set_num_threads(old)
        selected = self.core.select(traj, logits).numpy()
        confs = self.core.confidences(logits).numpy()
        traj = self.core.normalizer.denormalize(traj.numpy().astype(np.float64))
        out = []
        for f, tr, conf, k in zip(feats, traj, confs, selected):
            world = frame_to_world(tr, f.frame)
            out.append(Prediction(trajectories=world, confidences=conf, selected=int(k)))
        return out


    def _trace(self, ctx):
        """(encoder, denoiser) TorchScript traces, built on the first batch-1 call; (None,
        None) if tracing fails (the eager modules are used then)."""
        if self._traced is None:
            import warnings

            m = self.core.model
            K, T = m.cfg.num_modes, m.cfg.horizon
            args = tuple(ctx[k] for k in CONTEXT_KEYS)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    encode = torch.jit.trace(_ContextEncoder(m), args, check_trace=False)
                    denoise = torch.jit.trace(
                        m, (torch.zeros(1, K, T, 9), torch.zeros(1, dtype=torch.long), m.encode_context(**ctx)),
                        check_trace=False,
                    )
                self._traced = (encode, denoise)
            except Exception:  # pragma: no cover - tracing is an optimisation only
                self._traced = (None, None)
        return self._traced


class _ContextEncoder(torch.nn.Module):
    """``model.encode_context`` with positional arguments (in :data:`CONTEXT_KEYS` order), to trace."""

    def __init__(self, model) -> None:
        super().__init__()
        self.model = model

    def forward(self, camera, obj, history_mask, candidates, candidates_mask):
        return self.model.encode_context(camera, obj, history_mask, candidates, candidates_mask)


class DiffusionPredictor(LearnedPredictor):
    """Anchor-based truncated diffusion (paper section 3.2): K anchors noised at T_trunc,
    2 DDIM steps, the most confident mode selected."""

    method = "truncated"


class VanillaDiffusionPredictor(LearnedPredictor):
    """Ablation: the same network from pure Gaussian noise, full DDIM schedule."""

    method = "vanilla"


class RegressionPredictor(LearnedPredictor):
    """A single-mode regressor (K = 1) with the same encoders."""

    method = "regression"


_BY_METHOD = {c.method: c for c in (DiffusionPredictor, VanillaDiffusionPredictor, RegressionPredictor)}


#: Predictors built by :func:`load_predictor`, by checkpoint file (path, size, mtime), seed
#: and options.
_LOADED: dict[tuple, LearnedPredictor] = {}


def load_predictor(path: str | Path | None = None, seed: int = 0, **kwargs) -> LearnedPredictor:
    """The predictor of the checkpoint's method (default: :func:`default_checkpoint`).

    One per process for the same checkpoint file (unchanged on disk), seed and options:
    TorchScript never gives back the memory of a trace (about 6 MB per predictor, measured
    by ``dynamoma soak``), and an agent is built per episode. A predictor keeps no state
    between calls, so sharing it changes no prediction; :meth:`LearnedPredictor.load`
    builds a private one."""
    p = Path(path or default_checkpoint())
    try:
        st = p.resolve().stat()
        key = (str(p.resolve()), st.st_size, st.st_mtime_ns, int(seed), tuple(sorted(kwargs.items())))
        hash(key)
    except (OSError, TypeError):  # a missing file fails in load_checkpoint; unhashable options: no sharing
        key = None
    if key is not None and key in _LOADED:
        return _LOADED[key]
    core, fcfg, meta = load_checkpoint(p)
    predictor = _BY_METHOD[core.method](core, fcfg, seed=seed, meta=meta, **kwargs)
    if key is not None:
        _LOADED[key] = predictor
    return predictor
