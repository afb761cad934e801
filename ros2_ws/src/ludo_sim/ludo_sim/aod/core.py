"""The AOD stepping core: the one implementation of the episode semantics (docs/DESIGN.md §6).

``Dynamics`` turns ``ViewTables`` + ``EnvConfig`` into a few lookup arrays and a batched
``transition`` that works on numpy scalars and arrays alike; ``AODCore`` runs one episode at a
time over it (the Gymnasium env and the ROS replay node use it), ``vector_env.VectorAODEnv``
runs B at once over the same ``transition``, and ``ludo_policy.oracle`` plans over the same
arrays. No Gymnasium, no ROS here.

Semantics:
- An episode starts in one environment (a single target) at a view drawn uniformly among the
  valid, localisable views: the same distribution as the paper's "draw a view, resample while
  the target is fully occluded". Each reset consumes exactly two uniforms of the numpy
  Generator (environment, view), also when the environment or view is given, so that a
  single env and slot 0 of a vector env stay in lock-step for the same seed.
- A decision is a flat action ``type * A + (range - 1)`` (ludo_msgs_py.actions). Stop ends the
  episode where it is; a move goes ``range`` cells in its direction; the T_max-th decision ends
  the episode wherever it lands. The episode's recognition is ``tables.correct`` at the final
  view, and never at a view that is not localisable.
- A move that leaves the grid or lands on a view missing from the data is out of bounds.
  ``oob='discard'`` (paper): the episode ends there as a failure (reward -D1 - C * range, the
  UAV stays put) and is flagged ``out_of_bounds`` so evaluation can exclude it and count it.
  ``oob='mask'``: such moves are invalid (``valid_action_mask``) and taking one is an error.
- Movement distance is the sum of the ranges of the moves (grid units).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ludo_msgs_py.actions import (
    ActionType,
    action_type,
    displacement,
    from_flat,
    num_actions,
    stop_mask,
    to_flat,
)
from ludo_sim.aod import reward as rewards
from ludo_sim.aod import rules
from ludo_sim.aod.reward import PAPER_REWARD, RewardConfig
from ludo_sim.aod.rules import OOB_MODES
from ludo_sim.aod.tables import ViewTables
from ludo_sim.grid import Cell, GridSpec


@dataclass(frozen=True)
class EnvConfig:
    t_max: int = rules.T_MAX  # decisions per episode at most (paper T_max)
    max_range: int = rules.MAX_RANGE  # A: ranges 1..A per move
    oob: str = rules.OOB  # out-of-bounds handling: 'discard' (paper) or 'mask'
    reward: RewardConfig = PAPER_REWARD

    def __post_init__(self) -> None:
        if int(self.t_max) < 1:
            raise ValueError(f'env config field \'t_max\' must be >= 1, got {self.t_max}')
        if int(self.max_range) < 1:
            raise ValueError(f'env config field \'max_range\' must be >= 1, got {self.max_range}')
        if self.oob not in OOB_MODES:
            raise ValueError(
                f'env config field \'oob\' must be one of {OOB_MODES}, got {self.oob!r}'
            )

    @property
    def num_actions(self) -> int:
        return num_actions(self.max_range)

    def to_dict(self) -> dict[str, Any]:
        return {
            't_max': self.t_max,
            'max_range': self.max_range,
            'oob': self.oob,
            'reward': {
                'd1': self.reward.d1,
                'd2': self.reward.d2,
                'c': self.reward.c,
                'gamma': self.reward.gamma,
            },
        }


@functools.lru_cache(maxsize=16)
def move_table(grid: GridSpec, max_range: int) -> np.ndarray:
    """int64 [V+1, K]: the view each flat action leads to from each view; V = off the grid.

    Row V (the off-grid sentinel) maps to itself, stop maps a view to itself. Built once per
    (grid, max_range) and shared, read-only (a Python loop over every cell and action: ~49 ms
    on the paper's grid, and every evaluation builds a ``Dynamics``).
    """
    v, k = grid.num_views, num_actions(max_range)
    table = np.full((v + 1, k), v, dtype=np.int64)
    for index, (i, j, kk) in enumerate(grid.cells()):
        for flat in range(k):
            kind, rng = from_flat(flat, max_range)
            di, dj, dk = displacement(kind, rng)
            target: Cell = (i + di, j + dj, kk + dk)
            if grid.contains(target):
                table[index, flat] = grid.view_index(target)
    table.setflags(write=False)
    return table


@dataclass
class Transition:
    """Outcome of one decision (scalars in the single core, arrays [B] in the vector env)."""

    view: Any  # view after the decision (unchanged on stop and out of bounds)
    t: Any  # decisions taken so far
    reward: Any
    terminated: Any
    recognised: Any  # meaningful when terminated
    out_of_bounds: Any
    distance: Any  # range moved by this decision


class Dynamics:
    """Lookup arrays of one (tables, config) pair and the batched transition rule."""

    def __init__(self, tables: ViewTables, config: EnvConfig = EnvConfig()):
        self.tables = tables
        self.config = config
        self.grid = tables.grid
        n, v = tables.num_envs, tables.num_views
        k = config.num_actions
        self.num_envs, self.num_views, self.num_actions = n, v, k
        self.next_view = move_table(tables.grid, config.max_range)
        flats = np.arange(k)
        self.action_is_stop = np.array(stop_mask(config.max_range))
        self.action_distance = np.where(
            self.action_is_stop, 0, flats % config.max_range + 1
        ).astype(np.int64)
        valid = np.asarray(tables.valid, dtype=bool)
        localisable = np.asarray(tables.localisable, dtype=bool)
        pad = np.zeros((n, 1), dtype=bool)
        self.can_view = np.concatenate([valid, pad], axis=1)  # [N, V+1]
        self.recognisable = np.concatenate([valid & localisable & tables.correct, pad], axis=1)
        # Start views per environment, CSR layout (uniform among valid & localisable views).
        starts = valid & localisable
        self.start_count = starts.sum(axis=1).astype(np.int64)
        self.start_offset = np.concatenate([[0], np.cumsum(self.start_count)]).astype(np.int64)
        self.start_views = np.nonzero(starts)[1].astype(np.int64)
        self.startable_envs = np.nonzero(self.start_count > 0)[0].astype(np.int64)
        if self.startable_envs.size == 0:
            raise ValueError('tables: no environment has a valid, localisable view to start from')

    # ------------------------------------------------------------------ starts
    def sample_start(self, u_env: Any, u_view: Any, env: Any = None) -> tuple[Any, Any]:
        """(env, view) from two uniforms in [0, 1); env given -> only the view is drawn."""
        if env is None:
            m = self.startable_envs.size
            env = self.startable_envs[np.minimum((u_env * m).astype(np.int64), m - 1)]
        count = self.start_count[env]
        if np.any(count == 0):
            bad = np.atleast_1d(env)[np.atleast_1d(count) == 0][0]
            raise ValueError(
                f'environment {self.tables.env_names[int(bad)]!r} (index {int(bad)}) has no '
                f'valid, localisable view to start from'
            )
        pick = np.minimum((u_view * count).astype(np.int64), count - 1)
        return env, self.start_views[self.start_offset[env] + pick]

    # ------------------------------------------------------------------ stepping
    def valid_action_mask(self, env: Any, view: Any) -> np.ndarray:
        """bool [..., K]: actions whose destination exists (stop always)."""
        return self.can_view[np.asarray(env)[..., None], self.next_view[view]]

    def transition(self, env: Any, view: Any, t: Any, action: Any) -> Transition:
        """One decision for (env, view, t); scalars or equally shaped arrays."""
        cfg = self.config
        dest = self.next_view[view, action]
        lands = self.can_view[env, dest]
        oob = ~lands
        if cfg.oob == 'mask' and np.any(oob):
            bad = np.flatnonzero(np.atleast_1d(oob))[0]
            a, vw = int(np.atleast_1d(action)[bad]), int(np.atleast_1d(view)[bad])
            kind, rng = from_flat(a, cfg.max_range)
            raise ValueError(
                f'action {a} ({kind.name.lower()} {rng}) from cell {self.grid.cell_of_index(vw)} '
                f'is masked (leaves the data region) with oob=\'mask\''
            )
        is_stop = self.action_is_stop[action]
        distance = self.action_distance[action]
        t1 = t + 1
        terminated = is_stop | oob | (t1 >= cfg.t_max)
        recognised = self.recognisable[env, dest] & terminated
        r = rewards.reward(terminated, recognised, is_stop, distance, cfg.reward)
        new_view = view + lands * (dest - view)
        return Transition(
            view=new_view,
            t=t1,
            reward=r,
            terminated=terminated,
            recognised=recognised,
            out_of_bounds=oob,
            distance=distance,
        )

    def cell(self, view: int) -> Cell:
        return self.grid.cell_of_index(int(view))


@dataclass
class EpisodeState:
    env_index: int
    view: int
    start_view: int
    t: int = 0
    done: bool = False
    recognised: bool = False
    out_of_bounds: bool = False
    distance: int = 0
    discounted_return: float = 0.0
    undiscounted_return: float = 0.0
    prev_action: int | None = None
    views: list[int] = field(default_factory=list)  # visited views, start first


@dataclass
class StepResult:
    reward: float
    terminated: bool
    state: EpisodeState


class AODCore:
    """One episode at a time over ``Dynamics``; seeded, reproducible (numpy Generator)."""

    def __init__(
        self,
        tables: ViewTables,
        config: EnvConfig = EnvConfig(),
        seed: int | None = None,
        dynamics: Dynamics | None = None,
    ):
        self.dynamics = dynamics if dynamics is not None else Dynamics(tables, config)
        self.tables = tables
        self.config = self.dynamics.config
        self.rng = np.random.default_rng(seed)
        self.state: EpisodeState | None = None

    def seed(self, seed: int | None) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, env_index: int | None = None, start_view: int | None = None) -> EpisodeState:
        """Start an episode;
        env/view drawn from the Generator unless given (two uniforms either way)."""
        u = self.rng.random(2)
        if env_index is not None and not 0 <= int(env_index) < self.dynamics.num_envs:
            raise ValueError(f'env_index {env_index} out of range 0..{self.dynamics.num_envs - 1}')
        env, view = self.dynamics.sample_start(
            u[0], u[1], None if env_index is None else int(env_index)
        )
        if start_view is not None:
            view = int(start_view)
            if not (0 <= view < self.dynamics.num_views) or not (
                self.tables.valid[env, view] and self.tables.localisable[env, view]
            ):
                raise ValueError(
                    f'start_view {start_view} is not a valid, localisable view of environment '
                    f'{self.tables.env_names[int(env)]!r}'
                )
        self.state = EpisodeState(
            env_index=int(env), view=int(view), start_view=int(view), views=[int(view)]
        )
        return self.state

    def valid_action_mask(self, state: EpisodeState | None = None) -> np.ndarray:
        s = self._current(state)
        return np.asarray(self.dynamics.valid_action_mask(s.env_index, s.view), dtype=bool)

    def step(self, action: int) -> StepResult:
        """Apply a flat action to the current episode."""
        s = self._current(None)
        if s.done:
            raise RuntimeError('episode is over; call reset() first')
        a = int(action)
        if not 0 <= a < self.dynamics.num_actions:
            raise ValueError(f'flat action {action!r} out of 0..{self.dynamics.num_actions - 1}')
        tr = self.dynamics.transition(s.env_index, s.view, s.t, a)
        r = float(tr.reward)
        s.discounted_return += r * self.config.reward.gamma**s.t
        s.undiscounted_return += r
        s.view, s.t = int(tr.view), int(tr.t)
        s.distance += int(tr.distance)
        s.prev_action = a
        s.views.append(s.view)
        s.done = bool(tr.terminated)
        s.recognised = bool(tr.recognised)
        s.out_of_bounds = bool(tr.out_of_bounds)
        return StepResult(reward=r, terminated=s.done, state=s)

    def step_typed(self, kind: ActionType | str | int, rng: int = 1) -> StepResult:
        """Apply (type, range), e.g. ``step_typed('north', 2)``; a stop's range is ignored."""
        stop = action_type(kind) is ActionType.STOP
        return self.step(to_flat(kind, 1 if stop else rng, self.config.max_range))

    def cell(self, state: EpisodeState | None = None) -> Cell:
        return self.dynamics.cell(self._current(state).view)

    def _current(self, state: EpisodeState | None) -> EpisodeState:
        s = state if state is not None else self.state
        if s is None:
            raise RuntimeError('no episode; call reset() first')
        return s
