"""The dynamoma-rl agent: features, the zero-residual agent, checkpoints."""

import numpy as np
import pytest
import torch

from dynamoma.agents import make_agent
from dynamoma.agents.rl import RLAgent
from dynamoma.policy.checkpoint import build_model, load_policy, save_policy
from dynamoma.policy.config import PolicyConfig
from dynamoma.sim.env import DommEnv


@pytest.fixture(scope="module")
def env():
    e = DommEnv("frontal", grasp_source="annotations")
    yield e
    e.close()


def test_zero_residual_reproduces_the_hand_written_agent(env):
    rl, ref = RLAgent(policy=lambda f: np.zeros(9)), make_agent("kf")
    obs, info = env.reset(seed=1003)
    rl.reset(), ref.reset()
    grasped = False
    for _ in range(250):
        a, b = rl.act(obs, info), ref.act(obs, None)
        np.testing.assert_array_equal(a["tcp_target"], b["tcp_target"])
        assert a.get("close", False) == b.get("close", False) and a.get("gaze_point") is b.get("gaze_point") or \
            np.array_equal(a["gaze_point"], b["gaze_point"])
        grasped |= rl.base.last_g_cur is not None
        for g, v in rl.last_features.items():
            assert v.dtype == np.float32 and np.isfinite(v).all(), g
        obs, _, te, tr, info = env.step(a)
        if te or tr:
            break
    assert grasped


def test_the_policy_can_veto_and_force_the_close(env):
    force = np.zeros(9)
    force[8] = 1.0
    rl = RLAgent(policy=lambda f: force)
    obs, info = env.reset(seed=1003)
    rl.reset()
    closes = []
    for _ in range(150):
        a = rl.act(obs, info)
        closes.append(bool(a["close"]))
        if rl.base.last_mode == "approach" and rl.base.last_g_cur is not None:
            assert a["close"]  # forced as soon as a grasp exists
            break
        obs, _, te, tr, info = env.step(a)
    assert closes[-1]
    assert rl.base.phase == "closing"  # the base agent follows the decision


def _model_and_dims():
    dims = {"prop": 26, "grasp": 176, "pred": 92}
    kw = {"hidden_dims": [32, 32], "obs_normalization": True, "set_width": 16,
          "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.1}}
    return build_model(list(dims), dims, kw), dims, kw


def test_checkpoint_round_trip(tmp_path):
    model, dims, kw = _model_and_dims()
    with torch.no_grad():
        for p in model.parameters():
            p.normal_()
    path = save_policy(tmp_path / "p.pt", model, PolicyConfig(), list(dims), dims, kw, {"seed": 3})
    pol = load_policy(path)
    rng = np.random.default_rng(0)
    f = {g: rng.normal(size=n).astype(np.float32) for g, n in dims.items()}
    from tensordict import TensorDict

    td = TensorDict({g: torch.from_numpy(v[None]) for g, v in f.items()}, batch_size=[1])
    model.eval()
    with torch.no_grad():
        ref = model(td)[0].numpy()
    np.testing.assert_allclose(pol(f), ref, rtol=0, atol=1e-6)
    assert pol.meta == {"seed": 3} and pol.config == PolicyConfig()
    with pytest.raises(ValueError, match="feature group 'prop'"):
        pol({**f, "prop": np.zeros(5)})


def test_bad_checkpoints_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_policy(tmp_path / "nope.pt")
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt.pt"):
        load_policy(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": 1}, other)
    with pytest.raises(ValueError, match="other.pt.*not a dynamoma policy"):
        load_policy(other)
    model, dims, kw = _model_and_dims()
    path = save_policy(tmp_path / "mismatch.pt", model, PolicyConfig(), list(dims), dims, kw)
    ck = torch.load(path, weights_only=False)
    ck["dims"]["prop"] = 30
    torch.save(ck, path)
    with pytest.raises(ValueError, match="mismatch.pt.*does not match"):
        load_policy(path)
