"""The shipped classifier weights: present, loadable safely, described by their card."""

import hashlib
import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from vpenv.grasp.classifier import default_channels, default_weights_path, load_default_classifier

ASSETS = Path(str(resources.files("vpenv") / "assets"))


def test_card_lists_every_variant_with_test_metrics():
    card = json.loads((ASSETS / "classifier.json").read_text())
    assert card["default_channels"] in (15, 12, 3)
    assert set(card["variants"]) == {"15", "12", "3"}
    for key, variant in card["variants"].items():
        path = ASSETS / variant["weights_file"]
        assert path.is_file() and path.stat().st_size == variant["weights_bytes"]
        # the card describes exactly the file that ships beside it
        assert hashlib.sha256(path.read_bytes()).hexdigest() == variant["weights_sha256"]
        assert path.stat().st_size < 5_000_000
        assert variant["test"]["n"] > 0 and 0.0 <= variant["test"]["accuracy"] <= 1.0
    text = (ASSETS / "classifier.md").read_text()
    assert "vpenv detector train" in text and "vpenv detector generate" in text


@pytest.mark.parametrize("channels", [15, 12, 3])
def test_shipped_weights_load_and_score(channels):
    clf = load_default_classifier(channels)
    assert clf.channels == channels and clf.image_size == 60
    scores = clf.scores(np.zeros((2, channels, 60, 60), dtype=np.uint8))
    assert scores.shape == (2,) and np.all(np.isfinite(scores))
    assert default_weights_path(channels).is_file()


def test_default_classifier_is_the_card_default():
    assert load_default_classifier().channels == default_channels()


def test_wrong_channel_request_for_a_shipped_file_fails_clearly(tmp_path):
    from vpenv.grasp.classifier import GraspClassifier

    with pytest.raises(ValueError, match="channel mismatch"):
        GraspClassifier.load(default_weights_path(3), channels=15)


def test_every_shipped_weights_file_has_its_own_card():
    for weights in sorted(ASSETS.glob("classifier_*ch.pt")):
        card = weights.with_suffix(".md")
        assert card.is_file(), f"{weights.name} has no card"
        text = card.read_text()
        assert weights.name in text and "vpenv detector train" in text and "accuracy" in text


def test_noise_augmented_weights_ship_with_their_card_and_resolve_by_name():
    from vpenv.grasp.resolve import NAMED_CLASSIFIERS, named_classifier_path, resolve_classifier

    card = json.loads((ASSETS / "classifier_3ch_noise_augmented.json").read_text())
    path = named_classifier_path("noise-augmented")
    assert path.name == NAMED_CLASSIFIERS["noise-augmented"] == card["weights_file"]
    assert hashlib.sha256(path.read_bytes()).hexdigest() == card["weights_sha256"]  # the card describes this file
    assert path.stat().st_size < 5_000_000 and (ASSETS / "classifier_noise_augmented.md").is_file()
    held_out = card["held_out"]
    assert set(held_out) == {"none", "sr300", "gaussian", "dexnet", "kinect"}
    assert held_out["sr300"]["noise_augmented"]["accuracy"] >= 0.88  # the realism aim, as measured
    assert held_out["none"]["noise_augmented"]["accuracy"] >= 0.90
    clf = resolve_classifier("noise-augmented", precision="int8")
    assert clf.channels == 3
    scores = clf.scores(np.zeros((2, 3, 60, 60), dtype=np.uint8))
    assert scores.shape == (2,) and np.all(np.isfinite(scores))
    with pytest.raises(ValueError, match="no shipped classifier named 'loud'"):
        named_classifier_path("loud")


def test_the_env_takes_the_noise_augmented_classifier_by_name():
    import gymnasium as gym

    env = gym.make("ViewpointGrasp-v0", noise="sr300", classifier="noise-augmented", image_size=(80, 60), num_views=4)
    try:
        obs, info = env.reset(seed=0)
        _, reward, terminated, _, _ = env.step(0)
        assert terminated and 0.0 <= reward <= 1.0
    finally:
        env.close()


def test_the_panda_weights_ship_with_their_card_record_their_hand_and_resolve_by_name():
    from vpenv.grasp.hand import PANDA_HAND
    from vpenv.grasp.resolve import named_classifier_path, resolve_classifier

    path = named_classifier_path("panda")
    assert path.name == "classifier_panda_3ch.pt" and path.stat().st_size < 5_000_000
    card = (ASSETS / "classifier_panda.md").read_text()
    assert "Top-1 precision on held-out piles" in card and "vpenv detector pile-precision" in card
    classifier = resolve_classifier("panda")
    assert classifier.meta["hand"] == "panda" and classifier.meta["hand_geometry"] == PANDA_HAND.to_dict()
    scores = classifier.scores(
        np.zeros((2, classifier.channels, classifier.image_size, classifier.image_size), dtype=np.uint8)
    )
    assert scores.shape == (2,) and np.all(np.isfinite(scores))
