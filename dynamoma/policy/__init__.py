"""The whole-body RL policy at run time (no simulator needed): observation features
(:mod:`~dynamoma.policy.features`), action decoding onto the whole-body QP's targets
(:mod:`~dynamoma.policy.actions`), the networks (:mod:`~dynamoma.policy.model`) and
checkpoints (:mod:`~dynamoma.policy.checkpoint`). The agent that drives a robot with it
is :class:`dynamoma.agents.rl.RLAgent` (``dynamoma-rl``); training is in
:mod:`dynamoma.train`. See ``docs/policy.md``."""

from dynamoma.policy.actions import ACTION_DIM, ActionDecoder
from dynamoma.policy.config import ActionConfig, NetworkConfig, ObservationConfig, PolicyConfig
from dynamoma.policy.features import BaseState, FeatureBuilder

__all__ = ["ACTION_DIM", "ActionConfig", "ActionDecoder", "BaseState", "FeatureBuilder", "NetworkConfig",
           "ObservationConfig", "PolicyConfig"]
