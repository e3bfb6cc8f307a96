"""Pictures of DOMM object paths for the docs: a top view (x-y, robot start frame) and
the height over time of a few sampled paths per setting.

    python -m dynamoma.sim.figures --out docs/domm/domm_plus_paths.png

Uses matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from dynamoma.sim.motion import sample_motion
from dynamoma.sim.scenarios import DOMM_PLUS_SETTINGS, PAPER_SETTINGS, Scenario, preset

__all__ = ["plot_paths", "main"]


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
    fig.suptitle(f"DOMM object paths (seeds {seeds[0]}..{seeds[-1]}; dashed: stand-off radius, "
                 "square: stand-off brake starts)", fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="docs/domm/domm_plus_paths.png")
    ap.add_argument("--seeds", type=int, default=8, help="paths per setting (seeds 0..N-1)")
    args = ap.parse_args(argv)
    print(plot_paths(DOMM_PLUS_SETTINGS, range(args.seeds), args.out))


if __name__ == "__main__":
    main()
