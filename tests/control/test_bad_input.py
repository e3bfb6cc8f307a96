"""Bad input raises clear ValueErrors before the solver runs; solver failures never raise."""

import numpy as np
import pytest

from dynamoma.control import ControllerConfig, TcpTaskConfig, Targets, WholeBodyController
from dynamoma.control.limits import LinearInequality
from dynamoma.control.solvers import make_solver

DT = 0.02


@pytest.fixture
def ctrl(robot):
    return WholeBodyController(robot)


@pytest.fixture
def tcp(robot):
    return robot.pose(robot.frames.tcp, robot.ready())


class CountingSolver:
    def __init__(self, inner):
        self.inner, self.calls, self.name = inner, 0, inner.name

    def solve(self, *a, **k):
        self.calls += 1
        return self.inner.solve(*a, **k)

    def reset(self):
        self.inner.reset()


def _nan(a, idx):
    a = np.array(a, dtype=float)
    a[idx] = np.nan
    return a


@pytest.mark.parametrize(
    "field, make, match",
    [
        ("tcp", lambda T: _nan(T, (0, 3)), "NaN or inf"),
        ("tcp", lambda T: np.where(np.eye(4, dtype=bool), np.inf, T), "NaN or inf"),
        ("tcp", lambda T: T[:3, :3], "4x4"),
        ("tcp", lambda T: np.diag([2.0, 1.0, 1.0, 1.0]), "rotation"),
        ("tcp", lambda T: np.diag([-1.0, 1.0, 1.0, 1.0]), "rotation"),
        ("gaze_point", lambda T: [np.nan, 0.0, 1.0], "NaN or inf"),
        ("gaze_point", lambda T: [0.0, 1.0], r"shape \(3,\)"),
        ("base_command", lambda T: [0.1, np.inf], "NaN or inf"),
        ("base_command", lambda T: [0.1, 0.2, 0.3], r"shape \(2,\)"),
        ("posture", lambda T: np.zeros(5), r"shape \(6,\)"),
        ("tcp_twist", lambda T: np.zeros(6), "without a tcp target"),
    ],
)
def test_bad_targets_raise_before_solving(robot, ctrl, tcp, field, make, match):
    counting = ctrl.solver = CountingSolver(ctrl.solver)
    with pytest.raises(ValueError, match=match):
        ctrl.step(robot.ready(), Targets(**{field: make(tcp)}), DT)
    assert counting.calls == 0
    # The controller is still usable afterwards.
    cmd, info = ctrl.step(robot.ready(), Targets(tcp=tcp), DT)
    assert info.ok and counting.calls == 1


def test_bad_configuration_and_dt_raise(robot, ctrl, tcp):
    with pytest.raises(ValueError, match="shape"):
        ctrl.step(np.zeros(robot.nq - 1), Targets(tcp=tcp))
    with pytest.raises(ValueError, match="NaN"):
        ctrl.step(_nan(robot.ready(), 4), Targets(tcp=tcp))
    for dt in (0.0, -0.02, np.nan, "0.02"):
        with pytest.raises(ValueError, match="dt"):
            ctrl.step(robot.ready(), Targets(tcp=tcp), dt)


def test_unknown_names_raise_with_suggestions(robot, ctrl, tcp):
    with pytest.raises(ValueError, match="unknown task 'tcpp'.*'tcp'"):
        ctrl.task("tcpp")
    with pytest.raises(ValueError, match="unknown task"):
        ctrl.set_weight("elbow", 1.0)
    with pytest.raises(ValueError, match="unknown target 'gaze'.*gaze_point"):
        ctrl.step(robot.ready(), {"tcp": tcp, "gaze": [1.0, 0.0, 0.5]})
    with pytest.raises(ValueError, match="unknown controller config section 'tcpp'"):
        ControllerConfig.from_dict({"tcpp": {}})
    with pytest.raises(ValueError, match="unknown field of section 'tcp' 'gian'.*'gain'"):
        ControllerConfig.from_dict({"tcp": {"gian": 0.5}})
    with pytest.raises(ValueError, match="unknown or uninstalled QP solver 'quadprogg'"):
        WholeBodyController(robot, ControllerConfig.from_dict({"solver": {"name": "quadprogg"}}))
    with pytest.raises(ValueError, match="no limit called"):
        ctrl.remove_limit("joint_torque")
    with pytest.raises(ValueError, match="unknown frame"):
        WholeBodyController(robot, ControllerConfig.from_dict({"tcp": {"frame": "tcpp"}}))


def test_negative_or_invalid_weights_and_gains_raise(ctrl):
    with pytest.raises(ValueError, match="position_weight"):
        TcpTaskConfig(position_weight=-1.0)
    with pytest.raises(ValueError, match="weight"):
        ControllerConfig.from_dict({"gaze": {"weight": -0.1}})
    with pytest.raises(ValueError, match="gain"):
        ControllerConfig.from_dict({"posture": {"gain": 1.5}})
    with pytest.raises(ValueError, match="weight"):
        ControllerConfig.from_dict({"base_command": {"weight": float("nan")}})
    with pytest.raises(ValueError, match="dt"):
        ControllerConfig(dt=0.0)
    with pytest.raises(ValueError, match="weight"):
        ctrl.set_weight("gaze", -1.0)
    with pytest.raises(ValueError, match="weight"):
        ctrl.set_weight("posture", np.ones(3))  # wrong number of components
    with pytest.raises(ValueError, match="orientation_weight"):
        ctrl.set_weight("tcp", (1.0, -0.5))
    with pytest.raises(ValueError, match="d_far > d_near"):
        ControllerConfig.from_dict({"regularization": {"d_near": 1.0, "d_far": 0.5}})


def test_inconsistent_dimensions_raise(robot, ctrl):
    with pytest.raises(ValueError, match="posture nominal has 5 joints"):
        WholeBodyController(robot, ControllerConfig.from_dict({"posture": {"nominal": [0.0] * 5}}))
    with pytest.raises(ValueError, match="columns"):
        ctrl.add_limit(LinearInequality(np.ones((1, 3)), [1.0]))
    with pytest.raises(ValueError, match="do not match"):
        LinearInequality(np.ones((2, robot.nu)), [1.0])
    with pytest.raises(ValueError, match="ControllerConfig"):
        WholeBodyController(robot, {"tcp": {}})


@pytest.mark.parametrize("solver", ["proxqp", "osqp", "qpsolvers:proxqp"])
def test_infeasible_constraints_give_a_failure_status_and_the_hold_command(robot, tcp, solver):
    ctrl = WholeBodyController(robot, ControllerConfig.from_dict({"solver": {"name": solver}}))
    target = tcp.copy()
    target[0, 3] += 1.0
    q = robot.ready()
    cmd, info = ctrl.step(q, Targets(tcp=target), DT)
    assert info.ok and cmd.v > 0.1  # drives forward
    # v >= 0.5 and v <= 0.2: no command satisfies both.
    G = np.zeros((2, robot.nu))
    G[0, 0], G[1, 0] = -1.0, 1.0
    ctrl.add_limit(LinearInequality(G, [-0.5, 0.2], name="contradiction"))
    cmd, info = ctrl.step(q, Targets(tcp=target), DT)
    assert not info.ok and info.status != "solved"
    assert cmd.hold and not cmd.u.any() and not cmd.wheel_speeds.any()
    # It recovers once the contradiction is removed.
    ctrl.remove_limit("contradiction")
    cmd, info = ctrl.step(q, Targets(tcp=target), DT)
    assert info.ok and not cmd.hold and cmd.v > 0.1


def test_a_solver_exception_is_a_status_not_an_exception(robot, ctrl, tcp):
    def boom(*a, **k):
        raise RuntimeError("solver blew up")

    ctrl.solver._solve = boom
    cmd, info = ctrl.step(robot.ready(), Targets(tcp=tcp), DT)
    assert info.status.startswith("error: RuntimeError: solver blew up")
    assert cmd.hold and not cmd.u.any()


def test_make_solver_lists_what_is_installed():
    with pytest.raises(ValueError, match="available: .*proxqp"):
        make_solver("nope")
