"""Dense grasp annotations: antipodal, collision-free, reproducible, cached."""

import os

import numpy as np
import pytest
import trimesh

from dynamoma.perception import annotations as ann
from dynamoma.perception.annotations import AnnotationConfig, annotate_mesh, load_annotations
from dynamoma.perception.gripper import GraspCheckConfig, GripperGeometry

from conftest import BOX_EXTENTS, CYL_HEIGHT, CYL_RADIUS

G = GripperGeometry()
MU = GraspCheckConfig().friction_coef
CLEAR = GraspCheckConfig().clearance


def _box_surface_grid(lo, hi, step):
    """Points on the six faces of the box [lo, hi] (a surface that an object must cross
    to intersect the box, since none of our objects fits inside a finger or the palm)."""
    axes = [np.linspace(lo[k], hi[k], max(2, int(np.ceil((hi[k] - lo[k]) / step)) + 1)) for k in range(3)]
    out = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        gi, gj = np.meshgrid(axes[i], axes[j], indexing="ij")
        for v in (lo[k], hi[k]):
            f = np.zeros((gi.size, 3))
            f[:, i], f[:, j], f[:, k] = gi.ravel(), gj.ravel(), v
            out.append(f)
    return np.concatenate(out)


def gripper_surface_points(transforms, open_widths, step=0.0015, palm_step=0.003, chunk=128):
    """Yield (n, K, 3) world points on the finger and palm surfaces of grasps, by chunks."""
    boxes0 = G.boxes(0.0)
    palm = _box_surface_grid(*boxes0["palm"], palm_step)
    left = _box_surface_grid(*boxes0["left_finger"], step)  # inner face at y = 0
    right = _box_surface_grid(*boxes0["right_finger"], step)
    for s in range(0, len(transforms), chunk):
        T, w = transforms[s : s + chunk], open_widths[s : s + chunk]
        n = len(T)
        local = np.concatenate([
            np.broadcast_to(palm, (n,) + palm.shape),
            left[None] + (w[:, None] / 2)[..., None] * np.array([0, 1.0, 0]),
            right[None] - (w[:, None] / 2)[..., None] * np.array([0, 1.0, 0]),
        ], axis=1)
        yield np.matmul(local, np.swapaxes(T[:, :3, :3], 1, 2)) + T[:, None, :3, 3]


def test_box_grasps_are_antipodal_across_faces_and_collision_free(box_annotations):
    og = box_annotations
    assert og.graspable and len(og) >= 500, len(og)
    half = BOX_EXTENTS / 2
    cone = np.cos(np.arctan(MU))
    axes_used = set()
    for T, w in zip(og.grasps.transforms, og.grasps.widths):
        y, p = T[:3, 1], T[:3, 3]
        k = int(np.argmax(np.abs(y)))
        # Antipodal: the closing axis lies in the friction cone of two opposite faces ...
        assert abs(y[k]) >= cone
        # ... which are at most the opening apart, and the width is the box's size there.
        assert BOX_EXTENTS[k] + 2 * CLEAR <= G.max_width + 1e-9
        # A closing axis tilted by th (in-plane angles) measures the section across the
        # +-13 mm wide pad strip: between the face distance and ext / cos th + 26 mm tan th.
        th = np.arccos(min(abs(y[k]), 1.0))
        assert BOX_EXTENTS[k] - 2e-3 <= w <= BOX_EXTENTS[k] / np.cos(th) + 0.026 * np.tan(th) + 2e-3
        axes_used.add(k)
        # The pads reach the object: some pad point on the tcp axis lies in the box's section.
        zs = np.linspace(G.pad_z[0], G.pad_z[1], 21)
        q = p + zs[:, None] * T[:3, 2]
        other = [j for j in range(3) if j != k]
        assert np.any(np.all(np.abs(q[:, other]) <= half[other] + 1e-3, axis=1))
    assert axes_used == {0, 1}  # across the 5 cm and the 7 cm sides, never the 12 cm one
    assert np.ptp(np.degrees(np.arccos(np.abs(og.grasps.closing).max(1)))) > 10  # in-plane angles present
    # Collision-free: no point of the gripper's surface inside the box (1 mm tolerance).
    for v in gripper_surface_points(og.grasps.transforms, og.grasps.widths + 2 * CLEAR):
        assert not np.any(np.all(np.abs(v) < half - 1e-3, axis=-1))


def test_cylinder_grasps_are_antipodal_and_collision_free(cylinder_annotations):
    og = cylinder_annotations
    assert og.graspable and len(og) >= 500, len(og)
    sin_cone = np.sin(np.arctan(MU))
    for T, w in zip(og.grasps.transforms, og.grasps.widths):
        y, p = T[:3, 1], T[:3, 3]
        # Height 10 cm > opening: only grasps across the round side, closing roughly radial.
        assert abs(y[2]) <= sin_cone + 1e-6
        yh = y[:2] / np.linalg.norm(y[:2])
        # The closing line passes close to the axis (within the friction cone's chord).
        # (The tcp lies on the line joining the contacts up to the pads' extent.)
        offset = abs(yh[0] * p[1] - yh[1] * p[0])
        assert offset <= CYL_RADIUS * sin_cone + 2e-3
        # The pads span +-11 mm around that line, so the width is between the chord at the
        # offset and the diameter.
        chord = 2 * np.sqrt(CYL_RADIUS**2 - min(offset, CYL_RADIUS) ** 2)
        # A closing axis tilted by phi off the horizontal also measures the height spanned
        # by the pads (at most 30 mm from the tcp): y = r cos(phi) + v sin(phi).
        sphi = abs(y[2])
        assert chord - 2e-3 <= w <= 2 * (CYL_RADIUS * np.sqrt(1 - sphi**2) + 0.03 * sphi) + 2e-3
    for v in gripper_surface_points(og.grasps.transforms, og.grasps.widths + 2 * CLEAR):
        r = np.linalg.norm(v[..., :2], axis=-1)
        assert not np.any((r < CYL_RADIUS - 1e-3) & (np.abs(v[..., 2]) < CYL_HEIGHT / 2 - 1e-3))


def test_sphere_wider_than_the_opening_has_no_grasp():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    og = annotate_mesh(sphere, seed=0)
    assert len(og) == 0 and not og.graspable and "too large" in og.reason


def test_same_seed_same_grasps_and_other_seed_other_grasps(box_mesh):
    cfg = AnnotationConfig(n_points=60, n_views=6, depths=(0.0, 0.01))
    a = annotate_mesh(box_mesh, cfg, seed=7)
    b = annotate_mesh(box_mesh, cfg, seed=7)
    c = annotate_mesh(box_mesh, cfg, seed=8)
    assert len(a) > 0
    assert np.array_equal(a.grasps.transforms, b.grasps.transforms)
    assert np.array_equal(a.grasps.scores, b.grasps.scores)
    assert len(a) != len(c) or not np.allclose(a.grasps.transforms, c.grasps.transforms)


def test_cache_is_written_once_then_reused(box_mesh, tmp_path, monkeypatch):
    cfg = AnnotationConfig(n_points=60, n_views=6)
    first = load_annotations(box_mesh, cache_dir=tmp_path, seed=1, config=cfg, name="box")
    files = list(tmp_path.glob("box_*.npz"))
    assert not first.from_cache and len(files) == 1
    mtime = files[0].stat().st_mtime_ns

    def boom(*args, **kwargs):
        raise AssertionError("annotate_mesh called although the cache holds the object")

    monkeypatch.setattr(ann, "annotate_mesh", boom)
    second = load_annotations(box_mesh, cache_dir=tmp_path, seed=1, config=cfg, name="box")
    assert second.from_cache and files[0].stat().st_mtime_ns == mtime
    assert np.allclose(second.grasps.transforms, first.grasps.transforms, atol=1e-12)
    assert np.array_equal(second.mu, first.mu) and second.graspable == first.graspable
    # Another seed is another cache entry (and must be computed).
    with pytest.raises(AssertionError, match="annotate_mesh called"):
        load_annotations(box_mesh, cache_dir=tmp_path, seed=2, config=cfg, name="box")


def test_corrupt_cache_file_is_rebuilt(box_mesh, tmp_path):
    cfg = AnnotationConfig(n_points=40, n_views=4)
    first = load_annotations(box_mesh, cache_dir=tmp_path, seed=0, config=cfg, name="box")
    path = next(tmp_path.glob("box_*.npz"))
    path.write_bytes(b"not a zip file")
    again = load_annotations(box_mesh, cache_dir=tmp_path, seed=0, config=cfg, name="box")
    assert not again.from_cache and len(again) == len(first)


def test_cache_dir_follows_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("DYNAMOMA_GRASP_CACHE", raising=False)
    monkeypatch.setenv("DYNAMOMA_CACHE", str(tmp_path))
    assert ann.default_cache_dir() == tmp_path / "grasps"
    monkeypatch.setenv("DYNAMOMA_GRASP_CACHE", str(tmp_path / "g"))
    assert ann.default_cache_dir() == tmp_path / "g"
    monkeypatch.delenv("DYNAMOMA_GRASP_CACHE")
    monkeypatch.delenv("DYNAMOMA_CACHE")
    assert ann.default_cache_dir() == os.path.expanduser("~/.cache/dynamoma/grasps") or \
        str(ann.default_cache_dir()) == os.path.expanduser("~/.cache/dynamoma/grasps")


def test_build_cache_rejects_unknown_objects_before_any_work(tmp_path):
    with pytest.raises(KeyError, match="did you mean"):
        ann.build_cache(["025_mugg"], cache_dir=tmp_path, progress=False)
    with pytest.raises(ValueError):
        ann.build_cache(["025_mug"], cache_dir=tmp_path, workers=0, progress=False)
    assert not list(tmp_path.iterdir())


def test_counts_table_lists_every_object(tmp_path):
    rows = [ann.AnnotationSummary("025_mug", 54, True, "", 5.0, False),
            ann.AnnotationSummary("053_mini_soccer_ball", 0, False, "too large", 0.1, False)]
    md = tmp_path / "counts.md"
    ann.write_counts_table(rows, md, total_seconds=5.1)
    text = md.read_text()
    assert "| 025_mug | test | 54 | yes |" in text and "| 053_mini_soccer_ball | train | 0 | no |" in text
    assert "1 graspable" in text
    js = tmp_path / "counts.json"
    ann.write_counts_table(rows, js, total_seconds=5.1)
    assert '"n_grasps": 54' in js.read_text()
