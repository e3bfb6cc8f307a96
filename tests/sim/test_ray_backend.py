"""The benchmark on Ray (``backend="ray"``) on a local two-CPU Ray instance: the same
records as the local backend, trial by trial; a worker killed mid-trial costs only that
trial, which is retried; a trial that kills its worker every time is recorded as failed.
Skipped where Ray (the ``cluster`` extra) is not installed."""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import pytest

from dynamoma import cli
from dynamoma.sim.backends import RAY_TASK_RETRIES, make_backend
from dynamoma.sim.records import load_records, trial_key
from dynamoma.sim.runner import BenchmarkInterrupted, run_benchmark
from dynamoma.sim.scenarios import preset
from stand_in_trials import DieEveryTry, HangOnFirstTry, kill_the_victim, quick_episode

HAVE_RAY = importlib.util.find_spec("ray") is not None
needs_ray = pytest.mark.skipif(not HAVE_RAY, reason="Ray is not installed (optional extra: pip install -e '.[cluster]')")

TIMING_FIELDS = {"wall_s", "timing_ms"}  # the only fields allowed to differ between runs


def _by_trial(records):
    return {trial_key(r): {k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in records}


@pytest.fixture(scope="module")
def ray_cluster(local_ray):
    """The module's local two-CPU Ray instance (conftest), with the stand-in episodes sent
    by value: they are not importable in Ray's workers."""
    ray = local_ray
    modules = [sys.modules[__name__], sys.modules[quick_episode.__module__]]
    for m in modules:
        ray.cloudpickle.register_pickle_by_value(m)
    try:
        yield ray
    finally:
        for m in modules:
            ray.cloudpickle.unregister_pickle_by_value(m)


@needs_ray
def test_ray_gives_the_local_records_trial_by_trial(ray_cluster, tmp_path):
    """Real (short) episodes, annotation mode: 2 controllers x 1 setting x 2 trials, every
    record field equal to the local backend's except the wall times."""
    sc = preset("frontal").replace(episode_steps=40)
    run = dict(scenario=sc, controllers=["reactive", "kf"], trials=2, grasp_source="annotations",
               progress=False)
    local = run_benchmark(**run, workers=1, backend="local", out=tmp_path / "local.jsonl")
    on_ray = run_benchmark(**run, workers=2, backend="ray", out=tmp_path / "ray.jsonl")
    assert on_ray["backend"] == "ray" and local["backend"] == "local"
    a, b = _by_trial(load_records(tmp_path / "local.jsonl")), _by_trial(load_records(tmp_path / "ray.jsonl"))
    assert len(a) == 4 and a.keys() == b.keys()
    assert all(r["error"] is None for r in a.values())
    assert a == b
    tables = [{c: {s: {k: v for k, v in a.items() if k != "step_ms"} for s, a in agg.items()}
               for c, agg in p["results"].items()} for p in (local, on_ray)]
    assert tables[0] == tables[1]  # the same table, timing columns aside


@needs_ray
def test_a_worker_killed_mid_trial_loses_only_that_trial_which_is_retried(ray_cluster, tmp_path):
    victim = ("kf", 1)
    episode = HangOnFirstTry(tmp_path, victim)
    thread, killed = kill_the_victim(tmp_path)
    run = dict(settings=["frontal"], controllers=["reactive", "kf"], trials=3, grasp_source="annotations",
               progress=False)
    t0 = time.monotonic()
    payload = run_benchmark(**run, backend="ray", out=tmp_path / "ray.jsonl", episode_fn=episode)
    thread.join(timeout=5)
    assert killed and time.monotonic() - t0 < 60  # the hung try was killed, not waited for
    records = load_records(tmp_path / "ray.jsonl")
    assert sorted(trial_key(r) for r in records) == sorted(
        (c, "frontal", s) for c in run["controllers"] for s in range(3))
    assert all(r["error"] is None for r in records) and payload["recorded_trials"] == 6
    tries = episode.pids(*victim)
    assert len(tries) == 2 and tries[0] == killed[0] != tries[1]  # retried in another worker process
    assert all(len(episode.pids(c, s)) == 1 for c in run["controllers"] for s in range(3) if (c, s) != victim)
    # The retried trial's record is what a local run gives.
    local = run_benchmark(**run, workers=1, out=tmp_path / "local.jsonl", episode_fn=quick_episode)
    assert _by_trial(records) == _by_trial(local["records"])


@needs_ray
def test_a_trial_that_kills_its_worker_every_time_is_recorded_as_failed(ray_cluster, tmp_path):
    victim = ("reactive", 2)
    episode = DieEveryTry(tmp_path, victim)
    payload = run_benchmark(settings=["frontal"], controllers=["reactive"], trials=4, grasp_source="annotations",
                            progress=False, backend="ray", out=tmp_path / "ray.jsonl", episode_fn=episode)
    records = {trial_key(r): r for r in load_records(tmp_path / "ray.jsonl")}
    assert sorted(records) == [("reactive", "frontal", s) for s in range(4)]
    failed = records[("reactive", "frontal", 2)]
    assert failed["error"].startswith("WorkerCrashedError") and f"{1 + RAY_TASK_RETRIES} tries" in failed["error"]
    assert failed["outcome"] == "error" and not failed["grasp"] and failed["wall_s"] is None
    assert failed["steps"] == preset("frontal").episode_steps
    assert len(episode.pids(*victim)) == 1 + RAY_TASK_RETRIES
    assert all(records[("reactive", "frontal", s)]["error"] is None for s in (0, 1, 3))
    assert payload["results"]["reactive"]["frontal"]["errors"] == 1


def interrupt_at_seed_2(scenario, controller, seed, *args):
    if seed == 2:
        raise KeyboardInterrupt  # as a Ctrl-C reaching the worker would
    return quick_episode(scenario, controller, seed, *args)


@needs_ray
def test_ctrl_c_keeps_finished_trials_and_resume_crosses_backends(ray_cluster, tmp_path):
    run = dict(settings=["frontal"], controllers=["reactive"], trials=5, grasp_source="annotations", progress=False)
    out = tmp_path / "r.jsonl"
    with pytest.raises(BenchmarkInterrupted) as info:
        run_benchmark(**run, backend="ray", out=out, episode_fn=interrupt_at_seed_2)
    assert info.value.payload["interrupted"]
    kept = load_records(out)
    assert 2 not in {r["seed"] for r in kept} and all(r["error"] is None for r in kept)
    # Continue on the local backend: the file ends as a plain local run's.
    local = run_benchmark(**run, resume=True, out=out, episode_fn=quick_episode)
    assert local["new_trials"] == 5 - len(kept) and len(load_records(out)) == 5
    assert _by_trial(load_records(out)) == _by_trial(run_benchmark(**run, episode_fn=quick_episode)["records"])


def test_ray_backend_without_ray_says_how_to_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ImportError, match=r"\.\[cluster\]"):
        make_backend("ray", workers=2)
    out = tmp_path / "r.jsonl"
    code = cli.main(["benchmark", "--setting", "frontal", "--controller", "reactive", "--trials", "1",
                     "--backend", "ray", "--grasp-source", "annotations", "--out", str(out)])
    assert code == 2 and "[cluster]" in capsys.readouterr().err and not out.exists()
    with pytest.raises(ValueError, match="backend"):
        make_backend("slurm")
    assert cli.main(["benchmark", "--setting", "frontal", "--address", "auto", "--trials", "1",
                     "--out", str(out)]) == 2
