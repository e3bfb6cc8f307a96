import dataclasses

import numpy as np
import pytest

from dynamoma.sim.motion import check_motion, check_scenario, sample_motion
from dynamoma.sim.scenarios import PRESETS, SETTINGS, Scenario, load_scenario, preset, save_scenario

# Positions (m, world) at t = 0, 1, 2, 6 s of the presets that predate DOMM+, drawn with
# sample_motion(preset(name), default_rng(seed)) before the DOMM+ settings and the new
# scenario fields were added: the same seed must keep drawing the same path.
PINNED_TIMES = (0.0, 1.0, 2.0, 6.0)
PINNED = {
    ('frontal', 0): [
        [2.396503595109, -0.304962405009, 0.428681466755],
        [2.105091708545, -0.301784657519, 0.382203375812],
        [1.814299167193, -0.315134828067, 0.406858351230],
        [0.651600485804, -0.381117587422, 0.411475170112],
    ],
    ('frontal', 1): [
        [2.939973862140, 0.346914821447, 0.500911728904],
        [2.685566164679, 0.390000590587, 0.498452913237],
        [2.432106402303, 0.383020047671, 0.484170294596],
        [1.417966605982, 0.370982174779, 0.487615677466],
    ],
    ('frontal', 2): [
        [2.424888000452, -0.260055890548, 0.969958018416],
        [2.245317182717, -0.275154297348, 0.935607149086],
        [2.064981359793, -0.304295309339, 0.975357955748],
        [1.353067099000, -0.247777971351, 0.935302572931],
    ],
    ('lateral', 0): [
        [1.061872028258, -1.706635119600, 0.428681466755],
        [1.059980222678, -1.409029141724, 0.404257968925],
        [0.965450668272, -1.131761517086, 0.414742415762],
        [0.709754193694, 0.004186325593, 0.420150717217],
    ],
    ('lateral', 1): [
        [1.470278217796, 1.455915726005, 0.500911728904],
        [1.456826250254, 1.202705114279, 0.481465186920],
        [1.427621914780, 0.950127239878, 0.458269279378],
        [1.391507304166, -0.063425905620, 0.467734086325],
    ],
    ('lateral', 2): [
        [1.079094686048, -1.600050262983, 0.969958018416],
        [1.103259353004, -1.417375073392, 0.948544064669],
        [1.029328457632, -1.246495740046, 0.923906429072],
        [0.997118028447, -0.531291313083, 0.949916052664],
    ],
    ('chasing', 0): [
        [0.999851726435, -0.127234187242, 0.428681466755],
        [1.291263612999, -0.130411934732, 0.382203375812],
        [1.582056154351, -0.117061764184, 0.406858351230],
        [2.744754835740, -0.051079004829, 0.411475170112],
    ],
    ('chasing', 1): [
        [1.271364940463, 0.150020157320, 0.500911728904],
        [1.525772637924, 0.106934388181, 0.498452913237],
        [1.779232400300, 0.113914931097, 0.484170294596],
        [2.793372196621, 0.125952803988, 0.487615677466],
    ],
    ('chasing', 2): [
        [1.013584311418, -0.108701338248, 0.969958018416],
        [1.193155129153, -0.093602931448, 0.935607149086],
        [1.373490952077, -0.064461919457, 0.975357955748],
        [2.085405212870, -0.120979257445, 0.935302572931],
    ],
    ('handover_easy', 0): [
        [1.653482438545, -0.427748054805, 0.808194704787],
        [1.240189276414, -0.304828363540, 0.753002336001],
        [0.846021553842, -0.211347915972, 0.712272796728],
        [0.845636125671, -0.212837808687, 0.714075563880],
    ],
    ('handover_easy', 1): [
        [1.925799204454, 0.460903410171, 0.828831922544],
        [1.672951192643, 0.401231799406, 0.813056515649],
        [0.993568624620, 0.243529828003, 0.780376289522],
        [0.773859520974, 0.189765738483, 0.775440063454],
    ],
    ('handover_easy', 2): [
        [1.680295304273, -0.364598228246, 0.962845148119],
        [1.410989224206, -0.294446209714, 0.932670321052],
        [0.871261374987, -0.190892178625, 0.878939389894],
        [0.823361684771, -0.166836186887, 0.883308440187],
    ],
    ('handover_hard', 0): [
        [1.653482438545, -0.427748054805, 0.808194704787],
        [1.161633331526, -0.327568425408, 0.699860662957],
        [1.256310211933, -0.147591355718, 0.702980096066],
        [1.690141327303, -0.504604820510, 0.708388397521],
    ],
    ('handover_hard', 1): [
        [1.925799204454, 0.460903410171, 0.828831922544],
        [1.602079419966, 0.296140519210, 0.793095698112],
        [1.008844661960, 0.411087363330, 0.744523489047],
        [1.485879453753, 0.283187985998, 0.753321635068],
    ],
    ('handover_hard', 2): [
        [1.680295304273, -0.364598228246, 0.962845148119],
        [1.288402719866, -0.322916084400, 0.893804359395],
        [1.152842456798, -0.111538339012, 0.843937506094],
        [1.528392944488, -0.374574719001, 0.869947129686],
    ],
}


@pytest.mark.parametrize("key", sorted(PINNED))
def test_existing_presets_draw_the_same_paths_as_before(key):
    name, seed = key
    m = sample_motion(preset(name), np.random.default_rng(seed))
    np.testing.assert_allclose(m.position(np.array(PINNED_TIMES)), PINNED[key], rtol=0, atol=1e-9)
    for t, p in zip(PINNED_TIMES, PINNED[key]):  # scalar t gives the same numbers
        np.testing.assert_allclose(m.position(t), p, rtol=0, atol=1e-9)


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


def test_speed_and_episode_bounds_are_the_robots(tmp_path):
    with pytest.raises(ValueError, match=r"'speed'.*\[0.0, 1.0\].*base drives at most 1.0 m/s"):
        Scenario(speed=(0.1, 1.2))
    Scenario(speed=(0.1, 1.0), start_distance=(3.0, 3.0))  # the bound itself is fine
    with pytest.raises(ValueError, match="'episode_steps'.*10000"):
        Scenario(episode_steps=10_001)
    with pytest.raises(ValueError, match="'wander_frequency'.*2.0"):
        Scenario(wander_frequency=(0.1, 3.0))
    with pytest.raises(ValueError, match="'sway_frequency'"):
        Scenario(sway_frequency=2.5)


@pytest.mark.parametrize("text, field", [
    ("speed = [true, 0.3]", "speed"),
    ("wander_lateral = true", "wander_lateral"),
    ("episode_steps = true", "episode_steps"),
    ("seed = false", "seed"),
    ("mask_erosion_px = true", "mask_erosion_px"),
    ('lateral_side = 1', "lateral_side"),
    ('name = 3', "name"),
])
def test_a_bool_is_not_a_number_and_types_are_checked(tmp_path, text, field):
    f = tmp_path / "bad.toml"
    f.write_text(text + "\n")
    with pytest.raises(ValueError, match=f"'{field}'"):
        load_scenario(f)


def test_bools_are_rejected_in_code_too():
    with pytest.raises(ValueError, match="'speed'.*not booleans"):
        Scenario(speed=(True, 0.3))
    with pytest.raises(ValueError, match="'frame_dropout'.*not a boolean"):
        Scenario(frame_dropout=False)
    assert Scenario(speed=(0, 0.5)).speed == (0.0, 0.5) and isinstance(Scenario(speed=(0, 0.5)).speed[0], float)


def test_a_file_is_named_for_its_setting(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('setting = "chasing"\n')
    assert load_scenario(f).name == "chasing"
    f.write_text('preset = "lateral"\nspeed = [0.1, 0.2]\n')
    assert load_scenario(f).name == "lateral"
    f.write_text('setting = "chasing"\nname = "mine"\n')
    assert load_scenario(f).name == "mine"
    assert Scenario(setting="reversal").name == "reversal" and Scenario().name == "frontal"


def test_worst_case_of_the_ranges_is_checked_at_construction(tmp_path):
    # A low path with large vertical wander would go through the floor.
    f = tmp_path / "low.toml"
    f.write_text("height = [0.1, 0.2]\nwander_vertical = 0.35\n")
    with pytest.raises(ValueError, match="'wander_vertical'.*below the minimum 0.05"):
        load_scenario(f)
    with pytest.raises(ValueError, match="'height'"):
        Scenario(height=(0.01, 0.5))
    # Too close to stop before the stand-off radius, meet point inside it.
    with pytest.raises(ValueError, match="'start_distance'.*needs"):
        Scenario(setting="frontal", start_distance=(0.6, 0.8))
    with pytest.raises(ValueError, match="'meet_distance'.*stand-off"):
        preset("handover_easy").replace(meet_distance=(0.4, 0.6))
    with pytest.raises(ValueError, match="'meet_distance'.*start_distance"):
        preset("handover_easy").replace(meet_distance=(0.8, 1.7))
    with pytest.raises(ValueError, match="'curvature'"):
        preset("curved").replace(speed=(0.2, 0.7), curvature=(1.0, 4.0))


def test_whole_path_check_names_the_field():
    sc = preset("frontal")
    m = sample_motion(sc, np.random.default_rng(0))
    check_motion(m, sc.duration)
    with pytest.raises(ValueError, match="'height'"):
        check_motion(dataclasses.replace(m, start=np.array([2.4, 0.0, 0.03])), sc.duration)
    with pytest.raises(ValueError, match="'wander_vertical'.*below the minimum"):
        check_motion(dataclasses.replace(m, wander_amp=np.array([0.0, 0.45])), sc.duration)
    # Without the stand-off brake, some frontal paths run through the robot's start position.
    free = sc.replace(standoff_radius=0.0)
    closest = [np.hypot(*sample_motion(free, np.random.default_rng(s)).position(np.arange(0, 18, 0.01))[:, :2].T).min()
               for s in range(10)]
    assert min(closest) < 0.2
    bad = sample_motion(free, np.random.default_rng(int(np.argmin(closest))))
    with pytest.raises(ValueError, match="'start_distance'.*stand-off radius 0.5"):
        check_motion(bad, sc.duration)
    # A handover carried at a mean 0.6 m/s peaks above what the base can follow.
    with pytest.raises(ValueError, match=r"'speed'.*1.0 m/s"):
        check_scenario(preset("handover_easy").replace(speed=(0.6, 0.6)), episodes=3)


def test_loader_checks_the_whole_path(tmp_path):
    f = tmp_path / "fast_handover.toml"
    f.write_text('preset = "handover_easy"\nspeed = [0.6, 0.6]\n')
    with pytest.raises(ValueError, match=r"fast_handover.toml.*seed 0.*'speed'"):
        load_scenario(f)


@pytest.mark.parametrize("name", SETTINGS)
def test_every_preset_keeps_height_standoff_and_speed_for_seeds_0_to_199(name):
    sc = preset(name)
    check_scenario(sc.replace(seed=0), episodes=200)
    t = np.arange(0.0, sc.duration, 0.01)
    closest = min(np.hypot(*sample_motion(sc, np.random.default_rng(s)).position(t)[:, :2].T).min() for s in range(200))
    assert closest >= sc.standoff_radius


def test_hard_coded_numbers_are_scenario_data():
    easy, hard = preset("handover_easy"), preset("handover_hard")
    assert easy.meet_distance == (0.75, 0.9) and hard.meet_distance == (1.0, 1.2)
    assert (hard.retreat_speed_ratio, hard.retreat_distance, hard.sway_ramp_time) == (0.3, 0.6, 1.0)
    sc = Scenario()
    assert (sc.obs_position_noise, sc.obs_rotation_noise_deg, sc.candidate_position_noise) == (0.005, 1.0, 0.005)
    assert (sc.mask_erosion_px, sc.frame_dropout, sc.min_visible_pixels, sc.lateral_side) == (0, 0.0, 20, "random")
    for seed in range(5):  # the meet point follows meet_distance
        m = sample_motion(easy.replace(meet_distance=(0.8, 0.8)), np.random.default_rng(seed))
        assert np.hypot(*m.meet_point[:2]) == pytest.approx(0.8)
    # Retreat: at most retreat_distance; sway ramps in over sway_ramp_time.
    normal = lambda m: np.array([-m.direction[1], m.direction[0], 0.0])  # noqa: E731
    still = hard.replace(wander_lateral=0.0, wander_vertical=0.0)
    short = sample_motion(still.replace(retreat_distance=0.2), np.random.default_rng(0))
    full = sample_motion(still, np.random.default_rng(0))
    t_end = short.approach_time + 30.0
    back = lambda m: -(m.position(t_end) - m.meet_point) @ m.direction  # noqa: E731
    assert back(short) == pytest.approx(0.2, abs=1e-9) and back(full) == pytest.approx(0.6, abs=1e-9)
    slow = sample_motion(still.replace(sway_ramp_time=4.0), np.random.default_rng(0))
    t = np.linspace(0.0, 0.6, 50)
    sway_slow = (slow.position(t) - slow.meet_point) @ normal(slow)
    sway_full = (full.position(t) - full.meet_point) @ normal(full)
    assert np.abs(sway_slow).max() < 0.5 * np.abs(sway_full).max()  # a slower ramp sways less at first


@pytest.mark.parametrize("field, value", [
    ("frame_dropout", 1.0), ("frame_dropout", -0.1), ("min_visible_pixels", 0), ("min_visible_pixels", 10**6),
    ("mask_erosion_px", -1), ("mask_erosion_px", 11), ("candidate_position_noise", -0.001),
    ("candidate_position_noise", 0.5), ("obs_position_noise", 0.2), ("obs_rotation_noise_deg", 45.0),
    ("lateral_side", "top"), ("blend_acceleration", 2.0), ("blend_acceleration", 0.0), ("standoff_radius", -1.0),
    ("sway_ramp_time", 0.0), ("stop_probability", 1.5), ("turn_angle_deg", (90.0, 200.0)), ("turn_period", (0.5, 2.0)),
])
def test_new_fields_are_validated(field, value):
    with pytest.raises(ValueError, match=f"'{field}'"):
        Scenario(**{field: value})


def test_lateral_side_fixes_the_side_and_keeps_the_other_draws():
    sc = preset("lateral")
    for seed in range(20):
        left = sample_motion(sc.replace(lateral_side="left"), np.random.default_rng(seed))
        right = sample_motion(sc.replace(lateral_side="right"), np.random.default_rng(seed))
        rand = sample_motion(sc, np.random.default_rng(seed))
        assert left.start[1] > 0 > right.start[1] and left.direction[1] < 0 < right.direction[1]
        assert left.start[1] == -right.start[1] and left.start[0] == right.start[0]
        same = left if rand.start[1] > 0 else right
        np.testing.assert_array_equal(same.position(np.linspace(0, 10, 11)), rand.position(np.linspace(0, 10, 11)))


def test_round_trip_with_new_fields(tmp_path):
    sc = preset("speed_change").replace(
        name='my "quoted" \\ name', lateral_side="left", frame_dropout=0.1, mask_erosion_px=2,
        min_visible_pixels=50, candidate_position_noise=0.01, obs_rotation_noise_deg=2.5, meet_distance=(0.8, 0.9),
        segment_time=(1.0, 2.0), stop_probability=0.5, standoff_radius=0.45, seed=7,
    )
    path = save_scenario(sc, tmp_path / "s.toml")
    back = load_scenario(path)
    assert back == sc and back.lateral_side == "left" and back.name == 'my "quoted" \\ name'
    for name in PRESETS:
        assert load_scenario(save_scenario(PRESETS[name], tmp_path / f"{name}.toml"), check_episodes=2) == PRESETS[name]
    y = tmp_path / "s.yaml"
    y.write_text("preset: lateral\nlateral_side: right\nframe_dropout: 0.2\nmin_visible_pixels: 40\n")
    loaded = load_scenario(y)
    assert (loaded.lateral_side, loaded.frame_dropout, loaded.min_visible_pixels) == ("right", 0.2, 40)


def test_docs_table_lists_every_field_with_its_default():
    from pathlib import Path

    from dynamoma.sim.scenarios import _toml_value

    text = (Path(__file__).parents[2] / "docs" / "domm.md").read_text()
    table = text[text.index("### Scenario fields"):]
    rows = {}
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0].startswith("`") and cells[1].startswith("`"):
            rows[cells[0].strip("`")] = cells[1].strip("`")
    fields = dataclasses.fields(Scenario)
    assert list(rows) == [f.name for f in fields]
    for f in fields:
        assert rows[f.name] == _toml_value(f.default), f.name
