"""Human-to-robot handover: a hand proxy brings an object to the robot and holds it
("easy") or sways it and backs off ("hard"); the robot grasps it.

Runs a few seeds of each mode with the chosen controller, prints the outcome, and writes
a video (wrist camera + third-person view) of the first episode of each mode and a plot
of the object, target and tcp paths.

    python examples/handover.py                      # shipped defaults, about a minute
    python examples/handover.py --controller oracle --seeds 5 --out out/handover
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from dynamoma.agents import AGENTS, make_agent  # noqa: E402
from dynamoma.sim.env import DommEnv  # noqa: E402


def run_episode(env: DommEnv, controller: str, seed: int, record: bool) -> tuple[dict, list, dict]:
    """One handover episode; returns its result, video frames (if ``record``) and paths."""
    agent = make_agent(controller)
    obs, info = env.reset(seed=seed)
    agent.reset()
    frames, paths = [], {"object": [], "target": [], "tcp": []}
    step = 0
    while True:
        action = agent.act(obs, info)
        paths["object"].append(info["true_object_center"])
        paths["target"].append(np.asarray(action["tcp_target"])[:3, 3])
        paths["tcp"].append(obs["tcp_pose"][:3, 3])
        if record and step % 2 == 0:  # 25 fps video of a 50 Hz episode
            frames.append(_frame(env))
        step += 1
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    if record:
        frames += [_frame(env)] * 12  # hold the last frame (after the lift) for half a second
    return vars(info["result"]), frames, {k: np.array(v) for k, v in paths.items()}


def _frame(env: DommEnv) -> np.ndarray:
    """Third-person view with the wrist camera's RGB image inset (2x) at the bottom right."""
    scene = env.render()
    wrist = env.world.render_wrist(rgb=True).rgb
    inset = np.kron(wrist, np.ones((2, 2, 1), dtype=np.uint8))
    h, w = inset.shape[:2]
    H, W = scene.shape[:2]
    scene[H - h - 6 : H - 2, W - w - 6 : W - 2] = 255
    scene[H - h - 4 : H - 4, W - w - 4 : W - 4] = inset
    return scene


def save_video(frames: list, path: Path, fps: int = 25) -> Path:
    """MP4 if an ffmpeg writer is available, else an animated GIF (every other frame)."""
    import imageio.v2 as imageio

    try:
        imageio.mimwrite(path.with_suffix(".mp4"), frames, fps=fps, macro_block_size=1)
        return path.with_suffix(".mp4")
    except Exception:  # no ffmpeg plugin: GIF needs only Pillow
        imageio.mimwrite(path.with_suffix(".gif"), frames, duration=1000 / fps, loop=0)
        return path.with_suffix(".gif")


def plot_paths(paths_by_mode: dict[str, dict[str, np.ndarray]], path: Path) -> Path:
    """Top view and height over time of the object, target and tcp paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(paths_by_mode), 2, figsize=(10, 4 * len(paths_by_mode)), squeeze=False)
    for row, (mode, paths) in zip(axes, paths_by_mode.items()):
        t = np.arange(len(paths["tcp"])) * 0.02
        for name, style in (("object", "k-"), ("target", "C1--"), ("tcp", "C0-")):
            row[0].plot(paths[name][:, 0], paths[name][:, 1], style, label=name)
            row[1].plot(t, paths[name][:, 2], style, label=name)
        row[0].plot(0, 0, "ks", ms=10, label="robot start")
        row[0].set(title=f"{mode}: top view (world, m)", xlabel="x (m)", ylabel="y (m)", aspect="equal")
        row[1].set(title=f"{mode}: height", xlabel="time (s)", ylabel="z (m)")
        row[0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", default="dynamoma", choices=sorted(AGENTS))
    p.add_argument("--seeds", type=int, default=2, help="episodes per mode (seeds 0..N-1)")
    p.add_argument("--modes", default="handover_easy,handover_hard")
    p.add_argument("--grasp-source", default="camera", choices=["camera", "annotations"])
    p.add_argument("--out", default="out/handover", help="folder for the video, plot and JSON")
    p.add_argument("--no-video", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    summary, paths_by_mode = {}, {}
    t0 = time.perf_counter()
    for mode in [m.strip() for m in args.modes.split(",") if m.strip()]:
        env = DommEnv(mode, grasp_source=args.grasp_source, render_mode="rgb_array")
        rows = []
        for seed in range(args.seeds):
            record = seed == 0 and not args.no_video
            result, frames, paths = run_episode(env, args.controller, seed, record)
            rows.append(result)
            print(
                f"{mode:<14s} seed {seed}: {result['object']:<26s} grasp {'yes' if result['grasp'] else 'no ':3s} "
                f"held {'yes' if result['hold'] else 'no ':3s} ({result['outcome']}), closed after {result['steps'] * 0.02:4.1f} s "
                f"(tcp {100 * result['pos_error']:.1f} cm / {result['rot_error_deg']:.1f} deg from a grasp)"
            )
            if record:
                paths_by_mode[mode] = paths
                print(f"  video: {save_video(frames, out / f'{mode}_seed0')}")
        env.close()
        summary[mode] = {
            "grasp_success": float(np.mean([r["grasp"] for r in rows])),
            "hold_success": float(np.mean([r["hold"] for r in rows])),
            "episodes": rows,
        }
        print(f"{mode}: GraspSR {100 * summary[mode]['grasp_success']:.0f}%, "
              f"HoldSR {100 * summary[mode]['hold_success']:.0f}% over {args.seeds} seeds")
    if paths_by_mode:
        print(f"plot: {plot_paths(paths_by_mode, out / 'paths.png')}")
    (out / "summary.json").write_text(json.dumps({"controller": args.controller, **summary}, indent=1, default=float))
    print(f"done in {time.perf_counter() - t0:.0f} s; results in {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
