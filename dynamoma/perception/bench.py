"""Timing of the perception pipeline per frame: depth -> cloud -> detector -> fusion.

    python -m dynamoma.perception.bench [--objects 006_mustard_bottle 003_cracker_box]
        [--frames 100] [--width 640 --height 480] [--seed 0]

A YCB object moves past a static camera (0.3 m/s, slow yaw) at about 0.5 m; each frame
is rendered to a depth image with :func:`~dynamoma.perception.pointcloud.render_depth`
(surface samples, z-buffer), back-projected, fed to the detector, and the candidates to
the fusion. Prints the median and 90th percentile of each stage's time per frame and the
mean point / candidate counts. Run it on one core (``OPENBLAS_NUM_THREADS=1``,
``taskset -c 0``) for per-core figures; nothing here asserts timings.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from dynamoma.kinematics.rotations import invert_transform, make_transform, so3_exp
from dynamoma.perception.annotations import sample_surface
from dynamoma.perception.detector import GraspDetector
from dynamoma.perception.fusion import GraspFusion
from dynamoma.perception.pointcloud import PinholeIntrinsics, depth_to_points, render_depth, transform_points

__all__ = ["look_at", "moving_object_frames", "run", "main"]


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """T_world_camera of an OpenCV optical camera at ``eye`` looking at ``target``."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.stack([x, y, z], axis=1), np.asarray(eye, float))


def moving_object_frames(mesh, n_frames: int, intrinsics: PinholeIntrinsics, seed: int = 0, dt: float = 0.05,
                         n_samples: int = 200_000):
    """Yield ``(t, T_world_object, T_world_camera, depth, mask)`` for an object moving
    at 0.3 m/s across a static camera 0.5 m away, yawing at 0.4 rad/s."""
    rng = np.random.default_rng(seed)
    pts, nrm = sample_surface(mesh, n_samples, rng)
    centre = mesh.bounds.mean(axis=0)
    T_wc = look_at(np.array([0.0, -0.5, 0.9]), np.array([0.0, 0.0, 0.8]))
    T_cw = invert_transform(T_wc)
    for t in range(n_frames):
        s = t * dt
        x = -0.15 + 0.3 * s % 0.3
        T_wo = make_transform(so3_exp(np.array([0.0, 0.0, 0.4 * s])), np.array([x, 0.0, 0.8]) - centre)
        T_co = T_cw @ T_wo
        depth = render_depth(transform_points(pts, T_co), intrinsics, nrm @ T_co[:3, :3].T)
        yield t, T_wo, T_wc, depth, depth > 0


def run(object_names: list[str], n_frames: int = 100, width: int = 640, height: int = 480, fovy: float = 58.0,
        seed: int = 0) -> dict[str, dict[str, float]]:
    """Per object: median / p90 times (ms) of each stage, mean points and candidates."""
    from dynamoma.perception.objects import load_mesh

    K = PinholeIntrinsics.from_fov(width, height, fovy)
    results = {}
    for name in object_names:
        mesh = load_mesh(name)
        det = GraspDetector(seed=seed)
        fusion = GraspFusion()
        times = {"cloud": [], "detector": [], "fusion": []}
        n_pts, n_cand, n_valid = [], [], 0
        for t, T_wo, T_wc, depth, mask in moving_object_frames(mesh, n_frames, K, seed):
            t0 = time.perf_counter()
            pc = depth_to_points(depth, K, mask)
            t1 = time.perf_counter()
            cands = det.detect(pc.points_camera).transformed(T_wc)
            t2 = time.perf_counter()
            out = fusion.update(cands, T_wo)
            t3 = time.perf_counter()
            times["cloud"].append(t1 - t0)
            times["detector"].append(t2 - t1)
            times["fusion"].append(t3 - t2)
            n_pts.append(len(pc))
            n_cand.append(len(cands))
            n_valid += out.valid
        row = {}
        for k, v in times.items():
            v = np.asarray(v) * 1e3
            row[f"{k}_ms_median"] = float(np.median(v))
            row[f"{k}_ms_p90"] = float(np.percentile(v, 90))
        row.update(points_mean=float(np.mean(n_pts)), candidates_mean=float(np.mean(n_cand)),
                   g_cur_valid_fraction=n_valid / n_frames)
        results[name] = row
    return results


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; prints a table of per-frame timings."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", nargs="+", default=["006_mustard_bottle", "003_cracker_box", "011_banana", "077_rubiks_cube"])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fovy", type=float, default=58.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    print(f"# {platform.processor() or platform.machine()}, python {platform.python_version()}, numpy {np.__version__}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}, "
          f"{args.width}x{args.height} depth, {args.frames} frames per object")
    res = run(args.objects, args.frames, args.width, args.height, args.fovy, args.seed)
    cols = ["points_mean", "candidates_mean", "cloud_ms_median", "detector_ms_median", "detector_ms_p90",
            "fusion_ms_median", "fusion_ms_p90", "g_cur_valid_fraction"]
    print("| object | " + " | ".join(cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for name, row in res.items():
        print(f"| {name} | " + " | ".join(f"{row[c]:.2f}" for c in cols) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
