"""``python -m vpenv.bench clutter``: the cost of one 1-2-3 attempt of the robot experiment, piece by piece.

One run plays clutter rounds (:meth:`ClutterSession.run_round`, strategy ``1-2-3``, rounds
``0, 1, ...`` of the config, so the piles, errors and attempts are the experiment's own) until
``--attempts`` grasps were executed, and times, per attempt, the pieces of the attempt by
wrapping the live session's and world's methods (the library is not changed):

* **views 1, 2, 3:** view reachability (:meth:`Reachability.view`, 4 rolls), the render
  (:meth:`DepthCamera.render_pose`), the cloud (the rest of :meth:`ClutterWorld.look`), the
  detection (view 1: the full evaluator on the pile, view 2: the near one in the 8 cm ball), the
  candidate generation of view 3 (its record's ``ms["candidates"]``), and the IK/planning of the
  grasps it tried (:meth:`ClutterWorld.plannable`);
* **grasp:** the physical trial (:meth:`GraspExecutor.execute`: its planning, then the physics)
  and what the world does after it (labels, moving the objects, the pile settling again).

Each piece is the median over the attempts it happened in, in ms and in units of a 320x240 depth
render of the same pile scene (``DepthCamera(CameraIntrinsics(320, 240)).render``, from the round's
first view-1 camera position looking at the pile centre) measured in the same run. The medians do
not add up to the median attempt.

The **projection** (not a measurement) of a 150-attempt table: per strategy, the mean time per
executed attempt composed from the measured phases (view 1 and the grasp always; views 2 and 3
as the strategy has them; every attempt's time, no-grasp ones included, divided by the executed
ones), times 150, plus the pour of ``ceil(150 / num_objects)`` rounds (one executed attempt per
object); the four-strategy table on 2 cores is their sum over 2 (the ``(strategy, round)`` items on
two workers that each get a full core). Figures are measured on the machine that runs it; nothing
is hard-coded.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from vpenv.bench._output import write_figures
from vpenv.machine import machine_facts, machine_summary

NAME = "clutter"
HELP = "the cost of one 1-2-3 clutter attempt, piece by piece (ms and 320x240 renders), and a table's projected time"

STRATEGY = "1-2-3"
TABLE_ATTEMPTS = 150
CORES = 2
#: The pieces of an attempt, in order (``view{k}.*`` per view, ``grasp.*`` the execution).
PIECES = (
    "view1.reach",
    "view1.render",
    "view1.cloud",
    "view1.detect",
    "view1.plan",
    "view2.reach",
    "view2.render",
    "view2.cloud",
    "view2.detect",
    "view2.plan",
    "view3.reach",
    "view3.render",
    "view3.cloud",
    "view3.candidates",
    "view3.plan",
    "grasp.plan",
    "grasp.physics",
    "grasp.after",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--attempts", type=int, default=5, help="executed 1-2-3 attempts to time (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="the experiment's seed (default 0)")
    parser.add_argument("--error", default="medium", help="kinematic/calibration error preset (default medium)")
    parser.add_argument("--objects", type=int, default=10, help="objects per pile (default 10)")
    parser.add_argument("--pool", type=int, default=25, help="the pile's object pool size (default 25)")
    parser.add_argument(
        "--object-set", default=None, help="the pool's object set (default: 10 boxes, 10 cylinders, 5 meshes)"
    )
    parser.add_argument("--json", type=Path, default=None, help="write the figures to this JSON file")


class _Probe:
    """Accumulates the wall ms of wrapped calls into the current attempt's keys (``phase.key``)."""

    def __init__(self) -> None:
        self.phase = "other"
        self.current: dict[str, float] = defaultdict(float)

    def take(self) -> dict[str, float]:
        """The current attempt's sums, then start a new attempt."""
        taken, self.current, self.phase = dict(self.current), defaultdict(float), "other"
        return taken

    def wrap(self, owner: Any, name: str, key: str, phase: str | None = None) -> None:
        """Time ``owner.name`` into ``key`` (under the phase at the call; ``phase`` sets it)."""
        original: Callable = getattr(owner, name)

        def timed(*args: Any, **kwargs: Any) -> Any:
            outer = self.phase
            if phase is not None:
                self.phase = phase
            where = self.phase
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.current[f"{where}.{key}"] += 1e3 * (time.perf_counter() - t0)
                self.phase = outer

        setattr(owner, name, timed)


class _Enough(Exception):
    """Raised from the round's progress callback once enough attempts were timed."""


def _pieces(raw: dict[str, float], record: dict) -> dict[str, float]:
    """One attempt's pieces (:data:`PIECES`) from the probe's nested sums and the record."""
    out: dict[str, float] = {}
    for k in (1, 2, 3):
        view = f"view{k}"
        if f"{view}.look" not in raw:  # the view was not taken (unreachable, or not in the attempt)
            continue
        out[f"{view}.reach"] = raw.get(f"{view}.reach", 0.0)
        out[f"{view}.render"] = raw.get(f"{view}.render", 0.0)
        out[f"{view}.cloud"] = raw[f"{view}.look"] - out[f"{view}.render"]
        if f"{view}.detect" in raw:
            out[f"{view}.detect"] = raw[f"{view}.detect"]
        candidates = [v["ms"]["candidates"] for v in record["views"] if v["view"] == k and "candidates" in v["ms"]]
        if k == 3 and candidates:
            out[f"{view}.candidates"] = float(candidates[0])
        out[f"{view}.plan"] = raw.get(f"{view}.plan", 0.0)
    if "grasp.world" in raw:
        out["grasp.plan"] = raw.get("grasp.executor_plan", 0.0)
        out["grasp.physics"] = raw["grasp.execute"] - out["grasp.plan"]
        out["grasp.after"] = raw["grasp.world"] - raw["grasp.execute"]
    return out


def _phases(raw: dict[str, float]) -> dict[str, float]:
    """One attempt's phase totals: ``view1``..``view3`` (view and selection), ``grasp`` (execution)."""
    out = {f"view{k}": raw.get(f"view{k}.phase", 0.0) for k in (1, 2, 3)}
    out["grasp"] = raw.get("grasp.world", 0.0)
    return out


def measure(config=None, attempts: int = 5, unit_repeats: int = 5) -> dict[str, Any]:
    """All figures of one run (module docstring); ``config`` a :class:`ClutterConfig`. Runs with
    one torch thread, like the experiment's workers (restored afterwards)."""
    import torch

    from vpenv.clutter import ClutterConfig

    config = ClutterConfig() if config is None else config
    if isinstance(attempts, bool) or int(attempts) != attempts or attempts < 1:
        raise ValueError(f"attempts must be a positive integer, got {attempts!r}")
    if unit_repeats < 1:
        raise ValueError(f"unit_repeats must be >= 1, got {unit_repeats!r}")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    load_before = os.getloadavg() if hasattr(os, "getloadavg") else None
    wall0, cpu0 = time.perf_counter(), time.process_time()
    try:
        figures = _measure(config, int(attempts), unit_repeats)
    finally:
        torch.set_num_threads(threads)
    figures["torch_threads"] = 1
    figures["cpu_share"] = (time.process_time() - cpu0) / (time.perf_counter() - wall0)
    figures["load_average_before"] = load_before
    figures["load_average_after"] = os.getloadavg() if hasattr(os, "getloadavg") else None
    return figures


def _measure(config, attempts: int, unit_repeats: int) -> dict[str, Any]:
    from vpenv.clutter import ClutterSession
    from vpenv.experiments.clutter_rounds import EnvPlayer
    from vpenv.sim import CameraIntrinsics, DepthCamera

    t_session = time.perf_counter()
    session = ClutterSession(config)
    session_s = time.perf_counter() - t_session
    probe = _Probe()
    runner = session.runner
    player = EnvPlayer(session)
    env = player.env(STRATEGY)  # the attempts are its episodes; its steps are the phases
    for step in (env.first_step, *env.candidates):
        for method in ("where", "take"):
            probe.wrap(step, method, "phase", f"view{step.number}")
    probe.wrap(runner.full, "detect", "detect")
    probe.wrap(runner.near, "detect", "detect")
    probe.wrap(runner.near.camera, "render_pose", "render")
    unit_camera = DepthCamera(CameraIntrinsics(320, 240))
    unit_ms: list[float] = []
    pour_s: list[float] = []
    rows: list[dict[str, float]] = []
    phases: list[dict[str, float]] = []
    walls: list[float] = []
    records: list[dict] = []
    state: dict[str, Any] = {}
    make_world = session.world

    def world(round_index: int):
        t0 = time.perf_counter()
        w = make_world(round_index)
        pour_s.append(time.perf_counter() - t0)
        probe.wrap(w, "look", "look")
        probe.wrap(w.reach, "view", "reach")
        probe.wrap(w, "plannable", "plan")
        probe.wrap(w, "execute", "world", "grasp")
        probe.wrap(w.executor, "execute", "execute")
        probe.wrap(w.executor, "plan", "executor_plan")
        state["world"] = w
        probe.take()
        state["t0"] = time.perf_counter()
        return w

    def progress(record: dict) -> None:
        now = time.perf_counter()
        walls.append(1e3 * (now - state["t0"]))
        raw = probe.take()
        rows.append(_pieces(raw, record))
        phases.append(_phases(raw))
        records.append(record)
        if not unit_ms or len(unit_ms) < unit_repeats * len(pour_s):  # the unit, once per round
            w, camera = state["world"], record["views"][0]["camera"]
            position = np.asarray(camera) if camera else w.pile_centre() + np.array([0.0, 0.0, 0.5])
            for k in range(unit_repeats + 1):
                t0 = time.perf_counter()
                unit_camera.render(w.scene, position, w.pile_centre())
                if k:  # the first render is a warm-up
                    unit_ms.append(1e3 * (time.perf_counter() - t0))
        if sum(r["executed"] for r in records) >= attempts:
            raise _Enough
        state["t0"] = time.perf_counter()

    session.world = world  # type: ignore[method-assign]  # run_round builds its worlds through this
    rounds: list[dict] = []
    round_index = 0
    while sum(r["executed"] for r in records) < attempts:
        if round_index >= 10 * attempts + 10:
            raise RuntimeError(f"only {sum(r['executed'] for r in records)} grasps executed in {round_index} rounds")
        try:
            summary = session.run_round(STRATEGY, round_index, progress=progress, player=player)
            rounds.append({k: summary[k] for k in ("round", "stop", "drawn", "poured", "remaining")})
        except _Enough:
            pass
        round_index += 1
    return _figures(config, rows, phases, walls, records, unit_ms, pour_s, rounds, session_s)


def _figures(config, rows, phases, walls, records, unit_ms, pour_s, rounds, session_s) -> dict[str, Any]:
    """The figures of :func:`measure` from its per-attempt rows."""
    from vpenv.clutter import STRATEGIES, parse_strategy

    unit = float(np.median(unit_ms))
    executed = [i for i, r in enumerate(records) if r["executed"]]
    pieces: dict[str, dict[str, float]] = {}
    for name in PIECES:
        values = [rows[i][name] for i in executed if name in rows[i]]
        if values:
            ms = float(np.median(values))
            pieces[name] = {"ms": ms, "renders": ms / unit, "attempts": len(values)}
    attempt_ms = float(np.median([walls[i] for i in executed]))
    groups = {
        "renders": [p for p in PIECES if p.endswith(".render")],
        "detections": ["view1.detect", "view2.detect"],
        "candidates": ["view3.candidates"],
        "ik_planning": [p for p in PIECES if p.endswith((".reach", ".plan"))],
        "physical_grasp": ["grasp.physics"],
    }
    summary = {}
    for name, keys in groups.items():  # per executed attempt: the median of the attempt's sum
        sums = [sum(rows[i].get(k, 0.0) for k in keys) for i in executed]
        ms = float(np.median(sums))
        summary[name] = {"ms": ms, "renders": ms / unit}
    # -- the projection: phases per executed attempt (every attempt's time over the executed ones)
    n = len(executed)
    phase = {k: sum(p[k] for p in phases) for k in ("view1", "view2", "view3", "grasp")}
    phase["other"] = sum(walls) - sum(phase.values())
    per_phase_s = {k: v / n / 1e3 for k, v in phase.items()}
    rounds_needed = math.ceil(TABLE_ATTEMPTS / config.num_objects)
    pour = float(np.mean(pour_s))
    per_attempt_s, table_s = {}, {}
    for strategy in STRATEGIES:
        views = parse_strategy(strategy)
        seconds = per_phase_s["view1"] + per_phase_s["grasp"] + per_phase_s["other"]
        seconds += sum(per_phase_s[f"view{k}"] for k in views[1:])
        per_attempt_s[strategy] = seconds
        table_s[strategy] = TABLE_ATTEMPTS * seconds + rounds_needed * pour
    return {
        "strategy": STRATEGY,
        "attempts": n,
        "attempts_planned": len(records),
        "render_320x240_ms": unit,
        "attempt_ms": attempt_ms,
        "attempt_renders": attempt_ms / unit,
        "pieces": pieces,
        "summary": summary,
        "successes": sum(bool(records[i]["success"]) for i in executed),
        "failures": {f: sum(records[i]["failure"] == f for i in executed) for f in ("fk", "grasp", "other")},
        "rounds": rounds,
        "rounds_started": len(pour_s),
        "pour_s": pour,
        "session_s": session_s,
        "projection": {
            "note": "a projection from the measured 1-2-3 phases, not a measurement",
            "table_attempts": TABLE_ATTEMPTS,
            "rounds_assumed": rounds_needed,
            "phase_s_per_attempt": per_phase_s,
            "attempt_s": per_attempt_s,
            "table_s": table_s,
            "four_strategies_s": float(sum(table_s.values())),
            "cores": CORES,
            "four_strategies_on_cores_s": float(sum(table_s.values()) / CORES),
        },
    }


def _config(args: argparse.Namespace):
    from vpenv.clutter import ClutterConfig

    return ClutterConfig(
        num_objects=args.objects, pool_size=args.pool, objects=args.object_set, error=args.error, seed=args.seed
    )


def run(args: argparse.Namespace) -> int:
    config = _config(args)
    f = measure(config, args.attempts)
    unit = f["render_320x240_ms"]
    print(
        f"clutter {f['strategy']}: {f['attempts']} executed attempts ({f['attempts_planned']} planned) in "
        f"{f['rounds_started']} round(s) of {config.num_objects} objects, error {config.error}, seed {config.seed}; "
        f"{f['successes']} succeeded"
    )
    print(f"{'piece (median over attempts)':<30} {'ms':>10} {'renders':>9} {'n':>4}")
    for name, p in f["pieces"].items():
        print(f"{name:<30} {p['ms']:>10.1f} {p['renders']:>9.2f} {p['attempts']:>4}")
    print(f"{'per attempt (sum, median)':<30}")
    for name, p in f["summary"].items():
        print(f"  {name:<28} {p['ms']:>10.1f} {p['renders']:>9.2f}")
    print(f"{'whole attempt':<30} {f['attempt_ms']:>10.1f} {f['attempt_renders']:>9.2f}")
    print(f"{'320x240 render (the unit)':<30} {unit:>10.2f} {1.0:>9.2f}")
    print(f"pour of a pile: {f['pour_s']:.2f} s; session start: {f['session_s']:.2f} s")
    load = f["load_average_before"], f["load_average_after"]
    loads = "" if None in load else f"; load average (1 min) before / after {load[0][0]:.2f} / {load[1][0]:.2f}"
    print(f"1 torch thread; this process got {f['cpu_share']:.2f} CPUs while measuring{loads}")
    p = f["projection"]
    print(
        f"projection ({p['note']}): {p['table_attempts']} executed attempts and {p['rounds_assumed']} pours per table"
    )
    for strategy, seconds in p["table_s"].items():
        print(f"  {strategy:<6} {p['attempt_s'][strategy]:6.2f} s/attempt -> {seconds / 60:7.1f} min")
    print(
        f"  four strategies: {p['four_strategies_s'] / 60:.1f} min on 1 core, {p['four_strategies_on_cores_s'] / 60:.1f}"
        f" min on {p['cores']} cores; {machine_summary()}"
    )
    if args.json is not None:
        write_figures(
            args.json,
            {"figures": f, "config": config.to_dict(), "cpus": os.cpu_count(), "machine": machine_facts()},
        )
    return 0
