"""Environment throughput: control steps per second with and without the wrist camera,
and the wall time of one control step split by component.

    dynamoma bench-env [--steps 300] [--setting lateral] [--json FILE]
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path



def measure(grasp_source: str, setting: str, steps: int, seed: int = 0) -> dict[str, float]:
    """Time ``steps`` control steps (agent + environment step) of the ``kf`` agent,
    resetting when an episode ends; the resets themselves are not timed (closing, lifting
    and holding are ordinary steps)."""
    from dynamoma.agents import make_agent
    from dynamoma.sim.env import DommEnv

    env = DommEnv(setting, grasp_source=grasp_source)
    agent = make_agent("kf")
    obs, info = env.reset(seed=seed)
    agent.reset()
    # One warm-up step: GL context, annotation cache, solver set-up.
    obs, *_, info = env.step(agent.act(obs, info))
    totals: dict[str, float] = {}

    def collect() -> None:  # the env and its sensing restart their clocks at every reset
        for k, v in {**env._timing, **env.sensing.timing}.items():
            totals[k] = totals.get(k, 0.0) + v
        env._timing = dict.fromkeys(env._timing, 0.0)
        env.sensing.timing = dict.fromkeys(env.sensing.timing, 0.0)

    collect()
    totals.clear()
    agent_time, step_time, done, n_reset = 0.0, 0.0, 0, 0
    while done < steps:
        ta = time.perf_counter()
        action = agent.act(obs, info)
        tb = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        agent_time += tb - ta
        step_time += time.perf_counter() - tb
        done += 1
        if terminated or truncated:  # resets (new object, annotation loading) are not timed
            collect()
            n_reset += 1
            obs, info = env.reset(seed=seed + n_reset)
            agent.reset()
            env._timing = dict.fromkeys(env._timing, 0.0)
            env.sensing.timing = dict.fromkeys(env.sensing.timing, 0.0)
    collect()
    wall = agent_time + step_time
    env.close()
    out = {"steps_per_s": done / wall, "ms_per_step": 1000 * wall / done, "agent_ms": 1000 * agent_time / done}
    out.update({f"{k}_ms": 1000 * v / done for k, v in totals.items()})
    out["episodes_reset"] = n_reset
    return out


def main(steps: int = 300, setting: str = "lateral", json_path: str | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    results = {src: measure(src, setting, steps) for src in ("annotations", "camera")}
    print(f"DOMM env, setting {setting}, {steps} control steps each (kf agent), this machine:")
    print(f"{'grasp source':<14s} {'steps/s':>8s} {'ms/step':>8s} | per step (ms): "
          f"{'agent':>6s} {'QP':>6s} {'physics':>8s} {'render':>7s} {'detect':>7s} {'fusion':>7s}")
    for src, r in results.items():
        print(f"{src:<14s} {r['steps_per_s']:8.1f} {r['ms_per_step']:8.2f} | {'':14s}{r['agent_ms']:6.2f} "
              f"{r['controller_ms']:6.2f} {r['physics_ms']:8.2f} {r['render_ms']:7.2f} {r['perception_ms']:7.2f} "
              f"{r['fusion_ms']:7.2f}")
    print("QP: whole-body controller step; the remainder of ms/step is observation assembly and bookkeeping.")
    if json_path:
        Path(json_path).write_text(json.dumps({"setting": setting, "steps": steps, "results": results}, indent=1))
        print(f"wrote {json_path}")
    return 0
