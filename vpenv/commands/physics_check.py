"""``vpenv physics-check``: agreement of the geometric grasp labels with PyBullet grasp trials."""

from __future__ import annotations

import argparse
import json
import time

from vpenv.commands._args import add_split_argument

NAME = "physics-check"
HELP = "close a simulated gripper on sampled candidates; compare with the mesh ground truth"
DESCRIPTION = (
    "Renders views of objects from an object set, samples GPD candidates, labels them with the "
    "mesh ground truth, and runs a PyBullet trial for a balanced sample of them (approach, close, "
    "lift, shake). Prints the agreement matrix (geometric label x held in physics). With --robot "
    "panda the Franka Panda executes the candidates instead (IK, planned approach, close, lift; "
    "vpenv.experiments.label_agreement), per object set, and prints one row per set."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--object-set",
        default=None,
        help="object set spec (default boxes); with --robot panda a comma-separated list of sets, "
        "each measured on its own (default boxes,cylinders,pybullet)",
    )
    add_split_argument(parser, "test", "which split (default test)")
    parser.add_argument("--samples", type=int, default=50, help="number of candidates to try (default 50)")
    parser.add_argument("--objects", type=int, default=5, help="at most this many objects of the set (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of poses, views and picks (default 0)")
    parser.add_argument("--json", default=None, metavar="FILE", help="also write the report as JSON")
    parser.add_argument(
        "--robot",
        default="floating",
        choices=["floating", "panda"],
        help="who closes on the candidates: the floating two-finger gripper (default) or the Panda arm",
    )
    parser.add_argument(
        "--candidates",
        type=int,
        default=None,
        help="--robot panda: executed candidates per object set (default 200; unplannable ones are counted apart)",
    )
    parser.add_argument("--workers", type=int, default=None, help="--robot panda: worker processes (default 1)")
    parser.add_argument(
        "--compare-floating",
        action="store_true",
        help="--robot panda: also run the floating gripper (--samples candidates) on each set and print it beside",
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from vpenv.experiments.physics_check import run_physics_check
    from vpenv.objects import load_object_set

    if args.samples < 1:
        raise SystemExit("--samples must be positive")
    if args.objects < 1:
        raise SystemExit("--objects must be positive")
    if args.robot == "panda":
        return _run_panda(args)
    for flag, value in (("--candidates", args.candidates), ("--workers", args.workers)):
        if value is not None:
            raise SystemExit(f"{flag} is for --robot panda (the floating gripper tries --samples candidates)")
    if args.compare_floating:
        raise SystemExit("--compare-floating is for --robot panda")
    if args.object_set is None:
        args.object_set = "boxes"
    split = None if args.split == "all" else args.split
    models = load_object_set(args.object_set, split=split, seed=args.seed)[: args.objects]
    if not models:
        raise SystemExit(f"object set {args.object_set!r} has no objects in split {args.split!r}")
    rng = np.random.default_rng(args.seed)
    start = time.perf_counter()
    report = run_physics_check(models, args.samples, rng, progress=True)
    report["seconds"] = round(time.perf_counter() - start, 2)
    report["command"] = (
        f"vpenv physics-check --object-set {args.object_set} --split {args.split} --samples {args.samples} --objects {args.objects} --seed {args.seed}"
    )
    print(f"objects: {', '.join(report['objects'])}")
    print(f"{'':>16} {'held':>6} {'dropped':>8}")
    print(f"{'label true':>16} {report['true_held']:>6} {report['true_dropped']:>8}")
    print(f"{'label false':>16} {report['false_held']:>6} {report['false_dropped']:>8}")
    print(
        f"agreement {report['agreement']:.3f} over {report['n']} candidates; "
        f"geometric positives that held: {report['precision']:.3f}  ({report['seconds']} s)"
    )
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(report, handle, indent=2)
    return 0


def _floating_line(report: dict) -> str:
    return f"{report['agreement']:.3f} / {report['precision']:.3f} (n={report['n']})"


#: The Panda table's columns: heading and alignment (the object set left, the figures right).
_PANDA_COLUMNS = (
    ("object set", "<12"),
    ("executed", ">8"),
    ("tried", ">6"),
    ("agreement", ">9"),
    ("95% CI", ">14"),
    ("true held", ">13"),
    ("false failed", ">13"),
    ("unplannable g/pre/path/appr", ">28"),
    ("s", ">7"),
)
#: With ``--compare-floating``: the floating gripper's figures, after two spaces.
_FLOATING_COLUMN = ("floating agreement / true held", ">30")


def _panda_table_line(cells: list[str], floating: str | None) -> str:
    """One line of the Panda table: ``cells`` under :data:`_PANDA_COLUMNS`, then ``floating``
    (when given) under :data:`_FLOATING_COLUMN`."""
    line = " ".join(f"{cell:{align}}" for cell, (_, align) in zip(cells, _PANDA_COLUMNS, strict=True))
    return line if floating is None else f"{line}  {floating:{_FLOATING_COLUMN[1]}}"


def _run_panda(args: argparse.Namespace) -> int:
    """``--robot panda``: :func:`vpenv.experiments.label_agreement.run_label_agreement`, one row per set."""
    import numpy as np

    from vpenv.experiments.label_agreement import DEFAULT_CATEGORIES, AgreementParams, run_label_agreement
    from vpenv.experiments.physics_check import run_physics_check

    candidates = 200 if args.candidates is None else args.candidates
    workers = 1 if args.workers is None else args.workers
    if candidates < 1:
        raise SystemExit("--candidates must be positive")
    if workers < 1:
        raise SystemExit("--workers must be positive")
    spec = ",".join(DEFAULT_CATEGORIES) if args.object_set is None else args.object_set
    categories = [part.strip() for part in spec.split(",") if part.strip()]
    if not categories:
        raise SystemExit("--object-set names no object set")
    params = AgreementParams(candidates=candidates, objects=args.objects, split=args.split)
    try:
        report = run_label_agreement(
            categories, params, seed=args.seed, object_seed=args.seed, workers=workers, progress=True
        )
    except ValueError as exc:
        raise SystemExit(f"physics-check: error: {exc}") from None
    report["robot"] = "panda"
    report["command"] = (
        f"vpenv physics-check --robot panda --object-set {','.join(categories)} --split {args.split} "
        f"--candidates {candidates} --objects {args.objects} --seed {args.seed} --workers {workers}"
        + (f" --compare-floating --samples {args.samples}" if args.compare_floating else "")
    )
    if args.compare_floating:
        from vpenv.objects import load_object_set

        split = None if args.split == "all" else args.split
        for row in report["categories"]:
            models = load_object_set(row["category"], split=split, seed=args.seed)[: args.objects]
            floating = run_physics_check(models, args.samples, np.random.default_rng(args.seed))
            row["floating"] = {
                k: floating[k]
                for k in ("n", "agreement", "precision", "true_held", "true_dropped", "false_held", "false_dropped")
            }
    print(f"Panda executions of mesh-labelled candidates (Panda hand), split {args.split}, seed {args.seed}")
    headings = [heading for heading, _ in _PANDA_COLUMNS]
    print(_panda_table_line(headings, _FLOATING_COLUMN[0] if args.compare_floating else None))
    for row in report["categories"]:
        lo, hi = row["agreement_ci95"]
        interval = f"[{lo:.2f}, {hi:.2f}]"
        positives = row["true_held"] + row["true_dropped"]
        negatives = row["false_held"] + row["false_dropped"]
        true_held = f"{row['true_held']}/{positives} {row['true_held_fraction']:.2f}"
        false_failed = f"{row['false_dropped']}/{negatives} {row['false_failed_fraction']:.2f}"
        unplannable = "/".join(str(v) for v in row["unreachable"].values())
        cells = [row["category"], str(row["executed"]), str(row["tried"]), f"{row['agreement']:.3f}", interval]
        cells += [true_held, false_failed, unplannable, f"{row['seconds']:.1f}"]
        print(_panda_table_line(cells, _floating_line(row["floating"]) if args.compare_floating else None))
    for row in report["categories"]:
        reasons = ", ".join(f"{k} {v}" for k, v in row["unreachable_grasp_reasons"].items()) or "none"
        variants = row["agreement_by_label_variant"]
        cones = ", ".join(f"{k} deg {v:.3f}" for k, v in variants["friction_deg"].items())
        viable = ", ".join(f"{k} {v:.3f}" for k, v in variants["min_viable"].items())
        false_reasons = ", ".join(
            f"{k} {v['held']}/{v['held'] + v['failed']}" for k, v in row["mesh_false_by_reason"].items()
        )
        print(f"{row['category']}: unreachable_grasp by IK refusal: {reasons}")
        print(f"{row['category']}: mesh negatives held, by failing test: {false_reasons or 'none'}")
        print(f"{row['category']}: agreement had the labels used a friction cone of {cones}")
        print(f"{row['category']}: agreement had the labels needed viable contacts per side: {viable}")
    if not args.compare_floating:
        print(
            "floating-gripper figures for the same objects: vpenv physics-check --object-set SET "
            f"--split {args.split} --objects {args.objects} --seed {args.seed} (or add --compare-floating)"
        )
    print(f"total {report['seconds']} s with {workers} worker(s)")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(report, handle, indent=2)
    return 0
