"""Composed strategies in the clutter report (names, tables, pairs, the one-line errors) and the
variants side by side: view 3 by registration vs the paper's nearest candidate, view 2 with
visibility vs the map alone; the wording of what view 3 did. Synthetic round records only."""

from __future__ import annotations

import re

import numpy as np
import pytest

from vpenv.clutter import ClutterConfig
from vpenv.clutter.steps import DEFAULT_STEPS
from vpenv.experiments import clutter_findings as cf
from vpenv.experiments import clutter_report as cr

OURS3, PAPER3 = "1-3", "first+alignment-nearest"
OURS2, PAPER2 = "1-2", "first+smart-map"


def _view(number, reached=True, chosen=False, **extra):
    return {"view": number, "reachable": reached, "chosen": chosen, "camera": [0.0, 0.0, 0.4], **extra}


def _views(strategy, i):
    """The view records of attempt ``i`` of ``strategy``: a cycle of what each view can do."""
    first = _view(1, chosen=True, score=3.0)
    if strategy == OURS3:  # registration applied, applied, rejected, kept (moved grasp not plannable)
        outcome = ("applied", "applied", "rejected", "kept")[i % 4]
        size = {"applied": (0.002 + 0.002 * (i % 2), 1.0 + i % 2)}.get(outcome, (0.04, 7.0))
        reg = {"outcome": outcome, "translation": size[0], "rotation_deg": size[1]}
        return [first, _view(3, chosen=outcome == "applied", score=3.0, registration=reg)]
    if strategy == PAPER3:  # a candidate taken, none close, a candidate, view 3 not reached
        return [first, _view(3, reached=i % 4 != 3, chosen=i % 4 in (0, 2), score=None)]
    if strategy == OURS2:  # cameras at or above 0.2 m, visible fractions 1, 0.5, ...
        return [first, _view(2, chosen=True, score=2.0, camera=[0, 0, 0.25], visibility={"visible": 1.0 / (1 + i % 2)})]
    if strategy == PAPER2:  # every other camera low, no visibility record
        return [first, _view(2, chosen=True, score=2.0, camera=[0, 0, 0.1 if i % 2 else 0.3])]
    return [first]


def _round(strategy, rnd, outcomes):
    attempts = []
    for i, o in enumerate(outcomes):
        views = _views(strategy, i)
        fallback = [v["view"] for v in views[1:] if not v["chosen"]]
        attempts.append(
            {
                "strategy": strategy,
                "round": rnd,
                "index": i,
                "executed": True,
                "success": o == "ok",
                "failure": None if o == "ok" else o,
                "other": None,
                "fallback": fallback,
                "views": views,
            }
        )
    return {
        "strategy": strategy,
        "round": rnd,
        "poured": len(outcomes),
        "grasped": [f"o{i}" for i, o in enumerate(outcomes) if o == "ok"],
        "stop": "cleared",
        "attempts": attempts,
    }


def _run(strategies, rounds=4, seed=0):
    rng = np.random.default_rng(seed)
    records = [
        _round(s, r, [("ok", "fk", "grasp")[int(k)] for k in rng.integers(0, 3, size=8)])
        for r in range(rounds)
        for s in strategies
    ]
    results = cr.summarise(records, ClutterConfig(num_objects=3, pool_size=6), strategies=strategies)
    return records, results


# -------------------------------------------------------------------------------- names
def test_composed_strategies_are_their_own_names():
    names = ["1-2-3", "first + smart-map+alignment-nearest", "first,head-on", "fixed"]
    assert cr.resolve_strategies("paper", names) == {
        "1-2-3": "1-2-3",
        "first+smart-map+alignment-nearest": "first+smart-map+alignment-nearest",
        "first+head-on": "first+head-on",
        "fixed": "fixed",  # the fixed side view alone
    }
    assert cr.runner_strategies("paper") == ["1-2-3", "1-2", "1-3", "1"]
    assert cr.resolve_strategies("vgn-pile", ["smart", "fixed+smart-map"]) == {
        "smart": "1-2",
        "fixed+smart-map": "fixed+smart-map",
    }


@pytest.mark.parametrize(
    "names, needle",
    [
        (["1", "first+bogus"], "unknown strategy 'first+bogus' for protocol paper"),
        (["smart+first"], "a first view first"),
        (["first+first"], "unknown strategy 'first+first'"),
        (["1-3", "first+alignment"], "strategies 1-3 and first+alignment play the same steps (first+alignment)"),
        (["1", "1"], "play the same steps"),
        ([], "needs at least one strategy"),
    ],
)
def test_bad_strategies_are_one_line_errors(names, needle):
    with pytest.raises(ValueError) as err:
        cr.resolve_strategies("paper", names)
    message = str(err.value)
    assert needle in message and "\n" not in message
    if "unknown" in needle:
        assert f"steps: {', '.join(DEFAULT_STEPS)}" in message


def test_composed_strategies_fill_the_tables_and_pairs(tmp_path):
    names = [OURS3, PAPER3, OURS2, PAPER2]
    records, results = _run(names)
    assert list(results["strategies"]) == names
    assert results["config"]["strategy_names"] == {n: n for n in names}
    assert results["strategies"][PAPER3]["attempts"] == 32
    table2 = cr.table2_markdown(results)
    assert f"| {PAPER3} | 4 | 32 |" in table2 and table2.count("| - | - | - |") == 2  # no paper numbers
    assert "| 154 | 26 | 0.83 |" in table2  # 1-3 keeps the paper's
    paired = cr.paired_differences(records, results)
    assert ("success", OURS3, PAPER3) in paired and ("grasp", OURS2, PAPER2) in paired
    assert cr.paired_verdict("success", OURS3, PAPER3, paired[("success", OURS3, PAPER3)]) is None
    # the records come back under their names, and without names the report finds them
    out = cr.write_outputs(records, ClutterConfig(num_objects=3, pool_size=6), tmp_path, strategies=names)
    assert list(out["strategies"]) == names and (tmp_path / "success_rate.png").is_file()
    again = cr.summarise(cr.load_records(tmp_path), ClutterConfig(num_objects=3, pool_size=6))
    assert list(again["strategies"]) == [OURS2, OURS3, PAPER3, PAPER2]  # the paper's order, then the others
    assert cr.deterministic_view(again["strategies"][PAPER2]) == cr.deterministic_view(out["strategies"][PAPER2])


# -------------------------------------------------------------------------------- variants
def test_view3_outcomes_count_what_the_views_did():
    records, _ = _run([OURS3, PAPER3], rounds=1)
    ours = cr.view3_outcomes(records[0]["attempts"])
    assert ours["reached"] == 8 and ours["outcomes"] == {"applied": 4, "rejected": 2, "kept": 2}
    assert ours["translation_mm"] == pytest.approx(3.0) and ours["rotation_deg"] == pytest.approx(1.5)
    paper = cr.view3_outcomes(records[1]["attempts"])
    assert paper["reached"] == 6 and paper["outcomes"] == {"replaced": 4, "none": 2}
    assert paper["translation_mm"] is None


def test_view2_outcomes_count_low_cameras_and_visibility():
    records, _ = _run([OURS2, PAPER2], rounds=1)
    ours = cr.view2_outcomes(records[0]["attempts"])
    assert (ours["reached"], ours["low"], ours["visible"]) == (8, 0, 8)
    assert ours["visible_fraction"] == pytest.approx(0.75)
    paper = cr.view2_outcomes(records[1]["attempts"])
    assert (paper["reached"], paper["low"], paper["visible_fraction"]) == (8, 4, None)


def test_variant_tables_need_both_strategies(tmp_path):
    records, results = _run([OURS3, PAPER3, OURS2, PAPER2])
    view3 = cr.view3_variants_markdown(records, results)
    assert f"| {OURS3} | registration | 4 | 32 |" in view3
    assert "| 32 | 16/32 (50%) | 8/32 (25%) | 8/32 (25%) | - | - | 3.0 | 1.5 |" in view3
    assert f"| {PAPER3} | nearest candidate (paper) |" in view3 and "| - | - | - | 16/24 (67%) | 8/24 (33%) |" in view3
    assert f"| {OURS3} minus {PAPER3} | success rate | 4 |" in view3
    assert f"| {OURS3} minus {PAPER3} | grasp failures per attempt | 4 |" in view3
    view2 = cr.view2_variants_markdown(records, results)
    assert f"| {OURS2} | map and visibility | 4 | 32 |" in view2 and "| 32 | 0/32 (0%) | 0.75 |" in view2
    assert f"| {PAPER2} | map alone (paper) |" in view2 and "| 32 | 16/32 (50%) | - |" in view2
    assert f"| {OURS2} minus {PAPER2} | success rate | 4 |" in view2
    # a step list that spells the same strategy is matched by its steps
    records, results = _run(["first+alignment", PAPER3])
    assert cr.variant_pairs(results, cr.VIEW3_VARIANTS) == [("first+alignment", PAPER3)]
    # one of a pair only: no table
    for names in ([OURS3, PAPER2], [PAPER3, OURS2], ["1-2-3", "1"]):
        records, results = _run(names)
        assert cr.view3_variants_markdown(records, results) is None
        assert cr.view2_variants_markdown(records, results) is None


def _report(tmp_path, names):
    records, _ = _run(names)
    d = tmp_path / "_".join(n.replace("+", "p") for n in names)
    cr.write_outputs(records, ClutterConfig(num_objects=3, pool_size=6), d, strategies=names, plots=False)
    return cf.write_report(d / "report.md", [d]).read_text()


def test_report_sets_the_variants_side_by_side_only_when_it_has_both(tmp_path):
    report = _report(tmp_path, ["1-2-3", "first+smart-map+alignment-nearest", OURS2, PAPER2])
    assert "### View 3: registration vs the paper's nearest candidate" in report
    assert "| 1-2-3 minus first+smart-map+alignment-nearest | success rate | 4 |" in report
    assert "### View 2: visibility vs the map alone" in report and "Visibility goes beyond the paper" in report
    assert report.index("### Paired differences") < report.index("### View 3") < report.index("## What reproduces")
    report = _report(tmp_path, [OURS3, PAPER2])
    assert "### View 3:" not in report and "### View 2:" not in report
    assert f"| {PAPER2} | 4 | 32 |" in report  # the composed strategy is still tabled


def test_findings_say_what_view_3_did():
    records, results = _run([OURS3, PAPER3, "1"])
    items = [v["evidence"] for v in cf.findings(results, cr.paired_differences(records, results))]
    words = {v["finding"].split(":")[0]: v["finding"] for v in cf.findings(results)}
    assert "registered the grasp (moved it by the correction of its cloud, the score kept)" in words[OURS3]
    assert "closest candidate" not in words[OURS3]
    assert "replaced the grasp by its closest candidate" in words[PAPER3]
    # half the attempts moved by the registration / a candidate taken, the other half kept
    assert sum(bool(re.fullmatch(r"registered \d+/16 = [.\d]+, kept \d+/16 = [.\d]+", e)) for e in items) == 1, items
    assert sum(bool(re.fullmatch(r"replaced \d+/16 = [.\d]+, kept \d+/16 = [.\d]+", e)) for e in items) == 1, items


def test_composed_names_are_slanted_under_the_bars():
    from matplotlib.figure import Figure

    from vpenv.experiments.clutter_plots import _strategy_ticks

    for names, angle in ((["1-2-3", "1"], 0.0), (["1", "first+smart-map+alignment-nearest"], 30.0)):
        ax = Figure().subplots()
        _strategy_ticks(ax, np.arange(len(names)), names)
        labels = ax.get_xticklabels()
        assert [t.get_text() for t in labels] == names and {t.get_rotation() for t in labels} == {angle}
