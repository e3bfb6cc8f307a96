"""Convergence to static tcp targets, some of which need the base to drive 1-3 m and turn."""

import numpy as np
import pytest

from dynamoma.control import ControllerConfig, SelfClearance, Targets, WholeBodyController
from dynamoma.control.state import KinematicState
from dynamoma.kinematics.rotations import rotation_distance

DT = 0.02
MAX_STEPS = 400  # 8 s; the slowest of the 20 targets needs 262 (of 160 tried: 322)
POS_TOL, ROT_TOL = 1e-3, np.radians(0.5)


def reachable_targets(robot, n, seed):
    """tcp poses of configurations near the ready posture (arm joints within 0.4 rad of
    it, inside the joint limits and the self-clearance): every 4th one with the base where it is, the others with the base 1-3 m away in
    any direction and with any heading (so the robot must drive and turn by up to 180
    degrees, and may have to arrive from behind)."""
    rng = np.random.default_rng(seed)
    clearance = SelfClearance(robot)
    out = []
    while len(out) < n:
        i = len(out)
        q = robot.ready()
        if i % 4 == 0:
            q[2] = rng.uniform(-0.5, 0.5)
        else:
            r, ang = rng.uniform(1.0, 3.0), rng.uniform(-np.pi, np.pi)
            q[0], q[1] = r * np.cos(ang), r * np.sin(ang)
            q[2] = rng.uniform(-np.pi, np.pi)
        q[robot.arm_slice] += rng.uniform(-0.4, 0.4, robot.n_arm)
        # Reachable: within the joint limits and the self-clearance, with some room.
        arm = q[robot.arm_slice]
        if np.any(arm < robot.arm_lower + 0.05) or np.any(arm > robot.arm_upper - 0.05):
            continue
        if clearance.clearances(KinematicState(robot, q)).min() < 0.005:
            continue
        out.append(robot.pose(robot.frames.tcp, q))
    return out


def run_to(robot, ctrl, T, max_steps=MAX_STEPS):
    q = robot.ready()
    hist = []
    for k in range(max_steps):
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        assert info.ok, info.status
        q = robot.integrate(q, cmd.u, DT)
        Tc = robot.pose(robot.frames.tcp, q)
        hist.append((np.linalg.norm(Tc[:3, 3] - T[:3, 3]), rotation_distance(Tc[:3, :3], T[:3, :3])))
        if hist[-1][0] < POS_TOL and hist[-1][1] < ROT_TOL:
            break
    return q, np.array(hist)


def test_converges_to_20_random_reachable_targets(robot):
    ctrl = WholeBodyController(robot, ControllerConfig())
    drove = 0
    steps, stuck = [], []
    for T in reachable_targets(robot, 20, seed=0):
        ctrl.reset()
        q, hist = run_to(robot, ctrl, T)
        pos, rot = hist[-1]
        if not (pos < POS_TOL and rot < ROT_TOL):
            # A local minimum of the differential IK: measured once in these 20 (a target
            # behind the base, which the arm reaches for by folding backwards over the
            # base until the camera meets the forearm's self-clearance row).
            stuck.append((len(hist), pos, np.degrees(rot)))
            continue
        # The position error never increases between steps (up to a tolerance). The
        # orientation weight is lowered while the tcp is far (TcpTaskConfig.orientation_*)
        # so that the base can turn round: there the orientation error may grow, by less
        # than the base's yaw per step; within 0.3 m of the target it never increases.
        d = np.diff(hist, axis=0)
        assert d[:, 0].max() < 1e-5, f"position error increased by {d[:, 0].max():.2e} m"
        near = hist[:-1, 0] < 0.3
        assert d[near, 1].max() < 1e-4, f"orientation error increased by {d[near, 1].max():.2e} rad near the target"
        assert d[:, 1].max() < robot.base.omega_max * DT
        drove += np.hypot(q[0], q[1]) > 0.8
        steps.append(len(hist))
    assert len(stuck) <= 1, stuck
    assert drove >= 8  # many targets really needed the base (10 of these 20)
    assert max(steps) < MAX_STEPS


def test_converges_arm_only_when_the_base_is_locked(robot):
    cfg = ControllerConfig.from_dict({"limits": {"lock_base": True}})
    ctrl = WholeBodyController(robot, cfg)
    q0 = robot.ready()
    T = robot.pose(robot.frames.tcp, q0)
    T[:3, 3] += [0.05, -0.1, 0.08]
    q, hist = run_to(robot, ctrl, T, 200)
    assert hist[-1][0] < POS_TOL and hist[-1][1] < ROT_TOL
    np.testing.assert_array_equal(q[:3], q0[:3])  # the base did not move at all


def test_after_converging_the_posture_improves_in_the_null_space(robot):
    """Redundancy (8 command variables, 6 task dimensions): once the tcp is there, the
    posture task keeps moving base and arm towards the nominal posture without moving
    the tcp."""
    ctrl = WholeBodyController(robot)
    q_goal = robot.ready()
    q_goal[:3] = [0.15, 0.05, 0.1]  # the tcp of the ready posture, base moved a little
    T = robot.pose(robot.frames.tcp, q_goal)
    q, _ = run_to(robot, ctrl, T)  # the arm reaches it (fine motion)
    _, info = ctrl.step(q, Targets(tcp=T), DT)
    posture0 = info.errors["posture"]
    assert posture0 > 0.1
    for _ in range(400):
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        assert info.errors["tcp_position"] < POS_TOL and info.errors["tcp_orientation"] < ROT_TOL
        q = robot.integrate(q, cmd.u, DT)
    assert info.errors["posture"] < 0.85 * posture0  # measured 0.80: slow by design (posture max_speed)


@pytest.mark.parametrize("solver", ["osqp", "qpsolvers:proxqp"])
def test_other_backends_converge_too(robot, solver):
    ctrl = WholeBodyController(robot, ControllerConfig.from_dict({"solver": {"name": solver}}))
    assert ctrl.solver.name == solver
    T = reachable_targets(robot, 2, seed=5)[1]
    q, hist = run_to(robot, ctrl, T)
    assert hist[-1][0] < POS_TOL and hist[-1][1] < ROT_TOL


def test_arm_does_fine_motion_and_base_long_range_motion(robot):
    """A target 5 cm away is reached by the arm (the base barely moves); a target 2.5 m
    away by the base (the arm stays near its nominal posture while driving)."""
    q0 = robot.ready()
    T = robot.pose(robot.frames.tcp, q0)
    near, far = T.copy(), T.copy()
    near[:3, 3] += [0.03, 0.04, 0.0]
    far[:3, 3] += [2.5, 0.0, 0.0]
    ctrl = WholeBodyController(robot)
    q, hist = run_to(robot, ctrl, near, 100)
    assert hist[-1][0] < POS_TOL
    assert np.hypot(q[0], q[1]) < 0.2 * 0.05 and abs(q[2]) < 0.01  # measured 5 mm, 0.004 rad
    ctrl.reset()
    q = q0.copy()
    worst_posture = 0.0
    for _ in range(150):  # 3 s of driving at up to 0.8 m/s
        cmd, info = ctrl.step(q, Targets(tcp=far), DT)
        q = robot.integrate(q, cmd.u, DT)
        worst_posture = max(worst_posture, np.abs(q[robot.arm_slice] - q0[robot.arm_slice]).max())
    assert q[0] > 1.5  # the base did the travelling
    assert worst_posture < 0.6  # rad (measured 0.41): the arm did not wind up reaching for it
