"""``vpenv maps build|fit|plot``: collect viewpoint-map data, smooth it into maps, draw Fig. 4."""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path

from vpenv.commands._args import (
    add_engine_arguments,
    add_split_argument,
    add_view_arguments,
    detector_error,
    image_size_option,
    run_on_engine,
)
from vpenv.grasp.hand import HANDS
from vpenv.options import option_values

NAME = "maps"
HELP = "viewpoint maps: build from simulated views (build), re-smooth records (fit), draw Fig. 4 (plot)"
DESCRIPTION = (
    "build: render many hemisphere views of each object of the set's training split (or --split), detect and label grasps, record the "
    "viewpoint in each grasp's frame, and write the five smoothed maps (OUT) and the raw records "
    "(OUT with .records.npz); resumable through OUT.parts/. fit: rebuild maps from a records file with "
    "other smoothing/normalisation. plot: draw map files as the paper's Fig. 4."
)


def _add_map_params(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--bandwidth",
        type=float,
        default=math.sqrt(0.2),
        help="Gaussian sigma on angular distance, rad (default: sqrt(0.2), the paper's variance 0.2)",
    )
    parser.add_argument("--resolution", type=float, default=0.05, help="grid spacing, rad (default: 0.05)")
    parser.add_argument(
        "--normalisation",
        choices=["exposure", "raw", "neighbourhood"],
        default="exposure",
        help="exposure-normalised densities (default), the paper's raw densities, or expected counts in "
        "the neighbourhood of a true target (kernel regression over ground-truth grasps)",
    )
    parser.add_argument(
        "--exposure-floor", type=float, default=0.1, help="exposure floor as a fraction of uniform (default: 0.1)"
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="maps_command", metavar="ACTION")
    b = sub.add_parser(
        "build", help="collect map data from simulated views and write the maps", description=DESCRIPTION
    )
    b.add_argument("--object-set", default="boxes", help="object set (default: boxes)")
    add_split_argument(
        b, "train", "which objects of the set; all = every object, e.g. every mesh of a dir: folder (default: train)"
    )
    b.add_argument(
        "--views",
        type=int,
        default=80,
        help="views per object, drawn from 5 elevations x 120 azimuths (default: 80, the paper's)",
    )
    b.add_argument(
        "--max-objects",
        type=int,
        default=0,
        help="use a seeded subset of this many objects of the split (default: 0 = all)",
    )
    b.add_argument("--seed", type=int, default=0, help="base seed (default: 0)")
    add_engine_arguments(b)
    b.add_argument("--image-size", default="320x240", help="depth image WxH (default: 320x240)")
    b.add_argument("--num-samples", type=int, default=200, help="candidate-sampler samples per view (default: 200)")
    add_view_arguments(b, noise_help="depth noise (default: none, as the env)")
    b.add_argument(
        "--hand",
        default="gpd",
        choices=list(HANDS),
        help="hand of the candidates, images and labels: gpd (default, the shipped weights') or panda "
        "(weights trained for the Panda gripper need it)",
    )
    b.add_argument(
        "--exposure-grasps", type=int, default=64, help="ground-truth grasps per object for exposure (default: 64)"
    )
    b.add_argument("--out", required=True, help="maps file to write (.npz); a card goes beside it (.md)")
    b.add_argument("--records", default=None, help="records file (default: OUT with suffix .records.npz)")
    b.add_argument("--parts", default=None, help="folder of per-object partial results (default: OUT.parts)")
    b.add_argument(
        "--neighbourhood-only",
        action="store_true",
        help="score only candidates near the ground-truth grasps (fast; enough for --normalisation neighbourhood)",
    )
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_map_params(b)
    f = sub.add_parser("fit", help="build maps from a records file (other bandwidth / normalisation)")
    f.add_argument("records", help="records file written by `vpenv maps build` (*.records.npz)")
    f.add_argument("--out", required=True, help="maps file to write (.npz)")
    _add_map_params(f)
    c = sub.add_parser("compare", help="best views and grid correlation of two maps files (e.g. two detectors)")
    c.add_argument("a", help="maps file (.npz)")
    c.add_argument("b", help="maps file (.npz)")
    c.add_argument("--json", default=None, help="also write the comparison as JSON")
    p = sub.add_parser("plot", help="draw map files as the paper's Fig. 4 (one row per file)")
    p.add_argument("files", nargs="+", help="maps files (.npz)")
    p.add_argument("--out", required=True, help="image to write (.png, .pdf, ...)")
    p.add_argument(
        "--extent", type=float, default=None, help="show only |theta|, |phi| <= EXTENT rad (the paper shows 1.05)"
    )


def records_path(out: str | Path) -> Path:
    """Where ``vpenv maps build --out OUT`` writes its records."""
    out = Path(out)
    stem = out.name[:-4] if out.name.endswith(".npz") else out.name
    return out.with_name(stem + ".records.npz")


def card_path(out: str | Path) -> Path:
    """The card written beside a maps file (``maps.npz`` -> ``maps.md``)."""
    out = Path(out)
    return out.with_name((out.name[:-4] if out.name.endswith(".npz") else out.name) + ".md")


def _params(args: argparse.Namespace):
    from vpenv.maps.maps import MapParams

    return MapParams(
        resolution=args.resolution,
        bandwidth=args.bandwidth,
        normalisation=args.normalisation,
        exposure_floor=args.exposure_floor,
    )


def _print_maps(vm, path: Path) -> None:
    t, p, v = vm.best_view("tp_minus_fp")
    ta, pa, va = vm.best_view("accuracy")
    print(
        f"wrote {path}: {vm.label()}, {vm.info['objects']} objects, {vm.info['views']} views, "
        f"{vm.info['detections']} detections ({vm.info['true_positives']} true), normalisation {vm.params.normalisation}"
    )
    print(
        f"  best TP-FP view (theta, phi) = ({t:.2f}, {p:.2f}) value {v:.4g}; best accuracy view ({ta:.2f}, {pa:.2f}) = {va:.3f}"
    )


#: ``maps build`` options that are :class:`~vpenv.maps.build.BuildConfig` fields.
_BUILD_OPTIONS = (
    "object_set", "split", "sampler", "views", "seed", "max_objects", "num_samples", "noise", "exposure_grasps",
    "classifier", "neighbourhood_only", "detector", "hand",
)  # fmt: skip


def _build(args: argparse.Namespace) -> int:
    from vpenv.maps.build import BuildConfig, build_records, parts_dir
    from vpenv.maps.card import write_card
    from vpenv.maps.maps import ViewpointMaps

    size = image_size_option(args.image_size)
    if size is None:
        return 2
    error = detector_error(args.detector)
    if error:
        print(f"vpenv maps build: error: {error}", file=sys.stderr)
        return 2
    config = BuildConfig(width=size[0], height=size[1], **option_values(args, _BUILD_OPTIONS))
    params = _params(args)
    out = Path(args.out)
    start = time.perf_counter()
    parts = Path(args.parts) if args.parts else parts_dir(out)
    rec_path = Path(args.records) if args.records else records_path(out)
    built = run_on_engine(
        args,
        "vpenv maps build",
        lambda engine: build_records(config, parts, progress=not args.no_progress, engine=engine),
    )
    if built is None:
        return 2
    records, stats = built
    records.meta["command"] = (
        f"vpenv maps build --object-set {shlex.quote(args.object_set)}"
        + (f" --split {args.split}" if args.split != "train" else "")
        + f" --sampler {args.sampler} --views {args.views} "
        f"--max-objects {args.max_objects} --seed {args.seed} --workers {args.workers} --image-size {args.image_size} "
        f"--num-samples {args.num_samples} --noise {args.noise} --exposure-grasps {args.exposure_grasps} "
        f"--normalisation {args.normalisation} --out {shlex.quote(str(out))}"
        + (f" --classifier {shlex.quote(args.classifier)}" if args.classifier else "")
        + (f" --detector {shlex.quote(args.detector)}" if args.detector != "gpd" else "")
        + (f" --hand {args.hand}" if args.hand != "gpd" else "")
        + (" --neighbourhood-only" if args.neighbourhood_only else "")
        + (f" --records {shlex.quote(args.records)}" if args.records else "")
        + (f" --parts {shlex.quote(args.parts)}" if args.parts else "")
        + (f" --engine {args.engine}" if args.engine != "local" else "")
        + (f" --address {shlex.quote(args.address)}" if args.address else "")
    )
    records.meta["collect_minutes"] = round(stats["seconds"] / 60.0, 2)
    records.meta["worker_minutes"] = round(stats["worker_seconds"] / 60.0, 2)
    records.meta["workers"] = stats["workers"]
    records.meta["engine"] = stats["engine"]
    records.meta["object_names"] = [str(n) for n in records.object_names]
    records.save(rec_path)
    vm = ViewpointMaps.from_records(records, params)
    vm.info["build_minutes"] = round((time.perf_counter() - start) / 60.0, 2)
    vm.save(out)
    card = write_card(vm, card_path(out), records.summary())
    print(
        f"objects: {stats['objects']} ({stats['skipped']} resumed from {parts}), "
        f"collected in {stats['seconds'] / 60:.1f} min on {stats['workers']} worker(s) ({stats['engine']})"
    )
    print(f"records: {rec_path} {records.summary()}")
    _print_maps(vm, out)
    print(f"card: {card}")
    return 0


def _fit(args: argparse.Namespace) -> int:
    from vpenv.maps.card import write_card
    from vpenv.maps.data import MapRecords
    from vpenv.maps.maps import ViewpointMaps

    records = MapRecords.load(args.records)
    vm = ViewpointMaps.from_records(records, _params(args))
    vm.info["fit_command"] = (
        f"vpenv maps fit {shlex.quote(args.records)} --normalisation {args.normalisation} --bandwidth {args.bandwidth:.6g} "
        f"--resolution {args.resolution:g} --exposure-floor {args.exposure_floor:g} --out {shlex.quote(args.out)}"
    )
    _print_maps(vm, vm.save(args.out))
    print(f"card: {write_card(vm, card_path(args.out), records.summary())}")
    return 0


def _plot(args: argparse.Namespace) -> int:
    from vpenv.maps.maps import ViewpointMaps
    from vpenv.maps.plot import plot_maps

    maps = [ViewpointMaps.load(f) for f in args.files]
    path = plot_maps(maps, args.out, extent=args.extent)
    for f, vm in zip(args.files, maps):
        t, p, v = vm.best_view()
        print(f"{f}: {vm.label()} best TP-FP view ({t:.2f}, {p:.2f}) = {v:.4g}")
    print(f"wrote {path}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from vpenv.maps.compare import compare_maps
    from vpenv.maps.maps import ViewpointMaps

    a, b = ViewpointMaps.load(args.a), ViewpointMaps.load(args.b)
    result = compare_maps(a, b)
    print(f"A = {args.a} ({a.label()}, detector {a.info.get('config', {}).get('detector', 'gpd')})")
    print(f"B = {args.b} ({b.label()}, detector {b.info.get('config', {}).get('detector', 'gpd')})")
    print(f"{'map':<12} {'best view A (theta, phi)':>25} {'best view B':>15} {'apart rad':>10} {'correlation':>12}")
    for name, row in result.items():
        ta, pa = row["best_a"][:2]
        tb, pb = row["best_b"][:2]
        print(
            f"{name:<12} {f'({ta:.2f}, {pa:.2f})':>25} {f'({tb:.2f}, {pb:.2f})':>15} "
            f"{row['best_view_distance']:>10.2f} {row['correlation']:>12.3f}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"a": args.a, "b": args.b, "maps": result}, indent=1))
    return 0


def run(args: argparse.Namespace) -> int:
    actions = {"build": _build, "fit": _fit, "plot": _plot, "compare": _compare}
    if getattr(args, "maps_command", None) not in actions:
        print("usage: vpenv maps {build,fit,plot,compare} ... (see vpenv maps --help)", file=sys.stderr)
        return 2
    return actions[args.maps_command](args)
