"""Configuration of the whole-body controller: plain dataclasses, SI units, checked on creation.

Every field has a documented default; :meth:`ControllerConfig.from_dict` builds one from a
nested dictionary (a scenario file, say) and rejects unknown keys by name. Weights are
non-negative; a weight of 0 switches a task off. Gains are dimensionless: the fraction of a
task's error that one control step tries to remove (pink's convention), so ``gain = 1`` asks
for the whole error in one step of ``dt`` seconds.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

__all__ = [
    "TcpTaskConfig",
    "GazeTaskConfig",
    "BaseCommandConfig",
    "PostureConfig",
    "RegularizationConfig",
    "LimitsConfig",
    "FloorConfig",
    "ClearanceConfig",
    "SmoothingConfig",
    "SolverConfig",
    "ControllerConfig",
]


def _check_nonneg(obj: Any, *names: str) -> None:
    for name in names:
        val = getattr(obj, name)
        if val is None:
            continue
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
            raise ValueError(f"{type(obj).__name__}.{name} must be a finite number >= 0, got {val!r}")


def _check_pos(obj: Any, *names: str) -> None:
    for name in names:
        val = getattr(obj, name)
        if val is None:
            continue
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
            raise ValueError(f"{type(obj).__name__}.{name} must be a finite number > 0, got {val!r}")


def _check_gain(obj: Any, name: str = "gain") -> None:
    val = getattr(obj, name)
    if not (isinstance(val, (int, float)) and 0.0 <= val <= 1.0):
        raise ValueError(f"{type(obj).__name__}.{name} must be in [0, 1], got {val!r}")


@dataclass(frozen=True)
class TcpTaskConfig:
    """Pose task of the tool centre point (or any ``frame``).

    * ``position_weight`` (per m/s) and ``orientation_weight`` (per rad/s): cost weights.
    * ``gain``: fraction of the pose error corrected per step.
    * ``lm_damping``: Levenberg-Marquardt damping, ``mu = lm_damping * ||W e||^2``.
    * ``symmetric``: a parallel-jaw grasp equals its 180-degree flip about the approach axis
      (+z); track whichever of the target and ``target @ FLIP_Z`` is closer to the tcp.
    * ``max_linear_speed`` (m/s) / ``max_angular_speed`` (rad/s): the feedback part of the
      commanded tcp velocity is scaled down (position and orientation together, so both
      arrive at once) to stay under these; ``None`` disables the cap.
    * ``orientation_far_scale``: factor on the orientation weight when the position error
      is above ``orientation_blend[1]`` m (1 below ``orientation_blend[0]``, smooth in
      between): far away, getting there matters more than the tcp's orientation, and the
      base can turn round without the arm winding up to hold it.
    * ``stall_position`` (m), ``stall_orientation`` (rad), ``stall_speed`` (m/s and rad/s),
      ``stall_steps``: the target is reported unreachable (``StepInfo.unreachable``) once,
      for ``stall_steps`` steps in a row, the tcp is farther than ``stall_position`` or
      ``stall_orientation`` from it while the command closes the task's weighted error
      ``|W e|`` slower than ``stall_speed`` (m/s-equivalent; first order, relative to the
      target's own motion when its twist is given).
    """

    frame: str | None = None  # None: robot.frames.tcp
    position_weight: float = 1.0
    orientation_weight: float = 0.5
    gain: float = 1.0
    lm_damping: float = 0.0
    symmetric: bool = False
    flip_hysteresis: float = 0.05  # rad: the other flip must be this much closer to switch
    max_linear_speed: float | None = 0.8
    max_angular_speed: float | None = 2.0
    orientation_far_scale: float = 0.1
    orientation_blend: tuple[float, float] = (0.3, 1.0)
    stall_position: float = 0.005
    stall_orientation: float = 0.05
    stall_speed: float = 0.002
    stall_steps: int = 10

    def __post_init__(self) -> None:
        _check_nonneg(self, "position_weight", "orientation_weight", "lm_damping", "flip_hysteresis")
        _check_nonneg(self, "stall_position", "stall_orientation", "stall_speed")
        if not (isinstance(self.stall_steps, int) and self.stall_steps >= 1):
            raise ValueError("TcpTaskConfig.stall_steps must be an integer >= 1")
        if not 0.0 <= self.orientation_far_scale <= 1.0:
            raise ValueError("TcpTaskConfig.orientation_far_scale must be in [0, 1]")
        b = tuple(float(x) for x in self.orientation_blend)
        if len(b) != 2 or not 0.0 <= b[0] < b[1]:
            raise ValueError("TcpTaskConfig.orientation_blend must be (near, far) in m with 0 <= near < far")
        object.__setattr__(self, "orientation_blend", b)
        _check_pos(self, "max_linear_speed", "max_angular_speed")
        _check_gain(self)


@dataclass(frozen=True)
class GazeTaskConfig:
    """Keep a world point (the object) on the wrist camera's optical axis.

    The error is the angle (rad) between the optical axis (+z of ``frame``) and the ray to
    the point, as a 2-D tangent vector; ``weight`` is per rad/s. Used only on steps whose
    targets carry a ``gaze_point``. The camera is rigid on the gripper, so with a full tcp
    pose target the two tasks compete; close to the tcp target (position error under
    ``TcpTaskConfig.orientation_blend[0]``) the gaze weight is multiplied by
    ``near_scale`` (1 beyond ``orientation_blend[1]``, smooth in between), so that the tcp
    pose wins at the grasp and the gaze during the approach.
    """

    frame: str | None = None  # None: robot.frames.camera
    weight: float = 0.3
    gain: float = 0.5
    lm_damping: float = 0.0
    max_angular_speed: float | None = 2.0
    near_scale: float = 0.1

    def __post_init__(self) -> None:
        _check_nonneg(self, "weight", "lm_damping")
        if not 0.0 <= self.near_scale <= 1.0:
            raise ValueError("GazeTaskConfig.near_scale must be in [0, 1]")
        _check_pos(self, "max_angular_speed")
        _check_gain(self)


@dataclass(frozen=True)
class BaseCommandConfig:
    """Softly follow a commanded base velocity ``(v, omega)`` (the RL policy's base action).

    Cost ``weight^2 * ((v - v_cmd)^2 + (omega_scale * (omega - omega_cmd))^2)``; used only on
    steps whose targets carry a ``base_command``. ``weight`` is per m/s.
    """

    weight: float = 0.3
    omega_scale: float = 0.5  # m: converts rad/s into m/s-equivalent (about the arm's reach)

    def __post_init__(self) -> None:
        _check_nonneg(self, "weight", "omega_scale")


@dataclass(frozen=True)
class PostureConfig:
    """Pull the arm towards a nominal posture (``None``: the robot's ready posture).

    A soft task: it acts mostly in the tcp task's null space, and biases the other tasks in
    proportion to ``weight^2`` times the rate it asks for, ``gain * e / dt`` capped at
    ``max_speed`` (rad/s, norm over the joints).

    Joint-limit avoidance (off while ``limit_zone`` is 0): an arm joint closer than
    ``limit_zone`` rad to one of its limits is asked to move away from it at
    ``limit_speed * s`` rad/s with weight ``limit_weight * s`` (per rad/s), ``s`` rising
    smoothly from 0 at the zone's edge to 1 at the limit. A joint held at its limit by the
    tcp task (the pan wound up after an object that moved past the robot) is so unwound
    through the base's yaw and the other joints; a step with every joint outside the zone
    is the same as without the term, bit for bit.
    """

    weight: float = 0.03  # per rad/s
    gain: float = 0.02
    max_speed: float | None = 0.1
    nominal: tuple[float, ...] | None = None
    limit_zone: float = 0.0
    limit_weight: float = 0.3
    limit_speed: float = 0.5

    def __post_init__(self) -> None:
        _check_nonneg(self, "weight", "limit_zone", "limit_weight", "limit_speed")
        _check_pos(self, "max_speed")
        _check_gain(self)
        if self.nominal is not None:
            vals = tuple(float(x) for x in self.nominal)
            if not all(math.isfinite(x) for x in vals):
                raise ValueError("PostureConfig.nominal contains NaN or inf")
            object.__setattr__(self, "nominal", vals)


@dataclass(frozen=True)
class RegularizationConfig:
    """Per-variable Tikhonov weights: the split between base and arm motion.

    The cost adds ``sum_i r_i * u_i^2``. Near the target the arm is cheap (``arm``) and the
    base expensive (``base_near``), so the arm does the fine motion; far from it the base is
    cheap (``base_far``) and the arm dearer (``arm_far``), so the base does the long-range
    motion and the arm does not wind itself up towards a far target. The blend parameter
    is a smoothstep of the distance ``d`` from the target to the tcp's *nominal* position
    (where the tcp would be at the nominal posture, given the current base pose), from 0 at
    ``d_near`` to 1 at ``d_far`` (m); weights are interpolated geometrically. These terms
    vanish as the robot comes to rest, so they shape the path but bias no final pose.
    ``damping`` is added to every variable (keeps the Hessian positive definite).
    """

    arm: float = 1e-5
    arm_far: float = 1e-2
    base_near: tuple[float, float] = (0.1, 0.03)  # (v, omega)
    base_far: tuple[float, float] = (1e-5, 1e-5)
    d_near: float = 0.15
    d_far: float = 0.6
    damping: float = 1e-8

    def __post_init__(self) -> None:
        _check_nonneg(self, "arm", "arm_far", "d_near", "damping")
        for name in ("base_near", "base_far"):
            val = tuple(float(x) for x in getattr(self, name))
            if len(val) != 2 or not all(math.isfinite(x) and x >= 0 for x in val):
                raise ValueError(f"RegularizationConfig.{name} must be two finite numbers >= 0")
            object.__setattr__(self, name, val)
        if not self.d_far > self.d_near:
            raise ValueError("RegularizationConfig needs d_far > d_near")


@dataclass(frozen=True)
class LimitsConfig:
    """Hard limits of the QP. ``None`` means the robot's own value.

    * ``position_gain``: fraction of the distance to a joint limit that one step may close
      (pink: 0.5); ``position_margin`` (rad) keeps that far inside the URDF limits.
    * ``arm_velocity_scale``: fraction of the URDF arm velocity limits used.
    * ``v_max`` (m/s), ``omega_max`` (rad/s), ``wheel_speed_max`` (rad/s): base limits.
    * ``arm_acceleration`` (rad/s^2), ``base_acceleration`` ((m/s^2, rad/s^2)): optional
      limits on the change of command between steps. Where one conflicts with a position
      limit (moving fast towards a limit), the position limit wins.
    * ``lock_base``: the base does not move (an arm-only problem).
    """

    position_gain: float = 0.5
    position_margin: float = 0.0
    arm_velocity_scale: float = 1.0
    v_max: float | None = None
    omega_max: float | None = None
    wheel_speed_max: float | None = None
    arm_acceleration: float | None = None
    base_acceleration: tuple[float, float] | None = None
    lock_base: bool = False

    def __post_init__(self) -> None:
        _check_gain(self, "position_gain")
        _check_nonneg(self, "position_margin")
        _check_pos(self, "arm_velocity_scale", "v_max", "omega_max", "wheel_speed_max", "arm_acceleration")
        if self.base_acceleration is not None:
            val = tuple(float(x) for x in self.base_acceleration)
            if len(val) != 2 or not all(math.isfinite(x) and x > 0 for x in val):
                raise ValueError("LimitsConfig.base_acceleration must be two finite numbers > 0")
            object.__setattr__(self, "base_acceleration", val)


@dataclass(frozen=True)
class FloorConfig:
    """Floor clearance rows (:class:`~dynamoma.control.limits.FloorClearance`): guarded
    points stay ``margin`` (m) above the floor plane ``z = height`` (world, m).

    * ``frames``: the guarded frames (``None``: tcp, camera, flange, forearm and wrist
      links, fingers; see ``FloorClearance.default_frames``). Their origins are guarded, so
      ``margin`` must cover the link's own size round its origin.
    * ``gain``: fraction of a point's clearance it may close in one step.
    * ``activation`` (m): rows of points higher than this above ``height + margin`` are
      left out of the QP (see ``FloorClearance``).

    ``ControllerConfig(floor=None)`` switches the rows off.
    """

    margin: float = 0.05
    height: float = 0.0
    gain: float = 0.5
    activation: float = 0.15
    frames: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        _check_nonneg(self, "margin", "activation")
        _check_gain(self)
        if not (isinstance(self.gain, (int, float)) and self.gain > 0):
            raise ValueError("FloorConfig.gain must be in (0, 1]")
        if not (isinstance(self.height, (int, float)) and math.isfinite(self.height)):
            raise ValueError("FloorConfig.height must be a finite number")
        if self.frames is not None:
            frames = tuple(str(f) for f in self.frames)
            if not frames:
                raise ValueError("FloorConfig.frames must name at least one frame (or be None)")
            object.__setattr__(self, "frames", frames)


@dataclass(frozen=True)
class ClearanceConfig:
    """Self-clearance rows (:class:`~dynamoma.control.clearance.SelfClearance`): the
    spheres and capsules of ``robot.clearance`` stay ``margin`` (m) apart (0: the shapes'
    radii already hold their parts); ``gain`` is the
    fraction of a pair's clearance it may close in one step; pairs farther apart than
    ``activation`` (m) are left out. Only used when the robot names some shapes
    (the shipped robot does); ``ControllerConfig(clearance=None)`` switches the rows off.
    """

    margin: float = 0.0
    gain: float = 0.5
    activation: float = 0.05

    def __post_init__(self) -> None:
        _check_nonneg(self, "margin", "activation")
        _check_gain(self)
        if self.gain == 0:
            raise ValueError(f"ClearanceConfig.gain must be in (0, 1], got {self.gain!r}")


@dataclass(frozen=True)
class SmoothingConfig:
    """Jerk-limited (Ruckig) filter of the tcp target: limits of the filtered target's motion.

    Linear limits in m/s, m/s^2, m/s^3; angular limits in rad/s, rad/s^2, rad/s^3.
    ``feedforward``: pass the filtered target's velocity to the tcp task as feed-forward.
    """

    max_linear_velocity: float = 1.0
    max_linear_acceleration: float = 4.0
    max_linear_jerk: float = 40.0
    max_angular_velocity: float = 2.0
    max_angular_acceleration: float = 8.0
    max_angular_jerk: float = 80.0
    feedforward: bool = True

    def __post_init__(self) -> None:
        _check_pos(
            self,
            "max_linear_velocity",
            "max_linear_acceleration",
            "max_linear_jerk",
            "max_angular_velocity",
            "max_angular_acceleration",
            "max_angular_jerk",
        )


@dataclass(frozen=True)
class SolverConfig:
    """QP back-end: ``"auto"`` (default: ``"daqp"`` when the ``daqp`` package is installed,
    else ``"proxqp"``), ``"daqp"`` (persistent DAQP, dual active set), ``"proxqp"``
    (persistent dense ProxQP), ``"osqp"`` (persistent OSQP) or any other name in
    ``qpsolvers.available_solvers`` (rebuilt every step). ``eps_abs``: absolute tolerance
    (DAQP: primal feasibility tolerance); ``max_iter``: iteration limit."""

    name: str = "auto"
    eps_abs: float = 1e-9
    eps_rel: float = 0.0
    max_iter: int = 1000
    warm_start: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError("SolverConfig.name must be a non-empty string")
        object.__setattr__(self, "name", self.name.lower())
        _check_pos(self, "eps_abs")
        _check_nonneg(self, "eps_rel")
        if not (isinstance(self.max_iter, int) and self.max_iter > 0):
            raise ValueError("SolverConfig.max_iter must be a positive integer")


@dataclass(frozen=True)
class ControllerConfig:
    """Everything :class:`~dynamoma.control.WholeBodyController` needs, with defaults.

    ``dt`` (s) is the control period used when :meth:`step` is not given one; ``smoothing``
    is ``None`` (off) or a :class:`SmoothingConfig`; ``floor`` is a :class:`FloorConfig`
    (on by default) or ``None`` (no floor rows); ``clearance`` likewise
    (:class:`ClearanceConfig`, self-clearance rows).
    """

    dt: float = 0.02
    tcp: TcpTaskConfig = field(default_factory=TcpTaskConfig)
    gaze: GazeTaskConfig = field(default_factory=GazeTaskConfig)
    base_command: BaseCommandConfig = field(default_factory=BaseCommandConfig)
    posture: PostureConfig = field(default_factory=PostureConfig)
    regularization: RegularizationConfig = field(default_factory=RegularizationConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    smoothing: SmoothingConfig | None = None
    solver: SolverConfig = field(default_factory=SolverConfig)
    floor: FloorConfig | None = field(default_factory=FloorConfig)
    clearance: ClearanceConfig | None = field(default_factory=ClearanceConfig)

    def __post_init__(self) -> None:
        _check_pos(self, "dt")
        for f in dataclasses.fields(self):
            kind = _SECTIONS.get(f.name)
            val = getattr(self, f.name)
            if kind is not None and not (isinstance(val, kind) or (f.name in _OPTIONAL and val is None)):
                raise ValueError(f"ControllerConfig.{f.name} must be a {kind.__name__}, got {type(val).__name__}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ControllerConfig":
        """Build from a nested mapping, e.g. ``{"tcp": {"gain": 0.5}, "solver": {"name": "osqp"}}``.

        Unknown section or field names raise ``ValueError`` naming the close matches.
        ``"smoothing": {}`` enables the filter with its defaults; ``None`` disables it (likewise
        ``"floor"``, which is on by default).
        """
        if not isinstance(d, Mapping):
            raise ValueError(f"controller config must be a mapping, got {type(d).__name__}")
        kwargs: dict[str, Any] = {}
        for key, val in d.items():
            if key == "dt":
                kwargs["dt"] = val
                continue
            kind = _SECTIONS.get(key)
            if kind is None:
                raise ValueError(_unknown("controller config section", key, ["dt", *_SECTIONS]))
            if key in _OPTIONAL and val is None:
                kwargs[key] = None
                continue
            if not isinstance(val, Mapping):
                raise ValueError(f"controller config section {key!r} must be a mapping")
            names = [f.name for f in dataclasses.fields(kind)]
            for k in val:
                if k not in names:
                    raise ValueError(_unknown(f"field of section {key!r}", k, names))
            kwargs[key] = kind(**val)
        return cls(**kwargs)

    def replace(self, **changes: Any) -> "ControllerConfig":
        """A copy with some sections or fields replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)


def _unknown(what: str, name: str, known: list[str]) -> str:
    close = difflib.get_close_matches(str(name), known, n=3)
    hint = f"; did you mean {close}?" if close else ""
    return f"unknown {what} {name!r}{hint} (known: {known})"


_SECTIONS: dict[str, type] = {
    "tcp": TcpTaskConfig,
    "gaze": GazeTaskConfig,
    "base_command": BaseCommandConfig,
    "posture": PostureConfig,
    "regularization": RegularizationConfig,
    "limits": LimitsConfig,
    "smoothing": SmoothingConfig,
    "solver": SolverConfig,
    "floor": FloorConfig,
    "clearance": ClearanceConfig,
}
_OPTIONAL = ("smoothing", "floor", "clearance")  # sections that may be None (off)
