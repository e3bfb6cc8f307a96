"""Environment throughput: the wall time of one control step (agent + environment), with
and without the wrist camera, split by component.

    dynamoma bench-env [--steps 1500] [--setting frontal] [--detector-period N] [--json FILE]
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

COMPONENTS = ("agent", "controller", "physics", "render", "perception", "fusion")


def measure(grasp_source: str, setting: str, steps: int, seed: int = 0, detector_period: int | None = None) -> dict:
    """Time ``steps`` control steps of the ``kf`` agent (closing, lifting and holding are
    ordinary steps), starting the next seed when an episode ends; resets are not timed.

    Returns the median, mean and 90th percentile of the whole step (ms) and the mean of
    each component (ms per step).
    """
    from dynamoma.agents import make_agent
    from dynamoma.sim.env import DommEnv
    from dynamoma.sim.scenarios import preset

    sc = preset(setting)
    if detector_period is not None:
        sc = sc.replace(detector_period=detector_period)
    env = DommEnv(sc, grasp_source=grasp_source)
    agent = make_agent("kf")
    episode = 0
    obs, info = env.reset(seed=seed)
    agent.reset()
    env.step(agent.act(obs, info))  # warm-up: caches, solver set-up
    obs, info = env.reset(seed=seed)
    agent.reset()
    wall, parts = [], dict.fromkeys(COMPONENTS, 0.0)
    while len(wall) < steps:
        clocks = {**env._timing, **env.sensing.timing}
        ta = time.perf_counter()
        action = agent.act(obs, info)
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
    out = {"median_ms": float(np.median(w)), "mean_ms": float(w.mean()), "p90_ms": float(np.percentile(w, 90)),
           "steps_per_s": float(1000.0 / w.mean()), "episodes": episode + 1}
    out.update({f"{k}_ms": 1000.0 * v / len(w) for k, v in parts.items()})
    return out


def main(steps: int = 1500, setting: str = "frontal", json_path: str | None = None,
         detector_period: int | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    results = {src: measure(src, setting, steps, detector_period=detector_period) for src in ("annotations", "camera")}
    period = "the scenario's" if detector_period is None else str(detector_period)
    print(f"DOMM env, setting {setting}, {steps} control steps per source (kf agent, detector period {period}), "
          "this machine, one process:")
    print(f"{'grasp source':<13s} {'median':>7s} {'mean':>6s} {'p90':>6s} ms/step | mean ms: "
          + " ".join(f"{c[:8]:>8s}" for c in COMPONENTS))
    for src, r in results.items():
        print(f"{src:<13s} {r['median_ms']:7.2f} {r['mean_ms']:6.2f} {r['p90_ms']:6.2f}         | {'':9s}"
              + " ".join(f"{r[c + '_ms']:8.2f}" for c in COMPONENTS))
    print("controller: the whole-body QP; perception: the detector (camera) or the annotation proposals.")
    if json_path:
        Path(json_path).write_text(json.dumps({"setting": setting, "steps": steps, "detector_period": detector_period,
                                               "results": results}, indent=1))
        print(f"wrote {json_path}")
    return 0
