"""The DOMM benchmark runner: trials (serial or in worker processes) appended to a JSONL
file as each ends, a summary JSON and the printed table derived from those records.

Seeds, one rule: trial ``i`` (``i = 0 .. trials-1``) of a scenario uses episode seed
``scenario.seed + i``. ``seed_offset=K`` sets every scenario's seed to ``K``: the presets
have seed 0, so their trials use ``K + i`` (the paper's protocol: seeds 0..199). A
scenario file's own ``seed`` is used when ``seed_offset`` is not given; a non-zero file
seed and a different ``seed_offset`` is an error (a file seed of 0 counts as unset).

A trial that raises is recorded as a failed trial with its error, never a lost run;
Ctrl-C keeps every finished trial (they are on disk) and prints the partial table;
``resume`` skips the trials already recorded. See ``docs/benchmark/README.md``.

Where trials run is the backend's business (:mod:`dynamoma.sim.backends`: a local process
pool, or a Ray cluster); the records, the file, its lock and the resume logic are this
module's, the same for every backend.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
import traceback
from collections import Counter
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from dynamoma.sim.records import (
    RECORD_SCHEMA,
    RecordFile,
    check_output,
    load_records,
    scenario_digest,
    to_json,
    trial_key,
)
from dynamoma.sim.scenarios import Scenario, preset

__all__ = [
    "BENCHMARK_SETTINGS",
    "BenchmarkInterrupted",
    "TrialJob",
    "aggregate",
    "cached_env",
    "default_summary_path",
    "failed_record",
    "format_table",
    "load_records",
    "mean_interval",
    "play_episode",
    "run_benchmark",
    "run_trial",
    "wilson_interval",
]

BENCHMARK_SETTINGS = ("frontal", "lateral", "chasing")
Z95 = 1.959963984540054  # two-sided 95 % normal quantile
# (aggregate key, record field): success rates, in % with a 95 % Wilson score interval.
RATES = (
    ("HoldSR", "hold"),
    ("GraspSR", "grasp"),
    ("GazeSR", "gaze"),
    ("StrictGraspSR", "grasp_strict"),
    ("CloseRate", "closed"),
)
GRASP_SOURCES = {"camera": "wrist camera + detector", "annotations": "annotation proposals, no rendering"}

EpisodeFn = Callable[..., dict[str, Any]]


class BenchmarkInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped :func:`run_benchmark`; ``payload`` is the summary of what finished."""

    def __init__(self, payload: dict[str, Any]) -> None:
        super().__init__("benchmark interrupted")
        self.payload = payload


# ------------------------------------------------------------------ one trial
def play_episode(scenario: Scenario, controller: str, seed: int, grasp_source: str = "camera",
                 cache_dir: str | None = None, env_cache: dict | None = None) -> dict[str, Any]:
    """Play episode ``seed`` of ``scenario`` with a freshly built agent; return the
    episode's ``EpisodeResult`` as a dict. Raises whatever the episode raises.
    ``env_cache`` (a dict) keeps one environment per (scenario, source, cache) between calls."""
    from dynamoma.agents import agent_info, make_agent

    env = cached_env(scenario, grasp_source, cache_dir, env_cache)
    agent = make_agent(controller)  # fresh per trial: no state carried between episodes
    obs, info = env.reset(seed=int(seed))
    agent.reset()
    while True:
        obs, _, terminated, truncated, info = env.step(agent.act(obs, agent_info(agent, info)))
        if terminated or truncated:
            return asdict(info["result"])


def cached_env(scenario: Scenario, grasp_source: str = "camera", cache_dir: str | None = None,
               env_cache: dict | None = None):
    """The :class:`~dynamoma.sim.env.DommEnv` of ``(scenario, grasp_source, cache_dir)``
    kept in ``env_cache`` (a dict; built and stored there on first use), or a new one
    without a cache."""
    from dynamoma.sim.env import DommEnv

    key = (scenario, grasp_source, cache_dir)
    env = None if env_cache is None else env_cache.get(key)
    if env is None:
        env = DommEnv(scenario, grasp_source=grasp_source, cache_dir=cache_dir)
        if env_cache is not None:
            env_cache[key] = env
    return env


def _record_header(scenario: Scenario, controller: str, seed: int, grasp_source: str) -> dict[str, Any]:
    return {
        "schema": RECORD_SCHEMA,
        "controller": controller,
        "setting": scenario.name,
        "seed": int(seed),
        "grasp_source": grasp_source,
        "scenario_setting": scenario.setting,
        "scenario_episode_steps": scenario.episode_steps,
        "scenario_digest": scenario_digest(scenario.to_dict()),
    }


def _failed_result(scenario: Scenario) -> dict[str, Any]:
    """The result fields of a crashed trial: a failure of every metric."""
    return dict(
        object=None, steps=scenario.episode_steps, closed=False, gaze=False, grasp=False,
        grasp_strict=False, hold=False, outcome="error", episode_steps=0, release_step=None, pos_error=None,
        rot_error_deg=None, timing_ms={}, faults={},
    )


def failed_record(scenario: Scenario, controller: str, seed: int, grasp_source: str, error: str,
                  tb: str | None = None, wall_s: float | None = None) -> dict[str, Any]:
    """The record of a trial that failed with ``error`` (every metric a failure), e.g. one
    whose worker process died (``wall_s`` ``None``: not measured)."""
    record = _record_header(scenario, controller, seed, grasp_source)
    record.update(_failed_result(scenario))
    record.update(wall_s=wall_s, error=error, traceback=tb)
    return to_json(record)


def run_trial(scenario: Scenario, controller: str, seed: int, grasp_source: str = "camera",
              cache_dir: str | None = None, env_cache: dict | None = None,
              episode_fn: EpisodeFn = play_episode) -> dict[str, Any]:
    """Run one trial and return its record (JSON-ready; NaN becomes ``None``).

    ``episode_fn(scenario, controller, seed, grasp_source, cache_dir, env_cache)`` plays
    the episode and returns the result fields (default :func:`play_episode`). An
    ``Exception`` becomes a failed trial with ``error`` and ``traceback``; a
    ``KeyboardInterrupt`` propagates.
    """
    record = _record_header(scenario, controller, seed, grasp_source)
    t0 = time.perf_counter()
    error = tb = None
    try:
        result = dict(episode_fn(scenario, controller, int(seed), grasp_source, cache_dir, env_cache))
    except Exception as exc:  # a crash is a failed trial, with its reason
        result = _failed_result(scenario)
        error, tb = f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=5)
    for k in ("seed", "setting", "schema", "controller"):  # the header names the trial
        result.pop(k, None)
    record.update(result)
    record.update(wall_s=time.perf_counter() - t0, error=error, traceback=tb)
    return to_json(record)


@dataclass(frozen=True)
class TrialJob:
    """One trial as a backend job (:class:`dynamoma.sim.backends.Job`): its record is
    :func:`run_trial`'s, its record when the worker died every try :func:`failed_record`'s."""

    episode_fn: EpisodeFn
    scenario: Scenario
    controller: str
    seed: int
    grasp_source: str
    cache_dir: str | None

    def run(self, env_cache: dict) -> dict[str, Any]:
        """The trial's record, played in this process with its environments ``env_cache``."""
        return run_trial(self.scenario, self.controller, self.seed, self.grasp_source, self.cache_dir,
                         env_cache=env_cache, episode_fn=self.episode_fn)

    def failed(self, error: str, tb: str | None = None) -> dict[str, Any]:
        """The record of this trial failed with ``error`` (its worker died)."""
        return failed_record(self.scenario, self.controller, self.seed, self.grasp_source, error=error, tb=tb)


# ------------------------------------------------------------------ statistics
def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n`` (fractions in [0, 1])."""
    if n <= 0:
        raise ValueError("interval of no trials")
    p = k / n
    d = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z / d * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def mean_interval(values: Sequence[float], z: float = Z95) -> tuple[float, float]:
    """Normal-approximation interval of the mean, ``mean +- z s / sqrt(n)`` with the
    sample standard deviation ``s``; ``(nan, nan)`` below two values."""
    x = np.asarray(values, float)
    if x.size < 2:
        return math.nan, math.nan
    m, h = float(x.mean()), z * float(x.std(ddof=1)) / math.sqrt(x.size)
    return m - h, m + h


def _rate(flags: Sequence[bool]) -> tuple[float, list[float]]:
    lo, hi = wilson_interval(int(sum(bool(f) for f in flags)), len(flags))
    return 100.0 * float(np.mean(np.asarray(flags, bool))), [100.0 * lo, 100.0 * hi]


def _one(values: set) -> Any:
    return next(iter(values)) if len(values) == 1 else sorted(map(str, values))


def aggregate(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per-setting metrics of the trial records of one controller.

    For each setting: ``trials``, ``errors`` (crashed trials, counted as failures),
    ``HoldSR``, ``GraspSR``, ``GazeSR``, ``StrictGraspSR``, ``CloseRate`` in % each with
    ``<name>_ci`` (95 % Wilson score interval, %); ``EStep`` (mean of ``steps`` where
    ``grasp`` holds, the scenario's ``episode_steps`` otherwise: the paper's definition)
    with ``EStep_ci`` (95 % normal-approximation interval of the mean); ``outcomes``
    counts; ``step_ms`` (mean per-step wall time by component); ``per_object`` (trials,
    HoldSR, GraspSR); ``grasp_source``, ``episode_steps`` and ``seeds`` (first, last).
    """
    out: dict[str, Any] = {}
    for setting in sorted({r["setting"] for r in records}):
        rs = [r for r in records if r["setting"] == setting]
        a: dict[str, Any] = {
            "trials": len(rs),
            "errors": sum(r.get("error") is not None for r in rs),
            "grasp_source": _one({r.get("grasp_source") for r in rs}),
            "episode_steps": _one({r["scenario_episode_steps"] for r in rs}),
            "seeds": [min(r["seed"] for r in rs), max(r["seed"] for r in rs)],
        }
        for name, key in RATES:
            a[name], a[f"{name}_ci"] = _rate([r[key] for r in rs])
        lengths = [r["steps"] if r["grasp"] else r["scenario_episode_steps"] for r in rs]
        a["EStep"] = float(np.mean(lengths))
        a["EStep_ci"] = to_json(list(mean_interval(lengths)))
        a["outcomes"] = dict(sorted(Counter(str(r.get("outcome")) for r in rs).items()))
        timing: dict[str, list[float]] = {}
        for r in rs:
            for k, v in (r.get("timing_ms") or {}).items():
                if v is not None:
                    timing.setdefault(k, []).append(v)
        a["step_ms"] = {k: float(np.mean(v)) for k, v in timing.items()}
        per_object: dict[str, dict[str, Any]] = {}
        for name in sorted({r["object"] for r in rs if r.get("object")}):
            ro = [r for r in rs if r.get("object") == name]
            per_object[name] = {
                "trials": len(ro),
                "HoldSR": 100.0 * float(np.mean([bool(r["hold"]) for r in ro])),
                "GraspSR": 100.0 * float(np.mean([bool(r["grasp"]) for r in ro])),
            }
        a["per_object"] = per_object
        out[setting] = a
    return out


# ------------------------------------------------------------------ table
def _fmt_rate(a: dict[str, Any], name: str) -> str:
    lo, hi = a[f"{name}_ci"]
    return f"{a[name]:5.1f} [{lo:.1f}, {hi:.1f}]"


def _fmt_estep(a: dict[str, Any]) -> str:
    lo, hi = a["EStep_ci"]
    half = "" if lo is None or hi is None else f"±{(hi - lo) / 2:5.1f}"
    return f"{a['EStep']:5.1f} {half:>6s}"


def format_table(results: dict[str, dict[str, Any]], settings: Sequence[str]) -> str:
    """The paper's Table 1 figures (GraspSR, GazeSR, EStep) plus HoldSR and strict
    GraspSR, one block per setting, one row per controller, rates with their 95 %
    Wilson intervals. ``results`` maps a controller to its :func:`aggregate`."""
    aggs = [a for agg in results.values() for a in agg.values()]
    sources = sorted({str(a["grasp_source"]) for a in aggs})
    source = ", ".join(f"{s} ({GRASP_SOURCES.get(s, '?')})" for s in sources) or "-"
    total, errors = sum(a["trials"] for a in aggs), sum(a["errors"] for a in aggs)
    lines = [f"DOMM benchmark | grasp source: {source} | {total} trials ({errors} crashed), "
             f"{len(results)} controller(s) x {len(settings)} setting(s)"]
    cols = ["GraspSR %", "GazeSR %", "EStep", "HoldSR %", "Strict %"]
    widths = [19, 19, 12, 19, 19]
    nw = max([12, *map(len, results)])  # the name column fits the longest name
    head = f"  {'controller':<{nw}s} {'n':>4s}  " + "  ".join(f"{c:<{w}s}" for c, w in zip(cols, widths)) + "  Err"
    for s in settings:
        present = [agg[s] for agg in results.values() if s in agg]
        limit = _one({str(a["episode_steps"]) for a in present}) if present else "?"
        seeds = f"seeds {min(a['seeds'][0] for a in present)}..{max(a['seeds'][1] for a in present)}" if present else ""
        lines += ["", f"{s}  (episode limit {limit} steps, {seeds})", head]
        for ctrl, agg in results.items():
            a = agg.get(s)
            if a is None:
                lines.append(f"  {ctrl:<{nw}s} {'-':>4s}")
                continue
            cells = [_fmt_rate(a, "GraspSR"), _fmt_rate(a, "GazeSR"), _fmt_estep(a),
                     _fmt_rate(a, "HoldSR"), _fmt_rate(a, "StrictGraspSR")]
            lines.append(f"  {ctrl:<{nw}s} {a['trials']:4d}  "
                         + "  ".join(f"{c:<{w}s}" for c, w in zip(cells, widths)) + f"  {a['errors']:3d}")
    lines += [
        "",
        "Rates: % of trials [95 % Wilson score interval], taken at the first close command (Grasp/Gaze/Strict)",
        "or 1 s after the lift (Hold: lifted >= 5 cm, still between both fingers); Strict: GraspSR at 3 cm.",
        "EStep: mean control steps to the first close, a trial without a successful grasp counted as the",
        "episode limit; ± half-width of the 95 % normal-approximation interval. Err: crashed trials (failures).",
    ]
    return "\n".join(lines)


# ------------------------------------------------------------------ the run
def default_summary_path(out: str | Path) -> Path:
    """The summary JSON beside a JSONL file: ``x.jsonl`` -> ``x.json``, other names get
    ``.summary.json`` appended."""
    p = Path(out)
    return p.with_suffix(".json") if p.suffix == ".jsonl" else p.with_name(p.name + ".summary.json")


def _scenarios(settings: Sequence[str] | None, scenario: Scenario | None, seed_offset: int | None) -> list[Scenario]:
    if scenario is not None and settings is not None:
        raise ValueError("give either a scenario (file) or settings, not both")
    scs = [scenario] if scenario is not None else [preset(s) for s in (settings or BENCHMARK_SETTINGS)]
    if not scs:
        raise ValueError("no setting given")
    names = [sc.name for sc in scs]
    if len(set(names)) != len(names):
        raise ValueError(f"a setting is listed twice: {names}")
    if seed_offset is None:
        return scs
    if seed_offset < 0:
        raise ValueError("the seed offset must not be negative")
    for sc in scs:
        if sc.seed not in (0, seed_offset):
            raise ValueError(f"scenario {sc.name!r} sets seed {sc.seed} and the seed offset is {seed_offset}; "
                             "give one of them")
    return [sc.replace(seed=seed_offset) for sc in scs]


def _build_agents(controllers: Sequence[str]) -> None:
    """Build each controller's agent once, so that an unknown name or a missing
    checkpoint fails before the first trial."""
    from dynamoma.agents import make_agent

    for c in controllers:
        try:
            make_agent(c)
        except ValueError:
            raise
        except Exception as exc:
            raise ValueError(f"controller {c!r} cannot be built: {type(exc).__name__}: {exc}") from exc


def _warm_annotation_cache(scenarios: Sequence[Scenario], cache_dir: str | None) -> None:
    """Build the grasp annotation caches once, before workers race to build them."""
    from dynamoma.sim.env import DommEnv

    for sc in scenarios:
        env = DommEnv(sc, grasp_source="annotations", cache_dir=cache_dir)
        for name in env.objects:
            env.annotations(name)


def _check_resumable(old: Sequence[dict[str, Any]], scenarios: Sequence[Scenario], grasp_source: str,
                     path: Path) -> None:
    digests = {sc.name: scenario_digest(sc.to_dict()) for sc in scenarios}
    for r in old:
        if r["setting"] not in digests:
            continue
        if r.get("schema") != RECORD_SCHEMA:
            raise ValueError(f"{path} holds records of another format (schema {r.get('schema')}); use a new --out")
        if r.get("grasp_source") != grasp_source:
            raise ValueError(f"{path} was recorded with grasp source {r.get('grasp_source')!r}, "
                             f"this run uses {grasp_source!r}")
        if r.get("scenario_digest") != digests[r["setting"]]:
            raise ValueError(f"scenario {r['setting']!r} differs from the one recorded in {path}; use a new --out")


@contextlib.contextmanager
def _progress(total: int, enabled: bool) -> Iterator[Any]:
    from tqdm import tqdm

    bar = tqdm(total=total, desc="DOMM trials", disable=not enabled, unit="trial")
    try:
        yield bar
    finally:
        bar.close()


@contextlib.contextmanager
def sigterm_interrupts():
    """Within the block, SIGTERM (``kill``, a job scheduler's stop) raises
    ``KeyboardInterrupt`` as Ctrl-C does, so the run stops the same clean way; a run
    started in the background, whose SIGINT the shell ignores, can be stopped like that.
    Only in the main thread (elsewhere signals cannot be handled); the old handler is put
    back after."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _raise(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    old = signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def run_benchmark(
    settings: Sequence[str] | None = None,
    controllers: Sequence[str] = ("reactive",),
    trials: int = 200,
    *,
    seed_offset: int | None = None,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    scenario: Scenario | None = None,
    grasp_source: str = "camera",
    cache_dir: str | None = None,
    out: str | Path | None = None,
    json_path: str | Path | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    episode_fn: EpisodeFn = play_episode,
) -> dict[str, Any]:
    """Run ``trials`` episodes per setting and controller; print the table and return
    the summary (its ``records`` are the trial records it covers).

    ``settings``: preset names (default :data:`BENCHMARK_SETTINGS`, the paper's three);
    ``scenario`` (from a user's file) replaces them (giving both is an error). Seeds:
    trial ``i`` uses ``scenario.seed + i``; ``seed_offset`` sets the scenarios' seed
    (see the module docstring).

    ``out``: the JSONL file each finished trial is appended to (``None``: records stay
    in memory); checked, and locked against a second run, before the first trial. It
    must not exist unless ``resume`` (skip trials already in it: same controller,
    setting, seed) or ``overwrite``. ``json_path``: the summary JSON (default
    :func:`default_summary_path` of ``out``). The table and summary cover the planned
    trials, old and new.

    ``backend``: where the trials run (:mod:`dynamoma.sim.backends`): ``"local"`` (serial
    with one worker, else ``workers`` processes) or ``"ray"`` (one Ray task per trial on
    the cluster at ``address``, else on a local Ray instance with ``workers`` CPUs). On
    both, a trial whose worker process died is retried once, then recorded as failed,
    and the other trials go on. The records are
    the same on both, trial by trial. ``ImportError`` (:class:`~dynamoma.sim.backends.BackendUnavailable`)
    for ``"ray"`` without Ray installed.

    Every agent is built once up front (``ValueError`` if one cannot be). Ctrl-C (or
    SIGTERM) raises :class:`BenchmarkInterrupted` after printing the partial table and
    writing the summary. ``episode_fn`` replaces :func:`play_episode` (tests; must be picklable
    with ``workers > 1`` or Ray); the annotation warm-up runs only for :func:`play_episode`.
    """
    from dynamoma.sim.backends import BackendError, make_backend

    controllers = list(controllers)
    if not controllers or any(not isinstance(c, str) or not c.strip() for c in controllers):
        raise ValueError(f"controllers must be non-empty names, got {controllers!r}")
    if len(set(controllers)) != len(controllers):
        raise ValueError(f"a controller is listed twice: {controllers}")
    if trials < 1:
        raise ValueError("trials must be at least 1")
    if workers < 1:
        raise ValueError("workers must be at least 1")
    if grasp_source not in GRASP_SOURCES:
        raise ValueError(f"grasp_source must be one of {sorted(GRASP_SOURCES)}, got {grasp_source!r}")
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other")
    if resume and out is None:
        raise ValueError("resume needs the records file (out)")
    scenarios = _scenarios(settings, scenario, seed_offset)
    executor = make_backend(backend, workers, address)
    _build_agents(controllers)

    out_path = None if out is None else check_output(out, exists_ok=resume or overwrite)
    summary = Path(json_path) if json_path else (None if out_path is None else default_summary_path(out_path))
    if summary is not None:
        check_output(summary, exists_ok=True)
        if out_path is not None and summary.resolve() == out_path.resolve():
            raise ValueError(f"the summary and the records would both be {summary}")

    plan = [(sc, ctrl, sc.seed + i) for ctrl in controllers for sc in scenarios for i in range(trials)]
    planned = {(ctrl, sc.name, seed) for sc, ctrl, seed in plan}
    t0 = time.perf_counter()
    # The backend connects (a Ray cluster) before the records file is opened and locked.
    with executor, RecordFile(out_path, overwrite=overwrite) if out_path else contextlib.nullcontext() as rf:
        old = load_records(out_path) if out_path is not None and resume else []
        _check_resumable(old, scenarios, grasp_source, out_path)
        done = {trial_key(r): r for r in old if trial_key(r) in planned}
        outside = sum(trial_key(r) not in planned for r in old)
        jobs = [TrialJob(episode_fn, sc, ctrl, seed, grasp_source, cache_dir)
                for sc, ctrl, seed in plan if (ctrl, sc.name, seed) not in done]
        if done:
            print(f"resuming {out_path}: {len(done)} of {len(plan)} trials recorded, {len(jobs)} to run")
        new: list[dict[str, Any]] = []

        def sink(rec: dict[str, Any]) -> None:
            if rf is not None:
                rf.append(rec)
            new.append(rec)
            bar.update()

        stop: BaseException | None = None
        if jobs and episode_fn is play_episode:
            _warm_annotation_cache(scenarios, cache_dir)
        with _progress(len(jobs), progress and bool(jobs)) as bar, sigterm_interrupts():
            try:
                executor.run(jobs, sink)
            except (KeyboardInterrupt, BrokenProcessPool, BackendError) as exc:
                stop = exc
    records = list(done.values()) + new
    payload = _summarize(records, scenarios, controllers, trials, grasp_source, out_path, len(plan))
    payload.update(wall_s=time.perf_counter() - t0, backend=backend, new_trials=len(new), outside_plan=outside,
                   interrupted=isinstance(stop, KeyboardInterrupt))
    print(format_table(payload["results"], [sc.name for sc in scenarios]))
    if outside:
        print(f"({outside} trials in {out_path} are outside this run's plan and not in the table)")
    if len(records) < len(plan):
        print(f"INCOMPLETE: {len(records)} of {len(plan)} planned trials recorded"
              + (f"; continue with --resume --out {out_path}" if out_path else ""))
    if summary is not None:
        _write_json(summary, payload if out_path is None else {k: v for k, v in payload.items() if k != "records"})
        print(f"wrote {summary}" + (f" (records: {out_path})" if out_path else ""))
    if isinstance(stop, KeyboardInterrupt):
        raise BenchmarkInterrupted(payload)
    if isinstance(stop, BackendError):
        raise RuntimeError(f"{stop}; the finished trials are kept, rerun with --resume to continue") from stop
    if stop is not None:
        raise RuntimeError(f"a worker process died ({stop}); the finished trials are kept, "
                           "rerun with --resume to continue") from stop
    return payload


def _summarize(records: list[dict[str, Any]], scenarios: Sequence[Scenario], controllers: Sequence[str],
               trials: int, grasp_source: str, out_path: Path | None, planned: int) -> dict[str, Any]:
    records = sorted(records, key=lambda r: (controllers.index(r["controller"]), r["setting"], r["seed"]))
    results = {c: aggregate([r for r in records if r["controller"] == c]) for c in controllers}
    failed = {}
    for c in controllers:
        rc = [r for r in records if r["controller"] == c]
        if rc and all(r.get("error") for r in rc):
            failed[c] = rc[0]["error"]
    return {
        "schema": RECORD_SCHEMA,
        "records_path": None if out_path is None else str(out_path),
        "settings": [sc.name for sc in scenarios],
        "controllers": list(controllers),
        "trials": trials,
        "seeds": {sc.name: [sc.seed, sc.seed + trials - 1] for sc in scenarios},
        "grasp_source": grasp_source,
        "planned_trials": planned,
        "recorded_trials": len(records),
        "trial_wall_s": float(sum(r.get("wall_s") or 0.0 for r in records)),
        "scenarios": {sc.name: sc.to_dict() for sc in scenarios},
        "results": results,
        "failed_controllers": failed,
        "records": records,
    }


def _write_json(path: Path, payload: dict[str, Any]) -> None:
    import json

    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(to_json(payload), indent=1, allow_nan=False))
    os.replace(tmp, path)
