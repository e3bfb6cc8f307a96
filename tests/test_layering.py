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


# Which dynamoma packages each package may import (DESIGN.md: cli -> train -> sim -> agents
# -> policy -> control / predict / perception -> kinematics).
_BELOW = {
    "kinematics": set(),
    "perception": {"kinematics"},
    "control": {"kinematics"},
    "predict": {"kinematics", "perception", "control"},
    "policy": {"kinematics", "perception", "control", "predict"},
    "agents": {"kinematics", "perception", "control", "predict", "policy"},
    "sim": {"kinematics", "perception", "control", "predict", "policy", "agents"},
    "train": {"kinematics", "perception", "control", "predict", "policy", "agents", "sim"},
}


def test_imports_run_one_way():
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "dynamoma"
    bad = []
    for pkg, allowed in _BELOW.items():
        for path in (root / pkg).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                    [node.module] if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 else [])
                for n in names:
                    parts = n.split(".")
                    if parts[0] == "dynamoma" and len(parts) > 1 and parts[1] != pkg and parts[1] not in allowed:
                        bad.append(f"{path.relative_to(root)} imports {n}")
    assert not bad, bad
