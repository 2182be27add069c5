"""Composed strategies played for real: a tiny experiment of 1-3 / 1-2 beside the paper's views 3
and 2 (records, resume, report), ``vpenv experiment clutter --strategies`` with a composed
strategy (its name in the tables, the run resumed), and bad strategy names as one-line errors."""

from __future__ import annotations

import pytest
from _clutter_helpers import TINY

from vpenv.clutter import ClutterConfig
from vpenv.clutter.steps import strategy_steps
from vpenv.experiments import clutter_findings as cf
from vpenv.experiments import clutter_report as cr
from vpenv.experiments.clutter import RECORDS_FILE, run_clutter

NAMES = ["1-3", "first+alignment-nearest", "1-2", "first+smart-map"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """One round of each of :data:`NAMES` on the tiny experiment, its outputs and report."""
    out = tmp_path_factory.mktemp("composed")
    config = ClutterConfig(**TINY, max_attempts=2)
    runners = cr.runner_strategies("paper", NAMES)
    records = run_clutter(config, runners, rounds=1, progress=False, records=out / RECORDS_FILE)
    results = cr.write_outputs(records, config, out, strategies=NAMES, plots=False)
    cf.write_report(out / "report.md", [out])
    return out, config, records, results


def test_composed_strategies_run_under_their_names(tiny):
    out, _, records, results = tiny
    assert [r["strategy"] for r in records] == NAMES and list(results["strategies"]) == NAMES
    for r in records:
        for a in r["attempts"]:
            assert a["strategy"] == r["strategy"]
            if a["views"][0]["chosen"]:  # a target: every step has its record, in the strategy's order
                assert tuple(v["step"] for v in a["views"]) == strategy_steps(r["strategy"])
            if a["view3"] is not None:  # what view 3 did, in the words of its kind
                allowed = {"registered", "kept"} if r["strategy"] == "1-3" else {"replaced", "kept"}
                assert a["view3"] in allowed, (r["strategy"], a["view3"])
                assert (a["view3"] == "registered") == cr.registered(a)
            for v in a["views"]:
                if v["view"] == 3 and v["reachable"]:
                    assert (v["registration"] is not None) == (r["strategy"] == "1-3")
                if v["view"] == 2 and v["reachable"]:
                    assert (v["visibility"] is not None) == (r["strategy"] == "1-2")


def test_composed_strategies_resume_from_the_records(tiny):
    out, config, records, _ = tiny
    stats: dict = {}
    again = run_clutter(
        config, cr.runner_strategies("paper", NAMES), rounds=1, progress=False, records=out / RECORDS_FILE, stats=stats
    )
    assert stats == {"resumed": 4, "played": 0}
    assert cr.deterministic_view(again) == cr.deterministic_view(records)


def test_tiny_report_sets_the_variants_side_by_side(tiny):
    out, *_ = tiny
    report = (out / "report.md").read_text()
    assert "| first+alignment-nearest | 1 |" in report  # Table II, under its own name
    assert "### View 3: registration vs the paper's nearest candidate" in report
    assert (
        "| 1-3 | registration | 1 |" in report
        and "| first+alignment-nearest | nearest candidate (paper) | 1 |" in report
    )
    assert "### View 2: visibility vs the map alone" in report and "Visibility goes beyond the paper" in report
    assert "| first+smart-map | map alone (paper) | 1 |" in report


# ------------------------------------------------------------------------------ the CLI
def _clutter(*args: str) -> int:
    from vpenv.cli import main

    return main(["experiment", "clutter", "--no-progress", *args])


ARGS = ["--objects", "2", "--pool", "4", "--rounds", "1", "--error", "none", "--workers", "1"]


def test_cli_runs_and_resumes_a_composed_strategy(tmp_path, capsys):
    args = [*ARGS, "--strategies", "1, first + alignment-nearest", "--out", str(tmp_path)]
    assert _clutter(*args) == 0
    res = cr.load_results(tmp_path)
    assert list(res["strategies"]) == ["1", "first+alignment-nearest"]
    assert "--strategies 1,first+alignment-nearest " in res["run"]["command"]
    assert "| first+alignment-nearest | 1 |" in capsys.readouterr().out
    report = (tmp_path / "report.md").read_text()
    assert "### View 3:" not in report and "### View 2:" not in report  # 1-3 was not run
    assert _clutter(*args) == 0
    assert "resuming: 2 finished round(s)" in capsys.readouterr().err
    assert cr.load_results(tmp_path)["run"]["resumed_rounds"] == 2


@pytest.mark.parametrize(
    "strategies, needle",
    [
        ("1,first+bogus", "unknown strategy 'first+bogus' for protocol paper"),
        ("alignment", "a first view first"),
        ("1-3,first+alignment", "play the same steps"),
    ],
)
def test_cli_bad_strategies_are_one_line_errors(tmp_path, capsys, strategies, needle):
    assert _clutter(*ARGS, "--strategies", strategies, "--out", str(tmp_path / "run")) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err and "error:" in err and needle in err, err
    if "unknown" in needle:
        assert "steps: first, random, fixed, smart, smart-map, alignment, alignment-nearest, head-on" in err
    assert not (tmp_path / "run").exists()
