"""Human-to-robot handover: a hand brings an object to the robot and holds it there
("easy") or sways it and backs off ("hard"); the robot drives up, closes its gripper on
the object, lifts it and holds it (closed loop: the agent decides the close and the
lift; the hand lets go only on a stable grip).

Runs seeds 0..N-1 of each mode with the chosen controller (seeds and objects are the
scenario's draw, not picked), prints each episode's outcome and the HoldSR and GraspSR
over all of them with 95 % Wilson intervals, and writes to ``--out``:

* ``<mode>_seed<k>.mp4`` (or ``.gif`` without ffmpeg): the first episode of each mode at
  real time, from the start to the episode's end (approach, close, lift, hold check):
  a third-person view that follows the robot, the hand's shape holding the object until
  it lets go, the predictor's K grasp trajectories (thin blue), the selected one
  (orange), ``g_cur`` (yellow dot) and ``g*`` (magenta dot) as small frames, and the
  wrist camera's image with the detector's object mask (green) as an inset;
* ``<mode>_seed<k>.png``: a summary figure of every episode (top view, height and
  distance to the grasp over time, close and release marked);
* ``<mode>_seed<k>_stills.png``: with a video, a strip of frames at the close, the
  release and the end;
* ``summary.json``: every episode's result and the rates.

    python examples/handover.py                       # shipped defaults, a few minutes on 2 cores
    python examples/handover.py --controller oracle --seeds 8 --no-video
    python examples/handover.py --modes handover_easy --seeds 1 --steps 60 --size 320x240

A handful of episodes gives wide intervals: the benchmark (``docs/benchmark/README.md``)
is what measures the controllers.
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

from dynamoma.agents import AGENTS, agent_info, make_agent  # noqa: E402
from dynamoma.sim.env import DommEnv  # noqa: E402
from dynamoma.sim.render import OVERLAY_COLOURS  # noqa: E402
from dynamoma.sim.runner import wilson_interval  # noqa: E402
from dynamoma.sim.scenarios import preset  # noqa: E402

MODES = "handover_easy,handover_hard"
#: Legend line of the video, in the overlay's own colours.
LEGEND = [
    ("predicted grasp trajectories  ", OVERLAY_COLOURS["mode"][:3]),
    ("selected  ", OVERLAY_COLOURS["selected"][:3]),
    ("g_cur  ", OVERLAY_COLOURS["g_cur"][:3]),
    ("g*  ", OVERLAY_COLOURS["g_star"][:3]),
    ("(frames: x y z = red green blue)", (0.85, 0.85, 0.85)),
]


class Recorder:
    """The video's frames: the third-person :class:`~dynamoma.sim.render.EpisodeView` with
    the agent's prediction drawn, a status line and the legend, and the wrist camera's
    RGB image (the detector's mask in green) inset at the bottom right."""

    def __init__(self, env: DommEnv, width: int = 640, height: int = 480, shadows: bool = True) -> None:
        import mujoco

        from dynamoma.sim.render import EpisodeView, make_renderer
        from dynamoma.sim.robot_spec import CAMERA_NAME

        self.env, self.width, self.height = env, width, height
        self.view = EpisodeView(env.world, width, height, shadows=shadows)
        sc = env.scenario
        self.wrist = make_renderer(env.world.model, sc.camera_width, sc.camera_height)
        self.wrist.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self._camera_name = CAMERA_NAME

    def reset(self) -> None:
        self.view.reset()

    def frame(self, agent, obs: dict, info: dict, status: list, overlay: bool = True) -> np.ndarray:
        """One frame of the world as it is now, with what ``agent``'s last ``act`` thought."""
        from dynamoma.sim.render import draw_text

        trajectories, selected = prediction_of(agent)
        a = thinking(agent)
        img = self.view.render(trajectories, selected, a.last_g_cur, a.last_g_star, overlay=overlay)
        self._inset(img, obs)
        draw_text(img, status, top=True)
        draw_text(img, [LEGEND], top=False, size=max(8, self.height // 40))
        return img

    def _inset(self, img: np.ndarray, obs: dict) -> None:
        """The wrist camera's RGB image (what the robot sees: no hand shape), the detector's
        mask tinted green, upscaled to a third of the frame's width, at the bottom right."""
        self.wrist.update_scene(self.env.world.data, camera=self._camera_name)
        rgb = self.wrist.render().astype(np.float32)
        mask = obs.get("mask")
        if mask is not None and np.shape(mask) == rgb.shape[:2]:
            m = np.asarray(mask, bool)
            rgb[m] = 0.6 * rgb[m] + 0.4 * np.array([40.0, 230.0, 60.0])
        scale = max(1, int(round(self.width / 3 / rgb.shape[1])))
        inset = np.kron(rgb.astype(np.uint8), np.ones((scale, scale, 1), dtype=np.uint8))
        h, w = inset.shape[:2]
        H, W = img.shape[:2]
        band = max(8, self.height // 40) * 2  # the legend's band at the bottom
        if h + band + 6 > H or w + 6 > W:
            return
        y1, x1 = H - band - 3, W - 3
        img[y1 - h - 2 : y1 + 2, x1 - w - 2 : x1 + 2] = 255
        img[y1 - h : y1, x1 - w : x1] = inset
        from dynamoma.sim.render import draw_text

        label = img[y1 - h : y1, x1 - w : x1]
        draw_text(label, ["wrist camera, detector mask"], size=max(8, self.height // 48))

    def close(self) -> None:
        self.view.close()
        self.wrist.close()


def thinking(agent):
    """The agent whose ``last_*`` hooks say what ``agent`` thought: itself, or the base
    agent that a policy (``dynamoma-rl``) wraps."""
    return agent if hasattr(agent, "last_g_cur") else getattr(agent, "base", agent)


def prediction_of(agent) -> tuple[np.ndarray | None, int | None]:
    """The K trajectories and the selected index of ``agent``'s last ``act``: all modes of a
    predictor that gives them (``last_prediction``), else its one trajectory; ``(None,
    None)`` when it predicted nothing this step."""
    agent = thinking(agent)
    traj = getattr(agent, "last_trajectory", None)
    if traj is None:
        return None, None
    p = getattr(agent, "last_prediction", None)
    if p is not None and np.array_equal(p.best, traj):
        return p.trajectories, int(p.selected)
    return np.asarray(traj)[None], 0


def run_episode(env: DommEnv, agent, seed: int, recorder: Recorder | None = None, writer=None,
                stride: int = 1, stills: list | None = None) -> dict:
    """One handover episode, start to end. Writes every ``stride``-th control step's frame
    to ``writer`` (and, into ``stills``, the frames at the close, the release and the end);
    returns the episode's result and its time series (see :func:`summary_figure`)."""
    obs, info = env.reset(seed=seed)
    agent.reset()
    if recorder is not None:
        recorder.reset()
    dt, name = env.scenario.control_dt, env.object_name
    matcher = env.matcher(name)
    keys = ("base", "tcp", "object", "g_cur")
    series = {k: [] for k in ("time", "truth_distance", "estimate_distance", *keys)}
    events: dict[str, float | None] = {"close": None, "release": None, "lift": None}
    mode_seen, step, result = None, 0, None
    hooks = thinking(agent)
    while True:
        action = agent.act(obs, agent_info(agent, info))
        t = float(obs["time"][0])
        T_tcp = np.asarray(obs["tcp_pose"], float)
        g_cur = hooks.last_g_cur
        series["time"].append(t)
        series["base"].append(np.r_[env.world.q()[:2], 0.0])
        series["tcp"].append(T_tcp[:3, 3])
        series["object"].append(info["true_object_center"])
        series["g_cur"].append(np.asarray(g_cur[:3]) if g_cur is not None else np.full(3, np.nan))
        series["truth_distance"].append(matcher.match(T_tcp, info["true_object_pose"]).position_error)
        series["estimate_distance"].append(np.linalg.norm(g_cur[:3] - T_tcp[:3, 3]) if g_cur is not None else np.nan)
        if hooks.last_mode == "lift" and mode_seen != "lift" and events["lift"] is None:
            events["lift"] = t
        mode_seen = hooks.last_mode
        closing = bool(action.get("close", False) if isinstance(action, dict) else getattr(action, "close", False))
        if closing and events["close"] is None:
            events["close"] = t
        if not info["object_held_by_hand"] and events["release"] is None:
            events["release"] = t
        if writer is not None and step % stride == 0:
            frame = recorder.frame(agent, obs, info, _status(env, agent, info, t, closing))
            writer.append(frame)
            _keep_still(stills, events, t, frame)
        step += 1
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            result = vars(info["result"])
            break
    if writer is not None:
        # The end as it is, held for half a second with the outcome.
        frame = recorder.frame(agent, obs, info, _status(env, agent, info, float(obs["time"][0]), False, result))
        for _ in range(max(1, int(round(0.5 / (stride * dt))))):
            writer.append(frame)
        if stills is not None:
            stills.append(("end", frame))
    # The moments as the environment counts them (the step after which each happened).
    events["close"] = result["steps"] * dt if result["closed"] else None
    events["release"] = result["release_step"] * dt if result["release_step"] is not None else None
    out = {k: np.asarray(v, float) for k, v in series.items()}
    return {"result": result, "series": out, "events": events}


def _status(env: DommEnv, agent, info: dict, t: float, closing: bool, result: dict | None = None) -> list:
    """The video's two status lines: what runs, and what happens now (or how it ended)."""
    sc = env.scenario
    first = f"{sc.name}  seed {env.episode_seed}  {env.object_name}  ({agent.name})"
    if result is not None:
        colour = (0.4, 1.0, 0.4) if result["hold"] else (1.0, 0.45, 0.4)
        return [first, [(f"t {t:4.1f} s  episode over: {result['outcome']}  ", colour),
                        (f"HoldSR {'yes' if result['hold'] else 'no'}, GraspSR {'yes' if result['grasp'] else 'no'}",
                         colour)]]
    held = "holds the object" if info["object_held_by_hand"] else "has let go"
    gripper = 100.0 * float(env.world.q()[-1])
    command = "close" if closing else "open"
    mode = thinking(agent).last_mode
    return [first, f"t {t:4.1f} s  agent: {mode}  gripper: {command}, {gripper:3.1f} cm  hand {held}"]


def _keep_still(stills: list | None, events: dict, t: float, frame: np.ndarray) -> None:
    """Keep the first frame at or after the close and the release."""
    if stills is None:
        return
    have = {name for name, _ in stills}
    for name in ("close", "release"):
        if events[name] is not None and name not in have and t >= events[name]:
            stills.append((name, frame))


def summary_figure(episode: dict, path: Path, title: str) -> Path:
    """The episode's summary figure (:func:`dynamoma.sim.figures.plot_episode`)."""
    from dynamoma.sim.figures import plot_episode

    s = episode["series"]
    return plot_episode(
        s["time"], {k: s[k] for k in ("base", "tcp", "object", "g_cur")},
        {"tcp to the best-matching annotated grasp (truth, as GraspSR)": s["truth_distance"],
         "tcp to g_cur (agent's estimate)": s["estimate_distance"]},
        episode["events"], path, title=title,
    )


def save_stills(stills: list, path: Path) -> Path:
    """The kept frames side by side in one PNG."""
    from PIL import Image

    frames = [f for _, f in stills]
    Image.fromarray(np.concatenate(frames, axis=1)).save(path)
    return path


def rate_line(label: str, flags: list[bool]) -> str:
    """``label k / n = p % [lo, hi]`` with the 95 % Wilson score interval."""
    k, n = int(sum(flags)), len(flags)
    lo, hi = wilson_interval(k, n)
    return f"{label} {k}/{n} = {100.0 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, got {text!r}") from None
    if w < 64 or h < 48 or w % 2 or h % 2 or w > 1280 or h > 960:
        raise argparse.ArgumentTypeError(f"size must be even, from 64x48 to 1280x960, got {text!r}")
    return w, h


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", default="dynamoma", choices=sorted(AGENTS))
    p.add_argument("--seeds", type=int, default=4, help="episodes per mode: seeds 0..N-1 (default 4)")
    p.add_argument("--modes", default=MODES, help=f"comma-separated scenario presets (default {MODES})")
    p.add_argument("--grasp-source", default="camera", choices=["camera", "annotations"])
    p.add_argument("--steps", type=int, default=None, help="episode limit in control steps (default: the scenario's)")
    p.add_argument("--out", default="out/handover", help="folder for the videos, figures and JSON")
    p.add_argument("--no-video", action="store_true", help="write no video (figures and JSON only)")
    p.add_argument("--format", default="auto", choices=["auto", "mp4", "gif"],
                   help="video format (auto: MP4, else GIF)")
    p.add_argument("--size", type=_size, default=(640, 480), help="video frame size WIDTHxHEIGHT (default 640x480)")
    p.add_argument("--fps", type=float, default=25.0,
                   help="video frame rate: every k-th control step is a frame, k = control rate / fps (default 25)")
    p.add_argument("--no-shadows", action="store_true", help="faster frames (about 100 ms each less on a CPU)")
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error("--seeds must be at least 1")
    if not args.fps > 0:
        p.error(f"--fps must be positive, got {args.fps}")
    from dynamoma.sim.render import VideoWriter

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    summary: dict = {"controller": args.controller, "grasp_source": args.grasp_source, "modes": {}}
    rows_all: list[dict] = []
    t0 = time.perf_counter()
    agent = make_agent(args.controller)
    for mode in modes:
        sc = preset(mode)
        if args.steps is not None:
            sc = sc.replace(episode_steps=args.steps)
        stride = max(1, int(round(1.0 / (args.fps * sc.control_dt))))
        fps = 1.0 / (stride * sc.control_dt)  # real time: one frame per `stride` control steps
        env = DommEnv(sc, grasp_source=args.grasp_source, render_mode="rgb_array")
        rows = []
        for seed in range(args.seeds):
            record = seed == 0 and not args.no_video
            writer = recorder = stills = None
            if record:
                env.reset(seed=seed)  # the world of this seed's object, for the renderers
                recorder = Recorder(env, *args.size, shadows=not args.no_shadows)
                writer, stills = VideoWriter(out / f"{mode}_seed{seed}", fps, args.format), []
            ep = run_episode(env, agent, seed, recorder, writer, stride, stills)
            r = ep["result"]
            rows.append(r)
            close = "no close" if not r["closed"] else (
                f"closed at {r['steps'] * sc.control_dt:4.1f} s, tcp {100 * r['pos_error']:.1f} cm / "
                f"{r['rot_error_deg']:.1f} deg from an annotated grasp")
            print(f"{mode:<14s} seed {seed}: {r['object']:<26s} grasp {'yes' if r['grasp'] else 'no ':3s} "
                  f"held {'yes' if r['hold'] else 'no ':3s} ({r['outcome']}; {close}; "
                  f"episode {r['episode_steps'] * sc.control_dt:.1f} s)")
            fig = summary_figure(ep, out / f"{mode}_seed{seed}.png",
                                 f"{mode} seed {seed}: {r['object']}, {args.controller}, outcome {r['outcome']}")
            print(f"  figure: {fig}")
            if record:
                video = writer.close()
                recorder.close()
                print(f"  video:  {video} ({writer.frames} frames at {fps:g} fps, real time)")
                if stills:
                    print(f"  stills: {save_stills(stills, out / f'{mode}_seed{seed}_stills.png')}")
        env.close()
        rows_all += rows
        summary["modes"][mode] = {
            "seeds": list(range(args.seeds)), "episode_steps": sc.episode_steps,
            "hold_success": float(np.mean([r["hold"] for r in rows])),
            "grasp_success": float(np.mean([r["grasp"] for r in rows])),
            "episodes": rows,
        }
        print(f"{mode}: {rate_line('HoldSR', [r['hold'] for r in rows])}, "
              f"{rate_line('GraspSR', [r['grasp'] for r in rows])} (95 % Wilson intervals)")
    hold, grasp = [r["hold"] for r in rows_all], [r["grasp"] for r in rows_all]
    summary["hold_success"], summary["grasp_success"] = float(np.mean(hold)), float(np.mean(grasp))
    print(f"all {len(rows_all)} episodes ({args.controller}, seeds 0..{args.seeds - 1} per mode, not picked): "
          f"{rate_line('HoldSR', hold)}, {rate_line('GraspSR', grasp)} (95 % Wilson intervals); "
          "the benchmark's numbers are in docs/benchmark/README.md")
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    print(f"done in {time.perf_counter() - t0:.0f} s; results in {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
