"""``python -m vpenv.bench targets``: do pooled ground-truth targets follow the per-reset search?

Runs the same seeded resets of ``ViewpointGrasp-v0`` with ``target_search="per_reset"`` (the
search at every reset) and ``"pool"`` (:mod:`vpenv.perception.true_pool`), and compares what the
episodes get: which object (chi-square test on the counts), the target grasp's height, its
approach's angle from straight down, its centre's horizontal distance from the object's centre,
the number of objects placed before one offered a target (two-sample Kolmogorov-Smirnov tests),
and the reward of one seeded random view per episode (means with 95% intervals). It also times
both resets (the pool's after its pools are built, and how long building them took).

``--json FILE`` writes the statistics and the timings.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from vpenv.bench._output import write_figures

NAME = "targets"
HELP = "compare pooled ground-truth targets with the per-reset search (same seeds), and time both"
MODES = ("per_reset", "pool")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=300, help="seeded resets per mode (default: 300)")
    parser.add_argument("--object-set", default="boxes")
    parser.add_argument("--split", default="train")
    parser.add_argument("--seed", type=int, default=0, help="the first episode seed")
    parser.add_argument("--json", default=None, help="write the figures to this JSON file")


def _episodes(mode: str, args: argparse.Namespace) -> dict:
    """Features of ``args.episodes`` seeded resets in one target mode, and their times."""
    import gymnasium as gym

    import vpenv  # noqa: F401  (registers the env)

    env = gym.make("ViewpointGrasp-v0", object_set=args.object_set, split=args.split, target_search=mode)
    base: Any = env.unwrapped  # the env's own API (target, object, pools)
    rows: dict[str, list] = {k: [] for k in ("object", "height", "approach_deg", "offset", "attempts", "reward")}
    reset_s: list[float] = []
    warm_s: list[float] = []
    try:
        for rep in range(2 if mode == "pool" else 1):  # the pool's second pass: every pool built
            for i in range(args.episodes):
                seed = args.seed + i
                t0 = time.perf_counter()
                env.reset(seed=seed)
                (warm_s if rep else reset_s).append(time.perf_counter() - t0)
                if rep:
                    continue
                pose, placed = base.target_pose, base.placed_object
                centre = base.target_centre
                rows["object"].append(placed.model.name)
                rows["height"].append(float(centre[2]))
                approach = pose[:3, 0]
                rows["approach_deg"].append(float(np.degrees(np.arccos(np.clip(-approach[2], -1.0, 1.0)))))
                middle = np.asarray(placed.mesh_world.bounds, dtype=np.float64).mean(axis=0)
                rows["offset"].append(float(np.linalg.norm(centre[:2] - middle[:2])))
                rows["attempts"].append(int(base.objects_tried))
                feasible = np.flatnonzero(base.action_masks())
                view = int(np.random.default_rng([seed, 7]).choice(feasible))
                rows["reward"].append(float(env.step(view)[1]))
    finally:
        env.close()
    times = {"reset_ms": 1e3 * float(np.mean(reset_s))}
    if warm_s:
        times["reset_warm_ms"] = 1e3 * float(np.mean(warm_s))
        times["pools_built"] = int(base.targets.pools.built)
    return {"rows": rows, "times": times}


def _mean_ci(values: list[float]) -> tuple[float, float, float]:
    x = np.asarray(values, dtype=np.float64)
    half = 1.96 * x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else float("nan")
    return float(x.mean()), float(x.mean() - half), float(x.mean() + half)


def compare(a: dict, b: dict) -> dict:
    """Tests of ``b``'s rows against ``a``'s (per-reset vs pool)."""
    from scipy import stats

    out: dict = {}
    names = sorted(set(a["object"]) | set(b["object"]))
    counts = np.array([[rows["object"].count(n) for n in names] for rows in (a, b)])
    counts = counts[:, counts.sum(axis=0) > 0]
    chi2, p, dof, _ = stats.chi2_contingency(counts)
    out["object"] = {"chi2": float(chi2), "dof": int(dof), "p": float(p), "objects": len(names)}
    for key in ("height", "approach_deg", "offset", "attempts"):
        ks = stats.ks_2samp(a[key], b[key])
        out[key] = {
            "ks": float(ks.statistic),
            "p": float(ks.pvalue),
            "mean": [float(np.mean(a[key])), float(np.mean(b[key]))],
        }
    out["reward"] = {"per_reset": _mean_ci(a["reward"]), "pool": _mean_ci(b["reward"])}
    same = [x == y for x, y in zip(a["object"], b["object"])]
    out["same_object_fraction"] = float(np.mean(same))
    return out


def run(args: argparse.Namespace) -> int:
    results = {mode: _episodes(mode, args) for mode in MODES}
    tests = compare(results["per_reset"]["rows"], results["pool"]["rows"])
    print(f"{args.episodes} seeded resets per mode, object set {args.object_set!r}, split {args.split!r}")
    print(
        f"object chosen: chi-square {tests['object']['chi2']:.1f}, dof {tests['object']['dof']}, p = {tests['object']['p']:.3f}"
    )
    for key in ("height", "approach_deg", "offset", "attempts"):
        t = tests[key]
        print(
            f"{key}: means {t['mean'][0]:.4f} (per reset) vs {t['mean'][1]:.4f} (pool); KS {t['ks']:.3f}, p = {t['p']:.3f}"
        )
    for mode in MODES:
        m, lo, hi = tests["reward"][mode]
        print(f"reward of a random view, {mode}: {m:.3f} [{lo:.3f}, {hi:.3f}]")
    print(f"episodes on the same object in both modes: {tests['same_object_fraction']:.2f}")
    pt, rt = results["pool"]["times"], results["per_reset"]["times"]
    print(
        f"reset: per reset {rt['reset_ms']:.1f} ms; pool {pt['reset_warm_ms']:.1f} ms with its pools built "
        f"({pt['reset_ms']:.1f} ms on the first pass, which built {pt['pools_built']} pools or read them from disk)"
    )
    if args.json:
        write_figures(
            args.json, {"episodes": args.episodes, "tests": tests, "times": {m: results[m]["times"] for m in MODES}}
        )
    return 0
