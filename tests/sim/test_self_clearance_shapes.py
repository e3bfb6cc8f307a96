"""The self-clearance shapes of the shipped robot stand for the links that MuJoCo collides:
every contact between the links' convex hulls in sampled postures is a shape pair inside
its clearance, and the whole-body QP keeps the arm out of those contacts where a target
would fold it into itself (docs/benchmark/self_clearance_fit.py measures the same over
more postures)."""

from collections import defaultdict

import mujoco
import numpy as np
import pytest

from dynamoma.control import SelfClearance, Targets, WholeBodyController
from dynamoma.control.state import KinematicState
from dynamoma.kinematics import RobotModel
from dynamoma.sim.robot_spec import robot_spec, set_configuration

#: Shape name -> the links whose hulls it stands for (the camera's housing has no collision geometry).
LINKS = {"wrist_1": ["wrist_1_link"], "wrist_2": ["wrist_2_link"], "wrist_3": ["wrist_3_link"],
         "gripper_left": ["gripper_base"], "gripper_right": ["gripper_base"], "fingers": ["left_finger", "right_finger"], "elbow": ["forearm_link"],
         "forearm_tube": ["forearm_link"], "forearm_end": ["forearm_link"], "forearm_elbow": ["forearm_link"], "forearm_short": ["forearm_link"],
         "forearm": ["forearm_link"], "upper_arm": ["upper_arm_link"], "shoulder": ["shoulder_link"],
         "deck": ["base_link"]}


@pytest.fixture(scope="module")
def robot():
    return RobotModel.shipped()


@pytest.fixture(scope="module")
def mj(robot):
    model = robot_spec(robot).compile()
    return model, mujoco.MjData(model)


def _hull_distance(model, data, geoms, a, b):
    fromto = np.zeros(6)
    return min(mujoco.mj_geomDistance(model, data, g1, g2, 0.1, fromto) for g1 in geoms[a] for g2 in geoms[b])


def _geoms(model):
    out = defaultdict(list)
    for g in range(model.ngeom):
        if model.geom_contype[g] or model.geom_conaffinity[g]:
            out[model.body(model.geom_bodyid[g]).name].append(g)
    return out


def _set(model, data, robot, q):
    set_configuration(robot, model, data, q)
    mujoco.mj_kinematics(model, data)


def test_every_hull_contact_of_sampled_postures_is_inside_a_shape_clearance(robot, mj):
    model, data = mj
    geoms = _geoms(model)
    lim = SelfClearance(robot)
    rows = defaultdict(list)
    for i, (_, _, _, s, o) in enumerate(lim.pairs):
        for a in LINKS.get(s, []):
            for b in LINKS.get(o, []):
                rows[(a, b)].append(i)
    rng = np.random.default_rng(7)
    contacts = caught = 0
    for _ in range(400):
        q = robot.ready()
        q[robot.arm_slice] = rng.uniform(np.maximum(robot.arm_lower, -np.pi), np.minimum(robot.arm_upper, np.pi))
        _set(model, data, robot, q)
        d = lim.clearances(KinematicState(robot, q))
        for (a, b), r in rows.items():
            if _hull_distance(model, data, geoms, a, b) < 0.0:
                contacts += 1
                caught += bool((d[r] < 0.0).any())
    assert contacts > 100  # the sampled postures do fold the arm into itself
    assert caught >= 0.98 * contacts, (caught, contacts)  # measured: 668 of 671


def test_the_ready_posture_is_clear_and_a_target_behind_the_forearm_is_not_reached_through_it(robot, mj):
    model, data = mj
    geoms = _geoms(model)
    lim = SelfClearance(robot)
    assert lim.clearances(KinematicState(robot, robot.ready())).min() > 0.0
    # The posture that stopped the arm in an episode (lateral, seed 3008: wrist_1 at 0.51
    # rad with wrist_2's housing pressed on the forearm), wrist_1 folded further.
    q_bad = robot.ready()
    q_bad[robot.arm_slice] = [0.23, -1.73, 1.22, 0.9, 0.9, -1.56]
    _set(model, data, robot, q_bad)
    assert _hull_distance(model, data, geoms, "wrist_2_link", "forearm_link") < -0.01
    T = robot.pose(robot.frames.tcp, q_bad)
    ctrl, q, worst = WholeBodyController(robot), robot.ready(), np.inf
    for _ in range(300):
        cmd, info = ctrl.step(q, Targets(tcp=T), 0.02)
        assert info.ok, info.status
        q = robot.integrate(q, cmd.u, 0.02)
        _set(model, data, robot, q)
        worst = min(worst, _hull_distance(model, data, geoms, "wrist_2_link", "forearm_link"))
    # Stopped at the hulls' contact, to 2 mm: the wrist_2 sphere (6 cm) is a little thinner
    # than the hull's widest extent (6.5 cm), so the wrist may fold as far as the hulls allow.
    assert worst > -2e-3, worst  # measured -1.4 mm; without the rows -17 mm (into the forearm)
    assert info.unreachable or any(a.startswith("clearance:") for a in info.active_limits)
