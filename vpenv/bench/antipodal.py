"""``python -m vpenv.bench antipodal``: how the antipodal detector's scores agree with mesh labels.

Views: ``--views`` (default 20) rendered scenes, each of one object of ``--set`` / ``--split``
(default ``boxes``, ``test``; objects in turn) resting on the table in a sampled stable pose and
yaw, seen from 0.3 m (the env's standoff) along a direction drawn uniformly on the upper
hemisphere above 10 deg elevation, at 320x240 without noise. As the env does, the detectors see
the object's pixels (segmentation) within 8 cm (the env's ROI ball) of a random visible object
point, and sample 200 candidates there.

Detectors, on the same candidates (same cloud and rng: the antipodal detector and the CNN
detector run the same hand search; the bench checks that the candidates are identical):

* ``antipodal``: :class:`vpenv.grasp.antipodal.AntipodalDetector` as built by
  ``build_detector(DetectorSettings(name="antipodal"))``;
* ``antipodal strict``: the same score with ``assume_hidden=False`` (both contacts must be
  seen: the mesh test's two-sided rule applied to the visible cloud as it is);
* ``cnn``: ``build_detector(DetectorSettings())``, the GPD-style detector with the shipped weights.

Each candidate is labelled by :class:`vpenv.grasp.ground_truth.MeshGroundTruth` on the placed
mesh. Reported, pooled over the views: candidates, true candidates (base rate), and per
detector the positives (score > threshold), true positives, precision = TP / positives, recall =
TP / true candidates, top-10 accuracy (counted as the env's reward is, but over the whole ROI rather than a target's
neighbourhood: the fraction of true grasps among each view's 10 best-scored positives, missing
ones counting as false, averaged over the views), and
the median scoring ms per view. Nothing is hard-coded.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
from pathlib import Path
from typing import Any

import numpy as np

from vpenv.bench._output import write_figures
from vpenv.commands._args import image_size
from vpenv.noise_names import NOISE_MODELS

NAME = "antipodal"
TOP_N = 10
HELP = "precision/recall of the antipodal detector's scores vs mesh labels, beside the CNN detector"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--views", type=int, default=20, help="rendered views (default 20)")
    parser.add_argument("--set", dest="object_set", default="boxes", help="object set (default boxes)")
    parser.add_argument("--split", default="test", choices=["train", "test"], help="object split (default test)")
    parser.add_argument("--samples", type=int, default=200, help="candidate samples per view (default 200)")
    parser.add_argument("--image-size", default="320x240", help="render WxH (default 320x240)")
    parser.add_argument("--standoff", type=float, default=0.30, help="camera distance, m (default 0.3)")
    parser.add_argument("--roi-radius", type=float, default=0.08, help="ROI ball radius, m (default 0.08)")
    parser.add_argument("--noise", default="none", choices=list(NOISE_MODELS), help="depth noise (default none)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="write the figures to this JSON file")


def _figures(scores: np.ndarray, labels: np.ndarray, threshold: float) -> dict:
    positives = scores > threshold
    tp = int(np.count_nonzero(positives & labels))
    n_pos, n_true = int(np.count_nonzero(positives)), int(np.count_nonzero(labels))
    return {
        "positives": n_pos,
        "true_positives": tp,
        "precision": tp / n_pos if n_pos else float("nan"),
        "recall": tp / n_true if n_true else float("nan"),
    }


def _top_n(scores: np.ndarray, labels: np.ndarray, threshold: float, n: int = TOP_N) -> float:
    pos = np.flatnonzero(scores > threshold)
    best = pos[np.argsort(-scores[pos], kind="stable")][:n]
    return float(np.count_nonzero(labels[best])) / n


def measure(args: argparse.Namespace) -> dict:
    """Render the views, run the detectors, label the candidates; the pooled figures."""
    from vpenv.grasp.antipodal import AntipodalDetector
    from vpenv.grasp.ground_truth import MeshGroundTruth
    from vpenv.grasp.resolve import DetectorSettings, build_detector
    from vpenv.objects import load_object_set
    from vpenv.perception.cloud import object_cloud
    from vpenv.sim import CameraIntrinsics, DepthCamera, Scene

    if args.views < 1:
        raise ValueError("--views must be at least 1")
    width, height = image_size(args.image_size)
    models = load_object_set(args.object_set, split=args.split)
    if not models:
        raise ValueError(f"object set {args.object_set!r} has no {args.split} objects")
    # an AntipodalDetector and a GraspDetector: their own attributes are read below
    antipodal: Any = build_detector(DetectorSettings(name="antipodal", num_samples=args.samples))
    cnn: Any = build_detector(DetectorSettings(num_samples=args.samples))
    strict = AntipodalDetector(antipodal.sampler, antipodal.table_height, params=antipodal.params, assume_hidden=False)
    camera = DepthCamera(CameraIntrinsics(width=width, height=height), noise=args.noise)
    hand = antipodal.hand
    rows = []
    pooled: dict[str, list] = {"antipodal": [], "antipodal strict": [], "cnn": [], "labels": []}
    ms: dict[str, list[float]] = {"antipodal": [], "cnn": []}
    same = True
    with Scene(table=True) as scene:
        for k in range(args.views):
            rng = np.random.default_rng([args.seed, k])
            model = models[k % len(models)]
            scene.clear()
            placed = scene.add_object(model, rng, collision="none")
            look = np.asarray(placed.mesh_world.bounds, dtype=np.float64).mean(axis=0)
            elevation = np.arcsin(rng.uniform(np.sin(np.deg2rad(10.0)), 1.0))  # uniform on the cap
            azimuth = rng.uniform(0.0, 2.0 * np.pi)
            direction = np.array(
                [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
            )
            image = camera.render(scene, look + args.standoff * direction, look, rng=rng)
            seen = np.flatnonzero(np.isfinite(image.depth) & (image.segmentation == placed.body_id))
            if seen.size == 0:
                rows.append({"view": k, "object": model.name, "candidates": 0, "true": 0})
                continue
            centre = image.points_world().reshape(-1, 3)[int(seen[int(rng.integers(seen.size))])]
            cloud = object_cloud(image, [placed.body_id], centre, args.roi_radius)
            det_a = antipodal.detect(cloud, np.random.default_rng([args.seed, k, 1]), centre, args.roi_radius)
            det_c = cnn.detect(cloud, np.random.default_rng([args.seed, k, 1]), centre, args.roi_radius)
            same &= bool(np.array_equal(det_a.candidates.poses, det_c.candidates.poses))
            cands = det_a.candidates
            labels = MeshGroundTruth(placed.mesh_world, hand).label(cands) if len(cands) else np.zeros(0, bool)
            view = det_a.view
            strict_scores = strict.score(view, cands).scores if view is not None else np.zeros(0)
            pooled["antipodal"].append(cands.scores)
            pooled["antipodal strict"].append(strict_scores)
            pooled["cnn"].append(det_c.candidates.scores)
            pooled["labels"].append(labels)
            ms["antipodal"].append(det_a.timings["classification"])
            ms["cnn"].append(det_c.timings["images"] + det_c.timings["classification"])
            rows.append(
                {
                    "view": k,
                    "object": model.name,
                    "elevation_deg": float(np.rad2deg(elevation)),
                    "points": det_a.num_points,
                    "candidates": len(cands),
                    "true": int(labels.sum()),
                    "antipodal_positives": int((cands.scores > antipodal.threshold).sum()),
                    "cnn_positives": int((det_c.candidates.scores > cnn.threshold).sum()),
                }
            )
    labels = np.concatenate(pooled["labels"]) if pooled["labels"] else np.zeros(0, bool)
    out: dict = {
        "set": args.object_set,
        "split": args.split,
        "views": args.views,
        "image": [width, height],
        "noise": args.noise,
        "samples": args.samples,
        "same_candidates": same,
        "candidates": len(labels),
        "true_candidates": int(labels.sum()),
        "base_rate": float(labels.mean()) if len(labels) else float("nan"),
        "antipodal_params": dataclasses.asdict(antipodal.params),
        "detectors": {},
        "per_view": rows,
    }
    thresholds = {"antipodal": antipodal.threshold, "antipodal strict": antipodal.threshold, "cnn": cnn.threshold}
    for name, threshold in thresholds.items():
        scores = np.concatenate(pooled[name]) if pooled[name] else np.zeros(0)
        out["detectors"][name] = _figures(scores, labels, threshold)
        tops = [_top_n(s, lab, threshold) for s, lab in zip(pooled[name], pooled["labels"])]
        out["detectors"][name][f"top{TOP_N}_accuracy"] = float(np.mean(tops)) if tops else float("nan")
    for name, values in ms.items():
        out["detectors"][name]["scoring_ms_median"] = float(statistics.median(values)) if values else float("nan")
    return out


def run(args: argparse.Namespace) -> int:
    figures = measure(args)
    print(
        f"{figures['views']} views of {figures['set']}/{figures['split']} at {figures['image'][0]}x{figures['image'][1]}"
        f" (noise {figures['noise']}), {figures['samples']} samples: {figures['candidates']} candidates, "
        f"{figures['true_candidates']} true (base rate {figures['base_rate']:.3f}); "
        f"same candidates for both detectors: {figures['same_candidates']}"
    )
    top = f"top{TOP_N}_accuracy"
    print(
        f"{'detector':<18} {'positives':>9} {'TP':>6} {'precision':>9} {'recall':>7} {'top-' + str(TOP_N):>7} {'score ms':>9}"
    )
    for name, f in figures["detectors"].items():
        ms = f.get("scoring_ms_median")
        ms_text = f"{ms:>9.1f}" if ms is not None else f"{'-':>9}"
        print(
            f"{name:<18} {f['positives']:>9d} {f['true_positives']:>6d} {f['precision']:>9.3f} {f['recall']:>7.3f}"
            f" {f[top]:>7.3f} {ms_text}"
        )
    p = figures["antipodal_params"]
    print(
        f"antipodal: mu={p['friction_coefficient']:.3f} ({np.rad2deg(np.arctan(p['friction_coefficient'])):.1f} deg),"
        f" min_coverage={p['min_coverage']}, assume_hidden={p['assume_hidden']}, check_palm={p['check_palm']};"
        " score ms: antipodal scoring / cnn images + classification, median per view"
    )
    if args.json is not None:
        write_figures(args.json, figures)
    return 0
