"""``python -m vpenv.bench robot``: the robot layer's costs, in ms and in 320x240 renders.

One run builds a scene (default table, the Panda at the table's -x edge, one box from the ``boxes``
set resting near the table centre) and measures, each as the median over ``--repeats``:

* **IK:** ms per :meth:`Reachability.solve_tcp` (no cache) for TCP poses of seeded random
  collision-free arm configurations near the ready pose, with the position / angle error of the
  answers (FK of the solution against the request).
* **Views:** ms to answer reachability for the 32 candidate views
  (``fibonacci_hemisphere(32, 10 deg)`` at 0.3 m around the box, looking at its centre), the cache
  cleared before each repeat; with the look-at roll only and with 4 rolls about the optical axis;
  the counts of reachable views and of each refusal.
* **Grasp:** seconds per physical execution (:meth:`GraspExecutor.execute`) of a mesh-true
  top-down grasp on the box, its success, and the physics steps per second during the trial.
* **Render:** ms per 320x240 TinyRenderer depth render of the same scene (arm hidden): the unit
  beside every figure (``*_renders``).
* **Pile:** seconds (wall) per round of a clutter pile of ``--pile-objects`` (10) from the default
  25-object pool (:class:`vpenv.sim.pile.Pile`: draw, pour, settle, place in the scene), seeds
  ``seed .. seed + repeats - 1``, with the simulated seconds until everything rested, the deepest
  contact and the re-drops.

Figures are measured on the machine that runs it; nothing is hard-coded.
"""

from __future__ import annotations

import argparse
import os
import time
from collections import Counter
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from vpenv.bench._output import write_figures
from vpenv.machine import machine_facts, machine_summary

NAME = "robot"
HELP = "IK, view reachability, grasp execution and physics costs of the Panda arm, beside a 320x240 render"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats per figure (default 5)")
    parser.add_argument("--ik-poses", type=int, default=20, help="IK targets (default 20)")
    parser.add_argument("--views", type=int, default=32, help="candidate views on the hemisphere (default 32)")
    parser.add_argument("--distance", type=float, default=0.3, help="view distance from the object (m, default 0.3)")
    parser.add_argument("--grasps", type=int, default=3, help="timed grasp executions (default 3)")
    parser.add_argument("--pile-objects", type=int, default=10, help="objects per clutter pile (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the box, the IK targets and the piles (default 0)")
    parser.add_argument("--json", type=Path, default=None, help="write the figures to this JSON file")


def _median_ms(samples: list[float]) -> float:
    return float(np.median(samples) * 1e3)


def measure(
    repeats: int = 5,
    ik_poses: int = 20,
    views: int = 32,
    distance: float = 0.3,
    grasps: int = 3,
    seed: int = 0,
    pile_objects: int = 10,
) -> dict:
    """All figures of one run (see the module docstring)."""
    from vpenv.geometry import fibonacci_hemisphere, rotation_angle
    from vpenv.objects import load_object_set
    from vpenv.robot import GraspExecutor, PandaArm, Reachability, place_box_with_true_grasp
    from vpenv.sim import CameraIntrinsics, DepthCamera, Scene

    if repeats < 1 or ik_poses < 1 or views < 1 or grasps < 1 or pile_objects < 1:
        raise ValueError("repeats, ik_poses, views, grasps and pile_objects must be >= 1")
    rng = np.random.default_rng(seed)
    figures: dict = {}
    with Scene() as scene:
        arm = PandaArm(scene)
        reach = Reachability(arm)
        placed, grasp = place_box_with_true_grasp(scene, load_object_set("boxes"), rng)
        target = placed.mesh_world.bounds.mean(axis=0)

        # -- IK
        targets: list[NDArray] = []
        while len(targets) < ik_poses:
            q = np.clip(arm.ready + rng.normal(0.0, 0.4, size=7), arm.lower, arm.upper)
            if reach.collision(q) is None and arm.tcp_pose(q)[2, 3] > 0.05:
                targets.append(arm.tcp_pose(q))
        arm.set_joints(arm.ready)
        times, pos_err, ang_err, solved = [], [], [], 0
        for _ in range(repeats):
            for pose in targets:
                t0 = time.perf_counter()
                answer = reach.solve_tcp(pose)
                times.append(time.perf_counter() - t0)
                if answer.joints is not None:
                    achieved = arm.tcp_pose(answer.joints)
                    pos_err.append(float(np.linalg.norm(achieved[:3, 3] - pose[:3, 3])))
                    ang_err.append(float(rotation_angle(achieved[:3, :3], pose[:3, :3])))
                solved += bool(answer.reachable)
        figures["ik_ms"] = _median_ms(times)
        figures["ik_reachable"] = solved / (repeats * ik_poses)
        figures["ik_position_error_max_mm"] = 1e3 * max(pos_err, default=float("nan"))
        figures["ik_position_error_median_mm"] = 1e3 * float(np.median(pos_err)) if pos_err else float("nan")
        figures["ik_angle_error_max_deg"] = float(np.degrees(max(ang_err, default=float("nan"))))

        # -- candidate views
        positions = target + distance * fibonacci_hemisphere(views, np.deg2rad(10.0))
        for rolls in (1, 4):
            times = []
            for _ in range(repeats):
                reach.clear_cache()
                t0 = time.perf_counter()
                answers = reach.views(positions, target, rolls=rolls)
                times.append(time.perf_counter() - t0)
            key = "views" if rolls == 1 else "views_4_rolls"
            figures[f"{key}_ms"] = _median_ms(times)
            figures[f"{key}_reachable"] = int(sum(a.reachable for a in answers))
            figures[f"{key}_reasons"] = dict(Counter(a.reason for a in answers))
        figures["views"] = views
        figures["view_distance"] = distance

        # -- grasp execution
        times, rates, successes = [], [], 0
        with GraspExecutor(arm, reach) as executor:  # closes its trial world
            for _ in range(grasps):
                outcome = executor.execute(grasp, target=placed)
                times.append(outcome.seconds)
                if outcome.physics_seconds > 0:
                    rates.append(outcome.steps / outcome.physics_seconds)
                successes += bool(outcome.success)
        figures["grasp_s"] = float(np.median(times))
        figures["grasp_success"] = successes / grasps
        figures["grasp_object"] = placed.model.name
        figures["physics_steps_per_s"] = float(np.median(rates)) if rates else float("nan")

        # -- the unit: a 320x240 render of the same scene
        camera = DepthCamera(CameraIntrinsics(320, 240))
        times = []
        with arm.hidden():
            for k in range(repeats + 1):
                position = positions[k % len(positions)]
                t0 = time.perf_counter()
                camera.render(scene, position, target)
                if k:  # the first render is a warm-up
                    times.append(time.perf_counter() - t0)
        figures["render_320x240_ms"] = _median_ms(times)
    figures.update(_pile_figures(repeats, seed, pile_objects))
    unit = figures["render_320x240_ms"]
    figures["pile_renders"] = figures["pile_settle_s"] * 1e3 / unit
    figures["ik_renders"] = figures["ik_ms"] / unit
    figures["views_renders"] = figures["views_ms"] / unit
    figures["views_4_rolls_renders"] = figures["views_4_rolls_ms"] / unit
    figures["grasp_renders"] = figures["grasp_s"] * 1e3 / unit
    figures["physics_step_renders"] = (1e3 / figures["physics_steps_per_s"]) / unit
    figures["repeats"] = repeats
    return figures


def _pile_figures(repeats: int, seed: int, objects: int) -> dict:
    """Wall and simulated seconds of clutter-pile rounds (median over ``repeats`` seeds)."""
    from vpenv.sim import Scene
    from vpenv.sim.pile import Pile, PileParams

    wall, simulated, penetration, redrops, placed = [], [], [], [], []
    with Scene() as scene, Pile(scene, params=PileParams(num_objects=objects)) as pile:
        for k in range(repeats):
            record = pile.pour(seed + k)
            wall.append(record.seconds)
            simulated.append(record.pour_time + record.settle_time + record.redrop_time)
            penetration.append(record.max_penetration)
            redrops.append(sum(record.redropped.values()))
            placed.append(len(record.objects))
    return {
        "pile_settle_s": float(np.median(wall)),
        "pile_simulated_s": float(np.median(simulated)),
        "pile_simulated_max_s": float(max(simulated)),
        "pile_max_penetration_mm": 1e3 * float(max(penetration)),
        "pile_redrops_mean": float(np.mean(redrops)),
        "pile_objects": objects,
        "pile_objects_placed_mean": float(np.mean(placed)),
    }


def run(args: argparse.Namespace) -> int:
    f = measure(args.repeats, args.ik_poses, args.views, args.distance, args.grasps, args.seed, args.pile_objects)
    unit = f["render_320x240_ms"]
    rows = [
        ("IK solve", f"{f['ik_ms']:.2f} ms", f["ik_renders"]),
        (f"{f['views']} views reachability", f"{f['views_ms']:.1f} ms", f["views_renders"]),
        (f"{f['views']} views, 4 rolls", f"{f['views_4_rolls_ms']:.1f} ms", f["views_4_rolls_renders"]),
        ("grasp execution", f"{f['grasp_s']:.3f} s", f["grasp_renders"]),
        ("physics step", f"{1e3 / f['physics_steps_per_s']:.3f} ms", f["physics_step_renders"]),
        (f"pile of {f['pile_objects']} (pour + settle)", f"{f['pile_settle_s']:.3f} s", f["pile_renders"]),
        ("320x240 render", f"{unit:.2f} ms", 1.0),
    ]
    print(f"{'figure':<28} {'time':>12} {'renders':>9}")
    for name, value, renders in rows:
        print(f"{name:<28} {value:>12} {renders:>9.2f}")
    print(
        f"IK: {100 * f['ik_reachable']:.0f}% of targets reachable, position error max "
        f"{f['ik_position_error_max_mm']:.3f} mm (median {f['ik_position_error_median_mm']:.4f}), angle error max "
        f"{f['ik_angle_error_max_deg']:.3f} deg"
    )
    print(f"views reachable: {f['views_reachable']}/{f['views']} {f['views_reasons']}")
    print(f"views reachable with 4 rolls: {f['views_4_rolls_reachable']}/{f['views']} {f['views_4_rolls_reasons']}")
    print(
        f"grasp: {f['grasp_object']} success {f['grasp_success']:.2f}; physics {f['physics_steps_per_s']:.0f} "
        f"steps/s; median of {f['repeats']} repeats; {machine_summary()}"
    )
    print(
        f"pile: {f['pile_simulated_s']:.2f} s simulated from the first release until at rest (max "
        f"{f['pile_simulated_max_s']:.2f}), deepest "
        f"contact {f['pile_max_penetration_mm']:.1f} mm, {f['pile_redrops_mean']:.1f} re-drops and "
        f"{f['pile_objects_placed_mean']:.1f} of {f['pile_objects']} objects kept per round"
    )
    if args.json is not None:
        write_figures(args.json, {"figures": f, "cpus": os.cpu_count(), "machine": machine_facts()})
    return 0
