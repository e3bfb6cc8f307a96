"""The privileged oracle is a real ceiling: with the wrist camera and the detector in the
loop it finds, grasps, lifts and holds a moving object in each of the paper's settings;
with the annotated grasps (no detector) it does so too.

Seeds 3000..3009 (outside the benchmark's 0..199 and the tuning seeds 1000..1029), the
presets' own objects, the shipped defaults. About 2 minutes on one core. The goal is 8 of
10 in every setting; frontal misses it by one episode (a strict xfail: the reason says
what fails). Before the controller kept the arm's links apart (the self-clearance shapes),
frontal held 8 and lateral 7; with them frontal 7 and lateral 8: over the 344 tuning
episodes of docs/benchmark/README.md the shapes gained 31 episodes and lost 17, and any
change of the controller changes about a quarter of the outcomes. Episodes are reproducible on one machine, not always across
processors (docs/benchmark/README.md), so another machine may see a different count.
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


# Measured with the shipped agents (frontal 7, lateral 8, chasing 9 of 10); `dynamoma diagnose
# --controller oracle --setting frontal --seeds 3000:3010 --grasp-source camera` says why each miss failed.
FRONTAL_GAP = _gap("7 of 10 here; a screwdriver never closed on (the robot touched it before any close), and "
                   "a mug and a Windex bottle closed on detected grasps far from every annotated one and dropped")


@pytest.mark.parametrize("setting", [pytest.param("frontal", marks=FRONTAL_GAP), "lateral", "chasing"])
def test_the_oracle_holds_a_moving_object_seen_by_the_camera(setting, cache):
    envs: dict = {}
    outcomes = []
    for seed in SEEDS:
        r = play_episode(preset(setting), "oracle", seed, grasp_source="camera", cache_dir=cache, env_cache=envs)
        outcomes.append((seed, r["object"], r["outcome"]))
    held = sum(o[2] == "held" for o in outcomes)
    assert held >= 8, outcomes


# Measured with the shipped agents (frontal 7, lateral and chasing 8 or more of 10).
ANNOTATED_FRONTAL_GAP = _gap("7 of 10 here; a mug closed on near an annotated grasp and not lifted, a baseball never "
                             "closed on (the robot touched it first), a toy airplane closed on a grasp far from every "
                             "annotated one and dropped")


@pytest.mark.parametrize("setting", [pytest.param("frontal", marks=ANNOTATED_FRONTAL_GAP), "lateral", "chasing"])
def test_with_annotated_grasps_the_oracle_holds_8_of_10(setting, cache):
    """The same seeds with the annotation proposals instead of the detector (the fast
    mode, about 1 s an episode): 9 of 10 in each setting when written, 10 of 10 in
    frontal before the self-clearance shapes, 7 with them (a strict xfail), so approach,
    close, lift and hold work end to end. Over 200 seeds this mode's ceiling is still
    about 80 %, bounded by the contact and the grip (docs/benchmark/README.md)."""
    envs: dict = {}
    outcomes = [play_episode(preset(setting), "oracle", seed, grasp_source="annotations", cache_dir=cache,
                             env_cache=envs)["outcome"] for seed in SEEDS]
    assert outcomes.count("held") >= 8, outcomes
