"""Injected faults (scenario fields, :mod:`dynamoma.sim.faults`): each episode ends without an
exception out of ``step``, every command the robot gets is finite, and the episode's
record counts the fault."""

from __future__ import annotations

import numpy as np
import pytest

from dynamoma.agents import make_agent
from dynamoma.sim.env import DommEnv
from dynamoma.sim.faults import FAULT_COUNTS, FaultySolver
from dynamoma.sim.records import scenario_digest
from dynamoma.sim.runner import run_trial
from dynamoma.sim.scenarios import PRESETS, Scenario, load_scenario, preset

WINDOW = (1.0, 2.0)  # s: inside a frontal kf episode (it closes after about 3 s)
STEPS = 150

FAULTS = {
    "frame_dropout": ({"frame_dropout": 0.3}, "frames_dropped"),
    "blackout": ({"fault_blackout": WINDOW}, "blackout_frames"),
    "empty_grasps": ({"fault_empty_grasps": WINDOW}, "empty_grasp_frames"),
    "detector_error": ({"fault_detector_error": WINDOW}, "detector_errors"),
    "solver_failure": ({"fault_solver_failure": WINDOW}, "solver_failures"),
    "object_lost": ({"fault_object_lost_at": WINDOW[0]}, "object_lost_frames"),
}


def _scenario(**fault) -> Scenario:
    return preset("frontal").replace(episode_steps=STEPS, objects=("004_sugar_box",), **fault)


def _play(env: DommEnv, controller: str = "kf", seed: int = 50_000):
    """Play one episode; the commands the world got and the step infos."""
    agent = make_agent(controller)
    obs, info = env.reset(seed=seed)
    agent.reset()
    commands, infos = [], []
    world_step = env.world.step

    def step(u, gripper, dt):
        commands.append(np.array(u, dtype=float))
        return world_step(u, gripper, dt)

    env.world.step = step
    try:
        while True:
            obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
            infos.append(info)
            if terminated or truncated:
                return info["result"], np.array(commands), infos
    finally:
        del env.world.step


@pytest.fixture(scope="module")
def baseline():
    env = DommEnv(_scenario(), grasp_source="annotations")
    result, commands, _ = _play(env)
    env.close()
    return result


def test_no_fault_counts_nothing(baseline):
    assert set(baseline.faults) == set(FAULT_COUNTS)
    assert all(v == 0 for k, v in baseline.faults.items()), baseline.faults


@pytest.mark.parametrize("name", list(FAULTS))
def test_each_fault_ends_safely_and_is_counted(name, baseline):
    fields, counter = FAULTS[name]
    env = DommEnv(_scenario(**fields), grasp_source="annotations")
    result, commands, infos = _play(env)
    env.close()
    assert np.isfinite(commands).all() and len(commands) == result.episode_steps
    assert result.outcome in ("held", "dropped", "not_lifted", "no_grip", "no_close")
    assert result.faults[counter] > 0, result.faults
    assert result.faults["nonfinite_commands"] == 0
    in_window = 50  # control steps in the 1 s window
    if name == "blackout":
        assert result.faults[counter] == in_window
    if name == "solver_failure":
        assert result.faults[counter] == in_window and result.faults["hold_commands"] >= in_window
        held = [i for i in infos if i["controller"]["status"] == FaultySolver.STATUS]
        assert len(held) == in_window and all(i["controller"]["hold"] for i in held)
        window = commands[int(WINDOW[0] / 0.02):int(WINDOW[1] / 0.02)]
        assert not window.any()  # the hold command: every velocity zero
    if name == "object_lost":
        assert not result.hold  # never seen again after 1 s: no grasp within the 3 s episode
    if name in ("blackout", "empty_grasps", "detector_error", "frame_dropout"):
        assert result.faults["hold_commands"] == baseline.faults["hold_commands"] == 0


def test_an_object_lost_for_good_is_never_seen_again():
    env = DommEnv(_scenario(fault_object_lost_at=0.5), grasp_source="annotations")
    agent = make_agent("kf")
    obs, info = env.reset(seed=50_000)
    agent.reset()
    seen_after = 0
    for _ in range(80):
        obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
        if obs["time"][0] >= 0.5:
            seen_after += int(obs["object_visible"][0]) + int(obs["candidates_mask"].any())
        if terminated or truncated:
            break
    env.close()
    assert seen_after == 0


def test_a_real_detector_exception_is_a_lost_frame_not_a_crash(monkeypatch):
    env = DommEnv(_scenario(), grasp_source="annotations")

    def broken(*args, **kwargs):
        raise FloatingPointError("degenerate point cloud")

    monkeypatch.setattr(env.sensing, "_propose", broken)
    with pytest.warns(RuntimeWarning, match="degenerate point cloud"):  # a real error is said, not hidden
        result, commands, infos = _play(env)
    env.close()
    assert result.faults["detector_errors"] > 0 and np.isfinite(commands).all()
    assert result.outcome == "no_close"  # nothing was ever seen


def test_camera_mode_detector_error_is_counted():
    env = DommEnv(_scenario(fault_detector_error=(0.0, 0.5)).replace(episode_steps=40), grasp_source="camera")
    result, commands, _ = _play(env)
    env.close()
    assert result.faults["detector_errors"] == 25 and np.isfinite(commands).all()


def test_a_non_finite_command_becomes_the_hold_command(monkeypatch):
    env = DommEnv(_scenario().replace(episode_steps=30), grasp_source="annotations")
    step = env.controller.step

    def nan_step(*args, **kwargs):
        cmd, info = step(*args, **kwargs)
        cmd.arm[:] = np.nan
        return cmd, info

    monkeypatch.setattr(env.controller, "step", nan_step)
    result, commands, infos = _play(env)
    env.close()
    assert np.isfinite(commands).all() and not commands.any()
    assert result.faults["nonfinite_commands"] == result.faults["hold_commands"] == 30
    assert all(i["controller"]["hold"] for i in infos)


def test_the_record_counts_the_faults():
    rec = run_trial(_scenario(fault_blackout=WINDOW), "reactive", 50_000, "annotations")
    assert rec["error"] is None and rec["faults"]["blackout_frames"] == 50


def test_fault_fields_are_validated_and_off_by_default(tmp_path):
    for bad, msg in [({"fault_blackout": (2.0, 1.0)}, "exceeds"), ({"fault_blackout": (-1.0, 1.0)}, "negative"),
                     ({"fault_solver_failure": (True, 1.0)}, "not booleans"), ({"fault_object_lost_at": -1.0}, "non-negative"),
                     ({"fault_empty_grasps": 1.0}, "pair")]:
        with pytest.raises(ValueError, match=msg):
            preset("frontal").replace(**bad)
    # Off by default and then left out of to_dict: the presets' digests (and so the
    # resumability of recorded runs) do not change.
    sc = preset("frontal")
    assert not any(k.startswith("fault_") for k in sc.to_dict())
    assert scenario_digest(sc.replace(fault_blackout=WINDOW).to_dict()) != scenario_digest(sc.to_dict())
    f = tmp_path / "f.toml"
    f.write_text('preset = "frontal"\nname = "frontal_blackout"\nfault_blackout = [1.0, 2.0]\n')
    loaded = load_scenario(f, check_episodes=2)
    assert loaded.fault_blackout == (1.0, 2.0) and loaded.name == "frontal_blackout"
    assert loaded.to_dict()["fault_blackout"] == [1.0, 2.0]
    f.write_text('preset = "frontal"\nfault_blakout = [1.0, 2.0]\n')
    with pytest.raises(ValueError, match="did you mean 'fault_blackout'"):
        load_scenario(f)
    assert all(p.fault_object_lost_at == 0.0 for p in PRESETS.values())
