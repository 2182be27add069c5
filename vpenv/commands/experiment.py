"""``vpenv experiment offline``: the paper's offline comparison (Table I, Figs. 4-6);
``vpenv experiment clutter``: its robot experiment in clutter (Sec. VI, Tables II-III)."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys

from vpenv.commands._args import (
    SPLITS,
    add_detector_argument,
    add_engine_arguments,
    add_split_argument,
    add_view_arguments,
    detector_error,
    image_size,
    run_on_engine,
    split_policies,
)

NAME = "experiment"
HELP = "the paper's experiments: `offline` runs Table I and Figs. 4-6 on the test split; `clutter` Tables II-III"
DESCRIPTION = (
    "offline: run random, head-on, smart, accuracy-map and oracle on the same seeded episodes of the test "
    "split of boxes and of cylinders; write Table I beside the paper's, Figs. 4 (maps), 5 and 6 (score "
    "histograms, top-n accuracy), results.json and report.md into OUT."
)
CLUTTER_DESCRIPTION = (
    "clutter: clear piles with the Panda in simulation using the viewing strategies 1-2-3, 1-2, 1-3 and 1 "
    "(paper Sec. VI) on the same seeded rounds; write Tables II (success rate, Wilson 95% CI) and III "
    "(failures by type) beside the paper's, results.json, attempts.jsonl (and its trimmed, gzipped copy "
    "attempts.jsonl.gz), rounds.jsonl, tables.md, plots and report.md into OUT. Every finished round is "
    "appended to OUT/records.jsonl as it finishes: run the same command again after a kill and it goes on "
    "from the finished rounds (another config in the same OUT is refused). --object-set SPEC (e.g. "
    "dir:FOLDER, boxes,cylinders; with --split) gives the piles your own objects, every one kept, and the "
    "report says how many fit the Panda's 8 cm opening. --strategies also takes steps joined by '+' (e.g. "
    "first+alignment-nearest, first+smart-map: the paper's own views 3 and 2), reported under those names; "
    "the report sets 1-3 / 1-2-3 beside them and 1-2 beside first+smart-map when the run has both. Several "
    "--error presets = an error sweep: one sub-folder per preset, plus sweep.png / sweep.md. --protocol "
    "vgn-pile / vgn-packed: the VGN/GIGA clutter-removal protocol (5 objects, fixed side "
    "view; strategies fixed and smart; stop after 2 failed grasps in a row or no detection), GSR and DR beside "
    "GIGA's table; with --robot floating (the Panda hand alone, every view reachable) as the peers ran it. "
    "The smart view ranks with the box map of the detector's weights: weights of another hand than GPD's "
    "(--classifier) need their own (--box-map, made by `vpenv maps build --hand panda --classifier WEIGHTS`)."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="experiment", metavar="EXPERIMENT")
    off = sub.add_parser("offline", help="Table I and Figs. 4-6 (paper Sec. V-B)", description=DESCRIPTION)
    off.add_argument("--episodes", type=int, default=200, help="episodes per policy and object set (default: 200)")
    off.add_argument("--seed", type=int, default=0, help="seed of episode 0 (default: 0)")
    off.add_argument("--out", required=True, help="output folder")
    add_engine_arguments(off)
    off.add_argument(
        "--object-sets", default="boxes,cylinders", help="comma-separated object sets (default: boxes,cylinders)"
    )
    add_split_argument(off, "test", "object split of the episodes; all = every object (default: test, the paper's)")
    off.add_argument(
        "--policies",
        default="random,head-on,smart,accuracy-map,oracle",
        help="comma-separated policy specs; NAME=SPEC names one (e.g. tp-map=smart:map=tp)",
    )
    off.add_argument("--num-views", type=int, default=32, help="candidate views K (default: 32)")
    off.add_argument("--image-size", type=image_size, default=(320, 240), help="depth image WxH (default: 320x240)")
    off.add_argument("--num-samples", type=int, default=200, help="detector samples per view (default: 200)")
    add_view_arguments(off, sampler_help="detector variant (default: curvature)")
    off.add_argument(
        "--maps",
        nargs="*",
        default=None,
        help="map files for the Fig. 4 panel (default: the shipped maps, the gpd detector's; with another "
        "--detector, build its maps with `vpenv maps build --detector SPEC` and give them here and as smart:FILE)",
    )
    off.add_argument(
        "--env-kwargs",
        nargs="*",
        default=None,
        metavar="KEY:VALUE",
        help="more ViewpointGrasp-v0 options, over the ones above (e.g. target_search:per_reset)",
    )
    off.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_clutter_arguments(sub)
    cmp = sub.add_parser(
        "compare",
        help="several offline runs side by side: smart/random TP and reward gap per run",
        description="Read the results.json of several `vpenv experiment offline` runs (e.g. one per noise model) "
        "and print, per run and object set, smart's true positives over random's beside the paper's 4.2x / 6.4x "
        "and smart's mean reward minus random's with its paired 95% interval; --out draws the figure.",
    )
    cmp.add_argument("runs", nargs="+", metavar="NAME=FOLDER", help="a run's name and its --out folder")
    cmp.add_argument("--out", default=None, help="write the figure here (PNG)")


def add_clutter_arguments(sub) -> None:
    """The ``clutter`` subcommand's parser (:data:`CLUTTER_DESCRIPTION`)."""
    from vpenv.noise_names import NOISE_MODELS

    cl = sub.add_parser("clutter", help="Tables II-III (paper Sec. VI) in simulation", description=CLUTTER_DESCRIPTION)
    cl.add_argument(
        "--protocol",
        default="paper",
        choices=["paper", "vgn-pile", "vgn-packed"],
        help="paper (default: 10 objects of 25, random first view) or the VGN/GIGA clutter-removal protocol",
    )
    cl.add_argument(
        "--strategies",
        default=None,
        help="comma-separated strategies (default: 1-2-3,1-2,1-3,1; with a vgn protocol fixed,smart); also any "
        "steps joined by '+', a first view first, e.g. first+smart-map+alignment-nearest (the paper's views 2 "
        "and 3: smart-map ranks by the map alone, alignment-nearest takes the closest candidate)",
    )
    cl.add_argument("--rounds", type=int, default=None, help="rounds per strategy (default: paper 20, vgn 100)")
    cl.add_argument("--seed", type=int, default=0, help="seeds the piles, errors and attempts (default: 0)")
    cl.add_argument(
        "--error",
        default="medium",
        help="kinematic/camera-mount error preset: none, small, medium, large (default: medium); "
        "several, comma-separated, = an error sweep",
    )
    cl.add_argument("--out", required=True, help="output folder")
    add_engine_arguments(cl)
    cl.add_argument("--objects", type=int, default=None, help="objects per pile (default: paper 10, vgn 5)")
    cl.add_argument(
        "--object-set",
        default=None,
        metavar="SPEC",
        help="the piles' objects: boxes, cylinders, pybullet, dir:PATH, several joined by commas, or default "
        "(the pile's default mix); every object is kept, also those too wide for the hand (results.json and "
        "the report count how many fit); default: the fitting pool (boxes, cylinders and meshes at most 7 cm "
        "across, every split)",
    )
    cl.add_argument(
        "--split",
        default=None,
        choices=list(SPLITS),
        help="split of --object-set; all = every object, e.g. every mesh of a dir: folder (default: test)",
    )
    cl.add_argument(
        "--pool",
        type=int,
        default=25,
        help="objects the piles are drawn from; a larger object set is sampled down to it (default: 25)",
    )
    cl.add_argument(
        "--layout", default=None, choices=["pile", "packed"], help="pile layout (default: pile; vgn: the protocol's)"
    )
    cl.add_argument(
        "--noise", default="none", choices=list(NOISE_MODELS), help="wrist camera depth noise (default: none)"
    )
    add_detector_argument(cl)
    cl.add_argument(
        "--classifier",
        default=None,
        metavar="WEIGHTS",
        help="the gpd detector's weights: a weights file (e.g. trained on Panda-hand data by `vpenv detector "
        "train`) or a shipped name (noise-augmented); default: the shipped default weights",
    )
    cl.add_argument(
        "--box-map",
        default=None,
        metavar="PATH",
        help="the maps file (.npz) the smart view ranks with; it must be built with the weights' hand (`vpenv "
        "maps build --object-set boxes --hand panda --classifier WEIGHTS --neighbourhood-only --normalisation "
        "neighbourhood`); default: the box map of --classifier (the shipped map for the shipped weights, a shipped "
        "map recorded for those weights, else an error asking for --box-map)",
    )
    cl.add_argument(
        "--robot",
        default="panda",
        choices=["panda", "floating"],
        help="the robot: panda (the arm beside the table, default) or floating (the Panda hand alone, "
        "every view reachable: the VGN/GIGA setting; the error model's joint offsets do not apply)",
    )
    cl.add_argument("--no-progress", action="store_true", help="no progress bar")


def check_clutter_classifier(config) -> None:
    """Load ``config.classifier`` and check it against the clutter detector's hand (the Panda's),
    in the process that starts the workers (a worker that cannot build its detector is restarted
    forever); a one-line ``ValueError`` otherwise."""
    from vpenv.grasp.resolve import classifier_image_params, resolve_classifier
    from vpenv.robot import PANDA_HAND

    try:
        classifier_image_params(resolve_classifier(config.classifier), PANDA_HAND)
    except ValueError as exc:
        raise ValueError(f"--classifier: {exc}") from exc


def check_clutter_box_map(config) -> None:
    """Resolve the smart view's box map of ``config`` (:func:`vpenv.clutter.rounds.clutter_box_map`)
    in the process that starts the workers, as :func:`check_clutter_classifier`; a one-line
    ``ValueError`` (``--box-map: ...`` for a given file) otherwise."""
    from vpenv.clutter.rounds import clutter_box_map

    try:
        clutter_box_map(config)
    except ValueError as exc:
        raise ValueError(f"--box-map: {exc}" if config.box_map is not None else str(exc)) from exc


def run_clutter_command(args: argparse.Namespace) -> int:
    """``vpenv experiment clutter``: the rounds (resumed from the records files of ``--out``), the
    outputs, the sweep and the report; prints the tables. Bad arguments, an object set that does
    not load, an ``--out`` that cannot be written and a records file of another config end in a
    one-line ``error:`` and exit status 2."""
    import time
    from pathlib import Path

    from vpenv.experiments.clutter import RECORDS_FILE, open_records, pool_summary, run_clutter
    from vpenv.experiments.clutter_findings import write_report
    from vpenv.experiments.clutter_report import (
        PROTOCOLS,
        protocol_config,
        resolve_strategies,
        sweep,
        table2_markdown,
        table3_markdown,
        vgn_table_markdown,
        write_outputs,
    )

    prog = "vpenv experiment clutter"

    def fail(message: str) -> int:
        print(f"{prog}: error: {message}", file=sys.stderr)
        return 2

    error = detector_error(args.detector)
    if error:
        return fail(error)
    proto = PROTOCOLS[args.protocol]
    given = None if args.strategies is None else [s.strip() for s in args.strategies.split(",") if s.strip()]
    names: list[str] = list(proto.strategies) if given is None else given
    presets = list(dict.fromkeys(p.strip() for p in args.error.split(",") if p.strip()))
    rounds = proto.rounds if args.rounds is None else args.rounds
    if args.split is not None and args.object_set is None:
        return fail("--split needs --object-set (the default fitting pool takes objects of every split)")
    split = args.split or "test"
    try:
        resolved = resolve_strategies(args.protocol, given)  # composed strategies by their own names
        names, runners = list(resolved), list(resolved.values())
        if not presets:
            raise ValueError("--error needs at least one preset")
        if isinstance(rounds, bool) or rounds < 1:
            raise ValueError(f"--rounds must be >= 1, got {rounds}")
        configs = {
            p: protocol_config(
                args.protocol,
                error=p,
                seed=args.seed,
                num_objects=args.objects,
                pool_size=args.pool,
                layout=args.layout,
                noise=args.noise,
                detector=args.detector,
                objects=args.object_set,
                split=split,
                robot=args.robot,
            )
            for p in presets
        }
        if args.classifier is not None:
            configs = {p: dataclasses.replace(c, classifier=args.classifier) for p, c in configs.items()}
            check_clutter_classifier(next(iter(configs.values())))
        if args.box_map is not None:
            configs = {p: dataclasses.replace(c, box_map=args.box_map) for p, c in configs.items()}
        check_clutter_box_map(next(iter(configs.values())))
        pool = pool_summary(next(iter(configs.values())))  # the same for every preset
    except ValueError as exc:
        return fail(str(exc))
    command = (
        f"{prog} --protocol {args.protocol} --strategies {','.join(names)} --rounds {rounds} --seed {args.seed} "
        f"--error {','.join(presets)} --workers {args.workers} --out {shlex.quote(args.out)}"
        + (f" --objects {args.objects}" if args.objects is not None else "")
        + (f" --object-set {shlex.quote(args.object_set)} --split {split}" if args.object_set is not None else "")
        + (f" --pool {args.pool}" if args.pool != 25 else "")
        + (f" --layout {args.layout}" if args.layout else "")
        + (f" --noise {args.noise}" if args.noise != "none" else "")
        + (f" --detector {shlex.quote(args.detector)}" if args.detector != "gpd" else "")
        + (f" --classifier {shlex.quote(args.classifier)}" if args.classifier is not None else "")
        + (f" --box-map {shlex.quote(args.box_map)}" if args.box_map is not None else "")
        + (f" --robot {args.robot}" if args.robot != "panda" else "")
        + (f" --engine {args.engine}" if args.engine != "local" else "")
        + (f" --address {shlex.quote(args.address)}" if args.address else "")
    )
    out = Path(args.out)
    dirs = {p: out if len(presets) == 1 else out / p for p in presets}
    resumed: dict[str, int] = {}
    try:  # every folder writable and every records file of this config, before any round runs
        for p, config in configs.items():
            done = open_records(dirs[p] / RECORDS_FILE, config)
            resumed[p] = sum(1 for key in done if key[0] in runners and key[1] < rounds)
    except ValueError as exc:  # RecordsMismatch
        return fail(str(exc))
    except OSError as exc:
        return fail(f"cannot write the run into --out {args.out}: {exc}")
    for p, n in resumed.items():
        if n:
            print(f"resuming: {n} finished round(s) in {dirs[p] / RECORDS_FILE}", file=sys.stderr)
    results: dict[str, dict] = {}

    def run_presets(engine) -> dict[str, dict]:
        for p, config in configs.items():
            t0 = time.perf_counter()
            stats: dict = {}
            records = run_clutter(
                config,
                runners,
                rounds,
                engine=engine,
                workers=args.workers,
                progress=not args.no_progress,
                records=dirs[p] / RECORDS_FILE,
                stats=stats,
            )
            run = {
                "command": command,
                "engine": engine.name,
                "workers": int(engine.workers),
                "resumed_rounds": int(stats.get("resumed", 0)),
            }
            results[p] = write_outputs(
                records,
                config,
                dirs[p],
                protocol_name=args.protocol,
                strategies=names,
                run=run,
                wall_seconds=time.perf_counter() - t0,
                pool=pool,
            )
        return results

    if run_on_engine(args, prog, run_presets) is None:
        return 2
    try:
        sweep_info = sweep(results, out) if len(presets) > 1 else None
        report = write_report(
            out / "report.md", list(dirs.values()), command=command, sweep_dir=out if sweep_info else None
        )
    except OSError as exc:
        return fail(f"cannot write the report into --out {args.out}: {exc}")
    for p, res in results.items():
        print(f"\n## error {p}\n")
        if args.protocol == "paper":
            print("Table II\n")
            print(table2_markdown(res))
            print("\nTable III\n")
            print(table3_markdown(res))
        else:
            print(vgn_table_markdown([res]))
            print()
            print(table3_markdown(res))
    if sweep_info is not None:
        print("\n## error sweep\n")
        print(sweep_info["table"])
    if pool["too_wide"]:
        print(
            f"\n{pool['fit']} of the pool's {pool['objects']} objects fit the hand's {pool['opening'] * 100:.0f} cm "
            f"opening; the others are kept: {', '.join(pool['too_wide'])}"
        )
    print(
        f"\nwrote {report}, results.json, attempts.jsonl(.gz), records.jsonl, tables.md and plots"
        + (" per preset" if len(presets) > 1 else "")
    )
    return 0


def run(args: argparse.Namespace) -> int:
    if getattr(args, "experiment", None) == "clutter":
        return run_clutter_command(args)
    if getattr(args, "experiment", None) == "compare":
        return run_compare_command(args)
    if getattr(args, "experiment", None) != "offline":
        print("usage: vpenv experiment {offline,clutter,compare} [...] (see vpenv experiment --help)", file=sys.stderr)
        return 2
    from vpenv.experiments.offline import run_offline, table1_markdown

    error = detector_error(args.detector)
    if error:
        print(f"vpenv experiment offline: error: {error}", file=sys.stderr)
        return 2
    sets = [s.strip() for s in args.object_sets.split(",") if s.strip()]
    policies = split_policies(args.policies)
    env_kwargs = {
        "num_views": args.num_views,
        "image_size": tuple(args.image_size),
        "num_samples": args.num_samples,
        "noise": args.noise,
        "sampler": args.sampler,
    }
    if args.classifier:
        env_kwargs["classifier"] = args.classifier
    if args.detector != "gpd":  # the default stays out of the run keys, so earlier cached runs are reused
        env_kwargs["detector"] = args.detector
    from vpenv.training.sb3 import parse_key_values

    try:
        env_kwargs.update(parse_key_values(args.env_kwargs))
    except ValueError as exc:
        print(f"vpenv experiment offline: error: --env-kwargs: {exc}", file=sys.stderr)
        return 2
    command = (
        f"vpenv experiment offline --episodes {args.episodes} --seed {args.seed} --out {shlex.quote(args.out)} "
        f"--workers {args.workers} --object-sets {','.join(sets)} --split {args.split} --policies {','.join(policies)} "
        f"--num-views {args.num_views} --image-size {args.image_size[0]}x{args.image_size[1]} "
        f"--num-samples {args.num_samples} --noise {args.noise} --sampler {args.sampler}"
        + (f" --classifier {shlex.quote(args.classifier)}" if args.classifier else "")
        + (f" --detector {shlex.quote(args.detector)}" if args.detector != "gpd" else "")
        + (" --maps " + " ".join(shlex.quote(m) for m in args.maps) if args.maps else "")
        + (" --env-kwargs " + " ".join(shlex.quote(kv) for kv in args.env_kwargs) if args.env_kwargs else "")
        + (f" --engine {args.engine}" if args.engine != "local" else "")
        + (f" --address {shlex.quote(args.address)}" if args.address else "")
    )
    summary = run_on_engine(
        args,
        "vpenv experiment offline",
        lambda engine: run_offline(
            args.out,
            episodes=args.episodes,
            seed=args.seed,
            object_sets=sets,
            policies=policies,
            env_kwargs=env_kwargs,
            maps_files=args.maps,
            command=command,
            progress=not args.no_progress,
            split=args.split,
            engine=engine,
        ),
    )
    if summary is None:
        return 2
    print(table1_markdown(summary["results"]))
    print()
    for v in summary["verdicts"]:
        mark = "n/a" if v["reproduces"] is None else ("yes" if v["reproduces"] else "NO ")
        print(f"[{mark}] {v['finding']}: {v['evidence']}")
    print(f"\nwrote {args.out}/report.md, results.json and figures")
    return 0


def run_compare_command(args: argparse.Namespace) -> int:
    """``vpenv experiment compare NAME=FOLDER ... [--out FIGURE]``."""
    from vpenv.experiments.compare import plot_ratios, ratios_markdown, run_ratios

    rows = []
    try:
        for item in args.runs:
            name, sep, folder = item.partition("=")
            if not sep or not name or not folder:
                raise ValueError(f"expected NAME=FOLDER, got {item!r}")
            rows += run_ratios(name, folder)
    except ValueError as exc:
        print(f"vpenv experiment compare: error: {exc}", file=sys.stderr)
        return 2
    print(ratios_markdown(rows), end="")
    if args.out:
        print(f"wrote {plot_ratios(rows, args.out)}")
    return 0
