"""Oracle (or any agent) on tuning seeds, camera mode, with options of the agent, the
detector, the hand and the whole-body QP; one JSON line per episode, resumable. The A/B
runs of docs/benchmark/README.md ("Replays of single failures show three mechanisms", "A
fourth mechanism, the arm winds up") were made with it, each against a run without
options on the same seeds:

    python docs/benchmark/tuning_ab.py OUT.jsonl lateral,chasing,frontal 1000:1040 oracle \\
        [--agent '{"lift_speed": 0.25}'] [--detector '{"center_distance": 0.05}'] \\
        [--hand '{"noslip_iterations": 10}'] [--qp '{"posture": {"limit_zone": 0.3}}']

Seeds outside the benchmark's 0..199. Pair two files by (setting, seed) to compare.
"""
import argparse
import json

from dynamoma.agents import agent_info, make_agent
from dynamoma.control import ControllerConfig
from dynamoma.perception.detector import DetectorConfig
from dynamoma.sim.env import DommEnv
from dynamoma.sim.scenarios import preset
from dynamoma.sim.world import HandConfig


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("settings")
    p.add_argument("seeds", help="A:B")
    p.add_argument("controller")
    p.add_argument("--agent", default="{}", help="JSON keyword arguments of the agent")
    p.add_argument("--detector", default="{}", help="JSON fields of DetectorConfig")
    p.add_argument("--hand", default="{}", help="JSON fields of HandConfig")
    p.add_argument("--qp", default="{}", help="JSON sections of ControllerConfig (the env's symmetric tcp task kept)")
    p.add_argument("--cache", default=None, help="grasp annotation cache folder")
    a = p.parse_args()
    lo, hi = (int(x) for x in a.seeds.split(":"))
    kw, det, hand = json.loads(a.agent), DetectorConfig(**json.loads(a.detector)), HandConfig(**json.loads(a.hand))
    qp = json.loads(a.qp)
    qp["tcp"] = {"symmetric": True, **qp.get("tcp", {})}
    qp = ControllerConfig.from_dict(qp)
    try:
        with open(a.out) as f:
            done = {(r["setting"], r["seed"]) for r in map(json.loads, f)}
    except FileNotFoundError:
        done = set()
    with open(a.out, "a") as f:
        for s in a.settings.split(","):
            env = DommEnv(preset(s), grasp_source="camera", cache_dir=a.cache, detector=det, hand=hand,
                          controller=qp)
            for seed in range(lo, hi):
                if (s, seed) in done:
                    continue
                agent = make_agent(a.controller, **kw)
                obs, info = env.reset(seed=seed)
                agent.reset()
                while True:
                    obs, _, term, trunc, info = env.step(agent.act(obs, agent_info(agent, info)))
                    if term or trunc:
                        break
                r = info["result"]
                f.write(json.dumps(dict(setting=s, seed=seed, object=r.object, outcome=r.outcome, steps=r.steps)) + "\n")
                f.flush()


if __name__ == "__main__":
    main()
