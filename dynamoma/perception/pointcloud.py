"""Depth images to point clouds, normals, voxel down-sampling (pure numpy / scipy).

Camera frame: OpenCV optical (z forward, x right, y down). A depth image holds the
*z-depth* of each pixel in metres (distance along the optical axis, not along the ray);
pixel ``(row v, column u)`` has its centre at image coordinates ``(u, v)``, so with
``PinholeIntrinsics.from_fov`` the principal point is the image centre
``((width - 1) / 2, (height - 1) / 2)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "PinholeIntrinsics",
    "PointCloud",
    "depth_to_points",
    "transform_points",
    "project_points",
    "render_depth",
    "voxel_downsample",
    "estimate_normals",
]


@dataclass(frozen=True)
class PinholeIntrinsics:
    """Pinhole camera: image ``width`` x ``height`` (pixels), focal lengths ``fx``, ``fy``
    and principal point ``cx``, ``cy`` (pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width} x {self.height}")
        if not (self.fx > 0 and self.fy > 0 and np.isfinite([self.cx, self.cy]).all()):
            raise ValueError("fx, fy must be positive and cx, cy finite")

    @classmethod
    def from_fov(cls, width: int, height: int, fovy_deg: float) -> "PinholeIntrinsics":
        """Square pixels, vertical field of view ``fovy_deg`` (MuJoCo's ``fovy``), centred."""
        if not 0 < fovy_deg < 180:
            raise ValueError(f"fovy_deg must be in (0, 180), got {fovy_deg}")
        f = 0.5 * height / np.tan(np.radians(fovy_deg) / 2)
        return cls(int(width), int(height), float(f), float(f), (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def fovx_deg(self) -> float:
        """Horizontal field of view (degrees)."""
        return float(np.degrees(2 * np.arctan(0.5 * self.width / self.fx)))

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view (degrees)."""
        return float(np.degrees(2 * np.arctan(0.5 * self.height / self.fy)))


@dataclass
class PointCloud:
    """Points of a depth image: ``points_camera`` (N, 3) in the camera frame,
    ``points_world`` (N, 3) when the camera pose was given (else ``None``), ``pixels``
    (N, 2) integer ``(row, column)`` of each point."""

    points_camera: np.ndarray
    points_world: np.ndarray | None
    pixels: np.ndarray

    def __len__(self) -> int:
        return int(self.points_camera.shape[0])

    @property
    def points(self) -> np.ndarray:
        """World points if available, else camera points."""
        return self.points_world if self.points_world is not None else self.points_camera


def transform_points(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to (N, 3) points."""
    T = np.asarray(T, float)
    if T.shape != (4, 4):
        raise ValueError(f"T must be 4x4, got {T.shape}")
    p = np.asarray(points, float).reshape(-1, 3)
    return p @ T[:3, :3].T + T[:3, 3]


def depth_to_points(
    depth: np.ndarray,
    intrinsics: PinholeIntrinsics,
    mask: np.ndarray | None = None,
    T_world_camera: np.ndarray | None = None,
    min_depth: float = 0.0,
    max_depth: float = np.inf,
    stride: int = 1,
) -> PointCloud:
    """Back-project a depth image (H, W) in metres to points.

    Pixels are kept where the depth is finite and in ``(min_depth, max_depth]`` (so 0,
    negative, NaN and inf depths are dropped as invalid) and, if given, ``mask`` (H, W,
    bool or 0/1, e.g. the target's segmentation) is set. ``stride`` > 1 keeps every
    ``stride``-th row and column. ``T_world_camera`` (4x4, camera pose in the world) adds
    world-frame points. An empty mask or an all-invalid image gives an empty cloud.
    """
    d = np.asarray(depth, dtype=float)
    if d.ndim != 2:
        raise ValueError(f"depth must be a 2-D image, got shape {d.shape}")
    if d.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth shape {d.shape} does not match intrinsics {(intrinsics.height, intrinsics.width)}")
    if stride < 1:
        raise ValueError("stride must be >= 1")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(d) & (d > max(min_depth, 0.0)) & (d <= max_depth)
    if mask is not None:
        mk = np.asarray(mask)
        if mk.shape != d.shape:
            raise ValueError(f"mask shape {mk.shape} does not match depth shape {d.shape}")
        valid &= mk.astype(bool)
    if stride > 1:
        sub = np.zeros_like(valid)
        sub[::stride, ::stride] = True
        valid &= sub
    v, u = np.nonzero(valid)
    z = d[v, u]
    x = (u - intrinsics.cx) / intrinsics.fx * z
    y = (v - intrinsics.cy) / intrinsics.fy * z
    pc = np.stack([x, y, z], axis=1)
    pw = transform_points(pc, T_world_camera) if T_world_camera is not None else None
    return PointCloud(pc, pw, np.stack([v, u], axis=1))


def project_points(points_camera: np.ndarray, intrinsics: PinholeIntrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel coordinates ``(u, v)`` (float, column and row) and depth ``z`` of camera points."""
    p = np.asarray(points_camera, float).reshape(-1, 3)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx * p[:, 0] / z + intrinsics.cx
        v = intrinsics.fy * p[:, 1] / z + intrinsics.cy
    return u, v, z


def render_depth(points_camera: np.ndarray, intrinsics: PinholeIntrinsics, normals_camera: np.ndarray | None = None,
                 splat: int = 1) -> np.ndarray:
    """A z-buffer depth image (H, W) of dense surface samples; 0 where nothing is seen.

    A light renderer for tests and benchmarks (no simulator): each sample writes its depth
    into its pixel (and the ``splat`` - 1 rings around it), the nearest wins. With normals,
    back-facing samples are culled first, which makes convex shapes exact even when the
    samples are sparse.
    """
    p = np.asarray(points_camera, float).reshape(-1, 3)
    if normals_camera is not None:
        n = np.asarray(normals_camera, float).reshape(-1, 3)
        p = p[np.sum(n * p, axis=1) < 0]
    p = p[p[:, 2] > 1e-6]
    u, v, z = project_points(p, intrinsics)
    ui, vi = np.round(u).astype(int), np.round(v).astype(int)
    H, W = intrinsics.height, intrinsics.width
    img = np.full(H * W, np.inf)
    r = max(int(splat), 1) - 1
    for du in range(-r, r + 1):
        for dv in range(-r, r + 1):
            uu, vv = ui + du, vi + dv
            ok = (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
            np.minimum.at(img, vv[ok] * W + uu[ok], z[ok])
    img[~np.isfinite(img)] = 0.0
    return img.reshape(H, W)


def voxel_downsample(points: np.ndarray, voxel: float, max_points: int | None = None,
                     rng: np.random.Generator | None = None) -> np.ndarray:
    """Indices of one point per occupied voxel (the first in input order), then at most
    ``max_points`` of them (a random subset from ``rng``, else evenly strided)."""
    p = np.asarray(points, float).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0, int)
    if voxel > 0:
        keys = np.floor((p - p.min(0)) / voxel).astype(np.int64)
        dims = keys.max(0) + 1
        lin = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
        _, idx = np.unique(lin, return_index=True)
        idx = np.sort(idx)
    else:
        idx = np.arange(len(p))
    if max_points is not None and len(idx) > max_points:
        if rng is not None:
            idx = np.sort(rng.choice(idx, size=max_points, replace=False))
        else:
            idx = idx[np.linspace(0, len(idx) - 1, max_points).astype(int)]
    return idx


def estimate_normals(points: np.ndarray, k: int = 10, viewpoint: np.ndarray | None = None,
                     tree: cKDTree | None = None, return_planarity: bool = False):
    """Unit normals (N, 3) by PCA over the ``k`` nearest neighbours.

    Oriented toward ``viewpoint`` (e.g. the camera centre, in the frame of ``points``)
    when given, else away from the centroid of the cloud (right for convex-ish objects).
    With ``return_planarity``, also returns (N,) ``1 - 3 * l0 / (l0 + l1 + l2)`` of the
    covariance eigenvalues ``l0 <= l1 <= l2``: 1 on a plane, 0 where the neighbourhood is
    isotropic (edges and corners have low values and unreliable normals).
    """
    p = np.asarray(points, float).reshape(-1, 3)
    n = len(p)
    if n < 3:
        raise ValueError(f"need at least 3 points to estimate normals, got {n}")
    k = int(min(max(k, 3), n))
    tree = tree or cKDTree(p)
    _, nb = tree.query(p, k=k)
    q = p[nb] - p[nb].mean(axis=1, keepdims=True)
    cov = np.matmul(q.transpose(0, 2, 1), q)
    lam, vec = np.linalg.eigh(cov)
    normals = vec[:, :, 0]
    ref = (np.asarray(viewpoint, float) - p) if viewpoint is not None else (p - p.mean(0))
    flip = np.sum(normals * ref, axis=1) < 0
    normals[flip] *= -1
    if return_planarity:
        planarity = np.clip(1.0 - 3.0 * lam[:, 0] / np.maximum(lam.sum(1), 1e-30), 0.0, 1.0)
        return normals, planarity
    return normals
