"""What reproduces: the paper's claims judged from the paired round bootstrap, the paired table,
the attempts bar, and the report written from saved records."""

from __future__ import annotations

import numpy as np
import pytest

from vpenv.clutter import ClutterConfig
from vpenv.experiments import clutter_findings as cf
from vpenv.experiments import clutter_report as cr
from vpenv.experiments.paired import Verdict

RUNNER = {"1-2-3": "1-2-3", "1-2": "1-2", "1-3": "1-3", "1": "1"}


def _round(strategy, rnd, outcomes):
    """A round record whose attempts have the given outcomes ("ok", "fk", "grasp", "other")."""
    attempts = [
        {
            "strategy": strategy,
            "round": rnd,
            "index": i,
            "executed": True,
            "success": o == "ok",
            "failure": None if o == "ok" else o,
            "other": "slip" if o == "other" else None,
            "fallback": [],
            "views": [],
        }
        for i, o in enumerate(outcomes)
    ]
    grasped = [f"o{i}" for i, o in enumerate(outcomes) if o == "ok"]
    return {
        "strategy": strategy,
        "round": rnd,
        "poured": len(outcomes),
        "grasped": grasped,
        "stop": "cleared",
        "attempts": attempts,
    }


def _run(success, fk, rounds=10, per=10, seed=0, error="medium"):
    """Records and results: per strategy, each round's success rate drawn about ``success[name]``
    and the failures split so that ``fk[name]`` of the attempts are fk failures on average."""
    rng = np.random.default_rng(seed)
    records = []
    for r in range(rounds):
        for name in success:
            n_ok = int(rng.binomial(per, success[name]))
            n_fk = min(per - n_ok, int(rng.binomial(per, fk[name])))
            records.append(_round(name, r, ["ok"] * n_ok + ["fk"] * n_fk + ["grasp"] * (per - n_ok - n_fk)))
    results = cr.summarise(records, ClutterConfig(num_objects=3, pool_size=6, error=error))
    return records, results


PAPERLIKE = ({"1-2-3": 0.9, "1-2": 0.6, "1-3": 0.7, "1": 0.3}, {"1-2-3": 0.02, "1-2": 0.3, "1-3": 0.02, "1": 0.4})


def _claims(records, results):
    items = cf.findings(results, cr.paired_differences(records, results))
    return {v["finding"]: v for v in items}


def test_claims_reproduce_when_the_intervals_say_so():
    claims = _claims(*_run(*PAPERLIKE))
    judged = [v for v in claims.values() if v["verdict"] is not None]
    assert len(judged) == len(cf.PAPER_CLAIMS)
    assert all(v["verdict"] is Verdict.REPRODUCES for v in judged), [v["evidence"] for v in judged]
    best = claims["success rate of 1-2-3 the highest"]["evidence"]
    assert "1-2-3 minus 1-3:" in best and "over 10 rounds" in best and "paper +3.9" in best


def test_claims_opposite_and_not_resolved():
    success, fk = PAPERLIKE
    reverse = {"1-2-3": 0.4, "1-2": 0.6, "1-3": 0.7, "1": 0.9}
    claims = _claims(*_run(reverse, {"1-2-3": 0.4, "1-2": 0.02, "1-3": 0.4, "1": 0.02}))
    for finding, v in claims.items():
        assert v["verdict"] in (None, Verdict.OPPOSITE), finding
    same = {n: 0.6 for n in success}
    claims = _claims(*_run(same, {n: 0.2 for n in success}, rounds=8))
    above = claims["success rate of 1-2-3 above that of 1"]
    assert above["verdict"] is Verdict.NOT_RESOLVED


def test_findings_without_intervals_judge_nothing():
    records, results = _run(*PAPERLIKE)
    items = cf.findings(results)
    assert items and all(v["verdict"] is None for v in items)  # measured lines only
    ranking = next(v for v in items if v["finding"].startswith("ranking"))
    assert "1-2-3 0.9" in ranking["evidence"]
    one = cr.summarise([_round("1", 0, ["ok", "fk"])], ClutterConfig(num_objects=3, pool_size=6))
    assert cf.findings(one, cr.paired_differences([_round("1", 0, ["ok", "fk"])], one)) == []


def test_a_claim_measured_in_part_says_so():
    success, fk = PAPERLIKE
    records, results = _run({n: success[n] for n in ("1-3", "1")}, fk)
    claims = _claims(records, results)
    fk_claim = next(v for f, v in claims.items() if f.startswith("fk failures"))
    assert "1-3 minus 1:" in fk_claim["evidence"] and "not measured: 1-3 minus 1-2" in fk_claim["evidence"]
    assert "success rate of 1-2-3 above that of 1" not in claims  # nothing of it measured


def test_paired_differences_pair_the_rounds():
    records, results = _run(*PAPERLIKE, rounds=6)
    records = [r for r in records if not (r["strategy"] == "1" and r["round"] == 5)]  # 1 lacks round 5
    results = cr.summarise(records, ClutterConfig(num_objects=3, pool_size=6))
    paired = cr.paired_differences(records, results)
    assert set(paired) == {(m, a, b) for m in cr.REPORT_MEASURES for a, b in cr.strategy_pairs(list(RUNNER))}
    assert cr.strategy_pairs(["1", "1-2", "1-2-3", "1-3"])[0] == ("1-2-3", "1-3")
    assert paired[("success", "1-2-3", "1")].rounds == 5 and paired[("success", "1-2-3", "1-2")].rounds == 6
    d = paired[("fk", "1-2-3", "1")]
    counts = cr.round_counts(records, RUNNER)
    assert (
        d.events_b == sum(c["fk"] for c in counts["1"].values()) == results["strategies"]["1"]["failures_by_type"]["fk"]
    )
    table = cr.paired_markdown(paired)
    assert "| fk failures per attempt | 1-2-3 minus 1 | 5 |" in table
    assert table.count("\n") == 2 + 3 * 6 - 1
    assert cr.paper_difference("fk", "1-3", "1") == pytest.approx(9 / 154 - 28 / 153)
    assert cr.paired_verdict("success", "1-2-3", "1", d) is not None
    with pytest.raises(ValueError):
        cr.paired_differences(records, results, ["nonsense"])
    with pytest.raises(ValueError):
        cr.round_counts(records + records[:1], RUNNER)  # a round twice


def test_attempts_line_states_the_bar():
    _, results = _run(*PAPERLIKE, rounds=2)
    line = cr.attempts_line(results)
    assert "1-2-3 20" in line and "below the 600 executed attempts" in line and "3%" in line
    assert "every strategy reaches the 20" in cr.attempts_line(results, bar=20)


def test_report_from_saved_records(tmp_path):
    records, _ = _run(*PAPERLIKE)
    cr.write_outputs(records, ClutterConfig(num_objects=3, pool_size=6, error="medium"), tmp_path, plots=False)
    report = cf.write_report(tmp_path / "report.md", [tmp_path]).read_text()
    assert "### Paired differences" in report and "`numpy.random.default_rng(0)`" in report
    assert "| success rate | 1-2-3 minus 1 | 10 |" in report
    assert "below the 600 executed attempts" in report
    reproduces = report.split("## What reproduces")[1]
    assert "- **reproduces** - success rate of 1-2-3 the highest" in reproduces
    assert "agrees" not in report and "differs" not in report
    # a folder without its round records still gives a report, without intervals or verdicts
    (tmp_path / "rounds.jsonl").unlink()
    bare = cf.write_report(tmp_path / "bare.md", [tmp_path]).read_text()
    assert "### Paired differences" not in bare and "- **reproduces**" not in bare
    assert "no round records" in bare


def test_rebuild_report_from_a_folder_of_presets(tmp_path, capsys):
    for preset, seed in (("medium", 1), ("none", 2)):
        records, _ = _run(*PAPERLIKE, rounds=4, seed=seed)
        config = ClutterConfig(num_objects=3, pool_size=6, error=preset)
        cr.write_outputs(records, config, tmp_path / "data" / preset, plots=False, run={"command": "vpenv x"})
    out = tmp_path / "report.md"
    assert [d.name for d in cf.result_folders(tmp_path / "data")] == ["none", "medium"]
    assert cf.main([str(tmp_path / "data"), str(out)]) == 0
    report = out.read_text()
    assert report.index("error `none`") < report.index("error `medium`")
    assert "Rebuilt from the saved data folders, without running a round: `python -m" in report
    assert report.count("### Paired differences") == 2 and "## Error sweep" in report
    first = report
    cf.rebuild_report(tmp_path / "data", out)
    assert out.read_text() == first  # the same files, the same report
    (tmp_path / "empty").mkdir()
    assert cf.main([str(tmp_path / "empty"), str(out)]) == 2
    assert "holds no results.json" in capsys.readouterr().err


def test_view_corrections_are_tabled_when_the_views_recorded_them(tmp_path):
    records, results = _run(*PAPERLIKE, rounds=3)
    assert cr.registration_summary(records, RUNNER) == {}  # records without corrections: no table
    sizes = iter([(0.004, 2.0, "applied"), (0.002, 1.0, "applied"), (0.05, 20.0, "rejected"), (0.001, 0.5, "kept")])
    for r in records:
        if r["strategy"] == "1-3" and r["round"] == 0:
            for a, (t, rot, outcome) in zip(r["attempts"], sizes):
                a["views"] = [
                    {"view": 1, "step": "first"},
                    {
                        "view": 3,
                        "step": "alignment",
                        "registration": {"outcome": outcome, "translation": t, "rotation_deg": rot},
                    },
                ]
    summary = cr.registration_summary(records, RUNNER)
    assert list(summary) == ["1-3"]
    assert summary["1-3"]["views"] == 4 and summary["1-3"]["outcomes"] == {"applied": 2, "kept": 1, "rejected": 1}
    assert summary["1-3"]["translation_mm"] == pytest.approx(3.0) and summary["1-3"]["rotation_deg"] == pytest.approx(
        1.5
    )
    table = cr.registration_markdown(summary)
    assert "| 1-3 | 4 | 2 (50%) | 1 (25%) | 1 (25%) | 3.0 | 1.5 |" in table
    cr.write_outputs(records, ClutterConfig(num_objects=3, pool_size=6), tmp_path, plots=False)
    report = cf.write_report(tmp_path / "report.md", [tmp_path]).read_text()
    assert "### View corrections" in report and "| 1-3 | 4 | 2 (50%)" in report


def test_a_run_made_before_the_views_options_says_it_played_the_papers_views():
    from vpenv.experiments.clutter_findings import _steps_note

    old = {"strategy": {"first_view": "random", "smart_map": "tp_minus_fp"}}
    assert "`smart-map` and `alignment-nearest`" in _steps_note(old)
    assert _steps_note({"strategy": {"align_mode": "register", "smart_visibility": True}}) == ""
