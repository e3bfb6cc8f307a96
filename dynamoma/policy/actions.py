"""The policy's action and how it becomes the whole-body QP's targets.

The action is 9 numbers, each clipped to [-1, 1] (:data:`ACTION_DIM`, the paper's
``A_base`` 2 + ``A_arm`` 6 + ``A_gripper`` 1):

* ``a[0:2]``: ``A_base``, a residual ``(dv, domega)`` (scaled by ``max_base_v``,
  ``max_base_omega``) on the base's own measured velocity, given to the QP's soft
  base-command task (so the wheel, velocity and no-slip limits hold: the QP enforces them);
* ``a[2:5]``, ``a[5:8]``: ``A_arm``, a residual on the base agent's tcp target (the
  backed-off anticipation target ``g*``): a translation (scaled by ``max_position``, m)
  and a rotation vector (scaled by ``max_rotation_deg``), both in base-frame axes, the
  rotation about the target's own origin;
* ``a[8]``: ``A_gripper``, added to the close rule's vote (see
  :class:`~dynamoma.policy.config.ActionConfig`). The rule judges the tcp against the
  target and the predicted grasp *moved by the arm residual* (:meth:`ActionDecoder.move`):
  the residual says where the policy believes the grasp is, so a policy that corrects the
  target (a biased camera, a lagging prediction) is not also made to out-vote the rule.

With ``a = 0`` the tcp target, its twist, the gaze point and the close decision are the
base agent's own, and the base task asks the base to keep its velocity. The residuals act
while the agent approaches and closes; while it lifts, reopens or searches, the agent's
own targets pass through unchanged (the arm residual and close vote are ignored, the
base residual too, since those phases set their own base command).
"""

from __future__ import annotations

import numpy as np

from dynamoma.kinematics.checks import all_finite
from dynamoma.kinematics.rotations import so3_exp
from dynamoma.policy.config import ActionConfig
from dynamoma.policy.features import base_frame

__all__ = ["ACTION_DIM", "ActionDecoder"]

ACTION_DIM = 9
#: Phases in which the residuals act.
ACTIVE_PHASES = ("approach", "closing")


class ActionDecoder:
    """Turns an action vector into the environment's action (a dict for ``DommEnv.step``)."""

    def __init__(self, config: ActionConfig = ActionConfig()) -> None:
        self.config = config

    def clip(self, action: np.ndarray) -> np.ndarray:
        """The action as a finite (9,) vector in [-1, 1]; a wrong shape or a NaN raise."""
        a = np.asarray(action, float).reshape(-1)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"policy action must have {ACTION_DIM} numbers, got shape {np.shape(action)}")
        if not all_finite(a):
            raise ValueError(f"policy action is not finite: {a}")
        return np.minimum(np.maximum(a, -1.0), 1.0)  # np.clip's numbers, without its wrapper

    def close_vote(self, rule_close: bool, action: np.ndarray) -> bool:
        """The close switch: the rule's vote plus ``a[8]`` is positive."""
        a = self.clip(action)
        vote = self.config.close_bias if rule_close else -self.config.close_bias
        return bool(vote + a[8] > 0.0)

    def move(self, T: np.ndarray, action: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Pose ``T`` (4x4, world) moved by the arm residual of ``action`` in configuration
        ``q``: translated by it and turned about its own origin, in base-frame axes."""
        a, c = self.clip(action), self.config
        R_wb = base_frame(np.asarray(q, float))[:3, :3]
        out = np.array(T, float)
        out[:3, 3] += R_wb @ (c.max_position * a[2:5])
        out[:3, :3] = so3_exp(R_wb @ (np.radians(c.max_rotation_deg) * a[5:8])) @ out[:3, :3]
        return out

    def decode(self, base_action: dict, action: np.ndarray, q: np.ndarray, base_velocity: np.ndarray,
               phase: str) -> dict:
        """The environment action: ``base_action`` (the base agent's, a dict with
        ``tcp_target`` and optionally ``tcp_twist``, ``gaze_point``, ``base_command``,
        ``close``) with the residuals of ``action`` applied, in configuration ``q`` with the
        base moving at ``base_velocity`` = ``(v, omega)``. ``base_action["close"]`` must
        already be the decision (see :meth:`close_vote`)."""
        a = self.clip(action)
        out = dict(base_action)
        if phase not in ACTIVE_PHASES:
            return out
        c = self.config
        out["tcp_target"] = self.move(base_action["tcp_target"], a, q)
        if base_action.get("base_command") is None:
            out["base_command"] = np.asarray(base_velocity, float) + np.array([c.max_base_v, c.max_base_omega]) * a[:2]
        return out
