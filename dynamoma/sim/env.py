"""The DOMM environment (Gymnasium API): a mobile manipulator grasping a moving YCB object.

One episode: the robot starts at the world origin in its ready posture; an object of the
scenario's object list moves as the scenario's setting says, held by a "hand" (see
:mod:`dynamoma.sim.world`); every control step (``scenario.control_dt``) the agent gives
the whole-body controller's targets and a gripper command (an :class:`Action`), the
controller turns them into base and arm velocities, and the world advances.

The agent owns the whole grasp: it commands the close (``Action.close``), keeps control
while the fingers close, and lifts. The hand lets go only on a stable two-finger grip;
the environment never moves the robot for the agent and never uses ground truth to help.
The paper's metrics are taken when the agent first commands the close; HoldSR and the
episode's end are decided by :mod:`dynamoma.sim.evaluation` (``terminated`` when the
object is held or dropped, ``truncated`` at ``scenario.episode_steps``).

Observation (a dict of numpy arrays, built by :mod:`dynamoma.sim.sensing`; no ground
truth, which is only in ``info`` for metrics and the oracle):

* ``q`` (10) robot configuration; ``tcp_pose``, ``camera_pose`` (4x4, world);
* ``object_pose`` (4x4): the object's mesh-frame pose with observation noise, and
  ``object_position`` (3): its observed centre; both hold the last observed value while
  the object is not visible (NaN before the first sighting), ``object_age`` (s) says how
  old it is and ``object_visible`` whether it was seen this step;
* ``frame_valid``: the wrist frame arrived (see ``scenario.frame_dropout``);
* ``depth`` (H x W, m) and ``mask`` (H x W) of the wrist camera (camera mode only);
* ``candidates`` (N x 10: 9-D pose + score, world) with ``candidates_mask``: this
  frame's raw grasp candidates;
* ``g_cur`` (9) with ``g_cur_valid``: the fused current grasp; ``grasp_features``
  (M x 10) with ``grasp_features_mask``: ``S_grasp``;
* ``time`` (s).

``grasp_source="camera"`` (the default) runs the analytic detector on the wrist depth;
``"annotations"`` skips the camera and proposes the annotated grasps whose approach side
faces the camera, with noise (fast, for training and for sweeps; the metrics are the
same).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import time
from dataclasses import dataclass
from typing import Any, Mapping

import gymnasium as gym
import numpy as np

from dynamoma.control import ControllerConfig, Targets, TcpTaskConfig, WholeBodyController
from dynamoma.kinematics.robot import RobotModel
from dynamoma.kinematics.rotations import make_transform, so3_exp
from dynamoma.perception.annotations import load_annotations
from dynamoma.perception.detector import DetectorConfig
from dynamoma.perception.fusion import FusionConfig
from dynamoma.perception.grasps import GraspSet
from dynamoma.perception.matching import GraspMatcher
from dynamoma.perception.objects import benchmark_objects, get_object, load_mesh
from dynamoma.sim.collision import collision_parts
from dynamoma.sim.evaluation import EpisodeEvaluator, EpisodeResult, HoldConfig
from dynamoma.sim.faults import FaultLog, FaultySolver, safe_command
from dynamoma.sim.metrics import MetricConfig
from dynamoma.sim.motion import sample_motion
from dynamoma.sim.scenarios import Scenario, preset
from dynamoma.sim.sensing import MAX_CANDIDATES, Sensing
from dynamoma.sim.world import HandConfig, World

__all__ = ["Action", "DommEnv", "EpisodeResult"]


@dataclass
class Action:
    """What the agent asks of one control step (world frame, SI units).

    ``tcp_target``: the tcp pose, a 4x4 transform or a 6-vector ``[x, y, z, rx, ry, rz]``
    (position, rotation vector; the form :attr:`DommEnv.action_space` samples), stored as
    4x4; required (a ``ValueError`` names it when missing). ``tcp_twist`` its velocity
    ``[v, w]`` (feed-forward, optional); ``gaze_point`` (3, optional); ``base_command``
    ``(v, omega)`` (optional); ``gripper``: the opening to hold (m) while not closing; an
    opening outside ``[0, gripper_max]`` is clipped to it (not an error, not counted);
    ``close``: the paper's ``A_gripper`` switch (a bool, or 0 / 1; anything else, such as
    the string ``"no"``, is a ``ValueError``): while true the fingers close
    (force-limited), whatever ``gripper`` says. The first close is when the paper's
    metrics are taken.
    """

    tcp_target: np.ndarray | None = None
    tcp_twist: np.ndarray | None = None
    gaze_point: np.ndarray | None = None
    base_command: np.ndarray | None = None
    close: bool = False
    gripper: float = 0.085

    def __post_init__(self) -> None:
        if self.tcp_target is None:
            raise ValueError("action tcp_target is missing: give the tcp pose (4x4, or [x, y, z, rotation vector])")
        try:
            T = np.asarray(self.tcp_target, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"action tcp_target must be a numeric 4x4 pose or 6-vector, got {self.tcp_target!r}") from None
        if T.shape == (6,):
            if not np.isfinite(T).all():
                raise ValueError("action tcp_target contains NaN or inf")
            T = make_transform(so3_exp(T[3:]), T[:3])
        elif T.shape != (4, 4):
            raise ValueError(f"action tcp_target must be a 4x4 pose or a 6-vector [x, y, z, rx, ry, rz], got shape {T.shape}")
        self.tcp_target = T
        g = self.gripper
        if isinstance(g, np.ndarray) and g.size == 1:
            g = g.item()
        if isinstance(g, bool) or not isinstance(g, numbers.Real) or not math.isfinite(g):
            raise ValueError(f"action gripper must be a finite number (m), got {self.gripper!r}")
        self.gripper = float(g)
        c = self.close
        if isinstance(c, np.ndarray) and c.size == 1:
            c = c.item()
        if not isinstance(c, (bool, np.bool_)) and c not in (0, 1):
            raise ValueError(f"action close must be a bool, got {self.close!r}")
        self.close = bool(c)

    @classmethod
    def coerce(cls, a: "Action | Mapping[str, Any]") -> "Action":
        """``a`` itself, or the :class:`Action` of a mapping of its fields (unknown or missing
        required fields raise ``ValueError`` naming them)."""
        if isinstance(a, cls):
            return a
        if isinstance(a, Mapping):
            unknown = set(a) - set(cls.__dataclass_fields__)
            if unknown:
                raise ValueError(f"unknown action fields {sorted(unknown)}; known: {list(cls.__dataclass_fields__)}")
            return cls(**a)
        raise ValueError(f"action must be an Action or a mapping, got {type(a).__name__}")


class _NanBox(gym.spaces.Box):
    """A :class:`~gymnasium.spaces.Box` whose entries may also be NaN (a value not observed yet)."""

    def contains(self, x: Any) -> bool:
        if isinstance(x, np.ndarray) and x.shape == self.shape and np.issubdtype(x.dtype, np.floating):
            x = np.where(np.isnan(x), np.clip(0.0, self.low, self.high), x)
        return super().contains(x)


#: Bounds of the sampled action's positions (tcp target, gaze point), world frame (m): an
#: episode's robot stays within 20 m of the start (at most 1 m/s for 18 s).
ACTION_POSITION_LOW = np.array([-20.0, -20.0, 0.0])
ACTION_POSITION_HIGH = np.array([20.0, 20.0, 2.0])
#: Bound of the sampled tcp twist, linear (m/s) then angular (rad/s).
ACTION_TWIST_MAX = np.array([2.0, 2.0, 2.0, np.pi, np.pi, np.pi])


class DommEnv(gym.Env):
    """DOMM benchmark environment. See the module docstring for spaces and semantics.

    ``hand`` sets how the object is held and let go (a scenario's non-zero
    ``hold_timeconst`` replaces its weld time constant; :attr:`hand` is the result),
    ``hold`` the HoldSR thresholds, ``detector`` the camera mode's grasp detector (its
    defaults when ``None``). The physics step is the scenario's ``physics_dt``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        scenario: Scenario | str = "frontal",
        grasp_source: str = "camera",
        robot: RobotModel | None = None,
        controller: ControllerConfig | None = None,
        fusion: FusionConfig | None = None,
        metrics: MetricConfig = MetricConfig(),
        cache_dir: str | None = None,
        hand: HandConfig = HandConfig(),
        hold: HoldConfig = HoldConfig(),
        render_mode: str | None = None,
        detector: DetectorConfig | None = None,
    ) -> None:
        if grasp_source not in ("camera", "annotations"):
            raise ValueError(f"grasp_source must be 'camera' or 'annotations', got {grasp_source!r}")
        self.scenario = preset(scenario) if isinstance(scenario, str) else scenario
        self.robot = robot or RobotModel.shipped()
        self.grasp_source = grasp_source
        # Parallel-jaw grasps are symmetric: track whichever flip of the target is closer.
        self.controller = WholeBodyController(
            self.robot, controller or ControllerConfig(tcp=TcpTaskConfig(symmetric=True))
        )
        self.fusion_config = fusion or FusionConfig()
        self.metric_config = metrics
        self.cache_dir = cache_dir
        sc = self.scenario
        if sc.hold_timeconst > 0:
            hand = dataclasses.replace(hand, hold_timeconst=sc.hold_timeconst)
        if hand.hold_timeconst < 2 * sc.physics_dt:
            raise ValueError(
                f"scenario {sc.name!r}: physics_dt {sc.physics_dt} s needs a hand weld time constant of at least "
                f"two physics steps ({2 * sc.physics_dt} s), got {hand.hold_timeconst} s: set the scenario's "
                "hold_timeconst or pass hand=HandConfig(hold_timeconst=...)")
        self.hand = hand
        self.render_mode = render_mode
        self.objects = self._object_list(sc)
        self.faults = FaultLog(sc)
        if sc.fault_solver_failure[1] > sc.fault_solver_failure[0]:
            self.controller.solver = FaultySolver(self.controller.solver,
                                                  lambda: self.faults.solver_down(self.world.time))
        self.controller_info = None  # the last step's StepInfo (wall-clock solve times included)
        self.sensing = Sensing(self.robot, sc, grasp_source, self.fusion_config, self.annotations, self.faults,
                               detector)
        self.evaluator = EpisodeEvaluator(self.robot, metrics, hold)
        self._worlds: dict[str, World] = {}
        self._matchers: dict[str, GraspMatcher] = {}
        self._overview = None
        self.observation_space = self._observation_space()
        self.action_space = self._action_space()
        self.world: World | None = None

    def _action_space(self) -> gym.spaces.Dict:
        """The canonical action: every sample is a valid :class:`Action`. ``tcp_target`` is
        ``[x, y, z, rx, ry, rz]`` (position within :data:`ACTION_POSITION_LOW` /
        ``_HIGH``, rotation vector within +-pi per axis); ``step`` also takes a 4x4
        ``tcp_target`` and leaves out the optional fields (see :class:`Action`)."""
        b = self.robot.base
        f64 = lambda lo, hi: gym.spaces.Box(np.asarray(lo, float), np.asarray(hi, float), dtype=np.float64)  # noqa: E731
        rot = np.full(3, np.pi)
        return gym.spaces.Dict(
            {
                "tcp_target": f64(np.r_[ACTION_POSITION_LOW, -rot], np.r_[ACTION_POSITION_HIGH, rot]),
                "tcp_twist": f64(-ACTION_TWIST_MAX, ACTION_TWIST_MAX),
                "gaze_point": f64(ACTION_POSITION_LOW, ACTION_POSITION_HIGH),
                "base_command": f64([-b.v_max, -b.omega_max], [b.v_max, b.omega_max]),
                "close": gym.spaces.Discrete(2),
                "gripper": f64([0.0], [self.robot.gripper_max]),
            }
        )

    def _observation_space(self) -> gym.spaces.Dict:
        sc, cam, nf = self.scenario, self.robot.camera, self.fusion_config.n_features
        box = lambda shape, lo=-np.inf, hi=np.inf: gym.spaces.Box(lo, hi, shape, np.float64)  # noqa: E731
        nan_box = lambda shape, lo=-np.inf: _NanBox(lo, np.inf, shape, np.float64)  # noqa: E731  NaN before the first sighting
        flag = gym.spaces.MultiBinary(1)
        spaces = {
            "q": box((self.robot.nq,)), "tcp_pose": box((4, 4)), "camera_pose": box((4, 4)),
            "object_pose": nan_box((4, 4)), "object_position": nan_box((3,)), "object_visible": flag,
            "object_age": nan_box((1,), 0.0), "frame_valid": flag,
            "candidates": box((MAX_CANDIDATES, 10)), "candidates_mask": gym.spaces.MultiBinary(MAX_CANDIDATES),
            "g_cur": box((9,)), "g_cur_valid": flag,
            "grasp_features": box((nf, 10)), "grasp_features_mask": gym.spaces.MultiBinary(nf),
            "time": box((1,), 0.0),
        }
        if self.grasp_source == "camera":
            spaces["depth"] = box((sc.camera_height, sc.camera_width), 0.0, cam.far)
            spaces["mask"] = gym.spaces.MultiBinary((sc.camera_height, sc.camera_width))
        return gym.spaces.Dict(spaces)

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _object_list(sc: Scenario) -> list[str]:
        if isinstance(sc.objects, str):
            names = benchmark_objects("train") + benchmark_objects("test") if sc.objects == "all" else benchmark_objects(sc.objects)
        else:
            names = [get_object(n).name for n in sc.objects]  # unknown names raise here
        if not names:
            raise ValueError(f"scenario {sc.name!r} has no objects")
        return names

    def _world_for(self, name: str) -> World:
        w = self._worlds.get(name)
        if w is None:
            mesh = load_mesh(name)
            lo, hi = mesh.bounds
            w = World(
                self.robot, get_object(name).mesh_path, physics_dt=self.scenario.physics_dt,
                object_center=(lo + hi) / 2.0, render_size=(self.scenario.camera_width, self.scenario.camera_height),
                hand=self.hand, collision_parts=collision_parts(name),
            )
            self._worlds[name] = w
        return w

    def matcher(self, name: str) -> GraspMatcher:
        """GraspSR matcher over object ``name``'s dense annotations (object mesh frame)."""
        m = self._matchers.get(name)
        if m is None:
            cfg = self.metric_config
            grasps = load_annotations(name, cache_dir=self.cache_dir).grasps
            m = self._matchers[name] = GraspMatcher(grasps, cfg.grasp_pos_tol, np.radians(cfg.grasp_rot_tol_deg))
        return m

    def annotations(self, name: str) -> GraspSet:
        """Dense grasp annotations of object ``name`` (object mesh frame), cached."""
        return self.matcher(name).grasps

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start episode ``seed`` (default: the scenario's seed). Same seed, same episode:
        the same object, motion, noise and first observation exactly, and the same states
        up to floating-point rounding (the last bit can differ with memory alignment in
        vectorised sums; measured below 1e-13 m over 20 steps).

        ``options={"object": name}`` picks the object instead of the seed's draw.
        """
        super().reset(seed=seed)
        self.episode_seed = self.scenario.seed if seed is None else int(seed)
        rng = np.random.default_rng(self.episode_seed)
        name = self.objects[int(rng.integers(len(self.objects)))]
        if options and "object" in options:
            name = get_object(options["object"]).name
        self.object_name = name
        self.motion = sample_motion(self.scenario, rng)
        self.world = self._world_for(name)
        self.world.reset(self.robot.ready(), self.motion)
        self.controller.reset()
        self.faults.reset()
        self.controller_info = None
        self.sensing.reset(self.episode_seed, name)
        self.evaluator.reset(self.matcher(name))
        self.steps = 0
        self.result: EpisodeResult | None = None
        self._timing = {"controller": 0.0, "physics": 0.0}
        return self._observe(), self._info()

    def step(self, action: Action | Mapping[str, Any]):
        """One control step: the controller tracks ``action``'s targets for ``control_dt``
        and the gripper follows its command.

        Returns ``(obs, 0.0, terminated, truncated, info)``: ``terminated`` once the
        object is held (HoldSR) or dropped, ``truncated`` at the step limit;
        ``info["result"]`` then holds the :class:`EpisodeResult`. Reward is 0: the metrics
        are the result (training environments add their own reward).
        ``info["controller"]`` is ``{"status": ..., "hold": ...}``: the QP's status and
        whether the robot got the hold command (a failed solve, or a non-finite command
        replaced); the controller's full ``StepInfo`` is :attr:`controller_info`. A fault
        (:mod:`dynamoma.sim.faults`) never raises out of ``step``: it is counted in
        ``EpisodeResult.faults``.
        """
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        if self.result is not None:
            raise RuntimeError("the episode has ended; call reset()")
        a = Action.coerce(action)
        sc, w = self.scenario, self.world
        if a.close:
            self.evaluator.close_commanded(w, self.steps + 1)
        t0 = time.perf_counter()
        command, info = self.controller.step(
            w.q(),
            Targets(tcp=a.tcp_target, tcp_twist=a.tcp_twist, gaze_point=a.gaze_point, base_command=a.base_command),
            dt=sc.control_dt,
        )
        u = command.u
        safe = safe_command(u, self.faults)
        hold = command.hold or safe is not u
        self.faults.control_step(w.time, hold)
        t1 = time.perf_counter()
        w.step(safe, 0.0 if a.close else a.gripper, sc.control_dt)
        self._timing["controller"] += t1 - t0
        self._timing["physics"] += time.perf_counter() - t1
        self.steps += 1
        terminated = self.evaluator.update(w, self.steps)
        truncated = not terminated and self.steps >= sc.episode_steps
        obs = self._observe()
        if terminated or truncated:
            n = max(self.steps, 1)
            timing = {**self._timing, **self.sensing.timing}
            self.result = self.evaluator.result(
                self.episode_seed, self.object_name, sc.name, sc.episode_steps, self.steps,
                {k: 1000.0 * v / n for k, v in timing.items()}, dict(self.faults.counts),
            )
        self.controller_info = info
        out_info = self._info()
        # Only what the same seed and action reproduce: the full StepInfo, with its wall
        # times, is the attribute ``controller_info``.
        out_info["controller"] = {"status": info.status, "hold": bool(hold)}
        if self.result is not None:
            out_info["result"] = self.result
        return obs, 0.0, terminated, truncated, out_info

    def render(self):
        """Third-person RGB image of the scene (``render_mode="rgb_array"``), the hand's
        shape included."""
        from dynamoma.sim.render import make_renderer, overview_option
        from dynamoma.sim.scene import OVERVIEW_CAMERA

        if self._overview is None or self._overview[0] is not self.world:
            self._overview = (self.world, make_renderer(self.world.model, 640, 480))
        r = self._overview[1]
        r.update_scene(self.world.data, camera=OVERVIEW_CAMERA, scene_option=overview_option())
        return r.render().copy()

    def close(self) -> None:
        for w in self._worlds.values():
            w.close()
        if self._overview is not None:
            self._overview[1].close()
            self._overview = None

    # ------------------------------------------------------------------ internals
    def _observe(self) -> dict[str, np.ndarray]:
        return self.sensing.observe(self.world)

    def _info(self) -> dict[str, Any]:
        """Ground truth, for metrics and the oracle only."""
        w = self.world
        return {
            "object": self.object_name,
            "seed": self.episode_seed,
            "true_object_pose": w.object_pose(),
            "motion": self.motion,
            "true_object_center": w.object_center(),
            "object_held_by_hand": w.held,
            "time": w.time,
            "steps": self.steps,
        }
