"""``vpenv objects``: list the built-in object sets and their sizes, or the objects of one set."""

from __future__ import annotations

import argparse
import json
from typing import Any

from vpenv.commands._args import add_split_argument

NAME = "objects"
HELP = "list the object sets (train/test counts, categories) or the objects of one set"
DESCRIPTION = (
    "Without --set: a table of the built-in object sets (boxes, cylinders, pybullet) with their "
    "train/test counts and categories. With --set SPEC (any spec, e.g. dir:PATH?scale=0.001): one "
    "line per object with its split, category and bounding-box size."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--set", dest="spec", default=None, help="list the objects of this set spec instead of the summary"
    )
    add_split_argument(parser, "all", "with --set: which split (default all)")
    parser.add_argument("--seed", type=int, default=0, help="generator seed of the procedural sets (default 0)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def run(args: argparse.Namespace) -> int:
    from vpenv.objects import load_object_set, object_set_summary

    if args.spec is None:
        summary = object_set_summary(seed=args.seed)
        if args.json:
            print(json.dumps(summary, indent=2))
            return 0
        print(f"{'set':<10} {'train':>6} {'test':>6} {'total':>6}  categories       description")
        for name, row in summary.items():
            cats = ",".join(f"{k}:{v}" for k, v in row["categories"].items())
            print(f"{name:<10} {row['train']:>6} {row['test']:>6} {row['total']:>6}  {cats:<16} {row['description']}")
        print("user meshes: --object-set dir:PATH[?scale=0.001&category=box]  (OBJ/STL/PLY/GLB/GLTF/OFF)")
        return 0
    split = None if args.split == "all" else args.split
    models = load_object_set(args.spec, split=split, seed=args.seed)
    rows: list[dict[str, Any]] = [
        {"name": m.name, "split": m.split, "category": m.category, "extents_m": [round(float(e), 4) for e in m.extents]}
        for m in models
    ]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for row in rows:
        size = " x ".join(f"{100 * e:5.1f}" for e in row["extents_m"])
        print(f"{row['name']:<32} {row['split']:<5} {row['category']:<8} {size} cm")
    print(f"{len(rows)} objects")
    return 0
