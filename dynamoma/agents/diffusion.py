"""The ``dynamoma`` controller: the learned anchor-based truncated diffusion predictor +
the anticipation-guided target + the whole-body QP (no RL residual yet).

It is :class:`~dynamoma.agents.model_based.GraspAgent` (approach, anticipation blend,
trigger, commitment) whose :meth:`future` is the selected mode of the diffusion
predictor, fed with the history of the wrist-camera pose, the observed object pose, the
tracked grasp ``g_cur`` and the current raw grasp candidates. The predictor's horizon
and step (``T_seq`` x ``dt``, from its checkpoint) replace the agent's.

If the predictor rejects its input (see :mod:`dynamoma.predict.features`), the agent
holds ``g_cur`` for that step (the reactive behaviour) and counts it in
``fallbacks``. Torch is imported only when an agent is built.

``dynamoma.agents`` registers it as ``"dynamoma"`` (``make_agent("dynamoma")``, the
benchmark's ``--controller dynamoma``).
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np

from dynamoma.agents.model_based import GraspAgent
from dynamoma.predict.interface import History, Prediction
from dynamoma.predict.selection import sticky_select

__all__ = ["DynamomaAgent"]


class DynamomaAgent(GraspAgent):
    """``checkpoint``: a predictor checkpoint (default: the committed one, or
    ``$DYNAMOMA_PREDICTOR``); ``seed``: the predictor's noise seed; ``backend``: the
    runtime of its network pass (:mod:`dynamoma.predict.runtime`; ``None``:
    ``$DYNAMOMA_PREDICTOR_BACKEND`` or ``"onnxruntime"``; ``"torchscript"`` replays the
    episodes recorded before ONNX Runtime became the default); ``buffer``
    control steps of observations are kept for the predictor's history (default: enough
    to span the predictor's history grid at a 50 Hz control rate)."""

    name = "dynamoma"

    def __init__(self, checkpoint: str | Path | None = None, seed: int = 0, buffer: int | None = None,
                 predictor=None, backend: str | None = None, **kwargs) -> None:
        super().__init__(**kwargs)
        if predictor is None:
            from dynamoma.predict.diffusion import load_predictor

            predictor = load_predictor(checkpoint, seed=seed, backend=backend)
        self.predictor = predictor
        self.horizon, self.dt = predictor.horizon, predictor.dt
        if buffer is None:
            f = getattr(predictor, "features", None)
            buffer = 40 if f is None else int(np.ceil(f.history_len * f.history_dt / 0.02 - 1e-9)) + 1
        self._obs_buffer: deque[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = deque(maxlen=buffer)
        self._candidates: np.ndarray | None = None
        self.last_prediction: Prediction | None = None
        self.fallbacks = 0

    def reset(self) -> None:
        super().reset()
        self._obs_buffer.clear()
        self._candidates = None
        self.last_prediction = None
        self.fallbacks = 0

    def history(self) -> History:
        """The predictor's input built from the buffer (world frame)."""
        b = self._obs_buffer
        return History(
            times=np.array([x[0] for x in b]),
            grasps=np.stack([x[3] for x in b]),
            object_poses=np.stack([x[2] for x in b]),
            camera_poses=np.stack([x[1] for x in b]),
            candidates=self._candidates,
        )

    def future(self, obs: dict, info: dict | None) -> np.ndarray:
        t, g = self._history[-1]
        if self._obs_buffer and t <= self._obs_buffer[-1][0]:
            self._obs_buffer.pop()
        self._obs_buffer.append((t, np.asarray(obs["camera_pose"], float), np.asarray(obs["object_pose"], float),
                                 np.asarray(g, float)))
        mask = np.asarray(obs.get("candidates_mask", []), bool)
        self._candidates = np.asarray(obs["candidates"], float)[mask] if mask.any() else None
        try:
            prediction = self.predictor.predict(self.history())
        except ValueError:
            self.fallbacks += 1
            self.last_prediction = None
            return np.repeat(np.asarray(g, float)[None], self.horizon, axis=0)
        # Sticky selection: keep following the mode of the step before while it is about
        # as good as the best (the predictor's rule and fitted keep_ratio).
        if self.last_prediction is not None:
            previous = self.last_prediction.selected
            if hasattr(self.predictor, "reselect"):
                prediction.selected = self.predictor.reselect(prediction, previous)
            else:
                keep = getattr(self.predictor, "keep_ratio", 1.0)
                prediction.selected = sticky_select(prediction.confidences, previous, keep)
        self.last_prediction = prediction
        return prediction.best

    def act(self, obs: dict, info: dict | None = None) -> dict:
        out = super().act(obs, info)
        if not self._history:  # no grasp: the history restarts when one appears
            self._obs_buffer.clear()
            self.last_prediction = None
        return out


class DynamomaVanillaAgent(DynamomaAgent):
    """The same agent with the vanilla-diffusion predictor (full noise schedule, no
    anchors: the shipped ``dynamoma/predict/weights/vanilla.pt``), the paper's Tab. 2
    ablation."""

    name = "dynamoma-vanilla"

    def __init__(self, checkpoint: str | Path | None = None, **kwargs) -> None:
        if checkpoint is None and kwargs.get("predictor") is None:
            from dynamoma.predict.diffusion import WEIGHTS_DIR

            checkpoint = WEIGHTS_DIR / "vanilla.pt"
        super().__init__(checkpoint=checkpoint, **kwargs)

