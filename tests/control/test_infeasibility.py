"""The QPs that were reported ``primal_infeasible`` (issue 14) are solved at every step, and a
solver failure followed by its reset gives the same numbers in every run.

``data/qp_replay_lateral_5004.npz`` holds the 27 QPs (H, g, box, wheel rows) that the
controller built in steps 430-456 of the DOMM ``lateral`` episode with seed 5004,
``obs_position_noise = 0.015``, ``obs_rotation_noise_deg = 3``, annotation grasp source
and the ``reactive`` agent (recorded with the simulator of commit f0b6f43). Every one of
them is feasible (``u = 0`` satisfies all rows); a warm-started ProxQP, started at step
430, declared the last-but-one ``primal_infeasible`` (a false certificate after a change
of active set) and the step fell back to the hold command.
"""

from pathlib import Path

import numpy as np
import pytest

from dynamoma.control import ControllerConfig, Targets, WholeBodyController
from dynamoma.control.solvers import available_solvers, make_solver

DATA = Path(__file__).parent / "data" / "qp_replay_lateral_5004.npz"
SETTINGS = dict(eps_abs=1e-9, eps_rel=0.0, max_iter=1000, warm_start=True)  # SolverConfig's defaults
DT = 0.02


def _replay(name):
    d = np.load(DATA)
    solver = make_solver(name, **SETTINGS)
    out = []
    for k in range(len(d["H"])):
        res = solver.solve(d["H"][k], d["g"][k], d["lb"][k], d["ub"][k], d["G"], d["h"][k])
        out.append(res)
    return d, out


@pytest.mark.parametrize("name", ["daqp", "proxqp"])
def test_the_replayed_infeasible_case_is_solved_at_every_step(name):
    if name not in available_solvers():
        pytest.skip(f"{name} not installed")
    d, results = _replay(name)
    failing = int(d["failing_step"]) - int(d["first_step"])
    for k, res in enumerate(results):
        assert res.ok, (k, res.status)
        x = res.x
        assert np.all(x >= d["lb"][k] - 1e-8) and np.all(x <= d["ub"][k] + 1e-8)
        assert np.all(d["G"] @ x <= d["h"][k] + 1e-8)
    if name == "proxqp":
        # The case is still a hard one: the warm-started solve fails and the cold retry
        # on the same object solves it.
        assert results[failing].retried
        assert not any(r.retried for i, r in enumerate(results) if i != failing)
    else:
        assert not any(r.retried for r in results)


def test_the_replay_is_bit_identical_across_runs():
    name = "daqp" if "daqp" in available_solvers() else "proxqp"
    runs = [np.array([r.x for r in _replay(name)[1]]) for _ in range(3)]
    assert np.array_equal(runs[0], runs[1]) and np.array_equal(runs[0], runs[2])


def _noisy_episode(robot, cfg, seed=3, steps=120, fail_at=40):
    """A kinematic loop towards a noisy moving target; the back-end raises at step
    ``fail_at`` (a failure: hold command, and the solver forgets its warm start)."""
    rng = np.random.default_rng(seed)
    ctrl = WholeBodyController(robot, cfg)
    q = robot.ready()
    T0 = robot.pose(robot.frames.tcp, q)
    us, statuses = [], []
    inner = ctrl.solver._solve

    def boom(*a, **k):
        raise RuntimeError("injected failure")

    for k in range(steps):
        T = T0.copy()
        T[:3, 3] += [0.6 + 0.004 * k, 0.3 * np.sin(0.05 * k), 0.0]
        T[:3, 3] += rng.normal(0.0, 0.015, 3)
        ctrl.solver._solve = boom if k == fail_at else inner
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        us.append(cmd.u)
        statuses.append(info.status)
        q = robot.integrate(q, cmd.u, DT)
    return np.array(us), statuses


def test_a_failure_and_the_solver_reset_are_deterministic(robot):
    """Same input, same bits, through a failure and the solver's reset (the default
    back-end; ProxQP is deterministic only up to its last bits after a reset)."""
    cfg = ControllerConfig()
    runs = [_noisy_episode(robot, cfg) for _ in range(3)]
    us, statuses = runs[0]
    assert statuses[40].startswith("error") and not us[40].any()  # the hold command
    assert all(s == "solved" for i, s in enumerate(statuses) if i != 40)
    for other, st in runs[1:]:
        assert st == statuses
        assert np.array_equal(other, us)


def test_floor_rows_give_way_to_the_acceleration_limit_in_the_documented_order(robot, assert_accelerations_hold):
    """A target that jumps below the floor while the acceleration limit holds the arm
    back: where the two conflict, the floor rows are made soft (``relaxed``), the
    acceleration limit holds, and the step is solved."""
    cfg = ControllerConfig.from_dict({"limits": {"arm_acceleration": 4.0, "base_acceleration": (1.0, 2.0)}})
    ctrl = WholeBodyController(robot, cfg)
    q = robot.ready()
    R = robot.pose(robot.frames.tcp, q)[:3, :3]
    far = np.eye(4)
    far[:3, :3], far[:3, 3] = R, [10.0, 4.0, 0.6]
    low = np.eye(4)
    low[:3, :3], low[:3, 3] = R, [-1.0, 0.3, -0.5]
    a = np.array([1.0, 2.0] + [4.0] * robot.n_arm)
    prev, relaxed = np.zeros(robot.nu), set()
    for k in range(300):
        cmd, info = ctrl.step(q, Targets(tcp=far if (k // 60) % 2 == 0 else low), DT)
        assert info.ok, (k, info.status)
        relaxed.update(info.relaxed)
        assert_accelerations_hold(cmd.u, prev, a, DT, info, k)
        prev = cmd.u
        q = robot.integrate(q, cmd.u, DT)
    assert relaxed <= {"floor"}
