"""End-to-end behaviour of the DOMM environment (closed-loop grasping) and the
model-based controllers."""

import numpy as np
import pytest

from dynamoma.agents import AGENTS, make_agent
from dynamoma.sim.env import Action, DommEnv
from dynamoma.sim.evaluation import OUTCOMES
from dynamoma.sim.scenarios import preset

OBJECTS = ("043_phillips_screwdriver", "077_rubiks_cube")
# Every observation key; nothing else may appear (ground truth lives in info only).
OBS_KEYS = {
    "q", "tcp_pose", "camera_pose", "object_pose", "object_position", "object_visible", "object_age",
    "frame_valid", "candidates", "candidates_mask", "g_cur", "g_cur_valid", "grasp_features",
    "grasp_features_mask", "time",
}


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("grasps"))


def _static(steps=400, objects=OBJECTS):
    return preset("frontal").replace(
        name="static", speed=(0.0, 0.0), rotation_rate_deg=0.0, wander_lateral=0.0, wander_vertical=0.0,
        start_distance=(1.1, 1.3), height=(0.6, 1.0), objects=objects, episode_steps=steps,
    )


def _agent(name):
    """An agent by name; the policy and its variants with a fixed small residual (the test
    needs no trained weights)."""
    from dynamoma.agents.rl import RLAgent
    from dynamoma.policy.variants import variant_policy

    if issubclass(AGENTS[name], RLAgent):
        return AGENTS[name](policy=lambda f: np.full(9, 0.1), config=variant_policy(name))
    return make_agent(name)


def _run(env, agent, seed, use_info=True):
    obs, info = env.reset(seed=seed)
    agent.reset()
    targets = []
    while True:
        a = agent.act(obs, info if use_info else None)
        targets.append(np.asarray(a["tcp_target"], float).copy())
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            return info["result"], np.array(targets)


def _hold_pose(env):
    return env.robot.pose("tcp", env.world.q())


@pytest.mark.parametrize("source", ["annotations", "camera"])
def test_same_seed_same_episode(cache, source):
    env = DommEnv(_static(60).replace(speed=(0.2, 0.3), setting="lateral", name="lat"), grasp_source=source, cache_dir=cache)
    runs = []
    for _ in range(2):
        obs, info = env.reset(seed=3)
        first = {k: v.copy() for k, v in obs.items()}
        agent = make_agent("kf")
        agent.reset()
        tcps = []
        for _ in range(20):
            obs, *_, info = env.step(agent.act(obs, info))
            tcps.append(obs["tcp_pose"].copy())
        runs.append((first, np.array(tcps), info["object"]))
    (a, ta, oa), (b, tb, ob) = runs
    assert oa == ob and set(a) == set(b)
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True), k
    # Equal up to floating-point rounding: vectorised sums in numpy and the solvers can
    # round the last bit differently with the memory alignment of fresh arrays.
    assert np.abs(ta - tb).max() < 1e-9
    obs_other, _ = env.reset(seed=4)
    assert not np.array_equal(obs_other["object_pose"], a["object_pose"], equal_nan=True)


def test_observation_carries_no_ground_truth(cache):
    env = DommEnv(preset("lateral").replace(objects=OBJECTS[:1]), grasp_source="annotations", cache_dir=cache)
    obs, info = env.reset(seed=1)
    assert set(obs) == OBS_KEYS and set(obs) <= set(env.observation_space.spaces)
    seen_stale, seen = False, False
    for _ in range(400):
        obs, *_, info = env.step({"tcp_target": _hold_pose(env)})
        if obs["object_visible"][0]:
            # observed with noise: never the true pose itself
            assert not np.allclose(obs["object_pose"], info["true_object_pose"], atol=1e-6)
            assert obs["object_age"][0] == 0.0
            seen = True
        elif np.isfinite(obs["object_pose"]).all():
            seen_stale = True  # the last sighting, with its age
            assert obs["object_age"][0] > 0.0
        else:
            assert obs["object_age"][0] == np.inf and not obs["g_cur_valid"][0]
    # a lateral object starts out of view and crosses it
    assert seen


def test_agents_need_no_info(cache):
    """Every agent but the oracle gives the same episode with and without ``info``."""
    sc = preset("frontal").replace(objects=OBJECTS[:1], episode_steps=120, start_distance=(1.4, 1.5))
    env = DommEnv(sc, grasp_source="annotations", cache_dir=cache)
    for name in sorted(set(AGENTS) - {"oracle", "dynamoma"}) + ["dynamoma"]:
        (r1, t1), (r2, t2) = (_run(env, _agent(name), seed=1, use_info=u) for u in (True, False))
        # equal up to rounding (torch and numpy may round the last bit differently)
        assert np.abs(t1 - t2).max() < 1e-6 and r1.outcome == r2.outcome, name
    with pytest.raises(ValueError, match="info"):
        _run(env, make_agent("oracle"), seed=1, use_info=False)


def test_closing_far_away_holds_nothing_and_never_closing_scores_nothing(cache):
    env = DommEnv(_static(80).replace(start_distance=(2.4, 2.6)), grasp_source="annotations", cache_dir=cache)
    env.reset(seed=0)
    r = None
    while r is None:  # close at once, 1.5 m from the object, and keep the arm still
        _, _, term, trunc, info = env.step({"tcp_target": _hold_pose(env), "close": True})
        r = info.get("result")
    assert r.closed and r.steps == 1 and not (r.grasp or r.gaze or r.hold) and r.outcome == "no_grip"
    env.reset(seed=0)
    r = None
    while r is None:
        *_, info = env.step({"tcp_target": _hold_pose(env)})
        r = info.get("result")
    assert not (r.closed or r.grasp or r.gaze or r.grasp_strict or r.hold)
    assert r.outcome == "no_close" and r.steps == 80 and r.episode_steps == 80 and np.isnan(r.pos_error)


def test_oracle_grasps_lifts_and_holds_a_still_object(cache):
    env = DommEnv(_static(500), grasp_source="annotations", cache_dir=cache)
    results = [_run(env, make_agent("oracle"), seed)[0] for seed in range(6)]
    held = [r for r in results if r.hold]
    assert len(held) >= 4, [(r.object, r.outcome, r.pos_error) for r in results]
    for r in held:  # a hold needs a close on an annotated grasp, a release and a lift
        assert r.closed and r.release_step is not None and r.steps < r.release_step < r.episode_steps
    assert all(r.outcome in OUTCOMES for r in results)


@pytest.mark.parametrize("setting", ["frontal", "lateral", "chasing", "handover_easy", "handover_hard"])
def test_every_controller_runs_closed_loop(cache, setting):
    sc = preset(setting).replace(objects=OBJECTS[:1], episode_steps=40)
    env = DommEnv(sc, grasp_source="annotations", cache_dir=cache)
    for name in AGENTS:
        r, targets = _run(env, _agent(name), seed=1)
        assert r.episode_steps <= 40 and r.setting == sc.name and r.outcome in OUTCOMES
        assert np.isfinite(targets).all()


def test_bad_search_parameters_are_refused():
    for bad in (dict(search_grow=0.0), dict(search_period=-1.0), dict(search_start=5.0), dict(search_start=-0.1),
                dict(search_gain=0.0), dict(search_pitch_max=-0.1)):
        with pytest.raises(ValueError, match="search"):
            make_agent("kf", **bad)


def test_bad_input(cache):
    with pytest.raises(KeyError, match="unknown object"):
        DommEnv(preset("frontal").replace(objects=("no_such_thing",)), cache_dir=cache)
    with pytest.raises(ValueError, match="grasp_source"):
        DommEnv("frontal", grasp_source="lidar")
    env = DommEnv(_static(), grasp_source="annotations", cache_dir=cache)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"tcp_target": np.eye(4)})
    env.reset(seed=0)
    q0 = env.world.q()
    with pytest.raises(ValueError, match="NaN"):
        env.step({"tcp_target": np.full((4, 4), np.nan)})
    with pytest.raises(ValueError, match="unknown action"):
        env.step({"tcp_target": np.eye(4), "gripper_force": 3})
    for bad in (np.nan, "open", None, True):
        with pytest.raises(ValueError, match="gripper"):
            env.step({"tcp_target": _hold_pose(env), "gripper": bad})
    with pytest.raises(ValueError, match="close"):
        env.step({"tcp_target": _hold_pose(env), "close": "yes"})
    assert np.array_equal(env.world.q(), q0)  # rejected actions move nothing
    assert Action(np.eye(4), gripper=np.float32(0.05), close=np.bool_(True)).close is True
    with pytest.raises(ValueError, match="unknown controller"):
        make_agent("telepathy")


def test_a_slower_detector_carries_its_grasps_along_the_observed_pose(cache):
    from dynamoma.kinematics.rotations import invert_transform, pose9_to_matrix

    sc = preset("frontal").replace(objects=OBJECTS[1:], start_distance=(1.4, 1.5), detector_period=3)
    env = DommEnv(sc, grasp_source="annotations", cache_dir=cache)
    obs, info = env.reset(seed=0)
    rel, carried = [], 0
    for k in range(60):
        obs, *_, info = env.step({"tcp_target": _hold_pose(env)})
        if obs["g_cur_valid"][0] and obs["object_visible"][0]:
            g_obj = invert_transform(obs["object_pose"]) @ pose9_to_matrix(obs["g_cur"])
            if (k + 1) % 3 and rel:  # between detector frames: fixed on the object
                assert np.allclose(g_obj, rel[-1], atol=1e-9)
                carried += 1
            rel.append(g_obj)
    assert carried >= 10


@pytest.mark.parametrize("source", ["annotations", "camera"])
def test_a_miscalibrated_camera_shifts_everything_it_locates(cache, source):
    bias = np.array([0.02, -0.01, 0.03])  # m, camera frame
    sc = _static(steps=30, objects=OBJECTS[1:]).replace(start_distance=(1.15, 1.25), height=(0.55, 0.65))
    runs = []
    for b in (np.zeros(3), bias):
        env = DommEnv(sc.replace(camera_position_bias=tuple(b)), grasp_source=source, cache_dir=cache)
        obs, _ = env.reset(seed=3)
        seen = []
        for _ in range(5):
            obs, *_ = env.step({"tcp_target": _hold_pose(env)})
            seen.append(obs)
        runs.append(seen)
        env.close()
    for ref, off in zip(*runs):
        shift = ref["camera_pose"][:3, :3] @ bias  # the same robot motion: only the belief moves
        assert ref["object_visible"][0] and off["object_visible"][0]
        np.testing.assert_allclose(off["camera_pose"][:3, 3] - ref["camera_pose"][:3, 3], shift, atol=1e-12)
        np.testing.assert_allclose(off["object_pose"][:3, 3] - ref["object_pose"][:3, 3], shift, atol=1e-12)
        np.testing.assert_allclose(off["object_pose"][:3, :3], ref["object_pose"][:3, :3], atol=1e-12)
        if source == "annotations":  # the same candidates, moved (camera mode: a re-fit of the moved cloud)
            m = ref["candidates_mask"].astype(bool)
            np.testing.assert_allclose(off["candidates"][m, :3] - ref["candidates"][m, :3], np.broadcast_to(
                shift, (m.sum(), 3)), atol=1e-12)
        if ref["g_cur_valid"][0]:
            assert np.linalg.norm(off["g_cur"][:3] - ref["g_cur"][:3] - shift) < 0.01
    # Off by default and then left out of to_dict: the presets keep the digests of the
    # committed records (which can still be resumed and paired).
    import json
    from pathlib import Path

    from dynamoma.sim.records import scenario_digest

    assert "camera_position_bias" not in preset("frontal").to_dict()
    records = Path(__file__).parents[2] / "docs/benchmark/domm_v5_camera_200_predictor.jsonl"
    rec = next(r for r in map(json.loads, records.open()) if r["setting"] == "frontal")
    assert scenario_digest(preset("frontal").to_dict()) == rec["scenario_digest"]
    with pytest.raises(ValueError, match="camera_position_bias"):
        preset("frontal").replace(camera_position_bias=(0.0, 0.3, 0.0))
    with pytest.raises(ValueError, match="camera_position_bias"):
        preset("frontal").replace(camera_position_bias=(0.0, 0.1))


def test_a_lost_object_is_searched_for_about_where_it_was_seen():
    """Lost: turn toward the last sighting (left, below the tcp), then sweep about it; a
    second loss starts the sweep anew."""
    from collections import deque

    agent = make_agent("kf")
    T_last = np.eye(4)
    T_last[:3, 3] = [0.0, 1.0, 0.3]  # left of a base at the origin facing +x, below the tcp
    T_tcp = np.eye(4)
    T_tcp[:3, 3] = [0.5, 0.0, 0.9]
    obs = lambda t: {"q": np.zeros(10), "time": np.array([t]), "tcp_pose": T_tcp}  # noqa: E731
    agent.tracker._seen = deque([(0.0, T_last)])
    agent._prev_mode = "approach"
    a = agent._search(obs(5.0))
    assert a["base_command"][1] == pytest.approx(agent.search_rate)  # turning left, at the rate limit
    assert a["tcp_target"][2, 2] < 0  # the approach axis pitched down toward the sighting
    agent._prev_mode = "search"
    agent._search(obs(9.0))
    assert agent._lost_since == 5.0  # the same search goes on
    agent._prev_mode = "approach"
    agent._search(obs(20.0))
    assert agent._lost_since == 20.0  # lost again: a new search


def test_the_detector_config_reaches_the_camera_modes_detector(cache):
    from dynamoma.perception.detector import DetectorConfig

    env = DommEnv(_static(10), grasp_source="camera", cache_dir=cache, detector=DetectorConfig(center_distance=0.05))
    env.reset(seed=0)
    assert env.sensing._detector.config.center_distance == 0.05
    env.reset(seed=1)
    assert env.sensing._detector.config.center_distance == 0.05
    assert DommEnv(_static(10), cache_dir=cache).sensing.detector_config == DetectorConfig()
    with pytest.raises(ValueError, match="DetectorConfig"):
        DommEnv(_static(10), cache_dir=cache, detector={"center_distance": 0.05})
