import numpy as np
import pytest

from dynamoma.sim.motion import sample_motion
from dynamoma.sim.scenarios import PRESETS, Scenario, load_scenario, preset, save_scenario


@pytest.mark.parametrize("name", ["frontal", "lateral", "chasing"])
def test_settings_move_in_their_named_direction_at_configured_speed(name):
    sc = preset(name)
    for seed in range(30):
        m = sample_motion(sc, np.random.default_rng(seed))
        p0, p1 = m.position(0.0), m.position(4.0)
        radial0, radial1 = np.linalg.norm(p0[:2]), np.linalg.norm(p1[:2])
        mean_speed = np.linalg.norm(p1[:2] - p0[:2]) / 4.0
        assert sc.speed[0] - 0.03 <= mean_speed <= sc.speed[1] + 0.03
        assert sc.height[0] - 0.06 <= p0[2] <= sc.height[1] + 0.06
        if name == "frontal":
            assert p0[0] > 2.0 and abs(np.degrees(np.arctan2(p0[1], p0[0]))) <= 15
            assert m.direction[0] < -np.cos(np.radians(23))  # toward the robot, within the spread
            assert radial1 < radial0
        elif name == "chasing":
            assert m.direction[0] > np.cos(np.radians(23)) and radial1 > radial0
        else:  # across the robot's axis, toward the other side
            assert abs(m.direction[1]) > np.cos(np.radians(16)) and np.sign(m.direction[1]) == -np.sign(p0[1])


def test_motion_is_deterministic_and_smooth():
    sc = preset("lateral")
    a = sample_motion(sc, np.random.default_rng(3))
    b = sample_motion(sc, np.random.default_rng(3))
    ts = np.linspace(0, 18, 901)
    assert np.array_equal(a.position(ts), b.position(ts))
    steps = np.linalg.norm(np.diff(a.position(ts), axis=0), axis=1)
    assert steps.max() < 0.02 * 0.6  # no jumps: below 0.6 m/s at 50 Hz
    # Wander is small and multi-directional: z varies a few cm, rotation is slow.
    z = a.position(ts)[:, 2]
    assert 0.005 < z.max() - z.min() < 0.1
    R0, R1 = a.rotation(0.0), a.rotation(1.0)
    ang = np.degrees(np.arccos((np.trace(R0.T @ R1) - 1) / 2))
    assert 0 < ang <= sc.rotation_rate_deg + 1e-6


def test_handover_easy_holds_and_hard_backs_off_and_sways():
    easy = sample_motion(preset("handover_easy"), np.random.default_rng(0))
    t_meet = easy.approach_time
    assert np.linalg.norm(easy.position(t_meet + 3.0)[:2]) < 1.0
    assert np.linalg.norm(easy.position(t_meet + 3.0) - easy.position(t_meet + 1.0)) < 0.05
    hard = sample_motion(preset("handover_hard"), np.random.default_rng(0))
    normal = np.array([-hard.direction[1], hard.direction[0], 0])
    assert np.ptp(hard.position(np.linspace(0.0, 2.5, 200)) @ normal) > 0.15  # sways from the start
    ts = hard.approach_time + np.linspace(1.0, 6.0, 200)
    p = hard.position(ts)
    assert np.ptp(p @ normal) > 0.15  # and while backing off
    assert np.linalg.norm(p[-1, :2]) > np.linalg.norm(hard.position(hard.approach_time)[:2]) + 0.1


def test_scenario_file_round_trip(tmp_path):
    sc = PRESETS["lateral"].replace(speed=(0.2, 0.3), objects=("003_cracker_box",), seed=5)
    path = save_scenario(sc, tmp_path / "s.toml")
    assert load_scenario(path) == sc
    y = tmp_path / "s.yaml"
    y.write_text("preset: chasing\nspeed: [0.1, 0.2]\nepisode_steps: 300\n")
    loaded = load_scenario(y)
    assert loaded.setting == "chasing" and loaded.speed == (0.1, 0.2) and loaded.episode_steps == 300


def test_scenario_file_errors_name_the_field(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('preset = "frontal"\nsped = [0.1, 0.2]\n')
    with pytest.raises(ValueError, match="'sped'.*did you mean 'speed'"):
        load_scenario(f)
    f.write_text("speed = [-0.1, 0.2]\n")
    with pytest.raises(ValueError, match="'speed'.*negative"):
        load_scenario(f)
    f.write_text('episode_steps = "long"\n')
    with pytest.raises(ValueError, match="'episode_steps'"):
        load_scenario(f)
    f.write_text("speed = [0.1, 0.2\n")
    with pytest.raises(ValueError, match="cannot parse"):
        load_scenario(f)
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "none.toml")
    with pytest.raises(ValueError, match="unknown scenario preset"):
        preset("sideways")
    with pytest.raises(ValueError, match="'setting'"):
        Scenario(setting="diagonal")
