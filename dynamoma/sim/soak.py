"""Soak run: many consecutive DOMM episodes in long-lived worker processes, to show that a
long benchmark neither crashes nor grows in memory.

    dynamoma soak [--episodes 1000] [--workers 1] [--seed 50000] [--out out/soak/soak.jsonl]

Episode ``i`` (``0 .. episodes-1``) plays setting x controller pair ``i mod P`` of the
config's pairs with episode seed ``seed + i`` (by default from 50,000: outside the
benchmark's seeds 0..199). Each worker process plays a contiguous share of the episodes
one after the other through the benchmark's own trial path
(:func:`dynamoma.sim.runner.run_trial` with one environment cache per process, as a
benchmark worker does), after building every environment and object world it will use:
those caches are bounded by design (one world per setting and object), so any growth after
the warm-up is a leak. Each episode's record (JSONL) carries the worker's resident memory
(RSS, MB) after it; every ``every`` episodes a worker's RSS is logged. The summary (JSON)
gives the memory curve per worker, its growth after ``warmup`` episodes against the bound
``bound_mb`` and the crashed episodes; the figure (PNG) plots the curve.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing
import os
import queue as queue_mod
import signal
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dynamoma.sim.records import RecordFile, check_output, to_json
from dynamoma.sim.scenarios import PAPER_SETTINGS, Scenario, preset

__all__ = [
    "SOAK_CONTROLLERS", "SOAK_SEED", "SOAK_SETTINGS", "SoakConfig", "memory_summary", "plot_memory",
    "resident_mb", "run_soak", "soak_plan",
]

SOAK_SETTINGS = PAPER_SETTINGS + ("handover_easy", "handover_hard")
#: The hand-written controllers and the shipped learned one (``dynamoma-rl`` has no
#: shipped weights).
SOAK_CONTROLLERS = ("reactive", "lin", "kf", "oracle", "dynamoma")
SOAK_SEED = 50_000

Episode = tuple[int, str, str, int]  # (episode, setting, controller, seed)


@dataclass(frozen=True)
class SoakConfig:
    """What a soak plays and the bound it is held to.

    ``episodes`` in all, split in contiguous shares over ``workers`` processes; pairs of
    ``settings`` x ``controllers`` in turn; seeds from ``seed``; ``grasp_source``
    (``"annotations"``: the fast mode). ``episode_steps`` / ``objects``, when given,
    override every setting's (a short soak). The memory growth of a worker is its RSS
    after its last episode minus its RSS after ``warmup`` episodes; it must stay below
    ``bound_mb`` (MB). ``every``: episodes between two RSS log lines of a worker.
    """

    episodes: int = 1000
    workers: int = 1
    settings: tuple[str, ...] = SOAK_SETTINGS
    controllers: tuple[str, ...] = SOAK_CONTROLLERS
    seed: int = SOAK_SEED
    grasp_source: str = "annotations"
    episode_steps: int | None = None
    objects: tuple[str, ...] | str | None = None
    every: int = 50
    warmup: int = 50
    bound_mb: float = 50.0
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        for name in ("episodes", "workers", "every"):
            if getattr(self, name) < 1:
                raise ValueError(f"soak {name} must be at least 1, got {getattr(self, name)}")
        if self.seed < 0:
            raise ValueError(f"soak seed must not be negative, got {self.seed}")
        if not self.settings or not self.controllers:
            raise ValueError("a soak needs at least one setting and one controller")
        if self.grasp_source not in ("camera", "annotations"):
            raise ValueError(f"grasp_source must be 'camera' or 'annotations', got {self.grasp_source!r}")
        share = self.episodes // self.workers
        if share < 1:
            raise ValueError(f"{self.workers} workers for {self.episodes} episodes: give each at least one")
        if not 0 <= self.warmup < share:
            raise ValueError(f"warmup must lie in [0, {share}) (episodes per worker), got {self.warmup}")
        if not (math.isfinite(self.bound_mb) and self.bound_mb > 0):
            raise ValueError(f"bound_mb must be a positive number, got {self.bound_mb}")
        from dynamoma.agents import AGENTS

        unknown = [c for c in self.controllers if c not in AGENTS]
        if unknown:  # checked here: in a worker it would only read "worker process died"
            raise ValueError(f"unknown controller(s) {unknown}; known: {sorted(AGENTS)}")
        self.scenarios()  # unknown settings and bad overrides raise here, not in a worker

    def scenarios(self) -> dict[str, Scenario]:
        """Each setting's preset with this config's overrides."""
        over: dict[str, Any] = {}
        if self.episode_steps is not None:
            over["episode_steps"] = self.episode_steps
        if self.objects is not None:
            over["objects"] = self.objects
        return {s: preset(s).replace(**over) for s in self.settings}


def resident_mb() -> float:
    """This process's resident memory (MB): ``VmRSS`` of ``/proc/self/status``; where
    there is no ``/proc``, the peak RSS from ``getrusage``."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kB on Linux, bytes on macOS
    return peak / (1024.0**2 if sys.platform == "darwin" else 1024.0)


def soak_plan(cfg: SoakConfig) -> list[Episode]:
    """Every episode of the soak: ``(episode, setting, controller, seed)``."""
    pairs = [(s, c) for s in cfg.settings for c in cfg.controllers]
    return [(i, *pairs[i % len(pairs)], cfg.seed + i) for i in range(cfg.episodes)]


def _shares(plan: Sequence[Episode], workers: int) -> list[list[Episode]]:
    """Contiguous shares, as equal as they come, so that each worker plays every pair."""
    bounds = np.linspace(0, len(plan), workers + 1).round().astype(int)
    return [list(plan[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]


# ------------------------------------------------------------------ in a worker process
def _worker(number: int, share: list[Episode], cfg: SoakConfig, out: Any) -> None:
    """Play ``share`` in this process; send ``("warm" | "episode" | "done", number, payload)``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    os.environ.setdefault("MUJOCO_GL", "egl")
    from dynamoma.agents import make_agent
    from dynamoma.sim.runner import cached_env, run_trial

    scenarios = cfg.scenarios()
    envs: dict = {}
    for c in cfg.controllers:
        make_agent(c)  # a missing checkpoint fails here, not in every episode
    for sc in scenarios.values():  # every world this worker will use, built up front
        env = cached_env(sc, cfg.grasp_source, cfg.cache_dir, envs)
        for name in env.objects:
            env.reset(seed=cfg.seed, options={"object": name})
    out.put(("warm", number, resident_mb()))
    for episode, setting, controller, seed in share:
        rec = run_trial(scenarios[setting], controller, seed, cfg.grasp_source, cfg.cache_dir, env_cache=envs)
        out.put(("episode", number, _soak_record(rec, episode, number, resident_mb())))
    out.put(("done", number, None))


def _soak_record(rec: dict[str, Any], episode: int, worker: int, rss: float | None) -> dict[str, Any]:
    return {
        "episode": episode, "worker": worker, "setting": rec["setting"], "controller": rec["controller"],
        "seed": rec["seed"], "object": rec.get("object"), "outcome": rec.get("outcome"), "hold": bool(rec.get("hold")),
        "episode_steps": rec.get("episode_steps"), "crashed": rec.get("error") is not None, "error": rec.get("error"),
        "wall_s": rec.get("wall_s"), "rss_mb": rss,
    }


# ------------------------------------------------------------------ the run
def run_soak(cfg: SoakConfig, out: str | Path, json_path: str | Path | None = None,
             figure: str | Path | None = None, progress: bool = True) -> dict[str, Any]:
    """Run the soak of ``cfg``; write one record per episode to ``out`` (JSONL, replaced),
    the summary to ``json_path`` (default ``out`` with suffix ``.json``) and the memory
    curve to ``figure`` (PNG, optional). Returns the summary (:func:`memory_summary`
    plus the run's settings). A worker process that dies has its unplayed episodes
    recorded as crashed. Ctrl-C terminates the workers, writes the summary of what was
    played and re-raises."""
    from tqdm import tqdm

    out = check_output(out, exists_ok=True)
    summary_path = check_output(json_path or Path(out).with_suffix(".json"), exists_ok=True)
    if figure is not None:
        check_output(figure, exists_ok=True)
    plan = soak_plan(cfg)
    shares = _shares(plan, cfg.workers)
    ctx = multiprocessing.get_context("forkserver")  # clean processes (no inherited torch threads)
    q = ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(k, share, cfg, q), daemon=True) for k, share in enumerate(shares)]
    records: list[dict[str, Any]] = []
    warm: dict[int, float] = {}
    played = [0] * len(shares)
    done: set[int] = set()
    t0 = time.perf_counter()
    interrupted = False
    with RecordFile(out, overwrite=True) as rf, tqdm(total=len(plan), desc="soak episodes", unit="ep",
                                                     disable=not progress) as bar:

        def keep(rec: dict[str, Any]) -> None:
            rf.append(rec)
            records.append(rec)
            bar.update()

        try:
            for p in procs:
                p.start()
            while len(done) < len(procs):
                try:
                    kind, k, payload = q.get(timeout=1.0)
                except queue_mod.Empty:
                    for k, p in enumerate(procs):
                        if k not in done and not p.is_alive() and q.empty():
                            for episode, setting, controller, seed in shares[k][played[k]:]:
                                keep(_lost_record(episode, k, setting, controller, seed, p.exitcode))
                            played[k] = len(shares[k])
                            done.add(k)
                    continue
                if kind == "warm":
                    warm[k] = payload
                    bar.write(f"worker {k}: caches built, RSS {payload:.0f} MB")
                elif kind == "episode":
                    keep(payload)
                    played[k] += 1
                    if played[k] % cfg.every == 0 or played[k] == len(shares[k]):
                        bar.write(f"worker {k}: {played[k]} episodes, RSS {payload['rss_mb']:.0f} MB")
                else:
                    done.add(k)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            for p in procs:
                if p.is_alive():
                    p.terminate()
                with contextlib.suppress(AssertionError):  # never started
                    p.join(timeout=10)
    summary = memory_summary(records, cfg, warm)
    summary.update(config=to_json(asdict(cfg)), records_path=str(out), wall_s=time.perf_counter() - t0,
                   planned=len(plan), interrupted=interrupted, figure=None if figure is None else str(figure))
    summary_path.write_text(json.dumps(to_json(summary), indent=1, allow_nan=False) + "\n")
    if figure is not None and records:
        plot_memory(records, summary, figure)
    if interrupted:
        raise KeyboardInterrupt
    return summary


def _lost_record(episode: int, worker: int, setting: str, controller: str, seed: int,
                 exitcode: int | None) -> dict[str, Any]:
    """The record of an episode its worker process never played (it died)."""
    rec = {"setting": setting, "controller": controller, "seed": seed, "object": None, "outcome": "error",
           "hold": False, "episode_steps": 0, "error": f"the worker process died (exit code {exitcode})",
           "wall_s": None}
    return _soak_record(rec, episode, worker, None)


# ------------------------------------------------------------------ figures
def memory_summary(records: Sequence[dict[str, Any]], cfg: SoakConfig,
                   warm: dict[int, float] | None = None) -> dict[str, Any]:
    """The soak's figures from its records: ``episodes`` recorded, ``crashed``, ``holds``;
    per worker (``workers``): RSS (MB) after the cache warm-up (``rss_warm``), after its
    first episode (``rss_first``), after ``cfg.warmup`` episodes (``rss_at_warmup``), after
    its last (``rss_end``), the peak, ``growth_mb`` (end minus at-warm-up), the slope of a
    line fitted after the warm-up (``slope_mb_per_100``) and ``curve`` (``[episodes played,
    RSS]`` every ``cfg.every`` episodes and at the end); ``max_growth_mb``, ``bound_mb`` and
    ``ok`` (no crash, every growth within the bound)."""
    warm = warm or {}
    workers: dict[str, Any] = {}
    for k in sorted({r["worker"] for r in records}):
        rss = [r["rss_mb"] for r in records if r["worker"] == k and r["rss_mb"] is not None]
        if not rss:
            continue
        n = len(rss)
        base = rss[min(cfg.warmup, n) - 1] if cfg.warmup else rss[0]
        after = np.asarray(rss[max(cfg.warmup - 1, 0):], float)
        slope = float(np.polyfit(np.arange(len(after)), after, 1)[0] * 100) if len(after) > 2 else math.nan
        curve = [[j + 1, rss[j]] for j in range(n) if (j + 1) % cfg.every == 0 or j in (0, n - 1)]
        workers[str(k)] = {
            "episodes": n, "rss_warm": warm.get(k), "rss_first": rss[0], "rss_at_warmup": base, "rss_end": rss[-1],
            "rss_peak": max(rss), "growth_mb": rss[-1] - base, "slope_mb_per_100": slope, "curve": curve,
        }
    crashed = sum(bool(r["crashed"]) for r in records)
    growth = max((w["growth_mb"] for w in workers.values()), default=math.nan)
    return {
        "episodes": len(records), "crashed": crashed, "holds": sum(bool(r["hold"]) for r in records),
        "errors": sorted({r["error"] for r in records if r["error"]})[:10], "workers": workers,
        "warmup": cfg.warmup, "max_growth_mb": growth, "bound_mb": cfg.bound_mb,
        "ok": crashed == 0 and bool(workers) and growth <= cfg.bound_mb,
    }


def plot_memory(records: Sequence[dict[str, Any]], summary: dict[str, Any], path: str | Path) -> Path:
    """The memory curve: each worker's RSS (MB) after each of its episodes, the warm-up
    marked, the bound drawn from the warm-up level; written to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 3.6), dpi=120)
    warmup, bound = summary["warmup"], summary["bound_mb"]
    for k, w in summary["workers"].items():
        rss = [r["rss_mb"] for r in records if str(r["worker"]) == k and r["rss_mb"] is not None]
        line, = ax.plot(np.arange(1, len(rss) + 1), rss, lw=1.2, label=f"worker {k}")
        ax.axhline(w["rss_at_warmup"] + bound, color=line.get_color(), ls=":", lw=0.8)
    if warmup:
        ax.axvline(warmup, color="0.5", ls="--", lw=0.8, label=f"end of warm-up ({warmup} episodes)")
    ax.set_xlabel("episodes played by the worker")
    ax.set_ylabel("resident memory (MB)")
    ax.set_title(f"soak: {summary['episodes']} episodes, {summary['crashed']} crashed, "
                 f"growth after warm-up {summary['max_growth_mb']:.1f} MB (bound {bound:.0f} MB, dotted)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)
