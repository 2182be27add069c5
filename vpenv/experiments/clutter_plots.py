"""The clutter experiment's plots (matplotlib, Agg): success by strategy with Wilson intervals
beside the paper's, failures by type beside the paper's, and the error sweep."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from vpenv.clutter import FAILURE_TYPES
from vpenv.experiments.clutter_numbers import PAPER_TABLE2, PAPER_TABLE3, preset_order, sweep_points, tcp_rms_mm


def _figure(size: tuple[float, float]):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    return Figure(figsize=size, dpi=120)


def _strategy_ticks(ax, x, names: list[str]) -> None:
    """Strategy names under the bars; with composed ones (steps joined by ``+``) slanted and
    smaller, so that long names stay apart."""
    if not any("+" in n for n in names):
        ax.set_xticks(x, names)
        return
    ax.set_xticks(x, names, rotation=30, ha="right", rotation_mode="anchor", fontsize=7)


def _save(fig, path: str | os.PathLike) -> Path:
    """Lay ``fig`` out tightly and write it to ``path`` (the format from its suffix); the path."""
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    return path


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
        _strategy_ticks(ax, x, names)
        ax.set_ylim(0.0, 1.3)
        ax.set_yticks(np.linspace(0.0, 1.0, 6))
        ax.set_ylabel(label)
        ax.set_xlabel("strategy")
        ax.legend(fontsize=7, loc="upper center", ncol=3)
    cfg = results["config"]
    fig.suptitle(f"clutter ({cfg['protocol']}, error {cfg['error']}, {cfg['rounds']} rounds)")
    return _save(fig, path)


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
    _strategy_ticks(ax, x, names)
    ax.set_xlabel("strategy" + (" (left: this run, right hatched: paper)" if paper_protocol else ""))
    ax.set_ylabel("failed grasps")
    ax.legend(fontsize=7, ncol=2)
    cfg = results["config"]
    ax.set_title(f"failures by type (error {cfg['error']})")
    return _save(fig, path)


# -- outputs -----------------------------------------------------------------------------------


def plot_sweep(results_by_preset: Mapping[str, Mapping[str, Any]], path: str | os.PathLike) -> Path:
    """Success rate (Wilson 95% intervals) and FK failures per attempt against the error
    magnitude, one line per strategy."""
    points = sweep_points(results_by_preset)
    presets = preset_order(results_by_preset)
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
    return _save(fig, path)
