"""Which parts of the robot touched each other before the close, per episode; one JSON
line per episode (outcome, steps in the approach, and per pair of bodies in contact the
approach steps it was in contact). MuJoCo collides the links' convex hulls, which the
whole-body QP keeps apart only where ``robot.clearance`` names them: a link pressed on
another stops the arm while the QP goes on commanding it.

    python docs/benchmark/self_contact_probe.py OUT.jsonl lateral 1000:1040 oracle --cache out/grasp_cache

Camera mode, the shipped agents and controller. Seeds outside the benchmark's 0..199.
"""
import argparse
import json
from collections import Counter

from dynamoma.agents import agent_info, make_agent
from dynamoma.sim.env import DommEnv
from dynamoma.sim.scenarios import preset


def self_contacts(world) -> set[str]:
    """``"body_a/body_b"`` of every contact now between two bodies of the robot (neither
    the object nor the world's floor)."""
    m, d = world.model, world.data
    out = set()
    for i in range(d.ncon):
        b1, b2 = (int(m.geom_bodyid[g]) for g in d.contact.geom[i])
        if 0 in (b1, b2) or world._obj_body in (b1, b2):
            continue
        out.add("/".join(sorted((m.body(b1).name, m.body(b2).name))))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("setting")
    p.add_argument("seeds", help="A:B")
    p.add_argument("controller")
    p.add_argument("--cache", default=None, help="grasp annotation cache folder")
    p.add_argument("--controller-config", default=None, help="JSON: the QP's ControllerConfig fields")
    a = p.parse_args()
    lo_seed, hi_seed = (int(x) for x in a.seeds.split(":"))
    kw = {}
    if a.controller_config:
        from dynamoma.control import ControllerConfig
        kw["controller"] = ControllerConfig.from_dict(json.loads(a.controller_config))
    env = DommEnv(preset(a.setting), grasp_source="camera", cache_dir=a.cache, **kw)
    with open(a.out, "a") as f:
        for seed in range(lo_seed, hi_seed):
            agent = make_agent(a.controller)
            obs, info = env.reset(seed=seed)
            agent.reset()
            pairs: Counter = Counter()
            approach = 0
            while True:
                act = agent.act(obs, agent_info(agent, info))
                if getattr(agent, "phase", None) == "approach":
                    approach += 1
                    pairs.update(self_contacts(env.world))
                obs, _, term, trunc, info = env.step(act)
                if term or trunc:
                    break
            r = info["result"]
            f.write(json.dumps(dict(setting=a.setting, seed=seed, object=r.object, outcome=r.outcome, steps=r.steps,
                                    approach=approach, self_contact=dict(pairs))) + "\n")
            f.flush()


if __name__ == "__main__":
    main()
