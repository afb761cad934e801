"""Heuristic baselines and the shared evaluation loop."""

from __future__ import annotations

import numpy as np
import pytest

from ludo_msgs_py.actions import to_flat
from ludo_policy.evaluate import evaluate
from ludo_policy.heuristics import ForwardPolicy, PassivePolicy, RandomPolicy
from ludo_sim.aod.core import Dynamics, EnvConfig
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.aod.testing import hand_tables, view
from ludo_sim.grid import GridSpec

TABLES = synthetic_tables(GridSpec.regular(6, 6, 3), 15, seed=8, feature_dim=None)


def test_passive_return_is_the_plus_minus_d1_average():
    result = evaluate(PassivePolicy(4), TABLES, EnvConfig(), episodes=1500, seed=0)
    rate = result.recognised.mean()
    assert result.summary()['return'] == pytest.approx(0.5 * rate - 0.5 * (1 - rate), abs=1e-12)
    assert set(np.round(result.returns, 12)) <= {0.5, -0.5}
    assert result.distance.sum() == 0 and result.out_of_bounds == 0
    # and the rate is the share of recognisable start views, environment by environment (cyclic)
    dyn = Dynamics(TABLES, EnvConfig())
    per_env = [
        dyn.recognisable[n, dyn.start_views[dyn.start_offset[n] : dyn.start_offset[n + 1]]].mean()
        for n in range(TABLES.num_envs)
    ]
    assert rate == pytest.approx(np.mean(per_env), abs=0.05)


def test_forward_flies_north_one_unit_until_t_max():
    tables = hand_tables(1)
    result = evaluate(ForwardPolicy(4), tables, EnvConfig(t_max=2), episodes=400, seed=1)
    counted = result.distance
    assert (counted == 2).all()  # two moves of one unit, then T_max ends it
    assert result.out_of_bounds > 0  # starts in the top rows run off the grid (discard)
    masked = evaluate(
        ForwardPolicy(4, masked=True), tables, EnvConfig(t_max=2, oob='mask'), episodes=400, seed=1
    )
    assert masked.out_of_bounds == 0 and set(masked.distance.tolist()) <= {0, 1, 2}


def test_random_is_seeded_and_uses_all_actions():
    a = evaluate(RandomPolicy(4), TABLES, EnvConfig(), episodes=300, seed=5)
    b = evaluate(RandomPolicy(4), TABLES, EnvConfig(), episodes=300, seed=5)
    c = evaluate(RandomPolicy(4), TABLES, EnvConfig(), episodes=300, seed=6)
    np.testing.assert_array_equal(a.returns, b.returns)
    assert not np.array_equal(a.returns, c.returns) or a.out_of_bounds != c.out_of_bounds
    policy = RandomPolicy(4, masked=True)
    policy.reset(4, 0)

    class Ctx:
        action_mask = np.zeros((4, 28), dtype=bool)
        view = np.zeros(4, dtype=np.int64)

    Ctx.action_mask[:, [3, 24]] = True
    picks = np.concatenate([policy.act({}, Ctx) for _ in range(50)])
    assert set(picks.tolist()) == {3, 24}


def test_evaluate_runs_exactly_n_episodes_and_excludes_out_of_bounds():
    for batch in (1, 7, 1024):
        result = evaluate(
            RandomPolicy(4), TABLES, EnvConfig(), episodes=100, seed=2, batch_size=batch
        )
        assert result.episodes == 100 and result.counted + result.out_of_bounds == 100
        assert result.returns.size == result.counted
        assert (result.returns >= -0.5 - 0.04 - 0.1).all()
    with pytest.raises(ValueError, match='episodes'):
        evaluate(PassivePolicy(4), TABLES, episodes=0)


def test_evaluate_matches_hand_computed_forward_returns():
    # recognised only at (1, 2, 0); forward with T_max 2 from (1, 0, 0)
    # ends there: -0.02 + 0.9 * 0.49
    tables = hand_tables(1, correct_views={0: [view(1, 2, 0)]})
    result = evaluate(ForwardPolicy(4), tables, EnvConfig(t_max=2), episodes=500, seed=0)
    assert result.recognised.any()
    assert np.isclose(result.returns[result.recognised], -0.02 + 0.9 * 0.49).all()
    assert np.isclose(result.returns[~result.recognised], -0.02 + 0.9 * -0.51).all()
    assert to_flat('north', 1) == ForwardPolicy(4).north


def test_episode_k_starts_at_the_same_view_whatever_the_batch_size():
    a = evaluate(ForwardPolicy(4), TABLES, EnvConfig(), episodes=300, seed=5, batch_size=7).records
    b = evaluate(
        ForwardPolicy(4), TABLES, EnvConfig(), episodes=300, seed=5, batch_size=300
    ).records
    for name in (
        'env_index',
        'start_view',
        'final_view',
        'actions',
        'recognised',
        'out_of_bounds',
        'returns',
    ):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (
        a.env_index[: TABLES.num_envs] == np.arange(TABLES.num_envs)
    ).all()  # cyclic over environments


def test_strict_metrics_count_out_of_bounds_as_failures():
    result = evaluate(RandomPolicy(4), TABLES, EnvConfig(), episodes=600, seed=2)
    s = result.summary()
    assert result.out_of_bounds > 0 and s['oob_share'] == pytest.approx(result.out_of_bounds / 600)
    assert s['strict_recognition_rate'] == pytest.approx(result.recognised.sum() / 600)
    assert s['strict_recognition_rate'] < s['recognition_rate']
    occl = s['by_start_occlusion']
    # starts are localisable
    assert set(occl) <= {'none', 'partial'} and sum(v['episodes'] for v in occl.values()) == 600
    assert all(v['moved_share'] > 0.5 and v['distance'] > 0 for v in occl.values())
    still = evaluate(PassivePolicy(4), TABLES, EnvConfig(), episodes=60, seed=2).summary()
    assert all(
        v['moved_share'] == 0 and v['distance'] == 0 for v in still['by_start_occlusion'].values()
    )
    rows = result.records.to_json(TABLES)
    assert len(rows) == 600 and rows[0]['episode'] == 0 and rows[0]['env'] == TABLES.env_names[0]
    assert all(len(r['actions']) >= 1 for r in rows)
