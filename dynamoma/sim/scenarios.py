"""DOMM scenarios as data: every parameter of an episode family, named presets for the
paper's three settings and the two handover modes, and a TOML/YAML loader that rejects
unknown keys and out-of-range values with a message naming the field.

Distances are in metres in the robot's start frame (the robot starts at the world origin
facing +x), speeds in m/s, angles in degrees in files and radians in code only where the
field name says ``_rad``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["Scenario", "PRESETS", "SETTINGS", "preset", "load_scenario", "save_scenario"]

SETTINGS = ("frontal", "lateral", "chasing", "handover_easy", "handover_hard")


def _range(lo: float, hi: float) -> tuple[float, float]:
    return (float(lo), float(hi))


@dataclass(frozen=True)
class Scenario:
    """One family of DOMM episodes. Episode ``i`` uses seed ``seed + i``.

    Object motion (``setting`` in :data:`SETTINGS`):

    * ``frontal``: starts ``start_distance`` ahead, moves toward the robot along its
      principal axis within ``heading_spread_deg``;
    * ``lateral``: starts ``start_distance`` ahead and ``lateral_offset`` to one side
      (side drawn at random), moves across the workspace;
    * ``chasing``: starts ``start_distance`` ahead, moves away from the robot;
    * ``handover_easy`` / ``handover_hard``: a hand proxy carries the object toward the
      robot and holds it / moves it away and sways it (``sway_amplitude``,
      ``sway_frequency``).

    All settings add small multi-directional wander (``wander_lateral``,
    ``wander_vertical``: amplitudes in m, frequencies in ``wander_frequency`` Hz) and slow
    rotation (up to ``rotation_rate_deg`` deg/s about a random axis).
    """

    name: str = "frontal"
    setting: str = "frontal"
    speed: tuple[float, float] = (0.1, 0.4)
    start_distance: tuple[float, float] = (2.0, 3.0)
    lateral_offset: tuple[float, float] = (0.0, 0.0)
    heading_spread_deg: float = 15.0
    height: tuple[float, float] = (0.4, 1.1)
    wander_lateral: float = 0.04
    wander_vertical: float = 0.03
    wander_frequency: tuple[float, float] = (0.1, 0.4)
    rotation_rate_deg: float = 15.0
    sway_amplitude: float = 0.15
    sway_frequency: float = 0.4
    objects: tuple[str, ...] | str = "test"
    episode_steps: int = 900
    control_dt: float = 0.02
    physics_dt: float = 0.002
    camera_width: int = 160
    camera_height: int = 96
    obs_position_noise: float = 0.005
    obs_rotation_noise_deg: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        def fail(field_name: str, why: str) -> None:
            raise ValueError(f"scenario {self.name!r}: field {field_name!r} {why}")

        if self.setting not in SETTINGS:
            fail("setting", f"must be one of {SETTINGS}, got {self.setting!r}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple) and f.name != "objects":
                if len(v) != 2 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v):
                    fail(f.name, f"must be a [low, high] pair of finite numbers, got {v!r}")
                if v[0] > v[1]:
                    fail(f.name, f"low {v[0]} exceeds high {v[1]}")
                if v[0] < 0:
                    fail(f.name, f"must not be negative, got {v!r}")
            elif isinstance(v, float) and not (math.isfinite(v) and v >= 0):
                fail(f.name, f"must be a finite non-negative number, got {v!r}")
        if self.speed[1] > 2.0:
            fail("speed", "above 2 m/s is outside what the robot can intercept")
        if self.height[0] < 0.05 or self.height[1] > 2.0:
            fail("height", "must lie in [0.05, 2.0] m")
        if self.heading_spread_deg > 90:
            fail("heading_spread_deg", "must be at most 90")
        if not isinstance(self.episode_steps, int) or self.episode_steps < 1:
            fail("episode_steps", "must be a positive integer")
        if not 0 < self.physics_dt <= self.control_dt:
            fail("physics_dt", "must be positive and at most control_dt")
        ratio = self.control_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-6:
            fail("control_dt", "must be a whole multiple of physics_dt")
        for name in ("camera_width", "camera_height"):
            if not isinstance(getattr(self, name), int) or not 8 <= getattr(self, name) <= 2048:
                fail(name, "must be an integer in [8, 2048]")
        if isinstance(self.objects, str):
            if self.objects not in ("train", "test", "all"):
                fail("objects", "must be 'train', 'test', 'all' or a list of object names")
        elif not self.objects or not all(isinstance(o, str) for o in self.objects):
            fail("objects", "must be a non-empty list of object names")
        if not isinstance(self.seed, int) or self.seed < 0:
            fail("seed", "must be a non-negative integer")

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return int(round(self.control_dt / self.physics_dt))

    def replace(self, **changes: Any) -> "Scenario":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists for pairs), ready for TOML/JSON."""
        out = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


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
        episode_steps=600,
    ),
    "handover_hard": Scenario(
        name="handover_hard", setting="handover_hard", speed=(0.3, 0.5), start_distance=(1.6, 2.0),
        height=(0.8, 1.0), rotation_rate_deg=10.0, episode_steps=900,
    ),
}


def preset(name: str) -> Scenario:
    """A named preset (``frontal``, ``lateral``, ``chasing``, ``handover_easy``, ``handover_hard``)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown scenario preset {name!r}; known: {sorted(PRESETS)}") from None


def _from_mapping(data: dict[str, Any], source: str) -> Scenario:
    base = preset(data["preset"]) if "preset" in data else Scenario()
    fields = {f.name: f for f in dataclasses.fields(Scenario)}
    changes: dict[str, Any] = {}
    for key, value in data.items():
        if key == "preset":
            continue
        if key not in fields:
            import difflib

            close = difflib.get_close_matches(key, list(fields), n=3)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"{source}: unknown scenario field {key!r}{hint}")
        default = getattr(Scenario(), key)
        if isinstance(value, list):
            value = tuple(value)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(default, tuple) and key != "objects" and isinstance(value, tuple):
            value = tuple(float(x) if isinstance(x, int) else x for x in value)
        expected = type(default)
        ok = isinstance(value, expected) or (key == "objects" and isinstance(value, (tuple, str)))
        if not ok or isinstance(value, bool) != isinstance(default, bool):
            raise ValueError(f"{source}: field {key!r} must be {expected.__name__}, got {value!r}")
        changes[key] = value
    try:
        return dataclasses.replace(base, **changes)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario from a TOML (``.toml``) or YAML (``.yaml``/``.yml``) file.

    The file holds scenario fields at top level; ``preset = "lateral"`` starts from a
    preset. Unknown keys, wrong types and out-of-range values raise ``ValueError``
    naming the field.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"scenario file not found: {p}")
    text = p.read_text()
    try:
        if p.suffix == ".toml":
            data = tomllib.loads(text)
        elif p.suffix in (".yaml", ".yml"):
            import yaml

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
    return _from_mapping(data, str(p))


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
