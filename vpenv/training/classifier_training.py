"""Train and evaluate the LeNet grasp classifier on a generated dataset.

* Training uses only the examples of training objects; a validation set of whole *objects*
  (``val_fraction`` of them, seeded) is held out from those for early stopping, so no view of a
  validation object is ever trained on.
* Each batch mirrors a random half of its images in the hand's x-z plane (a label-preserving
  augmentation, see :func:`~vpenv.grasp.images.mirror_grasp_images`) for the variants that can
  be mirrored exactly (3 channels); the others train on the images as they are.
* Classes are balanced by weighting the cross-entropy with inverse class frequencies.
* Adam, with the forward pass under bfloat16 autocast by default (~2.4x faster on CPUs with
  AVX512-BF16; weights, gradients and optimiser state stay float32);
* the epoch with the best validation accuracy is kept; training stops after
  ``patience`` epochs without improvement.
* Test metrics come from the examples of the test objects (never seen in training), for each
  channel variant, always computed with the weights as stored on disk.
* The weights record the hand their data were generated for (:func:`weights_hand_meta`:
  ``meta["hand"]``, ``meta["hand_geometry"]``, ``meta["image_volume"]``), so a detector built
  with another hand refuses them (:func:`vpenv.grasp.resolve.classifier_image_params`) and one
  built with theirs images with their volume.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from scipy.stats import rankdata

from vpenv.grasp.classifier import GraspClassifier, LeNet
from vpenv.grasp.hand import hand_geometry
from vpenv.grasp.images import CHANNEL_INDEX, MIRROR_INEXACT_CHANNELS, mirror_grasp_images
from vpenv.training.dataset import SPLIT_CODES, dataset_hand


@dataclass(frozen=True)
class TrainConfig:
    """Training hyper-parameters."""

    epochs: int = 10
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-5
    val_fraction: float = 0.15
    patience: int = 3
    seed: int = 0
    threads: int = 1
    max_train: int | None = None
    bf16: bool = True  # bfloat16 autocast for the forward pass (weights and Adam stay float32)
    mirror: bool = True  # mirror augmentation where exact (3 channels)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.patience < 1 or self.threads < 1:
            raise ValueError("epochs, batch_size, patience and threads must be >= 1")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if not self.lr > 0:
            raise ValueError(f"lr must be positive, got {self.lr}")


def weights_hand_meta(hand: str) -> dict[str, Any]:
    """What a weights file records of the hand ``hand`` (a :data:`~vpenv.grasp.hand.HANDS`
    name) its training data were made for: the name, the geometry and the image volume sized to
    it (:func:`~vpenv.grasp.images.hand_image_params`)."""
    from vpenv.grasp.images import hand_image_params

    geometry = hand_geometry(hand)
    volume = hand_image_params(geometry)
    return {
        "hand": hand,
        "hand_geometry": geometry.to_dict(),
        "image_volume": {k: getattr(volume, k) for k in ("outer_diameter", "depth", "height", "shadow_length")},
    }


def training_hand(data: dict[str, Any]) -> str | None:
    """The hand of ``data`` (:func:`~vpenv.training.dataset.dataset_hand`), ``None`` for arrays
    without generation info (synthetic data)."""
    return dataset_hand(data) if "config" in data else None


def split_objects(data: dict[str, NDArray], val_fraction: float, seed: int) -> tuple[NDArray, NDArray, NDArray]:
    """Example indices ``(train, val, test)``: val = a seeded fraction of training *objects*."""
    split = data["split"]
    objects = data["object_index"]
    train_objects = np.unique(objects[split == SPLIT_CODES["train"]])
    if len(train_objects) < 2:
        raise ValueError(
            f"need examples from at least 2 training objects for a validation split, got {len(train_objects)}"
        )
    rng = np.random.default_rng([seed, 7])
    n_val = min(len(train_objects) - 1, max(1, int(round(val_fraction * len(train_objects)))))
    val_objects = rng.choice(train_objects, size=n_val, replace=False)
    is_train_split = split == SPLIT_CODES["train"]
    is_val = is_train_split & np.isin(objects, val_objects)
    return (
        np.nonzero(is_train_split & ~is_val)[0],
        np.nonzero(is_val)[0],
        np.nonzero(split == SPLIT_CODES["test"])[0],
    )


def binary_metrics(scores: NDArray, labels: NDArray[np.bool_], threshold: float = 0.0) -> dict[str, Any]:
    """Accuracy, precision, recall, ROC AUC and confusion counts for ``score > threshold``."""
    scores = np.asarray(scores, dtype=np.float64)
    labels = np.asarray(labels, dtype=bool)
    pred = scores > threshold
    tp = int(np.sum(pred & labels))
    fp = int(np.sum(pred & ~labels))
    tn = int(np.sum(~pred & ~labels))
    fn = int(np.sum(~pred & labels))
    n = len(labels)
    n_pos, n_neg = int(labels.sum()), int((~labels).sum())
    if n_pos and n_neg:
        ranks = rankdata(scores)
        auc = float((ranks[labels].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))
    else:
        auc = math.nan
    return {
        "n": n,
        "positives": n_pos,
        "negatives": n_neg,
        "accuracy": (tp + tn) / n if n else math.nan,
        "balanced_accuracy": 0.5 * (tp / n_pos + tn / n_neg) if n_pos and n_neg else math.nan,
        "precision": tp / (tp + fp) if tp + fp else math.nan,
        "recall": tp / (tp + fn) if tp + fn else math.nan,
        "roc_auc": auc,
        "tp": tp,
        "fp": fp,
        "tn": tn,
        "fn": fn,
    }


def _batches(index: NDArray[np.int64], batch_size: int):
    for start in range(0, len(index), batch_size):
        yield index[start : start + batch_size]


def evaluate_classifier(
    classifier: GraspClassifier, images15: NDArray[np.uint8], labels: NDArray[np.bool_], index: NDArray[np.int64]
) -> dict[str, Any]:
    """Metrics of ``classifier`` on ``images15[index]`` (sliced to its channel variant)."""
    channels = list(CHANNEL_INDEX[classifier.channels])
    scores = np.concatenate(
        [classifier.scores(images15[b][:, channels]) for b in _batches(index, 512)] or [np.zeros(0, np.float32)]
    )
    return binary_metrics(scores, labels[index])


def evaluate_by_category(
    classifier: GraspClassifier, data: dict[str, NDArray], index: NDArray[np.int64]
) -> dict[str, Any]:
    """Metrics on ``index`` overall (``"all"``) and per object category; for data with pile views
    (``view_kind``, :mod:`vpenv.training.pile_dataset`) also per view kind: ``"isolated"`` (kind 0)
    and ``"pile_view_1"`` to ``"pile_view_3"``."""
    out = {"all": evaluate_classifier(classifier, data["images"], data["labels"], index)}
    categories = np.asarray(data["object_categories"])[data["object_index"][index]]
    for category in sorted(set(categories.tolist())):
        out[category] = evaluate_classifier(classifier, data["images"], data["labels"], index[categories == category])
    if "view_kind" in data:
        kinds = np.asarray(data["view_kind"])[index]
        for kind in sorted(set(kinds.tolist())):
            name = "isolated" if kind == 0 else f"pile_view_{kind}"
            out[name] = evaluate_classifier(classifier, data["images"], data["labels"], index[kinds == kind])
    return out


def train_classifier(
    data: dict[str, NDArray],
    channels: int,
    config: TrainConfig = TrainConfig(),
    progress: bool = True,
    log=print,
) -> tuple[GraspClassifier, dict[str, Any]]:
    """Train a LeNet on the ``channels`` variant of ``data``; returns it and its history."""
    if channels not in CHANNEL_INDEX:
        raise ValueError(f"channels must be one of {tuple(CHANNEL_INDEX)}, got {channels}")
    from tqdm.auto import tqdm

    hand = training_hand(data)  # before any work: a dataset of mixed hands is refused

    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng([config.seed, channels])
    images15, labels = data["images"], data["labels"]
    size = images15.shape[-1]
    train_idx, val_idx, test_idx = split_objects(data, config.val_fraction, config.seed)
    if config.max_train is not None and len(train_idx) > config.max_train:
        train_idx = np.sort(rng.choice(train_idx, size=config.max_train, replace=False))
    if len(train_idx) == 0 or len(val_idx) == 0:
        raise ValueError("no training or validation examples")
    chan = list(CHANNEL_INDEX[channels])
    mirror = config.mirror and not (MIRROR_INEXACT_CHANNELS & set(chan))

    # Normalisation from the training images of this variant (a subsample is plenty).
    probe = train_idx if len(train_idx) <= 2000 else rng.choice(train_idx, size=2000, replace=False)
    sample = images15[np.sort(probe)][:, chan].astype(np.float32) / 255.0
    mean, std = float(sample.mean()), float(sample.std() or 1.0)

    # torch's stubs of Module.to lack its memory_format keyword
    net = LeNet(channels, size).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    classifier = GraspClassifier(net, mean, std, "cpu", batch_size=512)
    n_pos = int(labels[train_idx].sum())
    n_neg = len(train_idx) - n_pos
    if n_pos == 0 or n_neg == 0:
        raise ValueError(f"training data need both classes (positives {n_pos}, negatives {n_neg})")
    weights = torch.tensor([len(train_idx) / (2.0 * n_neg), len(train_idx) / (2.0 * n_pos)], dtype=torch.float32)
    loss_fn = torch.nn.CrossEntropyLoss(weight=weights)
    optimiser = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)

    history: list[dict[str, Any]] = []
    best_acc, best_state, best_epoch, stale = -1.0, None, -1, 0
    t_start = time.perf_counter()
    for epoch in range(config.epochs):
        net.train()
        order = rng.permutation(train_idx)
        total, count = 0.0, 0
        bar = tqdm(
            list(_batches(order, config.batch_size)),
            desc=f"{channels}ch epoch {epoch + 1}",
            disable=not progress,
            leave=False,
        )
        for batch in bar:
            batch = np.sort(batch)
            batch_images = images15[batch][:, chan]
            if mirror:
                flip = rng.random(len(batch)) < 0.5
                batch_images[flip] = mirror_grasp_images(batch_images[flip], channels)
            x = classifier.prepare(batch_images).contiguous(memory_format=torch.channels_last)
            y = torch.as_tensor(labels[batch].astype(np.int64))
            optimiser.zero_grad(set_to_none=True)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=config.bf16):
                logits = net(x)
            loss = loss_fn(logits.float(), y)
            loss.backward()
            optimiser.step()
            total += loss.item() * len(batch)
            count += len(batch)
        net.eval()
        classifier.refresh()
        val = evaluate_classifier(classifier, images15, labels, val_idx)
        record = {
            "epoch": epoch + 1,
            "train_loss": total / max(count, 1),
            "val_accuracy": val["accuracy"],
            "val_balanced_accuracy": val["balanced_accuracy"],
            "val_roc_auc": val["roc_auc"],
            "seconds": time.perf_counter() - t_start,
        }
        history.append(record)
        log(
            f"[{channels}ch] epoch {epoch + 1}: loss {record['train_loss']:.4f}  val acc {val['accuracy']:.4f}  "
            f"val auc {val['roc_auc']:.4f}  ({record['seconds']:.0f} s)"
        )
        # Select on balanced accuracy (accuracy when the validation objects gave one class).
        score = val["balanced_accuracy"] if math.isfinite(val["balanced_accuracy"]) else val["accuracy"]
        if best_state is None or score > best_acc:
            best_acc, best_epoch, stale = score, epoch + 1, 0
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        else:
            stale += 1
            if stale >= config.patience:
                log(f"[{channels}ch] early stop: no validation gain for {config.patience} epochs")
                break
    net.load_state_dict(best_state)
    net.eval()
    classifier.refresh()
    info = {
        "channels": channels,
        "train_examples": int(len(train_idx)),
        "train_positives": int(n_pos),
        "train_negatives": int(n_neg),
        "val_examples": int(len(val_idx)),
        "val_objects": int(len(np.unique(data["object_index"][val_idx]))),
        "train_objects": int(len(np.unique(data["object_index"][train_idx]))),
        "test_examples": int(len(test_idx)),
        "mirror_augmentation": bool(mirror),
        "best_epoch": best_epoch,
        "best_val_balanced_accuracy": best_acc,
        "train_seconds": time.perf_counter() - t_start,
        "config": asdict(config),
        "history": history,
        "hand": hand,
    }
    classifier.meta = {
        "channels": channels,
        "seed": config.seed,
        "best_epoch": best_epoch,
        "train_examples": int(len(train_idx)),
        **(weights_hand_meta(hand) if hand is not None else {}),
    }
    return classifier, info
