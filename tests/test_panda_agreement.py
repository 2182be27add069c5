"""Mesh labels against the Panda's physical outcome (vpenv.experiments.label_agreement).

The fast tests run a few candidates of a four-box set; ``-m slow`` runs more and checks that the
worker count does not change the result."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vpenv.experiments.label_agreement import (
    MESH_REASONS,
    PLANNING_CAUSES,
    AgreementParams,
    mesh_reasons,
    run_label_agreement,
    summarise_category,
)
from vpenv.grasp.ground_truth import LabelDetails

SMALL = AgreementParams(candidates=6, objects=1, split="all")


def _without_seconds(value):
    if isinstance(value, dict):
        return {k: _without_seconds(v) for k, v in value.items() if k != "seconds"}
    if isinstance(value, list):
        return [_without_seconds(v) for v in value]
    return value


def _check_counts(row: dict, requested: int) -> None:
    assert row["requested"] == requested
    cells = row["true_held"] + row["true_dropped"] + row["false_held"] + row["false_dropped"]
    assert cells == row["n"] == row["executed"] <= requested
    assert row["tried"] == row["executed"] + sum(row["unreachable"].values())
    assert set(row["unreachable"]) == set(PLANNING_CAUSES)
    assert sum(row["unreachable_grasp_reasons"].values()) == row["unreachable"]["unreachable_grasp"]
    assert sum(row["failures"].values()) == row["true_dropped"] + row["false_dropped"]
    negatives = sum(v["held"] + v["failed"] for v in row["mesh_false_by_reason"].values())
    assert negatives == row["false_held"] + row["false_dropped"]
    assert set(row["mesh_false_by_reason"]) <= set(MESH_REASONS[1:])
    assert sum(o["tried"] for o in row["per_object"]) == row["tried"]
    assert sum(o["executed"] for o in row["per_object"]) == row["executed"]
    if row["executed"]:
        assert 0.0 <= row["agreement"] <= 1.0
        lo, hi = row["agreement_ci95"]
        assert 0.0 <= lo <= row["agreement"] <= hi <= 1.0
        assert row["agreement"] == pytest.approx((row["true_held"] + row["false_dropped"]) / row["n"])
        assert row["agreement_by_label_variant"]["friction_deg"]["20"] == row["agreement"]
        assert row["agreement_by_label_variant"]["min_viable"]["6"] == row["agreement"]
    for key in ("true_held_fraction", "false_failed_fraction"):
        assert math.isnan(row[key]) or 0.0 <= row[key] <= 1.0


@pytest.fixture(scope="module")
def small_report():
    return run_label_agreement(["boxes?n=4"], SMALL, seed=0)


def test_small_run_counts_add_up(small_report):
    (row,) = small_report["categories"]
    _check_counts(row, 6)
    assert row["executed"] == 6  # a box of the set offers enough plannable candidates
    assert row["category"] == "boxes?n=4" and row["per_object"][0]["object"].startswith("box_")
    assert set(row["agreement_by_label_variant"]["friction_deg"]) == {"10", "20", "30", "40"}
    assert set(row["agreement_by_label_variant"]["min_viable"]) == {"1", "3", "6"}
    assert small_report["params"]["candidates"] == 6 and small_report["seed"] == 0


def test_same_seed_same_result(small_report):
    again = run_label_agreement(["boxes?n=4"], SMALL, seed=0)
    assert _without_seconds(again) == _without_seconds(small_report)


def test_each_category_once_and_an_empty_set_is_an_error():
    with pytest.raises(ValueError, match="no categories"):
        run_label_agreement([], SMALL)
    with pytest.raises(ValueError, match="no objects"):
        run_label_agreement(["boxes?n=4"], AgreementParams(candidates=2, objects=1, split="test"))


def test_bad_params_raise():
    with pytest.raises(ValueError, match="candidates"):
        AgreementParams(candidates=0)
    with pytest.raises(ValueError, match="view_distance"):
        AgreementParams(view_distance=float("nan"))
    with pytest.raises(ValueError, match="split"):
        AgreementParams(split="val")
    with pytest.raises(ValueError, match="friction"):
        AgreementParams(friction_sweep_deg=(90.0,))
    with pytest.raises(ValueError, match="min_viable"):
        AgreementParams(min_viable_sweep=(0,))


def test_mesh_reasons_take_the_first_failing_test():
    n = 8
    details = LabelDetails(
        collision=np.array([0, 0, 0, 1, 0, 0, 0, 0], bool),
        buried=np.array([0, 0, 1, 1, 0, 0, 0, 0], bool),
        table=np.array([0, 1, 1, 0, 0, 0, 0, 0], bool),
        closing_points=np.array([50, 50, 50, 50, 0, 50, 50, 50]),
        width=np.array([0.05, 0.05, 0.05, 0.05, np.nan, 0.09, 0.05, 0.05]),
        viable_left=np.full(n, 10),
        viable_right=np.array([10, 10, 10, 10, 10, 10, 2, 0]),
        label=np.array([1, 0, 0, 0, 0, 0, 0, 0], bool),
    )
    expected = ["true", "table", "table", "buried", "empty", "too_wide", "few_viable", "no_viable_side"]
    assert mesh_reasons(details, 0.08) == expected


def _record(label, cause, success=False, reason=None, mesh_reason=None, swept=None):
    executed = cause not in PLANNING_CAUSES
    return {
        "label": label,
        "mesh_reason": mesh_reason or ("true" if label else "no_viable_side"),
        "variant_labels": swept if swept is not None else {"friction_deg=40": True},
        "cause": cause,
        "reason": reason,
        "executed": executed,
        "success": success,
        "lift": 0.0,
        "finger_contacts": 0,
    }


def test_summary_counts_only_executed_candidates():
    records = [
        _record(True, "ok", success=True),
        _record(True, "not_lifted"),
        _record(False, "ok", success=True, mesh_reason="collision"),
        _record(False, "not_lifted"),
        _record(False, "unreachable_grasp", reason="table_collision"),
        _record(True, "approach_collision"),
    ]
    result = {"object": "x", "views": 2, "candidates": 9, "positives": 3, "records": records, "seconds": 1.0}
    row = summarise_category("set", [result], requested=4)
    _check_counts(row, 4)
    assert (row["true_held"], row["true_dropped"], row["false_held"], row["false_dropped"]) == (1, 1, 1, 1)
    assert row["agreement"] == pytest.approx(0.5)
    assert row["true_held_fraction"] == pytest.approx(0.5) and row["false_failed_fraction"] == pytest.approx(0.5)
    assert row["unreachable"] == {
        "unreachable_grasp": 1,
        "unreachable_pregrasp": 0,
        "path_collision": 0,
        "approach_collision": 1,
    }
    assert row["unreachable_grasp_reasons"] == {"table_collision": 1}
    assert row["mesh_false_by_reason"] == {
        "collision": {"held": 1, "failed": 0},
        "no_viable_side": {"held": 0, "failed": 1},
    }
    # all labelled true with a 40 deg cone: 2 of the 4 executed held
    assert row["agreement_by_label_variant"]["friction_deg"]["40"] == pytest.approx(0.5)
    empty = summarise_category("set", [], requested=4)
    assert empty["executed"] == 0 and math.isnan(empty["agreement"])


def test_command_runs_the_panda_and_writes_json(tmp_path, capsys):
    from vpenv.cli import main

    out = tmp_path / "panda.json"
    args = ["physics-check", "--robot", "panda", "--object-set", "boxes?n=4", "--split", "all", "--objects", "1"]
    code = main([*args, "--candidates", "4", "--seed", "0", "--json", str(out)])
    assert code == 0
    report = json.loads(out.read_text())
    assert report["robot"] == "panda" and "--robot panda" in report["command"]
    (row,) = report["categories"]
    _check_counts(row, 4)
    printed = capsys.readouterr().out
    assert "agreement" in printed and "boxes?n=4" in printed and "floating-gripper" in printed


@pytest.mark.parametrize(
    "extra", [["--candidates", "5"], ["--workers", "2"], ["--compare-floating"]], ids=["candidates", "workers", "cmp"]
)
def test_panda_options_need_robot_panda(extra):
    from vpenv.cli import main

    with pytest.raises(SystemExit, match="--robot panda"):
        main(["physics-check", "--object-set", "boxes?n=4", "--split", "all", "--objects", "1", *extra])


def test_command_rejects_bad_panda_counts():
    from vpenv.cli import main

    base = ["physics-check", "--robot", "panda", "--object-set", "boxes?n=4", "--split", "all", "--objects", "1"]
    with pytest.raises(SystemExit, match="candidates"):
        main([*base, "--candidates", "0"])
    with pytest.raises(SystemExit, match="workers"):
        main([*base, "--workers", "0"])
    with pytest.raises(SystemExit, match="no objects"):
        main(["physics-check", "--robot", "panda", "--object-set", "boxes?n=4", "--split", "test"])


@pytest.mark.slow
def test_worker_count_does_not_change_the_result():
    params = AgreementParams(candidates=20, objects=2)
    here = run_label_agreement(["boxes", "cylinders"], params, seed=3, workers=1)
    pool = run_label_agreement(["boxes", "cylinders"], params, seed=3, workers=2)
    assert _without_seconds(here) == _without_seconds(pool)
    for row in here["categories"]:
        _check_counts(row, 20)


@pytest.mark.slow
def test_mesh_positives_mostly_hold_on_cylinders():
    (row,) = run_label_agreement(["cylinders"], AgreementParams(candidates=60), seed=0, workers=2)["categories"]
    _check_counts(row, 60)
    assert row["executed"] == 60
    assert row["true_held"] + row["true_dropped"] >= 20
    assert row["true_held_fraction"] >= 0.9
