"""DOMM+ settings (curved, speed_change, reversal): deterministic, smooth within the
stated bounds, starting ahead of the robot, and wrong for a constant-velocity model."""

import numpy as np
import pytest

from dynamoma.sim.motion import sample_motion
from dynamoma.sim.scenarios import DOMM_PLUS_SETTINGS, MAX_OBJECT_ACCELERATION, preset

DT = 0.01  # s, finite-difference step

#: m/s^3: bound on the jerk of a whole DOMM+ path (blends, wander and stand-off brake).
MAX_PATH_JERK = 4.0


def _derivatives(m, t_end, dt=DT):
    """Speed, |acceleration| and |jerk| by finite differences of ``position`` on [0, t_end]."""
    p = m.position(np.arange(0.0, t_end, dt))
    v = np.diff(p, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    j = np.diff(a, axis=0) / dt
    return (np.linalg.norm(x, axis=1) for x in (v, a, j))


@pytest.mark.parametrize("name", DOMM_PLUS_SETTINGS)
def test_deterministic_vectorised_and_ahead_of_the_robot(name):
    sc = preset(name)
    t = np.linspace(0.0, sc.duration, 301)
    for seed in range(20):
        a = sample_motion(sc, np.random.default_rng(seed))
        b = sample_motion(sc, np.random.default_rng(seed))
        pa = a.position(t)
        assert pa.shape == (301, 3) and np.array_equal(pa, b.position(t))
        assert a.position(t.reshape(7, 43)).shape == (7, 43, 3)
        np.testing.assert_allclose(a.position(t[37]), pa[37], atol=1e-12)
        np.testing.assert_allclose(a.pose(t[37])[:3, 3], pa[37], atol=1e-12)
        np.testing.assert_allclose(a.velocity(t[:5]).shape, (5, 3))
        p0 = pa[0]
        assert p0[0] >= sc.start_distance[0] - 1e-9 and sc.height[0] <= p0[2] <= sc.height[1]
        if name == "speed_change":  # starts to one side and crosses toward the other
            assert abs(p0[1]) >= sc.lateral_offset[0] and np.sign(a.direction[1]) == -np.sign(p0[1])
        else:  # starts on the robot's axis, heading toward it
            assert abs(np.degrees(np.arctan2(p0[1], p0[0]))) <= sc.heading_spread_deg / 2 + 1e-9
            toward = a.direction[:2] @ -p0[:2] / np.linalg.norm(p0[:2])
            assert toward >= np.cos(np.radians(sc.heading_spread_deg)) - 1e-9
    assert not np.array_equal(sample_motion(sc, np.random.default_rng(0)).position(t),
                              sample_motion(sc, np.random.default_rng(1)).position(t))


@pytest.mark.parametrize("name", DOMM_PLUS_SETTINGS)
def test_speed_acceleration_and_jerk_stay_bounded_for_seeds_0_to_199(name):
    sc = preset(name)
    worst = np.zeros(3)
    for seed in range(200):
        m = sample_motion(sc, np.random.default_rng(seed))
        worst = np.maximum(worst, [x.max() for x in _derivatives(m, sc.duration)])
    speed, acc, jerk = worst
    assert speed <= sc.speed[1] + 0.12  # wander adds up to 2 pi f A ~ 0.1 m/s
    assert acc <= MAX_OBJECT_ACCELERATION
    assert jerk <= MAX_PATH_JERK


@pytest.mark.parametrize("name", ["speed_change", "reversal"])
def test_blends_alone_respect_blend_acceleration_and_jerk(name):
    # Without wander and stand-off, the path is the blends only: their bounds are exact.
    sc = preset(name).replace(wander_lateral=0.0, wander_vertical=0.0, standoff_radius=0.0)
    for seed in range(30):
        _, acc, jerk = _derivatives(sample_motion(sc, np.random.default_rng(seed)), sc.duration)
        assert acc.max() <= sc.blend_acceleration * 1.01
        assert jerk.max() <= sc.blend_jerk * 1.02
        assert acc.max() > 0.3 * sc.blend_acceleration  # and they do change the velocity


def test_curved_turns_with_varying_radius_at_constant_speed():
    sc = preset("curved").replace(wander_lateral=0.0, wander_vertical=0.0, standoff_radius=0.0)
    for seed in range(20):
        m = sample_motion(sc, np.random.default_rng(seed))
        t = np.arange(0.0, sc.duration, 0.05)
        v = m.velocity(t)[:, :2]
        speed = np.linalg.norm(v, axis=1)
        assert np.ptp(speed) < 1e-6 and sc.speed[0] <= speed[0] <= sc.speed[1]
        heading = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
        kappa = np.gradient(heading, t) / speed  # path curvature, 1/m
        assert np.abs(kappa).max() <= sc.curvature[1] * 1.01  # turn radius at least 1 / curvature[1]
        assert np.abs(kappa).max() >= sc.curvature[0] * 0.6
        assert np.ptp(kappa) > 0.5 * np.abs(kappa).max()  # the radius varies


def test_speed_change_accelerates_brakes_and_stops_on_a_straight_line():
    sc = preset("speed_change").replace(wander_lateral=0.0, wander_vertical=0.0)
    stops = 0
    for seed in range(20):
        m = sample_motion(sc, np.random.default_rng(seed))
        t = np.arange(0.0, 12.0, 0.05)
        v = m.velocity(t)
        speed = np.linalg.norm(v, axis=1)
        along = v @ m.direction
        assert np.allclose(along, speed, atol=1e-6)  # straight, never backwards
        dv = np.diff(speed)
        assert dv.max() > 0.002 and dv.min() < -0.002  # speeds up and slows down
        assert speed.max() <= sc.speed[1] + 1e-6
        stops += bool((speed < 1e-3).any())
    assert 3 <= stops <= 19  # stop-and-go in some episodes, not all


def test_reversal_turns_back_toward_the_robot():
    sc = preset("reversal").replace(wander_lateral=0.0, wander_vertical=0.0)
    for seed in range(20):
        m = sample_motion(sc, np.random.default_rng(seed))
        t = np.arange(0.0, sc.duration, 0.05)
        v = m.velocity(t)[:, :2]
        cos = v @ v[0] / (np.linalg.norm(v, axis=1) * np.linalg.norm(v[0]) + 1e-12)
        assert cos.min() < -0.4  # at some point it moves back against its first heading
        r = np.hypot(*m.position(t)[:, :2].T)
        assert r.max() < 4.0  # and stays in front of the robot


@pytest.mark.parametrize("name", DOMM_PLUS_SETTINGS)
def test_a_constant_velocity_model_gets_domm_plus_wrong(name):
    """1 s constant-velocity extrapolation error (90th percentile over an episode's first
    10 s, median over seeds) is at least twice that of every paper setting."""
    def cv_error(sc):
        t = np.arange(0.5, 10.0, 0.1)
        errs = []
        for seed in range(30):
            m = sample_motion(sc, np.random.default_rng(seed))
            e = m.position(t + 1.0) - (m.position(t) + m.velocity(t) * 1.0)
            errs.append(np.percentile(np.linalg.norm(e[:, :2], axis=1), 90))
        return float(np.median(errs))

    paper = max(cv_error(preset(s)) for s in ("frontal", "lateral", "chasing"))
    assert cv_error(preset(name)) > 2.0 * paper


def test_standoff_brake_stops_smoothly_before_the_radius():
    sc = preset("frontal")
    free = sc.replace(standoff_radius=0.0)
    t = np.arange(0.0, sc.duration, 0.01)
    braked = 0
    for seed in range(40):
        m, f = sample_motion(sc, np.random.default_rng(seed)), sample_motion(free, np.random.default_rng(seed))
        assert np.hypot(*m.position(t)[:, :2].T).min() >= sc.standoff_radius
        if not np.isfinite(m.brake_start):
            np.testing.assert_array_equal(m.position(t), f.position(t))
            continue
        braked += 1
        before = t[t < m.brake_start]
        np.testing.assert_array_equal(m.position(before), f.position(before))  # same path up to the brake
        rest = m.brake_start + m.brake_time + np.linspace(0.1, 5.0, 50)
        np.testing.assert_allclose(np.ptp(m.path_time(rest)), 0.0, atol=1e-12)  # at rest on its path
        # only the wander moves it then
        wander_speed = 2 * np.pi * sc.wander_frequency[1] * (sc.wander_lateral + sc.wander_vertical)
        assert np.linalg.norm(m.velocity(rest), axis=1).max() <= wander_speed
        _, acc, _ = _derivatives(m, m.brake_start + m.brake_time + 1.0)
        assert acc.max() <= sc.standoff_deceleration + 0.3  # brake plus wander
    assert braked >= 10


def test_plot_paths_writes_a_figure(tmp_path):
    from dynamoma.sim.figures import plot_paths

    out = plot_paths(["curved"], seeds=range(2), out=tmp_path / "f" / "paths.png")
    assert out.is_file() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
