"""`dynamoma report`: tables, paired comparisons, figure and markdown from benchmark
records; bad inputs give clear errors. Small synthetic record files, plus the committed
v2 annotation run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from dynamoma import cli
from dynamoma.sim.records import RECORD_SCHEMA
from dynamoma.sim.report import (
    build_report,
    figure,
    load,
    markdown,
    object_counts,
    pairs,
    reference_pairs,
    report_dict,
    sign_test,
    tables,
    table_markdown,
    version_pairs,
)
from dynamoma.sim.runner import mean_interval, wilson_interval

REPO = Path(__file__).resolve().parents[2]
ANNOTATIONS_30 = REPO / "docs" / "benchmark" / "domm_v2_annotations_30.jsonl"


def rec(controller, setting, seed, *, hold=False, grasp=None, gaze=None, strict=None, steps=300,
        source="annotations", digest=None, error=None, **extra):
    """One schema-2 trial record; grasp/gaze/strict default to ``hold``."""
    grasp = hold if grasp is None else grasp
    r = {
        "schema": RECORD_SCHEMA, "controller": controller, "setting": setting, "seed": seed,
        "grasp_source": source, "scenario_setting": setting, "scenario_episode_steps": 900,
        "scenario_digest": digest or f"d-{setting}", "object": f"obj{seed % 2}",
        "steps": steps if grasp else 900, "closed": bool(grasp or gaze), "gaze": grasp if gaze is None else gaze,
        "grasp": grasp, "grasp_strict": grasp if strict is None else strict, "hold": hold,
        "outcome": "held" if hold else "missed", "episode_steps": 900, "release_step": None,
        "pos_error": None, "rot_error_deg": None, "timing_ms": {}, "wall_s": 1.0, "error": error,
        "traceback": None,
    }
    r.update(extra)
    return r


def write(path: Path, records, tail: str = "") -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in records) + tail)
    return path


def hand_case():
    """Setting frontal, seeds 0..9: A holds 0..6, B holds 5, 6, 7 -> both {5, 6}, only A
    {0..4}, only B {7}, neither {8, 9}. Setting chasing, seeds 0..3: A holds 0, B holds
    nothing. A's grasps: every hold plus seed 9 of frontal (steps 100 + seed)."""
    out = []
    for s in range(10):
        out.append(rec("A", "frontal", s, hold=s <= 6, grasp=s <= 6 or s == 9, steps=100 + s))
        out.append(rec("B", "frontal", s, hold=s in (5, 6, 7), steps=200))
    for s in range(4):
        out.append(rec("A", "chasing", s, hold=s == 0, steps=50))
        out.append(rec("B", "chasing", s, hold=False))
    return out


# ------------------------------------------------------------------ tables
def test_tables_numbers_come_from_the_records(tmp_path):
    loaded = load([write(tmp_path / "r.jsonl", hand_case())])
    t = tables(loaded.records)
    assert t.grasp_source == "annotations"
    assert t.settings == ["frontal", "chasing"]  # the paper's order, not file order
    assert t.main == ["A", "B"] and t.ablation == [] and t.trials == 28
    assert t.flagged == {("A", "chasing"), ("B", "chasing")}  # 4 trials against frontal's 10
    a = t.results["A"]["frontal"]
    assert a["trials"] == 10
    assert a["HoldSR"] == pytest.approx(70.0)
    assert a["HoldSR_ci"] == pytest.approx([100 * x for x in wilson_interval(7, 10)])
    assert a["GraspSR"] == pytest.approx(80.0)
    assert a["StrictGraspSR"] == pytest.approx(80.0)
    lengths = [100 + s for s in range(7)] + [900, 900, 109]
    assert a["EStep"] == pytest.approx(sum(lengths) / 10)
    assert a["EStep_ci"] == pytest.approx(list(mean_interval(lengths)))
    assert t.results["B"]["chasing"]["HoldSR"] == 0.0
    assert t.results["B"]["chasing"]["EStep"] == 900.0


def test_per_object_counts_and_table(tmp_path):
    # hand_case: objects obj0 (even seeds) and obj1 (odd seeds). A holds frontal 0..6 and
    # chasing 0: obj0 {0, 2, 4, 6} + chasing 0 = 5 of 7, obj1 {1, 3, 5} = 3 of 7; B holds
    # frontal 5, 6, 7: obj0 1 of 7, obj1 2 of 7. A crashed trial counts as a failure.
    records = hand_case() + [rec("B", "lateral", 1, hold=True, error="boom")]
    assert object_counts(records) == {"obj0": {"A": (5, 7), "B": (1, 7)}, "obj1": {"A": (3, 7), "B": (2, 8)}}
    report = build_report([write(tmp_path / "r.jsonl", hand_case())])
    lines = table_markdown(report, "objects").splitlines()
    assert lines[0] == "| HoldSR, settings pooled | `A` | `B` |"
    assert lines[2:] == ["| obj1 | 3 / 7 (43 %) | 2 / 7 (29 %) |", "| obj0 | 5 / 7 (71 %) | 1 / 7 (14 %) |"]  # hardest first
    assert report_dict(report)["sections"][0]["objects"]["obj0"]["A"] == {"successes": 5, "trials": 7}
    assert "### HoldSR per object" in markdown(report)


def test_main_and_ablation_rows(tmp_path):
    rs = [rec(c, "frontal", s, hold=s < i) for i, c in enumerate(["gamma", "no-sgrasp", "vanilla", "dynamoma-rl"])
          for s in range(4)]
    t = tables(rs)
    assert t.main == ["gamma", "no-sgrasp", "vanilla", "dynamoma-rl"]
    assert t.ablation == ["no-sgrasp", "vanilla", "dynamoma-rl"]  # default: the known variants + full system
    t = tables(rs, main=["dynamoma-rl", "gamma"], ablation=["vanilla", "dynamoma-rl"])
    assert t.main == ["dynamoma-rl", "gamma"] and t.ablation == ["vanilla", "dynamoma-rl"]
    assert set(t.results) == {"dynamoma-rl", "gamma", "vanilla"}  # no-sgrasp left out
    assert tables(rs, ablation=[]).ablation == []
    page = markdown(build_report([write(tmp_path / "r.jsonl", rs)], main=["gamma", "dynamoma-rl"]))
    tab2 = page.split("Tab. 2 layout")[1].split("Rates:")[0]
    assert "`no-sgrasp` (w/o S_grasp)" in tab2 and "`vanilla` (Vanilla Diffusion)" in tab2
    assert "`gamma`" not in tab2
    tab1 = page.split("Tab. 1 layout")[1].split("Tab. 2 layout")[0]
    assert "`gamma` (GAMMA)" in tab1 and "`no-sgrasp`" not in tab1
    with pytest.raises(ValueError, match="no records of 'reachmm'"):
        tables(rs, main=["reachmm"])


def test_missing_trials_are_flagged_not_silently_averaged(tmp_path):
    rs = [rec("A", "frontal", s, hold=True) for s in range(10)]
    rs += [rec("B", "frontal", s, hold=True) for s in range(10) if s not in (3, 4, 8)]
    rs += [rec("A", "lateral", s) for s in range(10)]
    t = tables(rs)
    assert t.flagged == {("B", "frontal"), ("B", "lateral")}
    assert t.results["B"]["frontal"]["trials"] == 7 and "lateral" not in t.results["B"]
    assert any("B / frontal: 7 trials" in w and "3..4, 8" in w for w in t.warnings)
    assert any("B has no trials in lateral" in w for w in t.warnings)
    page = markdown(build_report([write(tmp_path / "r.jsonl", rs)]))
    assert "| `B` | 7 ⚠ |" in page and "| `A` | 10 |" in page
    assert "3..4, 8" in page


def test_crashed_trials_and_scenario_versions_are_warned():
    rs = [rec("A", "frontal", s, error="RuntimeError: x" if s == 0 else None) for s in range(3)]
    rs += [rec("B", "frontal", s, digest="other") for s in range(3)]
    t = tables(rs)
    assert any("A / frontal: 1 crashed" in w for w in t.warnings)
    assert any("2 versions of its scenario" in w for w in t.warnings)
    (p, pooled) = pairs(rs, [("A", "B")])
    assert p.episodes == 0 and p.unmatched == 3 and pooled.unmatched == 3


# ------------------------------------------------------------------ pairs
def test_paired_counts_and_p_value_on_a_hand_made_case():
    frontal, chasing, pooled = pairs(hand_case(), [("A", "B")])
    assert (frontal.setting, frontal.episodes, frontal.both, frontal.only_a, frontal.only_b, frontal.neither) == \
        ("frontal", 10, 2, 5, 1, 2)
    assert frontal.p_value == pytest.approx(2 * (1 + 6) / 2 ** 6)  # 0.21875
    assert (frontal.rate_a, frontal.rate_b) == (70.0, 30.0)
    assert (chasing.only_a, chasing.only_b, chasing.episodes) == (1, 0, 4)
    assert chasing.p_value == 1.0
    assert (pooled.setting, pooled.episodes, pooled.only_a, pooled.only_b) == ("all", 14, 6, 1)
    assert pooled.p_value == pytest.approx(2 * (1 + 7) / 2 ** 7)  # 0.125
    scipy_stats = pytest.importorskip("scipy.stats")
    assert pooled.p_value == pytest.approx(scipy_stats.binomtest(1, 7).pvalue)
    (g, *_rest) = pairs(hand_case(), [("A", "B")], metric="grasp")
    assert (g.only_a, g.only_b) == (6, 1)  # seed 9: A grasps without a hold


def test_pairs_only_on_common_seeds():
    rs = [rec("A", "frontal", s, hold=True) for s in range(6)] + [rec("B", "frontal", s) for s in (4, 5, 6, 7)]
    p = pairs(rs, [("B", "A")])[0]
    assert (p.episodes, p.only_a, p.only_b) == (2, 0, 2)


def test_versions_pair_each_controller_with_its_own_baseline_trials(tmp_path, capsys):
    """The hand case as this version; as the baseline, A holds 5..9 of frontal (seeds
    0..7 only) and nothing of chasing, and B's chasing seed 3 was recorded under another
    scenario version."""
    new = hand_case()
    old = [rec("A", "frontal", s, hold=s >= 5) for s in range(8)] + [rec("A", "chasing", s) for s in range(4)]
    old += [rec("B", "chasing", s, hold=True, digest="other" if s == 3 else None) for s in range(4)]
    ps = {(q.a, q.setting): q for q in version_pairs(new, old, ["A", "B"], ["frontal", "chasing"])}
    fa = ps[("A", "frontal")]  # common seeds 0..7: new holds 0..6, old 5..7
    assert (fa.b, fa.episodes, fa.both, fa.only_a, fa.only_b, fa.neither) == ("A (baseline)", 8, 2, 5, 1, 0)
    assert (ps[("A", "chasing")].only_a, ps[("A", "chasing")].only_b) == (1, 0)
    assert (ps[("A", "all")].episodes, ps[("A", "all")].only_a, ps[("A", "all")].only_b) == (12, 6, 1)
    assert ps[("B", "frontal")].episodes == 0  # no baseline trial there: an empty pair, shown as such
    cb = ps[("B", "chasing")]
    assert (cb.episodes, cb.unmatched, cb.only_b) == (3, 1, 3)
    with pytest.raises(ValueError, match="none of the report's controllers"):
        version_pairs(new, old, ["B"], ["lateral"])

    write(tmp_path / "new.jsonl", new)
    write(tmp_path / "old.jsonl", old)
    assert cli.main(["report", str(tmp_path / "new.jsonl"), "--baseline", str(tmp_path / "old.jsonl"),
                     "--table", "versions"]) == 0
    out = capsys.readouterr().out
    assert "| `A` | 87.5 / 37.5 | 25.0 / 0.0 | 12 | 6 : 1 | 0.125 |" in out
    assert "| `B` | – | 0.0 / 100.0 | 3 (1 unmatched) | 0 : 3 | 0.250 |" in out
    assert cli.main(["report", str(tmp_path / "new.jsonl"), "--table", "versions"]) == 2
    assert "needs --baseline" in capsys.readouterr().err
    # The report's JSON carries the pairs; a page's baseline path is relative to the page.
    rep = report_dict(build_report([tmp_path / "new.jsonl"], baseline=[tmp_path / "old.jsonl"]))
    assert len(rep["sections"][0]["versions"]) == 6
    assert "versions" not in report_dict(build_report([tmp_path / "new.jsonl"]))["sections"][0]
    page = tmp_path / "page.md"
    page.write_text("<!-- dynamoma report new.jsonl --baseline old.jsonl --table versions -->\n<!-- end report -->\n")
    assert cli.main(["report", "--page", str(page)]) == 0
    assert "| `A` | 87.5 / 37.5 |" in page.read_text()


def test_sign_test():
    assert sign_test(0, 0) == 1.0 and sign_test(5, 5) == 1.0
    assert sign_test(0, 10) == pytest.approx(2 / 1024) == sign_test(10, 0)
    assert sign_test(3, 1) == pytest.approx(0.625)
    assert sign_test(400, 200) < 1e-14


def test_reference_pairs():
    assert reference_pairs(["x", "y", "z"]) == [("x", "y"), ("x", "z")]
    assert reference_pairs(["x", "y", "z"], "z") == [("z", "x"), ("z", "y")]
    with pytest.raises(ValueError, match="--reference"):
        reference_pairs(["x"], "w")


# ------------------------------------------------------------------ bad input
def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.jsonl"):
        load([tmp_path / "nope.jsonl"])


def test_malformed_line_names_file_and_line(tmp_path):
    p = tmp_path / "bad.jsonl"
    p.write_text(json.dumps(rec("A", "frontal", 0)) + "\n{not json\n" + json.dumps(rec("A", "frontal", 1)) + "\n")
    with pytest.raises(ValueError, match=r"bad\.jsonl:2"):
        load([p])


def test_torn_last_line_is_skipped_with_a_warning(tmp_path):
    p = write(tmp_path / "torn.jsonl", [rec("A", "frontal", 0)], tail='{"schema": 2, "contr')
    loaded = load([p])
    assert len(loaded.records) == 1 and loaded.files[0].torn_tail
    assert any("torn" in w for w in loaded.warnings)


@pytest.mark.parametrize("change, msg", [
    ({"schema": 1}, r"r\.jsonl:2: a record of schema 1"),
    ({"hold": "yes"}, r"r\.jsonl:2: hold must be true or false"),
    ({"seed": 1.5}, r"r\.jsonl:2: seed must be an integer"),
    ({"setting": ""}, r"r\.jsonl:2: setting must be a non-empty string"),
])
def test_bad_records_name_file_and_line(tmp_path, change, msg):
    p = write(tmp_path / "r.jsonl", [rec("A", "frontal", 0), rec("A", "frontal", 1) | change])
    with pytest.raises(ValueError, match=msg):
        load([p])


def test_record_missing_a_field(tmp_path):
    r = rec("A", "frontal", 1)
    del r["grasp_strict"], r["steps"]
    with pytest.raises(ValueError, match=r"r\.jsonl:1: the record lacks steps, grasp_strict"):
        load([write(tmp_path / "r.jsonl", [r])])


def test_duplicates_across_files_fail_unless_latest(tmp_path):
    a = write(tmp_path / "a.jsonl", [rec("A", "frontal", s) for s in range(3)])
    b = write(tmp_path / "b.jsonl", [rec("A", "frontal", 2, hold=True), rec("A", "frontal", 3)])
    with pytest.raises(ValueError, match=r"\('annotations', 'A', 'frontal', 2\) in .*a\.jsonl:3 and .*b\.jsonl:1.*--latest"):
        load([a, b])
    loaded = load([a, b], latest=True)
    assert len(loaded.records) == 4
    kept = [r for r in loaded.records if r["seed"] == 2]
    assert len(kept) == 1 and kept[0]["hold"] is True  # the later file's
    assert [(f.records, f.used) for f in loaded.files] == [(3, 2), (2, 2)]
    assert any("1 trial(s) of" in w and "replaced by" in w for w in loaded.warnings)
    with pytest.raises(ValueError, match="given twice"):
        load([a, tmp_path / "." / "a.jsonl"])


def test_duplicate_within_one_file(tmp_path):
    p = write(tmp_path / "r.jsonl", [rec("A", "frontal", 0), rec("A", "frontal", 0, hold=True)])
    with pytest.raises(ValueError, match=r"r\.jsonl:1 and .*r\.jsonl:2"):
        load([p])
    assert load([p], latest=True).records[0]["hold"] is True


def test_mixed_grasp_sources_fail_unless_split(tmp_path):
    a = write(tmp_path / "cam.jsonl", [rec("A", "frontal", s, source="camera") for s in range(3)])
    b = write(tmp_path / "ann.jsonl", [rec("B", "frontal", s, hold=True) for s in range(3)])
    with pytest.raises(ValueError, match=r"mix grasp sources: annotations \(.*ann\.jsonl\); camera \(.*cam\.jsonl\)"):
        build_report([a, b])
    with pytest.raises(ValueError, match="mix grasp sources"):
        tables(load([a, b]).records)
    rep = build_report([a, b], split_by_source=True, figure_path=tmp_path / "f.png")
    assert [s.tables.grasp_source for s in rep.sections] == ["camera", "annotations"]
    assert [s.tables.main for s in rep.sections] == [["A"], ["B"]]
    assert [Path(s.figure).name for s in rep.sections] == ["f_camera.png", "f_annotations.png"]
    assert all(Path(s.figure).is_file() for s in rep.sections)
    # the same controller, setting and seed under the two sources are two trials, not duplicates
    c = write(tmp_path / "cam_b.jsonl", [rec("B", "frontal", s, source="camera") for s in range(3)])
    rep = build_report([c, b], split_by_source=True)
    assert [s.tables.trials for s in rep.sections] == [3, 3]
    with pytest.raises(ValueError, match="mix grasp sources"):
        build_report([c, b])


def test_empty_inputs(tmp_path):
    empty = tmp_path / "empty.jsonl"
    empty.write_text("\n")
    with pytest.raises(ValueError, match="empty.jsonl: no records"):
        load([empty])
    with pytest.raises(ValueError, match="at least one"):
        load([])
    p = write(tmp_path / "r.jsonl", [rec("A", "frontal", 0)])
    with pytest.raises(ValueError, match="--setting: no records of 'chasing'"):
        build_report([p], settings=["chasing"])
    with pytest.raises(ValueError, match="no records"):
        tables([])


def test_summary_json_instead_of_records(tmp_path):
    p = tmp_path / "run.json"
    p.write_text(json.dumps({"results": {}, "records_path": "run.jsonl"}, indent=1))
    with pytest.raises(ValueError, match="summary JSON.*run.jsonl"):
        load([p])


@pytest.mark.parametrize("argv, msg", [
    (["report", "MISSING.jsonl"], "no such records file"),
    (["report", "BAD"], "bad.jsonl:1: not a JSON record"),
    (["report", "GOOD", "--pairs", "A-B"], "--pairs: write each pair as A:B"),
    (["report", "GOOD", "--pairs", "A:Z"], "'Z' is not a row"),
    (["report", "GOOD", "--main", "A,,B"], "--main: give comma-separated names"),
    (["report", "GOOD", "--markdown", "GOOD"], "is one of the records files"),
])
def test_cli_errors_are_messages_not_tracebacks(tmp_path, capsys, argv, msg):
    good = write(tmp_path / "good.jsonl", hand_case())
    (tmp_path / "bad.jsonl").write_text("[1, 2\n\n")
    subst = {"MISSING.jsonl": str(tmp_path / "missing.jsonl"), "BAD": str(tmp_path / "bad.jsonl"), "GOOD": str(good)}
    rc = cli.main([subst.get(a, a) for a in argv] + ["--no-figure"])
    err = capsys.readouterr().err
    assert rc == 2 and msg in err and "Traceback" not in err


# ------------------------------------------------------------------ outputs
def test_figure_is_a_png(tmp_path):
    t = tables(hand_case())
    p = figure(t, tmp_path / "sub" / "bars.png")
    data = p.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_cli_writes_markdown_json_and_figure(tmp_path, capsys):
    records = write(tmp_path / "r.jsonl", hand_case())
    md, js = tmp_path / "out" / "report.md", tmp_path / "out" / "report.json"
    rc = cli.main(["report", str(records), "--markdown", str(md), "--json", str(js), "--reference", "B"])
    assert rc == 0
    page = md.read_text()
    png = tmp_path / "out" / "report.png"
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert "![HoldSR and GraspSR" in page and "(report.png)" in page  # linked beside the page
    assert "grasp source: **annotations**" in page and str(records) in page
    assert "| `B` | `A` | **all** | 14 | 2 | 1 | 6 | 5 | 21.4 | 57.1 | 0.125 |" in page
    assert "Made by `dynamoma report" in page and "--reference B" in page
    data = json.loads(js.read_text())
    sec = data["sections"][0]
    assert sec["results"]["A"]["frontal"]["HoldSR"] == pytest.approx(70.0)
    assert sec["pairs"][-1]["setting"] == "all" and sec["pairs"][-1]["p_value"] == pytest.approx(0.125)
    assert data["files"] == [{"path": str(records), "records": 28, "used": 28, "torn_tail": False}]
    assert report_dict(build_report([records], reference="B", figure_path=png)) | {"command": None} == \
        data | {"command": None}


def test_markdown_to_stdout(tmp_path, capsys):
    records = write(tmp_path / "r.jsonl", hand_case())
    assert cli.main(["report", str(records), "--figure", str(tmp_path / "f.png")]) == 0
    out = capsys.readouterr()
    assert out.out.startswith("# DOMM benchmark report") and "wrote" not in out.out
    assert "f.png" in out.err and (tmp_path / "f.png").is_file()


def test_committed_v2_annotation_run(tmp_path):
    rep = build_report([ANNOTATIONS_30], figure_path=tmp_path / "a.png")
    (sec,) = rep.sections
    t = sec.tables
    assert t.grasp_source == "annotations" and t.trials == 450 and not t.flagged and not t.warnings
    assert t.main == ["reactive", "lin", "kf", "oracle", "dynamoma"] and t.ablation == []
    assert t.settings == ["frontal", "lateral", "chasing"]
    # the figures of docs/benchmark/README.md (made by the runner's table from the same file)
    assert t.results["reactive"]["frontal"]["GraspSR"] == pytest.approx(100 * 22 / 30)
    assert t.results["oracle"]["frontal"]["HoldSR"] == pytest.approx(100 * 13 / 30)
    assert t.results["lin"]["chasing"]["EStep"] == pytest.approx(802.8, abs=0.05)
    assert t.results["dynamoma"]["lateral"]["GazeSR"] == pytest.approx(100 * 13 / 30)
    ps = {(p.b, p.setting): p for p in sec.pairs}
    assert len(sec.pairs) == 4 * 4 and all(p.a == "reactive" for p in sec.pairs)
    for (b, s), p in ps.items():
        n = 90 if s == "all" else 30
        assert p.episodes == n and p.both + p.only_a + p.only_b + p.neither == n
        ra, rb = t.results["reactive"], t.results[b]
        if s != "all":
            assert p.rate_a == pytest.approx(ra[s]["HoldSR"]) and p.rate_b == pytest.approx(rb[s]["HoldSR"])
        assert 0.0 < p.p_value <= 1.0 and p.p_value == sign_test(p.only_a, p.only_b)
    page = markdown(rep)
    assert "| `reactive` | 30 | 73.3 [55.6, 85.8] | 73.3 [55.6, 85.8] | 353.1 ± 124.4 |" in page
    assert not math.isnan(ps[("dynamoma", "all")].rate_b)


# ------------------------------------------------------------------ generated tables of a page
def test_summary_table_pools_the_settings_and_pairs_with_the_reference(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # where a default figure (out/report/...) would land
    r = write(tmp_path / "r.jsonl", hand_case())
    assert cli.main(["report", str(r), "--table", "summary"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "| HoldSR % [95 % Wilson] | frontal | chasing | pooled | vs `A` (only it : only this row) | p |"
    lo, hi = wilson_interval(8, 14)  # A: 7 of 10 and 1 of 4
    assert lines[2].startswith(f"| `A` | 70.0 ") and f"| 57.1 [{100 * lo:.1f}, {100 * hi:.1f}] |  |  |" in lines[2]
    # B against A, pooled: only A holds 5 + 1 episodes, only B 1; sign test 2 x 8 / 128.
    assert lines[3].endswith("| 21.4 [" + f"{100 * wilson_interval(3, 14)[0]:.1f}, "
                             f"{100 * wilson_interval(3, 14)[1]:.1f}] | 6 : 1 | 0.125 |")
    assert not list(tmp_path.rglob("*.png"))  # no figure unasked
    assert cli.main(["report", str(r), "--table", "main", "--figure", str(tmp_path / "f.png")]) == 0
    assert (tmp_path / "f.png").is_file()
    assert cli.main(["report", str(r), "--table", "ablation"]) == 2  # no Tab. 2 rows: a clear error
    assert "no Tab. 2 rows" in capsys.readouterr().err


def _page(tmp_path, body: str) -> Path:
    write(tmp_path / "r.jsonl", hand_case())
    page = tmp_path / "page.md"
    page.write_text(body)
    return page


def test_a_page_is_regenerated_from_its_records_and_checked(tmp_path, capsys):
    page = _page(tmp_path, "# Results\n\nHand-written.\n\n    <!-- dynamoma report r.jsonl --table main -->\n\n"
                 "<!-- dynamoma report r.jsonl --reference A --table summary -->\n"
                 "| stale |\n<!-- end report -->\n\nMore prose.\n\n"
                 "<!-- dynamoma report r.jsonl --setting frontal --table pairs -->\n<!-- end report -->\n")
    assert cli.main(["report", "--page", str(page), "--check"]) == 1
    out = capsys.readouterr().out
    assert f"{page}:7:" in out and f"{page}:13:" in out and "2 out of date" in out  # not the indented one
    before = page.read_text()
    assert page.read_text() == before  # --check writes nothing
    assert cli.main(["report", "--page", str(page)]) == 0
    text = page.read_text()
    assert text.startswith("# Results\n\nHand-written.\n\n    <!-- dynamoma report r.jsonl --table main -->\n\n")
    assert "More prose." in text and "| stale |" not in text
    assert "| `A` | `B` | frontal | 10 | 2 | 5 | 1 | 2 |" in text  # the hand case's frontal pair
    assert "| `A` | `B` | chasing" not in text  # --setting frontal
    capsys.readouterr()
    assert cli.main(["report", "--page", str(page), "--check"]) == 0
    assert "0 out of date" in capsys.readouterr().out
    page.write_text(text.replace("| 6 : 1 |", "| 6 : 2 |"))  # a hand edit of a generated number
    assert cli.main(["report", "--page", str(page), "--check"]) == 1


@pytest.mark.parametrize("body, message", [
    ("<!-- dynamoma report r.jsonl --table summary -->\n| x |\n", "not closed"),
    ("<!-- dynamoma report r.jsonl --table summary -->\n<!-- dynamoma report r.jsonl --table main -->\n"
     "<!-- end report -->\n", "opens inside"),
    ("text\n<!-- end report -->\n", "without an opening"),
    ("<!-- dynamoma report r.jsonl --table summary\n-->\n<!-- end report -->\n", "one line"),
    ("<!-- dynamoma report r.jsonl --tabel summary -->\n<!-- end report -->\n", "unrecognized arguments"),
    ("<!-- dynamoma report r.jsonl -->\n<!-- end report -->\n", "--table"),
    ("<!-- dynamoma report r.jsonl --table summary --markdown x.md -->\n<!-- end report -->\n", "--markdown"),
    ("<!-- dynamoma report missing.jsonl --table summary -->\n<!-- end report -->\n", "missing.jsonl"),
    ("<!-- dynamoma report r.jsonl --main C --table summary -->\n<!-- end report -->\n", "C"),
    ("no tables here\n", "no generated tables"),
])
def test_a_malformed_page_is_named_with_its_line(tmp_path, capsys, body, message):
    page = _page(tmp_path, body)
    assert cli.main(["report", "--page", str(page)]) == 2
    err = capsys.readouterr().err
    assert str(page) in err and message in err, err
    assert page.read_text() == body  # nothing written


def test_page_mode_refuses_other_outputs(tmp_path, capsys):
    page = _page(tmp_path, "<!-- dynamoma report r.jsonl --table summary -->\n<!-- end report -->\n")
    assert cli.main(["report", str(tmp_path / "r.jsonl"), "--page", str(page)]) == 2
    assert cli.main(["report", "--check"]) == 2
    assert cli.main(["report"]) == 2
    assert "RESULTS" in capsys.readouterr().err


@pytest.mark.parametrize("page", ["README.md", "history.md"])
def test_the_committed_benchmark_pages_match_their_records(page, capsys):
    assert cli.main(["report", "--page", str(REPO / "docs" / "benchmark" / page), "--check"]) == 0, \
        capsys.readouterr().out
