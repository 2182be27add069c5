"""The paired bootstrap over rounds (vpenv.experiments.paired): intervals, clustering, the seed,
the verdicts, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from vpenv.experiments.paired import (
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    Verdict,
    combined_verdict,
    paired_difference,
    verdict,
)


def _rounds(rng, rates, n):
    """Per round ``n`` attempts with the round's success rate ``rates[r]``: (events, attempts)."""
    k = rng.binomial(n, rates)
    return k, np.full(len(rates), n)


def test_identical_strategies_give_an_interval_around_zero():
    rng = np.random.default_rng(3)
    k, n = _rounds(rng, rng.uniform(0.2, 0.8, 16), 14)
    same = paired_difference(k, n, k, n)
    assert same.estimate == 0.0 and same.ci95 == (0.0, 0.0)  # every draw: the same rounds for both
    assert same.verdict(1) is Verdict.NOT_RESOLVED and same.verdict(-1) is Verdict.NOT_RESOLVED
    # exchangeable strategies: B plays A's outcomes of the mirrored round, A plays B's (same pooled rate)
    kb, nb = k[::-1], n[::-1]
    d = paired_difference(k, n, kb, nb)
    lo, hi = d.ci95
    assert d.estimate == 0.0 and lo < 0.0 < hi
    assert abs(lo + hi) < 0.15 * (hi - lo)  # symmetric-ish about 0
    assert d.resamples == BOOTSTRAP_RESAMPLES and d.seed == BOOTSTRAP_SEED and d.method == "percentile"


def test_success_in_every_round_against_failure_in_every_round():
    n = np.array([12, 9, 15, 10, 11, 8])
    d = paired_difference(n, n, np.zeros(6, int), n)
    assert d.estimate == 1.0 and d.ci95 == (1.0, 1.0)
    assert d.verdict(1) is Verdict.REPRODUCES and d.verdict(-1) is Verdict.OPPOSITE
    assert (d.rounds, d.events_a, d.attempts_a, d.events_b, d.attempts_b) == (6, 65, 65, 0, 65)
    # mostly but not always: still excludes 0
    ka = n - np.array([1, 0, 2, 1, 0, 1])
    kb = np.array([1, 0, 2, 0, 1, 1])
    d = paired_difference(ka, n, kb, n)
    assert d.ci95[0] > 0.5 and d.verdict(1) is Verdict.REPRODUCES


def test_the_rounds_are_resampled_not_the_attempts():
    """Strongly clustered outcomes: a round is all successes or all failures. Treating the attempts
    as independent (each attempt a cluster of its own) gives a far narrower interval; the round
    bootstrap's width is that of the spread of the per-round differences."""
    rounds, per = 20, 20
    rng = np.random.default_rng(11)
    a_ok = rng.permutation(np.repeat([1, 0], rounds // 2))
    b_ok = rng.permutation(np.repeat([1, 0], rounds // 2))
    n = np.full(rounds, per)
    by_round = paired_difference(a_ok * per, n, b_ok * per, n)
    a_att, b_att = np.repeat(a_ok, per), np.repeat(b_ok, per)
    one = np.ones(rounds * per, int)
    by_attempt = paired_difference(a_att, one, b_att, one)
    assert by_round.estimate == by_attempt.estimate
    width_round = by_round.ci95[1] - by_round.ci95[0]
    width_attempt = by_attempt.ci95[1] - by_attempt.ci95[0]
    assert width_round > 3.0 * width_attempt
    # equal attempts per round: the pooled difference is the mean of the per-round differences, so
    # the interval is about 2 x 1.96 standard errors of that mean over rounds
    d = a_ok.astype(float) - b_ok
    expected = 2 * 1.959964 * d.std() / np.sqrt(rounds)
    assert width_round == pytest.approx(expected, rel=0.15)
    assert width_round > 0.4


def test_the_seed_makes_it_reproducible():
    rng = np.random.default_rng(5)
    ka, n = _rounds(rng, rng.uniform(0.3, 0.7, 12), 10)
    kb, _ = _rounds(rng, rng.uniform(0.3, 0.7, 12), 10)
    first = paired_difference(ka, n, kb, n, seed=7, resamples=2000)
    assert paired_difference(ka, n, kb, n, seed=7, resamples=2000) == first
    other = paired_difference(ka, n, kb, n, seed=8, resamples=2000)
    assert other.ci95 != first.ci95 and other.estimate == first.estimate and other.seed == 8


def test_one_round_is_vacuous_and_empty_draws_are_left_out():
    one = paired_difference([5], [6], [1], [6])
    assert one.ci95 == (-1.0, 1.0) and one.verdict(1) is Verdict.NOT_RESOLVED
    # B attempts only in round 0: draws without round 0 have no rate for B and are left out
    d = paired_difference([3, 4, 5], [5, 5, 5], [2, 0, 0], [4, 0, 0], resamples=1000)
    assert 0 < d.resamples < 1000 and d.rounds == 3


@pytest.mark.parametrize(
    "ci, direction, expected",
    [
        ((0.01, 0.2), 1, Verdict.REPRODUCES),
        ((-0.2, -0.01), -1, Verdict.REPRODUCES),
        ((-0.2, -0.01), 1, Verdict.OPPOSITE),
        ((0.01, 0.2), -1, Verdict.OPPOSITE),
        ((-0.05, 0.1), 1, Verdict.NOT_RESOLVED),
        ((-0.05, 0.1), -1, Verdict.NOT_RESOLVED),
        ((0.0, 0.1), 1, Verdict.NOT_RESOLVED),  # touching 0 is not excluding it
        ((1e-17, 0.1), 1, Verdict.NOT_RESOLVED),  # within the margin of 0
        ((-0.1, 0.0), -1, Verdict.NOT_RESOLVED),
    ],
)
def test_verdict_mapping(ci, direction, expected):
    assert verdict(ci, direction) is expected
    assert str(expected) == expected.value


def test_combined_verdict():
    r, o, n = Verdict.REPRODUCES, Verdict.OPPOSITE, Verdict.NOT_RESOLVED
    assert combined_verdict([r, r, r]) is r
    assert combined_verdict([r, n, r]) is n
    assert combined_verdict([r, o, n]) is o
    with pytest.raises(ValueError):
        combined_verdict([])


@pytest.mark.parametrize(
    "args, kwargs",
    [
        (([1, 2], [2, 2], [1], [2]), {}),  # lengths differ
        (([], [], [], []), {}),  # no rounds
        (([3, 1], [2, 2], [1, 1], [2, 2]), {}),  # events above attempts
        (([-1, 1], [2, 2], [1, 1], [2, 2]), {}),
        (([0.5, 1], [2, 2], [1, 1], [2, 2]), {}),  # not an integer
        (([0, 0], [0, 0], [1, 1], [2, 2]), {}),  # no attempt of A
        (([1, 1], [2, 2], [1, 1], [2, 2]), {"resamples": 0}),
        (([1, 1], [2, 2], [1, 1], [2, 2]), {"confidence": 1.0}),
    ],
)
def test_bad_input_raises(args, kwargs):
    with pytest.raises(ValueError):
        paired_difference(*args, **kwargs)


def test_bad_verdict_input_raises():
    for ci, direction in (((0.1, 0.2), 0), ((0.1, 0.2), True), ((0.3, 0.2), 1), ((float("nan"), 0.2), 1)):
        with pytest.raises(ValueError):
            verdict(ci, direction)
