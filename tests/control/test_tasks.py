"""Task errors and Jacobians: analytic Jacobians against central finite differences."""

import numpy as np
import pytest

from dynamoma.control.state import KinematicState
from dynamoma.control.tasks import BaseCommandTask, GazeTask, PostureTask, TcpPoseTask
from dynamoma.kinematics.rotations import FLIP_Z, make_transform, rotation_distance, so3_exp

H = 1e-6
TOL = 1e-5


def _fd_jacobian(robot, task, q):
    """Central differences of task.compute_error along each command direction u = e_k."""
    cols = []
    for k in range(robot.nu):
        du = np.zeros(robot.nu)
        du[k] = H
        ep = task.compute_error(KinematicState(robot, robot.integrate(q, du, 1.0)))
        em = task.compute_error(KinematicState(robot, robot.integrate(q, -du, 1.0)))
        cols.append((ep - em) / (2 * H))
    return np.stack(cols, axis=1)


def _random_pose(rng, center, spread=0.5):
    return make_transform(so3_exp(rng.normal(size=3)), center + rng.uniform(-spread, spread, 3))


def _configs(robot, rng, n):
    qs = [robot.ready()]
    for _ in range(n - 1):
        q = robot.random_configuration(rng)
        qs.append(q)
    return qs


@pytest.mark.parametrize("symmetric", [False, True])
def test_tcp_pose_jacobian_matches_finite_differences(robot, rng, symmetric):
    task = TcpPoseTask(robot.frames.tcp, symmetric=symmetric)
    for q in _configs(robot, rng, 12):
        T = robot.pose(robot.frames.tcp, q)
        task.set_target(_random_pose(rng, T[:3, 3]))
        state = KinematicState(robot, q, [robot.frames.tcp])
        e, J = task.error_and_jacobian(state)
        if np.linalg.norm(e[3:]) > np.pi - 0.05:  # the log map's cut locus: skip
            continue
        J_fd = _fd_jacobian(robot, task, q)
        assert J.shape == (6, robot.nu)
        np.testing.assert_allclose(J, J_fd, atol=TOL)
        # The base columns are really used (v and omega move the tcp).
        assert np.abs(J[:, :2]).max() > 0.1


def test_tcp_error_is_position_and_geodesic_angle(robot, rng):
    q = robot.ready()
    T = robot.pose(robot.frames.tcp, q)
    target = _random_pose(rng, T[:3, 3])
    task = TcpPoseTask(robot.frames.tcp)
    task.set_target(target)
    e = task.compute_error(KinematicState(robot, q, [robot.frames.tcp]))
    np.testing.assert_allclose(e[:3], T[:3, 3] - target[:3, 3], atol=1e-12)
    assert np.linalg.norm(e[3:]) == pytest.approx(rotation_distance(T[:3, :3], target[:3, :3]), abs=1e-9)


def test_symmetric_tcp_task_tracks_the_closer_flip(robot):
    q = robot.ready()
    T = robot.pose(robot.frames.tcp, q)
    flipped = T.copy()
    flipped[:3, :3] = T[:3, :3] @ FLIP_Z @ so3_exp(np.array([0.0, 0.0, 0.1]))
    plain = TcpPoseTask(robot.frames.tcp, symmetric=False)
    sym = TcpPoseTask(robot.frames.tcp, symmetric=True)
    plain.set_target(flipped)
    sym.set_target(flipped)
    state = KinematicState(robot, q, [robot.frames.tcp])
    assert np.linalg.norm(plain.compute_error(state)[3:]) == pytest.approx(np.pi - 0.1, abs=1e-6)
    assert np.linalg.norm(sym.compute_error(state)[3:]) == pytest.approx(0.1, abs=1e-6)
    assert sym.flipped


def test_gaze_jacobian_matches_finite_differences(robot, rng):
    task = GazeTask(robot.frames.camera)
    checked = 0
    for q in _configs(robot, rng, 12):
        C = robot.pose(robot.frames.camera, q)
        # Points in front, to the side and behind the camera (not on the degenerate axis).
        for local in ([0.1, -0.05, 0.8], [0.6, 0.3, 0.2], [0.2, 0.4, -0.7], rng.normal(size=3)):
            p = C[:3, :3] @ np.asarray(local) + C[:3, 3]
            task.set_target(p)
            e, J = task.error_and_jacobian(KinematicState(robot, q, [robot.frames.camera]))
            assert not task.degenerate
            J_fd = _fd_jacobian(robot, task, q)
            np.testing.assert_allclose(J, J_fd, atol=TOL)
            checked += 1
    assert checked == 48


def test_gaze_error_is_the_angle_off_the_optical_axis(robot):
    q = robot.ready()
    C = robot.pose(robot.frames.camera, q)
    task = GazeTask(robot.frames.camera)
    for angle in (0.0, 0.3, 1.2, 2.5):
        local = np.array([np.sin(angle), 0.0, np.cos(angle)]) * 0.7
        task.set_target(C[:3, :3] @ local + C[:3, 3])
        e = task.compute_error(KinematicState(robot, q, [robot.frames.camera]))
        assert np.linalg.norm(e) == pytest.approx(angle, abs=1e-9)
        if angle > 0:
            assert e[0] > 0 and abs(e[1]) < 1e-12  # direction: towards +x of the image


def test_gaze_degenerate_cases_are_safe(robot):
    q = robot.ready()
    C = robot.pose(robot.frames.camera, q)
    task = GazeTask(robot.frames.camera)
    task.set_target(C[:3, 3])  # at the camera centre: no direction
    e, J = task.error_and_jacobian(KinematicState(robot, q, [robot.frames.camera]))
    assert task.degenerate and not e.any() and not J.any()
    task.set_target(C[:3, 3] - 0.5 * C[:3, 2])  # straight behind
    e, J = task.error_and_jacobian(KinematicState(robot, q, [robot.frames.camera]))
    assert not task.degenerate
    assert np.linalg.norm(e) == pytest.approx(np.pi, abs=1e-6)
    assert np.all(np.isfinite(J)) and np.abs(J).max() > 0


def test_posture_jacobian_matches_finite_differences(robot, rng):
    task = PostureTask(robot.ready()[robot.arm_slice])
    for q in _configs(robot, rng, 4):
        J = task.compute_jacobian(KinematicState(robot, q))
        np.testing.assert_allclose(J, _fd_jacobian(robot, task, q), atol=TOL)
        np.testing.assert_allclose(task.compute_error(KinematicState(robot, q)), q[robot.arm_slice] - task.nominal)


def test_base_command_jacobian_is_the_body_twist_of_the_base(robot, rng):
    """J u = (v, omega) is the base's forward and yaw velocity in its own frame (finite
    differences of the base pose), and its lateral velocity is zero."""
    task = BaseCommandTask()
    for q in _configs(robot, rng, 4):
        J = task.compute_jacobian(KinematicState(robot, q))
        for _ in range(3):
            u = rng.normal(size=robot.nu)
            qp, qm = robot.integrate(q, H * u, 1.0), robot.integrate(q, -H * u, 1.0)
            c, s = np.cos(q[2]), np.sin(q[2])
            dxy = (qp[:2] - qm[:2]) / (2 * H)
            body = np.array([c * dxy[0] + s * dxy[1], -s * dxy[0] + c * dxy[1], (qp[2] - qm[2]) / (2 * H)])
            np.testing.assert_allclose(J @ u, body[[0, 2]], atol=TOL)
            assert abs(body[1]) < TOL
    task.set_target([0.4, -0.2])
    np.testing.assert_allclose(task.compute_error(None, np.r_[0.5, 0.1, np.zeros(6)]), [0.1, 0.3])


def test_qp_objective_has_the_documented_form(robot, rng):
    q = robot.ready()
    task = TcpPoseTask(robot.frames.tcp, position_weight=2.0, orientation_weight=0.5, gain=0.7, lm_damping=1e-3)
    T = robot.pose(robot.frames.tcp, q)
    task.set_target(_random_pose(rng, T[:3, 3], 0.05))
    state = KinematicState(robot, q, [robot.frames.tcp])
    dt = 0.02
    A, b, mu = task.compute_qp_objective(state, dt)
    e, J = task.error_and_jacobian(state)
    W = np.array([2.0] * 3 + [0.5] * 3)
    np.testing.assert_allclose(A, W[:, None] * J)
    np.testing.assert_allclose(b, -0.7 * W * e / dt)
    assert mu == pytest.approx(1e-3 * float((W * e) @ (W * e)))


@pytest.mark.parametrize(
    "options",
    [
        {},  # no caps, no far scaling
        {"max_linear_speed": 0.3, "max_angular_speed": 0.8, "orientation_far_scale": 0.2, "lm_damping": 1e-3},
        {"max_angular_speed": 0.4, "orientation_far_scale": 0.0, "symmetric": True},
    ],
)
def test_tcp_fill_rows_gives_the_reference_objective(robot, rng, options):
    # The per-step path (fill_rows, plain floats) against compute_qp_objective (numpy, the
    # reference): same rows, same damping, with and without a target twist, near and far
    # (speed caps and the orientation far factor active or not).
    kw = dict(position_weight=2.0, orientation_weight=0.5, gain=0.7, orientation_blend=(0.1, 0.6), **options)
    fast, ref = TcpPoseTask(robot.frames.tcp, **kw), TcpPoseTask(robot.frames.tcp, **kw)
    dt, capped, scaled = 0.02, 0, 0
    for k, q in enumerate(_configs(robot, rng, 10)):
        T = robot.pose(robot.frames.tcp, q)
        pose = _random_pose(rng, T[:3, 3], spread=0.05 if k % 2 else 0.8)
        twist = rng.normal(size=6) if k % 3 else None
        for task in (fast, ref):
            task.set_target(pose, twist)
        state = KinematicState(robot, q, [robot.frames.tcp])
        A = np.full((6, robot.nu), np.nan)
        nb = np.full(6, np.nan)
        e_fast, mu_fast = fast.fill_rows(A, nb, state, dt)
        A_ref, b_ref, mu_ref = ref.compute_qp_objective(state, dt)
        e_ref = ref.compute_error(state)
        np.testing.assert_allclose(e_fast, e_ref, rtol=0, atol=1e-14)
        np.testing.assert_allclose(A, A_ref, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(-nb, b_ref, rtol=1e-12, atol=1e-12)
        assert mu_fast == pytest.approx(mu_ref, rel=1e-12, abs=1e-15)
        assert fast.last_far_factor == pytest.approx(ref.far_factor(e_ref), abs=1e-15)
        r = ref.target_rate(e_ref, dt)
        capped += not np.allclose(r, -0.7 * e_ref / dt)
        scaled += ref.far_factor(e_ref) > 0
    if options.get("max_angular_speed") is not None:
        assert capped > 0  # the caps were exercised
    assert scaled > 0


def test_kinematic_state_matches_the_robot_model(robot, rng):
    """KinematicState's direct pinocchio path gives RobotModel's poses and Jacobians."""
    frames = (robot.frames.tcp, robot.frames.camera, robot.frames.base)
    for q in _configs(robot, rng, 6):
        st = KinematicState(robot, q, frames)
        for f in frames:
            np.testing.assert_allclose(st.pose(f), robot.pose(f, q), atol=1e-12)
            np.testing.assert_allclose(st.jacobian(f), robot.jacobian(f, q), atol=1e-12)
    with pytest.raises(ValueError, match="NaN"):
        KinematicState(robot, np.full(robot.nq, np.nan), frames)
