"""``vpenv experiment clutter`` with the user's own meshes (``--object-set dir:FOLDER --split``),
the clutter env with the same options, the per-attempt records, and the one-line errors."""

from __future__ import annotations

import gzip
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from vpenv.clutter import Attempt, ClutterConfig, attempt_record
from vpenv.experiments import clutter_report as cr
from vpenv.experiments.clutter import RECORDS_FILE, open_records, pool_summary

#: The meshes of :func:`mesh_folder`: name -> (kind, size); ``wide`` is wider than the Panda opens.
MESHES = {
    "cube": ("box", (0.04, 0.04, 0.04)),
    "can": ("cylinder", (0.025, 0.06)),
    "wide": ("box", (0.10, 0.09, 0.04)),
}


def mesh_folder(folder: Path) -> Path:
    """Write :data:`MESHES` as .obj files into ``folder`` (created); the folder."""
    import trimesh

    folder.mkdir(parents=True, exist_ok=True)
    for name, (kind, size) in MESHES.items():
        if kind == "box":
            mesh = trimesh.creation.box(extents=size)
        else:
            mesh = trimesh.creation.cylinder(radius=size[0], height=size[1], sections=24)
        mesh.export(folder / f"{name}.obj")
    return folder


def _clutter(*args: str) -> int:
    from vpenv.cli import main

    return main(["experiment", "clutter", "--no-progress", *args])


@pytest.fixture(scope="module")
def meshes(tmp_path_factory) -> Path:
    return mesh_folder(tmp_path_factory.mktemp("meshes"))


@pytest.fixture(scope="module")
def own_run(meshes, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("own_run")
    spec = f"dir:{meshes}"
    args = ["--object-set", spec, "--split", "all", "--objects", "3", "--rounds", "1", "--strategies", "1"]
    assert _clutter(*args, "--error", "none", "--out", str(out)) == 0
    return out


# ------------------------------------------------------------------ the user's object set
def test_pool_keeps_every_object_and_counts_what_fits(meshes):
    config = ClutterConfig(objects=f"dir:{meshes}", split="all", num_objects=3)
    pool = pool_summary(config)
    assert pool["objects"] == 3 and pool["fit"] == 2 and pool["too_wide"] == ["wide"]
    assert pool["opening"] == pytest.approx(0.08) and pool["families"] == {"other": 3}
    default = pool_summary(ClutterConfig())  # the default fitting pool stays as it was
    assert default["objects"] == 25 and default["fit"] == 25 and default["too_wide"] == []
    with pytest.raises(ValueError, match="needs at least that many"):
        pool_summary(ClutterConfig(objects=f"dir:{meshes}", split="all", num_objects=4))


def test_own_meshes_run_reports_the_pool(own_run, meshes):
    res = cr.load_results(own_run)
    assert res["config"]["objects"] == f"dir:{meshes}" and res["config"]["split"] == "all"
    assert res["pool"]["objects"] == 3 and res["pool"]["fit"] == 2 and res["pool"]["too_wide"] == ["wide"]
    assert f"--object-set dir:{meshes} --split all" in res["run"]["command"]
    report = (own_run / "report.md").read_text()
    assert "The pool holds 3 object(s); 2 of them fit the hand's 8 cm opening" in report
    assert "too wide, kept: wide" in report
    records = cr.load_records(own_run)
    assert len(records) == 1 and records[0]["poured"] + len(records[0]["left_out"]) == 3
    names = set(MESHES)
    for a in records[0]["attempts"]:
        assert a.get("object", "") in names | {""}
        assert a["family"] == ("other" if a.get("object") else None)


def test_attempts_ship_gzipped_and_trimmed(own_run):
    plain = [json.loads(line) for line in (own_run / "attempts.jsonl").read_text().splitlines()]
    with gzip.open(own_run / "attempts.jsonl.gz", "rt") as fh:
        shipped = [json.loads(line) for line in fh]
    assert len(shipped) == len(plain) >= 1
    assert shipped == cr.trimmed(plain)
    for a in shipped:
        for key in ("strategy", "round", "index", "views", "grasp_view", "grasp_score", "view3", "family"):
            assert key in a, key
        assert a["view3"] is None  # strategy 1 takes no view 3
        for v in a["views"]:
            assert v["height"] is None or v["height"] == pytest.approx(v["camera"][2])
        if a["executed"]:
            assert a["grasp_view"] == 1 and isinstance(a["grasp_score"], float)
            assert len(a["camera_pose"]) == 16 and len(a["grasp_pose"]) == 16
            assert ("false_reason" in a) == (not a["intended_true"])
    report = (own_run / "report.md").read_text()
    assert "attempts.jsonl.gz" in report


def test_pandas_reads_the_shipped_attempts(own_run):
    pd = pytest.importorskip("pandas")
    frame = pd.read_json(own_run / "attempts.jsonl.gz", lines=True)
    assert len(frame) == len((own_run / "attempts.jsonl").read_text().splitlines())
    assert {"strategy", "round", "index", "success", "failure", "family"} <= set(frame.columns)


def test_clutter_env_takes_the_same_object_set(meshes):
    import gymnasium as gym

    import vpenv  # noqa: F401  (registers the ids)

    env = gym.make(
        "ViewpointGraspClutter-v0", objects=f"dir:{meshes}", split="all", num_objects=3, pool_size=3, error="none"
    )
    try:
        inner = env.unwrapped
        assert inner.clutter.objects == f"dir:{meshes}" and inner.clutter.split == "all"
        assert sorted(m.name for m in inner.session.pool) == sorted(MESHES)
        env.reset(seed=0)
        assert {o.model.name for o in inner.world.objects} <= set(MESHES)
    finally:
        env.close()


@pytest.mark.slow
def test_own_meshes_with_every_view(meshes, tmp_path):
    """All four strategies on the user's meshes: view 3's outcome and the grasp's view agree."""
    args = ["--object-set", f"dir:{meshes}", "--split", "all", "--objects", "3", "--rounds", "2"]
    assert _clutter(*args, "--error", "small", "--out", str(tmp_path)) == 0
    res = cr.load_results(tmp_path)
    assert list(res["strategies"]) == ["1-2-3", "1-2", "1-3", "1"] and res["pool"]["fit"] == 2
    with gzip.open(tmp_path / "attempts.jsonl.gz", "rt") as fh:
        attempts = [json.loads(line) for line in fh]
    for a in attempts:
        taken = [v["view"] for v in a["views"]]
        if a["view3"] is not None:
            assert "3" in a["strategy"] and 3 in taken
            assert (a["view3"] == "kept") == (3 in a["fallback"])
            assert (a["grasp_view"] == 3) == (a["view3"] in ("replaced", "registered"))
            registered = any(
                v["chosen"] and (v.get("registration") or {}).get("outcome") == "applied" for v in a["views"]
            )
            assert (a["view3"] == "registered") == registered
        if a["executed"]:
            assert a["grasp_view"] in taken and len(a["grasp_pose"]) == 16
            nearest = any(v["view"] == 3 and v["chosen"] and v.get("registration") is None for v in a["views"])
            assert (a["grasp_score"] is None) == (a["grasp_view"] == 3 and nearest)  # a registered grasp keeps it


# ------------------------------------------------------------------ attempt records
@dataclass
class _ViewRow:
    view: int
    reachable: bool
    camera: list = field(default_factory=list)
    chosen: bool = False
    score: float | None = None
    registration: dict | None = None


def _attempt(**changes) -> Attempt:
    values = dict(
        success=False,
        failure="grasp",
        other=None,
        cause="ok",
        intended_true=False,
        executed_true=False,
        object="",
        held="",
        position_error=0.0,
        angle_error=0.0,
        seconds=0.5,
    )
    values.update(changes)
    return Attempt(**values)


def test_attempt_record_says_which_view_chose_the_grasp():
    views = [_ViewRow(1, True, [0.1, 0.0, 0.45], True, 5.0), _ViewRow(3, True, [0.0, 0.1, 0.3], True, None)]
    pose = np.arange(16.0).reshape(4, 4)
    plan = SimpleNamespace(grasp=pose, view=SimpleNamespace(believed=np.eye(4)), views=views, fallback=[], ms=2.0)
    a = attempt_record("1-3", 2, 4, plan, _attempt(), 5)
    assert (a["strategy"], a["round"], a["index"], a["objects"]) == ("1-3", 2, 4, 5)
    assert a["grasp_view"] == 3 and a["grasp_score"] is None and a["replaced_score"] == 5.0
    assert a["view3"] == "replaced" and a["false_reason"] == "no_single_object"
    assert [v["height"] for v in a["views"]] == [0.45, 0.3]
    assert a["grasp_pose"] == list(range(16)) and a["camera_pose"] == np.eye(4).reshape(16).tolist()
    # view 3 found nothing close: the grasp of view 1 is kept, with its score
    views[1] = _ViewRow(3, True, [0.0, 0.1, 0.3])
    plan.fallback = [3]
    kept = attempt_record("1-3", 2, 5, plan, _attempt(object="cube", intended_true=False), 4)
    assert kept["grasp_view"] == 1 and kept["grasp_score"] == 5.0 and kept["replaced_score"] is None
    assert kept["view3"] == "kept" and kept["false_reason"] == "object_between"
    # no grasp: nothing chosen
    empty = SimpleNamespace(grasp=None, view=None, views=[_ViewRow(1, False)], fallback=[], ms=1.0)
    none = attempt_record("1-2-3", 0, 0, empty, None, 3)
    assert none["grasp_view"] is None and none["camera_pose"] is None and none["view3"] is None
    assert none["views"][0]["height"] is None and none["no_grasp"] and "false_reason" not in none
    true = attempt_record("1", 0, 1, plan, _attempt(success=True, failure=None, intended_true=True), 3)
    assert "false_reason" not in true
    # the alignment view moved the grasp by its registration, its score kept: registered, not replaced
    views[1] = _ViewRow(3, True, [0.0, 0.1, 0.3], True, 5.0, {"outcome": "applied", "translation": 0.003})
    plan.fallback = []
    moved = attempt_record("1-3", 2, 6, plan, _attempt(), 4)
    assert moved["grasp_view"] == 3 and moved["grasp_score"] == 5.0 and moved["view3"] == "registered"
    assert moved["views"][1]["registration"]["outcome"] == "applied"
    views[1] = _ViewRow(3, True, [0.0, 0.1, 0.3], False, None, {"outcome": "rejected", "reason": "fitness"})
    plan.fallback = [3]
    assert attempt_record("1-3", 2, 7, plan, _attempt(), 4)["view3"] == "kept"  # a rejected correction keeps it


# ------------------------------------------------------------------ one-line errors
def _one_line_error(capsys, *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and err.count("\n") == 0, err
    assert "error:" in err
    for needle in needles:
        assert needle in err, err
    return err


def test_out_that_cannot_be_written_is_a_one_line_error(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    args = ["--objects", "2", "--rounds", "1", "--strategies", "1", "--error", "none"]
    assert _clutter(*args, "--out", str(blocker / "run")) == 2
    _one_line_error(capsys, "cannot write the run into --out")
    sweep = str(blocker / "sweep")
    assert _clutter(*args[:-1], "none,small", "--out", sweep) == 2
    _one_line_error(capsys, "cannot write the run into --out")


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes anywhere")
def test_out_in_a_read_only_folder_is_a_one_line_error(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        assert _clutter("--objects", "2", "--rounds", "1", "--strategies", "1", "--out", str(locked / "run")) == 2
        _one_line_error(capsys, "Permission denied")
    finally:
        locked.chmod(0o700)


def test_object_set_errors_are_one_line(tmp_path, meshes, capsys):
    out = str(tmp_path / "run")
    assert _clutter("--object-set", f"dir:{tmp_path / 'missing'}", "--split", "all", "--out", out) == 2
    _one_line_error(capsys, "cannot load the pile's object set")
    assert _clutter("--object-set", f"dir:{meshes}", "--split", "all", "--objects", "5", "--out", out) == 2
    _one_line_error(capsys, "the pool has 3 object(s)")
    assert _clutter("--split", "all", "--out", out) == 2
    _one_line_error(capsys, "--split needs --object-set")
    assert not (tmp_path / "run").exists()


def test_records_of_another_config_are_refused(tmp_path, capsys):
    out = tmp_path / "run"
    config = cr.protocol_config("paper", error="none", num_objects=2, seed=1)
    open_records(out / RECORDS_FILE, config)
    before = (out / RECORDS_FILE).read_text()
    args = ["--objects", "2", "--rounds", "1", "--strategies", "1", "--error", "none", "--seed", "0"]
    assert _clutter(*args, "--out", str(out)) == 2
    _one_line_error(capsys, "holds the rounds of another config", "seed", "remove it or choose another --out")
    assert (out / RECORDS_FILE).read_text() == before and not (out / "results.json").exists()


def test_missing_rllib_checkpoint_is_a_one_line_error(tmp_path, capsys):
    from vpenv.cli import main

    missing = tmp_path / "no_checkpoint"
    args = ["evaluate", "--policies", f"rllib:{missing}", "--episodes", "1", "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "eval")]) == 2
    _one_line_error(capsys, "no RLlib checkpoint at", str(missing))
