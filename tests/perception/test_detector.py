"""Grasp-candidate detector on synthetic partial and full clouds."""

import numpy as np
import pytest
import trimesh

from dynamoma.perception.annotations import sample_surface
from dynamoma.perception.detector import DetectorConfig, GraspDetector, grasp_nms
from dynamoma.perception.grasps import GraspSet
from dynamoma.perception.gripper import GripperGeometry
from dynamoma.perception.matching import GraspMatcher
from dynamoma.perception.pointcloud import PinholeIntrinsics

from conftest import BOX_EXTENTS

G = GripperGeometry()


def _box_faces_check(grasps, max_angle_deg=26.6):
    """Every grasp closes across two opposite faces whose distance fits the opening."""
    half = BOX_EXTENTS / 2
    for T, w in zip(grasps.transforms, grasps.widths):
        y, p, z = T[:3, 1], T[:3, 3], T[:3, 2]
        k = int(np.argmax(np.abs(y)))
        th = np.arccos(min(abs(y[k]), 1.0))
        assert np.degrees(th) <= max_angle_deg
        assert BOX_EXTENTS[k] <= G.max_width
        # Measured on the visible points (voxels of 5 mm): up to 7 mm short; a tilted
        # closing axis measures the section across the +-13 mm pad strip.
        assert BOX_EXTENTS[k] - 0.007 <= w <= BOX_EXTENTS[k] / np.cos(th) + 0.026 * np.tan(th) + 0.002
        # The tcp sits across the box: inside it along the other axes, within the pads' reach.
        q = p + np.linspace(G.pad_z[0], G.pad_z[1], 21)[:, None] * z
        other = [j for j in range(3) if j != k]
        assert np.any(np.all(np.abs(q[:, other]) <= half[other] + 2e-3, axis=1))


@pytest.mark.parametrize("yaw,pitch", [(0, 0), (35, 0), (90, 0), (60, -20)])
def test_partial_box_candidates_close_across_its_faces(box_mesh, synth, yaw, pitch):
    T_wc = synth.camera_looking_at_origin(yaw, pitch)
    depth, mask, cloud, K = synth.partial_view(box_mesh, T_wc)
    assert len(cloud) > 500
    # Three detector runs (as three frames would give the fusion).
    runs = [GraspDetector(seed=s).detect(cloud.points_camera).transformed(T_wc) for s in range(3)]
    grasps = GraspSet.concatenate(runs)
    assert len(grasps) >= 1
    _box_faces_check(grasps)
    assert np.all((grasps.scores > 0) & (grasps.scores <= 1))
    assert all(np.all(np.diff(r.scores) <= 0) for r in runs)  # best first


def test_face_on_view_still_finds_grasps_across_the_unseen_sides(box_mesh, synth):
    # Face-on, only one face is visible: both contacts are inferred at the silhouette.
    T_wc = synth.camera_looking_at_origin(0, 0)
    _, _, cloud, _ = synth.partial_view(box_mesh, T_wc)
    det = GraspDetector(seed=0)
    with_inference = det.detect(cloud.points_camera)
    assert len(with_inference) >= 2
    blind = GraspDetector(DetectorConfig(infer_occluded_normals=False), seed=0).detect(cloud.points_camera)
    assert len(blind) == 0


@pytest.mark.parametrize("yaw", [0, 35])
def test_a_long_object_is_gripped_nearer_its_centre(synth, yaw):
    # A 30 cm bar seen from its side: every antipodal grasp along it scores alike, but one
    # at an end must hold the bar's weight as a torque on the pads (center_distance, off
    # by default).
    bar = trimesh.creation.box((0.30, 0.04, 0.04))
    T_wc = synth.camera_looking_at_origin(yaw, 0)
    _, _, cloud, _ = synth.partial_view(bar, T_wc)

    def best_distances(center_distance):
        out = []
        for seed in range(5):
            g = GraspDetector(DetectorConfig(center_distance=center_distance), seed=seed).detect(cloud.points_camera)
            assert len(g) and np.all((g.scores > 0) & (g.scores <= 1)) and np.all(np.diff(g.scores) <= 0)
            out.append(np.linalg.norm(g.transformed(T_wc).transforms[0, :3, 3]))
        return np.array(out)

    plain, weighted = best_distances(0.0), best_distances(0.05)
    assert weighted.sum() < 0.7 * plain.sum(), (plain, weighted)


def test_detect_depth_returns_world_frame_grasps(box_mesh, synth):
    T_wc = synth.camera_looking_at_origin(35, 0)
    depth, mask, cloud, K = synth.partial_view(box_mesh, T_wc)
    a = GraspDetector(seed=3).detect_depth(depth, K, mask, T_world_camera=T_wc)
    b = GraspDetector(seed=3).detect(cloud.points_camera).transformed(T_wc)
    assert len(a) == len(b) > 0 and np.allclose(a.transforms, b.transforms)
    _box_faces_check(a)


@pytest.mark.parametrize("cloud_seed", [5, 6])
def test_candidates_on_the_full_cloud_are_near_annotated_grasps(box_mesh, box_annotations, cloud_seed):
    pts, face_normals = sample_surface(box_mesh, 4000, np.random.default_rng(cloud_seed))
    matcher = GraspMatcher(box_annotations.grasps, pos_tol=0.02, rot_tol=np.radians(15))
    # With the true normals the detector's check is the annotator's: every candidate matches.
    exact = GraspDetector(seed=0).detect(pts, normals=face_normals, viewpoint=None)
    assert len(exact) >= 5
    assert all(matcher.success(T) for T in exact.transforms)
    # With PCA normals (as on a real cloud) the well-scored candidates match, and most others.
    est = GraspDetector(seed=0).detect(pts, viewpoint=None)
    assert len(est) >= 5
    ok = np.array([matcher.success(T) for T in est.transforms])
    assert ok[est.scores >= 0.5].all()
    assert ok.mean() >= 0.75


def test_too_small_empty_and_nan_clouds(box_mesh, synth):
    det = GraspDetector(seed=0)
    assert len(det.detect(np.zeros((0, 3)))) == 0
    assert len(det.detect(np.random.default_rng(0).normal(size=(10, 3)) * 0.01 + [0, 0, 0.5])) == 0
    T_wc = synth.camera_looking_at_origin(35, 0)
    depth, mask, cloud, K = synth.partial_view(box_mesh, T_wc)
    pts = cloud.points_camera.copy()
    pts[::7] = np.nan
    g = det.detect(pts)
    assert len(g) > 0 and np.all(np.isfinite(g.transforms))
    # Depth image with NaN / inf holes and an empty mask.
    holes = depth.copy()
    holes[::3, ::3] = np.nan
    holes[1::5, ::2] = np.inf
    assert len(det.detect_depth(holes, K, mask)) > 0
    assert len(det.detect_depth(depth, K, np.zeros_like(mask))) == 0
    assert len(det.detect_depth(np.zeros_like(depth), K)) == 0


def test_same_seed_same_candidates(box_mesh, synth):
    T_wc = synth.camera_looking_at_origin(35, 0)
    _, _, cloud, _ = synth.partial_view(box_mesh, T_wc)
    a = GraspDetector(seed=11).detect(cloud.points_camera)
    b = GraspDetector(seed=11).detect(cloud.points_camera)
    assert np.array_equal(a.transforms, b.transforms) and np.array_equal(a.scores, b.scores)


def test_nms_suppresses_symmetric_duplicates():
    T = np.tile(np.eye(4), (3, 1, 1))
    T[1, :3, :3] = np.diag([-1.0, -1.0, 1.0])  # the same grasp flipped about z
    T[2, :3, 3] = [0.1, 0, 0]
    keep = grasp_nms(T, np.array([0.5, 0.9, 0.4]), 10, 0.02, np.radians(30))
    assert list(keep) == [1, 2]
    assert list(grasp_nms(T, np.array([0.5, 0.9, 0.4]), 1, 0.02, np.radians(30))) == [1]


def test_config_validation():
    with pytest.raises(ValueError):
        DetectorConfig(n_seeds=0)
    with pytest.raises(ValueError):
        DetectorConfig(min_points=2)
    for bad in (-0.01, float("nan")):
        with pytest.raises(ValueError, match="center_distance"):
            DetectorConfig(center_distance=bad)
    with pytest.raises(ValueError, match="normals"):
        GraspDetector().detect(np.zeros((50, 3)), normals=np.zeros((49, 3)))
    assert isinstance(PinholeIntrinsics.from_fov(64, 48, 58.0), PinholeIntrinsics)
