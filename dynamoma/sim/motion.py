"""Kinematic object motion for the DOMM settings and the handover modes.

A motion is a deterministic function of time drawn once from a seed: ``pose(t)`` gives
the object's 4x4 world pose at ``t`` seconds, so the true future (for the oracle and for
the predictor's training targets) is available exactly. The robot starts at the world
origin facing +x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dynamoma.kinematics.rotations import make_transform, so3_exp
from dynamoma.sim.scenarios import Scenario

__all__ = ["ObjectMotion", "sample_motion"]


def _min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 on s in [0, 1] (clipped)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


@dataclass(frozen=True)
class ObjectMotion:
    """A sampled object trajectory. See :func:`sample_motion` for how it is drawn.

    ``primary(t)`` is the nominal path, to which two sinusoids of wander are added along
    the horizontal normal of the primary direction and along z.
    """

    setting: str
    start: np.ndarray  # (3,) m
    direction: np.ndarray  # (3,) unit, horizontal
    speed: float  # m/s
    R0: np.ndarray  # initial rotation
    spin_axis: np.ndarray  # unit
    spin_rate: float  # rad/s
    wander_amp: np.ndarray  # (2,) lateral, vertical, m
    wander_freq: np.ndarray  # (2,) Hz
    wander_phase: np.ndarray  # (2,) rad
    # Handover only: where the hand stops (m), how long the approach takes (s), sway.
    meet_point: np.ndarray | None = None
    approach_time: float = 0.0
    sway_amp: float = 0.0
    sway_freq: float = 0.0

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """Object position (m, world) at time(s) ``t`` (s); shape ``t.shape + (3,)``."""
        t = np.asarray(t, dtype=float)
        normal = np.array([-self.direction[1], self.direction[0], 0.0])
        if self.setting.startswith("handover"):
            s = _min_jerk(t / self.approach_time)
            p = self.start + (self.meet_point - self.start) * s[..., None]
            if self.setting == "handover_hard":
                # The person sways the object side to side all along (ramping in over the
                # first second) and, once at arm's length, backs off again.
                after = np.clip(t - self.approach_time, 0.0, None)
                retreat = np.minimum(0.3 * self.speed * after, 0.6)
                p = p - self.direction * retreat[..., None]
                ramp = np.clip(t / 1.0, 0.0, 1.0)
                sway = self.sway_amp * ramp * np.sin(2 * np.pi * self.sway_freq * t)
                p = p + normal * sway[..., None]
        else:
            p = self.start + self.direction * (self.speed * t)[..., None]
        lat = self.wander_amp[0] * np.sin(2 * np.pi * self.wander_freq[0] * t + self.wander_phase[0])
        ver = self.wander_amp[1] * np.sin(2 * np.pi * self.wander_freq[1] * t + self.wander_phase[1])
        # Wander starts from zero so the start pose is the sampled one.
        lat = lat - self.wander_amp[0] * np.sin(self.wander_phase[0])
        ver = ver - self.wander_amp[1] * np.sin(self.wander_phase[1])
        return p + normal * lat[..., None] + np.array([0.0, 0.0, 1.0]) * ver[..., None]

    def rotation(self, t: float) -> np.ndarray:
        """Object rotation at time ``t``: ``R0`` turned about a fixed world axis."""
        return so3_exp(self.spin_axis * (self.spin_rate * float(t))) @ self.R0

    def pose(self, t: float) -> np.ndarray:
        """4x4 world pose of the object at ``t`` seconds."""
        return make_transform(self.rotation(t), self.position(float(t)))

    def velocity(self, t: float, h: float = 1e-4) -> np.ndarray:
        """Linear velocity (m/s, world) by central differences of :meth:`position`."""
        return (self.position(t + h) - self.position(t - h)) / (2 * h)


def _upright_rotation(rng: np.random.Generator, tilt_deg: float = 20.0) -> np.ndarray:
    """A random yaw with a small random tilt: objects are carried roughly upright."""
    yaw = rng.uniform(-np.pi, np.pi)
    tilt_axis = np.array([math.cos(rng.uniform(0, 2 * np.pi)), math.sin(rng.uniform(0, 2 * np.pi)), 0.0])
    tilt = math.radians(tilt_deg) * rng.uniform(0.0, 1.0)
    return so3_exp(tilt_axis * tilt) @ so3_exp([0.0, 0.0, yaw])


def sample_motion(scenario: Scenario, rng: np.random.Generator) -> ObjectMotion:
    """Draw one object motion of ``scenario.setting`` (deterministic given ``rng``)."""
    sc = scenario
    speed = rng.uniform(*sc.speed)
    dist = rng.uniform(*sc.start_distance)
    height = rng.uniform(*sc.height)
    spread = math.radians(sc.heading_spread_deg)
    meet, approach_time = None, 0.0
    if sc.setting == "frontal":
        # Start ahead, within +-spread of the robot's axis, heading back toward the robot.
        bearing = rng.uniform(-spread, spread) * 0.5
        start = np.array([dist * math.cos(bearing), dist * math.sin(bearing), height])
        heading = math.pi + bearing + rng.uniform(-spread, spread)
    elif sc.setting == "lateral":
        side = rng.choice([-1.0, 1.0])
        offset = rng.uniform(*sc.lateral_offset)
        start = np.array([dist, side * offset, height])
        heading = -side * math.pi / 2 + rng.uniform(-spread, spread)
    elif sc.setting == "chasing":
        bearing = rng.uniform(-spread, spread) * 0.5
        start = np.array([dist * math.cos(bearing), dist * math.sin(bearing), height])
        heading = bearing + rng.uniform(-spread, spread)
    else:  # handover: the person walks up and holds the object out to the robot
        bearing = rng.uniform(-spread, spread)
        start = np.array([dist * math.cos(bearing), dist * math.sin(bearing), height])
        heading = math.pi + bearing
        # m from the base: inside the arm's comfortable reach (easy) or at its edge (hard)
        reach = rng.uniform(0.75, 0.9) if sc.setting == "handover_easy" else rng.uniform(1.0, 1.2)
        meet = np.array([reach * math.cos(bearing), reach * math.sin(bearing), height - rng.uniform(0.0, 0.1)])
        approach_time = float(np.linalg.norm(meet - start) / speed)
    direction = np.array([math.cos(heading), math.sin(heading), 0.0])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return ObjectMotion(
        setting=sc.setting,
        start=start,
        direction=direction,
        speed=float(speed),
        R0=_upright_rotation(rng),
        spin_axis=axis,
        spin_rate=math.radians(sc.rotation_rate_deg) * rng.uniform(0.3, 1.0),
        wander_amp=np.array([sc.wander_lateral, sc.wander_vertical]) * rng.uniform(0.5, 1.0, 2),
        wander_freq=rng.uniform(*sc.wander_frequency, 2),
        wander_phase=rng.uniform(0, 2 * np.pi, 2),
        meet_point=meet,
        approach_time=approach_time,
        sway_amp=sc.sway_amplitude,
        sway_freq=sc.sway_frequency,
    )
