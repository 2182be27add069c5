"""``python -m vpenv.bench numerics-cost``: what the CPU-independent stream costs a step.

Runs seeded episodes of ``ViewpointGrasp-v0`` (a reset and one random legal view each) twice
over the same seeds (the first pass builds the target pools and caches), and on the second pass
times every outermost call into :mod:`vpenv.numerics` and, right after it, numpy's own
equivalent on the same arguments (``np.sin``, ``@``, ``np.linalg.eigh``, ...; the result is
discarded). It prints, side by side from one run:

* the share of reset + step time spent inside :mod:`vpenv.numerics` (what the CPU-independent
  functions cost, an upper bound on their price);
* the net cost: that time less what numpy's CPU-dependent functions take for the same calls, as
  a share of a reset + step without it;
* the per-function figures.

The wrappers are installed on the module for the run and removed after it.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from vpenv.bench._output import write_figures

NAME = "numerics-cost"
HELP = "the share of a step spent in vpenv.numerics, and the net cost over numpy's CPU-dependent equivalents"


def _transform(points: Any, pose: Any) -> Any:
    pose = np.asarray(pose)
    return np.asarray(points) @ pose[:3, :3].T + pose[:3, 3]


#: numpy's CPU-dependent equivalent of each timed function.
NUMPY_EQUIVALENTS: dict[str, Callable[..., Any]] = {
    "sin": np.sin,
    "cos": np.cos,
    "tan": np.tan,
    "arcsin": np.arcsin,
    "arccos": np.arccos,
    "arctan": np.arctan,
    "exp": np.exp,
    "tanh": np.tanh,
    "arctan2": np.arctan2,
    "matmul": np.matmul,
    "batched_matmul": np.matmul,
    "transform": _transform,
    "eigh3": lambda m, sweeps=5: np.linalg.eigh(m),
    "matvec": lambda a, v: np.asarray(a) @ np.asarray(v),
    "norm": lambda v: np.linalg.norm(v, axis=-1),
    "solve_spd": np.linalg.solve,
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=150, help="seeded episodes per pass (default: 150)")
    parser.add_argument("--object-set", default="boxes,cylinders")
    parser.add_argument("--seed", type=int, default=0, help="the first episode seed")
    parser.add_argument("--json", default=None, help="write the figures to this JSON file")


class _Timer:
    """Times the outermost calls of wrapped functions and of their numpy equivalents."""

    def __init__(self) -> None:
        # seconds: typeshed's Counter counts ints only
        self.inside: Counter[str] = Counter()
        self.numpy: Counter[str] = Counter()
        self.calls: Counter[str] = Counter()
        self.enabled = False
        self._depth = 0

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            if self._depth or not self.enabled:
                return fn(*args, **kwargs)
            self._depth += 1
            try:
                t0 = time.perf_counter()
                out = fn(*args, **kwargs)
                self.inside[name] += time.perf_counter() - t0  # type: ignore[assignment]
                self.calls[name] += 1
                equivalent = NUMPY_EQUIVALENTS.get(name)
                if equivalent is not None:
                    t0 = time.perf_counter()
                    with contextlib.suppress(Exception), np.errstate(all="ignore"):
                        equivalent(*args, **kwargs)
                    self.numpy[name] += time.perf_counter() - t0  # type: ignore[assignment]
                return out
            finally:
                self._depth -= 1

        return timed


@contextlib.contextmanager
def _timed_numerics(timer: _Timer) -> Iterator[None]:
    from vpenv import numerics

    saved = {name: getattr(numerics, name) for name in NUMPY_EQUIVALENTS}
    try:
        for name, fn in saved.items():
            setattr(numerics, name, timer.wrap(name, fn))
        yield
    finally:
        for name, fn in saved.items():
            setattr(numerics, name, fn)


def run(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import vpenv  # noqa: F401  (registers the env)

    timer = _Timer()
    total = 0.0
    with _timed_numerics(timer):
        env = gym.make("ViewpointGrasp-v0", object_set=args.object_set)
        try:
            for measured in (False, True):
                rng = np.random.default_rng(args.seed)
                timer.enabled = measured
                for i in range(args.episodes):
                    t0 = time.perf_counter()
                    obs, _ = env.reset(seed=args.seed + i)
                    env.step(int(rng.choice(np.flatnonzero(obs["action_mask"]))))
                    if measured:
                        total += time.perf_counter() - t0
        finally:
            env.close()
    n = args.episodes
    inside, numpy_time = sum(timer.inside.values()), sum(timer.numpy.values())
    net = inside - numpy_time
    figures = {
        "episodes": n,
        "object_set": args.object_set,
        "ms_per_episode": 1000 * total / n,
        "numerics_ms_per_episode": 1000 * inside / n,
        "numerics_share": inside / total,
        "numpy_equivalents_ms_per_episode": 1000 * numpy_time / n,
        "net_share": net / (total - inside + numpy_time),
        "functions": {
            k: {"calls": timer.calls[k] / n, "ms": 1000 * v / n, "numpy_ms": 1000 * timer.numpy[k] / n}
            for k, v in timer.inside.most_common()
        },
    }
    print(f"{n} episodes of {args.object_set} (reset + one view), second pass: {figures['ms_per_episode']:.1f} ms each")
    print(
        f"inside vpenv.numerics: {figures['numerics_ms_per_episode']:.2f} ms = {100 * figures['numerics_share']:.1f} % "
        f"of reset + step; numpy's equivalents of the same calls: {figures['numpy_equivalents_ms_per_episode']:.2f} ms"
    )
    print(f"net cost of the CPU-independent functions: {100 * figures['net_share']:.1f} % of a reset + step")
    for k, row in figures["functions"].items():
        print(f"  {k:15s} {row['ms']:7.3f} ms/episode ({row['calls']:5.1f} calls), numpy {row['numpy_ms']:7.3f} ms")
    if args.json:
        write_figures(args.json, figures)
    return 0
