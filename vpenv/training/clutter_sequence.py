"""Train MaskablePPO on ``ViewpointGraspClutter-v0`` and compare it with the paper's ``1-2-3``.

:func:`train_and_compare` trains ``steps`` env steps (sb3-contrib's MaskablePPO, ``MultiInputPolicy``
on the Dict observation, the env's ``action_masks``), then runs the trained policy
(deterministic, masked) and ``1-2-3`` on the same seeded episodes and returns both success rates
and the training's seconds per step. ``python -m vpenv.training.clutter_sequence --steps N
--episodes M [--env-kwargs KEY:VALUE ...] [--out model.zip]`` does the same from a shell.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from vpenv.envs.clutter_env import ViewpointGraspClutterEnv


class MaskedModelPolicy:
    """A trained MaskablePPO model as a policy of the clutter env (masked, deterministic)."""

    def __init__(self, model) -> None:
        self.model = model

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset (the model is deterministic)."""

    def act(self, obs: Mapping[str, np.ndarray]) -> int:
        """The model's action under the observation's mask."""
        mask = np.asarray(obs["action_mask"]) > 0.5
        action, _ = self.model.predict(dict(obs), action_masks=mask, deterministic=True)
        return int(action)


def run_episodes(env: ViewpointGraspClutterEnv, policy, seeds: Sequence[int]) -> list[dict[str, Any]]:
    """``{"seed", "success", "views", "return"}`` of ``policy`` on each seeded episode."""
    records = []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        policy.reset(seed=int(seed))
        done, total, views = False, 0.0, 0
        info: dict[str, Any] = {}
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy.act(obs))
            total += float(reward)
            views = int(info["views_taken"])
            done = terminated or truncated
        records.append({"seed": int(seed), "success": bool(info.get("success")), "views": views, "return": total})
    return records


def train_and_compare(
    steps: int,
    episodes: int,
    env_kwargs: Mapping[str, Any] | None = None,
    seed: int = 0,
    eval_seed: int = 10_000,
    n_steps: int = 64,
    batch_size: int = 32,
    save_path: str | None = None,
) -> dict[str, Any]:
    """Train MaskablePPO for ``steps`` env steps, then compare it with ``1-2-3`` on ``episodes``
    episodes ``eval_seed, eval_seed + 1, ...`` (the training uses other seeds: ``seed`` seeds
    the model and the env's first reset). ``save_path``: also save the model (SB3's zip).

    Returns:
        ``{"steps", "train_s", "ms_per_step", "trained": {success_rate, mean_views, mean_return},
        "1-2-3": {...}, "episodes": {"trained": [...], "1-2-3": [...]}}``.
    """
    from sb3_contrib import MaskablePPO

    from vpenv.policies import make_policy

    if int(steps) != steps or steps < 1 or int(episodes) != episodes or episodes < 1:
        raise ValueError(f"steps and episodes must be positive integers, got {steps}, {episodes}")
    env = ViewpointGraspClutterEnv(**dict(env_kwargs or {}))
    try:
        env.reset(seed=int(seed))
        model = MaskablePPO(
            "MultiInputPolicy", env, n_steps=int(n_steps), batch_size=int(batch_size), seed=int(seed), verbose=0
        )
        start = time.perf_counter()
        model.learn(total_timesteps=int(steps))
        train_s = time.perf_counter() - start
        done_steps = int(model.num_timesteps)
        if save_path:
            model.save(save_path)
        seeds = [int(eval_seed) + i for i in range(int(episodes))]
        episodes_by = {
            "trained": run_episodes(env, MaskedModelPolicy(model), seeds),
            "1-2-3": run_episodes(env, make_policy("1-2-3", env), seeds),
        }
    finally:
        env.close()
    summary = {
        name: {
            "success_rate": float(np.mean([r["success"] for r in recs])),
            "mean_views": float(np.mean([r["views"] for r in recs])),
            "mean_return": float(np.mean([r["return"] for r in recs])),
        }
        for name, recs in episodes_by.items()
    }
    return {
        "steps": done_steps,
        "train_s": train_s,
        "ms_per_step": 1e3 * train_s / max(done_steps, 1),
        **summary,
        "episodes": episodes_by,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m vpenv.training.clutter_sequence`` (module docstring)."""
    from vpenv.training.sb3 import parse_key_values

    parser = argparse.ArgumentParser(prog="python -m vpenv.training.clutter_sequence", description=__doc__)
    parser.add_argument("--steps", type=int, default=2048, help="training env steps (default: 2048)")
    parser.add_argument("--episodes", type=int, default=20, help="comparison episodes (default: 20)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the model and the training (default: 0)")
    parser.add_argument("--env-kwargs", nargs="*", default=None, metavar="KEY:VALUE", help="the env's options")
    parser.add_argument("--out", default=None, help="save the trained model here (SB3 zip)")
    args = parser.parse_args(argv)
    result = train_and_compare(
        args.steps, args.episodes, parse_key_values(args.env_kwargs), seed=args.seed, save_path=args.out
    )
    print(json.dumps({k: v for k, v in result.items() if k != "episodes"}, indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
