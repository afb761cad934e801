"""Batched AOD environment for training: B episodes stepped at once with numpy, auto-reset.

Same semantics as ``AODCore`` (it calls the same ``Dynamics.transition``) and the same RNG
contract: one numpy Generator per vector env; every reset draws two uniforms (environment,
view), resets happening in the same step are drawn in slot order. So slot 0 of a
``VectorAODEnv(num_envs=1, seed=s)`` and ``LudoAODEnv(seed=s)`` follow identical trajectories
under the same actions.

Auto-reset is same-step: when a slot's episode ends, the returned observation is already the
first observation of its next episode; the finished episode is described in ``info``
(``final_view``, ``final_env``, ``recognised``, ``out_of_bounds``, ``episode_return``
(discounted), ``episode_distance``, ``episode_length``; valid where ``terminated``). Terminal
transitions need no next observation for TD targets; a world model that wants the final
view's features can take them with ``observe`` from ``final_env``/``final_view``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ludo_sim.aod.core import Dynamics, EnvConfig
from ludo_sim.aod.observation import ObservationConfig, Observer
from ludo_sim.aod.tables import ViewTables


class VectorAODEnv:
    """B single-target AOD episodes over one ``ViewTables`` (features or geometry observations)."""

    def __init__(
        self,
        tables: ViewTables,
        num_envs: int,
        config: EnvConfig = EnvConfig(),
        observation: ObservationConfig = ObservationConfig(),
        seed: int | None = None,
        cyclic: bool = False,
        dynamics: Dynamics | None = None,
        start_schedule: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        if int(num_envs) < 1:
            raise ValueError(f'num_envs must be >= 1, got {num_envs}')
        if observation.mode == 'image':
            raise ValueError(
                'VectorAODEnv supports observation modes \'features\' and \'geometry\' only'
            )
        self.tables = tables
        self.num_envs = int(num_envs)
        self.dynamics = dynamics if dynamics is not None else Dynamics(tables, config)
        self.config = self.dynamics.config
        self.observer = Observer(tables, observation, self.config.num_actions)
        self.cyclic = cyclic
        # Optional fixed (env, view) of the k-th episode started (wrapping): evaluation uses it so
        # that episode k starts at the same view whatever the batch size or the episode lengths.
        self.start_schedule = None
        if start_schedule is not None:
            envs, views = (np.asarray(a, dtype=np.int64).reshape(-1) for a in start_schedule)
            if envs.size == 0 or envs.shape != views.shape:
                raise ValueError(
                    f'start_schedule needs two equally long, non-empty arrays, got '
                    f'{envs.shape} and {views.shape}'
                )
            self.start_schedule = (envs, views)
        self.rng = np.random.default_rng(seed)
        self._gamma_pow = self.config.reward.gamma ** np.arange(self.config.t_max + 1)
        b = self.num_envs
        self.env = np.zeros(b, dtype=np.int64)
        self.view = np.zeros(b, dtype=np.int64)
        self.t = np.zeros(b, dtype=np.int64)
        self.prev_action = np.full(b, -1, dtype=np.int64)
        self.episode_return = np.zeros(b, dtype=np.float64)
        self.episode_distance = np.zeros(b, dtype=np.int64)
        self._episodes_started = 0
        self._ready = False

    @property
    def single_observation_space(self):
        from ludo_sim.aod.gym_env import observation_space

        return observation_space(self.observer, self.config)

    def reset(
        self, seed: int | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
            self._episodes_started = 0
        self._start(np.arange(self.num_envs))
        self._ready = True
        return self.observe(), {'env_index': self.env.copy(), 'view': self.view.copy()}

    def observe(
        self,
        env: np.ndarray | None = None,
        view: np.ndarray | None = None,
        t: np.ndarray | None = None,
        prev_action: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """Batched observation of the current slots,
        or of given (env, view[, t, prev_action]) arrays."""
        if env is None:
            return self.observer.observe(self.env, self.view, self.t, self.prev_action)
        t = np.zeros_like(env) if t is None else t
        prev_action = np.full_like(env, -1) if prev_action is None else prev_action
        return self.observer.observe(env, view, np.minimum(t, self.config.t_max - 1), prev_action)

    def action_masks(self) -> np.ndarray:
        """bool [B, K]: actions that stay in the data region from each slot's view."""
        return self.dynamics.valid_action_mask(self.env, self.view)

    def step(self, actions: Any, observe: bool = True):
        """Step every slot; returns (obs, reward [B], terminated [B], truncated [B], info)."""
        if not self._ready:
            raise RuntimeError('call reset() before step()')
        a = np.asarray(actions, dtype=np.int64).reshape(-1)
        if a.shape[0] != self.num_envs:
            raise ValueError(f'expected {self.num_envs} actions, got {a.shape[0]}')
        if a.size and (a.min() < 0 or a.max() >= self.dynamics.num_actions):
            raise ValueError(
                f'actions must be in 0..{self.dynamics.num_actions - 1}, got {a.min()}..{a.max()}'
            )
        tr = self.dynamics.transition(self.env, self.view, self.t, a)
        reward = np.asarray(tr.reward, dtype=np.float64)
        self.episode_return += reward * self._gamma_pow[self.t]
        self.episode_distance += tr.distance
        # never alias the caller's array
        self.view, self.t, self.prev_action = (
            tr.view,
            tr.t,
            a.copy(),
        )
        done = np.asarray(tr.terminated, dtype=bool)
        info = {
            'final_env': self.env.copy(),
            'final_view': self.view.copy(),
            'recognised': tr.recognised,
            'out_of_bounds': tr.out_of_bounds,
            'episode_return': self.episode_return.copy(),
            'episode_distance': self.episode_distance.copy(),
            'episode_length': self.t.copy(),
        }
        finished = np.flatnonzero(done)
        if finished.size:
            self._start(finished)
        info['env_index'], info['view'] = self.env.copy(), self.view.copy()
        obs = self.observe() if observe else {}
        return obs, reward.astype(np.float32), done, np.zeros_like(done), info

    def _start(self, slots: np.ndarray) -> None:
        k = slots.size
        if self.start_schedule is not None:
            envs, views = self.start_schedule
            pick = (self._episodes_started + np.arange(k)) % envs.size
            self._episodes_started += k
            self.env[slots], self.view[slots] = envs[pick], views[pick]
            self._clear(slots)
            return
        u = self.rng.random((k, 2))
        env = None
        if self.cyclic:
            envs = self.dynamics.startable_envs
            env = envs[(self._episodes_started + np.arange(k)) % envs.size]
        env, view = self.dynamics.sample_start(u[:, 0], u[:, 1], env)
        self._episodes_started += k
        self.env[slots], self.view[slots] = env, view
        self._clear(slots)

    def _clear(self, slots: np.ndarray) -> None:
        self.t[slots] = 0
        self.prev_action[slots] = -1
        self.episode_return[slots] = 0.0
        self.episode_distance[slots] = 0
