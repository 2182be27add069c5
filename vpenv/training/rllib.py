"""Train a viewpoint policy with RLlib PPO (``vpenv train-policy --learner rllib``; needs the ``rllib`` extra).

The second learner beside Stable-Baselines3 (:mod:`vpenv.training.sb3`, still the default);
docs/DESIGN.md section 8d. Ray and RLlib are imported inside the functions, so this module
imports without them.

* Envs: :func:`register_envs` registers ``vpenv/ViewpointGraspReplay-v0`` and
  ``vpenv/ViewpointGrasp-v0`` with ``ray.tune.registry.register_env``. The creator takes the env
  kwargs from RLlib's ``EnvContext`` (a dict; the reserved key ``base_seed`` is the run's seed),
  builds the env with :func:`vpenv.training.sb3.make_env`, seeds its first reset with
  :func:`env_seed` of ``(base_seed, worker_index, vector_index)`` (later resets continue the
  stream unseeded) and flattens the Dict observation (``FlattenObservation``: RLlib's default
  PPO module wants a flat Box).
* Masking: training is plain PPO on the flattened observation, which includes the
  ``action_mask`` entries but does not restrict the sampled actions. For the floating camera
  every view is feasible; infeasible views are masked at inference
  (:class:`vpenv.policies.rllib_policy.RLlibPolicy`). An env with infeasible views needs a
  replay with ``masked_reward`` (the live env refuses them).
* Outputs: :func:`train_rllib` trains ``iterations`` PPO iterations (new API stack), saves the
  algorithm checkpoint with ``algo.save_to_path(out)`` and writes the sidecar
  ``out/vpenv_policy.json`` (env id and kwargs, observation keys and shapes, number of views,
  seed, per-iteration returns, command) that ``rllib:PATH`` checks against the env.
"""

from __future__ import annotations

import argparse
import functools
import shlex
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from vpenv import __version__
from vpenv.policies.rllib_policy import (
    INSTALL_HINT,
    SIDECAR_FILE,
    SIDECAR_FORMAT,
    module_path,
    observation_record,
    require_rllib,
)
from vpenv.report_format import write_json
from vpenv.training.sb3 import LIVE_ENV_ID, REPLAY_ENV_ID, command_from_args, make_env, parse_key_values

#: The vpenv env ids registered with RLlib (as ``vpenv/<id>``).
RLLIB_ENV_IDS: tuple[str, ...] = (REPLAY_ENV_ID, LIVE_ENV_ID)
#: Key of the run's base seed in RLlib's ``env_config`` (not passed to the env).
SEED_KEY = "base_seed"


def rllib_env_name(env_id: str) -> str:
    """The name an env id is registered under with RLlib: ``vpenv/<env_id>``."""
    return f"vpenv/{env_id}"


def env_seed(base_seed: int, worker_index: int, vector_index: int) -> int:
    """The seed of one env copy's first reset: a 32-bit hash of ``(base_seed, worker_index,
    vector_index)`` (numpy's ``SeedSequence``), so it does not depend on the order the copies
    start in, and copies do not share a stream (as ``base + worker + vector`` would for
    ``(1, 0)`` and ``(0, 1)``).

    Raises:
        ValueError: a negative argument.
    """
    values = (int(base_seed), int(worker_index), int(vector_index))
    if min(values) < 0:
        raise ValueError(f"base_seed, worker_index and vector_index must be >= 0, got {values}")
    return int(np.random.SeedSequence(list(values)).generate_state(1, dtype=np.uint32)[0])


class SeedFirstReset(gym.Wrapper):
    """Reset with ``seed`` the first time (whatever seed the caller passes); later resets pass
    the caller's seed on (RLlib's: none), so the episode stream continues."""

    def __init__(self, env: gym.Env, seed: int) -> None:
        super().__init__(env)
        self.first_seed = int(seed)
        self._seeded = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if not self._seeded:
            self._seeded = True
            seed = self.first_seed
        return self.env.reset(seed=seed, options=options)


def make_rllib_env(env_id: str, env_context: Mapping[str, Any]) -> gym.Env:
    """The env creator registered with RLlib: ``env_context`` (RLlib's ``EnvContext``, a dict
    with ``worker_index`` and ``vector_index`` attributes) holds the env kwargs and
    :data:`SEED_KEY`; see the module docstring."""
    kwargs = dict(env_context)
    base_seed = int(kwargs.pop(SEED_KEY, 0))
    seed = env_seed(
        base_seed, getattr(env_context, "worker_index", 0) or 0, getattr(env_context, "vector_index", 0) or 0
    )
    env = SeedFirstReset(make_env(env_id, **kwargs), seed)
    return gym.wrappers.FlattenObservation(env)


def register_envs(env_ids: Sequence[str] = RLLIB_ENV_IDS) -> list[str]:
    """Register the creators of ``env_ids`` with ``ray.tune.registry.register_env``; returns the
    RLlib names (``vpenv/<env_id>``)."""
    require_rllib()
    from ray.tune.registry import register_env

    names = []
    for env_id in env_ids:
        if env_id not in RLLIB_ENV_IDS:
            raise ValueError(f"RLlib training supports {', '.join(RLLIB_ENV_IDS)}, not {env_id!r}")
        register_env(rllib_env_name(env_id), functools.partial(make_rllib_env, env_id))
        names.append(rllib_env_name(env_id))
    return names


# --------------------------------------------------------------------------------------------
# Settings and training


@dataclass
class RLlibSettings:
    """One RLlib PPO run. ``num_env_runners=0`` samples in the driver; ``out=None`` means
    ``runs/rllib/ppo_<env>_seed<seed>_<time>``; ``address`` is a running Ray cluster (else a
    local Ray instance is started for the run, unless one is already initialised).
    ``sample_timeout_s``: how long an iteration waits for the remote env runners' samples
    (RLlib's default, 60 s, drops a live env runner's first batch while it is still building its
    env and detector)."""

    env_id: str = REPLAY_ENV_ID
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    iterations: int = 20
    num_env_runners: int = 0
    train_batch_size: int = 2048
    minibatch_size: int = 256
    num_epochs: int = 10
    lr: float = 3e-4
    gamma: float = 0.99
    seed: int = 0
    out: str | None = None
    address: str | None = None
    torch_threads: int = 1
    sample_timeout_s: float = 600.0
    command: str = ""

    def __post_init__(self) -> None:
        if self.env_id not in RLLIB_ENV_IDS:
            raise ValueError(f"env_id must be one of {', '.join(RLLIB_ENV_IDS)}, got {self.env_id!r}")
        if SEED_KEY in self.env_kwargs:
            raise ValueError(f"{SEED_KEY!r} is reserved for the run's seed; use seed=")
        for name in ("iterations", "train_batch_size", "minibatch_size", "num_epochs", "torch_threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.num_env_runners < 0 or self.seed < 0:
            raise ValueError("num_env_runners and seed must be >= 0")
        if self.minibatch_size > self.train_batch_size:
            raise ValueError(f"minibatch_size {self.minibatch_size} exceeds train_batch_size {self.train_batch_size}")
        if not self.sample_timeout_s > 0:
            raise ValueError(f"sample_timeout_s must be > 0, got {self.sample_timeout_s}")
        if not self.lr > 0 or not 0 < self.gamma <= 1:
            raise ValueError(f"need lr > 0 and 0 < gamma <= 1, got lr={self.lr}, gamma={self.gamma}")

    def out_path(self) -> Path:
        """The checkpoint folder (absolute)."""
        out = self.out or f"runs/rllib/ppo_{self.env_id}_seed{self.seed}_{time.strftime('%Y%m%d-%H%M%S')}"
        return Path(out).resolve()


@dataclass
class RLlibResult:
    """What a run produced: the checkpoint folder, its sidecar and the learning curve."""

    checkpoint: str
    sidecar: str
    iterations: list[dict[str, Any]]
    wall_time_s: float

    @property
    def returns(self) -> list[float | None]:
        """Mean episode return per iteration (None where no episode ended)."""
        return [row["episode_return_mean"] for row in self.iterations]


def ppo_config(settings: RLlibSettings):
    """The ``PPOConfig`` of a run (the envs must be registered: :func:`register_envs`)."""
    require_rllib()
    from ray.rllib.algorithms.ppo import PPOConfig

    return (
        PPOConfig()
        .environment(rllib_env_name(settings.env_id), env_config={**settings.env_kwargs, SEED_KEY: settings.seed})
        .env_runners(
            num_env_runners=settings.num_env_runners,
            num_envs_per_env_runner=1,
            sample_timeout_s=settings.sample_timeout_s,
        )
        .training(
            train_batch_size=settings.train_batch_size,
            minibatch_size=settings.minibatch_size,
            num_epochs=settings.num_epochs,
            lr=settings.lr,
            gamma=settings.gamma,
        )
        .debugging(seed=settings.seed)
        .framework("torch")
    )


def iteration_row(result: Mapping[str, Any]) -> dict[str, Any]:
    """The per-iteration record kept of an ``algo.train()`` result."""
    from ray.rllib.utils.metrics import (
        ENV_RUNNER_RESULTS,
        EPISODE_RETURN_MEAN,
        NUM_ENV_STEPS_SAMPLED_LIFETIME,
        NUM_EPISODES,
    )

    runners = result.get(ENV_RUNNER_RESULTS) or {}
    mean = runners.get(EPISODE_RETURN_MEAN)
    return {
        "iteration": int(result.get("training_iteration", 0)),
        "episode_return_mean": None if mean is None or not np.isfinite(mean) else float(mean),
        "episodes": int(runners.get(NUM_EPISODES, 0) or 0),
        "env_steps_lifetime": int(result.get(NUM_ENV_STEPS_SAMPLED_LIFETIME, 0) or 0),
        "seconds": round(float(result.get("time_this_iter_s", 0.0)), 3),
    }


def _env_facts(settings: RLlibSettings) -> dict[str, Any]:
    """Observation keys/shapes and the number of views of the training env (built once here,
    so bad env kwargs fail before Ray starts)."""
    env = make_env(settings.env_id, **settings.env_kwargs)
    try:
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise ValueError(f"RLlib training needs a Discrete action space, the env has {env.action_space}")
        return {**observation_record(env.observation_space), "num_actions": int(env.action_space.n)}
    finally:
        env.close()


def _start_ray(settings: RLlibSettings) -> bool:
    """Initialise Ray unless it already is; True when this call started (or connected) it."""
    import ray

    if ray.is_initialized():
        return False
    if settings.address:
        # Ray's stubs type logging_level an int; it takes a level name as logging does
        ray.init(address=settings.address, logging_level="WARNING")  # type: ignore[arg-type]
    else:
        ray.init(
            num_cpus=max(1, settings.num_env_runners),
            include_dashboard=False,
            logging_level="WARNING",  # type: ignore[arg-type]
        )
    return True


def train_rllib(settings: RLlibSettings) -> RLlibResult:
    """Train, save the checkpoint and its sidecar (see the module docstring).

    Raises:
        ImportError: RLlib is not installed (with the install hint).
        ValueError: the checkpoint folder exists and is not empty, or bad env kwargs.
    """
    require_rllib()
    out = settings.out_path()
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"{out} exists and is not an empty folder; choose another --out")
    facts = _env_facts(settings)
    import ray
    import torch

    started = _start_ray(settings)
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    try:
        register_envs((settings.env_id,))
        config = ppo_config(settings)
        algo = (config.build_algo if hasattr(config, "build_algo") else config.build)()  # older Ray: build()
        try:
            torch.set_num_threads(settings.torch_threads)  # after the driver's env pinned it to 1
            for _ in range(settings.iterations):
                rows.append(iteration_row(algo.train()))
            out.mkdir(parents=True, exist_ok=True)
            checkpoint = Path(algo.save_to_path(str(out)))
        finally:
            algo.stop()
    finally:
        if started:
            ray.shutdown()
    wall = time.perf_counter() - start
    sidecar = {
        "format": SIDECAR_FORMAT,
        "algorithm": "PPO",
        "learner": "rllib",
        "env_id": settings.env_id,
        "rllib_env": rllib_env_name(settings.env_id),
        "env_kwargs": settings.env_kwargs,
        **facts,
        "module": str(module_path(checkpoint).relative_to(checkpoint)),
        "seed": settings.seed,
        "iterations": settings.iterations,
        "episode_return_mean": [row["episode_return_mean"] for row in rows],
        "results": rows,
        "settings": {k: v for k, v in asdict(settings).items() if k != "command"},
        "wall_time_s": round(wall, 2),
        "versions": {"vpenv": __version__, "ray": ray.__version__, "gymnasium": gym.__version__},
        "command": settings.command,
    }
    sidecar_path = write_json(checkpoint / SIDECAR_FILE, sidecar)
    return RLlibResult(str(checkpoint), str(sidecar_path), rows, wall)


# --------------------------------------------------------------------------------------------
# Command line (the options ``vpenv train-policy --learner rllib`` adds to the SB3 ones)

#: Options shared with the SB3 learner's parser (:func:`vpenv.training.sb3.add_arguments`).
SHARED_OPTIONS = ("env_id", "seed", "env_kwargs", "replay")


#: The settings' defaults, quoted by the options' help.
_DEFAULTS = RLlibSettings()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The RLlib-only options (all default to None). ``--env``, ``--seed``, ``--env-kwargs`` and
    ``--replay`` come from the SB3 learner's options, which the command adds too."""
    group = parser.add_argument_group("RLlib learner (--learner rllib; needs vpenv[rllib])")
    group.add_argument(
        "--iterations", type=int, default=None, help=f"PPO training iterations (default: {_DEFAULTS.iterations})"
    )
    group.add_argument(
        "--num-env-runners",
        type=int,
        default=None,
        help=f"RLlib env runners, one CPU each (default: {_DEFAULTS.num_env_runners} = sample in this process)",
    )
    group.add_argument(
        "--train-batch-size",
        type=int,
        default=None,
        help=f"env steps per iteration (default: {_DEFAULTS.train_batch_size})",
    )
    group.add_argument(
        "--minibatch-size", type=int, default=None, help=f"SGD minibatch (default: {_DEFAULTS.minibatch_size})"
    )
    group.add_argument(
        "--num-epochs", type=int, default=None, help=f"SGD epochs per iteration (default: {_DEFAULTS.num_epochs})"
    )
    group.add_argument("--lr", type=float, default=None, help=f"learning rate (default: {_DEFAULTS.lr:g})")
    group.add_argument("--gamma", type=float, default=None, help=f"discount (default: {_DEFAULTS.gamma})")
    group.add_argument(
        "--out", default=None, help="checkpoint folder, new or empty (default: runs/rllib/ppo_ENV_seedN_TIME)"
    )
    group.add_argument(
        "--address", default=None, help="a running Ray cluster (auto, HOST:PORT); default: a local Ray instance"
    )


#: RLlib options that override the :class:`RLlibSettings` field of the same name.
_SETTINGS_OPTIONS = (
    "iterations", "num_env_runners", "train_batch_size", "minibatch_size", "num_epochs", "lr", "gamma", "seed", "out",
    "address",
)  # fmt: skip


def settings_from_args(args: argparse.Namespace, prog: str = "vpenv train-policy") -> RLlibSettings:
    """:class:`RLlibSettings` from parsed options (unset ones keep the defaults)."""
    env_id = getattr(args, "env_id", None)
    items = getattr(args, "env_kwargs", None)
    env_kwargs = parse_key_values(items) if items else {}
    replay = getattr(args, "replay", None)
    if replay:
        env_id = env_id or REPLAY_ENV_ID
        if env_id != REPLAY_ENV_ID:
            raise ValueError(f"--replay trains on {REPLAY_ENV_ID}, not {env_id}")
        env_kwargs["path"] = replay
    recorded = argparse.Namespace(**{k: v for k, v in vars(args).items() if k != "config"})
    values = {name: getattr(args, name, None) for name in _SETTINGS_OPTIONS}
    return RLlibSettings(
        env_id=env_id or REPLAY_ENV_ID,
        env_kwargs=env_kwargs,
        command=command_from_args(recorded, prog),
        **{k: v for k, v in values.items() if v is not None},
    )


def run_from_args(args: argparse.Namespace, prog: str = "vpenv train-policy") -> int:
    """Train from parsed options; prints the per-iteration returns and the checkpoint path."""
    settings = settings_from_args(args, prog)
    result = train_rllib(settings)
    steps = result.iterations[-1]["env_steps_lifetime"] if result.iterations else 0
    print(
        f"trained PPO (RLlib) on {settings.env_id} for {settings.iterations} iterations "
        f"({steps} env steps, {settings.num_env_runners} env runners) in {result.wall_time_s:.1f} s"
    )
    for row in result.iterations:
        mean = row["episode_return_mean"]
        text = "n/a" if mean is None else f"{mean:.3f}"
        print(f"  iteration {row['iteration']:>4}: mean episode return {text} ({row['episodes']} episodes)")
    print(f"checkpoint: {result.checkpoint}\nsidecar:    {result.sidecar}")
    print(f"evaluate:   vpenv evaluate --policies rllib:{shlex.quote(result.checkpoint)} --out OUT")
    return 0


__all__ = [
    "INSTALL_HINT",
    "RLLIB_ENV_IDS",
    "SEED_KEY",
    "RLlibResult",
    "RLlibSettings",
    "SeedFirstReset",
    "add_arguments",
    "env_seed",
    "make_rllib_env",
    "ppo_config",
    "register_envs",
    "require_rllib",
    "rllib_env_name",
    "run_from_args",
    "settings_from_args",
    "train_rllib",
]
