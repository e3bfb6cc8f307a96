"""How near the arm's joints came to their limits before the close, per episode; one JSON
line per episode (outcome, steps in the approach, per joint the approach steps within
0.05 rad of a limit, and the lowest and highest joint positions, rad). The counts of
docs/benchmark/README.md ("A fourth mechanism, the arm winds up") were made with it:

    python docs/benchmark/joint_limits_probe.py OUT.jsonl lateral 1000:1040 oracle --cache out/grasp_cache

Camera mode, the shipped agents and controller. Seeds outside the benchmark's 0..199.
"""
import argparse
import json

import numpy as np

from dynamoma.agents import agent_info, make_agent
from dynamoma.sim.env import DommEnv
from dynamoma.sim.scenarios import preset

NEAR = 0.05  # rad: "at a limit"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("setting")
    p.add_argument("seeds", help="A:B")
    p.add_argument("controller")
    p.add_argument("--cache", default=None, help="grasp annotation cache folder")
    a = p.parse_args()
    lo_seed, hi_seed = (int(x) for x in a.seeds.split(":"))
    env = DommEnv(preset(a.setting), grasp_source="camera", cache_dir=a.cache)
    robot = env.robot
    lo, hi = robot.arm_lower, robot.arm_upper
    with open(a.out, "a") as f:
        for seed in range(lo_seed, hi_seed):
            agent = make_agent(a.controller)
            obs, info = env.reset(seed=seed)
            agent.reset()
            near = np.zeros(robot.n_arm, int)
            q_min, q_max = np.full(robot.n_arm, np.inf), np.full(robot.n_arm, -np.inf)
            approach = 0
            while True:
                act = agent.act(obs, agent_info(agent, info))
                if getattr(agent, "phase", None) == "approach":
                    q = np.asarray(obs["q"], float)[robot.arm_slice]
                    approach += 1
                    near += (q - lo < NEAR) | (hi - q < NEAR)
                    q_min, q_max = np.minimum(q_min, q), np.maximum(q_max, q)
                obs, _, term, trunc, info = env.step(act)
                if term or trunc:
                    break
            r = info["result"]
            f.write(json.dumps(dict(setting=a.setting, seed=seed, object=r.object, outcome=r.outcome, steps=r.steps,
                                    approach=approach, at_limit=near.tolist(), qmin=np.round(q_min, 2).tolist(),
                                    qmax=np.round(q_max, 2).tolist())) + "\n")
            f.flush()


if __name__ == "__main__":
    main()
