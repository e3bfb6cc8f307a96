"""The vectorised training env and the stage runner: seeded, resumable, exact; the same
rollouts in this process, in worker processes and in Ray actors; a dead worker raises."""

import json
import os
import signal
import subprocess
import threading
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

import dynamoma
from dynamoma import cli
from dynamoma.policy.checkpoint import load_policy
from dynamoma.policy.config import PolicyConfig
from dynamoma.train.env_workers import WorkerError
from dynamoma.train.rewards import RewardConfig
from dynamoma.train.stages import StageConfig, train_stage
from dynamoma.train.vec_env import DommVecEnv, TrainEnvConfig

EASY = TrainEnvConfig(num_envs=2, workers=0, episode_steps=60, objects=("055_baseball", "017_orange"),
                      settings=("frontal", "lateral"))


def _rollout(cfg, steps=25, seed=0):
    env = DommVecEnv(cfg, PolicyConfig(), RewardConfig())
    rng = np.random.default_rng(seed)
    obs = [env.get_observations().clone()]
    rews = []
    for _ in range(steps):
        o, r, d, ex = env.step(torch.from_numpy(rng.uniform(-1, 1, (cfg.num_envs, 9)).astype(np.float32)))
        obs.append(o.clone())
        rews.append(r.clone())
    env.close()
    return obs, torch.stack(rews), env.dims


@pytest.fixture(scope="module")
def in_process():
    """The rollout of EASY stepped in this process: the reference of the worker kinds."""
    return _rollout(EASY)


def _assert_same_rollout(a, b):
    (a_obs, a_rew, dims), (b_obs, b_rew, _) = a, b
    assert torch.equal(a_rew, b_rew)
    for x, y in zip(a_obs, b_obs):
        for g in dims:
            assert torch.equal(x[g], y[g]), g


def test_same_seed_same_rollout_in_process_and_in_workers(in_process):
    assert set(in_process[2]) == {"prop", "grasp", "pred", "privileged"}
    _assert_same_rollout(in_process, _rollout(replace(EASY, workers=1)))
    c_obs, _, _ = _rollout(replace(EASY, seed=EASY.seed + 7))
    assert not torch.equal(in_process[0][1]["prop"], c_obs[1]["prop"])  # another seed, other episodes


def test_ray_actors_give_the_in_process_rollout(in_process, local_ray):
    """Two Ray actors (one slot each) on a local two-CPU Ray instance; skipped without Ray."""
    _assert_same_rollout(in_process, _rollout(replace(EASY, workers=2, workers_backend="ray")))


@pytest.mark.parametrize("backend", ["process", "ray"])
def test_a_dead_worker_raises_instead_of_hanging(backend, request):
    if backend == "ray":
        request.getfixturevalue("local_ray")  # skipped without Ray
    env = DommVecEnv(replace(EASY, workers=1, workers_backend=backend), PolicyConfig(), RewardConfig())
    try:
        (pid,) = env.worker_pids()
        assert pid != os.getpid()
        os.kill(pid, signal.SIGKILL)
        raised: list[BaseException] = []

        def step():
            try:
                env.step(torch.zeros(EASY.num_envs, 9))
            except BaseException as exc:
                raised.append(exc)

        thread = threading.Thread(target=step, daemon=True)
        thread.start()
        thread.join(timeout=60)
        assert not thread.is_alive(), "the step waited for a dead worker"
        assert len(raised) == 1 and isinstance(raised[0], WorkerError), raised
        assert "died" in str(raised[0]) and "worker 0" in str(raised[0])
    finally:
        env.close()


def test_workers_backend_is_checked(tmp_path):
    with pytest.raises(ValueError, match="workers_backend"):
        replace(EASY, workers_backend="slurm")
    with pytest.raises(ValueError, match="address"):
        replace(EASY, address="auto")  # a cluster address with process workers
    assert cli.main(["train-policy", "--stage", "teacher", "--address", "auto", "--out", str(tmp_path / "r")]) == 2
    assert not (tmp_path / "r").exists()


def _stage(iterations):
    return StageConfig(stage="teacher", iterations=iterations, steps_per_env=8, save_every=1, env=EASY,
                       policy=PolicyConfig())


def test_resume_reaches_the_uninterrupted_weights(tmp_path, monkeypatch):
    import rsl_rl

    # rsl-rl installed outside any checkout: the run still records the git state of the
    # checkout whose dynamoma code ran (where that is one), not rsl-rl's.
    monkeypatch.setattr(rsl_rl, "__file__", str(tmp_path / "site" / "rsl_rl" / "__init__.py"))
    full = train_stage(_stage(2), tmp_path / "full", progress=False)
    src = Path(dynamoma.__file__).resolve().parent
    top = subprocess.run(["git", "-C", str(src), "rev-parse", "--show-toplevel"], capture_output=True, text=True)
    if top.returncode == 0:
        assert [f.name for f in (tmp_path / "full" / "git").glob("*.diff")] == [f"{Path(top.stdout.strip()).name}.diff"]
    train_stage(_stage(1), tmp_path / "cut", progress=False)
    # Continued in a worker process: where the slots step may change on a resume.
    resumed = train_stage(replace(_stage(2), env=replace(EASY, workers=1)), tmp_path / "cut", resume=True,
                          progress=False)
    assert full["iterations"] == resumed["iterations"] == 2
    a = load_policy(tmp_path / "full" / "policy.pt").model.state_dict()
    b = load_policy(tmp_path / "cut" / "policy.pt").model.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    curve = json.loads((tmp_path / "full" / "curve.json").read_text())
    assert [c["iteration"] for c in curve] == [1, 2] and (tmp_path / "full" / "curve.png").is_file()
    with pytest.raises(FileExistsError):
        train_stage(_stage(2), tmp_path / "full", progress=False)
    with pytest.raises(ValueError, match="steps_per_env"):
        train_stage(replace(_stage(3), steps_per_env=4), tmp_path / "full", resume=True, progress=False)
    with pytest.raises(ValueError, match="learner_threads"):  # the update would round differently
        train_stage(replace(_stage(3), learner_threads=1), tmp_path / "full", resume=True, progress=False)
    # A run from before learner_threads existed updated on one thread.
    saved = json.loads((tmp_path / "full" / "config.json").read_text())
    del saved["learner_threads"]
    (tmp_path / "full" / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ValueError, match="learner_threads"):
        train_stage(_stage(3), tmp_path / "full", resume=True, progress=False)
    assert train_stage(replace(_stage(3), learner_threads=1), tmp_path / "full", resume=True,
                       progress=False)["iterations"] == 3


def test_the_update_runs_on_the_learner_threads_and_the_rollouts_on_one():
    from dynamoma.train.stages import _on_threads

    seen = []

    def update(fail=False):
        seen.append(torch.get_num_threads())
        if fail:
            raise RuntimeError("nan in the loss")

    torch.set_num_threads(1)
    _on_threads(update, 2)()
    with pytest.raises(RuntimeError):
        _on_threads(update, 3)(fail=True)
    assert seen == [2, 3] and torch.get_num_threads() == 1
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="learner_threads"):
            replace(_stage(1), learner_threads=bad)


def test_student_and_finetune_follow_the_teacher(tmp_path):
    teacher = tmp_path / "teacher"
    train_stage(_stage(1), teacher, progress=False)
    with pytest.raises(ValueError, match="policy needs feature groups.*privileged"):  # not deployable
        load_policy(teacher / "policy.pt")({"prop": np.zeros(26, np.float32), "grasp": np.zeros(176, np.float32),
                                            "pred": np.zeros(92, np.float32)})
    student = tmp_path / "student"
    s = train_stage(replace(_stage(1), stage="student", init=str(teacher)), student, progress=False)
    pol = load_policy(student / "policy.pt")
    assert s["iterations"] == 1 and pol.groups == ["prop", "grasp", "pred"] and pol.meta["stage"] == "student"
    fine = tmp_path / "finetune"
    train_stage(replace(_stage(1), stage="finetune", init=str(student)), fine, progress=False)
    a = pol.model.state_dict()
    b = load_policy(fine / "policy.pt").model.state_dict()
    assert a.keys() == b.keys() and any(not torch.equal(a[k], b[k]) for k in a)  # started from it, then moved
    with pytest.raises(ValueError, match="not a student"):
        train_stage(replace(_stage(1), stage="finetune", init=str(teacher)), tmp_path / "bad", progress=False)
    with pytest.raises(ValueError, match="needs init"):
        replace(_stage(1), stage="student")
    with pytest.raises(ValueError, match="mini-batches"):  # an empty PPO batch would fail inside rsl-rl
        replace(_stage(1), steps_per_env=1, env=replace(EASY, num_envs=1))


def test_stage_curves_plot_one_after_the_other(tmp_path):
    from dynamoma.train.stages import plot_stages

    runs = []
    for stage, held in (("teacher", [0.5, 0.6]), ("student", [0.55])):
        d = tmp_path / stage
        d.mkdir()
        (d / "config.json").write_text(json.dumps({"stage": stage}))
        (d / "curve.json").write_text(json.dumps(
            [{"iteration": i + 1, "env_steps": 100 * (i + 1), "hold_rate": h, "episodes": 20} for i, h in enumerate(held)]))
        runs.append(d)
    out = plot_stages(runs, tmp_path / "stages.png")
    assert out.is_file() and out.stat().st_size > 1000


def test_bench_train_env_reports_the_vector_envs_throughput(tmp_path, capsys):
    out = tmp_path / "tput.json"
    assert cli.main(["bench-train-env", "--num-envs", "2", "--workers", "0", "--steps", "3", "--warmup", "1",
                     "--json", str(out)]) == 0
    assert "env steps/s in all" in capsys.readouterr().out
    saved = json.loads(out.read_text())
    r = saved["result"]
    assert (r["num_envs"], r["workers"], r["steps"]) == (2, 0, 3)
    assert np.isfinite(r["env_steps_per_s"]) and r["env_steps_per_s"] > 0
    assert r["env_steps_per_s"] == pytest.approx(2 * r["env_steps_per_s_per_slot"])
    assert r["startup_s"] > 0
    assert saved["env"]["scenario"]["detector_period"] == 2  # the training simplifications by default
    assert cli.main(["bench-train-env", "--num-envs", "1", "--workers", "0", "--steps", "0"]) == 2
    assert "steps >= 1" in capsys.readouterr().err


def test_slots_build_their_worlds_up_front():
    # A world built inside a vector step would stall every worker: each slot has the
    # worlds and matchers of its whole share of the objects before the first step.
    from dynamoma.train.vec_env import EnvSlots

    cfg = replace(EASY, objects=("055_baseball", "017_orange", "077_rubiks_cube"))
    slots = EnvSlots(cfg, PolicyConfig(), RewardConfig(), [0, 1])
    for slot in slots.slots:
        env = next(iter(slot["envs"].values()))
        assert set(env._worlds) == set(slot["objects"]) == set(env._matchers)
        assert all(e._worlds is env._worlds for e in slot["envs"].values())


def test_a_slot_whose_physics_diverges_starts_its_next_episode():
    # MuJoCo resets a diverged simulation by itself; the slot must not train on the
    # teleported rest of the episode, nor stop the run: the episode ends as a time-out.
    from dynamoma.sim.world import SimulationUnstable
    from dynamoma.train.vec_env import EnvSlots

    slots = EnvSlots(EASY, PolicyConfig(), RewardConfig(), [0, 1])
    slot = slots.slots[1]
    env = slot["env"]

    def diverge(action):
        raise SimulationUnstable("the physics diverged")

    env.step = diverge  # this episode's env only: the next episode may be another setting's
    obs, rew, dones, timeouts, extra = slots.step(np.zeros((2, 9)))
    assert dones.tolist() == [False, True] and timeouts.tolist() == [False, True] and rew[1] == 0.0
    assert extra["outcomes"] == ["unstable"] and slots.counters() == {0: 0, 1: 1}
    del env.step
    assert all(np.isfinite(v).all() for v in obs.values())
    slots.step(np.zeros((2, 9)))
