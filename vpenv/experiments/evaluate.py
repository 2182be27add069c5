"""Evaluate viewpoint policies on the same seeded episodes of ``ViewpointGrasp-v0``.

Episode ``i`` is ``env.reset(seed=seed + i)`` for every policy, so every policy sees the same
object, pose and target (the env is reset once and ``rewind()`` gives the next policy the same
episode, which is identical and skips repeating the target search); a policy's own randomness is
seeded with ``seed + i`` too. Episodes
run on an engine (:mod:`vpenv.execution`: this process, local processes or Ray) with one env per
worker shared by all policies; the records come back in episode order, so the results are
identical for any engine and any ``workers``.

Each episode takes one step (the env's ``max_views`` views are not used here: the paper's
protocol is a single second view). The statistics are defined in :mod:`vpenv.experiments.stats`.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vpenv import __version__
from vpenv.execution import Engine, as_engine
from vpenv.experiments.clutter_evaluate import (
    CLUTTER_ENV_ID,
    evaluate_clutter_policies,
    format_clutter_table,
    save_clutter_results,
)
from vpenv.experiments.episode_workers import close_worker, init_worker, run_in_worker
from vpenv.experiments.stats import DEFAULT_TOPN, summarise_episodes, topn_curve
from vpenv.machine import machine_facts
from vpenv.timing import ms_since

#: Episodes per Ray task (each runs every policy: a task lasts seconds).
EPISODES_PER_TASK = 4


def _normalise_policies(policies: Sequence[str] | Mapping[str, str]) -> dict[str, str]:
    from vpenv.policies import PATH_POLICIES, parse_policy_spec

    if isinstance(policies, Mapping):
        named = {str(k): str(v) for k, v in policies.items()}
    else:
        named = {}
        for spec in policies:
            name = str(spec).strip()
            kind, sep, path = name.partition(":")
            if sep and kind in PATH_POLICIES:  # a model file or checkpoint folder: its name
                name = f"{kind}:{Path(path.rstrip('/')).stem}"
            if name in named:
                raise ValueError(f"policy {spec!r} given twice")
            named[name] = str(spec).strip()
    if not named:
        raise ValueError("no policies to evaluate")
    for spec in named.values():
        parse_policy_spec(spec)  # fail fast on a bad name
    return named


class EpisodeRunner:
    """One env and the policies, running one seeded episode per policy at a time."""

    def __init__(self, env_kwargs: Mapping[str, Any], policies: Mapping[str, str]) -> None:
        from vpenv.envs.viewpoint_env import ViewpointGraspEnv
        from vpenv.policies import make_policy

        self.env = ViewpointGraspEnv(**dict(env_kwargs))
        self.policies = {name: make_policy(spec, self.env) for name, spec in policies.items()}

    def run(self, episode_seed: int) -> dict[str, dict]:
        """Records ``{policy: record}`` for the episode reset with ``episode_seed``."""
        out: dict[str, dict] = {}
        self.env.reset(seed=int(episode_seed))
        for name, policy in self.policies.items():
            obs, _ = self.env.rewind()  # = reset(seed=episode_seed) again, without the target search
            policy.reset(seed=int(episode_seed))
            start = time.perf_counter()
            action = policy.act(obs)
            act_ms = ms_since(start)
            _, reward, _, _, info = self.env.step(action)
            out[name] = {
                "seed": int(episode_seed),
                "object": self.env.unwrapped.current_object_name,  # type: ignore[attr-defined]
                "reward": float(reward),
                "detections": int(info["detections"]),
                "positives": int(info["positives"]),
                "true_positives": int(info["true_positives"]),
                "accuracy": float(info["accuracy"]),
                "view_theta": float(info["view_theta"]),
                "view_phi": float(info["view_phi"]),
                "empty_view": bool(info["empty_view"]),
                "ranked_scores": [float(s) for s in info["ranked_scores"]],
                "ranked_labels": [bool(b) for b in info["ranked_labels"]],
                "act_ms": act_ms,
                "step_ms": float(info["timings"].get("total", 0.0)),
            }
        return out

    def close(self) -> None:
        self.env.close()


def _check_object_set(env_kwargs: Mapping[str, Any]) -> None:
    """Fail here, in the calling process, when the env's object set has no objects in its split:
    an env that fails to build in a pool worker's initializer makes the pool restart it forever.
    ``split`` and ``object_seed`` default as in ``ViewpointGraspEnv``."""
    if "object_set" not in env_kwargs:
        return
    from vpenv.objects import require_object_set

    require_object_set(
        env_kwargs["object_set"], env_kwargs.get("split", "train"), seed=int(env_kwargs.get("object_seed", 0))
    )


def _check_detector(env_kwargs: Mapping[str, Any], policies: Mapping[str, str], in_workers: bool) -> str:
    """The env's detector as recorded (:func:`vpenv.grasp.resolve.detector_name`), checked here,
    in the calling process, for the same reason as the object set: an unknown name, a
    ``module:factory`` that does not import (``in_workers``, i.e. episodes run in worker
    processes: or fails to build), or a map-based policy without maps of this detector is one
    clear error instead of every worker failing. Workers rebuild the detector from its spec, so a
    detector object runs with ``workers=1`` (local) only."""
    from vpenv.grasp.resolve import check_detector_spec, detector_name
    from vpenv.policies.smart import check_spec_detector

    detector = env_kwargs.get("detector", "gpd")
    if isinstance(detector, str):
        from vpenv.envs.config import ViewpointGraspConfig

        check_detector_spec(detector)  # an import failure first, before any other option is looked at
        if in_workers:  # the settings a worker's env gives the factory
            check_detector_spec(ViewpointGraspConfig.from_kwargs(**env_kwargs).detector_settings(), build=True)
    elif in_workers:
        raise ValueError(
            f"a detector object ({detector_name(detector)}) cannot be rebuilt in worker processes; "
            "give it as 'module:factory' or use workers=1"
        )
    for spec in policies.values():
        name, _, arg = spec.partition(":")
        if name in ("smart", "accuracy-map"):
            check_spec_detector(arg or None, detector)
    return detector_name(detector)


def _progress_bar(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="episodes", unit="ep")


def evaluate_policies(
    env_kwargs: Mapping[str, Any],
    policies: Sequence[str] | Mapping[str, str],
    episodes: int,
    seed: int = 0,
    workers: int = 1,
    progress: bool = True,
    topn: Sequence[int] = DEFAULT_TOPN,
    engine: Engine | None = None,
    env_id: str = "ViewpointGrasp-v0",
) -> dict:
    """Run every policy on episodes ``seed, seed + 1, ..., seed + episodes - 1``.

    Args:
        env_kwargs: keyword arguments of ``ViewpointGraspEnv``.
        policies: policy specs (``["random", "oracle"]``) or ``{name: spec}``.
        episodes: number of episodes per policy.
        seed: seed of the first episode.
        workers: local processes (1 = run here) when no ``engine`` is given.
        progress: show a tqdm bar.
        topn: the n of the reported top-n accuracies.
        engine: where the episodes run (:mod:`vpenv.execution`; default: local, ``workers``).
        env_id: ``"ViewpointGrasp-v0"``, or ``"ViewpointGraspClutter-v0"``: then ``env_kwargs`` are
            the clutter env's and the results are success rates
            (:func:`vpenv.experiments.clutter_evaluate.evaluate_clutter_policies`; ``topn`` unused).

    Returns:
        ``{"config": ..., "policies": {name: summary}, "episodes": {name: [records]},
        "topn_curves": {name: [acc at n=1..50]}, "wall_s": float}``.

    Raises:
        ValueError: bad arguments, an unknown policy, or an object set with no objects in the
            split (:func:`vpenv.objects.no_objects_message`; ``split="all"`` uses every object),
            an unknown detector, or a smart policy without maps of the env's detector.
        ImportError: a ``module:factory`` detector that cannot be imported.

    ``env_kwargs["detector"]`` (default ``"gpd"``) is recorded as ``config["detector"]``; a
    detector object (one local worker only) is recorded by its class. ``config`` also records
    the ``engine`` and ``workers``, which do not change any other entry (``wall_s`` and the
    records' ``act_ms``/``step_ms`` are timings).
    """
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes}")
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers}")
    named = _normalise_policies(policies)
    env_kwargs = dict(env_kwargs)
    if env_id == CLUTTER_ENV_ID:  # a separate branch: episode success rates, not top-n accuracy
        return evaluate_clutter_policies(env_kwargs, named, episodes, seed, workers, progress, engine)
    if env_id != "ViewpointGrasp-v0":
        raise ValueError(f"env_id must be ViewpointGrasp-v0 or {CLUTTER_ENV_ID}, got {env_id!r}")
    engine = as_engine(engine, int(workers))
    _check_object_set(env_kwargs)
    detector = _check_detector(env_kwargs, named, in_workers=not engine.in_process)
    seeds = [int(seed) + i for i in range(int(episodes))]
    start = time.perf_counter()
    bar = _progress_bar(len(seeds), progress)
    try:
        records: list[dict[str, dict]] = engine.map(
            run_in_worker,
            seeds,
            init=init_worker,
            initargs=(EpisodeRunner, env_kwargs, named),
            chunk=EPISODES_PER_TASK,
            progress=bar.update if bar is not None else None,
        )
    finally:
        close_worker()  # the env this process built when it ran the episodes itself
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - start
    per_policy = {name: [r[name] for r in records] for name in named}
    return {
        "config": {
            "env": {**env_kwargs, "detector": detector} if "detector" in env_kwargs else env_kwargs,
            "detector": detector,
            "policies": named,
            "episodes": int(episodes),
            "seed": int(seed),
            "engine": engine.name,
            "workers": int(engine.workers),
            "topn": [int(n) for n in topn],
            "vpenv_version": __version__,
            "machine": machine_facts(),
            "protocol": "episode i is env.reset(seed=seed+i) for every policy; one step per episode",
            "topn_definition": "per-episode (true positives among the n top-scoring positives) / n, misses count, averaged over episodes",
        },
        "policies": {name: summarise_episodes(recs, topn) for name, recs in per_policy.items()},
        "episodes": per_policy,
        "topn_curves": {name: topn_curve(recs, 50).tolist() for name, recs in per_policy.items()},
        "wall_s": wall,
    }


def format_table(results: Mapping) -> str:
    """A Table-I-like text table of ``results["policies"]`` (success rates for the clutter env)."""
    if results["config"].get("env_id") == CLUTTER_ENV_ID:
        return format_clutter_table(results)
    topn = [str(n) for n in results["config"]["topn"]]
    header = ["policy", "episodes", "TP", "positives", "accuracy", "mean reward [95% CI]"] + [f"top-{n}" for n in topn]
    rows = [header]
    for name, s in results["policies"].items():
        lo, hi = s["reward_ci95"]
        rows.append(
            [
                name,
                str(s["episodes"]),
                str(s["true_positives"]),
                str(s["positives"]),
                f"{s['accuracy']:.3f}",
                f"{s['mean_reward']:.3f} [{lo:.3f}, {hi:.3f}]",
            ]
            + [f"{s['topn_accuracy'][n]:.3f}" for n in topn]
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def save_results(results: Mapping, out_dir: str | os.PathLike) -> dict[str, Path]:
    """Write ``results.json``, ``score_histograms.png`` and ``topn_accuracy.png`` into ``out_dir``
    (only ``results.json`` for the clutter env)."""
    if results["config"].get("env_id") == CLUTTER_ENV_ID:
        return save_clutter_results(results, out_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "results": out / "results.json",
        "histograms": out / "score_histograms.png",
        "topn": out / "topn_accuracy.png",
    }
    with open(paths["results"], "w") as fh:
        json.dump(results, fh, indent=1, allow_nan=False)
    plot_score_histograms(results, paths["histograms"])
    plot_topn_curves(results, paths["topn"])
    return paths


def plot_score_histograms(results: Mapping, path: str | os.PathLike) -> None:
    """Histogram of the scores of all positives, one colour per policy (paper Figs. 5a/6a)."""
    from matplotlib.figure import Figure  # no pyplot: works headless, no global figure state

    fig = Figure(figsize=(6, 4), dpi=120)
    ax = fig.add_subplot()
    all_scores = [
        np.concatenate([np.asarray(r["ranked_scores"], float) for r in recs] or [np.zeros(0)])
        for recs in results["episodes"].values()
    ]
    top = max((float(s.max()) for s in all_scores if s.size), default=1.0)
    bins = np.linspace(0.0, max(top, 1e-6), 31)
    for name, scores in zip(results["episodes"], all_scores):
        # matplotlib's stubs take no array of bin edges; matplotlib does
        ax.hist(scores, bins=bins, histtype="step", linewidth=1.5, label=f"{name} ({scores.size})")  # type: ignore[arg-type]
    ax.set_xlabel("classifier score of positives")
    ax.set_ylabel("count (all episodes)")
    ax.set_title("Scores of detected positives near the target")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)


def plot_topn_curves(results: Mapping, path: str | os.PathLike) -> None:
    """Top-n accuracy against n per policy (paper Figs. 5b/6b)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4), dpi=120)
    ax = fig.add_subplot()
    for name, curve in results["topn_curves"].items():
        ax.plot(np.arange(1, len(curve) + 1), curve, label=name)
    ax.set_xlabel("n")
    ax.set_ylabel("top-n accuracy (misses count)")
    ax.set_ylim(0.0, 1.0)
    ax.set_title("Accuracy of the n highest-scoring detections")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
