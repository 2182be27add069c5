"""LearnedPolicy (policies/learned.py): loading SB3 models, masking, make_policy, optional extra."""

from __future__ import annotations

import pathlib
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from _replay_helpers import make_synthetic_replay

from vpenv.envs.replay import ReplayViewpointEnv
from vpenv.policies import make_policy
from vpenv.policies.learned import INSTALL_HINT, LearnedPolicy, detect_algorithm


@pytest.fixture(scope="module")
def env() -> ReplayViewpointEnv:
    return ReplayViewpointEnv(data=make_synthetic_replay(32, 8, np.random.default_rng(0)), masked_reward=0.0)


@pytest.fixture(scope="module")
def models(env, tmp_path_factory) -> dict[str, str]:
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import A2C, DQN, PPO

    from vpenv.policies.features import MaskableViewScoringPolicy, ViewScoringDQNPolicy, ViewScoringPolicy

    root = tmp_path_factory.mktemp("models")
    built = {
        "ppo_mask": MaskablePPO(MaskableViewScoringPolicy, env, n_steps=32, batch_size=32, n_epochs=1, seed=0),
        "ppo": PPO(ViewScoringPolicy, env, n_steps=32, batch_size=32, n_epochs=1, seed=0),
        "a2c": A2C("MultiInputPolicy", env, n_steps=8, seed=0),
        "dqn": DQN(ViewScoringDQNPolicy, env, learning_starts=16, batch_size=16, seed=0),
    }
    paths = {}
    for name, model in built.items():
        model.learn(64)
        paths[name] = str(root / f"{name}.zip")
        model.save(paths[name])
    return paths


@pytest.mark.parametrize("algo", ["ppo_mask", "ppo", "a2c", "dqn"])
def test_algorithm_is_detected_and_the_policy_acts(models, env, algo):
    assert detect_algorithm(models[algo]) == algo
    policy = LearnedPolicy(models[algo])
    assert policy.algo == algo
    policy.reset(seed=0)
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        action = policy.act(obs)
        assert isinstance(action, int) and env.action_masks()[action]
        assert policy.action_preferences(obs).shape == (8,)


def test_deterministic_policy_takes_the_best_feasible_view(models, env):
    policy = LearnedPolicy(models["ppo_mask"])
    obs, _ = env.reset(seed=1)
    prefs = policy.action_preferences(obs)
    assert policy.act(obs) == int(np.argmax(prefs))
    only = int(np.argsort(prefs)[0])  # the least preferred view, made the only feasible one
    obs["action_mask"] = np.zeros(8, dtype=np.float32)
    obs["action_mask"][only] = 1.0
    assert policy.act(obs) == only


def test_stochastic_policy_is_seeded_by_reset(models, env):
    policy = LearnedPolicy(models["ppo"], deterministic=False)
    obs, _ = env.reset(seed=2)
    feasible = np.flatnonzero(obs["action_mask"] > 0.5)

    def draws(seed: int) -> list[int]:
        policy.reset(seed=seed)
        return [policy.act(obs) for _ in range(40)]

    assert draws(5) == draws(5)
    assert len(set(draws(5))) > 1 and set(draws(6)) <= set(feasible.tolist())


def test_make_policy_learned_spec(models, env):
    policy = make_policy(f"learned:{models['ppo_mask']}", env)
    assert isinstance(policy, LearnedPolicy)
    obs, _ = env.reset(seed=0)
    assert env.action_masks()[policy.act(obs)]
    with pytest.raises(ValueError, match="learned:PATH"):
        make_policy("learned", env)


def test_space_mismatch_and_missing_file_are_clear_errors(models, tmp_path):
    other = ReplayViewpointEnv(data=make_synthetic_replay(4, 6, np.random.default_rng(0)))
    with pytest.raises(ValueError, match="acts in"):
        LearnedPolicy.from_env(other, models["ppo"])
    with pytest.raises(FileNotFoundError):
        LearnedPolicy(tmp_path / "none.zip")


def test_without_stable_baselines3_the_package_works_and_learned_says_what_to_install(models):
    script = textwrap.dedent(
        f"""
        import sys
        sys.modules["stable_baselines3"] = None   # simulate a machine without the train extra
        sys.modules["sb3_contrib"] = None
        import vpenv, vpenv.policies
        from vpenv.policies import make_policy
        sys.path.insert(0, {str(pathlib.Path(__file__).resolve().parent)!r})  # the tests' helpers
        from _replay_helpers import make_synthetic_replay
        from vpenv.envs.replay import ReplayViewpointEnv
        import numpy as np
        env = ReplayViewpointEnv(data=make_synthetic_replay(4, 8, np.random.default_rng(0)))
        obs, _ = env.reset(seed=0)
        for name in ("random", "head-on"):
            p = make_policy(name, env); p.reset(0); p.act(obs)
        from vpenv.cli import build_parser
        assert "train-policy" in build_parser().format_help()  # the CLI still builds
        assert "stable_baselines3" not in [m for m in sys.modules if sys.modules[m] is not None]
        try:
            make_policy("learned:{models["ppo"]}", env)
        except ImportError as exc:
            print("ERROR:", exc)
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert INSTALL_HINT in result.stdout and 'pip install "vpenv[train]"' in result.stdout


def test_shipped_policy_loads_and_fits_the_default_env():
    from importlib import resources
    from pathlib import Path

    from gymnasium import spaces

    from vpenv.envs.observation import make_observation_space
    from vpenv.envs.replay_data import ReplayData

    assets = Path(str(resources.files("vpenv") / "assets"))
    policy = LearnedPolicy(assets / "policy_all_families.zip")
    policy.check_spaces(make_observation_space(32), spaces.Discrete(32))  # the env's default spaces
    # its training data: the two shipped replays (merged by `vpenv replay merge`, see the card)
    for name, object_set in (("replay_boxes_cylinders", "boxes,cylinders"), ("replay_pybullet", "pybullet")):
        replay = ReplayData.load(assets / f"{name}.npz")
        assert replay.card["split"] == "train" and replay.card["env_kwargs"]["object_set"] == object_set
        rewards = []
        for episode in range(replay.num_episodes):
            obs = {key: value[episode] for key, value in replay.observations.items()}
            rewards.append(replay.outcomes["reward"][episode, policy.act(obs)])
        # on its own (training) replays the policy is far above a random view
        assert np.mean(rewards) > replay.summary()["mean_reward_random_view"] + 0.1, name
    card = (assets / "policy_all_families.md").read_text()
    assert "fraction of oracle" in card and "'use_category': False" in card
