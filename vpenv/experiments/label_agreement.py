"""Agreement of the mesh grasp labels with the Panda's physical grasp outcome.

:mod:`vpenv.experiments.physics_check` closes a floating two-finger gripper on candidates; this module
asks the same question of the arm: does :class:`~vpenv.grasp.ground_truth.MeshGroundTruth` with the
Panda hand (:data:`~vpenv.robot.PANDA_HAND`) predict whether :meth:`GraspExecutor.execute` lifts the
object? The protocol mirrors :func:`~vpenv.experiments.physics_check.run_physics_check`:

* **Objects:** per category (an object set spec), its first ``objects`` objects of the split; the
  ``candidates`` executions are shared out over them round robin.
* **Per object** (one seeded work item, ``rng = default_rng([seed, crc32(spec), index])``): a
  :class:`~vpenv.sim.Scene` with the table, a :class:`~vpenv.robot.PandaArm` at the table's -x edge,
  the object resting in a sampled stable pose near the table centre (:meth:`Scene.add_object`,
  xy within 3 cm of the origin, random yaw). ``views_per_object`` views, each drawn like the
  floating check's (azimuth uniform, elevation 20-70 deg, ``view_distance`` from the object's
  bounding-box centre, looking at it) but kept only when the wrist camera can reach it
  (:meth:`Reachability.view`, 4 rolls; up to ``view_tries`` draws). Each view is rendered with the
  arm hidden (:class:`~vpenv.perception.ViewEvaluator`, 160x120, no noise) and the GPD hand search
  of the Panda hand samples candidates in the 8 cm ball around a random cloud point, as in the
  floating check (no classifier: positives and negatives alike).
* **Labels and picks:** every candidate is labelled by the mesh ground truth; positives and
  negatives are shuffled separately and executed in that order (the scene is restored after each
  execution) until the object's quota is met: ``quota // 2`` executed positives first, then
  negatives up to the quota, then more positives if the negatives ran out, the floating check's
  balance rule applied to the candidates the arm can plan.
* **Counting:** a candidate whose plan fails (``unreachable_grasp``, ``unreachable_pregrasp``,
  ``path_collision``, ``approach_collision``) is *unreachable*: counted by cause (and, for
  ``unreachable_grasp``, by the IK refusal of :data:`~vpenv.robot.REASONS`), not executed, and it
  does not count towards the agreement. An executed candidate agrees when its label equals the
  outcome's ``success``.
* **Diagnostics:** each negative's first failing mesh test (:data:`MESH_REASONS`), and the labels
  the mesh ground truth gives with other friction cones (``friction_sweep_deg``; the physics keeps
  a finger-object friction of tan(20 deg): ``ExecutionParams.grip_friction``) and other numbers of viable contacts per side
  (``min_viable_sweep``; 6 by default), so a report says which test disagrees.

Results depend only on the seed and the parameters, not on the number of workers.
"""

from __future__ import annotations

import math
import time
import zlib
from collections import Counter
from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np

from vpenv.execution import Engine, as_engine
from vpenv.experiments.physics_check import agreement_matrix
from vpenv.grasp.ground_truth import GroundTruthParams
from vpenv.proportion import wilson_ci95

#: Plan failures of :meth:`GraspExecutor.execute`: the candidate is not executed.
PLANNING_CAUSES = ("unreachable_grasp", "unreachable_pregrasp", "path_collision", "approach_collision")
#: The categories of the agreement measurement.
DEFAULT_CATEGORIES = ("boxes", "cylinders", "pybullet")


@dataclass(frozen=True)
class AgreementParams:
    """What one measurement is configured by (SI units; see the module docstring)."""

    candidates: int = 200
    objects: int = 5
    split: str = "test"
    views_per_object: int = 2
    view_distance: float = 0.3
    view_tries: int = 50
    image_size: tuple[int, int] = (160, 120)
    roi_radius: float = 0.08
    num_samples: int = 100
    friction_sweep_deg: tuple[float, ...] = (10.0, 30.0, 40.0)
    min_viable_sweep: tuple[int, ...] = (1, 3)

    def __post_init__(self) -> None:
        for name in ("candidates", "objects", "views_per_object", "view_tries", "num_samples"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"AgreementParams.{name} must be a positive integer, got {value!r}")
        for name in ("view_distance", "roi_radius"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"AgreementParams.{name} must be positive, got {value!r}")
        if not all(0 < float(deg) < 90 for deg in self.friction_sweep_deg):
            raise ValueError(f"AgreementParams.friction_sweep_deg must lie in (0, 90), got {self.friction_sweep_deg}")
        if not all(int(k) == k and k >= 1 for k in self.min_viable_sweep):
            raise ValueError(f"AgreementParams.min_viable_sweep must be positive integers, got {self.min_viable_sweep}")
        if self.split not in ("train", "test", "all"):
            raise ValueError(f"AgreementParams.split must be train, test or all, got {self.split!r}")


@lru_cache(maxsize=8)
def _object_set(spec: str, split: str, seed: int) -> tuple:
    from vpenv.objects import load_object_set

    return tuple(load_object_set(spec, split=None if split == "all" else split, seed=seed))


def category_models(spec: str, params: AgreementParams, seed: int = 0) -> list:
    """The objects one category measures: the first ``params.objects`` of ``spec``'s split."""
    return list(_object_set(spec, params.split, seed)[: params.objects])


def object_rng(seed: int, spec: str, index: int) -> np.random.Generator:
    """The generator of one object's work item (stable across processes and worker counts)."""
    return np.random.default_rng([int(seed), zlib.crc32(spec.encode()), int(index)])


def _views(scene, arm, reach, placed, evaluator, sampler, params: AgreementParams, rng: np.random.Generator):
    """GPD candidates from up to ``views_per_object`` arm-reachable views, and the views' count."""
    from vpenv.grasp.grasps import GraspSet

    target = np.asarray(placed.mesh_world.bounds, dtype=np.float64).mean(axis=0)
    found, views = [], 0
    for _ in range(params.view_tries):
        if views == params.views_per_object:
            break
        azimuth = rng.uniform(0.0, 2.0 * np.pi)
        elevation = rng.uniform(np.radians(20.0), np.radians(70.0))
        direction = np.array(
            [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
        )
        position = target + params.view_distance * direction
        if not reach.view(position, target, rolls=4).reachable:
            continue
        with arm.hidden():
            _, cloud, _ = evaluator.observe(scene, position, target, rng)
        if len(cloud) == 0:
            continue
        views += 1
        centre = cloud.points[int(rng.integers(len(cloud)))]
        found.append(sampler.sample(cloud, rng, centre=centre, radius=params.roi_radius))
    return (GraspSet.concatenate(found) if found else GraspSet.empty()), views


def label_variants(params: AgreementParams) -> dict[str, GroundTruthParams]:
    """The other ground truths a measurement labels with: ``"friction_deg=D"`` and ``"min_viable=K"``
    (each changes that one setting of the default :class:`GroundTruthParams`)."""
    variants = {
        f"friction_deg={float(d):g}": GroundTruthParams(friction_deg=float(d)) for d in params.friction_sweep_deg
    }
    variants.update({f"min_viable={int(k)}": GroundTruthParams(min_viable=int(k)) for k in params.min_viable_sweep})
    return variants


#: Why the mesh ground truth says no, first failing test first (``"true"`` for a positive).
MESH_REASONS = ("true", "table", "buried", "collision", "empty", "too_wide", "no_viable_side", "few_viable")


def mesh_reasons(details, max_aperture: float) -> list[str]:
    """The first failing test of each grasp (:data:`MESH_REASONS`) from :class:`LabelDetails`:
    hand below the table, a finger or the palm buried in the solid, surface points inside the
    hand, no points between the fingers, wider than the aperture, then the friction cone test:
    a side with no viable contact at all (no surface point in its 3 mm band whose normal lies in
    the cone and overlaps the other side's), or too few viable contacts on a side."""
    reasons = []
    for i in range(len(details.label)):
        if details.label[i]:
            reasons.append("true")
        elif details.table[i]:
            reasons.append("table")
        elif details.buried[i]:
            reasons.append("buried")
        elif details.collision[i]:
            reasons.append("collision")
        elif details.closing_points[i] == 0:
            reasons.append("empty")
        elif not details.width[i] <= max_aperture:
            reasons.append("too_wide")
        elif min(details.viable_left[i], details.viable_right[i]) == 0:
            reasons.append("no_viable_side")
        else:
            reasons.append("few_viable")
    return reasons


def measure_object(item: tuple) -> dict:
    """One object's work item ``(spec, object_seed, index, quota, seed, params)`` -> its records.

    Returns ``{"spec", "index", "object", "views", "candidates", "positives", "records",
    "seconds"}``; ``records`` holds one dict per tried candidate, in the order tried:
    ``candidate`` (its index among the object's candidates), ``label``, ``mesh_reason``,
    ``variant_labels``, ``cause``, ``reason`` (the IK refusal of an ``unreachable_grasp``, else
    ``None``), ``executed``, ``success``, ``lift`` (m), ``finger_contacts``.
    """
    from vpenv.grasp.detector import GraspDetector
    from vpenv.grasp.ground_truth import MeshGroundTruth
    from vpenv.grasp.resolve import DetectorSettings
    from vpenv.perception import PerceptionConfig, ViewEvaluator
    from vpenv.robot import PANDA_HAND, GraspExecutor, PandaArm
    from vpenv.sim import Scene

    spec, object_seed, index, quota, seed, params = item
    t0 = time.perf_counter()
    model = _object_set(spec, params.split, object_seed)[index]
    rng = object_rng(seed, spec, index)
    settings = DetectorSettings(hand=PANDA_HAND, num_samples=params.num_samples)
    sampler = settings.sampler()
    config = PerceptionConfig(image_size=params.image_size, roi_radius=params.roi_radius, detector=settings)
    evaluator = ViewEvaluator(config, detector=GraspDetector(sampler, None))
    records: list[dict] = []
    with Scene(table=True) as scene, GraspExecutor(PandaArm(scene)) as executor:
        arm, reach = executor.arm, executor.reach
        placed = scene.add_object(model, rng)
        cands, views = _views(scene, arm, reach, placed, evaluator, sampler, params, rng)
        truth = MeshGroundTruth(model.mesh, PANDA_HAND, pose=placed.pose)
        details = truth.label_details(cands)
        labels = np.asarray(details.label, dtype=bool).reshape(-1)
        why = mesh_reasons(details, PANDA_HAND.max_aperture)
        swept = {
            key: MeshGroundTruth(model.mesh, PANDA_HAND, variant, pose=placed.pose).label(cands)
            for key, variant in label_variants(params).items()
        }
        queues = {
            True: list(rng.permutation(np.flatnonzero(labels))),
            False: list(rng.permutation(np.flatnonzero(~labels))),
        }
        executed = {True: 0, False: 0}

        def run(label: bool, until: int) -> None:
            queue = queues[label]
            while queue and executed[True] + executed[False] < quota and executed[label] < until:
                i = int(queue.pop(0))
                outcome = executor.execute(cands.poses[i], target=placed)
                done = outcome.cause not in PLANNING_CAUSES
                reason = None
                if outcome.cause == "unreachable_grasp":  # both twins were asked: cached answers
                    reason = reach.grasp(cands.poses[i], ignore=(placed.body_id,)).reason
                executed[label] += done
                records.append(
                    {
                        "candidate": i,
                        "label": label,
                        "mesh_reason": why[i],
                        "variant_labels": {key: bool(values[i]) for key, values in swept.items()},
                        "cause": outcome.cause,
                        "reason": reason,
                        "executed": done,
                        "success": bool(outcome.success),
                        "lift": float(outcome.lift),
                        "finger_contacts": int(outcome.finger_contacts),
                    }
                )

        run(True, quota // 2)
        run(False, quota)
        run(True, quota)
    return {
        "spec": spec,
        "index": int(index),
        "object": model.name,
        "views": int(views),
        "candidates": len(cands),
        "positives": int(labels.sum()),
        "records": records,
        "seconds": time.perf_counter() - t0,
    }


def _fraction(numerator: int, denominator: int) -> float:
    return float(numerator / denominator) if denominator else float("nan")


def summarise_category(spec: str, results: list[dict], requested: int) -> dict:
    """One category's report from its objects' :func:`measure_object` results.

    Keys: the :func:`~vpenv.experiments.physics_check.agreement_matrix` counts over the executed
    candidates (``held`` = the outcome's success) and ``agreement``, ``agreement_ci95``,
    ``true_held_fraction`` (mesh-true that held), ``false_failed_fraction`` (mesh-false that
    failed), ``requested``, ``tried``, ``executed``, ``unreachable`` (count per plan failure),
    ``unreachable_grasp_reasons``, ``failures`` (executed failures per cause),
    ``mesh_false_by_reason`` (executed mesh negatives, held / failed, per :data:`MESH_REASONS`),
    ``agreement_by_label_variant`` (``{"friction_deg": {deg: agreement}, "min_viable": {k:
    agreement}}``: the agreement had the labels used another friction cone or another number of
    viable contacts per side; the physics is unchanged), ``seconds`` (the objects' work seconds summed) and ``per_object``.
    """
    records = [r for result in results for r in result["records"]]
    executed = [r for r in records if r["executed"]]
    labels = np.array([r["label"] for r in executed], dtype=bool)
    success = np.array([r["success"] for r in executed], dtype=bool)
    report = agreement_matrix(labels, success)
    report.pop("precision")
    agree = report["true_held"] + report["false_dropped"]
    report["agreement_ci95"] = list(wilson_ci95(agree, report["n"])) if report["n"] else [math.nan, math.nan]
    report["true_held_fraction"] = _fraction(report["true_held"], report["true_held"] + report["true_dropped"])
    report["false_failed_fraction"] = _fraction(report["false_dropped"], report["false_held"] + report["false_dropped"])
    unreachable = Counter(r["cause"] for r in records if not r["executed"])
    by_reason: dict[str, dict[str, int]] = {}
    for reason in MESH_REASONS[1:]:
        rows = [r for r in executed if r["mesh_reason"] == reason]
        if rows:
            held = sum(r["success"] for r in rows)
            by_reason[reason] = {"held": int(held), "failed": len(rows) - int(held)}
    base = GroundTruthParams()
    sweeps: dict[str, dict[str, float]] = {
        "friction_deg": {f"{base.friction_deg:g}": report["agreement"]},
        "min_viable": {str(base.min_viable): report["agreement"]},
    }
    for key in sorted({k for r in executed for k in r["variant_labels"]}):
        name, value = key.split("=")
        swept = np.array([r["variant_labels"][key] for r in executed], dtype=bool)
        sweeps.setdefault(name, {})[value] = agreement_matrix(swept, success)["agreement"]
    sweeps = {name: dict(sorted(values.items(), key=lambda kv: float(kv[0]))) for name, values in sweeps.items()}
    return {
        "category": spec,
        "requested": int(requested),
        "tried": len(records),
        "executed": len(executed),
        **report,
        "unreachable": {cause: int(unreachable.get(cause, 0)) for cause in PLANNING_CAUSES},
        "unreachable_grasp_reasons": dict(sorted(Counter(r["reason"] for r in records if r["reason"]).items())),
        "failures": dict(sorted(Counter(r["cause"] for r in executed if not r["success"]).items())),
        "mesh_false_by_reason": by_reason,
        "agreement_by_label_variant": sweeps,
        "seconds": round(float(sum(result["seconds"] for result in results)), 2),
        "per_object": [
            {
                "object": result["object"],
                "views": result["views"],
                "candidates": result["candidates"],
                "positives": result["positives"],
                "tried": len(result["records"]),
                "executed": sum(r["executed"] for r in result["records"]),
            }
            for result in results
        ],
    }


def run_label_agreement(
    categories: tuple[str, ...] | list[str] = DEFAULT_CATEGORIES,
    params: AgreementParams | None = None,
    seed: int = 0,
    object_seed: int = 0,
    workers: int = 1,
    engine: Engine | None = None,
    progress: bool = False,
) -> dict:
    """Measure the agreement for each category (module docstring).

    Args:
        categories: object set specs, each measured on its own (e.g. ``"boxes"``).
        params: :class:`AgreementParams` (``candidates`` executions per category).
        seed: seed of placements, views, candidates and picks.
        object_seed: generator seed of the procedural object sets (0: the canonical sets).
        workers, engine: where the objects run (:mod:`vpenv.execution`; one object per item).
        progress: show a progress bar.

    Returns ``{"categories": [report per category], "params", "seed", "seconds"}``.
    """
    params = AgreementParams() if params is None else params
    categories = list(dict.fromkeys(categories))  # each once, in order
    if not categories:
        raise ValueError("no categories to measure")
    items = []
    for spec in categories:
        models = category_models(spec, params, object_seed)
        if not models:
            raise ValueError(f"object set {spec!r} has no objects in split {params.split!r}")
        n = len(models)
        for index in range(n):
            quota = params.candidates // n + (1 if index < params.candidates % n else 0)
            if quota:
                items.append((spec, object_seed, index, quota, int(seed), params))
    t0 = time.perf_counter()
    engine = as_engine(engine, max(int(workers), 1))
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(items), desc="panda check", unit="object")
    results = engine.map(measure_object, items, progress=None if bar is None else bar.update)
    if bar is not None:
        bar.close()
    reports = [
        summarise_category(spec, [r for r in results if r["spec"] == spec], params.candidates) for spec in categories
    ]
    return {
        "categories": reports,
        "params": asdict(params),
        "seed": int(seed),
        "seconds": round(time.perf_counter() - t0, 2),
    }
