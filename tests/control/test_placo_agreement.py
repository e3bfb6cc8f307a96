"""Our QP and placo's KinematicsSolver agree where the two formulations coincide.

Arm-only (base locked / placo's floating base masked), one tcp pose task with the same
weights, the same Tikhonov regularisation, no posture task, gain 1: placo minimises
``w_p ||J_p dq - e_p||^2 + w_o ||J_o dq - e_o||^2 + rho ||dq||^2`` over ``dq``, we minimise the
same over ``u = dq / dt`` (divided by ``dt^2``). Velocity limits (``|dq| <= dt * qd_max``) are
the same box in both; joint position limits are not reached here.
"""

import numpy as np
import pytest

from dynamoma.control import ControllerConfig, Targets, WholeBodyController
from dynamoma.kinematics.rotations import so3_exp

placo = pytest.importorskip("placo")
from dynamoma.control.placo_reference import PlacoController  # noqa: E402

DT = 0.02
REG = 1e-3


def ours(robot, orientation_weight):
    cfg = ControllerConfig.from_dict(
        {
            "tcp": {"orientation_weight": orientation_weight, "max_linear_speed": None, "max_angular_speed": None, "orientation_far_scale": 1.0},
            "posture": {"weight": 0.0},
            "limits": {"lock_base": True},
            "regularization": {"arm": REG, "arm_far": REG, "damping": 0.0},
            "clearance": None,  # placo has no self-clearance rows
        }
    )
    return WholeBodyController(robot, cfg)


@pytest.fixture(scope="module")
def placo_fixed(robot, tmp_path_factory):
    return {
        ow: PlacoController(robot, "fixed", dt=DT, position_weight=1.0, orientation_weight=ow, regularization=REG, out_dir=tmp_path_factory.mktemp(f"placo{ow}"))
        for ow in (0.0, 0.5)
    }


def placo_step(pc, robot, q, T):
    pc.set_configuration(q)
    pc.frame_task.T_world_frame = T
    pc.pr.update_kinematics()
    dq = pc.solver.solve(False)
    names = list(pc.pr.joint_names())
    return dq[[6 + names.index(j) for j in robot.arm_joints]]


@pytest.mark.parametrize("orientation_weight", [0.0, 0.5])
@pytest.mark.parametrize("scale", [0.05, 0.3, 3.0])  # 3.0: the velocity limits are active
def test_single_step_agrees_with_placo(robot, placo_fixed, orientation_weight, scale):
    rng = np.random.default_rng(7)
    ctrl = ours(robot, orientation_weight)
    saturated = 0
    for _ in range(5):
        q = robot.ready()
        q[robot.arm_slice] += rng.uniform(-0.4, 0.4, robot.n_arm)
        # Well inside the joint limits, where neither QP's position limits act.
        q[robot.arm_slice] = np.clip(q[robot.arm_slice], robot.arm_lower + 0.15, robot.arm_upper - 0.15)
        T = robot.pose(robot.frames.tcp, q)
        T[:3, 3] += scale * rng.uniform(-0.03, 0.03, 3)
        # Rotations up to 0.015 rad: our orientation Jacobian has the exact Jlog3 factor,
        # placo's is the plain angular Jacobian; they differ to second order in the angle
        # (1e-5 in dq at 0.15 rad), which is not what this test is about.
        T[:3, :3] = so3_exp(min(scale, 0.3) * rng.uniform(-0.05, 0.05, 3)) @ T[:3, :3]
        ctrl.reset()
        cmd, info = ctrl.step(q, Targets(tcp=T), DT)
        assert info.ok
        np.testing.assert_array_equal(cmd.u[:2], 0.0)
        dq_placo = placo_step(placo_fixed[orientation_weight], robot, q, T)
        np.testing.assert_allclose(cmd.arm * DT, dq_placo, atol=1e-6, rtol=0)
        saturated += any(a.startswith("arm_velocity") for a in info.active_limits)
    if scale == 3.0:
        assert saturated >= 2


def test_placo_wheel_model_is_a_differential_drive(robot, tmp_path):
    """The benchmark's placo reference (hard wheel tasks) drives without lateral slip."""
    pc = PlacoController(robot, "wheels", dt=DT, out_dir=tmp_path)
    q = robot.ready()
    pc.set_configuration(q)
    T = robot.pose(robot.frames.tcp, q)
    T[:3, 3] += [0.6, 0.8, 0.0]
    moved = 0.0
    for _ in range(50):
        dq = pc.step(T)
        # Pinocchio's free-flyer tangent is (v, w) in the base frame: no lateral (y), vertical
        # (z), roll or pitch velocity; only forward speed and yaw rate.
        np.testing.assert_allclose(dq[[1, 2, 3, 4]], 0.0, atol=1e-9)
        moved += abs(dq[0])
        B = pc.base_pose()
        assert abs(B[2, 3]) < 1e-6 and B[2, 2] > 1 - 1e-9  # on the floor, upright
    assert moved > 0.1
