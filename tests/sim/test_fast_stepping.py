"""The fast paths of the environment's step compute what the reference computations do,
to the last bit: annotation proposals, grasp fusion's node sums, the world's sub-steps."""

import dataclasses

import numpy as np
import pytest
import trimesh

from dynamoma.kinematics import RobotModel
from dynamoma.kinematics.rotations import make_transform, matrix_to_quat, quat_to_matrix, so3_exp
from dynamoma.perception.fusion import GraspFusion, _polar
from dynamoma.perception.grasps import GraspSet
from dynamoma.sim.motion import sample_motion
from dynamoma.sim.robot_spec import get_configuration
from dynamoma.sim.scenarios import preset
from dynamoma.sim.sensing import MAX_CANDIDATES, _AnnotationRanker, _rank_annotations
from dynamoma.kinematics.rotations import quat_wxyz_of
from dynamoma.sim.world import World


def _random_grasps(rng, n, score_levels=20):
    """``n`` grasps around an object (object frame) with few distinct scores (many ties)."""
    R = np.stack([so3_exp(w) for w in rng.normal(size=(n, 3)) * 2.0])
    T = make_transform(R, rng.normal(scale=0.05, size=(n, 3)))
    scores = rng.integers(1, score_levels + 1, n) / score_levels
    return GraspSet(T, scores, np.full(n, 0.04))


def test_annotation_ranker_picks_what_the_full_sort_picks():
    rng = np.random.default_rng(0)
    g = _random_grasps(rng, 3000)
    ranker = _AnnotationRanker(g)
    shortcut = 0
    for k in range(300):
        T_obj = make_transform(so3_exp(rng.normal(size=3) * 2.0), [1.0, 0.0, 0.8] + rng.normal(scale=0.3, size=3))
        cam = T_obj[:3, 3] + rng.normal(size=3) * rng.uniform(0.05, 1.0)
        if k % 25 == 0:  # the camera (almost) at a grasp: the shortcut's formula loses digits there
            cam = (T_obj @ g.transforms[rng.integers(len(g))])[:3, 3] + rng.normal(scale=1e-5, size=3)
        ref = _rank_annotations(g.transforms, g.scores, T_obj, cam)
        got = ranker.best(T_obj, cam)
        if got is not None:
            shortcut += 1
            assert np.array_equal(got, ref)
            assert np.array_equal(T_obj @ g.transforms[got], (T_obj @ g.transforms)[ref])
        assert len(ref) <= MAX_CANDIDATES
    assert shortcut >= 290  # exact ties between the deciding ranks are rare


def test_annotation_ranker_hands_exact_ties_to_the_full_sort():
    rng = np.random.default_rng(1)
    g = _random_grasps(rng, 200)
    T_obj, cam = np.eye(4), np.array([-0.5, 0.0, 0.0])
    best = _rank_annotations(g.transforms, g.scores, T_obj, cam)[0]
    twice = GraspSet(np.concatenate([g.transforms, g.transforms[best:best + 1]]), np.append(g.scores, g.scores[best]),
                     np.append(g.widths, g.widths[best]))
    assert _AnnotationRanker(twice).best(T_obj, cam) is None  # the caller then sorts in full
    assert len(_AnnotationRanker(g).best(T_obj, cam))


def test_fusion_node_sums_are_the_per_contribution_sums_in_order():
    rng = np.random.default_rng(2)
    fusion = GraspFusion()
    m = 300
    fusion._node = rng.choice([0, 3, 4, 9, 40], m)
    fusion._pos = rng.normal(scale=0.05, size=(m, 3))
    fusion._R = np.stack([so3_exp(w) for w in rng.normal(size=(m, 3))])
    fusion._score = rng.uniform(0.0, 1.0, m)
    fusion._score[:5] = 0.0  # weighted by at least 1e-6
    fusion._width = rng.uniform(0.01, 0.08, m)
    fusion._frame = rng.integers(0, 10, m)
    fusion._t = 12
    fusion._recompute_nodes()
    n = fusion._nodes
    # The reference: np.unique, one bincount per column and np.add.at for the rotations.
    ids, inv = np.unique(fusion._node, return_inverse=True)
    w = np.maximum(fusion._score, 1e-6)
    sw = np.bincount(inv, w)
    Rsum = np.zeros((len(ids), 3, 3))
    np.add.at(Rsum, inv, w[:, None, None] * fusion._R)
    assert np.array_equal(n["id"], ids) and np.array_equal(n["support"], np.bincount(inv))
    pos = np.stack([np.bincount(inv, w * fusion._pos[:, j]) for j in range(3)], 1) / sw[:, None]
    assert np.array_equal(n["pos"], pos)
    assert np.array_equal(n["R"], _polar(Rsum))
    assert np.array_equal(n["score"], np.bincount(inv, fusion._score) / 10)
    assert np.array_equal(n["width"], np.bincount(inv, w * fusion._width) / sw)


def test_fusion_with_nothing_in_its_window_outputs_nothing():
    fusion = GraspFusion()
    T = make_transform(np.eye(3), [1.0, 0.0, 0.5])
    for _ in range(3):
        out = fusion.update(None, T)
        assert not out.valid and out.n_nodes == 0 and out.g_cur_id == -1 and not out.mask.any()
        assert out.features.shape == (fusion.config.n_features, 10)
    g = GraspSet(T[None] @ make_transform(np.eye(3), [0.0, 0.0, 0.05])[None], [0.9], [0.04])
    out = fusion.update(g, T)
    assert out.valid and fusion.frame_index == 4


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    mesh = tmp_path_factory.mktemp("mesh") / "box.stl"
    trimesh.creation.box(extents=[0.06, 0.06, 0.12]).export(mesh)
    w = World(RobotModel.shipped(), mesh)
    yield w
    w.close()


def test_world_sub_steps_follow_the_reference_arithmetic(world):
    robot = world.robot
    world.reset(robot.ready(), sample_motion(preset("lateral"), np.random.default_rng(3)))
    for v, omega in ((0.6, 0.4), (0.3, 0.0), (-0.2, 1e-12), (0.0, -1.2)):
        q = np.concatenate([world._q_base, np.zeros(robot.n_arm + 1)])
        poses, vel = world._base_arc(v, omega, 10)
        u = np.concatenate([[v, omega], np.zeros(robot.n_arm)])
        for k in range(10):  # RobotModel.integrate one physics step at a time
            q = robot.integrate(q, u, world.physics_dt)
            assert np.array_equal(poses[k], q[:3])
            assert np.array_equal(vel[k], [v * np.cos(q[2]), v * np.sin(q[2]), omega])
        world.step(u, 0.085, 0.02)
        assert np.array_equal(world.q(), get_configuration(robot, world.model, world.data))
    rng = np.random.default_rng(4)
    # Every pivot branch: the quaternion gives back the matrix, w >= 0.
    for R in [so3_exp(w) for w in rng.normal(size=(2000, 3)) * 2.0] + [
            np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]:
        q = quat_wxyz_of(R)
        assert q[0] >= 0 and abs(q @ q - 1.0) < 1e-12
        assert np.abs(quat_to_matrix(q, "wxyz") - R).max() < 1e-12
        assert np.array_equal(q, matrix_to_quat(R, "wxyz"))


def test_world_object_points_are_the_mesh_vertices_moved(world):
    still = dataclasses.replace(sample_motion(preset("frontal"), np.random.default_rng(0)), speed=0.0)
    world.reset(world.robot.ready(), still)
    P = world.object_points(50)
    assert np.array_equal(P, world.object_points(50))
    T = world.object_pose()
    local = (P - T[:3, 3]) @ T[:3, :3]  # in the box's frame: within its half extents
    assert len(P) >= 8 and np.all(np.abs(local) <= [0.03 + 1e-6, 0.03 + 1e-6, 0.06 + 1e-6])
