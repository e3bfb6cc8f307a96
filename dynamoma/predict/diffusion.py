"""The learned grasp-trajectory predictors behind the :class:`Predictor` interface.

* :class:`DiffusionPredictor`: the paper's anchor-based truncated diffusion;
* :class:`VanillaDiffusionPredictor`: the same network from pure Gaussian noise;
* :class:`RegressionPredictor`: a single-mode regressor.

All three are a :class:`~dynamoma.predict.core.PredictorCore` plus the feature
extraction of :mod:`dynamoma.predict.features`; :func:`load_predictor` gives the right one
for a checkpoint. ``predict(history)`` returns K trajectories (K x T x 9, world frame,
step j = j * dt s after the newest history time), confidences (the sigmoid of the logits,
normalised to sum to 1) and the index of the selected mode (the most confident one, or
with the training config's ``select = "risk"`` or the checkpoint meta's ``selection =
"risk"`` the minimum-Bayes-risk one: :meth:`PredictorCore.select`,
:mod:`dynamoma.predict.selection`); :meth:`LearnedPredictor.reselect` applies the sticky
rule of a caller that predicts at every step.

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
from dynamoma.predict.runtime import check_backend, compile_sampler, default_backend
from dynamoma.predict.selection import SELECTIONS, confidences, mode_risks, sticky_risk_select, sticky_select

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
    the feature configuration the network was trained with. ``temperature`` (of the
    confidences), ``selection`` (``"confidence"`` or ``"risk"``) and ``keep_ratio`` (of the
    sticky selection a caller that predicts at every step applies, :meth:`reselect`) come
    from the checkpoint's meta. ``backend``: the runtime of the batch-1 pass
    (:mod:`dynamoma.predict.runtime`: ``"onnxruntime"``, ``"torchscript"`` or ``"eager"``;
    ``None``: :func:`~dynamoma.predict.runtime.default_backend`);
    ``num_threads``: the threads it may use (``None``: the runtime's default)."""

    method: str = ""

    def __init__(self, core: PredictorCore, features: FeatureConfig, seed: int = 0, meta: dict | None = None,
                 num_threads: int | None = 1, backend: str | None = None) -> None:
        if self.method and core.method != self.method:
            raise ValueError(f"{type(self).__name__} needs a {self.method!r} checkpoint, got {core.method!r}")
        check_feature_config(features, training_data_config(meta), f"{type(self).__name__} (against its training data)")
        self.core, self.features, self.seed, self.meta = core, features, int(seed), meta or {}
        self.num_threads = num_threads
        self.backend = default_backend() if backend is None else check_backend(backend)
        # Fitted on the validation split after training (dynamoma.predict.selection); 1 and
        # 1 (raw confidences, argmax) for checkpoints made before.
        self.temperature = float(self.meta.get("temperature", 1.0))
        self.keep_ratio = float(self.meta.get("keep_ratio", 1.0))
        self.selection = str(self.meta.get("selection", "confidence"))
        if self.selection not in SELECTIONS:
            raise ValueError(f"checkpoint meta: selection must be one of {SELECTIONS}, got {self.selection!r}")
        self._compiled = None  # the batch-1 sampling pass on self.backend (see _sampler)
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
                noise = self.core.initial_noise(len(feats), gen)
                if noise is None:  # regression: no noise (the compiled graph takes a placeholder)
                    noise = torch.zeros(0)
                sampler = self._sampler(ctx, noise) if len(feats) == 1 else None
                if sampler is None:
                    traj, logits = self.core.sample(ctx, noise=noise)
                else:
                    traj, logits = sampler(*(ctx[k] for k in CONTEXT_KEYS), noise)
                if self.core.cfg.select != "argmax":
                    selected = self.core.select(traj, logits).numpy()
        finally:
            if self.num_threads:
                torch.set_num_threads(old)
        confs = confidences(logits.numpy(), self.temperature)
        if self.core.cfg.select == "argmax":
            selected = confs.argmax(-1)  # the same as the logits' (monotonic), without torch
        traj = self.core.normalizer.denormalize(traj.numpy().astype(np.float64))
        out = []
        for f, tr, conf, k in zip(feats, traj, confs, selected):
            world = frame_to_world(tr, f.frame)
            risks = mode_risks(world[..., :3], conf) if self.selection == "risk" else None
            if risks is not None:
                k = np.argmin(risks)
            out.append(Prediction(trajectories=world, confidences=conf, selected=int(k), risks=risks))
        return out

    def reselect(self, prediction: Prediction, previous: int | None) -> int:
        """The mode of ``prediction`` to follow when the previous call's was ``previous``:
        this predictor's selection rule, sticky with its ``keep_ratio``
        (:mod:`dynamoma.predict.selection`)."""
        if self.selection == "risk":
            risks = prediction.risks
            if risks is None:
                risks = mode_risks(prediction.trajectories[..., :3], prediction.confidences)
            return sticky_risk_select(risks, previous, self.keep_ratio)
        return sticky_select(prediction.confidences, previous, self.keep_ratio)

    def _sampler(self, ctx, noise):
        """The batch-1 sampling pass as one graph on :attr:`backend`
        (:func:`~dynamoma.predict.runtime.compile_sampler`), built on the first batch-1
        call; ``None`` (the eager modules) for ``"eager"`` or when it cannot be built."""
        if self._compiled is None:
            args = tuple(ctx[k] for k in CONTEXT_KEYS) + (noise,)
            compiled = compile_sampler(self.core, args, self.backend, self.num_threads)
            self._compiled = False if compiled is None else compiled
        return None if self._compiled is False else self._compiled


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
    if kwargs.get("backend") is None:
        kwargs["backend"] = default_backend()  # resolved here, so the cache key names it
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
