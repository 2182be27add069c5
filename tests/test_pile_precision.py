"""Top-1 precision on held-out piles (vpenv.experiments.pile_precision)."""

import json

import numpy as np
import pytest

from vpenv.experiments.pile_precision import (
    REASONS,
    VIEW_KINDS,
    PilePrecisionConfig,
    held_out_pool,
    pile_precision,
    precision_table,
    summarise,
)
from vpenv.proportion import wilson_ci95

#: One small pile of held-out cylinders, two attempts.
TINY = PilePrecisionConfig(piles=1, attempts_per_pile=2, objects="cylinders", pile_objects=3, seed=3)


@pytest.fixture(scope="module")
def tiny_run():
    return pile_precision(TINY, progress=False)


def test_per_view_counts_sum_to_the_total(tiny_run):
    per_view, overall = tiny_run["per_view"], tiny_run["overall"]
    assert sorted(per_view) == [str(k) for k in VIEW_KINDS]
    assert sum(v["n"] for v in per_view.values()) == overall["n"]
    assert sum(v["true"] for v in per_view.values()) == overall["true"]
    for cell in per_view.values():
        assert cell["attempts"] == TINY.piles * TINY.attempts_per_pile
        assert cell["n"] <= cell["looked"] <= cell["attempts"]
        assert sum(cell["reasons"].values()) == cell["n"] and cell["reasons"]["true"] == cell["true"]
        assert cell["ci95"] == list(wilson_ci95(cell["true"], cell["n"]))
    assert per_view["1"]["n"] >= 1  # the shipped detector finds a plannable positive on the pile
    assert tiny_run["classifier"]["weights_hand"] is None  # the shipped weights record no hand
    assert "| all |" in precision_table(tiny_run)
    json.dumps(tiny_run, allow_nan=False)


def test_the_chosen_grasps_are_labelled_in_the_pile(tiny_run):
    from vpenv.clutter.world import ClutterWorld
    from vpenv.grasp.clutter_truth import ClutterGroundTruth
    from vpenv.grasp.grasps import GraspSet
    from vpenv.robot import PANDA_HAND
    from vpenv.sim.pile import PileParams

    pile = tiny_run["piles"][0]
    with ClutterWorld(held_out_pool(TINY), PileParams(num_objects=TINY.pile_objects)) as world:
        world.pour(pile["pile_seed"])
        objects = list(world.objects)
        assert [o.model.name for o in objects] == pile["objects"]
        truth = ClutterGroundTruth.from_meshes([o.model.mesh for o in objects], [o.pose for o in objects], PANDA_HAND)
    chosen = [v for v in pile["views"] if v.get("chosen")]
    assert chosen
    for view in chosen:
        grasp = GraspSet(np.asarray(view["grasp"])[None], np.zeros(1))
        assert bool(truth.label(grasp)[0]) == view["label"] == (view["reason"] == "true")
        assert view["reason"] in REASONS


def test_held_out_piles_are_made_of_test_objects():
    from vpenv.objects import load_object_set

    test_names = {m.name for m in load_object_set("cylinders", split="test", seed=0)}
    assert {m.name for m in held_out_pool(TINY)} <= test_names
    with pytest.raises(ValueError, match="needs at least"):
        held_out_pool(PilePrecisionConfig(objects="cylinders", pile_objects=20))


def test_summary_of_records():
    views = [
        {"view": 1, "looked": True, "chosen": True, "label": True, "reason": "true"},
        {
            "view": 1,
            "looked": True,
            "chosen": True,
            "label": False,
            "reason": "collision",
            "collides_with": "neighbour",
        },
        {"view": 2, "looked": True, "chosen": False},
        {"view": 3, "looked": False},
        {"view": 3, "looked": True, "chosen": True, "label": True, "reason": "true"},
    ]
    result = summarise([{"views": views}])
    assert result["per_view"]["1"] | {"reasons": None} == {
        "attempts": 2, "looked": 2, "n": 2, "true": 1, "precision": 0.5,
        "ci95": list(wilson_ci95(1, 2)), "reasons": None, "collisions_with_neighbour": 1,
    }  # fmt: skip
    assert result["per_view"]["1"]["reasons"]["collision"] == 1
    assert result["per_view"]["2"]["n"] == 0 and result["per_view"]["2"]["precision"] is None
    assert result["overall"]["n"] == 3 and result["overall"]["true"] == 2


def test_bad_config():
    for bad in (dict(piles=0), dict(attempts_per_pile=1.5), dict(hand="baxter"), dict(split="val"), dict(fit_width=0)):
        with pytest.raises(ValueError):
            PilePrecisionConfig(**bad)
