"""The env benchmark reports its figures (not a timed test: it checks they exist and add up)."""

from __future__ import annotations

import numpy as np
import pytest
from _bench_cli import run_bench

from vpenv.bench import env as bench_env


def test_noise_cost_is_measured_through_the_camera():
    noise, render = bench_env.noise_ms({"image_size": (40, 30)}, repeats=2)
    assert isinstance(noise, float) and render > 0


def test_cli_writes_the_figures(tmp_path, capsys):
    out = tmp_path / "figures" / "env.json"
    argv = ["env", "--steps", "3", "--block", "2", "--workers", "1", "--image-size", "64x48", "--num-views", "6"]
    argv += ["--num-samples", "20", "--classifier", "untrained", "--no-preload"]
    printed, data = run_bench(argv, out, capsys)
    assert "episodes/s" in printed and "step time / render time" in printed and "gaussian noise" in printed
    for key in ("reset_ms", "step_ms", "render_ms", "episodes_per_s", "async1_episodes_per_s", "single_env_cpu_share"):
        assert data[key] > 0, key
    assert isinstance(data["noise_ms"], float)
    assert data["noise_over_render"] == data["noise_ms"] / data["noise_scene_render_ms"]
    assert data["noise_over_env_render"] == data["noise_ms"] / data["render_ms"]
    assert data["reset_over_step"] == data["reset_ms"] / data["step_ms"]
    assert data["preload"] is None
    assert data["step_over_render"] == data["stage_ms"]["total"] / data["stage_ms"]["render"]
    assert data["async1_over_1env"] == data["async1_episodes_per_s"] / data["episodes_per_s"]
    assert data["config"]["workers"] == 1 and data["config"]["image_size"] == [64, 48]
    assert data["config"]["classifier_precision"] == "float32"
    assert data["async1_same_step_episodes_per_s"] > 0 and "same-step autoreset" in printed
    assert data["async1_same_step_over_1env"] == data["async1_same_step_episodes_per_s"] / data["episodes_per_s"]
    assert data["async1_lockstep_bound"] == pytest.approx(1.0)  # one sub-env never waits for another
    assert data["async1_lockstep_bound_without_classification_and_labels"] == pytest.approx(1.0)
    assert data["step_std_ms"] >= 0 and "lockstep bound" in printed
    counts = data["images_per_step"]
    assert counts["max"] >= counts["mean"] >= 0 and 0 <= counts["share_of_steps_with_none"] <= 1
    limits = data["classification"]  # the untrained classifier is a 3-channel LeNet
    assert limits["mflop_per_image"] == sum(bench_env_flops(3).values()) / 1e6
    floor = limits["images_per_step"] * limits["mflop_per_image"] / limits["float32_matmul_gflops"]
    assert np.isclose(limits["classification_floor_ms"], floor)
    stage = data["stage_ms"]
    without = (stage["total"] - stage.get("classification", 0.0)) / stage["render"]
    assert np.isclose(data["step_without_classification_over_render"], without)
    at_floor = without + limits["classification_floor_ms"] / stage["render"]
    assert np.isclose(data["step_at_classification_floor_over_render"], at_floor)


def bench_env_flops(channels):
    from vpenv.bench.detect import lenet_flops

    return lenet_flops(channels)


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


def test_preload_builds_each_object_once_and_changes_no_episode(tmp_path, monkeypatch):
    from vpenv.envs.viewpoint_env import ViewpointGraspEnv

    monkeypatch.setenv("VPENV_CACHE_DIR", str(tmp_path))
    kwargs = {"object_set": "boxes", "split": "test", "image_size": (64, 48), "num_views": 6, "num_samples": 20}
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
