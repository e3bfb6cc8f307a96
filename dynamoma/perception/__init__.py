"""Perception: depth -> point cloud, grasp candidates, dense grasp annotations, fusion.

Pure numpy / scipy / trimesh (no simulator), so it runs on a real robot's point clouds.
Modules, one job each:

* :mod:`~dynamoma.perception.objects` - YCB object registry and the train / test split
* :mod:`~dynamoma.perception.grasps` - :class:`GraspSet`, the grasp container
* :mod:`~dynamoma.perception.gripper` - gripper geometry and the shared antipodal /
  collision check
* :mod:`~dynamoma.perception.annotations` - dense per-object grasp labels and their cache
* :mod:`~dynamoma.perception.pointcloud` - intrinsics, depth to points, normals
* :mod:`~dynamoma.perception.detector` - grasp candidates from one partial cloud
* :mod:`~dynamoma.perception.fusion` - sliding-window fusion: ``g_cur`` and ``S_grasp``
* :mod:`~dynamoma.perception.matching` - nearest annotated grasp for GraspSR

Names are imported lazily (``from dynamoma.perception import GraspDetector`` loads only
what it needs).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "ObjectInfo": "objects", "object_names": "objects", "get_object": "objects", "resolve_name": "objects",
    "load_mesh": "objects", "split_names": "objects", "benchmark_objects": "objects",
    "TEST_FAMILIES": "objects", "UNGRASPABLE": "objects",
    "GraspSet": "grasps", "canonical_grasp_rotation": "grasps", "align_grasp_rotation": "grasps",
    "GripperGeometry": "gripper", "GraspCheckConfig": "gripper", "GraspEvaluation": "gripper",
    "evaluate_grasps": "gripper", "force_closure_mu": "gripper",
    "AnnotationConfig": "annotations", "ObjectGrasps": "annotations", "AnnotationSummary": "annotations",
    "annotate_mesh": "annotations", "load_annotations": "annotations", "build_cache": "annotations",
    "default_cache_dir": "annotations", "write_counts_table": "annotations",
    "PinholeIntrinsics": "pointcloud", "PointCloud": "pointcloud", "depth_to_points": "pointcloud",
    "render_depth": "pointcloud", "estimate_normals": "pointcloud", "voxel_downsample": "pointcloud",
    "transform_points": "pointcloud",
    "DetectorConfig": "detector", "GraspDetector": "detector",
    "FusionConfig": "fusion", "FusionOutput": "fusion", "GraspFusion": "fusion",
    "GraspMatcher": "matching", "GraspMatch": "matching",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"dynamoma.perception.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'dynamoma.perception' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
