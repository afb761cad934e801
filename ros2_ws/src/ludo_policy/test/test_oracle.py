"""The oracle: equals brute-force enumeration on a tiny grid and bounds every heuristic."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ludo_policy.evaluate import evaluate
from ludo_policy.heuristics import ForwardPolicy, PassivePolicy, RandomPolicy
from ludo_policy.oracle import OraclePolicy, solve
from ludo_sim.aod.core import AODCore, Dynamics, EnvConfig
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.aod.testing import TINY_GRID, hand_tables, view
from ludo_sim.grid import GridSpec


def brute_force(tables, config, env, start):
    """Best discounted return over every action sequence
    of at most T_max decisions, by simulation."""
    core = AODCore(tables, config, seed=0)
    k = config.num_actions
    best = -np.inf
    for seq in itertools.product(range(k), repeat=config.t_max):
        core.reset(env_index=env, start_view=start)
        for a in seq:
            if config.oob == 'mask' and not core.valid_action_mask()[a]:
                break
            if core.step(a).terminated:
                best = max(best, core.state.discounted_return)
                break
    return best


@pytest.mark.parametrize('oob', ['discard', 'mask'])
def test_oracle_equals_brute_force_on_3x3x2_t_max_2(oob):
    tables = synthetic_tables(
        TINY_GRID, 2, seed=4, feature_dim=None, occluded_fraction=0.3, missing_fraction=0.1
    )
    config = EnvConfig(t_max=2, max_range=2, oob=oob)
    dynamics = Dynamics(tables, config)
    plan = solve(dynamics)
    for env in range(2):
        for start in np.flatnonzero(tables.valid[env] & tables.localisable[env]):
            assert plan.values[2, env, start] == pytest.approx(
                brute_force(tables, config, env, start), abs=1e-12
            )


def test_oracle_equals_brute_force_t_max_3_unit_moves():
    tables = hand_tables(1, correct_views={0: [view(2, 2, 1)]}, missing={0: [view(1, 1, 1)]})
    config = EnvConfig(t_max=3, max_range=1)
    plan = solve(Dynamics(tables, config))
    for start in range(TINY_GRID.num_views):
        if tables.valid[0, start]:
            assert plan.values[3, 0, start] == pytest.approx(
                brute_force(tables, config, 0, start), abs=1e-12
            )


def test_oracle_plan_on_a_hand_case():
    # recognised only at (2, 0, 0): from (0, 0, 0) the best is east 2 then stop: -0.03 + 0.9 * 0.5
    tables = hand_tables(1, correct_views={0: [view(2, 0, 0)]})
    plan = solve(Dynamics(tables, EnvConfig()))
    assert plan.values[4, 0, view(0, 0, 0)] == pytest.approx(-0.03 + 0.45)
    # last decision: move there
    assert plan.values[1, 0, view(0, 0, 0)] == pytest.approx(0.5 - 0.02)
    assert plan.values[4, 0, view(2, 0, 0)] == pytest.approx(0.5)  # already there: stop
    core = AODCore(tables, seed=0)
    core.reset(start_view=view(0, 0, 0))
    policy = OraclePolicy(plan)
    while not core.state.done:
        a = plan.actions[4 - core.state.t, 0, core.state.view]
        core.step(a)
    assert core.state.recognised and core.state.distance == 2
    assert core.state.discounted_return == pytest.approx(plan.values[4, 0, view(0, 0, 0)])
    assert policy.name == 'oracle'


def test_oracle_bounds_every_heuristic_and_rollout_matches_expectation():
    tables = synthetic_tables(GridSpec.regular(6, 6, 3), 20, seed=1, feature_dim=None)
    for oob in ('discard', 'mask'):
        config = EnvConfig(oob=oob)
        dynamics = Dynamics(tables, config)
        plan = solve(dynamics)
        masked = oob == 'mask'
        oracle = evaluate(OraclePolicy(plan), tables, config, episodes=2000, seed=3)
        assert oracle.out_of_bounds == 0
        # the exact expectation and the rollout agree within sampling error
        assert oracle.summary()['return'] == pytest.approx(
            plan.expected_return(dynamics), abs=0.02
        )
        for policy in (PassivePolicy(4), RandomPolicy(4, masked), ForwardPolicy(4, masked)):
            result = evaluate(policy, tables, config, episodes=2000, seed=3)
            assert oracle.summary()['return'] > result.summary()['return']
            assert oracle.summary()['recognition_rate'] >= result.summary()['recognition_rate']
        # per start view the oracle is at least the passive value (stop at once)
        starts = plan.start_values(dynamics)
        envs = np.repeat(np.arange(dynamics.num_envs), dynamics.start_count)
        passive = np.where(dynamics.recognisable[envs, dynamics.start_views], 0.5, -0.5)
        assert (starts >= passive - 1e-12).all()


def test_oracle_values_do_not_depend_on_oob_mode_and_chunking():
    tables = synthetic_tables(GridSpec.regular(5, 5, 2), 9, seed=2, feature_dim=None)
    a = solve(Dynamics(tables, EnvConfig(oob='discard')))
    b = solve(Dynamics(tables, EnvConfig(oob='mask')), chunk=4)
    ok = tables.valid
    # a stop (>= -D1) always beats leaving the data region (-D1 - C * range), so both modes agree
    np.testing.assert_allclose(a.values[:, ok], b.values[:, ok], atol=1e-12)


def test_discounting_makes_the_oracle_postpone_a_certain_failure():
    # nothing is ever recognised: stopping at once gives -0.5; with gamma 0.9 flying one unit
    # first gives -0.02 + 0.9 * (-0.5) = -0.47 (and more moves more so); with gamma 1 it stops.
    from ludo_sim.aod.reward import RewardConfig

    tables = hand_tables(1)
    start = view(1, 1, 0)
    discounted = solve(Dynamics(tables, EnvConfig(t_max=2)))
    assert discounted.values[2, 0, start] == pytest.approx(-0.02 + 0.9 * -0.5)
    assert discounted.actions[2, 0, start] != 24  # a move, not stop
    flat = solve(Dynamics(tables, EnvConfig(t_max=2, reward=RewardConfig(gamma=1.0))))
    assert flat.values[2, 0, start] == pytest.approx(-0.5) and flat.actions[2, 0, start] == 24


@pytest.mark.parametrize('oob', ['discard', 'mask'])
def test_no_action_sequence_beats_the_oracle_from_its_start(oob):
    tables = synthetic_tables(GridSpec.regular(7, 7, 3), 10, seed=12, feature_dim=None)
    config = EnvConfig(oob=oob)
    plan = solve(Dynamics(tables, config))
    core = AODCore(tables, config, seed=5)
    pick = np.random.default_rng(6)
    for _ in range(600):
        state = core.reset()
        start = (state.env_index, state.view)
        while not state.done:
            allowed = np.flatnonzero(core.valid_action_mask()) if oob == 'mask' else np.arange(28)
            state = core.step(int(pick.choice(allowed))).state
        assert state.discounted_return <= plan.values[4, start[0], start[1]] + 1e-12
