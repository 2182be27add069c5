"""The RLlib learner (vpenv.training.rllib) and the ``rllib:PATH`` policy (docs/DESIGN.md section 8d).

The seeding rule, the env creator and the clear ImportError run everywhere; training, saving,
loading and evaluating need ``ray[rllib]`` and are skipped without it.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from vpenv.cli import main
from vpenv.training.rllib import INSTALL_HINT, SEED_KEY, env_seed, make_rllib_env, require_rllib

REPLAY = "ViewpointGraspReplay-v0"
#: The shipped replay has 32 views: the live env of the evaluation must have as many.
EVALUATE_ARGS = ["--num-views", "32", "--image-size", "160x120", "--num-samples", "50", "--classifier", "untrained"]
#: One tiny PPO iteration (seconds on a laptop core).
TINY = ["--iterations", "1", "--train-batch-size", "64", "--minibatch-size", "32", "--num-epochs", "1"]


class FakeEnvContext(dict):
    """What RLlib hands an env creator: the env config as a dict plus the copy's indices."""

    def __init__(self, config: dict, worker_index: int, vector_index: int = 0) -> None:
        super().__init__(config)
        self.worker_index = worker_index
        self.vector_index = vector_index


def test_env_seed_is_deterministic_and_distinct():
    grid = {(w, v): env_seed(0, w, v) for w in range(32) for v in range(8)}
    assert grid == {(w, v): env_seed(0, w, v) for w in range(32) for v in range(8)}
    assert len(set(grid.values())) == len(grid)
    assert env_seed(0, 1, 0) != env_seed(0, 0, 1)  # base + worker + vector would collide here
    assert env_seed(1, 0, 0) != env_seed(0, 0, 0)
    assert all(isinstance(s, int) and 0 <= s < 2**32 for s in grid.values())
    with pytest.raises(ValueError, match=">= 0"):
        env_seed(0, -1, 0)


def test_env_creator_flattens_and_seeds_the_first_reset():
    env = make_rllib_env(REPLAY, FakeEnvContext({SEED_KEY: 7}, worker_index=2))
    ref = gym.make(REPLAY)
    try:
        assert isinstance(env.observation_space, spaces.Box) and env.observation_space.shape == (204,)
        obs, info = env.reset(seed=123)  # RLlib's own first-reset seed is replaced by env_seed
        ref_obs, ref_info = ref.reset(seed=env_seed(7, 2, 0))
        assert info["episode_index"] == ref_info["episode_index"]
        np.testing.assert_array_equal(obs, spaces.flatten(ref.observation_space, ref_obs))
        stream = [env.reset()[1]["episode_index"] for _ in range(5)]  # later resets continue the stream
        assert stream == [ref.reset()[1]["episode_index"] for _ in range(5)]
        other = make_rllib_env(REPLAY, FakeEnvContext({SEED_KEY: 7}, worker_index=3))
        assert [other.reset()[1]["episode_index"] for _ in range(6)] != [ref_info["episode_index"], *stream]
        other.close()
    finally:
        env.close()
        ref.close()


def test_without_rllib_the_errors_name_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray.rllib", None)  # as if ray[rllib] were not installed
    assert INSTALL_HINT == 'pip install "vpenv[rllib]"'
    with pytest.raises(ImportError, match=r"vpenv\[rllib\]"):
        require_rllib()
    from vpenv.policies import make_policy

    env = gym.make(REPLAY)
    with pytest.raises(ImportError, match=r"vpenv\[rllib\]"):
        make_policy(f"rllib:{tmp_path}", env)
    env.close()
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(["train-policy", "--learner", "rllib", *TINY, "--out", str(tmp_path / "ckpt")])
    assert rc == 2 and "vpenv[rllib]" in err.getvalue()


def test_learner_options_do_not_mix(tmp_path, capsys):
    assert main(["train-policy", "--iterations", "1"]) == 2  # the default learner is SB3
    assert "options only for --learner rllib: --iterations" in capsys.readouterr().err
    assert main(["train-policy", "--learner", "rllib", "-n", "64", "--out", str(tmp_path)]) == 2
    assert "SB3 options with --learner rllib: --n-timesteps" in capsys.readouterr().err


# ------------------------------------------------------------------------------ with RLlib


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """One tiny PPO iteration on the shipped replay, through the CLI; (path, printed output)."""
    pytest.importorskip("ray.rllib")
    path = tmp_path_factory.mktemp("rllib") / "ckpt"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(["train-policy", "--learner", "rllib", "--env", REPLAY, *TINY, "--seed", "0", "--out", str(path)])
    assert rc == 0
    return path, out.getvalue()


def test_training_writes_a_checkpoint_and_its_sidecar(checkpoint):
    path, printed = checkpoint
    assert "iteration    1: mean episode return" in printed and f"checkpoint: {path}" in printed
    from vpenv.policies.rllib_policy import SIDECAR_FILE, module_path

    sidecar = json.loads((path / SIDECAR_FILE).read_text())
    assert module_path(path).is_dir() and sidecar["module"] == "learner_group/learner/rl_module/default_policy"
    assert sidecar["env_id"] == REPLAY and sidecar["num_actions"] == 32 and sidecar["observation_size"] == 204
    assert sidecar["observation_keys"] == sorted(sidecar["observation_keys"])  # FlattenObservation's order
    assert sidecar["iterations"] == 1 and len(sidecar["episode_return_mean"]) == 1
    assert 0.0 <= sidecar["episode_return_mean"][0] <= 1.0  # rewards are top-n accuracies
    assert sidecar["results"][0]["env_steps_lifetime"] == 64
    assert sidecar["command"].startswith("vpenv train-policy --learner rllib")


def test_rllib_policy_acts_on_the_replay(checkpoint):
    from vpenv.policies import make_policy

    env = gym.make(REPLAY)
    policy = make_policy(f"rllib:{checkpoint[0]}", env)
    for episode in range(5):
        obs, _ = env.reset(seed=episode)
        policy.reset(seed=episode)
        action = policy.act(obs)
        assert isinstance(action, int) and env.action_space.contains(action)
        assert obs["action_mask"][action] > 0.5 and policy.act(obs) == action
        masked = {**obs, "action_mask": obs["action_mask"].copy()}
        masked["action_mask"][action] = 0.0  # an infeasible view is never chosen
        other = policy.act(masked)
        assert other != action and masked["action_mask"][other] > 0.5
        env.step(action)
    env.close()


def _evaluate(spec: str, out) -> dict:
    args = ["evaluate", "--policies", f"{spec},head-on", "--episodes", "2", "--seed", "5", "--out", str(out)]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([*args, *EVALUATE_ARGS, "--no-progress"]) == 0
    results = json.loads((out / "results.json").read_text())
    for records in results["episodes"].values():
        for record in records:
            record.pop("act_ms")
            record.pop("step_ms")
    return results["episodes"]


def test_vpenv_evaluate_runs_the_rllib_policy(checkpoint, tmp_path):
    spec = f"rllib:{checkpoint[0]}"
    name = f"rllib:{Path(checkpoint[0]).name}"  # results name a checkpoint by its folder, as learned:PATH by its file
    first = _evaluate(spec, tmp_path / "a")
    assert set(first) == {name, "head-on"} and len(first[name]) == 2
    assert all(0.0 <= r["reward"] <= 1.0 for r in first[name])
    assert _evaluate(spec, tmp_path / "b") == first  # same seed, same episodes and choices


def test_bad_checkpoints_are_clear_errors(checkpoint, tmp_path):
    from _replay_helpers import make_synthetic_replay

    from vpenv.envs.replay import ReplayViewpointEnv
    from vpenv.policies import make_policy
    from vpenv.policies.rllib_policy import SIDECAR_FILE, RLlibPolicy

    env = gym.make(REPLAY)
    with pytest.raises(FileNotFoundError):
        make_policy(f"rllib:{tmp_path / 'nowhere'}", env)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "model.zip").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk is not an RLlib algorithm checkpoint"):
        make_policy(f"rllib:{junk}", env)
    broken = tmp_path / "broken"
    shutil.copytree(checkpoint[0], broken)
    (broken / SIDECAR_FILE).unlink()
    with pytest.raises(ValueError, match=f"{broken}: no {SIDECAR_FILE}"):
        RLlibPolicy(broken)
    shutil.copy(checkpoint[0] / SIDECAR_FILE, broken / SIDECAR_FILE)
    state = next((broken / "learner_group/learner/rl_module/default_policy").glob("module_state*"))
    state.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="cannot load the RLModule"):
        RLlibPolicy(broken)
    ten_views = ReplayViewpointEnv(data=make_synthetic_replay(4, 10, np.random.default_rng(0)))
    with pytest.raises(ValueError, match="one of 32 views"):
        make_policy(f"rllib:{checkpoint[0]}", ten_views)
    env.close()


@pytest.mark.slow
def test_one_remote_env_runner(tmp_path):
    """The same tiny run sampled by one Ray actor (worker_index 1): about 25 s here."""
    pytest.importorskip("ray.rllib")
    from vpenv.training.rllib import RLlibSettings, train_rllib

    settings = RLlibSettings(
        iterations=1, train_batch_size=64, minibatch_size=32, num_epochs=1, num_env_runners=1, out=str(tmp_path / "c")
    )
    result = train_rllib(settings)
    assert len(result.returns) == 1 and result.returns[0] is not None
    assert json.loads(Path(result.sidecar).read_text())["settings"]["num_env_runners"] == 1
