"""Training sequences of the learned predictors, collected in the DOMM simulator
(``dynamoma collect``; the format is :mod:`dynamoma.predict.data`).

Episodes of the given settings (default: all eight) are driven by the ``kf`` controller
(``agents``: any non-privileged hand-written agent, or a policy on one such as
``dynamoma-rl``; ``NAME@WEIGHTS`` for other weights; with several, episode seed ``s`` is
driven by ``agents[s % len(agents)]``) in camera mode (``grasp_source``) with smooth
action noise (an Ornstein-Uhlenbeck offset of ``noise_pos`` m / ``noise_rot_deg`` deg on the tcp
target, time constant ``noise_tau`` s), so the robot and the wrist camera move the way a
grasping robot does; in a fraction ``hover_prob`` of the episodes the close is suppressed
so the robot keeps tracking the object at close range until the episode ends.

Splits by episode: ``train`` and ``val`` on the training objects (disjoint episode seeds),
``test`` on the held-out test objects (``train_objects`` / ``test_objects``: all of the
split, or a subset by name: each new object costs a one-time dense-annotation build).
Episode seeds: ``seed_base[split] + i``. The target of each frame is the ground-truth
future (see :mod:`dynamoma.predict.data`): labels, read from the simulator's motion.

Each episode is one job of a backend (:mod:`dynamoma.sim.backends`: a local process pool,
or Ray tasks on a cluster); every episode carries its seed, so the files are the same on
every backend and for any number of workers.
"""

from __future__ import annotations

import json
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dynamoma.kinematics.checks import all_finite
from dynamoma.kinematics.rotations import invert_transform, matrix_to_pose9, pose9_to_matrix, so3_exp
from dynamoma.predict.data import ARRAY_FIELDS, DATA_FORMAT_VERSION, save_split
from dynamoma.sim.scenarios import SETTINGS

__all__ = ["ALL_SETTINGS", "CollectConfig", "EpisodeJob", "collect", "collect_episode"]

#: Every DOMM setting: the paper's three, the two handovers and the DOMM+ motion families.
ALL_SETTINGS = SETTINGS


@dataclass(frozen=True)
class CollectConfig:
    """What ``dynamoma collect`` records: settings, episodes per split and setting, seeds,
    episode length (control steps), frame spacing, the future horizon (``horizon`` steps of
    ``dt`` s), the history grid (``history_len`` x ``history_dt`` s) and behaviour noise."""

    settings: tuple[str, ...] = ALL_SETTINGS
    episodes: dict = field(default_factory=lambda: {"train": 30, "val": 6, "test": 12})  # per setting
    seed_base: dict = field(default_factory=lambda: {"train": 100000, "val": 200000, "test": 300000})
    episode_steps: int = 300
    frame_every: int = 5
    horizon: int = 8
    dt: float = 0.1
    history_len: int = 40
    history_dt: float = 0.02
    max_candidates: int = 16
    noise_pos: float = 0.03
    noise_rot_deg: float = 3.0
    noise_tau: float = 0.5
    hover_prob: float = 0.7
    grasp_source: str = "camera"
    agents: tuple[str, ...] = ("kf",)
    train_objects: tuple[str, ...] | str = "train"  # "train" = every training object, or names
    test_objects: tuple[str, ...] | str = "test"
    seed: int = 0

    def __post_init__(self) -> None:
        unknown = [s for s in self.settings if s not in SETTINGS]
        if unknown or not self.settings:
            raise ValueError(f"unknown settings {unknown}: choose from {SETTINGS}")
        if self.grasp_source not in ("camera", "annotations"):
            raise ValueError(f"grasp_source must be 'camera' or 'annotations', got {self.grasp_source!r}")
        from dynamoma.agents import AGENTS, GraspAgent, RLAgent

        if isinstance(self.agents, str) or not self.agents:
            raise ValueError(f"agents must be a non-empty tuple of agent names, got {self.agents!r}")
        for name in self.agents:
            # NAME@WEIGHTS: agent NAME with those weights
            cls = AGENTS.get(name.partition("@")[0]) if isinstance(name, str) else None
            if cls is None:
                raise ValueError(f"unknown agent {name!r}: choose from {sorted(AGENTS)}")
            if getattr(cls, "privileged", False):  # the oracle: its tracked grasp is not an observation
                raise ValueError(f"agent {name!r} reads ground truth: its grasps are not observations")
            if not issubclass(cls, (GraspAgent, RLAgent)):
                # The frames read the tracked grasp of a hand-written agent (GraspAgent.last_g_cur).
                raise ValueError(f"agent {name!r} is neither a hand-written grasp agent nor a policy on one")
        bad = {k: v for k, v in self.episodes.items() if k not in self.seed_base or int(v) < 0}
        if bad:
            raise ValueError(f"episodes must map {tuple(self.seed_base)} to counts >= 0, got {bad}")

    def agent_for(self, seed: int) -> str:
        """The agent that drives episode ``seed``: ``agents[seed % len(agents)]``."""
        return self.agents[int(seed) % len(self.agents)]


def _ou_step(x: np.ndarray, rng, sigma: float, tau: float, dt: float) -> np.ndarray:
    a = np.exp(-dt / tau)
    return a * x + sigma * np.sqrt(1 - a * a) * rng.normal(size=x.shape)


def _pose9_or_nan(T) -> np.ndarray:
    """9-D pose of a 4x4 transform; NaN row for a pose not known yet (NaN in the observation)."""
    T = np.asarray(T, float)
    return matrix_to_pose9(T) if all_finite(T) else np.full(9, np.nan)


def _driving_agent(name: str, cfg: CollectConfig):
    """Agent ``name`` and the hand-written agent whose tracked grasp the frames read: itself,
    or a policy's base agent."""
    from dynamoma.agents import AGENTS, GraspAgent, make_agent

    if issubclass(AGENTS[name.partition("@")[0]], GraspAgent):
        agent = make_agent(name, horizon=cfg.horizon, dt=cfg.dt)
        return agent, agent
    agent = make_agent(name)  # a policy: its base agent comes with its weights
    return agent, agent.base


def collect_episode(env, cfg: CollectConfig, seed: int) -> dict:
    """Run one noisy episode of ``cfg.agent_for(seed)`` on ``env`` (a ``DommEnv``) and
    return its frames.

    The inputs of a frame are what the ``dynamoma`` agent feeds its predictor: the
    agent's tracked grasp ``g_cur``, the observed object pose (the last sighting while the
    object is not seen, NaN before the first one) and the wrist-camera pose; only the
    target reads the simulator's motion."""
    from dynamoma.agents import agent_info

    rng = np.random.default_rng([cfg.seed, seed, 7])
    agent, tracked = _driving_agent(cfg.agent_for(seed), cfg)
    obs, info = env.reset(seed=int(seed))
    agent.reset()
    hover = rng.random() < cfg.hover_prob
    dt_c = env.scenario.control_dt
    stride = int(round(cfg.history_dt / dt_c))
    if abs(stride * dt_c - cfg.history_dt) > 1e-9 or stride < 1:
        raise ValueError("history_dt must be a whole multiple of the control step")
    M = cfg.max_candidates
    n_pos, n_rot = np.zeros(3), np.zeros(3)
    buf_t, buf_g, buf_o, buf_c, cands, cmask, targets, steps = [], [], [], [], [], [], [], []
    k = 0
    while True:
        a = agent.act(obs, agent_info(agent, info))
        g = tracked.last_g_cur  # the grasp the agent tracks (None while it searches)
        t = float(obs["time"][0])
        buf_t.append(t)
        buf_g.append(np.full(9, np.nan) if g is None else np.asarray(g, float))
        buf_o.append(_pose9_or_nan(obs["object_pose"]))
        buf_c.append(matrix_to_pose9(obs["camera_pose"]))
        if g is not None and k % cfg.frame_every == 0:
            motion = info["motion"]
            C_inv = invert_transform(motion.pose(t))
            G = pose9_to_matrix(g)
            fut = np.stack([motion.pose(t + cfg.dt * j) @ C_inv @ G for j in range(1, cfg.horizon + 1)])
            targets.append(matrix_to_pose9(fut))
            order = np.flatnonzero(obs["candidates_mask"].astype(bool))[:M]
            c = np.zeros((M, 10))
            c[: len(order)] = obs["candidates"][order]
            m = np.zeros(M, bool)
            m[: len(order)] = True
            cands.append(c)
            cmask.append(m)
            steps.append(k)
        # smooth action noise on the tcp target
        n_pos = _ou_step(n_pos, rng, cfg.noise_pos, cfg.noise_tau, dt_c)
        n_rot = _ou_step(n_rot, rng, np.radians(cfg.noise_rot_deg), cfg.noise_tau, dt_c)
        T = np.array(a["tcp_target"], float)
        T[:3, 3] += n_pos
        T[:3, :3] = so3_exp(n_rot) @ T[:3, :3]
        a["tcp_target"] = T
        if hover:
            a["close"] = False
        obs, _, terminated, truncated, info = env.step(a)
        k += 1
        if terminated or truncated:
            break
    H = cfg.history_len
    bt, bg, bo, bc = (np.asarray(x) for x in (buf_t, buf_g, buf_o, buf_c))
    out = {n: [] for n in ("times", "grasps", "object_poses", "camera_poses")}
    for s in steps:
        idx = s - stride * np.arange(H)[::-1]
        ok = idx >= 0
        ii = np.where(ok, idx, 0)
        times = bt[s] - cfg.history_dt * np.arange(H)[::-1]
        rows = [np.where(ok[:, None], arr[ii], np.nan) for arr in (bg, bo, bc)]
        out["times"].append(times)
        out["grasps"].append(rows[0])
        out["object_poses"].append(rows[1])
        out["camera_poses"].append(rows[2])
    n = len(steps)
    res = {k2: np.asarray(v, np.float32).reshape((n,) + ((H,) if k2 == "times" else (H, 9))) for k2, v in out.items()}
    res["times"] = np.asarray(out["times"], np.float64).reshape(n, H)
    res["candidates"] = np.asarray(cands, np.float32).reshape(n, M, 10)
    res["candidates_mask"] = np.asarray(cmask, bool).reshape(n, M)
    res["target"] = np.asarray(targets, np.float32).reshape(n, cfg.horizon, 9)
    res["step"] = np.asarray(steps, np.int32)
    res["object_name"] = env.object_name
    return res


@dataclass(frozen=True)
class EpisodeJob:
    """One collection episode as a backend job (:class:`dynamoma.sim.backends.Job`):
    episode ``seed`` of ``setting`` for ``split``; ``number`` is its place in the
    collection's order (results arrive in any order and are put back in this one)."""

    number: int
    split: str
    setting: str
    seed: int
    cfg: CollectConfig

    def run(self, env_cache: dict) -> dict:
        """The episode's frames (:func:`collect_episode`) in this process, its environment
        kept in ``env_cache``; an exception is this episode's failure (:meth:`failed`)."""
        from dynamoma.sim.runner import cached_env
        from dynamoma.sim.scenarios import preset

        objects = self.cfg.test_objects if self.split == "test" else self.cfg.train_objects
        objects = objects if isinstance(objects, str) else tuple(objects)
        scenario = preset(self.setting).replace(objects=objects, episode_steps=self.cfg.episode_steps)
        try:
            frames = collect_episode(cached_env(scenario, self.cfg.grasp_source, None, env_cache), self.cfg, self.seed)
        except Exception as exc:  # one failed episode, reported with the others at the end
            return self.failed(f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=5))
        return {"number": self.number, "frames": frames, "error": None}

    def failed(self, error: str, tb: str | None = None) -> dict:
        """The result of this episode failed with ``error`` (no frames)."""
        return {"number": self.number, "frames": None, "error": error, "traceback": tb}


def _shard_path(out_dir: Path, job: EpisodeJob) -> Path:
    return out_dir / "episodes" / job.split / f"{job.setting}-{job.seed}.npz"


def _save_shard(path: Path, frames: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, **frames)
    tmp.replace(path)  # atomic: a stopped run leaves whole shards only


def _load_shard(path: Path) -> dict | None:
    """An episode's frames from its shard, or ``None`` (to collect it again) if unreadable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            frames = {k: z[k] for k in z.files}
        frames["object_name"] = str(frames["object_name"])
        return frames
    except Exception:
        return None


def collect(out_dir: str | Path, cfg: CollectConfig = CollectConfig(), workers: int = 1, progress: bool = True,
            backend: str = "local", address: str | None = None, resume: bool = False) -> dict:
    """Collect every split into ``out_dir/{train,val,test}.npz``; returns a summary.

    Each finished episode is kept at once in ``out_dir/episodes/<split>/<setting>-<seed>.npz``
    (the collection's config beside them in ``episodes/config.json``); the split files are
    built from these at the end. A stopped collection continues with ``resume=True``:
    episodes with a readable shard are not run again, and the config must be the same
    (``ValueError`` otherwise, and for an existing collection without ``resume``).

    ``backend`` (:mod:`dynamoma.sim.backends`): ``"local"`` (serial with one worker, else
    ``workers`` processes) or ``"ray"`` (one Ray task per episode on the cluster at
    ``address``, else on a local Ray instance with ``workers`` CPUs); each episode is
    seeded by its own job, so both give the same files. An episode that fails (it
    raises, or its worker dies on every try) is left out of its split and listed, with
    its error, under ``failed`` in the summary and in ``summary.json``. Raises
    ``ImportError`` for ``"ray"`` without Ray installed,
    :class:`~dynamoma.sim.backends.BackendError` when the Ray cluster is lost."""
    from tqdm import tqdm

    from dynamoma.sim.backends import make_backend
    from dynamoma.sim.runner import sigterm_interrupts

    out_dir = Path(out_dir)
    # Small splits first, then round-robin over the settings: a collection stopped early
    # holds whole val/test splits and a balanced part of train (resume with fewer episodes).
    order = sorted(cfg.episodes, key=lambda split: cfg.episodes[split])
    specs = [(split, setting, cfg.seed_base[split] + i)
             for split in order for i in range(cfg.episodes[split]) for setting in cfg.settings]
    jobs = [EpisodeJob(k, split, setting, seed, cfg) for k, (split, setting, seed) in enumerate(specs)]
    for name in dict.fromkeys(cfg.agents):  # a missing checkpoint fails here, not in every episode
        try:
            _driving_agent(name, cfg)
        except (OSError, RuntimeError) as exc:
            raise ValueError(f"agent {name!r} cannot be built: {exc}") from exc
    executor = make_backend(backend, workers, address)  # a bad backend is refused before anything is written
    config_file = out_dir / "episodes" / "config.json"
    config = json.loads(json.dumps(asdict(cfg)))  # as it reads back (tuples become lists)
    if config_file.exists():
        if not resume:
            raise ValueError(f"{out_dir} holds a collection already: resume it or choose another folder")
        kept = json.loads(config_file.read_text())
        if {k: v for k, v in kept.items() if k != "episodes"} != {k: v for k, v in config.items() if k != "episodes"}:
            raise ValueError(f"{config_file}: the collection there has another config; resume needs the same one "
                             "(only the episode counts may grow)")
    config_file.parent.mkdir(parents=True, exist_ok=True)
    config_file.write_text(json.dumps(config, indent=2))
    results: dict[int, dict] = {}
    for job in jobs:
        path = _shard_path(out_dir, job)
        frames = _load_shard(path) if resume and path.exists() else None
        if frames is not None:
            results[job.number] = {"number": job.number, "frames": frames, "error": None}
    todo = [j for j in jobs if j.number not in results]
    t0 = time.perf_counter()

    def sink(result: dict) -> None:
        frames = result["frames"]
        if frames is not None:  # own copies: Ray hands large arrays as read-only views of its object store
            result["frames"] = {k: np.array(v) if isinstance(v, np.ndarray) else v for k, v in frames.items()}
            _save_shard(_shard_path(out_dir, jobs[result["number"]]), result["frames"])
        results[result["number"]] = result
        bar.update(1)

    # SIGTERM stops the run as Ctrl-C does (KeyboardInterrupt): the pool and its workers
    # go with it, the finished episodes' shards stay for resume.
    with executor, tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="collect", unit="ep",
                        disable=not progress) as bar, sigterm_interrupts():
        executor.run(todo, sink)
    failed = [{"split": j.split, "setting": j.setting, "seed": j.seed, "error": results[j.number]["error"]}
              for j in jobs if results[j.number]["frames"] is None]
    summary = {"format_version": DATA_FORMAT_VERSION, "wall_s": time.perf_counter() - t0, "backend": backend,
               "episodes_run": len(todo), "episodes_resumed": len(jobs) - len(todo), "splits": {}, "failed": failed}
    for split in cfg.episodes:
        rs = sorted(((j, results[j.number]["frames"]) for j in jobs
                     if j.split == split and results[j.number]["frames"] is not None),
                    key=lambda r: (cfg.settings.index(r[0].setting), r[0].seed))
        if not rs:  # no episodes asked for, or every one failed: no file
            summary["splits"][split] = {"episodes": 0, "frames": 0, "objects": []}
            continue
        objects = sorted({res["object_name"] for _, res in rs})
        arrays: dict[str, list] = {k: [] for k in ARRAY_FIELDS}
        for ep, (job, res) in enumerate(rs):
            n = len(res["target"])
            for k in ("times", "grasps", "object_poses", "camera_poses", "candidates", "candidates_mask", "target", "step"):
                arrays[k].append(res[k])
            arrays["episode"].append(np.full(n, ep, np.int32))
            arrays["setting"].append(np.full(n, cfg.settings.index(job.setting), np.int8))
            arrays["object"].append(np.full(n, objects.index(res["object_name"]), np.int16))
            arrays["seed"].append(np.full(n, job.seed, np.int64))
        arrays = {k: np.concatenate(v) for k, v in arrays.items()}
        meta = {"split": split, "settings": list(cfg.settings), "objects": objects, "config": asdict(cfg),
                "episodes": len(rs), "frames": int(len(arrays["target"]))}
        save_split(out_dir / f"{split}.npz", arrays, meta)
        summary["splits"][split] = {"episodes": len(rs), "frames": int(len(arrays["target"])), "objects": objects}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
