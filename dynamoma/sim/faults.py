"""Injected faults of a DOMM episode and the counts of what went wrong.

The faults are scenario fields (:class:`~dynamoma.sim.scenarios.Scenario`, all off by
default), each a window of episode time ``[start, end)`` in seconds:

* ``fault_blackout``: every wrist frame is lost (as ``frame_dropout`` loses one at random);
* ``fault_empty_grasps``: the detector's frames hold no grasp candidates (the object is
  still seen and its pose observed);
* ``fault_detector_error``: the grasp detector raises :class:`InjectedFault`;
* ``fault_solver_failure``: every QP solve fails (:class:`FaultySolver`), so the
  whole-body controller returns its hold command;
* ``fault_object_lost_at`` (s, 0 = never): from then on the object is never seen again.

Whatever the cause, the environment ends each step safely: an exception in the grasp
source (render + detector) makes that frame a lost one (:meth:`FaultLog.sensing_error`), a
failed solve is the controller's hold command, and a non-finite command is replaced by the
hold command (:func:`safe_command`). :class:`FaultLog` counts these events per episode;
the counts go into the episode's record (``EpisodeResult.faults``).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from dynamoma.sim.scenarios import Scenario

__all__ = ["FAULT_COUNTS", "FaultLog", "FaultySolver", "InjectedFault", "safe_command"]

#: The counters of :attr:`FaultLog.counts`, in record order.
FAULT_COUNTS = (
    "frames_dropped",  # wrist frames lost at random (frame_dropout)
    "blackout_frames",  # wrist frames lost in the blackout window
    "empty_grasp_frames",  # detector frames emptied of candidates
    "detector_errors",  # frames whose grasp source raised (injected or not)
    "object_lost_frames",  # frames in which the lost object would have been seen
    "solver_failures",  # control steps whose QP solves failed on purpose
    "hold_commands",  # steps the controller answered with its hold command (any cause)
    "nonfinite_commands",  # commands with NaN/inf replaced by the hold command
)


class InjectedFault(RuntimeError):
    """The exception a faulty component raises on purpose."""


def _inside(window: tuple[float, float], t: float) -> bool:
    start, end = window
    return start <= t < end


class FaultLog:
    """The scenario's fault windows, asked by time, and this episode's event counts."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.counts: dict[str, int] = dict.fromkeys(FAULT_COUNTS, 0)

    def reset(self) -> None:
        """Zero the counts (a new episode)."""
        self.counts = dict.fromkeys(FAULT_COUNTS, 0)

    def count(self, name: str) -> None:
        """One more event ``name`` (one of :data:`FAULT_COUNTS`)."""
        self.counts[name] += 1

    def blackout(self, t: float) -> bool:
        """Whether the wrist frame at time ``t`` (s) is lost to the blackout (counted)."""
        hit = _inside(self.scenario.fault_blackout, t)
        if hit:
            self.count("blackout_frames")
        return hit

    def empty_grasps(self, t: float) -> bool:
        """Whether the detector frame at ``t`` is emptied of its candidates (counted)."""
        hit = _inside(self.scenario.fault_empty_grasps, t)
        if hit:
            self.count("empty_grasp_frames")
        return hit

    def check_detector(self, t: float) -> None:
        """Raise :class:`InjectedFault` if the detector is to fail at ``t``."""
        if _inside(self.scenario.fault_detector_error, t):
            raise InjectedFault(f"injected detector error at t = {t:.2f} s")

    def sensing_error(self) -> None:
        """The grasp source raised: its frame counts as lost (counted)."""
        self.count("detector_errors")

    def object_lost(self, t: float) -> bool:
        """Whether the object has left the view for good by ``t``."""
        at = self.scenario.fault_object_lost_at
        return at > 0 and t >= at

    def solver_down(self, t: float) -> bool:
        """Whether the QP solves of the step at ``t`` are to fail (not counted: a step may
        solve more than once; :meth:`control_step` counts)."""
        return _inside(self.scenario.fault_solver_failure, t)

    def control_step(self, t: float, hold: bool) -> None:
        """Count the control step at ``t``: a failed-on-purpose solve, a hold command."""
        if self.solver_down(t):
            self.count("solver_failures")
        if hold:
            self.count("hold_commands")


class FaultySolver:
    """A QP solver that fails (no solution, ``status`` says why) while ``failing()`` is
    true and is ``inner`` otherwise; the controller then takes its documented failure
    path (relaxed limits, then the hold command). Everything else is ``inner``'s."""

    STATUS = "error: InjectedFault: injected solver failure"

    def __init__(self, inner, failing: Callable[[], bool]) -> None:
        self.inner, self.failing = inner, failing

    def solve(self, H, g, lb, ub, G=None, h=None):
        if self.failing():
            from dynamoma.control.solvers import QPResult

            self.inner.reset()  # as after a real failure: the next solve starts cold
            return QPResult(None, self.STATUS)
        return self.inner.solve(H, g, lb, ub, G, h)

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


def safe_command(u: np.ndarray, log: FaultLog) -> np.ndarray:
    """``u``, or the hold command (zeros) if any entry is not finite (counted)."""
    if np.isfinite(u).all():
        return u
    log.count("nonfinite_commands")
    return np.zeros_like(u)
