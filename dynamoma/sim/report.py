"""Reports of DOMM benchmark runs, built from their JSONL trial records: the paper's
Tab. 1 (main results) and Tab. 2 (ablations) layouts with HoldSR, strict GraspSR and 95 %
intervals, paired comparisons on the same seeds, a bar chart and a markdown page.

The steps, each a public function:

- :func:`load` reads one or more record files and checks them (schema, fields,
  duplicate trials across and within files);
- :func:`tables` aggregates the records of one grasp source into the two table layouts
  (numbers from :func:`dynamoma.sim.runner.aggregate`) and flags uneven trial counts;
- :func:`pairs` compares two controllers episode by episode on the (setting, seed) pairs
  both ran, with an exact two-sided sign (McNemar) test, :func:`sign_test`;
- :func:`figure` draws HoldSR and GraspSR per setting and controller with their
  intervals (PNG, matplotlib's Agg canvas; pyplot's global state is not touched);
- :func:`markdown` renders a :class:`Report`; :func:`report_dict` gives its numbers as
  JSON-ready data; :func:`build_report` runs the whole chain (the ``dynamoma report``
  command).

A table holds one grasp source (camera or annotations): records of both in one report
are an error unless the report is split by source (one section per source).
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

from dynamoma.sim.records import RECORD_SCHEMA, load_records, to_json, trial_key
from dynamoma.sim.report_page import TABLES
from dynamoma.sim.runner import BENCHMARK_SETTINGS, GRASP_SOURCES, aggregate, wilson_interval

__all__ = [
    "ABLATION_VARIANTS",
    "BASELINE_SUFFIX",
    "FULL_SYSTEM",
    "PAIR_METRICS",
    "PAPER_NAMES",
    "Loaded",
    "Pair",
    "Report",
    "Section",
    "SourceFile",
    "TABLES",
    "Tables",
    "build_report",
    "default_ablation",
    "figure",
    "load",
    "markdown",
    "pairs",
    "reference_pairs",
    "report_dict",
    "sign_test",
    "source_key",
    "table_markdown",
    "tables",
    "version_pairs",
]

# Rows of the paper's tables, by controller name (issue 12's variant names).
PAPER_NAMES = {
    "reachmm": "ReachMM",
    "gamma": "GAMMA",
    "dynamoma-rl-kf": "DynaMOMA_KF",
    "dynamoma-rl-lin": "DynaMOMA_Lin",
    "dynamoma-rl": "DynaMOMA, ours",
    "no-sgrasp": "w/o S_grasp",
    "no-spred": "w/o S_pred",
    "vanilla": "Vanilla Diffusion",
}
ABLATION_VARIANTS = ("no-sgrasp", "no-spred", "vanilla")
FULL_SYSTEM = "dynamoma-rl"
SETTING_TITLES = {"frontal": "Frontal interception", "lateral": "Lateral interception", "chasing": "Chasing"}
# Per-episode success flags a paired comparison can use: record field -> metric name.
PAIR_METRICS = {"hold": "HoldSR", "grasp": "GraspSR", "gaze": "GazeSR", "grasp_strict": "StrictGraspSR"}
_FLAGS = ("closed", "gaze", "grasp", "grasp_strict", "hold")
_INTS = ("seed", "steps", "scenario_episode_steps")
_STRS = ("controller", "setting", "grasp_source")


# ------------------------------------------------------------------ loading
@dataclass(frozen=True)
class SourceFile:
    """One record file of a report: its path, how many records it holds, how many of
    them the report uses (after duplicates are resolved), and whether a torn last line
    (a writer killed mid-line) was skipped."""

    path: str
    records: int
    used: int
    torn_tail: bool = False


@dataclass
class Loaded:
    """The checked records of one or more files (file order, duplicates resolved),
    where each came from (``origins``: :func:`source_key` -> (file, line)), the files,
    and the warnings met while reading."""

    records: list[dict[str, Any]]
    files: list[SourceFile]
    origins: dict[tuple[str, str, str, int], tuple[str, int]]
    warnings: list[str] = field(default_factory=list)


def source_key(record: dict[str, Any]) -> tuple[str, str, str, int]:
    """``(grasp_source, controller, setting, seed)``: a trial of a report. The same
    controller, setting and seed under the two grasp sources are two different trials."""
    return (str(record["grasp_source"]), *trial_key(record))


def _check_record(rec: dict[str, Any], where: str) -> None:
    schema = rec.get("schema")
    if schema != RECORD_SCHEMA:
        raise ValueError(f"{where}: a record of schema {schema!r}; this report reads schema {RECORD_SCHEMA} "
                         "(records written by `dynamoma benchmark --out` of this version)")
    missing = [k for k in (*_STRS, *_INTS, *_FLAGS) if k not in rec]
    if missing:
        raise ValueError(f"{where}: the record lacks {', '.join(missing)}")
    for k in _STRS:
        if not isinstance(rec[k], str) or not rec[k].strip():
            raise ValueError(f"{where}: {k} must be a non-empty string, got {rec[k]!r}")
    for k in _INTS:
        if isinstance(rec[k], bool) or not isinstance(rec[k], int):
            raise ValueError(f"{where}: {k} must be an integer, got {rec[k]!r}")
    for k in _FLAGS:
        if not isinstance(rec[k], bool):
            raise ValueError(f"{where}: {k} must be true or false, got {rec[k]!r}")


def _read(path: Path) -> tuple[list[dict[str, Any]], list[int], bool]:
    """The records of one file, their line numbers, and whether a torn tail was cut."""
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such records file")
    if not path.is_file():
        raise ValueError(f"{path} is not a file (give the benchmark's JSONL records file)")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file (give the benchmark's JSONL records file)") from None
    try:
        records = load_records(path)
    except ValueError:
        try:  # a summary JSON (one object over many lines) instead of the records file
            whole = json.loads(text)
        except json.JSONDecodeError:
            whole = None
        if isinstance(whole, dict) and ("results" in whole or "records" in whole):
            raise ValueError(f"{path}: a benchmark summary JSON, not a records file; give the JSONL file "
                             f"of trial records (its records_path: {whole.get('records_path')})") from None
        raise
    lines = text.split("\n")
    numbers = [i for i, line in enumerate(lines, 1) if line.strip()]
    torn = len(numbers) > len(records)
    return records, numbers[: len(records)], torn


def load(paths: Sequence[str | Path], *, latest: bool = False) -> Loaded:
    """Read and check the benchmark record files ``paths`` (JSONL, one trial a line).

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` (naming the file
    and line) for: no file given, a file given twice, a file with no records, a line
    that is not a JSON record, a record of another schema version, a record missing a
    field or with a field of the wrong type, and the same trial (controller, setting,
    seed, under one grasp source) recorded more than once. With ``latest`` a repeated trial is not an error:
    the later occurrence (the later file in ``paths``, or the later line) is kept and a
    warning says how many were replaced. A torn last line is skipped with a warning.
    """
    if not paths:
        raise ValueError("give at least one records file")
    seen: dict[Path, str] = {}
    found: dict[tuple[str, str, str, int], list[tuple[int, int, dict[str, Any]]]] = {}
    counts, torn_tails, warnings = [], [], []
    for fi, given in enumerate(paths):
        p = Path(given)
        real = p.resolve()
        if real in seen:
            raise ValueError(f"{p} is given twice (also as {seen[real]})")
        seen[real] = str(p)
        records, numbers, torn = _read(p)
        if not records:
            raise ValueError(f"{p}: no records")
        if torn:
            warnings.append(f"{p}: its last line is torn (a writer was stopped mid-line); skipped")
        for rec, line in zip(records, numbers):
            _check_record(rec, f"{p}:{line}")
            found.setdefault(source_key(rec), []).append((fi, line, rec))
        counts.append(len(records))
        torn_tails.append(torn)
    repeated = {k: v for k, v in found.items() if len(v) > 1}
    names = [str(p) for p in paths]
    if repeated and not latest:
        shown = [f"{k} in " + " and ".join(f"{names[fi]}:{line}" for fi, line, _ in v)
                 for k, v in list(repeated.items())[:5]]
        more = f" (and {len(repeated) - 5} more)" if len(repeated) > 5 else ""
        raise ValueError(f"{len(repeated)} trial(s) (grasp source, controller, setting, seed) are recorded more "
                         "than once: "
                         + "; ".join(shown) + more + ". Pass --latest to keep the later file's record")
    if repeated:
        replaced = Counter((names[v[-1][0]], names[fi]) for v in repeated.values() for fi, _, _ in v[:-1])
        for (kept, dropped), n in replaced.items():
            where = "earlier lines of the same file" if kept == dropped else dropped
            warnings.append(f"--latest: {n} trial(s) of {where} replaced by {kept}")
    used = Counter()
    records, origins = [], {}
    for k, v in found.items():
        fi, line, rec = v[-1]
        used[fi] += 1
        origins[k] = (names[fi], line)
    # file order, then line order: the order a reader of the files expects
    for k, (name, line) in sorted(origins.items(), key=lambda kv: (names.index(kv[1][0]), kv[1][1])):
        records.append(found[k][-1][2])
    files = [SourceFile(names[i], counts[i], used[i], torn_tails[i]) for i in range(len(paths))]
    for f in files:
        if f.used == 0:
            warnings.append(f"{f.path}: every record was replaced by a later file's (--latest); none is used")
    return Loaded(records=records, files=files, origins=origins, warnings=warnings)


# ------------------------------------------------------------------ tables
@dataclass
class Tables:
    """The two table layouts of one grasp source.

    ``results`` maps every row's controller to its :func:`~dynamoma.sim.runner.aggregate`
    (setting -> metrics); ``main`` and ``ablation`` are the rows of Tab. 1 and Tab. 2
    (``ablation`` empty: no Tab. 2); ``flagged`` the (controller, setting) cells with
    fewer trials than the table's largest cell, or none at all; ``warnings`` say why.
    """

    grasp_source: str
    settings: list[str]
    main: list[str]
    ablation: list[str]
    results: dict[str, dict[str, dict[str, Any]]]
    flagged: set[tuple[str, str]]
    warnings: list[str]
    trials: int

    @property
    def controllers(self) -> list[str]:
        """The rows of both tables, each once, Tab. 1's first."""
        return list(dict.fromkeys([*self.main, *self.ablation]))


def _ordered(values: Sequence[str]) -> list[str]:
    return list(dict.fromkeys(values))


def _setting_order(names: Sequence[str]) -> list[str]:
    names = _ordered(names)
    return [s for s in BENCHMARK_SETTINGS if s in names] + [s for s in names if s not in BENCHMARK_SETTINGS]


def _check_names(kind: str, names: Sequence[str], present: Sequence[str]) -> list[str]:
    names = [str(n).strip() for n in names]
    if not names or any(not n for n in names):
        raise ValueError(f"{kind}: give at least one name (no empty names)")
    if len(set(names)) != len(names):
        raise ValueError(f"{kind}: a name is listed twice: {names}")
    unknown = [n for n in names if n not in present]
    if unknown:
        raise ValueError(f"{kind}: no records of {', '.join(map(repr, unknown))} (the records have: "
                         f"{', '.join(present) or 'none'})")
    return names


def _seed_ranges(seeds: Sequence[int], limit: int = 8) -> str:
    seeds = sorted(set(seeds))
    runs: list[list[int]] = []
    for s in seeds:
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    text = [f"{a}" if a == b else f"{a}..{b}" for a, b in runs[:limit]]
    return ", ".join(text) + (f", ... ({len(runs) - limit} more runs)" if len(runs) > limit else "")


def default_ablation(controllers: Sequence[str]) -> list[str]:
    """Tab. 2's default rows: the known ablation variants present in ``controllers``
    and the full system :data:`FULL_SYSTEM` (if present), or none when no ablation
    variant is present."""
    if not any(c in ABLATION_VARIANTS for c in controllers):
        return []
    return [c for c in (*ABLATION_VARIANTS, FULL_SYSTEM) if c in controllers]


def tables(records: Sequence[dict[str, Any]], *, main: Sequence[str] | None = None,
           ablation: Sequence[str] | None = None, settings: Sequence[str] | None = None) -> Tables:
    """Aggregate checked ``records`` (see :func:`load`) of one grasp source into the
    Tab. 1 and Tab. 2 layouts.

    ``main``: Tab. 1's rows (default: every controller in the records, in the order
    they first appear). ``ablation``: Tab. 2's rows (default :func:`default_ablation`;
    ``[]``: no Tab. 2). ``settings``: the column groups (default: every setting in the
    records, the paper's three first). Records of other controllers or settings are
    left out. Raises ``ValueError`` for records of several grasp sources, a name with
    no records, and an empty selection.
    """
    if not records:
        raise ValueError("no records to report")
    sources = sorted({str(r["grasp_source"]) for r in records})
    if len(sources) > 1:
        raise ValueError(f"the records mix grasp sources ({', '.join(sources)}); a table holds one source")
    present = _ordered([r["controller"] for r in records])
    present_settings = _setting_order([r["setting"] for r in records])
    main = present if main is None else _check_names("--main", main, present)
    ablation = default_ablation(present) if ablation is None else (
        [] if len(ablation) == 0 else _check_names("--ablation", ablation, present))
    chosen = _setting_order(present_settings if settings is None else _check_names("--setting", settings,
                                                                                    present_settings))
    rows = _ordered([*main, *ablation])
    selected = [r for r in records if r["controller"] in rows and r["setting"] in chosen]
    if not selected:
        raise ValueError("the selection (controllers x settings) holds no records")
    results: dict[str, dict[str, dict[str, Any]]] = {}
    for c in rows:
        rc = sorted((r for r in selected if r["controller"] == c), key=lambda r: (r["setting"], r["seed"]))
        results[c] = aggregate(rc)
    warnings: list[str] = []
    flagged: set[tuple[str, str]] = set()
    seeds = {(c, s): {r["seed"] for r in selected if r["controller"] == c and r["setting"] == s}
             for c in rows for s in chosen}
    top = max(len(v) for v in seeds.values())
    for s in chosen:
        union = set().union(*(seeds[(c, s)] for c in rows))
        for c in rows:
            have = seeds[(c, s)]
            if not have:
                flagged.add((c, s))
                warnings.append(f"{c} has no trials in {s} (its cells are empty)")
            elif len(have) < top:
                flagged.add((c, s))
                lack = union - have
                why = f"; seeds missing against the other rows: {_seed_ranges(lack)}" if lack else ""
                warnings.append(f"{c} / {s}: {len(have)} trials where the table's largest cell has {top}{why}")
            elif have != union:
                warnings.append(f"{c} / {s}: seeds {_seed_ranges(have)} differ from another row's "
                                f"({_seed_ranges(union - have)} not run by {c})")
    for s in chosen:
        rs = [r for r in selected if r["setting"] == s]
        digests = Counter(str(r.get("scenario_digest")) for r in rs)
        if len(digests) > 1:
            by = {d: sorted({r["controller"] for r in rs if str(r.get("scenario_digest")) == d}) for d in digests}
            warnings.append(f"{s} was recorded under {len(digests)} versions of its scenario ("
                            + "; ".join(f"{d}: {', '.join(cs)}" for d, cs in by.items())
                            + "): those rows did not play the same episodes; pairs use matching versions only")
        limits = sorted({r["scenario_episode_steps"] for r in rs})
        if len(limits) > 1:
            warnings.append(f"{s}: the rows have different episode limits {limits}; their EStep differ in scale")
    crashed = Counter((r["controller"], r["setting"]) for r in selected if r.get("error") is not None)
    for (c, s), n in sorted(crashed.items()):
        warnings.append(f"{c} / {s}: {n} crashed trial(s), counted as failures of every metric")
    return Tables(grasp_source=sources[0], settings=chosen, main=list(main), ablation=list(ablation),
                  results=results, flagged=flagged, warnings=warnings, trials=len(selected))


# ------------------------------------------------------------------ pairs
@dataclass(frozen=True)
class Pair:
    """Controllers ``a`` and ``b`` on the episodes both ran (same setting, seed and
    scenario version) of ``setting`` (``"all"``: every setting pooled), by the
    per-episode success flag ``metric`` (a record field, e.g. ``hold``).

    ``only_a``: episodes ``a`` succeeds in and ``b`` does not; ``only_b`` the reverse;
    ``p_value``: exact two-sided sign test on those discordant episodes
    (:func:`sign_test`, the exact McNemar test); ``rate_a`` / ``rate_b``: success rates
    in % on the common episodes; ``unmatched``: common (setting, seed) pairs left out
    because the two were recorded under different scenario versions.
    """

    a: str
    b: str
    setting: str
    metric: str
    episodes: int
    both: int
    only_a: int
    only_b: int
    neither: int
    rate_a: float
    rate_b: float
    p_value: float
    unmatched: int = 0


def sign_test(only_a: int, only_b: int) -> float:
    """Exact two-sided sign test of ``only_a`` against ``only_b`` discordant pairs:
    ``min(1, 2 P(X <= min(only_a, only_b)))`` with ``X ~ Binomial(only_a + only_b, 1/2)``;
    1.0 without discordant pairs."""
    if only_a < 0 or only_b < 0:
        raise ValueError("counts must not be negative")
    n = only_a + only_b
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1))
    return min(1.0, 2 * tail / 2 ** n)


def reference_pairs(controllers: Sequence[str], reference: str | None = None) -> list[tuple[str, str]]:
    """``(reference, c)`` for every other controller ``c`` (default reference: the first)."""
    if not controllers:
        raise ValueError("no controllers to pair")
    ref = controllers[0] if reference is None else reference
    if ref not in controllers:
        raise ValueError(f"--reference: no records of {ref!r} in the report's rows ({', '.join(controllers)})")
    return [(ref, c) for c in controllers if c != ref]


def pairs(records: Sequence[dict[str, Any]], comparisons: Sequence[tuple[str, str]], *, metric: str = "hold",
          settings: Sequence[str] | None = None) -> list[Pair]:
    """Paired comparisons of checked ``records``: for each ``(a, b)`` in ``comparisons``,
    one :class:`Pair` per setting (``settings``, default every setting in the records)
    and one pooled over them (``setting="all"``). Pairs with no common episode are kept
    (``episodes == 0``) so that a missing overlap shows. Raises ``ValueError`` for an
    unknown metric, a controller with no records, or a controller paired with itself."""
    if metric not in PAIR_METRICS:
        raise ValueError(f"metric must be one of {', '.join(PAIR_METRICS)}, got {metric!r}")
    by_key = {trial_key(r): r for r in records}
    present = _ordered([r["controller"] for r in records])
    chosen = _setting_order([r["setting"] for r in records]) if settings is None else list(settings)
    out: list[Pair] = []
    for a, b in comparisons:
        for c in (a, b):
            if c not in present:
                raise ValueError(f"pair {a}:{b}: no records of {c!r}")
        if a == b:
            raise ValueError(f"pair {a}:{b}: a controller compared with itself")
        pooled = Counter()
        for s in chosen:
            cnt = Counter()
            seeds_a = {k[2] for k in by_key if k[0] == a and k[1] == s}
            for seed in sorted(seeds_a):
                rb = by_key.get((b, s, seed))
                if rb is None:
                    continue
                _count(cnt, by_key[(a, s, seed)], rb, metric)
            pooled.update(cnt)
            out.append(_pair(a, b, s, metric, cnt))
        out.append(_pair(a, b, "all", metric, pooled))
    return out


#: The name a controller's baseline records get in a versions pair (``Pair.b``).
BASELINE_SUFFIX = " (baseline)"


def version_pairs(records: Sequence[dict[str, Any]], baseline: Sequence[dict[str, Any]],
                  controllers: Sequence[str], settings: Sequence[str], *, metric: str = "hold") -> list[Pair]:
    """Each of ``controllers`` against its own trials in ``baseline`` (the records of an
    earlier version of the code, under the same controller name): per setting and pooled
    (``setting="all"``), on the (setting, seed) pairs both ran under the same scenario
    version, as :func:`pairs` does for two controllers. ``Pair.a`` is the controller,
    ``Pair.b`` its name with :data:`BASELINE_SUFFIX`. A controller with no baseline
    trial in ``settings`` is left out; none at all is a ``ValueError``."""
    if metric not in PAIR_METRICS:
        raise ValueError(f"metric must be one of {', '.join(PAIR_METRICS)}, got {metric!r}")
    old = {trial_key(r): r for r in baseline}
    out: list[Pair] = []
    for c in controllers:
        if not any(k[0] == c and k[1] in settings for k in old):
            continue
        pooled = Counter()
        for s in settings:
            cnt = Counter()
            for r in records:
                if r["controller"] == c and r["setting"] == s and trial_key(r) in old:
                    _count(cnt, r, old[trial_key(r)], metric)
            pooled.update(cnt)
            out.append(_pair(c, c + BASELINE_SUFFIX, s, metric, cnt))
        out.append(_pair(c, c + BASELINE_SUFFIX, "all", metric, pooled))
    if not out:
        raise ValueError(f"the baseline records hold none of the report's controllers ({', '.join(controllers)}) "
                         f"in its settings ({', '.join(settings)})")
    return out


def _count(cnt: Counter, ra: dict[str, Any], rb: dict[str, Any], metric: str) -> None:
    """Add one common episode of ``ra`` and ``rb`` to ``cnt`` (``unmatched`` when they
    were recorded under different scenario versions)."""
    if ra.get("scenario_digest") != rb.get("scenario_digest"):
        cnt["unmatched"] += 1
        return
    fa, fb = bool(ra[metric]), bool(rb[metric])
    cnt["both" if fa and fb else "only_a" if fa else "only_b" if fb else "neither"] += 1


def _pair(a: str, b: str, setting: str, metric: str, cnt: Counter) -> Pair:
    both, oa, ob, ne = cnt["both"], cnt["only_a"], cnt["only_b"], cnt["neither"]
    n = both + oa + ob + ne
    rate = (lambda k: 100.0 * k / n) if n else (lambda k: math.nan)
    return Pair(a=a, b=b, setting=setting, metric=metric, episodes=n, both=both, only_a=oa, only_b=ob,
                neither=ne, rate_a=rate(both + oa), rate_b=rate(both + ob), p_value=sign_test(oa, ob),
                unmatched=cnt["unmatched"])


# ------------------------------------------------------------------ figure
def figure(t: Tables, path: str | Path, metrics: Sequence[str] = ("HoldSR", "GraspSR")) -> Path:
    """Bar chart of ``metrics`` (default HoldSR and GraspSR, one panel each) per setting
    (groups) and controller (bars), with 95 % Wilson interval whiskers; written as a
    PNG to ``path`` (its folder is created). Returns the path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ctrls, settings = t.controllers, t.settings
    width = 0.8 / max(1, len(ctrls))
    fig = Figure(figsize=(max(6.0, 1.6 * len(settings) * len(metrics) + 0.25 * len(ctrls) * len(settings)), 4.2),
                 layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(metrics), sharey=True, squeeze=False)[0]
    colours = [f"C{i % 10}" for i in range(len(ctrls))]
    for ax, metric in zip(axes, metrics):
        for i, c in enumerate(ctrls):
            xs, ys, lo, hi = [], [], [], []
            for j, s in enumerate(settings):
                a = t.results[c].get(s)
                if a is None:
                    continue
                xs.append(j + (i - (len(ctrls) - 1) / 2) * width)
                ys.append(a[metric])
                lo.append(a[metric] - a[f"{metric}_ci"][0])
                hi.append(a[f"{metric}_ci"][1] - a[metric])
            ax.bar(xs, ys, width * 0.92, yerr=[lo, hi], capsize=2, color=colours[i], label=c,
                   error_kw={"elinewidth": 0.8, "ecolor": "0.25"})
        ax.set_xticks(range(len(settings)))
        ax.set_xticklabels(settings)
        ax.set_ylim(0, 100)
        ax.set_title(f"{metric} (%)")
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("% of trials (95 % Wilson interval)")
    axes[-1].legend(fontsize="small", loc="upper right")
    fig.suptitle(f"DOMM, grasp source: {t.grasp_source} ({t.trials} trials)", fontsize="medium")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=120)
    return p


# ------------------------------------------------------------------ the report
@dataclass
class Section:
    """The part of a report for one grasp source: its tables, pairs and figure."""

    tables: Tables
    pairs: list[Pair]
    figure: str | None = None
    #: object -> controller -> (successes, trials) of the paired metric, the settings
    #: pooled (:func:`object_counts`).
    objects: dict[str, dict[str, tuple[int, int]]] = field(default_factory=dict)
    #: each row against its baseline records (:func:`version_pairs`); empty without a baseline.
    versions: list[Pair] = field(default_factory=list)


@dataclass
class Report:
    """A whole report: the files it read, one :class:`Section` per grasp source, the
    loading warnings, the paired metric and the command that made it."""

    files: list[SourceFile]
    sections: list[Section]
    warnings: list[str]
    metric: str = "hold"
    command: str | None = None


def object_counts(records: Sequence[dict[str, Any]], metric: str = "hold") -> dict[str, dict[str, tuple[int, int]]]:
    """Per object and controller, ``(successes, trials)`` of ``metric`` over ``records``
    (every setting pooled; a crashed trial counts as a failure, as in the tables)."""
    out: dict[str, dict[str, list[int]]] = {}
    for r in records:
        cell = out.setdefault(str(r.get("object")), {}).setdefault(r["controller"], [0, 0])
        cell[0] += bool(r.get(metric)) and not r.get("error")
        cell[1] += 1
    return {o: {c: (k, n) for c, (k, n) in cs.items()} for o, cs in out.items()}


def _split_sources(loaded: Loaded) -> dict[str, list[dict[str, Any]]]:
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in loaded.records:
        groups.setdefault(r["grasp_source"], []).append(r)
    return groups


def build_report(paths: Sequence[str | Path], *, latest: bool = False, main: Sequence[str] | None = None,
                 ablation: Sequence[str] | None = None, settings: Sequence[str] | None = None,
                 reference: str | None = None, comparisons: Sequence[tuple[str, str]] | None = None,
                 metric: str = "hold", split_by_source: bool = False, figure_path: str | Path | None = None,
                 command: str | None = None, baseline: Sequence[str | Path] = ()) -> Report:
    """:func:`load` the files, then per grasp source :func:`tables`, :func:`pairs`
    (``comparisons``, default :func:`reference_pairs` of the tables' rows and
    ``reference``), with ``baseline`` record files (an earlier version's runs of the same
    controllers) :func:`version_pairs`, and, if ``figure_path`` is given, :func:`figure`
    (with several sources, ``<stem>_<source>.png`` each). Records of several grasp sources
    are a ``ValueError`` (naming the files) unless ``split_by_source``."""
    if metric not in PAIR_METRICS:
        raise ValueError(f"--pair-metric must be one of {', '.join(PAIR_METRICS)}, got {metric!r}")
    loaded = load(paths, latest=latest)
    old = _split_sources(load(baseline, latest=latest)) if baseline else {}
    groups = _split_sources(loaded)
    if len(groups) > 1 and not split_by_source:
        files = {s: sorted({loaded.origins[source_key(r)][0] for r in rs}) for s, rs in groups.items()}
        raise ValueError("the records mix grasp sources: " + "; ".join(
            f"{s} ({', '.join(f)})" for s, f in sorted(files.items()))
            + ". A table holds one source: give one source's files, or --split-by-source for one table each")
    sections = []
    order = [s for s in GRASP_SOURCES if s in groups] + sorted(s for s in groups if s not in GRASP_SOURCES)
    for source in order:
        rs = groups[source]
        try:
            t = tables(rs, main=main, ablation=ablation, settings=settings)
        except ValueError as exc:
            raise ValueError(f"grasp source {source}: {exc}" if len(groups) > 1 else str(exc)) from None
        sel = [r for r in rs if r["controller"] in t.controllers and r["setting"] in t.settings]
        comps = reference_pairs(t.controllers, reference) if comparisons is None else list(comparisons)
        for a, b in comps:
            for c in (a, b):
                if c not in t.controllers:
                    raise ValueError(f"pair {a}:{b}: {c!r} is not a row of the report ({', '.join(t.controllers)})")
        ps = pairs(sel, comps, metric=metric, settings=t.settings)
        fig = None
        if figure_path is not None:
            fp = Path(figure_path)
            if len(groups) > 1:
                fp = fp.with_name(f"{fp.stem}_{source}{fp.suffix or '.png'}")
            fig = str(figure(t, fp))
        versions = []
        if baseline:
            if source not in old:
                raise ValueError(f"the baseline records hold no trial of grasp source {source}")
            versions = version_pairs(sel, old[source], t.controllers, t.settings, metric=metric)
        sections.append(Section(tables=t, pairs=ps, figure=fig, objects=object_counts(sel, metric), versions=versions))
    return Report(files=loaded.files, sections=sections, warnings=loaded.warnings, metric=metric, command=command)


# ------------------------------------------------------------------ rendering
def _rate_cell(a: dict[str, Any] | None, name: str, bold: bool = False) -> str:
    if a is None:
        return "–"
    lo, hi = a[f"{name}_ci"]
    v = f"{a[name]:.1f}"
    return f"{'**' + v + '**' if bold else v} [{lo:.1f}, {hi:.1f}]"


def _estep_cell(a: dict[str, Any] | None, bold: bool = False) -> str:
    if a is None:
        return "–"
    lo, hi = a["EStep_ci"]
    v = f"{a['EStep']:.1f}"
    v = f"**{v}**" if bold else v
    return v if lo is None or hi is None else f"{v} ± {(hi - lo) / 2:.1f}"


_COLUMNS = (("GraspSR", "GraspSR ↑", True), ("GazeSR", "GazeSR ↑", True), ("EStep", "EStep ↓", False),
            ("HoldSR", "HoldSR ↑", True), ("StrictGraspSR", "Strict ↑", True))


def _row_name(c: str) -> str:
    return f"`{c}` ({PAPER_NAMES[c]})" if c in PAPER_NAMES else f"`{c}`"


def _table_md(t: Tables, rows: Sequence[str]) -> list[str]:
    head = ["Method"]
    for s in t.settings:
        head += [f"{s} n"] + [f"{s} {label}" for _, label, _ in _COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["--:"] * (len(head) - 1)) + "|"]
    best: dict[tuple[str, str], float] = {}
    if len(rows) > 1:  # the paper's bold: best point estimate per column
        for s in t.settings:
            for name, _, up in _COLUMNS:
                vals = [t.results[c][s][name] for c in rows if s in t.results[c]]
                if vals:
                    best[(s, name)] = max(vals) if up else min(vals)
    for c in rows:
        cells = [_row_name(c)]
        for s in t.settings:
            a = t.results[c].get(s)
            n = "0" if a is None else str(a["trials"])
            cells.append(n + (" ⚠" if (c, s) in t.flagged else ""))
            for name, _, _ in _COLUMNS:
                bold = a is not None and best.get((s, name)) == a[name]
                cells.append(_estep_cell(a, bold) if name == "EStep" else _rate_cell(a, name, bold))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _p(p: float) -> str:
    return f"{p:.3f}" if p >= 0.001 else f"{p:.1e}"


def _pairs_md(ps: Sequence[Pair], metric: str) -> list[str]:
    name = PAIR_METRICS[metric]
    lines = [f"| A | B | setting | episodes | both | only A | only B | neither | A {name} % | B {name} % | p |",
             "|---|---|---|--:|--:|--:|--:|--:|--:|--:|--:|"]
    for q in ps:
        rates = ("–", "–") if q.episodes == 0 else (f"{q.rate_a:.1f}", f"{q.rate_b:.1f}")
        setting = f"**{q.setting}**" if q.setting == "all" else q.setting
        extra = f" ({q.unmatched} unmatched)" if q.unmatched else ""
        lines.append(f"| `{q.a}` | `{q.b}` | {setting} | {q.episodes}{extra} | {q.both} | {q.only_a} | {q.only_b} | "
                     f"{q.neither} | {rates[0]} | {rates[1]} | {_p(q.p_value)} |")
    return lines


def _summary_md(sec: Section, metric: str) -> list[str]:
    """One row per controller: ``metric``'s rate [95 % Wilson] per setting and pooled,
    and its pooled pair (only A : only B episodes, sign test) with its reference."""
    t, name = sec.tables, PAIR_METRICS[metric]
    pooled = [q for q in sec.pairs if q.setting == "all"]
    refs = {q.a for q in pooled}
    pair_head = (f"vs `{next(iter(refs))}` (only it : only this row)" if len(refs) == 1
                 else "pair (only A : only B)")
    head = [f"{name} % [95 % Wilson]", *t.settings] + (["pooled"] if len(t.settings) > 1 else []) + [pair_head, "p"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["--:"] * (len(head) - 1)) + "|"]
    for c in t.controllers:
        cells = [_row_name(c)] + [_rate_cell(t.results[c].get(s), name) for s in t.settings]
        if len(t.settings) > 1:
            cells_s = [t.results[c][s] for s in t.settings if s in t.results[c]]
            n = sum(a["trials"] for a in cells_s)
            k = sum(round(a[name] * a["trials"] / 100) for a in cells_s)
            lo, hi = wilson_interval(k, n) if n else (math.nan, math.nan)
            cells.append(f"{100 * k / n:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]" if n else "–")
        q = next((q for q in pooled if q.b == c), None)
        if q is None:
            cells += ["", ""]
        else:
            who = "" if len(refs) == 1 else f"`{q.a}`: "
            cells += [f"{who}{q.only_a} : {q.only_b}", _p(q.p_value)]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _versions_md(sec: Section, metric: str) -> list[str]:
    """One row per controller with baseline trials: ``metric``'s rate per setting on the
    common episodes, this version / the baseline, and the pooled pair."""
    name, settings = PAIR_METRICS[metric], sec.tables.settings
    head = [f"{name} % (this / baseline)", *settings, "episodes", "only this : only baseline", "p"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["--:"] * (len(head) - 1)) + "|"]
    by = {(q.a, q.setting): q for q in sec.versions}
    for c in _ordered([q.a for q in sec.versions]):
        cells = [_row_name(c)]
        for s in settings:
            q = by[(c, s)]
            cells.append(f"{q.rate_a:.1f} / {q.rate_b:.1f}" if q.episodes else "–")
        q = by[(c, "all")]
        extra = f" ({q.unmatched} unmatched)" if q.unmatched else ""
        cells += [f"{q.episodes}{extra}", f"{q.only_a} : {q.only_b}", _p(q.p_value)]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _objects_md(sec: Section, metric: str) -> list[str]:
    """One row per object, hardest first (the first controller's rate, then the name):
    each controller's ``metric`` successes / trials and rate, the settings pooled."""
    t, name = sec.tables, PAIR_METRICS[metric]
    first = t.controllers[0]

    def rate(cell):
        return cell[0] / cell[1] if cell and cell[1] else math.inf

    rows = sorted(sec.objects, key=lambda o: (rate(sec.objects[o].get(first)), o))
    lines = [f"| {name}, settings pooled | " + " | ".join(_row_name(c) for c in t.controllers) + " |",
             "|---|" + "--:|" * len(t.controllers)]
    for o in rows:
        cells = []
        for c in t.controllers:
            k, n = sec.objects[o].get(c, (0, 0))
            cells.append(f"{k} / {n} ({100 * k / n:.0f} %)" if n else "–")
        lines.append(f"| {o} | " + " | ".join(cells) + " |")
    return lines


def table_markdown(report: Report, table: str) -> str:
    """One table of a one-source ``report`` as markdown: ``summary`` (the paired metric's
    rate per setting and pooled, and each row's pooled pair), ``main`` / ``ablation`` (the
    Tab. 1 / Tab. 2 layouts), ``pairs`` (every paired comparison), ``objects`` (the
    paired metric per object and controller) or ``versions`` (each row against its
    baseline records, :func:`version_pairs`)."""
    if table not in TABLES:
        raise ValueError(f"table must be one of {', '.join(TABLES)}, got {table!r}")
    if len(report.sections) != 1:
        raise ValueError("one table holds one grasp source; this report has several")
    sec = report.sections[0]
    if table == "ablation" and not sec.tables.ablation:
        raise ValueError("the report has no Tab. 2 rows (no ablation variant, or --ablation none)")
    if table == "versions" and not sec.versions:
        raise ValueError("the versions table needs --baseline: the records of an earlier run of the same controllers")
    lines = {"summary": lambda: _summary_md(sec, report.metric),
             "main": lambda: _table_md(sec.tables, sec.tables.main),
             "ablation": lambda: _table_md(sec.tables, sec.tables.ablation),
             "pairs": lambda: _pairs_md(sec.pairs, report.metric),
             "objects": lambda: _objects_md(sec, report.metric),
             "versions": lambda: _versions_md(sec, report.metric)}[table]()
    return "\n".join(lines)


def _counts_md(t: Tables) -> list[str]:
    lines = ["| controller | " + " | ".join(t.settings) + " | total |",
             "|---|" + "--:|" * (len(t.settings) + 1)]
    for c in t.controllers:
        cells, total = [], 0
        for s in t.settings:
            a = t.results[c].get(s)
            if a is None:
                cells.append("0 ⚠")
                continue
            total += a["trials"]
            lo, hi = a["seeds"]
            err = f", {a['errors']} crashed" if a["errors"] else ""
            cells.append(f"{a['trials']} (seeds {lo}..{hi}{err})" + (" ⚠" if (c, s) in t.flagged else ""))
        lines.append(f"| `{c}` | " + " | ".join(cells) + f" | {total} |")
    return lines


def _link(target: str, markdown_path: str | Path | None) -> str:
    if markdown_path is None:
        return target
    try:
        return os.path.relpath(Path(target).resolve(), Path(markdown_path).resolve().parent)
    except ValueError:
        return str(Path(target).resolve())


def markdown(report: Report, markdown_path: str | Path | None = None) -> str:
    """The report as a markdown page: per grasp source Tab. 1, Tab. 2 (when it has
    rows), the paired comparisons, the figure link (relative to ``markdown_path``, the
    page's own file, when given), the trial counts and the warnings; then the record
    files read."""
    metric = PAIR_METRICS[report.metric]
    total = sum(s.tables.trials for s in report.sections)
    out = ["# DOMM benchmark report", ""]
    if report.command:
        out += [f"Made by `{report.command}`.", ""]
    out += [f"{total} trials from {len(report.files)} record file(s); grasp source"
            + ("s: " if len(report.sections) > 1 else ": ")
            + ", ".join(f"**{s.tables.grasp_source}** ({GRASP_SOURCES.get(s.tables.grasp_source, '?')})"
                        for s in report.sections) + ".", ""]
    legend = [
        "Rates: % of trials [95 % Wilson score interval]. GraspSR, GazeSR and Strict (GraspSR at 3 cm) are taken "
        "at the first close command; HoldSR: lifted >= 5 cm and still between both fingers 1 s later. EStep: mean "
        "control steps to the first close, a trial without a successful grasp counted as the episode limit "
        "(± half-width of the 95 % normal-approximation interval). n: trials per cell; ⚠: fewer trials than the "
        "table's largest cell (see the warnings). Bold: best point estimate per column, as in the paper; "
        "overlapping intervals do not rank.",
    ]
    for sec in report.sections:
        t = sec.tables
        src = f"grasp source: {t.grasp_source}"
        heading = "## " + (f"Grasp source: {t.grasp_source}" if len(report.sections) > 1 else "Results")
        out += [heading, ""]
        groups = ", ".join(f"{s} ({SETTING_TITLES[s]})" if s in SETTING_TITLES else s for s in t.settings)
        out += [f"Settings: {groups}. {t.trials} trials.", ""]
        out += [f"### Tab. 1 layout: main results ({src})", "", *_table_md(t, t.main), ""]
        if t.ablation:
            out += [f"### Tab. 2 layout: ablations ({src})", "", *_table_md(t, t.ablation), ""]
        out += legend + [""]
        out += [f"### Paired comparisons on the same seeds ({metric}, {src})", ""]
        if sec.pairs:
            out += [f"On the episodes both controllers ran (same setting, seed and scenario version): `both` / "
                    f"`neither` succeed, `only A`: A succeeds ({metric}) where B fails, `only B` the reverse. "
                    "p: exact two-sided sign test (exact McNemar) on the only-A / only-B episodes; **all**: "
                    "the settings pooled.", "", *_pairs_md(sec.pairs, report.metric), ""]
        else:
            out += ["One controller only: nothing to pair.", ""]
        out += [f"### Figure ({src})", ""]
        if sec.figure:
            link = _link(sec.figure, markdown_path)
            out += [f"![HoldSR and GraspSR per setting and controller, {src}]({link})", "", f"File: `{link}`", ""]
        else:
            out += ["No figure written.", ""]
        out += [f"### {metric} per object ({src})", "", *_objects_md(sec, report.metric), ""]
        out += [f"### Trial counts ({src})", "", *_counts_md(t), ""]
        out += [f"### Warnings ({src})", ""]
        out += [f"- {w}" for w in t.warnings] or ["- none: every cell has the same trials"]
        out += [""]
    out += ["## Record files", "", "| file | records | used |", "|---|--:|--:|"]
    out += [f"| `{f.path}` | {f.records} | {f.used} |" for f in report.files]
    out += [""]
    if report.warnings:
        out += ["Reading them:", "", *[f"- {w}" for w in report.warnings], ""]
    return "\n".join(out)


def report_dict(report: Report) -> dict[str, Any]:
    """The report's numbers as JSON-ready data: the files, and per grasp source the
    rows, settings, :func:`~dynamoma.sim.runner.aggregate` results, flagged cells,
    warnings, pairs and figure path (non-finite numbers become ``None``)."""
    sections = []
    for sec in report.sections:
        t = sec.tables
        sections.append({
            "grasp_source": t.grasp_source,
            "settings": t.settings,
            "main": t.main,
            "ablation": t.ablation,
            "trials": t.trials,
            "results": t.results,
            "flagged": sorted([c, s] for c, s in t.flagged),
            "warnings": t.warnings,
            "pairs": [asdict(p) for p in sec.pairs],
            "objects": {o: {c: {"successes": k, "trials": n} for c, (k, n) in cs.items()}
                        for o, cs in sorted(sec.objects.items())},
            "figure": sec.figure,
            **({"versions": [asdict(p) for p in sec.versions]} if sec.versions else {}),
        })
    return to_json({
        "schema": RECORD_SCHEMA,
        "command": report.command,
        "pair_metric": report.metric,
        "files": [asdict(f) for f in report.files],
        "warnings": report.warnings,
        "sections": sections,
    })
