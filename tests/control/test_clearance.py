"""Self-clearance rows keep the wrist camera off the forearm; the robot's description
declares the shapes, and bad declarations are refused with the file named."""

import numpy as np
import pytest

from dynamoma.control import ControllerConfig, SelfClearance, Targets, WholeBodyController
from dynamoma.control.state import KinematicState
from dynamoma.kinematics import RobotModel
from dynamoma.kinematics.robot import SHIPPED_ROBOT, SelfClearanceModel

DT = 0.02


def _camera_into_forearm_target(robot):
    """The tcp pose of a configuration whose camera is inside the forearm (wrist_2 beyond
    pi/2), reached from the ready posture by turning the wrist."""
    q = robot.ready()
    q[robot.arm_slice] = [0.0, -1.2, 1.6, -0.4, 2.4, -1.5708]
    return q, robot.pose(robot.frames.tcp, q)


def _run(robot, config, steps=250):
    ctrl = WholeBodyController(robot, config)
    q_bad, T = _camera_into_forearm_target(robot)
    lim = SelfClearance(robot)
    q, worst = robot.ready(), np.inf
    for _ in range(steps):
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        assert info.ok, info.status
        q = robot.integrate(q, cmd.u, DT)
        worst = min(worst, float(lim.clearances(KinematicState(robot, q)).min()))
    return q, worst, info, lim.clearances(KinematicState(robot, q_bad)).min()


def test_the_shipped_robot_declares_the_camera_and_the_forearm(robot):
    assert robot.clearance.spheres and robot.clearance.capsules
    assert any(isinstance(lim, SelfClearance) for lim in WholeBodyController(robot).limits)
    assert not any(isinstance(lim, SelfClearance)
                   for lim in WholeBodyController(robot, ControllerConfig(clearance=None)).limits)
    # The ready posture is clear (just); u = 0 satisfies the rows wherever the robot is.
    lim = SelfClearance(robot)
    assert lim.clearances(KinematicState(robot, robot.ready())).min() > 0.0
    q_bad, _ = _camera_into_forearm_target(robot)
    G, h = lim.inequalities(KinematicState(robot, q_bad), DT, np.zeros(robot.nu))
    assert np.isfinite(h).any() and (G @ np.zeros(robot.nu) <= h).all()


def test_a_target_that_needs_the_camera_in_the_forearm_stops_at_the_forearm(robot):
    q, worst, info, target_clearance = _run(robot, ControllerConfig())
    assert target_clearance < -0.03  # the target really asks for the collision
    assert worst >= -2e-3, worst  # first-order rows, gain 0.5: at the shapes' contact to mm
    assert any(a.startswith("clearance:") for a in info.active_limits), info.active_limits
    # Without the rows the same target is tracked into the forearm.
    _, worst_off, _, _ = _run(robot, ControllerConfig(clearance=None))
    assert worst_off < -0.03, worst_off


def test_bad_clearance_declarations_are_refused(tmp_path):
    with pytest.raises(ValueError, match="radius"):
        SelfClearanceModel(spheres=(("camera_optical",),))
    with pytest.raises(ValueError, match="finite"):
        SelfClearanceModel(spheres=(("camera_optical", -0.1),))
    with pytest.raises(ValueError, match="three half sizes"):
        SelfClearanceModel(boxes=(("base_link", [0.1, 0.1]),))
    with pytest.raises(ValueError, match="unique"):
        SelfClearanceModel(spheres=(("tool0", 0.05), ("tool0", 0.06)))
    with pytest.raises(ValueError, match="no capsule or box 'nothing'"):
        SelfClearanceModel(spheres=(("tool0", 0.05),), capsules=(("forearm_link", "wrist_1_link", 0.06),),
                           pairs=(("tool0", "nothing"),))
    text = SHIPPED_ROBOT.read_text().replace('urdf = "mobile_ur5.urdf"', f'urdf = "{SHIPPED_ROBOT.parent / "mobile_ur5.urdf"}"')
    bad = tmp_path / "robot.toml"
    sphere = '["camera_optical", 0.05, "camera"]'
    assert sphere in text
    bad.write_text(text.replace(sphere, '["no_such_link", 0.05, "camera"]'))
    with pytest.raises(ValueError, match="no_such_link"):
        RobotModel.from_config(bad)
    bad.write_text(text.replace(sphere, '["camera_optical", "big", "camera"]'))
    with pytest.raises(ValueError, match=str(bad.name)):
        RobotModel.from_config(bad)
    point = 'deck_centre = ["base_link", 0.0, 0.0, 0.23]'
    assert point in text
    bad.write_text(text.replace(point, 'deck_centre = ["no_such_parent", 0.0, 0.0, 0.23]'))
    with pytest.raises(ValueError, match="no_such_parent"):
        RobotModel.from_config(bad)
    bad.write_text(text.replace(point, 'deck_centre = ["base_link", 0.0, 0.23]'))
    with pytest.raises(ValueError, match="x, y, z"):
        RobotModel.from_config(bad)
    # A capsule that a joint moves without moving the sphere is refused (the rows use the
    # sphere's Jacobian alone).
    r = RobotModel.from_config(SHIPPED_ROBOT)
    wrong = SelfClearanceModel(spheres=(("forearm_link", 0.05),), capsules=(("camera_optical", "tcp", 0.03),))
    r.clearance = wrong
    with pytest.raises(ValueError, match="upstream"):
        SelfClearance(r)
    # A robot that declares nothing gets no rows, and the limit refuses to be built for it.
    plain = tmp_path / "plain.toml"
    plain.write_text(text.split("[clearance]")[0])
    r = RobotModel.from_config(plain)
    assert not any(isinstance(lim, SelfClearance) for lim in WholeBodyController(r).limits)
    with pytest.raises(ValueError, match="at least one sphere"):
        SelfClearance(r)


def test_a_half_declared_clearance_model_is_refused_by_the_controller(robot):
    # Spheres without capsules or boxes (or the reverse) would give no rows at all: the
    # controller says so instead of running without them.
    for model, lacking in ((SelfClearanceModel(spheres=(("tool0", 0.05),)), "capsules"),
                           (SelfClearanceModel(capsules=(("forearm_link", "wrist_1_link", 0.06),)), "spheres")):
        r = RobotModel.from_config(SHIPPED_ROBOT)
        r.clearance = model
        with pytest.raises(ValueError, match=f"but no {lacking}"):
            WholeBodyController(r)
        with pytest.raises(ValueError, match="at least one sphere"):
            SelfClearance(r)
        # With the rows switched off, the controller is built (and has none).
        ctrl = WholeBodyController(r, ControllerConfig(clearance=None))
        assert not any(isinstance(lim, SelfClearance) for lim in ctrl.limits)


def test_clearance_parameters_are_refused_with_the_bad_value_named(robot):
    from dynamoma.control.config import ClearanceConfig

    for kwargs, value in (({"gain": 0.0}, "0.0"), ({"gain": 1.5}, "1.5"), ({"margin": -0.01}, "-0.01"),
                          ({"activation": float("nan")}, "nan")):
        name = next(iter(kwargs))
        with pytest.raises(ValueError, match=rf"ClearanceConfig\.{name} .*{value}"):
            ClearanceConfig(**kwargs)
        with pytest.raises(ValueError, match=rf"SelfClearance {name} .*{value}"):
            SelfClearance(robot, **kwargs)


def test_the_rows_are_the_exact_rate_of_the_clearance(robot):
    # Only the sphere's Jacobian is used (module docstring): every row (capsules and the
    # deck's box) must still be the derivative of its clearance, for any command, anywhere.
    rng = np.random.default_rng(0)
    lim, everywhere = SelfClearance(robot), SelfClearance(robot, activation=10.0)
    worst = 0.0
    for _ in range(100):
        q = robot.ready()
        q[:3] = rng.uniform(-1.0, 1.0, 3)
        q[robot.arm_slice] += rng.uniform(-0.8, 0.8, robot.n_arm)
        G, _ = everywhere.inequalities(KinematicState(robot, q), DT, np.zeros(robot.nu))
        u, eps = rng.normal(size=robot.nu), 1e-6
        d0 = lim.clearances(KinematicState(robot, q))
        d1 = lim.clearances(KinematicState(robot, robot.integrate(q, u, eps)))
        ok = np.isfinite(everywhere.inequalities(KinematicState(robot, q), DT, np.zeros(robot.nu))[1])
        worst = max(worst, float(np.abs(((d1 - d0) / eps + G @ u)[ok]).max()))
    assert worst < 1e-5, worst  # measured 5e-8 (finite differences)


def test_far_pairs_left_out_by_the_motion_bound_give_the_rows_of_a_full_pass(robot):
    # Between full passes only the pairs near at the last one are evaluated; the bound on
    # how far the arm's motion can change a clearance must hold, and the rows must be
    # those of a full pass at every step.
    rng = np.random.default_rng(3)
    lim, fresh = SelfClearance(robot), SelfClearance(robot)
    q, skipped = robot.ready(), 0
    for _ in range(1500):
        q[robot.arm_slice] = np.clip(q[robot.arm_slice] + rng.normal(0.0, 0.03, robot.n_arm), robot.arm_lower,
                                     robot.arm_upper)
        q[:3] += rng.normal(0.0, 0.05, 3)
        state = KinematicState(robot, q)
        before = lim._cache
        G, h = lim.inequalities(state, DT, np.zeros(robot.nu))
        skipped += lim._cache is before
        fresh._cache = None
        G_full, h_full = fresh.inequalities(state, DT, np.zeros(robot.nu))
        assert np.array_equal(G, G_full) and np.array_equal(h, h_full)
    assert skipped > 1000  # the point of the bound: most steps need no full pass
    # The bound itself, between random postures far apart.
    for _ in range(500):
        q0 = robot.ready()
        q0[robot.arm_slice] = rng.uniform(np.maximum(robot.arm_lower, -np.pi), np.minimum(robot.arm_upper, np.pi))
        q1 = q0.copy()
        q1[:3] += rng.normal(0.0, 0.5, 3)
        q1[robot.arm_slice] += rng.normal(0.0, 0.3, robot.n_arm)
        change = np.abs(lim.clearances(KinematicState(robot, q1)) - lim.clearances(KinematicState(robot, q0)))
        assert (change <= lim._bound @ np.abs(q1[robot.arm_slice] - q0[robot.arm_slice]) + 1e-12).all()
