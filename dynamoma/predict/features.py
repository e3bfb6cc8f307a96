"""Turn a :class:`History` into the network's inputs, in a robot-centric frame, and map
predicted trajectories back to the world frame.

**Reference frame F** (one per prediction, at the newest history time t):

* origin: the position of the newest fused grasp ``g_cur`` (world);
* axes: gravity-aligned, ``z`` = world up, ``x`` = the horizontal heading of the wrist
  camera's optical axis (OpenCV ``+z``; if that is within ~11 deg of vertical, the
  camera's ``-y``, i.e. image-up, is used instead). So "towards the robot" is always
  about ``-x`` and the frame follows the robot, not the world.

**Trajectory representation** (targets, anchors and predictions), ``T x 9`` per mode:
step ``j`` (= ``j * dt`` s after t) is ``[d, r6(D)]`` with ``d = R_F^T (p_j - p_now) - b_j``
(m) and ``D = R_F^T (R_j R_now^T) R_F``, the grasp's rotation *since now*, expressed in F.
Back to the world: ``p_j = p_now + R_F (d + b_j)``, ``R_j = R_F D R_F^T R_now`` (D through
Gram-Schmidt, so always a rotation).

``b_j`` (T x 3, in F) is the **motion prior** (``FeatureConfig.prior``): zero for
``"none"``; for ``"object_cv"``, the displacement of the grasp under the object's
constant twist estimated from the observed object poses of the last ``prior_window`` s
(least-squares line with free intercept on the centre positions; least-squares slope of
the rotation vectors relative to the newest rotation): ``b_j = R_F^T (v tau + (exp(w tau)
- I) r)`` with ``tau = j dt`` and ``r`` the grasp position relative to the fitted object
centre; for ``"object_velocity"``, the same fit's linear velocity alone, ``b_j = R_F^T v
tau`` (the fitted angular rate, mostly noise over so short a window, left out). With
``prior_sighted`` either fit takes the sightings within ``prior_window`` s of the newest
one instead, so that an object out of view keeps its last seen velocity. The
network then predicts what the constant-velocity model misses (curvature, deceleration,
sway); anchors are clustered in the same residual space.

**Context tokens** (all in F, time in s relative to t; the history is resampled on the
grid ``t - i * history_dt``, ``i = 0 .. H-1``, taking the nearest sample within
``history_dt / 2``; grid points without one, or whose sample has a NaN/inf anywhere, are
masked out):

* camera history, H x 10: ``[t_rel, position (3), r6(R_F^T R_cam)]``;
* object history, H x 25: ``[t_rel, object position (3), r6 of the object's rotation since
  now (6), grasp position (3), r6 of the grasp's rotation since now (6), r6(R_F^T R_grasp)
  (6)]`` (the object-pose encoder also sees the fused-grasp history; rotations of past
  grasps are first flipped 180 deg about their approach axis when that is closer to now);
* grasp candidates of the newest frame, M x 10: ``[position (3), r6(R_F^T R_c) (6),
  score]``, each flipped like the grasps, the ``M`` best by score; missing ones masked.

Errors: an empty history, a missing ``camera_poses`` / ``object_poses`` or a non-finite
newest grasp / camera pose raise ``ValueError`` (nothing to anchor the frame on). A
history of one frame is valid (everything older is masked).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynamoma.kinematics.rotations import align_grasp_flip, matrix_to_r6, r6_to_matrix
from dynamoma.predict.baselines import carry_along_twist, fit_object_twist, fit_sighted_twist
from dynamoma.predict.interface import History, as_transforms

__all__ = ["FeatureConfig", "Frame", "Features", "encode_history", "world_to_frame", "frame_to_world", "stack_features"]

CAM_DIM, OBJ_DIM, CAND_DIM = 10, 25, 10
PRIORS = ("none", "object_cv", "object_velocity")


@dataclass(frozen=True)
class FeatureConfig:
    """``horizon`` predicted steps ``dt`` s apart; ``history_len`` history grid points
    ``history_dt`` s apart; at most ``max_candidates`` grasp candidates."""

    horizon: int = 8
    dt: float = 0.1
    history_len: int = 12
    history_dt: float = 0.04
    max_candidates: int = 16
    prior: str = "none"  # "none" | "object_cv" | "object_velocity" (module docstring)
    prior_window: float = 0.4  # s of object-pose history the prior is fitted on
    prior_sighted: bool = False  # fit on the sightings within prior_window s of the newest one

    def __post_init__(self) -> None:
        if self.prior not in PRIORS:
            raise ValueError(f"prior must be one of {PRIORS}, got {self.prior!r}")
        if not self.prior_window > 0:
            raise ValueError("prior_window must be positive (s)")


@dataclass
class Frame:
    """The reference frame F of one prediction (world): ``origin`` (3), ``R`` (3x3, F
    axes as columns), the newest grasp rotation ``R_now`` (3x3) and the motion prior
    ``prior`` (T x 3 in F, m; ``None`` = zero)."""

    origin: np.ndarray
    R: np.ndarray
    R_now: np.ndarray
    prior: np.ndarray | None = None


@dataclass
class Features:
    """Model inputs of one frame in the robot-centric ``frame``: camera and object histories
    (H rows, with a validity mask) and the candidate set (M rows, with a mask)."""

    camera: np.ndarray  # H x CAM_DIM
    obj: np.ndarray  # H x OBJ_DIM
    history_mask: np.ndarray  # H, True = valid
    candidates: np.ndarray  # M x CAND_DIM
    candidates_mask: np.ndarray  # M
    frame: Frame


def _heading_frame(T_cam: np.ndarray) -> np.ndarray:
    for axis in (T_cam[:3, 2], -T_cam[:3, 1]):
        h = np.array([axis[0], axis[1], 0.0])
        n = np.linalg.norm(h)
        if n > 0.2:
            x = h / n
            return np.stack([x, np.array([-x[1], x[0], 0.0]), np.array([0.0, 0.0, 1.0])], axis=1)
    return np.eye(3)


def object_cv_prior(trel: np.ndarray, objects: np.ndarray, grasp_pos: np.ndarray, cfg: FeatureConfig) -> np.ndarray:
    """World displacements (T x 3, m) of a point at ``grasp_pos`` moving rigidly with the
    object under its constant twist fitted to the last ``cfg.prior_window`` s of
    ``objects`` (N x 4 x 4 observed poses at times ``trel`` <= 0 s, newest last; see
    :func:`~dynamoma.predict.baselines.fit_object_twist`); with ``cfg.prior =
    "object_velocity"`` under its fitted linear velocity alone; with ``cfg.prior_sighted``
    fitted to the sightings within ``cfg.prior_window`` s of the newest one instead
    (:func:`~dynamoma.predict.baselines.fit_sighted_twist`). Too few samples give zero."""
    fit = (fit_sighted_twist if cfg.prior_sighted else fit_object_twist)(trel, objects, cfg.prior_window)
    if fit is None:
        return np.zeros((cfg.horizon, 3))
    if cfg.prior == "object_velocity":
        return fit[1] * (cfg.dt * np.arange(1, cfg.horizon + 1))[:, None]
    return carry_along_twist(fit, grasp_pos, cfg.horizon, cfg.dt)[0]


def encode_history(history: History, cfg: FeatureConfig = FeatureConfig()) -> Features:
    """Network inputs of one history (module docstring)."""
    n = len(history.times)
    if n == 0:
        raise ValueError("cannot predict from an empty history")
    if history.camera_poses is None or history.object_poses is None:
        raise ValueError("the learned predictors need camera_poses and object_poses in the History")
    cams = as_transforms(history.camera_poses)
    objs = as_transforms(history.object_poses)
    if len(cams) != n or len(objs) != n:
        raise ValueError("camera_poses and object_poses must have one entry per history time")
    g_now, T_cam_now = history.grasps[-1], cams[-1]
    if not (np.all(np.isfinite(g_now)) and np.all(np.isfinite(T_cam_now))):
        raise ValueError("the newest grasp and camera pose must be finite (history contains NaN or inf)")
    R_F = _heading_frame(T_cam_now)
    origin = g_now[:3].copy()
    R_now = r6_to_matrix(g_now[3:])
    frame = Frame(origin=origin, R=R_F, R_now=R_now)

    H = cfg.history_len
    t = history.times
    grid = t[-1] - cfg.history_dt * np.arange(H)[::-1]  # oldest first
    idx = np.clip(np.searchsorted(t, grid), 0, n - 1)
    prev = np.clip(idx - 1, 0, n - 1)
    idx = np.where(np.abs(t[prev] - grid) < np.abs(t[idx] - grid), prev, idx)
    near = np.abs(t[idx] - grid) <= cfg.history_dt / 2 + 1e-9
    finite = (
        np.all(np.isfinite(history.grasps), axis=1)
        & np.all(np.isfinite(cams.reshape(n, -1)), axis=1)
        & np.all(np.isfinite(objs.reshape(n, -1)), axis=1)
        & np.isfinite(t)
    )
    mask = near & finite[idx]
    mask[-1] = True  # the newest sample is the newest grid point, checked above
    if not finite[-1]:  # newest object pose non-finite: nothing about the object
        raise ValueError("the newest object pose must be finite (history contains NaN or inf)")
    sel = np.where(mask, idx, n - 1)  # masked rows are filled from the newest (ignored anyway)

    Rt = R_F.T
    cam = np.zeros((H, CAM_DIM))
    obj = np.zeros((H, OBJ_DIM))
    trel = t[sel] - t[-1]
    Tc, To, G = cams[sel], objs[sel], history.grasps[sel]
    cam[:, 0] = trel
    cam[:, 1:4] = (Tc[:, :3, 3] - origin) @ R_F
    cam[:, 4:10] = matrix_to_r6(Rt @ Tc[:, :3, :3], check=False)
    R_obj_now = objs[-1, :3, :3]
    obj[:, 0] = trel
    obj[:, 1:4] = (To[:, :3, 3] - origin) @ R_F
    obj[:, 4:10] = matrix_to_r6(Rt @ To[:, :3, :3] @ R_obj_now.T @ R_F, check=False)
    Rg = align_grasp_flip(r6_to_matrix(G[:, 3:], check=False), R_now, check=False)
    obj[:, 10:13] = (G[:, :3] - origin) @ R_F
    obj[:, 13:19] = matrix_to_r6(Rt @ Rg @ R_now.T @ R_F, check=False)
    obj[:, 19:25] = matrix_to_r6(Rt @ Rg, check=False)
    cam[~mask] = 0.0
    obj[~mask] = 0.0
    if cfg.prior != "none":
        frame.prior = object_cv_prior(trel[mask], To[mask], origin, cfg) @ R_F

    M = cfg.max_candidates
    cand = np.zeros((M, CAND_DIM))
    cmask = np.zeros(M, bool)
    c = history.candidates
    if c is not None and len(c):
        c = np.asarray(c, dtype=float)
        if c.ndim != 2 or c.shape[1] != 10:
            raise ValueError(f"candidates must be (M, 10), got {c.shape}")
        c = c[np.all(np.isfinite(c), axis=1)]
        c = c[np.argsort(-c[:, 9], kind="stable")][:M]
        k = len(c)
        if k:
            Rc = align_grasp_flip(r6_to_matrix(c[:, 3:9], check=False), R_now, check=False)
            cand[:k, 0:3] = (c[:, :3] - origin) @ R_F
            cand[:k, 3:9] = matrix_to_r6(Rt @ Rc, check=False)
            cand[:k, 9] = c[:, 9]
            cmask[:k] = True
    # The rows above skip the per-call checks (they cost more than the arithmetic): one
    # check here catches what they would have (e.g. a zero 6-D rotation gives NaN).
    if not (np.all(np.isfinite(obj)) and np.all(np.isfinite(cand))):
        raise ValueError("the history holds a degenerate rotation (a zero or parallel 6-D rotation)")
    return Features(cam.astype(np.float32), obj.astype(np.float32), mask, cand.astype(np.float32), cmask, frame)


def world_to_frame(traj_world: np.ndarray, frame: Frame) -> np.ndarray:
    """World 9-D poses (..., 9) -> the frame representation (module docstring).

    Each rotation is first flipped 180 deg about its approach axis if that is closer to
    ``R_now`` (a grasp and its flip are the same grasp)."""
    traj_world = np.asarray(traj_world, dtype=float)
    shp = traj_world.shape
    flat = traj_world.reshape(-1, 9)
    R = align_grasp_flip(r6_to_matrix(flat[:, 3:]), frame.R_now)
    d = (flat[:, :3] - frame.origin) @ frame.R - _prior_rows(frame, shp)
    D = frame.R.T @ R @ frame.R_now.T @ frame.R
    return np.concatenate([d, matrix_to_r6(D)], axis=1).reshape(shp)


def _prior_rows(frame: Frame, shape: tuple[int, ...]) -> np.ndarray | float:
    """The prior broadcast to the flattened rows of a (..., T, 9) array."""
    if frame.prior is None:
        return 0.0
    if len(shape) < 2 or shape[-2] != len(frame.prior):
        raise ValueError(f"trajectories must be (..., {len(frame.prior)}, 9) when the frame has a motion prior")
    return np.broadcast_to(frame.prior, shape[:-1] + (3,)).reshape(-1, 3)


def frame_to_world(traj_frame: np.ndarray, frame: Frame) -> np.ndarray:
    """The frame representation (..., 9) -> world 9-D poses (rotations re-orthonormalised)."""
    traj_frame = np.asarray(traj_frame, dtype=float)
    shp = traj_frame.shape
    flat = traj_frame.reshape(-1, 9)
    p = frame.origin + (flat[:, :3] + _prior_rows(frame, shp)) @ frame.R.T
    R = frame.R @ r6_to_matrix(flat[:, 3:], check=False) @ (frame.R.T @ frame.R_now)
    out = np.concatenate([p, matrix_to_r6(R, check=False)], axis=1)
    if not np.all(np.isfinite(out)):  # the one check (a degenerate 6-D rotation gives NaN)
        raise ValueError("frame_to_world: the trajectories hold NaN, inf or a degenerate 6-D rotation")
    return out.reshape(shp)


def stack_features(feats: list[Features]) -> dict[str, np.ndarray]:
    """Batch a list of features into arrays (B, ...)."""
    return {
        "camera": np.stack([f.camera for f in feats]),
        "obj": np.stack([f.obj for f in feats]),
        "history_mask": np.stack([f.history_mask for f in feats]),
        "candidates": np.stack([f.candidates for f in feats]),
        "candidates_mask": np.stack([f.candidates_mask for f in feats]),
    }


# --------------------------------------------------------------------------- augmentation
# Mirror about F's x-z plane (y -> -y): the world reflected through the vertical plane of the
# camera heading. Positions get S = diag(1, -1, 1); a rotation M expressed in F becomes the
# proper rotation S M S (relative rotations exactly; absolute ones with the body y axis
# negated, i.e. the same symmetric gripper / camera frame mirrored), whose r6 is
# [S c1, -S c2] = r6 * [1, -1, 1, -1, 1, -1]. Times, scores and masks are unchanged.
_POS_SIGN = np.array([1.0, -1.0, 1.0])
_R6_SIGN = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
_CAM_SIGN = np.concatenate([[1.0], _POS_SIGN, _R6_SIGN])
_OBJ_SIGN = np.concatenate([[1.0], _POS_SIGN, _R6_SIGN, _POS_SIGN, _R6_SIGN, _R6_SIGN])
_CAND_SIGN = np.concatenate([_POS_SIGN, _R6_SIGN, [1.0]])
_TRAJ_SIGN = np.concatenate([_POS_SIGN, _R6_SIGN])


def mirror_context(ctx: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The stacked features (:func:`stack_features`) of the mirrored scenes (y -> -y in F)."""
    out = dict(ctx)
    out["camera"] = (ctx["camera"] * _CAM_SIGN).astype(ctx["camera"].dtype)
    out["obj"] = (ctx["obj"] * _OBJ_SIGN).astype(ctx["obj"].dtype)
    out["candidates"] = (ctx["candidates"] * _CAND_SIGN).astype(ctx["candidates"].dtype)
    return out


def mirror_trajectories(traj: np.ndarray) -> np.ndarray:
    """Frame-relative trajectories (..., 9) of the mirrored scene (y -> -y in F)."""
    return (traj * _TRAJ_SIGN).astype(traj.dtype)
