"""The evaluation loop every method shares:
roll out N episodes on ViewTables, report the paper's metrics.

Protocol (paper Sec. V, "Implementation Details"): environments are taken cyclically, start
views drawn at random (valid, localisable), episodes that leave the data region are excluded
from the metrics but counted (``out_of_bounds``). Metrics: return (discounted, eq. 5; the
primary one), recognition rate (recognised at the final view), movement distance (sum of ranges,
grid units); the undiscounted return and 95 % confidence half-widths are reported too.

A policy is any object with ``reset(num_envs, seed)`` and ``act(obs, ctx) -> int64 [B]`` flat
actions (``obs`` the batched observation dict of ``VectorAODEnv``, ``ctx`` a ``StepContext``);
it may set ``observation`` (an ``ObservationConfig``) to choose what it sees. A recurrent
policy resets its memory of slot b where ``ctx.t[b] == 0`` (a new episode started there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from ludo_sim.aod.core import Dynamics, EnvConfig
from ludo_sim.aod.observation import ObservationConfig
from ludo_sim.aod.schedule import episode_starts, evaluation_seeds  # noqa: F401 (part of this API)
from ludo_sim.aod.tables import ViewTables
from ludo_sim.aod.vector_env import VectorAODEnv


@dataclass
class StepContext:
    """What the environment knows about each slot (oracles use it;
    learners should use only obs)."""

    env_index: np.ndarray  # int64 [B]
    view: np.ndarray  # int64 [B]
    t: np.ndarray  # int64 [B] decisions taken in the current episode
    action_mask: np.ndarray  # bool [B, K] moves that stay in the data region (stop always True)
    dynamics: Dynamics


class Policy(Protocol):
    name: str

    def reset(self, num_envs: int, seed: int) -> None: ...

    def act(self, obs: dict[str, np.ndarray], ctx: StepContext) -> np.ndarray: ...


@dataclass
class EpisodeRecords:
    """One row per rolled-out episode (out-of-bounds ones included), in episode order."""

    env_index: np.ndarray  # int64 [E]
    start_view: np.ndarray  # int64 [E]
    final_view: np.ndarray  # int64 [E]
    actions: np.ndarray  # int64 [E, T_max] flat actions, -1 after the episode ended
    recognised: np.ndarray  # bool [E]
    out_of_bounds: np.ndarray  # bool [E]
    returns: np.ndarray  # float64 [E] discounted (eq. 5)
    undiscounted: np.ndarray  # float64 [E]
    distance: np.ndarray  # int64 [E]

    def to_json(self, tables: ViewTables) -> list[dict[str, Any]]:
        """Per-episode JSON rows (env name, cells, actions as (type, range) names) for reports."""
        rows = []
        grid = tables.grid
        for k in range(self.env_index.size):
            acts = [int(a) for a in self.actions[k] if a >= 0]
            rows.append(
                {
                    'episode': k,
                    'env': tables.env_names[int(self.env_index[k])],
                    'env_index': int(self.env_index[k]),
                    'start_view': int(self.start_view[k]),
                    'start_cell': list(grid.cell_of_index(int(self.start_view[k]))),
                    'final_view': int(self.final_view[k]),
                    'final_cell': list(grid.cell_of_index(int(self.final_view[k]))),
                    'actions': acts,
                    'recognised': bool(self.recognised[k]),
                    'out_of_bounds': bool(self.out_of_bounds[k]),
                    'return': float(self.returns[k]),
                    'undiscounted_return': float(self.undiscounted[k]),
                    'distance': int(self.distance[k]),
                }
            )
        return rows


@dataclass
class EvalResult:
    """Paper metrics over the counted (in-bounds) episodes,
    strict ones over all, plus every episode."""

    episodes: int  # rolled out
    counted: int  # in the metrics (episodes - out_of_bounds)
    out_of_bounds: int
    returns: np.ndarray  # discounted return of each counted episode
    undiscounted: np.ndarray
    recognised: np.ndarray  # bool per counted episode
    distance: np.ndarray  # int per counted episode
    records: EpisodeRecords | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        def mean(x: np.ndarray) -> float | None:
            return float(np.mean(x)) if x.size else None

        def ci95(x: np.ndarray) -> float | None:
            return float(1.96 * np.std(x, ddof=1) / math.sqrt(x.size)) if x.size > 1 else None

        out = {
            'episodes': self.episodes,
            'counted': self.counted,
            'out_of_bounds': self.out_of_bounds,
            'oob_share': self.out_of_bounds / self.episodes if self.episodes else None,
            'return': mean(self.returns),
            'return_std': float(np.std(self.returns)) if self.returns.size else None,
            'return_ci95': ci95(self.returns),
            'undiscounted_return': mean(self.undiscounted),
            'recognition_rate': mean(self.recognised.astype(np.float64)),
            'recognition_ci95': ci95(self.recognised.astype(np.float64)),
            'distance': mean(self.distance.astype(np.float64)),
            'distance_ci95': ci95(self.distance.astype(np.float64)),
        }
        if self.records is not None:
            # strict: an out-of-bounds episode counts as a failed one
            # (recognition 0, its -D1 return)
            strict_reco = self.records.recognised & ~self.records.out_of_bounds
            out.update(
                {
                    'strict_recognition_rate': mean(strict_reco.astype(np.float64)),
                    'strict_recognition_ci95': ci95(strict_reco.astype(np.float64)),
                    'strict_return': mean(self.records.returns),
                    'strict_return_ci95': ci95(self.records.returns),
                }
            )
        out.update(self.extra)
        return out


def evaluate(
    policy: Policy,
    tables: ViewTables,
    config: EnvConfig = EnvConfig(),
    episodes: int = 3000,
    seed: int = 0,
    batch_size: int = 1024,
    cyclic: bool = True,
    progress: bool = False,
    desc: str = 'eval',
    dynamics: Dynamics | None = None,
) -> EvalResult:
    """Roll out exactly ``episodes`` episodes (seeded) with ``policy`` over ``tables``.

    Episode k starts where ``episode_starts(dynamics, episodes, env_seed)[k]`` says (cyclic
    environments), whatever the batch size, so results do not depend on ``batch_size`` and the
    ROS graph can replay the same episodes. ``cyclic=False`` draws environments at random instead.

    Over 80 lines: the vectorised episode loop of the evaluator, in one piece so that every metric
    comes from one pass.
    """
    if int(episodes) < 1:
        raise ValueError(f'episodes must be >= 1, got {episodes}')
    env_seed, policy_seed = evaluation_seeds(seed)
    observation = getattr(policy, 'observation', None) or ObservationConfig(mode='geometry')
    b = min(int(batch_size), int(episodes))
    dynamics = (
        dynamics
        if dynamics is not None and dynamics.config == config
        else Dynamics(tables, config)
    )
    schedule = episode_starts(dynamics, episodes, env_seed) if cyclic else None
    venv = VectorAODEnv(
        tables, b, config, observation, seed=env_seed, dynamics=dynamics, start_schedule=schedule
    )
    obs, _ = venv.reset()
    policy.reset(b, policy_seed)
    episode_id = np.arange(b)  # which episode each slot is running
    next_id = b
    und = np.zeros(b)
    t_max = config.t_max
    slot_actions = np.full((b, t_max), -1, dtype=np.int64)
    rec = {
        k: np.zeros(episodes, dtype=dt)
        for k, dt in (
            ('ret', np.float64),
            ('und', np.float64),
            ('reco', bool),
            ('oob', bool),
            ('dist', np.int64),
            ('env', np.int64),
            ('start', np.int64),
            ('final', np.int64),
        )
    }
    rec_actions = np.full((episodes, t_max), -1, dtype=np.int64)
    start_view = venv.view.copy()
    finished = 0
    bar = tqdm(total=episodes, desc=desc, unit='ep', disable=not progress, leave=False)
    while finished < episodes:
        ctx = StepContext(
            venv.env.copy(), venv.view.copy(), venv.t.copy(), venv.action_masks(), venv.dynamics
        )
        actions = np.asarray(policy.act(obs, ctx), dtype=np.int64)
        slot_actions[np.arange(b), np.minimum(ctx.t, t_max - 1)] = actions
        obs, reward, done, _, info = venv.step(actions)
        und += reward.astype(np.float64)
        ended = np.flatnonzero(done)
        keep = ended[episode_id[ended] < episodes]
        ids = episode_id[keep]
        rec['ret'][ids] = info['episode_return'][keep]
        rec['und'][ids] = und[keep]
        rec['reco'][ids] = info['recognised'][keep]
        rec['oob'][ids] = info['out_of_bounds'][keep]
        rec['dist'][ids] = info['episode_distance'][keep]
        rec['env'][ids] = info['final_env'][keep]
        rec['final'][ids] = info['final_view'][keep]
        rec['start'][ids] = start_view[keep]
        rec_actions[ids] = slot_actions[keep]
        finished += keep.size
        bar.update(keep.size)
        und[ended] = 0.0
        slot_actions[ended] = -1
        start_view[ended] = info['view'][ended]
        episode_id[ended] = next_id + np.arange(ended.size)
        next_id += ended.size
    bar.close()
    counted = ~rec['oob']
    extra = {
        'by_start_occlusion': by_start_occlusion(
            tables, rec['env'], rec['start'], rec['reco'] & counted, rec['ret'], rec['dist']
        )
    }
    records = EpisodeRecords(
        env_index=rec['env'],
        start_view=rec['start'],
        final_view=rec['final'],
        actions=rec_actions,
        recognised=rec['reco'],
        out_of_bounds=rec['oob'],
        returns=rec['ret'],
        undiscounted=rec['und'],
        distance=rec['dist'],
    )
    return EvalResult(
        episodes=int(episodes),
        counted=int(counted.sum()),
        out_of_bounds=int(rec['oob'].sum()),
        returns=rec['ret'][counted],
        undiscounted=rec['und'][counted],
        recognised=rec['reco'][counted],
        distance=rec['dist'][counted],
        records=records,
        extra=extra,
    )


def by_start_occlusion(
    tables: ViewTables,
    env: np.ndarray,
    start: np.ndarray,
    strict_recognised: np.ndarray,
    returns: np.ndarray,
    distance: np.ndarray | None = None,
) -> dict[str, dict[str, float]]:
    """Strict recognition and return by the occlusion level of the start view (where moving
    should pay); with ``distance``, also the mean distance flown and the share of episodes that
    moved at all (from a clear start, every move is a cost)."""
    from ludo_sim.annotations import OCCLUSION_LEVELS

    level = np.asarray(tables.occlusion)[env, start]
    out = {}
    for index, name in enumerate(OCCLUSION_LEVELS):
        pick = level == index
        if pick.any():
            out[name] = {
                'episodes': int(pick.sum()),
                'strict_recognition_rate': float(strict_recognised[pick].mean()),
                'strict_return': float(returns[pick].mean()),
            }
            if distance is not None:
                flown = np.asarray(distance, np.float64)[pick]
                out[name]['distance'] = float(flown.mean())
                out[name]['moved_share'] = float((flown > 0).mean())
    return out
