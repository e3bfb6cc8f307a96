"""Kinematic object motion for the DOMM settings, the handover modes and DOMM+.

A motion is a deterministic function of time drawn once from a seed: ``pose(t)`` gives
the object's 4x4 world pose at ``t`` seconds, so the true future (for the oracle and for
the predictor's training targets) is available exactly. The world frame is the robot's
start frame: the robot starts at the origin facing +x, z up.

Paths of the paper's settings are closed-form straight lines. The DOMM+ settings
(``curved``, ``speed_change``, ``reversal``) define a velocity law ``V(t)`` (closed
form), whose integral is tabulated at sampling time on a 0.01 s grid (Simpson's rule per
cell) up to the episode's end plus :data:`HORIZON_MARGIN`, and interpolated by cubic
Hermite splines through the tabulated positions and exact velocities (C1, error far
below a micrometre); after the table the object keeps its last velocity.

Stand-off (every setting but the handovers): if the path drawn would bring the object's
centre within ``scenario.standoff_radius`` (horizontally) of the robot's start position
before the end of the episode plus :data:`HORIZON_MARGIN`, the object instead brakes on
its path and comes to rest where its nominal path (without wander) is still
``standoff_radius + 2 * lateral wander amplitude`` away, so the wander cannot carry it
inside either. The brake re-times the path, ``p(sigma(t))`` with ``sigma' = 1 - s(x)``,
``s`` the minimum-jerk ramp ``10 x^3 - 15 x^4 + 6 x^5`` over :func:`braking_time`
seconds: peak deceleration at most ``scenario.standoff_deceleration``, velocity,
acceleration and jerk continuous. Wander and rotation go on in real time.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from dynamoma.kinematics.rotations import make_transform, so3_exp
from dynamoma.sim.scenarios import (
    HANDOVER_DROP, MAX_OBJECT_SPEED, MIN_HEIGHT, MJ_PEAK_JERK, MJ_PEAK_RATE, Scenario, braking_time,
)

__all__ = ["ObjectMotion", "sample_motion", "check_motion", "check_scenario", "HORIZON_MARGIN", "GRID_DT"]

#: s past the episode's end over which paths are tabulated and the stand-off is kept.
HORIZON_MARGIN = 10.0
#: s, grid of the tabulated DOMM+ paths and of the stand-off search.
GRID_DT = 0.01
#: s, shortest speed / heading blend of the DOMM+ settings.
MIN_BLEND_TIME = 0.5


def _min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 on s in [0, 1] (clipped)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


def _min_jerk_integral(x: np.ndarray) -> np.ndarray:
    """Integral of :func:`_min_jerk` from 0 to ``x``: 0 before 0, ``x - 1/2`` after 1."""
    x = np.asarray(x, dtype=float)
    s = np.clip(x, 0.0, 1.0)
    return s**4 * (2.5 - 3 * s + s * s) + np.maximum(x - 1.0, 0.0)


def _blend_time(dv: float, acceleration: float, jerk: float) -> float:
    """Duration (s) of a minimum-jerk velocity change of ``dv`` m/s whose peak
    acceleration and jerk stay within ``acceleration`` (m/s^2) and ``jerk`` (m/s^3)."""
    return max(MIN_BLEND_TIME, MJ_PEAK_RATE * dv / acceleration, math.sqrt(MJ_PEAK_JERK * dv / jerk))


def _same_value(a: object, b: object) -> bool:
    """Exact equality of two field values, numpy arrays included (shape and entries)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and np.array_equal(a, b)
    return a == b


@dataclass(frozen=True, eq=False)
class ObjectMotion:
    """A sampled object trajectory (world frame). See :func:`sample_motion` for how it
    is drawn. Two motions are equal (``==``) when every field is, arrays exactly: the same
    seed draws an equal motion.

    The nominal path is a straight line ``start + direction * speed * t`` (paper
    settings), a handover profile toward ``meet_point``, or a tabulated DOMM+ path
    (``table_p``, ``table_v`` at ``table_dt`` spacing from t = 0). Two sinusoids of wander
    are added along the horizontal normal of the initial ``direction`` and along z.
    ``brake_start`` / ``brake_time`` (s) re-time the nominal path for the stand-off
    (``inf``: no brake).
    """

    setting: str
    start: np.ndarray  # (3,) m
    direction: np.ndarray  # (3,) unit, horizontal; initial direction for DOMM+
    speed: float  # m/s; initial speed for DOMM+, mean approach speed for handovers
    R0: np.ndarray  # initial rotation
    spin_axis: np.ndarray  # unit
    spin_rate: float  # rad/s
    wander_amp: np.ndarray  # (2,) lateral, vertical, m
    wander_freq: np.ndarray  # (2,) Hz
    wander_phase: np.ndarray  # (2,) rad
    # Handover only: where the hand stops (m), how long the approach takes (s), sway (m,
    # Hz, ramp-in s), retreat (fraction of the approach speed, longest distance in m).
    meet_point: np.ndarray | None = None
    approach_time: float = 0.0
    sway_amp: float = 0.0
    sway_freq: float = 0.0
    sway_ramp: float = 1.0
    retreat_ratio: float = 0.3
    retreat_distance: float = 0.6
    # DOMM+ only: tabulated nominal positions (n, 3) m and velocities (n, 3) m/s.
    table_p: np.ndarray | None = None
    table_v: np.ndarray | None = None
    table_dt: float = GRID_DT
    # Stand-off brake: start (s) and duration (s) of the re-timing ramp.
    brake_start: float = math.inf
    brake_time: float = 0.0

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_same_value(getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self))

    __hash__ = None  # equal by value, mutable arrays inside: not hashable

    def path_time(self, t: float | np.ndarray) -> np.ndarray:
        """Time (s) along the nominal path reached at time ``t``: ``t`` itself before the
        stand-off brake, then slowing smoothly to a halt."""
        t = np.asarray(t, dtype=float)
        if not math.isfinite(self.brake_start):
            return t
        T = self.brake_time
        tau = np.clip(t - self.brake_start, 0.0, None)
        warped = self.brake_start + tau - T * _min_jerk_integral(tau / T)
        return np.where(t < self.brake_start, t, warped)

    def nominal(self, s: float | np.ndarray) -> np.ndarray:
        """Nominal position (m, world) at path time ``s`` (s), without wander; not for the
        handovers."""
        s = np.asarray(s, dtype=float)
        if self.table_p is None:
            return self.start + self.direction * (self.speed * s)[..., None]
        dt, n = self.table_dt, len(self.table_p)
        t_end = dt * (n - 1)
        sc = np.clip(s, 0.0, t_end)
        u = sc / dt
        k = np.clip(np.floor(u).astype(int), 0, n - 2)
        x = (u - k)[..., None]
        p0, p1, v0, v1 = self.table_p[k], self.table_p[k + 1], self.table_v[k], self.table_v[k + 1]
        x2, x3 = x * x, x * x * x
        p = (2 * x3 - 3 * x2 + 1) * p0 + (x3 - 2 * x2 + x) * dt * v0 + (3 * x2 - 2 * x3) * p1 + (x3 - x2) * dt * v1
        # Outside the table: straight on at the first / last velocity.
        before, after = np.minimum(s, 0.0)[..., None], np.maximum(s - t_end, 0.0)[..., None]
        return p + self.table_v[0] * before + self.table_v[-1] * after

    def wander(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lateral and vertical wander (m) at time(s) ``t``; both zero at t = 0."""
        t = np.asarray(t, dtype=float)
        lat = self.wander_amp[0] * np.sin(2 * np.pi * self.wander_freq[0] * t + self.wander_phase[0])
        ver = self.wander_amp[1] * np.sin(2 * np.pi * self.wander_freq[1] * t + self.wander_phase[1])
        # Wander starts from zero so the start pose is the sampled one.
        lat = lat - self.wander_amp[0] * np.sin(self.wander_phase[0])
        ver = ver - self.wander_amp[1] * np.sin(self.wander_phase[1])
        return lat, ver

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """Object position (m, world) at time(s) ``t`` (s); shape ``t.shape + (3,)``."""
        t = np.asarray(t, dtype=float)
        normal = np.array([-self.direction[1], self.direction[0], 0.0])
        if self.setting.startswith("handover"):
            s = _min_jerk(t / self.approach_time)
            p = self.start + (self.meet_point - self.start) * s[..., None]
            if self.setting == "handover_hard":
                # The person sways the object side to side all along (ramping in over
                # sway_ramp seconds) and, once at arm's length, backs off again.
                after = np.clip(t - self.approach_time, 0.0, None)
                retreat = np.minimum(self.retreat_ratio * self.speed * after, self.retreat_distance)
                p = p - self.direction * retreat[..., None]
                ramp = np.clip(t / self.sway_ramp, 0.0, 1.0)
                sway = self.sway_amp * ramp * np.sin(2 * np.pi * self.sway_freq * t)
                p = p + normal * sway[..., None]
        else:
            p = self.nominal(self.path_time(t))
        lat, ver = self.wander(t)
        return p + normal * lat[..., None] + np.array([0.0, 0.0, 1.0]) * ver[..., None]

    def rotation(self, t: float) -> np.ndarray:
        """Object rotation at time ``t``: ``R0`` turned about a fixed world axis."""
        return so3_exp(self.spin_axis * (self.spin_rate * float(t))) @ self.R0

    def pose(self, t: float) -> np.ndarray:
        """4x4 world pose of the object at ``t`` seconds."""
        return make_transform(self.rotation(t), self.position(float(t)))

    def poses(self, times: np.ndarray) -> np.ndarray:
        """4x4 world poses (n, 4, 4) at the ``n`` times ``times`` (s), in one call."""
        t = np.asarray(times, dtype=float).reshape(-1)
        T = np.zeros((len(t), 4, 4))
        T[:, 3, 3] = 1.0
        T[:, :3, :3] = so3_exp(self.spin_axis[None, :] * (self.spin_rate * t)[:, None]) @ self.R0
        T[:, :3, 3] = self.position(t)
        return T

    def velocity(self, t: float | np.ndarray, h: float = 1e-4) -> np.ndarray:
        """Linear velocity (m/s, world) by central differences of :meth:`position`."""
        t = np.asarray(t, dtype=float)
        return (self.position(t + h) - self.position(t - h)) / (2 * h)


def _upright_rotation(rng: np.random.Generator, tilt_deg: float = 20.0) -> np.ndarray:
    """A random yaw with a small random tilt: objects are carried roughly upright."""
    yaw = rng.uniform(-np.pi, np.pi)
    tilt_axis = np.array([math.cos(rng.uniform(0, 2 * np.pi)), math.sin(rng.uniform(0, 2 * np.pi)), 0.0])
    tilt = math.radians(tilt_deg) * rng.uniform(0.0, 1.0)
    return so3_exp(tilt_axis * tilt) @ so3_exp([0.0, 0.0, yaw])


VelocityLaw = Callable[[np.ndarray], np.ndarray]  # t (n,) s -> V (n, 3) m/s


def _blend_law(v0: np.ndarray, blends: list[tuple[float, float, np.ndarray]]) -> VelocityLaw:
    """``V(t) = v0 + sum_j dV_j s((t - t_j) / T_j)``, ``s`` the minimum-jerk ramp."""
    t_j = np.array([b[0] for b in blends]).reshape(-1)
    T_j = np.array([b[1] for b in blends]).reshape(-1)
    dv = np.array([b[2] for b in blends]).reshape(-1, 3)

    def law(t: np.ndarray) -> np.ndarray:
        return v0 + _min_jerk((t[:, None] - t_j) / T_j) @ dv

    return law


def _curved_law(sc: Scenario, rng: np.random.Generator, speed: float, heading: float) -> VelocityLaw:
    """Constant speed, curvature ``k (b + (1 - |b|) sin(w t + phi))`` (1/m)."""
    k = rng.uniform(*sc.curvature)
    w = 2 * np.pi / rng.uniform(*sc.turn_period)
    phi = rng.uniform(0.0, 2 * np.pi)
    b = rng.uniform(-0.3, 0.3)

    def law(t: np.ndarray) -> np.ndarray:
        theta = heading + speed * k * (b * t + (1 - abs(b)) * (math.cos(phi) - np.cos(w * t + phi)) / w)
        return speed * np.stack([np.cos(theta), np.sin(theta), np.zeros_like(t)], axis=-1)

    return law


def _speed_change_law(sc: Scenario, rng: np.random.Generator, speed: float, direction: np.ndarray,
                      horizon: float) -> VelocityLaw:
    """Straight line; every segment the speed goes to the other half of ``sc.speed``, or
    (with ``stop_probability``) to rest, from which the next change starts it again."""
    lo, hi = sc.speed
    mid = 0.5 * (lo + hi)
    t, v, blends = 0.0, speed, []
    while t < horizon:
        t += rng.uniform(*sc.segment_time)
        if v > 0 and rng.uniform() < sc.stop_probability:
            v_new = 0.0
        else:
            v_new = rng.uniform(mid, hi) if v < mid else rng.uniform(lo, mid)
        T = _blend_time(abs(v_new - v), sc.blend_acceleration, sc.blend_jerk)
        blends.append((t, T, (v_new - v) * direction))
        t, v = t + T, v_new
    return _blend_law(speed * direction, blends)


def _reversal_law(sc: Scenario, rng: np.random.Generator, speed: float, heading: float, start: np.ndarray,
                  horizon: float) -> VelocityLaw:
    """Constant speed; every segment the heading turns by an angle in ``turn_angle_deg``,
    to the side whose new heading points more toward the origin (the robot's start)."""
    t, theta, p, blends = 0.0, heading, start[:2].copy(), []
    V = speed * np.array([math.cos(theta), math.sin(theta), 0.0])
    v0 = V.copy()
    while t < horizon:
        hold = rng.uniform(*sc.segment_time)
        p, t = p + V[:2] * hold, t + hold
        turn = math.radians(rng.uniform(*sc.turn_angle_deg))
        theta = max((theta + turn, theta - turn), key=lambda h: -(p[0] * math.cos(h) + p[1] * math.sin(h)))
        V_new = speed * np.array([math.cos(theta), math.sin(theta), 0.0])
        dV = V_new - V
        T = _blend_time(float(np.linalg.norm(dV)), sc.blend_acceleration, sc.blend_jerk)
        blends.append((t, T, dV))
        p, t, V = p + (V[:2] + 0.5 * dV[:2]) * T, t + T, V_new
    return _blend_law(v0, blends)


def _tabulate(law: VelocityLaw, start: np.ndarray, horizon: float,
              dt: float = GRID_DT) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities of ``p(t) = start + int_0^t V`` on ``t = 0, dt, ..``
    covering ``horizon`` (Simpson's rule on each cell)."""
    n = int(math.ceil(horizon / dt)) + 1
    t = np.arange(n) * dt
    v = law(t)
    v_mid = law(t[:-1] + 0.5 * dt)
    steps = dt / 6.0 * (v[:-1] + 4.0 * v_mid + v[1:])
    p = start + np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    return p, v


def _standoff_brake(m: ObjectMotion, radius: float, horizon: float, deceleration: float) -> ObjectMotion:
    """``m`` with the stand-off brake if its path would enter the disc of ``radius``
    (m, horizontal, about the origin) before ``horizon`` (s); see the module docstring."""
    t = np.arange(0.0, horizon + GRID_DT / 2, GRID_DT)
    if np.hypot(*m.position(t)[:, :2].T).min() >= radius:
        return m
    p = m.nominal(t)
    keep = radius + 2.0 * float(m.wander_amp[0]) + 0.01  # 1 cm for the grid
    inside = np.flatnonzero(np.hypot(p[:, 0], p[:, 1]) < keep)
    k = max(int(inside[0]) - 1, 0)
    s_stop = float(t[k])
    v_max = float(np.linalg.norm(np.diff(p[: k + 2], axis=0), axis=1).max()) / GRID_DT if k > 0 else 0.0
    T = braking_time(v_max, deceleration)
    start = s_stop - T / 2
    if start < 0.0:  # too close to brake within the deceleration: the check rejects it
        start, T = 0.0, max(2.0 * s_stop, 1e-6)
    return dataclasses.replace(m, brake_start=start, brake_time=T)


def sample_motion(scenario: Scenario, rng: np.random.Generator) -> ObjectMotion:
    """Draw one object motion of ``scenario.setting`` (deterministic given ``rng``).

    The draws of the paper's settings and the handovers come in a fixed order (speed,
    start distance, height, the setting's geometry, spin axis, rotation, spin rate,
    wander); the DOMM+ settings draw their speed / heading schedule after those. Every
    setting but the handovers then gets the stand-off brake where its path needs it.
    """
    sc = scenario
    speed = rng.uniform(*sc.speed)
    dist = rng.uniform(*sc.start_distance)
    height = rng.uniform(*sc.height)
    spread = math.radians(sc.heading_spread_deg)
    meet, approach_time = None, 0.0
    if sc.setting in ("frontal", "curved", "reversal"):
        # Start ahead, within +-spread/2 of the robot's axis, heading back toward the robot.
        bearing = rng.uniform(-spread, spread) * 0.5
        start = np.array([dist * math.cos(bearing), dist * math.sin(bearing), height])
        heading = math.pi + bearing + rng.uniform(-spread, spread)
    elif sc.setting in ("lateral", "speed_change"):
        side = rng.choice([-1.0, 1.0])  # drawn always, so that a fixed side keeps the other draws
        side = {"left": 1.0, "right": -1.0}.get(sc.lateral_side, side)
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
        reach = rng.uniform(*sc.meet_distance)
        drop = rng.uniform(0.0, HANDOVER_DROP)
        meet = np.array([reach * math.cos(bearing), reach * math.sin(bearing), height - drop])
        approach_time = float(np.linalg.norm(meet - start) / speed)
    direction = np.array([math.cos(heading), math.sin(heading), 0.0])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    m = ObjectMotion(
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
        sway_ramp=sc.sway_ramp_time,
        retreat_ratio=sc.retreat_speed_ratio,
        retreat_distance=sc.retreat_distance,
    )
    if sc.setting.startswith("handover"):
        return m
    horizon = sc.duration + HORIZON_MARGIN
    law = None
    if sc.setting == "curved":
        law = _curved_law(sc, rng, speed, heading)
    elif sc.setting == "speed_change":
        law = _speed_change_law(sc, rng, speed, direction, horizon)
    elif sc.setting == "reversal":
        law = _reversal_law(sc, rng, speed, heading, start, horizon)
    if law is not None:
        table_p, table_v = _tabulate(law, start, horizon)
        m = dataclasses.replace(m, table_p=table_p, table_v=table_v)
    return _standoff_brake(m, sc.standoff_radius, horizon, sc.standoff_deceleration)


def check_motion(motion: ObjectMotion, duration: float, *, standoff_radius: float = 0.5,
                 min_height: float = MIN_HEIGHT, max_speed: float = MAX_OBJECT_SPEED, dt: float = GRID_DT) -> None:
    """Check ``motion`` over ``[0, duration]`` s, sampled every ``dt`` s.

    Raises ``ValueError`` naming the scenario field at fault when the object's centre goes
    below ``min_height`` (m; ``height`` if its nominal height is too low, else
    ``wander_vertical``), comes within ``standoff_radius`` (m, horizontal) of the robot's
    start position (``meet_distance`` for a handover, else ``start_distance``), or moves
    faster than ``max_speed`` (m/s; ``speed``).
    """
    t = np.arange(0.0, duration + dt / 2, dt)
    p = motion.position(t)
    z = p[:, 2]
    if z.min() < min_height:
        k = int(np.argmin(z))
        nominal_low = (z - motion.wander(t)[1]).min() < min_height
        raise ValueError(f"field {'height' if nominal_low else 'wander_vertical'!r}: the object's centre goes down "
                         f"to z = {z[k]:.3f} m at t = {t[k]:.2f} s, below the minimum {min_height} m")
    r = np.hypot(p[:, 0], p[:, 1])
    if r.min() < standoff_radius:
        k = int(np.argmin(r))
        name = "meet_distance" if motion.setting.startswith("handover") else "start_distance"
        raise ValueError(f"field {name!r}: the object comes within {r[k]:.3f} m of the robot's start position at "
                         f"t = {t[k]:.2f} s, inside the stand-off radius {standoff_radius} m")
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
    if len(v) and v.max() > max_speed:
        k = int(np.argmax(v))
        raise ValueError(f"field 'speed': the object moves at {v[k]:.2f} m/s at t = {t[k]:.2f} s, above "
                         f"{max_speed} m/s (the base drives at most 1.0 m/s)")


def check_scenario(scenario: Scenario, episodes: int = 50) -> None:
    """:func:`check_motion` on the paths ``sample_motion(scenario, default_rng(scenario.seed + i))``
    for ``i < episodes``, over the episode; ``ValueError`` names the scenario, the field
    and the seed."""
    for i in range(episodes):
        seed = scenario.seed + i
        m = sample_motion(scenario, np.random.default_rng(seed))
        try:
            check_motion(m, scenario.duration, standoff_radius=scenario.standoff_radius)
        except ValueError as exc:
            raise ValueError(f"scenario {scenario.name!r} (seed {seed}): {exc}") from None
