"""Gymnasium face of the AOD environment: ``LudoAODEnv`` over ``ViewTables`` via ``AODCore``.

Action: flat ``Discrete(7 * A)`` (``ludo_msgs_py.actions.to_flat/from_flat``). Observation: a
Dict (see ``ludo_sim.aod.observation``). Episodes always end by ``terminated`` (the T_max-th
decision is a true terminal with the +-D1 reward of eq. 3), never by ``truncated``.
``info`` carries ``env_name``, ``env_index``, ``cell``, ``t``, ``distance``, ``recognised``,
``out_of_bounds``, ``return`` (discounted, eq. 5) and, in mask mode, ``action_mask``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ludo_msgs_py.classes import NUM_CLASSES
from ludo_sim.aod.core import AODCore, EnvConfig
from ludo_sim.aod.observation import ImageLoader, ObservationConfig, Observer
from ludo_sim.aod.tables import ViewTables

FLOAT16_MAX = float(np.finfo(np.float16).max)  # cached features are float16


def observation_space(observer: Observer, config: EnvConfig) -> spaces.Dict:
    """The Dict space of one observation (shared with
    the vector env's single_observation_space)."""
    items: dict[str, spaces.Space] = {}
    if observer.features is not None:
        items['features'] = spaces.Box(
            -FLOAT16_MAX, FLOAT16_MAX, shape=(observer.feature_dim,), dtype=observer.feature_dtype
        )
    elif observer.config.mode == 'image':
        items['image'] = spaces.Box(
            0, 255, shape=tuple(observer.config.image_shape), dtype=np.uint8
        )
    items['bbox'] = spaces.Box(0.0, 1.0, shape=(4,), dtype=np.float32)
    items['azimuth'] = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    if observer.config.prev_action:
        items['prev_action'] = spaces.Discrete(config.num_actions + 1)
    items['step'] = spaces.Discrete(config.t_max)
    if observer.config.confidence:
        items['confidence'] = spaces.Box(0.0, 1.0, shape=(), dtype=np.float32)
    if observer.config.predicted:
        items['predicted'] = spaces.Discrete(NUM_CLASSES)
    return spaces.Dict(items)


class LudoAODEnv(gym.Env):
    """Single-target AOD over cached per-view tables (one environment per episode)."""

    metadata = {'render_modes': []}

    def __init__(
        self,
        tables: ViewTables,
        config: EnvConfig = EnvConfig(),
        observation: ObservationConfig = ObservationConfig(),
        image_loader: ImageLoader | None = None,
        seed: int | None = None,
    ):
        self.tables = tables
        self.config = config
        self.core = AODCore(tables, config, seed=seed)
        self.observer = Observer(tables, observation, config.num_actions, image_loader)
        self.action_space = spaces.Discrete(config.num_actions)
        self.observation_space = observation_space(self.observer, config)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """options: ``env_index`` and/or ``start_view``
        to pin the episode (the draw still happens)."""
        super().reset(seed=seed)
        if seed is not None:
            self.core.seed(seed)
        options = options or {}
        unknown = sorted(set(options) - {'env_index', 'start_view'})
        if unknown:
            raise ValueError(
                f'reset options {unknown} not understood; known: env_index, start_view'
            )
        self.core.reset(options.get('env_index'), options.get('start_view'))
        return self._obs(), self._info()

    def step(self, action: Any):
        result = self.core.step(int(action))
        return self._obs(), float(result.reward), bool(result.terminated), False, self._info()

    def action_masks(self) -> np.ndarray:
        """bool [K]: actions that stay in the data region from the current view (stop always)."""
        return self.core.valid_action_mask()

    def _obs(self) -> dict[str, Any]:
        s = self.core.state
        assert s is not None
        prev = -1 if s.prev_action is None else s.prev_action
        obs = self.observer.observe(s.env_index, s.view, min(s.t, self.config.t_max - 1), prev)
        if 'prev_action' in obs:
            obs['prev_action'] = int(obs['prev_action'])
        obs['step'] = int(obs['step'])
        return obs

    def _info(self) -> dict[str, Any]:
        s = self.core.state
        assert s is not None
        info = {
            'env_name': self.tables.env_names[s.env_index],
            'env_index': s.env_index,
            'cell': self.core.cell(),
            'view': s.view,
            't': s.t,
            'distance': s.distance,
            'recognised': s.recognised,
            'out_of_bounds': s.out_of_bounds,
            'return': s.discounted_return,
        }
        if self.config.oob == 'mask':
            info['action_mask'] = self.core.valid_action_mask()
        return info
