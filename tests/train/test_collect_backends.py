"""Predictor data collection on the backends of ``dynamoma.sim.backends``: a tiny
collection gives the same files on a local two-CPU Ray instance as on the local backend;
a failed episode is left out and listed, never silently dropped."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from dynamoma import cli
from dynamoma.predict.data import ARRAY_FIELDS, load_split
from dynamoma.sim import runner
from dynamoma.train import collect as collect_module
from dynamoma.train.collect import CollectConfig, collect

# Two short episodes on training objects, one on a test object; objects whose annotations
# the other training tests build too.
TINY = CollectConfig(settings=("frontal",), episodes={"train": 2, "val": 0, "test": 1}, episode_steps=80,
                     grasp_source="annotations",
                     frame_every=10, train_objects=("055_baseball",), test_objects=("017_orange",))


def _files(folder):
    return {split: load_split(folder / f"{split}.npz") for split in ("train", "test")}


def test_ray_collects_the_local_sequences(local_ray, tmp_path):
    local = collect(tmp_path / "local", TINY, workers=1, progress=False)
    on_ray = collect(tmp_path / "ray", TINY, workers=2, backend="ray", progress=False)
    assert local["backend"] == "local" and on_ray["backend"] == "ray"
    assert local["failed"] == on_ray["failed"] == []
    assert local["splits"] == on_ray["splits"] and "val" not in {p.stem for p in (tmp_path / "ray").iterdir()}
    a, b = _files(tmp_path / "local"), _files(tmp_path / "ray")
    assert len(a["train"].target) > 0 and len(a["test"].target) > 0  # the episodes made frames
    for split in a:
        assert a[split].meta == b[split].meta
        for k in ARRAY_FIELDS:
            np.testing.assert_array_equal(getattr(a[split], k), getattr(b[split], k), err_msg=f"{split} {k}")
    assert sorted(set(a["train"].seed)) == [100000, 100001] and list(set(a["test"].seed)) == [300000]


def _fake_episode(env, cfg, seed):
    """Frames without a simulator: two per episode, numbered by the seed; seed 100001 fails."""
    if seed == 100001:
        raise RuntimeError("the episode broke")
    n, H, M = 2, cfg.history_len, cfg.max_candidates
    return {"times": np.full((n, H), float(seed)), "grasps": np.zeros((n, H, 9), np.float32),
            "object_poses": np.zeros((n, H, 9), np.float32), "camera_poses": np.zeros((n, H, 9), np.float32),
            "candidates": np.zeros((n, M, 10), np.float32), "candidates_mask": np.zeros((n, M), bool),
            "target": np.zeros((n, cfg.horizon, 9), np.float32), "step": np.arange(n, dtype=np.int32),
            "object_name": env.object_name}


def test_a_failed_episode_is_left_out_and_listed(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(collect_module, "collect_episode", _fake_episode)
    monkeypatch.setattr(runner, "cached_env", lambda *args: SimpleNamespace(object_name="055_baseball"))
    cfg = CollectConfig(settings=("frontal",), episodes={"train": 3, "val": 0, "test": 0},
                        train_objects=("055_baseball",))
    summary = collect(tmp_path, cfg, progress=False)
    assert [(f["split"], f["seed"]) for f in summary["failed"]] == [("train", 100001)]
    assert summary["failed"][0]["error"] == "RuntimeError: the episode broke"
    train = load_split(tmp_path / "train.npz")
    assert sorted(set(train.seed)) == [100000, 100002] and list(train.episode) == [0, 0, 1, 1]
    assert json.loads((tmp_path / "summary.json").read_text())["failed"] == summary["failed"]
    # The command says so and exits with 1.
    code = cli.main(["collect", "--out", str(tmp_path / "cli"), "--setting", "frontal", "--train", "3", "--val",
                     "0", "--test", "0", "--train-objects", "055_baseball"])
    assert code == 1 and "seed 100001 failed" in capsys.readouterr().err


def test_collect_checks_its_backend_flags(tmp_path):
    assert cli.main(["collect", "--out", str(tmp_path), "--address", "auto"]) == 2
    assert cli.main(["collect", "--out", str(tmp_path), "--workers", "0"]) == 2
    with pytest.raises(ValueError, match="backend"):
        collect(tmp_path, TINY, backend="slurm", progress=False)
    assert not any(tmp_path.iterdir())


def test_a_stopped_collection_resumes_with_the_same_files(monkeypatch, tmp_path):
    """Finished episodes are kept as shards at once; --resume runs only the missing ones
    and builds the same split files; another config or no --resume is refused."""
    calls = []

    def counting(env, cfg, seed):
        calls.append(seed)
        return _fake_episode(env, cfg, seed + 1 if seed == 100001 else seed)  # no failure here

    monkeypatch.setattr(collect_module, "collect_episode", counting)
    monkeypatch.setattr(runner, "cached_env", lambda *args: SimpleNamespace(object_name="055_baseball"))
    cfg = CollectConfig(settings=("frontal", "curved"), episodes={"train": 2, "val": 1, "test": 0},
                        train_objects=("055_baseball",))
    whole = collect(tmp_path / "whole", cfg, progress=False)
    assert len(calls) == 6 and whole["episodes_run"] == 6
    # A run stopped after its first episodes: shards of the others are missing (one is corrupt).
    shards = sorted((tmp_path / "whole" / "episodes").rglob("*.npz"))
    assert len(shards) == 6
    part = tmp_path / "part"
    (part / "episodes").mkdir(parents=True)
    for f in shards[:3]:
        dest = part / f.relative_to(tmp_path / "whole")
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_bytes(f.read_bytes())
    dest.write_bytes(b"not an npz")
    (part / "episodes" / "config.json").write_bytes((tmp_path / "whole" / "episodes" / "config.json").read_bytes())
    with pytest.raises(ValueError, match="resume"):
        collect(part, cfg, progress=False)
    calls.clear()
    resumed = collect(part, cfg, progress=False, resume=True)
    assert resumed["episodes_resumed"] == 2 and resumed["episodes_run"] == 4 and len(calls) == 4
    for split in ("train", "val"):
        a, b = load_split(tmp_path / "whole" / f"{split}.npz"), load_split(part / f"{split}.npz")
        for k in ARRAY_FIELDS:
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=f"{split} {k}")
    with pytest.raises(ValueError, match="another config"):
        collect(part, CollectConfig(settings=("frontal",), episodes={"train": 2, "val": 1, "test": 0},
                                    train_objects=("055_baseball",)), progress=False, resume=True)


def test_collect_refuses_bad_configs():
    with pytest.raises(ValueError, match="unknown settings"):
        CollectConfig(settings=("frontal", "sideways"))
    with pytest.raises(ValueError, match="ground truth"):
        CollectConfig(agents=("kf", "oracle"))
    with pytest.raises(ValueError, match="unknown agent"):
        CollectConfig(agents=("kff",))
    with pytest.raises(ValueError, match="unknown agent"):
        CollectConfig(agents=("kf", 3))
    with pytest.raises(ValueError, match="ground truth"):
        CollectConfig(agents=("oracle@weights.pt",))
    with pytest.raises(ValueError, match="tuple of agent names"):
        CollectConfig(agents="kf")
    with pytest.raises(ValueError, match="tuple of agent names"):
        CollectConfig(agents=())
    with pytest.raises(ValueError, match="grasp_source"):
        CollectConfig(grasp_source="lidar")


def test_sigterm_stops_a_collection_with_its_finished_episodes_kept(monkeypatch, tmp_path, capsys):
    """SIGTERM (a background run's stop) ends the collection as Ctrl-C does: exit 130, the
    shards of the finished episodes kept for --resume."""
    import os
    import signal

    def terminated_at_the_third(env, cfg, seed):
        if seed == 100002:
            os.kill(os.getpid(), signal.SIGTERM)
        return _fake_episode(env, cfg, seed + 5)

    monkeypatch.setattr(collect_module, "collect_episode", terminated_at_the_third)
    monkeypatch.setattr(runner, "cached_env", lambda *args: SimpleNamespace(object_name="055_baseball"))
    before = signal.getsignal(signal.SIGTERM)
    code = cli.main(["collect", "--out", str(tmp_path), "--setting", "frontal", "--train", "5", "--val", "0",
                     "--test", "0", "--train-objects", "055_baseball"])
    assert code == 130 and "--resume" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) == before
    kept = sorted(p.name for p in (tmp_path / "episodes" / "train").iterdir())
    assert kept == ["frontal-100000.npz", "frontal-100001.npz"] and not (tmp_path / "train.npz").exists()


def test_a_mix_of_agents_drives_the_episodes_by_seed(tmp_path):
    """Episode seed s is driven by agents[s % n]: in a kf / RL-policy mix, the kf episodes
    are those of a kf-only collection, frame for frame, and the policy's differ; a policy
    whose weights are missing is refused before any episode."""
    one = dict(settings=("frontal",), episodes={"train": 2, "val": 0, "test": 0}, episode_steps=80,
               grasp_source="annotations", frame_every=10, train_objects=("055_baseball",))
    mix = CollectConfig(**one, agents=("kf", "dynamoma-rl-kf"))
    assert [mix.agent_for(s) for s in (100000, 100001, 100002)] == ["kf", "dynamoma-rl-kf", "kf"]
    a = load_split(collect(tmp_path / "kf", CollectConfig(**one), progress=False) and tmp_path / "kf" / "train.npz")
    b = load_split(collect(tmp_path / "mix", mix, progress=False) and tmp_path / "mix" / "train.npz")
    assert b.meta["config"]["agents"] == ["kf", "dynamoma-rl-kf"]
    for data in (a, b):
        assert sorted(set(data.seed)) == [100000, 100001]
    kf_a, kf_b = a.subset(a.seed == 100000), b.subset(b.seed == 100000)
    for k in ("times", "grasps", "object_poses", "camera_poses", "candidates", "target", "step"):
        np.testing.assert_array_equal(getattr(kf_a, k), getattr(kf_b, k), err_msg=k)
    rl_a, rl_b = a.subset(a.seed == 100001), b.subset(b.seed == 100001)
    assert len(rl_b) > 0 and not (len(rl_a) == len(rl_b) and np.array_equal(rl_a.camera_poses, rl_b.camera_poses))
    with pytest.raises(ValueError, match="cannot be built"):
        collect(tmp_path / "bad", CollectConfig(**one, agents=("dynamoma-rl@" + str(tmp_path / "none.pt"),)),
                progress=False)
