"""A user's own agent in the benchmark (``--controller MODULE:ATTR``): it is built from an
importable factory, plays real episodes through the benchmark's trial path, and is
handed no ground truth (``info=None``) unless it declares itself privileged."""

from __future__ import annotations

import sys
import textwrap

import pytest

from dynamoma.agents import make_agent
from dynamoma.sim.runner import play_episode
from dynamoma.sim.scenarios import preset

PLUGIN = textwrap.dedent('''
    from dynamoma.agents.model_based import KFAgent

    SEEN = []  # the info each act() was handed, by agent class

    class HonestAgent(KFAgent):
        def act(self, obs, info):
            SEEN.append(("honest", info))
            return super().act(obs, info)

    class CeilingAgent(KFAgent):
        privileged = True
        def act(self, obs, info):
            SEEN.append(("ceiling", info))
            return super().act(obs, info)

    def no_act():
        return object()
''')


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    (tmp_path / "my_lab_agents.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield __import__("my_lab_agents")
    sys.modules.pop("my_lab_agents", None)


def test_a_user_agent_plays_without_ground_truth(plugin):
    sc = preset("frontal").replace(episode_steps=30)
    r = play_episode(sc, "my_lab_agents:HonestAgent", 5000, grasp_source="annotations")
    assert r["episode_steps"] == 30
    seen = [info for who, info in plugin.SEEN if who == "honest"]
    assert len(seen) == 30 and all(info is None for info in seen)
    play_episode(sc.replace(episode_steps=5), "my_lab_agents:CeilingAgent", 5000, grasp_source="annotations")
    ceiling = [info for who, info in plugin.SEEN if who == "ceiling"]
    assert len(ceiling) == 5 and all("true_object_pose" in info for info in ceiling)


@pytest.mark.parametrize("spec, msg", [
    ("my_lab_agents:Missing", "has no callable 'Missing'"),
    ("my_lab_agents:no_act", "without reset\\(\\) and act\\(\\)"),
    ("no_such_lab.agents:Agent", "cannot import 'no_such_lab.agents'"),
    (":Agent", "write MODULE:ATTR"),
])
def test_bad_user_agent_specs_are_clear_errors(plugin, spec, msg):
    with pytest.raises(ValueError, match=msg):
        make_agent(spec)
