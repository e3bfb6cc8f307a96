"""Rotation and rigid-transform helpers: the only place where conventions are converted.

Conventions (also in the README):

* Quaternions: ``wxyz`` is MuJoCo's order, ``xyzw`` is SciPy's and Eigen/Pinocchio's
  coefficient order. Every conversion between them goes through this module.
* 6-D rotation (Zhou et al. 2019): the first two **columns** of the rotation matrix,
  ``[r11 r21 r31 r12 r22 r32]``; back to a matrix by Gram-Schmidt.
* 9-D grasp pose: ``[x, y, z, r6]``; a 4x4 homogeneous transform otherwise.
* A parallel-jaw grasp is symmetric under a 180-degree rotation about its approach axis,
  the +z axis of the tcp frame: :func:`grasp_rotation_distance` treats both as one grasp.

All functions accept a single item or a batch (leading dimensions) and are pure numpy.
"""

from __future__ import annotations

import math

import numpy as np

from dynamoma.kinematics.checks import all_finite

__all__ = [
    "FLIP_Z",
    "skew",
    "so3_exp",
    "so3_log",
    "matrix_to_r6",
    "r6_to_matrix",
    "quat_wxyz_to_xyzw",
    "quat_xyzw_to_wxyz",
    "quat_to_matrix",
    "matrix_to_quat",
    "rotation_distance",
    "grasp_rotation_distance",
    "align_grasp_flip",
    "pose9_to_matrix",
    "matrix_to_pose9",
    "make_transform",
    "invert_transform",
    "grasp_distance",
    "rot_z",
]

#: Rotation by 180 degrees about z: right-multiplying a grasp rotation by it gives the
#: same parallel-jaw grasp with the fingers swapped.
FLIP_Z = np.diag([-1.0, -1.0, 1.0])
_EYE3 = np.eye(3)
_EYE3.setflags(write=False)
_np_sin, _np_cos, _np_arccos = np.sin, np.cos, np.arccos
_ROW_0001 = np.array([0.0, 0.0, 0.0, 1.0])


def _as_float(x: np.ndarray, name: str, trailing: tuple[int, ...], check: bool = True) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if not check:  # hot paths on arrays the caller made itself: the checks cost more than the arithmetic
        return a
    if a.shape[a.ndim - len(trailing):] != trailing:
        raise ValueError(f"{name} must have trailing shape {trailing}, got {a.shape}")
    if not all_finite(a):
        raise ValueError(f"{name} contains NaN or inf")
    return a


def rot_z(theta: float | np.ndarray) -> np.ndarray:
    """Rotation matrix (or batch) about z by ``theta`` radians."""
    t = np.asarray(theta, dtype=float)
    c, s = np.cos(t), np.sin(t)
    out = np.zeros(t.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1] = c, -s
    out[..., 1, 0], out[..., 1, 1] = s, c
    out[..., 2, 2] = 1.0
    return out


def skew(w: np.ndarray, check: bool = True) -> np.ndarray:
    """Skew-symmetric matrix ``[w]_x`` so that ``skew(w) @ v == cross(w, v)``."""
    w = _as_float(w, "w", (3,), check)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def so3_exp(w: np.ndarray, check: bool = True) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (axis * angle, radians), Rodrigues.
    ``check=False`` skips the input checks (here and in the functions below that take it)."""
    w = _as_float(w, "w", (3,), check)
    if w.shape == (3,):  # one rotation (most calls): the same arithmetic on Python floats
        return _so3_exp_one(w)
    theta = np.sqrt(np.add.reduce(w * w, axis=-1))[..., None, None]  # np.linalg.norm's numbers
    K = skew(w, check=False)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return _EYE3 + a * K + b * (K @ K)


def _so3_exp_one(w: np.ndarray) -> np.ndarray:
    """:func:`so3_exp` of one rotation vector, operation for operation: ``K @ K`` by numpy's
    matmul (its rounding, fused or not, is numpy's), ``sin`` / ``cos`` by numpy's ufuncs
    (they need not round as ``math``'s do), the rest on Python floats in numpy's order."""
    w0, w1, w2 = w.tolist()
    t = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    K = np.array(((0.0, -w2, w1), (w2, 0.0, -w0), (-w1, w0, 0.0)))
    (k00, k01, k02), (k10, k11, k12), (k20, k21, k22) = (K @ K).tolist()
    if t < 1e-8:
        a, b = 1.0 - t * t / 6.0, 0.5 - t * t / 24.0
    else:
        a, b = float(_np_sin(t)) / t, (1.0 - float(_np_cos(t))) / (t * t)
    return np.array((
        (1.0 + a * 0.0 + b * k00, 0.0 + a * -w2 + b * k01, 0.0 + a * w1 + b * k02),
        (0.0 + a * w2 + b * k10, 1.0 + a * 0.0 + b * k11, 0.0 + a * -w0 + b * k12),
        (0.0 + a * -w1 + b * k20, 0.0 + a * w0 + b * k21, 1.0 + a * 0.0 + b * k22),
    ))


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, angle in [0, pi]) of the rotation matrix ``R``."""
    R = _as_float(R, "R", (3, 3))
    if R.shape == (3, 3):
        out = _so3_log_one(R)
        if out is not None:
            return out
    m = R.reshape(-1, 3, 3)
    cos = np.clip((np.trace(m, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    vee = 0.5 * np.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], -1)
    small = theta < 1e-6
    scale = np.where(small, 1.0 + theta**2 / 6.0, theta / np.sin(np.where(small, 1.0, theta)))
    out = vee * scale[:, None]
    # Near pi, sin(theta) ~ 0 loses the axis: read it from the symmetric part instead,
    # n n^T = (sym(R) - cos I) / (1 - cos).
    for i in np.nonzero(theta > np.pi - 1e-3)[0]:
        B = (0.5 * (m[i] + m[i].T) - cos[i] * np.eye(3)) / (1.0 - cos[i])
        k = int(np.argmax(np.diag(B)))
        n = B[:, k] / np.sqrt(B[k, k])
        if np.dot(n, vee[i]) < 0:
            n = -n
        out[i] = n * theta[i]
    return out.reshape(R.shape[:-2] + (3,))


def _so3_log_one(R: np.ndarray) -> np.ndarray | None:
    """:func:`so3_log` of one rotation, operation for operation (``arccos`` and ``sin`` by
    numpy's ufuncs); ``None`` near pi, where the batch code's axis recovery applies."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R.tolist()
    cos = min(max((m00 + m11 + m22 - 1.0) / 2.0, -1.0), 1.0)
    theta = float(_np_arccos(cos))
    if theta > np.pi - 1e-3:
        return None
    scale = 1.0 + theta * theta / 6.0 if theta < 1e-6 else theta / float(_np_sin(theta))
    return np.array((0.5 * (m21 - m12) * scale, 0.5 * (m02 - m20) * scale, 0.5 * (m10 - m01) * scale))


def matrix_to_r6(R: np.ndarray, check: bool = True) -> np.ndarray:
    """6-D rotation ``[r11 r21 r31 r12 r22 r32]`` (first two columns) of ``R`` (..., 3, 3)."""
    R = _as_float(R, "R", (3, 3), check)
    if R.ndim == 2:
        return R.T[:2].ravel()  # a copy: R.T is not contiguous
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def r6_to_matrix(r6: np.ndarray, eps: float = 1e-9, check: bool = True) -> np.ndarray:
    """Rotation matrix from a 6-D rotation by Gram-Schmidt (Zhou et al. 2019).

    Raises ``ValueError`` if the two 3-vectors are (nearly) zero or parallel, which has no
    rotation.
    """
    r6 = _as_float(r6, "r6", (6,), check)
    if r6.size == 6:  # one rotation (most calls): the same arithmetic on Python floats
        return _r6_one(r6, eps, check).reshape(r6.shape[:-1] + (3, 3))
    x, y = r6_columns(r6, eps, check)
    out = np.empty(r6.shape[:-1] + (3, 3))
    out[..., 0] = x
    out[..., 1] = y
    # x cross y, written out: np.cross and np.stack cost more than the arithmetic on small batches
    x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
    y0, y1, y2 = y[..., 0], y[..., 1], y[..., 2]
    out[..., 0, 2] = x1 * y2 - x2 * y1
    out[..., 1, 2] = x2 * y0 - x0 * y2
    out[..., 2, 2] = x0 * y1 - x1 * y0
    return out


def r6_columns(r6: np.ndarray, eps: float = 1e-9, check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The first two columns ``(x, y)`` (..., 3) of :func:`r6_to_matrix` (a batch of 6-D
    rotations, not checked for shape), without the third."""
    a, b = r6[..., :3], r6[..., 3:]
    # Norms as np.linalg.norm computes them (the same numbers, without its Python wrapper).
    na = np.sqrt(np.add.reduce(a * a, axis=-1, keepdims=True))
    if check and (na < eps).any():
        raise ValueError("6-D rotation has a zero first column")
    x = a / na
    b = b - np.add.reduce(x * b, axis=-1, keepdims=True) * x
    nb = np.sqrt(np.add.reduce(b * b, axis=-1, keepdims=True))
    if check and (nb < eps).any():
        raise ValueError("6-D rotation columns are parallel")
    return x, b / nb


def _r6_one(r6: np.ndarray, eps: float, check: bool) -> np.ndarray:
    """:func:`r6_to_matrix` of one 6-D rotation, operation for operation (numpy sums three
    numbers left to right too), so the same numbers to the last bit."""
    a0, a1, a2, b0, b1, b2 = r6.reshape(6).tolist()
    na = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if check and na < eps:
        raise ValueError("6-D rotation has a zero first column")
    x0, x1, x2 = a0 / na, a1 / na, a2 / na
    d = x0 * b0 + x1 * b1 + x2 * b2
    b0, b1, b2 = b0 - d * x0, b1 - d * x1, b2 - d * x2
    nb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    if check and nb < eps:
        raise ValueError("6-D rotation columns are parallel")
    y0, y1, y2 = b0 / nb, b1 / nb, b2 / nb
    return np.array(((x0, y0, x1 * y2 - x2 * y1), (x1, y1, x2 * y0 - x0 * y2), (x2, y2, x0 * y1 - x1 * y0)))


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """Reorder a MuJoCo quaternion (w, x, y, z) to SciPy/Eigen order (x, y, z, w)."""
    q = _as_float(q, "quaternion", (4,))
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """Reorder a SciPy/Eigen quaternion (x, y, z, w) to MuJoCo order (w, x, y, z)."""
    q = _as_float(q, "quaternion", (4,))
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def quat_to_matrix(q: np.ndarray, order: str = "wxyz") -> np.ndarray:
    """Rotation matrix of a quaternion in ``order`` ``"wxyz"`` (MuJoCo) or ``"xyzw"`` (SciPy).

    The quaternion is normalised first; a zero quaternion raises ``ValueError``.
    """
    if order not in ("wxyz", "xyzw"):
        raise ValueError(f"unknown quaternion order {order!r}; use 'wxyz' or 'xyzw'")
    q = _as_float(q, "quaternion", (4,))
    if order == "xyzw":
        q = quat_xyzw_to_wxyz(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise ValueError("zero quaternion has no rotation")
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quat_wxyz_of(a: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of one 3x3 rotation matrix ``a``, without input
    checks (the hot-path form of :func:`matrix_to_quat`; Shepperd's method: the numerically
    largest pivot)."""
    t = (a[0, 0] + a[1, 1]) + a[2, 2]
    if t > 0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = [0.25 * s, (a[2, 1] - a[1, 2]) / s, (a[0, 2] - a[2, 0]) / s, (a[1, 0] - a[0, 1]) / s]
    elif a[0, 0] > a[1, 1] and a[0, 0] > a[2, 2]:
        s = 2.0 * math.sqrt(1.0 + a[0, 0] - a[1, 1] - a[2, 2])
        q = [(a[2, 1] - a[1, 2]) / s, 0.25 * s, (a[0, 1] + a[1, 0]) / s, (a[0, 2] + a[2, 0]) / s]
    elif a[1, 1] > a[2, 2]:
        s = 2.0 * math.sqrt(1.0 + a[1, 1] - a[0, 0] - a[2, 2])
        q = [(a[0, 2] - a[2, 0]) / s, (a[0, 1] + a[1, 0]) / s, 0.25 * s, (a[1, 2] + a[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + a[2, 2] - a[0, 0] - a[1, 1])
        q = [(a[1, 0] - a[0, 1]) / s, (a[0, 2] + a[2, 0]) / s, (a[1, 2] + a[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= math.sqrt(q.dot(q))
    return q if q[0] >= 0 else -q


def matrix_to_quat(R: np.ndarray, order: str = "wxyz") -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix, in ``order`` ``"wxyz"`` or ``"xyzw"``."""
    if order not in ("wxyz", "xyzw"):
        raise ValueError(f"unknown quaternion order {order!r}; use 'wxyz' or 'xyzw'")
    R = _as_float(R, "R", (3, 3))
    m = R.reshape(-1, 3, 3)
    out = np.stack([quat_wxyz_of(a) for a in m]).reshape(R.shape[:-2] + (4,))
    return quat_wxyz_to_xyzw(out) if order == "xyzw" else out


def rotation_distance(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic distance on SO(3), in radians in [0, pi], between ``Ra`` and ``Rb``."""
    Ra = _as_float(Ra, "Ra", (3, 3))
    Rb = _as_float(Rb, "Rb", (3, 3))
    # Trace of Ra^T Rb without forming the product.
    tr = np.sum(Ra * Rb, axis=(-2, -1))
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def grasp_rotation_distance(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Rotation distance (rad) between two parallel-jaw grasps, symmetric about approach +z.

    ``min(d(Ra, Rb), d(Ra, Rb @ Rz(pi)))``: a grasp and its 180-degree flip about the
    approach axis are the same grasp. Batches broadcast.
    """
    Ra = _as_float(Ra, "Ra", (3, 3))
    Rb = _as_float(Rb, "Rb", (3, 3))
    # Column dot products c_i = Ra[:, i] . Rb[:, i]: trace(Ra^T Rb) = c0 + c1 + c2 and
    # the flip negates the first two columns: trace(Ra^T Rb Rz(pi)) = c2 - c0 - c1.
    c = np.sum(Ra * Rb, axis=-2)
    tr = np.maximum(c.sum(-1), c[..., 2] - c[..., 0] - c[..., 1])
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def align_grasp_flip(R: np.ndarray, R_ref: np.ndarray, check: bool = True) -> np.ndarray:
    """Of ``R`` and ``R @ FLIP_Z`` (the same parallel-jaw grasp), the one closer to ``R_ref``.

    Batches broadcast; ties keep ``R``.
    """
    R = _as_float(R, "R", (3, 3), check)
    R_ref = _as_float(R_ref, "R_ref", (3, 3), check)
    # trace(R_ref^T R) vs trace(R_ref^T R Rz(pi)): the flip negates the first two columns.
    c = np.sum(R * R_ref, axis=-2)
    flip = c[..., 2] - c[..., 0] - c[..., 1] > c.sum(-1)
    return np.where(flip[..., None, None], R @ FLIP_Z, R)


def make_transform(R: np.ndarray, p: np.ndarray, check: bool = True) -> np.ndarray:
    """4x4 homogeneous transform (or batch) from rotation ``R`` and translation ``p`` (m)."""
    R = _as_float(R, "R", (3, 3), check)
    p = _as_float(p, "p", (3,), check)
    if R.ndim == 2 and p.ndim == 1:  # one transform: skip the broadcasting
        T = np.empty((4, 4))
        T[:3, :3] = R
        T[:3, 3] = p
        T[3] = _ROW_0001
        return T
    shape = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T: np.ndarray, check: bool = True) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (or batch)."""
    T = _as_float(T, "T", (4, 4), check)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -(Rt @ T[..., :3, 3:4])[..., 0], check)


def pose9_to_matrix(g: np.ndarray, check: bool = True) -> np.ndarray:
    """4x4 transform from a 9-D grasp pose ``[x, y, z, r6]`` (batch allowed)."""
    g = _as_float(g, "9-D pose", (9,), check)
    return make_transform(r6_to_matrix(g[..., 3:], check=check), g[..., :3], check)


def matrix_to_pose9(T: np.ndarray, check: bool = True) -> np.ndarray:
    """9-D grasp pose ``[x, y, z, r6]`` of a 4x4 transform (batch allowed)."""
    T = _as_float(T, "T", (4, 4), check)
    return np.concatenate([T[..., :3, 3], matrix_to_r6(T[..., :3, :3], check)], axis=-1)


def grasp_distance(Ta: np.ndarray, Tb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and symmetric rotation (rad) distance between two grasp transforms."""
    Ta = _as_float(Ta, "Ta", (4, 4))
    Tb = _as_float(Tb, "Tb", (4, 4))
    dp = np.linalg.norm(Ta[..., :3, 3] - Tb[..., :3, 3], axis=-1)
    return dp, grasp_rotation_distance(Ta[..., :3, :3], Tb[..., :3, :3])
