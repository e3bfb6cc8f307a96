"""The local backend with a worker process killed mid-run (``kill -9``): the run finishes,
every trial is recorded; the trial whose worker died is retried alone in a fresh pool,
and recorded as failed when that worker dies too."""

from __future__ import annotations

import multiprocessing
import time
from pathlib import Path

from dynamoma.sim.backends import LOCAL_TRIAL_RETRIES
from dynamoma.sim.records import load_records, trial_key
from dynamoma.sim.runner import run_benchmark
from dynamoma.sim.scenarios import preset
from stand_in_trials import DieEveryTry, HangOnFirstTry, kill_the_victim, paused_episode

RUN = dict(settings=["frontal"], controllers=["reactive", "kf"], trials=4, grasp_source="annotations",
           progress=False, workers=2)
PLAN = sorted((c, "frontal", s) for c in RUN["controllers"] for s in range(RUN["trials"]))


def test_a_worker_killed_mid_trial_costs_a_retry_not_the_run(tmp_path):
    victim = ("kf", 1)
    episode = HangOnFirstTry(tmp_path, victim, paused_episode)
    thread, killed = kill_the_victim(tmp_path)
    t0 = time.monotonic()
    payload = run_benchmark(**RUN, out=tmp_path / "k.jsonl", episode_fn=episode)
    thread.join(timeout=5)
    assert killed and time.monotonic() - t0 < 60  # the hung try was killed, not waited for
    records = load_records(tmp_path / "k.jsonl")
    assert sorted(trial_key(r) for r in records) == PLAN and payload["recorded_trials"] == len(PLAN)
    assert all(r["error"] is None for r in records)  # the retry succeeded
    tries = episode.pids(*victim)
    assert len(tries) == 2 and tries[0] == killed[0] != tries[1]  # retried in another process
    # Every record is what a run without the kill gives.
    clean = run_benchmark(**RUN, out=tmp_path / "c.jsonl", episode_fn=paused_episode)
    strip = lambda rs: {trial_key(r): {k: v for k, v in r.items() if k != "wall_s"} for r in rs}  # noqa: E731
    assert strip(records) == strip(clean["records"])
    assert not multiprocessing.active_children()


def test_a_trial_that_kills_its_worker_every_time_is_recorded_as_failed(tmp_path):
    victim = ("reactive", 2)
    episode = DieEveryTry(tmp_path, victim, paused_episode)
    payload = run_benchmark(**RUN, out=tmp_path / "d.jsonl", episode_fn=episode)
    records = {trial_key(r): r for r in load_records(tmp_path / "d.jsonl")}
    assert sorted(records) == PLAN
    failed = records[("reactive", "frontal", 2)]
    assert failed["error"].startswith("BrokenProcessPool") and f"{1 + LOCAL_TRIAL_RETRIES} tries" in failed["error"]
    assert failed["outcome"] == "error" and not failed["hold"] and failed["wall_s"] is None
    assert failed["steps"] == preset("frontal").episode_steps
    assert len(episode.pids(*victim)) == 1 + LOCAL_TRIAL_RETRIES
    assert all(r["error"] is None for k, r in records.items() if k != ("reactive", "frontal", 2))
    assert payload["results"]["reactive"]["frontal"]["errors"] == 1
    assert not multiprocessing.active_children()
