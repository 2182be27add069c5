"""ReplayViewpointEnv (ViewpointGraspReplay-v0) and the replay file format (docs/DESIGN.md section 8b)."""

from __future__ import annotations

import warnings
import zipfile

import gymnasium as gym
import numpy as np
import pytest
from _replay_helpers import make_synthetic_replay

import vpenv  # noqa: F401 - registers the env ids
from vpenv.bench.throughput import steps_per_second
from vpenv.envs.observation import make_observation_space
from vpenv.envs.replay import ReplayViewpointEnv
from vpenv.envs.replay_data import OUTCOME_FIELDS, ReplayData
from vpenv.training.replay_build import collect_replay


@pytest.fixture()
def data() -> ReplayData:
    return make_synthetic_replay(24, 8, np.random.default_rng(0))


def test_save_load_round_trip_without_pickle(data, tmp_path):
    path = data.save(tmp_path / "r.npz")
    with zipfile.ZipFile(path) as zf:  # plain arrays only: loading with allow_pickle=False works
        assert "card_json.npy" in zf.namelist()
    loaded = ReplayData.load(path)
    assert loaded.num_episodes == 24 and loaded.num_views == 8
    for key, value in data.observations.items():
        np.testing.assert_array_equal(loaded.observations[key], value)
        assert loaded.observations[key].dtype == value.dtype
    for key, value in data.outcomes.items():
        np.testing.assert_array_equal(loaded.outcomes[key], value)
    assert loaded.card["kind"] == data.card["kind"]
    assert loaded.card["format"] == "vpenv-replay-1"


def test_load_rejects_missing_and_foreign_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="vpenv replay build"):
        ReplayData.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a vpenv replay"):
        ReplayData.load(tmp_path / "other.npz")


def test_inconsistent_data_is_rejected(data):
    outcomes = dict(data.outcomes)
    outcomes["reward"] = outcomes["reward"][:, :5]
    with pytest.raises(ValueError, match="shape"):
        ReplayData(data.observations, outcomes, data.episode_seeds)
    with pytest.raises(ValueError, match="lacks observation"):
        ReplayData({k: v for k, v in data.observations.items() if k != "category"}, data.outcomes, data.episode_seeds)


def test_env_passes_gymnasium_and_sb3_checkers_without_warnings(data):
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    unmasked = make_synthetic_replay(16, 8, np.random.default_rng(2), masked_fraction=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check(ReplayViewpointEnv(data=unmasked), warn=True)
        gym_check(gym.make("ViewpointGraspReplay-v0", data=unmasked).unwrapped, skip_render_check=True)
        # the checkers draw random actions: with masked views that needs masked_reward
        sb3_check(ReplayViewpointEnv(data=data, masked_reward=0.0), warn=True)


def test_spaces_match_the_live_env_contract(data):
    env = ReplayViewpointEnv(data=data)
    assert env.observation_space == make_observation_space(8)
    assert env.action_space == gym.spaces.Discrete(8)
    with_depth = make_synthetic_replay(4, 6, np.random.default_rng(1), include_depth=True, depth_size=40)
    assert ReplayViewpointEnv(data=with_depth).observation_space == make_observation_space(
        6, include_depth=True, depth_size=40
    )


def test_step_replays_the_recorded_view(data):
    env = ReplayViewpointEnv(data=data)
    obs, info = env.reset(seed=3)
    row = info["episode_index"]
    np.testing.assert_array_equal(obs["view_angles"], data.observations["view_angles"][row])
    assert env.observation_space.contains(obs)
    feasible = np.flatnonzero(env.action_masks())
    view = int(feasible[-1])
    reward_eval, info_eval = env.evaluate_view(view)  # does not advance the episode
    obs2, reward, terminated, truncated, info_step = env.step(view)
    assert reward == pytest.approx(float(data.outcomes["reward"][row, view]))
    assert reward_eval == reward and info_eval["true_positives"] == info_step["true_positives"]
    assert terminated is True and truncated is False
    assert info_step["topn_accuracy"] == reward
    assert info_step["is_success"] == bool(data.outcomes["is_success"][row, view])
    assert isinstance(info_step["detections"], int) and isinstance(info_step["accuracy"], float)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(view)


def test_reset_is_seeded_and_options_pick_an_episode(data):
    env_a, env_b = ReplayViewpointEnv(data=data), ReplayViewpointEnv(data=data)
    rows_a = [env_a.reset(seed=7)[1]["episode_index"]] + [env_a.reset()[1]["episode_index"] for _ in range(10)]
    rows_b = [env_b.reset(seed=7)[1]["episode_index"]] + [env_b.reset()[1]["episode_index"] for _ in range(10)]
    assert rows_a == rows_b and len(set(rows_a)) > 1
    assert env_a.reset(options={"episode": 5})[1]["episode_index"] == 5
    with pytest.raises(ValueError, match="out of range"):
        env_a.reset(options={"episode": 24})
    subset = ReplayViewpointEnv(data=data, episodes=[2, 4])
    assert {subset.reset(seed=i)[1]["episode_index"] for i in range(20)} == {2, 4}


def test_invalid_and_masked_actions(data):
    env = ReplayViewpointEnv(data=data)
    masked_rows = np.flatnonzero((data.observations["action_mask"] < 0.5).any(axis=1))
    row = int(masked_rows[0])
    env.reset(options={"episode": row})
    masked_view = int(np.flatnonzero(~env.action_masks())[0])
    with pytest.raises(ValueError, match="masked"):
        env.step(masked_view)
    for bad in (8, -1, 1.5, [0, 1]):
        with pytest.raises(ValueError):
            env.step(bad)
    lenient = ReplayViewpointEnv(data=data, masked_reward=-0.1)
    lenient.reset(options={"episode": row})
    _, reward, _, _, info = lenient.step(masked_view)
    assert reward == pytest.approx(-0.1) and info["masked"] is True
    with pytest.raises(ValueError, match="not both"):
        ReplayViewpointEnv(path="r.npz", data=data)


def test_gym_make_without_path_uses_the_shipped_replay():
    from vpenv.envs.replay_data import DEFAULT_REPLAY

    assert DEFAULT_REPLAY.is_file() and DEFAULT_REPLAY.name == "replay_boxes_cylinders.npz"
    env = gym.make("ViewpointGraspReplay-v0")
    shipped = ReplayData.load(DEFAULT_REPLAY)
    inner = env.unwrapped
    assert inner.path == str(DEFAULT_REPLAY)
    assert inner.num_episodes == shipped.num_episodes and inner.num_views == shipped.num_views
    obs, info = env.reset(seed=0, options={"episode": 0})
    np.testing.assert_array_equal(obs["action_mask"], shipped.observations["action_mask"][0])
    action = int(np.flatnonzero(obs["action_mask"] > 0.5)[0])
    _, reward, terminated, _, _ = env.step(action)
    assert terminated and reward == pytest.approx(float(shipped.outcomes["reward"][0, action]))
    env.close()


def test_summary_orders_random_below_oracle(data):
    summary = data.summary()
    assert 0.0 <= summary["mean_reward_random_view"] < summary["mean_reward_oracle"] <= 1.0
    reward = np.where(data.observations["action_mask"] > 0.5, data.outcomes["reward"], 0.0)
    assert summary["mean_reward_oracle"] == pytest.approx(reward.max(axis=1).mean())


def test_gym_make_from_path_and_throughput(data, tmp_path):
    path = data.save(tmp_path / "r.npz")
    env = gym.make("ViewpointGraspReplay-v0", path=str(path))
    obs, _ = env.reset(seed=0)
    assert set(obs) == set(make_observation_space(8).spaces)
    assert steps_per_second(env, steps=200) > 100.0  # a replay step is an array lookup


def test_collect_replay_refuses_the_test_split():
    with pytest.raises(ValueError, match="training objects only"):
        collect_replay({"object_set": "boxes", "split": "test"}, episodes=1)
    with pytest.raises(ValueError, match="discrete"):
        collect_replay({"action_type": "continuous"}, episodes=1)


def test_outcome_fields_cover_the_info_counts():
    assert {"reward", "detections", "positives", "true_positives", "accuracy", "is_success"} <= set(OUTCOME_FIELDS)


def test_replay_merge_command_joins_two_replays_in_order(data, tmp_path, capsys):
    from vpenv.cli import main

    other = make_synthetic_replay(10, 8, np.random.default_rng(1))
    a, b = data.save(tmp_path / "a.npz"), other.save(tmp_path / "b.npz")
    out = tmp_path / "ab.npz"
    assert main(["replay", "merge", str(a), str(b), "--out", str(out)]) == 0
    assert "24 + 10 = 34 episodes x 8 views" in capsys.readouterr().out
    merged = ReplayData.load(out)
    for key in data.observations:
        np.testing.assert_array_equal(merged.observations[key][:24], data.observations[key])
        np.testing.assert_array_equal(merged.observations[key][24:], other.observations[key])
    assert [p["path"] for p in merged.card["parts"]] == [str(a), str(b)] and "replay merge" in merged.card["command"]
    narrow = make_synthetic_replay(5, 4, np.random.default_rng(2)).save(tmp_path / "c.npz")
    assert main(["replay", "merge", str(a), str(narrow), "--out", str(tmp_path / "bad.npz")]) == 2
    assert "different observation spaces" in capsys.readouterr().err
