"""The paper's robot experiment (Sec. VI) in simulation: clutter rounds with the Panda.

* :mod:`vpenv.clutter.world`: one round's world (pile, arm, wrist camera with the error model),
  perception with misregistration, physical execution and the exact failure attribution.
* :mod:`vpenv.clutter.strategy`: views 1 (random), 2 (smart), 3 (alignment), the target rule
  and the strategies 1-2-3, 1-2, 1-3, 1.
* :mod:`vpenv.clutter.rounds`: :class:`ClutterConfig`, the rounds and their stop rules.
"""

from vpenv.clutter.rounds import ClutterConfig, ClutterSession, attempt_record
from vpenv.clutter.strategy import STRATEGIES, StrategyParams, StrategyRunner, parse_strategy, target_utility
from vpenv.clutter.world import FAILURE_TYPES, OTHER_CAUSES, Attempt, ClutterWorld, View, attribute_failure

__all__ = [
    "FAILURE_TYPES",
    "OTHER_CAUSES",
    "STRATEGIES",
    "Attempt",
    "ClutterConfig",
    "ClutterSession",
    "ClutterWorld",
    "StrategyParams",
    "StrategyRunner",
    "View",
    "attempt_record",
    "attribute_failure",
    "parse_strategy",
    "target_utility",
]
