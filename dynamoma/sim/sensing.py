"""What the robot perceives in one control step: the DOMM observation.

The robot sees the object only through its wrist camera, and only while it is visible:

* camera mode (``grasp_source="camera"``): the wrist depth and target mask are rendered,
  the mask is eroded by ``scenario.mask_erosion_px``, and the object counts as visible when
  at least ``scenario.min_visible_pixels`` target pixels remain; the analytic detector
  turns the masked depth into grasp candidates;
* annotation mode (``"annotations"``, fast, for training and sweeps): the object is
  visible when at least 10 % of its surface points lie in the camera's frustum within its
  depth range; the candidates are the annotated grasps that approach from the camera's
  side, with ``scenario.candidate_position_noise`` (m) of position noise.

A whole wrist frame is lost with probability ``scenario.frame_dropout`` (nothing is seen
that step). The scenario's injected faults (:mod:`dynamoma.sim.faults`: a blackout, empty
grasp sets, a detector that raises, the object lost for good) act here; a detector that
raises, on purpose or not, makes its frame one in which the object is not seen. The grasp
detector (or the annotation proposals) and the fusion run every
``scenario.detector_period`` control steps; in between, the last candidates and fused
grasps (``g_cur``, ``grasp_features``) are carried rigidly along the observed object pose,
as a robot would between two frames of a slower detector. While the object is visible its pose is observed with the scenario's pose
noise (``obs_position_noise`` m, ``obs_rotation_noise_deg`` deg, per frame, independent)
and the camera's calibration error (``camera_position_bias``, one fixed offset); otherwise
``object_pose`` and ``object_position`` hold the **last observed value** and
``object_age`` says how old it is (s); before the first sighting they are NaN and the age
is ``inf``. Nothing in the observation is ground truth.
"""

from __future__ import annotations

import time
import warnings
from typing import Callable

import numpy as np
from scipy.ndimage import binary_erosion

from dynamoma.kinematics.robot import RobotModel
from dynamoma.kinematics.rotations import invert_transform, make_transform, matrix_to_pose9, pose9_to_matrix, so3_exp
from dynamoma.perception.detector import DetectorConfig, GraspDetector
from dynamoma.perception.fusion import FusionConfig, GraspFusion
from dynamoma.perception.grasps import GraspSet
from dynamoma.perception.pointcloud import PinholeIntrinsics
from dynamoma.sim.faults import FaultLog, InjectedFault
from dynamoma.sim.scenarios import Scenario
from dynamoma.sim.world import World

__all__ = ["Sensing", "MAX_CANDIDATES", "ANNOTATION_MIN_FRACTION"]

#: Rows of the ``candidates`` observation (the best by score; zero-padded).
MAX_CANDIDATES = 32
#: Annotation mode: fraction of the object's surface points in the frustum to see it.
ANNOTATION_MIN_FRACTION = 0.1


class Sensing:
    """Builds the observation of one episode, step by step (see the module docstring).

    ``annotations(name)`` returns the dense annotations of object ``name`` (annotation
    mode only). Randomness (pose noise, candidate noise, dropout, the detector's seeds)
    comes from the episode seed given to :meth:`reset`. ``faults`` holds the scenario's
    injected faults and counts the events (its owner resets it per episode). ``detector``
    configures the camera mode's grasp detector (its defaults when ``None``).
    """

    def __init__(
        self,
        robot: RobotModel,
        scenario: Scenario,
        grasp_source: str,
        fusion: FusionConfig,
        annotations: Callable[[str], GraspSet],
        faults: FaultLog | None = None,
        detector: DetectorConfig | None = None,
    ) -> None:
        self.robot, self.scenario, self.grasp_source = robot, scenario, grasp_source
        if detector is not None and not isinstance(detector, DetectorConfig):
            raise ValueError(f"detector must be a DetectorConfig or None, got {type(detector).__name__}")
        self.detector_config = detector or DetectorConfig()
        self.faults = FaultLog(scenario) if faults is None else faults
        self.fusion_config = fusion
        self._annotations = annotations
        cam = robot.camera
        self.intrinsics = PinholeIntrinsics.from_fov(scenario.camera_width, scenario.camera_height, cam.fovy_deg)
        self.timing = {"render": 0.0, "perception": 0.0, "fusion": 0.0}
        # The camera's calibration error (m, camera frame), None without one.
        self._bias = np.asarray(scenario.camera_position_bias, float) if any(scenario.camera_position_bias) else None
        self._ranker: _AnnotationRanker | None = None
        self._view: tuple[float, float, float, float] | None = None  # see _in_view

    def reset(self, seed: int, object_name: str) -> None:
        """Start an episode: fresh fusion, noise streams and detector from ``seed``."""
        self.object_name = object_name
        self._rng = np.random.default_rng([seed, 1])
        self._detector = GraspDetector(self.detector_config, seed=np.random.default_rng([seed, 2]))
        self.fusion = GraspFusion(self.fusion_config)
        self._last_pose = np.full((4, 4), np.nan)
        self._last_seen = -np.inf
        self._step = 0
        self._latest: tuple | None = None  # the last detector frame: grasps, fused output, pose
        self.timing = dict.fromkeys(self.timing, 0.0)

    # ------------------------------------------------------------------ per step
    def observe(self, world: World) -> dict[str, np.ndarray]:
        """This step's observation dict (keys as in :class:`~dynamoma.sim.env.DommEnv`)."""
        sc, robot = self.scenario, self.robot
        q = world.q()
        T_cam = robot.pose(robot.frames.camera, q)
        T_tcp = robot.pose(robot.frames.tcp)
        # A miscalibrated camera: what it locates is off by its believed offset (world).
        shift = None if self._bias is None else T_cam[:3, :3] @ self._bias
        faults, t = self.faults, world.time
        frame_ok = not (sc.frame_dropout > 0 and self._rng.random() < sc.frame_dropout)
        if not frame_ok:
            faults.count("frames_dropped")
        elif faults.blackout(t):
            frame_ok = False
        detect = self._step % sc.detector_period == 0
        self._step += 1
        extra: dict[str, np.ndarray] = {}
        if self.grasp_source == "camera":
            grasps, visible, extra = self._camera(world, T_cam, frame_ok, detect)
        else:
            grasps, visible = self._annotation_candidates(world, T_cam, frame_ok, detect)
        if shift is not None and len(grasps):
            T = grasps.transforms.copy()
            T[:, :3, 3] += shift
            grasps = GraspSet(T, grasps.scores, grasps.widths)
        if visible and faults.object_lost(t):
            faults.count("object_lost_frames")
            grasps, visible = GraspSet.empty(), False
            if "mask" in extra:
                extra["mask"] = np.zeros_like(extra["mask"])
        if visible and detect and faults.empty_grasps(t):
            grasps = GraspSet.empty()
        if visible:
            T_true = world.object_pose()
            R = so3_exp(self._rng.normal(0.0, np.radians(sc.obs_rotation_noise_deg), 3), check=False) @ T_true[:3, :3]
            T_obj = make_transform(R, T_true[:3, 3] + self._rng.normal(0.0, sc.obs_position_noise, 3), check=False)
            if shift is not None:
                T_obj[:3, 3] += shift
            self._last_pose, self._last_seen = T_obj, world.time
        if detect or self._latest is None:
            t0 = time.perf_counter()
            # The fused grasps live on the newest observed pose (fresh or not), the one the
            # observation reports, so that an agent can take them into the object's frame.
            T_ref = self._last_pose if np.isfinite(self._last_pose).all() else None
            if not visible:
                grasps = GraspSet.empty()
            fused = self.fusion.update(grasps if len(grasps) else None, T_world_object=T_ref)
            self.timing["fusion"] += time.perf_counter() - t0
            self._latest = (grasps, fused, T_ref)
            g_cur, features = fused.g_cur_pose9, fused.features
        else:
            grasps, fused, g_cur, features = self._carried()
        cands = np.zeros((MAX_CANDIDATES, 10))
        cmask = np.zeros(MAX_CANDIDATES, np.int8)
        k = min(len(grasps), MAX_CANDIDATES)
        if k:
            order = np.argsort(-grasps.scores)[:k]
            T = grasps.transforms[order]  # 9-D poses [x, y, z, r6]: copies of columns
            cands[:k, :3], cands[:k, 3:6], cands[:k, 6:9] = T[:, :3, 3], T[:, :3, 0], T[:, :3, 1]
            cands[:k, 9] = grasps.scores[order]
            cmask[:k] = 1
        T_last = self._last_pose
        obs = {
            "q": q,
            "tcp_pose": T_tcp,
            "camera_pose": T_cam if shift is None else make_transform(T_cam[:3, :3], T_cam[:3, 3] + shift,
                                                                        check=False),
            "object_pose": T_last.copy(),
            # The observed centre moves with the observed pose (same noise).
            "object_position": T_last[:3, :3] @ world.center_in_mesh + T_last[:3, 3],
            "object_visible": np.array([visible], np.int8),
            "object_age": np.array([world.time - self._last_seen]),
            "frame_valid": np.array([frame_ok], np.int8),
            "candidates": cands,
            "candidates_mask": cmask,
            "g_cur": g_cur if fused.valid else np.zeros(9),
            "g_cur_valid": np.array([fused.valid], np.int8),
            "grasp_features": features,
            "grasp_features_mask": fused.mask.astype(np.int8),
            "time": np.array([world.time]),
        }
        obs.update(extra)
        return obs

    def _carried(self):
        """The latest detector frame's candidates and fused output, moved rigidly from the
        object pose they were made on to the newest observed one."""
        grasps, fused, T_then = self._latest
        g_cur, features = fused.g_cur_pose9, fused.features
        if T_then is None:
            return grasps, fused, g_cur, features
        M = self._last_pose @ invert_transform(T_then, check=False)
        if len(grasps):
            grasps = GraspSet(M @ grasps.transforms, grasps.scores, grasps.widths)
        if fused.valid:
            g_cur = matrix_to_pose9(M @ pose9_to_matrix(g_cur, check=False), check=False)
        features = features.copy()
        rows = fused.mask.astype(bool)
        if rows.any():
            T = pose9_to_matrix(features[rows, :9], check=False)
            features[rows, :9] = matrix_to_pose9(M @ T, check=False)
        return grasps, fused, g_cur, features

    # ------------------------------------------------------------------ sources
    def _camera(self, world: World, T_cam: np.ndarray, frame_ok: bool, detect: bool):
        sc = self.scenario
        H, W = sc.camera_height, sc.camera_width
        if not frame_ok:
            return GraspSet.empty(), False, {"depth": np.zeros((H, W)), "mask": np.zeros((H, W), np.int8)}
        t0 = time.perf_counter()
        frame = world.render_wrist()
        t1 = time.perf_counter()
        mask = frame.mask
        if sc.mask_erosion_px > 0:
            mask = binary_erosion(mask, iterations=sc.mask_erosion_px)
        visible = int(mask.sum()) >= sc.min_visible_pixels
        grasps = GraspSet.empty()
        if visible and detect:
            grasps = self._guarded(
                lambda: self._detector.detect_depth(frame.depth, self.intrinsics, mask, T_world_camera=T_cam),
                world.time)
            if grasps is None:  # a frame in which nothing is seen, mask included
                grasps, visible = GraspSet.empty(), False
                mask = np.zeros_like(mask)
        self.timing["render"] += t1 - t0
        self.timing["perception"] += time.perf_counter() - t1
        return grasps, visible, {"depth": frame.depth, "mask": mask.astype(np.int8)}

    def _annotation_candidates(self, world: World, T_cam: np.ndarray, frame_ok: bool, detect: bool):
        """Annotated grasps as a detector on this view would give them: approaching from
        the camera's side, ranked by score x alignment of the approach axis with the line
        of sight, the best ``MAX_CANDIDATES`` with position noise (m)."""
        if not frame_ok:
            return GraspSet.empty(), False
        t0 = time.perf_counter()
        visible = self._in_view(T_cam, world.object_points(50))
        ann = self._annotations(self.object_name)
        if not visible or not detect or len(ann) == 0:
            self.timing["perception"] += time.perf_counter() - t0
            return GraspSet.empty(), visible
        T_obj = world.object_pose()
        grasps = self._guarded(lambda: self._propose(ann, T_obj, T_cam), world.time)
        self.timing["perception"] += time.perf_counter() - t0
        if grasps is None:
            return GraspSet.empty(), False
        return grasps, visible

    def _propose(self, ann: GraspSet, T_obj: np.ndarray, T_cam: np.ndarray) -> GraspSet:
        """Annotation mode's detector: the best-ranked annotated grasps (world), with noise."""
        idx = self._proposals(ann).best(T_obj, T_cam[:3, 3])
        if idx is None:  # a tie the shortcut cannot order as the full sort does
            idx = _rank_annotations(ann.transforms, ann.scores, T_obj, T_cam[:3, 3])
        T = T_obj @ ann.transforms[idx]
        T[:, :3, 3] += self._rng.normal(0.0, self.scenario.candidate_position_noise, (len(idx), 3))
        return GraspSet(T, ann.scores[idx], ann.widths[idx])

    def _guarded(self, detect: Callable[[], GraspSet], t: float) -> GraspSet | None:
        """``detect()``'s grasps, or ``None`` when it raises (an injected fault at ``t``,
        or a real error): the frame then counts as one in which nothing is seen, and the
        error is counted (``detector_errors``), never raised into the control loop."""
        try:
            self.faults.check_detector(t)
            return detect()
        except Exception as exc:
            self.faults.sensing_error()
            if not isinstance(exc, InjectedFault):  # a real error: say so (once per place), go on
                warnings.warn(f"the grasp source raised {exc!r}; the frame counts as unseen", RuntimeWarning,
                              stacklevel=2)
            return None

    def _in_view(self, T_cam: np.ndarray, points: np.ndarray) -> bool:
        """Annotation mode's visibility test: ``gaze_success(T_cam, points, camera,
        camera.far, ANNOTATION_MIN_FRACTION)`` (``points`` (N, 3), world, m), the same
        arithmetic with the camera's constants computed once."""
        if self._view is None:
            cam = self.robot.camera
            self._view = (cam.far, cam.near, np.tan(np.radians(cam.fovx_deg) / 2.0),
                          np.tan(np.radians(cam.fovy_deg) / 2.0))
        far, near, half_x, half_y = self._view
        Tc = invert_transform(T_cam, check=False)
        p = points @ Tc[:3, :3].T + Tc[:3, 3]
        if np.linalg.norm(p.mean(axis=0)) > far:
            return False
        x, y, z = p.T
        inside = (z > near) & (np.abs(x) <= z * half_x) & (np.abs(y) <= z * half_y)
        return bool(inside.mean() >= ANNOTATION_MIN_FRACTION)

    def _proposals(self, ann: GraspSet) -> "_AnnotationRanker":
        """The ranker of annotation set ``ann`` (kept for the current object only: a new
        one costs well under a millisecond)."""
        if self._ranker is None or self._ranker.grasps is not ann:
            self._ranker = _AnnotationRanker(ann)
        return self._ranker


def _reference_ranks(A: np.ndarray, scores: np.ndarray, T_obj: np.ndarray, cam_pos: np.ndarray) -> np.ndarray:
    """Rank of each annotated grasp ``A`` (N x 4 x 4, object frame; ``scores`` (N,)) seen
    from a camera at ``cam_pos`` (3, world, m) with the object at ``T_obj`` (4x4): score x
    cos(angle between the approach axis and the line of sight) where that cosine exceeds
    0.5, else ``-inf``. The reference computation: every grasp moved into the world."""
    T = T_obj @ A
    sight = T[:, :3, 3] - cam_pos
    sight /= np.linalg.norm(sight, axis=1, keepdims=True)
    align = np.einsum("nj,nj->n", T[:, :3, 2], sight)
    return np.where(align > 0.5, scores * align, -np.inf)


def _rank_annotations(A: np.ndarray, scores: np.ndarray, T_obj: np.ndarray, cam_pos: np.ndarray) -> np.ndarray:
    """Indices of the best ``MAX_CANDIDATES`` grasps by :func:`_reference_ranks`, best
    first (one full sort)."""
    rank = _reference_ranks(A, scores, T_obj, cam_pos)
    idx = np.argsort(-rank)[:MAX_CANDIDATES]
    return idx[np.isfinite(rank[idx])]


class _AnnotationRanker:
    """:func:`_rank_annotations` without moving every annotated grasp every step.

    The alignment of grasp ``i`` (position ``p_i``, approach ``z_i``, object frame) with
    the line of sight from the camera at ``c`` is ``z_i . (p_i + d) / |p_i + d|`` with
    ``d = R^T (t - c)`` the object-frame offset of the object's origin from the camera
    (``T_obj = (R, t)``): from the per-grasp constants ``z_i . p_i`` and ``|p_i|^2``, two
    (N, 3) matrix-vector products give it for all grasps. It differs from the reference
    by rounding only (below 1e-13 for grasps 5 cm or more from the camera, far below
    :data:`_MARGIN`; grasps within 1 mm are always checked), so it can pick the few
    grasps that may be among the best ``MAX_CANDIDATES``; those few are then ranked by
    the reference computation itself, which gives the same indices in the same order as
    the full sort. When two of the ranks that decide that order are exactly equal (an
    order the full sort fixes by its own rules), :meth:`best` returns ``None`` and the
    caller sorts in full.
    """

    def __init__(self, grasps: GraspSet) -> None:
        self.grasps = grasps
        A = grasps.transforms
        self._P = np.ascontiguousarray(A[:, :3, 3])
        self._Z = np.ascontiguousarray(A[:, :3, 2])
        self._zp = np.einsum("nj,nj->n", self._Z, self._P)
        self._pp = np.einsum("nj,nj->n", self._P, self._P)

    def best(self, T_obj: np.ndarray, cam_pos: np.ndarray) -> np.ndarray | None:
        """The indices :func:`_rank_annotations` returns, or ``None`` on a tie."""
        g, K = self.grasps, MAX_CANDIDATES
        R, t = T_obj[:3, :3], T_obj[:3, 3]
        d = R.T @ (t - cam_pos)
        dist2 = self._pp + 2.0 * (self._P @ d) + d @ d
        align = (self._zp + self._Z @ d) / np.sqrt(np.maximum(dist2, 1e-300))
        # Within a millimetre of the camera the formula loses digits: always check those.
        unsure = dist2 < 1e-6
        maybe = np.flatnonzero((align > 0.5 - _MARGIN) | unsure)
        sure = (align[maybe] > 0.5 + _MARGIN) & ~unsure[maybe]
        if np.count_nonzero(sure) > K:
            # Every grasp whose true rank can reach the K-th best sure one.
            rank = g.scores[maybe] * align[maybe]
            kth = np.partition(rank[sure], -K)[-K]
            maybe = maybe[(rank >= kth - _MARGIN) | unsure[maybe]]
        if len(maybe) == 0:
            return maybe
        rank = _reference_ranks(g.transforms[maybe], g.scores[maybe], T_obj, cam_pos)
        order = np.argsort(-rank)[: K + 1]
        top = rank[order]
        top = top[np.isfinite(top)]
        if np.any(top[1:] == top[:-1]):
            return None
        order = order[:K]
        return maybe[order[np.isfinite(rank[order])]]


#: Bound on the rounding difference between the two alignment formulas of
#: :class:`_AnnotationRanker` (dimensionless, on a cosine).
_MARGIN = 1e-9
