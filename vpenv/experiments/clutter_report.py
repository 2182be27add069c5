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
  attempts), ``attempts.jsonl`` (one attempt record a line), ``tables.md`` and the plots
  ``success_rate.png`` / ``failures_by_type.png``; :func:`load_records` rebuilds the round
  records from the two JSONL files, so the outputs can be made again from saved records;
* :func:`sweep`: success rate against the error magnitude, one line per strategy;
* :func:`write_report`: the report (Table II + III beside the paper, the VGN/GIGA table, the
  sweep, and what reproduces, stated from the numbers).

Determinism: everything in ``results.json`` except the keys :func:`deterministic_view` strips
(``timings``, ``run``, ``seconds``, ``ms``, ``wall_s`` and ``*_ms`` / ``*_seconds``) depends on
the config and the seeds alone, not on the engine or the number of workers.

Protocols (:data:`PROTOCOLS`): ``paper`` (Sec. VI: 10 objects of 25, a random first view, the
strategies 1-2-3, 1-2, 1-3, 1) and the VGN/GIGA clutter-removal protocol ``vgn-pile`` /
``vgn-packed`` (5 objects, the fixed side view; ``fixed`` = strategy ``1``, ``smart`` = ``1-2``;
a round ends after 2 failed grasps in a row, when detection finds nothing, or when the table is
clear).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from vpenv.clutter import FAILURE_TYPES, OTHER_CAUSES, STRATEGIES, ClutterConfig, StrategyParams
from vpenv.experiments.stats import wilson_ci95
from vpenv.report_format import clean_json, format_value, write_json
from vpenv.robot import ERROR_PRESETS

#: Paper Table II: (attempts, failures, success rate) per strategy (Baxter + SR300).
PAPER_TABLE2: dict[str, tuple[int, int, float]] = {
    "1-2-3": (131, 17, 0.87),
    "1-2": (141, 31, 0.78),
    "1-3": (154, 26, 0.83),
    "1": (153, 39, 0.75),
}
#: Paper Table III: failures (fk, grasp, other) per strategy.
PAPER_TABLE3: dict[str, tuple[int, int, int]] = {
    "1-2-3": (10, 4, 3),
    "1-2": (21, 10, 0),
    "1-3": (9, 14, 3),
    "1": (28, 9, 2),
}
#: The paper's ranking of the strategies by success rate.
PAPER_ORDER: tuple[str, ...] = ("1-2-3", "1-3", "1-2", "1")
#: GIGA (Jiang et al., RSS 2021) Table I, GSR / DR in percent, as quoted in issue 13.
GIGA_TABLE: dict[str, dict[str, tuple[float, float]]] = {
    "packed": {"GPD": (35.4, 30.7), "VGN": (74.5, 79.2), "GIGA": (83.5, 84.3)},
    "pile": {"GPD": (17.7, 9.2), "VGN": (60.7, 44.0), "GIGA": (69.3, 49.8)},
}
#: Keys :func:`deterministic_view` drops wherever they are (wall-clock times, how it was run).
TIMING_KEYS = frozenset({"timings", "run", "seconds", "ms", "wall_s"})


@dataclass(frozen=True)
class Protocol:
    """How a clutter experiment is set up.

    Attributes:
        name: ``paper``, ``vgn-pile`` or ``vgn-packed``.
        strategies: report name -> the runner's strategy (:data:`vpenv.clutter.STRATEGIES`).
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
) -> ClutterConfig:
    """The :class:`ClutterConfig` of protocol ``name`` (``num_objects`` / ``layout`` ``None``:
    the protocol's; a VGN protocol refuses another layout than its own)."""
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
        seed=int(seed),
        max_empty=p.max_empty,
        max_failures_in_row=p.max_failures_in_row,
        strategy=StrategyParams(first_view=p.first_view),
    )


def runner_strategies(name: str, strategies: Sequence[str] | None = None) -> list[str]:
    """The runner's strategy names (what :func:`run_clutter` takes) of the report names
    ``strategies`` (default: all of protocol ``name``'s), e.g. ``fixed`` -> ``1``."""
    p = protocol(name)
    names = list(p.strategies) if strategies is None else list(strategies)
    unknown = [s for s in names if s not in p.strategies]
    if unknown or not names:
        raise ValueError(f"protocol {name} has the strategies {', '.join(p.strategies)}; got {names}")
    return [p.strategies[s] for s in names]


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
    if unattributed:
        out["unattributed_failures"] = unattributed
    return out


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


def _names(protocol_name: str, records: Sequence[Mapping[str, Any]], strategies: Sequence[str] | None) -> list[str]:
    p = protocol(protocol_name)
    present = {r["strategy"] for r in records}
    if strategies is None:
        return [name for name, runner in p.strategies.items() if runner in present]
    runner_strategies(protocol_name, strategies)  # validates
    return list(strategies)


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
) -> dict[str, Any]:
    """The ``results`` dict (the ``results.json`` schema, module docstring) of ``records``.

    ``strategies``: the report names in table order (default: the protocol's, those present);
    ``run``: how it was run (command, engine, workers), kept under ``"run"``;
    ``wall_seconds``: the run's wall time, kept under ``"timings"``.
    """
    cfg = config if isinstance(config, ClutterConfig) else config_from_dict(config)
    p = protocol(protocol_name)
    names = _names(protocol_name, records, strategies)
    by_runner: dict[str, list[Mapping[str, Any]]] = {}
    for r in _sorted_records(records, [p.strategies[n] for n in names]):
        by_runner.setdefault(r["strategy"], []).append(r)
    rounds = sorted({int(r["round"]) for r in records})
    results: dict[str, Any] = {
        "config": {
            **cfg.to_dict(),
            "protocol": protocol_name,
            "strategies": names,
            "strategy_names": {n: p.strategies[n] for n in names},
            "rounds": len(rounds),
            "first_round": rounds[0] if rounds else 0,
        },
        "strategies": {n: summarise_strategy(by_runner.get(p.strategies[n], [])) for n in names},
        "timings": {
            "wall_seconds": None if wall_seconds is None else float(wall_seconds),
            "strategies": {n: _timings(by_runner.get(p.strategies[n], [])) for n in names},
        },
    }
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


def _rate_ci(s: Mapping[str, Any], key: str = "success") -> str:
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
            f"| {name} | {s['rounds']} | {s['attempts']} | {s['successes']} | {s['failures']} | {_rate_ci(s)} | "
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


# -- plots -------------------------------------------------------------------------------------
def _figure(size: tuple[float, float]):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    return Figure(figsize=size, dpi=120)


def plot_success(results: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Success rate (GSR) and declutter rate by strategy with their Wilson 95% intervals; the
    paper's success rates as crosses (paper protocol)."""
    names = list(results["strategies"])
    fig = _figure((9, 3.6))
    ax_s, ax_d = fig.subplots(1, 2)
    x = np.arange(len(names))
    paper_protocol = results["config"].get("protocol", "paper") == "paper"
    for ax, key, label in ((ax_s, "success", "grasp success rate"), (ax_d, "declutter", "declutter rate")):
        rates = [results["strategies"][n][f"{key}_rate"] for n in names]
        ci = np.array([results["strategies"][n][f"{key}_ci95"] for n in names]).reshape(-1, 2)
        err = np.clip(np.vstack([np.array(rates) - ci[:, 0], ci[:, 1] - np.array(rates)]), 0.0, None) if names else None
        ax.bar(x, rates, 0.6, color="tab:blue", alpha=0.7, label="this run")
        ax.errorbar(x, rates, yerr=err, fmt="none", ecolor="k", capsize=4, label="Wilson 95% CI")
        if key == "success" and paper_protocol:
            px = [i for i, n in enumerate(names) if n in PAPER_TABLE2]
            ax.plot(px, [PAPER_TABLE2[names[i]][2] for i in px], "rx", ms=9, mew=2, label="paper (Table II)")
        ax.set_xticks(x, names)
        ax.set_ylim(0.0, 1.3)
        ax.set_yticks(np.linspace(0.0, 1.0, 6))
        ax.set_ylabel(label)
        ax.set_xlabel("strategy")
        ax.legend(fontsize=7, loc="upper center", ncol=3)
    cfg = results["config"]
    fig.suptitle(f"clutter ({cfg['protocol']}, error {cfg['error']}, {cfg['rounds']} rounds)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    return path


def plot_failures(results: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Failures by type (stacked bars: fk, grasp, other) per strategy; the paper's hatched beside
    (paper protocol)."""
    names = list(results["strategies"])
    paper_protocol = results["config"].get("protocol", "paper") == "paper"
    fig = _figure((7, 3.6))
    ax = fig.subplots()
    x = np.arange(len(names))
    width = 0.38 if paper_protocol else 0.6
    colours = {"fk": "tab:red", "grasp": "tab:orange", "other": "tab:gray"}
    bottom = np.zeros(len(names))
    paper_bottom = np.zeros(len(names))
    for i, kind in enumerate(FAILURE_TYPES):
        counts = np.array([results["strategies"][n]["failures_by_type"][kind] for n in names], dtype=float)
        ax.bar(x - (width / 2 if paper_protocol else 0), counts, width, bottom=bottom, color=colours[kind], label=kind)
        bottom += counts
        if paper_protocol:
            paper = np.array([PAPER_TABLE3[n][i] if n in PAPER_TABLE3 else 0 for n in names], dtype=float)
            ax.bar(
                x + width / 2,
                paper,
                width,
                bottom=paper_bottom,
                color=colours[kind],
                alpha=0.45,
                hatch="//",
                label=f"{kind} (paper)",
            )
            paper_bottom += paper
    ax.set_xticks(x, names)
    ax.set_xlabel("strategy" + (" (left: this run, right hatched: paper)" if paper_protocol else ""))
    ax.set_ylabel("failed grasps")
    ax.legend(fontsize=7, ncol=2)
    cfg = results["config"]
    ax.set_title(f"failures by type (error {cfg['error']})")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    return path


# -- outputs -----------------------------------------------------------------------------------
def _jsonl(path: Path, rows: Iterable[Mapping[str, Any]]) -> None:
    with open(path, "w") as fh:
        for row in rows:
            fh.write(json.dumps(clean_json(dict(row)), sort_keys=False) + "\n")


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
) -> dict[str, Any]:
    """Write ``results.json``, ``rounds.jsonl``, ``attempts.jsonl``, ``tables.md`` and (``plots``)
    ``success_rate.png`` / ``failures_by_type.png`` into ``out_dir``; the results dict
    (:func:`summarise`, with ``"files"``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = summarise(
        records, config, protocol_name=protocol_name, strategies=strategies, run=run, wall_seconds=wall_seconds
    )
    p = protocol(protocol_name)
    ordered = _sorted_records(records, [p.strategies[n] for n in results["config"]["strategies"]])
    _jsonl(out / "rounds.jsonl", ({k: v for k, v in r.items() if k != "attempts"} for r in ordered))
    _jsonl(out / "attempts.jsonl", (a for r in ordered for a in r["attempts"]))
    files = ["results.json", "rounds.jsonl", "attempts.jsonl", "tables.md"]
    (out / "tables.md").write_text(tables_markdown(results))
    if plots:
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
    ``attempts.jsonl`` (NaN values came back as ``None``)."""
    out = Path(out_dir)
    rounds = [json.loads(line) for line in (out / "rounds.jsonl").read_text().splitlines() if line.strip()]
    attempts = [json.loads(line) for line in (out / "attempts.jsonl").read_text().splitlines() if line.strip()]
    by_key: dict[tuple[str, int], list[dict]] = {}
    for a in attempts:
        by_key.setdefault((a["strategy"], int(a["round"])), []).append(a)
    return [{**r, "attempts": by_key.get((r["strategy"], int(r["round"])), [])} for r in rounds]


# -- the error sweep ---------------------------------------------------------------------------
def tcp_rms_mm(preset: str) -> float:
    """The TCP displacement a preset's joint bias gives, RMS, in mm (``1.1 joint_sigma`` m,
    :mod:`vpenv.robot.errors`); the camera-mount error comes on top of it."""
    return 1.1 * ERROR_PRESETS[preset].joint_sigma * 1000.0


def _preset_order(results_by_preset: Mapping[str, Mapping[str, Any]]) -> list[str]:
    order = list(ERROR_PRESETS)
    return sorted(results_by_preset, key=lambda k: (order.index(k) if k in order else len(order), k))


def sweep_points(results_by_preset: Mapping[str, Mapping[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Per strategy, one point per preset (in :data:`ERROR_PRESETS` order): success rate, its
    interval, FK failures per attempt, attempts."""
    points: dict[str, list[dict[str, Any]]] = {}
    for preset in _preset_order(results_by_preset):
        for name, s in results_by_preset[preset]["strategies"].items():
            points.setdefault(name, []).append(
                {
                    "preset": preset,
                    "tcp_rms_mm": tcp_rms_mm(preset),
                    "attempts": s["attempts"],
                    "success_rate": s["success_rate"],
                    "success_ci95": list(s["success_ci95"]),
                    "fk_rate": s["failure_rates_by_type"]["fk"],
                    "declutter_rate": s["declutter_rate"],
                }
            )
    return points


def sweep_markdown(results_by_preset: Mapping[str, Mapping[str, Any]]) -> str:
    """The sweep as markdown: success rate [95% CI] (attempts; FK failures per attempt) per
    strategy and preset."""
    presets = _preset_order(results_by_preset)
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
                else f"{_rate_ci(s)} (n={s['attempts']}; FK {s['failure_rates_by_type']['fk']:.2f}/attempt)"
            )
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_sweep(results_by_preset: Mapping[str, Mapping[str, Any]], path: str | os.PathLike) -> Path:
    """Success rate (Wilson 95% intervals) and FK failures per attempt against the error
    magnitude, one line per strategy."""
    points = sweep_points(results_by_preset)
    presets = _preset_order(results_by_preset)
    fig = _figure((10, 3.8))
    ax_s, ax_f = fig.subplots(1, 2)
    span = max((tcp_rms_mm(p) for p in presets), default=1.0) or 1.0
    for i, (name, pts) in enumerate(points.items()):
        offset = (i - (len(points) - 1) / 2) * 0.012 * span  # keep the error bars apart
        x = np.array([q["tcp_rms_mm"] for q in pts]) + offset
        rate = np.array([q["success_rate"] for q in pts])
        ci = np.array([q["success_ci95"] for q in pts]).reshape(-1, 2)
        yerr = np.clip(np.vstack([rate - ci[:, 0], ci[:, 1] - rate]), 0.0, None)
        ax_s.errorbar(x, rate, yerr=yerr, marker="o", capsize=3, label=name)
        ax_f.plot(x, [q["fk_rate"] for q in pts], marker="o", label=name)
    fk_top = max((q["fk_rate"] for pts in points.values() for q in pts), default=0.0)
    for ax, label, top in (
        (ax_s, "grasp success rate", 1.05),
        (ax_f, "FK failures per attempt", max(0.1, 1.15 * fk_top)),
    ):
        ax.set_xticks([tcp_rms_mm(p) for p in presets], [f"{p}\n{tcp_rms_mm(p):.1f} mm" for p in presets])
        ax.set_xlabel("error preset (TCP RMS of the joint bias)")
        ax.set_ylabel(label)
        ax.set_ylim(0.0, top)
        ax.legend(fontsize=8)
    fig.suptitle("error sweep: TCP RMS ~ 1.1 joint_sigma (vpenv.robot.errors); the camera-mount error comes on top")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    return path


def sweep(
    results_by_preset: Mapping[str, Mapping[str, Any]], out_dir: str | os.PathLike | None = None
) -> dict[str, Any]:
    """The error sweep of several runs (preset -> results): ``{"table": markdown, "points":
    sweep_points, "files": [...]}``; with ``out_dir``, ``sweep.png``, ``sweep.md`` and
    ``sweep.json`` are written there."""
    info: dict[str, Any] = {
        "presets": _preset_order(results_by_preset),
        "table": sweep_markdown(results_by_preset),
        "points": sweep_points(results_by_preset),
        "files": [],
    }
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        plot_sweep(results_by_preset, out / "sweep.png")
        (out / "sweep.md").write_text(info["table"] + "\n")
        info["files"] = ["sweep.png", "sweep.md", "sweep.json"]
        write_json(out / "sweep.json", {k: v for k, v in info.items() if k != "table"})
    return info


# -- what reproduces ---------------------------------------------------------------------------
def _overlap(a: Sequence[float], b: Sequence[float]) -> bool:
    return not (a[0] > b[1] or b[0] > a[1])


def _verdict(finding: str, agrees: bool | None, evidence: str) -> dict[str, Any]:
    return {"finding": finding, "agrees": agrees, "evidence": evidence}


def _ranking(order: Sequence[str], rates: Mapping[str, float]) -> str:
    text = f"{order[0]} {rates[order[0]]:.2f}"
    for prev, name in zip(order, order[1:]):
        text += (" = " if abs(rates[prev] - rates[name]) < 1e-12 else " > ") + f"{name} {rates[name]:.2f}"
    return text


def findings(results: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Measured comparisons of one run with the paper's findings: each ``finding``, ``agrees``
    (the measured direction is the paper's; ``None``: no paper counterpart) and ``evidence``.
    Only what the run measured is stated."""
    s = results["strategies"]
    out: list[dict[str, Any]] = []
    if results["config"].get("protocol", "paper") != "paper":
        return _vgn_findings(results)
    measured = [n for n in PAPER_ORDER if n in s and s[n]["attempts"] > 0]
    if len(measured) >= 2:
        order = sorted(measured, key=lambda n: (-s[n]["success_rate"], PAPER_ORDER.index(n)))
        paper = [n for n in PAPER_ORDER if n in measured]
        ties = len({round(s[n]["success_rate"], 12) for n in measured}) < len(measured)
        out.append(
            _verdict(
                f"ranking by success rate (paper: {' > '.join(paper)})",
                order == paper and not ties,
                "measured " + _ranking(order, {n: s[n]["success_rate"] for n in order}),
            )
        )
        best, worst = order[0], order[-1]
        out.append(
            _verdict(
                f"highest ({best}) and lowest ({worst}) success rate told apart by their 95% intervals",
                None,
                f"{best} {_rate_ci(s[best])} vs {worst} {_rate_ci(s[worst])}: intervals "
                + ("overlap" if _overlap(s[best]["success_ci95"], s[worst]["success_ci95"]) else "do not overlap"),
            )
        )
    pairs = (
        ("1-3", "1", "the alignment view (view 3)"),
        ("1-2-3", "1-2", "the alignment view after the smart view"),
        ("1-2", "1", "the smart view (view 2)"),
        ("1-2-3", "1-3", "the smart view before the alignment view"),
    )
    for a, b, what in pairs:
        if not (a in s and b in s and s[a]["attempts"] and s[b]["attempts"]):
            continue
        gain = s[a]["success_rate"] - s[b]["success_rate"]
        paper_gain = PAPER_TABLE2[a][2] - PAPER_TABLE2[b][2]
        out.append(
            _verdict(
                f"{what}: success rate {a} minus {b} (paper {paper_gain:+.2f})",
                (gain > 0) == (paper_gain > 0) if gain != 0 else False,
                f"{gain:+.2f} ({_rate_ci(s[a])} vs {_rate_ci(s[b])}; intervals "
                + ("overlap" if _overlap(s[a]["success_ci95"], s[b]["success_ci95"]) else "do not overlap")
                + ")",
            )
        )
    for a, b, kind, what in (
        ("1-3", "1", "fk", "the alignment view"),
        ("1-2-3", "1-2", "fk", "the alignment view after the smart view"),
        ("1-2", "1", "grasp", "the smart view"),
        ("1-2-3", "1-3", "grasp", "the smart view before the alignment view"),
    ):
        if not (a in s and b in s and s[a]["attempts"] and s[b]["attempts"]):
            continue
        i = FAILURE_TYPES.index(kind)
        pa, pb = PAPER_TABLE3[a][i] / PAPER_TABLE2[a][0], PAPER_TABLE3[b][i] / PAPER_TABLE2[b][0]
        ra, rb = s[a]["failure_rates_by_type"][kind], s[b]["failure_rates_by_type"][kind]
        paper_dir = "fewer" if pa < pb else "more" if pa > pb else "as many"
        ours_dir = "fewer" if ra < rb else "more" if ra > rb else "as many"
        out.append(
            _verdict(
                f"{what}: {kind} failures per attempt, {a} vs {b} (paper: {paper_dir}, "
                f"{PAPER_TABLE3[a][i]}/{PAPER_TABLE2[a][0]} = {pa:.3f} vs {PAPER_TABLE3[b][i]}/{PAPER_TABLE2[b][0]} = {pb:.3f})",
                ours_dir == paper_dir,
                f"{ours_dir}: {s[a]['failures_by_type'][kind]}/{s[a]['attempts']} = {ra:.3f} vs "
                f"{s[b]['failures_by_type'][kind]}/{s[b]['attempts']} = {rb:.3f}",
            )
        )
    if results["config"].get("error") == "none":
        fk = {n: v["failures_by_type"]["fk"] for n, v in s.items()}
        out.append(
            _verdict(
                "FK failures without any kinematic error (error preset none)",
                None,
                ", ".join(f"{n}: {k}" for n, k in fk.items())
                + " (with this preset an fk failure is an executed pose that left the true grasp although the "
                "kinematics are exact)",
            )
        )
    return out


def _vgn_findings(results: Mapping[str, Any]) -> list[dict[str, Any]]:
    s = results["strategies"]
    cfg = results["config"]
    out: list[dict[str, Any]] = []
    if "smart" in s and "fixed" in s and s["smart"]["attempts"] and s["fixed"]["attempts"]:
        for key, label in (("success", "GSR"), ("declutter", "DR")):
            a, b = s["smart"][f"{key}_rate"], s["fixed"][f"{key}_rate"]
            overlap = _overlap(s["smart"][f"{key}_ci95"], s["fixed"][f"{key}_ci95"])
            out.append(
                _verdict(
                    f"{cfg['layout']}: {label} of smart (fixed view, then the smart view) minus fixed",
                    None,
                    f"{a - b:+.3f} ({_rate_ci(s['smart'], key)} vs {_rate_ci(s['fixed'], key)}; intervals "
                    + ("overlap" if overlap else "do not overlap")
                    + ")",
                )
            )
    published = GIGA_TABLE.get(cfg["layout"], {})
    for name, v in s.items():
        if not v["attempts"] or not published:
            continue
        gsr = 100 * v["success_rate"]
        below = [m for m, (g, _) in published.items() if g > gsr]
        above = [m for m, (g, _) in published.items() if g <= gsr]
        out.append(
            _verdict(
                f"{cfg['layout']}: where {name}'s GSR falls among GIGA's published rows (different simulator and objects)",
                None,
                f"{gsr:.1f}%: at or above {', '.join(above) or 'none'}; below {', '.join(below) or 'none'}",
            )
        )
    return out


def sweep_findings(results_by_preset: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Measured across presets: the alignment view's gain (1-3 minus 1, 1-2-3 minus 1-2) at each
    error, and whether it is larger at ``medium`` (else the largest preset) than at ``none``."""
    presets = _preset_order(results_by_preset)
    out: list[dict[str, Any]] = []
    if len(presets) < 2:
        return out
    high = "medium" if "medium" in presets and presets[0] != "medium" else presets[-1]
    low = "none" if "none" in presets else presets[0]
    for a, b in (("1-3", "1"), ("1-2-3", "1-2")):
        gains = {}
        for p in presets:
            s = results_by_preset[p]["strategies"]
            if a in s and b in s and s[a]["attempts"] and s[b]["attempts"]:
                gains[p] = s[a]["success_rate"] - s[b]["success_rate"]
        if low in gains and high in gains and low != high:
            out.append(
                _verdict(
                    f"alignment gain ({a} minus {b}) larger at error {high} than at {low} "
                    "(no sweep in the paper; the paper's reading: view 3 corrects kinematic error)",
                    None,
                    ", ".join(f"{p} {g:+.2f}" for p, g in gains.items())
                    + f": {'larger' if gains[high] > gains[low] else 'not larger'} at {high}",
                )
            )
    for name in ("1", "1-3"):
        rates = {
            p: results_by_preset[p]["strategies"][name]["failure_rates_by_type"]["fk"]
            for p in presets
            if name in results_by_preset[p]["strategies"] and results_by_preset[p]["strategies"][name]["attempts"]
        }
        if len(rates) >= 2:
            values = list(rates.values())
            rising = all(x <= y for x, y in zip(values, values[1:]))
            out.append(
                _verdict(
                    f"FK failures per attempt of {name} against the error",
                    None,
                    ", ".join(f"{p} {r:.3f}" for p, r in rates.items())
                    + (": non-decreasing" if rising else ": not monotone"),
                )
            )
    return out


# -- the report --------------------------------------------------------------------------------
def _mark(agrees: bool | None) -> str:
    return "measured" if agrees is None else ("agrees" if agrees else "differs")


def _link(path: Path, report_dir: Path) -> str:
    return Path(os.path.relpath(path.resolve(), report_dir.resolve())).as_posix()


def _config_line(res: Mapping[str, Any]) -> str:
    c = res["config"]
    stops = [
        f"cleared, {c['max_same_failures']} identical failures on one object, {c['max_empty']} empty attempts in a row",
        f"{c['max_attempts'] or 3 * c['num_objects']} grasps made",
    ]
    if c.get("max_failures_in_row"):
        stops.append(f"{c['max_failures_in_row']} failed grasps in a row")
    wall = (res.get("timings") or {}).get("wall_seconds")
    run = res.get("run") or {}
    return (
        f"protocol `{c['protocol']}`, error `{c['error']}`, {c['num_objects']} objects of a pool of {c['pool_size']} "
        f"({c['objects'] or 'default mix'}, {c['split']} split), layout {c['layout']}, noise `{c['noise']}`, "
        f"detector `{c['detector']}`, first view {c['strategy']['first_view']}, seed {c['seed']}, "
        f"{c['rounds']} round(s) per strategy; a round stops when: {'; '.join(stops)}."
        + (f" Wall time {wall / 60:.1f} min" if wall is not None else "")
        + (f" on {run['workers']} worker(s) ({run.get('engine', 'local')} engine)." if run.get("workers") else ".")
    )


def write_report(
    path: str | os.PathLike,
    result_dirs: Sequence[str | os.PathLike],
    *,
    command: str | None = None,
    sweep_dir: str | os.PathLike | None = None,
) -> Path:
    """Write the report (``docs/clutter/report.md`` style) of the :func:`write_outputs` folders
    ``result_dirs`` to ``path``: the command, each run's config, Tables II + III beside the paper
    (paper protocol), the VGN/GIGA table (VGN protocols), the error sweep (several presets of a
    protocol; the figure when ``sweep_dir`` holds ``sweep.png``), the plots linked relative to the
    report, and the measured comparisons with the paper (:func:`findings`, :func:`sweep_findings`)."""
    path = Path(path)
    report_dir = path.parent
    report_dir.mkdir(parents=True, exist_ok=True)
    runs = [(Path(d), load_results(d)) for d in result_dirs]
    if not runs:
        raise ValueError("write_report needs at least one results folder")
    if command is None:
        command = next((r.get("run", {}).get("command") for _, r in runs if r.get("run", {}).get("command")), None)
    vgn_runs = [(d, r) for d, r in runs if r["config"]["protocol"] != "paper"]
    lines = ["# Clutter clearing in simulation (paper Sec. VI, Tables II-III)", ""]
    if command:
        lines += [f"Command: `{command}`", ""]
    lines += [
        "Each strategy plays the same rounds: round r has the same pile and the same kinematic/camera-mount "
        "error for every strategy (a paired design). Attempts are executed grasps; attempts that found no grasp "
        "are counted apart (`empty_attempts` in results.json). Success rates carry Wilson 95% intervals over "
        "attempts. Failures are attributed exactly from the meshes: `grasp` (the planned grasp is false once the "
        "view's misregistration is undone), `fk` (it is true, but the pose the hand reached is not), `other` "
        "(approach refused, another object knocked, or the object slipped).",
        "",
        "Paper: Baxter with an SR300 on the wrist, real objects, 10 objects per round; here: a simulated Panda in "
        "PyBullet with this project's object pool and a seeded error model, so absolute rates are not "
        "comparable; the differences between strategies are what the comparison is about.",
        "",
    ]
    for d, res in runs:
        c = res["config"]
        lines += [f"## Run: protocol `{c['protocol']}`, error `{c['error']}`", "", _config_line(res), ""]
        if c["protocol"] == "paper":
            lines += ["### Table II", "", table2_markdown(res), "", "### Table III", "", table3_markdown(res), ""]
        else:
            lines += ["### Counts", "", table2_markdown(res), "", table3_markdown(res), ""]
        for name in ("success_rate.png", "failures_by_type.png"):
            if (d / name).is_file():
                lines.append(f"![{name}]({_link(d / name, report_dir)})")
        lines += ["", f"Data: `{_link(d / 'results.json', report_dir)}`, `attempts.jsonl`, `rounds.jsonl`.", ""]
    if vgn_runs:
        lines += [
            "## VGN/GIGA clutter removal",
            "",
            vgn_table_markdown([r for _, r in vgn_runs]),
            "",
            VGN_NOTE,
            "",
        ]
    groups: dict[str, dict[str, Mapping[str, Any]]] = {}
    for _, res in runs:
        groups.setdefault(res["config"]["protocol"], {})[res["config"]["error"]] = res
    swept = {p: g for p, g in groups.items() if len(g) >= 2}
    for p, g in swept.items():
        lines += [f"## Error sweep (protocol `{p}`)", "", sweep_markdown(g), ""]
        if sweep_dir is not None and (Path(sweep_dir) / "sweep.png").is_file():
            lines += [f"![sweep]({_link(Path(sweep_dir) / 'sweep.png', report_dir)})", ""]
    lines += [
        "## What reproduces",
        "",
        "Stated from the numbers above: **agrees** / **differs** = the measured direction is / is not the "
        "paper's; **measured** = no counterpart in the paper, the measurement alone. Differences whose 95% "
        "intervals overlap are not resolved by this many attempts.",
        "",
    ]
    for _, res in runs:
        c = res["config"]
        lines += [f"### protocol `{c['protocol']}`, error `{c['error']}`", ""]
        items = findings(res)
        lines += [f"- **{_mark(v['agrees'])}** - {v['finding']}: {v['evidence']}" for v in items] or [
            "- nothing to compare (fewer than two strategies with attempts)"
        ]
        lines.append("")
    for p, g in swept.items():
        items = sweep_findings(g)
        if items:
            lines += [f"### error sweep, protocol `{p}`", ""]
            lines += [f"- **{_mark(v['agrees'])}** - {v['finding']}: {v['evidence']}" for v in items]
            lines.append("")
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path


__all__ = [
    "GIGA_TABLE",
    "PAPER_ORDER",
    "PAPER_TABLE2",
    "PAPER_TABLE3",
    "PROTOCOLS",
    "Protocol",
    "config_from_dict",
    "deterministic_view",
    "findings",
    "load_records",
    "load_results",
    "plot_failures",
    "plot_success",
    "plot_sweep",
    "protocol",
    "protocol_config",
    "runner_strategies",
    "summarise",
    "summarise_strategy",
    "sweep",
    "sweep_findings",
    "sweep_markdown",
    "sweep_points",
    "table2_markdown",
    "table3_markdown",
    "tables_markdown",
    "vgn_table_markdown",
    "write_outputs",
    "write_report",
]
