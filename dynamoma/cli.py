"""The ``dynamoma`` command line. Each sub-command imports its module only when run."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

# The simulation's matrices are small: BLAS threads only contend with the benchmark's
# worker processes (a camera-mode detector frame takes 7.2 ms with them, 4.4 ms without).
# Set before numpy loads; a user's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _names(text: str, flag: str) -> tuple[str, ...]:
    """The comma-separated names of option ``flag``; ``ValueError`` on an empty one."""
    items = tuple(x.strip() for x in text.split(","))
    if any(not x for x in items):
        raise ValueError(f"{flag}: give comma-separated names, got {text!r}")
    return items

def _info(args: argparse.Namespace) -> int:
    from dynamoma.kinematics import RobotModel

    robot = RobotModel.from_config(args.robot) if args.robot else RobotModel.shipped()
    info = robot_info(robot)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(format_info(info))
    return 0


def robot_info(robot) -> dict:
    """A JSON-ready summary of a :class:`~dynamoma.kinematics.RobotModel`."""
    cam = robot.camera
    tcp_ready = robot.pose(robot.frames.tcp, robot.ready())
    return {
        "urdf": str(robot.urdf_path),
        "dofs": {"base": 3, "arm": robot.n_arm, "gripper": 1, "nq": robot.nq, "nu": robot.nu},
        "configuration_layout": ["x", "y", "theta", *robot.arm_joints, "gripper_opening"],
        "command_layout": ["v", "omega", *[f"d_{j}" for j in robot.arm_joints]],
        "base": {
            "type": "differential drive",
            "wheel_radius_m": robot.base.wheel_radius,
            "wheel_separation_m": robot.base.wheel_separation,
            "v_max_mps": robot.base.v_max,
            "omega_max_radps": robot.base.omega_max,
            "wheel_speed_max_radps": robot.base.wheel_speed_max,
        },
        "arm_limits": {
            j: {
                "lower_rad": float(lo),
                "upper_rad": float(hi),
                "velocity_radps": float(v),
            }
            for j, lo, hi, v in zip(
                robot.arm_joints, robot.arm_lower, robot.arm_upper, robot.arm_velocity_limit
            )
        },
        "gripper": {"joints": list(robot.gripper_joints), "opening_max_m": robot.gripper_max},
        "frames": dict(vars(robot.frames)),
        "camera": {
            "frame": robot.frames.camera,
            "convention": "OpenCV optical (z forward, x right, y down)",
            "width_px": cam.width,
            "height_px": cam.height,
            "fovx_deg": round(cam.fovx_deg, 3),
            "fovy_deg": cam.fovy_deg,
            "fx_px": round(cam.fx, 4),
            "fy_px": round(cam.fy, 4),
            "cx_px": cam.cx,
            "cy_px": cam.cy,
            "depth_range_m": [cam.near, cam.far],
        },
        "postures": {
            "neutral": robot.neutral().round(6).tolist(),
            "ready": robot.ready().round(6).tolist(),
            "tcp_at_ready_m": tcp_ready[:3, 3].round(4).tolist(),
        },
        "links": robot.link_names(),
    }


def format_info(info: dict) -> str:
    """Human-readable rendering of :func:`robot_info` (angles in degrees)."""
    d, b, c = info["dofs"], info["base"], info["camera"]
    lines = [
        f"robot description : {info['urdf']}",
        f"degrees of freedom: base {d['base']} (x, y, theta) + arm {d['arm']} + gripper "
        f"{d['gripper']}  ->  q has {d['nq']} entries, command u has {d['nu']}",
        f"q layout          : {', '.join(info['configuration_layout'])}",
        f"u layout          : {', '.join(info['command_layout'])}",
        f"base              : differential drive, wheel radius {b['wheel_radius_m']} m, "
        f"separation {b['wheel_separation_m']} m",
        f"base limits       : |v| <= {b['v_max_mps']} m/s, |omega| <= {b['omega_max_radps']} rad/s, "
        f"|wheel| <= {b['wheel_speed_max_radps']} rad/s",
        "arm limits        :",
    ]
    for j, lim in info["arm_limits"].items():
        lines.append(
            f"  {j:<20s} [{np.degrees(lim['lower_rad']):8.1f}, {np.degrees(lim['upper_rad']):7.1f}] deg"
            f"  |qd| <= {np.degrees(lim['velocity_radps']):6.1f} deg/s"
        )
    g = info["gripper"]
    lines += [
        f"gripper           : parallel jaw, opening 0 - {g['opening_max_m']} m ({', '.join(g['joints'])})",
        "frames            : " + ", ".join(f"{k}={v}" for k, v in info["frames"].items()),
        f"wrist camera      : {c['width_px']} x {c['height_px']} px, FOV {c['fovx_deg']:.1f} x "
        f"{c['fovy_deg']:.1f} deg, fx = fy = {c['fx_px']:.2f} px, c = ({c['cx_px']}, {c['cy_px']}), "
        f"depth {c['depth_range_m'][0]} - {c['depth_range_m'][1]} m, {c['convention']}",
        f"ready posture     : arm {np.degrees(info['postures']['ready'][3:-1]).round(1).tolist()} deg, "
        f"tcp at {info['postures']['tcp_at_ready_m']} m",
    ]
    return "\n".join(lines)


def _render(args: argparse.Namespace) -> int:
    from dynamoma.sim.render import render_robot

    out = render_robot(Path(args.out), width=args.width, height=args.height)
    print(f"wrote {out}")
    return 0


def _bench_qp(args: argparse.Namespace) -> int:
    from dynamoma.control.bench import main as bench_main

    peers = None
    if args.peers:
        # pink and mink are optional (the `peers` extra); mink needs MuJoCo, so their
        # adapters live in dynamoma.sim and are composed here.
        from dynamoma.sim.qp_peers import make_peers, peers_available

        missing = peers_available()
        if missing:
            print(f"dynamoma bench-qp: {missing}", file=sys.stderr)
            return 2
        from dynamoma.kinematics import RobotModel

        def peers():
            return make_peers(RobotModel.shipped)

    if args.repeats < 1:
        print("dynamoma bench-qp: --repeats must be at least 1", file=sys.stderr)
        return 2
    return bench_main(steps=args.steps, json_path=args.json, seed=args.seed, repeats=args.repeats, peers=peers)


def _bench_env(args: argparse.Namespace) -> int:
    from dynamoma.sim.bench import main as bench_main

    return bench_main(steps=args.steps, setting=args.setting, json_path=args.json, detector_period=args.detector_period)


def _bench_train_env(args: argparse.Namespace) -> int:
    from dynamoma.train.bench import main as bench_main

    return bench_main(config=args.config, num_envs=args.num_envs, workers=args.workers, steps=args.steps,
                      warmup=args.warmup, seed=args.seed, json_path=args.json)


def _build_grasps(args: argparse.Namespace) -> int:
    from dynamoma.perception.annotations import build_cache, check_cache_dir

    if args.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {args.workers}")
    check_cache_dir(args.cache, write=True)  # a read-only or misplaced folder fails before the build
    build_cache(names=args.objects or None, cache_dir=args.cache, seed=args.seed, workers=args.workers)
    return 0


def _build_collision(args: argparse.Namespace) -> int:
    from dynamoma.sim.collision import build_collision

    paths = build_collision(args.objects or None, folder=args.out, force=args.force)
    print(f"{len(paths)} objects' collision parts in {paths[0].parent if paths else args.out}")
    return 0


def _benchmark(args: argparse.Namespace) -> int:
    import time

    from dynamoma.sim.backends import BackendUnavailable
    from dynamoma.sim.runner import BENCHMARK_SETTINGS, BenchmarkInterrupted, run_benchmark
    from dynamoma.sim.scenarios import load_scenario

    if args.scenario and args.setting is not None:
        raise ValueError("--scenario replaces the presets: do not give --setting with it")
    _check_backend_args(args)
    if args.trials < 1:
        raise ValueError(f"--trials must be at least 1, got {args.trials}")
    controllers = [c.strip() for c in args.controller.split(",") if c.strip()]
    if not controllers:
        raise ValueError("--controller: give at least one controller name")
    from dynamoma.perception.annotations import check_cache_dir

    check_cache_dir(args.cache, write=False)  # a missing entry is built (and checked) when needed
    scenario = load_scenario(args.scenario) if args.scenario else None
    settings = None
    if scenario is None:
        names = [x.strip() for x in (args.setting or "all").split(",") if x.strip()]
        settings = BENCHMARK_SETTINGS if names == ["all"] else names
        if not settings:
            raise ValueError("--setting: give at least one setting")
    out = args.out
    if out is None and args.json:
        out = str(Path(args.json).with_suffix(".jsonl"))
    if out is None:
        if args.resume:
            raise ValueError("--resume needs --out (the records file to continue)")
        out = f"out/benchmark/domm_{args.grasp_source}_{time.strftime('%Y%m%d-%H%M%S')}.jsonl"
        print(f"records: {out}")
    try:
        payload = run_benchmark(
            settings, controllers, args.trials, seed_offset=args.seed_offset, workers=args.workers,
            backend=args.backend, address=args.address, scenario=scenario, grasp_source=args.grasp_source,
            cache_dir=args.cache, out=out, json_path=args.json, resume=args.resume, overwrite=args.overwrite,
        )
    except BenchmarkInterrupted:
        print("dynamoma benchmark: interrupted; finished trials are kept (continue with --resume)", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("dynamoma benchmark: interrupted before any trial ran", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        print(f"dynamoma benchmark: error: {exc}", file=sys.stderr)
        return 1
    except BackendUnavailable as exc:  # --backend ray without Ray installed
        print(f"dynamoma benchmark: error: {exc}", file=sys.stderr)
        return 2
    for ctrl, err in payload["failed_controllers"].items():
        print(f"dynamoma benchmark: error: every trial of {ctrl!r} crashed, e.g. {err}", file=sys.stderr)
    return 1 if payload["failed_controllers"] else 0


def _check_backend_args(args: argparse.Namespace) -> None:
    """``ValueError`` for a --workers below 1 or an --address without --backend ray."""
    if args.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {args.workers}")
    if args.address and args.backend != "ray":
        raise ValueError("--address is the Ray cluster to run on: give it with --backend ray")


def _add_backend_args(s: argparse.ArgumentParser, job: str) -> None:
    """--backend and --address of a command whose ``job``s (e.g. trial) run on a backend."""
    s.add_argument("--backend", default="local", choices=["local", "ray"],
                   help=f"local: a process pool on this machine (default); ray: one Ray task per {job} "
                   f"(needs pip install -e '.[cluster]'); a {job} whose worker dies is retried once, then "
                   "recorded as failed")
    s.add_argument("--address", default=None,
                   help="with --backend ray: an existing Ray cluster (e.g. auto, or HEAD_IP:6379); without it "
                   "Ray starts on this machine with --workers CPUs")


def _soak(args: argparse.Namespace) -> int:
    from dynamoma.sim.soak import SoakConfig, run_soak

    cfg = SoakConfig(
        episodes=args.episodes, workers=args.workers, seed=args.seed, grasp_source=args.grasp_source,
        episode_steps=args.episode_steps, every=args.every, warmup=args.warmup, bound_mb=args.bound_mb,
        cache_dir=args.cache, **({"settings": _names(args.setting, "--setting")} if args.setting else {}),
        **({"controllers": _names(args.controller, "--controller")} if args.controller else {}),
    )
    from dynamoma.agents import AGENTS
    from dynamoma.sim.scenarios import preset

    unknown = [c for c in cfg.controllers if c not in AGENTS]
    if unknown:
        raise ValueError(f"--controller: unknown {unknown}; known: {sorted(AGENTS)}")
    for s in cfg.settings:
        preset(s)  # an unknown setting fails here, before any worker starts
    figure = None if args.no_figure else (args.figure or str(Path(args.out).with_suffix(".png")))
    try:
        summary = run_soak(cfg, args.out, json_path=args.json, figure=figure)
    except KeyboardInterrupt:
        print("dynamoma soak: interrupted; the played episodes are kept", file=sys.stderr)
        return 130
    print(f"soak: {summary['episodes']} episodes in {summary['wall_s']:.0f} s, {summary['crashed']} crashed, "
          f"{summary['holds']} held")
    for k, w in summary["workers"].items():
        print(f"  worker {k}: RSS {w['rss_first']:.0f} MB after episode 1, {w['rss_at_warmup']:.0f} MB after "
              f"{cfg.warmup}, {w['rss_end']:.0f} MB after {w['episodes']} (peak {w['rss_peak']:.0f}); growth after "
              f"warm-up {w['growth_mb']:+.1f} MB, slope {w['slope_mb_per_100']:+.2f} MB / 100 episodes")
    verdict = "within" if summary["ok"] else "NOT within"
    print(f"{verdict} the bound: no crash and growth <= {cfg.bound_mb:.0f} MB after warm-up "
          f"(records {args.out}{', figure ' + figure if figure else ''})")
    return 0 if summary["ok"] else 1


def _collect(args: argparse.Namespace) -> int:
    from dynamoma.sim.backends import BackendUnavailable
    from dynamoma.train.collect import ALL_SETTINGS, CollectConfig, collect

    _check_backend_args(args)
    settings = ALL_SETTINGS if args.setting == "all" else tuple(x.strip() for x in args.setting.split(","))
    try:
        cfg = CollectConfig(
            settings=settings, episodes={"train": args.train, "val": args.val, "test": args.test},
            episode_steps=args.episode_steps, frame_every=args.frame_every, seed=args.seed,
            history_len=args.history_len, history_dt=args.history_dt, grasp_source=args.grasp_source,
            agents=tuple(x.strip() for x in args.agent.split(",")),
            train_objects=tuple(args.train_objects.split(",")) if args.train_objects else "train",
            test_objects=tuple(args.test_objects.split(",")) if args.test_objects else "test",
        )
        summary = collect(args.out, cfg, workers=args.workers, backend=args.backend, address=args.address,
                          resume=args.resume)
    except (ValueError, BackendUnavailable) as exc:  # bad settings, a folder of another collection; no Ray
        print(f"dynamoma collect: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # the Ray cluster was lost
        print(f"dynamoma collect: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM
        print(f"dynamoma collect: interrupted; the finished episodes are kept in {args.out}/episodes "
              "(continue with --resume)", file=sys.stderr)
        return 130
    print(json.dumps(summary, indent=2))
    for f in summary["failed"]:
        print(f"dynamoma collect: error: {f['split']} episode {f['setting']} seed {f['seed']} failed "
              f"(left out): {f['error']}", file=sys.stderr)
    return 1 if summary["failed"] else 0


def _train_predictor(args: argparse.Namespace) -> int:
    from dynamoma.predict.train import TrainConfig, train

    cfg = TrainConfig.from_args(args)
    train(cfg, overwrite=args.overwrite)
    return 0


def _fit_selection(args: argparse.Namespace) -> int:
    import json

    from dynamoma.predict.train import refit_selection

    try:
        meta = refit_selection(args.checkpoint, args.data, args.out, args.selection, args.seed, args.overwrite)
    except (ValueError, FileNotFoundError) as exc:
        print(f"dynamoma fit-selection: error: {exc}", file=sys.stderr)
        return 2
    old = {k: v for k, v in meta["previous_selection"].items() if not k.startswith("selection_fit")}
    print(json.dumps({**{k: meta.get(k) for k in ("selection", "temperature", "keep_ratio")}, "previous": old}))
    for row in meta.get("selection_fit_risk" if args.selection == "risk" else "selection_fit", []):
        print(f"  keep_ratio {row['keep_ratio']:.2f}: val ADE {row['ade_cm']:.2f} cm, switch rate {row['switch_rate']:.3f}")
    print(f"wrote {args.out}")
    return 0


def _train_policy(args: argparse.Namespace) -> int:
    import json
    from dataclasses import replace

    from dynamoma.sim.backends import BackendError, BackendUnavailable
    from dynamoma.train.env_workers import WorkerError
    from dynamoma.train.stages import StageConfig, load_stage_config, train_stage

    over = {"iterations": args.iterations, "seed": args.seed, "init": args.init,
            "learner_threads": args.learner_threads}
    cfg = load_stage_config(args.config, stage=args.stage, **over) if args.config else replace(
        StageConfig(stage="teacher"), stage=args.stage, **{k: v for k, v in over.items() if v is not None})
    env_over = {"workers_backend": args.workers_backend, "address": args.address}
    if any(v is not None for v in env_over.values()):
        cfg = replace(cfg, env=replace(cfg.env, **{k: v for k, v in env_over.items() if v is not None}))
    if args.variant:
        from dynamoma.policy.variants import variant_policy

        try:
            cfg = replace(cfg, policy=variant_policy(args.variant, cfg.policy))
        except ValueError as exc:
            print(f"dynamoma train-policy: error: {exc}", file=sys.stderr)
            return 2
    out = args.out or (f"out/policy/{args.variant}/{cfg.stage}" if args.variant else f"out/policy/{cfg.stage}")
    try:
        summary = train_stage(cfg, out, resume=args.resume)
    except BackendUnavailable as exc:  # workers_backend "ray" without Ray installed
        print(f"dynamoma train-policy: error: {exc}", file=sys.stderr)
        return 2
    except (BackendError, WorkerError) as exc:  # the Ray cluster, or an env worker, was lost
        print(f"dynamoma train-policy: error: {exc}; continue from the last checkpoint with --resume",
              file=sys.stderr)
        return 1
    print(json.dumps(summary, indent=1, default=str))
    return 0


def _eval_predictor(args: argparse.Namespace) -> int:
    from dynamoma.predict.evaluate import main as eval_main

    return eval_main(
        data=args.data, checkpoints=args.checkpoint, json_path=args.json, figure=args.figure,
        max_frames=args.max_frames, latency_calls=args.latency_calls,
        backends=tuple(b.strip() for b in args.backends.split(",") if b.strip()),
    )


def _build_report(args: argparse.Namespace, results: list[str], figure: str | None, command: str | None,
                  folder: Path | None = None):
    """The report of ``dynamoma report``'s ``args`` over the record files ``results``
    (``folder``: where ``--baseline``'s relative paths start, for a page's tables)."""
    from dynamoma.sim.report import build_report

    def names(text: str | None, flag: str) -> list[str] | None:
        if text is None:
            return None
        if flag == "--ablation" and text.strip().lower() == "none":
            return []
        return list(_names(text, flag))

    comparisons = None
    if args.pairs is not None:
        comparisons = []
        for item in names(args.pairs, "--pairs"):
            a, sep, b = item.partition(":")
            if not sep or not a.strip() or not b.strip():
                raise ValueError(f"--pairs: write each pair as A:B, got {item!r}")
            comparisons.append((a.strip(), b.strip()))
        if args.reference is not None:
            raise ValueError("--pairs and --reference exclude each other")
    return build_report(
        results, latest=args.latest, main=names(args.main, "--main"),
        ablation=names(args.ablation, "--ablation"), settings=names(args.setting, "--setting"),
        reference=args.reference, comparisons=comparisons, metric=args.pair_metric,
        split_by_source=args.split_by_source, figure_path=figure, command=command,
        baseline=[str(folder / f) if folder else f for f in names(args.baseline, "--baseline") or []],
    )


def _report(args: argparse.Namespace) -> int:
    from dynamoma.sim.records import check_output
    from dynamoma.sim.report import markdown, report_dict, table_markdown

    if args.page is not None:
        return _report_page(args)
    if args.check:
        raise ValueError("--check goes with --page")
    if not args.results:
        raise ValueError("give the benchmark records files (RESULTS), or --page FILE")
    baseline = _names(args.baseline, "--baseline") if args.baseline else ()
    inputs = {Path(r).resolve() for r in [*args.results, *baseline]}
    outputs = {}
    figure = None
    if args.figure:
        figure = args.figure
    elif not args.no_figure and args.table is None:  # with --table, only a figure asked for by --figure
        figure = (str(Path(args.markdown).with_suffix(".png")) if args.markdown
                  else f"out/report/{Path(args.results[0]).stem}_report.png")
    for flag, path in (("--markdown", args.markdown), ("--json", args.json), ("--figure", figure)):
        if path is None:
            continue
        check_output(path, exists_ok=True)
        real = Path(path).resolve()
        if real in inputs:
            raise ValueError(f"{flag} {path} is one of the records files; choose another path")
        if real in outputs:
            raise ValueError(f"{flag} and {outputs[real]} are both {path}")
        outputs[real] = flag
    report = _build_report(args, args.results, figure, _report_command(args, figure))
    page = table_markdown(report, args.table) if args.table else markdown(report, args.markdown)
    log = sys.stderr if args.markdown is None else sys.stdout
    if args.markdown:
        Path(args.markdown).write_text(page + "\n", encoding="utf-8")
        print(f"wrote {args.markdown}", file=log)
    else:
        print(page)
    if args.json:
        Path(args.json).write_text(json.dumps(report_dict(report), indent=1, allow_nan=False) + "\n")
        print(f"wrote {args.json}", file=log)
    for sec in report.sections:
        if sec.figure:
            print(f"wrote {sec.figure}", file=log)
    for sec in report.sections:
        for w in sec.tables.warnings:
            print(f"dynamoma report: warning ({sec.tables.grasp_source}): {w}", file=sys.stderr)
    for w in report.warnings:
        print(f"dynamoma report: warning: {w}", file=sys.stderr)
    return 0


class _RaisingParser(argparse.ArgumentParser):
    """An argument parser that raises ``ValueError`` instead of printing usage and exiting."""

    def error(self, message: str):
        raise ValueError(message)


def _report_page(args: argparse.Namespace) -> int:
    """Regenerate (or, with ``--check``, compare) the generated tables of ``--page``
    (:mod:`dynamoma.sim.report_page`)."""
    import shlex

    from dynamoma.sim.report import table_markdown
    from dynamoma.sim.report_page import update_page

    clash = [f for f, v in (("RESULTS", args.results), ("--markdown", args.markdown), ("--json", args.json),
                            ("--figure", args.figure), ("--table", args.table)) if v]
    if clash:
        raise ValueError(f"--page takes its tables' arguments from the page; drop {', '.join(clash)}")
    parser = _RaisingParser(prog="dynamoma report")
    _report_arguments(parser)

    def render(words: tuple[str, ...], folder: Path) -> str:
        sub = parser.parse_args(list(words))  # a bad argument: ValueError, named with its line
        extra = [f for f, v in (("--page", sub.page), ("--markdown", sub.markdown), ("--json", sub.json),
                                ("--figure", sub.figure), ("--check", sub.check)) if v]
        if extra or not sub.table or not sub.results:
            raise ValueError(f"a generated table names its record files and --table, and no "
                             f"{', '.join(extra) or 'output'} (got: {shlex.join(words)})")
        report = _build_report(sub, [str(folder / r) for r in sub.results], None, None, folder)
        return table_markdown(report, sub.table)

    n, stale = update_page(args.page, render, check=args.check)
    for line in stale if args.check else []:
        print(f"{args.page}:{line}: the table differs from what its records give "
              f"(run: dynamoma report --page {args.page})")
    print(f"{args.page}: {n} generated tables, {len(stale)} {'out of date' if args.check else 'rewritten'}")
    return 1 if args.check and stale else 0


def _diagnose(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from dynamoma.agents import make_agent
    from dynamoma.sim.diagnose import diagnose_episode, format_row, summarize
    from dynamoma.sim.records import check_output, load_records
    from dynamoma.sim.scenarios import preset

    if args.json:
        check_output(args.json, exists_ok=True)  # before the replays, not after them
    if args.video is not None:
        if not args.fps > 0:
            raise ValueError(f"--fps must be > 0, got {args.fps}")
        Path(args.video).mkdir(parents=True, exist_ok=True)
    if not args.near > 0:  # NaN too
        raise ValueError(f"--near must be > 0 m, got {args.near}")
    make_agent(args.controller)  # an unknown name or a missing checkpoint fails before any replay
    if (args.records is None) == (args.seeds is None):
        raise ValueError("give either --seeds A:B (with --setting) or --records FILE")
    if args.records is not None:
        if args.setting is not None:
            raise ValueError("--records replays the recorded trials' settings: do not give --setting with it")
        from dynamoma.sim.evaluation import OUTCOMES

        outcomes = set(_names(args.outcome, "--outcome"))
        unknown = outcomes - set(OUTCOMES) - {"error"}
        if unknown:
            raise ValueError(f"--outcome: unknown {sorted(unknown)}; known: {', '.join(OUTCOMES)}, error")
        trials = [(r["setting"], int(r["seed"])) for r in load_records(args.records)
                  if r["controller"] == args.controller and r["outcome"] in outcomes]
        if not trials:
            raise ValueError(f"{args.records}: no trial of {args.controller!r} with outcome in {sorted(outcomes)}")
    else:
        a, sep, b = args.seeds.partition(":")
        if not sep or not a.strip().lstrip("-").isdigit() or not b.strip().lstrip("-").isdigit() or int(a) >= int(b):
            raise ValueError(f"--seeds: write A:B with integers A < B (seeds A .. B-1), got {args.seeds!r}")
        settings = _names(args.setting or "frontal,lateral,chasing", "--setting")
        trials = [(st, s) for st in settings for s in range(int(a), int(b))]
    scenarios = {st: preset(st) for st, _ in trials}  # an unknown setting fails before any replay
    envs: dict = {}
    rows, errors = [], []
    for st, seed in tqdm(trials, desc="replays", unit="episode", disable=None):
        try:
            video = None if args.video is None else Path(args.video) / f"{args.controller}_{st}_seed{seed}".replace("/", "_")
            d = diagnose_episode(scenarios[st], args.controller, seed, args.grasp_source, args.cache, envs,
                                 near_distance=args.near, video=video, fps=args.fps)
        except Exception as exc:  # a replay that crashes (as its trial may have) is reported, not fatal
            errors.append({"setting": st, "seed": seed, "error": repr(exc)})
            tqdm.write(f"{st:<14} {seed:>6} the replay raised {exc!r}")
            continue
        rows.append(d)
        tqdm.write(format_row(d))
    summary = summarize(rows)
    if errors:
        summary["the replay raised an error"] = len(errors)
    print(f"\n{args.controller}, {len(rows)} episodes ({args.grasp_source}):")
    for what, n in summary.items():
        print(f"  {n:>4}  {what}")
    if args.json:
        Path(args.json).write_text(json.dumps({"controller": args.controller, "grasp_source": args.grasp_source,
                                               "near_distance": args.near, "summary": summary,
                                               "episodes": [d.to_dict() for d in rows], "errors": errors}, indent=1))
        print(f"wrote {args.json}")
    return 0


def _report_command(args: argparse.Namespace, figure: str | None) -> str:
    """The ``dynamoma report`` command line that makes the same report."""
    import shlex

    words = ["dynamoma", "report", *args.results]
    for flag, value in (("--main", args.main), ("--ablation", args.ablation), ("--setting", args.setting),
                        ("--reference", args.reference), ("--pairs", args.pairs), ("--baseline", args.baseline),
                        ("--markdown", args.markdown),
                        ("--json", args.json), ("--figure", figure), ("--table", args.table)):
        if value is not None:
            words += [flag, value]
    if args.pair_metric != "hold":
        words += ["--pair-metric", args.pair_metric]
    words += [f for f, on in (("--latest", args.latest), ("--split-by-source", args.split_by_source),
                              ("--no-figure", args.no_figure)) if on]
    return shlex.join(words)


def _report_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``dynamoma report`` (also those of a page's generated tables)."""
    from dynamoma.sim.report_page import TABLES

    p.add_argument("results", nargs="*", metavar="RESULTS", help="benchmark records files (JSONL)")
    p.add_argument("--main", help="comma-separated controllers of Tab. 1, in this order (default: all in the records)")
    p.add_argument("--ablation", help="comma-separated rows of Tab. 2 (default: no-sgrasp, no-spred, vanilla and "
                   "dynamoma-rl, those present, when an ablation variant is; 'none': no Tab. 2)")
    p.add_argument("--setting", help="comma-separated settings (default: all in the records, frontal, lateral, chasing first)")
    p.add_argument("--reference", help="compare every other row with this controller (default: the first row)")
    p.add_argument("--pairs", help="comma-separated A:B pairs to compare instead of --reference")
    p.add_argument("--baseline", help="comma-separated records files of an earlier run of the same controllers "
                   "(e.g. before a change of the code): --table versions pairs each row with its own trials there")
    p.add_argument("--pair-metric", default="hold", choices=["hold", "grasp", "gaze", "grasp_strict"],
                   help="per-episode success flag the pairs compare (default: hold, HoldSR)")
    p.add_argument("--latest", action="store_true",
                   help="a trial recorded more than once: keep the later file's record instead of failing")
    p.add_argument("--split-by-source", action="store_true",
                   help="records of both grasp sources: one section (tables, pairs, figure) per source")
    p.add_argument("--markdown", help="write the markdown page here (default: stdout)")
    p.add_argument("--json", help="also write the report's numbers here")
    fig = p.add_mutually_exclusive_group()
    fig.add_argument("--figure", help="bar chart PNG (default: --markdown with suffix .png, else "
                     "out/report/<first RESULTS stem>_report.png)")
    fig.add_argument("--no-figure", action="store_true", help="write no figure")
    p.add_argument("--table", choices=TABLES,
                   help="print only this table (markdown): summary (the paired metric per setting and pooled, and "
                   "each row's pooled pair), main, ablation, pairs, objects (the paired metric per object and "
                   "controller, the settings pooled, hardest first) or versions (each row against its --baseline "
                   "trials)")
    p.add_argument("--page", help="regenerate the tables of this markdown page, each between "
                   "'<!-- dynamoma report ARGS -->' and '<!-- end report -->' (ARGS: this command's arguments, "
                   "record files relative to the page, --table)")
    p.add_argument("--check", action="store_true", help="with --page: write nothing; exit 1 if a table is out of date")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dynamoma", description="Mobile manipulation of moving objects.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("info", help="print the robot's DoFs, limits, frames and camera intrinsics")
    s.add_argument("--json", action="store_true", help="print JSON instead of text")
    s.add_argument("--robot", help="robot TOML sidecar (default: the shipped mobile UR5)")
    s.set_defaults(func=_info)

    s = sub.add_parser("render", help="render a third-person picture of the robot (PNG)")
    s.add_argument("--out", default="docs/robot.png")
    s.add_argument("--width", type=int, default=960)
    s.add_argument("--height", type=int, default=720)
    s.set_defaults(func=_render)

    s = sub.add_parser(
        "bench-qp", help="time the whole-body QP against placo (and pink, mink) on a tracking task",
        description="Step our whole-body QP, placo and (--peers) pink and mink on the same moving tcp target, "
        "interleaved step by step in rotating order in one process; print median step times, ratios within each "
        "repeat, tracking errors and the largest lateral base speed.",
    )
    s.add_argument("--steps", type=int, default=2000)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--repeats", type=int, default=3, help="runs with fresh controllers (ratios within each run)")
    s.add_argument("--peers", action="store_true",
                   help="add pink and mink (optional extra: pip install -e '.[peers]')")
    s.add_argument("--json", help="also write the figures to this JSON file")
    s.set_defaults(func=_bench_qp)

    s = sub.add_parser(
        "benchmark", help="run the DOMM benchmark (paper Table 1 layout)",
        description="Run the DOMM benchmark. Each finished trial is appended to the --out JSONL file; the "
        "summary JSON and the printed table are derived from those records. Seeds: trial i of a setting "
        "uses episode seed (scenario seed + i); --seed-offset K sets the scenario seed to K (the presets' "
        "seed is 0, so trials use K, K+1, ...). Ctrl-C keeps finished trials, prints the partial table and "
        "exits with 130; --resume continues.",
    )
    s.add_argument("--setting", default=None,
                   help="comma-separated presets (frontal, lateral, chasing, handover_easy, handover_hard) or "
                   "'all' = frontal,lateral,chasing, the paper's three (the default)")
    s.add_argument("--controller", default="reactive",
                   help="one or more of reactive, lin, kf, oracle, dynamoma, dynamoma-rl, ... (comma-separated); "
                        "NAME@FILE: agent NAME with the weights in FILE (e.g. dynamoma@out/predictor/predictor.pt); "
                        "MODULE:ATTR: your own agent (an importable factory; it gets info=None, see docs/domm.md)")
    s.add_argument("--trials", type=int, default=200, help="trials per setting and controller")
    s.add_argument("--scenario", help="a scenario file (TOML/YAML) replacing the presets (not with --setting)")
    s.add_argument("--seed-offset", type=int, default=None,
                   help="first episode seed (default: the scenario's seed, 0 for the presets; a scenario "
                   "file's non-zero seed and a different --seed-offset is an error)")
    s.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 1)),
                   help="worker processes (local backend), or the CPUs of the Ray instance started without "
                   "--address")
    _add_backend_args(s, "trial")
    s.add_argument("--grasp-source", default="camera", choices=["camera", "annotations"],
                   help="camera: render depth and run the detector; annotations: faster, no rendering")
    s.add_argument("--cache", help="grasp annotation cache folder")
    s.add_argument("--out", help="JSONL file of trial records, one line per trial (default: --json with "
                   "suffix .jsonl, else out/benchmark/domm_<source>_<time>.jsonl)")
    s.add_argument("--json", help="summary JSON (default: --out with suffix .json)")
    mode = s.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true",
                      help="continue --out: skip trials already recorded (same controller, setting, seed)")
    mode.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    s.set_defaults(func=_benchmark)

    s = sub.add_parser(
        "report", help="tables (paper Tab. 1 / Tab. 2 layouts), paired comparisons and a bar chart from benchmark records",
        description="Build a report from DOMM benchmark JSONL records: the Tab. 1 layout (every controller, or "
        "--main), the Tab. 2 layout (ablation variants, when present, or --ablation), HoldSR and strict GraspSR, "
        "95 % Wilson intervals, n per cell, paired comparisons on the same seeds with an exact sign test, a bar "
        "chart PNG, the markdown page (stdout or --markdown) and --json. Records of one grasp source per table.",
    )
    _report_arguments(s)
    s.set_defaults(func=_report)

    s = sub.add_parser(
        "soak", help="many consecutive episodes per worker process: crashes and the resident-memory curve",
        description="Play --episodes consecutive DOMM episodes (setting x controller pairs in turn, seeds from "
        "--seed, outside the benchmark's 0..199) in --workers long-lived processes, through the benchmark's "
        "trial path, after building every environment and world up front. Each episode's record (JSONL) holds "
        "the worker's RSS; every --every episodes it is logged. Exit 0 when no episode crashed and no worker's "
        "RSS grew more than --bound-mb after --warmup episodes, else 1.",
    )
    s.add_argument("--episodes", type=int, default=1000)
    s.add_argument("--workers", type=int, default=1, help="worker processes (each plays a contiguous share)")
    s.add_argument("--setting", help="comma-separated presets (default: frontal, lateral, chasing, "
                   "handover_easy, handover_hard)")
    s.add_argument("--controller", help="comma-separated controllers (default: reactive, lin, kf, oracle, dynamoma)")
    s.add_argument("--seed", type=int, default=50_000, help="seed of episode 0 (episode i uses seed + i)")
    s.add_argument("--grasp-source", default="annotations", choices=["camera", "annotations"])
    s.add_argument("--episode-steps", type=int, help="override every setting's episode limit (a short soak)")
    s.add_argument("--every", type=int, default=50, help="episodes between two RSS log lines of a worker")
    s.add_argument("--warmup", type=int, default=50, help="episodes per worker before the growth is measured")
    s.add_argument("--bound-mb", type=float, default=50.0, help="largest RSS growth after the warm-up (MB)")
    s.add_argument("--cache", help="grasp annotation cache folder")
    s.add_argument("--out", default="out/soak/soak.jsonl", help="JSONL records, one per episode (replaced)")
    s.add_argument("--json", help="summary JSON (default: --out with suffix .json)")
    fig = s.add_mutually_exclusive_group()
    fig.add_argument("--figure", help="memory-curve PNG (default: --out with suffix .png)")
    fig.add_argument("--no-figure", action="store_true")
    s.set_defaults(func=_soak)

    s = sub.add_parser(
        "diagnose", help="replay episodes and say why each failed (what was seen and touched before the close)",
        description="Replay DOMM episodes with the benchmark's agent, environment and seeds and print, per "
        "episode, the steps before the first close in which the object was seen, a fused grasp existed, the tcp "
        "was near it and the robot touched the object; at the close, how far the grasp the agent went for was "
        "from the nearest annotated one; and a one-line cause. --records FILE --outcome no_close replays the recorded "
        "trials that ended so (records made on another processor may not replay identically).",
    )
    s.add_argument("--controller", default="oracle")
    s.add_argument("--setting", help="comma-separated presets for --seeds (default: frontal,lateral,chasing)")
    s.add_argument("--seeds", help="A:B: episode seeds A .. B-1 of each setting")
    s.add_argument("--records", help="a benchmark records file (JSONL): replay its trials of --controller")
    s.add_argument("--outcome", default="no_close,no_grip,dropped,not_lifted,error",
                   help="with --records: the outcomes to replay (comma-separated)")
    s.add_argument("--grasp-source", default="camera", choices=["camera", "annotations"])
    s.add_argument("--near", type=float, default=0.08, help="m: the tcp counts as near a fused grasp within it")
    s.add_argument("--cache", help="grasp annotation cache folder")
    s.add_argument("--json", help="also write every episode's diagnosis to this JSON file")
    s.add_argument("--video", help="folder: a video of each replay (CONTROLLER_SETTING_seedN.mp4, or .gif "
                   "without ffmpeg), the grasp the agent goes for drawn, captioned with what the counts record")
    s.add_argument("--fps", type=float, default=10.0, help="video frames per second of episode time")
    s.set_defaults(func=_diagnose)

    s = sub.add_parser("bench-env", help="wall time of a control step with and without the camera, by component")
    s.add_argument("--steps", type=int, default=1500, help="timed control steps per grasp source")
    s.add_argument("--setting", default="frontal")
    s.add_argument("--detector-period", type=int, help="control steps between detector frames (default: the scenario's)")
    s.add_argument("--json", help="also write the figures to this JSON file")
    s.set_defaults(func=_bench_env)

    s = sub.add_parser("bench-train-env", help="env steps per second of the vectorised training environment",
                       description="Step the training environment (a stage config's [env], [policy] and [reward], "
                       "or the teacher's defaults with the training simplifications) with seeded random residuals "
                       "and print its env steps per second over all slots and workers (the learner not included).")
    s.add_argument("--config", help="stage config TOML (default: the teacher's defaults, kf base agent)")
    s.add_argument("--num-envs", type=int, help="slots (default: the config's)")
    s.add_argument("--workers", type=int, help="worker processes, 0 = this process (default: the config's)")
    s.add_argument("--steps", type=int, default=100, help="timed vector steps (each steps every slot once)")
    s.add_argument("--warmup", type=int, default=10, help="untimed vector steps first")
    s.add_argument("--seed", type=int, default=0, help="seed of the random residuals")
    s.add_argument("--json", help="also write the figures to this JSON file")
    s.set_defaults(func=_bench_train_env)

    s = sub.add_parser("build-grasps", help="compute and cache dense grasp annotations of YCB objects")
    s.add_argument("objects", nargs="*", help="object names (default: all)")
    s.add_argument("--cache", help="cache folder (default: $DYNAMOMA_CACHE or ~/.cache/dynamoma/grasps)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--workers", type=int, default=1)
    s.set_defaults(func=_build_grasps)
    s = sub.add_parser("build-collision", help="convex decomposition of YCB objects into collision parts (CoACD)")
    s.add_argument("objects", nargs="*", help="object names (default: both benchmark splits)")
    s.add_argument("--out", help="folder (default: the package's shipped folder dynamoma/sim/data/collision)")
    s.add_argument("--force", action="store_true", help="rebuild files that exist")
    s.set_defaults(func=_build_collision)
    s = sub.add_parser("collect", help="collect training sequences for the grasp-trajectory predictor")
    s.add_argument("--out", default="out/predictor_data", help="folder for train/val/test .npz files")
    s.add_argument("--setting", default="all",
                   help="comma-separated settings or 'all' (the 3 DOMM settings, 2 handovers and 3 DOMM+ families)")
    s.add_argument("--train", type=int, default=30, help="training episodes per setting (train objects)")
    s.add_argument("--val", type=int, default=6, help="validation episodes per setting (train objects)")
    s.add_argument("--test", type=int, default=12, help="test episodes per setting (held-out test objects)")
    s.add_argument("--episode-steps", type=int, default=300)
    s.add_argument("--frame-every", type=int, default=5, help="keep every n-th control step as a frame")
    s.add_argument("--history-len", type=int, default=40, help="history grid points per frame")
    s.add_argument("--history-dt", type=float, default=0.02, help="s between history grid points")
    s.add_argument("--train-objects", help="comma-separated training objects (default: all of the train split)")
    s.add_argument("--test-objects", help="comma-separated test objects (default: all of the test split)")
    s.add_argument("--grasp-source", choices=("camera", "annotations"), default="camera",
                   help="grasp candidates from the wrist camera's detector, or the annotations (faster)")
    s.add_argument("--agent", default="kf",
                   help="the non-privileged agent that drives the episodes (default kf): a hand-written one or a "
                        "policy on one (dynamoma-rl, ...); a comma-separated mix of n: episode seed s is driven by "
                        "the (s mod n)-th")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--resume", action="store_true",
                   help="continue a stopped collection in --out (same config; finished episodes are kept)")
    s.add_argument("--workers", type=int, default=1,
                   help="worker processes (local backend), or the CPUs of the Ray instance started without --address")
    _add_backend_args(s, "episode")
    s.set_defaults(func=_collect)

    s = sub.add_parser("train-predictor", help="train a learned grasp-trajectory predictor")
    s.add_argument("--config", help="a TOML file of TrainConfig fields (flags override it)")
    s.add_argument("--data", help="folder with train.npz and val.npz")
    s.add_argument("--out", help="checkpoint path (the best one by validation ADE; default out/predictor/predictor.pt)")
    s.add_argument("--method", choices=["truncated", "vanilla", "regression"])
    s.add_argument("--seed", type=int)
    s.add_argument("--minutes", type=float, help="wall-clock training budget")
    s.add_argument("--epochs", type=int)
    s.add_argument("--num-modes", type=int, help="K (anchors)")
    s.add_argument("--overwrite", action="store_true",
                   help="allow --out (or its .history.json / .png) to replace a file tracked by git, e.g. the shipped "
                   "weights in dynamoma/predict/weights/ (refused otherwise)")
    s.set_defaults(func=_train_predictor)

    s = sub.add_parser("fit-selection", help="fit a trained predictor's mode selection again on a validation split")
    s.add_argument("checkpoint", help="a learned predictor's checkpoint (.pt)")
    s.add_argument("--data", required=True, help="folder with val.npz")
    s.add_argument("--selection", choices=["confidence", "risk"], default="confidence",
                   help="the rule: the most confident mode, or the minimum-Bayes-risk one (both sticky, their "
                   "keep_ratio fitted for a switch rate of at most 0.10 between frames)")
    s.add_argument("--out", required=True, help="where to write the checkpoint with the new fit")
    s.add_argument("--seed", type=int, default=0, help="seed of the sampler's noise")
    s.add_argument("--overwrite", action="store_true", help="allow --out to replace a file tracked by git")
    s.set_defaults(func=_fit_selection)

    s = sub.add_parser("train-policy", help="train the whole-body RL policy: teacher, student (DAgger) or finetune")
    s.add_argument("--stage", required=True, choices=["teacher", "student", "finetune"])
    s.add_argument("--config", help="a TOML file of StageConfig fields ([env], [policy], [reward], [ppo] tables)")
    s.add_argument("--out", help="run folder (default: out/policy/STAGE)")
    s.add_argument("--init", help="the previous stage's run folder (student: the teacher's; finetune: the student's)")
    s.add_argument("--iterations", type=int, help="training iterations (overrides the config)")
    s.add_argument("--seed", type=int, help="seed (overrides the config)")
    s.add_argument("--learner-threads", type=int, help="torch threads of the learner's update (overrides the config; "
                   "the shipped stage files say 1, as their weights were trained, the default is 2)")
    s.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    s.add_argument("--variant", help="train this baseline or ablation (dynamoma.policy.variants: its base agent and "
                   "observation groups replace the config's; default --out out/policy/VARIANT/STAGE)")
    s.add_argument("--workers-backend", choices=["process", "ray"],
                   help="where the env's workers step (overrides [env] workers_backend): process (default) or ray "
                   "(Ray actors; pip install -e '.[cluster]')")
    s.add_argument("--address", help="with --workers-backend ray: an existing Ray cluster (e.g. auto, or "
                   "HEAD_IP:6379); without it Ray starts on this machine (overrides [env] address)")
    s.set_defaults(func=_train_policy)

    s = sub.add_parser("eval-predictor", help="offline evaluation of the predictors on the test split")
    s.add_argument("--data", default="out/predictor_data/test.npz")
    s.add_argument("--checkpoint", action="append", help="learned predictor checkpoint(s) (default: the committed one)")
    s.add_argument("--json", help="write the metrics here")
    s.add_argument("--figure", help="write a figure of predicted vs true trajectories here (PNG)")
    s.add_argument("--max-frames", type=int, default=0, help="evaluate at most this many frames (0: all)")
    s.add_argument("--latency-calls", type=int, default=200)
    s.add_argument("--backends", default="onnxruntime",
                   help="comma-separated runtimes of the learned predictors (onnxruntime, torchscript, eager): "
                        "the first runs the evaluation, each is timed (default: onnxruntime)")
    s.set_defaults(func=_eval_predictor)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError, KeyError) as exc:
        print(f"dynamoma {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
