"""``python -m vpenv.bench scale``: wall time of one maps build on each engine, and the ratios.

A fixed ``maps build`` (default: 12 objects of the ``boxes`` training split x 8 views, the
command's other defaults) runs three times from scratch, each into its own parts folder: the
local engine with 1 worker (this process), the local engine with ``--workers`` processes, and
Ray with ``--workers`` tasks at once on a local Ray instance (or ``--address``). Reported: each
wall time (including starting the workers; the Ray instance's own start-up is timed apart), the
speed-ups over one local worker, and whether the three builds gave identical records (they
must: the results do not depend on the engine). Without Ray only the local figures are printed.

An object is one work item (its views share one random stream, so they cannot be split without
changing the maps), and objects differ in cost several-fold (a small box yields few candidates).
With 4 objects and 2 workers the slowest object alone bounds the wall time, so the default build
has more, shorter objects; ``--objects 4 --views 20`` gives the older, coarser figure.

Last, a projection of the paper-scale build (25 objects x 80 views x 3 detector variants = 75
object items) on ``--project-nodes`` nodes of ``--project-cpus`` CPUs each, from the measured
cost of one view on one local worker and the measured parallel efficiency of the Ray run
(speed-up / workers): items run in waves of ``nodes x cpus`` at once, and an item is one
object's 80 views, so the wall time is ``ceil(75 / workers)`` waves of one object each. It is a
model, not a measurement: it assumes objects of equal cost and nodes like this one.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from vpenv.machine import machine_facts, machine_summary

NAME = "scale"
HELP = (
    "wall time of a fixed maps build (12 objects x 8 views) on local x1, local xN and Ray xN, the ratios, a projection"
)

#: The paper-scale build of the projection: objects, views per object, detector variants.
PAPER_SCALE = (25, 80, 3)

#: Record arrays compared between the builds (the per-object timings differ, nothing else may).
_ARRAYS = (
    "det_theta", "det_phi", "det_score", "det_label", "det_object", "det_view",
    "exp_theta", "exp_phi", "exp_object", "exp_positives", "exp_true_positives",
)  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--object-set", default="boxes", help="object set (default: boxes, training split)")
    parser.add_argument("--objects", type=int, default=12, help="objects of the build (default: 12)")
    parser.add_argument("--views", type=int, default=8, help="views per object (default: 8)")
    parser.add_argument("--image-size", default="320x240", help="depth image WxH (default: 320x240)")
    parser.add_argument(
        "--num-samples", type=int, default=200, help="candidate-sampler samples per view (default: 200)"
    )
    parser.add_argument("--workers", type=int, default=2, help="workers of the parallel runs (default: 2)")
    parser.add_argument(
        "--address", default=None, help="Ray cluster for the Ray run (default: start a local Ray instance)"
    )
    parser.add_argument("--no-ray", action="store_true", help="leave out the Ray run")
    parser.add_argument("--json", type=Path, default=None, help="write the figures to this JSON file")
    parser.add_argument(
        "--project-nodes", type=int, default=10, help="nodes of the paper-scale projection (default: 10)"
    )
    parser.add_argument(
        "--project-cpus",
        type=int,
        default=os.cpu_count() or 1,
        help="CPUs per node of the projection (default: this machine's)",
    )


def _same(a, b) -> bool:
    import numpy as np

    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in _ARRAYS) and list(a.object_names) == list(
        b.object_names
    )


def measure(config, workers: int = 2, ray: bool = True, address: str | None = None) -> dict:
    """Build ``config`` on local x1, local x``workers`` and (``ray``) Ray x``workers``; the figures."""
    from vpenv.execution import Engine, LocalEngine, RayEngine
    from vpenv.maps.build import build_records

    runs: list[tuple[str, Callable[[], Engine]]] = [
        ("local x1", lambda: LocalEngine(1)),
        (f"local x{workers}", lambda: LocalEngine(workers)),
    ]
    note = ""
    if ray:
        try:
            import ray as _ray  # noqa: F401
        except ImportError:
            note = 'Ray run left out: Ray is not installed (pip install "vpenv[ray]")'
        else:
            runs.append((f"ray x{workers}", lambda: RayEngine(workers, address=address)))
    rows, records = [], []
    with tempfile.TemporaryDirectory(prefix="vpenv-bench-scale-") as tmp:
        for i, (label, make) in enumerate(runs):
            engine = make()
            start = time.perf_counter()
            engine.connect()
            startup = time.perf_counter() - start
            try:
                start = time.perf_counter()
                rec, stats = build_records(config, Path(tmp) / f"{i}.parts", progress=False, engine=engine)
                wall = time.perf_counter() - start
            finally:
                engine.close()
            records.append(rec)
            rows.append(
                {
                    "run": label,
                    "engine": stats["engine"],
                    "workers": stats["workers"],
                    "wall_s": wall,
                    "startup_s": startup,
                    "worker_s": stats["worker_seconds"],
                }
            )
    base = rows[0]["wall_s"]
    for row in rows:
        row["speedup_over_local_x1"] = base / row["wall_s"]
    return {
        "config": {"object_set": config.object_set, "objects": config.max_objects, "views": config.views},
        "rows": rows,
        "identical_records": all(_same(records[0], r) for r in records[1:]),
        "note": note,
    }


def project(figures: dict, nodes: int, cpus: int, scale: tuple[int, int, int] = PAPER_SCALE) -> dict:
    """The paper-scale build's wall time on ``nodes`` x ``cpus`` workers, from ``figures`` (see the
    module docstring): one view's cost on one worker, the parallel efficiency of the last run."""
    if nodes < 1 or cpus < 1:
        raise ValueError(f"the projection needs at least one node and one CPU, got {nodes} x {cpus}")
    rows = figures["rows"]
    config = figures["config"]
    per_view = rows[0]["worker_s"] / (config["objects"] * config["views"])
    last = rows[-1]
    efficiency = min(1.0, last["speedup_over_local_x1"] / last["workers"]) if last["workers"] > 1 else 1.0
    objects, views, variants = scale
    items = objects * variants
    workers = nodes * cpus
    waves = math.ceil(items / workers)
    object_s = views * per_view
    return {
        "objects": objects,
        "views": views,
        "variants": variants,
        "items": items,
        "nodes": nodes,
        "cpus_per_node": cpus,
        "workers": workers,
        "per_view_s": per_view,
        "efficiency": efficiency,
        "efficiency_from": last["run"],
        "one_worker_h": items * object_s / 3600.0,
        "waves": waves,
        "wall_min": waves * object_s / efficiency / 60.0,
        "busy_workers": min(items, workers),
    }


def run(args: argparse.Namespace) -> int:
    from vpenv.commands._args import image_size
    from vpenv.maps.build import BuildConfig

    width, height = image_size(args.image_size)
    config = BuildConfig(
        object_set=args.object_set,
        max_objects=args.objects,
        views=args.views,
        width=width,
        height=height,
        num_samples=args.num_samples,
    )
    figures = measure(config, workers=args.workers, ray=not args.no_ray, address=args.address)
    print(
        f"maps build: {args.object_set} {args.objects} objects x {args.views} views, {args.image_size}, "
        f"{args.num_samples} samples per view"
    )
    print(f"{'run':<10} {'wall s':>8} {'speed-up':>9} {'worker s':>9} {'start-up s':>11}")
    for r in figures["rows"]:
        print(
            f"{r['run']:<10} {r['wall_s']:>8.1f} {r['speedup_over_local_x1']:>8.2f}x {r['worker_s']:>9.1f} "
            f"{r['startup_s']:>11.1f}"
        )
    rows = {r["run"]: r for r in figures["rows"]}
    local_n, ray_n = rows.get(f"local x{args.workers}"), rows.get(f"ray x{args.workers}")
    if local_n and ray_n:
        print(f"ray x{args.workers} / local x{args.workers} wall time: {ray_n['wall_s'] / local_n['wall_s']:.2f}")
    print(f"identical records on every engine: {'yes' if figures['identical_records'] else 'NO'}")
    if figures["note"]:
        print(figures["note"])
    print(f"{machine_summary()}; wall time includes starting the workers, not the Ray instance (start-up s)")
    projection = project(figures, args.project_nodes, args.project_cpus)
    print(
        f"projection, paper scale ({projection['objects']} objects x {projection['views']} views x "
        f"{projection['variants']} variants = {projection['items']} object items, {projection['per_view_s']:.3f} s "
        f"a view on one worker): one worker {projection['one_worker_h']:.1f} h; {projection['nodes']} nodes x "
        f"{projection['cpus_per_node']} CPUs at the {projection['efficiency_from']} efficiency "
        f"{projection['efficiency']:.2f}: {projection['waves']} wave(s) of one object, about "
        f"{projection['wall_min']:.1f} min ({projection['busy_workers']} of {projection['workers']} workers busy)"
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(
                {**figures, "projection": projection, "cpus": os.cpu_count(), "machine": machine_facts()}, indent=2
            )
        )
        print(f"wrote {args.json}")
    return 0 if figures["identical_records"] else 1
