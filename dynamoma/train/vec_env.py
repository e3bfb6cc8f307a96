"""A vectorised DOMM training environment in rsl-rl's ``VecEnv`` interface.

``num_envs`` episode slots, split over ``workers`` workers (0: in this process) -- worker
processes on this machine or Ray actors on a cluster (``workers_backend``,
:mod:`dynamoma.train.env_workers`) -- step together. Each slot is a
:class:`~dynamoma.sim.env.DommEnv` per training setting (sharing one set of worlds), driven by an :class:`~dynamoma.agents.rl.RLAgent` whose policy is the
learner: the slot's base agent computes its targets, the learner's action (one row of the
batch) is decoded onto them, the env steps, the reward (:mod:`dynamoma.train.rewards`)
is computed, and a finished episode is reset at once (rsl-rl's convention).

Episodes are seeded: slot ``i``'s ``k``-th episode is global episode ``e = i + k *
num_envs``, with seed ``seed + e`` and setting ``settings[e % len(settings)]``; its object
is the ``k``-th (cyclically) of the slot's share ``objects[i % n :: num_envs]`` (``n`` the
number of objects), so all objects are trained on and each slot builds only the worlds
of its share, when it is made. The same ``seed`` gives the same episodes whatever
``workers`` and ``workers_backend`` are.

Observation groups (a ``TensorDict`` of flat float32 rows): those of
:class:`~dynamoma.policy.features.FeatureBuilder` (``prop``, ``grasp``, ``pred``, ``vis``
as switched on) and, with ``privileged=True``, ``privileged``
(:mod:`dynamoma.train.privileged`). ``extras["log"]`` has the mean reward terms of the
step and, over the episodes that ended, HoldSR and their outcomes; ``extras["time_outs"]``
marks the episodes cut at their step limit.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

import numpy as np

from dynamoma.train.env_workers import WORKERS_BACKENDS, start_workers

__all__ = ["TrainEnvConfig", "DommVecEnv", "EnvSlots"]

#: Control steps between searches of the annotated grasp nearest to the base agent's grasp.
MATCH_EVERY = 5
#: How a training episode ends: the benchmark's outcomes, and "unstable" (the physics
#: diverged; the episode is cut as a time-out).
OUTCOMES = ("held", "dropped", "not_lifted", "no_grip", "no_close", "unstable")


@dataclass(frozen=True)
class TrainEnvConfig:
    """What the training episodes are: ``settings`` (DOMM presets), ``objects`` (a split
    name or names), ``num_envs`` slots over ``workers`` workers (0: in this process) of
    kind ``workers_backend`` (``"process"``: processes on this machine; ``"ray"``: Ray
    actors, one CPU each, on the cluster at ``address``, else on a Ray instance started
    on this machine), ``seed`` of the first episode (training seeds start at 100,000: far
    from the benchmark's 0..199 and the tuning seeds 1000..1049), ``episode_steps`` (the preset's limit if ``None``),
    ``grasp_source``, ``privileged`` (add the teacher's group), ``scenario`` (field
    overrides applied to every preset, e.g. training simplifications)."""

    settings: tuple[str, ...] = ("frontal", "lateral", "chasing", "handover_easy", "handover_hard")
    objects: str | tuple[str, ...] = "train"
    num_envs: int = 16
    workers: int = 2
    seed: int = 100_000
    episode_steps: int | None = 600
    grasp_source: str = "annotations"
    privileged: bool = True
    scenario: dict = field(default_factory=dict)
    workers_backend: str = "process"
    address: str | None = None

    def __post_init__(self) -> None:
        if self.num_envs < 1 or self.workers < 0:
            raise ValueError(f"need num_envs >= 1 and workers >= 0, got {self.num_envs}, {self.workers}")
        if self.workers_backend not in WORKERS_BACKENDS:
            raise ValueError(f"workers_backend must be one of {list(WORKERS_BACKENDS)}, got {self.workers_backend!r}")
        if self.address and self.workers_backend != "ray":
            raise ValueError("address is the Ray cluster of the env's workers: give it with workers_backend = \"ray\"")
        if not self.settings:
            raise ValueError("TrainEnvConfig.settings is empty")


# ---------------------------------------------------------------------- one process's slots
class EnvSlots:
    """The slots ``indices`` of a training run, stepped in this process."""

    def __init__(self, cfg: TrainEnvConfig, policy_cfg, reward_cfg, indices: list[int]) -> None:
        from dynamoma.agents.rl import RLAgent
        from dynamoma.sim.env import DommEnv
        from dynamoma.sim.scenarios import preset

        self.cfg, self.policy_cfg, self.reward_cfg, self.indices = cfg, policy_cfg, reward_cfg, list(indices)
        objects = cfg.objects if isinstance(cfg.objects, str) else tuple(cfg.objects)
        self.objects = DommEnv._object_list(replace(preset(cfg.settings[0]), objects=objects))
        self.slots = []
        for i in self.indices:
            envs, worlds, matchers = {}, {}, {}
            for s in cfg.settings:
                over = dict(cfg.scenario)
                if cfg.episode_steps is not None:
                    over["episode_steps"] = cfg.episode_steps
                sc = replace(preset(s), objects=tuple(self.objects), **over)
                env = DommEnv(sc, grasp_source=cfg.grasp_source)
                env._worlds, env._matchers = worlds, matchers  # one world per object, shared by the settings
                envs[s] = env
            agent = RLAgent(policy=_no_policy, config=policy_cfg)
            share = self.objects[i % len(self.objects)::cfg.num_envs]
            # Build the share's worlds and matchers now (about 40 ms each), not at the
            # slot's first episode of each object: a build inside a step stalls the
            # vector step, and every worker waits for the slowest one.
            for name in share:
                env._world_for(name)
                env.matcher(name)
            self.slots.append({"index": i, "envs": envs, "agent": agent, "episode": -1, "objects": share})
        self.horizon = self.slots[0]["agent"].horizon
        self.dims = self.slots[0]["agent"].features.dims()
        if cfg.privileged:
            from dynamoma.train.privileged import privileged_dim

            self.dims["privileged"] = privileged_dim(self.horizon)
        self._obs: list[dict[str, np.ndarray]] = [None] * len(self.slots)  # type: ignore[list-item]
        for k in range(len(self.slots)):
            self._reset(k)

    # -------------------------------------------------------------- episodes
    def _reset(self, k: int) -> None:
        slot = self.slots[k]
        slot["episode"] += 1
        e = int(slot["index"]) + slot["episode"] * self.cfg.num_envs
        setting = self.cfg.settings[e % len(self.cfg.settings)]
        env = slot["env"] = slot["envs"][setting]
        share = slot["objects"]
        obs, info = env.reset(seed=self.cfg.seed + e, options={"object": share[slot["episode"] % len(share)]})
        slot["agent"].reset()
        slot["prev_action"] = None
        slot["true"] = None
        self._observe(k, obs, info)

    def _observe(self, k: int, obs: dict, info: dict) -> None:
        slot = self.slots[k]
        agent = slot["agent"]
        feats = dict(agent.observe(obs))
        if self.cfg.privileged or self.reward_cfg.target == "true":
            from dynamoma.train.privileged import privileged_features, reference_pose, true_grasp

            b = agent.base
            # The nearest annotation moves little between steps: search it every
            # MATCH_EVERY steps, and whenever the base agent's grasp appears or goes.
            has = b.last_g_cur is not None
            keep = slot.get("true") is not None and slot["match_age"] < MATCH_EVERY and slot["had_grasp"] == has
            slot["true"] = true_grasp(slot["env"], info, reference_pose(obs, b.last_g_cur), self.horizon, b.dt,
                                      index=slot["true"].index if keep else None,
                                      dt_velocity=slot["env"].scenario.control_dt)
            slot["match_age"] = slot["match_age"] + 1 if keep else 1
            slot["had_grasp"] = has
            if self.cfg.privileged:
                feats["privileged"] = privileged_features(obs, info, slot["true"])
        self._obs[k] = feats

    def restart(self, episodes: dict[int, int] | None = None) -> dict[str, np.ndarray]:
        """End every episode and start each slot's next one (``episodes``: slot index ->
        the episode counter to continue from, for a resume); the new observations."""
        for k, slot in enumerate(self.slots):
            if episodes is not None:
                slot["episode"] = int(episodes[slot["index"]]) - 1
            self._reset(k)
        return self.observations()

    def counters(self) -> dict[int, int]:
        """Slot index -> the episode it is in."""
        return {s["index"]: s["episode"] for s in self.slots}

    def observations(self) -> dict[str, np.ndarray]:
        return {g: np.stack([o[g] for o in self._obs]) for g in self.dims}

    # -------------------------------------------------------------- stepping
    def step(self, actions: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict]:
        from dynamoma.sim.world import SimulationUnstable
        from dynamoma.train.rewards import step_reward

        n = len(self.slots)
        rewards, dones, timeouts = np.zeros(n), np.zeros(n, bool), np.zeros(n, bool)
        terms: dict[str, float] = {}
        ended: list[str] = []
        for k, slot in enumerate(self.slots):
            agent, env = slot["agent"], slot["env"]
            a = agent.decoder.clip(actions[k])
            try:
                obs, _, terminated, truncated, info = env.step(agent.apply(a))
            except SimulationUnstable:
                # The rest of this episode would not be physics: end it as a time-out
                # (no reward, nothing to blame the action for) and start the next one.
                dones[k] = timeouts[k] = True
                ended.append("unstable")
                self._reset(k)
                continue
            prev_mode = agent.base.last_mode
            self._observe(k, obs, info)
            b = agent.base
            active = b.last_mode in ("approach", "closing")
            if self.reward_cfg.target == "true":
                g_star = slot["true"].target(obs["tcp_pose"][:3, 3], self.reward_cfg.anticipation)
            else:
                g_star = b.last_g_star
            empty = b.last_mode == "reopen" and prev_mode in ("closing", "lift")
            outcome = info["result"].outcome if "result" in info else None
            left = env.scenario.episode_steps - env.steps
            r = step_reward(self.reward_cfg, obs["tcp_pose"], g_star, active, a, slot["prev_action"], outcome, empty,
                            left)
            slot["prev_action"] = a
            rewards[k] = r.total
            for name in ("fut", "hold", "time", "action_rate", "failure"):
                terms[name] = terms.get(name, 0.0) + getattr(r, name) / n
            if terminated or truncated:
                dones[k], timeouts[k] = True, truncated and not terminated
                ended.append(outcome or "no_close")
                self._reset(k)
        log = {f"/reward/{k}": v for k, v in terms.items()}
        return self.observations(), rewards, dones, timeouts, {"log": log, "outcomes": ended}


def _no_policy(features: dict) -> np.ndarray:
    raise RuntimeError("training slots take their actions from the learner")


class DommVecEnv:
    """rsl-rl ``VecEnv`` over :class:`EnvSlots` (module docstring). ``policy_cfg``: a
    :class:`~dynamoma.policy.config.PolicyConfig`; ``reward_cfg``: a
    :class:`~dynamoma.train.rewards.RewardConfig`."""

    num_actions = 9

    def __init__(self, cfg: TrainEnvConfig, policy_cfg, reward_cfg, device: str = "cpu") -> None:
        import torch

        from dynamoma.policy.actions import ACTION_DIM

        self.cfg, self.policy_cfg, self.reward_cfg, self.device = cfg, policy_cfg, reward_cfg, device
        self.num_envs, self.num_actions = cfg.num_envs, ACTION_DIM
        self.max_episode_length = int(cfg.episode_steps or 900)
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long)
        w = min(cfg.workers, cfg.num_envs)
        self._chunks = [[int(i) for i in c] for c in np.array_split(np.arange(cfg.num_envs), max(w, 1))]
        factory = partial(EnvSlots, cfg, policy_cfg, reward_cfg)
        self._workers = start_workers(cfg.workers_backend if w else None, factory, self._chunks, cfg.address)
        try:
            ready = self._workers.call("ready", [None] * len(self._chunks))
        except BaseException:
            self._workers.close()
            raise
        self.dims, self.horizon = ready[0][0], ready[0][1]
        self._obs = self._merge([r[2] for r in ready])
        self.episodes = 0
        self.outcomes = {o: 0 for o in OUTCOMES}
        self._counters = {i: 0 for i in range(self.num_envs)}
        self.reset_stats()

    # -------------------------------------------------------------- bookkeeping
    def reset_stats(self) -> None:
        """Start a new window for :meth:`stats`."""
        self._win = {"steps": 0, "reward": 0.0, "ended": [], "t0": time.perf_counter()}

    def stats(self) -> dict[str, float]:
        """Since :meth:`reset_stats`: env steps/s, mean reward per step, episodes ended,
        their HoldSR and outcome fractions."""
        w = self._win
        ended = w["ended"]
        out = {"env_steps_per_s": w["steps"] / max(time.perf_counter() - w["t0"], 1e-9),
               "reward": w["reward"] / max(w["steps"], 1), "episodes": len(ended)}
        if ended:
            out["hold_rate"] = sum(o == "held" for o in ended) / len(ended)
            out.update({o: sum(x == o for x in ended) / len(ended) for o in OUTCOMES})
        return out

    def restart_all(self, episodes: dict[int, int] | None = None) -> None:
        """End every episode now (not counted in the stats) and start the next ones."""
        replies = self._workers.call("restart", [episodes] * len(self._chunks))
        self._counters = {k: v for r in replies for k, v in r[1].items()}
        self._obs = self._merge([r[0] for r in replies])
        self.episode_length_buf.zero_()

    def snapshot(self) -> dict:
        """What :meth:`restore` needs to continue the episode sequence (after a restart)."""
        return {"counters": dict(self._counters), "episodes": self.episodes, "outcomes": dict(self.outcomes)}

    def restore(self, snap: dict) -> None:
        self.restart_all({int(k): int(v) for k, v in snap["counters"].items()})
        self.episodes, self.outcomes = int(snap["episodes"]), dict(snap["outcomes"])

    def worker_pids(self) -> list[int]:
        """The process id of each worker (this process's with ``workers = 0``; a Ray
        actor's on its node)."""
        return self._workers.pids()

    def _merge(self, parts: list[dict[str, np.ndarray]]):
        import torch
        from tensordict import TensorDict

        return TensorDict({g: torch.from_numpy(np.concatenate([p[g] for p in parts]).astype(np.float32))
                           for g in self.dims}, batch_size=[self.num_envs])

    def get_observations(self):
        return self._obs

    def step(self, actions):
        import torch

        a = actions.detach().cpu().numpy().astype(float)
        if not np.isfinite(a).all():
            raise ValueError("the learner produced a non-finite action")
        results = self._workers.call("step", [a[chunk] for chunk in self._chunks])
        self._obs = self._merge([r[0] for r in results])
        rew = torch.from_numpy(np.concatenate([r[1] for r in results]).astype(np.float32))
        dones = torch.from_numpy(np.concatenate([r[2] for r in results]))
        timeouts = torch.from_numpy(np.concatenate([r[3] for r in results]).astype(np.float32))
        self.episode_length_buf += 1
        self.episode_length_buf[dones] = 0
        log: dict[str, Any] = {}
        w = [len(c) / self.num_envs for c in self._chunks]
        for r, wi in zip(results, w):
            for k, v in r[4]["log"].items():
                log[k] = log.get(k, 0.0) + wi * v
        ended = [o for r in results for o in r[4]["outcomes"]]
        self._win["steps"] += self.num_envs
        self._win["reward"] += float(rew.sum())
        self._win["ended"] += ended
        if ended:
            self.episodes += len(ended)
            for o in ended:
                self.outcomes[o] = self.outcomes.get(o, 0) + 1
            log["/episode/hold_rate"] = sum(o == "held" for o in ended) / len(ended)
            for o in OUTCOMES:
                log[f"/episode/{o}"] = sum(x == o for x in ended) / len(ended)
        return self._obs, rew, dones.to(torch.long), {"log": log, "time_outs": timeouts}

    def close(self) -> None:
        """Stop the workers (a Ray instance this env started too)."""
        workers = getattr(self, "_workers", None)  # absent when __init__ failed early
        if workers is not None:
            workers.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

