"""train/train_sb3.py: configs, training runs, outputs, throughput."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from _replay_helpers import make_synthetic_replay

from vpenv.training import sb3 as train_sb3
from vpenv.training.sb3 import (
    REPLAY_ENV_ID,
    TrainSettings,
    load_config,
    parse_policy_kwargs,
    settings_from_config,
    train,
)

CONFIGS = sorted((Path(train_sb3.__file__).parent / "configs").glob("*.yml"))


@pytest.fixture()
def replay_path(tmp_path) -> str:
    data = make_synthetic_replay(64, 8, np.random.default_rng(0))
    return str(data.save(tmp_path / "replay.npz"))


def test_shipped_configs_are_zoo_style_and_parse():
    assert {p.stem for p in CONFIGS} >= {"ppo_boxes_cylinders", "dqn_boxes_cylinders"}
    for path in CONFIGS:
        config = load_config(path)
        sections = [k for k in config if k != "vpenv"]
        assert "ViewpointGrasp-v0" in sections and REPLAY_ENV_ID in sections
        for env_id in sections:
            section = config[env_id]
            # what rl_zoo3 needs: a policy, n_timesteps, env_kwargs; policy_kwargs as a dict(...) string
            assert {"policy", "n_timesteps", "env_kwargs"} <= set(section)
            assert isinstance(parse_policy_kwargs(section.get("policy_kwargs")), dict)
            settings = settings_from_config(config, env_id=env_id)
            assert settings.env_id == env_id and settings.n_timesteps > 0
            assert settings.policy.startswith("vpenv.policies.features.")
        assert config["ViewpointGrasp-v0"]["env_kwargs"]["split"] == "train"
        assert config["vpenv"]["eval_env_kwargs"]["split"] == "test"


def test_config_name_resolution_and_errors(tmp_path):
    assert load_config("ppo_boxes_cylinders") == load_config(train_sb3.CONFIG_DIR / "ppo_boxes_cylinders.yml")
    with pytest.raises(FileNotFoundError, match="shipped configs"):
        load_config("no_such_config")
    config = load_config("ppo_boxes_cylinders")
    with pytest.raises(ValueError, match="several env sections"):
        settings_from_config({k: v for k, v in config.items() if k != "vpenv"})
    bad = dict(config)
    bad["ViewpointGrasp-v0"] = {**config["ViewpointGrasp-v0"], "normalize": True}
    with pytest.raises(ValueError, match="normalize"):
        settings_from_config(bad, env_id="ViewpointGrasp-v0")
    with pytest.raises(ValueError, match="unknown keys"):
        settings_from_config({**config, "vpenv": {"no_such_option": 1}}, env_id="ViewpointGrasp-v0")
    with pytest.raises(ValueError, match="unknown algo"):
        TrainSettings(algo="sac")


def test_policy_follows_the_algorithm():
    config = load_config("ppo_boxes_cylinders")
    assert (
        settings_from_config(config, env_id=REPLAY_ENV_ID).policy == "vpenv.policies.features.MaskableViewScoringPolicy"
    )
    assert (
        settings_from_config(config, env_id=REPLAY_ENV_ID, algo="ppo").policy
        == "vpenv.policies.features.ViewScoringPolicy"
    )


def test_policy_kwargs_strings_are_parsed_safely():
    assert parse_policy_kwargs("dict(net_arch=dict(pi=[], vf=[64, 64]), ortho_init=False)") == {
        "net_arch": {"pi": [], "vf": [64, 64]},
        "ortho_init": False,
    }
    with pytest.raises(ValueError, match="unsupported"):
        parse_policy_kwargs("dict(activation_fn=__import__('os').system)")


def _tiny_settings(replay_path: str, tmp_path, algo: str = "ppo_mask", **extra) -> TrainSettings:
    config = load_config("ppo_boxes_cylinders" if algo != "dqn" else "dqn_boxes_cylinders")
    hyper = (
        {"n_steps": 32, "batch_size": 32, "n_epochs": 2}
        if algo != "dqn"
        else {"learning_starts": 32, "batch_size": 16, "train_freq": 1}
    )
    config[REPLAY_ENV_ID].update(hyper)
    settings = settings_from_config(
        config,
        env_id=REPLAY_ENV_ID,
        algo=algo,
        env_kwargs={"path": replay_path, **({"masked_reward": 0.0} if algo == "dqn" else {})},
        n_timesteps=256,
        n_envs=2,
        vec_env="dummy",
        eval_env_id=REPLAY_ENV_ID,
        eval_env_kwargs={"path": replay_path, **({"masked_reward": 0.0} if algo == "dqn" else {})},
        eval_freq=128,
        n_eval_episodes=4,
        checkpoint_freq=128,
        log_dir=str(tmp_path / "runs"),
        run_name=f"tiny_{algo}",
        save_path=str(tmp_path / f"{algo}.zip"),
        progress_bar=False,
        verbose=0,
        command="pytest",
    )
    for key, value in extra.items():
        setattr(settings, key, value)
    return settings


@pytest.mark.parametrize("algo", ["ppo_mask", "dqn"])
def test_tiny_training_run_writes_model_card_checkpoints_and_curve(replay_path, tmp_path, algo):
    result = train(_tiny_settings(replay_path, tmp_path, algo))
    run_dir = Path(result.run_dir)
    assert Path(result.model_path).is_file() and (tmp_path / f"{algo}.zip").is_file()
    assert result.best_model_path is not None and Path(result.best_model_path).is_file()
    assert list((run_dir / "checkpoints").glob("model_*_steps.zip"))
    assert list((run_dir / "tb").rglob("events.out.tfevents.*"))
    card = json.loads(Path(result.card_path).read_text())
    assert card["timesteps"] >= 256 and card["wall_time_s"] > 0
    assert [e["timesteps"] for e in card["evaluations"]] == [128, 256]
    assert all(0.0 <= e["mean_reward"] <= 1.0 and 0.0 <= e["success_rate"] <= 1.0 for e in card["evaluations"])
    assert card["settings"]["seed"] == 0 and card["command"] == "pytest"


def test_training_on_a_learnable_replay_beats_random_views(replay_path, tmp_path):
    from vpenv.envs.replay import ReplayViewpointEnv
    from vpenv.envs.replay_data import ReplayData
    from vpenv.policies.learned import LearnedPolicy

    settings = _tiny_settings(replay_path, tmp_path, n_timesteps=3000, eval_freq=0, checkpoint_freq=0)
    settings.hyperparams.update(n_steps=128, batch_size=64, n_epochs=4, learning_rate=1e-3)
    result = train(settings)
    data = ReplayData.load(replay_path)
    env = ReplayViewpointEnv(data=data)
    policy = LearnedPolicy(result.model_path)
    rewards = []
    for episode in range(data.num_episodes):
        obs, _ = env.reset(options={"episode": episode})
        rewards.append(env.step(policy.act(obs))[1])
    summary = data.summary()
    # reward = max(0, -d_x): a learned scorer should get most of the way to the oracle
    assert np.mean(rewards) > summary["mean_reward_random_view"] + 0.5 * (
        summary["mean_reward_oracle"] - summary["mean_reward_random_view"]
    )


def test_same_seed_same_model(replay_path, tmp_path):
    import torch as th

    a = train(_tiny_settings(replay_path, tmp_path / "a", eval_freq=0, checkpoint_freq=0))
    b = train(_tiny_settings(replay_path, tmp_path / "b", eval_freq=0, checkpoint_freq=0))
    from sb3_contrib import MaskablePPO

    pa, pb = MaskablePPO.load(a.model_path).policy.state_dict(), MaskablePPO.load(b.model_path).policy.state_dict()
    assert all(th.equal(pa[k], pb[k]) for k in pa)


def test_throughput_with_subprocess_workers(replay_path):
    rows = [train_sb3.measure_throughput(REPLAY_ENV_ID, {"path": replay_path}, 1, steps=64, vec_env="dummy")]
    rows += [
        train_sb3.measure_throughput(REPLAY_ENV_ID, {"path": replay_path}, n, steps=64, vec_env="subproc")
        for n in (1, 2)
    ]
    assert [(r["n_envs"], r["vec_env"]) for r in rows] == [(1, "dummy"), (1, "subproc"), (2, "subproc")]
    assert all(r["steps_per_s"] > 0 and r["steps"] == 64 for r in rows)
    assert rows[0]["steps_per_s"] > 200  # in-process replay steps are array look-ups


def test_command_line_entry_point(replay_path, tmp_path, capsys):
    config = load_config("ppo_boxes_cylinders")
    config[REPLAY_ENV_ID].update(n_steps=32, batch_size=32, n_epochs=1)
    config["vpenv"].update(eval_env_id=REPLAY_ENV_ID, eval_env_kwargs={"path": replay_path})
    path = tmp_path / "cfg.yml"
    path.write_text(yaml.safe_dump(config))
    from vpenv.cli import main

    code = main(
        [
            "train-policy",
            "--config",
            str(path),
            "--replay",
            replay_path,
            "-n",
            "64",
            "--n-envs",
            "1",
            "--eval-freq",
            "32",
            "--eval-episodes",
            "2",
            "--log-dir",
            str(tmp_path / "runs"),
            "--run-name",
            "cli",
            "--no-progress",
            "--verbose",
            "0",
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "trained ppo_mask on ViewpointGraspReplay-v0" in out
    card = json.loads((tmp_path / "runs" / "cli" / "train_card.json").read_text())
    assert card["command"].startswith("vpenv ") and "--replay" in card["command"]
    assert card["settings"]["env_kwargs"]["path"] == replay_path


@pytest.mark.parametrize("config_name", ["ppo_boxes_cylinders", "dqn_boxes_cylinders"])
def test_config_sections_build_the_zoo_algorithm(config_name, replay_path):
    """What ``python -m rl_zoo3.train --algo ppo|dqn --conf-file ...`` does with a section."""
    import gymnasium as gym
    from stable_baselines3 import DQN, PPO

    config = load_config(config_name)
    section = dict(config[REPLAY_ENV_ID])
    policy = train_sb3.import_object(section.pop("policy"))  # zoo: get_class_by_name for dotted names
    policy_kwargs = parse_policy_kwargs(section.pop("policy_kwargs"))
    env_kwargs = {**section.pop("env_kwargs"), "path": replay_path}
    for key in ("n_timesteps", "n_envs"):
        section.pop(key)
    algo = DQN if config_name.startswith("dqn") else PPO
    model = algo(policy, gym.make(REPLAY_ENV_ID, **env_kwargs), policy_kwargs=policy_kwargs, **section)
    assert model.policy.__class__ is policy


def test_rl_zoo3_finds_the_policy_classes():
    zoo = pytest.importorskip("rl_zoo3.utils")  # only where rl_zoo3 is installed (pip install "vpenv[zoo]")
    for path in CONFIGS:
        for env_id, section in load_config(path).items():
            if env_id != "vpenv":
                assert zoo.get_class_by_name(section["policy"]) is train_sb3.import_object(section["policy"])
