"""The clutter experiment's box map: ``ClutterConfig.box_map``, ``vpenv experiment clutter
--box-map``, ``ViewpointGraspClutter-v0``'s ``box_map=`` / ``classifier=``, and the one place that
pairs classifier weights with their map (:func:`vpenv.maps.defaults.default_box_map_for`)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from _clutter_helpers import TINY
from _maps_helpers import save_box_map

from vpenv.clutter import ClutterConfig, ClutterSession
from vpenv.maps.defaults import (
    classifier_sha256,
    default_box_map_for,
    load_box_map,
    load_default_maps,
    paired_box_map_path,
    weights_hand,
)
from vpenv.maps.maps import MAP_NAMES, ViewpointMaps

#: ``ViewpointGraspClutter-v0`` options of a tiny env (no direction candidates).
ENV_OPTIONS = dict(num_objects=2, pool_size=4, objects="cylinders", num_views=0, first_samples=150, target_samples=80)


def same_map(a: ViewpointMaps, b: ViewpointMaps) -> bool:
    """Whether two maps have the same grids, values, parameters and info, bit for bit."""
    return (
        np.array_equal(a.theta, b.theta)
        and np.array_equal(a.phi, b.phi)
        and all(np.array_equal(a.maps[n], b.maps[n]) for n in MAP_NAMES)
        and np.array_equal(a.exposure, b.exposure)
        and a.params == b.params
        and a.info == b.info
    )


def one_line(message: str, *parts: str) -> None:
    assert len(message.strip().splitlines()) == 1, message
    for part in parts:
        assert part in message, message


@pytest.fixture(scope="module")
def panda_weights(tmp_path_factory):
    """3-channel weights (a fixed seed-0 initialisation) that record the Panda hand, as `vpenv
    detector train` writes weights trained on Panda-hand data."""
    from vpenv.grasp.classifier import GraspClassifier, LeNet
    from vpenv.training.classifier_training import weights_hand_meta

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        net = LeNet(channels=3)
    folder = tmp_path_factory.mktemp("panda_weights")
    return str(GraspClassifier(net, meta=weights_hand_meta("panda")).save(folder / "classifier_3ch.pt"))


@pytest.fixture(scope="module")
def panda_map(tmp_path_factory):
    """A small box map that says it was built for the Panda hand."""
    return str(save_box_map(tmp_path_factory.mktemp("maps") / "panda_map.npz", hand="panda"))


# -- the default ---------------------------------------------------------------------------------
def test_the_default_config_ranks_with_the_shipped_box_map():
    shipped = load_default_maps()["box"]
    session = ClutterSession(ClutterConfig(**TINY))
    assert same_map(session.runner.box_map, shipped)
    assert same_map(default_box_map_for(None), shipped)
    for gpd_weights in ("noise-augmented", "untrained"):  # weights of the GPD hand (they record none)
        assert weights_hand(gpd_weights) == "gpd"
        assert same_map(default_box_map_for(gpd_weights), shipped)


# -- a given map ---------------------------------------------------------------------------------
def test_the_box_map_option_is_the_map_the_runner_ranks_with(tmp_path):
    path = save_box_map(tmp_path / "m.npz")
    config = ClutterConfig(**TINY, box_map=path)  # a path object is kept as its string
    assert config.box_map == str(path) and config.to_dict()["box_map"] == str(path)
    runner_map = ClutterSession(config).runner.box_map
    assert same_map(runner_map, ViewpointMaps.load(path))
    assert not same_map(runner_map, load_default_maps()["box"])
    t, p, _ = runner_map.best_view("tp_minus_fp")  # the hand-made map's peak, not the shipped map's
    assert abs(t - 1.0) < 0.11 and abs(p - 0.3) < 0.11
    with pytest.raises(ValueError, match="either as box_map= or as the config's"):
        ClutterSession(config, box_map=ViewpointMaps.load(path))


def test_the_clutter_env_takes_box_map_and_classifier(tmp_path):
    import gymnasium as gym

    from vpenv.envs.clutter_env import ViewpointGraspClutterEnv

    path = str(save_box_map(tmp_path / "m.npz"))
    env = gym.make("ViewpointGraspClutter-v0", box_map=path, classifier="untrained", **ENV_OPTIONS)
    try:
        inner = env.unwrapped
        assert inner.clutter.box_map == path and inner.clutter.classifier == "untrained"
        assert same_map(inner.runner.box_map, ViewpointMaps.load(path))
        for evaluator in (inner.runner.full, inner.runner.near):
            assert evaluator.detector.classifier.meta["weights"].startswith("untrained")
    finally:
        env.close()
    ready = ViewpointMaps.load(path)  # a ready map still goes to the session as it is
    env = ViewpointGraspClutterEnv(clutter=ClutterConfig(**TINY), box_map=ready)
    try:
        assert env.runner.box_map is ready and env.clutter.box_map is None
    finally:
        env.close()
    with pytest.raises(TypeError, match="box_map"):  # a file is a config option: not beside clutter=
        ViewpointGraspClutterEnv(clutter=ClutterConfig(**TINY), box_map=path)


# -- pairing weights with their map --------------------------------------------------------------
def test_panda_weights_without_a_map_of_their_own_are_a_one_line_error(panda_weights):
    assert weights_hand(panda_weights) == "panda"
    with pytest.raises(ValueError) as err:
        default_box_map_for(panda_weights)
    one_line(str(err.value), panda_weights, "panda hand", "--box-map", "vpenv maps build", "--hand panda")
    with pytest.raises(ValueError, match="--box-map"):
        ClutterSession(ClutterConfig(**TINY, classifier=panda_weights))


def test_a_map_recorded_for_the_weights_is_their_default(panda_weights, tmp_path):
    digest = classifier_sha256(panda_weights)
    assert digest is not None and len(digest) == 64
    folder = tmp_path / "assets"
    folder.mkdir()
    save_box_map(folder / "maps_a_other.npz", hand="panda", classifier_sha256="0" * 64)  # other weights
    save_box_map(folder / "maps_b_cylinders.npz", hand="panda", classifier_sha256=digest, category="cylinder")
    save_box_map(folder / "maps_c_normal.npz", hand="panda", classifier_sha256=digest, sampler="normal")
    assert paired_box_map_path(panda_weights, maps_dir=folder) is None
    with pytest.raises(ValueError, match="--box-map"):
        default_box_map_for(panda_weights, maps_dir=folder)
    # a build from before the digest was recorded: paired by the weights file its config names
    by_path = save_box_map(
        folder / "maps_d_path.npz", peak=(-1.0, 0.5), config={"hand": "panda", "classifier": panda_weights}
    )
    assert paired_box_map_path(panda_weights, maps_dir=folder) == by_path
    by_digest = save_box_map(folder / "maps_boxes_curvature_panda.npz", hand="panda", classifier_sha256=digest)
    (folder / "maps_d_path.npz").unlink()
    assert paired_box_map_path(panda_weights, maps_dir=folder) == by_digest
    assert same_map(default_box_map_for(panda_weights, maps_dir=folder), ViewpointMaps.load(by_digest))
    assert paired_box_map_path(panda_weights) is None  # nothing shipped is recorded for these weights


def test_a_map_build_records_the_digest_of_its_weights(tmp_path):
    from _maps_helpers import TINY_BUILD

    from vpenv.maps.build import BuildConfig, build_records

    records, _ = build_records(BuildConfig(**{**TINY_BUILD, "max_objects": 1, "views": 2}), tmp_path / "parts")
    assert records.meta["classifier_sha256"] == classifier_sha256(None)
    assert ViewpointMaps.from_records(records).info["classifier_sha256"] == classifier_sha256(None)


# -- bad input -----------------------------------------------------------------------------------
@pytest.mark.parametrize("value", ["", 3])
def test_bad_box_map_settings_are_value_errors(value):
    with pytest.raises(ValueError, match="box_map must be a maps file"):
        ClutterConfig(box_map=value)


def test_bad_box_map_files_are_one_line_errors(tmp_path, panda_weights, panda_map):
    missing = tmp_path / "none.npz"
    with pytest.raises(ValueError) as err:
        ClutterSession(ClutterConfig(**TINY, box_map=str(missing)))
    one_line(str(err.value), str(missing), "no such maps file")
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"not a zip archive")
    with pytest.raises(ValueError) as err:
        load_box_map(corrupt)
    one_line(str(err.value), str(corrupt))
    gpd_map = str(save_box_map(tmp_path / "gpd.npz"))
    with pytest.raises(ValueError) as err:  # a GPD-hand map for Panda-hand weights
        ClutterSession(ClutterConfig(**TINY, classifier=panda_weights, box_map=gpd_map))
    one_line(str(err.value), gpd_map, "gpd hand", "panda hand")
    with pytest.raises(ValueError, match="built for the panda hand"):  # and the reverse
        load_box_map(panda_map)
    assert load_box_map(panda_map, check_hand=False).info["config"]["hand"] == "panda"  # other detectors
    session = ClutterSession(ClutterConfig(**TINY, classifier=panda_weights, box_map=panda_map))
    assert same_map(session.runner.box_map, ViewpointMaps.load(panda_map))


# -- records and the command ---------------------------------------------------------------------
def test_records_of_before_the_option_resume_and_another_map_is_refused(tmp_path):
    from vpenv.experiments.clutter import RECORDS_KIND, RecordsMismatch, _config_data, open_records

    config = ClutterConfig(**TINY)
    assert "box_map" not in _config_data(config)
    old = {k: v for k, v in _config_data(config).items() if k not in ("classifier", "box_map")}
    path = tmp_path / "records.jsonl"
    path.write_text(json.dumps({"kind": RECORDS_KIND, "config": old}) + "\n")
    assert open_records(path, config) == {}  # a file of before the option: the default map
    other = ClutterConfig(**TINY, box_map=str(save_box_map(tmp_path / "m.npz")))
    assert _config_data(other)["box_map"] == other.box_map
    with pytest.raises(RecordsMismatch, match="box_map"):
        open_records(path, other)


def test_the_cli_checks_records_and_echoes_the_box_map(tmp_path, capsys, panda_weights, panda_map):
    from vpenv.cli import main as vpenv

    base = ["experiment", "clutter", "--no-progress", "--rounds", "1", "--error", "none", "--objects", "2"]
    missing = tmp_path / "none.npz"
    assert vpenv([*base, "--box-map", str(missing), "--out", str(tmp_path / "a")]) == 2
    one_line(capsys.readouterr().err, "--box-map:", str(missing), "no such maps file")
    assert vpenv([*base, "--classifier", panda_weights, "--out", str(tmp_path / "b")]) == 2
    one_line(capsys.readouterr().err, "error:", "--box-map", "panda hand")
    gpd_map = str(save_box_map(tmp_path / "gpd.npz"))
    assert vpenv([*base, "--classifier", panda_weights, "--box-map", gpd_map, "--out", str(tmp_path / "c")]) == 2
    one_line(capsys.readouterr().err, "--box-map:", "gpd hand")
    assert not any((tmp_path / name).exists() for name in "abc")  # refused before any folder is made
    out = tmp_path / "run"
    argv = [*base, "--strategies", "1-2", "--classifier", panda_weights, "--box-map", panda_map, "--out", str(out)]
    assert vpenv(argv) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["box_map"] == panda_map
    assert f"--box-map {panda_map}" in results["run"]["command"]
    head = json.loads((out / "records.jsonl").read_text().splitlines()[0])
    assert head["config"]["box_map"] == panda_map
