"""Whole-body control: differential-IK QP over the diff-drive base and the arm.

Public API (imported on first use, so ``import dynamoma.control`` stays light)::

    from dynamoma.control import WholeBodyController, ControllerConfig, Targets
    ctrl = WholeBodyController(robot, ControllerConfig())
    command, info = ctrl.step(q, Targets(tcp=T_target), dt=0.02)

See ``docs/control.md`` for the formulation. Nothing here imports a simulator.
"""

from __future__ import annotations

import importlib

__all__ = [
    "WholeBodyController",
    "Targets",
    "Command",
    "StepInfo",
    "ControllerConfig",
    "TcpTaskConfig",
    "GazeTaskConfig",
    "BaseCommandConfig",
    "PostureConfig",
    "RegularizationConfig",
    "LimitsConfig",
    "FloorConfig",
    "ClearanceConfig",
    "SelfClearance",
    "SmoothingConfig",
    "SolverConfig",
    "KinematicState",
    "Task",
    "TcpPoseTask",
    "GazeTask",
    "BaseCommandTask",
    "PostureTask",
    "TargetSmoother",
    "available_solvers",
]

_WHERE = {
    "WholeBodyController": "controller",
    "Targets": "controller",
    "Command": "controller",
    "StepInfo": "controller",
    "ControllerConfig": "config",
    "TcpTaskConfig": "config",
    "GazeTaskConfig": "config",
    "BaseCommandConfig": "config",
    "PostureConfig": "config",
    "RegularizationConfig": "config",
    "LimitsConfig": "config",
    "FloorConfig": "config",
    "ClearanceConfig": "config",
    "SelfClearance": "clearance",
    "SmoothingConfig": "config",
    "SolverConfig": "config",
    "KinematicState": "state",
    "Task": "tasks",
    "TcpPoseTask": "tasks",
    "GazeTask": "tasks",
    "BaseCommandTask": "tasks",
    "PostureTask": "tasks",
    "TargetSmoother": "smoothing",
    "available_solvers": "solvers",
}


def __getattr__(name: str):
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'dynamoma.control' has no attribute {name!r}")
    return getattr(importlib.import_module(f"dynamoma.control.{mod}"), name)


def __dir__() -> list[str]:
    return sorted(__all__)
