"""Offline evaluation of grasp-trajectory predictors (``dynamoma eval-predictor``).

On a data split (default: the held-out test split) and for every predictor (linear
extrapolation and the Kalman filter on ``g_cur``, the object-twist extrapolation, i.e. the
learned predictor's motion prior alone, with (``twist``) and without (``velocity``) the
fitted angular velocity, and ``sighted``, the velocity fitted on the object's last
sightings, which an object out of view keeps; and each learned checkpoint given), per
setting and over all frames:

* ``ade_cm`` / ``fde_cm``: mean / final position error of the selected mode (cm);
* ``rot_ade_deg`` / ``rot_fde_deg``: the same for rotation, with the 180-degree symmetric
  grasp distance (degrees);
* ``min_ade_cm``: the smallest ADE over the K modes;
* ``miss_rate``: fraction of frames whose selected mode is ever more than
  :data:`MISS_THRESHOLD_M` from the truth over the horizon;
* ``consistency_cm``: mean position discrepancy between the selected predictions made at
  consecutive frames (t and t + frame period, the period being a whole number of
  prediction steps) over their common horizon; ``switch_rate``: how often the selected
  mode index changes between those frames;
* ``anchor_entropy_bits`` (and ``_norm``: divided by log2 K): entropy of the selected
  mode's histogram;
* ``ade_seen_cm`` / ``ade_unseen_cm`` and ``unseen_share``: the ADE over the frames whose
  newest history row is a sighting of the object, and over those in which it has been
  out of view for more than :data:`UNSEEN_AFTER` s (their share of the frames);
* ``latency_ms`` (median wall time of one batch-1 ``predict`` call, features included, on
  histories of 4x4 poses as an agent passes them) and
  ``latency_cpu_ms`` (its median CPU time, robust to a busy machine); ``parameters``. A
  learned predictor runs on the first of ``backends`` (:mod:`dynamoma.predict.runtime`);
  ``latency_by_backend`` holds the latency on each of them, measured in turn in the same run.

A learned predictor selects its mode as its agent does: stickily along each episode's
frames with the checkpoint's ``keep_ratio`` (:mod:`dynamoma.predict.selection`); its
trajectories under other selection rules are rows of their own: ``NAME:argmax`` (plain
argmax), ``NAME:risk`` and ``NAME:risk-sticky`` (minimum Bayes risk,
:func:`~dynamoma.predict.selection.risk_selection`). ``goals`` (:func:`goal_check`): the
learned predictor's ADE against the best model-based one per setting, and its switch rate.

The baselines see the same history as the learned predictors (the grid of the data, NaN
rows dropped). A checkpoint whose feature config differs from the data's collection
config in any of :data:`~dynamoma.predict.checkpoint.FEATURE_FIELDS` (say ``history_dt``)
is refused with a ``ValueError`` naming the field.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from dynamoma.kinematics.rotations import grasp_rotation_distance, r6_to_matrix
from dynamoma.predict.baselines import (KalmanFilterPredictor, LinearExtrapolation, ObjectTwistExtrapolation,
                                        fresh_sightings)
from dynamoma.predict.data import SequenceData, load_split
from dynamoma.predict.interface import as_transforms
from dynamoma.predict.selection import (MAX_SWITCH_RATE, RISK_KEEP_RATIO, previous_frames, risk_selection,
                                         sticky_selection)

__all__ = ["MISS_THRESHOLD_M", "evaluate_predictions", "run_predictor", "main"]

MISS_THRESHOLD_M = 0.05
NAMES = {"truncated": "dynamoma", "vanilla": "vanilla", "regression": "regressor"}


def run_predictor(pred, data: SequenceData, batch: int = 256):
    """(trajectories list of K x T x 9, selected (N,), confidences (N, K)) over all frames.
    A learned predictor with a ``keep_ratio`` below 1 selects stickily along each episode's
    frames by its own rule (:func:`~dynamoma.predict.selection.sticky_selection`, or
    :func:`~dynamoma.predict.selection.risk_selection` for ``selection = "risk"``), as its
    agent does."""
    trajs, sel, confs = [], [], []
    if hasattr(pred, "predict_batch"):
        for s in range(0, len(data), batch):
            out = pred.predict_batch([data.history(i) for i in range(s, min(s + batch, len(data)))])
            trajs += [o.trajectories for o in out]
            sel += [o.selected for o in out]
            confs += [o.confidences for o in out]
        keep = getattr(pred, "keep_ratio", 1.0)
        if keep < 1.0:
            prev = previous_frames(data.episode, data.step, int(data.meta["config"]["frame_every"]))
            if getattr(pred, "selection", "confidence") == "risk":
                sel = risk_selection(np.asarray(trajs)[..., :3], np.asarray(confs), prev, keep)
            else:
                sel = sticky_selection(np.asarray(confs), prev, keep)
            return trajs, sel, np.asarray(confs)
    else:
        for i in range(len(data)):
            o = pred.predict(data.history(i, drop_missing=True))
            trajs.append(o.trajectories)
            sel.append(o.selected)
            confs.append(o.confidences)
    return trajs, np.asarray(sel), np.asarray(confs)


def _consistency_pairs(data: SequenceData, dt: float) -> tuple[np.ndarray, np.ndarray, int]:
    cfg = data.meta["config"]
    period = cfg["frame_every"] * 0.02  # control step of the DOMM presets
    shift = int(round(period / dt))
    if shift < 1 or abs(shift * dt - period) > 1e-6:
        return np.zeros(0, int), np.zeros(0, int), 0
    key = {(int(e), int(s)): i for i, (e, s) in enumerate(zip(data.episode, data.step))}
    a, b = [], []
    for i, (e, s) in enumerate(zip(data.episode, data.step)):
        j = key.get((int(e), int(s) + cfg["frame_every"]))
        if j is not None:
            a.append(i)
            b.append(j)
    return np.asarray(a, int), np.asarray(b, int), shift


#: A frame whose object has been out of view for longer than this (s) counts as unseen.
UNSEEN_AFTER = 0.3


def sighting_age(data: SequenceData) -> np.ndarray:
    """For each frame, the time (s) since the newest sighting of the object in its history
    (0: seen in the frame's newest row; :func:`~dynamoma.predict.baselines.fresh_sightings`)."""
    age = np.full(len(data), np.inf)
    for i in range(len(data)):
        h = data.history(i, drop_missing=True)
        if len(h.times):
            age[i] = h.times[-1] - fresh_sightings(h.times, h.object_poses)[0][-1]
    return age


def evaluate_predictions(trajs, sel, data: SequenceData, dt: float, mask: np.ndarray | None = None,
                         age: np.ndarray | None = None) -> dict:
    """Metrics of predictions over the frames in ``mask`` (all by default); with ``age``
    (:func:`sighting_age`) also the ADE with the object in view and out of view."""
    n = len(data)
    mask = np.ones(n, bool) if mask is None else mask
    idx = np.flatnonzero(mask)
    gt = data.target.astype(np.float64)
    pos_err, rot_err, min_ade = [], [], []
    for i in idx:
        tr = trajs[i]
        best = tr[sel[i]]
        pos_err.append(np.linalg.norm(best[:, :3] - gt[i, :, :3], axis=1))
        rot_err.append(grasp_rotation_distance(r6_to_matrix(best[:, 3:]), r6_to_matrix(gt[i, :, 3:])))
        min_ade.append(np.linalg.norm(tr[:, :, :3] - gt[i, None, :, :3], axis=2).mean(1).min())
    pe, re = np.asarray(pos_err), np.degrees(np.asarray(rot_err))
    a, b, shift = _consistency_pairs(data, dt)
    keep = mask[a] & mask[b] if len(a) else np.zeros(0, bool)
    a, b = a[keep], b[keep]
    if len(a) and shift < gt.shape[1]:
        disc = [np.linalg.norm(trajs[i][sel[i]][shift:, :3] - trajs[j][sel[j]][:-shift, :3], axis=1).mean() for i, j in zip(a, b)]
        consistency = 100 * float(np.mean(disc))
        switch = float(np.mean(sel[a] != sel[b]))
    else:
        consistency, switch = float("nan"), float("nan")
    K = trajs[idx[0]].shape[0] if len(idx) else 1
    hist = np.bincount(sel[idx], minlength=K).astype(float)
    p = hist / max(hist.sum(), 1)
    ent = float(-(p[p > 0] * np.log2(p[p > 0])).sum())
    by_view = {}
    if age is not None and len(idx):
        a_idx, ade = age[idx], pe.mean(axis=1)
        seen, unseen = a_idx <= 1e-9, a_idx > UNSEEN_AFTER
        by_view = {"ade_seen_cm": 100 * float(ade[seen].mean()) if seen.any() else float("nan"),
                   "ade_unseen_cm": 100 * float(ade[unseen].mean()) if unseen.any() else float("nan"),
                   "unseen_share": float(unseen.mean())}
    return {
        **by_view,
        "frames": int(len(idx)),
        "ade_cm": 100 * float(pe.mean()), "fde_cm": 100 * float(pe[:, -1].mean()),
        "rot_ade_deg": float(re.mean()), "rot_fde_deg": float(re[:, -1].mean()),
        "min_ade_cm": 100 * float(np.mean(min_ade)),
        "miss_rate": float(np.mean(pe.max(1) > MISS_THRESHOLD_M)),
        "consistency_cm": consistency, "switch_rate": switch,
        "anchor_entropy_bits": ent, "anchor_entropy_norm": ent / np.log2(K) if K > 1 else 0.0,
    }


def measure_latency(pred, data: SequenceData, calls: int = 200, learned: bool = True) -> dict:
    """Median wall and CPU time (ms) of one batch-1 ``predict`` call over test histories."""
    if calls <= 0:
        return {"latency_ms": float("nan"), "latency_cpu_ms": float("nan")}
    hs = [data.history(i, drop_missing=not learned) for i in np.linspace(0, len(data) - 1, min(50, len(data))).astype(int)]
    # Poses as 4x4 transforms, as an agent passes them (the files hold 9-D rows).
    hs = [replace(h, object_poses=as_transforms(h.object_poses), camera_poses=as_transforms(h.camera_poses))
          if h.object_poses is not None else h for h in hs]
    for h in hs[:5]:
        pred.predict(h)
    wall, cpu = [], []
    for k in range(calls):
        h = hs[k % len(hs)]
        t0, c0 = time.perf_counter(), time.thread_time()
        pred.predict(h)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
    return {"latency_ms": 1000 * float(np.median(wall)), "latency_cpu_ms": 1000 * float(np.median(cpu))}


def _default_checkpoints() -> list[Path]:
    from dynamoma.predict.diffusion import default_checkpoint

    d = default_checkpoint().parent
    return [p for p in (default_checkpoint(), d / "vanilla.pt", d / "regression.pt") if p.is_file()]


def main(data: str, checkpoints: list[str] | None = None, json_path: str | None = None, figure: str | None = None,
         max_frames: int = 0, latency_calls: int = 200, backends: tuple[str, ...] = ("onnxruntime",)) -> int:
    from dynamoma.predict.checkpoint import check_feature_config
    from dynamoma.predict.diffusion import load_predictor
    from dynamoma.predict.runtime import check_backend

    backends = tuple(check_backend(b) for b in backends)
    if not backends:
        raise ValueError("eval-predictor: no backend given")
    d = load_split(data)
    if max_frames and len(d) > max_frames:
        d = d.subset(np.sort(np.random.default_rng(0).choice(len(d), max_frames, replace=False)))
    cfg = d.meta["config"]
    T, dt = cfg["horizon"], cfg["dt"]
    # Baseline settings chosen by position ADE on the val split (docs/predict.md): a 20-sample
    # (0.38 s) window for lin (10: 5.64, 20: 5.10, 40: 5.69 cm) and an acceleration noise of
    # 0.25 m/s^2 for kf (0.1: 5.34, 0.25: 4.85, 0.5: 5.09 cm, with 0.01 m measurement noise).
    preds = {"lin": LinearExtrapolation(horizon=T, dt=dt, window=20),
             "kf": KalmanFilterPredictor(horizon=T, dt=dt, accel_noise=0.25)}
    paths = [Path(p) for p in checkpoints] if checkpoints else _default_checkpoints()
    learned = [load_predictor(p, backend=backends[0]) for p in paths]
    windows = [lp.features.prior_window for lp in learned if lp.features.prior != "none"]
    preds["twist"] = ObjectTwistExtrapolation(horizon=T, dt=dt, window=windows[0] if windows else 0.4)
    # The object's fitted velocity alone; window by val ADE (0.2: 7.02, 0.3: 6.95, 0.4: 7.08 cm).
    preds["velocity"] = ObjectTwistExtrapolation(horizon=T, dt=dt, window=0.3, spin=False)
    # The same on the sightings within 0.25 s of the newest one (val: 0.15 7.01, 0.2 6.64, 0.25 6.61, 0.3 6.67 cm).
    preds["sighted"] = ObjectTwistExtrapolation(horizon=T, dt=dt, window=0.25, spin=False, sighted=True)
    for p, lp in zip(paths, learned):
        if lp.horizon != T or abs(lp.dt - dt) > 1e-9:
            raise ValueError(f"{p}: predicts {lp.horizon} x {lp.dt} s, the data has {T} x {dt} s")
        check_feature_config(lp.features, cfg, f"{p} (against {data})")
        name = NAMES.get(lp.core.method, lp.core.method)
        while name in preds:
            name += "'"
        preds[name] = lp
    settings = d.settings
    results: dict = {"data": str(data), "frames": len(d), "miss_threshold_m": MISS_THRESHOLD_M, "predictors": {}}
    age = sighting_age(d)
    outputs = {}
    for name, pr in preds.items():
        learned = hasattr(pr, "predict_batch")
        trajs, sel, confs = run_predictor(pr, d)
        outputs[name] = (trajs, sel)
        r = _by_setting(trajs, sel, d, dt, age)
        multi = learned and trajs and trajs[0].shape[0] > 1
        if multi:
            r["keep_ratio"], r["temperature"], r["selection"] = float(pr.keep_ratio), float(pr.temperature), pr.selection
        r.update(measure_latency(pr, d, latency_calls, learned))
        if learned:
            r["backend"] = pr.backend
            r["latency_by_backend"] = {pr.backend: {k: r[k] for k in ("latency_ms", "latency_cpu_ms")}}
            for b in backends[1:]:
                other = type(pr)(pr.core, pr.features, seed=pr.seed, meta=pr.meta, num_threads=pr.num_threads, backend=b)
                r["latency_by_backend"][b] = measure_latency(other, d, latency_calls, learned)
        r["parameters"] = pr.num_parameters() if learned else 0
        r["num_modes"] = int(trajs[0].shape[0])
        if learned:
            r["checkpoint"] = str(getattr(pr, "meta", {}).get("checkpoint", ""))
        results["predictors"][name] = r
        if multi:  # the same trajectories under the other selection rules
            for rule, alt in _other_selections(trajs, confs, d).items():
                results["predictors"][f"{name}:{rule}"] = {
                    **_by_setting(trajs, alt, d, dt, age), "selection_of": name,
                    **{k: r[k] for k in ("latency_ms", "latency_cpu_ms", "parameters", "num_modes")}}
    results["goals"] = goal_check(results)
    print(format_table(results, settings))
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(results, indent=2))
    if figure:
        plot_examples(d, outputs, figure)
    return 0


def _by_setting(trajs, sel, d: SequenceData, dt: float, age: np.ndarray | None = None) -> dict:
    """:func:`evaluate_predictions` over all frames (``"all"``) and per setting."""
    r = {"all": evaluate_predictions(trajs, sel, d, dt, age=age)}
    for si, s in enumerate(d.settings):
        m = d.setting == si
        if m.any():
            r[s] = evaluate_predictions(trajs, sel, d, dt, m, age=age)
    return r


def _other_selections(trajs, confs: np.ndarray, d: SequenceData) -> dict[str, np.ndarray]:
    """A multi-mode predictor's modes selected by each rule of the comparison, whatever its
    own: plain ``argmax``, ``risk`` (minimum Bayes risk) and ``risk-sticky`` (with
    :data:`~dynamoma.predict.selection.RISK_KEEP_RATIO`)."""
    prev = previous_frames(d.episode, d.step, int(d.meta["config"]["frame_every"]))
    pos = np.asarray(trajs)[..., :3]
    return {"argmax": np.argmax(confs, axis=1), "risk": risk_selection(pos, confs),
            "risk-sticky": risk_selection(pos, confs, prev, RISK_KEEP_RATIO)}


#: Settings where the learned predictor must beat every model-based one by GOAL_GAIN, and
#: those where it must be no worse than the motion prior alone (``twist`` and its variants).
GOAL_MOTION = ("curved", "speed_change", "reversal", "handover_easy", "handover_hard")
GOAL_PAPER = ("frontal", "lateral", "chasing")
GOAL_GAIN = 0.25
#: The motion prior alone, in each of its forms.
PRIOR_ALONE = ("twist", "velocity", "sighted")
#: The model-based predictors a learned one is measured against.
MODEL_BASED = ("lin", "kf") + PRIOR_ALONE


def goal_check(results: dict, name: str = "dynamoma") -> dict:
    """Per setting, the ADE of ``name`` against the best model-based predictor
    (:data:`MODEL_BASED`): on :data:`GOAL_MOTION` at least :data:`GOAL_GAIN` lower, on
    :data:`GOAL_PAPER` no higher than the motion prior alone (the best of
    :data:`PRIOR_ALONE`); and its switch rate over all frames at most
    :data:`~dynamoma.predict.selection.MAX_SWITCH_RATE`. Empty without ``name``."""
    preds = results["predictors"]
    if name not in preds:
        return {}
    out = {}
    for s in GOAL_MOTION + GOAL_PAPER:
        refs = MODEL_BASED if s in GOAL_MOTION else PRIOR_ALONE
        run = [n for n in refs if s in preds.get(n, {})]  # a result file may lack a baseline
        if s not in preds[name] or not run:
            continue
        ade = preds[name][s]["ade_cm"]
        ref_name = min(run, key=lambda n: preds[n][s]["ade_cm"])
        ref = preds[ref_name][s]["ade_cm"]
        bound = (1 - GOAL_GAIN) * ref if s in GOAL_MOTION else ref
        out[s] = {"ade_cm": ade, "reference": ref_name, "reference_ade_cm": ref, "gain": 1 - ade / ref,
                  "met": bool(ade <= bound)}
    sw = preds[name]["all"]["switch_rate"]
    out["switch_rate"] = {"value": sw, "max": MAX_SWITCH_RATE, "met": bool(sw <= MAX_SWITCH_RATE)}
    return out


def format_table(results: dict, settings: list[str]) -> str:
    names = list(results["predictors"])
    lines = [f"{'setting':<14s}{'predictor':<21s}{'ADE cm':>8s}{'FDE cm':>8s}{'rADE deg':>9s}{'rFDE deg':>9s}"
             f"{'minADE':>8s}{'miss':>6s}{'cons cm':>8s}{'switch':>7s}{'H/Hmax':>7s}"]
    for s in [*settings, "all"]:
        for n in names:
            m = results["predictors"][n].get(s)
            if m is None:
                continue
            lines.append(f"{s:<14s}{n:<21s}{m['ade_cm']:8.2f}{m['fde_cm']:8.2f}{m['rot_ade_deg']:9.2f}{m['rot_fde_deg']:9.2f}"
                         f"{m['min_ade_cm']:8.2f}{m['miss_rate']:6.2f}{m['consistency_cm']:8.2f}{m['switch_rate']:7.2f}"
                         f"{m['anchor_entropy_norm']:7.2f}")
    lines.append("")
    view = [n for n in names if "ade_seen_cm" in results["predictors"][n].get("all", {})]
    if view:
        lines.append(f"ADE cm with the object in view / out of view > {UNSEEN_AFTER} s (share of the frames out of view)")
        lines.append(f"{'predictor':<21s}" + "".join(f"{s:>15s}" for s in [*settings, "all"]))
        for n in view:
            cells = []
            for s in [*settings, "all"]:
                m = results["predictors"][n].get(s)
                cells.append(f"{m['ade_seen_cm']:6.2f} /{m['ade_unseen_cm']:6.2f}" if m else "")
            lines.append(f"{n:<21s}" + "".join(f"{c:>15s}" for c in cells))
        shares = results["predictors"][view[0]]
        lines.append(f"{'(out of view)':<21s}" + "".join(
            f"{100 * shares[s]['unseen_share']:>14.0f}%" if s in shares else f"{'':>15s}" for s in [*settings, "all"]))
        lines.append("")
    goals = results.get("goals", {})
    for s, g in goals.items():
        if s == "switch_rate":
            lines.append(f"goal switch rate <= {g['max']:.2f}: {g['value']:.3f} -> {'met' if g['met'] else 'MISSED'}")
        else:
            need = f">= {100 * GOAL_GAIN:.0f} % below" if s in GOAL_MOTION else "no worse than"
            lines.append(f"goal {s:<14s} ADE {g['ade_cm']:.2f} cm vs {g['reference']} {g['reference_ade_cm']:.2f} "
                         f"({100 * g['gain']:+.0f} %, {need}) -> {'met' if g['met'] else 'MISSED'}")
    if goals:
        lines.append("")
    for n in names:
        r = results["predictors"][n]
        if "selection_of" in r:
            continue
        by = r.get("latency_by_backend", {})
        for b, lat in by.items() or [("", r)]:
            lines.append(f"{n:<11s} latency {lat['latency_ms']:.2f} ms wall / {lat['latency_cpu_ms']:.2f} ms CPU per call"
                         f"{f' ({b})' if b else ''}, {r['parameters']} parameters, K = {r['num_modes']}")
    return "\n".join(lines)


def plot_examples(d: SequenceData, outputs: dict, path: str, n: int = 4) -> None:
    """Top view (x-y, world, cm) of a few test frames: history, truth, predictions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = d.settings
    picks = []
    for si in range(len(settings)):
        idx = np.flatnonzero(d.setting == si)
        if len(idx):
            picks.append(idx[len(idx) // 2])
    picks = picks[:n] if len(picks) >= n else picks
    fig, axes = plt.subplots(1, len(picks), figsize=(4 * len(picks), 4), squeeze=False)
    colors = {"lin": "tab:orange", "kf": "tab:green", "twist": "tab:red", "velocity": "tab:pink", "vanilla": "tab:purple",
              "regressor": "tab:brown"}
    for ax, i in zip(axes[0], picks):
        g = d.grasps[i]
        ok = np.all(np.isfinite(g), 1)
        ax.plot(100 * g[ok, 0], 100 * g[ok, 1], "k.-", lw=1, label="history (g_cur)")
        ax.plot(100 * d.target[i, :, 0], 100 * d.target[i, :, 1], "k*-", lw=2, label="truth")
        for name, (trajs, sel) in outputs.items():
            tr = trajs[i]
            if name == "dynamoma":
                for k in range(len(tr)):
                    ax.plot(100 * tr[k, :, 0], 100 * tr[k, :, 1], "-", color="tab:blue", alpha=0.15, lw=1)
                ax.plot(100 * tr[sel[i], :, 0], 100 * tr[sel[i], :, 1], "o-", color="tab:blue", lw=2, ms=3, label="dynamoma (selected; all modes faint)")
            else:
                ax.plot(100 * tr[sel[i], :, 0], 100 * tr[sel[i], :, 1], "-", color=colors.get(name, "gray"), lw=1.5, label=name)
        ax.set_title(f"{settings[d.setting[i]]} (episode {d.episode[i]}, step {d.step[i]})", fontsize=9)
        ax.set_xlabel("x (cm, world)"); ax.set_ylabel("y (cm)"); ax.axis("equal"); ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
