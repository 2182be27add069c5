"""Clutter experiment outputs: Wilson intervals, the aggregation of round records, results.json,
the tables, the sweep, the report, the VGN protocol, the stop rule, and the CLI on a tiny run."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from vpenv.clutter import Attempt, ClutterConfig, ClutterSession
from vpenv.clutter.strategy import AttemptPlan
from vpenv.experiments import clutter_findings as cf
from vpenv.experiments import clutter_report as cr
from vpenv.experiments.paired import Verdict
from vpenv.proportion import wilson_ci95

# ---------------------------------------------------------------------------------------- Wilson


@pytest.mark.parametrize(
    "k, n, lo, hi",
    [  # Newcombe (1998), Statistics in Medicine 17:857, Table I, method 3 (Wilson score, no correction)
        (81, 263, 0.2553, 0.3662),
        (15, 148, 0.0624, 0.1605),
        (0, 20, 0.0, 0.1611),
        (1, 29, 0.0061, 0.1718),
    ],
)
def test_wilson_matches_published_values(k, n, lo, hi):
    a, b = wilson_ci95(k, n)
    assert a == pytest.approx(lo, abs=6e-5) and b == pytest.approx(hi, abs=6e-5)


def test_wilson_edges_and_errors():
    assert wilson_ci95(0, 0) == (0.0, 1.0)
    lo, hi = wilson_ci95(5, 5)
    assert hi == 1.0 and 0.0 < lo < 1.0
    assert wilson_ci95(0, 5)[0] == 0.0
    lo, hi = wilson_ci95(114, 131)  # the paper's 1-2-3: 0.87
    assert lo < 114 / 131 < hi
    for bad in ((3, 2), (-1, 4), (1.5, 4)):
        with pytest.raises(ValueError):
            wilson_ci95(*bad)


# ------------------------------------------------------------------------------ synthetic records
def _attempt(strategy, rnd, index, outcome, obj="a"):
    """``outcome``: "ok", None (no grasp), or (failure, other)."""
    base = {
        "strategy": strategy,
        "round": rnd,
        "index": index,
        "objects": 3,
        "fallback": [2] if strategy == "1-2" and index == 0 else [],
        "views": [{"view": 1, "reachable": True, "ms": {"detect": 10.0 + index}}],
        "plan_ms": 5.0 + index,
    }
    if outcome is None:
        return {**base, "executed": False, "success": False, "failure": None, "no_grasp": True}
    failure, other = (None, None) if outcome == "ok" else outcome
    return {
        **base,
        "executed": True,
        "success": outcome == "ok",
        "failure": failure,
        "other": other,
        "cause": "ok" if outcome == "ok" else "not_lifted",
        "object": obj,
        "held": obj if outcome == "ok" else "",
        "position_error": 0.001,
        "angle_error": float("nan"),
        "knocked": [],
        "lost": [],
        "seconds": 0.3,
        "no_grasp": False,
        "grasp_ms": 300.0,
    }


def _round(strategy, rnd, outcomes, poured=3, seconds=1.0):
    attempts = [_attempt(strategy, rnd, i, o) for i, o in enumerate(outcomes)]
    grasped = [f"o{i}" for i, o in enumerate(outcomes) if o == "ok"]
    return {
        "strategy": strategy,
        "round": rnd,
        "pile_seed": 7 + rnd,
        "drawn": poured,
        "poured": poured,
        "left_out": [],
        "grasped": grasped,
        "lost": [],
        "remaining": poured - len(grasped),
        "stop": "cleared" if len(grasped) == poured else "same_failure",
        "errors": {"preset": "medium", "joint_bias": [0.0] * 7, "mount_error": np.eye(4).tolist()},
        "seconds": seconds,
        "attempts": attempts,
    }


FK, GRASP = ("fk", None), ("grasp", None)
APPROACH, KNOCKED, SLIP = ("other", "approach"), ("other", "knocked"), ("other", "slip")


def _records(seconds=1.0):
    return [
        _round("1-2-3", 0, ["ok", "ok", "ok"], seconds=seconds),
        _round("1", 0, ["ok", FK, None, FK, GRASP], seconds=seconds),
        _round("1-2-3", 1, ["ok", SLIP, "ok", "ok"], seconds=seconds),
        _round("1", 1, [KNOCKED, APPROACH, "ok", None, None], poured=4, seconds=seconds),
    ]


def _config(**kw):
    return ClutterConfig(num_objects=3, pool_size=6, **kw)


def test_summarise_counts_executed_attempts_by_type():
    res = cr.summarise(_records(), _config())
    assert list(res["strategies"]) == ["1-2-3", "1"]  # the paper's order, only those run
    one = res["strategies"]["1"]
    assert (one["rounds"], one["attempts"], one["successes"], one["failures"]) == (2, 7, 2, 5)
    assert one["empty_attempts"] == 3  # no-grasp attempts are not Table II attempts
    assert one["failures_by_type"] == {"fk": 2, "grasp": 1, "other": 2}
    assert one["other_by_cause"] == {"approach": 1, "knocked": 1, "slip": 0}
    assert one["success_rate"] == pytest.approx(2 / 7) == one["grasp_success_rate"]
    assert one["success_ci95"] == list(wilson_ci95(2, 7))
    assert one["declutter_rate"] == pytest.approx(2 / 7)  # 2 grasped of 3 + 4 poured
    assert one["failure_rates_by_type"]["fk"] == pytest.approx(2 / 7)
    best = res["strategies"]["1-2-3"]
    assert (best["attempts"], best["successes"], best["failures"]) == (7, 6, 1)
    assert best["failures_by_type"] == {"fk": 0, "grasp": 0, "other": 1}
    assert best["declutter_rate"] == 1.0
    assert res["config"]["rounds"] == 2 and res["config"]["protocol"] == "paper"


def test_summarise_without_attempts_is_vacuous():
    rec = _round("1", 0, [None, None, None])
    s = cr.summarise([rec], _config())["strategies"]["1"]
    assert s["attempts"] == 0 and s["success_rate"] == 0.0 and s["success_ci95"] == [0.0, 1.0]


def _check_schema(res):
    assert isinstance(res["config"], dict)
    for name, s in res["strategies"].items():
        assert isinstance(name, str)
        for key in ("rounds", "attempts", "successes", "failures"):
            assert type(s[key]) is int, key
        for key in ("success_rate", "declutter_rate"):
            assert type(s[key]) is float, key
        assert len(s["success_ci95"]) == 2 and all(type(v) is float for v in s["success_ci95"])
        assert s["success_ci95"][0] <= s["success_rate"] <= s["success_ci95"][1]
        assert set(s["failures_by_type"]) == {"fk", "grasp", "other"}
        assert all(type(v) is int for v in s["failures_by_type"].values())
        assert sum(s["failures_by_type"].values()) == s["failures"] == s["attempts"] - s["successes"]
        assert set(s["other_by_cause"]) == {"approach", "knocked", "slip"}


def test_write_outputs_schema_files_and_reload(tmp_path):
    res = cr.write_outputs(_records(), _config(), tmp_path, run={"command": "x", "workers": 1}, wall_seconds=3.0)
    saved = json.loads((tmp_path / "results.json").read_text())  # strict JSON (NaN -> null)
    _check_schema(saved)
    assert saved["config"]["num_objects"] == 3 and saved["config"]["strategy"]["first_view"] == "random"
    assert saved["timings"]["wall_seconds"] == 3.0 and saved["run"]["workers"] == 1
    for name in res["files"]:
        assert (tmp_path / name).is_file(), name
    lines = (tmp_path / "attempts.jsonl").read_text().splitlines()
    assert len(lines) == sum(len(r["attempts"]) for r in _records())
    assert json.loads(lines[0])["angle_error"] is None
    tables = (tmp_path / "tables.md").read_text()
    assert "| 1-2-3 | 2 | 7 | 6 | 1 | 0.86 [" in tables and "| 131 | 17 | 0.87 |" in tables
    assert "| 1 | 2 | 1 | 2 | 1 / 1 / 0 | 28 | 9 | 2 |" in tables
    # the outputs can be made again from the saved records and config
    again = cr.summarise(cr.load_records(tmp_path), cr.config_from_dict(saved["config"]))
    assert cr.deterministic_view(again)["strategies"] == cr.deterministic_view(saved)["strategies"]
    assert cr.config_from_dict(saved["config"]) == _config()


def test_deterministic_view_strips_timings_only():
    a = cr.summarise(_records(seconds=1.0), _config(), run={"workers": 1}, wall_seconds=1.0)
    b = cr.summarise(_records(seconds=9.0), _config(), run={"workers": 2}, wall_seconds=5.0)
    assert a != b
    assert cr.deterministic_view(a) == cr.deterministic_view(b)
    view = cr.deterministic_view(_records())
    assert "seconds" not in view[0] and "plan_ms" not in view[0]["attempts"][0]
    assert "ms" not in view[0]["attempts"][0]["views"][0]
    other = _records()
    other[1]["attempts"][1]["failure"] = "grasp"
    assert cr.deterministic_view(cr.summarise(other, _config())) != cr.deterministic_view(a)


# ------------------------------------------------------------------------------ findings, report
def _paperlike(rates, error="medium"):
    """Records and results with the given success rate per strategy (one round of 100 attempts
    each) and paper-like failures."""
    records = []
    for name, rate in rates.items():
        ok = round(rate * 100)
        fk = (100 - ok) // 2 if name in ("1", "1-2") else (100 - ok) // 5
        outcomes = ["ok"] * ok + [FK] * fk + [GRASP] * (100 - ok - fk)
        records.append(_round(name, 0, outcomes, poured=ok + 1))
    return records, cr.summarise(records, _config(error=error))


def test_findings_follow_the_numbers():
    records, results = _paperlike({"1-2-3": 0.9, "1-2": 0.7, "1-3": 0.8, "1": 0.6})
    items = {v["finding"]: v for v in cf.findings(results, cr.paired_differences(records, results))}
    ranking = next(v for f, v in items.items() if f.startswith("ranking"))
    assert ranking["verdict"] is None and "1-2-3 0.90 > 1-3 0.80 > 1-2 0.70 > 1 0.60" in ranking["evidence"]
    # one round: 100 attempts each, but a single cluster resolves nothing
    claims = [v for v in items.values() if v["verdict"] is not None]
    assert len(claims) == len(cf.PAPER_CLAIMS)
    assert all(v["verdict"] is Verdict.NOT_RESOLVED for v in claims)
    assert "+30.0 [-100.0, +100.0] points over 1 rounds" in items["success rate of 1-2-3 above that of 1"]["evidence"]
    records, results = _paperlike({"1": 0.5})  # one strategy: nothing compared, nothing claimed
    assert cf.findings(results, cr.paired_differences(records, results)) == []


def test_sweep_and_report(tmp_path):
    by_preset = {}
    dirs = []
    for preset, gain in (("medium", 20), ("none", 0)):  # out of order on purpose
        records = [
            _round("1-3", 0, ["ok"] * (60 + gain) + [FK] * (40 - gain), poured=61 + gain),
            _round("1", 0, ["ok"] * 60 + [FK] * 40, poured=61),
        ]
        d = tmp_path / preset
        by_preset[preset] = cr.write_outputs(
            records, _config(error=preset), d, run={"command": "vpenv experiment clutter"}
        )
        dirs.append(d)
    info = cr.sweep(by_preset, tmp_path)
    assert info["presets"] == ["none", "medium"]
    assert [p["preset"] for p in info["points"]["1-3"]] == ["none", "medium"]
    assert info["points"]["1"][1]["tcp_rms_mm"] == pytest.approx(5.5)
    assert (tmp_path / "sweep.png").is_file() and "medium (TCP ~5.5 mm)" in info["table"]
    gains = cf.sweep_findings(by_preset)
    assert "larger at medium" in gains[0]["evidence"]
    report = cf.write_report(tmp_path / "docs" / "report.md", dirs, sweep_dir=tmp_path).read_text()
    assert "Command: `vpenv experiment clutter`" in report
    assert "### Table II" in report and "### Table III" in report and "## Error sweep" in report
    assert "](../medium/success_rate.png)" in report and "](../sweep.png)" in report
    reproduces = report.split("## What reproduces")[1]
    assert "success rate of 1-2-3" not in reproduces  # not run, not claimed
    assert "(not measured: 1-3 minus 1-2, 1-2-3 minus 1-2, 1-2-3 minus 1)" in reproduces  # a claim in part
    assert "VGN" not in report


# ------------------------------------------------------------------------------ VGN protocol
def test_vgn_protocol_maps_names_and_settings(tmp_path):
    assert cr.runner_strategies("vgn-pile") == ["1", "1-2"]
    assert cr.runner_strategies("vgn-packed", ["smart"]) == ["1-2"]
    assert cr.runner_strategies("vgn-pile", ["fixed", "1-3"]) == ["1", "1-3"]  # any other strategy is composed
    with pytest.raises(ValueError, match="fixed, smart, 1-2-3, 1-2, 1-3, 1 or steps joined by"):
        cr.runner_strategies("vgn-pile", ["smart+fixed"])
    with pytest.raises(ValueError, match="play the same steps"):
        cr.runner_strategies("vgn-pile", ["smart", "1-2"])
    cfg = cr.protocol_config("vgn-packed", error="none", num_objects=2, pool_size=4)
    assert (cfg.num_objects, cfg.layout, cfg.max_failures_in_row, cfg.max_empty) == (2, "packed", 2, 1)
    assert cfg.strategy.first_view == "fixed"
    assert cr.protocol_config("vgn-pile").num_objects == 5 and cr.PROTOCOLS["vgn-pile"].rounds == 100
    with pytest.raises(ValueError):
        cr.protocol_config("vgn-pile", layout="packed")
    records = [_round("1", 0, ["ok", GRASP, "ok"]), _round("1-2", 0, ["ok", "ok", "ok"])]
    res = cr.write_outputs(records, cfg, tmp_path, protocol_name="vgn-packed")
    assert list(res["strategies"]) == ["fixed", "smart"]
    assert res["config"]["strategy_names"] == {"fixed": "1", "smart": "1-2"}
    table = cr.vgn_table_markdown([res])
    assert "| packed | none | smart (strategy 1-2) | 1 | 3 | 100.0 [" in table
    assert "| packed | - | GIGA | - | - | 83.5 | 84.3 | GIGA Table I |" in table and "pile" not in table
    report = cf.write_report(tmp_path / "report.md", [tmp_path]).read_text()
    assert "## VGN/GIGA clutter removal" in report and "not compared as equals" in report


# ------------------------------------------------------------------------------ the stop rule
class _World:
    def __init__(self, n):
        self.objects = [f"o{i}" for i in range(n)]
        self.pile = SimpleNamespace(round=SimpleNamespace(drawn=list(self.objects), removed=[], grasped=[], lost=[]))
        self.errors = SimpleNamespace(preset="none", joint_bias=np.zeros(7), mount_error=np.eye(4))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None


class _Runner:
    def __init__(self, outcomes):
        self.outcomes = iter(outcomes)

    def open_round(self, session, strategy, round_index):
        return session.world(round_index)

    def attempt(self, world, strategy, rng):
        outcome = next(self.outcomes)
        if outcome is None:
            return AttemptPlan(None, None, []), None
        failure = None if outcome == "ok" else outcome[0]
        held = world.objects[0] if outcome == "ok" else ""
        attempt = Attempt(outcome == "ok", failure, None, "x", True, True, outcome[1] if failure else held, held, 0, 0)
        if outcome == "ok":
            world.pile.round.grasped.append(world.objects.pop(0))
        return AttemptPlan(np.eye(4), None, []), attempt


def _play(config, outcomes):
    session = object.__new__(ClutterSession)
    session.config = config
    session.player = _Runner(outcomes)
    session.world = lambda round_index: _World(config.num_objects)
    return session.run_round("1", 0)


def test_max_failures_in_row_ends_the_round():
    vgn = _config(max_failures_in_row=2, max_empty=3)
    record = _play(vgn, [("grasp", "a"), ("fk", "b")])
    assert record["stop"] == "failures_in_row" and len(record["attempts"]) == 2
    record = _play(vgn, [("grasp", "a"), None, ("fk", "b")])  # an empty attempt does not break the run
    assert record["stop"] == "failures_in_row" and len(record["attempts"]) == 3
    record = _play(vgn, [("grasp", "a"), "ok", ("fk", "b"), "ok", "ok"])  # a success does
    assert record["stop"] == "cleared"
    plain = _play(_config(), [("grasp", "a"), ("fk", "b"), ("grasp", "a"), "ok", "ok", "ok"])
    assert plain["stop"] == "cleared"  # without the rule nothing changes
    for bad in (0, -1, True, 1.5):
        with pytest.raises(ValueError):
            _config(max_failures_in_row=bad)
    assert _config().to_dict()["max_failures_in_row"] is None


# ------------------------------------------------------------------------------ the CLI
TINY = ["--objects", "2", "--pool", "4", "--rounds", "1", "--strategies", "1,1-3", "--error", "none", "--no-progress"]


def _cli(out, workers):
    from vpenv.cli import main

    return main(["experiment", "clutter", *TINY, "--workers", str(workers), "--out", str(out)])


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("clutter_w1")
    assert _cli(out, 1) == 0
    return out


def test_cli_tiny_run_writes_results(tiny_run, capsys):
    res = json.loads((tiny_run / "results.json").read_text())
    _check_schema(res)
    assert list(res["strategies"]) == ["1", "1-3"]
    assert res["config"]["error"] == "none" and res["config"]["num_objects"] == 2
    assert all(s["rounds"] == 1 for s in res["strategies"].values())
    assert "--workers 1" in res["run"]["command"]
    report = (tiny_run / "report.md").read_text()
    assert "### Table II" in report and "## What reproduces" in report
    assert len(cr.load_records(tiny_run)) == 2


def test_cli_refuses_bad_arguments(tmp_path, capsys):
    from vpenv.cli import main

    args = ["experiment", "clutter", "--out", str(tmp_path), "--no-progress"]
    assert main([*args, "--strategies", "1,bogus"]) == 2
    assert main([*args, "--error", "huge"]) == 2
    assert main([*args, "--protocol", "vgn-pile", "--layout", "packed"]) == 2
    assert main([*args, "--objects", "9", "--pool", "4"]) == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "results.json").exists()


def test_cli_results_do_not_depend_on_workers(tiny_run, tmp_path):
    assert _cli(tmp_path, 2) == 0
    one = cr.load_results(tiny_run)
    two = cr.load_results(tmp_path)
    assert one["run"]["workers"] == 1 and two["run"]["workers"] == 2
    assert cr.deterministic_view(one) == cr.deterministic_view(two)
    assert cr.deterministic_view(cr.load_records(tiny_run)) == cr.deterministic_view(cr.load_records(tmp_path))


def test_diagnostics_split_the_attempts_by_what_the_views_did():
    def attempt(success, fallback, z, error):
        views = [
            {"view": 1, "reachable": True, "camera": [0, 0, 0.5]},
            {"view": 2, "reachable": True, "camera": [0, 0, z]},
        ]
        views.append({"view": 3, "reachable": True, "camera": [0, 0, 0.3]})
        return {
            "executed": True,
            "success": success,
            "fallback": fallback,
            "views": views,
            "position_error": error,
            "intended_true": success,
            "executed_true": success,
        }

    d = cr.diagnostics([attempt(True, [], 0.1, 0.004), attempt(False, [], 0.3, 0.006), attempt(True, [3], 0.3, 0.002)])
    assert d["median_pose_error_mm"] == pytest.approx(4.0)
    assert d["view3_replaced"] == {"attempts": 2, "successes": 1, "success_rate": 0.5}
    assert d["view3_kept"] == {"attempts": 1, "successes": 1, "success_rate": 1.0}
    assert "view3_registered" not in d  # the paper's view 3 (no registration): as before
    # a registering view 3: the attempts whose grasp it moved are registered, not replaced
    moved = [attempt(True, [], 0.3, 0.001), attempt(False, [], 0.3, 0.001), attempt(True, [3], 0.3, 0.001)]
    for a, outcome in zip(moved, ("applied", "applied", "rejected")):
        a["views"][2].update(chosen=outcome == "applied", registration={"outcome": outcome})
    r = cr.diagnostics(moved)
    assert r["view3_registered"] == {"attempts": 2, "successes": 1, "success_rate": 0.5}
    assert r["view3_replaced"]["attempts"] == 0 and r["view3_kept"]["attempts"] == 1
    assert d["view2_camera_low"]["attempts"] == 1 and d["view2_camera_high"]["attempts"] == 2
    assert d["intended_true_rate"] == pytest.approx(2 / 3)
