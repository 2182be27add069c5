"""``python -m vpenv.bench render``: ms per depth render and per point-cloud conversion.

For each resolution (160x120, 320x240, 640x480 by default) a box from the ``boxes`` set rests on
the table and the camera looks at it from 0.35 m at 45 deg elevation, from a new azimuth each
repeat. Reported: median ms of ``DepthCamera.render`` (TinyRenderer, noise-free, and with the
gaussian noise model), median ms of ``DepthImage.to_point_cloud`` (back-projection + normals),
and their ratio; and, for every noise model of ``vpenv.sim.noise.NOISE_MODELS``, the median ms
of its ``apply`` on the clean render (``noise_ms``) and that over the render (``noise_over_render``).
Figures are measured on the machine that runs it; nothing is hard-coded.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from vpenv.machine import machine_facts, machine_summary

NAME = "render"
HELP = "ms per depth render and per point-cloud conversion (with normals) at 160x120, 320x240, 640x480"


def _resolution(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from exc
    return width, height


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--resolutions",
        type=_resolution,
        nargs="+",
        default=[(160, 120), (320, 240), (640, 480)],
        metavar="WxH",
        help="image sizes (default 160x120 320x240 640x480)",
    )
    parser.add_argument("--repeats", type=int, default=20, help="timed repeats per resolution (default 20)")
    parser.add_argument("--warmup", type=int, default=3, help="untimed repeats first (default 3)")
    parser.add_argument(
        "--egl", action="store_true", help="also time a Scene(egl=True) render where the EGL plugin loads"
    )
    parser.add_argument("--json", type=Path, default=None, help="write the figures to this JSON file")


def _median_ms(samples: list[float]) -> float:
    return float(np.median(samples) * 1e3)


def measure(resolutions, repeats: int = 20, warmup: int = 3, egl: bool = False) -> list[dict]:
    """Time render and conversion; one dict of figures per resolution."""
    import warnings

    from vpenv.objects import load_object_set
    from vpenv.sim import CameraIntrinsics, DepthCamera, Scene
    from vpenv.sim.noise import NOISE_MODELS, make_noise

    if repeats < 1 or warmup < 0:
        raise ValueError("repeats must be >= 1 and warmup >= 0")
    model = load_object_set("boxes")[0]
    scenes = {"tiny": Scene()}
    if egl:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            egl_scene = Scene(egl=True)
        if egl_scene.egl_enabled:
            scenes["egl"] = egl_scene
        else:
            egl_scene.close()
    targets = {}
    for name, scene in scenes.items():
        placed = scene.add_object(model, np.random.default_rng(0), stable_pose="most_probable")
        targets[name] = placed.mesh_world.centroid
    rows = []
    try:
        for width, height in resolutions:
            intr = CameraIntrinsics(width, height)
            clean = DepthCamera(intr)
            noisy = DepthCamera(intr, noise="gaussian")
            models = {name: make_noise(name) for name in NOISE_MODELS}
            rng = np.random.default_rng(0)
            times: dict[str, list[float]] = {"render": [], "render_noise": [], "cloud": [], "egl": []}
            noise_times: dict[str, list[float]] = {name: [] for name in models}
            points = []
            for k in range(warmup + repeats):
                azimuth = 2.0 * np.pi * k / (warmup + repeats)
                offset = 0.35 * np.array([np.cos(azimuth) / np.sqrt(2), np.sin(azimuth) / np.sqrt(2), 1 / np.sqrt(2)])
                target = targets["tiny"]
                t0 = time.perf_counter()
                image = clean.render(scenes["tiny"], target + offset, target)
                t1 = time.perf_counter()
                cloud = image.to_point_cloud()
                t2 = time.perf_counter()
                noisy.render(scenes["tiny"], target + offset, target, rng=rng)
                t3 = time.perf_counter()
                if "egl" in scenes:
                    t4 = time.perf_counter()
                    clean.render(scenes["egl"], targets["egl"] + offset, targets["egl"])
                    t5 = time.perf_counter()
                for name, noise in models.items():
                    t6 = time.perf_counter()
                    noise.apply(image.depth, intr, rng)
                    if k >= warmup:
                        noise_times[name].append(time.perf_counter() - t6)
                if k >= warmup:
                    times["render"].append(t1 - t0)
                    times["cloud"].append(t2 - t1)
                    times["render_noise"].append(t3 - t2)
                    if "egl" in scenes:
                        times["egl"].append(t5 - t4)
                    points.append(len(cloud))
            row: dict[str, Any] = {
                "resolution": f"{width}x{height}",
                "render_ms": _median_ms(times["render"]),
                "render_gaussian_noise_ms": _median_ms(times["render_noise"]),
                "cloud_ms": _median_ms(times["cloud"]),
                "cloud_points": int(np.median(points)),
                "repeats": repeats,
            }
            row["cloud_over_render"] = row["cloud_ms"] / row["render_ms"]
            row["noise_ms"] = {name: _median_ms(samples) for name, samples in noise_times.items()}
            row["noise_over_render"] = {name: ms / row["render_ms"] for name, ms in row["noise_ms"].items()}
            if times["egl"]:
                row["render_egl_ms"] = _median_ms(times["egl"])
            rows.append(row)
    finally:
        for scene in scenes.values():
            scene.close()
    return rows


def run(args: argparse.Namespace) -> int:
    rows = measure(args.resolutions, repeats=args.repeats, warmup=args.warmup, egl=args.egl)
    header = (
        f"{'resolution':<11} {'render ms':>10} {'+noise ms':>10} {'cloud ms':>9} {'cloud/render':>13} {'points':>8}"
    )
    if any("render_egl_ms" in r for r in rows):
        header += f" {'egl ms':>8}"
    print(header)
    for r in rows:
        line = (
            f"{r['resolution']:<11} {r['render_ms']:>10.2f} {r['render_gaussian_noise_ms']:>10.2f} "
            f"{r['cloud_ms']:>9.2f} {r['cloud_over_render']:>13.2f} {r['cloud_points']:>8d}"
        )
        if "render_egl_ms" in r:
            line += f" {r['render_egl_ms']:>8.2f}"
        print(line)
    names = list(rows[0]["noise_ms"]) if rows else []
    print()
    print(f"{'noise apply':<11} " + " ".join(f"{name:>16}" for name in names))
    for r in rows:
        cells = (f"{r['noise_ms'][n]:7.2f} ms {r['noise_over_render'][n]:5.2f}x" for n in names)
        print(f"{r['resolution']:<11} " + " ".join(f"{cell:>16}" for cell in cells))
    print(
        f"median of {args.repeats} repeats; TinyRenderer; {machine_summary()}; cloud = back-projection + normals of every valid pixel; noise apply = "
        "the model on the clean render (ms, and x the noise-free render)"
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"rows": rows, "cpus": os.cpu_count(), "machine": machine_facts()}, indent=2))
        print(f"wrote {args.json}")
    return 0
