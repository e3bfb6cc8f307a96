"""The ray-cast wrist camera against MuJoCo's OpenGL renderer and brute-force mj_multiRay.

Tolerances (measured on 200 frames each of the mug and the sugar box moving from 1.5 to
0.3 m, see ``docs/wrist_camera.md``): depth agrees with OpenGL to ~1e-7 m (OpenGL's float32
depth buffer); OpenGL snaps vertices to a sub-pixel grid, so at the cracks of the open YCB
scans a pixel centre now and then falls through on one side and not on the other: at most
one pixel per frame differed (mask IoU >= 0.98 on masks of 50 pixels); the test allows two.
Against ``mj_multiRay`` through every pixel the result is the same to 1e-9 m and the pixel.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import trimesh

from dynamoma.kinematics import RobotModel
from dynamoma.kinematics.rotations import make_transform, so3_exp
from dynamoma.perception.objects import get_object
from dynamoma.perception.pointcloud import PinholeIntrinsics
from dynamoma.sim import depth as depth_module
from dynamoma.sim.depth import RayCastCamera, housing_body
from dynamoma.sim.world import World

OBJECT = "025_mug"  # an open scan (not watertight), 16,384 triangles


class _Still:
    """An object standing still at the 4x4 pose ``T``."""

    def __init__(self, T: np.ndarray) -> None:
        self.T = T

    def pose(self, t: float) -> np.ndarray:
        return self.T


@pytest.fixture(scope="module")
def robot():
    return RobotModel.shipped()


@pytest.fixture(scope="module")
def world(robot):
    info = get_object(OBJECT)
    lo, hi = trimesh.load(info.mesh_path).bounds
    w = World(robot, info.mesh_path, object_center=(lo + hi) / 2, render_size=(160, 96))
    yield w
    w.close()


def _place(robot, world, pixel, distance, rotvec=(0.3, 0.5, 0.1)):
    """Put the object's centre ``distance`` m deep (z) behind image point ``pixel`` (u, v)."""
    q = robot.ready()
    T_cam = robot.pose("camera_optical", q)
    K = PinholeIntrinsics.from_fov(160, 96, robot.camera.fovy_deg)
    ray = np.array([(pixel[0] - K.cx) / K.fx, (pixel[1] - K.cy) / K.fy, 1.0])
    p = T_cam[:3, 3] + T_cam[:3, :3] @ ray * distance
    world.reset(q, _Still(make_transform(so3_exp(np.array(rotvec, float)), p)))


# (image point of the object's centre, depth (m)): near, far, behind the left finger, cut
# by the image's left edge.
SCENES = {
    "near": ((80, 40), 0.3),
    "far": ((70, 50), 1.4),
    "behind_finger": ((52, 80), 0.3),
    "out_of_view": ((2, 45), 0.45),
}


@pytest.mark.parametrize("scene", list(SCENES))
def test_raycast_agrees_with_opengl(robot, world, scene):
    pixel, distance = SCENES[scene]
    _place(robot, world, pixel, distance)
    fast = world.render_wrist()
    gl = world.render_wrist(method="egl")
    assert fast.depth.shape == gl.depth.shape == (96, 160) and fast.mask.dtype == bool
    both = (fast.depth > 0) & (gl.depth > 0)
    dz = np.abs(fast.depth - gl.depth)[both]
    assert np.median(dz) < 1e-5 and np.mean(dz > 1e-3) < 1e-3
    assert np.count_nonzero((fast.depth > 0) != (gl.depth > 0)) <= 2
    assert gl.mask.sum() >= 20
    assert np.count_nonzero(fast.mask != gl.mask) <= 2
    assert (fast.mask & gl.mask).sum() / (fast.mask | gl.mask).sum() >= 0.95
    assert np.all(fast.depth[fast.mask] > 0)
    v, u = np.nonzero(fast.mask)
    if scene == "behind_finger":  # something nearer than the object inside its footprint
        box = fast.depth[v.min() : v.max() + 1, u.min() : u.max() + 1]
        assert np.any((box > 0) & (box < fast.depth[fast.mask].min() - 0.05))
    if scene == "out_of_view":
        assert u.min() == 0
    if scene == "far":
        assert np.median(fast.depth[fast.mask]) == pytest.approx(distance, abs=0.08)


def _brute_force(world, cam: RayCastCamera):
    """mj_multiRay through every pixel centre: depth along the optical axis and geom ids."""
    m, d = world.model, world.data
    T = world.site_pose("camera")
    K = cam.intrinsics
    u, v = np.meshgrid(np.arange(K.width, dtype=float), np.arange(K.height, dtype=float))
    dirs = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1).reshape(-1, 3)
    vec = np.ascontiguousarray(dirs @ T[:3, :3].T).reshape(-1)
    n = len(dirs)
    gid, dist = np.empty(n, np.int32), np.empty(n)
    mujoco.mj_multiRay(m, d, T[:3, 3].copy(), vec, cam.geomgroup, 1, cam.body_exclude, gid, dist, None, n, 100.0)
    ok = (dist >= cam.near) & (dist <= cam.far)
    return np.where(ok, dist, 0.0).reshape(K.height, K.width), np.where(ok, gid, -1).reshape(K.height, K.width)


@pytest.mark.parametrize("scene", ["near", "behind_finger"])
def test_raycast_equals_a_ray_through_every_pixel(robot, world, scene, monkeypatch):
    _place(robot, world, *SCENES[scene])
    T = world.site_pose("camera")
    m = world.model
    cam = RayCastCamera(m, PinholeIntrinsics.from_fov(160, 96, robot.camera.fovy_deg), robot.camera.near,
                        robot.camera.far, camera_body=int(m.cam_bodyid[world._cam]),
                        body_exclude=housing_body(m, world.data, T[:3, 3]))
    ref_depth, ref_geom = _brute_force(world, cam)
    depth, geom = cam.render(world.data, T)
    assert np.abs(depth - ref_depth).max() < 1e-9 and np.array_equal(geom, ref_geom)
    # The ray-cast fallback for meshes (used when rasterising would not pay) agrees too.
    monkeypatch.setattr(depth_module, "_MAX_RASTER_OVERDRAW", 0.0)
    depth2, geom2 = cam.render(world.data, T)
    assert np.abs(depth2 - ref_depth).max() < 1e-9 and np.array_equal(geom2, ref_geom)


def test_the_camera_housing_is_found_on_the_camera_mount(robot, world):
    _place(robot, world, *SCENES["near"])
    m = world.model
    body = housing_body(m, world.data, world.site_pose("camera")[:3, 3])
    mount = [int(m.cam_bodyid[world._cam])]
    while mount[-1] != 0:
        mount.append(int(m.body_parentid[mount[-1]]))
    assert body in mount[:-1]  # a body the camera hangs from, not the world
    assert housing_body(m, world.data, np.array([50.0, 50.0, 50.0])) == -1


def test_a_frame_is_deterministic(robot, world):
    _place(robot, world, *SCENES["behind_finger"])
    a, b = world.render_wrist(), world.render_wrist()
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.mask, b.mask) and a.rgb is None
    info = get_object(OBJECT)
    lo, hi = trimesh.load(info.mesh_path).bounds
    other = World(robot, info.mesh_path, object_center=(lo + hi) / 2, render_size=(160, 96))
    other.reset(robot.ready(), world.motion)
    c = other.render_wrist()
    assert np.array_equal(a.depth, c.depth) and np.array_equal(a.mask, c.mask)
    other.close()


def test_rgb_comes_with_the_fast_depth_and_methods_are_checked(robot, world):
    _place(robot, world, *SCENES["near"])
    frame = world.render_wrist(rgb=True)
    assert frame.rgb.shape == (96, 160, 3) and frame.rgb.dtype == np.uint8
    assert np.array_equal(frame.depth, world.render_wrist().depth)
    with pytest.raises(ValueError, match="method"):
        world.render_wrist(method="vulkan")
    with pytest.raises(ValueError, match="depth_method"):
        World(robot, get_object(OBJECT).mesh_path, depth_method="vulkan")


def test_camera_rejects_a_bad_range(world):
    K = PinholeIntrinsics.from_fov(16, 12, 58.0)
    with pytest.raises(ValueError, match="near"):
        RayCastCamera(world.model, K, 0.5, 0.1)


def test_every_geom_kind_matches_rays_in_a_synthetic_scene(tmp_path):
    """A small finite plane, a box, a sphere, a capsule, a cylinder and meshes (one in front,
    one crossing the camera plane) seen from a free camera: the same as mj_multiRay."""
    mesh = tmp_path / "ico.stl"
    trimesh.creation.icosphere(subdivisions=3, radius=0.1).export(mesh)
    rod = tmp_path / "rod.stl"
    trimesh.creation.box(extents=[0.04, 0.04, 1.2]).export(rod)
    spec = mujoco.MjSpec()
    spec.add_mesh(name="ico", file=str(mesh))
    spec.add_mesh(name="rod", file=str(rod))
    wb = spec.worldbody
    wb.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.6, 0.4, 0.1])
    wb.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.05, 0.08], pos=[0.2, 0.1, 0.1], euler=[0.3, 0.2, 0.5])
    wb.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.07, 0, 0], pos=[-0.2, 0.1, 0.1])
    wb.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.04, 0.1, 0], pos=[0.0, -0.25, 0.1], euler=[1.2, 0, 0])
    wb.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.05, 0.06, 0], pos=[-0.3, -0.2, 0.06])
    wb.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="ico", pos=[0.05, 0.0, 0.25])
    wb.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="rod", pos=[0.0, 0.3, 0.9], euler=[1.4, 0, 0])
    wb.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.05], pos=[0.3, -0.3, 0.05], rgba=[1, 1, 1, 0])
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    # Camera 1 m above, looking down and forward (optical frame: z forward, y down).
    z = np.array([0.0, 0.45, -1.0]) / np.linalg.norm([0.0, 0.45, -1.0])
    x = np.array([1.0, 0.0, 0.0])
    T = make_transform(np.stack([x, np.cross(z, x), z], axis=1), np.array([0.0, -0.35, 1.0]))
    K = PinholeIntrinsics.from_fov(96, 64, 70.0)
    cam = RayCastCamera(model, K, 0.05, 3.0)
    depth, geom = cam.render(data, T)
    u, v = np.meshgrid(np.arange(K.width, dtype=float), np.arange(K.height, dtype=float))
    dirs = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1).reshape(-1, 3)
    n = len(dirs)
    gid, dist = np.empty(n, np.int32), np.empty(n)
    mujoco.mj_multiRay(model, data, T[:3, 3].copy(), np.ascontiguousarray(dirs @ T[:3, :3].T).reshape(-1),
                       cam.geomgroup, 1, -1, gid, dist, None, n, 100.0)
    ok = (dist >= 0.05) & (dist <= 3.0)
    assert np.abs(depth.reshape(-1) - np.where(ok, dist, 0.0)).max() < 1e-9
    assert np.array_equal(geom.reshape(-1), np.where(ok, gid, -1))
    seen = set(np.unique(geom)) - {-1}
    assert seen >= set(range(7)) and 7 not in seen  # every visible geom, never the transparent box
    assert np.any(geom == -1)  # beyond the finite plane
