"""Model-based grasp-trajectory predictors: linear extrapolation, a Kalman filter and the
object-twist extrapolation.

The first two work on the history of the fused grasp ``g_cur`` in the world frame and
predict its next ``horizon`` poses at ``dt`` spacing under constant linear and angular
velocity (the paper's baselines). :class:`ObjectTwistExtrapolation` instead fits the
object's constant twist to the observed *object* poses and carries ``g_cur`` rigidly
along it; it is the learned predictor's motion prior (``FeatureConfig.prior``) on its own,
with (``twist``) or without (``velocity``) the fitted angular velocity.
Rotations are handled on SO(3) (log/exp maps), never componentwise, and every observed
rotation is first replaced by whichever of itself and its 180-degree flip about the
approach axis is closer to the current estimate (a parallel-jaw grasp's symmetry).

Too-short history: with one observation both predict a constant trajectory; with none
they raise ``ValueError``. NaNs in the history raise ``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynamoma.kinematics.rotations import align_grasp_flip, matrix_to_r6, r6_to_matrix, so3_exp, so3_log
from dynamoma.predict.interface import History, Prediction, as_transforms

__all__ = ["LinearExtrapolation", "KalmanFilterPredictor", "ObjectTwistExtrapolation", "fit_object_twist",
           "carry_along_twist", "rollout_constant_velocity"]


def _check(history: History) -> None:
    if len(history.times) == 0:
        raise ValueError("cannot predict from an empty history")
    if not np.all(np.isfinite(history.grasps)) or not np.all(np.isfinite(history.times)):
        raise ValueError("history contains NaN or inf")


def _aligned_rotations(grasps: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Rotations of the grasps, each flipped about +z if that is closer to ``reference``."""
    return align_grasp_flip(r6_to_matrix(grasps[:, 3:]), reference)


def rollout_constant_velocity(
    p: np.ndarray, v: np.ndarray, R: np.ndarray, w: np.ndarray, horizon: int, dt: float
) -> np.ndarray:
    """``horizon`` x 9 poses ``p + v j dt``, ``exp(w j dt) R`` for j = 1..horizon (world)."""
    j = np.arange(1, horizon + 1, dtype=float)[:, None] * dt
    pos = p + v * j
    rot = so3_exp(w[None, :] * j) @ R
    return np.concatenate([pos, matrix_to_r6(rot)], axis=1)


def _single(traj: np.ndarray) -> Prediction:
    return Prediction(trajectories=traj[None], confidences=np.ones(1), selected=0)


@dataclass
class LinearExtrapolation:
    """Least-squares linear and angular velocity over the last ``window`` observations,
    extrapolated from the newest one."""

    horizon: int = 8
    dt: float = 0.1
    window: int = 10

    def predict(self, history: History) -> Prediction:
        _check(history)
        t = history.times[-self.window :]
        g = history.grasps[-self.window :]
        R_last = r6_to_matrix(g[-1, 3:])
        R = _aligned_rotations(g, R_last)
        if len(t) < 2:
            v = w = np.zeros(3)
        else:
            tc = t - t[-1]
            # Least squares slope through the newest sample: x(t) = x_last + v t.
            denom = float(tc @ tc)
            v = tc @ (g[:, :3] - g[-1, :3]) / denom
            rel = so3_log(R @ R_last.T)  # world-frame rotation vectors relative to the newest
            w = tc @ rel / denom
        return _single(rollout_constant_velocity(g[-1, :3], v, R_last, w, self.horizon, self.dt))


@dataclass
class KalmanFilterPredictor:
    """Constant-velocity Kalman filters: one on position/velocity in R^3, one on rotation /
    angular velocity in the tangent space of SO(3) at the newest observation (rotation
    vectors from the log map, mapped back with the exp map). Noises are in SI units.

    The filter is re-run over the history at every call (histories are short), so the
    predictor itself holds no state and is safe to share between episodes.
    """

    horizon: int = 8
    dt: float = 0.1
    accel_noise: float = 0.5  # m/s^2, white acceleration density
    ang_accel_noise: float = 1.0  # rad/s^2
    pos_meas_noise: float = 0.01  # m
    rot_meas_noise: float = 0.05  # rad

    def _filter(self, times, meas, q_acc, r_meas):
        """Constant-velocity filters over H x F x 3 measurements (``F`` filters sharing
        the times: positions, rotation vectors), with per-filter noises ``q_acc``,
        ``r_meas`` (F,); returns each filter's value and rate at the last time (F x 3).

        The three axes of a filter share the model and the noises, so its 6 x 6 covariance
        stays ``kron(P2, I3)``: each filter runs on a 2 x 2 ``P2`` with a (2, 3) state
        [value; rate], the same numbers as the full filter (up to rounding). The filters
        are stepped together, state ``(2, F x 3)``: the same operations on each element
        as one filter at a time, in one pass over the history (bit for bit the same
        numbers on the machines measured).
        """
        n_f = meas.shape[1]
        r2, q2 = np.square(r_meas), np.square(q_acc)
        s = np.zeros((2, 3 * n_f))
        s[0] = meas[0].ravel()
        P = np.zeros((n_f, 2, 2))
        P[:, 0, 0], P[:, 1, 1] = r2, 1.0
        q2 = q2[:, None, None]
        z = meas.reshape(len(meas), 3 * n_f)
        axes = np.repeat(np.arange(n_f), 3)  # each filter's gain onto its three axes
        # Per step length (samples are mostly evenly spaced): F, F^T and the process noise.
        models: dict[float, tuple] = {}
        for k in range(1, len(times)):
            h = times[k] - times[k - 1]
            m = models.get(h)
            if m is None:
                F = np.array([[1.0, h], [0.0, 1.0]])
                m = models[h] = F, F.T, q2 * np.array([[h**3 / 3, h**2 / 2], [h**2 / 2, h]])
            F, Ft, Q = m
            s = F @ s
            P = F @ P @ Ft + Q
            K = P[:, :, 0] / (P[:, 0, 0] + r2)[:, None]  # (F, 2): each filter's gain
            s = s + K.T[:, axes] * (z[k] - s[0])
            P = P - K[:, :, None] * P[:, None, 0]  # (I - K H) P with H = [1 0]
        return s[0].reshape(n_f, 3), s[1].reshape(n_f, 3)

    def predict(self, history: History) -> Prediction:
        _check(history)
        t, g = history.times, history.grasps
        # Rotation vectors relative to the newest observation are small and continuous
        # over a short history: a linear filter on them is a filter on SO(3) in that chart.
        R_last = r6_to_matrix(g[-1, 3:])
        rel = so3_log(_aligned_rotations(g, R_last) @ R_last.T)
        (p, dtheta), (v, w) = self._filter(t, np.stack([g[:, :3], rel], axis=1),
                                           np.array([self.accel_noise, self.ang_accel_noise]),
                                           np.array([self.pos_meas_noise, self.rot_meas_noise]))
        R = so3_exp(dtheta) @ R_last
        return _single(rollout_constant_velocity(p, v, R, w, self.horizon, self.dt))


def fit_object_twist(trel: np.ndarray, objects: np.ndarray, window: float):
    """Constant twist of an object from its observed poses over the last ``window`` s.

    ``trel`` (N,): sample times relative to now (s, <= 0, increasing); ``objects`` (N, 4, 4)
    world poses. Returns ``(c0, v, w)``: the fitted centre position now (m, world), the
    linear velocity (m/s; least-squares line with free intercept, so the newest sample's
    noise does not set it) and the angular velocity (rad/s, world; least-squares slope
    through the newest rotation of the rotation vectors relative to it), or ``None`` with
    fewer than two samples in the window.
    """
    keep = trel >= -window - 1e-9
    tc, To = trel[keep], objects[keep]
    if len(tc) < 2 or np.ptp(tc) <= 0:
        return None
    # Least-squares line p = c0 + v t, in closed form (np.linalg.lstsq costs ten times more).
    P = To[:, :3, 3]
    tm, pm = tc.mean(), P.mean(axis=0)
    dt_ = tc - tm
    v = dt_ @ (P - pm) / float(dt_ @ dt_)
    c0 = pm - v * tm
    R_last = To[-1, :3, :3]
    rel = so3_log(To[:, :3, :3] @ R_last.T)
    tr = tc - tc[-1]
    w = tr @ rel / float(tr @ tr)
    return c0, v, w


def fresh_sightings(trel: np.ndarray, objects: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows of an observed object-pose history (times ``trel``, poses ``objects``: N x 4
    x 4 or N x 9, newest last) that are sightings: a pose equal to the one before it is the
    observation's copy of the last sighting while the object is not seen (or a sample
    resampled twice), and is dropped. Returns the kept ``(trel, objects)``."""
    keep = np.ones(len(objects), bool)
    keep[1:] = np.any(objects[1:] != objects[:-1], axis=tuple(range(1, objects.ndim)))
    return trel[keep], objects[keep]


def fit_sighted_twist(trel: np.ndarray, objects: np.ndarray, window: float):
    """:func:`fit_object_twist` on the :func:`fresh_sightings` within ``window`` s of the
    newest one, so that an object not seen for a while keeps the velocity it was last seen
    with (the rows since are copies of its last sighting, which would pull the fitted
    velocity to zero); ``c0`` is then the centre at that sighting."""
    t, o = fresh_sightings(trel, objects)
    return fit_object_twist(t - t[-1], o, window)


def carry_along_twist(fit, point: np.ndarray, horizon: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Displacements (horizon x 3, m) of a world ``point`` moving rigidly with an object of
    constant twist ``fit = (c0, v, w)`` (:func:`fit_object_twist`) at ``j dt`` s, j = 1..horizon,
    and the object's rotations over those times (horizon x 3 x 3, world)."""
    c0, v, w = fit
    tau = dt * np.arange(1, horizon + 1)[:, None]
    rots = so3_exp(w[None, :] * tau, check=False)
    return v * tau + (rots - np.eye(3)) @ (point - c0), rots


@dataclass
class ObjectTwistExtrapolation:
    """The newest ``g_cur`` carried rigidly along the object's constant twist, fitted to the
    observed object poses of the last ``window`` s (:func:`fit_object_twist`). Needs
    ``History.object_poses``; with one sample in the window it predicts a constant
    trajectory.

    ``spin = False`` leaves the fitted angular velocity out: the grasp moves with the
    object's fitted linear velocity only and keeps its rotation (the ``velocity``
    baseline). An angular rate fitted to rotations a few degrees noisy over a few tenths of
    a second is mostly noise, and the grasp's lever arm about the object's centre turns it
    into position error (docs/predict.md).

    ``sighted = True`` fits on the sightings within ``window`` s of the newest one
    (:func:`fit_sighted_twist`) instead of on the last ``window`` s of rows: an object out
    of view keeps moving at the velocity it was last seen with."""

    horizon: int = 8
    dt: float = 0.1
    window: float = 0.4
    spin: bool = True
    sighted: bool = False

    def predict(self, history: History) -> Prediction:
        _check(history)
        if history.object_poses is None:
            raise ValueError("ObjectTwistExtrapolation needs object_poses in the History")
        objs = as_transforms(history.object_poses)
        if len(objs) != len(history.times) or not np.all(np.isfinite(objs)):
            raise ValueError("object_poses must be finite, one per history time")
        g = history.grasps[-1]
        fit = (fit_sighted_twist if self.sighted else fit_object_twist)(history.times - history.times[-1], objs,
                                                                        self.window)
        R_now = r6_to_matrix(g[3:])
        if fit is None:
            return _single(rollout_constant_velocity(g[:3], np.zeros(3), R_now, np.zeros(3), self.horizon, self.dt))
        if not self.spin:
            return _single(rollout_constant_velocity(g[:3], fit[1], R_now, np.zeros(3), self.horizon, self.dt))
        disp, rots = carry_along_twist(fit, g[:3], self.horizon, self.dt)
        return _single(np.concatenate([g[:3] + disp, matrix_to_r6(rots @ R_now)], axis=1))
