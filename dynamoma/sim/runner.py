"""The DOMM benchmark runner: trials in parallel processes, the paper's Table 1 layout plus
our extra columns, and a JSON file with the aggregate and every trial.

Trial ``i`` of a setting uses episode seed ``seed_offset + i`` (the paper's protocol: 200
trials, seeds 0..199). A trial that raises is recorded as a failed trial with its error,
never a lost run.
"""

from __future__ import annotations

import json
import math
import os
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dynamoma.sim.metrics import MetricConfig, effective_step, success_rate
from dynamoma.sim.scenarios import Scenario, preset

__all__ = ["run_trial", "run_benchmark", "aggregate", "format_table", "BENCHMARK_SETTINGS"]

BENCHMARK_SETTINGS = ("frontal", "lateral", "chasing")


def run_trial(scenario: Scenario, controller: str, seed: int, grasp_source: str = "camera",
              cache_dir: str | None = None, env_cache: dict | None = None) -> dict[str, Any]:
    """Run one episode and return its record (a JSON-ready dict)."""
    from dynamoma.agents import make_agent
    from dynamoma.sim.env import DommEnv

    record: dict[str, Any] = {"setting": scenario.name, "controller": controller, "seed": int(seed)}
    t0 = time.perf_counter()
    try:
        key = (scenario, grasp_source, cache_dir)
        env = None if env_cache is None else env_cache.get(key)
        if env is None:
            env = DommEnv(scenario, grasp_source=grasp_source, cache_dir=cache_dir)
            if env_cache is not None:
                env_cache[key] = env
        agent = make_agent(controller)
        obs, info = env.reset(seed=int(seed))
        agent.reset()
        while True:
            obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
            if terminated or truncated:
                break
        result = asdict(info["result"])
        for k in ("pos_error", "rot_error_deg"):  # no annotation to compare with: null
            if not math.isfinite(result[k]):
                result[k] = None
        record.update(result)
        record["error"] = None
    except Exception as exc:  # a crash is a failed trial, with its reason
        record.update(
            object=None, steps=MetricConfig().max_steps, triggered=False, gaze=False, grasp=False,
            grasp_strict=False, physical=False, pos_error=None, rot_error_deg=None, timing_ms={},
            error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc(limit=5),
        )
    record["wall_s"] = time.perf_counter() - t0
    return record


_WORKER_ENVS: dict = {}


def _worker(args: tuple) -> dict[str, Any]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    scenario, controller, seed, grasp_source, cache_dir = args
    return run_trial(scenario, controller, seed, grasp_source, cache_dir, env_cache=_WORKER_ENVS)


def aggregate(records: Sequence[dict[str, Any]], max_steps: int = 900) -> dict[str, Any]:
    """Per-setting metrics (percentages, EStep in steps) of a list of trial records."""
    out: dict[str, Any] = {}
    for setting in sorted({r["setting"] for r in records}):
        rs = [r for r in records if r["setting"] == setting]
        timing: dict[str, list[float]] = {}
        for r in rs:
            for k, v in (r.get("timing_ms") or {}).items():
                timing.setdefault(k, []).append(v)
        per_object: dict[str, dict[str, float]] = {}
        for name in sorted({r["object"] for r in rs if r["object"]}):
            ro = [r for r in rs if r["object"] == name]
            per_object[name] = {"trials": len(ro), "GraspSR": success_rate([r["grasp"] for r in ro])}
        out[setting] = {
            "trials": len(rs),
            "GraspSR": success_rate([r["grasp"] for r in rs]),
            "GazeSR": success_rate([r["gaze"] for r in rs]),
            # EStep counts an episode without a successful grasp as max_steps.
            "EStep": effective_step([r["steps"] for r in rs], [r["grasp"] for r in rs], max_steps),
            "StrictGraspSR": success_rate([r["grasp_strict"] for r in rs]),
            "PhysicalSR": success_rate([r["physical"] for r in rs]),
            "TriggerRate": success_rate([r["triggered"] for r in rs]),
            "errors": sum(r.get("error") is not None for r in rs),
            "step_ms": {k: float(np.mean(v)) for k, v in timing.items()},
            "per_object": per_object,
        }
    return out


def format_table(results: dict[str, dict[str, Any]], settings: Sequence[str]) -> str:
    """The paper's Table 1 layout (GraspSR, GazeSR, EStep per setting) plus our columns."""
    lines = []
    head = f"{'controller':<12s}" + "".join(f"| {s:^38s}" for s in settings)
    sub = f"{'':<12s}" + "".join(
        f"| {'Grasp':>6s} {'Gaze':>6s} {'EStep':>6s} {'Strict':>6s} {'Phys':>5s} {'Err':>3s} " for _ in settings
    )
    lines += [head, sub, "-" * len(sub)]
    for ctrl, agg in results.items():
        row = f"{ctrl:<12s}"
        for s in settings:
            a = agg.get(s)
            if a is None:
                row += f"| {'-':^38s}"
            else:
                row += (
                    f"| {a['GraspSR']:6.1f} {a['GazeSR']:6.1f} {a['EStep']:6.1f} {a['StrictGraspSR']:6.1f} "
                    f"{a['PhysicalSR']:5.1f} {a['errors']:3d} "
                )
        lines.append(row)
    lines.append("Grasp/Gaze/Strict/Phys: success rates in %; EStep: mean steps, failures = 900; Err: crashed trials")
    return "\n".join(lines)


def run_benchmark(
    settings: Sequence[str],
    controllers: Sequence[str],
    trials: int,
    seed_offset: int = 0,
    workers: int = 1,
    scenario: Scenario | None = None,
    grasp_source: str = "camera",
    cache_dir: str | None = None,
    json_path: str | Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run ``trials`` episodes per setting and controller; print and return the results.

    ``scenario`` (from a user's file) replaces the presets: then ``settings`` is ignored.
    """
    from tqdm import tqdm

    scenarios = [scenario] if scenario is not None else [preset(s) for s in settings]
    jobs = [
        (sc, ctrl, seed_offset + i, grasp_source, cache_dir)
        for ctrl in controllers
        for sc in scenarios
        for i in range(trials)
    ]
    # Build the annotation caches once, before the workers race to build them.
    from dynamoma.sim.env import DommEnv

    for sc in scenarios:
        env = DommEnv(sc, grasp_source="annotations", cache_dir=cache_dir)
        for name in env.objects:
            env.annotations(name)
    records: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    bar = tqdm(total=len(jobs), desc="DOMM trials", disable=not progress, unit="trial")
    if workers <= 1:
        for job in jobs:
            records.append(_worker(job))
            bar.update()
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_worker, job) for job in jobs]
            for fut in as_completed(futures):
                records.append(fut.result())
                bar.update()
    bar.close()
    records.sort(key=lambda r: (r["controller"], r["setting"], r["seed"]))
    results = {ctrl: aggregate([r for r in records if r["controller"] == ctrl]) for ctrl in controllers}
    names = [sc.name for sc in scenarios]
    print(format_table(results, names))
    payload = {
        "settings": names,
        "controllers": list(controllers),
        "trials": trials,
        "seed_offset": seed_offset,
        "grasp_source": grasp_source,
        "wall_s": time.perf_counter() - t0,
        "scenarios": {sc.name: sc.to_dict() for sc in scenarios},
        "results": results,
        "records": records,
    }
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(payload, indent=1, default=_json_default))
        print(f"wrote {json_path}")
    return payload


def _json_default(x: Any):
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
