"""Nearest annotated grasp for GraspSR."""

import numpy as np
import pytest

from dynamoma.kinematics.rotations import FLIP_Z, make_transform, rot_z, so3_exp
from dynamoma.perception.grasps import GraspSet
from dynamoma.perception.matching import GraspMatcher


def _pose(rotvec, p):
    return make_transform(so3_exp(np.asarray(rotvec, float)), np.asarray(p, float))


@pytest.fixture
def annotations():
    T = np.stack([_pose([0.3, -0.2, 0.1], [0.0, 0.0, 0.05]), _pose([0.0, 1.2, 0.0], [0.3, 0.0, 0.0]),
                  _pose([2.0, 0.0, 0.5], [0.0, 0.3, 0.1])])
    return GraspSet(T, np.ones(3), np.full(3, 0.05))


OBJ = _pose([0.1, 0.2, -0.3], [1.0, -0.5, 0.8])


def test_annotated_pose_and_its_flip_have_zero_distance(annotations):
    m = GraspMatcher(annotations)
    for i in range(3):
        T_tcp = OBJ @ annotations.transforms[i]
        for T in (T_tcp, T_tcp @ make_transform(FLIP_Z, np.zeros(3))):
            r = m.match(T, OBJ)
            assert r.index == i and r.success
            assert r.position_error < 1e-9 and r.rotation_error < 1e-6


def test_shift_by_5cm_is_5cm_and_strict_threshold_fails(annotations):
    m = GraspMatcher(annotations)
    T = OBJ @ annotations.transforms[0]
    T[:3, 3] += np.array([0.03, 0.04, 0.0])  # 5 cm in the world frame
    r = m.match(T, OBJ)
    assert r.index == 0 and r.position_error == pytest.approx(0.05, abs=1e-12)
    assert r.rotation_error < 1e-6 and r.success  # GraspSR: 10 cm, 10 degrees
    assert not m.success(T, OBJ, pos_tol=0.03)  # strict GraspSR: 3 cm


def test_rotation_beyond_tolerance_fails_and_is_measured(annotations):
    m = GraspMatcher(annotations)
    T = OBJ @ annotations.transforms[1]
    T[:3, :3] = T[:3, :3] @ rot_z(np.radians(12))  # 12 degrees about the approach
    r = m.match(T, OBJ)
    assert r.index == 1 and np.degrees(r.rotation_error) == pytest.approx(12.0, abs=1e-6)
    assert not r.success and m.success(T, OBJ, rot_tol=np.radians(15))
    # 168 degrees about the approach is 12 degrees from the flipped grasp.
    T2 = OBJ @ annotations.transforms[1] @ make_transform(rot_z(np.radians(168)), np.zeros(3))
    assert np.degrees(m.match(T2, OBJ).rotation_error) == pytest.approx(12.0, abs=1e-6)


def test_nearest_is_the_one_inside_both_tolerances():
    # Grasp 0 is closer in position but 30 degrees off; grasp 1 is 8 cm away, aligned.
    T = np.stack([make_transform(rot_z(np.radians(30)), [0.01, 0, 0]), make_transform(np.eye(3), [0.08, 0, 0])])
    m = GraspMatcher(GraspSet(T, np.ones(2), np.ones(2) * 0.04))
    r = m.match(np.eye(4))
    assert r.index == 1 and r.success and r.position_error == pytest.approx(0.08)


def test_empty_annotations_and_bad_input():
    m = GraspMatcher(GraspSet.empty())
    r = m.match(np.eye(4))
    assert r.index == -1 and not r.success and np.isinf(r.position_error)
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(ValueError):
        GraspMatcher(GraspSet(np.eye(4)[None], [1.0], [0.05])).match(bad)
    with pytest.raises(ValueError):
        GraspMatcher(GraspSet.empty(), pos_tol=0.0)


def test_pruned_search_gives_the_full_searchs_answer_ties_included():
    # Many grasps around a small object, some duplicated (ties go to the first index), and
    # queries both near one grasp and far from all: match() must equal the argmin of the
    # normalised distance over every grasp.
    rng = np.random.default_rng(3)
    T = np.stack([_pose(rng.normal(size=3), rng.normal(0.0, 0.06, 3)) for _ in range(600)])
    T = np.concatenate([T, T[::7]])
    m = GraspMatcher(GraspSet(T, np.ones(len(T)), np.full(len(T), 0.05)))
    for k in range(300):
        q = T[rng.integers(len(T))].copy() if k % 2 else _pose(rng.normal(size=3), rng.normal(0.0, 0.3, 3))
        q[:3, :3] = so3_exp(rng.normal(0.0, 0.15, 3)) @ q[:3, :3]
        q[:3, 3] += rng.normal(0.0, 0.02, 3)
        if k % 10 == 1:
            q = T[rng.integers(len(T))]  # exactly on a grasp (and on its duplicate)
        dp, dr = m.distances(q)
        norm = np.maximum(dp / m.pos_tol, dr / m.rot_tol)
        i = int(np.argmin(norm))
        r = m.match(q)
        assert (r.index, r.position_error, r.rotation_error, r.normalized) == (i, dp[i], dr[i], norm[i])
