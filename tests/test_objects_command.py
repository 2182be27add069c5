"""``vpenv objects``: summary table, per-set listing, JSON."""

from __future__ import annotations

import argparse
import json

import trimesh

from vpenv.commands import objects as objects_command


def _run(argv, capsys):
    parser = argparse.ArgumentParser()
    objects_command.add_arguments(parser)
    assert objects_command.run(parser.parse_args(argv)) == 0
    return capsys.readouterr().out


def test_summary_lists_sets_with_counts(capsys):
    out = _run([], capsys)
    assert "boxes" in out and "cylinders" in out and "pybullet" in out
    data = json.loads(_run(["--json"], capsys))
    assert data["boxes"]["train"] == 48 and data["boxes"]["test"] == 12
    assert data["pybullet"]["test"] == 101


def test_listing_a_user_folder(tmp_path, capsys):
    trimesh.creation.box(extents=[50.0, 60.0, 70.0]).export(tmp_path / "part.stl")
    rows = json.loads(_run(["--set", f"dir:{tmp_path}?scale=0.001", "--json"], capsys))
    assert rows == [{"name": "part", "split": "train", "category": "other", "extents_m": [0.05, 0.06, 0.07]}]
    text = _run(["--set", "cylinders", "--split", "test"], capsys)
    assert text.strip().endswith("12 objects")
