"""Pictures for the docs: DOMM object paths (a top view, x-y in the robot's start frame,
and the height over time of a few sampled paths per setting, :func:`plot_paths`) and the
summary of one episode (:func:`plot_episode`).

    python -m dynamoma.sim.figures --out docs/domm/domm_plus_paths.png

Uses matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from dynamoma.sim.motion import sample_motion
from dynamoma.sim.scenarios import DOMM_PLUS_SETTINGS, PAPER_SETTINGS, Scenario, preset

__all__ = ["plot_paths", "plot_episode", "main"]


def _paths(sc: Scenario, seed: int, dt: float = 0.05) -> tuple[np.ndarray, np.ndarray, float]:
    """Times (s), positions (m, world) over the episode, and when the stand-off brake
    starts (s; ``inf`` without one)."""
    m = sample_motion(sc, np.random.default_rng(seed))
    t = np.arange(0.0, sc.duration + dt / 2, dt)
    return t, m.position(t), m.brake_start


def plot_paths(settings: Sequence[str] = DOMM_PLUS_SETTINGS, seeds: Iterable[int] = range(8),
               out: str | Path = "docs/domm/domm_plus_paths.png", paper_panel: bool = True) -> Path:
    """One column per setting of ``settings`` (presets), the paths of ``seeds``: top view
    (x-y, m) above, height (m) over the episode's time (s) below; with ``paper_panel``
    a first column shows the three paper settings together (one colour per setting).
    The robot's start (origin, facing +x) and the stand-off disc are drawn; a square marks
    where a path's stand-off brake starts. Returns the written file."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = list(seeds)
    columns = ([("paper settings", list(PAPER_SETTINGS))] if paper_panel else []) + [(s, [s]) for s in settings]
    fig, axes = plt.subplots(2, len(columns), figsize=(3.6 * len(columns), 7.0), squeeze=False,
                             gridspec_kw={"height_ratios": [2.2, 1.0]})
    seed_colours = plt.get_cmap("tab10")
    setting_colours = {"frontal": "tab:blue", "lateral": "tab:orange", "chasing": "tab:green"}
    for col, (title, names) in enumerate(columns):
        top, side = axes[0, col], axes[1, col]
        for name in names:
            sc = preset(name)
            for i, seed in enumerate(seeds):
                t, p, brake = _paths(sc, seed)
                c = setting_colours[name] if len(names) > 1 else seed_colours(i % 10)
                label = name if len(names) > 1 and i == 0 else None
                top.plot(p[:, 0], p[:, 1], color=c, lw=1.0, label=label)
                top.plot(p[0, 0], p[0, 1], "o", color=c, ms=3)
                side.plot(t, p[:, 2], color=c, lw=0.8)
                if brake <= t[-1]:
                    k = int(np.searchsorted(t, brake))
                    top.plot(p[k, 0], p[k, 1], "s", color=c, ms=4, mfc="none")
        r = preset(names[0]).standoff_radius
        a = np.linspace(0, 2 * math.pi, 100)
        top.plot(r * np.cos(a), r * np.sin(a), "k--", lw=0.8)
        top.plot([0], [0], marker=(3, 0, -90), color="k", ms=9)
        top.set_aspect("equal", adjustable="datalim")
        top.set_title(title)
        top.set_xlabel("x (m)")
        top.set_ylabel("y (m)")
        top.grid(alpha=0.3)
        if len(names) > 1:
            top.legend(fontsize=8, loc="best")
        side.set_xlabel("t (s)")
        side.set_ylabel("height (m)")
        side.grid(alpha=0.3)
    return _save(fig, out, 110, f"DOMM object paths (seeds {seeds[0]}..{seeds[-1]}; dashed: stand-off radius, "
                                "square: stand-off brake starts)")


def _save(fig, out: str | Path, dpi: int, title: str | None = None) -> Path:
    """Title, lay out, write (making the folder) and close ``fig``; the path written."""
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


#: Line styles of the episode summary's paths: (colour, line style, label).
_EPISODE_STYLE = {
    "base": ("0.45", "-", "robot base"),
    "tcp": ("tab:blue", "-", "tcp"),
    "object": ("tab:orange", "-", "object centre"),
    "g_cur": ("tab:olive", ":", "g_cur (agent's grasp estimate)"),
}
_EVENT_STYLE = {"close": ("tab:red", "close commanded"), "release": ("tab:green", "hand lets go"),
                "lift": ("tab:purple", "lift starts")}


def plot_episode(time: np.ndarray, paths: Mapping[str, np.ndarray], distances: Mapping[str, np.ndarray],
                 events: Mapping[str, float | None], out: str | Path, title: str = "",
                 grasp_tolerance: float | None = 0.10) -> Path:
    """One episode on one page: top view (x-y, m, equal axes fitted to the data), height (m)
    over time, and distances (m) over time, the moments of ``events`` marked.

    ``time`` (n,) s; ``paths``: name -> (n, 3) world positions (m), any of ``base``,
    ``tcp``, ``object``, ``g_cur`` (NaN rows where unknown); ``distances``: label -> (n,)
    m; ``events``: name -> time (s) or ``None``, any of ``close``, ``release``, ``lift``
    (drawn as vertical lines in the time panels and as markers on the tcp path in the top
    view); ``grasp_tolerance``: a dashed line in the distance panel (GraspSR's 0.10 m).
    Returns the written file."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(time, float)
    fig, (top, height, dist) = plt.subplots(1, 3, figsize=(15, 5.6), gridspec_kw={"width_ratios": [1.1, 1, 1]})
    xy = []
    for name, P in paths.items():
        P = np.asarray(P, float)
        colour, style, label = _EPISODE_STYLE.get(name, (None, "-", name))
        top.plot(P[:, 0], P[:, 1], color=colour, ls=style, lw=1.5, label=label)
        ok = np.isfinite(P[:, 0])
        if ok.any():
            first = np.flatnonzero(ok)[0]
            top.plot(P[first, 0], P[first, 1], "o", color=colour, ms=5, mfc="white")
            xy.append(P[ok, :2])
        if name != "base":  # the base stays on the floor
            height.plot(t, P[:, 2], color=colour, ls=style, lw=1.5, label=label)
    tcp = paths.get("tcp")
    for name, te in events.items():
        if te is None or not np.isfinite(te):
            continue
        colour, label = _EVENT_STYLE.get(name, ("k", name))
        for ax in (height, dist):
            ax.axvline(te, color=colour, ls="--", lw=1.0, label=label)
        if tcp is not None and len(t):
            k = int(np.clip(np.searchsorted(t, te), 0, len(t) - 1))
            top.plot(tcp[k, 0], tcp[k, 1], "D", color=colour, ms=7, label=label)
    for label, d in distances.items():
        dist.plot(t, np.asarray(d, float), lw=1.5, label=label)
    if grasp_tolerance is not None:
        dist.axhline(grasp_tolerance, color="k", ls=":", lw=1.0, label=f"GraspSR tolerance {grasp_tolerance:.2f} m")
    # Equal axes that fit the data: a square box around every path, 8 % margin.
    if xy:
        pts = np.concatenate(xy)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 0.25) * 1.08
        top.set_xlim(centre[0] - half, centre[0] + half)
        top.set_ylim(centre[1] - half, centre[1] + half)
    top.set_aspect("equal", adjustable="box")
    top.set(title="top view (world)", xlabel="x (m)", ylabel="y (m)")
    height.set(title="height", xlabel="time (s)", ylabel="z (m)")
    dist.set(title="distance to the grasp", xlabel="time (s)", ylabel="m (log scale)")
    dist.set_yscale("log")
    for ax in (top, height, dist):
        ax.grid(alpha=0.3)
    for ax in (top, height, dist):  # below the panels, clear of the data
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, frameon=False)
    return _save(fig, out, 100, title)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="docs/domm/domm_plus_paths.png")
    ap.add_argument("--seeds", type=int, default=8, help="paths per setting (seeds 0..N-1)")
    args = ap.parse_args(argv)
    print(plot_paths(DOMM_PLUS_SETTINGS, range(args.seeds), args.out))


if __name__ == "__main__":
    main()
