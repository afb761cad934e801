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


def solve(dynamics: Dynamics, chunk: int = 128) -> OraclePlan:
    """Exact DP for all environments (in chunks of ``chunk`` environments to bound memory)."""
    cfg = dynamics.config
    n, v, t_max = dynamics.num_envs, dynamics.num_views, cfg.t_max
    dest = dynamics.next_view[:v]  # [V, K]
    stop = dynamics.action_is_stop  # [K]
    dist = dynamics.action_distance  # [K]
    # preference order for ties: stop first, then moves by increasing range
    order = np.lexsort((np.arange(stop.size), dist, ~stop))
    values = np.zeros((t_max + 1, n, v))
    actions = np.full((t_max + 1, n, v), -1, dtype=np.int64)
    for lo in range(0, n, chunk):
        hi = min(n, lo + chunk)
        can = dynamics.can_view[lo:hi][:, dest]  # [n, V, K]
        reco = dynamics.recognisable[lo:hi][:, dest]  # [n, V, K] (False off the data region)
        final = rewards.terminal_reward(reco, stop, dist, cfg.reward)
        ongoing_cost = rewards.step_reward(stop, dist, cfg.reward)  # [K]
        ends = stop | ~can  # these end the episode whatever r is
        for r in range(1, t_max + 1):
            if r == 1:
                q = final
            else:
                prev = values[r - 1, lo:hi]  # [n, V]
                # [n, V, K]; off-grid entries unused (ends)
                future = prev[:, np.minimum(dest, v - 1)]
                q = np.where(ends, final, ongoing_cost + cfg.reward.gamma * future)
            if cfg.oob == 'mask':
                q = np.where(can, q, -np.inf)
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
