"""Scoring one DOMM episode from ground truth (the only place, with the oracle, that reads it).

* The paper's metrics (GazeSR, GraspSR, strict GraspSR, EStep) are taken at the moment the
  agent **first commands the close** (see :mod:`dynamoma.sim.metrics` for the thresholds).
* HoldSR, ours: the hand let go of the object on a stable grip (see
  :mod:`dynamoma.sim.world`), the object's centre then rose at least ``lift_height``
  (0.05 m) above its height at the release, and ``hold_time`` (1 s) after first reaching
  that height both fingers still touch it. All within the episode's step budget.

Outcomes, one per episode: ``held``; ``dropped`` (let go by the hand, then lost: no finger
touches it for ``drop_time`` s, it falls below ``floor_height`` m, or it is not between
the fingers at the hold check); ``not_lifted`` (gripped and let go, never lifted within the
budget); ``no_grip`` (the close was commanded, the hand never let go); ``no_close``.
The episode ends (``terminated``) on ``held`` or ``dropped``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dynamoma.kinematics.robot import RobotModel
from dynamoma.perception.matching import GraspMatcher
from dynamoma.sim.metrics import MetricConfig, gaze_success
from dynamoma.sim.world import World

__all__ = ["EpisodeResult", "HoldConfig", "EpisodeEvaluator", "OUTCOMES"]

OUTCOMES = ("held", "dropped", "not_lifted", "no_grip", "no_close")


@dataclass(frozen=True)
class HoldConfig:
    """HoldSR thresholds: ``lift_height`` (m), ``hold_time`` (s), ``drop_time`` (s),
    ``floor_height`` (m, object centre)."""

    lift_height: float = 0.05
    hold_time: float = 1.0
    drop_time: float = 0.2
    floor_height: float = 0.05


@dataclass
class EpisodeResult:
    """Metrics of one finished episode.

    ``steps``: control steps until the first close command (``episode_steps`` of the
    scenario when there was none); ``episode_steps``: steps actually run; ``closed``: the
    agent commanded a close; ``gaze`` / ``grasp`` / ``grasp_strict``: the paper's metrics at
    that moment; ``hold``: HoldSR; ``outcome``: one of :data:`OUTCOMES`; ``release_step``:
    the step at which the hand let go (``None`` if it never did); ``pos_error`` (m) /
    ``rot_error_deg``: tcp to the nearest annotated grasp at the close (NaN without one);
    ``timing_ms``: mean wall time per step by component; ``faults``: the episode's fault
    and safety events (:data:`dynamoma.sim.faults.FAULT_COUNTS`).
    """

    seed: int
    object: str
    setting: str
    steps: int
    closed: bool
    gaze: bool
    grasp: bool
    grasp_strict: bool
    hold: bool
    outcome: str
    episode_steps: int
    release_step: int | None
    pos_error: float
    rot_error_deg: float
    timing_ms: dict[str, float] = field(default_factory=dict)
    faults: dict[str, int] = field(default_factory=dict)


class EpisodeEvaluator:
    """Follows one episode from ground truth and says when it is decided."""

    def __init__(self, robot: RobotModel, metrics: MetricConfig, hold: HoldConfig = HoldConfig()) -> None:
        self.robot, self.metrics, self.hold_config = robot, metrics, hold

    def reset(self, matcher: GraspMatcher) -> None:
        self.matcher = matcher
        self.close_step: int | None = None
        self.at_close = dict(gaze=False, grasp=False, grasp_strict=False, pos_error=np.nan, rot_error_deg=np.nan)
        self.release_step: int | None = None
        self._z_release = np.nan
        self._lift_time: float | None = None
        self._last_touch = 0.0
        self.outcome: str | None = None

    def close_commanded(self, world: World, step: int) -> None:
        """Record the paper's metrics if this is the first close command (step ``step``)."""
        if self.close_step is not None:
            return
        cfg, robot = self.metrics, self.robot
        self.close_step = step
        q = world.q()
        T_tcp = robot.pose(robot.frames.tcp, q)
        T_cam = robot.pose(robot.frames.camera)
        T_obj = world.object_pose()
        m = self.matcher.match(T_tcp, T_obj)
        self.at_close = dict(
            gaze=gaze_success(T_cam, world.object_points(), robot.camera, cfg.gaze_range, cfg.gaze_min_fraction),
            grasp=bool(m.success),
            grasp_strict=bool(self.matcher.success(T_tcp, T_obj, pos_tol=cfg.strict_pos_tol)),
            pos_error=float(m.position_error),
            rot_error_deg=float(np.degrees(m.rotation_error)),
        )

    def update(self, world: World, step: int) -> bool:
        """After control step ``step``: whether the episode is decided (held or dropped)."""
        if world.held:
            return False
        h, t = self.hold_config, world.time
        z = world.object_center()[2]
        if self.release_step is None:
            self.release_step, self._z_release, self._last_touch = step, z, t
        touching = world.finger_contacts()
        if touching:
            self._last_touch = t
        if z < h.floor_height or t - self._last_touch >= h.drop_time:
            self.outcome = "dropped"
            return True
        if self._lift_time is None and z >= self._z_release + h.lift_height:
            self._lift_time = t
        if self._lift_time is not None and t - self._lift_time >= h.hold_time - 1e-9:
            self.outcome = "held" if touching == 2 else "dropped"
            return True
        return False

    def result(self, seed: int, object_name: str, setting: str, episode_steps: int, steps_run: int,
               timing_ms: dict[str, float], faults: dict[str, int] | None = None) -> EpisodeResult:
        """The :class:`EpisodeResult` once the episode has ended."""
        outcome = self.outcome
        if outcome is None:
            outcome = "no_close" if self.close_step is None else ("no_grip" if self.release_step is None else "not_lifted")
        closed = self.close_step is not None
        return EpisodeResult(
            seed=seed, object=object_name, setting=setting,
            steps=self.close_step if closed else episode_steps, closed=closed,
            hold=outcome == "held", outcome=outcome, episode_steps=steps_run, release_step=self.release_step,
            timing_ms=timing_ms, faults=dict(faults or {}), **self.at_close,
        )
