"""Pictures for the docs: one object's dense annotations, one frame's candidates.

    python -m dynamoma.perception.figures --out docs/perception [--object 011_banana]

Uses matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dynamoma.perception.grasps import GraspSet
from dynamoma.perception.gripper import GripperGeometry

__all__ = ["gripper_lines", "plot_annotations", "plot_frame_candidates", "main"]


def gripper_lines(T: np.ndarray, width: float, geometry: GripperGeometry | None = None) -> np.ndarray:
    """(4, 2, 3) line segments sketching a gripper at pose T: two fingers, the bridge and
    the wrist stub (world frame)."""
    g = geometry or GripperGeometry()
    h = width / 2
    z0, z1 = g.finger_z
    local = np.array([
        [[0, h, z0], [0, h, z1]],
        [[0, -h, z0], [0, -h, z1]],
        [[0, -h, z0], [0, h, z0]],
        [[0, 0, z0], [0, 0, z0 - 0.04]],
    ])
    return local @ T[:3, :3].T + T[:3, 3]


def _set_equal(ax, pts: np.ndarray) -> None:
    c = pts.mean(0)
    r = np.abs(pts - c).max() * 1.05
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)


def plot_annotations(name: str, out: Path, n_draw: int = 50, seed: int = 0, cache_dir=None) -> Path:
    """3-D view of an object's surface and a score-coloured subset of its annotations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    from dynamoma.perception.annotations import load_annotations, sample_surface
    from dynamoma.perception.objects import load_mesh

    mesh = load_mesh(name)
    og = load_annotations(name, cache_dir=cache_dir, seed=seed)
    rng = np.random.default_rng(seed)
    pts, _ = sample_surface(mesh, 4000, rng)
    sel = rng.choice(len(og), size=min(n_draw, len(og)), replace=False) if len(og) else np.zeros(0, int)
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.scatter(*pts.T, s=2, c="0.25", alpha=0.6)
    cmap = plt.get_cmap("viridis")
    for i in sel:
        segs = gripper_lines(og.grasps.transforms[i], og.grasps.widths[i] + 0.01)
        ax.add_collection3d(Line3DCollection(segs, colors=[cmap(og.grasps.scores[i])], linewidths=1.2))
    _set_equal(ax, pts)
    ax.set_title(f"{name}: {len(og)} annotated grasps ({len(sel)} drawn, colour = score)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    path = Path(out) / f"annotations_{name}.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_frame_candidates(name: str, out: Path, seed: int = 0, width: int = 640, height: int = 480,
                          frame: int = 10) -> Path:
    """Depth image of one frame and the detector's candidates on its point cloud."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    from dynamoma.perception.bench import moving_object_frames
    from dynamoma.perception.detector import GraspDetector
    from dynamoma.perception.objects import load_mesh
    from dynamoma.perception.pointcloud import PinholeIntrinsics, depth_to_points

    K = PinholeIntrinsics.from_fov(width, height, 58.0)
    mesh = load_mesh(name)
    for t, T_wo, T_wc, depth, mask in moving_object_frames(mesh, frame + 1, K, seed):
        pass
    pc = depth_to_points(depth, K, mask)
    grasps: GraspSet = GraspDetector(seed=seed).detect(pc.points_camera)
    fig = plt.figure(figsize=(12, 5))
    ax0 = fig.add_subplot(1, 2, 1)
    shown = np.where(mask, depth, np.nan)
    rows, cols = np.nonzero(mask)
    if len(rows):  # crop to the target with a margin
        r0, r1 = max(rows.min() - 20, 0), min(rows.max() + 20, height)
        c0, c1 = max(cols.min() - 20, 0), min(cols.max() + 20, width)
        shown = shown[r0:r1, c0:c1]
    im = ax0.imshow(shown, cmap="magma_r")
    fig.colorbar(im, ax=ax0, label="depth (m)")
    ax0.set_title(f"{name}, frame {frame}: masked depth (crop), {len(pc)} points")
    ax1 = fig.add_subplot(1, 2, 2, projection="3d")
    p = pc.points_camera
    ax1.scatter(*p[:: max(1, len(p) // 3000)].T, s=1, c="0.5", alpha=0.5)
    cmap = plt.get_cmap("viridis")
    for T, w, s in zip(grasps.transforms, grasps.widths, grasps.scores):
        ax1.add_collection3d(Line3DCollection(gripper_lines(T, w + 0.01), colors=[cmap(s)], linewidths=1.5))
    _set_equal(ax1, p)
    ax1.view_init(elev=-60, azim=-90)  # roughly the camera's view (optical frame: y down)
    ax1.set_title(f"{len(grasps)} candidates (camera frame, colour = score)")
    path = Path(out) / f"candidates_{name}.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    """Write the two PNGs into ``--out``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/perception")
    ap.add_argument("--object", default="011_banana", help="object whose annotations are drawn")
    ap.add_argument("--frame-object", default="077_rubiks_cube", help="object of the candidates picture")
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(plot_annotations(args.object, out, seed=args.seed, cache_dir=args.cache_dir))
    print(plot_frame_candidates(args.frame_object, out, seed=args.seed))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
