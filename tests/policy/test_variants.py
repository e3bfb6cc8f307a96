"""The policy's baselines and ablations (dynamoma.policy.variants): each a configuration
of the same policy, with its own agent and weights file."""

import numpy as np
import pytest

from dynamoma.agents import AGENTS, make_agent
from dynamoma.policy.checkpoint import build_model, save_policy
from dynamoma.policy.config import PolicyConfig
from dynamoma.policy.features import OBJECT_DIM, BaseState, FeatureBuilder
from dynamoma.policy.variants import VARIANTS, variant_policy, variant_weights

GROUPS = {
    "dynamoma-rl": {"prop", "grasp", "pred"}, "dynamoma-rl-kf": {"prop", "grasp", "pred"},
    "dynamoma-rl-lin": {"prop", "grasp", "pred"}, "gamma": {"prop", "grasp"}, "reachmm": {"prop", "object"},
    "no-sgrasp": {"prop", "pred"}, "no-spred": {"prop", "grasp"}, "vanilla": {"prop", "grasp", "pred"},
}


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_each_variant_changes_only_its_base_and_groups(name):
    base = PolicyConfig()
    cfg = variant_policy(name, base)
    assert set(FeatureBuilder(cfg.observation, 8).dims()) == GROUPS[name]
    assert cfg.base == VARIANTS[name].base and cfg.base in AGENTS
    assert cfg.action == base.action and cfg.network == base.network
    assert name in AGENTS and variant_weights(name).name == name.replace("-", "_") + ".pt"


def test_unknown_variant_is_named():
    with pytest.raises(ValueError, match="unknown policy variant 'gama'.*gamma"):
        variant_policy("gama")


def test_reachmm_sees_the_object_in_the_base_frame_and_no_grasp():
    cfg = variant_policy("reachmm").observation
    fb = FeatureBuilder(cfg, 8)
    q = np.zeros(10)
    q[2] = np.pi / 2  # base facing +y
    T_tcp = np.eye(4)
    T_tcp[:3, 3] = [0.0, 0.5, 0.8]
    obs = {"q": q, "tcp_pose": T_tcp, "object_visible": np.array([True]),
           "grasp_features": np.ones((4, 10)), "grasp_features_mask": np.ones(4, bool)}
    f = fb(obs, BaseState(object_position=np.array([0.0, 1.5, 0.8]), object_velocity=np.array([0.0, -0.3, 0.0]),
                          object_age=0.0))
    assert set(f) == {"prop", "object"} and f["object"].shape == (OBJECT_DIM,)
    np.testing.assert_allclose(f["object"], [1.0, 0.0, 0.0, -0.3, 0.0, 0.0, 1.0], atol=1e-6)
    none = fb(obs, BaseState())["object"]
    assert not none.any()  # no estimate: zeros, flag 0


def test_a_variant_agent_names_its_missing_weights_and_refuses_another_variants(tmp_path, monkeypatch):
    import dynamoma.policy.variants as variants

    with monkeypatch.context() as m:  # an installation without the variant's weights
        m.setattr(variants, "WEIGHTS_DIR", tmp_path / "no_weights")
        with pytest.raises(FileNotFoundError, match="no_weights/reachmm.pt"):
            make_agent("reachmm")
    cfg = variant_policy("dynamoma-rl-kf")
    dims = FeatureBuilder(cfg.observation, 8).dims()
    kw = {"hidden_dims": [16], "obs_normalization": True, "set_width": 8,
          "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.1}}
    path = save_policy(tmp_path / "kf.pt", build_model(list(dims), dims, kw), cfg, list(dims), dims, kw)
    assert make_agent("dynamoma-rl-kf", checkpoint=path).config == cfg
    with pytest.raises(ValueError, match="kf.pt.*not as the 'reachmm' variant"):
        make_agent("reachmm", checkpoint=path)


def test_the_shipped_weights_load_as_their_variant():
    shipped = [n for n in VARIANTS if (AGENTS[n].default_checkpoint()).is_file()]
    assert set(shipped) == set(VARIANTS)  # every variant ships its weights
    for name in shipped:
        agent = make_agent(name)
        want = variant_policy(name, agent.config)
        assert (agent.config.base, agent.config.observation) == (want.base, want.observation), name
        assert agent.policy.meta["stage"] == "finetune", name  # the deployable, last stage


def test_zero_residual_is_the_variants_wrapper_with_a_zero_policy():
    from dynamoma.agents.rl import zero_residual

    agent = make_agent("dynamoma.agents.rl:zero_residual", variant="gamma")
    assert agent.config == variant_policy("gamma") and not np.any(agent.policy({}))
    assert zero_residual().config.base == "dynamoma"
    with pytest.raises(ValueError, match="unknown policy variant 'telepathy'"):
        zero_residual("telepathy")
