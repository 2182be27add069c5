"""Train a viewpoint policy with Stable-Baselines3 (``vpenv train-policy``; needs the ``train`` extra).

Configs are rl-baselines3-zoo style YAML (``vpenv/training/configs/*.yml``): one section per env id with
``policy``, ``n_timesteps``, ``n_envs``, ``env_kwargs``, ``policy_kwargs`` and the algorithm's
hyperparameters, so the same file also drives ``python -m rl_zoo3.train --algo ppo --env ENV_ID
--gym-packages vpenv --conf-file FILE``. An optional top-level ``vpenv:`` section (which the zoo
never reads) holds what only this script uses: the algorithm, action masking, the held-out
evaluation env, evaluation and checkpoint frequencies.

Two routes:

* live: train on ``ViewpointGrasp-v0`` (every step renders and runs the detector);
* replay (docs/DESIGN.md section 8b): train on ``ViewpointGraspReplay-v0`` built from training objects by
  ``vpenv replay build``, thousands of steps per second, while ``EvalCallback`` evaluates on
  live episodes of the *test* split (the same fixed episodes at every evaluation).

The evaluation episodes during training (``eval_seed``, default 1000 in the shipped configs) are
kept apart from the seeds ``vpenv evaluate`` reports (0..199), and ``--save`` ships the *final*
model by default, so the reported table is not the one the run was selected on.

Outputs in ``--log-dir/RUN``: ``model.zip`` (final), ``best_model.zip`` (best live evaluation),
``checkpoints/``, ``evaluations.npz``, TensorBoard logs in ``tb/`` and ``train_card.json``
(command, seed, timesteps, wall time, the evaluation curve).
"""

from __future__ import annotations

import argparse
import ast
import functools
import json
import os
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from vpenv.options import option_values

#: rl-zoo keys handled here (not passed to the algorithm's constructor).
ZOO_KEYS = ("policy", "n_timesteps", "n_envs", "env_kwargs", "policy_kwargs")
#: rl-zoo keys this script does not support (a clear error instead of silent misuse).
UNSUPPORTED_ZOO_KEYS = ("normalize", "frame_stack", "env_wrapper", "vec_env_wrapper", "callback", "monitor_kwargs")
#: Our view-scoring policies, per algorithm (a config names one; the algorithm picks the variant).
VIEW_SCORING_POLICIES = {
    "ppo": "vpenv.policies.features.ViewScoringPolicy",
    "a2c": "vpenv.policies.features.ViewScoringPolicy",
    "ppo_mask": "vpenv.policies.features.MaskableViewScoringPolicy",
    "dqn": "vpenv.policies.features.ViewScoringDQNPolicy",
}
LIVE_ENV_ID = "ViewpointGrasp-v0"
REPLAY_ENV_ID = "ViewpointGraspReplay-v0"
CONFIG_DIR = Path(__file__).resolve().parent / "configs"


# --------------------------------------------------------------------------------------------
# Configuration


@dataclass
class TrainSettings:
    """Everything one training run needs (built from a config file plus overrides)."""

    env_id: str = LIVE_ENV_ID
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    algo: str = "ppo_mask"
    policy: str = "vpenv.policies.features.MaskableViewScoringPolicy"
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparams: dict[str, Any] = field(default_factory=dict)
    n_timesteps: int = 10_000
    n_envs: int = 1
    vec_env: str = "subproc"
    seed: int = 0
    eval_env_id: str | None = LIVE_ENV_ID
    eval_env_kwargs: dict[str, Any] | None = None
    eval_freq: int = 2_000
    n_eval_episodes: int = 20
    eval_seed: int = 0
    checkpoint_freq: int = 10_000
    log_dir: str = "runs/sb3"
    run_name: str | None = None
    save_path: str | None = None
    save_which: str = "final"
    progress_bar: bool = True
    tensorboard: bool = True
    device: str = "cpu"
    torch_threads: int = 1
    verbose: int = 1
    command: str = ""

    def __post_init__(self) -> None:
        if self.algo not in VIEW_SCORING_POLICIES:
            raise ValueError(f"unknown algo {self.algo!r}; choose one of {sorted(VIEW_SCORING_POLICIES)}")
        if self.save_which not in ("final", "best"):
            raise ValueError(f"save_which must be 'final' or 'best', got {self.save_which!r}")
        if self.vec_env not in ("subproc", "dummy"):
            raise ValueError(f"vec_env must be 'subproc' or 'dummy', got {self.vec_env!r}")
        for name in ("n_timesteps", "n_envs", "n_eval_episodes", "torch_threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.eval_freq < 0 or self.checkpoint_freq < 0:
            raise ValueError("eval_freq and checkpoint_freq must be >= 0 (0 disables)")


def resolve_config_path(config: str | os.PathLike) -> Path:
    """A config path, or the name of a shipped config (``ppo_boxes_cylinders``)."""
    path = Path(config)
    if path.is_file():
        return path
    for candidate in (CONFIG_DIR / path.name, CONFIG_DIR / f"{path.name}.yml"):
        if candidate.is_file():
            return candidate
    shipped = sorted(p.stem for p in CONFIG_DIR.glob("*.yml"))
    raise FileNotFoundError(f"no config {config!r}; shipped configs: {', '.join(shipped)}")


def load_config(config: str | os.PathLike) -> dict[str, Any]:
    """Read a zoo-style YAML config."""
    import yaml

    path = resolve_config_path(config)
    with path.open() as handle:
        data = yaml.safe_load(handle)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a config is a mapping of env ids to hyperparameters")
    return data


def _literal(node: ast.AST) -> Any:
    """Evaluate a literal or a ``dict(k=v, ...)`` call (zoo writes policy_kwargs as such strings)."""
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args:
        return {kw.arg: _literal(kw.value) for kw in node.keywords}
    if isinstance(node, ast.Dict):
        # a ``**`` entry has no key (None): not a literal
        return {_literal(k): _literal(v) for k, v in zip(node.keys, node.values)}  # type: ignore[arg-type]
    if isinstance(node, (ast.List, ast.Tuple)):
        values = [_literal(v) for v in node.elts]
        return values if isinstance(node, ast.List) else tuple(values)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return -_literal(node.operand)
    if isinstance(node, ast.Constant):
        return node.value
    raise ValueError(f"unsupported expression in policy_kwargs: {ast.unparse(node)} (use literals and dict(...))")


def parse_policy_kwargs(value: str | dict[str, Any] | None) -> dict[str, Any]:
    """``policy_kwargs`` from a dict or a zoo-style string such as ``"dict(net_arch=dict(pi=[], vf=[64]))"``."""
    if value is None:
        return {}
    if isinstance(value, dict):
        return dict(value)
    if not isinstance(value, str):
        raise TypeError(f"policy_kwargs must be a dict or a string, got {type(value).__name__}")
    result = _literal(ast.parse(value, mode="eval").body)
    if not isinstance(result, dict):
        raise ValueError(f"policy_kwargs must evaluate to a dict, got {value!r}")
    return result


def _schedule(value: Any) -> Any:
    """Zoo-style ``lin_<x>`` strings become linear schedules from x to 0."""
    if isinstance(value, str):
        kind, _, start = value.partition("_")
        if kind != "lin":
            raise ValueError(f"unsupported schedule {value!r} (use a number or 'lin_<start>')")
        from stable_baselines3.common.utils import LinearSchedule

        return LinearSchedule(float(start), 0.0, 1.0)
    return value


def settings_from_config(config: dict[str, Any], env_id: str | None = None, **overrides: Any) -> TrainSettings:
    """Build :class:`TrainSettings` from a loaded config; ``overrides`` that are not None win.

    ``env_id`` picks the section (default: the ``vpenv.env_id`` entry, else the only env section).
    """
    extras = dict(config.get("vpenv") or {})
    sections = [k for k in config if k != "vpenv"]
    env_id = env_id or extras.pop("env_id", None) or (sections[0] if len(sections) == 1 else None)
    extras.pop("env_id", None)
    if env_id is None:
        raise ValueError(f"the config has several env sections {sections}: pass env_id (--env)")
    if env_id not in config:
        raise ValueError(f"the config has no section for {env_id!r}; it has {sections}")
    section = dict(config[env_id])
    bad = [key for key in UNSUPPORTED_ZOO_KEYS if key in section]
    if bad:
        raise ValueError(
            f"config keys {bad} are not supported by train_sb3 (VecNormalize/frame stacking make no sense here)"
        )
    if "n_timesteps" not in section or "policy" not in section:
        raise ValueError(f"section {env_id!r} needs 'policy' and 'n_timesteps'")
    hyperparams = {k: v for k, v in section.items() if k not in ZOO_KEYS}
    known = set(TrainSettings.__dataclass_fields__)
    unknown = sorted(set(extras) - known)
    if unknown:
        raise ValueError(f"unknown keys in the vpenv: section: {unknown}")
    values: dict[str, Any] = {
        "env_id": env_id,
        "env_kwargs": dict(section.get("env_kwargs") or {}),
        "policy": section["policy"],
        "policy_kwargs": parse_policy_kwargs(section.get("policy_kwargs")),
        "hyperparams": hyperparams,
        "n_timesteps": int(float(section["n_timesteps"])),
        "n_envs": int(section.get("n_envs", 1)),
        **extras,
    }
    env_kwargs_override = overrides.pop("env_kwargs", None)
    values.update({k: v for k, v in overrides.items() if v is not None})
    if env_kwargs_override:
        values["env_kwargs"] = {**values["env_kwargs"], **env_kwargs_override}
    # our view-scoring policies follow the algorithm (MaskablePPO needs the maskable variant)
    if values["policy"] in VIEW_SCORING_POLICIES.values():
        values["policy"] = VIEW_SCORING_POLICIES[values.get("algo", "ppo_mask")]
    return TrainSettings(**values)


# --------------------------------------------------------------------------------------------
# Environments


def make_env(env_id: str, **env_kwargs: Any) -> gym.Env:
    """Create one env (in a worker process too: registers the ids and pins torch to one thread)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    import vpenv  # noqa: F401 - registers ViewpointGrasp-v0 / ViewpointGraspReplay-v0

    return gym.make(env_id, **env_kwargs)


class FixedEpisodes(gym.Wrapper):
    """Reset with seeds ``seed, seed+1, ..., seed+n-1`` and then again from ``seed``.

    The evaluation env of a run, so every evaluation sees the same ``n`` held-out episodes and
    the curve measures the policy, not a new draw of episodes.
    """

    def __init__(self, env: gym.Env, seed: int, n: int) -> None:
        super().__init__(env)
        if n < 1:
            raise ValueError(f"need at least one episode, got {n}")
        self._seeds = [seed + i for i in range(n)]
        self._next = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        episode_seed = self._seeds[self._next % len(self._seeds)]
        self._next += 1
        return self.env.reset(seed=episode_seed, options=options)

    def action_masks(self) -> np.ndarray:
        unwrapped: Any = self.env.unwrapped  # the env's own API
        return unwrapped.action_masks()


def build_vec_env(
    env_id: str,
    env_kwargs: dict[str, Any],
    n_envs: int,
    seed: int,
    vec_env: str = "subproc",
    monitor_dir: str | None = None,
    force_subproc: bool = False,
):
    """``make_vec_env`` over :func:`make_env`: SubprocVecEnv (spawn) when ``vec_env="subproc"``
    and ``n_envs > 1`` (or ``force_subproc``), else DummyVecEnv."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    use_subproc = vec_env == "subproc" and (n_envs > 1 or force_subproc)
    return make_vec_env(
        functools.partial(make_env, env_id),
        n_envs=n_envs,
        seed=seed,
        env_kwargs=env_kwargs,
        monitor_dir=monitor_dir,
        vec_env_cls=SubprocVecEnv if use_subproc else DummyVecEnv,
        vec_env_kwargs={"start_method": "spawn"} if use_subproc else None,
        monitor_kwargs={"info_keywords": ("is_success",)},
    )


def build_eval_env(settings: TrainSettings, monitor_dir: str | None = None):
    """One live env on the held-out split cycling through fixed episodes (or None)."""
    eval_env_id = settings.eval_env_id
    if eval_env_id is None or settings.eval_freq == 0:
        return None
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    kwargs = eval_env_kwargs(settings)

    def factory() -> gym.Env:
        env = FixedEpisodes(make_env(eval_env_id, **kwargs), settings.eval_seed, settings.n_eval_episodes)
        filename = None if monitor_dir is None else os.path.join(monitor_dir, "eval")
        return Monitor(env, filename=filename, info_keywords=("is_success",))

    return DummyVecEnv([factory])


def eval_env_kwargs(settings: TrainSettings) -> dict[str, Any]:
    """Kwargs of the evaluation env.

    The training env's kwargs (for a replay: those of the live env it was recorded from, with the
    replay env's ``observation`` if it sets one) with ``split="test"``, updated by the explicit
    ``eval_env_kwargs``; so the evaluation env has the training env's spaces and detector unless
    told otherwise.
    """
    if settings.env_id == REPLAY_ENV_ID:
        from vpenv.envs.replay_data import ReplayData, replay_env_kwargs

        kwargs = replay_env_kwargs(ReplayData.load(settings.env_kwargs["path"]), split="test")
        if settings.env_kwargs.get("observation") is not None:  # the replay served as another observation
            kwargs["observation"] = settings.env_kwargs["observation"]
    else:
        kwargs = {**settings.env_kwargs, "split": "test"}
    if settings.eval_env_kwargs is not None:
        if settings.eval_env_id == REPLAY_ENV_ID:
            kwargs = dict(settings.eval_env_kwargs)
        else:
            kwargs.update(settings.eval_env_kwargs)
    if settings.eval_env_id == LIVE_ENV_ID and kwargs.get("split", "train") == "train":
        print(
            "warning: evaluating on the training split; pass eval_env_kwargs with split: test for held-out figures",
            file=sys.stderr,
        )
    return kwargs


# --------------------------------------------------------------------------------------------
# Models


def parse_key_values(items: list[str] | tuple[str, ...] | None) -> dict:
    """``["key:value", ...]`` -> dict, each value parsed as a YAML scalar (needs PyYAML).

    Raises:
        ValueError: on an item without ``:`` or with an empty key.
    """
    import yaml

    result: dict = {}
    for item in items or []:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"expected key:value, got {item!r}")
        result[key] = yaml.safe_load(value)
    return result


def import_object(dotted: str) -> Any:
    """``package.module.Name`` -> the object."""
    import importlib

    module_name, _, attr = dotted.rpartition(".")
    if not module_name:
        raise ValueError(f"expected a dotted name module.Class, got {dotted!r}")
    return getattr(importlib.import_module(module_name), attr)


def resolve_policy_kwargs(policy_kwargs: dict[str, Any]) -> dict[str, Any]:
    """``policy_kwargs`` with a dotted ``features_extractor_class`` name imported (a config names
    the extractor, e.g. ``vpenv.training.shape_features.PointNetViewScoringExtractor``)."""
    kwargs = dict(policy_kwargs)
    extractor = kwargs.get("features_extractor_class")
    if isinstance(extractor, str):
        kwargs["features_extractor_class"] = import_object(extractor)
    return kwargs


def build_model(settings: TrainSettings, env, tensorboard_log: str | None = None):
    """The SB3 algorithm for ``settings`` on ``env``."""
    from vpenv.policies.learned import algorithm_class

    algo_cls = algorithm_class(settings.algo)
    policy = settings.policy if "." not in settings.policy else import_object(settings.policy)
    hyper = {k: _schedule(v) if k in ("learning_rate", "clip_range") else v for k, v in settings.hyperparams.items()}
    if isinstance(hyper.get("train_freq"), list):
        hyper["train_freq"] = tuple(hyper["train_freq"])
    return algo_cls(
        policy,
        env,
        policy_kwargs=resolve_policy_kwargs(settings.policy_kwargs) or None,
        seed=settings.seed,
        device=settings.device,
        verbose=settings.verbose,
        tensorboard_log=tensorboard_log,
        **hyper,
    )


@dataclass
class TrainResult:
    """What a run produced."""

    run_dir: str
    model_path: str
    best_model_path: str | None
    wall_time_s: float
    train_steps_per_s: float
    evaluations: list[dict[str, float]]
    card_path: str


def _read_evaluations(path: Path) -> list[dict[str, float]]:
    if not path.is_file():
        return []
    with np.load(path, allow_pickle=False) as data:
        rows = []
        for i, step in enumerate(data["timesteps"]):
            row = {
                "timesteps": int(step),
                "mean_reward": float(np.mean(data["results"][i])),
                "std_reward": float(np.std(data["results"][i])),
            }
            if "successes" in data.files and len(data["successes"]) > i:
                row["success_rate"] = float(np.mean(data["successes"][i]))
            rows.append(row)
    return rows


def train(settings: TrainSettings) -> TrainResult:
    """Run one training job (see the module docstring for the outputs)."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback

    torch.set_num_threads(settings.torch_threads)
    run_name = (
        settings.run_name or f"{settings.algo}_{settings.env_id}_seed{settings.seed}_{time.strftime('%Y%m%d-%H%M%S')}"
    )
    run_dir = Path(settings.log_dir) / run_name
    run_dir.mkdir(parents=True, exist_ok=True)
    env = build_vec_env(
        settings.env_id,
        settings.env_kwargs,
        settings.n_envs,
        settings.seed,
        settings.vec_env,
        monitor_dir=str(run_dir / "monitor"),
    )
    eval_env = build_eval_env(settings, monitor_dir=str(run_dir))
    callbacks: list[BaseCallback] = []
    try:
        model = build_model(settings, env, tensorboard_log=str(run_dir / "tb") if settings.tensorboard else None)
        if eval_env is not None:
            EvalCls: type[EvalCallback] = EvalCallback
            if settings.algo == "ppo_mask":
                from sb3_contrib.common.maskable.callbacks import MaskableEvalCallback

                EvalCls = MaskableEvalCallback
            callbacks.append(
                EvalCls(
                    eval_env,
                    n_eval_episodes=settings.n_eval_episodes,
                    eval_freq=max(settings.eval_freq // settings.n_envs, 1),
                    best_model_save_path=str(run_dir),
                    log_path=str(run_dir),
                    deterministic=True,
                    verbose=settings.verbose,
                )
            )
        if settings.checkpoint_freq > 0:
            callbacks.append(
                CheckpointCallback(
                    max(settings.checkpoint_freq // settings.n_envs, 1),
                    str(run_dir / "checkpoints"),
                    name_prefix="model",
                )
            )
        start = time.perf_counter()
        model.learn(
            total_timesteps=settings.n_timesteps,
            callback=callbacks,
            progress_bar=settings.progress_bar,
            tb_log_name="run",
        )
        wall = time.perf_counter() - start
        model_path = run_dir / "model.zip"
        model.save(model_path)
    finally:
        env.close()
        if eval_env is not None:
            eval_env.close()
    best = run_dir / "best_model.zip"
    evaluations = _read_evaluations(run_dir / "evaluations.npz")
    if settings.save_path:
        import shutil

        Path(settings.save_path).parent.mkdir(parents=True, exist_ok=True)
        chosen = best if settings.save_which == "best" and best.is_file() else model_path
        shutil.copyfile(chosen, settings.save_path)
    card = {
        "command": settings.command,
        "settings": {k: v for k, v in asdict(settings).items() if k != "command"},
        "eval_env_kwargs": eval_env_kwargs(settings) if eval_env is not None else None,
        "wall_time_s": round(wall, 2),
        "train_steps_per_s": round(model.num_timesteps / wall, 1),
        "timesteps": int(model.num_timesteps),
        "evaluations": evaluations,
        "best_mean_reward": max((e["mean_reward"] for e in evaluations), default=None),
        "model": str(model_path),
        "best_model": str(best) if best.is_file() else None,
        "saved_copy": settings.save_path,
        "saved_copy_is": (settings.save_which if best.is_file() else "final") if settings.save_path else None,
    }
    card_path = run_dir / "train_card.json"
    card_path.write_text(json.dumps(card, indent=2, default=str))
    return TrainResult(
        run_dir=str(run_dir),
        model_path=str(model_path),
        best_model_path=str(best) if best.is_file() else None,
        wall_time_s=wall,
        train_steps_per_s=model.num_timesteps / wall,
        evaluations=evaluations,
        card_path=str(card_path),
    )


# --------------------------------------------------------------------------------------------
# Throughput


def measure_throughput(
    env_id: str, env_kwargs: dict[str, Any], n_envs: int, steps: int, seed: int = 0, vec_env: str = "subproc"
) -> dict[str, Any]:
    """Steps per second of a vectorised env with random feasible actions.

    ``vec_env="subproc"`` uses a SubprocVecEnv (spawn) even for one worker; ``"dummy"`` steps
    the envs in this process. ``steps`` is the total over all workers (rounded down to a
    multiple of ``n_envs``); every step of a one-step env includes its automatic reset. Env
    creation and the first reset and step (warm-up) are not timed.
    """
    vec = build_vec_env(env_id, env_kwargs, n_envs, seed, vec_env, force_subproc=True)
    rng = np.random.default_rng(seed)
    try:
        vec.reset()

        def random_actions() -> np.ndarray:
            masks = np.stack(vec.env_method("action_masks"))
            return np.array([rng.choice(np.flatnonzero(m)) if m.any() else 0 for m in masks])

        vec.step(random_actions())
        iterations = max(steps // n_envs, 1)
        start = time.perf_counter()
        for _ in range(iterations):
            vec.step(random_actions())
        seconds = time.perf_counter() - start
    finally:
        vec.close()
    return {
        "n_envs": n_envs,
        "vec_env": vec_env,
        "steps": iterations * n_envs,
        "seconds": round(seconds, 3),
        "steps_per_s": round(iterations * n_envs / seconds, 2),
    }


# --------------------------------------------------------------------------------------------
# Model card


def policy_card(
    train_card: dict[str, Any], replay_card: dict[str, Any] | None = None, evaluation: dict[str, Any] | None = None
) -> str:
    """A markdown card for a shipped policy from the measured training / replay / evaluation records.

    ``train_card`` is a run's ``train_card.json``, ``replay_card`` the replay's card (replay route),
    ``evaluation`` the ``results.json`` of ``vpenv evaluate`` (optional). Only recorded numbers
    are written.
    """
    settings = train_card["settings"]
    lines = [
        "# Learned viewpoint policy (Stable-Baselines3)",
        "",
        f"- algorithm: `{settings['algo']}`, policy `{settings['policy']}`",
        f"- training env: `{settings['env_id']}` with `{json.dumps(settings['env_kwargs'])}`",
        f"- command: `{train_card['command']}`",
        f"- seed: {settings['seed']}, timesteps: {train_card['timesteps']}, n_envs: {settings['n_envs']}",
        f"- wall time: {train_card['wall_time_s']:.1f} s ({train_card['train_steps_per_s']:.0f} training steps/s)",
        f"- evaluation env during training: `{json.dumps(train_card.get('eval_env_kwargs'))}`, "
        f"{settings['n_eval_episodes']} fixed episodes (seeds {settings['eval_seed']}..{settings['eval_seed'] + settings['n_eval_episodes'] - 1})",
    ]
    if replay_card is not None:
        summary = replay_card.get("summary", {})
        lines += [
            "",
            "## Replay (training data)",
            "",
            f"- command: `{replay_card.get('command', '?')}`",
            f"- {replay_card['episodes']} episodes of the TRAINING split (seeds {replay_card['episode_seeds']}), "
            f"all {summary.get('num_views', '?')} views evaluated; built in {replay_card['wall_time_s']:.0f} s "
            f"with {replay_card['workers']} worker(s), {replay_card['ms_per_view_evaluation']:.1f} ms per view",
            f"- mean reward in the replay: random view {summary.get('mean_reward_random_view', float('nan')):.3f}, "
            f"best fixed view {summary.get('mean_reward_best_fixed_view', float('nan')):.3f}, "
            f"oracle {summary.get('mean_reward_oracle', float('nan')):.3f}",
            f"- classifier weights: `{json.dumps(replay_card.get('classifier_weights'))}`",
        ]
    if train_card.get("evaluations"):
        lines += [
            "",
            "## Learning curve (live held-out episodes)",
            "",
            "| timesteps | mean reward | std | success rate |",
            "|---:|---:|---:|---:|",
        ]
        for row in train_card["evaluations"]:
            lines.append(
                f"| {row['timesteps']} | {row['mean_reward']:.3f} | {row['std_reward']:.3f} | {row.get('success_rate', float('nan')):.3f} |"
            )
    if evaluation is not None:
        config = evaluation["config"]
        policies = evaluation["policies"]
        oracle = next((s for name, s in policies.items() if name == "oracle"), None)
        lines += [
            "",
            f"## Evaluation: `vpenv evaluate`, {config['episodes']} episodes, seed {config['seed']}, split `{config['env'].get('split')}`",
            "",
            "| policy | mean reward [95% CI] | fraction of oracle | TP | positives | accuracy |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for name, summ in policies.items():
            lo, hi = summ["reward_ci95"]
            frac = f"{summ['mean_reward'] / oracle['mean_reward']:.3f}" if oracle and oracle["mean_reward"] > 0 else "-"
            lines.append(
                f"| {name} | {summ['mean_reward']:.3f} [{lo:.3f}, {hi:.3f}] | {frac} | {summ['true_positives']} | {summ['positives']} | {summ['accuracy']:.3f} |"
            )
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# Command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``vpenv train-policy`` / ``python train/train_sb3.py``."""
    parser.add_argument(
        "--config",
        default="ppo_boxes_cylinders",
        help="zoo-style YAML (path, or the name of a config in vpenv/training/configs)",
    )
    parser.add_argument(
        "--env",
        dest="env_id",
        default=None,
        help="env section of the config (ViewpointGrasp-v0 or ViewpointGraspReplay-v0)",
    )
    parser.add_argument(
        "--algo", choices=sorted(VIEW_SCORING_POLICIES), default=None, help="override the config's algorithm"
    )
    parser.add_argument(
        "--replay",
        default=None,
        help="train on this replay .npz (ViewpointGraspReplay-v0), evaluate live on the test split",
    )
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("-n", "--n-timesteps", type=int, default=None)
    parser.add_argument("--n-envs", type=int, default=None)
    parser.add_argument("--vec-env", choices=("subproc", "dummy"), default=None)
    parser.add_argument(
        "--env-kwargs", nargs="*", default=None, metavar="KEY:VALUE", help="override training env kwargs"
    )
    parser.add_argument(
        "--eval-env-kwargs", nargs="*", default=None, metavar="KEY:VALUE", help="override evaluation env kwargs"
    )
    parser.add_argument("--eval-freq", type=int, default=None, help="evaluate every N training steps (0: never)")
    parser.add_argument("--eval-episodes", dest="n_eval_episodes", type=int, default=None)
    parser.add_argument("--checkpoint-freq", type=int, default=None)
    parser.add_argument("--log-dir", default=None)
    parser.add_argument("--run-name", default=None)
    parser.add_argument(
        "--save", dest="save_path", default=None, help="also copy the final model here (or the best: --save-best)"
    )
    parser.add_argument(
        "--save-best", action="store_true", help="with --save: copy the best-evaluated model instead of the final one"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-tensorboard", action="store_true")
    parser.add_argument("--verbose", type=int, default=None)
    parser.add_argument(
        "--throughput",
        default=None,
        metavar="N,N,...",
        help="instead of training: measure steps/s of the training env in-process and with SubprocVecEnv of these worker counts (e.g. 1,2,4)",
    )
    parser.add_argument("--throughput-steps", type=int, default=64, help="steps per throughput measurement")


#: argparse destinations whose option name differs from ``--dest-with-dashes``.
_OPTION_NAMES = {"env_id": "--env", "n_eval_episodes": "--eval-episodes", "save_path": "--save"}


def command_from_args(args: argparse.Namespace, prog: str = "vpenv train-policy") -> str:
    """A command line equivalent to the parsed ``args`` (for the card)."""
    parts = [prog]
    for dest, value in vars(args).items():
        if dest.startswith("_") or dest in ("command", "throughput_steps") or value is None or value is False:
            continue
        option = _OPTION_NAMES.get(dest, "--" + dest.replace("_", "-"))
        if value is True:
            parts.append(option)
        elif isinstance(value, list):
            parts += [option, *(shlex.quote(str(v)) for v in value)]
        else:
            parts += [option, shlex.quote(str(value))]
    return " ".join(parts)


#: options that override the :class:`TrainSettings` field of the same name.
_SETTINGS_OPTIONS = (
    "algo", "seed", "n_timesteps", "n_envs", "vec_env", "eval_freq", "n_eval_episodes", "checkpoint_freq", "log_dir",
    "run_name", "save_path", "verbose",
)  # fmt: skip


def settings_from_args(
    args: argparse.Namespace, argv: Sequence[str] | None = None, prog: str = "python train/train_sb3.py"
) -> TrainSettings:
    """Merge the config and the command-line overrides."""
    config = load_config(args.config)
    env_id = args.env_id
    env_kwargs = parse_key_values(args.env_kwargs)
    if args.replay:
        env_id = env_id or REPLAY_ENV_ID
        if env_id != REPLAY_ENV_ID:
            raise ValueError(f"--replay trains on {REPLAY_ENV_ID}, not {env_id}")
        env_kwargs["path"] = args.replay
    eval_kwargs = None
    if args.eval_env_kwargs is not None:
        extras = dict(config.get("vpenv") or {})
        eval_kwargs = {**(extras.get("eval_env_kwargs") or {}), **parse_key_values(args.eval_env_kwargs)}
    command = command_from_args(args, prog) if argv is None else " ".join([prog, *(shlex.quote(a) for a in argv)])
    return settings_from_config(
        config,
        env_id=env_id,
        env_kwargs=env_kwargs,
        eval_env_kwargs=eval_kwargs,
        **option_values(args, _SETTINGS_OPTIONS),
        save_which="best" if args.save_best else None,
        progress_bar=False if args.no_progress else None,
        tensorboard=False if args.no_tensorboard else None,
        command=command,
    )


def run_from_args(
    args: argparse.Namespace, argv: Sequence[str] | None = None, prog: str = "python train/train_sb3.py"
) -> int:
    """Entry point shared by ``vpenv train-policy`` and ``python train/train_sb3.py``.

    ``argv`` and ``prog`` only make the command line recorded in the card.
    """
    settings = settings_from_args(args, argv, prog)
    if args.throughput:
        counts = [int(x) for x in args.throughput.split(",") if x]
        rows = [
            measure_throughput(settings.env_id, settings.env_kwargs, 1, args.throughput_steps, settings.seed, "dummy")
        ]
        rows += [
            measure_throughput(settings.env_id, settings.env_kwargs, n, args.throughput_steps, settings.seed, "subproc")
            for n in counts
        ]
        print(f"{'workers':>8} {'vec_env':>8} {'steps':>6} {'seconds':>8} {'steps/s':>9}")
        for row in rows:
            print(
                f"{row['n_envs']:>8} {row['vec_env']:>8} {row['steps']:>6} {row['seconds']:>8.2f} {row['steps_per_s']:>9.2f}"
            )
        print(json.dumps({"env_id": settings.env_id, "env_kwargs": settings.env_kwargs, "throughput": rows}))
        return 0
    result = train(settings)
    print(
        f"trained {settings.algo} on {settings.env_id} for {settings.n_timesteps} steps in {result.wall_time_s:.1f} s ({result.train_steps_per_s:.0f} steps/s)"
    )
    for row in result.evaluations:
        print(
            f"  eval @ {row['timesteps']:>8}: mean reward {row['mean_reward']:.3f} +- {row['std_reward']:.3f}, success {row.get('success_rate', float('nan')):.2f}"
        )
    print(f"model: {result.model_path}\nbest:  {result.best_model_path}\ncard:  {result.card_path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="train_sb3", description=__doc__.splitlines()[0])
    add_arguments(parser)
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    return run_from_args(args, argv)


if __name__ == "__main__":
    sys.exit(main())
