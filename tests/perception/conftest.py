"""Shared synthetic scenes for the perception tests (small trimesh shapes, no YCB)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from dynamoma.kinematics.rotations import invert_transform, make_transform, so3_exp
from dynamoma.perception.annotations import AnnotationConfig, annotate_mesh, sample_surface
from dynamoma.perception.pointcloud import PinholeIntrinsics, depth_to_points, render_depth, transform_points

BOX_EXTENTS = np.array([0.05, 0.07, 0.12])
CYL_RADIUS, CYL_HEIGHT = 0.03, 0.10


@pytest.fixture(scope="session")
def box_mesh():
    return trimesh.creation.box(BOX_EXTENTS)


@pytest.fixture(scope="session")
def cylinder_mesh():
    return trimesh.creation.cylinder(radius=CYL_RADIUS, height=CYL_HEIGHT, sections=64)


@pytest.fixture(scope="session")
def box_annotations(box_mesh):
    return annotate_mesh(box_mesh, AnnotationConfig(), seed=0, name="box")


@pytest.fixture(scope="session")
def cylinder_annotations(cylinder_mesh):
    return annotate_mesh(cylinder_mesh, AnnotationConfig(), seed=0, name="cylinder")


def camera_looking_at_origin(yaw_deg: float, pitch_deg: float = 0.0, distance: float = 0.45) -> np.ndarray:
    """T_world_camera of an optical camera (z forward) looking at the world origin."""
    R = so3_exp(np.array([0.0, np.radians(yaw_deg), 0.0])) @ so3_exp(np.array([np.radians(pitch_deg), 0.0, 0.0]))
    return make_transform(R, -distance * R[:, 2])


def partial_view(mesh, T_world_camera: np.ndarray, intrinsics: PinholeIntrinsics | None = None,
                 n_samples: int = 150_000, seed: int = 0):
    """Depth image, mask and camera-frame cloud of ``mesh`` (world frame) seen by the camera."""
    K = intrinsics or PinholeIntrinsics.from_fov(320, 240, 58.0)
    pts, nrm = sample_surface(mesh, n_samples, np.random.default_rng(seed))
    T_cw = invert_transform(T_world_camera)
    depth = render_depth(transform_points(pts, T_cw), K, nrm @ T_cw[:3, :3].T)
    mask = depth > 0
    cloud = depth_to_points(depth, K, mask, T_world_camera=T_world_camera)
    return depth, mask, cloud, K


@pytest.fixture(scope="session")
def synth():
    """Namespace of helper functions for tests."""

    class S:
        camera_looking_at_origin = staticmethod(camera_looking_at_origin)
        partial_view = staticmethod(partial_view)

    return S
