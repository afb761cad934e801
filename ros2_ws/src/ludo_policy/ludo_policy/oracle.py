"""The oracle: the best achievable return from every start view given the cached predictions.

Exact dynamic programming over (view, decisions left) within T_max, vectorised over all
environments. ``values[r, n, v]`` is the best discounted return (eq. 5) from view v of
environment n with r decisions left; the episode's expected optimum is ``values[T_max]``
averaged over the start distribution. The recursion mirrors ``Dynamics.transition``:

    Q_r(v, a) = R_terminal(a, v')                         if a is stop, leaves the data, or r == 1
              = -D2 - sigma * range + gamma * V_{r-1}(v')   otherwise
    V_r(v)    = max_a Q_r(v, a)     (mask mode: only actions that stay in the data region)

Ties go to stop first, then to the shortest move (less flying for the same return). The plan is
a policy too (``OraclePolicy``): rolled out in the environment it reports the oracle's
recognition rate and distance; it is the upper bound every learner is measured against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ludo_policy.evaluate import StepContext
from ludo_sim.aod import reward as rewards
from ludo_sim.aod.core import Dynamics

TIE_TOLERANCE = 1e-9


@dataclass
class OraclePlan:
    values: np.ndarray  # float64 [T_max + 1, N, V]; row 0 is zero (no decision left)
    # int64   [T_max + 1, N, V]; best flat action with r decisions left (row 0: -1)
    actions: np.ndarray

    def start_values(self, dynamics: Dynamics) -> np.ndarray:
        """Oracle return of every start view,
        flat over environments (CSR order of ``dynamics``)."""
        t_max = self.values.shape[0] - 1
        envs = np.repeat(np.arange(dynamics.num_envs), dynamics.start_count)
        return self.values[t_max, envs, dynamics.start_views]

    def expected_return(self, dynamics: Dynamics) -> float:
        """Expected oracle return when environments are
        equally likely and start views uniform in each."""
        t_max = self.values.shape[0] - 1
        per_env = [
            self.values[
                t_max,
                n,
                dynamics.start_views[dynamics.start_offset[n] : dynamics.start_offset[n + 1]],
            ].mean()
            for n in dynamics.startable_envs
        ]
        return float(np.mean(per_env))


@dataclass
class Backup:
    """The terms of the recursion above for environments ``lo:hi`` of a ``Dynamics``: what
    every (view, action) pays and whether it ends the episode. The oracle backs up the true
    values through them; fitted-q backs up its networks' values."""

    dest: np.ndarray  # int64 [V, K] the view each action leads to (V: off the grid)
    can: np.ndarray  # bool [n, V, K] the action stays in the data region
    final: np.ndarray  # float [n, V, K] reward of the action if it ends the episode
    ongoing: np.ndarray  # float [K] reward of the action if the episode goes on
    ends: np.ndarray  # bool [n, V, K] stop or out of the data region: it ends whatever r is
    gamma: float

    @classmethod
    def of(cls, dynamics: Dynamics, lo: int = 0, hi: int | None = None) -> Backup:
        cfg = dynamics.config.reward
        v = dynamics.num_views
        dest = dynamics.next_view[:v]
        stop, dist = dynamics.action_is_stop, dynamics.action_distance
        can = dynamics.can_view[lo:hi][:, dest]
        reco = dynamics.recognisable[lo:hi][:, dest]  # False off the data region
        final = rewards.terminal_reward(reco, stop, dist, cfg)
        ongoing = rewards.step_reward(stop, dist, cfg)
        return cls(dest, can, final, ongoing, stop | ~can, cfg.gamma)

    def q(self, value_next: np.ndarray | None) -> np.ndarray:
        """[n, V, K] Q_r from V_{r-1} ([n, V]; None for r == 1: every action ends it)."""
        if value_next is None:
            return self.final
        # off-grid entries unused (ends)
        future = value_next[:, np.minimum(self.dest, value_next.shape[1] - 1)]
        return np.where(self.ends, self.final, self.ongoing + self.gamma * future)


def solve(dynamics: Dynamics, chunk: int = 128) -> OraclePlan:
    """Exact DP for all environments (in chunks of ``chunk`` environments to bound memory)."""
    cfg = dynamics.config
    n, v, t_max = dynamics.num_envs, dynamics.num_views, cfg.t_max
    stop = dynamics.action_is_stop  # [K]
    dist = dynamics.action_distance  # [K]
    # preference order for ties: stop first, then moves by increasing range
    order = np.lexsort((np.arange(stop.size), dist, ~stop))
    values = np.zeros((t_max + 1, n, v))
    actions = np.full((t_max + 1, n, v), -1, dtype=np.int64)
    for lo in range(0, n, chunk):
        hi = min(n, lo + chunk)
        backup = Backup.of(dynamics, lo, hi)
        for r in range(1, t_max + 1):
            q = backup.q(None if r == 1 else values[r - 1, lo:hi])
            if cfg.oob == 'mask':
                q = np.where(backup.can, q, -np.inf)
            best = q.max(axis=2)
            near = q[..., order] >= best[..., None] - TIE_TOLERANCE
            values[r, lo:hi] = best
            actions[r, lo:hi] = order[near.argmax(axis=2)]
    return OraclePlan(values=values, actions=actions)


class OraclePolicy:
    """Follows an ``OraclePlan``: knows the environment and view (from the step context)."""

    name = 'oracle'

    def __init__(self, plan: OraclePlan):
        self.plan = plan
        self.t_max = plan.values.shape[0] - 1

    def reset(self, num_envs: int, seed: int) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray], ctx: StepContext) -> np.ndarray:
        return self.plan.actions[self.t_max - ctx.t, ctx.env_index, ctx.view]
