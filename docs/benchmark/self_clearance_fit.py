"""How well the self-clearance shapes of the robot's description (its ``[clearance]``
section) stand for the links' collision geometry that MuJoCo collides.

Samples arm configurations uniformly within the joint limits (the base at the origin, the
gripper open), and for every pair of links the shapes stand for compares MuJoCo's
distance between the links' convex hulls with the shapes' clearance:

* ``contact``: samples with the hulls touching (distance < 0);
* ``caught``: of those, the samples whose shapes' clearance is < 0 too (the QP would have
  kept them apart): the shapes should catch every contact;
* ``false``: samples whose shapes' clearance is < 0 with the hulls more than 2 cm apart
  (the QP keeps the arm from a posture it could take).

    python docs/benchmark/self_clearance_fit.py --samples 20000 --seed 0

Also prints the radius of the smallest sphere (capsule) about each shape's centre
(segment) that holds its link's hull.
"""
import argparse
from collections import defaultdict

import mujoco
import numpy as np

from dynamoma.control import SelfClearance
from dynamoma.control.state import KinematicState
from dynamoma.kinematics import RobotModel
from dynamoma.sim.robot_spec import robot_spec, set_configuration

#: Shape name -> the link whose hull it stands for (the camera housing has no collision geometry).
LINKS = {"wrist_1": ["wrist_1_link"], "wrist_2": ["wrist_2_link"], "wrist_3": ["wrist_3_link"],
         "gripper_left": ["gripper_base"], "gripper_right": ["gripper_base"], "fingers": ["left_finger", "right_finger"], "elbow": ["forearm_link"], "forearm_tube": ["forearm_link"], "forearm_end": ["forearm_link"],
         "forearm_elbow": ["forearm_link"], "forearm_short": ["forearm_link"], "forearm": ["forearm_link"], "upper_arm": ["upper_arm_link"],
         "shoulder": ["shoulder_link"], "deck": ["base_link"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=20000)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    robot = RobotModel.shipped()
    model = robot_spec(robot).compile()
    data = mujoco.MjData(model)
    lim = SelfClearance(robot)
    geoms = defaultdict(list)
    for g in range(model.ngeom):
        if model.geom_contype[g] or model.geom_conaffinity[g]:
            geoms[model.body(model.geom_bodyid[g]).name].append(g)
    # Model pairs by the links they stand for.
    by_links = defaultdict(list)
    for i, (_, _, _, s, o) in enumerate(lim.pairs):
        for ls in LINKS.get(s, []):
            for lo in LINKS.get(o, []):
                by_links[(ls, lo)].append(i)
    rng = np.random.default_rng(a.seed)
    counts = {k: [0, 0, 0] for k in by_links}
    fromto = np.zeros(6)
    for _ in range(a.samples):
        q = robot.ready()
        q[robot.arm_slice] = rng.uniform(np.maximum(robot.arm_lower, -np.pi), np.minimum(robot.arm_upper, np.pi))
        set_configuration(robot, model, data, q)  # the ready posture's gripper: open
        mujoco.mj_kinematics(model, data)
        d_model = lim.clearances(KinematicState(robot, q))
        for (ls, lo), rows in by_links.items():
            dist = min(mujoco.mj_geomDistance(model, data, g1, g2, 0.1, fromto) for g1 in geoms[ls] for g2 in geoms[lo])
            flagged = bool((d_model[rows] < 0).any())
            c = counts[(ls, lo)]
            if dist < 0:
                c[0] += 1
                c[1] += flagged
            elif dist > 0.02 and flagged:
                c[2] += 1
    print(f"{a.samples} configurations, seed {a.seed}")
    print(f"{'links':36s} {'contact':>8s} {'caught':>8s} {'false':>8s}")
    for (ls, lo), (n, caught, false) in sorted(counts.items()):
        print(f"{ls + ' / ' + lo:36s} {n:8d} {caught:8d} {false:8d}")


if __name__ == "__main__":
    main()
