"""The policy's three training stages with rsl-rl (its PPO, Distillation and runners):

1. ``teacher``: PPO on the privileged observation (the policy's groups + ``privileged``),
   reward with ``r_fut`` on the true future;
2. ``student``: DAgger (rsl-rl's ``Distillation``: the student acts, the frozen teacher
   labels every visited state) onto the deployable groups only;
3. ``finetune``: PPO of the student (its weights loaded into the actor), reward with
   ``r_fut`` on the base agent's own prediction, as in the paper; the critic sees the
   privileged group (it is not deployed).

A run lives in one folder (``out``): ``config.json``, rsl-rl's TensorBoard logs and
checkpoints (``model_*.pt``), ``state.pt`` (the last checkpoint plus the environment's
episode counters and the RNG states), ``curve.json`` / ``curve.png`` (HoldSR and reward
per iteration) and ``policy.pt`` (the deployable actor, :mod:`dynamoma.policy.checkpoint`).
Checkpoints are taken every ``save_every`` iterations, after which every episode is
restarted (the cut episodes are time-outs for PPO), so ``resume`` continues exactly where
the checkpoint was taken: a resumed run reaches the weights an uninterrupted one would.
"""

from __future__ import annotations

import copy
import json
import math
import os
import random
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from dynamoma.control.anticipation import AnticipationConfig
from dynamoma.policy.config import PolicyConfig
from dynamoma.train.rewards import RewardConfig
from dynamoma.train.vec_env import TrainEnvConfig

__all__ = ["PLACEMENT_FIELDS", "STAGES", "PPOConfig", "StageConfig", "load_stage_config", "plot_stages", "train_stage"]

STAGES = ("teacher", "student", "finetune")
DEPLOYED_GROUPS = ("prop", "grasp", "pred", "vis", "object")
#: [env] fields that say where the slots step, not what they do: a resume may change them.
PLACEMENT_FIELDS = ("workers", "workers_backend", "address")


@dataclass(frozen=True)
class PPOConfig:
    """rsl-rl PPO / Distillation settings (rsl-rl's defaults where not said). ``schedule``
    ``"adaptive"`` scales the learning rate to keep the KL near ``desired_kl``; ``"fixed"``
    keeps ``learning_rate``."""

    learning_rate: float = 3e-4
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    entropy_coef: float = 0.002
    desired_kl: float = 0.01
    schedule: str = "adaptive"
    max_grad_norm: float = 1.0
    distill_learning_rate: float = 1e-3
    distill_epochs: int = 2


@dataclass(frozen=True)
class StageConfig:
    """One stage's run: ``iterations`` of ``steps_per_env`` steps in each of the env's
    slots; ``seed`` (torch, numpy, Python); ``save_every`` iterations a checkpoint (all
    episodes restart there, so keep ``save_every * steps_per_env`` a few episode lengths);
    ``init`` the previous stage's run folder (``student``: the teacher's, ``finetune``: the
    student's). ``learner_threads``: torch threads of the learner's update (PPO or
    distillation), during which the env workers wait; its rollouts use one (the workers
    hold the cores then). The number changes the update's rounding, so a run is resumed
    with the one it started with.
    """

    stage: str = "teacher"
    iterations: int = 300
    steps_per_env: int = 32
    seed: int = 0
    save_every: int = 10
    init: str | None = None
    learner_threads: int = 2
    env: TrainEnvConfig = field(default_factory=TrainEnvConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)

    def __post_init__(self) -> None:
        if self.stage not in STAGES:
            raise ValueError(f"stage must be one of {STAGES}, got {self.stage!r}")
        if self.iterations < 1 or self.steps_per_env < 1 or self.save_every < 1:
            raise ValueError("iterations, steps_per_env and save_every must be >= 1")
        if isinstance(self.learner_threads, bool) or not isinstance(self.learner_threads, int) or self.learner_threads < 1:
            raise ValueError(f"learner_threads must be an int >= 1, got {self.learner_threads!r}")
        if self.stage != "student" and self.env.num_envs * self.steps_per_env < self.ppo.num_mini_batches:
            raise ValueError(f"an iteration's {self.env.num_envs} x {self.steps_per_env} steps cannot fill "
                             f"{self.ppo.num_mini_batches} PPO mini-batches: raise num_envs or steps_per_env")
        if self.stage != "teacher" and not self.init:
            raise ValueError(f"the {self.stage} stage needs init = the previous stage's run folder")

    def to_dict(self) -> dict:
        return asdict(self)


def _build(cls, data: dict, where: str):
    names = {f for f in cls.__dataclass_fields__}
    bad = set(data) - names
    if bad:
        raise ValueError(f"{where}: unknown keys {sorted(bad)}; known: {sorted(names)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def stage_config_from_dict(d: dict, where: str = "config") -> StageConfig:
    """A :class:`StageConfig` from nested plain data (a TOML file or ``config.json``)."""
    d = copy.deepcopy(dict(d))
    if "env" in d:
        d["env"] = _build(TrainEnvConfig, d["env"], f"{where} [env]")
    if "policy" in d:
        try:
            d["policy"] = PolicyConfig.from_dict(d["policy"])
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where} [policy]: {e}") from None
    if "reward" in d:
        r = d["reward"]
        if "anticipation" in r:
            r["anticipation"] = _build(AnticipationConfig, r["anticipation"], f"{where} [reward.anticipation]")
        d["reward"] = _build(RewardConfig, r, f"{where} [reward]")
    if "ppo" in d:
        d["ppo"] = _build(PPOConfig, d["ppo"], f"{where} [ppo]")
    return _build(StageConfig, d, where)


def load_stage_config(path: str | os.PathLike, **overrides) -> StageConfig:
    """Read a TOML stage configuration; ``overrides`` replace top-level fields."""
    import tomllib

    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"stage config not found: {p}") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{p}: not valid TOML: {e}") from None
    return replace(stage_config_from_dict(data, str(p)), **{k: v for k, v in overrides.items() if v is not None})


# ---------------------------------------------------------------------- rsl-rl settings
def _groups(cfg: StageConfig, dims: dict[str, int]) -> tuple[list[str], list[str]]:
    """(actor groups, critic or teacher groups)."""
    deployed = [g for g in DEPLOYED_GROUPS if g in dims]
    privileged = deployed + ["privileged"]
    if cfg.stage == "teacher":
        return privileged, privileged
    return deployed, privileged


def _model_kwargs(cfg: StageConfig, actor: bool) -> dict[str, Any]:
    n = cfg.policy.network
    kw = {
        "class_name": "dynamoma.policy.model:PolicyModel", "hidden_dims": list(n.hidden), "activation": n.activation,
        "obs_normalization": True, "set_width": n.set_width, "depth_size": list(cfg.policy.observation.depth_size),
        "zero_init": actor,
    }
    if actor:
        kw["distribution_cfg"] = {"class_name": "GaussianDistribution", "init_std": n.init_std}
    return kw


def _train_cfg(cfg: StageConfig, dims: dict[str, int]) -> dict[str, Any]:
    actor_groups, other = _groups(cfg, dims)
    p = cfg.ppo
    base = {"num_steps_per_env": cfg.steps_per_env, "save_interval": 10**9, "logger": "tensorboard",
            "check_for_nan": True, "run_name": cfg.stage}
    if cfg.stage == "student":
        steps = cfg.steps_per_env * p.distill_epochs
        return {**base, "obs_groups": {"student": actor_groups, "teacher": other},
                "algorithm": {"class_name": "Distillation", "num_learning_epochs": p.distill_epochs,
                              "learning_rate": p.distill_learning_rate, "gradient_length": math.gcd(steps, 16),
                              "max_grad_norm": p.max_grad_norm},
                "student": _model_kwargs(cfg, True), "teacher": _model_kwargs(cfg, True)}
    return {**base, "obs_groups": {"actor": actor_groups, "critic": other},
            "algorithm": {"class_name": "PPO", "learning_rate": p.learning_rate,
                          "num_learning_epochs": p.num_learning_epochs, "num_mini_batches": p.num_mini_batches,
                          "clip_param": p.clip_param, "gamma": p.gamma, "lam": p.lam,
                          "entropy_coef": p.entropy_coef, "desired_kl": p.desired_kl, "schedule": p.schedule,
                          "max_grad_norm": p.max_grad_norm},
            "actor": _model_kwargs(cfg, True), "critic": _model_kwargs(cfg, False)}


def _seed_all(seed: int) -> None:
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _rng_state() -> dict:
    import torch

    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}


def _set_rng_state(s: dict) -> None:
    import torch

    random.setstate(s["python"])
    np.random.set_state(s["numpy"])
    torch.set_rng_state(s["torch"])


# ---------------------------------------------------------------------- the run
def train_stage(cfg: StageConfig, out: str | os.PathLike, resume: bool = False, progress: bool = True) -> dict:
    """Run (or, with ``resume``, continue) one stage into folder ``out``; returns the
    summary (iterations, env steps, wall time, last HoldSR). See the module docstring."""
    import torch
    from rsl_rl.runners import DistillationRunner, OnPolicyRunner

    from dynamoma.train.vec_env import DommVecEnv

    out = Path(out)
    state_path = out / "state.pt"
    if resume:
        if not state_path.is_file():
            raise FileNotFoundError(f"nothing to resume in {out} (no state.pt)")
        saved = json.loads((out / "config.json").read_text())
        saved.setdefault("learner_threads", 1)  # a run from before the field updated on one thread
        now = json.loads(json.dumps(cfg.to_dict(), default=list))
        saved.pop("iterations", None), now.pop("iterations", None)  # a resume may extend the run
        for d in (saved, now):  # ... or move to other workers (the same rollouts)
            for f in PLACEMENT_FIELDS:
                d.get("env", {}).pop(f, None)
        if saved != now:
            diff = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
            raise ValueError(f"{out}/config.json differs from this configuration in {diff}; resume with the same one")
    elif out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} is not empty: give another folder or --resume")
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2, default=list))
    torch.set_num_threads(1)
    _seed_all(cfg.seed)
    env = DommVecEnv(cfg.env, cfg.policy, cfg.reward)
    try:
        train_cfg = _train_cfg(cfg, env.dims)
        runner_cls = DistillationRunner if cfg.stage == "student" else OnPolicyRunner
        runner = runner_cls(env, copy.deepcopy(train_cfg), log_dir=str(out), device="cpu")
        runner.alg.update = _on_threads(runner.alg.update, cfg.learner_threads)
        # The run's git/ folder records the checkout of the dynamoma code that runs, not
        # (rsl-rl's default) the one holding rsl-rl's install, which can be another's venv.
        runner.logger.git_status_repos = [str(Path(__file__).resolve().parent)]
        curve: list[dict] = []
        start = 0
        if resume:
            st = torch.load(state_path, map_location="cpu", weights_only=False)
            runner.alg.load(st["runner"], None, True)
            start, curve = int(st["iteration"]), list(st["curve"])
            env.restore(st["env"])
            _set_rng_state(st["rng"])
        else:
            _init_from_previous(cfg, runner)
        wall0 = time.perf_counter()
        bar = _progress(progress, cfg.iterations, start)
        it = start
        while it < cfg.iterations:
            n = min(cfg.save_every - it % cfg.save_every, cfg.iterations - it)
            env.reset_stats()
            runner.current_learning_iteration = it
            t0 = time.perf_counter()
            runner.learn(n)
            it += n
            curve.append({"iteration": it, "env_steps": it * cfg.steps_per_env * cfg.env.num_envs,
                          "wall_s": time.perf_counter() - t0, **env.stats()})
            env.restart_all()  # checkpoint at an episode boundary: resume is exact
            torch.save({"runner": runner.alg.save(), "iteration": it, "curve": curve, "env": env.snapshot(),
                        "rng": _rng_state()}, state_path.with_suffix(".tmp"))
            os.replace(state_path.with_suffix(".tmp"), state_path)
            _export(cfg, runner, env, out / "policy.pt", curve)
            _write_curve(out, cfg.stage, curve)
            if bar is not None:
                bar.update(n)
                bar.set_postfix(hold=f"{curve[-1].get('hold_rate', float('nan')):.2f}")
        if bar is not None:
            bar.close()
        return {"stage": cfg.stage, "iterations": it, "env_steps": it * cfg.steps_per_env * cfg.env.num_envs,
                "wall_s": time.perf_counter() - wall0, "last": curve[-1] if curve else {}, "out": str(out)}
    finally:
        env.close()


def _on_threads(update, n: int):
    """``update`` run on ``n`` torch threads, back to one after it (the rollouts' count)."""
    import torch

    def run(*args, **kwargs):
        torch.set_num_threads(n)
        try:
            return update(*args, **kwargs)
        finally:
            torch.set_num_threads(1)

    return run


def _progress(on: bool, total: int, start: int):
    if not on:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=start, desc="iterations", unit="it")


def _init_from_previous(cfg: StageConfig, runner) -> None:
    """student: load the teacher's actor as the teacher; finetune: the student as the actor."""
    if cfg.stage == "teacher":
        return
    import torch

    prev = Path(cfg.init) / "state.pt"
    if not prev.is_file():
        raise FileNotFoundError(f"init run {cfg.init} has no state.pt (train the previous stage first)")
    st = torch.load(prev, map_location="cpu", weights_only=False)["runner"]
    try:
        if cfg.stage == "student":
            if "actor_state_dict" not in st:
                raise ValueError("the init run is not a teacher (PPO) run")
            runner.alg.load({"actor_state_dict": st["actor_state_dict"]}, {"teacher": True}, True)
        else:
            if "student_state_dict" not in st:
                raise ValueError("the init run is not a student (distillation) run")
            runner.alg._raw_actor.load_state_dict(st["student_state_dict"], strict=True)
    except RuntimeError as e:
        raise ValueError(f"{prev} does not match this stage's networks: {e}") from None


def _export(cfg: StageConfig, runner, env, path: Path, curve: list[dict]) -> None:
    from dynamoma.policy.checkpoint import save_policy

    actor = runner.alg.get_policy()
    groups = list(actor.obs_groups)
    kwargs = {k: v for k, v in _model_kwargs(cfg, True).items() if k != "class_name"}
    meta = {"stage": cfg.stage, "iterations": curve[-1]["iteration"], "env_steps": curve[-1]["env_steps"],
            "seed": cfg.seed, "config": cfg.to_dict(), "last": curve[-1]}
    save_policy(path, actor, cfg.policy, groups, {g: env.dims[g] for g in groups}, kwargs, json.loads(
        json.dumps(meta, default=list)))


def _hold_with_interval(curve: list[dict]) -> tuple[list[int], np.ndarray, np.ndarray]:
    """(env steps, HoldSR, its 95 % Wilson interval (2 x n)) of each logged window."""
    from dynamoma.sim.runner import wilson_interval

    x = [c["env_steps"] for c in curve]
    rate = np.array([c.get("hold_rate", np.nan) for c in curve], float)
    n = [int(c.get("episodes", 0)) for c in curve]
    ci = np.array([wilson_interval(int(round(r * k)), k) if k and np.isfinite(r) else (np.nan, np.nan)
                   for r, k in zip(rate, n)]).T.reshape(2, -1)
    return x, rate, ci


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def _write_curve(out: Path, stage: str, curve: list[dict]) -> None:
    (out / "curve.json").write_text(json.dumps(curve, indent=1))
    plt = _pyplot()
    if plt is None:
        return
    x, rate, ci = _hold_with_interval(curve)  # a window holds some tens of episodes
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].errorbar(x, rate, yerr=np.abs(ci - rate), marker=".", capsize=2)
    ax[0].set(xlabel="env steps", ylabel="HoldSR (episodes ended, 95 % CI)", title=f"{stage}: HoldSR", ylim=(0, 1))
    ax[1].plot(x, [c.get("reward", np.nan) for c in curve], marker=".")
    ax[1].set(xlabel="env steps", ylabel="mean reward per step", title=f"{stage}: reward")
    fig.tight_layout()
    fig.savefig(out / "curve.png", dpi=110)
    plt.close(fig)


def plot_stages(runs: list[str | os.PathLike], path: str | os.PathLike) -> Path:
    """One figure of the HoldSR curves (95 % intervals) of run folders ``runs`` (their
    ``curve.json`` and ``config.json``), one after the other on a common env-step axis,
    e.g. a teacher, its student and their fine-tune."""
    plt = _pyplot()
    if plt is None:
        raise RuntimeError("plot_stages needs matplotlib")
    fig, ax = plt.subplots(figsize=(8, 3.4))
    offset = 0
    for run in runs:
        run = Path(run)
        curve = json.loads((run / "curve.json").read_text())
        stage = json.loads((run / "config.json").read_text()).get("stage", run.name)
        x, rate, ci = _hold_with_interval(curve)
        x = [offset + v for v in x]
        ax.errorbar(x, rate, yerr=np.abs(ci - rate), marker=".", capsize=2, label=f"{stage} ({run.name})")
        offset = x[-1] if x else offset
    ax.set(xlabel="env steps (stages one after the other)", ylabel="HoldSR of the training episodes",
           ylim=(0, 1), title="policy training: HoldSR per logged window (95 % Wilson intervals)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
