"""A short training run raises the success rate above the untrained policy's.

The case is one only a residual can fix: an object standing still 1.0-1.2 m ahead, seen
through a camera whose position is miscalibrated by 2 cm (``camera_position_bias``). The
untrained policy (zero residual: its last layer starts at zero) is the ``kf`` base agent,
whose grasps then miss; a constant 2 cm residual along the base's y axis holds 8 of the
10 evaluation episodes (measured on seeds 400000..400009 while writing this test).

What trains here is the DAgger stage (rsl-rl's ``Distillation``), 16 iterations: the
teacher is a scripted one, the teacher network's weights set to output that constant
residual, and the student learns it from its own rollouts through the whole pipeline
(vector env, runner, export, agent). PPO does not learn this case within a minute (see
``docs/policy.md``, "The short-training test"), so the RL stages are not what this checks.
"""

from dataclasses import replace

import numpy as np
import torch

from dynamoma.agents.rl import RLAgent
from dynamoma.policy.checkpoint import load_policy
from dynamoma.sim.env import DommEnv
from dynamoma.sim.scenarios import TRAINING_SIMPLIFICATIONS, preset
from dynamoma.train.stages import StageConfig, train_stage
from dynamoma.train.vec_env import TrainEnvConfig

OBJECTS = ("055_baseball", "017_orange")
CASE = dict(speed=(0.0, 0.0), start_distance=(1.0, 1.2), height=(0.55, 0.65), wander_lateral=0.0,
            wander_vertical=0.0, rotation_rate_deg=0.0, camera_position_bias=(0.02, 0.0, 0.0),
            **TRAINING_SIMPLIFICATIONS)
EVAL_SEEDS = range(400_000, 400_010)  # training episodes start at 410_000
CORRECTION = np.array([0, 0, 0, 0.4, 0, 0, 0, 0, 0])  # +2 cm along the base's y axis (0.4 x 5 cm)


def _held(policy) -> int:
    env = DommEnv(replace(preset("frontal"), objects=OBJECTS, episode_steps=150, **CASE), grasp_source="annotations")
    agent = RLAgent(policy=policy)
    held = 0
    for seed in EVAL_SEEDS:
        obs, _ = env.reset(seed=seed)
        agent.reset()
        while True:
            obs, _, terminated, truncated, info = env.step(agent.act(obs))
            if terminated or truncated:
                break
        held += info["result"].outcome == "held"
    env.close()
    return held


def _script_teacher(run, action: np.ndarray) -> None:
    """Make the teacher run's actor output ``action`` whatever it observes."""
    path = run / "state.pt"
    state = torch.load(path, weights_only=False)
    weights = state["runner"]["actor_state_dict"]
    last = max({k.rsplit(".", 1)[0] for k in weights if k.startswith("mlp.")}, key=lambda k: int(k.split(".")[1]))
    weights[last + ".weight"].zero_()
    weights[last + ".bias"].copy_(torch.as_tensor(action, dtype=weights[last + ".bias"].dtype))
    torch.save(state, path)


def test_a_short_student_run_learns_the_correction_and_holds_more(tmp_path):
    env = TrainEnvConfig(num_envs=4, workers=0, settings=("frontal",), objects=OBJECTS, episode_steps=150,
                         seed=410_000, scenario=CASE)
    train_stage(StageConfig(stage="teacher", iterations=1, steps_per_env=4, env=replace(env, num_envs=1)),
                tmp_path / "teacher", progress=False)
    _script_teacher(tmp_path / "teacher", CORRECTION)
    summary = train_stage(StageConfig(stage="student", iterations=16, steps_per_env=32, save_every=16,
                                      init=str(tmp_path / "teacher"), env=env), tmp_path / "student", progress=False)
    assert summary["env_steps"] == 16 * 32 * 4

    untrained = _held(lambda features: np.zeros(9))
    trained = _held(load_policy(tmp_path / "student" / "policy.pt"))
    # Measured: untrained 0 of 10; the student 7 of 10 (and 3-7 of 10 after 10 iterations
    # over four other training seeds; the scripted teacher itself 8 of 10).
    assert untrained <= 2 and trained >= untrained + 3, (untrained, trained)
