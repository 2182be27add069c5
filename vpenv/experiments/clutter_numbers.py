"""The numbers the clutter report (:mod:`vpenv.experiments.clutter_report`) and its plots
(:mod:`vpenv.experiments.clutter_plots`) both set a run beside: the paper's Tables II and III and
its ranking of the strategies, and the error sweep's points (one per strategy and error preset,
at the TCP displacement the preset gives).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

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


def tcp_rms_mm(preset: str) -> float:
    """The TCP displacement a preset's joint bias gives, RMS, in mm (``1.1 joint_sigma`` m,
    :mod:`vpenv.robot.errors`); the camera-mount error comes on top of it."""
    return 1.1 * ERROR_PRESETS[preset].joint_sigma * 1000.0


def preset_order(results_by_preset: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The presets of ``results_by_preset`` in :data:`ERROR_PRESETS` order (others after, by name)."""
    order = list(ERROR_PRESETS)
    return sorted(results_by_preset, key=lambda k: (order.index(k) if k in order else len(order), k))


def sweep_points(results_by_preset: Mapping[str, Mapping[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Per strategy, one point per preset (in :data:`ERROR_PRESETS` order): success rate, its
    interval, FK failures per attempt, attempts."""
    points: dict[str, list[dict[str, Any]]] = {}
    for preset in preset_order(results_by_preset):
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


__all__ = ["PAPER_ORDER", "PAPER_TABLE2", "PAPER_TABLE3", "preset_order", "sweep_points", "tcp_rms_mm"]
