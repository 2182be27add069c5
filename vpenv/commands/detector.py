"""``vpenv detector generate|merge|train|calibrate|eval|pile-precision``: classifier training data,
training, int8 calibration, held-out metrics, and the top-1 precision on held-out piles."""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path

from vpenv.commands._args import (
    CHANNEL_VARIANTS,
    add_channels_argument,
    add_engine_arguments,
    engine_from_args,
    image_size_option,
)
from vpenv.grasp.precisions import CALIBRATION_SAMPLES, PRECISION_NAMES
from vpenv.noise_names import NOISE_MODELS
from vpenv.options import option_values

NAME = "detector"
HELP = "grasp classifier: generate labelled grasp images, train LeNet per channel variant, evaluate on held-out objects"
DESCRIPTION = (
    "generate: render views of training and test objects, sample GPD candidates around a random surface "
    "point, label them with the mesh ground truth, balance and store 15-channel grasp images (.npz). "
    "train: train LeNet for each channel variant with a validation split of training objects and early "
    "stopping; writes classifier_{C}ch.pt and the card classifier.json/.md. eval: metrics on the test "
    "objects (never seen in training) for each variant and inference precision. calibrate: measure the "
    "activation ranges int8 inference needs on a seeded sample of training images and store them in the "
    "weights files (train does it too). --hand panda: candidates, images and labels of the Panda gripper "
    "(weights trained on them record the hand and refuse another). --scenes piles: poured piles, wrist views "
    "placed as the clutter strategy's views 1/2/3, labels by the clutter ground truth (neighbours count). "
    "pile-precision: the clutter experiment's detector on held-out piles, its top-1 grasp per view "
    "labelled in the pile."
)


def _precisions(text: str) -> list[str]:
    values = [v.strip() for v in text.split(",") if v.strip()]
    if not values or any(v not in PRECISION_NAMES for v in values):
        raise argparse.ArgumentTypeError(
            f"precision must be a comma list of {', '.join(PRECISION_NAMES)} (got {text!r})"
        )
    return values


def _channels(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"channels must be a comma list of 15, 12, 3 (got {text!r})") from exc
    if not values or any(v not in CHANNEL_VARIANTS for v in values):
        raise argparse.ArgumentTypeError(f"channels must be a comma list of 15, 12, 3 (got {text!r})")
    return values


def _view_kinds(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"view kinds must be a comma list of 1, 2, 3 (got {text!r})") from exc
    if not values or any(v not in (1, 2, 3) for v in values) or len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"view kinds must be a comma list of 1, 2, 3 (got {text!r})")
    return values


def _exclude(text: str) -> tuple[str, ...]:
    """``--exclude-objects``: object names, ``clutter-meshes`` standing for the clutter experiment's."""
    names: list[str] = []
    for name in (v.strip() for v in text.split(",")):
        if name == "clutter-meshes":
            from vpenv.training.dataset import clutter_pool_meshes

            names += clutter_pool_meshes()
        elif name:
            names.append(name)
    return tuple(dict.fromkeys(names))


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def _add_data_argument(parser: argparse.ArgumentParser, help: str) -> None:
    """``--data FILE [FILE ...]`` (required): the datasets an action reads (see ``_load_data``)."""
    parser.add_argument("--data", required=True, nargs="+", help=help)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="detector_command", metavar="ACTION")
    g = sub.add_parser("generate", help="render, sample, label and store grasp images", description=DESCRIPTION)
    g.add_argument("--out", required=True, help="dataset file to write (.npz)")
    g.add_argument(
        "--objects",
        default="boxes,cylinders,pybullet",
        help="object sets (train split for training, test split for test)",
    )
    g.add_argument(
        "--max-per-set", type=int, default=None, help="seeded subset of at most this many objects of each set and split"
    )
    g.add_argument("--views-per-object", type=int, default=8, help="views of each training object (default: 8)")
    g.add_argument(
        "--test-views-per-object", type=int, default=None, help="views of each test object (default: as training)"
    )
    g.add_argument("--image-size", default="320x240", help="depth image WxH (default: 320x240)")
    g.add_argument("--noise", default="none", choices=list(NOISE_MODELS), help="depth noise model (default: none)")
    g.add_argument("--num-samples", type=int, default=100, help="candidate samples per view in the ROI (default: 100)")
    g.add_argument("--max-per-class", type=int, default=16, help="examples per class kept per view (default: 16)")
    g.add_argument(
        "--roi-radius", type=float, default=0.08, help="ball around a random surface point, m (default: 0.08)"
    )
    g.add_argument(
        "--candidates",
        default="roi",
        choices=["roi", "target"],
        help="roi: every candidate in the ROI ball around a random object point (default); "
        "target: only those in the neighbourhood of a true target grasp, as the env's reward counts",
    )
    g.add_argument(
        "--hand",
        default="gpd",
        choices=["gpd", "panda"],
        help="gpd: GPD's hand (default, the shipped data); panda: the Panda gripper (PANDA_HAND), its image volume",
    )
    g.add_argument(
        "--scenes",
        default="isolated",
        choices=["isolated", "piles"],
        help="isolated: one object per scene (default); piles: poured piles of the split's objects (the "
        "clutter experiment's pile settings), wrist views 1/2/3, clutter ground-truth labels",
    )
    g.add_argument("--piles", type=int, default=20, help="--scenes piles: piles of training objects (default: 20)")
    g.add_argument("--test-piles", type=int, default=None, help="piles of test objects (default: as --piles)")
    g.add_argument("--pile-objects", type=int, default=10, help="objects poured per pile (default: 10)")
    g.add_argument(
        "--view-kinds",
        type=_view_kinds,
        default=(1, 2, 3),
        help="the clutter views rendered per pile, comma list of 1, 2, 3 (default: 1,2,3)",
    )
    g.add_argument("--views-per-kind", type=int, default=4, help="views of each kind per pile (default: 4)")
    g.add_argument(
        "--fit-width",
        type=float,
        default=0.07,
        help="a pile's objects are at most this wide across their middle extent, m (default: 0.07, the clutter pool's)",
    )
    g.add_argument(
        "--exclude-objects",
        type=_exclude,
        default=(),
        metavar="NAMES",
        help="object names left out of every set, comma-separated; clutter-meshes = the clutter experiment's "
        "pybullet meshes (keeps them unseen in training)",
    )
    add_engine_arguments(g)
    g.add_argument("--seed", type=int, default=0, help="seeds the object choice and (unless --view-seed) the views")
    g.add_argument("--view-seed", type=int, default=None, help="seed of the views only: more views of the same objects")
    g.add_argument("--no-progress", action="store_true")

    m = sub.add_parser("merge", help="concatenate datasets of the same objects (different --view-seed)")
    m.add_argument("files", nargs="+", help="datasets written by `vpenv detector generate`")
    m.add_argument("--out", required=True, help="merged dataset to write (.npz)")

    t = sub.add_parser("train", help="train LeNet per channel variant", description=DESCRIPTION)
    _add_data_argument(t, "dataset(s) written by `vpenv detector generate`; several are merged in memory")
    t.add_argument("--channels", type=_channels, default=[15, 12, 3], help="variants to train (default: 15,12,3)")
    t.add_argument(
        "--out", default="vpenv/assets", help="folder for classifier_{C}ch.pt and the card (default: vpenv/assets)"
    )
    t.add_argument("--epochs", type=int, default=10)
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--patience", type=int, default=3, help="early stopping patience in epochs (default: 3)")
    t.add_argument(
        "--val-fraction", type=float, default=0.15, help="fraction of training objects held out for validation"
    )
    t.add_argument("--max-train", type=int, default=None, help="use at most this many training examples")
    t.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    t.add_argument("--no-bf16", action="store_true", help="train in float32 instead of bfloat16 autocast")
    t.add_argument(
        "--no-mirror", action="store_true", help="no mirror augmentation (applied to the 3-channel variant by default)"
    )
    t.add_argument(
        "--weights-dtype",
        default="int8",
        choices=["int8", "float16", "float32"],
        help="storage of the weights (default: int8)",
    )
    add_channels_argument(t, "--default-channels", "variant the default detector loads (card field)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--no-progress", action="store_true")

    c = sub.add_parser("calibrate", help="store int8 activation ranges in weights files", description=DESCRIPTION)
    _add_data_argument(c, "dataset(s) whose training-split images are sampled")
    c.add_argument(
        "--weights",
        default="vpenv/assets",
        help="folder holding classifier_{C}ch.pt and the card (default: vpenv/assets)",
    )
    c.add_argument("--channels", type=_channels, default=[15, 12, 3])
    c.add_argument(
        "--samples",
        type=int,
        default=CALIBRATION_SAMPLES,
        help=f"training images sampled (default: {CALIBRATION_SAMPLES})",
    )
    c.add_argument("--seed", type=int, default=0)

    pp = sub.add_parser(
        "pile-precision",
        help="top-1 precision of the clutter experiment's detector on held-out piles, per view",
        description=DESCRIPTION,
    )
    pp.add_argument(
        "--weights",
        default=None,
        help="classifier weights file or shipped name (default: the shipped default, trained on GPD-hand candidates)",
    )
    pp.add_argument("--piles", type=_positive_int, default=10, help="held-out piles (default: 10)")
    pp.add_argument(
        "--attempts-per-pile", type=_positive_int, default=1, help="attempts (views 1, 2, 3) per pile (default: 1)"
    )
    pp.add_argument("--seed", type=int, default=0, help="seeds the piles and the views (default: 0)")
    pp.add_argument(
        "--hand",
        default="panda",
        choices=["gpd", "panda"],
        help="the detector's hand (default: panda, the clutter one)",
    )
    pp.add_argument(
        "--objects",
        default="boxes,cylinders,pybullet",
        help="object sets whose test split (seed 0) the piles are poured from (default: boxes,cylinders,pybullet)",
    )
    pp.add_argument("--pile-objects", type=_positive_int, default=10, help="objects per pile (default: 10)")
    pp.add_argument("--fit-width", type=float, default=0.07, help="widest middle extent of a pile's objects, m")
    pp.add_argument("--noise", default="none", choices=list(NOISE_MODELS), help="wrist camera depth noise")
    pp.add_argument("--out", default=None, help="write the results to this JSON file")
    add_engine_arguments(pp)
    pp.add_argument("--no-progress", action="store_true")

    e = sub.add_parser("eval", help="held-out metrics per channel variant", description=DESCRIPTION)
    _add_data_argument(e, "dataset(s) written by `vpenv detector generate` (their test objects are used)")
    e.add_argument(
        "--weights", default="vpenv/assets", help="folder holding classifier_{C}ch.pt (default: vpenv/assets)"
    )
    e.add_argument("--channels", type=_channels, default=[15, 12, 3])
    e.add_argument("--json", default=None, help="write the metrics to this JSON file")
    e.add_argument("--threads", type=int, default=1)
    e.add_argument(
        "--precision",
        type=_precisions,
        default=[PRECISION_NAMES[0]],
        help=f"inference precisions to evaluate, comma list of {', '.join(PRECISION_NAMES)} (default: {PRECISION_NAMES[0]})",
    )


def run(args: argparse.Namespace) -> int:
    action = getattr(args, "detector_command", None)
    if action == "generate":
        return _generate(args)
    if action == "train":
        return _train(args)
    if action == "merge":
        return _merge(args)
    if action == "eval":
        return _eval(args)
    if action == "calibrate":
        return _calibrate(args)
    if action == "pile-precision":
        return _pile_precision(args)
    print("usage: vpenv detector {generate,merge,train,calibrate,eval,pile-precision} ...", file=sys.stderr)
    return 2


def _command_line(args: argparse.Namespace) -> str:
    """The equivalent ``vpenv detector ACTION ...`` command, from the parsed arguments."""
    parts = ["vpenv", "detector", args.detector_command]
    for key, value in sorted(vars(args).items()):
        if key in ("detector_command", "command", "_run") or value is None or value is False:
            continue
        if isinstance(value, tuple):
            value = list(value)
        if isinstance(value, list) and not value:
            continue
        flag = "--" + key.replace("_", "-")
        if value is True:
            parts.append(flag)
        elif isinstance(value, list) and key == "files":
            parts += [str(v) for v in value]
        elif isinstance(value, list) and key == "data":
            parts += [flag] + [str(v) for v in value]
        elif isinstance(value, list):
            parts += [flag, ",".join(str(v) for v in value)]
        else:
            parts += [flag, str(value)]
    return " ".join(shlex.quote(p) for p in parts)


#: ``detector generate`` options that are :class:`~vpenv.training.dataset.GenerationConfig` fields.
_GENERATION_OPTIONS = (
    "objects", "max_per_set", "views_per_object", "test_views_per_object", "noise", "roi_radius",
    "num_samples", "max_per_class", "seed", "view_seed", "candidates", "hand", "scenes", "piles", "test_piles",
    "pile_objects", "view_kinds", "views_per_kind", "fit_width", "exclude_objects",
)  # fmt: skip
#: ``detector train`` options that are :class:`~vpenv.training.classifier_training.TrainConfig` fields.
_TRAIN_OPTIONS = ("epochs", "batch_size", "lr", "val_fraction", "patience", "seed", "threads", "max_train")


def _generate(args: argparse.Namespace) -> int:
    from vpenv.training.dataset import (
        GenerationConfig,
        dataset_info,
        generate_dataset,
        save_dataset,
        set_dataset_info,
    )

    size = image_size_option(args.image_size)
    if size is None:
        return 2
    try:
        config = GenerationConfig(width=size[0], height=size[1], **option_values(args, _GENERATION_OPTIONS))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    engine = engine_from_args(args, "vpenv detector generate")
    if engine is None:
        return 2
    if config.scenes == "piles":
        from vpenv.training.pile_dataset import check_piles

        try:
            check_piles(config)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
    t0 = time.perf_counter()
    with engine:
        data = generate_dataset(config, progress=not args.no_progress, engine=engine)
    seconds = time.perf_counter() - t0
    info = dataset_info(data)
    info["command"] = _command_line(args)
    info["seconds"] = seconds
    set_dataset_info(data, info)
    path = save_dataset(args.out, data)
    print(json.dumps(info["summary"], indent=2))
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB, {len(data['labels'])} examples) in {seconds:.0f} s")
    return 0


def _merge(args: argparse.Namespace) -> int:
    from vpenv.training.dataset import dataset_info, load_dataset, merge_datasets, save_dataset, set_dataset_info

    try:
        merged = merge_datasets([load_dataset(f) for f in args.files])
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    info = dataset_info(merged)
    info["command"] = _command_line(args)
    set_dataset_info(merged, info)
    path = save_dataset(args.out, merged)
    print(json.dumps(info["summary"], indent=2))
    print(f"wrote {path} ({len(merged['labels'])} examples)")
    return 0


def _load_data(files: list[str]) -> dict | None:
    """The ``--data`` files (see ``load_dataset_files``), or ``None`` after printing the error."""
    from vpenv.training.dataset import load_dataset_files

    try:
        return load_dataset_files(files)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None


def _train(args: argparse.Namespace) -> int:
    from vpenv.training.cards import CARD_FILE, CARD_MARKDOWN, read_card, update_training_card, write_cards
    from vpenv.training.classifier_training import TrainConfig, split_objects
    from vpenv.training.dataset import dataset_info
    from vpenv.training.variants import train_variant

    data = _load_data(args.data)
    if data is None:
        return 1
    config = TrainConfig(bf16=not args.no_bf16, mirror=not args.no_mirror, **option_values(args, _TRAIN_OPTIONS))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    _, _, test_idx = split_objects(data, config.val_fraction, config.seed)
    command = _command_line(args)
    variants = {}
    for channels in args.channels:
        info, path = train_variant(
            data,
            channels,
            config,
            out,
            test_idx,
            weights_dtype=args.weights_dtype,
            command=command,
            progress=not args.no_progress,
        )
        variants[str(channels)] = info
        test = info["test"] or {}
        print(
            f"[{channels}ch] best epoch {info['best_epoch']}, {info['train_seconds']:.0f} s; "
            f"test acc {test.get('accuracy', math.nan):.4f} auc {test.get('roc_auc', math.nan):.4f}; "
            f"{path} {info['weights_bytes'] / 1e6:.2f} MB"
        )
    card = update_training_card(
        read_card(out),
        variants,
        command=command,
        seed=args.seed,
        data_files=args.data,
        dataset_info=dataset_info(data),
        default_channels=args.default_channels,
    )
    write_cards(out, card)
    print(f"wrote {out / CARD_FILE}, {out / CARD_MARKDOWN} and one card per weights file")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from vpenv.grasp.classifier import weights_file_name
    from vpenv.training.calibration import calibrate_variant
    from vpenv.training.cards import CARD_FILE, read_card, write_cards

    data = _load_data(args.data)
    if data is None:
        return 1
    folder = Path(args.weights)
    card = read_card(folder)
    for channels in args.channels:
        mismatch = _weights_hand_error(folder / weights_file_name(channels), data)
        if mismatch:
            print(f"error: {mismatch}", file=sys.stderr)
            return 1
        try:
            record, path = calibrate_variant(
                folder,
                card,
                channels,
                data,
                args.samples,
                args.seed,
                command=_command_line(args),
                data_label=" ".join(args.data),
            )
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        ranges = ", ".join(f"{k} [{lo:.2f}, {hi:.2f}]" for k, (lo, hi) in record["activation_ranges"].items())
        print(f"[{channels}ch] {record['samples']} training images: {ranges}; wrote {path}")
    if card:
        write_cards(folder, card)
        print(f"updated {folder / CARD_FILE} and the cards")
    return 0


def _weights_hand_error(path: Path, data: dict) -> str | None:
    """A one-line reason when the weights at ``path`` record another hand than ``data``'s."""
    from vpenv.grasp.classifier import GraspClassifier
    from vpenv.training.dataset import dataset_hand

    try:
        hand = GraspClassifier.load(path).meta.get("hand")
    except ValueError:
        return None  # a missing or unreadable file: the action names it itself
    have = dataset_hand(data) if "config" in data else None
    if hand is None or have is None or hand == have:
        return None
    return f"{path}: weights trained for the {hand} hand cannot be measured on {have}-hand data"


def _pile_precision(args: argparse.Namespace) -> int:
    from vpenv.experiments.pile_precision import (
        PilePrecisionConfig,
        classifier_facts,
        held_out_pool,
        pile_precision,
        precision_table,
    )
    from vpenv.report_format import write_json

    prog = "vpenv detector pile-precision"
    try:
        config = PilePrecisionConfig(
            weights=args.weights,
            piles=args.piles,
            attempts_per_pile=args.attempts_per_pile,
            seed=args.seed,
            hand=args.hand,
            objects=args.objects,
            pile_objects=args.pile_objects,
            fit_width=args.fit_width,
            noise=args.noise,
        )
    except ValueError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    engine = engine_from_args(args, prog)
    if engine is None:
        return 2
    try:  # before any pile: weights of another hand, unreadable weights, too few objects
        classifier_facts(config)
        held_out_pool(config)
    except ValueError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    with engine:
        results = pile_precision(config, engine=engine, progress=not args.no_progress)
    results["command"] = _command_line(args)
    print(precision_table(results))
    print(f"{config.piles} held-out piles in {results['seconds']:.0f} s; classifier: {results['classifier']}")
    if args.out:
        write_json(args.out, results)
        print(f"wrote {args.out}")
    return 0


def _eval(args: argparse.Namespace) -> int:
    import torch

    from vpenv.grasp.classifier import weights_file_name
    from vpenv.report_format import format_value, write_json
    from vpenv.training.calibration import evaluate_precision
    from vpenv.training.dataset import split_indices

    torch.set_num_threads(args.threads)
    data = _load_data(args.data)
    if data is None:
        return 1
    test_idx = split_indices(data, "test")
    if len(test_idx) == 0:
        print(f"error: {' '.join(args.data)} holds no test-object examples", file=sys.stderr)
        return 1
    results = {}
    by_precision: dict = {}
    print(
        f"{'channels':>8} {'inference':>9} {'accuracy':>9} {'precision':>9} {'recall':>7} {'roc_auc':>8} {'n':>6} {'tp':>5} {'fp':>5} {'tn':>5} {'fn':>5}"
    )
    for channels in args.channels:
        path = Path(args.weights) / weights_file_name(channels)
        mismatch = _weights_hand_error(path, data)
        if mismatch:
            print(f"error: {mismatch}", file=sys.stderr)
            return 1
        for inference in args.precision:
            try:
                m = evaluate_precision(path, channels, inference, data, test_idx)
            except ValueError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 1
            if inference == args.precision[0]:
                results[str(channels)] = m
            by_precision.setdefault(str(channels), {})[inference] = m
            cells = [format_value(m[k]) for k in ("accuracy", "precision", "recall", "roc_auc")]
            print(
                f"{channels:>8} {inference:>9} {cells[0]:>9} {cells[1]:>9} {cells[2]:>7} {cells[3]:>8} "
                f"{m['n']:>6} {m['tp']:>5} {m['fp']:>5} {m['tn']:>5} {m['fn']:>5}"
            )
    if args.json:
        write_json(
            args.json,
            {
                "data": " ".join(args.data),
                "command": _command_line(args),
                "variants": results,
                "by_precision": by_precision,
            },
        )
        print(f"wrote {args.json}")
    return 0
