"""Depth and segmentation images of a pinhole camera without OpenGL: exact ray casting.

:class:`RayCastCamera` gives, per pixel, the *z-depth* (metres along the optical axis of
the OpenCV optical frame: z forward, x right, y down) of the nearest surface on the ray
through the pixel centre, and the id of the geom it belongs to. It sees what MuJoCo's
OpenGL renderer draws with its default options (geom groups 0-2; planes always;
transparent geoms skipped) and uses the renderer's pixel-centre convention: pixel
``(row v, column u)`` looks along ``((u - cx) / fx, (v - cy) / fy, 1)`` with the centred
intrinsics of :meth:`dynamoma.perception.pointcloud.PinholeIntrinsics.from_fov`.

Every pixel gets the nearest of five exact sources, each over the pixels that can see it:

* planes, in closed form over the whole image;
* geoms rigidly attached to the camera (same ``body_weldid``: the gripper's palm, the
  wrist), ray cast once on the first frame (some 20 ms) and cached, since they never
  move in the image (the cache assumes their sizes and colours stay as they were);
* boxes (the fingers), in closed form (slab test);
* mesh geoms wholly in front of the camera (the target object), rasterised with a
  z-buffer at the pixel centres (the depth of a triangle is exact there, as on a ray);
* every other geom (spheres, capsules, cylinders, height fields, meshes crossing the
  camera plane or too large on screen), by ``mujoco.mj_multiRay``, whose rays test the
  whole scene.

Every non-plane geom whose bounding sphere meets the view frustum is bounded by the
projection of its bounding box; a geom is only looked for inside that image rectangle.
The result equals ``mj_multiRay`` through every pixel (1e-9 m, same geom ids; see
``tests/sim/test_depth.py``) at about a quarter of its cost. Flexes and skins are
not seen.

Difference from the OpenGL depth buffer: OpenGL clips surfaces nearer than its near
plane (``model.vis.map.znear`` times the model extent, 5 cm here) and shows what lies
behind them; here the nearest surface always occludes, and a pixel whose nearest surface
is nearer than ``near`` gets no depth, as with a real depth sensor. The geoms of
``body_exclude`` (the camera's housing, see :func:`housing_body`) are never seen.
"""

from __future__ import annotations

import mujoco
import numpy as np

from dynamoma.perception.pointcloud import PinholeIntrinsics

__all__ = ["RayCastCamera", "housing_body", "DEFAULT_GEOMGROUP"]

#: Geom groups that MuJoCo's renderer draws by default (``mjvOption.geomgroup``).
DEFAULT_GEOMGROUP = (1, 1, 1, 0, 0, 0)

_PLANE, _BOX, _MESH, _HFIELD = (int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_BOX),
                                int(mujoco.mjtGeom.mjGEOM_MESH), int(mujoco.mjtGeom.mjGEOM_HFIELD))
# Corners of the unit box (bit k of the index: sign of axis k) and its 12 edges.
_CORNERS = np.array([[1.0 if i & 1 else -1.0, 1.0 if i & 2 else -1.0, 1.0 if i & 4 else -1.0] for i in range(8)])
_EDGES = np.array([(i, i | (1 << k)) for i in range(8) for k in range(3) if not i & (1 << k)])
#: Bounding boxes are clipped at this z (m) before projection: a surface nearer to the
#: camera plane than 1 mm only occludes pixels that other geoms' rays already cover.
_Z_CLIP = 1e-3
#: A mesh is ray cast instead of rasterised when its triangles' pixel bounding boxes add
#: up to more than this many times its image rectangle (large triangles close up).
_MAX_RASTER_OVERDRAW = 8.0


def _visible(model: mujoco.MjModel, g: int, geomgroup: np.ndarray, body_exclude: int) -> bool:
    """Whether ``mj_ray`` (and the renderer) can see geom ``g``: body, alpha, group."""
    if model.geom_bodyid[g] == body_exclude:
        return False
    mat = model.geom_matid[g]
    if (model.mat_rgba[mat, 3] if mat >= 0 else model.geom_rgba[g, 3]) == 0:
        return False
    if model.geom_type[g] in (_PLANE, _HFIELD):
        return True
    return bool(geomgroup[min(max(int(model.geom_group[g]), 0), 5)])


def _ray_geom(model: mujoco.MjModel, data: mujoco.MjData, g: int, pnt: np.ndarray, vec: np.ndarray) -> float:
    """Distance (in units of ``vec``) along one ray to geom ``g``, -1 if missed."""
    t = model.geom_type[g]
    if t == _MESH:
        return mujoco.mj_rayMesh(model, data, g, pnt, vec)
    if t == _HFIELD:
        return mujoco.mj_rayHfield(model, data, g, pnt, vec)
    return mujoco.mju_rayGeom(data.geom_xpos[g], data.geom_xmat[g], model.geom_size[g], pnt, vec, t)


def housing_body(model: mujoco.MjModel, data: mujoco.MjData, point: np.ndarray, margin: float = 1e-3) -> int:
    """The body of a geom whose bounding box (inflated by ``margin``, m) contains the world
    ``point`` (e.g. a camera's housing around its optical centre), or -1 if none."""
    p = np.asarray(point, float)
    for g in range(model.ngeom):
        if model.geom_type[g] in (_PLANE, _HFIELD):
            continue
        local = data.geom_xmat[g].reshape(3, 3).T @ (p - data.geom_xpos[g]) - model.geom_aabb[g, :3]
        if np.all(np.abs(local) <= model.geom_aabb[g, 3:] + margin):
            return int(model.geom_bodyid[g])
    return -1


class RayCastCamera:
    """Depth (m, along the optical axis) and geom ids of a pinhole camera (module doc).

    ``intrinsics``: image size and pinhole parameters (pixel-centre coordinates);
    ``near``, ``far``: valid depth range (m), outside of which a pixel gets depth 0 and
    geom -1; ``camera_body``: the body carrying the camera (its welded geoms are cached;
    -1: nothing is cached); ``geomgroup``: the six geom groups to see; ``body_exclude``:
    a body whose geoms are ignored (-1: none). Which geoms are seen, their sizes and the
    meshes are read from ``model`` here, once: build a new camera after changing them.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        intrinsics: PinholeIntrinsics,
        near: float,
        far: float,
        camera_body: int = -1,
        geomgroup: tuple[int, ...] = DEFAULT_GEOMGROUP,
        body_exclude: int = -1,
    ) -> None:
        if not 0.0 < near < far:
            raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
        self.model = model
        self.intrinsics = K = intrinsics
        self.near, self.far = float(near), float(far)
        self.geomgroup = np.asarray(geomgroup, np.uint8).reshape(6)
        self.body_exclude = int(body_exclude)
        u, v = np.meshgrid(np.arange(K.width, dtype=float), np.arange(K.height, dtype=float))
        # Ray of each pixel centre in the camera frame, scaled to unit z: the distance
        # along it is the z-depth.
        self._dirs = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
        self._dirs_t = np.ascontiguousarray(self._dirs.T)  # (3, N): R @ D is fast, D @ R.T is not
        self._reach = float(np.linalg.norm(self._dirs, axis=1).max())  # longest ray per metre of z
        self._cutoff = self.far * self._reach
        # Inward normals of the four side planes of the view frustum (camera frame), for
        # bounding-sphere culling.
        x0, x1 = (-0.5 - K.cx) / K.fx, (K.width - 0.5 - K.cx) / K.fx
        y0, y1 = (-0.5 - K.cy) / K.fy, (K.height - 0.5 - K.cy) / K.fy
        sides = np.array([[1.0, 0.0, -x0], [-1.0, 0.0, x1], [0.0, 1.0, -y0], [0.0, -1.0, y1]])
        self._sides = sides / np.linalg.norm(sides, axis=1, keepdims=True)
        seen = np.array([g for g in range(model.ngeom) if _visible(model, g, self.geomgroup, self.body_exclude)], int)
        planar = np.isin(model.geom_type[seen], (_PLANE, _HFIELD))
        self._planes = seen[model.geom_type[seen] == _PLANE]
        solids = seen[~planar]
        weld = model.body_weldid[camera_body] if camera_body >= 0 else -1
        rigid = model.body_weldid[model.geom_bodyid[solids]] == weld
        self._rigid, self._solids = solids[rigid], solids[~rigid]
        # Height fields are ray cast everywhere (no closed form, no bounding box here).
        self._hfields = seen[model.geom_type[seen] == _HFIELD]
        self._rigid_cache: tuple[np.ndarray, np.ndarray] | None = None
        self._meshes: dict[int, tuple[np.ndarray, tuple[np.ndarray, ...]]] = {}  # vertices (3, n), faces
        for g in self._solids[model.geom_type[self._solids] == _MESH]:
            mid = model.geom_dataid[g]
            va, fa = model.mesh_vertadr[mid], model.mesh_faceadr[mid]
            V = model.mesh_vert[va : va + model.mesh_vertnum[mid]].astype(float)
            F = model.mesh_face[fa : fa + model.mesh_facenum[mid]].astype(np.intp)
            self._meshes[int(g)] = (np.ascontiguousarray(V.T), tuple(np.ascontiguousarray(F[:, i]) for i in range(3)))

    # ------------------------------------------------------------------ geometry
    def _rects(self, data: mujoco.MjData, geoms: np.ndarray, R: np.ndarray, p: np.ndarray):
        """Geoms in view, each with the image rectangle ``(v0, v1, u0, u1)`` (pixel index
        ranges, ends excluded) that holds every pixel whose ray can meet its bounding box
        (clipped to ``_Z_CLIP <= z``), and whether that box lies wholly at ``z >= _Z_CLIP``.
        Geoms whose bounding sphere is out of the view frustum or beyond ``far`` are
        dropped first."""
        K = self.intrinsics
        if len(geoms) == 0:
            return []
        centre = (data.geom_xpos[geoms] - p) @ R  # (G, 3), camera frame
        rb = self.model.geom_rbound[geoms]
        seen = (centre[:, 2] + rb >= _Z_CLIP) & (centre[:, 2] - rb <= self.far)
        seen &= np.all(centre @ self._sides.T >= -rb[:, None], axis=1)
        geoms, centre = geoms[seen], centre[seen]
        if len(geoms) == 0:
            return []
        aabb = self.model.geom_aabb[geoms]
        corners = aabb[:, None, :3] + _CORNERS[None] * aabb[:, None, 3:]
        M = np.matmul(R.T[None], data.geom_xmat[geoms].reshape(-1, 3, 3))  # geom -> camera
        c = np.matmul(corners, M.transpose(0, 2, 1)) + centre[:, None, :]
        a, b = c[:, _EDGES[:, 0]], c[:, _EDGES[:, 1]]
        za, zb = a[..., 2] - _Z_CLIP, b[..., 2] - _Z_CLIP
        cross = za * zb < 0
        s = np.where(cross, za / np.where(cross, za - zb, 1.0), 0.0)
        pts = np.concatenate([c, a + s[..., None] * (b - a)], axis=1)
        ok = np.concatenate([c[..., 2] >= _Z_CLIP, cross], axis=1)
        z = np.where(ok, pts[..., 2], 1.0)
        uu, vv = K.fx * pts[..., 0] / z + K.cx, K.fy * pts[..., 1] / z + K.cy
        u0 = np.floor(np.where(ok, uu, np.inf).min(1)).clip(-1, K.width)
        u1 = np.ceil(np.where(ok, uu, -np.inf).max(1)).clip(-1, K.width)
        v0 = np.floor(np.where(ok, vv, np.inf).min(1)).clip(-1, K.height)
        v1 = np.ceil(np.where(ok, vv, -np.inf).max(1)).clip(-1, K.height)
        front = c[..., 2].min(1) >= _Z_CLIP
        out = []
        for i in range(len(geoms)):
            r = (max(int(v0[i]), 0), min(int(v1[i]) + 1, K.height), max(int(u0[i]), 0), min(int(u1[i]) + 1, K.width))
            if ok[i].any() and r[0] < r[1] and r[2] < r[3]:
                out.append((int(geoms[i]), r, bool(front[i])))
        return out

    def _planes_depth(self, data: mujoco.MjData, R: np.ndarray, p: np.ndarray, depth: np.ndarray,
                      geom: np.ndarray) -> None:
        """Nearest plane along every pixel's ray (front faces within the plane's size, as
        ``mj_ray``), into ``depth`` / ``geom`` (flat) where nearer. Hits beyond ``far``
        are dropped: whatever they hide is beyond ``far`` too."""
        for g in self._planes:
            Rg = data.geom_xmat[g].reshape(3, 3)
            Rcg = R.T @ Rg  # plane axes in the camera frame (columns)
            lpnt = Rg.T @ (p - data.geom_xpos[g])  # camera centre in the plane's frame
            if lpnt[2] < 0:  # behind the plane: its front face is out of sight
                continue
            dz = Rcg[:, 2] @ self._dirs_t  # ray directions along the plane's normal
            with np.errstate(divide="ignore"):
                x = lpnt[2] / -dz
            hit = (dz < -mujoco.mjMINVAL) & (x <= self.far)
            size = self.model.geom_size[g]
            for k in (0, 1):
                # Only a plane edge within reach can cut a hit short of ``far``.
                if 0 < size[k] < abs(lpnt[k]) + self.far * self._reach:
                    hit &= np.abs(lpnt[k] + np.where(hit, x, 0.0) * (Rcg[:, k] @ self._dirs_t)) <= size[k]
            closer = hit & (x < depth)
            depth[closer], geom[closer] = x[closer], g

    def _cast(self, data: mujoco.MjData, R: np.ndarray, p: np.ndarray, idx: np.ndarray, depth: np.ndarray,
              geom: np.ndarray) -> None:
        """Whole-scene rays through the flat pixel indices ``idx`` (mj_multiRay)."""
        n = len(idx)
        if n == 0:
            return
        vec = np.ascontiguousarray((R @ self._dirs_t[:, idx]).T).reshape(-1)
        gid, dist = np.empty(n, np.int32), np.empty(n)
        mujoco.mj_multiRay(self.model, data, p, vec, self.geomgroup, 1, self.body_exclude, gid, dist, None, n,
                           self._cutoff)
        x = np.where(dist >= 0, dist, np.inf)
        closer = x < depth[idx]
        depth[idx[closer]], geom[idx[closer]] = x[closer], gid[closer]

    def _rigid_part(self, data: mujoco.MjData, R: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Depth and geom (flat) of the geoms welded to the camera, computed once."""
        if self._rigid_cache is None:
            K = self.intrinsics
            depth = np.full(K.width * K.height, np.inf)
            geom = np.full(K.width * K.height, -1, np.int32)
            for g, r, _ in self._rects(data, self._rigid, R, p):
                region = np.zeros((K.height, K.width), bool)
                region[r[0] : r[1], r[2] : r[3]] = True
                for i in np.flatnonzero(region):
                    x = _ray_geom(self.model, data, g, p, R @ self._dirs[i])
                    if 0 <= x < depth[i]:
                        depth[i], geom[i] = x, g
            self._rigid_cache = (depth, geom)
        return self._rigid_cache

    def _box(self, data: mujoco.MjData, g: int, R: np.ndarray, p: np.ndarray,
             rect: tuple[int, int, int, int]) -> np.ndarray:
        """Z-depth (rect's shape, inf where missed) of box geom ``g`` along the rays of the
        pixels inside ``rect``: the nearest face hit at a non-negative distance, as
        ``mj_ray`` (slab test)."""
        r0, r1, c0, c1 = rect
        Rg = data.geom_xmat[g].reshape(3, 3)
        M = Rg.T @ R  # camera -> box frame
        o = Rg.T @ (p - data.geom_xpos[g])  # camera centre in the box frame
        L = M @ self._dirs_t.reshape(3, self.intrinsics.height, self.intrinsics.width)[:, r0:r1, c0:c1].reshape(3, -1)
        h = self.model.geom_size[g][:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / L
            t1, t2 = (-h - o[:, None]) * inv, (h - o[:, None]) * inv
        lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
        t_in = np.maximum(np.maximum(lo[0], lo[1]), lo[2])
        t_out = np.minimum(np.minimum(hi[0], hi[1]), hi[2])
        x = np.where(t_in >= 0, t_in, t_out)
        x[~((t_out >= t_in) & (x >= 0))] = np.inf
        return x.reshape(r1 - r0, c1 - c0)

    def _raster(self, data: mujoco.MjData, g: int, R: np.ndarray, p: np.ndarray,
                rect: tuple[int, int, int, int]) -> np.ndarray | None:
        """Z-buffer (rect's shape, inf where empty) of mesh geom ``g``, wholly in front of
        the camera, at the pixel centres inside ``rect``; ``None`` when its triangles are
        too large on screen for this to be cheaper than rays."""
        K = self.intrinsics
        Vt, (F0, F1, F2) = self._meshes[g]
        Rg = data.geom_xmat[g].reshape(3, 3)
        P = (R.T @ Rg) @ Vt + (R.T @ (data.geom_xpos[g] - p))[:, None]  # vertices (3, n), camera frame
        iz = 1.0 / P[2]
        u, v = K.fx * P[0] * iz + K.cx, K.fy * P[1] * iz + K.cy
        # Most triangles are smaller than a pixel and hold no pixel centre (integer
        # coordinates): those whose three vertices lie strictly between the same two
        # integers in u, or in v, are dropped first on integer codes (2 floor(u), plus 1
        # off the integers).
        A, B, C = F0, F1, F2
        for x in (u, v):
            fx = np.floor(x)
            code = (2 * fx).astype(np.int32) + (x != fx)
            a = code[A]
            keep = np.flatnonzero(~((a == code[B]) & (a == code[C]) & (a & 1).astype(bool)))
            A, B, C = A[keep], B[keep], C[keep]
        ua, ub, uc, va, vb, vc = u[A], u[B], u[C], v[A], v[B], v[C]
        # Pixel centres inside each remaining triangle's bounding box.
        r0, r1, c0, c1 = rect
        u0 = np.maximum(np.ceil(np.minimum(np.minimum(ua, ub), uc)), c0)
        v0 = np.maximum(np.ceil(np.minimum(np.minimum(va, vb), vc)), r0)
        nu = (np.minimum(np.floor(np.maximum(np.maximum(ua, ub), uc)), c1 - 1) - u0 + 1).clip(0).astype(np.intp)
        nv = (np.minimum(np.floor(np.maximum(np.maximum(va, vb), vc)), r1 - 1) - v0 + 1).clip(0).astype(np.intp)
        count = nu * nv
        total = int(count.sum())
        if total > _MAX_RASTER_OVERDRAW * (r1 - r0) * (c1 - c0):
            return None
        tri = np.repeat(np.arange(len(count)), count)
        k = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
        width = nu[tri]
        pu, pv = u0[tri] + k % width, v0[tri] + k // width
        A, B, C = A[tri], B[tri], C[tri]
        uA, uB, uC, vA, vB, vC = u[A] - pu, u[B] - pu, u[C] - pu, v[A] - pv, v[B] - pv, v[C] - pv
        # Edge functions: twice the signed areas of the sub-triangles opposite each vertex.
        w0, w1, w2 = uB * vC - vB * uC, uC * vA - vC * uA, uA * vB - vA * uB
        area = w0 + w1 + w2
        inside = (((w0 >= 0) & (w1 >= 0) & (w2 >= 0)) | ((w0 <= 0) & (w1 <= 0) & (w2 <= 0))) & (area != 0)
        i = np.flatnonzero(inside)
        z = area[i] / (w0[i] * iz[A[i]] + w1[i] * iz[B[i]] + w2[i] * iz[C[i]])  # 1/z is affine on screen
        zbuf = np.full((r1 - r0) * (c1 - c0), np.inf)
        np.minimum.at(zbuf, ((pv[i] - r0) * (c1 - c0) + (pu[i] - c0)).astype(np.intp), z)
        return zbuf.reshape(r1 - r0, c1 - c0)

    # ------------------------------------------------------------------ frame
    def render(self, data: mujoco.MjData, T_world_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Depth (H, W, float, m along the optical axis; 0 where the nearest surface is
        outside [near, far] or nothing is hit) and geom id (H, W, int32; -1 where the
        depth is 0) for the camera at the 4x4 world pose ``T_world_camera`` (OpenCV
        optical frame). ``data`` must hold the current geom poses (after
        ``mj_forward`` / ``mj_kinematics``)."""
        K = self.intrinsics
        T = np.asarray(T_world_camera, float)
        R, p = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
        rigid_depth, rigid_geom = self._rigid_part(data, R, p)
        depth, geom = rigid_depth.copy(), rigid_geom.copy()
        self._planes_depth(data, R, p, depth, geom)
        region = np.zeros((K.height, K.width), bool)
        if len(self._hfields):
            region[:] = True
        rasters = []
        for g, r, front in self._rects(data, self._solids, R, p):
            if self.model.geom_type[g] == _BOX:
                zbuf = self._box(data, g, R, p, r)
            else:
                zbuf = self._raster(data, g, R, p, r) if front and g in self._meshes else None
            if zbuf is None:
                region[r[0] : r[1], r[2] : r[3]] = True
            else:
                rasters.append((g, r, zbuf))
        self._cast(data, R, p, np.flatnonzero(region), depth, geom)
        depth_img, geom_img = depth.reshape(K.height, K.width), geom.reshape(K.height, K.width)
        for g, r, zbuf in rasters:
            d, gi = depth_img[r[0] : r[1], r[2] : r[3]], geom_img[r[0] : r[1], r[2] : r[3]]
            closer = zbuf < d
            d[closer], gi[closer] = zbuf[closer], g
        valid = (depth_img >= self.near) & (depth_img <= self.far)
        return np.where(valid, depth_img, 0.0), np.where(valid, geom_img, -1).astype(np.int32)
