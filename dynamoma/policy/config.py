"""Configuration of the whole-body RL policy: which inputs it sees, how its actions are
bounded, and its network sizes. Plain data, saved in every checkpoint."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

__all__ = ["BASES", "ActionConfig", "ObservationConfig", "NetworkConfig", "PolicyConfig"]

#: Hand-written agents a policy can act on (none of them reads ground truth).
BASES = ("reactive", "lin", "kf", "dynamoma", "dynamoma-vanilla")


@dataclass(frozen=True)
class ObservationConfig:
    """Which parts of the paper's state the policy sees (each can be switched off for the
    ablations): ``prop`` (S_prop), ``grasp`` (S_grasp, the fused grasp set), ``pred``
    (S_pred, the predictor's selected trajectory, ``g_cur``, ``g*`` and the confidences),
    ``vis`` (S_vis, the wrist depth, camera mode only), ``object`` (the tracked object's
    position and velocity only: the reachability state of the ReachMM baseline; off by
    default). ``n_grasps`` rows of the fused set
    are used (the fusion's top ones); ``depth_size`` is the (height, width) the depth is
    pooled to; ``max_age`` (s) clips the staleness inputs; ``n_modes`` confidence inputs
    (0 for single-mode predictors such as the Kalman filter)."""

    prop: bool = True
    grasp: bool = True
    pred: bool = True
    vis: bool = False
    object: bool = False
    n_grasps: int = 16
    depth_size: tuple[int, int] = (12, 20)
    max_age: float = 2.0
    n_modes: int = 0

    def __post_init__(self) -> None:
        if not (self.prop or self.grasp or self.pred or self.vis or self.object):
            raise ValueError("ObservationConfig: switch on at least one input")
        if self.n_grasps < 1 or self.n_modes < 0 or min(self.depth_size) < 1 or not self.max_age > 0:
            raise ValueError("ObservationConfig: n_grasps >= 1, n_modes >= 0, depth_size >= 1, max_age > 0")


@dataclass(frozen=True)
class ActionConfig:
    """Bounds of the action (each action component is clipped to [-1, 1] and scaled).

    ``max_position`` (m) and ``max_rotation_deg``: the arm residual on the anticipation
    target ``g*`` (5 cm, 15 deg: about the noise of the fused grasp and of the predictor's
    error at 0.8 s, so the residual can correct them but cannot move the target onto
    another side of the object); ``max_base_v`` (m/s) and ``max_base_omega`` (rad/s): the
    base-command residual on the base's own velocity; ``close_bias``: the hand-written close
    rule's vote on the close switch (the switch closes when ``vote + a_close > 0``, the vote
    being ``+close_bias`` when the rule says close and ``-close_bias`` otherwise; so a zero
    action follows the rule, and the policy overrides it with ``|a_close| > close_bias``).
    """

    max_position: float = 0.05
    max_rotation_deg: float = 15.0
    max_base_v: float = 0.3
    max_base_omega: float = 0.6
    close_bias: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"ActionConfig.{f.name} must be a finite number >= 0, got {v!r}")
        if self.close_bias >= 1.0:
            raise ValueError("ActionConfig.close_bias must be below 1 (else the policy cannot override the rule)")


@dataclass(frozen=True)
class NetworkConfig:
    """Actor and critic sizes: ``hidden`` MLP widths, ``set_width`` of the per-grasp
    encoder (S_grasp, a masked max-pooled set encoder), ``init_std`` of the Gaussian
    action noise during RL, ``activation`` (``elu``, ``relu``, ``tanh``)."""

    hidden: tuple[int, ...] = (256, 128, 64)
    set_width: int = 64
    init_std: float = 0.15
    activation: str = "elu"


@dataclass(frozen=True)
class PolicyConfig:
    """The policy: ``base`` names the hand-written agent whose targets the residuals act on
    (and whose prediction is S_pred: ``dynamoma`` the diffusion predictor,
    ``dynamoma-vanilla`` the vanilla-diffusion one, ``kf``, ``lin``, or ``reactive`` =
    none)."""

    base: str = "kf"
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    action: ActionConfig = field(default_factory=ActionConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)

    def __post_init__(self) -> None:
        if self.base not in BASES:
            raise ValueError(f"PolicyConfig.base must be one of {BASES} (no privileged base), got {self.base!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PolicyConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them."""
        d = dict(d)
        parts = {"observation": ObservationConfig, "action": ActionConfig, "network": NetworkConfig}
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown PolicyConfig keys {sorted(unknown)}; known: {sorted(known)}")
        kwargs = {}
        for k, v in d.items():
            if k in parts:
                sub = parts[k]
                names = {f.name for f in fields(sub)}
                bad = set(v) - names
                if bad:
                    raise ValueError(f"unknown {k} keys {sorted(bad)}; known: {sorted(names)}")
                v = {a: tuple(b) if isinstance(b, list) else b for a, b in v.items()}
                kwargs[k] = sub(**v)
            else:
                kwargs[k] = v
        return cls(**kwargs)
