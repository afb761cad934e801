"""The stepping core: transitions, T_max, start sampling, out-of-bounds modes, reproducibility."""

from __future__ import annotations

import numpy as np
import pytest

from ludo_msgs_py.actions import to_flat
from ludo_sim.aod.core import AODCore, Dynamics, EnvConfig, move_table
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.aod.testing import TINY_GRID, hand_tables, view
from ludo_sim.grid import GridSpec


def test_move_table_matches_grid_geometry():
    table = move_table(TINY_GRID, 2)
    v = TINY_GRID.num_views
    assert table[view(0, 0, 0), to_flat('north', 2, 2)] == view(0, 2, 0)
    assert table[view(0, 0, 0), to_flat('east', 1, 2)] == view(1, 0, 0)
    assert table[view(1, 1, 0), to_flat('up', 1, 2)] == view(1, 1, 1)
    assert table[view(1, 1, 1), to_flat('stop', 1, 2)] == view(1, 1, 1)
    assert table[view(2, 0, 0), to_flat('east', 1, 2)] == v  # off the grid
    assert table[view(0, 0, 0), to_flat('down', 1, 2)] == v
    assert (table[v] == v).all()


def test_move_then_recognised_stop_rewards_and_distance():
    tables = hand_tables(correct_views={0: [view(1, 2, 0)]})
    core = AODCore(tables, EnvConfig(), seed=0)
    core.reset(start_view=view(1, 0, 0))
    r1 = core.step_typed('north', 2)
    assert (r1.reward, r1.terminated) == (pytest.approx(-0.03), False)
    assert core.cell() == (1, 2, 0)
    r2 = core.step_typed('stop')
    assert r2.terminated and r2.state.recognised and r2.reward == pytest.approx(0.5)
    assert r2.state.distance == 2 and r2.state.t == 2
    assert r2.state.discounted_return == pytest.approx(-0.03 + 0.9 * 0.5)
    assert r2.state.views == [view(1, 0, 0), view(1, 2, 0), view(1, 2, 0)]
    with pytest.raises(RuntimeError, match='reset'):
        core.step(0)


def test_passive_stop_is_plus_or_minus_d1():
    tables = hand_tables(correct_views={0: [view(0, 0, 0)]})
    core = AODCore(tables, seed=0)
    core.reset(start_view=view(0, 0, 0))
    assert core.step_typed('stop').reward == pytest.approx(0.5)
    core.reset(start_view=view(1, 0, 0))
    assert core.step_typed('stop').reward == pytest.approx(-0.5)


@pytest.mark.parametrize('t_max', [1, 2, 4])
def test_episode_ends_after_t_max_decisions_with_terminal_reward(t_max):
    tables = hand_tables(correct_views={0: [view(0, 0, 1), view(1, 0, 1)]})
    core = AODCore(tables, EnvConfig(t_max=t_max), seed=0)
    core.reset(start_view=view(0, 0, 0))
    moves = [('up', 1), ('east', 1), ('west', 1), ('east', 1)]
    rewards = []
    for n, (kind, rng) in enumerate(moves[:t_max]):
        result = core.step_typed(kind, rng)
        rewards.append(result.reward)
        assert result.terminated == (n == t_max - 1)
    # the final decision's reward is +-D1 - C * range with recognition at the final view
    assert result.state.recognised
    assert rewards[-1] == pytest.approx(0.5 - 0.01)
    assert all(r == pytest.approx(-0.02) for r in rewards[:-1])


def test_start_views_are_valid_localisable_and_cover_all_of_them():
    tables = synthetic_tables(
        GridSpec.regular(4, 4, 2), 6, seed=5, occluded_fraction=0.5, missing_fraction=0.2
    )
    core = AODCore(tables, seed=11)
    seen = np.zeros_like(tables.valid)
    for _ in range(4000):
        s = core.reset()
        assert tables.valid[s.env_index, s.view] and tables.localisable[s.env_index, s.view]
        seen[s.env_index, s.view] = True
    np.testing.assert_array_equal(seen, tables.valid & tables.localisable)


def test_environment_without_start_view_is_skipped_and_none_is_an_error():
    tables = hand_tables(2, occluded={0: list(range(TINY_GRID.num_views))})
    core = AODCore(tables, seed=0)
    assert {core.reset().env_index for _ in range(50)} == {1}
    with pytest.raises(ValueError, match='no valid, localisable view'):
        core.reset(env_index=0)
    with pytest.raises(ValueError, match='no environment'):
        Dynamics(hand_tables(1, occluded={0: list(range(TINY_GRID.num_views))}))


def test_landing_on_occluded_view_is_never_recognised():
    # predicted == class at the occluded view, but the target is not localisable there
    tables = hand_tables(correct_views={0: [view(1, 1, 0)]}, occluded={0: [view(1, 1, 0)]})
    core = AODCore(tables, EnvConfig(t_max=1), seed=0)
    core.reset(start_view=view(0, 1, 0))
    result = core.step_typed('east', 1)
    assert result.terminated and not result.state.recognised and not result.state.out_of_bounds
    assert result.reward == pytest.approx(-0.51)


def test_out_of_bounds_discard_ends_episode_flagged():
    tables = hand_tables(
        correct_views={0: list(range(TINY_GRID.num_views))}, missing={0: [view(0, 2, 0)]}
    )
    core = AODCore(tables, EnvConfig(oob='discard'), seed=0)
    core.reset(start_view=view(2, 0, 0))
    result = core.step_typed('east', 2)  # off the grid
    assert result.terminated and result.state.out_of_bounds and not result.state.recognised
    assert result.reward == pytest.approx(-0.5 - 0.02)
    assert core.cell() == (2, 0, 0) and result.state.distance == 2
    core.reset(start_view=view(0, 0, 0))
    result = core.step_typed('north', 2)  # onto a view missing from the data
    assert result.state.out_of_bounds and core.cell() == (0, 0, 0)


def test_out_of_bounds_mask_masks_and_refuses():
    tables = hand_tables(missing={0: [view(0, 2, 0)]})
    core = AODCore(tables, EnvConfig(oob='mask', max_range=2), seed=0)
    core.reset(start_view=view(0, 0, 0))
    mask = core.valid_action_mask()
    assert mask.shape == (14,) and mask[to_flat('stop', 1, 2)] and mask[to_flat('stop', 2, 2)]
    assert mask[to_flat('north', 1, 2)] and not mask[to_flat('north', 2, 2)]  # missing view
    assert not mask[to_flat('west', 1, 2)] and not mask[to_flat('down', 1, 2)]  # off the grid
    assert (
        mask[to_flat('east', 2, 2)] and mask[to_flat('up', 1, 2)] and not mask[to_flat('up', 2, 2)]
    )
    with pytest.raises(ValueError, match='masked'):
        core.step(to_flat('west', 1, 2))
    assert not core.state.done  # the refused action changed nothing
    assert core.step(to_flat('north', 1, 2)).state.t == 1


def test_same_seed_same_episodes_different_seed_different():
    tables = synthetic_tables(GridSpec.regular(5, 5, 3), 8, seed=2)

    def starts(seed):
        core = AODCore(tables, seed=seed)
        return [(s.env_index, s.view) for s in (core.reset() for _ in range(30))]

    assert starts(3) == starts(3)
    assert starts(3) != starts(4)


def test_bad_config_and_actions_are_clear_errors():
    with pytest.raises(ValueError, match='t_max'):
        EnvConfig(t_max=0)
    with pytest.raises(ValueError, match='oob'):
        EnvConfig(oob='wrap')
    core = AODCore(hand_tables(), seed=0)
    core.reset()
    with pytest.raises(ValueError, match='out of 0..27'):
        core.step(28)
    with pytest.raises(ValueError, match='start_view'):
        core.reset(start_view=999)


@pytest.mark.parametrize('max_range', [1, 4])
def test_stop_mask_marks_every_range_of_stop_and_nothing_else(max_range):
    from ludo_msgs_py.actions import ActionType, from_flat, stop_mask

    mask = stop_mask(max_range)
    assert len(mask) == 7 * max_range
    assert mask == [from_flat(a, max_range)[0] is ActionType.STOP for a in range(len(mask))]
    assert sum(mask) == max_range
    dyn = Dynamics(synthetic_tables(TINY_GRID, 1, seed=0), EnvConfig(max_range=max_range))
    assert dyn.action_is_stop.tolist() == mask
