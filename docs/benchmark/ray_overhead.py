"""What Ray costs on this machine, for docs/benchmark/cluster.md: a local Ray instance's
start and stop, the per-task cost of the Ray and local backends (stand-in trials of
``tests/sim/stand_in_trials.py``: no simulator), one round trip to a Ray actor and to a
worker process, a training-env step through each, and the one-time build of a worker's
environment.

    MUJOCO_GL=egl OPENBLAS_NUM_THREADS=1 nice -n 5 .venv/bin/python docs/benchmark/ray_overhead.py \\
        --json docs/benchmark/cluster_overhead.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "sim"))  # the stand-in trials

import stand_in_trials  # noqa: E402

from dynamoma.sim.backends import LocalBackend, RayBackend, connect_ray  # noqa: E402
from dynamoma.sim.runner import TrialJob  # noqa: E402
from dynamoma.sim.scenarios import preset  # noqa: E402


def _jobs(n: int, episode) -> list[TrialJob]:
    sc = preset("frontal")
    return [TrialJob(episode, sc, "kf", i, "annotations", None) for i in range(n)]


def _run(backend, jobs) -> float:
    t0 = time.perf_counter()
    backend.run(jobs, lambda r: None)
    return time.perf_counter() - t0


def ray_start_stop(repeats: int, workers: int) -> dict:
    """Seconds to start a local Ray instance, to run its first ``workers`` tasks (starting
    the worker processes) and to shut it down."""
    import ray

    out = {"init_s": [], "first_tasks_s": [], "shutdown_s": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        connect_ray(workers)
        t1 = time.perf_counter()
        RayBackend(workers).run(_jobs(workers, stand_in_trials.quick_episode), lambda r: None)
        t2 = time.perf_counter()
        ray.shutdown()
        t3 = time.perf_counter()
        out["init_s"].append(t1 - t0)
        out["first_tasks_s"].append(t2 - t1)
        out["shutdown_s"].append(t3 - t2)
    return out


def per_task(workers: int, n_quick: int, n_paused: int, pause: float) -> dict:
    """Per-task cost of each backend with ``workers`` warm workers: ``n_quick`` trials that
    do nothing (the wall time per task is the backend's throughput limit) and ``n_paused``
    trials of ``pause`` s (the wall time beyond ``pause * n / workers``, per task)."""
    import ray

    out = {}
    connect_ray(workers)
    try:
        ray_b = RayBackend(workers)
        _run(ray_b, _jobs(4 * workers, stand_in_trials.quick_episode))  # warm the workers
        quick = _run(ray_b, _jobs(n_quick, stand_in_trials.quick_episode))
        paused = _run(ray_b, _jobs(n_paused, stand_in_trials.paused_episode))
        out["ray"] = {"quick_ms_per_task": 1e3 * quick / n_quick,
                      "paused_overhead_ms_per_task": 1e3 * (paused - pause * n_paused / workers) * workers / n_paused}
        out["ray_actor_round_trip_ms"] = _actor_round_trip(500)
    finally:
        ray.shutdown()
    local = LocalBackend(workers)  # a fresh pool per run: its start is in these numbers
    quick = _run(local, _jobs(n_quick, stand_in_trials.quick_episode))
    paused = _run(local, _jobs(n_paused, stand_in_trials.paused_episode))
    out["local"] = {"quick_ms_per_task": 1e3 * quick / n_quick,
                    "paused_overhead_ms_per_task": 1e3 * (paused - pause * n_paused / workers) * workers / n_paused}
    out["process_pipe_round_trip_ms"] = _pipe_round_trip(500)
    return out


class _Echo:
    def echo(self, x):
        return x


def _actor_round_trip(n: int) -> float:
    """Median ms of one call to a Ray actor and back (a small payload)."""
    import ray

    actor = ray.remote(_Echo).options(num_cpus=1).remote()
    ray.get(actor.echo.remote(0))
    times = []
    for i in range(n):
        t0 = time.perf_counter()
        ray.get(actor.echo.remote(i))
        times.append(time.perf_counter() - t0)
    ray.kill(actor)
    return 1e3 * statistics.median(times)


def _echo_main(conn) -> None:
    while True:
        x = conn.recv()
        if x is None:
            return
        conn.send(x)


def _pipe_round_trip(n: int) -> float:
    """Median ms of one message to a worker process and back over a pipe."""
    ctx = mp.get_context("forkserver")
    parent, child = ctx.Pipe()
    p = ctx.Process(target=_echo_main, args=(child,), daemon=True)
    p.start()
    parent.send(0), parent.recv()
    times = []
    for i in range(n):
        t0 = time.perf_counter()
        parent.send(i)
        parent.recv()
        times.append(time.perf_counter() - t0)
    parent.send(None)
    p.join()
    return 1e3 * statistics.median(times)


def env_steps(steps: int) -> dict:
    """Training-env steps per second, 4 slots over 2 workers, processes vs Ray actors
    (the first steps, which build the worlds, not timed)."""
    import numpy as np
    import torch

    from dynamoma.policy.config import PolicyConfig
    from dynamoma.train.rewards import RewardConfig
    from dynamoma.train.vec_env import DommVecEnv, TrainEnvConfig

    cfg = TrainEnvConfig(num_envs=4, workers=2, episode_steps=200, objects=("055_baseball", "017_orange"),
                         settings=("frontal", "lateral"))
    out = {}
    for backend in ("process", "ray"):
        t0 = time.perf_counter()
        env = DommVecEnv(replace(cfg, workers_backend=backend), PolicyConfig(), RewardConfig())
        built = time.perf_counter() - t0
        rng = np.random.default_rng(0)
        actions = [torch.from_numpy(rng.uniform(-1, 1, (4, 9)).astype(np.float32)) for _ in range(steps + 10)]
        for a in actions[:10]:
            env.step(a)
        t0 = time.perf_counter()
        for a in actions[10:]:
            env.step(a)
        dt = time.perf_counter() - t0
        env.close()
        out[backend] = {"build_s": built, "ms_per_step": 1e3 * dt / steps, "env_steps_per_s": 4 * steps / dt}
    return out


def env_build() -> dict:
    """Seconds a worker spends once building its frontal environment (annotation mode) and
    playing its first reset."""
    from dynamoma.sim.runner import cached_env

    t0 = time.perf_counter()
    env = cached_env(preset("frontal"), "annotations", None, {})
    t1 = time.perf_counter()
    env.reset(seed=0)
    return {"build_s": t1 - t0, "first_reset_s": time.perf_counter() - t1}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", type=int, default=2000, help="do-nothing tasks per backend")
    ap.add_argument("--paused", type=int, default=400, help="0.05 s tasks per backend")
    ap.add_argument("--env-steps", type=int, default=200)
    ap.add_argument("--json")
    args = ap.parse_args()
    import ray

    ray.cloudpickle.register_pickle_by_value(stand_in_trials)  # not importable in Ray's workers
    res = {"load_average_before": os.getloadavg(), "cpus": os.cpu_count(), "workers": args.workers}
    res["start_stop"] = ray_start_stop(args.repeats, args.workers)
    res["per_task"] = per_task(args.workers, args.quick, args.paused, 0.05)
    res["env_build"] = env_build()
    res["train_env"] = env_steps(args.env_steps)
    res["load_average_after"] = os.getloadavg()
    text = json.dumps(res, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
