"""``vpenv experiment clutter``: the paper's robot experiment (Sec. VI, Tables II-III) in simulation.

:func:`run_clutter` plays ``rounds`` rounds with each strategy (:mod:`vpenv.clutter`): round
``r`` has the same pile and the same kinematic error for every strategy (a paired design).
The work items are ``(strategy, round)`` pairs, run by any :class:`~vpenv.execution.Engine`;
each is seeded by the config and its round alone, so the records do not depend on the engine,
the number of workers or the order in which items finish.

The tables, ``results.json``, the plots and the report are made from the records by
:mod:`vpenv.experiments.clutter_report`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from vpenv.clutter import STRATEGIES, ClutterConfig, ClutterSession, parse_strategy
from vpenv.execution import Engine, as_engine

_SESSION: dict[str, ClutterSession] = {}


def _start(config: ClutterConfig) -> None:
    """Per-process state: one :class:`ClutterSession` (evaluators, box map, object pool)."""
    _SESSION["session"] = ClutterSession(config)


def _round(item: tuple[str, int]) -> dict[str, Any]:
    strategy, round_index = item
    return _SESSION["session"].run_round(strategy, round_index)


def work_items(strategies: Sequence[str], rounds: int, first_round: int = 0) -> list[tuple[str, int]]:
    """``(strategy, round)`` pairs, round by round (so paired rounds finish close together)."""
    for name in strategies:
        parse_strategy(name)
    if isinstance(rounds, bool) or int(rounds) != rounds or rounds < 1:
        raise ValueError(f"rounds must be a positive integer, got {rounds!r}")
    return [(name, r) for r in range(first_round, first_round + int(rounds)) for name in strategies]


def run_clutter(
    config: ClutterConfig,
    strategies: Sequence[str] = STRATEGIES,
    rounds: int = 20,
    engine: Engine | None = None,
    workers: int = 1,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Round records (:meth:`ClutterSession.run_round`) of every strategy, in
    :func:`work_items` order. ``progress`` shows a tqdm bar of rounds with the attempts and the
    current success rate of each strategy."""
    items = work_items(strategies, rounds)
    engine = as_engine(engine, workers)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(items), desc=f"clutter ({config.error})", unit="round")
    records: list[dict[str, Any]] = []
    try:
        for record in engine.imap(_round, items, init=_start, initargs=(config,)):
            records.append(record)
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(_postfix(records, strategies))
    finally:
        if bar is not None:
            bar.close()
    return records


def _postfix(records: list[dict[str, Any]], strategies: Sequence[str]) -> str:
    parts = []
    for name in strategies:
        attempts = [a for r in records if r["strategy"] == name for a in r["attempts"] if a["executed"]]
        if attempts:
            rate = sum(a["success"] for a in attempts) / len(attempts)
            parts.append(f"{name}: {rate:.2f}/{len(attempts)}")
    return " ".join(parts)
