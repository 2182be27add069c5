"""Tables II-III, ``results.json``, plots, the error sweep and the report of the clutter experiment.

:func:`vpenv.experiments.clutter.run_clutter` gives round records (:meth:`ClutterSession.run_round`);
this module turns them into the paper's artefacts and sets every number beside the paper's:

* :func:`summarise`: per strategy ``rounds``, ``attempts`` (executed grasps only; attempts that
  found no grasp are ``empty_attempts``), ``successes``, ``failures``, ``success_rate`` (the
  grasp success rate, GSR; 0 with the interval ``[0, 1]`` when there are no attempts),
  ``success_ci95`` (Wilson), ``failures_by_type`` (fk / grasp / other, Table III),
  ``other_by_cause`` (approach / knocked / slip), ``declutter_rate`` (objects grasped / objects
  poured over the strategy's rounds: GIGA/VGN's DR) and more;
* :func:`write_outputs`: ``results.json``, ``rounds.jsonl`` (the round records without their
  attempts), ``attempts.jsonl`` (one attempt record a line, :func:`vpenv.clutter.attempt_record`),
  ``attempts.jsonl.gz`` (the same, floats cut to :data:`SHIPPED_DIGITS` significant digits,
  gzipped: the copy a report ships; ``pandas.read_json(path, lines=True)`` or
  ``gzip.open(path, "rt")`` read it), ``tables.md`` and the plots ``success_rate.png`` /
  ``failures_by_type.png``; :func:`load_records` rebuilds the round records from the JSONL
  files (plain or gzipped), so the outputs can be made again from saved records;
* :func:`paired_differences`: per pair of strategies ``A - B`` the difference of the success rate
  and of the ``fk`` / ``grasp`` failure rates, pooled over the rounds both played, with a paired
  bootstrap interval over rounds (:mod:`vpenv.experiments.paired`), :func:`paired_markdown` its
  table with the verdict on the paper's direction, :func:`attempts_line` the attempts per strategy
  against the :data:`HEADLINE_ATTEMPTS` bar;
* :func:`sweep`: success rate against the error magnitude, one line per strategy;
* the plots are drawn by :mod:`vpenv.experiments.clutter_plots` (the paper's tables and the
  sweep's points, which both draw, are in :mod:`vpenv.experiments.clutter_numbers`); the report
  (Table II + III beside the paper, the VGN/GIGA table, the sweep, and what reproduces, stated
  from the numbers) is written by :func:`vpenv.experiments.clutter_findings.write_report`.

Determinism: everything in ``results.json`` except the keys :func:`deterministic_view` strips
(``timings``, ``run``, ``seconds``, ``ms``, ``wall_s`` and ``*_ms`` / ``*_seconds``) depends on
the config and the seeds alone, not on the engine or the number of workers.

Protocols (:data:`PROTOCOLS`): ``paper`` (Sec. VI: 10 objects of 25, a random first view, the
strategies 1-2-3, 1-2, 1-3, 1) and the VGN/GIGA clutter-removal protocol ``vgn-pile`` /
``vgn-packed`` (5 objects, the fixed side view; ``fixed`` = strategy ``1``, ``smart`` = ``1-2``;
a round ends after 2 failed grasps in a row, when detection finds nothing, or when the table is
clear). Any protocol also plays composed strategies, steps joined by ``+`` with a first view first
(:func:`resolve_strategies`: ``first+smart-map+alignment-nearest`` is the paper's own 1-2-3), each
under its own name in every table, pair and plot (the paper's columns stay empty for them).

Variants side by side (:func:`view3_variants_markdown`, :func:`view2_variants_markdown`): view 3
by registration against the paper's nearest candidate (:data:`VIEW3_VARIANTS`) and view 2 with
visibility against the map alone (:data:`VIEW2_VARIANTS`), for the pairs a run played both of.
"""

from __future__ import annotations

import gzip
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from vpenv.clutter import FAILURE_TYPES, OTHER_CAUSES, STRATEGIES, ClutterConfig, StrategyParams
from vpenv.clutter.steps import DEFAULT_STEPS, PAPER_STRATEGIES, parse_strategy, strategy_name, strategy_steps
from vpenv.experiments.clutter_numbers import (
    PAPER_ORDER,
    PAPER_TABLE2,
    PAPER_TABLE3,
    preset_order,
    sweep_points,
    tcp_rms_mm,
)
from vpenv.experiments.paired import (
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    PairedDifference,
    Verdict,
    paired_difference,
)
from vpenv.proportion import wilson_ci95
from vpenv.report_format import clean_json, format_value, write_json

#: GIGA (Jiang et al., RSS 2021) Table I, GSR / DR in percent, as published.
GIGA_TABLE: dict[str, dict[str, tuple[float, float]]] = {
    "packed": {"GPD": (35.4, 30.7), "VGN": (74.5, 79.2), "GIGA": (83.5, 84.3)},
    "pile": {"GPD": (17.7, 9.2), "VGN": (60.7, 44.0), "GIGA": (69.3, 49.8)},
}
#: Significant digits of the floats in ``attempts.jsonl.gz`` (:func:`write_outputs`).
SHIPPED_DIGITS = 6
#: Keys :func:`deterministic_view` drops wherever they are (wall-clock times, how it was run).
TIMING_KEYS = frozenset({"timings", "run", "seconds", "ms", "wall_s"})


@dataclass(frozen=True)
class Protocol:
    """How a clutter experiment is set up.

    Attributes:
        name: ``paper``, ``vgn-pile`` or ``vgn-packed``.
        strategies: report name -> the runner's strategy (:data:`vpenv.clutter.STRATEGIES`); a
            run may also play any composed strategy (:func:`resolve_strategies`).
        num_objects: objects per pile by default.
        layout: the pile layout (``None``: any, default ``pile``).
        first_view: :attr:`StrategyParams.first_view`.
        max_failures_in_row, max_empty: the stop rules (:class:`ClutterConfig`).
        rounds: rounds per strategy by default.
    """

    name: str
    strategies: dict[str, str]
    num_objects: int
    layout: str | None
    first_view: str
    max_failures_in_row: int | None
    max_empty: int
    rounds: int


PROTOCOLS: dict[str, Protocol] = {
    "paper": Protocol("paper", {s: s for s in STRATEGIES}, 10, None, "random", None, 3, 20),
    "vgn-pile": Protocol("vgn-pile", {"fixed": "1", "smart": "1-2"}, 5, "pile", "fixed", 2, 1, 100),
    "vgn-packed": Protocol("vgn-packed", {"fixed": "1", "smart": "1-2"}, 5, "packed", "fixed", 2, 1, 100),
}


def protocol(name: str) -> Protocol:
    """:data:`PROTOCOLS` entry ``name``; a clear ``ValueError`` for anything else."""
    if name not in PROTOCOLS:
        raise ValueError(f"unknown protocol {name!r}; choose from {', '.join(PROTOCOLS)}")
    return PROTOCOLS[name]


def protocol_config(
    name: str,
    *,
    error: str = "medium",
    seed: int = 0,
    num_objects: int | None = None,
    pool_size: int = 25,
    layout: str | None = None,
    noise: str = "none",
    detector: str = "gpd",
    objects: str | None = None,
    split: str = "test",
    robot: str = "panda",
) -> ClutterConfig:
    """The :class:`ClutterConfig` of protocol ``name`` (``num_objects`` / ``layout`` ``None``:
    the protocol's; a VGN protocol refuses another layout than its own). ``objects`` / ``split``:
    :attr:`ClutterConfig.objects` (``None``: the fitting pool) and its split; ``robot``:
    :attr:`ClutterConfig.robot` (``"floating"`` with a VGN protocol: the peers' floating hand)."""
    p = protocol(name)
    if p.layout is not None and layout is not None and layout != p.layout:
        raise ValueError(f"protocol {name} uses the {p.layout} layout, not {layout!r}")
    return ClutterConfig(
        num_objects=p.num_objects if num_objects is None else int(num_objects),
        pool_size=int(pool_size),
        layout=p.layout or layout or "pile",
        error=error,
        noise=noise,
        detector=detector,
        objects=objects,
        split=split,
        seed=int(seed),
        max_empty=p.max_empty,
        max_failures_in_row=p.max_failures_in_row,
        strategy=StrategyParams(first_view=p.first_view),
        robot=robot,
    )


def composed_strategy(name: str, strategy: str) -> str:
    """The runner's (and the report's) name of ``strategy`` played under protocol ``name`` when
    it is not one of the protocol's names: a paper name (``1-3``) as it is, steps joined by
    ``+`` (:func:`vpenv.clutter.steps.strategy_steps`, a first view first) as
    :func:`~vpenv.clutter.steps.strategy_name` joins them (``first + smart-map`` ->
    ``first+smart-map``). A one-line ``ValueError`` naming the known steps otherwise."""
    p = protocol(name)
    try:
        parse_strategy(strategy)
    except ValueError:
        raise ValueError(
            f"unknown strategy {strategy!r} for protocol {name}: use {', '.join(p.strategies)}"
            + ("" if name == "paper" else f", {', '.join(STRATEGIES)}")
            + f" or steps joined by '+', a first view first, e.g. first+smart-map+alignment-nearest "
            f"(steps: {', '.join(DEFAULT_STEPS)})"
        ) from None
    return strategy if strategy in PAPER_STRATEGIES else strategy_name(strategy_steps(strategy))


def resolve_strategies(name: str, strategies: Sequence[str] | None = None) -> dict[str, str]:
    """Report name -> the runner's strategy name (what :func:`run_clutter` takes) of
    ``strategies`` (default: all of protocol ``name``'s): a protocol's name maps to its runner
    (``fixed`` -> ``1``), any other strategy is composed (:func:`composed_strategy`) and is its
    own runner. A one-line ``ValueError`` for an unknown strategy, none at all, or two names
    that play the same steps."""
    p = protocol(name)
    names = list(p.strategies) if strategies is None else [str(s).strip() for s in strategies]
    if not names:
        raise ValueError(f"protocol {name} needs at least one strategy")
    out: dict[str, str] = {}
    steps: dict[tuple[str, ...], str] = {}
    for s in names:
        report = s if s in p.strategies else composed_strategy(name, s)
        runner = p.strategies.get(report, report)
        key = strategy_steps(runner)
        if key in steps:
            raise ValueError(
                f"strategies {steps[key]} and {report} play the same steps ({strategy_name(key)}); give one of them"
            )
        steps[key] = report
        out[report] = runner
    return out


def runner_strategies(name: str, strategies: Sequence[str] | None = None) -> list[str]:
    """The runner's strategy names (what :func:`run_clutter` takes) of the report names
    ``strategies`` (default: all of protocol ``name``'s), e.g. ``fixed`` -> ``1``; a composed
    strategy is its own (:func:`resolve_strategies`)."""
    return list(resolve_strategies(name, strategies).values())


def config_from_dict(d: Mapping[str, Any]) -> ClutterConfig:
    """A :class:`ClutterConfig` back from ``results["config"]`` (its extra keys ignored)."""
    keys = {f.name for f in fields(ClutterConfig)}
    values = {k: v for k, v in d.items() if k in keys}
    strategy = dict(values.pop("strategy", {}) or {})
    skeys = {f.name for f in fields(StrategyParams)}
    strategy = {k: tuple(v) if isinstance(v, list) else v for k, v in strategy.items() if k in skeys}
    return ClutterConfig(**values, strategy=StrategyParams(**strategy))


# -- aggregation -------------------------------------------------------------------------------
def _ci(k: int, n: int) -> list[float]:
    return list(wilson_ci95(k, n))


def _rate(k: int, n: int) -> float:
    return float(k / n) if n else 0.0


def summarise_strategy(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The ``results.json`` entry of one strategy's round records (module docstring)."""
    attempts = [a for r in records for a in r["attempts"]]
    executed = [a for a in attempts if a["executed"]]
    successes = sum(1 for a in executed if a["success"])
    failed = [a for a in executed if not a["success"]]
    by_type = {t: 0 for t in FAILURE_TYPES}
    by_cause = {c: 0 for c in OTHER_CAUSES}
    unattributed = 0
    for a in failed:
        kind = a.get("failure")
        if kind in by_type:
            by_type[kind] += 1
        else:
            by_type["other"] += 1
            unattributed += 1
            continue
        if kind == "other":
            cause = a.get("other")
            if cause in by_cause:
                by_cause[cause] += 1
            else:
                unattributed += 1
    poured = sum(int(r["poured"]) for r in records)
    grasped = sum(len(r["grasped"]) for r in records)
    stops: dict[str, int] = {}
    for r in records:
        stops[r["stop"]] = stops.get(r["stop"], 0) + 1
    fallbacks: dict[str, int] = {}
    for a in attempts:
        for view in a.get("fallback", []):
            fallbacks[str(view)] = fallbacks.get(str(view), 0) + 1
    n = len(executed)
    out: dict[str, Any] = {
        "rounds": len(records),
        "attempts": n,
        "successes": successes,
        "failures": len(failed),
        "success_rate": _rate(successes, n),
        "success_ci95": _ci(successes, n),
        "failures_by_type": by_type,
        "declutter_rate": _rate(grasped, poured),
        "declutter_ci95": _ci(grasped, poured),
        "grasp_success_rate": _rate(successes, n),
        "other_by_cause": by_cause,
        "failure_rates_by_type": {t: _rate(v, n) for t, v in by_type.items()},
        "empty_attempts": len(attempts) - n,
        "objects_poured": poured,
        "objects_grasped": grasped,
        "objects_lost": sum(len(r.get("lost", [])) for r in records),
        "objects_remaining": sum(int(r.get("remaining", 0)) for r in records),
        "stops": dict(sorted(stops.items())),
        "fallbacks": dict(sorted(fallbacks.items())),
    }
    out["diagnostics"] = diagnostics(executed)
    if unattributed:
        out["unattributed_failures"] = unattributed
    return out


def _split(attempts: Sequence[Mapping[str, Any]], test) -> dict[str, Any]:
    chosen = [a for a in attempts if test(a)]
    k = sum(1 for a in chosen if a["success"])
    return {"attempts": len(chosen), "successes": k, "success_rate": _rate(k, len(chosen))}


def diagnostics(executed: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Why the views help or not, from one strategy's executed attempts:

    * ``median_pose_error_mm``: the executed grasp's distance from the intended one (what the
      kinematic and calibration error did to the grasp; 0 without error);
    * ``intended_true_rate`` / ``executed_true_rate``: attempts whose intended / executed grasp
      is true on the meshes;
    * ``view3_replaced`` / ``view3_kept``: attempts where view 3 replaced the grasp by another
      (the paper's alignment view: its closest candidate) / did not change it and kept the grasp
      planned so far; with a registering alignment view (its records carry a ``registration``)
      also ``view3_registered``: attempts whose grasp it moved by the registration, its score
      kept (those are not in ``view3_replaced``);
    * ``view2_camera_low`` / ``view2_camera_high``: attempts whose smart view's camera stood
      below / at or above 0.2 m over the table.
    """
    errors = sorted(float(a["position_error"]) for a in executed if a.get("position_error") is not None)
    errors = [e for e in errors if np.isfinite(e)]
    n = len(executed)

    def took(a: Mapping[str, Any], view: int) -> bool:
        return any(v.get("view") == view and v.get("reachable") for v in a.get("views", []))

    def camera_z(a: Mapping[str, Any]) -> float:
        return next((v["camera"][2] for v in a.get("views", []) if v.get("view") == 2 and v.get("camera")), np.nan)

    out: dict[str, Any] = {
        "median_pose_error_mm": float(np.median(errors) * 1e3) if errors else None,
        "intended_true_rate": _rate(sum(1 for a in executed if a.get("intended_true")), n),
        "executed_true_rate": _rate(sum(1 for a in executed if a.get("executed_true")), n),
    }
    if any(took(a, 3) for a in executed):
        changed = [a for a in executed if took(a, 3) and 3 not in a.get("fallback", [])]
        out["view3_replaced"] = _split(changed, lambda a: not registered(a))
        if any(isinstance(v.get("registration"), Mapping) for a in executed for v in _views(a, 3)):
            out["view3_registered"] = _split(changed, registered)
        out["view3_kept"] = _split(executed, lambda a: 3 in a.get("fallback", []))
    if any(took(a, 2) for a in executed):
        out["view2_camera_low"] = _split(executed, lambda a: took(a, 2) and camera_z(a) < 0.2)
        out["view2_camera_high"] = _split(executed, lambda a: took(a, 2) and camera_z(a) >= 0.2)
    return out


def _views(a: Mapping[str, Any], view: int) -> list[Mapping[str, Any]]:
    """The records of ``a``'s views numbered ``view`` that were reached."""
    return [v for v in a.get("views") or () if v.get("view") == view and v.get("reachable")]


def registered(a: Mapping[str, Any]) -> bool:
    """Whether attempt ``a``'s grasp is the one the alignment view moved by its registration
    (the last view that chose a grasp is a view 3 whose correction was applied)."""
    chosen = [v for v in a.get("views") or () if v.get("chosen")]
    if not chosen or chosen[-1].get("view") != 3:
        return False
    reg = chosen[-1].get("registration")
    return isinstance(reg, Mapping) and reg.get("outcome") == "applied"


def _timings(records: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    attempts = [a for r in records for a in r["attempts"]]
    executed = [a for a in attempts if a["executed"]]

    def mean(values: Iterable[float]) -> float:
        v = [float(x) for x in values]
        return float(np.mean(v)) if v else 0.0

    return {
        "round_seconds_mean": mean(r.get("seconds", 0.0) for r in records),
        "round_seconds_total": float(sum(float(r.get("seconds", 0.0)) for r in records)),
        "plan_ms_mean": mean(a.get("plan_ms", 0.0) for a in attempts),
        "grasp_ms_mean": mean(a.get("grasp_ms", 0.0) for a in executed),
    }


def _names(
    protocol_name: str, records: Sequence[Mapping[str, Any]], strategies: Sequence[str] | None
) -> dict[str, str]:
    """Report name -> runner of ``strategies`` (:func:`resolve_strategies`); without them, the
    protocol's strategies present in ``records`` in its order, then the other strategies
    present (composed ones, their own names) in the order they first appear."""
    if strategies is not None:
        return resolve_strategies(protocol_name, strategies)
    p = protocol(protocol_name)
    present = list(dict.fromkeys(str(r["strategy"]) for r in records))
    out = {name: runner for name, runner in p.strategies.items() if runner in present}
    out.update({s: s for s in present if s not in out.values() and s not in out})
    return out


def _sorted_records(records: Sequence[Mapping[str, Any]], runners: Sequence[str]) -> list[Mapping[str, Any]]:
    order = {s: i for i, s in enumerate(runners)}
    return sorted(records, key=lambda r: (int(r["round"]), order.get(r["strategy"], len(order)), r["strategy"]))


def summarise(
    records: Sequence[Mapping[str, Any]],
    config: ClutterConfig | Mapping[str, Any],
    *,
    protocol_name: str = "paper",
    strategies: Sequence[str] | None = None,
    run: Mapping[str, Any] | None = None,
    wall_seconds: float | None = None,
    pool: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``results`` dict (the ``results.json`` schema, module docstring) of ``records``.

    ``strategies``: the report names in table order (default: the protocol's, those present);
    ``run``: how it was run (command, engine, workers), kept under ``"run"``;
    ``wall_seconds``: the run's wall time, kept under ``"timings"``;
    ``pool``: :func:`vpenv.experiments.clutter.pool_summary` of the config (how many of the
    pool's objects fit the hand's opening), kept under ``"pool"``.
    """
    cfg = config if isinstance(config, ClutterConfig) else config_from_dict(config)
    names = _names(protocol_name, records, strategies)
    by_runner: dict[str, list[Mapping[str, Any]]] = {}
    for r in _sorted_records(records, list(names.values())):
        by_runner.setdefault(r["strategy"], []).append(r)
    rounds = sorted({int(r["round"]) for r in records})
    results: dict[str, Any] = {
        "config": {
            **cfg.to_dict(),
            "protocol": protocol_name,
            "strategies": list(names),
            "strategy_names": dict(names),
            "rounds": len(rounds),
            "first_round": rounds[0] if rounds else 0,
        },
        "strategies": {n: summarise_strategy(by_runner.get(runner, [])) for n, runner in names.items()},
        "timings": {
            "wall_seconds": None if wall_seconds is None else float(wall_seconds),
            "strategies": {n: _timings(by_runner.get(runner, [])) for n, runner in names.items()},
        },
    }
    if pool is not None:
        results["pool"] = dict(pool)
    if run is not None:
        results["run"] = dict(run)
    return results


def deterministic_view(value: Any) -> Any:
    """``value`` (results, records) without the wall-clock and how-it-ran keys
    (:data:`TIMING_KEYS`, ``*_ms``, ``*_seconds``), as strict JSON data: what must be equal
    between two runs of the same config and seeds."""
    if isinstance(value, Mapping):
        return {
            str(k): deterministic_view(v)
            for k, v in value.items()
            if not (k in TIMING_KEYS or str(k).endswith("_ms") or str(k).endswith("_seconds"))
        }
    if isinstance(value, (list, tuple)):
        return [deterministic_view(v) for v in value]
    return clean_json(value)


# -- tables ------------------------------------------------------------------------------------
def _fmt(x: Any, digits: int = 2) -> str:
    return format_value(x, digits, missing="-", nan="nan")


def rate_ci(s: Mapping[str, Any], key: str = "success") -> str:
    rate = s["success_rate"] if key == "success" else s["declutter_rate"]
    lo, hi = s[f"{key}_ci95"]
    return f"{rate:.2f} [{lo:.2f}, {hi:.2f}]"


def table2_markdown(results: Mapping[str, Any]) -> str:
    """Table II (attempts, failures, success rate with its Wilson 95% interval) beside the paper's."""
    head = (
        "| strategy | rounds | attempts | successes | failures | success rate [95% CI] | declutter rate | "
        "paper attempts | paper failures | paper success rate |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, s in results["strategies"].items():
        paper = PAPER_TABLE2.get(name) if results["config"].get("protocol", "paper") == "paper" else None
        cells = " | ".join(str(v) for v in paper) if paper else "- | - | -"
        lines.append(
            f"| {name} | {s['rounds']} | {s['attempts']} | {s['successes']} | {s['failures']} | {rate_ci(s)} | "
            f"{s['declutter_rate']:.2f} | {cells} |"
        )
    return "\n".join(lines)


def table3_markdown(results: Mapping[str, Any]) -> str:
    """Table III (failures by type; ``other`` split into approach / knocked / slip) beside the paper's."""
    head = "| strategy | FK | grasp | other | other: approach / knocked / slip | paper FK | paper grasp | paper other |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, s in results["strategies"].items():
        t, o = s["failures_by_type"], s["other_by_cause"]
        paper = PAPER_TABLE3.get(name) if results["config"].get("protocol", "paper") == "paper" else None
        cells = " | ".join(str(v) for v in paper) if paper else "- | - | -"
        causes = " / ".join(str(o.get(c, 0)) for c in OTHER_CAUSES)
        lines.append(f"| {name} | {t['fk']} | {t['grasp']} | {t['other']} | {causes} | {cells} |")
    return "\n".join(lines)


def vgn_table_markdown(runs: Sequence[Mapping[str, Any]]) -> str:
    """GSR and DR (percent, Wilson 95% intervals) of VGN-protocol runs beside GIGA's published table."""
    head = "| layout | error | method | rounds | attempts | GSR % [95% CI] | DR % [95% CI] | source |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    layouts: list[str] = []
    for res in runs:
        cfg = res["config"]
        layouts.append(cfg["layout"])
        for name, s in res["strategies"].items():
            g_lo, g_hi = s["success_ci95"]
            d_lo, d_hi = s["declutter_ci95"]
            lines.append(
                f"| {cfg['layout']} | {cfg['error']} | {name} (strategy {cfg['strategy_names'][name]}) | {s['rounds']} | "
                f"{s['attempts']} | {100 * s['success_rate']:.1f} [{100 * g_lo:.1f}, {100 * g_hi:.1f}] | "
                f"{100 * s['declutter_rate']:.1f} [{100 * d_lo:.1f}, {100 * d_hi:.1f}] | this run |"
            )
    for layout in dict.fromkeys(layouts):
        for method, (gsr, dr) in GIGA_TABLE.get(layout, {}).items():
            lines.append(f"| {layout} | - | {method} | - | - | {gsr:.1f} | {dr:.1f} | GIGA Table I |")
    return "\n".join(lines)


VGN_NOTE = (
    "GIGA's numbers (Jiang et al., RSS 2021, Table I) come from its own simulation setup: its object sets, scene "
    "generation, camera and gripper model. Here the piles come from this project's object pool, seen by the "
    "Panda's wrist camera and grasped with the Panda hand, so only the protocol (5 objects, pile or packed, stop "
    "after 2 failed grasps in a row, when detection finds nothing, or when the table is clear) is shared: the "
    "rows are set side by side, not compared as equals. Our intervals are Wilson 95% intervals over attempts "
    "(GSR) and objects (DR), which treats them as independent although they are grouped in rounds."
)


def tables_markdown(results: Mapping[str, Any]) -> str:
    """``tables.md``: Tables II and III (paper protocol) or the VGN/GIGA table."""
    cfg = results["config"]
    head = f"Error `{cfg['error']}`, protocol `{cfg['protocol']}`, {cfg['rounds']} rounds per strategy, seed {cfg['seed']}."
    parts = [head, "", "## Table II", "", table2_markdown(results), "", "## Table III", "", table3_markdown(results)]
    if cfg["protocol"] != "paper":
        parts += ["", "## VGN/GIGA clutter removal", "", vgn_table_markdown([results]), "", VGN_NOTE]
    return "\n".join(parts) + "\n"


# -- paired comparisons ------------------------------------------------------------------------
#: What a paired comparison compares: name -> (the event counted, its denominator, in words).
PAIRED_MEASURES: Mapping[str, tuple[str, str, str]] = MappingProxyType(
    {
        "success": ("successes", "attempts", "success rate"),
        "fk": ("fk", "attempts", "fk failures per attempt"),
        "grasp": ("grasp", "attempts", "grasp failures per attempt"),
        "other": ("other", "attempts", "other failures per attempt"),
        "declutter": ("grasped", "poured", "declutter rate"),
    }
)
#: The measures of the report's paired table (the paper's Tables II and III).
REPORT_MEASURES: tuple[str, ...] = ("success", "fk", "grasp")
#: The order of the strategies in a pair ``A - B``: A first (the paper's ranking, then VGN's).
PAIR_ORDER: tuple[str, ...] = (*PAPER_ORDER, "smart", "fixed")
#: Executed attempts per strategy a run needs for its tables to be headline tables.
HEADLINE_ATTEMPTS = 600


def round_counts(
    records: Sequence[Mapping[str, Any]], strategy_names: Mapping[str, str]
) -> dict[str, dict[int, dict[str, int]]]:
    """Per strategy (report name; ``strategy_names`` maps it to the runner's) and round, the counts
    the rates are made of: executed ``attempts``, ``successes``, failures by type (``fk``,
    ``grasp``, ``other``; an unattributed failure counts as ``other``, as in
    :func:`summarise_strategy`), objects ``poured`` and ``grasped``."""
    runner_to_name = {runner: name for name, runner in strategy_names.items()}
    out: dict[str, dict[int, dict[str, int]]] = {name: {} for name in strategy_names}
    for r in records:
        name = runner_to_name.get(r["strategy"])
        if name is None:
            continue
        executed = [a for a in r["attempts"] if a["executed"]]
        counts = {"attempts": len(executed), "successes": sum(1 for a in executed if a["success"])}
        for kind in FAILURE_TYPES:
            counts[kind] = 0
        for a in executed:
            if not a["success"]:
                counts[a.get("failure") if a.get("failure") in FAILURE_TYPES else "other"] += 1
        counts["poured"] = int(r["poured"])
        counts["grasped"] = len(r["grasped"])
        rnd = int(r["round"])
        if rnd in out[name]:
            raise ValueError(f"round {rnd} of strategy {name} appears twice in the records")
        out[name][rnd] = counts
    return out


def strategy_pairs(names: Sequence[str]) -> list[tuple[str, str]]:
    """Every pair ``(A, B)`` of ``names`` once, A before B in :data:`PAIR_ORDER` (strategies not in
    it after those that are, in the given order)."""
    rank = {n: (PAIR_ORDER.index(n) if n in PAIR_ORDER else len(PAIR_ORDER), i) for i, n in enumerate(names)}
    ordered = sorted(dict.fromkeys(names), key=lambda n: rank[n])
    return [(a, b) for i, a in enumerate(ordered) for b in ordered[i + 1 :]]


def paired_differences(
    records: Sequence[Mapping[str, Any]],
    results: Mapping[str, Any],
    measures: Sequence[str] = REPORT_MEASURES,
    *,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    pairs: Sequence[tuple[str, str]] | None = None,
) -> dict[tuple[str, str, str], PairedDifference]:
    """``(measure, A, B) -> rate_A - rate_B`` with its bootstrap interval over the rounds both
    played (:func:`vpenv.experiments.paired.paired_difference`), for every pair of
    :func:`strategy_pairs` of ``results``' strategies (or the pairs ``pairs`` of them) that both
    have a denominator (attempts, or objects poured); ``records`` are the run's round records
    (:func:`load_records`)."""
    unknown = [m for m in measures if m not in PAIRED_MEASURES]
    if unknown:
        raise ValueError(f"unknown paired measure(s) {unknown}; choose from {', '.join(PAIRED_MEASURES)}")
    cfg = results["config"]
    names = list(results["strategies"])
    if pairs is not None:
        missing = sorted({n for pair in pairs for n in pair} - set(names))
        if missing:
            raise ValueError(f"no such strategy in the results: {', '.join(missing)}")
    counts = round_counts(records, {n: cfg.get("strategy_names", {}).get(n, n) for n in names})
    out: dict[tuple[str, str, str], PairedDifference] = {}
    for measure in measures:
        event, total, _ = PAIRED_MEASURES[measure]
        for a, b in strategy_pairs(names) if pairs is None else pairs:
            rounds = sorted(set(counts[a]) & set(counts[b]))
            ca, cb = [counts[a][r] for r in rounds], [counts[b][r] for r in rounds]
            if not rounds or not sum(c[total] for c in ca) or not sum(c[total] for c in cb):
                continue
            out[(measure, a, b)] = paired_difference(
                [c[event] for c in ca],
                [c[total] for c in ca],
                [c[event] for c in cb],
                [c[total] for c in cb],
                resamples=resamples,
                seed=seed,
            )
    return out


def paper_rate(name: str, measure: str) -> float | None:
    """The paper's rate of strategy ``name`` (Tables II-III: successes or failures of a type per
    attempt); ``None`` where the paper has none."""
    if name not in PAPER_TABLE2 or measure not in ("success", *FAILURE_TYPES):
        return None
    attempts, failures, _ = PAPER_TABLE2[name]
    if measure == "success":
        return (attempts - failures) / attempts
    return PAPER_TABLE3[name][FAILURE_TYPES.index(measure)] / attempts


def paper_difference(measure: str, a: str, b: str) -> float | None:
    """The paper's ``rate_a - rate_b`` of ``measure`` (:func:`paper_rate`), ``None`` without one."""
    ra, rb = paper_rate(a, measure), paper_rate(b, measure)
    return None if ra is None or rb is None else ra - rb


def paired_verdict(measure: str, a: str, b: str, d: PairedDifference) -> Verdict | None:
    """The interval's :class:`Verdict` on the paper's direction of ``a - b`` (the sign of
    :func:`paper_difference`); ``None`` where the paper has no such difference."""
    paper = paper_difference(measure, a, b)
    if paper is None or paper == 0:
        return None
    return d.verdict(1 if paper > 0 else -1)


def points(x: float) -> str:
    """A difference of rates in percentage points, signed, one decimal."""
    return f"{100 * x:+.1f}"


def difference_ci(d: PairedDifference) -> str:
    """``+7.0 [+1.2, +12.9]``: the difference and its interval in percentage points."""
    return f"{points(d.estimate)} [{points(d.ci95[0])}, {points(d.ci95[1])}]"


def _share_of(k: int, n: int) -> str:
    return f"{k}/{n} = {_rate(k, n):.3f}"


def paired_markdown(paired: Mapping[tuple[str, str, str], PairedDifference]) -> str:
    """The paired table: per measure and pair ``A minus B``, the rounds used, A's and B's pooled
    counts, the difference [95 % bootstrap interval] in percentage points, the paper's difference
    and the verdict on the paper's direction (``-`` where the paper has none)."""
    head = "| measure | A minus B | rounds | A | B | difference, points [95% CI] | paper, points | verdict |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for (measure, a, b), d in paired.items():
        paper = paper_difference(measure, a, b)
        v = paired_verdict(measure, a, b, d)
        lines.append(
            f"| {PAIRED_MEASURES[measure][2]} | {a} minus {b} | {d.rounds} | {_share_of(d.events_a, d.attempts_a)} | "
            f"{_share_of(d.events_b, d.attempts_b)} | {difference_ci(d)} | "
            f"{'-' if paper is None else points(paper)} | {'-' if v is None else v.value} |"
        )
    return "\n".join(lines)


def bootstrap_note(paired: Mapping[tuple[str, str, str], PairedDifference]) -> str:
    """How the paired table's intervals were made (the draws, the seed, the method)."""
    d = next(iter(paired.values()), None)
    resamples = BOOTSTRAP_RESAMPLES if d is None else max(v.resamples for v in paired.values())
    seed = BOOTSTRAP_SEED if d is None else d.seed
    return (
        f"A minus B: the difference of the two pooled rates over the rounds both strategies played, in "
        f"percentage points. The 95% "
        f"intervals are percentile bootstrap intervals over rounds: {resamples} draws of the rounds with "
        f"replacement (`numpy.random.default_rng({seed})`), the same drawn rounds for A and B (paired), "
        "since a round gives every strategy the same pile and error and its attempts are not independent. "
        "Verdict, on the sign of the paper's difference (its Tables II-III, whether or not its own counts "
        "resolve it): **reproduces** = the interval excludes 0 on the paper's side, **opposite** = it excludes "
        "0 on the other side, **not resolved** = it contains 0."
    )


def attempts_line(results: Mapping[str, Any], bar: int = HEADLINE_ATTEMPTS) -> str:
    """Executed attempts per strategy and whether every strategy reaches ``bar`` of them (the bar
    for headline tables)."""
    s = results["strategies"]
    if not s:
        return "No strategy was run."
    counts = ", ".join(f"{n} {v['attempts']}" for n, v in s.items())
    fewest = min(v["attempts"] for v in s.values())
    verdict_text = (
        f"every strategy reaches the {bar} executed attempts per strategy of a headline table."
        if fewest >= bar
        else f"below the {bar} executed attempts per strategy of a headline table (the fewest, {fewest}, is "
        f"{100 * fewest / bar:.0f}% of it): preliminary tables."
    )
    return f"Executed attempts per strategy: {counts}; " + verdict_text


def registration_summary(
    records: Sequence[Mapping[str, Any]], strategy_names: Mapping[str, str]
) -> dict[str, dict[str, Any]]:
    """Per strategy (report name), the corrections the views recorded (a view's ``registration``
    entry, e.g. the alignment view's: ``outcome``, ``translation`` in m, ``rotation_deg``):
    ``views`` with one, ``outcomes`` counted (``applied``, ``rejected``, ...), and the median
    ``translation_mm`` and ``rotation_deg`` over them (``None`` without values). Strategies whose
    views recorded none are left out, so records from before corrections existed give ``{}``."""
    runner_to_name = {runner: name for name, runner in strategy_names.items()}
    found: dict[str, list[Mapping[str, Any]]] = {}
    for r in records:
        name = runner_to_name.get(r["strategy"])
        if name is None:
            continue
        for a in r["attempts"]:
            for v in a.get("views") or ():
                reg = v.get("registration")
                if isinstance(reg, Mapping) and reg.get("outcome") is not None:
                    found.setdefault(name, []).append(reg)
    out: dict[str, dict[str, Any]] = {}
    for name in strategy_names:
        regs = found.get(name)
        if not regs:
            continue
        outcomes: dict[str, int] = {}
        for reg in regs:
            outcomes[str(reg["outcome"])] = outcomes.get(str(reg["outcome"]), 0) + 1
        out[name] = {
            "views": len(regs),
            "outcomes": dict(sorted(outcomes.items())),
            "translation_mm": _median_of(regs, "translation", 1000.0),
            "rotation_deg": _median_of(regs, "rotation_deg"),
        }
    return out


def _median_of(rows: Sequence[Mapping[str, Any]], key: str, scale: float = 1.0) -> float | None:
    values = [float(row[key]) * scale for row in rows if isinstance(row.get(key), (int, float))]
    values = [x for x in values if np.isfinite(x)]
    return float(np.median(values)) if values else None


def registration_markdown(summary: Mapping[str, Mapping[str, Any]]) -> str:
    """:func:`registration_summary` as a table: views with a correction, the share of each
    outcome, the median translation and rotation of the corrections."""
    outcomes = list(dict.fromkeys(["applied", "rejected", *(o for s in summary.values() for o in s["outcomes"])]))
    head = (
        "| strategy | views with a correction | "
        + " | ".join(outcomes)
        + " | median translation, mm | median rotation, deg |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, s in summary.items():
        shares = " | ".join(
            f"{s['outcomes'].get(o, 0)} ({100 * s['outcomes'].get(o, 0) / s['views']:.0f}%)" for o in outcomes
        )
        lines.append(
            f"| {name} | {s['views']} | {shares} | {_fmt(s['translation_mm'], 1)} | {_fmt(s['rotation_deg'], 1)} |"
        )
    return "\n".join(lines)


# -- variants side by side ----------------------------------------------------------------------
#: View 3 with registration against the paper's nearest candidate, as step lists ``(ours,
#: the paper's)``: ``1-3`` vs ``first+alignment-nearest``, ``1-2-3`` vs the paper's 1-2-3.
VIEW3_VARIANTS: tuple[tuple[tuple[str, ...], tuple[str, ...]], ...] = (
    (("first", "alignment"), ("first", "alignment-nearest")),
    (("first", "smart", "alignment"), ("first", "smart-map", "alignment-nearest")),
)
#: View 2 with visibility against the map alone: ``1-2`` vs ``first+smart-map``.
VIEW2_VARIANTS: tuple[tuple[tuple[str, ...], tuple[str, ...]], ...] = ((("first", "smart"), ("first", "smart-map")),)
#: The smart view's camera height (m over the table) below which it counts as low.
LOW_CAMERA = 0.2


def variant_pairs(
    results: Mapping[str, Any], variants: Sequence[tuple[tuple[str, ...], tuple[str, ...]]]
) -> list[tuple[str, str]]:
    """The report names ``(A, B)`` of the ``variants`` (pairs of step lists) that ``results``
    has both of, matched by their steps (``1-3`` and ``first+alignment`` are the same)."""
    runners = results["config"].get("strategy_names", {})
    steps: dict[tuple[str, ...], str] = {}
    for name in results["strategies"]:
        try:
            steps.setdefault(strategy_steps(runners.get(name, name)), name)
        except ValueError:  # a name no step list spells (records of another registry)
            continue
    return [(steps[a], steps[b]) for a, b in variants if a in steps and b in steps]


def _executed(records: Sequence[Mapping[str, Any]], runner: str) -> list[Mapping[str, Any]]:
    return [a for r in records if r["strategy"] == runner for a in r["attempts"] if a["executed"]]


def _counts(s: Mapping[str, Any], kind: str) -> str:
    n = s["attempts"]
    return f"{s['failures_by_type'][kind]} ({_rate(s['failures_by_type'][kind], n):.2f})"


def view3_outcomes(attempts: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """What view 3 did in ``attempts`` (executed ones): per view 3 reached, its registration's
    ``outcome`` (``applied`` / ``rejected`` / ``kept``) or, without a registration, ``replaced``
    (it took a candidate) or ``none`` (it found none close); ``reached``, ``outcomes`` counted,
    and the median ``translation_mm`` and ``rotation_deg`` of the applied corrections."""
    outcomes: dict[str, int] = {}
    applied: list[Mapping[str, Any]] = []
    reached = 0
    for a in attempts:
        for v in _views(a, 3):
            reached += 1
            reg = v.get("registration")
            if isinstance(reg, Mapping) and reg.get("outcome") is not None:
                outcome = str(reg["outcome"])
                if outcome == "applied":
                    applied.append(reg)
            else:
                outcome = "replaced" if v.get("chosen") else "none"
            outcomes[outcome] = outcomes.get(outcome, 0) + 1
    order = ("applied", "rejected", "kept", "replaced", "none")
    return {
        "reached": reached,
        "outcomes": {k: outcomes[k] for k in (*order, *sorted(set(outcomes) - set(order))) if k in outcomes},
        "translation_mm": _median_of(applied, "translation", 1000.0),
        "rotation_deg": _median_of(applied, "rotation_deg"),
    }


def view2_outcomes(attempts: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Where view 2 looked from in ``attempts`` (executed ones): ``reached``, ``low`` (camera
    below :data:`LOW_CAMERA` over the table), ``visible`` (views with a visibility record) and
    the median ``visible_fraction`` of those (``None`` without one: the map alone measures no
    line of sight)."""
    reached = low = 0
    fractions: list[float] = []
    for a in attempts:
        for v in _views(a, 2):
            reached += 1
            height = v.get("height")
            camera = v.get("camera") or []
            z = height if isinstance(height, (int, float)) else (camera[2] if len(camera) == 3 else None)
            if z is not None and float(z) < LOW_CAMERA:
                low += 1
            vis = v.get("visibility")
            if isinstance(vis, Mapping) and isinstance(vis.get("visible"), (int, float)):
                fractions.append(float(vis["visible"]))
    finite = [x for x in fractions if np.isfinite(x)]
    return {
        "reached": reached,
        "low": low,
        "visible": len(finite),
        "visible_fraction": float(np.median(finite)) if finite else None,
    }


def _share_cell(k: int, n: int) -> str:
    return "-" if not n else f"{k}/{n} ({100 * k / n:.0f}%)"


def _outcome_cell(o: Mapping[str, Any], outcome: str, applies: bool) -> str:
    """The share of :func:`view3_outcomes` ``o``'s views with ``outcome``; ``-`` where the
    strategy's view 3 cannot have it (``applies`` false) and none had it."""
    k = o["outcomes"].get(outcome, 0)
    return _share_cell(k, o["reached"]) if applies or k else "-"


def _differences_table(paired: Mapping[tuple[str, str, str], PairedDifference]) -> str:
    head = "| A minus B | measure | rounds | A | B | difference, points [95% CI] |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for (measure, a, b), d in paired.items():
        lines.append(
            f"| {a} minus {b} | {PAIRED_MEASURES[measure][2]} | {d.rounds} | {_share_of(d.events_a, d.attempts_a)} | "
            f"{_share_of(d.events_b, d.attempts_b)} | {difference_ci(d)} |"
        )
    return "\n".join(lines)


def _pair_differences(
    records: Sequence[Mapping[str, Any]], results: Mapping[str, Any], pairs: Sequence[tuple[str, str]]
) -> dict[tuple[str, str, str], PairedDifference]:
    """The paired differences of ``pairs`` (success, ``fk``, ``grasp``), pair by pair."""
    out: dict[tuple[str, str, str], PairedDifference] = {}
    for pair in pairs:
        found = paired_differences(records, results, REPORT_MEASURES, pairs=[pair])
        out.update({key: found[key] for m in REPORT_MEASURES for key in [(m, *pair)] if key in found})
    return out


def view3_variants_markdown(records: Sequence[Mapping[str, Any]], results: Mapping[str, Any]) -> str | None:
    """View 3 by registration beside the paper's nearest candidate (:data:`VIEW3_VARIANTS`), or
    ``None`` when ``results`` lacks both strategies of every pair: per strategy the success rate,
    ``fk`` and ``grasp`` failures, attempts, what its views 3 did (:func:`view3_outcomes`) and
    the median size of the applied corrections; then the paired differences of each pair."""
    pairs = variant_pairs(results, VIEW3_VARIANTS)
    if not pairs:
        return None
    runners = results["config"].get("strategy_names", {})
    head = (
        "| strategy | view 3 | rounds | attempts | success rate [95% CI] | fk failures (per attempt) | "
        "grasp failures (per attempt) | views 3 reached | applied | rejected | kept | candidate taken | "
        "none close | applied: median translation, mm | applied: median rotation, deg |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name in dict.fromkeys(n for pair in pairs for n in pair):
        s = results["strategies"][name]
        o = view3_outcomes(_executed(records, runners.get(name, name)))
        steps = strategy_steps(runners.get(name, name))
        kind = "nearest candidate (paper)" if "alignment-nearest" in steps else "registration"
        registering = "alignment" in steps
        choosing = any(n == 3 and step != "alignment" for step, n in zip(steps, parse_strategy(steps)))
        cells = " | ".join(_outcome_cell(o, k, registering) for k in ("applied", "rejected", "kept"))
        nearest = " | ".join(_outcome_cell(o, k, choosing) for k in ("replaced", "none"))
        lines.append(
            f"| {name} | {kind} | {s['rounds']} | {s['attempts']} | {rate_ci(s)} | {_counts(s, 'fk')} | "
            f"{_counts(s, 'grasp')} | {o['reached']} | {cells} | {nearest} | {_fmt(o['translation_mm'], 1)} | "
            f"{_fmt(o['rotation_deg'], 1)} |"
        )
    paired = _pair_differences(records, results, pairs)
    return "\n".join(lines) + ("\n\n" + _differences_table(paired) if paired else "")


def view2_variants_markdown(records: Sequence[Mapping[str, Any]], results: Mapping[str, Any]) -> str | None:
    """View 2 with visibility beside the map alone (:data:`VIEW2_VARIANTS`), or ``None`` when
    ``results`` lacks both strategies: per strategy the success rate, the share of its views 2
    whose camera stood below :data:`LOW_CAMERA` and the median visible fraction
    (:func:`view2_outcomes`); then the paired differences."""
    pairs = variant_pairs(results, VIEW2_VARIANTS)
    if not pairs:
        return None
    runners = results["config"].get("strategy_names", {})
    head = (
        "| strategy | view 2 | rounds | attempts | success rate [95% CI] | views 2 reached | "
        f"camera below {LOW_CAMERA:.1f} m | median visible fraction |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name in dict.fromkeys(n for pair in pairs for n in pair):
        s = results["strategies"][name]
        o = view2_outcomes(_executed(records, runners.get(name, name)))
        kind = "map alone (paper)" if "smart-map" in strategy_steps(runners.get(name, name)) else "map and visibility"
        lines.append(
            f"| {name} | {kind} | {s['rounds']} | {s['attempts']} | {rate_ci(s)} | {o['reached']} | "
            f"{_share_cell(o['low'], o['reached'])} | {_fmt(o['visible_fraction'], 2)} |"
        )
    paired = _pair_differences(records, results, pairs)
    return "\n".join(lines) + ("\n\n" + _differences_table(paired) if paired else "")


# -- plots -------------------------------------------------------------------------------------
def _jsonl(path: Path, rows: Iterable[Mapping[str, Any]]) -> None:
    with open(path, "w") as fh:
        for row in rows:
            fh.write(json.dumps(clean_json(dict(row)), sort_keys=False) + "\n")


def trimmed(value: Any, digits: int = SHIPPED_DIGITS) -> Any:
    """``value`` (JSON data) with every float cut to ``digits`` significant digits."""
    if isinstance(value, float):
        return float(f"{value:.{digits}g}") if np.isfinite(value) else value
    if isinstance(value, Mapping):
        return {k: trimmed(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [trimmed(v, digits) for v in value]
    return value


def _jsonl_gz(path: Path, rows: Iterable[Mapping[str, Any]]) -> None:
    """``rows`` as gzipped JSON lines, floats :func:`trimmed` (no timestamp in the header, so
    the same rows give the same bytes)."""
    with open(path, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0, filename="") as fh:
        for row in rows:
            fh.write((json.dumps(trimmed(clean_json(dict(row)))) + "\n").encode())


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The rows of a JSON-lines file, plain or gzipped (``.gz``)."""
    text = gzip.decompress(path.read_bytes()).decode() if path.suffix == ".gz" else path.read_text()
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def write_outputs(
    records: Sequence[Mapping[str, Any]],
    config: ClutterConfig | Mapping[str, Any],
    out_dir: str | os.PathLike,
    *,
    protocol_name: str = "paper",
    strategies: Sequence[str] | None = None,
    run: Mapping[str, Any] | None = None,
    wall_seconds: float | None = None,
    plots: bool = True,
    pool: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write ``results.json``, ``rounds.jsonl``, ``attempts.jsonl``, ``attempts.jsonl.gz``,
    ``tables.md`` and (``plots``) ``success_rate.png`` / ``failures_by_type.png`` into
    ``out_dir``; the results dict (:func:`summarise`, with ``"files"``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = summarise(
        records,
        config,
        protocol_name=protocol_name,
        strategies=strategies,
        run=run,
        wall_seconds=wall_seconds,
        pool=pool,
    )
    ordered = _sorted_records(records, list(results["config"]["strategy_names"].values()))
    _jsonl(out / "rounds.jsonl", ({k: v for k, v in r.items() if k != "attempts"} for r in ordered))
    _jsonl(out / "attempts.jsonl", (a for r in ordered for a in r["attempts"]))
    _jsonl_gz(out / "attempts.jsonl.gz", (a for r in ordered for a in r["attempts"]))
    files = ["results.json", "rounds.jsonl", "attempts.jsonl", "attempts.jsonl.gz", "tables.md"]
    (out / "tables.md").write_text(tables_markdown(results))
    if plots:
        from vpenv.experiments.clutter_plots import plot_failures, plot_success

        plot_success(results, out / "success_rate.png")
        plot_failures(results, out / "failures_by_type.png")
        files += ["success_rate.png", "failures_by_type.png"]
    results["files"] = files
    write_json(out / "results.json", results)
    return results


def load_results(out_dir: str | os.PathLike) -> dict[str, Any]:
    """``out_dir/results.json``."""
    return json.loads((Path(out_dir) / "results.json").read_text())


def load_records(out_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The round records of a :func:`write_outputs` folder, rebuilt from ``rounds.jsonl`` and
    ``attempts.jsonl`` (or, where that is missing, ``attempts.jsonl.gz``; NaN values came back
    as ``None``)."""
    out = Path(out_dir)
    rounds = _read_jsonl(out / "rounds.jsonl")
    plain = out / "attempts.jsonl"
    attempts = _read_jsonl(plain if plain.is_file() else out / "attempts.jsonl.gz")
    by_key: dict[tuple[str, int], list[dict]] = {}
    for a in attempts:
        by_key.setdefault((a["strategy"], int(a["round"])), []).append(a)
    return [{**r, "attempts": by_key.get((r["strategy"], int(r["round"])), [])} for r in rounds]


# -- the error sweep ---------------------------------------------------------------------------
def sweep_markdown(results_by_preset: Mapping[str, Mapping[str, Any]]) -> str:
    """The sweep as markdown: success rate [95% CI] (attempts; FK failures per attempt) per
    strategy and preset."""
    presets = preset_order(results_by_preset)
    names = list(dict.fromkeys(n for p in presets for n in results_by_preset[p]["strategies"]))
    head = "| strategy | " + " | ".join(f"{p} (TCP ~{tcp_rms_mm(p):.1f} mm)" for p in presets) + " |"
    lines = [head, "|---|" + "---|" * len(presets)]
    for name in names:
        cells = []
        for p in presets:
            s = results_by_preset[p]["strategies"].get(name)
            cells.append(
                "-"
                if s is None
                else f"{rate_ci(s)} (n={s['attempts']}; FK {s['failure_rates_by_type']['fk']:.2f}/attempt)"
            )
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sweep(
    results_by_preset: Mapping[str, Mapping[str, Any]], out_dir: str | os.PathLike | None = None
) -> dict[str, Any]:
    """The error sweep of several runs (preset -> results): ``{"table": markdown, "points":
    sweep_points, "files": [...]}``; with ``out_dir``, ``sweep.png``, ``sweep.md`` and
    ``sweep.json`` are written there."""
    info: dict[str, Any] = {
        "presets": preset_order(results_by_preset),
        "table": sweep_markdown(results_by_preset),
        "points": sweep_points(results_by_preset),
        "files": [],
    }
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        from vpenv.experiments.clutter_plots import plot_sweep

        plot_sweep(results_by_preset, out / "sweep.png")
        (out / "sweep.md").write_text(info["table"] + "\n")
        info["files"] = ["sweep.png", "sweep.md", "sweep.json"]
        write_json(out / "sweep.json", {k: v for k, v in info.items() if k != "table"})
    return info


# -- what reproduces ---------------------------------------------------------------------------
__all__ = [
    "GIGA_TABLE",
    "HEADLINE_ATTEMPTS",
    "PAIRED_MEASURES",
    "PAIR_ORDER",
    "PROTOCOLS",
    "REPORT_MEASURES",
    "VIEW2_VARIANTS",
    "VIEW3_VARIANTS",
    "Protocol",
    "attempts_line",
    "bootstrap_note",
    "composed_strategy",
    "config_from_dict",
    "deterministic_view",
    "difference_ci",
    "load_records",
    "load_results",
    "paired_differences",
    "paired_markdown",
    "paired_verdict",
    "paper_difference",
    "paper_rate",
    "points",
    "protocol",
    "protocol_config",
    "registered",
    "registration_markdown",
    "registration_summary",
    "resolve_strategies",
    "round_counts",
    "runner_strategies",
    "strategy_pairs",
    "summarise",
    "summarise_strategy",
    "sweep",
    "sweep_markdown",
    "table2_markdown",
    "table3_markdown",
    "tables_markdown",
    "trimmed",
    "variant_pairs",
    "vgn_table_markdown",
    "view2_outcomes",
    "view2_variants_markdown",
    "view3_outcomes",
    "view3_variants_markdown",
    "write_outputs",
]
