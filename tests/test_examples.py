"""The examples run end to end on a tiny setting and write what they say."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def handover():
    return _load("handover")


def test_handover_writes_a_video_a_summary_figure_and_the_rates(handover, tmp_path, capsys):
    out = tmp_path / "out"
    assert handover.main(["--modes", "handover_easy", "--seeds", "1", "--steps", "30", "--size", "160x120",
                          "--no-shadows", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "HoldSR 0/1 = 0 % [0, 79]" in text and "GraspSR" in text and "Wilson" in text
    video = out / "handover_easy_seed0.mp4"
    assert video.stat().st_size > 0
    import imageio.v2 as imageio

    reader = imageio.get_reader(video)
    assert reader.get_meta_data()["fps"] == pytest.approx(25.0)  # real time: every other 50 Hz step
    frames = [f for f in reader]  # (list() would trust the reader's unknown length)
    assert frames[0].shape == (120, 160, 3)
    assert len(frames) == 15 + 12  # 30 steps at a stride of 2, then the end held for 0.5 s
    fig = Image.open(out / "handover_easy_seed0.png")
    assert fig.size[0] > 800 and np.asarray(fig).std() > 10
    summary = json.loads((out / "summary.json").read_text())
    assert summary["modes"]["handover_easy"]["episodes"][0]["episode_steps"] == 30
    assert (out / "handover_easy_seed0_stills.png").is_file()


def test_handover_frames_show_the_prediction_overlay(handover):
    from dynamoma.agents import make_agent
    from dynamoma.sim.env import DommEnv
    from dynamoma.sim.scenarios import preset

    env = DommEnv(preset("handover_easy").replace(episode_steps=20), grasp_source="annotations")
    agent = make_agent("dynamoma")
    obs, info = env.reset(seed=0)
    agent.reset()
    recorder = handover.Recorder(env, 160, 120, shadows=False)
    for _ in range(10):
        obs, _, _, _, info = env.step(agent.act(obs, info))
    agent.act(obs, info)
    trajectories, selected = handover.prediction_of(agent)
    assert trajectories is not None and trajectories.ndim == 3 and 0 <= selected < len(trajectories)
    status = handover._status(env, agent, info, float(obs["time"][0]), False)
    with_overlay = recorder.frame(agent, obs, info, status).astype(int)
    recorder.reset()
    without = recorder.frame(agent, obs, info, status, overlay=False).astype(int)
    assert np.abs(with_overlay - without).sum(axis=2).astype(bool).sum() > 20
    recorder.close()
    env.close()


def test_handover_gif_fallback(handover, tmp_path):
    out = tmp_path / "gif"
    assert handover.main(["--modes", "handover_easy", "--seeds", "1", "--steps", "8", "--size", "128x96",
                          "--no-shadows", "--format", "gif", "--grasp-source", "annotations", "--out", str(out)]) == 0
    assert (out / "handover_easy_seed0.gif").stat().st_size > 0
