"""End-to-end behaviour of the DOMM environment and the model-based controllers."""

import numpy as np
import pytest

from dynamoma.agents import AGENTS, make_agent
from dynamoma.sim.env import DommEnv
from dynamoma.sim.runner import aggregate, format_table, run_trial
from dynamoma.sim.scenarios import preset

OBJECTS = ("043_phillips_screwdriver", "077_rubiks_cube")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("grasps"))


def _static(steps=400):
    return preset("frontal").replace(
        name="static", speed=(0.0, 0.0), rotation_rate_deg=0.0, wander_lateral=0.0, wander_vertical=0.0,
        start_distance=(1.1, 1.3), height=(0.6, 1.0), objects=OBJECTS, episode_steps=steps,
    )


def _run(env, agent, seed, max_steps=None):
    obs, info = env.reset(seed=seed)
    agent.reset()
    n = 0
    while True:
        obs, _, term, trunc, info = env.step(agent.act(obs, info))
        n += 1
        if term or trunc or (max_steps and n >= max_steps):
            return info, n


def test_same_seed_same_episode(cache):
    env = DommEnv(_static(60).replace(speed=(0.2, 0.3), setting="lateral", name="lat"), grasp_source="camera", cache_dir=cache)
    runs = []
    for _ in range(2):
        obs, info = env.reset(seed=3)
        first = {k: v.copy() for k, v in obs.items()}
        agent = make_agent("kf")
        agent.reset()
        tcps = []
        for _ in range(25):
            obs, *_ , info = env.step(agent.act(obs, info))
            tcps.append(obs["tcp_pose"].copy())
        runs.append((first, np.array(tcps), info["object"]))
    (a, ta, oa), (b, tb, ob) = runs
    assert oa == ob and set(a) == set(b)
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    assert np.array_equal(ta, tb)
    obs_other, _ = env.reset(seed=4)
    assert not np.array_equal(obs_other["object_pose"], a["object_pose"])
    assert env.observation_space.contains(a) or set(a) == set(env.observation_space.spaces)


def test_oracle_grasps_a_static_object_in_most_seeds(cache):
    env = DommEnv(_static(), grasp_source="annotations", cache_dir=cache)
    results = [_run(env, make_agent("oracle"), seed)[0]["result"] for seed in range(6)]
    successes = sum(r.grasp for r in results)
    assert successes >= 4, [(r.object, r.triggered, r.pos_error, r.rot_error_deg) for r in results]
    for r in results:
        if r.grasp:  # GraspSR success is a tcp pose close to an annotated grasp
            assert r.triggered and r.pos_error <= 0.10 and r.rot_error_deg <= 10.0


@pytest.mark.parametrize("setting", ["frontal", "lateral", "chasing", "handover_easy", "handover_hard"])
def test_every_controller_runs_a_full_episode(cache, setting):
    sc = preset(setting).replace(objects=OBJECTS[:1], episode_steps=40)
    env = DommEnv(sc, grasp_source="annotations", cache_dir=cache)
    for name in AGENTS:
        info, n = _run(env, make_agent(name), seed=1)
        r = info["result"]
        assert n <= 40 and r.steps in (n, 900) and r.setting == sc.name
        assert np.isfinite(info["true_object_pose"]).all()


def test_trigger_time_metrics_follow_the_tcp_pose(cache):
    env = DommEnv(_static().replace(start_distance=(2.4, 2.6)), grasp_source="annotations", cache_dir=cache)
    env.reset(seed=0)
    ann = env.annotations(env.object_name)
    T_obj = env.world.object_pose()
    # A tcp on an annotated grasp scores, 0.2 m away it does not (the env's matcher).
    matcher = env.matcher(env.object_name)
    T = T_obj @ ann.transforms[0]
    assert matcher.success(T, T_obj) and matcher.match(T, T_obj).position_error < 1e-9
    far = T.copy()
    far[:3, 3] += 0.2 * T[:3, 2]
    assert matcher.match(far, T_obj).position_error > 0.0
    # Triggering at once (object 1.5 m beyond the tcp) fails GraspSR and GazeSR (the
    # object must be within 0.5 m of the camera).
    obs, _, term, _, info = env.step({"tcp_target": obs_tcp(env), "grasp": True})
    r = info["result"]
    assert term and r.triggered and not r.grasp and not r.gaze and r.steps == 1


def obs_tcp(env):
    return env.robot.pose("tcp", env.world.q())


def test_bad_input(cache):
    with pytest.raises(KeyError, match="unknown object"):
        DommEnv(preset("frontal").replace(objects=("no_such_thing",)), cache_dir=cache)
    with pytest.raises(ValueError, match="grasp_source"):
        DommEnv("frontal", grasp_source="lidar")
    env = DommEnv(_static(), grasp_source="annotations", cache_dir=cache)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"tcp_target": np.eye(4)})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step({"tcp_target": np.full((4, 4), np.nan)})
    with pytest.raises(ValueError, match="unknown action"):
        env.step({"tcp_target": np.eye(4), "gripper_force": 3})
    with pytest.raises(ValueError, match="unknown controller"):
        make_agent("telepathy")


def test_runner_records_a_crash_as_a_failed_trial(cache):
    bad = preset("frontal").replace(objects=("no_such_thing",))
    rec = run_trial(bad, "reactive", seed=0, grasp_source="annotations", cache_dir=cache)
    assert rec["error"] and "unknown object" in rec["error"] and rec["grasp"] is False and rec["steps"] == 900
    good = run_trial(_static(30), "reactive", seed=0, grasp_source="annotations", cache_dir=cache)
    # Records are plain JSON types (numpy bools would be written as strings).
    assert all(type(good[k]) is bool for k in ("triggered", "gaze", "grasp", "grasp_strict", "physical"))
    agg = aggregate([rec | {"setting": "static"}, good])
    assert agg["static"]["trials"] == 2 and agg["static"]["errors"] == 1
    assert agg["static"]["EStep"] == pytest.approx((900 + (good["steps"] if good["grasp"] else 900)) / 2)
    assert "static" in format_table({"reactive": agg}, ["static"])
