"""The clutter experiment's rounds as episodes of ``ViewpointGraspClutter-v0``.

:func:`run_round` plays :meth:`ClutterSession.run_round` with :class:`EnvPlayer`: each attempt of
a round is one episode of the env (:mod:`vpenv.envs.clutter_env`) on the round's pile, played by
the strategy's :class:`~vpenv.policies.clutter.StrategyPolicy` (as VGN's clutter-removal loop
drives its simulation): the round begins with :meth:`~ViewpointGraspClutterEnv.begin_round`
(the pile poured), every attempt ``k`` resets with ``options={"round": r, "continue": True,
"rng": default_rng([seed, r, k])}`` and steps the policy's actions to execute. The round records
and stop rules are :meth:`ClutterSession.run_round`'s, so the experiment's tables are what the env
gives. The env of a strategy has exactly that strategy's later steps as candidates (no
direction views), its view 1 the strategy's first step.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np

from vpenv.clutter import ClutterSession, ClutterWorld
from vpenv.clutter.steps import DEFAULT_STEPS, strategy_steps
from vpenv.clutter.strategy import AttemptPlan, ViewRecord
from vpenv.envs.clutter_env import ViewpointGraspClutterEnv
from vpenv.policies.clutter import StrategyPolicy


class EnvPlayer:
    """A :class:`~vpenv.clutter.rounds.RoundPlayer` that plays attempts as env episodes (module
    docstring); one env per distinct strategy of the session, kept for its rounds.

    Args:
        session: the session whose evaluators, map and pool the envs share.
        registry: the step registry (default :data:`~vpenv.clutter.steps.DEFAULT_STEPS`).
    """

    def __init__(self, session: ClutterSession, registry=None) -> None:
        self.session = session
        self.registry = registry
        self._envs: dict[tuple[str, ...], ViewpointGraspClutterEnv] = {}
        self._strategy: tuple[str, ...] | None = None

    def env(self, strategy: str) -> ViewpointGraspClutterEnv:
        """The env that plays ``strategy``."""
        steps = strategy_steps(strategy, DEFAULT_STEPS if self.registry is None else self.registry)
        env = self._envs.get(steps)
        if env is None:
            env = ViewpointGraspClutterEnv(
                clutter=self.session.config,
                session=self.session,
                registry=self.registry,
                num_views=0,
                steps=tuple(dict.fromkeys(steps[1:])),
                first=steps[0],
                max_views=len(steps),
            )
            self._envs[steps] = env
        return env

    @contextlib.contextmanager
    def open_round(self, session: ClutterSession, strategy: str, round_index: int) -> Iterator[ClutterWorld]:
        env = self.env(strategy)
        world = env.begin_round(round_index)
        try:
            yield world
        finally:
            if env.world is not None:
                env.world.close()
                env.world = None

    def attempt(self, world: ClutterWorld, strategy: str, rng: np.random.Generator) -> tuple[AttemptPlan, Any]:
        """One episode on ``world``'s pile: ``(plan, attempt or None)``."""
        env = self.env(strategy)
        if env.world is not world:
            raise RuntimeError("the env plays another world than the round's")
        steps = strategy_steps(strategy, env.registry)
        policy = StrategyPolicy(steps[1:], env.candidate_names, strategy)
        obs, info = env.reset(options={"round": env._round, "continue": True, "rng": rng})
        policy.reset()
        while True:
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            if terminated or truncated:
                break
        assert env.last_plan is not None  # the episode is over
        plan = _merged_plan(env.last_plan, steps, env.registry, env.runner.params)
        return plan, (None if info.get("no_grasp") or env.last_attempt is None else env.last_attempt)


def _merged_plan(plan: AttemptPlan, steps: tuple[str, ...], registry, params) -> AttemptPlan:
    """``plan`` with a not-reachable record for every later step the policy skipped (its camera
    pose masked), in the strategy's order, and the fallback in that order."""
    records = list(plan.views)
    if not records or not records[0].chosen:  # no target: the later steps never ran
        return plan
    taken = records[1:]
    merged = [records[0]]
    for name in steps[1:]:
        if taken and taken[0].step == name:
            merged.append(taken.pop(0))
        else:
            merged.append(ViewRecord(registry[name](params).number, False, step=name))
    fallback = [r.view for r in merged[1:] if not r.chosen]
    return AttemptPlan(plan.grasp, plan.view, merged, fallback, plan.ms)


def run_round(session: ClutterSession, strategy: str, round_index: int, progress=None) -> dict[str, Any]:
    """Round ``round_index`` of ``strategy`` played through the env (:meth:`ClutterSession.run_round`)."""
    player = session.player
    if not isinstance(player, EnvPlayer):
        player = session.player = EnvPlayer(session)
    return session.run_round(strategy, round_index, progress, player=player)


__all__ = ["EnvPlayer", "run_round"]
