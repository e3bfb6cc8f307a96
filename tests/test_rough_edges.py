"""Bad input a new user tries: each gets a clear error naming the problem, or a documented
safe behaviour (issue 16, section 2)."""

import os
import json
import tomllib
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import dynamoma.perception.annotations as ann
from dynamoma import cli
from dynamoma.perception.grasps import GraspSet

ROOT = Path(__file__).resolve().parents[1]


def _fake_annotate(calls):
    """A stand-in for the 30-s annotation build: 60 grasps, counted in ``calls``."""

    def annotate(mesh, cfg=None, g=None, seed=0, name=""):
        calls.append(name)
        n = 60
        return ann.ObjectGrasps(name=name, grasps=GraspSet(np.tile(np.eye(4), (n, 1, 1)), np.ones(n), np.full(n, 0.05)),
                                mu=np.full(n, 0.3), graspable=True, reason="", n_candidates=n, build_seconds=0.0,
                                seed=int(seed))

    return annotate


# ------------------------------------------------------------------ grasp annotation cache
def test_build_grasps_on_a_read_only_cache_fails_before_building(tmp_path, monkeypatch, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    real_access = os.access
    # Root writes into read-only folders: answer for it as a read-only mount would.
    monkeypatch.setattr(os, "access", lambda p, mode: False if Path(p) == ro and mode & os.W_OK else real_access(p, mode))
    calls = []
    monkeypatch.setattr(ann, "annotate_mesh", _fake_annotate(calls))
    try:
        assert cli.main(["build-grasps", "077_rubiks_cube", "--cache", str(ro)]) == 2
        assert f"{ro} is not writable" in capsys.readouterr().err and calls == []
        with pytest.raises(ValueError, match="not writable"):  # the library checks before a build too
            ann.load_annotations(trimesh.creation.box((0.05, 0.05, 0.05)), cache_dir=ro, name="box")
        assert calls == []
    finally:
        ro.chmod(0o700)


def test_cache_entry_with_no_grasps_but_marked_graspable_is_rebuilt(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(ann, "annotate_mesh", _fake_annotate(calls))
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    first = ann.load_annotations(box, cache_dir=tmp_path, name="box")
    (path,) = tmp_path.glob("box_*.npz")
    ann.ObjectGrasps(name="box", grasps=GraspSet.empty(), mu=np.zeros(0), graspable=True, reason="", n_candidates=0,
                     build_seconds=0.0, seed=0, key=first.key).save(path)  # a valid npz that contradicts itself
    again = ann.load_annotations(box, cache_dir=tmp_path, name="box")
    assert calls == ["box", "box"] and not again.from_cache and len(again) == 60
    assert len(ann.ObjectGrasps.load(path)) == 60


def test_dynamoma_cache_pointing_at_a_file(tmp_path, monkeypatch, capsys):
    f = tmp_path / "cache.txt"
    f.write_text("")
    monkeypatch.delenv("DYNAMOMA_GRASP_CACHE", raising=False)
    monkeypatch.setenv("DYNAMOMA_CACHE", str(f))
    calls = []
    monkeypatch.setattr(ann, "annotate_mesh", _fake_annotate(calls))
    assert cli.main(["build-grasps", "077_rubiks_cube"]) == 2
    err = capsys.readouterr().err
    assert "$DYNAMOMA_CACHE" in err and f"{f} is a file, not a folder" in err and calls == []
    import dynamoma.sim.runner as runner

    monkeypatch.setattr(runner, "run_benchmark", lambda *a, **k: pytest.fail("the benchmark started"))
    assert cli.main(["benchmark", "--trials", "1", "--workers", "1", "--out", str(tmp_path / "r.jsonl")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    with pytest.raises(ValueError, match="DYNAMOMA_CACHE"):
        ann.load_annotations(trimesh.creation.box((0.05, 0.05, 0.05)), name="box")


# ------------------------------------------------------------------ train-predictor configuration
@pytest.mark.parametrize("text, named", [
    ('epochs = "ten"', "'epochs'"),
    ("d_model = 30\nn_heads = 4", "'d_model'"),
    ("num_modes = 0", "'num_modes'"),
    ("this is: not [toml", "bad.toml"),
])
def test_train_predictor_config_errors_name_the_field_or_file(tmp_path, capsys, text, named):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(f'data = "{tmp_path / "no_data"}"\n{text}\n')
    assert cli.main(["train-predictor", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert named in err and str(cfg) in err


# ------------------------------------------------------------------ checkpoint vs data feature config
def _checkpoint(path, meta=None):
    from dynamoma.predict.checkpoint import save_checkpoint
    from dynamoma.predict.features import FeatureConfig
    from dynamoma.predict.normalize import RangeNormalizer
    from dynamoma.predict.train import TrainConfig, build_core

    torch.manual_seed(0)
    fcfg = FeatureConfig()  # history_dt 0.04
    anchors = np.random.default_rng(0).normal(size=(4, 8, 9)).astype(np.float32)
    core = build_core(TrainConfig(num_modes=4, d_model=32, n_heads=2, n_layers=1, ffn_dim=64), fcfg,
                      RangeNormalizer(np.zeros((8, 9)), np.full((8, 9), 0.1)), anchors)
    return save_checkpoint(path, core, fcfg, meta=meta)


def _collect_config(**changes):
    return {"horizon": 8, "dt": 0.1, "history_len": 12, "history_dt": 0.04, "max_candidates": 16, "frame_every": 5,
            **changes}


def test_checkpoint_whose_feature_values_differ_is_refused_by_evaluator_and_agent(tmp_path):
    from dynamoma.agents.diffusion import DynamomaAgent
    from dynamoma.predict.data import save_split
    from dynamoma.predict.diffusion import load_predictor
    from dynamoma.predict.evaluate import main as evaluate

    # Trained on data with another history_dt than its feature config says: same shapes.
    bad = _checkpoint(tmp_path / "bad.pt", meta={"data_meta": {"collect_config": _collect_config(history_dt=0.02)}})
    for build in (lambda: load_predictor(bad), lambda: DynamomaAgent(checkpoint=bad)):
        with pytest.raises(ValueError, match=r"history_dt = 0.04 \(data: 0.02\)"):
            build()
    # A consistent checkpoint on test data collected with another history_dt.
    good = _checkpoint(tmp_path / "good.pt", meta={"data_meta": {"collect_config": _collect_config()}})
    n, H, M, T = 2, 12, 16, 8
    arrays = {"times": np.zeros((n, H)), "grasps": np.zeros((n, H, 9)), "object_poses": np.zeros((n, H, 9)),
              "camera_poses": np.zeros((n, H, 9)), "candidates": np.zeros((n, M, 10)),
              "candidates_mask": np.zeros((n, M), bool), "target": np.zeros((n, T, 9)),
              **{k: np.zeros(n, int) for k in ("episode", "step", "setting", "object", "seed")}}
    data = save_split(tmp_path / "test.npz", arrays, {"config": _collect_config(history_dt=0.02), "settings": ["frontal"]})
    with pytest.raises(ValueError, match=r"good.pt .*history_dt = 0.04 \(data: 0.02\)"):
        evaluate(str(data), checkpoints=[str(good)], latency_calls=0)


def _moving_split(tmp_path, n=3):
    """A tiny consistent data split: one episode of ``n`` frames 5 steps apart, the grasp
    moving along x with an identity rotation."""
    from dynamoma.predict.data import load_split, save_split

    H, M, T = 12, 16, 8
    pose = np.r_[0.0, 0.0, 0.5, 1, 0, 0, 0, 1, 0]  # identity rotation as 6-D
    hist = np.tile(pose, (n, H, 1))
    hist[..., 0] = np.linspace(0.0, 0.4, H)
    arrays = {"times": np.tile(np.arange(H) * 0.04, (n, 1)), "grasps": hist, "object_poses": hist.copy(),
              "camera_poses": np.tile(np.r_[0.0, 0.0, 1.0, 1, 0, 0, 0, 1, 0], (n, H, 1)),
              "candidates": np.zeros((n, M, 10)), "candidates_mask": np.zeros((n, M), bool),
              "target": np.tile(pose, (n, T, 1)), "episode": np.zeros(n, int), "step": np.arange(n) * 5,
              **{k: np.zeros(n, int) for k in ("setting", "object", "seed")}}
    path = save_split(tmp_path / "test.npz", arrays, {"config": _collect_config(), "settings": ["frontal"]})
    return path, load_split(path)


def test_evaluator_reports_the_other_selection_rules_as_rows(tmp_path):
    from dynamoma.predict.evaluate import main as evaluate

    ck = _checkpoint(tmp_path / "p.pt", meta={"data_meta": {"collect_config": _collect_config()},
                                              "keep_ratio": 0.5})
    data, _ = _moving_split(tmp_path)
    out = tmp_path / "eval.json"
    assert evaluate(str(data), checkpoints=[str(ck)], json_path=str(out), latency_calls=0) == 0
    preds = json.loads(out.read_text())["predictors"]
    assert preds["dynamoma"]["selection"] == "confidence"
    for rule in ("argmax", "risk", "risk-sticky"):
        row = preds[f"dynamoma:{rule}"]
        assert row["selection_of"] == "dynamoma" and np.isfinite(row["all"]["ade_cm"]) and "frontal" in row


def test_a_checkpoint_can_select_its_mode_by_risk(tmp_path):
    from dynamoma.predict.diffusion import load_predictor
    from dynamoma.predict.selection import mode_risks, sticky_risk_select

    meta = {"data_meta": {"collect_config": _collect_config()}, "keep_ratio": 0.7, "selection": "risk"}
    pred = load_predictor(_checkpoint(tmp_path / "risk.pt", meta=meta))
    _, d = _moving_split(tmp_path)
    p = pred.predict(d.history(0))
    risks = mode_risks(p.trajectories[..., :3], p.confidences)
    assert pred.selection == "risk" and p.selected == int(np.argmin(risks)) and np.allclose(p.risks, risks)
    for previous in range(len(risks)):
        assert pred.reselect(p, previous) == sticky_risk_select(risks, previous, 0.7)
    with pytest.raises(ValueError, match="selection must be one of"):
        load_predictor(_checkpoint(tmp_path / "bad.pt", meta={**meta, "selection": "vote"}))


# ------------------------------------------------------------------ dependencies
def test_pyyaml_is_declared_and_pinned():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = [d for d in deps if d.lower().startswith("pyyaml")]
    assert pins == [f"pyyaml=={version('pyyaml')}"]
    assert f"PyYAML=={version('pyyaml')}" in (ROOT / "constraints.txt").read_text().splitlines()


# ------------------------------------------------------------------ the environment's action
def test_action_fields_with_wrong_types_or_missing():
    from dynamoma.sim.env import Action

    with pytest.raises(ValueError, match="close"):
        Action(np.eye(4), close="no")
    for build in (lambda: Action(), lambda: Action.coerce({"close": True})):
        with pytest.raises(ValueError, match="tcp_target is missing"):
            build()
    with pytest.raises(ValueError, match="tcp_target"):
        Action(np.eye(3))
    a = Action(np.array([1.0, 2.0, 0.5, 0.0, 0.0, np.pi / 2]))  # position + rotation vector
    np.testing.assert_allclose(a.tcp_target, [[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 0.5], [0, 0, 0, 1]], atol=1e-12)


def _env(source):
    from dynamoma.sim.env import DommEnv
    from dynamoma.sim.scenarios import preset

    # check_env compares observations with np.allclose, where NaN (the object not seen yet)
    # never equals itself: take an object the wrist camera sees from the first frame.
    return DommEnv(preset("frontal").replace(objects=("004_sugar_box",)), grasp_source=source)


@pytest.mark.parametrize("source", ["annotations", "camera"])
def test_check_env_passes_for_both_grasp_sources(source):
    from gymnasium.utils.env_checker import check_env

    env = _env(source)
    check_env(env, skip_render_check=True)  # the bare environment, info included
    env.action_space.seed(1)
    env.reset(seed=1)
    for _ in range(3):  # every sample is a valid action
        env.step(env.action_space.sample())
    # An opening outside [0, gripper_max] is clipped (documented on Action), not an error.
    env.step({"tcp_target": env.robot.pose("tcp", env.world.q()), "gripper": 5.0})
    assert 0.0 <= env.world.q()[-1] <= env.robot.gripper_max + 1e-6
    env.close()


def test_step_info_is_reproducible_and_the_timings_are_an_attribute():
    """Two runs of the same seed and actions give equal step infos (no wall times in
    them); the controller's full StepInfo, wall times included, is ``controller_info``."""
    from gymnasium.utils.env_checker import data_equivalence

    env = _env("annotations")
    infos = []
    for _ in range(2):
        env.action_space.seed(3)
        env.reset(seed=3)
        run = [env.step(env.action_space.sample())[4] for _ in range(3)]
        infos.append(run)
    assert all(data_equivalence(a, b, exact=True) for a, b in zip(*infos))
    last = infos[1][-1]
    assert set(last["controller"]) == {"status", "hold"} and isinstance(last["controller"]["status"], str)
    assert env.controller_info.step_time > 0 and env.controller_info.status == last["controller"]["status"]
    assert last["motion"] == env.motion  # the oracle's privileged future, comparable by value
    env.close()


def test_evaluator_splits_the_error_by_whether_the_object_is_in_view(tmp_path):
    """A frame whose newest history rows repeat an older object pose is one with the object
    out of view since that sighting: ``sighting_age`` says how long, and every row of the
    evaluation has the ADE in view and out of view beside the share of frames out of view."""
    from dynamoma.predict.data import load_split, save_split
    from dynamoma.predict.evaluate import main as evaluate
    from dynamoma.predict.evaluate import sighting_age

    path, d = _moving_split(tmp_path)
    objects = d.object_poses.copy()
    objects[1, -3:] = objects[1, -4]  # out of view for the last 3 rows: 0.12 s
    objects[2, -9:] = objects[2, -10]  # and for 9 rows: 0.36 s
    arrays = {k: getattr(d, k) for k in ("times", "grasps", "camera_poses", "candidates", "candidates_mask", "target",
                                         "episode", "step", "setting", "object", "seed")}
    path = save_split(tmp_path / "stale.npz", {**arrays, "object_poses": objects}, d.meta)
    np.testing.assert_allclose(sighting_age(load_split(path)), [0.0, 0.12, 0.36], atol=1e-6)
    ck = _checkpoint(tmp_path / "p.pt", meta={"data_meta": {"collect_config": _collect_config()}})
    out = tmp_path / "eval.json"
    assert evaluate(str(path), checkpoints=[str(ck)], json_path=str(out), latency_calls=0) == 0
    preds = json.loads(out.read_text())["predictors"]
    for name in ("velocity", "sighted", "dynamoma"):
        row = preds[name]["all"]
        assert row["unseen_share"] == pytest.approx(1 / 3)
        assert np.isfinite(row["ade_seen_cm"]) and np.isfinite(row["ade_unseen_cm"])
