"""``python -m vpenv.bench detect``: timings of the grasp detector's stages.

Default mode: a fixed box (half extents 0.03 x 0.05 x 0.09 m, as in the reference cloud ``box_view.pcd``,
docs/DESIGN.md section 6.6)
standing at the origin, one noise-free view at 320x240 from 0.3 m, 200 samples in the env's 8 cm
ball around a target grasp. Reported (median ms over ``--repeats``): render, cloud (depth image ->
points + normals), preprocess, sampling, ground truth, images, classification, the whole
detection; samples, candidates found, candidates kept, valid (true) candidates, positives and
candidates per second. Two scorings are measured:

* ``full``: every candidate found in the ROI is imaged, classified and labelled;
* ``near_target``: only candidates in the target grasp's neighbourhood (2 cm, 20 deg) are, as
  the env does (``keep`` filter). Candidates outside it never count toward the env's reward, so
  skipping their images, scores and labels changes no reported number.

The throughput ratio reported is ``(sampling + ground truth + images + classification) / render``
(preprocess included in sampling) for both scorings.

``env_view``: the env's own near-target step on the same scene, measured side by side in one
loop (every repeat renders and detects once per variant): the render as the env does it (table
hidden from the wrist camera: it cannot occlude the object, and TinyRenderer skips it) and as a
plain render of the scene (table drawn), the env's ROI cloud (object pixels in the 8 cm ball),
then detection with the target neighbourhood given to the hand search (``prefilter``, what the
env runs) and with the full hand search filtered afterwards (``full_search``, the env before the
prefilter). Both give the same candidates; the medians of each stage, their sum and the sum's
ratio to each render are reported.

``--cloud FILE.pcd --camera X,Y,Z``: run the detector alone on an ASCII PCD (fields x y z) at
100 and 500 samples on one thread, and print the figures beside GPD's reference timings for
``box_view.pcd`` (docs/DESIGN.md section 6.6). Every classifier precision in ``--precisions``
(float32, bfloat16, int8) is measured in the same run, interleaved repeat by repeat, so their
ratios are comparable on a noisy machine; every precision scores the same candidates.
``--cloud reference`` renders that reference view instead of reading a file
(:func:`reference_cloud`: the scene of section 6.6 at 640x480, 23,972 points against the
23,832 of the PCD that GPD was timed on, which this repository does not ship).

``--limits`` adds what bounds the classification and image stages on this machine (cloud mode):
the classifier's multiply-adds per image (:func:`lenet_flops`) against the single-thread
throughput of its own convolutions measured in the same run, in float32 and int8
(:func:`measure_conv_throughput`), the lower bound this gives for the scored candidates, and
the bytes the images occupy against the measured copy bandwidth.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from vpenv.bench._output import write_figures
from vpenv.commands._args import add_channels_argument, image_size
from vpenv.grasp.precisions import PRECISION_NAMES
from vpenv.machine import machine_facts, machine_summary
from vpenv.timing import ms_since

NAME = "detect"
HELP = "grasp detector stage timings (render, sampling, ground truth, images, classification) and GPD comparison"

#: GPD C++ reference on box_view.pcd, one thread (docs/DESIGN.md section 6.6): seconds.
GPD_REFERENCE = {
    100: {"hand_search_s": 0.32, "full_detection_s": 3.8, "candidates": 370, "of": 800},
    500: {"hand_search_s": 1.60, "full_detection_s": 19.3, "candidates": 1860, "of": 4000},
}
BOX_HALF_EXTENTS = (0.03, 0.05, 0.09)
#: The reference view of docs/DESIGN.md section 6.6: camera position and the point it looks at.
REFERENCE_CAMERA = (0.35, 0.15, 0.30)
REFERENCE_TARGET = (0.0, 0.0, 0.09)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", default=None, help="write the figures to this JSON file")
    parser.add_argument("--repeats", type=int, default=5, help="runs per figure; medians are reported (default: 5)")
    parser.add_argument("--samples", type=int, default=200, help="candidate samples (scene mode; default: 200)")
    parser.add_argument("--image-size", default="320x240", help="render WxH (scene mode; default: 320x240)")
    parser.add_argument("--distance", type=float, default=0.3, help="camera distance, m (default: 0.3)")
    parser.add_argument("--roi-radius", type=float, default=0.08, help="workspace ball, m (default: 0.08)")
    add_channels_argument(parser, "--channels", "classifier variant (default: the shipped default)")
    parser.add_argument("--weights", default=None, help="classifier weights file (default: the shipped default)")
    parser.add_argument(
        "--precision",
        default="float32",
        choices=list(PRECISION_NAMES),
        help="classifier inference precision (scene mode; default: float32)",
    )
    parser.add_argument(
        "--precisions",
        default=",".join(PRECISION_NAMES),
        help=f"precisions measured side by side (--cloud mode; default: {','.join(PRECISION_NAMES)})",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    parser.add_argument("--device", default="cpu", help="classifier device: cpu, cuda or auto (default: cpu)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--cloud",
        default=None,
        help="ASCII PCD to run the detector on alone (e.g. the reference box_view.pcd), or 'reference' to render it",
    )
    parser.add_argument("--camera", default=None, help="camera position X,Y,Z of the PCD view")
    parser.add_argument("--cloud-samples", default="100,500", help="sample counts for --cloud (default: 100,500)")
    parser.add_argument(
        "--limits",
        action="store_true",
        help="--cloud mode: also measure the classifier's and images' limits on this machine",
    )


def read_pcd(path: str | Path) -> np.ndarray:
    """Points ``(N, 3)`` of an ASCII PCD file with fields x y z (first three fields)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: PCD file not found")
    lines = path.read_text().splitlines()
    header: dict[str, list[str]] = {}
    start = None
    for i, line in enumerate(lines):
        parts = line.strip().split()
        if not parts or parts[0].startswith("#"):
            continue
        header[parts[0].upper()] = parts[1:]
        if parts[0].upper() == "DATA":
            start = i + 1
            break
    if start is None or header.get("DATA", [""])[0].lower() != "ascii":
        raise ValueError(f"{path}: only ASCII PCD files are supported")
    fields = [f.lower() for f in header.get("FIELDS", [])]
    if fields[:3] != ["x", "y", "z"]:
        raise ValueError(f"{path}: expected fields x y z first, got {fields}")
    data = np.loadtxt(lines[start:], dtype=np.float64, ndmin=2)
    if data.shape[1] < 3:
        raise ValueError(f"{path}: rows have {data.shape[1]} values, expected at least 3")
    points = data[:, :3]
    return points[np.all(np.isfinite(points), axis=1)]


def reference_cloud():
    """The reference view of docs/DESIGN.md section 6.6, rendered: a noise-free 640x480 view
    (55 deg vertical field of view) of the bench box standing at the origin, from
    :data:`REFERENCE_CAMERA` towards :data:`REFERENCE_TARGET`, table removed; a
    :class:`~vpenv.pointcloud.PointCloud` without normals (as read from a PCD)."""
    import trimesh

    from vpenv.objects import ObjectModel
    from vpenv.perception.cloud import object_cloud
    from vpenv.pointcloud import PointCloud
    from vpenv.sim import CameraIntrinsics, DepthCamera, Scene

    model = ObjectModel(
        "bench_box", "box", trimesh.creation.box(extents=2 * np.asarray(BOX_HALF_EXTENTS)), source="bench"
    )
    camera = DepthCamera(CameraIntrinsics(width=640, height=480), noise="none")
    with Scene(table=True) as scene:
        placed = scene.add_object(
            model,
            np.random.default_rng(0),
            position_xy=(0.0, 0.0),
            yaw=0.0,
            xy_range=0.0,
            stable_pose="upright",
            collision="none",
        )
        scene.show_table(False)
        image = camera.render(scene, np.asarray(REFERENCE_CAMERA), np.asarray(REFERENCE_TARGET))
        points = object_cloud(image, [placed.body_id]).points
    return PointCloud(points, None, np.asarray(REFERENCE_CAMERA, dtype=np.float64))


def lenet_flops(channels: int, image_size: int = 60) -> dict[str, int]:
    """Floating-point operations (2 per multiply-add) of one image through each LeNet layer."""
    side1 = image_size - 4
    side2 = side1 // 2 - 4
    flat = 50 * (side2 // 2) ** 2
    return {
        "conv1": 2 * side1 * side1 * 20 * channels * 25,
        "conv2": 2 * side2 * side2 * 50 * 20 * 25,
        "fc1": 2 * flat * 500,
        "fc2": 2 * 500 * 2,
    }


def _best_ms(fn, repeats: int = 7) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(ms_since(t0))
    return min(times)


def measure_conv_throughput(channels: int, batch: int = 64) -> dict[str, float]:
    """Single-thread GFLOP/s (float32) and GOP/s (int8) of LeNet's two convolutions on a
    channels-last batch of ``batch`` random images, measured now (best of 7), and of a
    1024^3 float32 matrix product (the CPU's float32 peak as torch reaches it)."""
    import warnings

    import torch

    from vpenv.grasp.classifier import LeNet
    from vpenv.grasp.inference import QuantizedLeNet, fold_normalisation, torch_threads

    flops = lenet_flops(channels)
    conv_flops = batch * (flops["conv1"] + flops["conv2"])
    gen = torch.Generator().manual_seed(0)
    pixels = (torch.randint(0, 256, (batch, channels, 60, 60), generator=gen, dtype=torch.uint8)).contiguous(
        memory_format=torch.channels_last
    )
    # torch's stubs of Module.to lack its memory_format keyword
    folded = fold_normalisation(LeNet(channels), 0.0, 1.0).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    ranges = {"conv1": [-2000.0, 2000.0], "conv2": [-2000.0, 2000.0], "fc1": [0.0, 100.0]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        quantized = QuantizedLeNet(folded, ranges).eval()
    out: dict[str, float] = {}
    with torch.inference_mode(), torch_threads(1), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.ao's notice that quantized tensors move to torchao
        x = pixels.float()
        pooled = torch.nn.functional.max_pool2d(folded.conv1(x), 2)
        out["float32_conv_gflops"] = conv_flops / 1e6 / _best_ms(lambda: (folded.conv1(x), folded.conv2(pooled)))
        qx = torch._make_per_tensor_quantized_tensor(pixels, 1.0, 0)
        qpooled = torch.nn.functional.max_pool2d(quantized.conv1(qx), 2)
        out["int8_conv_gops"] = conv_flops / 1e6 / _best_ms(lambda: (quantized.conv1(qx), quantized.conv2(qpooled)))
        a = torch.randn(1024, 1024, generator=gen)
        out["float32_matmul_gflops"] = 2 * 1024**3 / 1e6 / _best_ms(lambda: a @ a, repeats=3)
        buffer = torch.empty(32 << 20, dtype=torch.uint8)
        target = torch.empty_like(buffer)
        out["copy_gb_per_s"] = 2 * buffer.numel() / 1e6 / _best_ms(lambda: target.copy_(buffer), repeats=5)
    return out


def _limits(channels: int, runs: dict) -> dict:
    """The ``--limits`` figures of the cloud mode (see module doc) for ``runs[samples][precision]``."""
    measured = measure_conv_throughput(channels)
    flops = lenet_flops(channels)
    per_image = sum(flops.values())
    out: dict = {"flops_per_image": flops, "measured": measured, "by_samples": {}}
    for samples, rows in runs.items():
        n = max(row["candidates_found"] for row in rows.values())
        image_bytes = n * channels * 60 * 60
        out["by_samples"][samples] = {
            "images": n,
            "classifier_gflop": n * per_image / 1e9,
            "float32_conv_bound_ms": n * (flops["conv1"] + flops["conv2"]) / 1e6 / measured["float32_conv_gflops"],
            "int8_conv_bound_ms": n * (flops["conv1"] + flops["conv2"]) / 1e6 / measured["int8_conv_gops"],
            "image_mb": image_bytes / 1e6,
            "image_write_bound_ms": image_bytes / 1e6 / measured["copy_gb_per_s"],
        }
    return out


def _median(values: list[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def _classifier(args: argparse.Namespace, precision: str | None = None):
    from vpenv.grasp.resolve import resolve_classifier

    precision = args.precision if precision is None else precision
    return resolve_classifier(args.weights or None, precision, args.device, args.channels)


def _box_scene_figures(args: argparse.Namespace) -> dict:
    import trimesh

    from vpenv.geometry import neighbourhood_mask
    from vpenv.grasp.detector import GraspDetector
    from vpenv.grasp.ground_truth import MeshGroundTruth
    from vpenv.grasp.hand import HandGeometry
    from vpenv.grasp.sampler import CandidateSampler, SamplerParams, TargetNeighbourhood
    from vpenv.objects import ObjectModel
    from vpenv.perception import PerceptionConfig, ViewEvaluator
    from vpenv.sim import Scene

    width, height = image_size(args.image_size)
    hand = HandGeometry()
    classifier = _classifier(args)
    detector = GraspDetector(CandidateSampler(hand, SamplerParams(num_samples=args.samples)), classifier)
    evaluator = ViewEvaluator(PerceptionConfig(image_size=(width, height), roi_radius=args.roi_radius), detector)
    model = ObjectModel(
        "bench_box", "box", trimesh.creation.box(extents=2 * np.asarray(BOX_HALF_EXTENTS)), source="bench"
    )
    figures: dict = {
        "scene": {"box_half_extents": BOX_HALF_EXTENTS, "image": [width, height], "distance_m": args.distance}
    }
    with Scene(table=True) as scene:
        placed = scene.add_object(
            model,
            np.random.default_rng(args.seed),
            position_xy=(0.0, 0.0),
            yaw=0.0,
            xy_range=0.0,
            stable_pose="upright",
            collision="none",
        )
        centre = placed.mesh_world.bounds.mean(axis=0)
        direction = np.array([0.35, 0.15, 0.30]) - np.array([0.0, 0.0, 0.09])
        position = centre + args.distance * direction / np.linalg.norm(direction)
        truth = MeshGroundTruth(placed.mesh_world, hand)
        render_ms, cloud_ms = [], []
        for _ in range(args.repeats + 1):
            _, cloud, ms = evaluator.observe(scene, position, centre, None)  # the object's whole cloud
            render_ms.append(ms["render"])
            cloud_ms.append(ms["point_cloud"])
        render_ms, cloud_ms = render_ms[1:], cloud_ms[1:]  # first call warms up
        # Target grasp: a true grasp found on the view (seeded), as the env's target would be.
        probe = detector.detect(
            cloud, np.random.default_rng(args.seed), centre=centre, radius=args.roi_radius, ground_truth=truth
        )
        assert probe.candidates.labels is not None  # labelled: a ground truth was given
        true_index = np.nonzero(probe.candidates.labels)[0]
        if len(true_index) == 0:
            raise RuntimeError("no true grasp found on the bench view: cannot choose a target")
        target = probe.candidates.poses[np.random.default_rng(args.seed).choice(true_index)]
        target_centre = target[:3, 3] + target[:3, 0] * hand.hand_depth / 2.0

        def near_target(grasps):
            return neighbourhood_mask(target, grasps.poses, hand.hand_depth)

        figures["render_ms"] = _median(render_ms)
        figures["cloud_ms"] = _median(cloud_ms)
        figures["cloud_points"] = len(cloud)
        neighbourhood = TargetNeighbourhood(target, hand.hand_depth)
        for mode, keep in (("full", None), ("near_target", near_target)):
            runs = []
            for r in range(args.repeats):
                rng = np.random.default_rng([args.seed, r])
                t0 = time.perf_counter()
                det = detector.detect(
                    cloud,
                    rng,
                    centre=target_centre,
                    radius=args.roi_radius,
                    keep=keep,
                    ground_truth=truth,
                    neighbourhood=neighbourhood if keep is not None else None,
                )
                wall = ms_since(t0)
                runs.append((det, wall))
            timing = {stage: _median([d.timings[stage] for d, _ in runs]) for stage in runs[0][0].timings}
            det = runs[0][0]
            work = (
                timing["preprocess"]
                + timing["sampling"]
                + timing["keep"]
                + timing["ground_truth"]
                + timing["images"]
                + timing["classification"]
            )
            figures[mode] = {
                "timings_ms": timing,
                "detection_ms": _median([w for _, w in runs]),
                "samples": det.num_samples,
                "points_after_voxel": det.num_points,
                "candidates_found": _median([d.num_found for d, _ in runs]),
                "candidates_scored": _median([d.num_kept for d, _ in runs]),
                "valid_candidates": _median([int(d.candidates.labels.sum()) for d, _ in runs]),  # type: ignore[union-attr]
                "positives": _median([d.num_positives for d, _ in runs]),
                "true_positives": _median([d.num_true_positives for d, _ in runs]),
                "candidates_per_s": _median([d.num_found / max(w, 1e-9) * 1e3 for d, w in runs]),
                "ratio_to_render": work / figures["render_ms"],
            }
        figures["env_view"] = _env_view_figures(args, scene, evaluator, truth, target, neighbourhood)
    figures["classifier_channels"] = classifier.channels
    return figures


ENV_STAGES = ("preprocess", "sampling", "ground_truth", "images", "classification")


def _env_view_figures(args, scene, evaluator, truth, target, neighbourhood) -> dict:
    """The env's near-target step from 0.3 m, render and detection side by side (module doc)."""
    from vpenv.perception.cloud import scene_cloud

    detector, camera = evaluator.detector, evaluator.camera
    centre = neighbourhood.centre
    direction = np.array([0.35, 0.15, 0.30]) - np.array([0.0, 0.0, 0.09])
    position = centre + args.distance * direction / np.linalg.norm(direction)
    ms: dict[str, list[float]] = {"render_scene": [], "render_env": [], "roi_cloud": []}
    counts: dict[str, list] = {}
    same = True
    for r in range(args.repeats + 1):  # the first round warms up
        row: dict[str, float] = {}
        for table in (True, False):
            scene.show_table(table)
            t0 = time.perf_counter()
            image = camera.render(scene, position, centre)
            row["render_scene" if table else "render_env"] = ms_since(t0)
        t0 = time.perf_counter()
        cloud = scene_cloud(image, scene, centre, args.roi_radius)
        row["roi_cloud"] = ms_since(t0)
        found = {}
        for variant, nb in (("prefilter", neighbourhood), ("full_search", None)):
            det = detector.detect(
                cloud,
                np.random.default_rng([args.seed, r]),
                centre=centre,
                radius=args.roi_radius,
                keep=neighbourhood,
                ground_truth=truth,
                neighbourhood=nb,
            )
            found[variant] = det
            for stage in ENV_STAGES:
                row[f"{variant}.{stage}"] = det.timings[stage]
            row[f"{variant}.sum"] = sum(det.timings[stage] for stage in ENV_STAGES)
            counts.setdefault(variant, []).append(
                (
                    det.num_points,
                    det.num_samples,
                    det.num_found,
                    det.num_kept,
                    int(det.candidates.labels.sum()),
                    det.num_positives,
                )
            )
        a, b = found["prefilter"].candidates, found["full_search"].candidates
        same &= bool(
            np.array_equal(a.poses, b.poses)
            and np.array_equal(a.scores, b.scores)
            and np.array_equal(a.labels, b.labels)
        )
        if r > 0:
            for key, value in row.items():
                ms.setdefault(key, []).append(value)
    scene.show_table(True)
    med = {key: _median(values) for key, values in ms.items()}
    out: dict = {
        "camera_distance_m": args.distance,
        "roi_radius_m": args.roi_radius,
        "render_scene_ms": med["render_scene"],
        "render_env_ms": med["render_env"],
        "roi_cloud_ms": med["roi_cloud"],
        "same_candidates": same,
    }
    for variant in ("prefilter", "full_search"):
        points, samples, found_n, kept, valid, positives = (
            int(v) for v in np.median(np.array(counts[variant]), axis=0)
        )
        total = med[f"{variant}.sum"]
        out[variant] = {
            "timings_ms": {stage: med[f"{variant}.{stage}"] for stage in ENV_STAGES},
            "sum_ms": total,
            "ratio_to_render_env": total / med["render_env"],
            "ratio_to_render_scene": total / med["render_scene"],
            "points": points,
            "samples": samples,
            "hand_search_found": found_n,
            "scored": kept,
            "valid": valid,
            "positives": positives,
        }
    return out


def _cloud_figures(args: argparse.Namespace) -> dict:
    from vpenv.grasp.detector import GraspDetector
    from vpenv.grasp.sampler import CandidateSampler, SamplerParams
    from vpenv.pointcloud import PointCloud

    if args.cloud == "reference":
        cloud = reference_cloud()
        points, camera = cloud.points, cloud.camera_position
    else:
        if args.camera is None:
            raise ValueError("--cloud needs --camera X,Y,Z (the position of the camera that saw the cloud)")
        camera = np.array([float(v) for v in args.camera.split(",")])
        if camera.shape != (3,):
            raise ValueError(f"--camera must be X,Y,Z, got {args.camera!r}")
        points = read_pcd(args.cloud)
        cloud = PointCloud(points, None, camera)
    precisions = [p.strip() for p in args.precisions.split(",") if p.strip()]
    classifiers = {p: _classifier(args, p) for p in precisions}
    channels = next(iter(classifiers.values())).channels
    out: dict = {
        "cloud": str(args.cloud),
        "points": len(points),
        "camera": camera.tolist(),
        "classifier_channels": channels,
        "precisions": precisions,
        "runs": {},
    }
    for samples in [int(s) for s in args.cloud_samples.split(",")]:
        sampler = CandidateSampler(params=SamplerParams(num_samples=samples))
        detectors = {p: GraspDetector(sampler, c) for p, c in classifiers.items()}
        runs: dict[str, list] = {p: [] for p in precisions}
        for r in range(args.repeats + 1):  # round 0 warms up; precisions interleaved per round
            for p, detector in detectors.items():
                det = detector.detect(cloud, np.random.default_rng([args.seed, r]))
                if r > 0:
                    runs[p].append(det)
        ref = GPD_REFERENCE.get(samples)
        rows = {}
        for p in precisions:
            timing = {stage: _median([d.timings[stage] for d in runs[p]]) for stage in runs[p][0].timings}
            hand_search = timing["preprocess"] + timing["sampling"]
            row: dict[str, Any] = {
                "timings_ms": timing,
                "hand_search_s": hand_search / 1e3,
                "full_detection_s": timing["total"] / 1e3,
                "candidates_found": _median([d.num_found for d in runs[p]]),
                "hypotheses": samples * 8,
                "positives": _median([d.num_positives for d in runs[p]]),
            }
            if ref:
                row["gpd_reference"] = ref
                row["hand_search_speedup_vs_gpd"] = ref["hand_search_s"] / row["hand_search_s"]
                row["full_detection_speedup_vs_gpd"] = ref["full_detection_s"] / row["full_detection_s"]
            rows[p] = row
        base = runs[precisions[0]]
        for p in precisions[1:]:  # same candidates; how often the precision changes a decision
            flips = sum(
                int(np.sum((a.candidates.scores > 0) != (b.candidates.scores > 0))) for a, b in zip(base, runs[p])
            )
            rows[p][f"decisions_changed_vs_{precisions[0]}"] = flips / max(1, sum(len(a.candidates) for a in base))
        out["runs"][str(samples)] = rows
    if getattr(args, "limits", False):
        out["limits"] = _limits(channels, out["runs"])
    return out


def _stage_ms(t: dict) -> str:
    """The detection stages' milliseconds in a printed line of the scene mode."""
    return (
        f"preprocess {t['preprocess']:.1f}, sampling {t['sampling']:.1f}, ground truth {t['ground_truth']:.1f}, "
        f"images {t['images']:.1f}, classification {t['classification']:.1f}"
    )


#: The printed lines of a scene-mode detection (``full``, ``near_target``) and of an env-view
#: variant (``prefilter``, ``full_search``), as :func:`_print_rows` fills them in.
_MODE_LINES = (
    "[{name}] samples {samples}, found {candidates_found:.0f}, scored {candidates_scored:.0f}, "
    "valid {valid_candidates:.0f}, positives {positives:.0f} (TP {true_positives:.0f}); "
    "{candidates_per_s:.0f} candidates/s",
    "   ms: {stages}, detection {detection_ms:.1f}; (work)/render = {ratio_to_render:.2f}",
)
_VARIANT_LINES = (
    "   {name}: ms {stages}; sum {sum_ms:.1f}; "
    "sum/render {ratio_to_render_env:.2f} (env render), {ratio_to_render_scene:.2f} (with table); "
    "{samples} samples, {scored} scored, {valid} valid, {positives} positives",
)


def _print_rows(section: dict, names: tuple[str, ...], lines: tuple[str, ...]) -> None:
    """Print each of ``lines`` for each row ``section[name]``: the format fields are the row's
    figures, ``name`` and ``stages`` (:func:`_stage_ms` of the row's ``timings_ms``)."""
    for name in names:
        row = section[name]
        for line in lines:
            print(line.format(name=name, stages=_stage_ms(row["timings_ms"]), **row))


def _print_limits(lim: dict) -> None:
    m = lim["measured"]
    print(
        f"limits: {sum(lim['flops_per_image'].values()) / 1e6:.1f} MFLOP per image "
        f"({', '.join(f'{k} {v / 1e6:.2f}' for k, v in lim['flops_per_image'].items())}); one thread measured: "
        f"conv float32 {m['float32_conv_gflops']:.0f} GFLOP/s, conv int8 {m['int8_conv_gops']:.0f} GOP/s, "
        f"matmul float32 {m['float32_matmul_gflops']:.0f} GFLOP/s, copy {m['copy_gb_per_s']:.1f} GB/s"
    )
    for samples, b in lim["by_samples"].items():
        print(
            f"  {samples} samples: {b['images']:.0f} images, {b['classifier_gflop']:.1f} GFLOP; conv bound "
            f"float32 {b['float32_conv_bound_ms']:.1f} ms, int8 {b['int8_conv_bound_ms']:.1f} ms; images "
            f"{b['image_mb']:.1f} MB, written once at the copy bandwidth {b['image_write_bound_ms']:.1f} ms"
        )


def run(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(args.threads)
    results: dict = {
        "precision": args.precision,
        "threads": args.threads,
        "repeats": args.repeats,
        "device": args.device,
        "torch_threads": torch.get_num_threads(),
    }
    if args.cloud:
        results["cloud_mode"] = _cloud_figures(args)
        c = results["cloud_mode"]
        print(
            f"cloud {c['cloud']}: {c['points']} points, {c['classifier_channels']}-channel classifier, {args.threads} thread(s), "
            f"median of {args.repeats} runs"
        )
        print(
            f"{'samples':>7} {'precision':>9} {'candidates':>10} {'hand search s':>13} {'GPD':>6} {'full s':>7} {'GPD':>6} {'x faster (search/full)':>22}"
        )
        for samples, rows in c["runs"].items():
            for precision, row in rows.items():
                ref = row.get("gpd_reference", {})
                print(
                    f"{samples:>7} {precision:>9} {row['candidates_found']:>10.0f} {row['hand_search_s']:>13.3f} {ref.get('hand_search_s', float('nan')):>6.2f} "
                    f"{row['full_detection_s']:>7.3f} {ref.get('full_detection_s', float('nan')):>6.1f} "
                    f"{row.get('hand_search_speedup_vs_gpd', float('nan')):>10.1f} / {row.get('full_detection_speedup_vs_gpd', float('nan')):.1f}"
                )
                print(
                    "                   stages ms: "
                    + ", ".join(
                        f"{k} {v:.1f}" for k, v in row["timings_ms"].items() if k not in ("keep", "ground_truth")
                    )
                )
        if "limits" in c:
            _print_limits(c["limits"])
    else:
        results["scene_mode"] = _box_scene_figures(args)
        s = results["scene_mode"]
        print(
            f"box view {s['scene']['image'][0]}x{s['scene']['image'][1]} from {s['scene']['distance_m']} m: render {s['render_ms']:.1f} ms, "
            f"cloud {s['cloud_ms']:.1f} ms ({s['cloud_points']} points); classifier {s['classifier_channels']} channels ({args.precision})"
        )
        _print_rows(s, ("full", "near_target"), _MODE_LINES)
        e = s["env_view"]
        print(
            f"[env_view] render as the env does (no table) {e['render_env_ms']:.1f} ms, with the table {e['render_scene_ms']:.1f} ms, "
            f"ROI cloud {e['roi_cloud_ms']:.1f} ms; same candidates with and without the prefilter: {e['same_candidates']}"
        )
        _print_rows(e, ("prefilter", "full_search"), _VARIANT_LINES)
    results["machine"] = machine_facts()
    print(f"machine: {machine_summary(results['machine'])}")
    if args.json:
        write_figures(args.json, results)
    return 0
