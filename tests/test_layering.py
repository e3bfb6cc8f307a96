"""The controller, predictor, perception and agents run without a simulator installed."""

import subprocess
import sys


def test_non_sim_packages_do_not_import_mujoco():
    code = (
        "import sys\n"
        "import dynamoma.kinematics, dynamoma.control, dynamoma.perception, dynamoma.predict, dynamoma.agents\n"
        "import dynamoma.policy.features, dynamoma.policy.actions, dynamoma.policy.model, dynamoma.policy.checkpoint\n"
        "from dynamoma.agents.rl import RLAgent\n"
        "from dynamoma.kinematics import RobotModel\n"
        "from dynamoma.control import WholeBodyController\n"
        "from dynamoma.perception import detector, fusion, matching\n"
        "from dynamoma.predict import baselines, diffusion\n"
        "from dynamoma.agents import make_agent\n"
        "WholeBodyController(RobotModel.shipped())\n"
        "make_agent('kf')\n"
        "RLAgent(policy=lambda f: [0.0] * 9)\n"
        "assert 'mujoco' not in sys.modules, 'mujoco was imported'\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
