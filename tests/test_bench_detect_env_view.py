"""``python -m vpenv.bench detect`` scene mode: the env-view section measures the env's
near-target step side by side, and the prefilter gives the same candidates as the full search."""

import argparse

import numpy as np

from vpenv.bench import detect


def test_env_view_figures_side_by_side():
    parser = argparse.ArgumentParser()
    detect.add_arguments(parser)
    args = parser.parse_args(["--repeats", "1", "--samples", "60", "--image-size", "160x120", "--channels", "15"])
    figures = detect._box_scene_figures(args)
    env = figures["env_view"]
    assert env["same_candidates"] is True
    assert env["render_env_ms"] > 0 and env["render_scene_ms"] > 0
    for variant in ("prefilter", "full_search"):
        v = env[variant]
        assert set(v["timings_ms"]) == set(detect.ENV_STAGES)
        assert np.isclose(v["sum_ms"], sum(v["timings_ms"].values()))
        assert np.isclose(v["ratio_to_render_env"], v["sum_ms"] / env["render_env_ms"])
        assert v["samples"] == 60
    # the prefilter's hand search returns only the candidates the full search keeps afterwards
    assert env["prefilter"]["hand_search_found"] == env["prefilter"]["scored"] == env["full_search"]["scored"]
    assert env["full_search"]["hand_search_found"] >= env["full_search"]["scored"]
