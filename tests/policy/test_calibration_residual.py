"""A residual that corrects a miscalibrated camera gets its grasp: the close rule judges
the tcp against the target and grasp the policy moved, not the biased ones."""

from dataclasses import replace

import numpy as np

from dynamoma.agents.rl import RLAgent
from dynamoma.policy.features import base_frame
from dynamoma.sim.env import DommEnv
from dynamoma.sim.scenarios import TRAINING_SIMPLIFICATIONS, preset

BIAS = np.array([0.0, 0.03, 0.0])  # m, camera frame: past what the base agent survives (see below)
STATIC = dict(speed=(0.0, 0.0), start_distance=(1.15, 1.25), height=(0.55, 0.65), wander_lateral=0.0,
              wander_vertical=0.0, rotation_rate_deg=0.0, objects=("055_baseball", "017_orange"), episode_steps=150,
              **TRAINING_SIMPLIFICATIONS)


def _outcomes(bias, scale, seeds=range(9000, 9008)):
    env = DommEnv(replace(preset("frontal"), camera_position_bias=tuple(bias), **STATIC), grasp_source="annotations")
    agent = RLAgent(policy=lambda f: np.zeros(9))

    def correcting(features):
        """Move the tcp target by -scale x the bias (a policy that knows the calibration)."""
        a, obs = np.zeros(9), agent._obs
        R_wb = base_frame(obs["q"])[:3, :3]
        a[2:5] = -scale * R_wb.T @ (obs["camera_pose"][:3, :3] @ BIAS) / agent.decoder.config.max_position
        return a

    agent.policy = correcting
    out = []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        agent.reset()
        while True:
            obs, _, te, tr, info = env.step(agent.act(obs))
            if te or tr:
                break
        out.append(info["result"].outcome)
    env.close()
    return out


def test_a_residual_that_corrects_the_camera_bias_closes_and_holds():
    # Seeds 9000..9007 of this static case: 6 of 8 held without a bias.
    assert _outcomes(BIAS, 0.0).count("held") <= 2  # 3 cm off: the base agent's grips slip
    corrected = _outcomes(BIAS, 1.0)
    # The whole correction takes the tcp 3 cm from the base agent's (biased) target: a rule
    # judging it against that target would never close (0 of 8 before the rule was revised).
    assert corrected.count("held") >= 5, corrected
