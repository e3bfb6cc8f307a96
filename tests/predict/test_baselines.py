import numpy as np
import pytest

from dynamoma.kinematics.rotations import FLIP_Z, matrix_to_r6, r6_to_matrix, rotation_distance, so3_exp
from dynamoma.predict.baselines import KalmanFilterPredictor, LinearExtrapolation
from dynamoma.predict.interface import History, as_transforms


def _constant_velocity_history(n=10, dt=0.1, flip_every_other=False, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    p0, v = np.array([1.0, 0.2, 0.8]), np.array([-0.3, 0.1, 0.02])
    R0, w = so3_exp([0.1, 0.2, 0.3]), np.array([0.0, 0.0, 0.4])
    t = np.arange(n) * dt
    grasps = []
    for k, tk in enumerate(t):
        R = so3_exp(w * tk) @ R0
        if flip_every_other and k % 2:
            R = R @ FLIP_Z
        grasps.append(np.concatenate([p0 + v * tk + rng.normal(0, noise, 3), matrix_to_r6(R)]))

    def truth(tq):
        return p0 + v * tq, so3_exp(w * tq) @ R0

    return History(times=t, grasps=np.array(grasps)), truth


@pytest.mark.parametrize("cls", [LinearExtrapolation, KalmanFilterPredictor])
@pytest.mark.parametrize("flip", [False, True])
def test_constant_velocity_is_extrapolated(cls, flip):
    hist, truth = _constant_velocity_history(flip_every_other=flip)
    pred = cls(horizon=6, dt=0.1).predict(hist)
    assert pred.trajectories.shape == (1, 6, 9) and pred.selected == 0 and pred.confidences.sum() == 1
    tol_p, tol_r = (1e-9, 1e-9) if cls is LinearExtrapolation else (0.01, 0.02)
    for j, g in enumerate(pred.best, start=1):
        p, R = truth(hist.times[-1] + 0.1 * j)
        assert np.linalg.norm(g[:3] - p) < tol_p * (1 if cls is LinearExtrapolation else j)
        Rg = r6_to_matrix(g[3:])
        d = min(rotation_distance(Rg, R), rotation_distance(Rg, R @ FLIP_Z))
        assert d < tol_r * (1 if cls is LinearExtrapolation else j)


def test_kalman_filter_smooths_noise_better_than_raw_extrapolation():
    errs = {"lin": [], "kf": []}
    for seed in range(20):
        hist, truth = _constant_velocity_history(n=15, noise=0.01, seed=seed)
        p_true = truth(hist.times[-1] + 0.8)[0]
        errs["lin"].append(np.linalg.norm(LinearExtrapolation(horizon=8, window=2).predict(hist).best[-1, :3] - p_true))
        errs["kf"].append(np.linalg.norm(KalmanFilterPredictor(horizon=8).predict(hist).best[-1, :3] - p_true))
    assert np.mean(errs["kf"]) < np.mean(errs["lin"])


def test_kalman_filters_stepped_together_equal_each_run_alone():
    """The position and rotation filters share one pass over the history: the same
    numbers as each filter run on its own (bit for bit where the BLAS kernel rounds the
    2 x 6 and 2 x 3 products alike, as on the machines measured; the test allows the last
    digits), and as the textbook filter on the full 6-D state (value and rate of three
    axes) up to rounding."""
    kf = KalmanFilterPredictor()
    rng = np.random.default_rng(3)
    for _ in range(50):
        n = int(rng.integers(1, 40))
        t = np.cumsum(rng.uniform(0.01, 0.06, n))
        m = rng.normal(size=(n, 2, 3))
        q, r = np.array([0.5, 1.0]), np.array([0.01, 0.05])
        value, rate = kf._filter(t, m, q, r)
        for f in range(2):
            v1, r1 = kf._filter(t, m[:, f:f + 1], q[f:f + 1], r[f:f + 1])
            np.testing.assert_allclose(v1[0], value[f], rtol=1e-13, atol=1e-15)
            np.testing.assert_allclose(r1[0], rate[f], rtol=1e-13, atol=1e-15)
        # Textbook constant-velocity filter, state [x, y, z, vx, vy, vz], of the first one.
        x, P = np.r_[m[0, 0], np.zeros(3)], np.diag(np.r_[np.full(3, r[0] ** 2), np.ones(3)])
        Hm = np.hstack([np.eye(3), np.zeros((3, 3))])
        for k in range(1, n):
            h = t[k] - t[k - 1]
            F = np.block([[np.eye(3), h * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
            Q = q[0] ** 2 * np.kron([[h ** 3 / 3, h ** 2 / 2], [h ** 2 / 2, h]], np.eye(3))
            x, P = F @ x, F @ P @ F.T + Q
            K = P @ Hm.T @ np.linalg.inv(Hm @ P @ Hm.T + r[0] ** 2 * np.eye(3))
            x, P = x + K @ (m[k, 0] - Hm @ x), (np.eye(6) - K @ Hm) @ P
        np.testing.assert_allclose(value[0], x[:3], atol=1e-9)
        np.testing.assert_allclose(rate[0], x[3:], rtol=1e-7, atol=1e-7)


def test_short_and_bad_histories():
    one = History(times=[0.0], grasps=[np.r_[0.5, 0, 0.8, matrix_to_r6(np.eye(3))]])
    for cls in (LinearExtrapolation, KalmanFilterPredictor):
        traj = cls(horizon=4).predict(one).best
        assert np.allclose(traj, one.grasps[0])  # constant
        with pytest.raises(ValueError, match="empty"):
            cls().predict(History(times=np.zeros(0), grasps=np.zeros((0, 9))))
        bad = History(times=[0.0, 0.1], grasps=np.vstack([one.grasps, one.grasps]))
        bad.grasps[1, 0] = np.nan
        with pytest.raises(ValueError, match="NaN"):
            cls().predict(bad)
    with pytest.raises(ValueError, match="increasing"):
        History(times=[0.0, 0.0], grasps=np.zeros((2, 9)))


def test_object_twist_extrapolation_carries_the_grasp_with_the_object():
    from conftest import synthetic_sample

    from dynamoma.predict.baselines import ObjectTwistExtrapolation

    rng = np.random.default_rng(2)
    h, target = synthetic_sample(rng)  # constant twist, grasp offset from the object centre
    pred = ObjectTwistExtrapolation(horizon=8, dt=0.1, window=0.3).predict(h).best
    np.testing.assert_allclose(pred[:, :3], target[:, :3], atol=1e-8)
    assert max(rotation_distance(r6_to_matrix(a), r6_to_matrix(b)) for a, b in zip(pred[:, 3:], target[:, 3:])) < 1e-8
    # the rotation carries the offset grasp on an arc, which a straight line through g_cur misses
    lin = LinearExtrapolation(horizon=8, dt=0.1).predict(h).best
    assert np.linalg.norm(lin[-1, :3] - target[-1, :3]) > 1e-4
    with pytest.raises(ValueError, match="object_poses"):
        ObjectTwistExtrapolation().predict(History(times=h.times, grasps=h.grasps))
    one = History(times=h.times[-1:], grasps=h.grasps[-1:], object_poses=h.object_poses[-1:])
    assert np.allclose(ObjectTwistExtrapolation(horizon=3).predict(one).best, h.grasps[-1])


def test_the_velocity_baseline_leaves_the_objects_spin_out():
    """``spin=False``: the grasp moves with the object centre's fitted velocity and keeps
    its rotation; for an object that does not turn it is the twist extrapolation."""
    from conftest import synthetic_sample

    from dynamoma.predict.baselines import ObjectTwistExtrapolation

    rng = np.random.default_rng(2)
    h, target = synthetic_sample(rng)  # centre at constant velocity, the object spinning slowly
    o = as_transforms(h.object_poses)
    v = (o[-1, :3, 3] - o[0, :3, 3]) / (h.times[-1] - h.times[0])
    pred = ObjectTwistExtrapolation(horizon=8, dt=0.1, window=0.3, spin=False).predict(h).best
    np.testing.assert_allclose(pred[:, :3], h.grasps[-1, :3] + v * 0.1 * np.arange(1, 9)[:, None], atol=1e-9)
    np.testing.assert_allclose(pred[:, 3:], np.broadcast_to(h.grasps[-1, 3:], (8, 6)), atol=1e-12)
    assert np.abs(pred[:, :3] - target[:, :3]).max() > 1e-4  # the spin's arc is what it leaves out
    still = History(times=h.times, grasps=np.array([np.r_[g[:3], h.grasps[-1, 3:]] for g in h.grasps]),
                    object_poses=np.array([np.r_[T[:3, 3], matrix_to_r6(o[-1, :3, :3])] for T in o]))
    np.testing.assert_allclose(ObjectTwistExtrapolation(window=0.3, spin=False).predict(still).best,
                               ObjectTwistExtrapolation(window=0.3).predict(still).best, atol=1e-9)


def test_the_sighted_velocity_keeps_what_was_last_seen():
    """``sighted=True``: the rows that repeat the last sighting (the object out of view) are
    dropped and the velocity is fitted on the sightings before them, so an object that
    left the view 0.3 s ago keeps moving at its velocity; the 0.3 s of rows alone see it
    stand still. With every row a sighting the two are the same."""
    from dynamoma.predict.baselines import ObjectTwistExtrapolation, fresh_sightings

    v = np.array([0.4, -0.2, 0.05])
    t = np.arange(40) * 0.02 - 0.78
    seen = t <= -0.3  # out of view for the last 0.3 s: the observation repeats its last pose
    p = np.where(seen[:, None], t[:, None], t[seen][-1]) * v + np.array([1.0, 0.5, 0.8])
    r6 = np.tile(matrix_to_r6(so3_exp([0.1, 0.2, 0.3])), (len(t), 1))
    h = History(times=t, grasps=np.c_[p + [0.0, 0.03, 0.0], r6], object_poses=np.c_[p, r6])
    assert len(fresh_sightings(t, as_transforms(h.object_poses))[0]) == seen.sum()
    steps = 0.1 * np.arange(1, 9)[:, None]
    sighted = ObjectTwistExtrapolation(horizon=8, dt=0.1, window=0.25, spin=False, sighted=True).predict(h).best
    np.testing.assert_allclose(sighted[:, :3], h.grasps[-1, :3] + v * steps, atol=1e-9)
    rows = ObjectTwistExtrapolation(horizon=8, dt=0.1, window=0.25, spin=False).predict(h).best
    np.testing.assert_allclose(rows[:, :3], np.broadcast_to(h.grasps[-1, :3], (8, 3)), atol=1e-12)
    fresh = History(times=t, grasps=np.c_[t[:, None] * v, r6], object_poses=np.c_[t[:, None] * v + 0.1, r6])
    for spin in (False, True):
        np.testing.assert_array_equal(
            ObjectTwistExtrapolation(window=0.25, spin=spin, sighted=True).predict(fresh).best,
            ObjectTwistExtrapolation(window=0.25, spin=spin).predict(fresh).best)
