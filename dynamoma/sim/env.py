"""The DOMM environment (Gymnasium API): a mobile manipulator grasping a moving YCB object.

One episode: the robot starts at the world origin in its ready posture; an object of the
scenario's object list moves as the scenario's setting says; every control step
(``scenario.control_dt``) the agent gives the whole-body controller's targets (an
:class:`Action`), the controller turns them into base and arm velocities, and the world
advances. The grasp trigger ends the episode: the metrics are taken at that moment (as in
the paper), then the gripper closes, the object is handed to physics and carried for
``carry_time`` seconds to check a physical grasp.

Observation (a dict of numpy arrays; ground truth is only in ``info``):

* ``q`` (10) robot configuration; ``tcp_pose``, ``camera_pose`` (4x4, world);
* ``object_pose`` (4x4): the object's mesh-frame pose with observation noise, and
  ``object_position`` (3): its observed centre (the bounding-box centre of the mesh);
  ``object_visible``: the target covers at least one pixel (camera mode) / at least
  10 % of its surface is in the camera frustum (annotations mode);
* ``depth`` (H x W, m) and ``mask`` (H x W) of the wrist camera (camera mode only);
* ``candidates`` (N x 10: 9-D pose + score, world) with ``candidates_mask``: this
  frame's raw grasp candidates;
* ``g_cur`` (9) with ``g_cur_valid``: the fused current grasp; ``grasp_features``
  (M x 10) with ``grasp_features_mask``: ``S_grasp``;
* ``time`` (s).

``grasp_source="camera"`` runs the analytic detector on the rendered depth;
``"annotations"`` skips rendering and proposes the annotated grasps whose approach side
faces the camera, with noise (fast, for training and for sweeps; the metrics are the
same).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import gymnasium as gym
import numpy as np

from dynamoma.control import ControllerConfig, Targets, TcpTaskConfig, WholeBodyController
from dynamoma.kinematics.robot import RobotModel
from dynamoma.kinematics.rotations import make_transform, matrix_to_pose9, so3_exp
from dynamoma.perception.annotations import load_annotations
from dynamoma.perception.detector import GraspDetector
from dynamoma.perception.fusion import FusionConfig, GraspFusion
from dynamoma.perception.grasps import GraspSet
from dynamoma.perception.objects import benchmark_objects, get_object, load_mesh
from dynamoma.perception.pointcloud import PinholeIntrinsics
from dynamoma.perception.matching import GraspMatcher
from dynamoma.sim.metrics import MetricConfig, gaze_success
from dynamoma.sim.motion import sample_motion
from dynamoma.sim.scenarios import Scenario, preset
from dynamoma.sim.world import World

__all__ = ["Action", "DommEnv", "EpisodeResult"]

MAX_CANDIDATES = 32


@dataclass
class Action:
    """What the agent asks of one control step (world frame, SI units).

    ``tcp_target`` 4x4 pose; ``tcp_twist`` its velocity ``[v, w]`` (feed-forward, optional);
    ``gaze_point`` (3, optional); ``base_command`` ``(v, omega)`` (optional);
    ``grasp``: trigger the grasp now (ends the episode); ``gripper``: opening (m) while
    not grasping.
    """

    tcp_target: np.ndarray
    tcp_twist: np.ndarray | None = None
    gaze_point: np.ndarray | None = None
    base_command: np.ndarray | None = None
    grasp: bool = False
    gripper: float = 0.085

    @classmethod
    def coerce(cls, a: "Action | Mapping[str, Any]") -> "Action":
        if isinstance(a, cls):
            return a
        if isinstance(a, Mapping):
            unknown = set(a) - set(cls.__dataclass_fields__)
            if unknown:
                raise ValueError(f"unknown action fields {sorted(unknown)}; known: {list(cls.__dataclass_fields__)}")
            return cls(**a)
        raise ValueError(f"action must be an Action or a mapping, got {type(a).__name__}")


@dataclass
class EpisodeResult:
    """Metrics of one finished episode (``triggered`` False: the limit was reached)."""

    seed: int
    object: str
    setting: str
    steps: int
    triggered: bool
    gaze: bool
    grasp: bool
    grasp_strict: bool
    physical: bool
    pos_error: float
    rot_error_deg: float
    timing_ms: dict[str, float] = field(default_factory=dict)


class DommEnv(gym.Env):
    """DOMM benchmark environment. See the module docstring for spaces and semantics."""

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
        carry_time: float = 1.0,
        render_mode: str | None = None,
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
        self.carry_time = carry_time
        self.render_mode = render_mode
        sc = self.scenario
        self.objects = self._object_list(sc)
        cam = self.robot.camera
        self.intrinsics = PinholeIntrinsics.from_fov(sc.camera_width, sc.camera_height, cam.fovy_deg)
        self._worlds: dict[str, World] = {}
        self._matchers: dict[str, GraspMatcher] = {}
        self._overview = None
        H, W = sc.camera_height, sc.camera_width
        box = lambda shape, lo=-np.inf, hi=np.inf: gym.spaces.Box(lo, hi, shape, np.float64)  # noqa: E731
        spaces = {
            "q": box((self.robot.nq,)),
            "tcp_pose": box((4, 4)),
            "camera_pose": box((4, 4)),
            "object_pose": box((4, 4)),
            "object_position": box((3,)),
            "object_visible": gym.spaces.MultiBinary(1),
            "candidates": box((MAX_CANDIDATES, 10)),
            "candidates_mask": gym.spaces.MultiBinary(MAX_CANDIDATES),
            "g_cur": box((9,)),
            "g_cur_valid": gym.spaces.MultiBinary(1),
            "grasp_features": box((self.fusion_config.n_features, 10)),
            "grasp_features_mask": gym.spaces.MultiBinary(self.fusion_config.n_features),
            "time": box((1,), 0.0),
        }
        if grasp_source == "camera":
            spaces["depth"] = box((H, W), 0.0, cam.far)
            spaces["mask"] = gym.spaces.MultiBinary((H, W))
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Dict(
            {
                "tcp_target": box((4, 4)),
                "tcp_twist": box((6,)),
                "gaze_point": box((3,)),
                "base_command": box((2,)),
                "grasp": gym.spaces.Discrete(2),
                "gripper": box((1,), 0.0, self.robot.gripper_max),
            }
        )
        self.world: World | None = None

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
        """Start episode ``seed`` (default: the scenario's seed). Same seed, same episode."""
        super().reset(seed=seed)
        self.episode_seed = self.scenario.seed if seed is None else int(seed)
        rng = np.random.default_rng(self.episode_seed)
        name = self.objects[int(rng.integers(len(self.objects)))]
        if options and "object" in options:
            name = get_object(options["object"]).name
        self.object_name = name
        self.motion = sample_motion(self.scenario, rng)
        self._noise_rng = np.random.default_rng([self.episode_seed, 1])
        self._detector = GraspDetector(seed=np.random.default_rng([self.episode_seed, 2]))
        self.fusion = GraspFusion(self.fusion_config)
        self.world = self._world_for(name)
        self.world.reset(self.robot.ready(), self.motion)
        self.controller.reset()
        self.steps = 0
        self.result: EpisodeResult | None = None
        self._timing = {"controller": 0.0, "physics": 0.0, "render": 0.0, "perception": 0.0}
        obs = self._observe()
        return obs, self._info()

    def step(self, action: Action | Mapping[str, Any]):
        """One control step: the controller tracks ``action``'s targets for ``control_dt``.

        Returns ``(obs, 0.0, terminated, truncated, info)``; ``terminated`` when the grasp
        was triggered, ``truncated`` at the step limit; ``info["result"]`` then holds the
        :class:`EpisodeResult`. Reward is 0: the metrics are the result.
        """
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        if self.result is not None:
            raise RuntimeError("the episode has ended; call reset()")
        a = Action.coerce(action)
        sc = self.scenario
        t0 = time.perf_counter()
        q = self.world.q()
        command, info = self.controller.step(
            q,
            Targets(tcp=a.tcp_target, tcp_twist=a.tcp_twist, gaze_point=a.gaze_point, base_command=a.base_command),
            dt=sc.control_dt,
        )
        t1 = time.perf_counter()
        self.world.step(command.u, a.gripper, sc.control_dt)
        t2 = time.perf_counter()
        self._timing["controller"] += t1 - t0
        self._timing["physics"] += t2 - t1
        self.steps += 1
        terminated = bool(a.grasp)
        truncated = not terminated and self.steps >= sc.episode_steps
        if terminated or truncated:
            self.result = self._evaluate(triggered=terminated)
        obs = self._observe()
        out_info = self._info()
        out_info["controller"] = info
        if self.result is not None:
            out_info["result"] = self.result
        return obs, 0.0, terminated, truncated, out_info

    def render(self):
        """Third-person RGB image of the scene (``render_mode="rgb_array"``)."""
        from dynamoma.sim.render import make_renderer
        from dynamoma.sim.scene import OVERVIEW_CAMERA

        if self._overview is None or self._overview[0] is not self.world:
            self._overview = (self.world, make_renderer(self.world.model, 640, 480))
        r = self._overview[1]
        r.update_scene(self.world.data, camera=OVERVIEW_CAMERA)
        return r.render().copy()

    def close(self) -> None:
        for w in self._worlds.values():
            w.close()
        if self._overview is not None:
            self._overview[1].close()
            self._overview = None

    # ------------------------------------------------------------------ internals
    def _observed_object_pose(self, T_true: np.ndarray) -> np.ndarray:
        sc, rng = self.scenario, self._noise_rng
        R = so3_exp(rng.normal(0.0, np.radians(sc.obs_rotation_noise_deg), 3)) @ T_true[:3, :3]
        return make_transform(R, T_true[:3, 3] + rng.normal(0.0, sc.obs_position_noise, 3))

    def _candidates(self, T_cam: np.ndarray, T_obj: np.ndarray) -> tuple[GraspSet, dict]:
        extra: dict[str, np.ndarray] = {}
        if self.grasp_source == "camera":
            t0 = time.perf_counter()
            frame = self.world.render_wrist()
            t1 = time.perf_counter()
            grasps = self._detector.detect_depth(frame.depth, self.intrinsics, frame.mask, T_world_camera=T_cam)
            self._timing["render"] += t1 - t0
            self._timing["perception"] += time.perf_counter() - t1
            extra = {"depth": frame.depth, "mask": frame.mask, "visible": bool(frame.mask.any())}
            return grasps, extra
        # Annotation proposals, as a detector on this view would give them: grasps that
        # approach from the camera's side, ranked by score x alignment of their approach
        # axis with the line of sight, the best MAX_CANDIDATES with position noise.
        t0 = time.perf_counter()
        visible = gaze_success(T_cam, self.world.object_points(50), self.robot.camera, max_range=self.robot.camera.far)
        extra = {"visible": visible}
        ann = self.annotations(self.object_name)
        if not visible or len(ann) == 0:
            return GraspSet.empty(), extra
        T = T_obj @ ann.transforms
        sight = T[:, :3, 3] - T_cam[:3, 3]
        sight /= np.linalg.norm(sight, axis=1, keepdims=True)
        align = np.einsum("nj,nj->n", T[:, :3, 2], sight)
        rank = np.where(align > 0.5, ann.scores * align, -np.inf)
        idx = np.argsort(-rank)[:MAX_CANDIDATES]
        idx = idx[np.isfinite(rank[idx])]
        T = T[idx].copy()
        T[:, :3, 3] += self._noise_rng.normal(0.0, 0.005, (len(idx), 3))
        self._timing["perception"] += time.perf_counter() - t0
        return GraspSet(T, ann.scores[idx], ann.widths[idx]), extra

    def _observe(self) -> dict[str, np.ndarray]:
        w = self.world
        q = w.q()
        T_cam = self.robot.pose(self.robot.frames.camera, q)
        T_tcp = self.robot.pose(self.robot.frames.tcp)
        T_obj_true = w.object_pose()
        T_obj = self._observed_object_pose(T_obj_true)
        # The observed centre moves with the observed pose (same noise).
        p_center = T_obj[:3, :3] @ -w._T_center_mesh[:3, 3] + T_obj[:3, 3]
        grasps, extra = self._candidates(T_cam, T_obj_true)
        t0 = time.perf_counter()
        fused = self.fusion.update(grasps, T_world_object=T_obj)
        self._timing["perception"] += time.perf_counter() - t0
        cands = np.zeros((MAX_CANDIDATES, 10))
        cmask = np.zeros(MAX_CANDIDATES, bool)
        k = min(len(grasps), MAX_CANDIDATES)
        if k:
            order = np.argsort(-grasps.scores)[:k]
            cands[:k, :9] = matrix_to_pose9(grasps.transforms[order])
            cands[:k, 9] = grasps.scores[order]
            cmask[:k] = True
        obs = {
            "q": q,
            "tcp_pose": T_tcp,
            "camera_pose": T_cam,
            "object_pose": T_obj,
            "object_position": p_center,
            "object_visible": np.array([extra["visible"]], np.int8),
            "candidates": cands,
            "candidates_mask": cmask.astype(np.int8),
            "g_cur": fused.g_cur_pose9 if fused.valid else np.zeros(9),
            "g_cur_valid": np.array([fused.valid], np.int8),
            "grasp_features": fused.features,
            "grasp_features_mask": fused.mask.astype(np.int8),
            "time": np.array([w.time]),
        }
        if self.grasp_source == "camera":
            obs["depth"], obs["mask"] = extra["depth"], extra["mask"].astype(np.int8)
        return obs

    def _info(self) -> dict[str, Any]:
        return {
            "object": self.object_name,
            "seed": self.episode_seed,
            "true_object_pose": self.world.object_pose(),
            "motion": self.motion,
            "true_object_center": self.world.object_center(),
            "time": self.world.time,
            "steps": self.steps,
        }

    def _evaluate(self, triggered: bool) -> EpisodeResult:
        """Metrics at this moment, then (if triggered) the physical grasp check."""
        cfg = self.metric_config
        w = self.world
        q = w.q()
        T_tcp = self.robot.pose(self.robot.frames.tcp, q)
        T_cam = self.robot.pose(self.robot.frames.camera)
        T_obj = w.object_pose()
        gaze = triggered and gaze_success(
            T_cam, w.object_points(), self.robot.camera, cfg.gaze_range, cfg.gaze_min_fraction
        )
        matcher = self.matcher(self.object_name)
        m = matcher.match(T_tcp, T_obj)
        strict = matcher.success(T_tcp, T_obj, pos_tol=cfg.strict_pos_tol)
        grasp, strict = triggered and m.success, triggered and strict
        # While closing, the arm moves onto the matched annotated grasp (when GraspSR holds)
        # or keeps its pose relative to the object.
        T_close = matcher.grasps.transforms[m.index] if grasp else np.linalg.inv(T_obj) @ T_tcp
        physical = triggered and self._physical_check(T_close)
        n = max(self.steps, 1)
        return EpisodeResult(
            seed=self.episode_seed, object=self.object_name, setting=self.scenario.name,
            steps=self.steps if triggered else cfg.max_steps, triggered=triggered, gaze=gaze, grasp=grasp,
            grasp_strict=strict, physical=physical, pos_error=m.position_error,
            rot_error_deg=float(np.degrees(m.rotation_error)),
            timing_ms={k: 1000.0 * v / n for k, v in self._timing.items()},
        )

    def _physical_check(self, T_rel: np.ndarray) -> bool:
        """Close the gripper over 0.4 s while the tcp tracks ``T_rel`` (a pose in the
        object frame) on the still-moving object, hand the object to physics, lift the
        tcp 0.1 m and carry it for ``carry_time`` s: success if both fingers still touch
        the object and it has risen."""
        w, sc = self.world, self.scenario
        frame, dt = self.robot.frames.tcp, sc.control_dt
        for _ in range(int(round(0.4 / dt))):
            cmd, _ = self.controller.step(w.q(), Targets(tcp=w.object_pose() @ T_rel), dt=dt)
            w.step(cmd.u, 0.0, dt)
        w.release_object()
        z0 = w.object_pose()[2, 3]
        lift = self.robot.pose(frame, w.q()).copy()
        lift[2, 3] += 0.1
        for _ in range(max(1, int(round(self.carry_time / dt)))):
            cmd, _ = self.controller.step(w.q(), Targets(tcp=lift), dt=dt)
            w.step(cmd.u, 0.0, dt)
        return bool(w.finger_contacts() == 2 and w.object_pose()[2, 3] > z0 + 0.03)
