"""DOMM metrics, as the paper defines them, plus our stricter extras.

All are evaluated at the moment the agent first commands the close (an episode that
never closes fails every metric); :mod:`dynamoma.sim.evaluation` takes them and adds
HoldSR:

* GazeSR: the wrist camera observes the object: at least ``gaze_min_fraction`` (10 %)
  of its surface points are inside the view frustum (beyond the near plane), and the
  object is within ``gaze_range`` (0.5 m) of the camera.
* GraspSR: the tcp pose is within ``grasp_pos_tol`` (0.10 m) and ``grasp_rot_tol_deg``
  (10 deg) of at least one densely annotated grasp of the object (moved by the object's
  pose), a grasp and its 180-degree flip about the approach axis being the same grasp.
  Both tolerances must hold for the *same* annotated grasp.
* Strict GraspSR: the same with 0.03 m.

  Both are computed with :class:`dynamoma.perception.matching.GraspMatcher`.
* EStep: mean episode length over all trials (the step of the first close), an episode
  without GraspSR counted as the scenario's ``episode_steps`` (900 by default).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from dynamoma.kinematics.robot import CameraIntrinsics
from dynamoma.kinematics.rotations import invert_transform

__all__ = ["MetricConfig", "gaze_success", "effective_step", "success_rate"]


@dataclass(frozen=True)
class MetricConfig:
    """Thresholds of the DOMM metrics (m, degrees)."""

    gaze_range: float = 0.5
    gaze_min_fraction: float = 0.1
    grasp_pos_tol: float = 0.10
    grasp_rot_tol_deg: float = 10.0
    strict_pos_tol: float = 0.03


def gaze_success(
    T_world_camera: np.ndarray,
    points: np.ndarray,
    intrinsics: CameraIntrinsics,
    max_range: float = 0.5,
    min_fraction: float = 0.1,
) -> bool:
    """Whether the camera observes the object: at least ``min_fraction`` of its surface
    ``points`` (N x 3, world, m; a single point is allowed) are inside the view frustum
    beyond the near plane, and their centroid is within ``max_range`` m of the camera.

    ``T_world_camera`` is the OpenCV optical frame's pose (z forward, x right, y down).
    Occlusion is not modelled: the object is near the gripper, in front of everything else.
    """
    P = np.atleast_2d(np.asarray(points, float))
    Tc = invert_transform(np.asarray(T_world_camera, float))
    p = P @ Tc[:3, :3].T + Tc[:3, 3]
    if np.linalg.norm(p.mean(axis=0)) > max_range:
        return False
    x, y, z = p.T
    half_x = np.tan(np.radians(intrinsics.fovx_deg) / 2.0)
    half_y = np.tan(np.radians(intrinsics.fovy_deg) / 2.0)
    inside = (z > intrinsics.near) & (np.abs(x) <= z * half_x) & (np.abs(y) <= z * half_y)
    return bool(inside.mean() >= min_fraction)


def effective_step(steps: Iterable[int], successes: Iterable[bool], max_steps: int = 900) -> float:
    """EStep: mean episode length, a failed episode counted as ``max_steps``."""
    lengths = [s if ok else max_steps for s, ok in zip(steps, successes)]
    if not lengths:
        raise ValueError("EStep of no episodes")
    return float(np.mean(lengths))


def success_rate(flags: Sequence[bool]) -> float:
    """Percentage (0-100) of true flags."""
    if len(flags) == 0:
        raise ValueError("success rate of no episodes")
    return 100.0 * float(np.mean(np.asarray(flags, bool)))
