"""The classifier cards: ``classifier.json`` (the record), ``classifier.md`` (all variants side
by side) and one ``classifier_{C}ch.md`` beside each weights file.

The JSON card is the source; the Markdown cards are rendered from it (:func:`write_cards`), so
``vpenv detector train`` and ``vpenv detector calibrate`` keep all three in step.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from vpenv.grasp.classifier import CARD_FILE, weights_file_name
from vpenv.grasp.precisions import FAST_PRECISIONS, PRECISION_NAMES
from vpenv.report_format import format_value, write_json

#: The Markdown card of all variants, beside the JSON card (:data:`CARD_FILE`).
CARD_MARKDOWN = "classifier.md"


def read_card(folder: str | os.PathLike) -> dict[str, Any]:
    """The JSON card in ``folder`` (``{}`` when there is none yet)."""
    path = Path(folder) / CARD_FILE
    return json.loads(path.read_text()) if path.is_file() else {}


def weights_facts(path: Path) -> dict[str, Any]:
    """What the card records of a weights file, so it describes exactly the file beside it."""
    return {"weights_bytes": path.stat().st_size, "weights_sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


def update_training_card(
    card: dict[str, Any],
    variants: dict[str, dict[str, Any]],
    *,
    command: str,
    seed: int,
    data_files: list[str],
    dataset_info: dict[str, Any],
    default_channels: int | None = None,
) -> dict[str, Any]:
    """``card`` (read from the folder, possibly empty) updated in place after training
    ``variants`` (channels -> training record): other variants are kept; the default variant
    is ``default_channels`` when given, else the one already recorded, else the widest."""
    card.setdefault("variants", {}).update(variants)
    card["command"] = command
    card["seed"] = seed
    card["dataset"] = {"file": " ".join(data_files), **dataset_info}
    if default_channels is not None:
        card["default_channels"] = default_channels
    card.setdefault("default_channels", max(int(c) for c in card["variants"]))
    return card


def render_variant_card(card: dict, channels: str) -> str:
    """The short Markdown card that sits next to one weights file (``classifier_{C}ch.md``)."""
    variant = card["variants"][str(channels)]
    test = variant.get("test") or {}
    summary = card.get("dataset", {}).get("summary", {})
    lines = [
        f"# `{variant.get('weights_file')}`: LeNet grasp classifier, {channels}-channel grasp images",
        "",
        f"- command: `{variant.get('command', card.get('command'))}`",
        f"- seed: {variant.get('config', {}).get('seed', card.get('seed'))}; data: `{variant.get('dataset_file') or card.get('dataset', {}).get('file')}` "
        "made by the `vpenv detector generate` runs listed in `classifier.md`",
        f"- training examples: {variant.get('train_examples')} ({variant.get('train_objects')} objects), validation objects: "
        f"{variant.get('val_objects')}, best epoch {variant.get('best_epoch')}, {variant.get('train_seconds', 0):.0f} s",
        f"- held-out test ({summary.get('test', {}).get('objects_with_examples')} objects never seen in training, "
        f"{variant.get('test_examples')} balanced examples): accuracy {test.get('accuracy', float('nan')):.4f}, "
        f"precision {test.get('precision', float('nan')):.4f}, recall {test.get('recall', float('nan')):.4f}, "
        f"ROC AUC {test.get('roc_auc', float('nan')):.4f}",
        f"- default variant: {'yes' if str(card.get('default_channels')) == str(channels) else 'no'} "
        f"(default: {card.get('default_channels')} channels)",
    ]
    fast = variant.get("test_by_precision") or {}
    if fast:
        cal = variant.get("calibration") or {}
        lines.append(
            "- held-out accuracy by inference precision: "
            + ", ".join(
                f"{p} {format_value((fast.get(p) or {}).get('accuracy'))}" for p in FAST_PRECISIONS if p in fast
            )
            + (
                f" (int8 activation ranges from {cal.get('samples')} training images, seed {cal.get('seed')}: "
                + (f"`{cal['command']}`)" if cal.get("command") else "measured by the training command)")
                if cal
                else ""
            )
        )
    lines += [
        "",
        "All variants side by side, the data and the notes: `classifier.md` / `classifier.json`.",
        "",
    ]
    return "\n".join(lines)


def write_cards(folder: str | os.PathLike, card: dict) -> None:
    """Write the JSON card, ``classifier.md`` and one card per weights file into ``folder``."""
    folder = Path(folder)
    write_json(folder / CARD_FILE, card)
    (folder / CARD_MARKDOWN).write_text(render_card(card))
    for key in card["variants"]:
        (folder / weights_file_name(key)).with_suffix(".md").write_text(render_variant_card(card, key))


def leaf_parts(info: dict) -> list[dict]:
    """The generation runs behind a dataset's info, flattening merges of merges."""
    parts = info.get("parts")
    if not parts:
        return [info] if info.get("command", "").startswith("vpenv detector generate") else []
    return [leaf for part in parts for leaf in leaf_parts(part)]


def _part_objects(part: dict) -> str:
    gen = part.get("generation") or {}
    summary = part.get("summary") or {}
    views = gen.get("views_per_object")
    test_views = gen.get("test_views_per_object")
    return (
        f"`{gen.get('objects')}`, at most {gen.get('max_per_set')} per set, {views} views per training object, "
        f"{views if test_views is None else test_views} per test object; "
        f"{(summary.get('train') or {}).get('objects_with_examples')} train / "
        f"{(summary.get('test') or {}).get('objects_with_examples')} test objects with examples"
    )


def _card_hand(card: dict) -> str | None:
    """The hand the card's variants were trained for (``None``: not recorded, older cards)."""
    hands = {v.get("hand") for v in card.get("variants", {}).values()} - {None}
    return ", ".join(sorted(hands)) or None


def render_card(card: dict) -> str:
    """The Markdown card for the shipped classifiers (from the JSON card)."""
    summary = card.get("dataset", {}).get("summary", {})
    gen = card.get("dataset", {}).get("generation", {})
    lines = [
        "# Grasp classifier weights (LeNet, GPD grasp images)",
        "",
        "Files: " + ", ".join(f"`{v['weights_file']}`" for v in card["variants"].values()) + ".",
        f"Default detector variant: **{card.get('default_channels')} channels** (`load_default_classifier()`).",
        "Format: `torch.save` of a plain dict, loaded with `torch.load(weights_only=True)`; weight matrices "
        "stored as int8 with one float scale per output unit (see `vpenv/grasp/classifier.py`). "
        "All metrics below are measured with the stored weights.",
        "",
        "## How they were made",
        "",
        *[
            f"- Data: `{part.get('command')}` ({part.get('seconds', 0):.0f} s): {_part_objects(part)}"
            for part in leaf_parts(card.get("dataset", {}))
        ],
        (
            f"- Data{' merged' if card.get('dataset', {}).get('parts') else ''}: `{card['dataset']['command']}`"
            if card.get("dataset", {}).get("command")
            else "- Data merged in memory by the training command (`--data` with several files)"
        ),
        "- Training (seed {}): ".format(card.get("seed"))
        + "; ".join(sorted({f"`{v.get('command', card.get('command'))}`" for v in card["variants"].values()})),
        f"- Every view: {gen.get('width')}x{gen.get('height')} depth, noise `{gen.get('noise')}`, "
        f"{gen.get('num_samples')} samples in a {gen.get('roi_radius')} m ball, labels from the mesh ground truth; "
        "train split objects for training, test split objects held out.",
        *(
            [f"- Hand: `{hand}` (candidates searched, imaged and labelled for it; the weights record it)"]
            if (hand := _card_hand(card))
            else []
        ),
    ]
    for split in ("train", "test"):
        s = summary.get(split, {})
        lines.append(
            f"- {split}: {s.get('objects_with_examples')} objects with examples (of {s.get('objects_requested')}), "
            f"{s.get('views_with_examples')} views, {s.get('positives')} positives / {s.get('negatives')} negatives"
        )
    lines += [
        "",
        "## Held-out test metrics (objects never seen in training, balanced classes, score > 0)",
        "",
        "| channels | accuracy | precision | recall | ROC AUC | test n | train n | val objects | mirrored | best epoch | train s | file MB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key in sorted(card["variants"], key=int, reverse=True):
        v = card["variants"][key]
        t = v.get("test") or {}
        lines.append(
            f"| {key} | {format_value(t.get('accuracy'))} | {format_value(t.get('precision'))} | {format_value(t.get('recall'))} | "
            f"{format_value(t.get('roc_auc'))} | {t.get('n', 'n/a')} | {v['train_examples']} | {v['val_objects']} | "
            f"{'yes' if v.get('mirror_augmentation') else 'no'} | {v['best_epoch']} | {v['train_seconds']:.0f} | {v['weights_bytes'] / 1e6:.2f} |"
        )
    lines += [
        "",
        "Test accuracy per object category (the test set is balanced overall, not per category):",
        "",
        "| channels | " + " | ".join(f"{c} acc (n)" for c in ("box", "cylinder", "other")) + " |",
        "|---|---|---|---|",
    ]
    for key in sorted(card["variants"], key=int, reverse=True):
        cats = card["variants"][key].get("test_by_category") or {}
        cells = [
            f"{format_value((cats.get(c) or {}).get('accuracy'))} ({(cats.get(c) or {}).get('n', 0)})"
            for c in ("box", "cylinder", "other")
        ]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    if any(v.get("test_by_precision") for v in card["variants"].values()):
        lines += [
            "",
            "Test accuracy (ROC AUC) by inference precision, same weights and test set "
            "(`GraspClassifier(precision=...)`; int8 uses the activation ranges stored in the file):",
            "",
            "| channels | " + " | ".join(PRECISION_NAMES) + " | int8 calibration |",
            "|---|---|---|---|---|",
        ]
        for key in sorted(card["variants"], key=int, reverse=True):
            v = card["variants"][key]
            tests = [v.get("test") or {}] + [(v.get("test_by_precision") or {}).get(p) or {} for p in FAST_PRECISIONS]
            text = [f"{format_value(c.get('accuracy'))} ({format_value(c.get('roc_auc'))})" for c in tests]
            cal = v.get("calibration") or {}
            how = f"{cal.get('samples')} training images, seed {cal.get('seed')}" if cal else "none"
            lines.append(f"| {key} | " + " | ".join(text) + f" | {how} |")
        given = {(v.get("calibration") or {}).get("command") for v in card["variants"].values()}
        commands = sorted(c for c in given if c is not None)
        if commands:
            lines += ["", "Calibrated by " + "; ".join(f"`{c}`" for c in commands) + "."]
    for note in card.get("notes", []):
        lines += ["", note]
    lines.append("")
    return "\n".join(lines)
