"""``vpenv replay``: build and inspect replay files for fast RL training (docs/DESIGN.md section 8b)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from vpenv.commands._args import add_engine_arguments, engine_from_args
from vpenv.training.sb3 import parse_key_values

NAME = "replay"
HELP = "build a replay (.npz) of training-split episodes with every view's outcome; inspect one"
DESCRIPTION = (
    "build: run live ViewpointGrasp-v0 episodes on the TRAINING split and record each episode's "
    "observation and the outcome of all K views (env.unwrapped.evaluate_view), for "
    "ViewpointGraspReplay-v0. info: print a replay's card and summary (optionally its steps/s). "
    "merge: join replays with the same spaces into one file."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="replay_command", metavar="{build,info,merge}")
    build = sub.add_parser("build", help="record training-split episodes with all K view outcomes")
    build.add_argument("--out", required=True, help="output .npz")
    build.add_argument("--episodes", type=int, default=200)
    build.add_argument("--seed", type=int, default=0, help="episode i is reset with seed SEED + i")
    add_engine_arguments(build, workers_help="processes, or Ray tasks at once; results do not depend on it")
    build.add_argument("--chunk-size", type=int, default=10, help="episodes per work unit (default: 10)")
    build.add_argument(
        "--max-minutes", type=float, default=None, help="start no new chunk after this long; keep what is done"
    )
    build.add_argument(
        "--config", default=None, help="take the env kwargs from this train config's ViewpointGrasp-v0 section"
    )
    build.add_argument(
        "--env-kwargs", nargs="*", default=None, metavar="KEY:VALUE", help="env kwargs (override the config's)"
    )
    build.add_argument("--no-progress", action="store_true")
    info = sub.add_parser("info", help="print a replay's card and summary")
    info.add_argument("path")
    info.add_argument("--steps-per-second", type=int, default=0, metavar="STEPS", help="also time STEPS replay steps")
    merge = sub.add_parser("merge", help="join replays of the same spaces (e.g. two object families) into one")
    merge.add_argument("inputs", nargs="+", help="replay .npz files, episodes kept in this order")
    merge.add_argument("--out", required=True, help="output .npz")


def _build_command(args: argparse.Namespace) -> str:
    """The ``vpenv replay build`` command line equivalent to ``args`` (for the card)."""
    parts = [
        "vpenv",
        "replay",
        "build",
        "--out",
        args.out,
        "--episodes",
        str(args.episodes),
        "--seed",
        str(args.seed),
        "--workers",
        str(args.workers),
        "--chunk-size",
        str(args.chunk_size),
    ]
    if args.engine != "local":
        parts += ["--engine", args.engine]
    if args.address:
        parts += ["--address", args.address]
    if args.max_minutes is not None:
        parts += ["--max-minutes", str(args.max_minutes)]
    if args.config:
        parts += ["--config", args.config]
    if args.env_kwargs:
        parts += ["--env-kwargs", *args.env_kwargs]
    return " ".join(shlex.quote(p) for p in parts)


def _build(args: argparse.Namespace) -> int:
    from vpenv.training.replay_build import collect_replay

    env_kwargs: dict = {}
    if args.config:
        from vpenv.training.sb3 import LIVE_ENV_ID, load_config

        config = load_config(args.config)
        if LIVE_ENV_ID not in config:
            raise SystemExit(f"config {args.config} has no {LIVE_ENV_ID} section")
        env_kwargs.update(config[LIVE_ENV_ID].get("env_kwargs") or {})
    try:
        env_kwargs.update(parse_key_values(args.env_kwargs))
    except ValueError as exc:
        raise SystemExit(f"--env-kwargs: {exc}") from None
    env_kwargs["split"] = env_kwargs.get("split", "train")
    engine = engine_from_args(args, "vpenv replay build")
    if engine is None:
        return 2
    with engine:
        data = collect_replay(
            env_kwargs,
            episodes=args.episodes,
            seed=args.seed,
            chunk_size=args.chunk_size,
            show_progress=not args.no_progress,
            time_budget_s=None if args.max_minutes is None else 60.0 * args.max_minutes,
            engine=engine,
        )
    data.card["command"] = _build_command(args)
    path = data.save(args.out)
    print(json.dumps(data.card, indent=2))
    print(
        f"wrote {path} ({Path(path).stat().st_size / 1e6:.2f} MB, {data.num_episodes} episodes x {data.num_views} views)"
    )
    return 0


def _info(args: argparse.Namespace) -> int:
    from vpenv.bench.throughput import steps_per_second
    from vpenv.envs.replay import ReplayViewpointEnv
    from vpenv.envs.replay_data import ReplayData

    data = ReplayData.load(args.path)
    print(json.dumps({"card": data.card, "summary": data.summary()}, indent=2))
    if args.steps_per_second > 0:
        env = ReplayViewpointEnv(data=data)
        print(
            f"replay env: {steps_per_second(env, args.steps_per_second):.0f} steps/s (reset+step, random feasible views)"
        )
    return 0


def _merge(args: argparse.Namespace) -> int:
    from vpenv.envs.replay_data import ReplayData

    parts = [ReplayData.load(p) for p in args.inputs]
    command = shlex.join(["vpenv", "replay", "merge", *args.inputs, "--out", args.out])
    # what every part shares (env id, split, classifier, ...) plus the parts' own cards: the first
    # part's episode count, env kwargs or summary would misdescribe the merged file
    shared = {k: v for k, v in parts[0].card.items() if all(d.card.get(k) == v for d in parts[1:])}
    card = {
        **shared,
        "command": command,
        "episodes": sum(d.num_episodes for d in parts),
        "parts": [{"path": p, **d.card} for p, d in zip(args.inputs, parts)],
    }
    try:
        merged = ReplayData.concatenate(parts, card=card)
    except ValueError as exc:
        print(f"vpenv replay merge: {exc}", file=sys.stderr)
        return 2
    path = merged.save(args.out)
    sizes = " + ".join(str(d.num_episodes) for d in parts)
    print(f"wrote {path} ({sizes} = {merged.num_episodes} episodes x {merged.num_views} views)")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.replay_command == "build":
        return _build(args)
    if args.replay_command == "info":
        return _info(args)
    if args.replay_command == "merge":
        return _merge(args)
    print("usage: vpenv replay {build,info,merge} ... (see vpenv replay --help)", file=sys.stderr)
    return 2
