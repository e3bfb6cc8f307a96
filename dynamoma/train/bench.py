"""Throughput of the training environment: env steps per second of a
:class:`~dynamoma.train.vec_env.DommVecEnv` as a training stage steps it (all slots,
all workers), with seeded random residuals in place of the learner.

    dynamoma bench-train-env [--config STAGE.toml] [--num-envs N] [--workers W] [--steps N] [--json FILE]

Without ``--config`` the environment is the teacher's (:class:`TrainEnvConfig` defaults,
privileged group on, :data:`dynamoma.sim.scenarios.TRAINING_SIMPLIFICATIONS`) on the
``kf`` base agent. The learner's own time (the network, the PPO update) is not included:
the figure is what the environment can deliver, the upper bound of a stage's
``env_steps_per_s`` (which its ``curve.json`` records per window).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

__all__ = ["measure_vec_env"]


def measure_vec_env(env_cfg, policy_cfg, reward_cfg, steps: int = 100, warmup: int = 10, seed: int = 0,
                    action_std: float = 0.15) -> dict:
    """Step a :class:`~dynamoma.train.vec_env.DommVecEnv` of ``env_cfg`` ``warmup`` times,
    then ``steps`` timed times, with Gaussian residuals (``action_std`` in action units,
    the teacher's initial noise; seeded by ``seed``). Returns the env steps per second
    over all slots (``env_steps_per_s``), per slot, the wall time per vector step (ms),
    this process's CPU milliseconds per env step (with workers: the learner side's merging
    and dispatch; without: the env itself), the episodes that ended while timed and the
    start-up time (s: the workers started, every slot's worlds built; not in the rate)."""
    import torch

    from dynamoma.train.vec_env import DommVecEnv

    if steps < 1 or warmup < 0:
        raise ValueError(f"need steps >= 1 and warmup >= 0, got {steps}, {warmup}")
    rng = np.random.default_rng(seed)
    n = env_cfg.num_envs
    actions = [torch.from_numpy(np.clip(rng.normal(0.0, action_std, (n, 9)), -1, 1).astype(np.float32))
               for _ in range(warmup + steps)]
    t_start = time.perf_counter()
    env = DommVecEnv(env_cfg, policy_cfg, reward_cfg)
    startup = time.perf_counter() - t_start
    try:
        for a in actions[:warmup]:
            env.step(a)
        env.reset_stats()
        t0, c0 = time.perf_counter(), time.process_time()
        for a in actions[warmup:]:
            env.step(a)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        episodes = env.stats()["episodes"]
    finally:
        env.close()
    total = n * steps
    return {"num_envs": n, "workers": env_cfg.workers, "workers_backend": env_cfg.workers_backend, "steps": steps,
            "env_steps_per_s": total / wall, "env_steps_per_s_per_slot": steps / wall,
            "vector_step_ms": 1000.0 * wall / steps, "learner_cpu_ms_per_env_step": 1000.0 * cpu / total,
            "episodes_ended": episodes, "startup_s": startup}


def main(config: str | None = None, num_envs: int | None = None, workers: int | None = None, steps: int = 100,
         warmup: int = 10, seed: int = 0, json_path: str | None = None) -> int:
    """``dynamoma bench-train-env``: :func:`measure_vec_env` on the stage config ``config``
    (or the teacher's defaults), with ``num_envs`` / ``workers`` replacing its own; prints
    the figures and writes them to ``json_path`` if given. Returns the exit code."""
    from dynamoma.policy.config import PolicyConfig
    from dynamoma.sim.scenarios import TRAINING_SIMPLIFICATIONS
    from dynamoma.train.rewards import RewardConfig
    from dynamoma.train.stages import load_stage_config
    from dynamoma.train.vec_env import TrainEnvConfig

    if config:
        stage = load_stage_config(config)
        env_cfg, policy_cfg, reward_cfg = stage.env, stage.policy, stage.reward
    else:
        env_cfg = TrainEnvConfig(scenario=dict(TRAINING_SIMPLIFICATIONS))
        policy_cfg, reward_cfg = PolicyConfig(base="kf"), RewardConfig()
    over = {k: v for k, v in (("num_envs", num_envs), ("workers", workers)) if v is not None}
    env_cfg = replace(env_cfg, **over)
    r = measure_vec_env(env_cfg, policy_cfg, reward_cfg, steps=steps, warmup=warmup, seed=seed)
    where = "this process" if env_cfg.workers == 0 else f"{env_cfg.workers} {env_cfg.workers_backend} worker(s)"
    print(f"training env ({config or 'teacher defaults'}; base {policy_cfg.base}, privileged {env_cfg.privileged}, "
          f"scenario overrides {dict(env_cfg.scenario)}): {r['num_envs']} slots in {where}, {steps} timed vector "
          f"steps after {warmup}")
    print(f"  {r['env_steps_per_s']:.0f} env steps/s in all ({r['env_steps_per_s_per_slot']:.1f} per slot), "
          f"{r['vector_step_ms']:.1f} ms per vector step, {r['learner_cpu_ms_per_env_step']:.2f} CPU ms per env step "
          f"in this process ({'the env itself' if env_cfg.workers == 0 else 'merging and dispatch'}); "
          f"{r['episodes_ended']} episodes ended; start-up (worlds built) {r['startup_s']:.1f} s, not timed")
    if json_path:
        Path(json_path).write_text(json.dumps({"config": config, "env": asdict(env_cfg), "policy_base": policy_cfg.base, "result": r},
                                              indent=1))
        print(f"wrote {json_path}")
    return 0
