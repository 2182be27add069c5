"""What the clutter experiment shows, stated from the numbers, and its report.

:func:`findings` (one run), :func:`sweep_findings` (across error presets) compare the measured
results with the paper's findings. Each item has a ``verdict``: a :class:`Verdict`
(``reproduces`` / ``opposite`` / ``not resolved``) for each of the paper's claims
(:data:`PAPER_CLAIMS`), computed from the paired bootstrap intervals over rounds
(:func:`vpenv.experiments.clutter_report.paired_differences`), or ``None`` (shown as
``measured``) where the paper has no counterpart; and its evidence, never a conclusion the
numbers do not carry.
:func:`write_report` writes ``docs/clutter/report.md``-style markdown from result folders
(:func:`vpenv.experiments.clutter_report.write_outputs`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from vpenv.experiments.clutter_numbers import PAPER_ORDER, preset_order
from vpenv.experiments.clutter_report import (
    GIGA_TABLE,
    REPORT_MEASURES,
    VGN_NOTE,
    attempts_line,
    bootstrap_note,
    difference_ci,
    load_records,
    load_results,
    paired_differences,
    paired_markdown,
    paper_difference,
    points,
    rate_ci,
    registration_markdown,
    registration_summary,
    sweep_markdown,
    table2_markdown,
    table3_markdown,
    vgn_table_markdown,
    view2_variants_markdown,
    view3_variants_markdown,
)
from vpenv.experiments.paired import PairedDifference, Verdict, combined_verdict
from vpenv.robot import ERROR_PRESETS


def _item(finding: str, verdict: Verdict | None, evidence: str) -> dict[str, Any]:
    """One finding: its ``verdict`` (:class:`Verdict`; ``None``: no paper claim, the measurement
    alone) and its ``evidence``."""
    return {"finding": finding, "verdict": verdict, "evidence": evidence}


def _ranking(order: Sequence[str], rates: Mapping[str, float]) -> str:
    text = f"{order[0]} {rates[order[0]]:.2f}"
    for prev, name in zip(order, order[1:]):
        text += (" = " if abs(rates[prev] - rates[name]) < 1e-12 else " > ") + f"{name} {rates[name]:.2f}"
    return text


def _part(measure: str, a: str, b: str, d: PairedDifference) -> str:
    """``1-2-3 minus 1: +7.0 [+1.2, +12.9] points over 16 rounds (113/250 vs 85/224; paper +12.5)``."""
    paper = paper_difference(measure, a, b)
    return (
        f"{a} minus {b}: {difference_ci(d)} points over {d.rounds} rounds ({d.events_a}/{d.attempts_a} vs "
        f"{d.events_b}/{d.attempts_b}" + ("" if paper is None else f"; paper {points(paper)}") + ")"
    )


#: The paper's claims about Tables II-III (Sec. VI), each a set of pairs ``(measure, A, B)`` and
#: the claimed sign of ``rate_A - rate_B``: a claim of several pairs holds when each does.
PAPER_CLAIMS: tuple[tuple[str, tuple[tuple[str, str, str], ...], int], ...] = (
    ("success rate of 1-2-3 above that of 1", (("success", "1-2-3", "1"),), 1),
    ("success rate of 1-3 above that of 1 (the alignment view)", (("success", "1-3", "1"),), 1),
    ("success rate of 1-2 above that of 1 (the smart view)", (("success", "1-2", "1"),), 1),
    (
        "success rate of 1-2-3 the highest",
        (("success", "1-2-3", "1-3"), ("success", "1-2-3", "1-2"), ("success", "1-2-3", "1")),
        1,
    ),
    (
        "fk failures per attempt of 1-3 and 1-2-3 below those of 1 and 1-2 (the alignment view corrects "
        "kinematic error)",
        (("fk", "1-3", "1-2"), ("fk", "1-3", "1"), ("fk", "1-2-3", "1-2"), ("fk", "1-2-3", "1")),
        -1,
    ),
)


def claim_findings(paired: Mapping[tuple[str, str, str], PairedDifference]) -> list[dict[str, Any]]:
    """The verdict of each of :data:`PAPER_CLAIMS` from the paired intervals ``paired``
    (:func:`vpenv.experiments.clutter_report.paired_differences`), on the pairs measured (a claim
    none of whose pairs was measured is left out; one measured only in part says which part)."""
    out: list[dict[str, Any]] = []
    for finding, pairs, direction in PAPER_CLAIMS:
        measured = [(key, paired[key]) for key in pairs if key in paired]
        if not measured:
            continue
        verdicts = [d.verdict(direction) for _, d in measured]
        missing = [f"{key[1]} minus {key[2]}" for key in pairs if key not in paired]
        evidence = "; ".join(
            f"{_part(m, a, b, d)} {v.value}" if len(measured) > 1 else _part(m, a, b, d)
            for ((m, a, b), d), v in zip(measured, verdicts)
        )
        if missing:
            evidence += f" (not measured: {', '.join(missing)})"
        out.append(_item(finding, combined_verdict(verdicts), evidence))
    return out


def findings(
    results: Mapping[str, Any], paired: Mapping[tuple[str, str, str], PairedDifference] | None = None
) -> list[dict[str, Any]]:
    """Measured comparisons of one run with the paper's findings: each ``finding``, ``verdict``
    (:class:`Verdict` of a paper claim from the paired bootstrap intervals ``paired``,
    :func:`vpenv.experiments.clutter_report.paired_differences` of the run's records; ``None``:
    no paper counterpart, the measurement alone) and ``evidence``. Without ``paired`` no claim
    is judged. Only what the run measured is stated."""
    s = results["strategies"]
    paired = paired or {}
    if results["config"].get("protocol", "paper") != "paper":
        return _vgn_findings(results, paired)
    out = claim_findings(paired)
    measured = [n for n in PAPER_ORDER if n in s and s[n]["attempts"] > 0]
    if len(measured) >= 2:
        order = sorted(measured, key=lambda n: (-s[n]["success_rate"], PAPER_ORDER.index(n)))
        paper = [n for n in PAPER_ORDER if n in measured]
        out.append(
            _item(
                f"ranking by success rate, point estimates (paper: {' > '.join(paper)})",
                None,
                "measured " + _ranking(order, {n: s[n]["success_rate"] for n in order}),
            )
        )
    if results["config"].get("error") == "none":
        fk = {n: v["failures_by_type"]["fk"] for n, v in s.items()}
        out.append(
            _item(
                "FK failures without any kinematic error (error preset none)",
                None,
                ", ".join(f"{n}: {k}" for n, k in fk.items())
                + " (with this preset an fk failure is an executed pose that left the true grasp although the "
                "kinematics are exact)",
            )
        )
    return out + (_diagnostic_findings(s) if len(measured) >= 2 else [])


def _share(d: Mapping[str, Any] | None) -> str:
    return "-" if not d else f"{d['successes']}/{d['attempts']} = {d['success_rate']:.2f}"


def _diagnostic_findings(s: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Measured lines from :func:`vpenv.experiments.clutter_report.diagnostics` (why the views
    help or not)."""
    diag = {n: v["diagnostics"] for n, v in s.items() if v.get("attempts") and v.get("diagnostics")}
    if not diag:  # results written before the diagnostics existed
        return []
    out: list[dict[str, Any]] = []
    errors = {n: d.get("median_pose_error_mm") for n, d in diag.items()}
    if any(e is not None for e in errors.values()):
        out.append(
            _item(
                "median distance of the executed grasp from the intended one (what the error does to a grasp; "
                "the alignment view should shrink it)",
                None,
                ", ".join(f"{n}: {e:.1f} mm" for n, e in errors.items() if e is not None),
            )
        )
    out.append(
        _item(
            "intended grasp true on the meshes / executed grasp true on the meshes",
            None,
            ", ".join(f"{n}: {d['intended_true_rate']:.2f} / {d['executed_true_rate']:.2f}" for n, d in diag.items()),
        )
    )
    for n, d in diag.items():
        if "view3_registered" in d:
            replaced = d.get("view3_replaced") or {}
            out.append(
                _item(
                    f"{n}: success when the alignment view registered the grasp (moved it by the correction "
                    "of its cloud, the score kept) vs when it kept the grasp planned so far (the correction "
                    "rejected, the moved grasp not plannable, or the view not reached)",
                    None,
                    f"registered {_share(d['view3_registered'])}, kept {_share(d['view3_kept'])}"
                    + (f", replaced by another grasp {_share(replaced)}" if replaced.get("attempts") else ""),
                )
            )
        elif "view3_replaced" in d:
            out.append(
                _item(
                    f"{n}: success when the alignment view replaced the grasp by its closest candidate vs when "
                    "it found none close and kept the grasp planned so far",
                    None,
                    f"replaced {_share(d['view3_replaced'])}, kept {_share(d['view3_kept'])}",
                )
            )
        if "view2_camera_low" in d:
            out.append(
                _item(
                    f"{n}: success with the smart view's camera below vs at or above 0.2 m over the table",
                    None,
                    f"below {_share(d['view2_camera_low'])}, above {_share(d['view2_camera_high'])}",
                )
            )
    return out


def _vgn_findings(
    results: Mapping[str, Any], paired: Mapping[tuple[str, str, str], PairedDifference]
) -> list[dict[str, Any]]:
    s = results["strategies"]
    cfg = results["config"]
    out: list[dict[str, Any]] = []
    if "smart" in s and "fixed" in s and s["smart"]["attempts"] and s["fixed"]["attempts"]:
        for key, label in (("success", "GSR"), ("declutter", "DR")):
            d = paired.get((key, "smart", "fixed"))
            a, b = s["smart"][f"{key}_rate"], s["fixed"][f"{key}_rate"]
            interval = (
                "no round records, no interval"
                if d is None
                else f"{difference_ci(d)} points over {d.rounds} rounds, paired bootstrap over rounds"
            )
            out.append(
                _item(
                    f"{cfg['layout']}: {label} of smart (fixed view, then the smart view) minus fixed",
                    None,
                    f"{interval} ({rate_ci(s['smart'], key)} vs {rate_ci(s['fixed'], key)}; "
                    f"point difference {100 * (a - b):+.1f} points)",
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
            _item(
                f"{cfg['layout']}: where {name}'s GSR falls among GIGA's published rows (different simulator and objects)",
                None,
                f"{gsr:.1f}%: at or above {', '.join(above) or 'none'}; below {', '.join(below) or 'none'}",
            )
        )
    return out


def sweep_findings(results_by_preset: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Measured across presets: the alignment view's gain (1-3 minus 1, 1-2-3 minus 1-2) at each
    error, and whether it is larger at ``medium`` (else the largest preset) than at ``none``."""
    presets = preset_order(results_by_preset)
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
                _item(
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
                _item(
                    f"FK failures per attempt of {name} against the error",
                    None,
                    ", ".join(f"{p} {r:.3f}" for p, r in rates.items())
                    + (": non-decreasing" if rising else ": not monotone"),
                )
            )
    return out


# -- the report --------------------------------------------------------------------------------


def _mark(verdict: Verdict | None) -> str:
    return "measured" if verdict is None else verdict.value


def _bullets(items: Sequence[Mapping[str, Any]]) -> list[str]:
    return [f"- **{_mark(v['verdict'])}** - {v['finding']}: {v['evidence']}" for v in items]


def run_records(out_dir: str | os.PathLike) -> list[dict[str, Any]] | None:
    """The round records of a :func:`write_outputs` folder (:func:`load_records`), ``None`` when it
    holds no ``rounds.jsonl``."""
    return load_records(out_dir) if (Path(out_dir) / "rounds.jsonl").is_file() else None


def run_paired(
    records: Sequence[Mapping[str, Any]] | None, results: Mapping[str, Any]
) -> dict[tuple[str, str, str], PairedDifference]:
    """The paired differences of a run's round records (success, ``fk`` and ``grasp`` rates; the
    VGN protocols also the declutter rate); empty without records."""
    if records is None:
        return {}
    measures = REPORT_MEASURES if results["config"]["protocol"] == "paper" else (*REPORT_MEASURES, "declutter")
    return paired_differences(records, results, measures)


def _strategy_names(results: Mapping[str, Any]) -> dict[str, str]:
    return {n: results["config"].get("strategy_names", {}).get(n, n) for n in results["strategies"]}


def _link(path: Path, report_dir: Path) -> str:
    return Path(os.path.relpath(path.resolve(), report_dir.resolve())).as_posix()


def _pool_words(c: Mapping[str, Any]) -> str:
    """The pool a config names, in words (:func:`vpenv.clutter.rounds.make_pool`)."""
    if c.get("objects") is None:
        return f"the fitting pool: boxes, cylinders and meshes at most {c.get('fit_width', 0.07) * 100:.0f} cm across"
    if c["objects"] == "default":
        return f"the pile's default mix, {c['split']} split"
    return f"{c['objects']}, {c['split']} split"


def _pool_fit(res: Mapping[str, Any]) -> str:
    """How many of the pool fit the hand's opening (``results["pool"]``), in words."""
    pool = res.get("pool")
    if not pool:
        return ""
    wide = pool.get("too_wide") or []
    return (
        f" The pool holds {pool['objects']} object(s); {pool['fit']} of them fit the hand's "
        f"{pool['opening'] * 100:.0f} cm opening across their middle extent"
        + (f" (too wide, kept: {', '.join(wide[:10])}{', ...' if len(wide) > 10 else ''})." if wide else ".")
    )


def _config_line(res: Mapping[str, Any]) -> str:
    c = res["config"]
    stops = [
        f"cleared, {c['max_same_failures']} identical failures on one object, {c['max_empty']} empty attempts in a row",
        f"{c['max_attempts'] or 3 * c['num_objects']} grasps made in the round",
    ]
    if c.get("max_failures_in_row"):
        stops.append(f"{c['max_failures_in_row']} failed grasps in a row")
    wall = (res.get("timings") or {}).get("wall_seconds")
    run = res.get("run") or {}
    return (
        f"protocol `{c['protocol']}`, error `{c['error']}`, {c['num_objects']} objects of a pool of {c['pool_size']} "
        f"({_pool_words(c)}), layout {c['layout']}, noise `{c['noise']}`, "
        f"detector `{c['detector']}`, first view {c['strategy']['first_view']}, seed {c['seed']}, "
        f"{c['rounds']} round(s) per strategy; a round stops when: {'; '.join(stops)}."
        + (f" Wall time {wall / 60:.1f} min" if wall is not None else "")
        + (f" on {run['workers']} worker(s) ({run.get('engine', 'local')} engine)." if run.get("workers") else ".")
        + (
            f" {run['resumed_rounds']} round(s) were read back from an earlier, interrupted run."
            if run.get("resumed_rounds")
            else ""
        )
        + _pool_fit(res)
        + _steps_note(c)
    )


def _steps_note(config: Mapping[str, Any]) -> str:
    """What a run made before the views' options existed played (its 1-2 and 1-3 are today's
    ``first+smart-map`` and ``first+alignment-nearest``)."""
    strategy = config.get("strategy") or {}
    if "align_mode" in strategy or "smart_visibility" in strategy:
        return ""
    return (
        " Made before view 2 checked visibility and view 3 registered: its views 2 and 3 are the paper's, today's "
        "steps `smart-map` and `alignment-nearest`."
    )


#: What the variants' sections say (:func:`_variant_sections`).
VIEW3_NOTE = (
    "The alignment view (step `alignment`, in 1-3 and 1-2-3) registers the cloud it sees onto the one the "
    "grasp was chosen on and moves the grasp by that correction, keeping its score; the paper's view 3 (step "
    "`alignment-nearest`) takes the plannable candidate closest to the grasp, unscored. Per strategy over its "
    "executed attempts: the views 3 reached and what each did (a correction applied, rejected, or kept "
    "because the moved grasp was not plannable; the paper's takes a candidate or finds none close), the median "
    "size of the applied corrections at the grasp centre; then the paired differences over rounds "
    "(percentage points, 95% bootstrap intervals as above)."
)
VIEW2_NOTE = (
    "Visibility goes beyond the paper: its smart view ranks the directions by the viewpoint map alone (step "
    "`smart-map`); the step `smart` (in 1-2 and 1-2-3) tries only cameras at least 0.2 m above the table and "
    "ranks them by the map and the target's line of sight through the cloud seen so far. Per strategy over its "
    "executed attempts: the views 2 reached, the share whose camera stood below 0.2 m, and the median fraction "
    "of the target's samples in line of sight from the chosen camera (the map alone measures none: `-`); then "
    "the paired differences over rounds."
)


def _variant_sections(records: Sequence[Mapping[str, Any]] | None, res: Mapping[str, Any]) -> list[str]:
    """The sections that set a view's variants side by side (view 3: registration vs the paper's
    nearest candidate; view 2: visibility vs the map alone) when the run played both of a pair
    and has its round records."""
    if records is None:
        return []
    lines: list[str] = []
    view3 = view3_variants_markdown(records, res)
    if view3 is not None:
        lines += ["### View 3: registration vs the paper's nearest candidate", "", VIEW3_NOTE, "", view3, ""]
    view2 = view2_variants_markdown(records, res)
    if view2 is not None:
        lines += ["### View 2: visibility vs the map alone", "", VIEW2_NOTE, "", view2, ""]
    return lines


def write_report(
    path: str | os.PathLike,
    result_dirs: Sequence[str | os.PathLike],
    *,
    command: str | None = None,
    sweep_dir: str | os.PathLike | None = None,
    rebuilt_with: str | None = None,
) -> Path:
    """Write the report (``docs/clutter/report.md`` style) of the :func:`write_outputs` folders
    ``result_dirs`` to ``path``: the command, each run's config, its attempts per strategy against
    the headline bar, Tables II + III beside the paper (paper protocol), the VGN/GIGA table (VGN
    protocols), the paired differences with their bootstrap intervals over rounds (from the
    folders' round records), the error sweep (several presets of a protocol; the figure when
    ``sweep_dir`` holds ``sweep.png``), the plots linked relative to the report, and the verdicts
    on the paper's claims (:func:`findings`, :func:`sweep_findings`). ``rebuilt_with``: the
    command that rebuilt the report from saved folders, stated under the run's command."""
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
    if rebuilt_with:
        lines += [f"Rebuilt from the saved data folders, without running a round: `{rebuilt_with}`", ""]
    lines += [
        "Each strategy plays the same rounds: round r has the same pile and the same kinematic/camera-mount "
        "error for every strategy (a paired design). Attempts are executed grasps; attempts that found no grasp "
        "are counted apart (`empty_attempts` in results.json). Success rates carry Wilson 95% intervals over "
        "attempts, which treat the attempts as independent; the paired differences between strategies resample "
        "whole rounds instead. Failures are attributed exactly from the meshes: `grasp` (the planned grasp is false once the "
        "view's misregistration is undone), `fk` (it is true, but the pose the hand reached is not), `other` "
        "(approach refused, another object knocked, or the object slipped).",
        "",
        "Paper: Baxter with an SR300 on the wrist, real objects, 10 objects per round; here: a simulated Panda in "
        "PyBullet with this project's object pool and a seeded error model, so absolute rates are not "
        "comparable; the differences between strategies are what the comparison is about.",
        "",
    ]
    records = {d: run_records(d) for d, _ in runs}
    paired = {d: run_paired(records[d], res) for d, res in runs}
    for d, res in runs:
        c = res["config"]
        lines += [f"## Run: protocol `{c['protocol']}`, error `{c['error']}`", "", _config_line(res), ""]
        lines += [attempts_line(res), ""]
        if c["protocol"] == "paper":
            lines += ["### Table II", "", table2_markdown(res), "", "### Table III", "", table3_markdown(res), ""]
        else:
            lines += ["### Counts", "", table2_markdown(res), "", table3_markdown(res), ""]
        if paired[d]:
            lines += ["### Paired differences", "", bootstrap_note(paired[d]), "", paired_markdown(paired[d]), ""]
        elif len(res["strategies"]) >= 2:
            lines += ["This folder holds no round records (`rounds.jsonl`): no paired intervals, no verdicts.", ""]
        corrections = registration_summary(records[d] or [], _strategy_names(res))
        if corrections:
            lines += [
                "### View corrections",
                "",
                "The corrections the views recorded (the alignment view's registration of the target's cloud): "
                "how often each was applied or rejected, and their median size.",
                "",
                registration_markdown(corrections),
                "",
            ]
        lines += _variant_sections(records[d], res)
        for name in ("success_rate.png", "failures_by_type.png"):
            if (d / name).is_file():
                lines.append(f"![{name}]({_link(d / name, report_dir)})")
        kept = [f for f in ("results.json", "attempts.jsonl.gz", "rounds.jsonl", "tables.md") if (d / f).is_file()]
        lines += ["", "Data: " + ", ".join(f"`{_link(d / f, report_dir)}`" for f in kept) + ".", ""]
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
        "Each of the paper's claims about Tables II-III judged by the paired bootstrap intervals of the "
        "differences (the tables above): **reproduces** = every interval of the claim excludes 0 on the "
        "paper's side; **opposite** = one excludes 0 on the other side; **not resolved** = otherwise (an "
        "interval contains 0: this many rounds cannot tell). The intervals are 95% each, not simultaneous. "
        "**measured** = no counterpart in the paper, the measurement alone.",
        "",
    ]
    for d, res in runs:
        c = res["config"]
        lines += [f"### protocol `{c['protocol']}`, error `{c['error']}`", ""]
        lines += _bullets(findings(res, paired[d])) or [
            "- nothing to compare (fewer than two strategies with attempts)"
        ]
        lines.append("")
    for p, g in swept.items():
        items = sweep_findings(g)
        if items:
            lines += [f"### error sweep, protocol `{p}`", ""]
            lines += _bullets(items)
            lines.append("")
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path


def result_folders(data_dir: str | os.PathLike) -> list[Path]:
    """The :func:`write_outputs` folders of ``data_dir``: the folder itself when it holds
    ``results.json``, else its sub-folders that do (one per error preset of a sweep), by protocol
    and in :data:`vpenv.robot.ERROR_PRESETS` order. None raises ``ValueError``."""
    root = Path(data_dir)
    if (root / "results.json").is_file():
        return [root]
    found = {d: load_results(d) for d in sorted(root.iterdir()) if (d / "results.json").is_file()}
    if not found:
        raise ValueError(f"{root} holds no results.json, nor do its sub-folders")
    protocols = list(dict.fromkeys(res["config"]["protocol"] for res in found.values()))
    presets = list(ERROR_PRESETS)

    def key(d: Path) -> tuple[int, int, str]:
        c = found[d]["config"]
        return (
            protocols.index(c["protocol"]),
            presets.index(c["error"]) if c["error"] in presets else len(presets),
            d.name,
        )

    return sorted(found, key=key)


def rebuild_report(data_dir: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Write the report of the saved folders of ``data_dir`` (:func:`result_folders`; the sweep
    figure when ``data_dir`` holds ``sweep.png``) to ``path`` from their files alone: no round
    is run."""
    root = Path(data_dir)
    sweep_dir = root if (root / "sweep.png").is_file() else None
    rebuilt = f"python -m vpenv.experiments.clutter_findings {Path(data_dir).as_posix()} {Path(path).as_posix()}"
    return write_report(path, result_folders(root), sweep_dir=sweep_dir, rebuilt_with=rebuilt)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m vpenv.experiments.clutter_findings DATA_DIR REPORT``: :func:`rebuild_report`."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(
        prog="python -m vpenv.experiments.clutter_findings",
        description="Rebuild the clutter report from saved result folders (results.json, rounds.jsonl, "
        "attempts.jsonl or attempts.jsonl.gz) without running a round.",
    )
    parser.add_argument("data_dir", help="a result folder, or a folder of them (one per error preset)")
    parser.add_argument("report", help="the report to write, e.g. docs/clutter/report.md")
    args = parser.parse_args(argv)
    try:
        out = rebuild_report(args.data_dir, args.report)
    except (ValueError, OSError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
