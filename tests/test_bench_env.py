"""``python -m vpenv.bench env`` at its smallest: the figures it writes are the ones of the episodes
it ran (checked against the env's own calls, recorded in this process), nest as the stages do,
and bound each other as wall times must; plus the lockstep bound and the preload it relies on."""

from __future__ import annotations

import contextlib
import io
import json
import os
import time

import numpy as np
import pytest

from vpenv.bench import env as bench_env
from vpenv.bench.__main__ import main as bench_main
from vpenv.envs.viewpoint_env import ViewpointGraspEnv
from vpenv.objects import load_object_set

EPISODES = 5  # blocks of 2, 2 and 1: a partial last block


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    """A folder of two procedural boxes, both in the training split: few target pools to build."""
    folder = tmp_path_factory.mktemp("meshes")
    for model in load_object_set("boxes")[:2]:
        model.mesh.export(folder / f"{model.name}.obj")
    return folder


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory, meshes):
    """The bench's smallest run (its own target-pool cache), with the single env's resets and
    steps recorded as it makes them (the async workers are spawned processes: they run the
    unrecorded class). ``(printed, figures, calls)``."""
    folder = tmp_path_factory.mktemp("bench")
    out = folder / "figures" / "env.json"
    calls = {"resets": 0, "steps": []}
    reset, step = ViewpointGraspEnv.reset, ViewpointGraspEnv.step

    def recorded_reset(self, *args, **kwargs):
        calls["resets"] += 1
        return reset(self, *args, **kwargs)

    def recorded_step(self, action):
        t0 = time.perf_counter()
        result = step(self, action)
        calls["steps"].append((result[4], 1e3 * (time.perf_counter() - t0)))
        return result

    argv = ["env", "--object-set", f"dir:{meshes}", "--steps", str(EPISODES), "--block", "2"]
    argv += ["--workers", "1", "--image-size", "96x72"]
    argv += ["--num-views", "6", "--num-samples", "60", "--classifier", "untrained", "--no-preload"]
    printed = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(printed):
        mp.setenv("VPENV_CACHE_DIR", str(folder / "cache"))  # the spawned workers inherit it
        mp.setattr(ViewpointGraspEnv, "reset", recorded_reset)
        mp.setattr(ViewpointGraspEnv, "step", recorded_step)
        assert bench_main([*argv, "--json", str(out)]) == 0
    return printed.getvalue(), json.loads(out.read_text()), calls


def test_the_bench_times_the_episodes_asked_for(bench_run):
    _, data, calls = bench_run
    assert data["config"]["steps"] == EPISODES and data["config"]["workers"] == 1
    assert data["config"]["image_size"] == [96, 72] and data["config"]["classifier_precision"] == "float32"
    assert calls["resets"] == EPISODES + 1 and len(calls["steps"]) == EPISODES + 1  # one warm-up episode
    assert data["preload"] is None  # --no-preload


def test_the_counts_and_stage_means_are_those_of_the_timed_steps(bench_run):
    _, data, calls = bench_run
    infos = [info for info, _ in calls["steps"][1:]]  # the warm-up step is not timed
    detections = np.array([info["detections"] for info in infos])
    assert detections.max() > 0  # the seeded episodes include views with candidates: the counts say something
    counts = data["images_per_step"]
    assert counts["mean"] == pytest.approx(detections.mean()) and counts["max"] == detections.max()
    assert counts["share_of_steps_with_none"] == pytest.approx(np.mean(detections == 0))
    stages = set().union(*(info["timings"] for info in infos))
    assert set(data["stage_ms"]) == stages
    for stage in stages:
        mean = np.mean([info["timings"].get(stage, 0.0) for info in infos])
        assert data["stage_ms"][stage] == pytest.approx(mean, rel=1e-9), stage
    assert data["render_ms"] == data["stage_ms"]["render"]


def test_the_stages_nest_and_the_wall_times_bound_each_other(bench_run):
    _, data, calls = bench_run
    stage = data["stage_ms"]
    inner = sum(stage.get(k, 0.0) for k in ("preprocess", "sampling", "keep", "images", "classification"))
    assert stage["detect"] >= inner  # the detector's own stages run inside its call
    assert stage["total"] >= sum(stage.get(k, 0.0) for k in ("render", "point_cloud", "detect", "ground_truth"))
    # a step's wall time (the bench's clock) holds this test's clock around the call, which holds the view's stages
    walls = np.mean([ms for _, ms in calls["steps"][1:]])
    assert data["step_ms"] >= walls >= stage["total"] > 0
    assert data["step_over_render"] > 1 and data["reset_over_step"] > 0
    # the blocks' wall time holds every reset and step, and little else
    at_most = 1e3 / (data["reset_ms"] + data["step_ms"])
    assert 0.5 * at_most < data["episodes_per_s"] <= at_most * (1 + 1e-9)
    # the env's process may run the classifier and BLAS on every CPU: at most that many per wall second
    assert 0 < data["single_env_cpu_share"] <= (os.cpu_count() or 1) * 1.05
    assert data["async1_episodes_per_s"] > 0 and data["async1_same_step_episodes_per_s"] > 0
    assert data["async1_lockstep_bound"] == pytest.approx(1.0)  # one sub-env never waits for another
    assert data["noise_scene_render_ms"] > 0 and np.isfinite(data["noise_ms"])


def test_what_it_prints_is_what_it_writes(bench_run):
    printed, data, _ = bench_run
    assert f"1 env: {data['episodes_per_s']:.2f} episodes/s" in printed
    assert f"reset / step: {data['reset_over_step']:.2f}" in printed
    assert f"step time / render time: {data['step_over_render']:.2f}" in printed
    assert f"{data['async1_same_step_episodes_per_s']:.2f} episodes/s" in printed
    counts = data["images_per_step"]
    assert f"mean {counts['mean']:.1f}, max {counts['max']}" in printed


def test_lockstep_bound_is_the_expected_slowest_of_the_workers():
    # constant episodes: lockstep loses nothing
    assert bench_env.lockstep_bound([0.02] * 5, 2) == pytest.approx(2.0)
    # 1 s or 3 s, equally likely: two workers wait max(a, b), 1 s only when both draw 1 s (1/4)
    assert bench_env.lockstep_bound([1.0, 3.0], 2) == pytest.approx(2 * 2.0 / (0.25 * 1 + 0.75 * 3))
    # three workers, the same times: max is 1 s with probability 1/8
    assert bench_env.lockstep_bound([3.0, 1.0], 3) == pytest.approx(3 * 2.0 / (0.125 * 1 + 0.875 * 3))
    # ties and one worker
    assert bench_env.lockstep_bound([2.0, 2.0, 5.0], 1) == pytest.approx(1.0)
    heavy = np.random.default_rng(0).lognormal(0.0, 0.8, 500)
    assert 1.0 < bench_env.lockstep_bound(heavy, 2) < bench_env.lockstep_bound(heavy, 4) < 4.0


@pytest.mark.parametrize("bad", [[], [np.nan], [-1.0, 2.0]])
def test_lockstep_bound_rejects_bad_times(bad):
    with pytest.raises(ValueError):
        bench_env.lockstep_bound(bad, 2)


def test_preload_builds_each_object_once_and_changes_no_episode(tmp_path, monkeypatch, meshes):
    monkeypatch.setenv("VPENV_CACHE_DIR", str(tmp_path))
    kwargs = {
        "object_set": f"dir:{meshes}",
        "split": "train",
        "image_size": (64, 48),
        "num_views": 6,
        "num_samples": 20,
    }
    plain, preloaded = (
        ViewpointGraspEnv(**kwargs, target_pool_samples=60),
        ViewpointGraspEnv(**kwargs, target_pool_samples=60),
    )
    try:
        first = bench_env.preload_figures(preloaded)
        again = bench_env.preload_figures(preloaded)
        assert first["objects"] == len(preloaded.models) and first["pools_built"] > 0
        assert again["objects"] == first["objects"] and again["pools_built"] == 0
        for seed in (0, 1, 2):
            a, _ = plain.reset(seed=seed)
            b, _ = preloaded.reset(seed=seed)
            assert np.array_equal(plain.target_pose, preloaded.target_pose)
            assert all(np.array_equal(a[k], b[k]) for k in a)
            view = int(np.flatnonzero(a["action_mask"])[0])
            assert plain.step(view)[1] == preloaded.step(view)[1]
    finally:
        plain.close()
        preloaded.close()
