"""DOMM scenarios as data: every parameter of an episode family, named presets for the
paper's three settings, the two handover modes and the DOMM+ settings, and a TOML/YAML
loader that rejects unknown keys, wrong types and out-of-range values with a message
naming the field.

Distances are in metres in the robot's start frame (the robot starts at the world origin
facing +x, z up, +y to its left), speeds in m/s, accelerations in m/s^2, times in s,
angles in degrees (fields ending in ``_deg``). The table of every field with its default
and unit is in ``docs/domm.md``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "Scenario", "PRESETS", "SETTINGS", "PAPER_SETTINGS", "DOMM_PLUS_SETTINGS", "LATERAL_SIDES",
    "MAX_OBJECT_SPEED", "MAX_OBJECT_ACCELERATION", "MIN_HEIGHT", "HANDOVER_DROP", "TRAINING_SIMPLIFICATIONS",
    "braking_time", "preset", "load_scenario", "save_scenario",
]

PAPER_SETTINGS = ("frontal", "lateral", "chasing")
DOMM_PLUS_SETTINGS = ("curved", "speed_change", "reversal")
SETTINGS = PAPER_SETTINGS + ("handover_easy", "handover_hard") + DOMM_PLUS_SETTINGS
LATERAL_SIDES = ("random", "left", "right")

#: m/s. The base drives at most 1.0 m/s: a faster object could outrun the robot.
MAX_OBJECT_SPEED = 1.0
#: m/s^2. Upper bound of the speed / heading blends of the DOMM+ settings (what a hand
#: or a conveyor produces comfortably).
MAX_OBJECT_ACCELERATION = 1.5
#: m. Lowest height of the object's centre anywhere on its path.
MIN_HEIGHT = 0.05
#: m. A handover's meet point lies up to this much below the carrying height.
HANDOVER_DROP = 0.1
#: s. Shortest stand-off brake.
MIN_BRAKE_TIME = 1.0
#: Peak of the minimum-jerk speed ramp's first derivative, 15/8: a ramp of ``dv`` over
#: ``T`` seconds peaks at ``1.875 dv / T`` m/s^2 (and at ``5.774 dv / T^2`` m/s^3 jerk).
MJ_PEAK_RATE = 1.875
MJ_PEAK_JERK = 10.0 / math.sqrt(3.0)

# Settings that start like ``frontal`` (ahead, on the robot's axis) or like ``lateral``
# (ahead and to one side).
_FRONTAL_START = ("frontal", "chasing", "curved", "reversal")
_LATERAL_START = ("lateral", "speed_change")


def braking_time(speed: float, deceleration: float) -> float:
    """Duration (s) of the stand-off brake from ``speed`` (m/s): a minimum-jerk ramp to
    rest whose peak deceleration is ``deceleration`` (m/s^2), at least 1 s. It covers
    ``speed * braking_time / 2`` metres."""
    return max(MIN_BRAKE_TIME, MJ_PEAK_RATE * speed / deceleration)


def _is_real(x: Any) -> bool:
    """A real number that is not a boolean (numpy's bool is no ``numbers.Real`` anyway)."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def _is_int(x: Any) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


# Inclusive (low, high) bounds of numeric fields, in the field's unit; for a [low, high]
# range field both ends must lie inside. Positive-only fields are in _POSITIVE.
_LIMITS: dict[str, tuple[float, float]] = {
    "speed": (0.0, MAX_OBJECT_SPEED),
    "start_distance": (0.0, 10.0),
    "lateral_offset": (0.0, 10.0),
    "heading_spread_deg": (0.0, 90.0),
    "height": (MIN_HEIGHT, 2.0),
    "wander_lateral": (0.0, 0.5),
    "wander_vertical": (0.0, 0.5),
    "wander_frequency": (0.0, 2.0),
    "rotation_rate_deg": (0.0, 180.0),
    "sway_amplitude": (0.0, 0.5),
    "sway_frequency": (0.0, 2.0),
    "sway_ramp_time": (0.0, 10.0),
    "meet_distance": (0.0, 10.0),
    "retreat_speed_ratio": (0.0, 2.0),
    "retreat_distance": (0.0, 5.0),
    "curvature": (0.0, 4.0),
    "turn_period": (1.0, 60.0),
    "segment_time": (0.2, 60.0),
    "stop_probability": (0.0, 1.0),
    "turn_angle_deg": (0.0, 180.0),
    "blend_acceleration": (0.0, MAX_OBJECT_ACCELERATION),
    "blend_jerk": (0.0, 20.0),
    "standoff_radius": (0.0, 3.0),
    "standoff_deceleration": (0.0, MAX_OBJECT_ACCELERATION),
    "episode_steps": (1, 10_000),
    "control_dt": (0.0, 1.0),
    "physics_dt": (0.0, 1.0),
    "hold_timeconst": (0.0, 1.0),
    "camera_width": (8, 2048),
    "camera_height": (8, 2048),
    "obs_position_noise": (0.0, 0.1),
    "obs_rotation_noise_deg": (0.0, 30.0),
    "candidate_position_noise": (0.0, 0.1),
    "mask_erosion_px": (0, 10),
    "frame_dropout": (0.0, 1.0),
    "min_visible_pixels": (1, 2048 * 2048),
    "detector_period": (1, 50),
    "camera_position_bias": (-0.2, 0.2),
    "fault_blackout": (0.0, 1e5),
    "fault_empty_grasps": (0.0, 1e5),
    "fault_detector_error": (0.0, 1e5),
    "fault_solver_failure": (0.0, 1e5),
    "fault_object_lost_at": (0.0, 1e5),
    "seed": (0, 2**63 - 1),
}
#: Signed 3-vector fields (each component within the field's _LIMITS).
_VECTORS = {"camera_position_bias"}
_POSITIVE = {"sway_ramp_time", "blend_acceleration", "blend_jerk", "standoff_deceleration", "control_dt",
             "physics_dt"}
_WHY = {
    "speed": "(the base drives at most 1.0 m/s, so a faster object could outrun the robot)",
    "blend_acceleration": "(what a hand or a conveyor produces comfortably)",
    "standoff_deceleration": "(what a hand or a conveyor produces comfortably)",
}


@dataclass(frozen=True)
class Scenario:
    """One family of DOMM episodes. Episode ``i`` of a scenario uses seed
    ``scenario.seed + i``; a seed fixes the object, its path and every noise draw.

    Object motion (``setting`` in :data:`SETTINGS`; the paths are drawn by
    :func:`dynamoma.sim.motion.sample_motion`):

    * ``frontal``: starts ``start_distance`` ahead, within ``heading_spread_deg / 2`` of
      the robot's axis, and moves toward the robot (heading within ``heading_spread_deg``);
    * ``lateral``: starts ``start_distance`` ahead and ``lateral_offset`` to one side
      (``lateral_side``: ``"left"`` is +y, ``"right"`` -y, ``"random"`` either), and moves
      across the workspace;
    * ``chasing``: starts ``start_distance`` ahead and moves away from the robot;
    * ``handover_easy`` / ``handover_hard``: a hand proxy carries the object (mean speed
      ``speed``, minimum-jerk profile) to ``meet_distance`` from the robot and holds it
      there (easy), or sways it side to side all along (``sway_amplitude``,
      ``sway_frequency``, ramped in over ``sway_ramp_time``) and, once there, backs off at
      ``retreat_speed_ratio`` times its approach speed for at most ``retreat_distance``
      (hard);
    * DOMM+ (motion a constant-velocity model gets wrong; blends of speed and heading are
      minimum-jerk ramps of peak acceleration at most ``blend_acceleration`` and peak jerk
      at most ``blend_jerk``):

      * ``curved``: starts like ``frontal`` and turns with a path curvature that varies
        over time, ``kappa(t) = k (b + (1 - |b|) sin(2 pi t / P + phi))``, with ``k`` in
        ``curvature`` (1/m), ``P`` in ``turn_period`` (s), ``b`` uniform in [-0.3, 0.3]:
        turns of varying radius (at least ``1 / curvature[1]``), constant speed;
      * ``speed_change``: starts like ``lateral`` and crosses in a straight line with a
        speed profile: every ``segment_time`` seconds it accelerates (to the upper half of
        ``speed``), brakes (to the lower half) or, with ``stop_probability``, stops and
        goes again after the next segment;
      * ``reversal``: starts like ``frontal`` at constant speed and every ``segment_time``
        seconds turns by an angle in ``turn_angle_deg`` (180 = a reversal) toward the
        side of the robot; the velocity blends straight from the old to the new velocity,
        so a reversal slows down through rest.

    All settings add small multi-directional wander (``wander_lateral``,
    ``wander_vertical``: amplitudes in m, frequencies in ``wander_frequency`` Hz) and slow
    rotation (up to ``rotation_rate_deg`` deg/s about a random axis).

    Stand-off: the object's centre never comes within ``standoff_radius`` (horizontally)
    of the robot's start position. Every setting but the handovers brakes smoothly to
    rest on its path before entering that disc (see
    :func:`dynamoma.sim.motion.sample_motion`, peak deceleration
    ``standoff_deceleration``) and stays there; the handovers stop at ``meet_distance``.
    Construction rejects ranges whose worst case breaks a bound: a start too close to
    brake in time, a meet point inside the disc, a path whose vertical wander reaches
    below :data:`MIN_HEIGHT`.

    Sensing noise (used by the environment): ``obs_position_noise`` (m) and
    ``obs_rotation_noise_deg`` (deg) on the observed object pose, ``candidate_position_noise``
    (m) on the annotation-mode grasp candidates, ``mask_erosion_px`` (px) eroded off the
    target mask, ``frame_dropout`` (probability that a wrist frame is lost),
    ``min_visible_pixels`` (target pixels needed to count the object as seen in camera
    mode), ``detector_period`` (control steps from one grasp-detector frame to the next;
    the wrist camera and the object pose are observed every step),
    ``camera_position_bias`` (m, camera frame; default none) an error of the wrist camera's
    extrinsic calibration: the robot believes its camera sits this far from where it is, so
    everything it locates through the camera (the observed object pose and centre, the grasp
    candidates, the reported camera pose) is off by that vector, turned into the world.

    Injected faults (none by default; see :mod:`dynamoma.sim.faults` and
    ``docs/reliability.md``): ``[start, end)`` windows in seconds of episode time (an
    empty window, ``end == start``, is no fault; ``end < start`` is an error): ``fault_blackout`` loses every wrist
    frame, ``fault_empty_grasps`` empties the grasp candidates of every detector frame,
    ``fault_detector_error`` makes the grasp detector raise, ``fault_solver_failure``
    makes every QP solve fail (the controller's hold command); ``fault_object_lost_at``
    (s, 0 = never) is when the object leaves the view for good. ``frame_dropout`` (above)
    is the random frame loss.

    Simulation: ``control_dt`` and ``physics_dt`` (s, the physics step; a control step is
    a whole number of them); ``hold_timeconst`` (s) the stiffness of the hand's weld that
    carries the object (MuJoCo's ``solref`` time constant, at least two physics steps; 0,
    the default, keeps the environment's :class:`~dynamoma.sim.world.HandConfig`, 0.005 s).

    Training simplifications (none is on by default; :data:`TRAINING_SIMPLIFICATIONS`
    names the tested set): a ``physics_dt`` of 0.02 / 6 s (6 physics steps per control
    step instead of 10) with a ``hold_timeconst`` of 0.007 s, and a ``detector_period``
    of 2 (the annotation proposals and the fusion every other control step). Grips,
    releases, the squeeze rule and lifts behave as at the defaults
    (``tests/sim/test_fast_training.py``); benchmark tables are made with the defaults.

    ``name`` defaults to the setting's name.
    """

    name: str = ""
    setting: str = "frontal"
    speed: tuple[float, float] = (0.1, 0.4)
    start_distance: tuple[float, float] = (2.0, 3.0)
    lateral_offset: tuple[float, float] = (0.0, 0.0)
    lateral_side: str = "random"
    heading_spread_deg: float = 15.0
    height: tuple[float, float] = (0.4, 1.1)
    wander_lateral: float = 0.04
    wander_vertical: float = 0.03
    wander_frequency: tuple[float, float] = (0.1, 0.4)
    rotation_rate_deg: float = 15.0
    # handovers
    meet_distance: tuple[float, float] = (0.75, 0.9)
    sway_amplitude: float = 0.15
    sway_frequency: float = 0.4
    sway_ramp_time: float = 1.0
    retreat_speed_ratio: float = 0.3
    retreat_distance: float = 0.6
    # DOMM+
    curvature: tuple[float, float] = (1.0, 2.5)
    turn_period: tuple[float, float] = (4.0, 10.0)
    segment_time: tuple[float, float] = (1.5, 3.5)
    stop_probability: float = 0.3
    turn_angle_deg: tuple[float, float] = (120.0, 180.0)
    blend_acceleration: float = 1.0
    blend_jerk: float = 2.0
    # stand-off from the robot's start position
    standoff_radius: float = 0.5
    standoff_deceleration: float = 0.5
    # episode
    objects: tuple[str, ...] | str = "test"
    episode_steps: int = 900
    control_dt: float = 0.02
    physics_dt: float = 0.002
    hold_timeconst: float = 0.0
    camera_width: int = 160
    camera_height: int = 96
    # sensing noise
    obs_position_noise: float = 0.005
    obs_rotation_noise_deg: float = 1.0
    candidate_position_noise: float = 0.005
    mask_erosion_px: int = 0
    frame_dropout: float = 0.0
    min_visible_pixels: int = 20
    detector_period: int = 1
    camera_position_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # injected faults (dynamoma.sim.faults): [start, end) windows in s, [0, 0] = none
    fault_blackout: tuple[float, float] = (0.0, 0.0)
    fault_empty_grasps: tuple[float, float] = (0.0, 0.0)
    fault_detector_error: tuple[float, float] = (0.0, 0.0)
    fault_solver_failure: tuple[float, float] = (0.0, 0.0)
    fault_object_lost_at: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        def fail(field_name: str, why: str) -> None:
            raise ValueError(f"scenario {self.name!r}: field {field_name!r} {why}")

        def put(field_name: str, value: Any) -> None:
            object.__setattr__(self, field_name, value)

        if not isinstance(self.setting, str) or self.setting not in SETTINGS:
            fail("setting", f"must be one of {SETTINGS}, got {self.setting!r}")
        if not isinstance(self.name, str):
            fail("name", f"must be a string, got {self.name!r}")
        if self.name == "":
            put("name", self.setting)
        for f in dataclasses.fields(self):
            v, d = getattr(self, f.name), f.default
            lo, hi = _LIMITS.get(f.name, (-math.inf, math.inf))
            if f.name == "objects":
                continue
            if isinstance(d, str):
                if not isinstance(v, str):
                    fail(f.name, f"must be a string, got {v!r}")
                continue
            if f.name in _VECTORS:
                if not (isinstance(v, (tuple, list)) and len(v) == 3 and all(_is_real(x) for x in v)):
                    fail(f.name, f"must be an [x, y, z] vector of numbers (not booleans), got {v!r}")
                v = tuple(float(x) for x in v)
                put(f.name, v)
                if not all(math.isfinite(x) and lo <= x <= hi for x in v):
                    fail(f.name, f"must have finite components in [{lo}, {hi}], got {v!r}")
                continue
            if isinstance(d, tuple):
                if not (isinstance(v, (tuple, list)) and len(v) == 2 and all(_is_real(x) for x in v)):
                    fail(f.name, f"must be a [low, high] pair of numbers (not booleans), got {v!r}")
                v = (float(v[0]), float(v[1]))
                put(f.name, v)
                if not all(math.isfinite(x) for x in v):
                    fail(f.name, f"must be finite, got {v!r}")
                if v[0] < 0:
                    fail(f.name, f"must not be negative, got {v!r}")
                if v[0] > v[1]:
                    fail(f.name, f"low {v[0]} exceeds high {v[1]}")
                ends = v
            elif isinstance(d, float):
                if not _is_real(v):
                    fail(f.name, f"must be a number (not a boolean), got {v!r}")
                v = float(v)
                put(f.name, v)
                if not (math.isfinite(v) and v >= 0):
                    fail(f.name, f"must be a finite non-negative number, got {v!r}")
                ends = (v,)
            else:  # int
                if not _is_int(v):
                    fail(f.name, f"must be an integer (not a boolean), got {v!r}")
                v = int(v)
                put(f.name, v)
                ends = (v,)
            if f.name in _POSITIVE and min(ends) <= 0:
                fail(f.name, f"must be positive, got {v!r}")
            if not all(lo <= x <= hi for x in ends):
                fail(f.name, f"must lie in [{lo}, {hi}], got {v!r} {_WHY.get(f.name, '')}".rstrip())

        if self.lateral_side not in LATERAL_SIDES:
            fail("lateral_side", f"must be one of {LATERAL_SIDES}, got {self.lateral_side!r}")
        if self.frame_dropout >= 1.0:
            fail("frame_dropout", f"must lie in [0, 1), got {self.frame_dropout!r}")
        if self.physics_dt > self.control_dt:
            fail("physics_dt", "must be at most control_dt")
        ratio = self.control_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-6:
            fail("control_dt", "must be a whole multiple of physics_dt")
        if 0 < self.hold_timeconst < 2 * self.physics_dt - 1e-12:
            fail("hold_timeconst", f"must be at least two physics steps ({2 * self.physics_dt} s) or 0, "
                 f"got {self.hold_timeconst!r}")
        if self.min_visible_pixels > self.camera_width * self.camera_height:
            fail("min_visible_pixels", "must not exceed the image's pixel count")
        if isinstance(self.objects, list):
            put("objects", tuple(self.objects))
        if isinstance(self.objects, str):
            if self.objects not in ("train", "test", "all"):
                fail("objects", "must be 'train', 'test', 'all' or a list of object names")
        elif not isinstance(self.objects, tuple) or not self.objects or not all(
                isinstance(o, str) for o in self.objects):
            fail("objects", "must be a non-empty list of object names")
        self._check_worst_case(fail)

    def _check_worst_case(self, fail) -> None:
        """Reject ranges whose worst case leaves the bounds (see the class docstring)."""
        handover = self.setting.startswith("handover")
        # Vertical wander moves the centre by up to twice its amplitude (it starts at 0).
        low = self.height[0] - 2 * self.wander_vertical - (HANDOVER_DROP if handover else 0.0)
        if low < MIN_HEIGHT:
            fail("wander_vertical", f"lets the object's centre reach {low:.3f} m (height low {self.height[0]} m, "
                 f"minus 2 x wander_vertical{', minus the handover drop 0.1 m' if handover else ''}), "
                 f"below the minimum {MIN_HEIGHT} m")
        margin = self.standoff_radius + 2 * self.wander_lateral
        if handover:
            sway = self.sway_amplitude if self.setting == "handover_hard" else 0.0
            if self.meet_distance[0] - sway - 2 * self.wander_lateral < self.standoff_radius:
                fail("meet_distance", f"low {self.meet_distance[0]} m minus sway and wander comes inside the "
                     f"stand-off radius {self.standoff_radius} m")
            if self.meet_distance[1] > self.start_distance[0]:
                fail("meet_distance", f"high {self.meet_distance[1]} m exceeds start_distance low "
                     f"{self.start_distance[0]} m (the hand walks toward the robot)")
            return
        start = self.start_distance[0]
        if self.setting in _LATERAL_START:
            start = math.hypot(self.start_distance[0], self.lateral_offset[0])
        v = self.speed[1]
        need = margin if self.setting == "chasing" else margin + v * braking_time(v, self.standoff_deceleration) / 2
        if start < need:
            fail("start_distance", f"lets the object start {start:.2f} m from the robot's start position; it needs "
                 f"{need:.2f} m (stand-off radius, twice wander_lateral and the braking distance at speed "
                 f"{v} m/s)")
        if self.setting == "curved" and v * v * self.curvature[1] > MAX_OBJECT_ACCELERATION:
            fail("curvature", f"high {self.curvature[1]} 1/m at speed {v} m/s turns with "
                 f"{v * v * self.curvature[1]:.2f} m/s^2, above {MAX_OBJECT_ACCELERATION} m/s^2")

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return int(round(self.control_dt / self.physics_dt))

    @property
    def duration(self) -> float:
        """Episode limit in seconds (``episode_steps * control_dt``)."""
        return self.episode_steps * self.control_dt

    def replace(self, **changes: Any) -> "Scenario":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists for pairs), ready for TOML/JSON. The fields of
        :data:`_LATER_FIELDS` appear only when they differ from their default, so that a
        scenario keeps the digest (:func:`dynamoma.sim.records.scenario_digest`) it had
        before those fields existed and recorded benchmark runs can still be resumed."""
        out = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()
                if not (k in _LATER_FIELDS and v == _LATER_FIELDS[k])}


#: Fields added after benchmark records were first written, with their defaults (see
#: :meth:`Scenario.to_dict`).
_LATER_FIELDS: dict[str, Any] = {
    "hold_timeconst": 0.0, "fault_blackout": (0.0, 0.0), "fault_empty_grasps": (0.0, 0.0),
    "fault_detector_error": (0.0, 0.0), "fault_solver_failure": (0.0, 0.0), "fault_object_lost_at": 0.0,
    "camera_position_bias": (0.0, 0.0, 0.0),
}

#: The training simplifications (scenario field overrides, e.g.
#: ``preset("lateral").replace(**TRAINING_SIMPLIFICATIONS)``): 6 physics steps per control
#: step instead of 10 (with the softer weld that needs), the grasp proposals and the fusion
#: every other control step. For training environments only; measured in ``docs/domm.md``
#: (Simulation speed): with 5 physics steps (0.004 s) more grasps slip out during lifts.
TRAINING_SIMPLIFICATIONS: dict[str, Any] = {"physics_dt": 0.02 / 6, "hold_timeconst": 0.007, "detector_period": 2}

_DOMM_PLUS_SPEED = (0.2, 0.6)

PRESETS: dict[str, Scenario] = {
    "frontal": Scenario(name="frontal", setting="frontal", start_distance=(2.2, 3.0)),
    "lateral": Scenario(
        name="lateral", setting="lateral", start_distance=(0.9, 1.5), lateral_offset=(1.3, 1.8),
        heading_spread_deg=15.0,
    ),
    "chasing": Scenario(name="chasing", setting="chasing", start_distance=(0.9, 1.3)),
    "handover_easy": Scenario(
        name="handover_easy", setting="handover_easy", speed=(0.3, 0.5), start_distance=(1.6, 2.0),
        height=(0.8, 1.0), wander_lateral=0.01, wander_vertical=0.01, rotation_rate_deg=5.0,
        meet_distance=(0.75, 0.9), episode_steps=600,
    ),
    "handover_hard": Scenario(
        name="handover_hard", setting="handover_hard", speed=(0.3, 0.5), start_distance=(1.6, 2.0),
        height=(0.8, 1.0), rotation_rate_deg=10.0, meet_distance=(1.0, 1.2), episode_steps=900,
    ),
    "curved": Scenario(
        name="curved", setting="curved", speed=_DOMM_PLUS_SPEED, start_distance=(2.2, 3.0),
        curvature=(1.0, 2.5), turn_period=(4.0, 10.0),
    ),
    "speed_change": Scenario(
        name="speed_change", setting="speed_change", speed=(0.1, 0.6), start_distance=(0.9, 1.5),
        lateral_offset=(1.6, 2.2), segment_time=(1.0, 3.0), stop_probability=0.3,
    ),
    "reversal": Scenario(
        name="reversal", setting="reversal", speed=_DOMM_PLUS_SPEED, start_distance=(2.4, 3.2),
        segment_time=(1.0, 2.5), turn_angle_deg=(120.0, 180.0),
    ),
}


def preset(name: str) -> Scenario:
    """A named preset: one per entry of :data:`SETTINGS`."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown scenario preset {name!r}; known: {sorted(PRESETS)}") from None


def _from_mapping(data: dict[str, Any], source: str) -> Scenario:
    if "preset" in data and not isinstance(data["preset"], str):
        raise ValueError(f"{source}: field 'preset' must be a preset name, got {data['preset']!r}")
    base = preset(data["preset"]) if "preset" in data else Scenario()
    fields = {f.name for f in dataclasses.fields(Scenario)}
    changes: dict[str, Any] = {}
    for key, value in data.items():
        if key == "preset":
            continue
        if key not in fields:
            import difflib

            close = difflib.get_close_matches(key, list(fields), n=3)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"{source}: unknown scenario field {key!r}{hint}")
        changes[key] = tuple(value) if isinstance(value, list) else value
    if "name" not in changes and "setting" in changes:
        changes["name"] = changes["setting"]  # a file is named for its setting
    try:
        return dataclasses.replace(base, **changes)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def load_scenario(path: str | Path, check_episodes: int = 50) -> Scenario:
    """Read a scenario from a TOML (``.toml``) or YAML (``.yaml``/``.yml``) file.

    The file holds scenario fields at top level; ``preset = "lateral"`` starts from a
    preset, otherwise from the defaults of :class:`Scenario`. Without ``name`` the
    scenario is named for its ``setting`` (or its preset). Unknown keys, wrong types
    (a boolean is never a number) and out-of-range values raise ``ValueError`` naming
    the field. The whole path of ``check_episodes`` sampled episodes is then checked
    (:func:`dynamoma.sim.motion.check_scenario`: height, stand-off, speed).
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"scenario file not found: {p}")
    text = p.read_text()
    try:
        if p.suffix == ".toml":
            data = tomllib.loads(text)
        elif p.suffix in (".yaml", ".yml"):
            try:
                import yaml  # PyYAML, a declared dependency (pyproject.toml)
            except ImportError:
                raise ValueError(f"{p}: YAML scenario files need PyYAML (pip install pyyaml); "
                                 "or write the scenario as TOML") from None
            data = yaml.safe_load(text)
        else:
            raise ValueError(f"{p}: scenario files must end in .toml, .yaml or .yml")
    except (tomllib.TOMLDecodeError, ImportError) as exc:
        raise ValueError(f"{p}: cannot parse: {exc}") from exc
    except Exception as exc:  # yaml.YAMLError and friends
        if isinstance(exc, ValueError):
            raise
        raise ValueError(f"{p}: cannot parse: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{p}: a scenario file must hold a table of fields")
    sc = _from_mapping(data, str(p))
    from dynamoma.sim.motion import check_scenario

    try:
        check_scenario(sc, episodes=check_episodes)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from None
    return sc


def save_scenario(scenario: Scenario, path: str | Path) -> Path:
    """Write ``scenario`` as TOML (every field, so the file is self-contained)."""
    p = Path(path)
    lines = []
    for key, value in scenario.to_dict().items():
        lines.append(f"{key} = {_toml_value(value)}")
    p.write_text("\n".join(lines) + "\n")
    return p


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)
