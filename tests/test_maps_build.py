"""Map data from real simulated detections: records, maps, resumable builds, detector variants."""

from __future__ import annotations

import numpy as np
import pytest
from _maps_helpers import TINY_BUILD as TINY

from vpenv.geometry import angles_to_direction
from vpenv.maps import build as build_mod
from vpenv.maps.build import BuildConfig, build_records, view_grid
from vpenv.maps.data import MapRecords
from vpenv.maps.maps import MapParams, ViewpointMaps


def test_view_grid_is_bigbird_like():
    grid = view_grid((10.0, 27.5, 45.0, 62.5, 80.0), 120)
    assert grid.shape == (600, 3)
    np.testing.assert_allclose(np.linalg.norm(grid, axis=1), 1.0)
    elevations = np.unique(np.round(np.rad2deg(np.arcsin(grid[:, 2])), 6))
    np.testing.assert_allclose(elevations, [10.0, 27.5, 45.0, 62.5, 80.0])


def test_build_config_validates():
    with pytest.raises(ValueError, match="sampler"):
        BuildConfig(sampler="axis")
    with pytest.raises(ValueError, match="views"):
        BuildConfig(views=601)
    with pytest.raises(ValueError, match="distance"):
        BuildConfig(distance=(0.5, 0.3))
    assert BuildConfig().digest() != BuildConfig(sampler="normal").digest()


def test_real_detections_make_maps_and_build_resumes(tmp_path, monkeypatch):
    config = BuildConfig(**TINY)
    parts = tmp_path / "m.npz.parts"
    records, stats = build_records(config, parts, workers=1, progress=False)
    assert stats["collected"] == 2 and stats["skipped"] == 0
    assert records.num_objects == 2 and records.num_views == 10
    assert records.num_detections > 20, "the detector found almost nothing on two boxes"
    assert records.det_label.any() and (~records.det_label).any()
    assert np.all(np.abs(records.det_theta) <= np.pi + 1e-6) and np.all(np.abs(records.det_phi) <= np.pi / 2 + 1e-6)
    assert np.all(records.det_view < config.views)
    # one exposure record per ground-truth grasp and view, with the counts near that grasp
    np.testing.assert_array_equal(np.bincount(records.exp_object), records.object_gt_grasps * config.views)
    assert np.all(records.exp_true_positives <= records.exp_positives)
    assert records.exp_positives.sum() > 0, "no positive was detected near any ground-truth grasp"
    # positives (score > 0) exist, and the maps built from them obey the definitions
    vm = ViewpointMaps.from_records(records, MapParams(normalisation="raw"))
    assert vm.info["detections"] == int((records.det_score > 0).sum()) > 0
    np.testing.assert_allclose(vm.maps["tp_minus_fp"], vm.maps["tp"] - vm.maps["fp"], atol=1e-6)
    assert np.all(np.isfinite(vm.maps["all"])) and vm.maps["all"].max() > 0
    assert ViewpointMaps.from_records(records).maps["all"].max() > 0  # exposure-normalised too

    # resume: drop one object's part, count what is collected again
    calls = []
    original = build_mod.ObjectCollector.collect

    def counting(self, model, index, progress=None):
        calls.append(index)
        return original(self, model, index, progress)

    monkeypatch.setattr(build_mod.ObjectCollector, "collect", counting)
    (parts / "001.npz").unlink()
    again, stats = build_records(config, parts, workers=1, progress=False)
    assert calls == [1] and stats["skipped"] == 1
    np.testing.assert_array_equal(again.det_theta, records.det_theta)  # seeded per object: identical
    np.testing.assert_array_equal(again.det_label, records.det_label)
    calls.clear()
    build_records(config, parts, workers=1, progress=False)
    assert calls == []  # everything finished: nothing is collected
    with pytest.raises(ValueError, match="different configuration"):
        build_records(BuildConfig(**{**TINY, "views": 6}), parts, workers=1, progress=False)


def test_parallel_build_matches_serial(tmp_path):
    config = BuildConfig(**{**TINY, "views": 2})
    serial, _ = build_records(config, tmp_path / "a.parts", workers=1, progress=False)
    parallel, _ = build_records(config, tmp_path / "b.parts", workers=2, progress=False)
    np.testing.assert_array_equal(serial.det_theta, parallel.det_theta)
    np.testing.assert_array_equal(serial.det_score, parallel.det_score)
    np.testing.assert_array_equal(serial.object_names, parallel.object_names)


def _tp_direction(records: MapRecords) -> np.ndarray:
    """Mean direction of the true-positive detections (where the TP map has its mass)."""
    keep = (records.det_score > 0) & records.det_label
    d = angles_to_direction(records.det_theta[keep], records.det_phi[keep]).mean(axis=0)
    return d / np.linalg.norm(d)


@pytest.mark.slow
def test_map_peak_moves_with_the_detector_variant(tmp_path):
    """Curvature vs normal hand axis on the same objects and views: different maps (Fig. 4)."""
    common = dict(object_set="boxes", views=40, max_objects=6, width=320, height=240, num_samples=50)
    maps, records = {}, {}
    for sampler in ("curvature", "normal"):
        config = BuildConfig(sampler=sampler, **common)
        records[sampler], _ = build_records(config, tmp_path / f"{sampler}.parts", workers=2, progress=False)
        maps[sampler] = ViewpointMaps.from_records(records[sampler])
    a, b = maps["curvature"], maps["normal"]
    da = angles_to_direction(*a.best_view()[:2])
    db = angles_to_direction(*b.best_view()[:2])
    corr = np.corrcoef(a.maps["tp_minus_fp"].ravel(), b.maps["tp_minus_fp"].ravel())[0, 1]
    assert np.arccos(np.clip(da @ db, -1, 1)) > 0.3 or corr < 0.8


def test_split_field_keeps_the_default_digest():
    # The digest of a default build before BuildConfig had a split field: existing parts
    # folders (their config.json) must still match, so the build resumes instead of refusing.
    assert BuildConfig().digest() == "4df63d9fae33af37"
    assert BuildConfig(split="train").digest() == BuildConfig().digest()
    digests = {BuildConfig(split=s).digest() for s in ("train", "test", "all")}
    assert len(digests) == 3  # other splits never mix with a training build's parts
    assert BuildConfig(split="all").to_dict()["split"] == "all" and BuildConfig().to_dict()["split"] == "train"
    assert build_mod._config_from_dict(BuildConfig(split="all").to_dict()) == BuildConfig(split="all")
    with pytest.raises(ValueError, match="split"):
        BuildConfig(split="validation")


def test_select_objects_follows_the_split(tmp_path, capsys):
    import trimesh

    from vpenv.cli import main

    folder = tmp_path / "meshes"
    folder.mkdir()
    for i in range(4):  # sorted indices 0-3: all train, no test object
        trimesh.creation.box(extents=[0.04, 0.05, 0.08 + 0.01 * i]).export(folder / f"m{i}.stl")
    spec = f"dir:{folder}"
    assert len(build_mod.select_objects(BuildConfig(object_set=spec, split="all"))) == 4
    assert [m.split for m in build_mod.select_objects(BuildConfig(object_set="boxes?n=10", split="test"))] == [
        "test"
    ] * 2
    parts = tmp_path / "m.npz.parts"
    with pytest.raises(ValueError, match=r"has no test objects.*--split all"):
        build_records(BuildConfig(object_set=spec, split="test"), parts, progress=False)
    assert not parts.exists()  # nothing is left behind
    rc = main(["maps", "build", "--object-set", spec, "--split", "test", "--out", str(tmp_path / "m.npz")])
    assert rc == 2 and not parts.exists()
    assert "has no test objects" in capsys.readouterr().err
    # --split all: a (tiny) build over the folder's meshes, recorded in the command and the card
    out = tmp_path / "all.npz"
    tiny = ["--views", "2", "--max-objects", "1", "--image-size", "160x120", "--num-samples", "25"]
    tiny += ["--exposure-grasps", "8", "--no-progress"]
    assert main(["maps", "build", "--object-set", spec, "--split", "all", *tiny, "--out", str(out)]) == 0
    records = MapRecords.load(tmp_path / "all.records.npz")
    assert records.meta["config"]["split"] == "all" and "--split all" in records.meta["command"]
    assert f"`{spec}` (all objects)" in (tmp_path / "all.md").read_text()


def test_an_object_whose_mesh_is_broken_is_left_out_of_the_build(monkeypatch):
    import vpenv.objects as objects
    from vpenv.objects.model import MeshError, ObjectModel

    def broken():
        raise MeshError("mesh file 168.obj is empty (no triangles)")

    real = objects.require_object_set

    def with_broken(*args, **kwargs):
        bad = ObjectModel(name="random_168", category="other", split="train", source="168.obj", loader=broken)
        return [bad, *real(*args, **kwargs)]

    monkeypatch.setattr(objects, "require_object_set", with_broken)
    config = BuildConfig(**{**TINY, "max_objects": 10, "object_set": "boxes?n=2"})
    with pytest.warns(UserWarning, match="maps build: skipping object random_168: mesh file 168.obj is empty"):
        models = build_mod.select_objects(config)
    assert [m.name for m in models] == [m.name for m in real("boxes?n=2", split=config.split, seed=config.set_seed)]


def test_the_hand_option_gives_the_detector_that_hand_and_its_own_parts():
    from vpenv.grasp.hand import PANDA_HAND, HandGeometry

    assert BuildConfig().detector_settings().hand == HandGeometry()
    assert BuildConfig(hand="gpd").digest() == BuildConfig().digest() == "4df63d9fae33af37"
    panda = BuildConfig(hand="panda")
    assert panda.detector_settings().hand == PANDA_HAND
    assert panda.digest() != BuildConfig().digest()  # parts of another hand are never mixed in
    with pytest.raises(ValueError, match="hand must be one of gpd, panda"):
        BuildConfig(hand="baxter")
