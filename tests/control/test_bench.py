"""``dynamoma bench-qp``: the table's fields, and the pink / mink peers when installed."""

import math

import numpy as np
import pytest

from dynamoma.control.bench import format_table, run_benchmark

FIELDS = ("variables", "median_step_us", "ratio_to_ours", "mean_tracking_error_mm", "max_tracking_error_mm",
          "max_lateral_base_velocity_mps", "failures")


def _check_rows(res, names):
    for name in names:
        r = res["results"][name]
        for key in FIELDS:
            assert key in r, (name, key)
            assert math.isfinite(r[key]), (name, key, r[key])
        assert r["failures"] == 0, name
        assert len(r["median_step_us_per_repeat"]) == res["repeats"]
    ours = res["results"]["ours"]
    assert ours["variables"] == 8 and ours["ratio_to_ours"] == 1.0
    assert ours["max_lateral_base_velocity_mps"] == 0.0


def test_bench_runs_and_reports_every_field():
    res = run_benchmark(steps=12, seed=0, repeats=2)
    _check_rows(res, ["ours", "ours_proxqp", "ours_osqp", "ours_feedforward"])
    table = format_table(res)
    for name in res["results"]:
        assert name in table
    if "placo" in res["results"]:
        assert res["results"]["placo"]["ratio_to_placo"] == 1.0


def test_bench_peers_step_the_same_target_with_finite_commands():
    pytest.importorskip("pink")
    pytest.importorskip("mink")
    from dynamoma.kinematics.robot import RobotModel
    from dynamoma.sim.qp_peers import make_peers, peers_available

    assert peers_available() is None
    made = []

    def peers():
        made[:] = make_peers(RobotModel.shipped)
        return made

    res = run_benchmark(steps=12, seed=0, repeats=1, peers=peers)
    names = ["pink", "mink", "pink_noslip", "mink_noslip"]
    _check_rows(res, names)
    for p in made:
        assert np.isfinite(p.velocity).all() and p.velocity.any(), p.name
        assert p.variables == 9, p.name
    for name in ("pink_noslip", "mink_noslip"):
        assert res["results"][name]["max_lateral_base_velocity_mps"] < 1e-9
    # Every peer tracks the target from the same start (the first steps' error is the lag).
    for name in names:
        assert res["results"][name]["max_tracking_error_incl_start_mm"] < 20.0, name
    assert "pink_noslip" in format_table(res) and "--peers" in res["command"]


def test_bench_qp_peers_without_the_extra_says_how_to_install(monkeypatch, capsys):
    from dynamoma import cli
    from dynamoma.sim import qp_peers

    real = qp_peers.peers_available
    monkeypatch.setattr(qp_peers, "peers_available", lambda: "missing pin-pink; install with: " + qp_peers.PEERS_INSTALL)
    assert cli.main(["bench-qp", "--peers", "--steps", "10"]) == 2
    err = capsys.readouterr().err
    assert "pip install -e '.[peers]'" in err
    monkeypatch.setattr(qp_peers, "peers_available", real)
    # A missing import names the package and the extra.
    import builtins

    orig_import = builtins.__import__

    def no_mink(name, *a, **k):
        if name == "mink":
            raise ImportError("No module named 'mink'")
        return orig_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_mink)
    msg = qp_peers.peers_available()
    assert msg is not None and "mink" in msg and "[peers]" in msg
