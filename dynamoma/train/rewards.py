"""The training reward: the paper's anticipation-guided ``r_fut`` plus the task terms.

Per control step, each term logged on its own (``RewardTerms``):

* ``fut``: ``w_fut * r_fut(T_tcp, g*)`` (paper eq. r_fut, :func:`dynamoma.control.
  anticipation.future_reward`), while the agent approaches or closes and a target exists;
  ``g*`` from the true future (``target="true"``, the teacher) or from the base agent's own
  prediction (``target="predicted"``, the fine-tune, as in the paper);
* ``hold``: once, when the object is held (HoldSR): ``w_hold`` plus ``w_fut`` for every
  step left in the episode (the most ``fut`` could still have paid), so that holding the
  object early never earns less than hovering near the grasp to keep collecting ``fut``
  (without it, a teacher learned to put off the close);
* ``time``: ``-w_time`` every step;
* ``action_rate``: ``-w_action_rate * |a_t - a_{t-1}|^2`` (actions in [-1, 1]);
* ``failure``: ``-w_failure`` once when the episode ends dropped (the object knocked or
  slipped away after the hand let go), and ``-w_empty_close`` each time the fingers close
  on nothing (the base agent reopens).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from dynamoma.control.anticipation import AnticipationConfig, future_reward

__all__ = ["RewardConfig", "RewardTerms", "step_reward"]


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward terms (module docstring) and ``r_fut``'s target source."""

    w_fut: float = 0.05
    w_hold: float = 10.0
    w_time: float = 0.005
    w_action_rate: float = 0.01
    w_failure: float = 2.0
    w_empty_close: float = 0.5
    target: str = "true"
    anticipation: AnticipationConfig = AnticipationConfig()

    def __post_init__(self) -> None:
        if self.target not in ("true", "predicted"):
            raise ValueError(f"RewardConfig.target must be 'true' or 'predicted', got {self.target!r}")
        for k, v in asdict(self).items():
            if k.startswith("w_") and not (np.isfinite(v) and v >= 0):
                raise ValueError(f"RewardConfig.{k} must be a finite number >= 0, got {v!r}")


@dataclass
class RewardTerms:
    fut: float = 0.0
    hold: float = 0.0
    time: float = 0.0
    action_rate: float = 0.0
    failure: float = 0.0

    @property
    def total(self) -> float:
        return self.fut + self.hold + self.time + self.action_rate + self.failure


def step_reward(cfg: RewardConfig, T_tcp: np.ndarray, g_star: np.ndarray | None, active: bool,
                action: np.ndarray, prev_action: np.ndarray | None, outcome: str | None,
                empty_close: bool, steps_left: int = 0) -> RewardTerms:
    """The reward terms of one step: ``g_star`` the target of ``r_fut`` (``None``: no term),
    ``active`` whether the agent approaches or closes, ``outcome`` the episode's outcome
    if it ended this step, ``empty_close`` whether the fingers just closed on nothing,
    ``steps_left`` the steps the episode still had (for the hold bonus)."""
    r = RewardTerms(time=-cfg.w_time)
    if active and g_star is not None:
        r.fut = cfg.w_fut * future_reward(T_tcp, g_star, cfg.anticipation)
    if prev_action is not None:
        d = np.asarray(action, float) - np.asarray(prev_action, float)
        r.action_rate = -cfg.w_action_rate * float(d @ d)
    if outcome == "held":
        r.hold = cfg.w_hold + cfg.w_fut * max(int(steps_left), 0)
    if outcome == "dropped":
        r.failure -= cfg.w_failure
    if empty_close:
        r.failure -= cfg.w_empty_close
    return r
