"""Training on the live env and on a live-built replay; the learned policy in `vpenv evaluate`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _env_helpers import SMALL

from vpenv.experiments.evaluate import evaluate_policies
from vpenv.policies.learned import LearnedPolicy
from vpenv.training.replay_build import collect_replay
from vpenv.training.sb3 import LIVE_ENV_ID, REPLAY_ENV_ID, load_config, policy_card, settings_from_config, train

LIVE = {**SMALL, "num_views": 6, "image_size": (80, 60)}


def _settings(tmp_path, env_id: str, env_kwargs: dict, n_timesteps: int, **extra):
    config = load_config("ppo_boxes_cylinders")
    config[env_id].update(n_steps=8, batch_size=8, n_epochs=1)
    options = dict(
        n_envs=1,
        vec_env="dummy",
        eval_freq=8,
        n_eval_episodes=2,
        checkpoint_freq=0,
        log_dir=str(tmp_path / "runs"),
        run_name=env_id,
        progress_bar=False,
        verbose=0,
    )
    options.update(extra)
    return settings_from_config(config, env_id=env_id, env_kwargs=env_kwargs, n_timesteps=n_timesteps, **options)


def test_train_live_for_a_few_steps_save_load_and_evaluate(tmp_path):
    settings = _settings(
        tmp_path, LIVE_ENV_ID, {**LIVE, "split": "train"}, 8, eval_env_kwargs={**LIVE, "split": "test"}
    )
    result = train(settings)
    assert [e["timesteps"] for e in result.evaluations] == [8]
    policy = LearnedPolicy(result.model_path)
    assert policy.algo == "ppo_mask"
    specs = {"random": "random", "learned": f"learned:{result.model_path}"}
    results = evaluate_policies({**LIVE, "split": "test"}, specs, episodes=2, seed=0, progress=False)
    learned = results["policies"]["learned"]
    assert learned["episodes"] == 2 and 0.0 <= learned["mean_reward"] <= 1.0
    # same episodes for both policies (episode i is reset with seed i)
    assert [r["object"] for r in results["episodes"]["random"]] == [r["object"] for r in results["episodes"]["learned"]]
    card = policy_card(json.loads(Path(result.card_path).read_text()), None, results)
    assert "| learned |" in card and "| random |" in card and "episodes, seed 0, split `test`" in card


def test_replay_route_evaluates_live_on_the_test_split(tmp_path):
    data = collect_replay({**LIVE, "split": "train"}, episodes=3, seed=0, show_progress=False)
    path = str(data.save(tmp_path / "replay.npz"))
    settings = _settings(tmp_path, REPLAY_ENV_ID, {"path": path}, 16)
    result = train(settings)
    card = json.loads(Path(result.card_path).read_text())
    # the evaluation env is the live env on the replay's settings, test split
    assert card["eval_env_kwargs"]["split"] == "test"
    assert tuple(card["eval_env_kwargs"]["image_size"]) == LIVE["image_size"]
    assert card["eval_env_kwargs"]["classifier"] == "untrained"
    assert len(result.evaluations) == 2
    text = policy_card(card, data.card)
    assert "3 episodes of the TRAINING split" in text and "| 16 |" in text
    first_obs = {key: value[0] for key, value in data.observations.items()}
    assert LearnedPolicy(result.model_path).act(first_obs) in range(6)


def test_learned_policy_refuses_an_env_with_other_spaces(tmp_path):
    data = collect_replay({**LIVE, "split": "train"}, episodes=1, seed=0, show_progress=False)
    path = str(data.save(tmp_path / "replay.npz"))
    result = train(_settings(tmp_path, REPLAY_ENV_ID, {"path": path}, 8, eval_freq=0))
    with pytest.raises(ValueError, match="acts in|observes"):
        evaluate_policies({**LIVE, "num_views": 8}, [f"learned:{result.model_path}"], episodes=1, progress=False)
    assert np.isfinite(result.wall_time_s)
