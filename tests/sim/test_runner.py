"""The DOMM benchmark runner with a fake episode: records on disk, resume, the lock,
output checks, Ctrl-C, intervals, agents built up front, CLI argument errors."""

from __future__ import annotations

import functools
import json
import math
import multiprocessing
import os
import signal
import time

import pytest

from dynamoma import cli
from dynamoma.agents import AGENTS
from dynamoma.sim import runner
from dynamoma.sim.records import OutputError, RecordFile, load_records, trial_key
from dynamoma.sim.runner import (
    BenchmarkInterrupted,
    aggregate,
    format_table,
    mean_interval,
    run_benchmark,
    wilson_interval,
)
from dynamoma.sim.scenarios import preset, save_scenario


def fake_episode(scenario, controller, seed, grasp_source, cache_dir, env_cache):
    """A deterministic stand-in for an episode: the outcome depends on the seed only."""
    grasp = seed % 3 != 0
    return dict(
        seed=seed, object=f"obj{seed % 2}", setting=scenario.name, steps=100 + seed, closed=seed % 5 != 0,
        gaze=seed % 2 == 0, grasp=grasp, grasp_strict=grasp and seed % 2 == 0, hold=grasp and seed % 4 != 1,
        outcome="held" if grasp else "missed", episode_steps=150 + seed, pos_error=0.01 * seed,
        rot_error_deg=math.nan, timing_ms={"controller": 1.0, "physics": 2.0},
    )


class Interrupting:
    """Raise ``KeyboardInterrupt`` on the ``at``-th call (0-based); count calls."""

    def __init__(self, at: int | None = None) -> None:
        self.at, self.calls = at, []

    def __call__(self, scenario, controller, seed, *args):
        if len(self.calls) == self.at:
            raise KeyboardInterrupt
        self.calls.append((controller, scenario.name, seed))
        return fake_episode(scenario, controller, seed, *args)


class SigintOnSeed3:
    """In a worker process: send Ctrl-C (or ``sig``) to the benchmark's process at seed 3,
    then hang."""

    def __init__(self, sig=signal.SIGINT) -> None:
        self.pid, self.sig = os.getpid(), sig

    def __call__(self, scenario, controller, seed, *args):
        if seed == 3:
            os.kill(self.pid, self.sig)
            time.sleep(30)
        time.sleep(0.02)
        return fake_episode(scenario, controller, seed, *args)


def crash_kf(scenario, controller, seed, *args):
    if controller == "kf":
        raise FileNotFoundError("no such checkpoint")
    return fake_episode(scenario, controller, seed, *args)


RUN = dict(settings=["frontal", "chasing"], controllers=["reactive", "kf"], trials=4, progress=False)


def _strip(records):
    """Records without wall time, keyed by trial, for comparing runs."""
    return {trial_key(r): {k: v for k, v in r.items() if k != "wall_s"} for r in records}


# ------------------------------------------------------------------ statistics
@pytest.mark.parametrize("k, n, lo, hi", [(0, 10, 0.0, 0.2775), (5, 10, 0.2366, 0.7634), (10, 10, 0.7225, 1.0),
                                          (1, 10, 0.0179, 0.4042), (81, 263, 0.2553, 0.3662)])
def test_wilson_interval_textbook_values(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)
    with pytest.raises(ValueError):
        wilson_interval(0, 0)


def test_mean_interval():
    lo, hi = mean_interval([1.0, 2.0, 3.0, 4.0])
    half = 1.959963984540054 * math.sqrt(5 / 3) / 2
    assert (lo, hi) == pytest.approx((2.5 - half, 2.5 + half))
    assert all(math.isnan(x) for x in mean_interval([3.0]))


def test_aggregate_and_table():
    sc = preset("frontal")
    recs = [runner.run_trial(sc, "reactive", s, "annotations", episode_fn=fake_episode) for s in range(6)]
    crash = runner.run_trial(sc, "reactive", 6, "annotations", episode_fn=lambda *a: 1 / 0)
    a = aggregate(recs + [crash])["frontal"]
    assert a["trials"] == 7 and a["errors"] == 1 and a["grasp_source"] == "annotations"
    assert crash["error"].startswith("ZeroDivisionError") and crash["steps"] == sc.episode_steps
    grasp = [s % 3 != 0 for s in range(6)] + [False]
    assert a["GraspSR"] == pytest.approx(100 * 4 / 7)
    assert a["GraspSR_ci"] == pytest.approx([100 * x for x in wilson_interval(4, 7)])
    # EStep: steps where the grasp succeeded, the scenario's episode_steps otherwise.
    lengths = [100 + s if g else 900 for s, g in zip(range(7), grasp)]
    assert a["EStep"] == pytest.approx(sum(lengths) / 7)
    assert a["HoldSR"] == pytest.approx(100 * 2 / 7)  # seeds 2, 4
    assert a["CloseRate"] == pytest.approx(100 * 4 / 7)  # seeds 1-4
    assert a["per_object"]["obj0"] == {"trials": 3, "HoldSR": pytest.approx(200 / 3), "GraspSR": pytest.approx(200 / 3)}
    assert a["step_ms"] == {"controller": 1.0, "physics": 2.0}
    assert a["outcomes"] == {"error": 1, "held": 4, "missed": 2}
    assert recs[0]["rot_error_deg"] is None  # NaN is written as null
    table = format_table({"reactive": aggregate(recs + [crash])}, ["frontal", "lateral"])
    assert "grasp source: annotations" in table and "7 trials (1 crashed)" in table
    assert f"{100 * 4 / 7:5.1f} [" in table and "reactive" in table


# ------------------------------------------------------------------ records, resume, interrupt
def test_records_on_disk_and_summary(tmp_path):
    out = tmp_path / "run.jsonl"
    payload = run_benchmark(**RUN, out=out, episode_fn=fake_episode)
    recs = load_records(out)
    assert len(recs) == 16 and len(out.read_text().splitlines()) == 16
    assert {r["seed"] for r in recs} == {0, 1, 2, 3}
    r = recs[0]
    for k in ("schema", "controller", "setting", "seed", "grasp_source", "scenario_setting", "scenario_episode_steps",
              "scenario_digest", "object", "steps", "closed", "gaze", "grasp", "grasp_strict", "hold", "outcome",
              "episode_steps", "pos_error", "rot_error_deg", "timing_ms", "wall_s", "error"):
        assert k in r
    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["results"] == json.loads(json.dumps(payload["results"]))
    assert "records" not in summary and summary["records_path"] == str(out)
    assert not (tmp_path / "run.jsonl.lock").exists()


def test_resume_after_interrupt_equals_uninterrupted_run(tmp_path, capsys):
    full = run_benchmark(**RUN, out=tmp_path / "full.jsonl", episode_fn=fake_episode)
    part = tmp_path / "part.jsonl"
    with pytest.raises(BenchmarkInterrupted) as info:
        run_benchmark(**RUN, out=part, episode_fn=Interrupting(at=3))
    assert info.value.payload["interrupted"] and info.value.payload["recorded_trials"] == 3
    assert "INCOMPLETE: 3 of 16" in capsys.readouterr().out  # the partial table is printed
    assert [r["seed"] for r in load_records(part)] == [0, 1, 2]
    with open(part, "a") as fh:  # a torn last line, as from a killed writer
        fh.write('{"controller": "reac')
    second = Interrupting()
    resumed = run_benchmark(**RUN, out=part, resume=True, episode_fn=second)
    assert len(second.calls) == 13 and ("reactive", "frontal", 0) not in second.calls
    assert _strip(load_records(part)) == _strip(load_records(tmp_path / "full.jsonl"))
    assert resumed["results"] == full["results"]
    # Resuming a complete file runs nothing and rebuilds the same table.
    again = Interrupting()
    assert run_benchmark(**RUN, out=part, resume=True, episode_fn=again)["results"] == full["results"]
    assert again.calls == []


def test_resume_refuses_another_grasp_source_or_scenario(tmp_path):
    out = tmp_path / "r.jsonl"
    run_benchmark(**RUN, out=out, episode_fn=fake_episode, grasp_source="annotations")
    with pytest.raises(ValueError, match="grasp source"):
        run_benchmark(**RUN, out=out, resume=True, episode_fn=fake_episode, grasp_source="camera")
    changed = preset("frontal").replace(speed=(0.1, 0.2))
    with pytest.raises(ValueError, match="differs"):
        run_benchmark(None, ["kf"], 2, scenario=changed, out=out, resume=True, episode_fn=fake_episode,
                      grasp_source="annotations", progress=False)


def test_serial_ctrl_c_exits_130_with_trials_on_disk(tmp_path, monkeypatch, capsys):
    out = tmp_path / "c.jsonl"
    monkeypatch.setattr(runner, "run_benchmark", functools.partial(run_benchmark, episode_fn=Interrupting(at=3)))
    rc = cli.main(["benchmark", "--setting", "frontal", "--controller", "reactive", "--trials", "10",
                   "--workers", "1", "--out", str(out)])
    assert rc == 130
    assert [r["seed"] for r in load_records(out)] == [0, 1, 2]
    assert json.loads((tmp_path / "c.json").read_text())["interrupted"] is True
    captured = capsys.readouterr()
    assert "reactive" in captured.out and "interrupted" in captured.err


def test_pool_matches_serial_and_ctrl_c_terminates_workers(tmp_path):
    serial = run_benchmark(**RUN, out=tmp_path / "s.jsonl", episode_fn=fake_episode)
    pooled = run_benchmark(**RUN, out=tmp_path / "p.jsonl", workers=2, episode_fn=fake_episode)
    assert _strip(load_records(tmp_path / "p.jsonl")) == _strip(load_records(tmp_path / "s.jsonl"))
    assert pooled["results"] == serial["results"]
    out = tmp_path / "i.jsonl"
    t0 = time.perf_counter()
    # As an interactive shell gives it: an earlier test in the suite leaves SIGINT ignored
    # (SIG_IGN) in this process, which a run started in the background also inherits.
    handler = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(BenchmarkInterrupted):
            run_benchmark(["frontal"], ["reactive"], 8, workers=2, out=out, episode_fn=SigintOnSeed3(),
                          progress=False)
    finally:
        signal.signal(signal.SIGINT, handler)
    assert time.perf_counter() - t0 < 15  # the hanging worker was terminated, not awaited
    assert not multiprocessing.active_children()
    assert 3 not in {r["seed"] for r in load_records(out)}
    assert not (tmp_path / "i.jsonl.lock").exists()
    # SIGTERM stops it the same way, with SIGINT ignored (a run started in the background)
    term = tmp_path / "t.jsonl"
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(BenchmarkInterrupted):
        run_benchmark(["frontal"], ["reactive"], 8, workers=2, out=term, episode_fn=SigintOnSeed3(signal.SIGTERM),
                      progress=False)
    assert signal.getsignal(signal.SIGTERM) == before and not multiprocessing.active_children()
    assert 3 not in {r["seed"] for r in load_records(term)} and not (tmp_path / "t.jsonl.lock").exists()


# ------------------------------------------------------------------ output checks and the lock
def test_bad_output_fails_before_any_trial(tmp_path):
    calls = Interrupting()
    (tmp_path / "dir.jsonl").mkdir()
    (tmp_path / "file").write_text("")
    (tmp_path / "old.jsonl").write_text("")
    for out, msg in [(tmp_path / "dir.jsonl", "is a directory"), (tmp_path / "file" / "x.jsonl", "file"),
                     (tmp_path / "old.jsonl", "exists")]:
        with pytest.raises(OutputError, match=msg):
            run_benchmark(**RUN, out=out, episode_fn=calls)
    assert calls.calls == []
    run_benchmark(**RUN, out=tmp_path / "old.jsonl", overwrite=True, episode_fn=calls)
    assert len(load_records(tmp_path / "old.jsonl")) == 16


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_fails_before_any_trial(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    calls = Interrupting()
    try:
        with pytest.raises(OutputError, match="not writable"):
            run_benchmark(**RUN, out=ro / "x.jsonl", episode_fn=calls)
    finally:
        ro.chmod(0o700)
    assert calls.calls == []


def test_lock_refuses_a_second_run(tmp_path):
    out = tmp_path / "l.jsonl"
    calls = Interrupting()
    with RecordFile(out):  # a first run holding the file
        with pytest.raises(OutputError, match="another run"):
            run_benchmark(**RUN, out=out, resume=True, episode_fn=calls)
        with pytest.raises(OutputError, match="another run"):
            run_benchmark(**RUN, out=out, overwrite=True, episode_fn=calls)
    assert calls.calls == [] and out.read_text() == ""
    run_benchmark(**RUN, out=out, resume=True, episode_fn=calls)  # released: the next run goes on
    assert len(calls.calls) == 16


# ------------------------------------------------------------------ agents and arguments
class _BrokenAgent:
    def __init__(self, **kwargs):
        raise FileNotFoundError("models/predictor/missing.pt")


def test_agent_that_cannot_be_built_fails_up_front(tmp_path, monkeypatch):
    monkeypatch.setitem(AGENTS, "broken", _BrokenAgent)
    calls = Interrupting()
    with pytest.raises(ValueError, match="'broken' cannot be built: FileNotFoundError: models/predictor/missing.pt"):
        run_benchmark(["frontal"], ["reactive", "broken"], 2, out=tmp_path / "a.jsonl", episode_fn=calls)
    with pytest.raises(ValueError, match="unknown controller 'telepathy'"):
        run_benchmark(["frontal"], ["telepathy"], 2, out=tmp_path / "a.jsonl", episode_fn=calls)
    assert calls.calls == [] and not (tmp_path / "a.jsonl").exists()
    assert cli.main(["benchmark", "--controller", "broken", "--out", str(tmp_path / "b.jsonl")]) == 2


def test_controller_whose_every_trial_crashed_fails_the_command(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(runner, "run_benchmark", functools.partial(run_benchmark, episode_fn=crash_kf))
    rc = cli.main(["benchmark", "--setting", "frontal", "--controller", "reactive,kf", "--trials", "2",
                   "--workers", "1", "--out", str(tmp_path / "k.jsonl")])
    assert rc == 1 and "every trial of 'kf' crashed" in capsys.readouterr().err


def test_seed_rule(tmp_path):
    p = run_benchmark(["lateral"], ["reactive"], 3, seed_offset=5, episode_fn=fake_episode, progress=False)
    assert [r["seed"] for r in p["records"]] == [5, 6, 7] and p["seeds"] == {"lateral": [5, 7]}
    sc = preset("frontal").replace(name="mine", seed=7)
    p = run_benchmark(None, ["reactive"], 2, scenario=sc, episode_fn=fake_episode, progress=False)
    assert [r["seed"] for r in p["records"]] == [7, 8]
    with pytest.raises(ValueError, match="give one of them"):
        run_benchmark(None, ["reactive"], 2, scenario=sc, seed_offset=3, episode_fn=fake_episode)


@pytest.mark.parametrize("argv, msg", [
    (["--controller", ""], "at least one controller"),
    (["--controller", " , "], "at least one controller"),
    (["--workers", "0"], "--workers"),
    (["--workers", "-2"], "--workers"),
    (["--trials", "0"], "--trials"),
    (["--setting", "frontal", "--scenario", "SCENARIO"], "--scenario"),
    (["--scenario", "SCENARIO", "--seed-offset", "3"], "give one of them"),
    (["--resume"], "--resume needs --out"),
    (["--setting", "sideways"], "unknown scenario preset"),
])
def test_cli_argument_errors(tmp_path, monkeypatch, capsys, argv, msg):
    save_scenario(preset("frontal").replace(name="mine", seed=5), tmp_path / "s.toml")
    calls = Interrupting()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(runner, "run_benchmark", functools.partial(run_benchmark, episode_fn=calls))
    argv = [str(tmp_path / "s.toml") if a == "SCENARIO" else a for a in argv]
    assert cli.main(["benchmark", *argv]) == 2
    assert msg in capsys.readouterr().err and calls.calls == []
