"""The soak (``dynamoma soak``): a short run in a worker process crashes no episode and its
resident memory stays flat after the warm-up; the plan, the summary and the CLI checks."""

from __future__ import annotations

import json

import pytest

from dynamoma import cli
from dynamoma.sim.records import load_records
from dynamoma.sim.soak import SOAK_CONTROLLERS, SOAK_SETTINGS, SoakConfig, memory_summary, run_soak, soak_plan

#: MB: the most a short soak's worker may grow after its warm-up (measured: under 1 MB
#: over 20 episodes; a predictor traced per episode added about 6 MB each).
SHORT_BOUND_MB = 15.0


def test_a_short_soak_crashes_nothing_and_stays_flat(tmp_path):
    cfg = SoakConfig(episodes=30, episode_steps=40, objects=("004_sugar_box",), warmup=10, every=10,
                     bound_mb=SHORT_BOUND_MB)
    out = tmp_path / "soak.jsonl"
    summary = run_soak(cfg, out, figure=tmp_path / "soak.png", progress=False)
    records = load_records(out)
    assert len(records) == 30 and summary["episodes"] == 30
    assert summary["crashed"] == 0 and not any(r["crashed"] for r in records)
    assert {(r["setting"], r["controller"]) for r in records} == {(s, c) for s in SOAK_SETTINGS for c in SOAK_CONTROLLERS}
    assert [r["seed"] for r in sorted(records, key=lambda r: r["episode"])] == list(range(50_000, 50_030))
    w = summary["workers"]["0"]
    assert w["growth_mb"] < SHORT_BOUND_MB and summary["ok"], w
    assert all(r["rss_mb"] > 0 for r in records) and w["rss_warm"] > 0
    assert [c[0] for c in w["curve"]] == [1, 10, 20, 30]
    assert (tmp_path / "soak.png").stat().st_size > 0
    assert json.loads((tmp_path / "soak.json").read_text())["crashed"] == 0


def test_the_plan_cycles_every_pair_with_its_own_seed():
    cfg = SoakConfig(episodes=60, settings=("frontal", "chasing"), controllers=("kf", "oracle", "reactive"))
    plan = soak_plan(cfg)
    assert [p[0] for p in plan] == list(range(60)) and [p[3] for p in plan] == list(range(50_000, 50_060))
    assert plan[:6] == [(0, "frontal", "kf", 50_000), (1, "frontal", "oracle", 50_001),
                        (2, "frontal", "reactive", 50_002), (3, "chasing", "kf", 50_003),
                        (4, "chasing", "oracle", 50_004), (5, "chasing", "reactive", 50_005)]
    assert max(p[3] for p in soak_plan(SoakConfig())) == 50_999 and min(p[3] for p in soak_plan(SoakConfig())) > 199


def test_the_summary_measures_growth_after_the_warm_up():
    cfg = SoakConfig(episodes=8, warmup=2, every=4, bound_mb=5.0)
    rss = [100.0, 110.0, 111.0, 111.0, 112.0, 113.0, 114.0, 117.0]
    recs = [{"worker": 0, "rss_mb": m, "crashed": i == 3, "hold": i % 2 == 0, "error": "x" if i == 3 else None}
            for i, m in enumerate(rss)]
    s = memory_summary(recs, cfg, {0: 90.0})
    w = s["workers"]["0"]
    assert (w["rss_warm"], w["rss_first"], w["rss_at_warmup"], w["rss_end"]) == (90.0, 100.0, 110.0, 117.0)
    assert w["growth_mb"] == 7.0 and w["curve"] == [[1, 100.0], [4, 111.0], [8, 117.0]]
    assert s["crashed"] == 1 and s["holds"] == 4 and not s["ok"]


@pytest.mark.parametrize("args, msg", [
    (["--episodes", "0"], "episodes"),
    (["--workers", "0"], "workers"),
    (["--episodes", "10", "--warmup", "10"], "warmup"),
    (["--controller", "kf,nope"], "nope"),
    (["--setting", "frontal,"], "--setting"),
    (["--setting", "sideways"], "sideways"),
    (["--bound-mb", "0"], "bound_mb"),
])
def test_soak_cli_rejects_bad_arguments(args, msg, tmp_path, capsys):
    assert cli.main(["soak", *args, "--out", str(tmp_path / "s.jsonl")]) == 2
    assert msg in capsys.readouterr().err
    assert not (tmp_path / "s.jsonl").exists()
