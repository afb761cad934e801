"""Gymnasium and vector faces: env_checker, info, and identical trajectories for the same seed."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ludo_sim.aod.core import EnvConfig
from ludo_sim.aod.gym_env import LudoAODEnv
from ludo_sim.aod.observation import ObservationConfig
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.aod.testing import hand_tables, view
from ludo_sim.aod.vector_env import VectorAODEnv
from ludo_sim.grid import GridSpec

GRID = GridSpec.regular(5, 5, 3)


@pytest.fixture(scope='module')
def tables():
    return synthetic_tables(GRID, 12, seed=7, feature_dim=8, purified=True)


@pytest.mark.parametrize(
    'obs',
    [
        ObservationConfig(),
        ObservationConfig(feature_source='purified', feature_dtype='float16'),
        ObservationConfig(mode='geometry', prev_action=False),
        ObservationConfig(confidence=True),
    ],
)
def test_check_env_passes(tables, obs):
    with warnings.catch_warnings():
        warnings.simplefilter('error')  # no checker warning either
        check_env(LudoAODEnv(tables, EnvConfig(t_max=3), obs), skip_render_check=True)


def test_check_env_image_mode_with_loader(tables):
    def loader(env, v):
        return np.full((8, 8, 3), (env * 31 + v) % 256, dtype=np.uint8)

    env = LudoAODEnv(
        synthetic_tables(GRID, 3, seed=0, feature_dim=None),
        observation=ObservationConfig(mode='image', image_shape=(8, 8, 3)),
        image_loader=loader,
    )
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs['image'][0, 0, 0] == (info['env_index'] * 31 + info['view']) % 256


def test_features_mode_without_features_is_a_clear_error():
    with pytest.raises(ValueError, match='tables.features'):
        LudoAODEnv(synthetic_tables(GRID, 2, seed=0, feature_dim=None))
    with pytest.raises(ValueError, match='start_cell'):
        LudoAODEnv(synthetic_tables(GRID, 2, seed=0)).reset(options={'start_cell': (0, 0, 0)})
    with pytest.raises(ValueError, match='image_loader'):
        LudoAODEnv(synthetic_tables(GRID, 2, seed=0), observation=ObservationConfig(mode='image'))


def test_observation_and_info_content():
    tables = hand_tables(correct_views={0: [view(1, 1, 0)]})
    env = LudoAODEnv(tables, seed=0)
    obs, info = env.reset(options={'start_view': view(0, 1, 0)})
    assert obs['prev_action'] == 28 and obs['step'] == 0
    np.testing.assert_allclose(
        obs['azimuth'], [np.sin(np.deg2rad(30.0)), np.cos(np.deg2rad(30.0))], atol=1e-6
    )
    np.testing.assert_array_equal(
        obs['features'], tables.features[0, view(0, 1, 0)].astype(np.float32)
    )
    obs, r, term, trunc, info = env.step(8)  # east 1
    assert obs['prev_action'] == 8 and obs['step'] == 1 and not term and not trunc
    obs, r, term, trunc, info = env.step(24)  # stop
    assert term and info['recognised'] and info['cell'] == (1, 1, 0) and info['distance'] == 1
    assert info['env_name'] == '1-1-0/0' and not info['out_of_bounds']
    assert info['return'] == pytest.approx(-0.02 + 0.9 * 0.5)


def test_confidence_observation_is_the_tables_confidence(tables):
    env = LudoAODEnv(tables, EnvConfig(t_max=3), ObservationConfig(confidence=True), seed=0)
    obs, info = env.reset()
    assert obs['confidence'] == pytest.approx(tables.confidence[info['env_index'], info['view']])
    venv = VectorAODEnv(tables, 4, EnvConfig(t_max=3), ObservationConfig(confidence=True), seed=0)
    vobs, _ = venv.reset()
    np.testing.assert_allclose(vobs['confidence'], tables.confidence[venv.env, venv.view])
    assert 'confidence' not in LudoAODEnv(tables, EnvConfig(t_max=3), seed=0).reset()[0]


def test_predicted_observation_is_the_tables_label(tables):
    config = ObservationConfig(predicted=True)
    env = LudoAODEnv(tables, EnvConfig(t_max=3), config, seed=0)
    obs, info = env.reset()
    assert obs['predicted'] == tables.predicted[info['env_index'], info['view']]
    assert env.observation_space.contains(obs)
    venv = VectorAODEnv(tables, 4, EnvConfig(t_max=3), config, seed=0)
    vobs, _ = venv.reset()
    np.testing.assert_array_equal(vobs['predicted'], tables.predicted[venv.env, venv.view])
    assert 'predicted' not in LudoAODEnv(tables, EnvConfig(t_max=3), seed=0).reset()[0]


def _random_actions(n, k, seed):
    return np.random.default_rng(seed).integers(0, k, size=n)


@pytest.mark.parametrize('oob', ['discard', 'mask'])
def test_vector_env_equals_gym_env_trajectories(tables, oob):
    config = EnvConfig(oob=oob)
    gym_env = LudoAODEnv(tables, config)
    vec = VectorAODEnv(tables, 1, config, seed=123)
    obs_g, info_g = gym_env.reset(seed=123)
    obs_v, info_v = vec.reset()
    pick = np.random.default_rng(9)
    for _ in range(400):
        assert (
            info_g['env_index'] == info_v['env_index'][0] and info_g['view'] == info_v['view'][0]
        )
        for key in obs_g:
            np.testing.assert_array_equal(obs_g[key], obs_v[key][0], err_msg=key)
        mask = gym_env.action_masks() if oob == 'mask' else np.ones(28, dtype=bool)
        action = int(pick.choice(np.flatnonzero(mask)))
        np.testing.assert_array_equal(mask, vec.action_masks()[0] | (oob == 'discard'))
        obs_g, r_g, term_g, _, info_g = gym_env.step(action)
        obs_v, r_v, term_v, _, info_v = vec.step([action])
        assert r_g == pytest.approx(float(r_v[0]), abs=1e-6) and term_g == bool(term_v[0])
        assert info_g['view'] == info_v['final_view'][0]
        if term_g:
            assert info_g['recognised'] == bool(info_v['recognised'][0])
            assert info_g['out_of_bounds'] == bool(info_v['out_of_bounds'][0])
            assert info_g['return'] == pytest.approx(info_v['episode_return'][0])
            assert info_g['distance'] == info_v['episode_distance'][0]
            obs_g, info_g = gym_env.reset()


def test_vector_env_slots_are_independent_episodes(tables):
    vec = VectorAODEnv(tables, 64, EnvConfig(t_max=2), seed=0)
    vec.reset()
    returns = []
    for action in _random_actions(50, 28, 1):
        _, _, done, _, info = vec.step(np.full(64, action))
        returns.extend(info['episode_return'][done].tolist())
        assert (info['episode_length'][done] <= 2).all()
        # every auto-reset slot starts on a valid, localisable view
        assert (vec.t[done] == 0).all() and tables.localisable[vec.env[done], vec.view[done]].all()
    assert len(returns) > 64
    assert all(-0.56 <= r <= 0.5 for r in returns)


def test_vector_env_cyclic_visits_environments_in_order(tables):
    vec = VectorAODEnv(tables, 5, seed=0, cyclic=True)
    _, info = vec.reset()
    np.testing.assert_array_equal(info['env_index'], np.arange(5))
    _, _, done, _, info = vec.step(np.full(5, 24))  # stop everywhere: next five environments
    assert done.all()
    np.testing.assert_array_equal(info['env_index'], np.arange(5, 10))


def test_vector_env_reproducible_and_validates_actions(tables):
    def run(seed):
        vec = VectorAODEnv(tables, 16, seed=seed)
        vec.reset()
        return np.stack([vec.step(np.full(16, a))[1] for a in _random_actions(20, 28, 0)])

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))
    vec = VectorAODEnv(tables, 2, seed=0)
    with pytest.raises(RuntimeError, match='reset'):
        vec.step([0, 0])
    vec.reset()
    with pytest.raises(ValueError, match='expected 2 actions'):
        vec.step([0])
    with pytest.raises(ValueError, match='0..27'):
        vec.step([0, 28])


def test_vector_env_step_never_changes_the_callers_action_array():
    from ludo_sim.grid import GridSpec

    tables = synthetic_tables(GridSpec.regular(4, 4, 2), 3, seed=0, feature_dim=None)
    vec = VectorAODEnv(tables, 8, seed=0, observation=ObservationConfig(mode='geometry'))
    vec.reset()
    actions = np.full(8, 24, dtype=np.int64)  # stop: every slot ends and restarts
    vec.step(actions)
    assert (actions == 24).all()
