import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dynamoma.kinematics import rotations as rot


@pytest.fixture
def rotations():
    return Rotation.random(200, random_state=7).as_matrix()


def test_r6_round_trip(rotations):
    r6 = rot.matrix_to_r6(rotations)
    assert r6.shape == (200, 6)
    assert np.allclose(r6[:, :3], rotations[:, :, 0]) and np.allclose(r6[:, 3:], rotations[:, :, 1])
    assert np.allclose(rot.r6_to_matrix(r6), rotations, atol=1e-12)


def test_r6_gram_schmidt_of_perturbed_input_is_a_rotation(rotations):
    noisy = rot.matrix_to_r6(rotations) * 3.0 + np.random.default_rng(0).normal(0, 0.1, (200, 6))
    R = rot.r6_to_matrix(noisy)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    # The first column keeps the direction of the first 3-vector.
    a = noisy[:, :3] / np.linalg.norm(noisy[:, :3], axis=1, keepdims=True)
    assert np.allclose(R[:, :, 0], a)


def test_r6_degenerate_raises():
    with pytest.raises(ValueError, match="parallel"):
        rot.r6_to_matrix([1, 0, 0, 2, 0, 0])
    with pytest.raises(ValueError, match="zero"):
        rot.r6_to_matrix(np.zeros(6))
    with pytest.raises(ValueError, match="NaN"):
        rot.r6_to_matrix([np.nan, 0, 0, 0, 1, 0])


def test_quaternions_agree_with_scipy_and_mujoco(rotations):
    q_wxyz = rot.matrix_to_quat(rotations, "wxyz")
    q_xyzw = rot.matrix_to_quat(rotations, "xyzw")
    assert np.allclose(rot.quat_wxyz_to_xyzw(q_wxyz), q_xyzw)
    assert np.allclose(rot.quat_xyzw_to_wxyz(q_xyzw), q_wxyz)
    sp = Rotation.from_matrix(rotations).as_quat()  # xyzw
    sign = np.sign(np.sum(sp * q_xyzw, axis=1, keepdims=True))
    assert np.allclose(sp * sign, q_xyzw, atol=1e-12)
    for R, q in zip(rotations[:50], q_wxyz[:50]):
        mj = np.zeros(4)
        mujoco.mju_mat2Quat(mj, R.ravel())
        assert np.allclose(mj * np.sign(mj @ q), q, atol=1e-12)
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, q)
        assert np.allclose(m.reshape(3, 3), R, atol=1e-12)
    assert np.allclose(rot.quat_to_matrix(q_wxyz, "wxyz"), rotations, atol=1e-12)
    assert np.allclose(rot.quat_to_matrix(sp, "xyzw"), rotations, atol=1e-12)


def test_quaternion_bad_input():
    with pytest.raises(ValueError, match="order"):
        rot.quat_to_matrix([1, 0, 0, 0], "wxzy")
    with pytest.raises(ValueError, match="zero quaternion"):
        rot.quat_to_matrix([0, 0, 0, 0])
    with pytest.raises(ValueError, match="shape"):
        rot.quat_to_matrix([1, 0, 0])


def test_so3_exp_log_round_trip_including_near_pi():
    rng = np.random.default_rng(3)
    axes = rng.normal(size=(50, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, 40), [0, 1e-9, np.pi - 1e-7, np.pi - 1e-4] + [np.pi] * 6])
    w = axes * angles[:, None]
    R = rot.so3_exp(w)
    assert np.allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
    assert np.allclose(rot.so3_exp(rot.so3_log(R)), R, atol=1e-8)


def test_geodesic_distance(rotations):
    d = rot.rotation_distance(rotations[:-1], rotations[1:])
    ref = (Rotation.from_matrix(rotations[:-1]).inv() * Rotation.from_matrix(rotations[1:])).magnitude()
    assert np.allclose(d, ref, atol=1e-7)


def test_grasp_distance_symmetric_under_flip_about_approach_axis(rotations):
    flipped = rotations @ rot.rot_z(np.pi)
    assert np.allclose(rot.grasp_rotation_distance(rotations, flipped), 0.0, atol=1e-6)
    assert np.all(rot.rotation_distance(rotations, flipped) > np.pi - 1e-6)
    # A flip about another axis is a different grasp.
    flip_x = rotations @ rot.so3_exp([np.pi, 0, 0])
    assert np.all(rot.grasp_rotation_distance(rotations, flip_x) > np.pi - 1e-6)
    # Small perturbations: equals the plain geodesic distance.
    small = rotations @ rot.so3_exp(np.random.default_rng(1).normal(0, 0.05, (200, 3)))
    assert np.allclose(rot.grasp_rotation_distance(rotations, small), rot.rotation_distance(rotations, small))
    # ...and a small perturbation of the flipped grasp is as far as of the original.
    assert np.allclose(
        rot.grasp_rotation_distance(rotations, small @ rot.rot_z(np.pi)),
        rot.rotation_distance(rotations, small),
        atol=1e-7,
    )


def test_pose9_round_trip_and_grasp_distance(rotations):
    rng = np.random.default_rng(2)
    T = rot.make_transform(rotations, rng.normal(size=(200, 3)))
    g = rot.matrix_to_pose9(T)
    assert g.shape == (200, 9)
    assert np.allclose(rot.pose9_to_matrix(g), T)
    assert np.allclose(rot.invert_transform(T) @ T, np.eye(4), atol=1e-12)
    shifted = T.copy()
    shifted[:, :3, 3] += rotations[:, :, 0] * 0.05
    dp, dr = rot.grasp_distance(T, shifted)
    assert np.allclose(dp, 0.05) and np.allclose(dr, 0.0, atol=1e-7)
    with pytest.raises(ValueError, match="9-D pose"):
        rot.pose9_to_matrix(np.zeros(7))


def test_align_grasp_flip_picks_the_closer_equivalent_rotation(rotations):
    ref = rotations[0]
    aligned = rot.align_grasp_flip(rotations, ref)
    # Each result is the input or its flip, and never farther from the reference than either.
    for R, A in zip(rotations, aligned):
        assert np.allclose(A, R) or np.allclose(A, R @ rot.FLIP_Z)
        assert rot.rotation_distance(ref, A) == pytest.approx(float(rot.grasp_rotation_distance(ref, R)), abs=1e-9)
    assert np.allclose(rot.align_grasp_flip(ref @ rot.FLIP_Z, ref), ref)


def test_one_rotation_gives_the_batch_codes_numbers():
    # so3_exp / so3_log of a single item take a path of their own (Python floats): the
    # same numbers to the last bit as the batch code, near 0 and near pi included.
    rng = np.random.default_rng(5)
    ws = [rng.normal(size=3) * 10 ** rng.uniform(-10, 0.5) for _ in range(2000)]
    ws += [np.zeros(3), np.array([0.0, -0.0, 1e-9])]
    ws += [w / np.linalg.norm(w) * (np.pi - 10 ** rng.uniform(-8, -1)) for w in ws[:300]]
    for w in ws:
        R = rot.so3_exp(w)
        assert np.array_equal(R, rot.so3_exp(w[None])[0])
        assert np.array_equal(rot.so3_log(R), rot.so3_log(R[None])[0])
        T = rot.make_transform(R, w)
        assert np.array_equal(T, rot.make_transform(R[None], w[None])[0])
        assert np.array_equal(rot.matrix_to_r6(R), rot.matrix_to_r6(R[None])[0])
    with pytest.raises(ValueError):
        rot.so3_exp(np.array([np.nan, 0.0, 0.0]))
