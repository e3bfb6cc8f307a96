"""The paper's learned baselines and ablations as configurations of one policy (Tab. 1,
Tab. 2): each variant changes only which hand-written agent the residuals act on (and so
which prediction is S_pred) and which observation groups the policy sees; the network,
the action, the reward, the three stages and their budget and seeds are the same, so a
difference between two variants is the variant's alone.

| name | paper | base agent | groups |
|---|---|---|---|
| ``dynamoma-rl`` | DynaMOMA (ours) | ``dynamoma`` (truncated diffusion, K confidences) | prop, grasp, pred |
| ``dynamoma-rl-kf`` | ours with a Kalman-filter predictor (Tab. 1) | ``kf`` | prop, grasp, pred |
| ``dynamoma-rl-lin`` | ours with linear extrapolation (Tab. 1) | ``lin`` | prop, grasp, pred |
| ``gamma`` | GAMMA: grasp-aware reactive RL | ``reactive`` | prop, grasp |
| ``reachmm`` | ReachMM: reachability only | ``reactive`` | prop, object |
| ``no-sgrasp`` | w/o S_grasp (Tab. 2) | ``dynamoma`` | prop, pred |
| ``no-spred`` | w/o S_pred (Tab. 2) | ``dynamoma`` | prop, grasp |
| ``vanilla`` | vanilla diffusion (Tab. 2) | ``dynamoma-vanilla`` | prop, grasp, pred |

ReachMM here is approximated: its policy sees no grasp and no prediction (the robot's
state and the tracked object's position and velocity), but its residuals still act on a
base agent's targets (the reactive one's, which are made from the fused grasps), so the
QP and the close rule are the same as everyone's.

Each variant's deployable weights are ``dynamoma/policy/weights/<name>.pt`` (``-``
written ``_``); the agent of the same name loads them (:mod:`dynamoma.agents.rl`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from dynamoma.policy.checkpoint import WEIGHTS_DIR
from dynamoma.policy.config import ObservationConfig, PolicyConfig

__all__ = ["VARIANTS", "Variant", "variant_policy", "variant_weights"]

#: Modes of the shipped truncated-diffusion predictor (its anchors): its confidences are inputs.
DIFFUSION_MODES = 20


@dataclass(frozen=True)
class Variant:
    """``name``; ``paper``: what it is in the paper; ``table``: ``"main"`` (Tab. 1) or
    ``"ablation"`` (Tab. 2); ``base``: the hand-written agent under the residuals;
    ``observation``: the :class:`ObservationConfig` fields it changes."""

    name: str
    paper: str
    table: str
    base: str
    observation: dict = field(default_factory=dict)


VARIANTS: dict[str, Variant] = {v.name: v for v in (
    Variant("dynamoma-rl", "DynaMOMA: the full policy", "main", "dynamoma", {"n_modes": DIFFUSION_MODES}),
    Variant("dynamoma-rl-kf", "the full policy, S_pred from a Kalman filter", "main", "kf"),
    Variant("dynamoma-rl-lin", "the full policy, S_pred from linear extrapolation", "main", "lin"),
    Variant("gamma", "GAMMA: grasp-aware reactive RL (S_grasp, no S_pred)", "main", "reactive", {"pred": False}),
    Variant("reachmm", "ReachMM: no grasp fusion, reachability state only", "main", "reactive",
            {"grasp": False, "pred": False, "object": True}),
    Variant("no-sgrasp", "w/o S_grasp", "ablation", "dynamoma", {"grasp": False, "n_modes": DIFFUSION_MODES}),
    Variant("no-spred", "w/o S_pred", "ablation", "dynamoma", {"pred": False}),
    Variant("vanilla", "vanilla diffusion instead of the anchored truncated one", "ablation", "dynamoma-vanilla"),
)}


def _variant(name: str) -> Variant:
    v = VARIANTS.get(name)
    if v is None:
        raise ValueError(f"unknown policy variant {name!r}; known: {sorted(VARIANTS)}")
    return v


def variant_policy(name: str, config: PolicyConfig | None = None) -> PolicyConfig:
    """``config`` (default :class:`PolicyConfig`) with variant ``name``'s base agent and
    observation groups; its action and network are kept."""
    v = _variant(name)
    config = config or PolicyConfig()
    obs = replace(ObservationConfig(), **{k: getattr(config.observation, k) for k in ("n_grasps", "depth_size",
                                                                                       "max_age", "vis")})
    return replace(config, base=v.base, observation=replace(obs, **v.observation))


def variant_weights(name: str) -> Path:
    """Where variant ``name``'s shipped weights live (package data)."""
    _variant(name)
    return WEIGHTS_DIR / f"{name.replace('-', '_')}.pt"
