"""``vpenv experiment clutter``: the paper's robot experiment (Sec. VI, Tables II-III) in simulation.

:func:`run_clutter` plays ``rounds`` rounds with each strategy (:mod:`vpenv.clutter`): round
``r`` has the same pile and the same kinematic error for every strategy (a paired design).
The work items are ``(strategy, round)`` pairs, run by any :class:`~vpenv.execution.Engine`;
each is seeded by the config and its round alone, so the records do not depend on the engine,
the number of workers or the order in which items finish.

Resuming: with ``records=PATH`` every finished round record is appended to the JSON-lines file
``PATH`` (:data:`RECORDS_FILE` in a run folder) as it comes back, in work-item order. Its first
line is the :class:`ClutterConfig` the records belong to; a later call with the same config
skips the ``(strategy, round)`` pairs already there and runs the rest, so a killed run loses
only the rounds that had not come back. A different config refuses (:class:`RecordsMismatch`)
instead of mixing rounds: remove the file or choose another folder. More rounds or other
strategies of the same config reuse what is there. The records returned are always the ones
read back from the file, so a resumed run gives the same results as an uninterrupted one.

Each worker process keeps its :class:`ClutterSession` in this module (``_SESSION``): the
engine's ``init(*initargs)`` returns nothing to the work function, so per-process state lives
in the job's module (:mod:`vpenv.execution`).

The tables, ``results.json``, the plots and the report are made from the records by
:mod:`vpenv.experiments.clutter_report`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vpenv.clutter import STRATEGIES, ClutterConfig, ClutterSession, parse_strategy
from vpenv.execution import Engine, as_engine
from vpenv.experiments.clutter_rounds import run_round

#: The records file of a run folder (module docstring).
RECORDS_FILE = "records.jsonl"
#: The ``kind`` of a records file's first line.
RECORDS_KIND = "vpenv clutter round records"

_SESSION: dict[str, Any] = {}


class RecordsMismatch(ValueError):
    """A records file holds the rounds of another config."""


def _start(config: ClutterConfig) -> None:
    """Per-process state: one :class:`ClutterSession` (evaluators, box map, object pool) and the
    family (category) of each pool object."""
    session = ClutterSession(config)
    _SESSION["session"] = session
    _SESSION["families"] = {m.name: m.category for m in session.pool}


def _round(item: tuple[str, int]) -> dict[str, Any]:
    strategy, round_index = item
    record = run_round(_SESSION["session"], strategy, round_index)
    return with_families(record, _SESSION["families"])


def with_families(record: dict[str, Any], families: Mapping[str, str]) -> dict[str, Any]:
    """``record`` with ``family`` (the pool category of the attempt's object: box, cylinder or
    other; ``None`` when no single object was aimed at) in each of its attempts."""
    for attempt in record.get("attempts", []):
        attempt["family"] = families.get(attempt.get("object") or "")
    return record


def pool_summary(config: ClutterConfig, opening: float | None = None) -> dict[str, Any]:
    """The pool ``config`` names (:func:`vpenv.clutter.rounds.make_pool`) and how much of it fits
    the hand: ``objects``, ``opening`` (m; default the robot's hand's), ``fit`` (objects whose
    :func:`~vpenv.sim.pile.middle_extent` is at most the opening: graspable across however they
    land), ``too_wide`` (the others' names) and ``families`` (objects per category). Raises the
    pool's ``ValueError`` (an object set that cannot be loaded, an empty split) and one when the
    pool has fewer objects than a pile."""
    from vpenv.clutter.rounds import make_pool
    from vpenv.robot import robot_hand
    from vpenv.sim.pile import middle_extent

    width = robot_hand(config.robot).max_aperture if opening is None else float(opening)
    pool = make_pool(config)
    if len(pool) < config.num_objects:
        raise ValueError(
            f"the pool has {len(pool)} object(s) ({config.objects or 'fitting pool'}, {config.split} split); "
            f"a pile of {config.num_objects} needs at least that many (lower --objects)"
        )
    wide = [m.name for m in pool if middle_extent(m) > width]
    families: dict[str, int] = {}
    for m in pool:
        families[m.category] = families.get(m.category, 0) + 1
    return {
        "objects": len(pool),
        "opening": width,
        "fit": len(pool) - len(wide),
        "too_wide": wide,
        "families": dict(sorted(families.items())),
    }


def work_items(strategies: Sequence[str], rounds: int, first_round: int = 0) -> list[tuple[str, int]]:
    """``(strategy, round)`` pairs, round by round (so paired rounds finish close together)."""
    for name in strategies:
        parse_strategy(name)
    if isinstance(rounds, bool) or int(rounds) != rounds or rounds < 1:
        raise ValueError(f"rounds must be a positive integer, got {rounds!r}")
    return [(name, r) for r in range(first_round, first_round + int(rounds)) for name in strategies]


# -- the records file --------------------------------------------------------------------------
def _plain(value: Any) -> Any:
    """``json.dumps`` fallback for numpy values."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON data")


def _dumps(value: Any) -> str:
    return json.dumps(value, default=_plain)


def _config_data(config: ClutterConfig) -> dict[str, Any]:
    """``config`` as it reads back from JSON (tuples as lists); the defaults of the options added
    later (``classifier``, ``box_map``: ``None``) are left out, so records files written before
    those options existed resume."""
    data = json.loads(_dumps(config.to_dict()))
    for name in ("classifier", "box_map"):
        if data.get(name, "") is None:
            del data[name]
    return data


def open_records(path: str | os.PathLike, config: ClutterConfig) -> dict[tuple[str, int], dict[str, Any]]:
    """The finished round records in the records file ``path``, by ``(strategy, round)``; the
    file is made (with ``config`` on its first line) when missing. A last line cut short by a
    kill is dropped from the file.

    Raises:
        RecordsMismatch: ``path`` holds the records of another config.
        OSError: the file (or its folder) cannot be made or read.
    """
    path = Path(path)
    want = _config_data(config)
    if not path.is_file() or path.stat().st_size == 0:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w") as fh:
            fh.write(_dumps({"kind": RECORDS_KIND, "config": want}) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        return {}
    raw = path.read_bytes()
    lines = raw.split(b"\n")
    try:
        head = json.loads(lines[0])
    except json.JSONDecodeError:
        head = {}
    if not isinstance(head, dict) or head.get("kind") != RECORDS_KIND:
        raise RecordsMismatch(f"{path} is not a clutter records file; remove it or choose another --out")
    if head.get("config") != want:
        have = head.get("config") or {}
        keys = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        raise RecordsMismatch(
            f"{path} holds the rounds of another config (it differs in {', '.join(keys)}); "
            "remove it or choose another --out"
        )
    done: dict[tuple[str, int], dict[str, Any]] = {}
    good = len(lines[0]) + 1
    for line in lines[1:]:
        if not line.strip():
            good += len(line) + 1
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:  # the write a kill cut short: it and anything after it go
            break
        done[(str(record["strategy"]), int(record["round"]))] = record
        good += len(line) + 1
    if good < len(raw):
        with open(path, "r+b") as fh:
            fh.truncate(good)
    return done


def append_record(path: str | os.PathLike, record: Mapping[str, Any]) -> dict[str, Any]:
    """Append ``record`` to the records file ``path`` (on disk before this returns); the record
    as it reads back."""
    line = _dumps(dict(record))
    with open(path, "a") as fh:
        fh.write(line + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    return json.loads(line)


# -- the rounds --------------------------------------------------------------------------------
def run_clutter(
    config: ClutterConfig,
    strategies: Sequence[str] = STRATEGIES,
    rounds: int = 20,
    engine: Engine | None = None,
    workers: int = 1,
    progress: bool = True,
    records: str | os.PathLike | None = None,
    stats: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Round records (:meth:`ClutterSession.run_round`, each attempt with its object's ``family``)
    of every strategy, in :func:`work_items` order. ``progress`` shows a tqdm bar of rounds with
    the attempts and the current success rate of each strategy. ``records``: the records file to
    resume from and append to (module docstring). ``stats`` (a dict) gets ``resumed`` (rounds
    read from the file) and ``played`` (rounds run now)."""
    items = work_items(strategies, rounds)
    done = {} if records is None else open_records(records, config)
    todo = [item for item in items if item not in done]
    if stats is not None:
        stats.update(resumed=len(items) - len(todo), played=len(todo))
    engine = as_engine(engine, workers)
    bar = None
    finished = [done[item] for item in items if item in done]
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(items), initial=len(finished), desc=f"clutter ({config.error})", unit="round")
    try:
        if todo:
            for record in engine.imap(_round, todo, init=_start, initargs=(config,)):
                if records is not None:
                    record = append_record(records, record)
                done[(record["strategy"], int(record["round"]))] = record
                finished.append(record)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(_postfix(finished, strategies))
    finally:
        if bar is not None:
            bar.close()
        if engine.in_process:
            _SESSION.clear()  # what this process built when it ran the rounds itself
    return [done[item] for item in items]


def _postfix(records: list[dict[str, Any]], strategies: Sequence[str]) -> str:
    parts = []
    for name in strategies:
        attempts = [a for r in records if r["strategy"] == name for a in r["attempts"] if a["executed"]]
        if attempts:
            rate = sum(a["success"] for a in attempts) / len(attempts)
            parts.append(f"{name}: {rate:.2f}/{len(attempts)}")
    return " ".join(parts)
