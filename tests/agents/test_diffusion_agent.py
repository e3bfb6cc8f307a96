"""The ``dynamoma`` controller on synthetic observations (no simulator)."""

import numpy as np
import pytest
import torch

from dynamoma.agents.diffusion import DynamomaAgent
from dynamoma.kinematics.rotations import make_transform, matrix_to_pose9, rot_z
from dynamoma.predict.checkpoint import save_checkpoint
from dynamoma.predict.diffusion import DiffusionPredictor
from dynamoma.predict.features import FeatureConfig
from dynamoma.predict.normalize import RangeNormalizer
from dynamoma.predict.train import TrainConfig, build_core


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    fcfg = FeatureConfig()
    norm = RangeNormalizer(np.zeros((8, 9)), np.full((8, 9), 0.1))
    anchors = np.random.default_rng(0).normal(size=(4, 8, 9)).astype(np.float32)
    core = build_core(TrainConfig(num_modes=4, d_model=32, n_heads=2, n_layers=1, ffn_dim=64), fcfg, norm, anchors)
    return save_checkpoint(tmp_path_factory.mktemp("ck") / "p.pt", core, fcfg)


def _obs(t, valid=True):
    cam_R = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
    T_obj = make_transform(rot_z(0.2 * t), np.array([1.2 - 0.2 * t, 0.1, 0.8]))
    g = matrix_to_pose9(T_obj @ make_transform(np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float), np.array([-0.03, 0, 0])))
    cands = np.zeros((32, 10))
    cands[:3, :9] = g
    cands[:3, 9] = [0.9, 0.8, 0.7]
    return {
        "time": np.array([t]), "q": np.r_[np.zeros(9), 0.085], "tcp_pose": make_transform(np.eye(3), np.array([0.5, 0.0, 0.9])),
        "camera_pose": make_transform(cam_R, np.array([0.4, 0.0, 1.0])), "object_pose": T_obj,
        "object_position": T_obj[:3, 3], "object_visible": np.array([1], np.int8), "g_cur": g if valid else np.zeros(9), "g_cur_valid": np.array([int(valid)]),
        "candidates": cands, "candidates_mask": (np.arange(32) < 3).astype(np.int8),
    }


def test_agent_predicts_and_acts(checkpoint):
    agent = DynamomaAgent(checkpoint=checkpoint)
    assert isinstance(agent.predictor, DiffusionPredictor) and agent.horizon == 8
    agent.reset()
    a = agent.act(_obs(0.0, valid=False))
    assert a["close"] is False and agent.last_prediction is None  # approach, no grasp yet
    for k in range(1, 30):
        a = agent.act(_obs(0.02 * k))
        assert np.all(np.isfinite(a["tcp_target"])) and a["tcp_target"].shape == (4, 4)
    p = agent.last_prediction
    assert p is not None and p.trajectories.shape == (4, 8, 9) and agent.fallbacks == 0
    assert len(agent.history().times) == 25  # the buffer spans the history grid (12 x 0.04 s at 50 Hz)
    # same episode again, same seed: the same targets
    agent2 = DynamomaAgent(checkpoint=checkpoint)
    agent2.reset()
    agent2.act(_obs(0.0, valid=False))
    for k in range(1, 30):
        b = agent2.act(_obs(0.02 * k))
    np.testing.assert_array_equal(a["tcp_target"], b["tcp_target"])
    # losing the grasp clears the predictor's history
    agent.act(_obs(0.7, valid=False))
    agent.memory = 0.0
    agent.act(_obs(4.0, valid=False))
    assert len(agent._obs_buffer) == 0


def test_registration(checkpoint):
    from dynamoma.agents import AGENTS, make_agent

    assert AGENTS["dynamoma"] is DynamomaAgent
    assert isinstance(make_agent("dynamoma", checkpoint=checkpoint), DynamomaAgent)


class _Flicker:
    """A predictor whose two modes take turns at being the more confident, by a hair."""

    horizon, dt = 8, 0.1

    def __init__(self, keep_ratio):
        self.keep_ratio, self.calls = keep_ratio, 0

    def predict(self, history):
        from dynamoma.predict.interface import Prediction

        self.calls += 1
        g = history.grasps[-1]
        trajs = np.repeat(np.repeat(g[None, None], 8, axis=1), 2, axis=0)
        trajs[1, :, 0] += 0.05  # mode 1 goes elsewhere
        confs = np.array([0.52, 0.48]) if self.calls % 2 else np.array([0.48, 0.52])
        return Prediction(trajectories=trajs, confidences=confs, selected=int(np.argmax(confs)))


@pytest.mark.parametrize("keep_ratio", [1.0, 0.9])
def test_the_agent_keeps_its_mode_by_the_predictors_keep_ratio(keep_ratio):
    """keep_ratio 1: the agent follows the predictor's argmax, which flickers; 0.9: it keeps
    the mode it selected first while it tracks the grasp."""
    agent = DynamomaAgent(predictor=_Flicker(keep_ratio))
    agent.reset()
    agent.act(_obs(0.0, valid=False))
    selected = []
    for k in range(1, 20):
        agent.act(_obs(0.02 * k))
        selected.append(agent.last_prediction.selected)
    assert selected == ([0, 1] * 10)[:19] if keep_ratio == 1.0 else selected == [0] * 19


def test_an_agent_named_with_its_checkpoint(checkpoint, tmp_path):
    """``NAME@FILE``: the agent with the weights of FILE; names without weights, an empty
    or a missing file are clear errors."""
    from dynamoma.agents import make_agent

    agent = make_agent(f"dynamoma@{checkpoint}")
    assert isinstance(agent, DynamomaAgent) and agent.predictor.num_modes == 4
    with pytest.raises(ValueError, match="no weights"):
        make_agent(f"kf@{checkpoint}")
    with pytest.raises(ValueError, match="no checkpoint"):
        make_agent("dynamoma@")
    with pytest.raises(ValueError, match="unknown controller 'dynamomo'"):
        make_agent(f"dynamomo@{checkpoint}")
    with pytest.raises((FileNotFoundError, ValueError), match="missing.pt"):
        make_agent(f"dynamoma@{tmp_path / 'missing.pt'}")
