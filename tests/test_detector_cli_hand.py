"""``vpenv detector generate --hand/--scenes``, ``train`` of mixed hands, ``pile-precision`` and
``vpenv experiment clutter --classifier``: options that parse, and one-line errors for bad ones."""

import argparse
import json

import pytest
from _classifier_data import synthetic_dataset
from _maps_helpers import save_box_map

from vpenv.commands import detector as detector_command
from vpenv.training.dataset import load_dataset, save_dataset, set_dataset_info


def main(argv):
    """Run ``vpenv detector ...`` through the command module alone."""
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    detector_command.add_arguments(sub.add_parser("detector"))
    return detector_command.run(parser.parse_args(argv))


def one_line_error(capsys, *parts):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for part in parts:
        assert part in err, err


TINY = ["--objects", "cylinders", "--image-size", "160x120", "--num-samples", "40", "--no-progress"]


@pytest.mark.parametrize(
    "option",
    [["--hand", "baxter"], ["--scenes", "heap"], ["--view-kinds", "1,4"], ["--view-kinds", "2,2"]],
)
def test_bad_generate_choices_are_usage_errors(option, tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["detector", "generate", "--out", str(tmp_path / "d.npz"), *option])
    assert stop.value.code == 2
    assert option[0] in capsys.readouterr().err


def test_bad_pile_numbers_are_one_line_errors(tmp_path, capsys):
    out = str(tmp_path / "d.npz")
    assert main(["detector", "generate", "--out", out, "--scenes", "piles", "--piles", "-1"]) == 2
    one_line_error(capsys, "error:", "piles must be an integer >= 0")
    assert main(["detector", "generate", "--out", out, *TINY, "--scenes", "piles", "--fit-width", "0.001"]) == 1
    one_line_error(capsys, "error:", "a pile needs at least 2")


def test_generate_piles_for_the_panda_hand_and_train_refuses_a_second_hand(tmp_path, capsys):
    piles = tmp_path / "piles.npz"
    args = ["--out", str(piles), *TINY, "--hand", "panda", "--scenes", "piles", "--piles", "1", "--test-piles", "0"]
    assert (
        main(["detector", "generate", *args, "--pile-objects", "3", "--view-kinds", "1,3", "--views-per-kind", "1"])
        == 0
    )
    data = load_dataset(piles)
    info = json.loads(str(data["config"]))
    assert info["generation"]["hand"] == "panda" and info["generation"]["view_kinds"] == [1, 3]
    assert "--hand panda" in info["command"] and "--view-kinds 1,3" in info["command"]
    assert set(data["view_kind"].tolist()) <= {1, 3}
    gpd = tmp_path / "gpd.npz"
    assert (
        main(["detector", "generate", "--out", str(gpd), *TINY, "--max-per-set", "1", "--views-per-object", "1"]) == 0
    )
    capsys.readouterr()
    assert (
        main(["detector", "train", "--data", str(gpd), str(piles), "--channels", "3", "--out", str(tmp_path / "w")])
        == 1
    )
    one_line_error(capsys, "error:", "one hand", "gpd, panda")


@pytest.fixture
def panda_weights(tmp_path):
    """3-channel weights trained (one epoch) on synthetic data that say they are of the Panda hand."""
    from vpenv.training.classifier_training import TrainConfig, train_classifier

    data = synthetic_dataset(n_objects=4, per_object=16, size=60)
    set_dataset_info(data, {"generation": {"hand": "panda", "seed": 0}})
    classifier, _ = train_classifier(
        data, 3, TrainConfig(epochs=1, batch_size=16, val_fraction=0.3), progress=False, log=lambda *a: None
    )
    folder = tmp_path / "panda_weights"
    return classifier.save(folder / "classifier_3ch.pt"), data


def test_eval_refuses_weights_of_another_hand(panda_weights, tmp_path, capsys):
    path, data = panda_weights
    set_dataset_info(data, {"generation": {"hand": "gpd", "seed": 0}})
    gpd = save_dataset(tmp_path / "gpd_synthetic.npz", data)
    assert main(["detector", "eval", "--data", str(gpd), "--weights", str(path.parent), "--channels", "3"]) == 1
    one_line_error(capsys, "error:", "panda hand", "gpd-hand data")


@pytest.mark.parametrize(
    "option", [["--piles", "0"], ["--attempts-per-pile", "x"], ["--hand", "baxter"], ["--noise", "loud"]]
)
def test_bad_pile_precision_options_are_usage_errors(option, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["detector", "pile-precision", *option])
    assert stop.value.code == 2
    assert option[0] in capsys.readouterr().err


def test_pile_precision_refuses_missing_weights_and_weights_of_another_hand(panda_weights, tmp_path, capsys):
    missing = tmp_path / "none.pt"
    assert main(["detector", "pile-precision", "--weights", str(missing), "--no-progress"]) == 1
    one_line_error(capsys, "error:", str(missing), "not found")
    path, _ = panda_weights
    assert main(["detector", "pile-precision", "--weights", str(path), "--hand", "gpd", "--no-progress"]) == 1
    one_line_error(capsys, "error:", "trained for the panda hand")
    assert main(["detector", "pile-precision", "--fit-width", "2", "--no-progress"]) == 2
    one_line_error(capsys, "error:", "fit_width")


def test_clutter_classifier_option_is_checked_and_recorded(panda_weights, tmp_path, capsys):
    from vpenv.cli import main as vpenv

    base = ["experiment", "clutter", "--no-progress", "--strategies", "1", "--rounds", "1", "--error", "none"]
    missing = tmp_path / "none.pt"
    assert vpenv([*base, "--classifier", str(missing), "--out", str(tmp_path / "a")]) == 2
    one_line_error(capsys, "--classifier:", "not found")
    path, _ = panda_weights
    out = tmp_path / "run"
    box_map = save_box_map(tmp_path / "panda_map.npz", hand="panda")  # Panda-hand weights need their map
    assert (
        vpenv([*base, "--objects", "2", "--classifier", str(path), "--box-map", str(box_map), "--out", str(out)]) == 0
    )
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["classifier"] == str(path)
    assert f"--classifier {path}" in results["run"]["command"]
    head = json.loads((out / "records.jsonl").read_text().splitlines()[0])
    assert head["config"]["classifier"] == str(path)


def test_clutter_config_takes_the_classifier_and_keeps_old_records_valid():
    from vpenv.clutter import ClutterConfig, ClutterSession
    from vpenv.experiments.clutter import _config_data

    assert "classifier" not in _config_data(ClutterConfig())  # a records file of before the option resumes
    assert _config_data(ClutterConfig(classifier="untrained"))["classifier"] == "untrained"
    session = ClutterSession(ClutterConfig(classifier="untrained"))
    for evaluator in (session.runner.full, session.runner.near):
        assert evaluator.detector.classifier.meta["weights"].startswith("untrained")
    with pytest.raises(ValueError, match="classifier"):
        ClutterConfig(classifier="")
