"""The evaluation loop every method shares: roll out N episodes on ViewTables, report the paper's metrics.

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
from ludo_sim.aod.tables import ViewTables
from ludo_sim.aod.vector_env import VectorAODEnv


@dataclass
class StepContext:
    """What the environment knows about each slot (oracles use it; learners should use only obs)."""

    env_index: np.ndarray    # int64 [B]
    view: np.ndarray         # int64 [B]
    t: np.ndarray            # int64 [B] decisions taken in the current episode
    action_mask: np.ndarray  # bool [B, K] moves that stay in the data region (stop always True)
    dynamics: Dynamics


class Policy(Protocol):
    name: str

    def reset(self, num_envs: int, seed: int) -> None: ...

    def act(self, obs: dict[str, np.ndarray], ctx: StepContext) -> np.ndarray: ...


@dataclass
class EvalResult:
    episodes: int                 # rolled out
    counted: int                  # in the metrics (episodes - out_of_bounds)
    out_of_bounds: int
    returns: np.ndarray           # discounted return of each counted episode
    undiscounted: np.ndarray
    recognised: np.ndarray        # bool per counted episode
    distance: np.ndarray          # int per counted episode
    extra: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        def mean(x: np.ndarray) -> float | None:
            return float(np.mean(x)) if x.size else None

        def ci95(x: np.ndarray) -> float | None:
            return float(1.96 * np.std(x, ddof=1) / math.sqrt(x.size)) if x.size > 1 else None

        out = {'episodes': self.episodes, 'counted': self.counted, 'out_of_bounds': self.out_of_bounds,
               'return': mean(self.returns), 'return_std': float(np.std(self.returns)) if self.returns.size else None,
               'return_ci95': ci95(self.returns), 'undiscounted_return': mean(self.undiscounted),
               'recognition_rate': mean(self.recognised.astype(np.float64)),
               'recognition_ci95': ci95(self.recognised.astype(np.float64)),
               'distance': mean(self.distance.astype(np.float64)), 'distance_ci95': ci95(self.distance.astype(np.float64))}
        out.update(self.extra)
        return out


def evaluate(policy: Policy, tables: ViewTables, config: EnvConfig = EnvConfig(), episodes: int = 3000,
             seed: int = 0, batch_size: int = 1024, cyclic: bool = True, progress: bool = False,
             desc: str = 'eval') -> EvalResult:
    """Roll out exactly ``episodes`` episodes (seeded) with ``policy`` over ``tables``."""
    if int(episodes) < 1:
        raise ValueError(f'episodes must be >= 1, got {episodes}')
    env_seed, policy_seed = (int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(2))
    observation = getattr(policy, 'observation', None) or ObservationConfig(mode='geometry')
    b = min(int(batch_size), int(episodes))
    venv = VectorAODEnv(tables, b, config, observation, seed=env_seed, cyclic=cyclic)
    obs, _ = venv.reset()
    policy.reset(b, policy_seed)
    episode_id = np.arange(b)                 # which episode each slot is running
    next_id = b
    und = np.zeros(b)
    rec = {k: np.zeros(episodes, dtype=dt) for k, dt in (
        ('ret', np.float64), ('und', np.float64), ('reco', bool), ('oob', bool), ('dist', np.int64))}
    finished = 0
    bar = tqdm(total=episodes, desc=desc, unit='ep', disable=not progress, leave=False)
    while finished < episodes:
        ctx = StepContext(venv.env.copy(), venv.view.copy(), venv.t.copy(), venv.action_masks(), venv.dynamics)
        actions = np.asarray(policy.act(obs, ctx), dtype=np.int64)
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
        finished += keep.size
        bar.update(keep.size)
        und[ended] = 0.0
        episode_id[ended] = next_id + np.arange(ended.size)
        next_id += ended.size
    bar.close()
    counted = ~rec['oob']
    return EvalResult(episodes=int(episodes), counted=int(counted.sum()), out_of_bounds=int(rec['oob'].sum()),
                      returns=rec['ret'][counted], undiscounted=rec['und'][counted],
                      recognised=rec['reco'][counted], distance=rec['dist'][counted])
