"""The hand in the classifier data: Panda-hand data, one hand per dataset, weights that record it."""

import json

import numpy as np
import pytest
from _classifier_data import synthetic_dataset

from vpenv.grasp.classifier import GraspClassifier
from vpenv.grasp.hand import HandGeometry
from vpenv.grasp.images import ImageParams, hand_image_params
from vpenv.grasp.resolve import DetectorSettings, build_detector, classifier_image_params, resolve_classifier
from vpenv.robot import PANDA_HAND
from vpenv.training.classifier_training import TrainConfig, train_classifier
from vpenv.training.dataset import GenerationConfig, dataset_hand, generate_dataset, merge_datasets, set_dataset_info

ONE_OBJECT = dict(objects="cylinders", max_per_set=1, views_per_object=2, width=160, height=120, num_samples=40, seed=0)


def test_the_image_volume_is_sized_to_the_hand():
    assert hand_image_params(HandGeometry()) == ImageParams()  # GPD's: the shipped data's images
    panda = hand_image_params(PANDA_HAND, channels=3)
    assert (panda.outer_diameter, panda.depth, panda.height) == (0.08, 0.046, 0.0105)
    assert panda.shadow_length == 0.08 and panda.channels == 3


@pytest.fixture(scope="module")
def panda_box():
    return generate_dataset(GenerationConfig(**ONE_OBJECT, hand="panda"), progress=False)


def test_a_panda_hand_dataset_records_its_hand_and_images_with_its_volume(monkeypatch):
    import vpenv.grasp.ground_truth as ground_truth
    import vpenv.grasp.images as images

    volumes, hands = [], []
    real_images, real_init = images.grasp_images, ground_truth.MeshGroundTruth.__init__

    def recording_images(cloud, grasps, params, chunk_size=64):
        volumes.append(params)
        return real_images(cloud, grasps, params, chunk_size)

    def recording_init(self, mesh, hand=None, *args, **kwargs):
        hands.append(hand)
        real_init(self, mesh, hand, *args, **kwargs)

    monkeypatch.setattr(images, "grasp_images", recording_images)
    monkeypatch.setattr(ground_truth.MeshGroundTruth, "__init__", recording_init)
    data = generate_dataset(GenerationConfig(**ONE_OBJECT, hand="panda"), progress=False)
    n = len(data["labels"])
    assert n > 0 and data["images"].shape == (n, 15, 60, 60)
    assert json.loads(str(data["config"]))["generation"]["hand"] == "panda" and dataset_hand(data) == "panda"
    assert volumes and set(volumes) == {hand_image_params(PANDA_HAND)}
    assert hands and set(hands) == {PANDA_HAND}
    assert np.all(data["widths"] <= PANDA_HAND.max_aperture + 1e-6)


def test_datasets_of_two_hands_are_never_merged(panda_box, tmp_path):
    gpd = generate_dataset(GenerationConfig(**ONE_OBJECT), progress=False)
    assert dataset_hand(gpd) == "gpd"
    with pytest.raises(ValueError, match="one hand"):
        merge_datasets([gpd, panda_box])
    legacy = dict(gpd)  # data made before the option record no hand: the GPD hand
    info = json.loads(str(gpd["config"]))
    del info["generation"]["hand"]
    set_dataset_info(legacy, info)
    assert dataset_hand(legacy) == "gpd"
    assert len(merge_datasets([legacy, gpd])["labels"]) == 2 * len(gpd["labels"])
    with pytest.raises(ValueError, match="one hand"):
        merge_datasets([merge_datasets([legacy, gpd]), panda_box])


def _panda_weights(tmp_path):
    data = synthetic_dataset(n_objects=4, per_object=16)
    set_dataset_info(data, {"generation": {"hand": "panda", "seed": 0}})
    classifier, info = train_classifier(
        data, 3, TrainConfig(epochs=1, batch_size=16, val_fraction=0.3), progress=False, log=lambda *a: None
    )
    assert info["hand"] == "panda"
    return classifier.save(tmp_path / "classifier_3ch.pt")


def test_weights_record_their_hand_and_a_detector_of_another_hand_refuses_them(tmp_path):
    path = _panda_weights(tmp_path)
    meta = GraspClassifier.load(path).meta
    assert meta["hand"] == "panda" and meta["hand_geometry"] == PANDA_HAND.to_dict()
    detector = build_detector(DetectorSettings(classifier=str(path), hand=PANDA_HAND))
    assert detector.image_params == hand_image_params(PANDA_HAND, channels=3, size=16)
    with pytest.raises(ValueError, match="trained for the panda hand"):
        build_detector(DetectorSettings(classifier=str(path), hand=HandGeometry()))
    # the shipped weights record no hand: GPD's image volume with any hand, as before
    shipped = resolve_classifier(None)
    assert "hand" not in shipped.meta
    assert classifier_image_params(shipped, PANDA_HAND) == ImageParams(channels=shipped.channels)


def test_weights_without_generation_info_record_no_hand():
    classifier, info = train_classifier(
        synthetic_dataset(n_objects=4, per_object=8),
        3,
        TrainConfig(epochs=1, batch_size=16, val_fraction=0.3),
        progress=False,
        log=lambda *a: None,
    )
    assert info["hand"] is None and "hand" not in classifier.meta


def test_held_out_metrics_per_view_kind_for_pile_data():
    from vpenv.training.classifier_training import evaluate_by_category

    data = synthetic_dataset(n_objects=4, per_object=16)
    classifier, _ = train_classifier(
        data, 3, TrainConfig(epochs=1, batch_size=16, val_fraction=0.3), progress=False, log=lambda *a: None
    )
    data["view_kind"] = np.tile(np.array([0, 1, 2, 3], np.int8), len(data["labels"]) // 4)
    index = np.arange(len(data["labels"]))
    metrics = evaluate_by_category(classifier, data, index)
    assert {"isolated", "pile_view_1", "pile_view_2", "pile_view_3"} <= set(metrics)
    assert (
        sum(metrics[k]["n"] for k in ("isolated", "pile_view_1", "pile_view_2", "pile_view_3")) == metrics["all"]["n"]
    )
