"""Paired differences of rates between two strategies, with a bootstrap over rounds.

The clutter experiment is paired: round ``r`` has the same pile and the same kinematic error for
every strategy, and the attempts within a round are not independent (they share the pile, the
error and what earlier attempts left behind). A rate is pooled over rounds, ``sum k_r / sum n_r``
(``k_r`` events, e.g. successes or ``fk`` failures, among the ``n_r`` executed attempts of round
``r``), and the difference between strategies A and B is ``rate_A - rate_B`` on the rounds both
played.

:func:`paired_difference` gives that difference with a percentile bootstrap interval that
resamples *rounds* with replacement (rounds are the clusters), the same resampled round indices
for A and B (paired): ``resamples`` draws of ``R`` round indices from
``numpy.random.default_rng(seed)``; per draw, the difference of the two pooled rates over the
drawn rounds; the interval is the 2.5 % and 97.5 % percentiles (numpy's linear interpolation)
of those differences. A draw in which one strategy has no attempt at all has no difference and
is left out (``PairedDifference.resamples`` counts the draws kept). One round gives the vacuous
interval ``(-1, 1)`` (a single cluster says nothing about the spread between rounds); a few
rounds give a percentile interval that is too narrow, so a verdict wants many.

Determinism: every per-draw statistic is a quotient of integer sums (exact sums, one correctly
rounded division per rate, one subtraction), so the same seed gives the same bits on any CPU
with the same numpy; the verdicts compare the interval's ends with 0 with a margin of
:data:`ZERO_MARGIN`, far below the smallest non-zero difference two such rates can have.

:class:`Verdict` is what a paper's claim "A above B" (``direction=+1``) or "A below B"
(``direction=-1``) gets from such an interval: ``reproduces`` (the interval excludes 0 on the
paper's side), ``opposite`` (it excludes 0 on the other side), ``not resolved`` (it contains 0).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

#: Bootstrap draws per interval.
BOOTSTRAP_RESAMPLES = 10_000
#: Seed of ``numpy.random.default_rng`` for every interval (each interval starts from it).
BOOTSTRAP_SEED = 0
#: Confidence level of the interval (percentiles ``(1 - c) / 2`` and ``(1 + c) / 2``).
CONFIDENCE = 0.95
#: The bootstrap method (percentile interval).
METHOD = "percentile"
#: An interval end within this of 0 counts as 0 (two pooled rates of at most 10^5 attempts each
#: differ by at least 10^-10 when they differ at all).
ZERO_MARGIN = 1e-12


class Verdict(str, Enum):
    """A paper's directional claim judged by a 95 % interval of the measured difference."""

    REPRODUCES = "reproduces"
    OPPOSITE = "opposite"
    NOT_RESOLVED = "not resolved"

    def __str__(self) -> str:
        return self.value


def verdict(ci: tuple[float, float] | list[float], direction: int) -> Verdict:
    """The verdict of the claim "the difference is positive" (``direction=+1``) or "negative"
    (``direction=-1``) from its interval ``ci = (lo, hi)``: :class:`Verdict` (ends within
    :data:`ZERO_MARGIN` of 0 count as 0, so an interval touching 0 is not resolved)."""
    if direction not in (1, -1) or isinstance(direction, bool):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}")
    lo, hi = float(ci[0]), float(ci[1])
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo > hi:
        raise ValueError(f"need a finite interval with lo <= hi, got {ci!r}")
    if lo > ZERO_MARGIN:
        side = 1
    elif hi < -ZERO_MARGIN:
        side = -1
    else:
        return Verdict.NOT_RESOLVED
    return Verdict.REPRODUCES if side == direction else Verdict.OPPOSITE


def combined_verdict(verdicts: Iterable[Verdict]) -> Verdict:
    """One verdict of a claim made of several (e.g. "A above each of B, C, D"): ``opposite`` when
    any part is, ``reproduces`` when every part does, else ``not resolved``. The parts' intervals
    are 95 % each, not simultaneous."""
    parts = list(verdicts)
    if not parts:
        raise ValueError("a combined verdict needs at least one part")
    if Verdict.OPPOSITE in parts:
        return Verdict.OPPOSITE
    return Verdict.REPRODUCES if all(v is Verdict.REPRODUCES for v in parts) else Verdict.NOT_RESOLVED


@dataclass(frozen=True)
class PairedDifference:
    """``rate_A - rate_B`` pooled over the rounds both strategies played, and its bootstrap interval.

    Attributes:
        estimate: the difference on all the rounds used.
        ci95: ``(lo, hi)``, the percentile bootstrap interval at :data:`CONFIDENCE`.
        rounds: rounds used (the clusters resampled).
        events_a, attempts_a, events_b, attempts_b: the pooled counts behind the two rates.
        resamples: bootstrap draws kept (those in which both strategies had an attempt).
        seed: the ``default_rng`` seed of the draws.
        method: ``"percentile"``.
    """

    estimate: float
    ci95: tuple[float, float]
    rounds: int
    events_a: int
    attempts_a: int
    events_b: int
    attempts_b: int
    resamples: int
    seed: int
    method: str = METHOD

    def verdict(self, direction: int) -> Verdict:
        """:func:`verdict` of this interval for the claim's ``direction`` (+1: A above B)."""
        return verdict(self.ci95, direction)

    def to_dict(self) -> dict[str, Any]:
        """The JSON-able fields."""
        return {
            "estimate": self.estimate,
            "ci95": list(self.ci95),
            "rounds": self.rounds,
            "events_a": self.events_a,
            "attempts_a": self.attempts_a,
            "events_b": self.events_b,
            "attempts_b": self.attempts_b,
            "resamples": self.resamples,
            "seed": self.seed,
            "method": self.method,
        }


def _counts(values: ArrayLike, name: str) -> np.ndarray:
    x = np.asarray(values)
    if x.ndim != 1:
        raise ValueError(f"{name} must be one count per round, got shape {x.shape}")
    if x.size and (x.dtype == bool or not np.all(np.isfinite(x.astype(np.float64))) or np.any(x != np.round(x))):
        raise ValueError(f"{name} must hold non-negative integers")
    x = x.astype(np.int64)
    if np.any(x < 0):
        raise ValueError(f"{name} must hold non-negative integers")
    return x


def paired_difference(
    events_a: ArrayLike,
    attempts_a: ArrayLike,
    events_b: ArrayLike,
    attempts_b: ArrayLike,
    *,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    confidence: float = CONFIDENCE,
) -> PairedDifference:
    """``sum(events_a) / sum(attempts_a) - sum(events_b) / sum(attempts_b)`` with its percentile
    bootstrap interval over rounds (module docstring). Each argument holds one count per round,
    round ``i`` the same round for A and B. Counts that are not non-negative integers, events above
    attempts, lengths that differ, no rounds, or a strategy without any attempt raise
    ``ValueError``."""
    ka, na = _counts(events_a, "events_a"), _counts(attempts_a, "attempts_a")
    kb, nb = _counts(events_b, "events_b"), _counts(attempts_b, "attempts_b")
    if not (ka.size == na.size == kb.size == nb.size):
        raise ValueError(
            f"need one count per round for both strategies, got {ka.size}, {na.size}, {kb.size}, {nb.size}"
        )
    if ka.size == 0:
        raise ValueError("a paired difference needs at least one round")
    if np.any(ka > na) or np.any(kb > nb):
        raise ValueError("events cannot exceed attempts in a round")
    if na.sum() == 0 or nb.sum() == 0:
        raise ValueError("each strategy needs at least one attempt for a rate")
    if isinstance(resamples, bool) or int(resamples) != resamples or resamples < 1:
        raise ValueError(f"resamples must be a positive integer, got {resamples!r}")
    if not 0.0 < float(confidence) < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    estimate = float(ka.sum() / na.sum() - kb.sum() / nb.sum())
    counts: dict[str, Any] = dict(
        rounds=int(ka.size),
        events_a=int(ka.sum()),
        attempts_a=int(na.sum()),
        events_b=int(kb.sum()),
        attempts_b=int(nb.sum()),
        seed=int(seed),
    )
    if ka.size == 1:  # one cluster: nothing to tell its spread by
        return PairedDifference(estimate=estimate, ci95=(-1.0, 1.0), resamples=0, **counts)
    rng = np.random.default_rng(int(seed))
    idx = rng.integers(0, ka.size, size=(int(resamples), ka.size))
    sa, ta, sb, tb = (v[idx].sum(axis=1) for v in (ka, na, kb, nb))  # exact integer sums
    kept = (ta > 0) & (tb > 0)
    if not kept.any():
        raise ValueError("no bootstrap draw had attempts of both strategies")
    diffs = sa[kept] / ta[kept] - sb[kept] / tb[kept]
    tail = 100.0 * (1.0 - float(confidence)) / 2.0
    lo, hi = np.percentile(diffs, [tail, 100.0 - tail])
    return PairedDifference(estimate=estimate, ci95=(float(lo), float(hi)), resamples=int(kept.sum()), **counts)
