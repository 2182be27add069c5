"""Top-1 precision of the clutter experiment's detector on held-out piles, per view.

``vpenv detector pile-precision``: how often the grasp the clutter experiment's detector puts
first is true in the pile, at each of the strategy's views. On each of ``piles`` piles of
held-out objects (the test split of ``objects``, those whose middle extent is at most
``fit_width``: the clutter pool's rule; ``pile_objects`` of them poured with the experiment's
:class:`~vpenv.sim.pile.PileParams`), each attempt plays the strategy's views with the
experiment's own steps (:mod:`vpenv.clutter.steps`, the Panda beside the table, no kinematic
error so the believed and the true frames agree):

* **1**: :class:`~vpenv.clutter.steps.FirstStep`: a random reachable view of the pile, full
  detection, the first plannable positive by the target rule;
* **2**: :class:`~vpenv.clutter.steps.SmartStep`: the smart view of that target, the
  highest-scoring plannable positive near it;
* **3**: the alignment camera of the grasp chosen so far (:class:`~vpenv.clutter.steps.HeadOnStep`
  on that view's cloud alone): the highest-scoring plannable positive near it. The experiment's
  own view 3 picks a candidate without the classifier; this is what the classifier would put
  first from there.

The detector is the experiment's (``DetectorSettings(hand=..., num_samples=...)`` with the
strategy's sample counts and the table filter, the weights of ``weights``); plannability is the
experiment's (the arm's plan on the nominal kinematics, the hand's sweep against the cloud). The
grasp a view chose is labelled by :class:`~vpenv.grasp.clutter_truth.ClutterGroundTruth` of the
pile with the detector's hand: true when it touches no object nor the table and closes on one
object only, with an antipodal grasp of it. Precision per view kind and overall (the kinds
pooled) with Wilson 95 % intervals (:func:`vpenv.proportion.wilson_ci95`); a view that chose
nothing counts in ``attempts`` / ``looked`` but not in ``n``. The false choices are broken down
by :func:`false_reason`, and ``collisions_with_neighbour`` counts those whose hand hits another
object than the one between its fingers.

Pile ``p`` is poured from ``SeedSequence([seed, PILE_STREAM, p])`` and attempt ``a`` draws from
``default_rng([seed, PILE_STREAM, p, a])``; the piles are the work items of an engine, so the
result does not depend on the engine or the number of workers.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from vpenv.execution import Engine, as_engine
from vpenv.grasp.hand import HANDS, HandGeometry, hand_geometry
from vpenv.proportion import wilson_ci95

#: The view kinds measured, in the order an attempt takes them.
VIEW_KINDS = (1, 2, 3)
#: Tag of the piles' random streams.
PILE_STREAM = 11
#: Why a chosen grasp is false (:func:`false_reason`).
REASONS = ("true", "table", "collision", "several_objects", "no_object", "object_false")


@dataclass(frozen=True)
class PilePrecisionConfig:
    """The measurement's settings (module docstring).

    Attributes:
        weights: classifier weights file or shipped name (``None``: the shipped default).
        piles, attempts_per_pile: piles, and attempts (each views 1, 2, 3) on each.
        seed: seeds the piles and the attempts.
        hand: the detector's and the labels' hand, ``"panda"`` (the clutter experiment's) or ``"gpd"``.
        objects: the object sets whose ``split`` objects (``object_seed``) are poured.
        split: ``"test"`` (held-out objects, default) or ``"train"``.
        pile_objects, fit_width: objects per pile; the widest middle extent of a pile's objects (m).
        noise: the wrist camera's depth noise.
        object_seed: the procedural sets' seed (0: the seed the classifier data use).
    """

    weights: str | None = None
    piles: int = 10
    attempts_per_pile: int = 1
    seed: int = 0
    hand: str = "panda"
    objects: str = "boxes,cylinders,pybullet"
    split: str = "test"
    pile_objects: int = 10
    fit_width: float = 0.07
    noise: str = "none"
    object_seed: int = 0

    def __post_init__(self) -> None:
        for name in ("piles", "attempts_per_pile", "pile_objects"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.hand not in HANDS:
            raise ValueError(f"hand must be one of {', '.join(HANDS)}, got {self.hand!r}")
        if self.split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {self.split!r}")
        if not (isinstance(self.fit_width, (int, float)) and 0 < self.fit_width <= 1.0):
            raise ValueError(f"fit_width must be in (0, 1] m, got {self.fit_width!r}")

    def hand_geometry(self) -> HandGeometry:
        """The :class:`~vpenv.grasp.hand.HandGeometry` of :attr:`hand`."""
        return hand_geometry(self.hand)

    def pile_seed(self, pile: int) -> int:
        return int(np.random.SeedSequence([self.seed, PILE_STREAM, int(pile)]).generate_state(1)[0])


def held_out_pool(config: PilePrecisionConfig) -> list:
    """The objects the piles are poured from (module docstring).

    Raises:
        ValueError: fewer of them than a pile holds.
    """
    from vpenv.objects import load_object_set
    from vpenv.sim.pile import middle_extent

    def fits(model) -> bool:
        try:
            return middle_extent(model) <= config.fit_width
        except ValueError:  # a mesh that cannot be loaded
            return False

    pool = []
    for spec in (p.strip() for p in config.objects.split(",") if p.strip()):
        pool += [m for m in load_object_set(spec, split=config.split, seed=config.object_seed) if fits(m)]
    if len(pool) < config.pile_objects:
        raise ValueError(
            f"{config.objects!r} has {len(pool)} {config.split} object(s) at most {config.fit_width} m across; "
            f"a pile of {config.pile_objects} needs at least that many"
        )
    return pool


def _runner(config: PilePrecisionConfig):
    """The experiment's :class:`~vpenv.clutter.strategy.StrategyRunner` with ``config``'s weights and hand."""
    from vpenv.clutter.strategy import StrategyParams, StrategyRunner
    from vpenv.grasp.resolve import DetectorSettings
    from vpenv.maps.defaults import load_default_maps
    from vpenv.perception.config import PerceptionConfig
    from vpenv.perception.evaluator import ViewEvaluator

    params = StrategyParams()

    def evaluator(samples: int) -> ViewEvaluator:
        settings = DetectorSettings(num_samples=samples, hand=config.hand_geometry(), classifier=config.weights)
        return ViewEvaluator(PerceptionConfig(noise=config.noise, roi_radius=params.roi_radius, detector=settings))

    return StrategyRunner(
        evaluator(params.first_samples), evaluator(params.target_samples), load_default_maps()["box"], params
    )


def _steps(params):
    from vpenv.clutter.steps import AlignParams, FirstParams, FirstStep, HeadOnStep, SmartParams, SmartStep

    return (
        FirstStep("first", FirstParams.from_strategy(params)),
        SmartStep("smart", SmartParams.from_strategy(params)),
        HeadOnStep("alignment-top1", AlignParams.from_strategy(params, fuse=False)),
    )


def false_reason(details, index: int = 0) -> str:
    """Why grasp ``index`` of a :class:`~vpenv.grasp.clutter_truth.ClutterLabelDetails` is false
    (:data:`REASONS`; ``"true"`` when it is not)."""
    from vpenv.grasp.clutter_truth import NO_OBJECT, SEVERAL_OBJECTS

    if details.label[index]:
        return "true"
    if details.table[index]:
        return "table"
    if details.collision[index]:
        return "collision"
    if details.between[index] == SEVERAL_OBJECTS:
        return "several_objects"
    if details.between[index] == NO_OBJECT:
        return "no_object"
    return "object_false"


def measure_pile(item: tuple[int, PilePrecisionConfig]) -> dict[str, Any]:
    """Pour pile ``pile`` and play its attempts; one record per view taken (runs in a worker)."""
    from vpenv.clutter.steps import AttemptState
    from vpenv.clutter.world import ClutterWorld
    from vpenv.grasp.clutter_truth import ClutterGroundTruth
    from vpenv.grasp.grasps import GraspSet
    from vpenv.robot import RoundErrors
    from vpenv.sim.pile import PileParams

    pile, config = item
    t0 = time.perf_counter()
    runner = _runner(config)
    steps = _steps(runner.params)
    world = ClutterWorld(
        held_out_pool(config), PileParams(num_objects=config.pile_objects), RoundErrors.none(), runner.near.camera
    )
    records: list[dict[str, Any]] = []
    objects: list = []
    try:
        world.pour(config.pile_seed(pile))
        objects = list(world.objects)
        truth = ClutterGroundTruth.from_meshes(
            [o.model.mesh for o in objects], [o.pose for o in objects], config.hand_geometry()
        )
        start = world.arm.ready
        for attempt in range(config.attempts_per_pile):
            world.arm.set_joints(start)
            world.reach.clear_cache()
            state = AttemptState(world, runner, np.random.default_rng([config.seed, PILE_STREAM, pile, attempt]))
            for kind, step in zip(VIEW_KINDS, steps):
                record: dict[str, Any] = {"pile": pile, "attempt": attempt, "view": kind, "looked": False}
                records.append(record)
                if kind > 1 and state.grasp is None:
                    record["skipped"] = "no target"  # the later views are placed from the target
                    continue
                look = step.where(state)
                chosen = step.take(state, look)
                view_record = state.records[-1]
                record.update(
                    looked=look is not None,
                    chosen=bool(chosen),
                    candidates=int(view_record.candidates),
                    positives=int(view_record.positives),
                )
                if not chosen:
                    continue
                seen_from = state.grasp_view
                assert state.grasp is not None and seen_from is not None and seen_from.joints is not None  # chosen
                pose = world.errors.true_pose(world.arm, seen_from.joints, state.grasp)
                details = truth.label_details(GraspSet(pose[None], np.zeros(1)))
                between, colliding = int(details.between[0]), int(details.colliding[0])
                record.update(
                    label=bool(details.label[0]),
                    reason=false_reason(details),
                    score=None if state.score is None else float(state.score),
                    object=objects[between].model.name if between >= 0 else "",
                    # the object the hand collides with: the one between its fingers or a neighbour
                    collides_with="" if colliding < 0 else ("target" if colliding == between else "neighbour"),
                    grasp=pose.tolist(),  # the grasp in the world (true) frame
                )
    finally:
        world.close()
    return {
        "pile": pile,
        "pile_seed": config.pile_seed(pile),
        "objects": [o.model.name for o in objects],
        "views": records,
        "seconds": time.perf_counter() - t0,
    }


def _proportion(k: int, n: int) -> dict[str, Any]:
    lo, hi = wilson_ci95(k, n)
    return {"n": n, "true": k, "precision": k / n if n else None, "ci95": [lo, hi]}


def summarise(piles: list[dict[str, Any]]) -> dict[str, Any]:
    """Precision per view kind and overall (module docstring) of :func:`measure_pile` records."""
    views = [v for p in piles for v in p["views"]]
    per_view: dict[str, Any] = {}
    for kind in VIEW_KINDS:
        taken = [v for v in views if v["view"] == kind]
        chosen = [v for v in taken if v.get("chosen")]
        reasons = {r: sum(1 for v in chosen if v["reason"] == r) for r in REASONS}
        per_view[str(kind)] = {
            "attempts": len(taken),
            "looked": sum(1 for v in taken if v["looked"]),
            **_proportion(sum(1 for v in chosen if v["label"]), len(chosen)),
            "reasons": reasons,
            "collisions_with_neighbour": sum(1 for v in chosen if v.get("collides_with") == "neighbour"),
        }
    n = sum(v["n"] for v in per_view.values())
    k = sum(v["true"] for v in per_view.values())
    return {"per_view": per_view, "overall": _proportion(k, n)}


def classifier_facts(config: PilePrecisionConfig) -> dict[str, Any]:
    """What the detector scores with: the weights, the hand they record (``None``: none, the
    shipped GPD-hand weights) and the image volume the detector uses (checked against the hand)."""
    from vpenv.grasp.resolve import classifier_image_params, resolve_classifier

    classifier = resolve_classifier(config.weights)
    volume = classifier_image_params(classifier, config.hand_geometry())
    return {
        "weights": config.weights or "shipped default",
        "channels": classifier.channels,
        "weights_hand": classifier.meta.get("hand"),
        "image_volume": {k: getattr(volume, k) for k in ("outer_diameter", "depth", "height")},
    }


def pile_precision(
    config: PilePrecisionConfig, engine: Engine | None = None, workers: int = 1, progress: bool = True
) -> dict[str, Any]:
    """The measurement (module docstring): ``config``, the classifier's facts, per-view and
    overall precision, and every pile's records.

    Raises:
        ValueError: weights of another hand than ``config.hand``, weights that cannot be read, or
            too few held-out objects for a pile (before any pile is poured).
    """
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    facts = classifier_facts(config)
    held_out_pool(config)
    engine = as_engine(engine, max(int(workers), 1))
    bar = tqdm(total=config.piles, desc="held-out piles", unit="pile", disable=not progress)
    piles = engine.map(measure_pile, [(p, config) for p in range(config.piles)], progress=bar.update)
    bar.close()
    piles.sort(key=lambda p: p["pile"])
    return {
        "config": asdict(config),
        "classifier": facts,
        **summarise(piles),
        "seconds": time.perf_counter() - t0,
        "piles": piles,
    }


def precision_table(results: dict[str, Any]) -> str:
    """The per-view precision as a Markdown table."""

    def row(name: str, cell: dict[str, Any]) -> str:
        p = cell["precision"]
        lo, hi = cell["ci95"]
        value = "n/a" if p is None else f"{p:.3f}"
        return f"| {name} | {cell['n']} | {cell['true']} | {value} | [{lo:.3f}, {hi:.3f}] |"

    lines = ["| view | n | true | precision | 95% Wilson CI |", "|---|---|---|---|---|"]
    lines += [row(kind, cell) for kind, cell in results["per_view"].items()]
    lines.append(row("all", results["overall"]))
    return "\n".join(lines)


__all__ = [
    "REASONS",
    "VIEW_KINDS",
    "PilePrecisionConfig",
    "classifier_facts",
    "false_reason",
    "held_out_pool",
    "measure_pile",
    "pile_precision",
    "precision_table",
    "summarise",
]
