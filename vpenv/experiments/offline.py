"""The paper's offline experiment (Sec. V-B): Table I and Figs. 4-6, in simulation.

For each object set (``boxes``, ``cylinders``; test split unless told otherwise) every policy (random, head-on,
smart, accuracy-map, oracle) runs on the same seeded episodes through
:func:`vpenv.experiments.evaluate.evaluate_policies`. This module turns those results into the
paper's artefacts and sets every number beside the paper's:

* Table I: true positives and positives totalled over episodes, accuracy averaged over the
  episodes (views) that had positives (the paper's "averaged over all viewpoints and objects");
  also the pooled accuracy, mean reward with its 95% CI, and top-n accuracy at n = 1, 10, 50;
* Fig. 4: the viewpoint maps used by the smart policy;
* Figs. 5-6: per set, (a) score histograms of the positives, smart vs random, (b) top-n
  accuracy against n for smart, head-on and random (accuracy-map and oracle as thin lines);
* ``results.json`` (everything, incl. per-episode records) and ``report.md`` (the tables and a
  verdict on each of the paper's findings, docs/DESIGN.md section 9, with the thresholds used).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vpenv.execution import Engine, as_engine
from vpenv.experiments.evaluate import evaluate_policies
from vpenv.maps.compare import compare_maps as map_difference
from vpenv.report_format import format_value

POLICIES: tuple[str, ...] = ("random", "head-on", "smart", "accuracy-map", "oracle")
OBJECT_SETS: tuple[str, ...] = ("boxes", "cylinders")
REPORT_TOPN: tuple[int, ...] = (1, 10, 50)

#: Paper Table I: (true positives, positives, accuracy) per set and policy.
PAPER_TABLE1: dict[str, dict[str, tuple[int, int, float]]] = {
    "boxes": {"smart": (5448, 6123, 0.89), "head-on": (1923, 2206, 0.87), "random": (1312, 1424, 0.92)},
    "cylinders": {"smart": (13834, 17150, 0.80), "head-on": (14291, 18112, 0.79), "random": (2155, 2754, 0.78)},
}

#: Thresholds of the verdicts in the report (stated there too).
TP_RATIO_REPRODUCES = 2.0  # smart finds at least 2x random's true positives (paper: ~4x, ~6x)
HEAD_ON_POOR = 0.6  # boxes: head-on TP below 60% of smart's
HEAD_ON_CLOSE = 0.7  # cylinders: head-on TP within 70%..1/0.7 of smart's
MAP_SHAPE_CHANGE = 0.3  # rad between best views, or map correlation below 0.8


def pooled_topn(records: Sequence[Mapping], max_n: int) -> np.ndarray:
    """Accuracy of the ``n`` highest-scoring positives pooled over all episodes, n = 1..max_n.

    This is the other reading of the paper's Fig. 5b ("we detected a large number of grasps
    over all objects ... ranked them by the score ... accuracy over the top n"); entries past
    the number of pooled positives are NaN.
    """
    scores = np.concatenate([np.asarray(r["ranked_scores"], float) for r in records] or [np.zeros(0)])
    labels = np.concatenate([np.asarray(r["ranked_labels"], bool) for r in records] or [np.zeros(0, bool)])
    order = np.argsort(-scores, kind="stable")
    hits = np.cumsum(labels[order])
    n = np.arange(1, max_n + 1)
    out = np.full(max_n, np.nan)
    valid = n <= len(order)
    out[valid] = hits[n[valid] - 1] / n[valid]
    return out


def _ratio(a: float, b: float) -> float:
    return float(a / b) if b else math.inf if a else math.nan


def assess(
    results: Mapping[str, Mapping],
    maps_info: Mapping[str, Mapping] | None = None,
    nb_info: Mapping[str, Mapping] | None = None,
) -> list[dict[str, Any]]:
    """Verdicts on the paper's findings (docs/DESIGN.md section 9) from the per-set results.

    Each verdict: ``finding``, ``reproduces`` (bool or ``None`` when not measurable), ``evidence``.
    """
    verdicts: list[dict[str, Any]] = []

    def pol(s: str, name: str) -> Mapping | None:
        return results.get(s, {}).get("policies", {}).get(name)

    for s, paper_ratio in (("boxes", 4.2), ("cylinders", 6.4)):
        smart, rand = pol(s, "smart"), pol(s, "random")
        if smart is None or rand is None:
            continue
        ratio = _ratio(smart["true_positives"], rand["true_positives"])
        verdicts.append(
            {
                "finding": f"{s}: smart views find several times the true positives of random views (paper {paper_ratio:.1f}x)",
                "reproduces": bool(ratio >= TP_RATIO_REPRODUCES),
                "evidence": f"smart {smart['true_positives']} vs random {rand['true_positives']} TPs = {ratio:.2f}x (threshold {TP_RATIO_REPRODUCES}x)",
            }
        )
        s_lo, s_hi = smart["reward_ci95"]
        r_lo, r_hi = rand["reward_ci95"]
        verdicts.append(
            {
                "finding": f"{s}: smart's mean reward (top-10 accuracy) above random's, 95% CIs not overlapping",
                "reproduces": bool(s_lo > r_hi),
                "evidence": f"smart {smart['mean_reward']:.3f} [{s_lo:.3f}, {s_hi:.3f}] vs random {rand['mean_reward']:.3f} [{r_lo:.3f}, {r_hi:.3f}]",
            }
        )
        s1, s50 = smart["topn_accuracy"].get("1"), smart["topn_accuracy"].get("50")
        r1, r50 = rand["topn_accuracy"].get("1"), rand["topn_accuracy"].get("50")
        if None not in (s1, s50, r1, r50):
            verdicts.append(
                {
                    "finding": f"{s}: random's top-n accuracy falls off as n grows; smart's holds up better",
                    "reproduces": bool((r1 - r50) > (s1 - s50) and s50 > r50),
                    "evidence": f"top-1 -> top-50: smart {s1:.3f} -> {s50:.3f}, random {r1:.3f} -> {r50:.3f}",
                }
            )
        oracle = pol(s, "oracle")
        if oracle is not None:
            others = {n: p["mean_reward"] for n, p in results[s]["policies"].items() if n != "oracle"}
            verdicts.append(
                {
                    "finding": f"{s}: the oracle (best view in hindsight) bounds every policy",
                    "reproduces": bool(all(oracle["mean_reward"] >= v - 1e-12 for v in others.values())),
                    "evidence": f"oracle {oracle['mean_reward']:.3f}; "
                    + ", ".join(f"{n} {v:.3f}" for n, v in others.items()),
                }
            )
        acc = pol(s, "accuracy-map")
        if acc is not None:
            verdicts.append(
                {
                    "finding": f"{s}: the accuracy map is the worse guide (paper: no significant accuracy gain, fewer detections)",
                    "reproduces": bool(
                        acc["true_positives"] < smart["true_positives"]
                        and acc["mean_reward"] <= smart["reward_ci95"][1]
                    ),
                    "evidence": f"accuracy-map TPs {acc['true_positives']} (acc {acc['episode_mean_accuracy']:.3f}, reward {acc['mean_reward']:.3f}) "
                    f"vs smart TPs {smart['true_positives']} (acc {smart['episode_mean_accuracy']:.3f}, reward {smart['mean_reward']:.3f})",
                }
            )
    box_smart, box_head = pol("boxes", "smart"), pol("boxes", "head-on")
    if box_smart is not None and box_head is not None:
        r = _ratio(box_head["true_positives"], box_smart["true_positives"])
        verdicts.append(
            {
                "finding": "boxes: head-on is poor (far fewer true positives than smart)",
                "reproduces": bool(r < HEAD_ON_POOR and box_head["mean_reward"] < box_smart["mean_reward"]),
                "evidence": f"head-on/smart TPs = {r:.2f} (threshold < {HEAD_ON_POOR}); rewards {box_head['mean_reward']:.3f} vs {box_smart['mean_reward']:.3f}",
            }
        )
    cyl_smart, cyl_head = pol("cylinders", "smart"), pol("cylinders", "head-on")
    if cyl_smart is not None and cyl_head is not None:
        r = _ratio(cyl_head["true_positives"], cyl_smart["true_positives"])
        verdicts.append(
            {
                "finding": "cylinders: head-on is close to smart",
                "reproduces": bool(HEAD_ON_CLOSE <= r <= 1.0 / HEAD_ON_CLOSE),
                "evidence": f"head-on/smart TPs = {r:.2f} (threshold {HEAD_ON_CLOSE:.2f}..{1 / HEAD_ON_CLOSE:.2f}); rewards {cyl_head['mean_reward']:.3f} vs {cyl_smart['mean_reward']:.3f}",
            }
        )
    for label, info in (("", maps_info), (" (neighbourhood maps)", nb_info)):
        if not info or "boxes/curvature" not in info or "boxes/normal" not in info:
            continue
        a, b = info["boxes/curvature"], info["boxes/normal"]
        verdicts.append(
            {
                "finding": f"the map's shape depends on the detector variant (curvature vs normal hand axis){label}",
                "reproduces": bool(a["best_view_distance"] > MAP_SHAPE_CHANGE or a["correlation_with_normal"] < 0.8),
                "evidence": f"best TP-FP views {tuple(round(x, 2) for x in a['best_view'][:2])} vs {tuple(round(x, 2) for x in b['best_view'][:2])} "
                f"({a['best_view_distance']:.2f} rad apart); correlation of the TP-FP maps {a['correlation_with_normal']:.2f}",
            }
        )
    return verdicts


def compare_maps(maps: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Best views of each map and how the box maps of the two detector variants differ."""

    info: dict[str, dict[str, Any]] = {}
    for key, vm in maps.items():
        info[key] = {
            "best_view": list(vm.best_view("tp_minus_fp")),
            "best_accuracy_view": list(vm.best_view("accuracy")),
            "objects": vm.info.get("objects"),
            "views": vm.info.get("views"),
            "detections": vm.info.get("detections"),
            "normalisation": vm.params.normalisation,
        }
    if "boxes/curvature" in maps and "boxes/normal" in maps:
        diff = map_difference(maps["boxes/curvature"], maps["boxes/normal"], ("tp_minus_fp",))["tp_minus_fp"]
        info["boxes/curvature"]["best_view_distance"] = diff["best_view_distance"]
        info["boxes/curvature"]["correlation_with_normal"] = diff["correlation"]
    return info


def plot_figures(results: Mapping[str, Mapping], out_dir: Path, figure_number: Mapping[str, int]) -> dict[str, Path]:
    """Figs. 5-6: per set, (a) score histograms smart vs random, (b) top-n curves."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    colours = {
        "smart": "tab:blue",
        "head-on": "tab:green",
        "random": "tab:red",
        "accuracy-map": "tab:purple",
        "oracle": "0.4",
    }
    paths: dict[str, Path] = {}
    for s, res in results.items():
        fig = Figure(figsize=(10, 3.8), dpi=120)
        ax_h, ax_n = fig.subplots(1, 2)
        episodes = res["episodes"]
        scores = {
            p: np.concatenate([np.asarray(r["ranked_scores"], float) for r in episodes[p]] or [np.zeros(0)])
            for p in ("smart", "random")
            if p in episodes
        }
        top = max((float(v.max()) for v in scores.values() if v.size), default=1.0)
        bins = np.linspace(0.0, max(top, 1e-6), 31)
        for p in ("smart", "random"):
            if p in scores:
                ax_h.hist(scores[p], bins=bins, alpha=0.6, color=colours[p], label=f"{p} ({scores[p].size} positives)")
        ax_h.set_xlabel("score of positives near the target")
        ax_h.set_ylabel("count (all episodes)")
        ax_h.set_title(f"({'a'}) {s}: score histogram")
        ax_h.legend(fontsize=8)
        for p, curve in res["topn_curves"].items():
            thin = p in ("accuracy-map", "oracle")
            ax_n.plot(
                np.arange(1, len(curve) + 1),
                curve,
                color=colours.get(p),
                lw=1.0 if thin else 2.0,
                ls="--" if thin else "-",
                label=p,
            )
        ax_n.set_xlabel("n")
        ax_n.set_ylabel("top-n accuracy (misses count)")
        ax_n.set_ylim(0.0, 1.0)
        ax_n.set_title(f"(b) {s}: accuracy of the top n detections")
        ax_n.legend(fontsize=8)
        fig.tight_layout()
        path = out_dir / f"fig{figure_number.get(s, 5)}_{s}.png"
        fig.savefig(path)
        paths[s] = path
    return paths


def _fmt(x: Any, digits: int = 3) -> str:
    return format_value(x, digits, missing="-", nan="nan")


def table1_markdown(results: Mapping[str, Mapping]) -> str:
    """Table I as markdown, ours beside the paper's."""
    head = (
        "| set | policy | TP | positives | accuracy (mean over views) | pooled accuracy | mean reward [95% CI] | "
        + " | ".join(f"top-{n}" for n in REPORT_TOPN)
        + " | paper TP | paper positives | paper accuracy |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for s, res in results.items():
        for p, summary in res["policies"].items():
            paper = PAPER_TABLE1.get(s, {}).get(p)
            lo, hi = summary["reward_ci95"]
            topn = " | ".join(_fmt(summary["topn_accuracy"].get(str(n))) for n in REPORT_TOPN)
            paper_cells = " | ".join(str(v) for v in paper) if paper else "- | - | -"
            lines.append(
                f"| {s} | {p} | {summary['true_positives']} | {summary['positives']} | {_fmt(summary['episode_mean_accuracy'], 2)} | "
                f"{_fmt(summary['accuracy'], 2)} | {summary['mean_reward']:.3f} [{lo:.3f}, {hi:.3f}] | {topn} | {paper_cells} |"
            )
    return "\n".join(lines)


def write_report(summary: Mapping[str, Any], path: Path) -> Path:
    """``report.md``: the command, Table I beside the paper's, ratios, the maps, the verdicts."""
    results = summary["results"]
    split = summary.get("split", "test")  # results written before --split existed are the test split's
    objects = "all objects" if split == "all" else f"{split} split"
    lines = [
        "# Offline viewpoint-selection experiment (paper Sec. V-B, Table I, Figs. 4-6)",
        "",
        f"Command: `{summary['command']}`",
        "",
        f"Episodes per policy and set: {summary['episodes']} (seed {summary['seed']}, {objects}); "
        f"wall time {summary['wall_s'] / 60:.1f} min on {summary['workers']} worker(s) ({summary.get('engine', 'local')} engine).",
        f"Detector: `{summary.get('detector', 'gpd')}`."
        + (f" {summary['maps_note']}" if summary.get("maps_note") else ""),
        "Every policy sees the same episodes (object, pose, target grasp); counts are totals over episodes, "
        "'accuracy' is TP / positives averaged over the views that had positives (the paper's convention), "
        "'pooled accuracy' is total TP / total positives. Top-n accuracy counts missing detections as misses "
        "and is averaged over episodes; the reward is top-10 accuracy.",
        "",
        "## Table I",
        "",
        table1_markdown(results),
        "",
        "Paper: BigBIRD (real sensor data), 25 box-like and 14 cylinder-like objects, 600 views each. "
        "Here: procedural boxes/cylinders in PyBullet, one simulated view per episode, so absolute counts "
        "are not comparable; ratios between policies are.",
        "",
        "## Ratios",
        "",
        "| set | smart / random TP | head-on / smart TP | paper smart / random | paper head-on / smart |",
        "|---|---|---|---|---|",
    ]
    for s, res in results.items():
        pol = res["policies"]
        paper = PAPER_TABLE1.get(s, {})
        if {"smart", "random", "head-on"} <= set(pol):
            lines.append(
                f"| {s} | {_fmt(_ratio(pol['smart']['true_positives'], pol['random']['true_positives']), 2)} | "
                f"{_fmt(_ratio(pol['head-on']['true_positives'], pol['smart']['true_positives']), 2)} | "
                f"{_fmt(_ratio(paper['smart'][0], paper['random'][0]), 2) if paper else '-'} | "
                f"{_fmt(_ratio(paper['head-on'][0], paper['smart'][0]), 2) if paper else '-'} |"
            )
    lines += ["", "## Pooled top-n accuracy (all positives of all episodes ranked together)", ""]
    ns = (1, 10, 50, 100, 500)
    lines.append("| set | policy | " + " | ".join(f"n={n}" for n in ns) + " |")
    lines.append("|---|---|" + "---|" * len(ns))
    for s, res in results.items():
        for p, curve in res["pooled_topn"].items():
            lines.append(
                f"| {s} | {p} | " + " | ".join(_fmt(curve[n - 1]) if n <= len(curve) else "-" for n in ns) + " |"
            )
    all_maps = {
        **{f"{k} (whole object)": m for k, m in summary.get("maps", {}).items()},
        **{f"{k} (neighbourhood; smart's)": m for k, m in summary.get("neighbourhood_maps", {}).items()},
    }
    if all_maps:
        lines += [
            "",
            "## Viewpoint maps (Fig. 4)",
            "",
            "Whole-object maps: the paper's densities of all detections on the object (exposure-normalised). "
            "Neighbourhood maps: expected positives / TPs / FPs in the neighbourhood of a true target grasp seen "
            "from (theta, phi); the shipped smart policy reads these.",
            "",
            "| map | objects | views | detections | normalisation | best TP-FP view (theta, phi, value) | best accuracy view |",
            "|---|---|---|---|---|---|---|",
        ]
        for key, m in all_maps.items():
            bv, ba = m["best_view"], m["best_accuracy_view"]
            lines.append(
                f"| {key} | {m['objects']} | {m['views']} | {m['detections']} | {m['normalisation']} | "
                f"({bv[0]:.2f}, {bv[1]:.2f}, {bv[2]:.3g}) | ({ba[0]:.2f}, {ba[1]:.2f}, {ba[2]:.2f}) |"
            )
    lines += ["", "## Which of the paper's findings reproduce", ""]
    for v in summary["verdicts"]:
        mark = "n/a" if v["reproduces"] is None else ("**yes**" if v["reproduces"] else "**no**")
        lines.append(f"- {mark} - {v['finding']}: {v['evidence']}")
    lines += [
        "",
        "Thresholds: smart/random TP >= "
        f"{TP_RATIO_REPRODUCES}x; head-on 'poor' below {HEAD_ON_POOR} of smart's TPs; 'close' within "
        f"{HEAD_ON_CLOSE}..{1 / HEAD_ON_CLOSE:.2f}; map shape changed when best views are > {MAP_SHAPE_CHANGE} rad apart "
        "or the TP-FP maps correlate below 0.8.",
        "",
    ]
    lines += ["## Files", ""] + [f"- `{name}`" for name in summary["files"]]
    path.write_text("\n".join(lines) + "\n")
    return path


def name_policies(policies: Sequence[str]) -> dict[str, str]:
    """``{name: spec}``: ``smart:FILE`` is named ``smart``; ``NAME=SPEC`` names a spec."""
    named: dict[str, str] = {}
    for spec in policies:
        spec = str(spec).strip()
        head, eq, rest = spec.partition("=")
        if eq and ":" not in head:  # "tp-map=smart:map=tp": an explicit name for a spec
            name, spec = head, rest
        else:
            name = spec.partition(":")[0]  # "smart:maps.npz" is reported as "smart"
        if name in named:
            raise ValueError(f"policy {name!r} given twice ({named[name]!r} and {spec!r})")
        named[name] = spec
    if not named:
        raise ValueError("no policies given")
    return named


def run_offline(
    out_dir: str | os.PathLike,
    episodes: int = 200,
    seed: int = 0,
    workers: int = 1,
    object_sets: Sequence[str] = OBJECT_SETS,
    policies: Sequence[str] = POLICIES,
    env_kwargs: Mapping[str, Any] | None = None,
    maps_files: Sequence[str | os.PathLike] | None = None,
    command: str = "",
    progress: bool = True,
    split: str = "test",
    engine: Engine | None = None,
) -> dict[str, Any]:
    """Run the offline comparison and write every artefact into ``out_dir``.

    Args:
        out_dir: output folder (created).
        episodes: episodes per policy and object set.
        seed: seed of the first episode.
        workers: local processes for the episodes when no ``engine`` is given.
        object_sets: object sets to run (on ``split``).
        policies: policy specs; ``NAME=SPEC`` names a spec (e.g. ``tp-map=smart:map=tp``).
        env_kwargs: extra ``ViewpointGraspEnv`` keyword arguments (e.g. ``image_size``).
        maps_files: maps for the Fig. 4 plot (default: the shipped maps).
        command: the command line, recorded in the report.
        progress: tqdm bars.
        split: object split of the episodes: ``"test"`` (the paper's), ``"train"`` or ``"all"``.
        engine: where the episodes run (:mod:`vpenv.execution`; default: local, ``workers``);
            the results do not depend on it.

    The detector is ``env_kwargs["detector"]`` (default ``"gpd"``, the CNN), recorded in the
    summary and each set's config. The shipped maps (the smart policies' default and the Fig. 4
    default) are the ``gpd`` detector's: with another detector, build its maps with
    ``vpenv maps build --detector SPEC`` and give them (``smart:FILE``, ``maps_files``); a
    smart policy without them is a ``ValueError`` and Fig. 4 is left out.

    Returns:
        The summary written to ``results.json``.

    Each policy's run on each set is cached in ``out_dir/runs/`` together with what it depends
    on (env settings, episodes, seed, digests of the classifier weights and of the maps a smart
    policy reads); a later call with the same settings reuses it instead of re-running (episodes
    are seeded per policy, so a policy's results do not depend on which others ran with it).
    Policies can therefore be added, or a killed run continued set by set.
    """
    from vpenv.grasp.resolve import detector_name
    from vpenv.maps.defaults import default_map_path
    from vpenv.maps.maps import ViewpointMaps
    from vpenv.maps.plot import plot_maps

    named = name_policies(policies)
    engine = as_engine(engine, workers)
    detector = detector_name((env_kwargs or {}).get("detector", "gpd"))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    results: dict[str, dict] = {}
    cache = out / "runs"
    cache.mkdir(exist_ok=True)
    for s in object_sets:
        kwargs = {**dict(env_kwargs or {}), "object_set": s, "split": split}
        keys = {name: _run_key(kwargs, spec, episodes, seed) for name, spec in named.items()}
        # a detector object is known only by its class, which does not pin its results: never reused
        cacheable = isinstance(kwargs.get("detector", "gpd"), str)
        cached = {name: _load_run(cache, s, name, keys[name]) if cacheable else None for name in named}
        todo = {name: spec for name, spec in named.items() if cached[name] is None}
        runs = {name: run for name, run in cached.items() if run is not None}  # todo's are added below
        if todo:
            res = evaluate_policies(kwargs, todo, episodes, seed=seed, progress=progress, engine=engine)
            for name in todo:
                runs[name] = {
                    "key": keys[name],
                    "summary": res["policies"][name],
                    "episodes": res["episodes"][name],
                    "topn_curve": res["topn_curves"][name],
                    "wall_s": res["wall_s"],
                    "run_with": sorted(todo),
                }
                _save_run(cache, s, name, runs[name])
        results[s] = {
            "config": {
                "env": {**kwargs, "detector": detector} if "detector" in kwargs else kwargs,
                "detector": detector,
                "policies": named,
                "episodes": int(episodes),
                "seed": int(seed),
                "protocol": "episode i is env.reset(seed=seed+i) for every policy; one step per episode",
            },
            "policies": {name: runs[name]["summary"] for name in named},
            "episodes": {name: runs[name]["episodes"] for name in named},
            "topn_curves": {name: runs[name]["topn_curve"] for name in named},
            "pooled_topn": {name: pooled_topn(runs[name]["episodes"], 500).tolist() for name in named},
            "reused": sorted(set(named) - set(todo)),
        }
    wall = time.perf_counter() - start

    rows = (
        ("boxes/curvature", "box", "curvature"),
        ("cylinders/curvature", "cylinder", "curvature"),
        ("boxes/normal", "box", "normal"),
    )
    nb_maps: dict[str, Any] = {}
    maps_note = ""
    if maps_files is None and detector != "gpd":
        maps = {}
        maps_note = (
            "The shipped maps are the CNN detector's (gpd), so Fig. 4 is left out; build this detector's maps with "
            f"`vpenv maps build --detector {detector}` and give them with --maps."
        )
    elif maps_files is None:
        maps = {k: ViewpointMaps.load(p) for k, c, smp in rows if (p := default_map_path(c, smp, "object")).is_file()}
        nb_maps = {k: ViewpointMaps.load(p) for k, c, smp in rows if (p := default_map_path(c, smp)).is_file()}
    else:
        loaded = [ViewpointMaps.load(p) for p in maps_files]
        maps = {_map_key(vm): vm for vm in loaded}
    files: list[str] = []
    if maps:
        plot_maps(list(maps.values()), out / "fig4_maps.png", labels=list(maps))
        files.append("fig4_maps.png")
    if nb_maps:
        plot_maps(list(nb_maps.values()), out / "fig4_neighbourhood_maps.png", labels=[f"{k} (nbhd)" for k in nb_maps])
        files.append("fig4_neighbourhood_maps.png")
    figs = plot_figures(results, out, {"boxes": 5, "cylinders": 6})
    files += [p.name for p in figs.values()]
    maps_info = compare_maps(maps) if maps else {}
    nb_info = compare_maps(nb_maps) if nb_maps else {}
    summary = {
        "command": command,
        "episodes": int(episodes),
        "seed": int(seed),
        "split": split,
        "detector": detector,
        "maps_note": maps_note,
        "engine": engine.name,
        "workers": int(engine.workers),
        "wall_s": wall,
        "paper_table1": {s: {p: list(v) for p, v in t.items()} for s, t in PAPER_TABLE1.items()},
        "maps": maps_info,
        "neighbourhood_maps": nb_info,
        "results": results,
        "verdicts": assess(results, maps_info, nb_info),
        "files": files + ["results.json", "report.md"],
    }
    with open(out / "results.json", "w") as fh:
        json.dump(summary, fh, indent=1, allow_nan=True)
    write_report(summary, out / "report.md")
    return summary


def _file_digest(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.is_file() else "missing"


#: Version of the env's episode streams in the run keys: bump it when the same settings start to
#: give other episodes, so that runs cached before are not reused (2: ground-truth targets from
#: pools, and the gaussian noise model's new draws).
STREAM_VERSION = 2


def _run_key(env_kwargs: Mapping[str, Any], spec: str, episodes: int, seed: int) -> dict[str, Any]:
    """What a cached policy run depends on: env settings, spec, episodes, seed, the version of
    the episode streams, and the digests of the shipped classifier weights and of the maps a
    smart policy reads."""
    from vpenv.grasp.resolve import detector_name
    from vpenv.maps.defaults import ASSETS, default_map_path

    name, _, arg = spec.partition(":")
    assets = {p.name: _file_digest(p) for p in sorted(ASSETS.glob("classifier*"))}
    detector = env_kwargs.get("detector", "gpd")
    if isinstance(detector, str) and ":" in detector:  # a user's module:factory: its source file too
        assets[f"detector {detector}"] = _module_digest(detector.partition(":")[0])
    if name in ("smart", "accuracy-map"):
        sampler = env_kwargs.get("sampler", "curvature")
        files = [Path(a) for a in arg.split(",") if a and "=" not in a]
        if not files:  # the shipped maps this object set's categories read (cylinders fall back to box)
            parts = {p.partition("?")[0].strip() for p in str(env_kwargs.get("object_set", "")).split(",")}
            categories = {"box"} | ({"cylinder"} if parts - {"boxes"} else set())
            files = [default_map_path(c, sampler) for c in sorted(categories)]
        assets.update({str(f): _file_digest(f) for f in files})
    return json.loads(
        json.dumps(
            {
                "env": {**env_kwargs, "detector": detector_name(detector)}
                if "detector" in env_kwargs
                else dict(env_kwargs),
                "spec": spec,
                "episodes": int(episodes),
                "seed": int(seed),
                "streams": STREAM_VERSION,
                "assets": assets,
            }
        )
    )


def _module_digest(module_name: str) -> str:
    import importlib.util

    try:
        spec = importlib.util.find_spec(module_name)
    except (ImportError, ValueError):
        spec = None
    origin = getattr(spec, "origin", None)
    return _file_digest(Path(origin)) if origin and origin not in ("built-in", "frozen") else "missing"


def _run_path(cache: Path, object_set: str, name: str) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in f"{object_set}__{name}")
    return cache / f"{safe}.json"


def _load_run(cache: Path, object_set: str, name: str, key: Mapping[str, Any]) -> dict | None:
    """A cached run of one policy on one set, if it was made with exactly ``key``."""
    path = _run_path(cache, object_set, name)
    if not path.is_file():
        return None
    try:
        run = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return run if _relevant(run.get("key")) == _relevant(key) else None


def _relevant(key: Any) -> Any:
    """A run key without the shipped classifier's digest when the env names its own weights
    file (then the shipped file does not affect the run)."""
    if not isinstance(key, Mapping) or not key.get("env", {}).get("classifier"):
        return key
    assets = {k: v for k, v in key.get("assets", {}).items() if not k.startswith("classifier")}
    return {**key, "assets": assets}


def _save_run(cache: Path, object_set: str, name: str, run: Mapping[str, Any]) -> None:
    path = _run_path(cache, object_set, name)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(run, allow_nan=True))
    os.replace(tmp, path)


def _map_key(vm: Any) -> str:
    category = vm.info.get("category", "?")
    set_name = {"box": "boxes", "cylinder": "cylinders"}.get(category, category)
    return f"{set_name}/{vm.info.get('sampler', '?')}"
