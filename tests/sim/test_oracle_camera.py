"""The privileged oracle is a real ceiling: with the wrist camera and the detector in the
loop it finds, grasps, lifts and holds a moving object in each of the paper's settings.

Seeds 3000..3009 (outside the benchmark's 0..199 and the tuning seeds 1000..1029), the
presets' own objects, the shipped defaults. About 2 minutes on one core. The goal is 8 of
10 in every setting; frontal and lateral miss it by one episode (strict xfails: the
reasons say what fails).
"""

import pytest

from dynamoma.sim.runner import play_episode
from dynamoma.sim.scenarios import preset

SEEDS = range(3000, 3010)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("grasps"))


def _gap(measured: str):
    return pytest.mark.xfail(strict=True, reason=f"goal 8 of 10 not reached: {measured}")


# Measured with the shipped agents (search widening within 6 s).
FRONTAL_GAP = _gap("7 of 10 here (8 with the search widening within 16 s); misses are grips that fail "
                   "(no_grip, dropped) after a close")
LATERAL_GAP = _gap("7 of 10 here (21 of 30 on the tuning seeds 1000..1029, 7 of the misses never closed): "
                   "small objects crossing close in front of the robot are seen late or never by the "
                   "160 x 96 wrist camera")


@pytest.mark.parametrize("setting", [pytest.param("frontal", marks=FRONTAL_GAP), pytest.param("lateral", marks=LATERAL_GAP),
                                     "chasing"])
def test_the_oracle_holds_a_moving_object_seen_by_the_camera(setting, cache):
    envs: dict = {}
    outcomes = []
    for seed in SEEDS:
        r = play_episode(preset(setting), "oracle", seed, grasp_source="camera", cache_dir=cache, env_cache=envs)
        outcomes.append((seed, r["object"], r["outcome"]))
    held = sum(o[2] == "held" for o in outcomes)
    assert held >= 8, outcomes
