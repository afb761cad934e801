"""The one registry of policy method names: the CLI choices, the evaluator, the policy node and
the benchmark all read it.

``build_policy(method, tables, config, train_tables=None)`` turns a heuristic or reference name
into a policy object with the evaluator's ``reset``/``act`` protocol
(``ludo_policy.evaluate.Policy``); a trained one is loaded from its run directory by
``ludo_policy.trained.load_run_policy`` (the registry does not import the learners).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Method:
    name: str
    kind: str  # 'heuristic' | 'reference' (privileged or tuned) | 'learned'
    summary: str
    # built from the train part's tables whatever part it acts on (build_policy's train_tables)
    tuned_on_train: bool = False


# the SB3 rows and the LearnerConfig fields each sets on the shared budget: '+conf' also
# observes the classifier's confidence, the input the '+conf' learners get (a like-for-like row)
SB3_METHODS: dict[str, dict[str, Any]] = {
    'sb3-dqn': {},
    'sb3-dqn+conf': {'confidence_input': True},
}


def learner_base(method: str) -> tuple[str, dict[str, Any]]:
    """(LearnerConfig variant, fields to set) a method's budget config is built from: an SB3 row
    takes MAP's budget plus its own fields (``sb3_baseline.sb3_settings`` reads the budget), any
    other its own variant."""
    return ('map', SB3_METHODS[method]) if method in SB3_METHODS else (method, {})


def run_config(method: str, config: str, **fields: Any):
    """The LearnerConfig a run of ``method`` trains with (a learner, or an SB3 row on MAP's
    budget plus its own fields), under the named budget; ``method`` is the row's own name.
    Torch-free (here, not in ``sb3_baseline``): the benchmark hashes every cell's config with
    it before any cell runs, and importing SB3 for that cost its parent ~3.5 s."""
    from ludo_policy.learners.config import make_config

    base, own = learner_base(method)
    cfg = make_config(base, config, **fields, **own)
    return cfg if base == method else cfg.with_overrides({'method': method})


def _learned() -> tuple[Method, ...]:
    from ludo_policy.learners.config import PAPER_METHODS, VARIANTS

    rows = [
        Method(
            name,
            'learned',
            'paper method'
            if name in PAPER_METHODS
            else 'paper method + Double DQN targets and stop counterfactuals (not in the paper)'
            if name.endswith('+value-fixes')
            else 'paper method + the value fixes + the classifier confidence as an input '
            '(not in the paper)'
            if name.endswith('+value-fixes+conf')
            else 'world-model / ablation variant',
        )
        for name in VARIANTS
    ]
    return (
        *rows,
        Method('sb3-dqn', 'learned', 'Stable-Baselines3 DQN on the flat Discrete(7*A) env'),
        Method(
            'sb3-dqn+conf',
            'learned',
            'the same, also observing the classifier confidence (as the +conf learners)',
        ),
    )


HEURISTICS: tuple[Method, ...] = (
    Method('passive', 'heuristic', 'stop at once: classify the first view'),
    Method('random', 'heuristic', 'uniform over the 7*A actions (unmasked ones with --oob mask)'),
    Method('forward', 'heuristic', 'north by 1 unit until T_max'),
    Method(
        'confident-stop',
        'reference',
        'stop once classifier confidence >= tau (tau tuned on train envs), '
        'else a random in-bounds move',
        tuned_on_train=True,
    ),
    Method(
        'clear-view',
        'reference',
        'knows occlusion labels: shortest path to the nearest least-occluded view',
    ),
    Method(
        'fitted-q',
        'reference',
        'fitted Q iteration on every transition of the train tables (memoryless network on '
        'the current view, fitted at its first evaluation, ~30 s on the mini world, then '
        'kept beside the cache)',
        tuned_on_train=True,
    ),
    Method(
        'oracle',
        'reference',
        'exact DP over the cached predictions: an upper bound no policy reaches',
    ),
)
HEURISTIC_NAMES: tuple[str, ...] = tuple(m.name for m in HEURISTICS)
TRAIN_TUNED_NAMES: frozenset[str] = frozenset(m.name for m in HEURISTICS if m.tuned_on_train)
LEARNED: tuple[Method, ...] = _learned()
LEARNED_NAMES: tuple[str, ...] = tuple(m.name for m in LEARNED)
ALL_METHODS: tuple[Method, ...] = (*HEURISTICS, *LEARNED)


def build_policy(
    method: str, tables: Any, config: Any, train_tables: Any = None, seed: int = 0
) -> tuple[Any, dict[str, Any]]:
    """The policy object for a heuristic/reference
    name on these tables, plus extra numbers to report.

    ``train_tables``: where a method tunes or fits something (``TRAIN_TUNED_NAMES``:
    confident-stop's tau, fitted-q's networks), it does so there, never on ``tables`` unless
    they are the train tables themselves. ``seed``: of what a method fits (fitted-q's networks;
    every caller passes its evaluation seed, so one seed is one policy on every path).
    """
    builder = _BUILDERS.get(method)
    if builder is None:
        hint = (
            f'; {method!r} is learned: train it with `ludo policy train --method {method}` and '
            f'evaluate the run with --policy RUN/'
            if method in LEARNED_NAMES
            else ''
        )
        raise ValueError(f'unknown method {method!r}; known: {", ".join(HEURISTIC_NAMES)}{hint}')
    return builder(tables, config, train_tables if train_tables is not None else tables, seed)


def train_tables_for(
    method: str, artifacts: str, split: int, part: str, tables_dir: str = ''
) -> dict[str, Any]:
    """``train_tables=`` for ``build_policy`` where a process serving ``part`` of a split (the
    policy node, ``ludo run``'s own evaluation) needs the train part: the method is tuned on it
    (``TRAIN_TUNED_NAMES``, as ``ludo policy eval`` tunes them); {} otherwise, or when the tables
    come from a directory of their own (``tables_dir``) or the train cache is not there."""
    if method not in TRAIN_TUNED_NAMES or tables_dir or part == 'train':
        return {}
    from ludo_sim.aod.tables import load_tables

    try:
        return {'train_tables': load_tables(artifacts, split, 'train')}
    except FileNotFoundError:
        return {}


def _passive(tables: Any, config: Any, train_tables: Any, seed: int):
    from ludo_policy.heuristics import PassivePolicy

    return PassivePolicy(config.max_range), {}


def _random(tables: Any, config: Any, train_tables: Any, seed: int):
    from ludo_policy.heuristics import RandomPolicy

    return RandomPolicy(config.max_range, config.oob == 'mask'), {}


def _forward(tables: Any, config: Any, train_tables: Any, seed: int):
    from ludo_policy.heuristics import ForwardPolicy

    return ForwardPolicy(config.max_range, config.oob == 'mask'), {}


def _oracle(tables: Any, config: Any, train_tables: Any, seed: int):
    from ludo_policy.oracle import OraclePolicy, solve
    from ludo_sim.aod.core import Dynamics

    dynamics = Dynamics(tables, config)
    plan = solve(dynamics)
    return OraclePolicy(plan), {'expected_return': plan.expected_return(dynamics)}


def _confident_stop(tables: Any, config: Any, train_tables: Any, seed: int):
    from ludo_policy.references import ConfidentStopPolicy, tune_confident_stop

    tau, sweep = tune_confident_stop(train_tables, config)
    return ConfidentStopPolicy(tables.confidence, tau, config.max_range), {
        'tau': tau,
        'tau_sweep_train_return': sweep,
    }


def _fitted_q(tables: Any, config: Any, train_tables: Any, seed: int):
    from ludo_policy.fitted_q import FittedQConfig, fitted_q_policy

    return fitted_q_policy(tables, config, train_tables, FittedQConfig(seed=seed))


def _clear_view(tables: Any, config: Any, train_tables: Any, seed: int):
    from ludo_policy.references import clear_view_policy

    return clear_view_policy(tables, config)


_BUILDERS: dict[str, Callable[[Any, Any, Any, int], tuple[Any, dict[str, Any]]]] = {
    'passive': _passive,
    'random': _random,
    'forward': _forward,
    'oracle': _oracle,
    'confident-stop': _confident_stop,
    'clear-view': _clear_view,
    'fitted-q': _fitted_q,
}
