"""Moving tcp targets for tracking tests and the ``dynamoma bench-qp`` benchmark.

Each target is a function of time ``t`` (s) returning the target pose (4x4, world) and its
twist ``[v, w]`` (world axes), starting at the tcp pose ``T0`` of the robot's ready posture.
"""

from __future__ import annotations

import math

import numpy as np

from dynamoma.kinematics.rotations import rot_z

__all__ = ["line_target", "circle_target", "wandering_circle_target"]


def line_target(T0: np.ndarray, speed: float = 0.3, heading: float = math.radians(30.0)):
    """Straight line in the horizontal plane at ``speed`` (m/s), ``heading`` (rad) from
    world x, constant orientation."""
    d = np.array([math.cos(heading), math.sin(heading), 0.0])
    twist = np.concatenate([speed * d, np.zeros(3)])

    def f(t: float) -> tuple[np.ndarray, np.ndarray]:
        T = T0.copy()
        T[:3, 3] = T0[:3, 3] + speed * t * d
        return T, twist

    return f


def circle_target(T0: np.ndarray, speed: float = 0.3, radius: float = 1.0, turn_with_path: bool = True):
    """Horizontal circle of ``radius`` (m) at ``speed`` (m/s) through ``T0``, centred
    ``radius`` ahead of it (world +x), counter-clockwise seen from above. With
    ``turn_with_path`` the target yaws with the path (the robot must turn the base)."""
    w = speed / radius
    c = T0[:3, 3] + np.array([radius, 0.0, 0.0])

    def f(t: float) -> tuple[np.ndarray, np.ndarray]:
        phi = w * t
        # Start at the point nearest the robot (angle pi), moving towards -y.
        a = math.pi + phi
        p = c + radius * np.array([math.cos(a), math.sin(a), 0.0])
        v = speed * np.array([-math.sin(a), math.cos(a), 0.0])
        T = T0.copy()
        T[:3, 3] = p
        om = np.zeros(3)
        if turn_with_path:
            T[:3, :3] = rot_z(phi) @ T0[:3, :3]
            om[2] = w
        return T, np.concatenate([v, om])

    return f


def wandering_circle_target(T0: np.ndarray, seed: int):
    """A circle of random radius (0.8-1.2 m) ahead of ``T0`` at 0.3 m/s with a slow vertical
    wander, the tcp yawing with the path (the ``bench-qp`` task). Returns ``(f, params)``."""
    rng = np.random.default_rng(seed)
    radius = rng.uniform(0.8, 1.2)
    heading = rng.uniform(-0.5, 0.5)
    wander, wander_freq = rng.uniform(0.02, 0.06), rng.uniform(0.1, 0.3)
    speed = 0.3
    w = speed / radius
    centre = T0[:3, 3] + radius * np.array([math.cos(heading), math.sin(heading), 0.0])
    a0 = heading + math.pi

    def f(t: float):
        a = a0 + w * t
        p = centre + radius * np.array([math.cos(a), math.sin(a), 0.0])
        p[2] += wander * math.sin(2 * math.pi * wander_freq * t)
        v = speed * np.array([-math.sin(a), math.cos(a), 0.0])
        v[2] = wander * 2 * math.pi * wander_freq * math.cos(2 * math.pi * wander_freq * t)
        T = T0.copy()
        T[:3, 3] = p
        T[:3, :3] = rot_z(w * t) @ T0[:3, :3]
        return T, np.concatenate([v, [0.0, 0.0, w]])

    return f, {"radius_m": radius, "speed_mps": speed, "vertical_wander_m": wander}
