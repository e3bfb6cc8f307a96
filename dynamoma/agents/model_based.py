"""Controllers that need no learning: ``reactive``, ``lin``, ``kf`` and ``oracle``.

Each maps a DOMM observation to the whole-body controller's targets (``act(obs) ->
Action``) in the same way:

1. Until a fused grasp ``g_cur`` exists, approach the observed object: tcp target at a
   stand-off in front of it (approach axis horizontal, from the robot toward the object),
   camera gazing at it.
2. Once ``g_cur`` exists, predict the grasp's future trajectory (``reactive``: none, the
   trajectory is ``g_cur`` repeated; ``lin`` / ``kf``: from the history of ``g_cur``;
   ``oracle``: the true future, ``g_cur`` carried along the object's true motion), blend
   it into the anticipation-guided target ``g*`` (paper eqs. alpha, future weights,
   target), and track ``g*`` backed off along its approach axis by ``alpha`` times the
   stand-off, so the gripper arrives along its approach axis.
3. Trigger the grasp with the shared :class:`TriggerRule`.

None of this imports MuJoCo: the same agents drive a real robot given the same observation.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from dynamoma.control.anticipation import AnticipationConfig, anticipation_target
from dynamoma.kinematics.rotations import (
    grasp_rotation_distance,
    invert_transform,
    make_transform,
    matrix_to_pose9,
    pose9_to_matrix,
)
from dynamoma.predict.baselines import KalmanFilterPredictor, LinearExtrapolation
from dynamoma.predict.interface import History

__all__ = ["TriggerRule", "GraspAgent", "make_agent", "AGENTS"]


@dataclass
class TriggerRule:
    """Grasp when, for ``hold_steps`` consecutive control steps, the tcp is within
    ``pos_tol`` (m) and ``rot_tol_deg`` of the current fused grasp ``g_cur`` *and* has
    settled on the agent's own target (within ``settle_tol`` m of it).

    With anticipation the target leads ``g_cur`` (it is where the grasp is going: about
    0.16 s ahead at alpha = 0, i.e. up to 6.3 cm at 0.4 m/s), so ``pos_tol`` is looser than
    ``settle_tol``; for a reactive agent the two conditions coincide."""

    pos_tol: float = 0.08
    rot_tol_deg: float = 8.0
    settle_tol: float = 0.015
    hold_steps: int = 3

    def __post_init__(self) -> None:
        self._count = 0

    def reset(self) -> None:
        self._count = 0

    def update(self, T_tcp: np.ndarray, T_grasp: np.ndarray | None, T_target: np.ndarray | None = None) -> bool:
        """Feed this step's tcp, ``g_cur`` and target poses (4x4; ``None`` if no grasp);
        returns True when the grasp should be triggered."""
        if T_grasp is None:
            self._count = 0
            return False
        near = np.linalg.norm(T_tcp[:3, 3] - T_grasp[:3, 3]) <= self.pos_tol and float(
            grasp_rotation_distance(T_tcp[:3, :3], T_grasp[:3, :3])
        ) <= np.radians(self.rot_tol_deg)
        T_target = T_grasp if T_target is None else T_target
        settled = np.linalg.norm(T_tcp[:3, 3] - T_target[:3, 3]) <= self.settle_tol
        self._count = self._count + 1 if (near and settled) else 0
        return self._count >= self.hold_steps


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


class GraspAgent:
    """The shared behaviour (module docstring); subclasses choose :meth:`future`.

    ``horizon`` future steps spaced ``dt`` seconds are predicted; ``standoff`` (m) is the
    approach distance behind the grasp when far; ``history`` is how many past ``g_cur``
    observations predictors see. When ``g_cur`` disappears (the object is too close to
    the camera to be seen, or occluded by the gripper), the last one is kept in the
    object's frame and carried along the observed object pose for ``memory`` seconds.
    The camera gazes at the object until the tcp is within ``gaze_release`` m of ``g_cur``.
    Within ``commit_distance`` m of ``g_cur`` the agent commits to that grasp (kept in the
    object frame) and ignores the fusion switching to another one, so the final alignment
    is not restarted; the commitment ends if the tcp falls back beyond twice that distance.
    """

    name = "base"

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
        trigger: TriggerRule | None = None,
    ) -> None:
        self.horizon, self.dt, self.standoff, self.memory = horizon, dt, standoff, memory
        self.gaze_release, self.commit_distance = gaze_release, commit_distance
        self.anticipation = anticipation
        self.trigger = trigger or TriggerRule()
        self._history: deque[tuple[float, np.ndarray]] = deque(maxlen=history)
        self._remembered: tuple[float, np.ndarray] | None = None  # (time, grasp in object frame)
        self._committed = False
        self.last_target: np.ndarray | None = None
        self.last_alpha = 1.0

    def reset(self) -> None:
        self._history.clear()
        self.trigger.reset()
        self._remembered = None
        self._committed = False
        self.last_target = None
        self.last_alpha = 1.0

    def current_grasp(self, obs: dict) -> np.ndarray | None:
        """``g_cur`` (9-D, world): the fused one, the committed one, or the remembered one
        (see the class docstring); ``None`` if there is none."""
        t = float(obs["time"][0])
        T_obj = obs["object_pose"]
        p_tcp = obs["tcp_pose"][:3, 3]
        if self._committed:
            g = matrix_to_pose9(T_obj @ self._remembered[1])
            if np.linalg.norm(g[:3] - p_tcp) <= 2.0 * self.commit_distance:
                return g
            self._committed = False
        if bool(obs["g_cur_valid"][0]):
            g = np.asarray(obs["g_cur"], float)
            self._remembered = (t, invert_transform(T_obj) @ pose9_to_matrix(g))
            self._committed = np.linalg.norm(g[:3] - p_tcp) <= self.commit_distance
            return g
        if self._remembered is not None and t - self._remembered[0] <= self.memory:
            return matrix_to_pose9(T_obj @ self._remembered[1])
        return None

    def future(self, obs: dict, info: dict | None) -> np.ndarray:
        """Predicted grasp trajectory, ``horizon`` x 9 (world). Default: hold ``g_cur``."""
        return np.repeat(self._history[-1][1][None], self.horizon, axis=0)

    def act(self, obs: dict, info: dict | None = None) -> dict:
        """Targets for this step (a dict accepted by ``DommEnv.step``)."""
        T_tcp = obs["tcp_pose"]
        p_obj_center = obs["object_position"]
        gaze = p_obj_center
        g_cur = self.current_grasp(obs)
        if g_cur is None:
            self._history.clear()
            self.trigger.reset()
            self.last_alpha = 1.0
            target = approach_pose(T_tcp[:3, 3], p_obj_center, self.standoff)
            self.last_target = target
            return {"tcp_target": target, "gaze_point": gaze, "grasp": False}
        t = float(obs["time"][0])
        if self._history and t <= self._history[-1][0]:
            self._history.pop()
        self._history.append((t, g_cur))
        traj = self.future(obs, info)
        g_star, alpha = anticipation_target(T_tcp[:3, 3], g_cur, traj, self.anticipation)
        T_star = pose9_to_matrix(g_star)
        # Feed-forward: the target's velocity, from the first predicted step.
        twist = np.zeros(6)
        twist[:3] = (1.0 - alpha) * (traj[0, :3] - g_cur[:3]) / self.dt
        target = T_star.copy()
        target[:3, 3] -= alpha * self.standoff * T_star[:3, 2]
        self.last_target, self.last_alpha = target, alpha
        grasp = self.trigger.update(T_tcp, pose9_to_matrix(g_cur), target)
        # Near the grasp the gripper itself keeps the object in view; the gaze task would
        # only fight the final alignment.
        if np.linalg.norm(T_tcp[:3, 3] - g_cur[:3]) < self.gaze_release:
            gaze = None
        return {"tcp_target": target, "tcp_twist": twist, "gaze_point": gaze, "grasp": grasp}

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


def make_agent(name: str, **kwargs) -> GraspAgent:
    """An agent by name: ``reactive``, ``lin``, ``kf`` or ``oracle``."""
    try:
        return AGENTS[name](**kwargs)
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; known: {sorted(AGENTS)}") from None
