"""Observation features of the whole-body policy (the paper's S_prop, S_grasp, S_pred,
S_vis), built from a DOMM observation and the base agent's own estimates.

Every pose is expressed in the *base frame* (origin on the floor under the base centre,
x forward, z up): the policy does not depend on where in the world the robot stands.
Positions of grasps and predictions are relative to the tcp (m); rotations are 6-D
(the first two columns of the matrix, :func:`dynamoma.kinematics.rotations.matrix_to_r6`).
A missing input (no grasp yet, the object never seen) is zeros with its flag at 0, never
NaN. Each group is a flat float32 vector, so any MLP (and rsl-rl's models) can read it:

* ``prop`` (:data:`PROP_DIM`): tcp position (3) and 6-D rotation (6), base velocity
  ``(v, omega)`` (2), arm joints (6), gripper opening (1), the base agent's phase one-hot
  (:data:`PHASES`, 5), object seen now (1), age of the object estimate (1, s, clipped),
  a grasp available (1);
* ``grasp``: ``n_grasps`` rows of (position 3, 6-D rotation 6, score 1, valid 1);
* ``pred``: the predicted trajectory (``horizon`` x 9), ``g_cur`` (9), ``g*`` (9),
  ``alpha`` (1), the close rule's vote (1) and ``n_modes`` confidences;
* ``vis``: the wrist depth average-pooled to ``depth_size`` (m, 0 = no return), camera
  mode only;
* ``object`` (:data:`OBJECT_DIM`): the tracked object's position relative to the tcp (3)
  and its velocity (3, m/s), base axes, and whether an estimate exists (1): the
  reachability state of the ReachMM baseline, with no grasp and no prediction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynamoma.kinematics.checks import all_finite
from dynamoma.kinematics.rotations import matrix_to_r6, r6_columns, r6_to_matrix
from dynamoma.policy.config import ObservationConfig

__all__ = ["OBJECT_DIM", "PHASES", "PROP_DIM", "BaseState", "FeatureBuilder", "base_frame"]

#: Phases of the hand-written agent (one-hot in ``prop``).
PHASES = ("search", "approach", "closing", "lift", "reopen")
PROP_DIM = 3 + 6 + 2 + 6 + 1 + len(PHASES) + 3
GRASP_ROW = 11
OBJECT_DIM = 7
_N_ARM = 6


@dataclass
class BaseState:
    """What the base agent knows this step (world frame): ``phase`` (one of
    :data:`PHASES`), ``g_cur`` (9) and ``g_star`` (9) or ``None`` without a grasp, the
    predicted ``trajectory`` (horizon x 9) or ``None``, ``alpha``, ``rule_close`` (the close
    rule's decision), ``confidences`` (K) or ``None``, ``object_age`` (s, inf before any
    sighting), ``object_position`` (3, the tracker's estimate now) or ``None`` and
    ``object_velocity`` (3, m/s)."""

    phase: str = "search"
    g_cur: np.ndarray | None = None
    g_star: np.ndarray | None = None
    trajectory: np.ndarray | None = None
    alpha: float = 1.0
    rule_close: bool = False
    confidences: np.ndarray | None = None
    object_age: float = float("inf")
    object_position: np.ndarray | None = None
    object_velocity: np.ndarray | None = None


def base_frame(q: np.ndarray) -> np.ndarray:
    """4x4 world pose of the base frame of configuration ``q = [x, y, theta, ...]``."""
    c, s = np.cos(q[2]), np.sin(q[2])
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = q[:2]
    return T


class FeatureBuilder:
    """Builds the feature groups (module docstring) of one robot, step by step.

    ``horizon``: the base predictor's trajectory length (steps); ``control_dt`` (s) for
    the base velocity (a finite difference of consecutive base poses). Call :meth:`reset`
    at each episode start.
    """

    def __init__(self, config: ObservationConfig, horizon: int, control_dt: float = 0.02) -> None:
        if horizon < 1 or not control_dt > 0:
            raise ValueError(f"need horizon >= 1 and control_dt > 0, got {horizon}, {control_dt}")
        self.config, self.horizon, self.control_dt = config, int(horizon), float(control_dt)
        self.reset()

    def reset(self) -> None:
        self._q_prev: np.ndarray | None = None
        self.base_velocity = np.zeros(2)

    # ------------------------------------------------------------------ sizes
    def dims(self) -> dict[str, int]:
        """Size of each group that is switched on."""
        c = self.config
        d = {}
        if c.prop:
            d["prop"] = PROP_DIM
        if c.grasp:
            d["grasp"] = c.n_grasps * GRASP_ROW
        if c.pred:
            d["pred"] = self.horizon * 9 + 9 + 9 + 2 + c.n_modes
        if c.vis:
            d["vis"] = c.depth_size[0] * c.depth_size[1]
        if c.object:
            d["object"] = OBJECT_DIM
        return d

    # ------------------------------------------------------------------ building
    def __call__(self, obs: dict, base: BaseState) -> dict[str, np.ndarray]:
        """The feature groups for this step (float32, finite)."""
        q = np.asarray(obs["q"], float)
        if self._q_prev is not None:
            self.base_velocity = _base_velocity(self._q_prev, q, self.control_dt)
        self._q_prev = q.copy()
        T_wb = base_frame(q)
        R_bw = T_wb[:3, :3].T
        T_tcp = np.asarray(obs["tcp_pose"], float)
        p_tcp = T_tcp[:3, 3]
        c = self.config
        out: dict[str, np.ndarray] = {}
        if c.prop:
            phase = np.zeros(len(PHASES))
            phase[PHASES.index(base.phase)] = 1.0
            age = min(base.object_age, c.max_age) if np.isfinite(base.object_age) else c.max_age
            out["prop"] = np.concatenate([
                R_bw @ (p_tcp - T_wb[:3, 3]), matrix_to_r6(R_bw @ T_tcp[:3, :3]), self.base_velocity,
                q[3:3 + _N_ARM], q[-1:], phase,
                [float(bool(obs["object_visible"][0])), age, float(base.g_cur is not None)],
            ])
        if c.grasp:
            out["grasp"] = self._grasps(obs, R_bw, p_tcp)
        if c.pred:
            rel = lambda g: _relative(g, R_bw, p_tcp)  # noqa: E731
            traj = np.zeros((self.horizon, 9)) if base.trajectory is None else rel(base.trajectory)
            if traj.shape != (self.horizon, 9):
                raise ValueError(f"base trajectory must be ({self.horizon}, 9), got {traj.shape}")
            conf = np.zeros(c.n_modes)
            if c.n_modes and base.confidences is not None:
                k = min(c.n_modes, len(base.confidences))
                conf[:k] = np.asarray(base.confidences, float)[:k]
            out["pred"] = np.concatenate([
                traj.ravel(),
                np.zeros(9) if base.g_cur is None else rel(base.g_cur),
                np.zeros(9) if base.g_star is None else rel(base.g_star),
                [base.alpha, float(base.rule_close)], conf,
            ])
        if c.vis:
            out["vis"] = _pool_depth(obs.get("depth"), c.depth_size)
        if c.object:
            if base.object_position is None:
                out["object"] = np.zeros(OBJECT_DIM)
            else:
                v = np.zeros(3) if base.object_velocity is None else np.asarray(base.object_velocity, float)
                out["object"] = np.concatenate([R_bw @ (np.asarray(base.object_position, float) - p_tcp), R_bw @ v, [1.0]])
        for k, v in out.items():
            if not np.isfinite(v).all():
                raise ValueError(f"policy feature group {k!r} is not finite (bad observation or base state)")
            out[k] = v.astype(np.float32)
        return out

    def _grasps(self, obs: dict, R_bw: np.ndarray, p_tcp: np.ndarray) -> np.ndarray:
        n = self.config.n_grasps
        rows = np.zeros((n, GRASP_ROW))
        feats = np.asarray(obs["grasp_features"], float)
        mask = np.asarray(obs["grasp_features_mask"], bool)
        g = feats[mask][:n]
        if len(g):
            rows[: len(g), :9] = _relative(g[:, :9], R_bw, p_tcp)
            rows[: len(g), 9] = g[:, 9]
            rows[: len(g), 10] = 1.0
        return rows.ravel()


def _relative(g: np.ndarray, R_bw: np.ndarray, p_tcp: np.ndarray) -> np.ndarray:
    """9-D world poses -> position relative to the tcp and 6-D rotation, base axes."""
    g = np.asarray(g, float)
    flat = g.reshape(-1, 9)
    out = np.empty((len(flat), 9))
    out[:, :3] = (flat[:, :3] - p_tcp) @ R_bw.T
    if len(flat) == 1:
        rot = np.einsum("ij,njk->nik", R_bw, r6_to_matrix(flat[:, 3:]))
    else:
        if not all_finite(flat[:, 3:]):
            raise ValueError("6-D rotation contains NaN or inf")
        # Only the first two columns (a 6-D rotation has no third), by the same einsum as
        # on whole matrices: the same numbers.
        x, y = r6_columns(flat[:, 3:])
        cols = np.empty((len(flat), 3, 2))
        cols[:, :, 0], cols[:, :, 1] = x, y
        rot = np.einsum("ij,njk->nik", R_bw, cols)
    out[:, 3:6], out[:, 6:] = rot[:, :, 0], rot[:, :, 1]
    return out.reshape(g.shape)


def _base_velocity(q0: np.ndarray, q1: np.ndarray, dt: float) -> np.ndarray:
    """``(v, omega)`` of the base between two configurations ``dt`` s apart."""
    dyaw = (q1[2] - q0[2] + np.pi) % (2 * np.pi) - np.pi
    mid = q0[2] + 0.5 * dyaw
    v = (np.cos(mid) * (q1[0] - q0[0]) + np.sin(mid) * (q1[1] - q0[1])) / dt
    return np.array([v, dyaw / dt])


def _pool_depth(depth: np.ndarray | None, size: tuple[int, int]) -> np.ndarray:
    if depth is None:
        raise ValueError("the policy's vis input needs the wrist depth (camera grasp source)")
    d = np.nan_to_num(np.asarray(depth, float), nan=0.0, posinf=0.0, neginf=0.0)
    h, w = size
    H, W = d.shape
    ys, xs = np.linspace(0, H, h + 1).astype(int), np.linspace(0, W, w + 1).astype(int)
    return np.array([[d[ys[i]:ys[i + 1], xs[j]:xs[j + 1]].mean() for j in range(w)] for i in range(h)]).ravel()
