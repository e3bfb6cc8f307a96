"""Depth to point cloud, intrinsics, normals, the z-buffer renderer."""

import numpy as np
import pytest
import trimesh

from dynamoma.kinematics.rotations import make_transform, rot_z
from dynamoma.perception.pointcloud import (
    PinholeIntrinsics,
    depth_to_points,
    estimate_normals,
    project_points,
    render_depth,
    voxel_downsample,
)


def test_intrinsics_from_fov():
    K = PinholeIntrinsics.from_fov(128, 96, 58.0)
    assert K.fy == pytest.approx(48 / np.tan(np.radians(29)))
    assert K.fx == K.fy and (K.cx, K.cy) == (63.5, 47.5)
    assert K.fovy_deg == pytest.approx(58.0)
    assert K.fovx_deg == pytest.approx(np.degrees(2 * np.arctan(64 / K.fx)))
    assert K.fovx_deg > 58.0
    with pytest.raises(ValueError):
        PinholeIntrinsics.from_fov(128, 96, 0.0)
    with pytest.raises(ValueError):
        PinholeIntrinsics(0, 96, 100, 100, 50, 50)


def test_plane_back_projects_and_reprojects_to_its_pixels():
    K = PinholeIntrinsics.from_fov(40, 30, 60.0)
    depth = np.full((30, 40), 1.5)
    pc = depth_to_points(depth, K)
    assert len(pc) == 1200 and np.allclose(pc.points_camera[:, 2], 1.5)
    u, v, z = project_points(pc.points_camera, K)
    assert np.allclose(u, pc.pixels[:, 1]) and np.allclose(v, pc.pixels[:, 0]) and np.allclose(z, 1.5)
    # The optical centre's pixel is on the axis; right / down are +x / +y.
    right = pc.points_camera[(pc.pixels[:, 0] == 15) & (pc.pixels[:, 1] == 39)][0]
    down = pc.points_camera[(pc.pixels[:, 0] == 29) & (pc.pixels[:, 1] == 20)][0]
    assert right[0] > 0 and down[1] > 0


def test_invalid_depths_are_dropped_and_never_become_nan():
    K = PinholeIntrinsics.from_fov(8, 6, 60.0)
    depth = np.full((6, 8), 2.0)
    depth[0, 0], depth[1, 1], depth[2, 2], depth[3, 3], depth[4, 4] = np.nan, np.inf, 0.0, -1.0, 5.0
    pc = depth_to_points(depth, K, max_depth=4.0)
    assert len(pc) == 48 - 5
    assert np.all(np.isfinite(pc.points_camera))
    assert not np.any(np.all(pc.pixels == [4, 4], axis=1))
    all_bad = depth_to_points(np.full((6, 8), np.nan), K)
    assert all_bad.points_camera.shape == (0, 3)


def test_mask_selects_the_target_and_world_frame_is_applied():
    K = PinholeIntrinsics.from_fov(8, 6, 60.0)
    depth = np.full((6, 8), 1.0)
    mask = np.zeros((6, 8), bool)
    mask[2:4, 3:5] = True
    T = make_transform(rot_z(np.pi / 2), np.array([1.0, 2.0, 3.0]))
    pc = depth_to_points(depth, K, mask, T_world_camera=T)
    assert len(pc) == 4
    assert np.allclose(pc.points_world, pc.points_camera @ T[:3, :3].T + T[:3, 3])
    empty = depth_to_points(depth, K, np.zeros((6, 8), bool), T_world_camera=T)
    assert len(empty) == 0 and empty.points_world.shape == (0, 3)
    with pytest.raises(ValueError, match="mask shape"):
        depth_to_points(depth, K, np.ones((5, 8), bool))
    with pytest.raises(ValueError, match="does not match"):
        depth_to_points(np.ones((5, 8)), K)


def test_normals_of_a_plane_face_the_viewpoint():
    rng = np.random.default_rng(0)
    p = np.c_[rng.uniform(-0.1, 0.1, (400, 2)), np.full(400, 0.5)]
    n = estimate_normals(p, k=10, viewpoint=np.zeros(3))
    assert np.allclose(n, [0, 0, -1], atol=1e-6)
    n2 = estimate_normals(p, k=10, viewpoint=np.array([0, 0, 1.0]))
    assert np.allclose(n2, [0, 0, 1], atol=1e-6)
    with pytest.raises(ValueError):
        estimate_normals(p[:2])


def test_render_depth_of_a_box_sees_its_front_face_only():
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    pts, face = trimesh.sample.sample_surface(box, 60000, seed=0)
    nrm = box.face_normals[face]
    K = PinholeIntrinsics.from_fov(64, 48, 45.0)
    cam = pts + np.array([0, 0, 0.5])  # box centre 0.5 m in front of the camera
    depth = render_depth(cam, K, nrm)
    assert depth[24, 32] == pytest.approx(0.45, abs=1e-9)
    seen = depth[depth > 0]
    assert np.all(seen >= 0.45 - 1e-9) and np.all(seen <= 0.45 + 1e-9)  # face-on: only the front face


def test_voxel_downsample_keeps_one_point_per_voxel():
    p = np.array([[0.0, 0, 0], [0.001, 0, 0], [0.011, 0, 0], [0.0, 0.02, 0]])
    idx = voxel_downsample(p, 0.01)
    assert list(idx) == [0, 2, 3]
    assert len(voxel_downsample(p, 0.01, max_points=2, rng=np.random.default_rng(0))) == 2
    assert len(voxel_downsample(np.zeros((0, 3)), 0.01)) == 0
