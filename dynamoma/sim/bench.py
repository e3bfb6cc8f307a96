"""Environment throughput: the wall time of one control step (agent + environment), with
and without the wrist camera, split by component.

    dynamoma bench-env [--steps 1500] [--setting frontal] [--detector-period N] [--json FILE]
    python -m dynamoma.sim.bench [--steps N] [--setting S] [--sources annotations,camera]
                                 [--training] [--json FILE]

``--training`` applies :data:`dynamoma.sim.scenarios.TRAINING_SIMPLIFICATIONS` (the
training environments' larger physics step and slower proposals/fusion).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

COMPONENTS = ("agent", "controller", "physics", "render", "perception", "fusion")


def measure(grasp_source: str, setting: str, steps: int, seed: int = 0, detector_period: int | None = None,
            overrides: Mapping[str, Any] | None = None) -> dict:
    """Time ``steps`` control steps of the ``kf`` agent (closing, lifting and holding are
    ordinary steps), starting the next seed when an episode ends; resets are not timed.
    ``overrides``: scenario fields to change (e.g. the training simplifications).

    Returns the median, mean and 90th percentile of the whole step (ms), the steps per
    second with and without the agent's time (``steps_per_s``, ``env_steps_per_s``) and
    the mean of each component (ms per step).
    """
    from dynamoma.agents import make_agent
    from dynamoma.sim.env import DommEnv
    from dynamoma.sim.scenarios import preset

    sc = preset(setting)
    if overrides:
        sc = sc.replace(**dict(overrides))
    if detector_period is not None:
        sc = sc.replace(detector_period=detector_period)
    env = DommEnv(sc, grasp_source=grasp_source)
    agent = make_agent("kf")
    episode = 0
    obs, info = env.reset(seed=seed)
    agent.reset()
    env.step(agent.act(obs, None))  # warm-up: caches, solver set-up
    obs, info = env.reset(seed=seed)
    agent.reset()
    wall, parts = [], dict.fromkeys(COMPONENTS, 0.0)
    while len(wall) < steps:
        clocks = {**env._timing, **env.sensing.timing}
        ta = time.perf_counter()
        action = agent.act(obs, None)  # kf reads no ground truth
        tb = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        wall.append(time.perf_counter() - ta)
        parts["agent"] += tb - ta
        for k, v in {**env._timing, **env.sensing.timing}.items():
            parts[k] += v - clocks[k]
        if terminated or truncated:
            episode += 1
            obs, info = env.reset(seed=seed + episode)
            agent.reset()
    env.close()
    w = 1000.0 * np.array(wall)
    env_ms = w.mean() - 1000.0 * parts["agent"] / len(w)
    out = {"median_ms": float(np.median(w)), "mean_ms": float(w.mean()), "p90_ms": float(np.percentile(w, 90)),
           "steps_per_s": float(1000.0 / w.mean()), "env_steps_per_s": float(1000.0 / env_ms), "episodes": episode + 1}
    out.update({f"{k}_ms": 1000.0 * v / len(w) for k, v in parts.items()})
    return out


def main(steps: int = 1500, setting: str = "frontal", json_path: str | None = None,
         detector_period: int | None = None, sources: Sequence[str] = ("annotations", "camera"),
         training: bool = False) -> int:
    from dynamoma.sim.scenarios import TRAINING_SIMPLIFICATIONS

    os.environ.setdefault("MUJOCO_GL", "egl")
    overrides = dict(TRAINING_SIMPLIFICATIONS) if training else None
    results = {src: measure(src, setting, steps, detector_period=detector_period, overrides=overrides)
               for src in sources}
    period = "the scenario's" if detector_period is None else str(detector_period)
    mode = f", training simplifications {overrides}" if training else ""
    print(f"DOMM env, setting {setting}, {steps} control steps per source (kf agent, detector period {period}{mode}), "
          "this machine, one process:")
    print(f"{'grasp source':<13s} {'median':>7s} {'mean':>6s} {'p90':>6s} ms/step | steps/s  env only | mean ms: "
          + " ".join(f"{c[:8]:>8s}" for c in COMPONENTS))
    for src, r in results.items():
        print(f"{src:<13s} {r['median_ms']:7.2f} {r['mean_ms']:6.2f} {r['p90_ms']:6.2f}         | "
              f"{r['steps_per_s']:7.1f} {r['env_steps_per_s']:9.1f} | {'':9s}"
              + " ".join(f"{r[c + '_ms']:8.2f}" for c in COMPONENTS))
    print("controller: the whole-body QP; perception: the detector (camera) or the annotation proposals; "
          "env only: without the agent's time.")
    if json_path:
        Path(json_path).write_text(json.dumps({"setting": setting, "steps": steps, "detector_period": detector_period,
                                               "training": training, "overrides": overrides, "results": results},
                                              indent=1))
        print(f"wrote {json_path}")
    return 0


def _cli(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dynamoma.sim.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=1500, help="timed control steps per grasp source")
    ap.add_argument("--setting", default="frontal", help="scenario preset")
    ap.add_argument("--sources", default="annotations,camera", help="comma-separated grasp sources")
    ap.add_argument("--detector-period", type=int, default=None, help="override the scenario's detector period")
    ap.add_argument("--training", action="store_true", help="apply the training simplifications")
    ap.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    a = ap.parse_args(argv)
    return main(steps=a.steps, setting=a.setting, json_path=a.json, detector_period=a.detector_period,
                sources=tuple(x for x in a.sources.split(",") if x), training=a.training)


if __name__ == "__main__":
    raise SystemExit(_cli())
