"""The ``dynamoma-rl`` agent: the whole-body RL policy's residuals on a hand-written agent.

Each step the base agent (``PolicyConfig.base``: ``kf``, ``lin``, ``reactive`` or
``dynamoma``) computes its targets and its own estimates (phase, ``g_cur``, the predicted
trajectory, ``g*``, the close rule's decision); the policy reads them with the
observation (:class:`~dynamoma.policy.features.FeatureBuilder`), and its action
(:class:`~dynamoma.policy.actions.ActionDecoder`) moves the tcp target, asks the base for
a velocity and votes on the close. The whole-body QP then tracks the result, so every
joint, wheel and no-slip limit holds whatever the policy outputs.

``policy`` may be any callable from the feature dict to a 9-vector (a loaded
:class:`~dynamoma.policy.checkpoint.Policy`, or a function in tests and training);
``policy=None`` loads the checkpoint (``checkpoint`` or the shipped one).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from dynamoma.agents.model_based import GraspAgent, make_agent
from dynamoma.policy.actions import ActionDecoder
from dynamoma.policy.config import PolicyConfig
from dynamoma.policy.features import BaseState, FeatureBuilder

__all__ = ["RLAgent", "base_state", "variant_agents", "zero_residual"]


def base_state(agent: GraspAgent, obs: dict) -> BaseState:
    """What ``agent``'s last :meth:`~GraspAgent.act` knew, as the policy's input."""
    conf = None
    pred = getattr(agent, "last_prediction", None)
    if pred is not None and getattr(pred, "confidences", None) is not None:
        conf = np.asarray(pred.confidences, float)
    T_obj = agent.last_object
    return BaseState(
        phase=agent.last_mode, g_cur=agent.last_g_cur, g_star=agent.last_g_star,
        trajectory=agent.last_trajectory, alpha=float(agent.last_alpha), rule_close=bool(agent.last_rule_close),
        confidences=conf, object_age=float(np.asarray(obs["object_age"]).reshape(-1)[0]),
        object_position=None if T_obj is None else T_obj[:3, 3], object_velocity=agent.tracker.velocity,
    )


class RLAgent:
    """Residual whole-body policy over a hand-written agent (module docstring)."""

    name = "dynamoma-rl"

    def __init__(self, policy: Callable[[dict], np.ndarray] | None = None, config: PolicyConfig | None = None,
                 checkpoint: str | Path | None = None, base: GraspAgent | None = None, control_dt: float = 0.02) -> None:
        if policy is None:
            from dynamoma.policy.checkpoint import load_policy

            policy = load_policy(checkpoint if checkpoint is not None else self.default_checkpoint())
            config = config or policy.config
            self._check_variant(policy.config, checkpoint)
        self.policy = policy
        self.config = config or PolicyConfig()
        self.base = base or make_agent(self.config.base)
        self.features = FeatureBuilder(self.config.observation, self.base.horizon, control_dt)
        self.decoder = ActionDecoder(self.config.action)
        self.last_features: dict[str, np.ndarray] | None = None
        self.last_action: np.ndarray | None = None
        self.last_base_action: dict | None = None

    @classmethod
    def default_checkpoint(cls) -> Path:
        """The weights this agent loads without ``checkpoint``: ``$DYNAMOMA_POLICY`` or the
        shipped ``dynamoma_rl.pt`` for ``dynamoma-rl``, the variant's shipped file for the
        others (:func:`dynamoma.policy.variants.variant_weights`)."""
        from dynamoma.policy.checkpoint import default_policy_path
        from dynamoma.policy.variants import variant_weights

        return default_policy_path() if cls.name == RLAgent.name else variant_weights(cls.name)

    def _check_variant(self, config: PolicyConfig, checkpoint) -> None:
        """A variant's agent refuses weights trained as another variant."""
        from dynamoma.policy.variants import variant_policy

        if type(self) is RLAgent:
            return
        want = variant_policy(self.name, config)
        if (config.base, config.observation) != (want.base, want.observation):
            raise ValueError(f"{checkpoint or self.default_checkpoint()}: trained with base {config.base!r} and "
                             f"{config.observation}, not as the {self.name!r} variant ({want.base!r}, {want.observation})")

    def reset(self) -> None:
        self.base.reset()
        self.features.reset()
        self.last_features = self.last_action = self.last_base_action = None

    def observe(self, obs: dict, info: dict | None = None) -> dict[str, np.ndarray]:
        """Run the base agent on ``obs`` and return the policy's features (the first half
        of :meth:`act`; training environments call it, then :meth:`apply`). ``info`` is
        ignored."""
        # The base never sees info: the policy's targets use no ground truth.
        self.last_base_action = self.base.act(obs, None)
        self._obs = obs
        self.last_features = self.features(obs, base_state(self.base, obs))
        return self.last_features

    def apply(self, action: np.ndarray) -> dict:
        """The environment action for the policy's ``action`` on the last :meth:`observe`."""
        if self.last_base_action is None:
            raise RuntimeError("call observe() before apply()")
        a = self.decoder.clip(action)
        out = dict(self.last_base_action)
        b, t = self.base, float(self._obs["time"][0])
        if b.last_mode == "approach" and b.last_g_cur is not None:
            rule = b.last_rule_close
            if b.last_rule_inputs is not None and a[2:8].any():
                # The rule on the target and the grasp as the policy moved them.
                T_tcp, v_tcp, target, g_then = b.last_rule_inputs
                q = self._obs["q"]
                rule = b.close_rule.revise(T_tcp, v_tcp, self.decoder.move(target, a, q),
                                           self.decoder.move(g_then, a, q))
            close = self.decoder.close_vote(rule, a)
            if close != bool(out.get("close", False)):
                b.override_close(close, t)
                out["close"] = close
        self.last_action = a
        return self.decoder.decode(out, a, self._obs["q"], self.features.base_velocity, b.last_mode)

    def act(self, obs: dict, info: dict | None = None) -> dict:
        """Targets and gripper command for this step (a dict accepted by ``DommEnv.step``)."""
        feats = self.observe(obs, info)
        return self.apply(np.asarray(self.policy(feats), float))

    @property
    def horizon(self) -> int:
        return self.base.horizon


def variant_agents() -> dict[str, type[RLAgent]]:
    """One agent class per policy variant other than ``dynamoma-rl`` (same behaviour, its
    own default weights)."""
    from dynamoma.policy.variants import VARIANTS

    return {name: type(f"RLAgent[{name}]", (RLAgent,), {"name": name, "__doc__": f"The {name!r} policy variant."})
            for name in VARIANTS if name != RLAgent.name}


def zero_residual(variant: str = "dynamoma-rl") -> RLAgent:
    """Variant ``variant``'s agent with a policy that always outputs 0: the base agent's
    targets and close decisions, plus the base-command task asking the base to keep its
    measured velocity. The control that a trained variant's residuals are measured
    against, e.g. ``dynamoma benchmark --controller dynamoma.agents.rl:zero_residual,dynamoma``.
    Raises ``ValueError`` for an unknown variant."""
    from dynamoma.policy.actions import ACTION_DIM
    from dynamoma.policy.variants import variant_policy

    zeros = np.zeros(ACTION_DIM)
    return RLAgent(policy=lambda features: zeros, config=variant_policy(variant))
