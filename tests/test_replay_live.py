"""Replays built from the live ViewpointGrasp-v0 env: exact outcomes, spaces, workers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from _env_helpers import SMALL

import vpenv  # noqa: F401
from vpenv.envs.replay import ReplayViewpointEnv
from vpenv.envs.replay_data import ReplayData, replay_env_kwargs
from vpenv.training.replay_build import collect_replay

TRAIN_SMALL = {**SMALL, "split": "train", "num_views": 6, "image_size": (80, 60)}


@pytest.fixture(scope="module")
def live_replay() -> ReplayData:
    return collect_replay(TRAIN_SMALL, episodes=2, seed=11, workers=1, show_progress=False)


def test_replay_holds_what_live_steps_give(live_replay):
    env = gym.make("ViewpointGrasp-v0", **TRAIN_SMALL)
    try:
        for i, seed in enumerate(live_replay.episode_seeds):
            obs, _ = env.reset(seed=int(seed))
            for key, value in obs.items():
                np.testing.assert_array_equal(live_replay.observations[key][i], value)
            for view in np.flatnonzero(env.unwrapped.action_masks())[:3]:
                env.reset(seed=int(seed))
                _, reward, terminated, _, info = env.step(int(view))
                assert terminated
                assert live_replay.outcomes["reward"][i, view] == pytest.approx(reward)
                assert live_replay.outcomes["true_positives"][i, view] == info["true_positives"]
                assert live_replay.outcomes["positives"][i, view] == info["positives"]
                assert bool(live_replay.outcomes["is_success"][i, view]) == info["is_success"]
        replay = ReplayViewpointEnv(data=live_replay)
        assert replay.observation_space == env.observation_space
        assert replay.action_space == env.action_space
    finally:
        env.close()


def test_card_records_provenance(live_replay, tmp_path):
    card = ReplayData.load(live_replay.save(tmp_path / "live.npz")).card
    assert card["split"] == "train" and card["episodes"] == 2 and card["seed"] == 11
    assert card["env_kwargs"]["object_set"] == "boxes" and card["ms_per_view_evaluation"] > 0
    assert card["summary"]["mean_reward_oracle"] >= card["summary"]["mean_reward_random_view"]
    assert replay_env_kwargs(live_replay)["split"] == "test"
    assert card["classifier_weights"] == {"classifier": "untrained"}


def test_workers_do_not_change_the_replay(live_replay):
    parallel = collect_replay(TRAIN_SMALL, episodes=2, seed=11, workers=2, chunk_size=1, show_progress=False)
    for key, value in live_replay.observations.items():
        np.testing.assert_array_equal(parallel.observations[key], value)
    for key, value in live_replay.outcomes.items():
        np.testing.assert_array_equal(parallel.outcomes[key], value)


def test_time_budget_keeps_a_contiguous_prefix():
    data = collect_replay(TRAIN_SMALL, episodes=6, seed=3, chunk_size=1, time_budget_s=1e-3, show_progress=False)
    assert data.num_episodes == 1 and data.card["episodes"] == 1 and data.card["episodes_requested"] == 6
    assert data.episode_seeds.tolist() == [3]


def test_replay_command_build_and_info(tmp_path, capsys):
    from vpenv.cli import main

    out = tmp_path / "r.npz"
    kwargs = [f"{k}:{list(v) if isinstance(v, tuple) else v}" for k, v in TRAIN_SMALL.items()]
    assert (
        main(["replay", "build", "--out", str(out), "--episodes", "1", "--no-progress", "--env-kwargs", *kwargs]) == 0
    )
    card = ReplayData.load(out).card
    assert card["command"].startswith("vpenv replay build") and card["env_kwargs"]["num_views"] == 6
    capsys.readouterr()
    assert main(["replay", "info", str(out), "--steps-per-second", "50"]) == 0
    printed = capsys.readouterr().out
    assert '"episodes": 1' in printed and "steps/s" in printed
    with pytest.raises(ValueError, match="training objects only"):
        main(["replay", "build", "--out", str(out), "--episodes", "1", "--env-kwargs", "split:test"])
