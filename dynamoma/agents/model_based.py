"""Controllers that need no learning: ``reactive``, ``lin``, ``kf`` and ``oracle``.

Each maps a DOMM observation to the whole-body controller's targets and a gripper command
(``act(obs) -> dict`` accepted by ``DommEnv.step``) in the same way, and owns the whole
grasp:

1. The object's current pose is *estimated* from the observations (:class:`ObjectTracker`:
   a least-squares constant-velocity fit over the last ``track_window`` s of sightings,
   which filters the pose noise and carries the estimate through frames in which the
   object is not seen, for at most ``memory`` s). Until the object has been seen the
   robot sweeps its view left and right of where it faces, ever wider (``search_rate``
   rad/s, ``search_period`` s, from ``search_start`` rad wide to the full width within
   ``search_grow`` s), the gripper pitched up by ``search_pitch`` rad so the camera sees
   high as well as low; once lost, it turns toward where it was last seen and sweeps
   about that bearing in the same way (``search_gain`` 1/s: how fast the heading follows
   the sweep), the gripper pitched toward the height where it was seen (at most
   ``search_pitch_max`` rad up or down). "Where it was last seen" is the last sighting's
   centre carried along its estimated velocity for at most ``search_extrapolate`` s (a
   moving object has moved on). An object lost within ``look_range`` m of the tcp (too
   close to the camera, or passed under it) is first looked at from ``look_distance`` m
   (approach axis and gaze on that point) for ``look_time`` s, before the sweep.
2. Until a grasp exists, approach the object: tcp target at a stand-off in front of it
   (approach axis horizontal, from the robot toward the object), camera gazing at it.
3. Once a grasp exists (the fused ``g_cur``, kept in the object's frame and moved with
   the estimate), predict the grasp's future trajectory (``reactive``: none, the
   trajectory is ``g_cur`` repeated; ``lin`` / ``kf``: from the history of ``g_cur``;
   ``oracle``: the true future, ``g_cur`` carried along the object's true motion), blend
   it into the anticipation-guided target ``g*`` (paper eqs. alpha, future weights,
   target), and track ``g*`` backed off along its approach axis by ``alpha`` times the
   stand-off, so the gripper arrives along its approach axis. Inside ``d_near`` the lead
   of ``g*`` over ``g_cur`` fades out with the distance, so the tcp meets the grasp itself
   moving with it (the prediction acts through the feed-forward velocity and the close
   rule): the close rule asks the tcp, moved by its velocity, to be on the grasp when the
   fingers meet it, which a tcp kept ahead of the grasp never is.
4. Close with the shared :class:`CloseRule`: from where the agent's own prediction puts
   the grasp when the fingers meet it, not from where it is now. Optionally
   (``backoff_after`` > 0; off by default), a tcp held off its target near the grasp (the
   gripper pressing on the object) backs off to the stand-off for ``reopen_time`` s and
   approaches again.
5. While the fingers close, keep tracking; once they have stopped, lift if they hold
   something (the opening stayed above ``empty_opening``), else reopen and try again; also
   reopen if the fingers close on nothing during the lift or the object is seen staying
   behind. The lift keeps the tcp's current orientation.

None of this imports MuJoCo: the same agents drive a real robot given the same observation.
"""

from __future__ import annotations

import importlib
import inspect
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from dynamoma.control.anticipation import AnticipationConfig, anticipation_target
from dynamoma.kinematics.rotations import (
    grasp_rotation_distance,
    invert_transform,
    make_transform,
    matrix_to_pose9,
    pose9_to_matrix,
    so3_exp,
)
from dynamoma.predict.baselines import KalmanFilterPredictor, LinearExtrapolation, fit_object_twist
from dynamoma.predict.interface import History

__all__ = ["CloseRule", "ObjectTracker", "GraspAgent", "NO_LOST_OBJECT_SEARCH", "agent_info", "make_agent", "AGENTS"]

#: s. The period over which a search step's yaw rate turns the tcp target (the DOMM
#: control period).
SEARCH_STEP = 0.02


class ObjectTracker:
    """Estimate of the object's current pose from its noisy, intermittent observations.

    Sightings (``obs["object_visible"]``) of the last ``window`` s are fitted with a
    constant twist (:func:`dynamoma.predict.baselines.fit_object_twist`): the estimate now
    is the fitted line's value (noise filtered, no lag for a constant velocity), carried on
    by the fitted velocity while the object is not seen, for at most ``memory`` s. The
    velocity is clipped to ``max_speed`` m/s so one outlier cannot throw it far.
    """

    def __init__(self, window: float = 0.5, memory: float = 1.5, max_speed: float = 1.5) -> None:
        self.window, self.memory, self.max_speed = window, memory, max_speed
        self.reset()

    def reset(self) -> None:
        self._seen: deque[tuple[float, np.ndarray]] = deque()
        self.velocity = np.zeros(3)

    def update(self, obs: dict) -> np.ndarray | None:
        """Feed this step's observation; the estimated pose now (4x4, world) or ``None``."""
        t = float(obs["time"][0])
        if bool(obs["object_visible"][0]):
            self._seen.append((t, np.asarray(obs["object_pose"], float)))
        # Keep the sightings of the last `window` s before the newest one.
        while self._seen and self._seen[0][0] < self._seen[-1][0] - self.window - 1e-9:
            self._seen.popleft()
        if not self._seen or t - self._seen[-1][0] > self.memory:
            self.velocity = np.zeros(3)
            return None
        trel = np.array([s[0] for s in self._seen]) - t
        poses = np.stack([s[1] for s in self._seen])
        fit = fit_object_twist(trel, poses, np.inf)
        if fit is None:
            self.velocity = np.zeros(3)
            return poses[-1]
        c_now, v, w = fit
        speed = np.linalg.norm(v)
        if speed > self.max_speed:
            v = v * (self.max_speed / speed)
            c_now = poses[-1, :3, 3] - v * trel[-1]
        self.velocity = v
        return make_transform(so3_exp(w * -trel[-1]) @ poses[-1, :3, :3], c_now)

    @property
    def last_seen(self) -> np.ndarray | None:
        """The newest sighting's pose (4x4) or ``None``."""
        return self._seen[-1][1] if self._seen else None


@dataclass
class CloseRule:
    """Command the close when, for ``hold_steps`` consecutive control steps, the tcp has
    settled on the agent's own target (within ``settle_tol`` m), and the grasp *as the
    agent predicts it*
    ``close_time`` s from now (when the fingers meet the object) is within ``pos_tol`` (m)
    and ``rot_tol_deg`` of where the tcp will be then (its pose now moved by its own
    measured velocity).

    ``close_time`` 0.15 s is the simulated gripper's (0.2 m/s) time to close from fully
    open onto a 5.5 cm object. No tolerance depends on speed: the speed enters through
    the prediction, so a predictor that knows where the grasp goes closes in time, and
    one that does not (reactive) closes on a grasp that has moved on by about speed x
    ``close_time``.
    """

    pos_tol: float = 0.02
    settle_tol: float = 0.02
    rot_tol_deg: float = 12.0
    close_time: float = 0.15
    hold_steps: int = 2

    def __post_init__(self) -> None:
        self._count = self._before = 0

    def reset(self) -> None:
        self._count = self._before = 0

    def update(self, T_tcp: np.ndarray, v_tcp: np.ndarray, target: np.ndarray, g_then: np.ndarray | None) -> bool:
        """Feed the tcp pose (4x4) and velocity (m/s, world) now, the agent's target now
        and the grasp ``close_time`` s ahead (4x4, world; ``None`` without a grasp); True
        when to close."""
        self._before = self._count
        if g_then is None:
            self._count = 0
            return False
        p = T_tcp[:3, 3]
        near = (
            np.linalg.norm(p - target[:3, 3]) <= self.settle_tol
            and np.linalg.norm(p + v_tcp * self.close_time - g_then[:3, 3]) <= self.pos_tol
            and float(grasp_rotation_distance(T_tcp[:3, :3], g_then[:3, :3])) <= np.radians(self.rot_tol_deg)
        )
        self._count = self._count + 1 if near else 0
        return self._count >= self.hold_steps

    def revise(self, T_tcp: np.ndarray, v_tcp: np.ndarray, target: np.ndarray, g_then: np.ndarray | None) -> bool:
        """Redo the last :meth:`update` with other inputs (a policy that moved the target
        and the grasp it believes in); the decision on them."""
        self._count = self._before
        return self.update(T_tcp, v_tcp, target, g_then)


def approach_pose(p_tcp: np.ndarray, p_object: np.ndarray, standoff: float) -> np.ndarray:
    """A tcp pose ``standoff`` m short of ``p_object`` on the horizontal line from the tcp,
    approach axis along that line, fingers closing horizontally."""
    d = np.asarray(p_object, float) - np.asarray(p_tcp, float)
    d[2] = 0.0
    n = np.linalg.norm(d)
    z = d / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])
    y = np.array([-z[1], z[0], 0.0])  # horizontal closing direction
    x = np.cross(y, z)
    return make_transform(np.stack([x, y, z], axis=1), np.asarray(p_object, float) - standoff * z)


def _interpolate(traj: np.ndarray, g_now: np.ndarray, dt: float, t: float) -> np.ndarray:
    """The 9-D pose ``t`` s ahead on ``[g_now, traj...]`` (spaced ``dt``), linear in the
    position and the 6-D rotation (re-orthonormalised by the caller's conversion)."""
    path = np.concatenate([np.asarray(g_now, float)[None], traj])
    s = min(t / dt, len(path) - 1.0)
    i = min(int(s), len(path) - 2)
    f = s - i
    return (1.0 - f) * path[i] + f * path[i + 1]


#: The lost-object search switched off (:class:`GraspAgent`): the agents of the benchmark's
#: tables before it was on by default (the "v7" records of docs/benchmark/README.md),
#: ``make_agent("kf", **NO_LOST_OBJECT_SEARCH)``.
NO_LOST_OBJECT_SEARCH = {"search_extrapolate": 0.0, "look_range": 0.0}


class GraspAgent:
    """The shared behaviour (module docstring); subclasses choose :meth:`future`.

    ``horizon`` future steps spaced ``dt`` seconds are predicted; ``standoff`` (m) is the
    approach distance behind the grasp when far; ``history`` is how many past ``g_cur``
    estimates predictors see. A grasp is kept in the object's frame and moved with the
    object's estimate, for ``memory`` s after the fusion last gave one. The camera gazes
    at the object until the tcp is within ``gaze_release`` m of the grasp. Within
    ``commit_distance`` m the agent commits to that grasp and ignores the fusion
    switching to another one, so the final alignment is not restarted; the commitment
    ends if the tcp falls back beyond twice that distance. After the close the fingers
    are given ``settle_time`` s to stop; an opening below ``empty_opening`` m means they
    closed on nothing: reopen for ``reopen_time`` s and try again. A held object is lifted
    by ``lift_height`` m, its target rising at most ``lift_speed`` m/s (0, the default: at
    once, the QP's speed limits alone setting the pace); if the opening falls below
    ``empty_opening`` during the lift, or, ``lift_check`` s into it, the object is seen
    more than ``lift_lost_distance`` m further below the tcp than at its first sighting in
    the lift (it stayed behind), it was not gripped: reopen.
    ``lead_fade``: the lead of the anticipation target fades out inside ``d_near`` (see the
    module docstring).
    ``search_extrapolate`` (s; 0: the last sighting as it was), ``look_range`` (m; 0:
    never), ``look_time`` (s), ``look_distance`` (m): the search for a lost object (module
    docstring, step 1); the defaults were measured on tuning seeds
    (``docs/benchmark/README.md``, "The lost-object search"), and
    :data:`NO_LOST_OBJECT_SEARCH` switches it off.
    ``backoff_after`` (s; 0: never): while approaching with the tcp within
    ``backoff_range`` m of the grasp, a tcp more than ``backoff_tol`` m from its own target
    for that long is blocked (pressing on the object, which the QP cannot push through):
    it backs off along the approach axis to the full stand-off for ``reopen_time`` s (the
    ``reopen`` phase), drops its commitment to the grasp and approaches again.
    """

    name = "base"
    #: Whether the agent may read the environment's ``info`` (ground truth). Only the
    #: oracle does; the benchmark, the example and the data collection hand every other
    #: agent ``info=None`` (:func:`agent_info`).
    privileged = False

    def __init__(
        self,
        horizon: int = 8,
        dt: float = 0.1,
        standoff: float = 0.12,
        history: int = 10,
        memory: float = 1.5,
        gaze_release: float = 0.25,
        commit_distance: float = 0.12,
        anticipation: AnticipationConfig = AnticipationConfig(),
        close_rule: CloseRule | None = None,
        settle_time: float = 0.12,
        empty_opening: float = 0.0015,
        reopen_time: float = 0.5,
        lift_height: float = 0.15,
        lift_speed: float = 0.0,
        lift_check: float = 0.6,
        lift_lost_distance: float = 0.05,
        search_rate: float = 1.0,
        search_period: float = 8.0,
        search_start: float = 0.15,
        search_grow: float = 6.0,
        search_pitch: float = 0.3,
        search_gain: float = 3.0,
        search_pitch_max: float = 0.6,
        velocity_filter: float = 0.1,
        lead_fade: bool = True,
        backoff_after: float = 0.0,
        backoff_tol: float = 0.03,
        backoff_range: float = 0.10,
        search_extrapolate: float = 2.0,
        look_range: float = 0.6,
        look_time: float = 2.0,
        look_distance: float = 0.35,
    ) -> None:
        self.horizon, self.dt, self.standoff, self.memory = horizon, dt, standoff, memory
        self.gaze_release, self.commit_distance = gaze_release, commit_distance
        self.anticipation = anticipation
        self.close_rule = close_rule or CloseRule()
        self.settle_time, self.empty_opening, self.reopen_time = settle_time, empty_opening, reopen_time
        self.lift_height, self.search_rate = lift_height, search_rate
        if isinstance(lift_speed, bool) or not isinstance(lift_speed, (int, float)) or not lift_speed >= 0 \
                or not np.isfinite(lift_speed):
            raise ValueError(f"lift_speed must be >= 0 (0: at once), got {lift_speed!r}")
        self.lift_speed = lift_speed
        self.lift_check, self.lift_lost_distance = lift_check, lift_lost_distance
        self.velocity_filter, self.search_period = velocity_filter, search_period
        self.search_start, self.search_grow, self.search_pitch = search_start, search_grow, search_pitch
        self.search_gain, self.search_pitch_max = search_gain, search_pitch_max
        full = search_rate * search_period / (2 * np.pi) if search_period > 0 else -1.0
        if not (search_period > 0 and search_grow > 0 and 0 <= search_start <= full and search_gain > 0
                and 0 <= search_pitch_max <= np.pi / 2):
            raise ValueError(
                f"search: need search_period > 0 (got {search_period}), search_grow > 0 (got {search_grow}), "
                f"0 <= search_start <= the full amplitude search_rate * search_period / 2 pi (got {search_start}), "
                f"search_gain > 0 (got {search_gain}) and 0 <= search_pitch_max <= pi / 2 (got {search_pitch_max})")
        self.lead_fade = lead_fade
        if not (backoff_after >= 0 and backoff_tol > 0 and backoff_range > 0):
            raise ValueError(f"backoff: need backoff_after >= 0 (got {backoff_after}), backoff_tol > 0 "
                             f"(got {backoff_tol}) and backoff_range > 0 (got {backoff_range})")
        self.backoff_after, self.backoff_tol, self.backoff_range = backoff_after, backoff_tol, backoff_range
        lost = {"search_extrapolate": search_extrapolate, "look_range": look_range, "look_time": look_time,
                "look_distance": look_distance}
        if not all(math.isfinite(v) and v >= 0 for v in lost.values()) or (look_range and not (look_time > 0
                                                                                             and look_distance > 0)):
            raise ValueError(f"lost-object search: need finite values >= 0, and look_time > 0 and look_distance > 0 "
                             f"when look_range > 0; got {lost}")
        self.search_extrapolate, self.look_range = search_extrapolate, look_range
        self.look_time, self.look_distance = look_time, look_distance
        self.tracker = ObjectTracker(memory=memory)
        self._history: deque[tuple[float, np.ndarray]] = deque(maxlen=history)
        GraspAgent.reset(self)  # subclasses set up their own state after this

    def reset(self) -> None:
        self._history.clear()
        self.close_rule.reset()
        self.tracker.reset()
        self._grasp_obj: tuple[float, np.ndarray] | None = None  # (time, grasp in object frame)
        self._committed = False
        self._tcp_prev: tuple[float, np.ndarray] | None = None
        self.tcp_velocity = np.zeros(3)
        self.phase = "approach"  # approach | closing | lift | reopen
        self._phase_since = 0.0
        self._blocked_since: float | None = None  # when the tcp was first seen held off its target
        self._backing_off = False  # a reopen phase that backs off from a blocked approach
        self.backoffs = 0
        self._openings: deque[float] = deque(maxlen=4)
        self._lift_target: np.ndarray | None = None
        self._lift_drop: float | None = None  # tcp height above the object origin, first seen in the lift
        self._hold_target: np.ndarray | None = None
        self.last_target: np.ndarray | None = None
        self.last_alpha = 1.0
        # What the last act() knew (the policy's inputs, see dynamoma.policy.features).
        self.last_mode = "search"  # search | approach | closing | lift | reopen
        self.last_g_cur: np.ndarray | None = None
        self.last_g_star: np.ndarray | None = None
        self.last_trajectory: np.ndarray | None = None
        self.last_rule_close = False
        # The close rule's inputs in the last act() (tcp, its velocity, target, grasp then;
        # None when it did not run), for a policy that revises the decision.
        self.last_rule_inputs: tuple | None = None
        self._lost_since: float | None = None  # when the search for a lost object began
        self._sighting: tuple[float, np.ndarray, np.ndarray] | None = None  # (time, centre, velocity) last seen
        self._prev_mode = "search"  # last_mode of the step before
        self.last_object: np.ndarray | None = None  # the tracker's estimate (4x4, world)

    # ------------------------------------------------------------------ estimates
    def current_grasp(self, obs: dict, T_obj: np.ndarray) -> np.ndarray | None:
        """The grasp to go for now (9-D, world), on the object's estimate ``T_obj``: the
        committed one, the fused ``g_cur``, or the remembered one; ``None`` if none."""
        t = float(obs["time"][0])
        p_tcp = obs["tcp_pose"][:3, 3]
        if self._committed:
            g = matrix_to_pose9(T_obj @ self._grasp_obj[1])
            if np.linalg.norm(g[:3] - p_tcp) <= 2.0 * self.commit_distance:
                return g
            self._committed = False
        if bool(obs["g_cur_valid"][0]):
            # The fusion expresses g_cur on the last observed pose: keep it in that frame.
            g_obj = invert_transform(np.asarray(obs["object_pose"], float)) @ pose9_to_matrix(obs["g_cur"])
            self._grasp_obj = (t, g_obj)
            g = matrix_to_pose9(T_obj @ g_obj)
            self._committed = np.linalg.norm(g[:3] - p_tcp) <= self.commit_distance
            return g
        if self._grasp_obj is not None and t - self._grasp_obj[0] <= self.memory:
            return matrix_to_pose9(T_obj @ self._grasp_obj[1])
        return None

    def future(self, obs: dict, info: dict | None) -> np.ndarray:
        """Predicted grasp trajectory, ``horizon`` x 9 (world). Default: hold ``g_cur``."""
        return np.repeat(self._history[-1][1][None], self.horizon, axis=0)

    # ------------------------------------------------------------------ acting
    def act(self, obs: dict, info: dict | None = None) -> dict:
        """Targets and gripper command for this step (a dict accepted by ``DommEnv.step``)."""
        t = float(obs["time"][0])
        T_tcp = np.asarray(obs["tcp_pose"], float)
        if self._tcp_prev is not None and t > self._tcp_prev[0]:
            # Low-passed (time constant velocity_filter s): the servoed tcp jitters by mm.
            h = t - self._tcp_prev[0]
            v = (T_tcp[:3, 3] - self._tcp_prev[1]) / h
            self.tcp_velocity += (v - self.tcp_velocity) * min(1.0, h / self.velocity_filter)
        self._tcp_prev = (t, T_tcp[:3, 3].copy())
        self._openings.append(float(obs["q"][-1]))
        T_obj = self.last_object = self.tracker.update(obs)
        if self.search_extrapolate and bool(obs["object_visible"][0]):  # only the extrapolation reads it
            self._sighting = (t, np.asarray(obs["object_position"], float).copy(), self.tracker.velocity.copy())
        self.last_g_cur = self.last_g_star = self.last_trajectory = None
        self.last_rule_close, self.last_rule_inputs = False, None
        self._prev_mode, self.last_mode = self.last_mode, self.phase
        if self.phase in ("closing", "lift"):
            return self._after_close(obs, info, T_obj, t)
        if self.phase == "reopen" and t - self._phase_since >= self.reopen_time:
            self._set_phase("approach", t)
        self.last_mode = self.phase
        if T_obj is None:
            self.last_mode = "search"
            self._blocked_since = None
            return self._search(obs)
        g_cur = self.current_grasp(obs, T_obj)
        self.last_g_cur = g_cur
        # The observed centre, moved with the estimate.
        T_seen = np.asarray(obs["object_pose"], float)
        p_center = T_obj[:3, :3] @ (T_seen[:3, :3].T @ (obs["object_position"] - T_seen[:3, 3])) + T_obj[:3, 3]
        if g_cur is None:
            self._history.clear()
            self.close_rule.reset()
            self._blocked_since = None
            self.last_alpha = 1.0
            target = approach_pose(T_tcp[:3, 3], p_center, self.standoff)
            self.last_target = target
            return {"tcp_target": target, "gaze_point": p_center, "close": False}
        target, twist, traj, alpha = self._track(obs, info, g_cur, T_tcp, t)
        close = False
        if self.phase == "approach":
            # Where the grasp will be, and where the tcp will be, when the fingers meet it.
            tc = self.close_rule.close_time
            g_then = _interpolate(traj, g_cur, self.dt, tc)
            self.last_rule_inputs = (T_tcp, self.tcp_velocity.copy(), target, pose9_to_matrix(g_then))
            close = self.last_rule_close = self.close_rule.update(*self.last_rule_inputs)
            if close:
                self._set_phase("closing", t)
            elif self._blocked(T_tcp[:3, 3], g_cur, target, t):
                self._set_phase("reopen", t)
                self._backing_off, self._committed = True, False
                self.backoffs += 1
        # Near the grasp the gripper itself keeps the object in view; the gaze task would
        # only fight the final alignment.
        gaze = None if np.linalg.norm(T_tcp[:3, 3] - g_cur[:3]) < self.gaze_release else p_center
        return {"tcp_target": target, "tcp_twist": twist, "gaze_point": gaze, "close": close}

    def _track(self, obs, info, g_cur, T_tcp, t):
        """Anticipation-guided target for grasp ``g_cur``: (target 4x4, twist, trajectory, alpha)."""
        if self._history and t <= self._history[-1][0]:
            self._history.pop()
        self._history.append((t, g_cur))
        traj = self.future(obs, info)
        g_star, alpha = anticipation_target(T_tcp[:3, 3], g_cur, traj, self.anticipation)
        if self.lead_fade:
            # Inside d_near the lead of g* (about 0.15 s of the grasp's motion) fades out
            # with the distance: the tcp meets the grasp itself, moving with it, so that
            # the fingers close on it rather than on where it will be.
            d = float(np.linalg.norm(T_tcp[:3, 3] - g_cur[:3]))
            s = float(np.clip(d / self.anticipation.d_near, 0.0, 1.0)) if self.anticipation.d_near > 0 else 1.0
            g_star = g_cur + s * (g_star - g_cur)
        self.last_g_star, self.last_trajectory = g_star, traj
        T_star = pose9_to_matrix(g_star)
        # Feed-forward: the grasp's velocity, from the first predicted step.
        twist = np.zeros(6)
        twist[:3] = (1.0 - alpha) * (traj[0, :3] - g_cur[:3]) / self.dt
        target = T_star.copy()
        target[:3, 3] -= (1.0 if self._backing_off else alpha) * self.standoff * T_star[:3, 2]
        self.last_target, self.last_alpha = target, alpha
        return target, twist, traj, alpha

    def _after_close(self, obs, info, T_obj, t) -> dict:
        """Closing (keep tracking the grasp), then lift what is held or reopen."""
        T_tcp = np.asarray(obs["tcp_pose"], float)
        if self.phase == "closing":
            g = self.current_grasp(obs, T_obj) if T_obj is not None else None
            if g is not None:
                # The fingers are meeting the grasp now: track it, not the lead target,
                # with the predicted grasp velocity as feed-forward.
                _, twist, traj, _ = self._track(obs, info, g, T_tcp, t)
                twist = np.zeros(6)
                twist[:3] = (traj[0, :3] - g[:3]) / self.dt
                target = self._hold_target = pose9_to_matrix(g)
            else:
                target, twist = (self._hold_target if self._hold_target is not None else T_tcp), None
            settled = len(self._openings) >= 3 and max(self._openings) - min(self._openings) < 5e-4
            if t - self._phase_since >= self.settle_time and settled:
                if self._openings[-1] < self.empty_opening:
                    self._set_phase("reopen", t)
                    return {"tcp_target": target, "tcp_twist": twist, "close": False}
                self._set_phase("lift", t)
                self._lift_target = T_tcp.copy()
                self._lift_target[2, 3] += self.lift_height
                self._lift_drop = None
            return {"tcp_target": target, "tcp_twist": twist, "close": True}
        # Lift: straight up from where the grip was made, base stopped. Fingers that
        # close on nothing, or an object seen staying behind, mean no grip: reopen and
        # try again.
        if self._openings[-1] < self.empty_opening:
            self._set_phase("reopen", t)
            return {"tcp_target": T_tcp, "base_command": np.zeros(2), "close": False}
        if T_obj is not None and bool(obs["object_visible"][0]):
            # A gripped object rises with the hand, however large it is (its origin may be
            # far from the grasp): compare its height below the tcp with the first one
            # seen during the lift.
            drop = T_tcp[2, 3] - T_obj[2, 3]
            if self._lift_drop is None:
                self._lift_drop = drop
            elif t - self._phase_since >= self.lift_check and drop - self._lift_drop > self.lift_lost_distance:
                self._set_phase("reopen", t)
                return {"tcp_target": T_tcp, "base_command": np.zeros(2), "close": False}
        # Up from where the grip was made, in the tcp's current orientation: a wrist at its
        # limit may tilt the held object rather than stop the lift.
        target = self._lift_target.copy()
        target[:3, :3] = T_tcp[:3, :3]
        if self.lift_speed > 0:
            # A ramp rather than a step: a fast start and a sudden stop shake the object
            # in the fingers (accelerations of a few g at the QP's speed limits).
            target[2, 3] -= max(0.0, self.lift_height - self.lift_speed * (t - self._phase_since))
        return {"tcp_target": target, "base_command": np.zeros(2), "close": True}

    def _search(self, obs: dict) -> dict:
        """No estimate of the object: sweep the view about the start heading (it has never
        been seen) or about the bearing where it was last seen; the tcp keeps its place
        relative to the base, its approach axis ahead and pitched up by ``search_pitch``."""
        self._history.clear()
        self.close_rule.reset()
        last = self.tracker.last_seen
        q = np.asarray(obs["q"], float)
        t = float(obs["time"][0])
        if last is None:
            # Never seen: look first where the robot faces, where a small object comes
            # into view late.
            omega = self._sweep(t)[1]
            pitch = self.search_pitch
        else:
            # Lost: turn toward where it was last seen and sweep about that bearing, ever
            # wider (it has moved on since: staring at the spot does not find it again).
            if self._lost_since is None or self._prev_mode != "search":
                self._lost_since = t  # a new search: the sweep starts narrow again
            p_last = self._where_lost(last, t)
            p_tcp = np.asarray(obs["tcp_pose"], float)[:3, 3]
            if (self.look_range and t - self._lost_since < self.look_time
                    and np.linalg.norm(p_last - p_tcp) < self.look_range):
                # Lost close by: look at where it went, from look_distance away.
                target = self.last_target = approach_pose(p_tcp, p_last, self.look_distance)
                return {"tcp_target": target, "gaze_point": p_last, "close": False}
            c, s = np.cos(q[2]), np.sin(q[2])
            d = p_last - np.r_[q[:2], 0.0]
            bearing = np.arctan2(-s * d[0] + c * d[1], c * d[0] + s * d[1])
            theta, dtheta = self._sweep(t - self._lost_since)
            err = (bearing + theta + np.pi) % (2.0 * np.pi) - np.pi
            omega = float(np.clip(self.search_gain * err + dtheta, -self.search_rate, self.search_rate))
            # Look toward the height where it was seen: a tcp left high by the approach,
            # pitched up, looks over an object below it.
            dz, dxy = p_last[2] - p_tcp[2], float(np.hypot(*(p_last[:2] - p_tcp[:2])))
            pitch = float(np.clip(np.arctan2(dz, max(dxy, 0.3)), -self.search_pitch_max, self.search_pitch_max))
        # The tcp turned with the base by this step's yaw (omega over one control period),
        # its approach axis ahead, pitched up by search_pitch, fingers closing
        # horizontally: the wrist camera (above the gripper, tilted toward its axis) then
        # sees objects carried above the gripper's height as well as below it.
        Rz = make_transform(so3_exp([0.0, 0.0, omega * SEARCH_STEP]), np.zeros(3))
        base = make_transform(so3_exp([0.0, 0.0, q[2]]), np.r_[q[:2], 0.0])
        target = base @ Rz @ invert_transform(base) @ np.asarray(obs["tcp_pose"], float)
        c, s = np.cos(q[2] + omega * SEARCH_STEP), np.sin(q[2] + omega * SEARCH_STEP)
        cp, sp = np.cos(pitch), np.sin(pitch)
        z = np.array([c * cp, s * cp, sp])
        y = np.array([-s, c, 0.0])
        target[:3, :3] = np.stack([np.cross(y, z), y, z], axis=1)
        self.last_target = target
        return {"tcp_target": target, "base_command": np.array([0.0, omega]), "close": False}

    def _where_lost(self, last: np.ndarray, t: float) -> np.ndarray:
        """Where a lost object is looked for (m, world): the last sighting's centre carried
        along its estimated velocity for at most ``search_extrapolate`` s, or (without
        extrapolation) the origin of its last seen pose ``last``."""
        if not self.search_extrapolate or self._sighting is None:
            return last[:3, 3]
        t_seen, centre, velocity = self._sighting
        return centre + velocity * min(t - t_seen, self.search_extrapolate)

    def _sweep(self, tau: float) -> tuple[float, float]:
        """Yaw offset (rad) of the search sweep ``tau`` s into a search, and its rate
        (rad/s): a cycle every ``search_period`` s, the amplitude growing from
        ``search_start`` rad to ``search_rate * search_period / 2 pi`` within
        ``search_grow`` s."""
        w = 2.0 * np.pi / self.search_period
        a_max = self.search_rate / w
        a = min(a_max, self.search_start + (a_max - self.search_start) * tau / self.search_grow)
        da = (a_max - self.search_start) / self.search_grow if a < a_max else 0.0
        return float(a * np.sin(w * tau)), float(a * w * np.cos(w * tau) + da * np.sin(w * tau))

    def override_close(self, close: bool, t: float) -> None:
        """Make the close decision of the last :meth:`act` ``close`` (a policy overriding
        the close rule): start closing now, or cancel a close the rule just began."""
        if close and self.phase in ("approach", "reopen"):
            self._set_phase("closing", t)
        elif not close and self.phase == "closing" and self._phase_since == t:
            self._set_phase("approach", t)

    def _blocked(self, p_tcp: np.ndarray, g_cur: np.ndarray, target: np.ndarray, t: float) -> bool:
        """Whether the approach is blocked (``backoff_after``): the tcp near the grasp and
        held off its target for ``backoff_after`` s."""
        if not self.backoff_after:
            return False
        if (np.linalg.norm(p_tcp - g_cur[:3]) < self.backoff_range
                and np.linalg.norm(p_tcp - target[:3, 3]) > self.backoff_tol):
            if self._blocked_since is None:
                self._blocked_since = t
            return t - self._blocked_since >= self.backoff_after
        self._blocked_since = None
        return False

    def _set_phase(self, phase: str, t: float) -> None:
        self.phase, self._phase_since = phase, t
        self._blocked_since = None
        if phase != "reopen":
            self._backing_off = False
        if phase != "closing":
            self.close_rule.reset()

    def _history_obj(self) -> History:
        times = np.array([h[0] for h in self._history])
        return History(times=times, grasps=np.stack([h[1] for h in self._history]))


class ReactiveAgent(GraspAgent):
    """Track the current fused grasp (ReachMM/GAMMA's reactive behaviour, without RL)."""

    name = "reactive"


class _PredictorAgent(GraspAgent):
    predictor_cls: type = LinearExtrapolation

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.predictor = self.predictor_cls(horizon=self.horizon, dt=self.dt)

    def future(self, obs: dict, info: dict | None) -> np.ndarray:
        return self.predictor.predict(self._history_obj()).best


class LinAgent(_PredictorAgent):
    """Linear extrapolation of the ``g_cur`` history."""

    name = "lin"
    predictor_cls = LinearExtrapolation


class KFAgent(_PredictorAgent):
    """Constant-velocity Kalman filter on the ``g_cur`` history (R^3 x SO(3))."""

    name = "kf"
    predictor_cls = KalmanFilterPredictor


class OracleAgent(GraspAgent):
    """Privileged upper bound: ``g_cur`` carried along the object's *true* future motion
    (needs ``info["motion"]``, ``info["true_object_pose"]`` and ``info["time"]``)."""

    name = "oracle"
    privileged = True

    def future(self, obs: dict, info: dict | None) -> np.ndarray:
        if info is None or "motion" not in info:
            raise ValueError("the oracle needs the environment's info (true motion)")
        motion, t = info["motion"], float(info["time"])
        T_now = info["true_object_pose"]
        # Mesh-frame pose = motion (centre frame) pose @ fixed offset.
        offset = invert_transform(motion.pose(t)) @ T_now
        g_obj = invert_transform(T_now) @ pose9_to_matrix(self._history[-1][1])
        futures = [motion.pose(t + self.dt * j) @ offset @ g_obj for j in range(1, self.horizon + 1)]
        return matrix_to_pose9(np.stack(futures))


AGENTS: dict[str, type[GraspAgent]] = {
    cls.name: cls for cls in (ReactiveAgent, LinAgent, KFAgent, OracleAgent)
}


def make_agent(name: str, **kwargs) -> Any:
    """An agent by name (a key of :data:`AGENTS`: ``reactive``, ``lin``, ``kf``, ``oracle``,
    the learned ones). ``NAME@CHECKPOINT`` builds agent ``NAME`` with its weights from the
    file ``CHECKPOINT`` (a predictor for ``dynamoma``, a policy for ``dynamoma-rl``...), so
    that a benchmark can compare checkpoints of one agent under their own names.

    ``MODULE:ATTR`` (e.g. ``my_lab.agents:MyAgent``) is a user's agent: ``ATTR`` of the
    importable module ``MODULE``, called with ``kwargs``, must return an object with
    ``reset()`` and ``act(obs, info) -> action`` (:mod:`dynamoma.sim.env`'s action). It is
    handed ``info=None`` unless it sets ``privileged = True`` (then it is a ceiling, like
    the oracle, and should be reported as one). Raises ``ValueError`` for an unknown name,
    a module or attribute that cannot be found, and an object without those methods."""
    if ":" in name and "@" not in name:
        return _plugin_agent(name, kwargs)
    base, sep, checkpoint = name.partition("@")
    cls = AGENTS.get(base)
    if cls is None:
        raise ValueError(f"unknown controller {base!r}; known: {sorted(AGENTS)}, or MODULE:ATTR for your own")
    if not sep:
        return cls(**kwargs)
    if not checkpoint:
        raise ValueError(f"controller {name!r}: no checkpoint file after '@'")
    if "checkpoint" not in inspect.signature(cls).parameters:
        raise ValueError(f"controller {base!r} has no weights to load ({name!r})")
    return cls(checkpoint=checkpoint, **kwargs)


def _plugin_agent(spec: str, kwargs: dict):
    """The agent ``MODULE:ATTR`` (see :func:`make_agent`)."""
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise ValueError(f"controller {spec!r}: write MODULE:ATTR, e.g. my_lab.agents:MyAgent")
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise ValueError(f"controller {spec!r}: cannot import {module!r} ({exc})") from exc
    factory = getattr(mod, attr, None)
    if not callable(factory):
        raise ValueError(f"controller {spec!r}: {module!r} has no callable {attr!r}")
    agent = factory(**kwargs)
    missing = [f"{m}()" for m in ("reset", "act") if not callable(getattr(agent, m, None))]
    if missing:
        raise ValueError(f"controller {spec!r} built a {type(agent).__name__} without {' and '.join(missing)}")
    return agent


def agent_info(agent, info: dict | None) -> dict | None:
    """What ``agent`` may see of the environment's ``info``: all of it for a privileged
    agent (the oracle), nothing (``None``) for every other."""
    return info if getattr(agent, "privileged", False) else None
