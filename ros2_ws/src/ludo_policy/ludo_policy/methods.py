"""The one registry of policy method names: the CLI choices, the evaluator, the policy node and
the benchmark all read it.

``build_policy(method, tables, config)`` turns a name into a policy object with the evaluator's
``reset``/``act`` protocol (``ludo_policy.evaluate.Policy``). Learned methods are trained with
``ludo policy train --method NAME`` and evaluated from their run directory (``--policy RUN/``).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Method:
    name: str
    kind: str          # 'heuristic' | 'reference' (privileged) | 'learned'
    summary: str


HEURISTICS: tuple[Method, ...] = (
    Method('passive', 'heuristic', 'stop at once: classify the first view'),
    Method('random', 'heuristic', 'uniform over the 7*A actions (unmasked ones with --oob mask)'),
    Method('forward', 'heuristic', 'north by 1 unit until T_max'),
    Method('oracle', 'reference', 'exact DP over the cached predictions: an upper bound no policy reaches'),
)
HEURISTIC_NAMES: tuple[str, ...] = tuple(m.name for m in HEURISTICS)


def build_policy(method: str, tables: Any, config: Any) -> tuple[Any, dict[str, Any]]:
    """The policy object for a method name on these tables, plus extra numbers to report."""
    builder = _BUILDERS.get(method)
    if builder is None:
        raise ValueError(f'unknown method {method!r}; known: {", ".join(HEURISTIC_NAMES)}')
    return builder(tables, config)


def _passive(tables: Any, config: Any):
    from ludo_policy.heuristics import PassivePolicy
    return PassivePolicy(config.max_range), {}


def _random(tables: Any, config: Any):
    from ludo_policy.heuristics import RandomPolicy
    return RandomPolicy(config.max_range, config.oob == 'mask'), {}


def _forward(tables: Any, config: Any):
    from ludo_policy.heuristics import ForwardPolicy
    return ForwardPolicy(config.max_range, config.oob == 'mask'), {}


def _oracle(tables: Any, config: Any):
    from ludo_policy.oracle import OraclePolicy, solve
    from ludo_sim.aod.core import Dynamics
    dynamics = Dynamics(tables, config)
    plan = solve(dynamics)
    return OraclePolicy(plan), {'expected_return': plan.expected_return(dynamics)}


_BUILDERS: dict[str, Callable[[Any, Any], tuple[Any, dict[str, Any]]]] = {
    'passive': _passive, 'random': _random, 'forward': _forward, 'oracle': _oracle,
}
