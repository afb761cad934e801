"""Reference rows a user compares a learned policy against (besides passive/random/forward/oracle).

- ``ConfidentStopPolicy``: the practitioner's afternoon heuristic. Stop once the classifier's
  confidence on the current view is >= tau, else fly a random in-bounds move. It uses only
  what the drone has (the perception result of its current view and the grid bounds); tau is
  chosen on *train* environments (``tune_confident_stop``) and then frozen.
- ``clear_view_policy``: a privileged reference that knows the occlusion labels (not the
  classifier's answers). It flies the shortest path to the nearest least-occluded view within
  reach and stops: the honest ceiling for a policy that reasons about visibility. It is the
  oracle's exact DP run on a visibility score instead of the predictions (clear 1, partial 0.4,
  full 0) with gamma = 1, so the movement cost alone breaks ties (nearest first) and it never
  flies to postpone a failure.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ludo_msgs_py.actions import ActionType, stop_mask, to_flat
from ludo_policy.evaluate import StepContext, evaluate
from ludo_policy.oracle import OraclePolicy, solve
from ludo_sim.aod.core import Dynamics, EnvConfig
from ludo_sim.aod.reward import RewardConfig
from ludo_sim.aod.tables import ViewTables

TAU_GRID = tuple(np.round(np.arange(0.20, 0.96, 0.05), 2))
# per occlusion level none / partial / full (annotations.OCCLUSION_LEVELS)
VISIBILITY_SCORE = (
    1.0,
    0.4,
    0.0,
)


class ConfidentStopPolicy:
    name = 'confident-stop'

    def __init__(self, confidence: np.ndarray, tau: float, max_range: int):
        # [N, V] the classifier's max probability
        self.confidence = np.asarray(confidence, dtype=np.float32)
        self.tau = float(tau)
        self.stop = to_flat(ActionType.STOP, 1, max_range)
        self.is_move = ~np.array(stop_mask(max_range))
        self.rng = np.random.default_rng(0)

    def reset(self, num_envs: int, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, obs: dict[str, np.ndarray], ctx: StepContext) -> np.ndarray:
        confident = self.confidence[ctx.env_index, ctx.view] >= self.tau
        moves = ctx.action_mask & self.is_move[None, :]
        noise = np.where(moves, self.rng.random(moves.shape), -1.0)
        actions = noise.argmax(axis=1)
        actions[confident | ~moves.any(axis=1)] = self.stop
        return actions.astype(np.int64)


def tune_confident_stop(
    train_tables: ViewTables,
    config: EnvConfig,
    episodes: int = 1000,
    seed: int = 0,
    grid: tuple[float, ...] = TAU_GRID,
) -> tuple[float, dict[float, float]]:
    """tau with the best return on the *train* tables (ties:
    the smaller tau), and the whole sweep."""
    sweep = {}
    for tau in grid:
        policy = ConfidentStopPolicy(train_tables.confidence, tau, config.max_range)
        sweep[float(tau)] = float(
            evaluate(policy, train_tables, config, episodes=episodes, seed=seed).summary()[
                'return'
            ]
        )
    best = max(sweep, key=lambda t: (sweep[t], -t))
    return best, sweep


def clear_view_policy(
    tables: ViewTables, config: EnvConfig
) -> tuple[OraclePolicy, dict[str, Any]]:
    """The oracle DP on the visibility score (privileged occlusion labels), gamma 1."""
    planning = replace(
        config,
        reward=RewardConfig(
            d1=config.reward.d1, d2=config.reward.d2, c=config.reward.c, gamma=1.0
        ),
    )
    dynamics = Dynamics(tables, planning)
    score = np.asarray(VISIBILITY_SCORE, dtype=np.float64)[np.clip(tables.occlusion, 0, 2)]
    score = np.where(np.asarray(tables.valid, dtype=bool), score, 0.0)
    dynamics.recognisable = np.concatenate([score, np.zeros((tables.num_envs, 1))], axis=1)
    plan = solve(dynamics)
    policy = OraclePolicy(plan)
    policy.name = 'clear-view'
    return policy, {}
