"""The stage files in ``models/policy/``: each loads as a :class:`StageConfig`, and the faster
teacher recipe is the shipped teacher's with only the documented changes."""

from dataclasses import asdict
from pathlib import Path

import pytest

from dynamoma.train.stages import load_stage_config

FILES = sorted((Path(__file__).resolve().parents[2] / "models" / "policy").glob("*.toml"))


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_every_stage_file_loads(path):
    cfg = load_stage_config(path)
    assert path.name.startswith(cfg.stage)


def test_the_fast_teacher_is_the_shipped_teacher_with_the_documented_changes():
    by_name = {p.name: p for p in FILES}
    shipped, fast = (asdict(load_stage_config(by_name[n])) for n in ("teacher_kf.toml", "teacher_fast.toml"))
    assert shipped["learner_threads"] == 1  # as the shipped weights were trained
    assert fast["env"]["num_envs"] * fast["steps_per_env"] == shipped["env"]["num_envs"] * shipped["steps_per_env"]
    changed = {("env", "num_envs"), ("steps_per_env",), ("learner_threads",), ("env", "scenario", "detector_period")}

    def flat(d, key=()):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, key + (k,))
            else:
                yield key + (k,), v

    a, b = dict(flat(shipped)), dict(flat(fast))
    assert a.keys() == b.keys()
    assert {k for k in a if a[k] != b[k]} == changed
    assert b[("env", "scenario", "detector_period")] == 4 and b[("learner_threads",)] == 2


CANDIDATES = {"fast_kf": ("dynamoma-rl-kf", "kf"), "fast_rl": ("dynamoma-rl", "dynamoma")}


@pytest.mark.parametrize("folder", sorted(CANDIDATES))
def test_the_fast_recipe_candidates_load_as_the_agents_they_were_trained_as(folder):
    from dynamoma.agents import make_agent

    path = FILES[0].parent / "candidates" / folder / "policy.pt"
    name, base = CANDIDATES[folder]
    agent = make_agent(f"{name}@{path}")
    assert agent.policy.config.base == base and agent.policy.meta["stage"] == "finetune"
    with pytest.raises(ValueError):
        make_agent(f"gamma@{path}")  # trained as another variant
