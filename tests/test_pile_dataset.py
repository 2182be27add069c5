"""Classifier data in piles (vpenv.training.pile_dataset): clutter labels, view kinds, pile ids."""

import json
from types import SimpleNamespace

import numpy as np
import pytest
from _clouds import box_mesh, top_down_grasp

from vpenv.geometry import make_pose
from vpenv.grasp.clutter_truth import SEVERAL_OBJECTS, ClutterGroundTruth
from vpenv.grasp.grasps import GraspSet
from vpenv.grasp.ground_truth import MeshGroundTruth
from vpenv.robot import PANDA_HAND
from vpenv.training import pile_dataset
from vpenv.training.dataset import (
    PILE_KEYS,
    GenerationConfig,
    dataset_hand,
    generate_dataset,
    load_dataset,
    merge_datasets,
    save_dataset,
)

#: One small pile of cylinders and boxes (no pybullet meshes: their extents take seconds to load).
TINY_PILE = dict(
    objects="boxes,cylinders",
    hand="panda",
    scenes="piles",
    piles=2,
    test_piles=0,
    pile_objects=4,
    view_kinds=(2,),
    views_per_kind=1,
    num_samples=80,
    max_per_class=8,
    width=160,
    height=120,
)


def at(x):
    return make_pose(np.eye(3), [x, 0.0, 0.0])


def placed(mesh, pose):
    return SimpleNamespace(model=SimpleNamespace(mesh=mesh), pose=pose)


def test_a_grasp_closing_on_a_neighbour_too_is_false_in_the_pile():
    thin = box_mesh((0.03, 0.05, 0.12))
    grasp = GraspSet(top_down_grasp([1, 0, 0], palm_z=0.14)[None], np.full(1, 0.05))
    assert MeshGroundTruth(thin, PANDA_HAND, pose=at(-0.018)).label(grasp)[0]  # true on its own
    details = pile_dataset.pile_truth([placed(thin, at(-0.018)), placed(thin, at(0.018))], PANDA_HAND).label_details(
        grasp
    )
    assert details.between[0] == SEVERAL_OBJECTS and not details.label[0]


@pytest.fixture(scope="module")
def tiny_piles():
    return generate_dataset(GenerationConfig(**TINY_PILE), progress=False)


def test_a_tiny_pile_dataset_has_view_kinds_pile_ids_and_the_hand(tiny_piles, tmp_path):
    data = tiny_piles
    n = len(data["labels"])
    assert n > 0 and data["labels"].sum() == (~data["labels"]).sum()
    assert data["images"].shape == (n, 15, 60, 60) and data["images"].max() > 0
    assert set(data["view_kind"].tolist()) == {2} and set(data["scene_index"].tolist()) == {0, 1}
    assert dataset_hand(data) == "panda"
    info = json.loads(str(data["config"]))
    assert info["generation"]["scenes"] == "piles" and info["summary"]["train"]["examples_by_view_kind"] == {"2": n}
    # every example's object is a training object, and so is every object of the pile
    splits = data["object_splits"][data["object_index"]]
    assert set(splits.tolist()) == {"train"}
    train_names = {m.name for m in pile_dataset.fitting_objects(GenerationConfig(**TINY_PILE), "train")}
    assert [p["scene_index"] for p in info["summary"]["piles"]] == [0, 1]
    for pile in info["summary"]["piles"]:
        assert pile["objects"] and set(pile["objects"]) <= train_names
    loaded = load_dataset(save_dataset(tmp_path / "piles.npz", data))
    for key in PILE_KEYS:
        np.testing.assert_array_equal(loaded[key], data[key])


def test_test_piles_hold_test_objects_only():
    config = GenerationConfig(**{**TINY_PILE, "piles": 1, "test_piles": 1})
    data = generate_dataset(config, progress=False)
    piles = json.loads(str(data["config"]))["summary"]["piles"]
    assert [p["scene_index"] for p in piles] == [0, 1]  # training piles first, then test piles
    for pile, split in zip(piles, ("train", "test")):
        names = {m.name for m in pile_dataset.fitting_objects(config, split)}
        assert pile["objects"] and set(pile["objects"]) <= names
    # every example of a pile is of its split, and so is its object
    np.testing.assert_array_equal(data["split"], data["scene_index"])
    np.testing.assert_array_equal(
        data["object_splits"][data["object_index"]], np.where(data["split"] == 1, "test", "train")
    )


def test_pile_views_are_labelled_by_the_whole_pile():
    config = GenerationConfig(**{**TINY_PILE, "view_kinds": (1, 2, 3)})
    scene, objects, centre, rng, _ = pile_dataset._pour(config, "train", 0)
    try:
        views = pile_dataset.PileViews(scene, objects, centre, config, rng)
        assert len(views.truth) == len(objects) > 1
        independent = ClutterGroundTruth.from_meshes(
            [o.model.mesh for o in objects], [o.pose for o in objects], PANDA_HAND
        )
        seen = 0
        for kind in (1, 2, 3):
            view = views.view(kind)
            if view is None or len(view.candidates) == 0:
                continue
            seen += 1
            assert view.kind == kind
            np.testing.assert_array_equal(view.candidates.labels, independent.label(view.candidates))
            d = view.details
            assert not np.any(view.candidates.labels & (d.collision | d.table | (d.between < 0)))
            centres = view.candidates.poses[:, :3, 3] + view.candidates.poses[:, :3, 0] * PANDA_HAND.hand_depth / 2
            assert np.all(np.linalg.norm(centres - view.roi_centre, axis=1) <= config.roi_radius + 1e-9)
        assert seen >= 1
    finally:
        scene.close()


def test_a_view_without_candidates_is_kept_unlabelled():
    from vpenv.grasp.detector import Detection

    config = GenerationConfig(**TINY_PILE)
    scene, objects, centre, rng, _ = pile_dataset._pour(config, "train", 0)
    try:
        views = pile_dataset.PileViews(scene, objects, centre, config, rng)
        views.detector.detect = lambda *args, **kwargs: Detection(candidates=GraspSet.empty())
        view = views.view(2)
        assert view is not None and len(view.candidates) == 0 and view.details is None
        assert view.candidates.labels.shape == (0,)
    finally:
        scene.close()


def test_pile_and_isolated_data_of_one_hand_merge(tiny_piles):
    isolated = generate_dataset(
        GenerationConfig(
            objects="boxes", hand="panda", max_per_set=1, views_per_object=1, width=160, height=120, num_samples=40
        ),
        progress=False,
    )
    merged = merge_datasets([isolated, tiny_piles, tiny_piles])
    n_iso, n_pile = len(isolated["labels"]), len(tiny_piles["labels"])
    assert len(merged["labels"]) == n_iso + 2 * n_pile
    assert set(merged["view_kind"][:n_iso].tolist()) <= {0} and set(merged["scene_index"][:n_iso].tolist()) <= {-1}
    # pile numbers stay unique per part
    assert set(merged["scene_index"][n_iso:].tolist()) == {0, 1, 2, 3}
    assert dataset_hand(merged) == "panda"


def test_bad_pile_settings():
    with pytest.raises(ValueError, match="scenes"):
        GenerationConfig(scenes="heap")
    with pytest.raises(ValueError, match="view_kinds"):
        GenerationConfig(view_kinds=(4,))
    with pytest.raises(ValueError, match="piles"):
        GenerationConfig(piles=-1)
    with pytest.raises(ValueError, match="at least 2"):
        generate_dataset(GenerationConfig(**{**TINY_PILE, "fit_width": 0.001}), progress=False)
