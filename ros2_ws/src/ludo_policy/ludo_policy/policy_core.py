"""The policy node's pure core:
which episode/step an observation is, the StepContext, the decision.

``policy_node.PolicyNode`` is the thin ROS shell; this module is tested without rclpy.

* ``EpisodeTracker`` knows episode k and step t of every observation the replay publishes: it
  runs the same schedule (``ludo_sim.replay.schedule``: ``episode_starts`` of the evaluation
  seed) and applies its own decisions with the same ``Dynamics.transition`` as the replay, so it
  knows when an episode ends and whether the replay will show the final view (an episode that
  ends on its T_max-th move) that must not be decided on. An ``EpisodeResult`` it did not
  expect (the replay aborted an episode) resynchronises it.
* ``DecisionMaker`` serves any policy of the evaluator's protocol (``reset``/``act`` with a
  ``StepContext``): heuristics by method name through ``ludo_policy.methods.build_policy`` (the
  one registry), learned ones from a run directory; epsilon-greedy on top (0 = greedy), and it
  turns the flat action into a ``PolicyDecision`` (with the dual-branch Q-values when the policy
  has them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ludo_msgs_py.actions import displacement, from_flat
from ludo_msgs_py.params import NodeParams, Param, pick
from ludo_msgs_py.records import PolicyDecision
from ludo_policy.evaluate import StepContext
from ludo_sim.aod.core import Dynamics
from ludo_sim.replay import EPISODE_PARAMS

POLICY_PARAMS = NodeParams(
    'policy',
    (
        Param(
            'method',
            'passive',
            'heuristic or reference policy by name (passive, random, forward, oracle)',
        ),
        Param('policy', '', 'a learned policy run directory instead of a method'),
        Param('classifier', '', "checkpoint whose trunk computes a learned policy's features"),
        Param(
            'epsilon',
            0.0,
            'epsilon-greedy exploration (0: greedy)',
            low=0.0,
            high=1.0,
            runtime=True,
        ),
        Param('threads', 1, 'torch threads (learned policies)'),
        *pick(
            EPISODE_PARAMS,
            *(p.name for p in EPISODE_PARAMS),
            artifacts="holds cache/split<k>/<part>; the replay's episodes: give both nodes the "
            'same values (`ludo run` does)',
        ),
    ),
)
"""Every parameter of the policy node (executable ``policy``), its YAML and ``--help``."""


class PolicyNodeError(ValueError):
    """Root of the policy node's errors (bad parameters, a checkpoint that does not fit)."""


@dataclass(frozen=True)
class Situation:
    """Where an observation stands in the schedule."""

    episode: int
    env_index: int
    view: int
    t: int
    prev_action: int  # -1 before the first decision


class EpisodeTracker:
    """Episode/step bookkeeping of the observation stream (see the module docstring)."""

    def __init__(self, dynamics: Dynamics, envs: np.ndarray, starts: np.ndarray):
        self.dynamics = dynamics
        self.envs, self.starts = np.asarray(envs, np.int64), np.asarray(starts, np.int64)
        self.k = 0
        self.t = 0
        self.prev_action = -1
        self.expect_final = False
        self.desyncs = 0
        self.last: tuple[int, int] | None = None  # (stamp, view) of the last decided observation

    @property
    def done(self) -> bool:
        return self.k >= self.envs.size

    def observe(self, view: int) -> Situation | None:
        """The situation of a new observation at ``view``;
        None when it is a final view (not decided)."""
        if self.expect_final:
            self.expect_final = False
            self._next_episode()
            return None
        if self.done:
            return None
        if self.t == 0 and int(view) != int(self.starts[self.k]):
            self.desyncs += 1
        return Situation(self.k, int(self.envs[self.k]), int(view), self.t, self.prev_action)

    def decided(self, situation: Situation, action: int) -> None:
        """Advance with the decision taken in ``situation`` (the replay's rules, same arrays)."""
        tr = self.dynamics.transition(
            situation.env_index, situation.view, situation.t, int(action)
        )
        if bool(tr.terminated):
            if int(tr.view) != situation.view:
                self.expect_final = True
            else:
                self._next_episode()
        else:
            self.t += 1
            self.prev_action = int(action)

    def on_episode_result(self, episode: int) -> bool:
        """An episode ended on the replay's side; True when that resynchronised the tracker.

        Normally the tracker has already moved past it (or still waits for its final view);
        a result for the episode it is in means the replay aborted that episode (a timeout).
        """
        if episode < self.k or (episode == self.k and self.expect_final):
            return False
        self.desyncs += 1
        self.k, self.t, self.prev_action, self.expect_final = int(episode) + 1, 0, -1, False
        return True

    def _next_episode(self) -> None:
        self.k += 1
        self.t = 0
        self.prev_action = -1


def split_q(joint: np.ndarray, max_range: int) -> tuple[list[float], list[float]]:
    """(q_type [7], q_range [A]) of a flat joint Q vector [7*A] of a dual-branch head.

    q(type, range) = q_type + q_range is additive, so the row means and the centred column
    means reproduce it exactly: q_type = mean over ranges, q_range = column mean - grand mean.
    """
    q = np.asarray(joint, np.float64).reshape(-1, max_range)
    q_type = q.mean(axis=1)
    q_range = q.mean(axis=0) - q.mean()
    return [float(v) for v in q_type], [float(v) for v in q_range]


class DecisionMaker:
    """One policy object served one observation at a time (B = 1)."""

    def __init__(
        self, policy: Any, name: str, dynamics: Dynamics, epsilon: float = 0.0, seed: int = 0
    ):
        if not 0.0 <= float(epsilon) <= 1.0:
            raise PolicyNodeError(f'epsilon {epsilon!r} must be in 0..1')
        self.policy, self.name, self.dynamics = policy, name, dynamics
        self.epsilon = float(epsilon)
        self.rng = np.random.default_rng(seed)
        self.max_range = dynamics.config.max_range
        self.seed = int(seed)
        policy.reset(1, self.seed)

    def warm_up(self, obs: dict[str, np.ndarray], s: Situation) -> None:
        """One decision thrown away, then the policy reset as new: the network's first pass
        (torch allocations, kernel selection: seconds on a loaded CPU) is paid before the node
        is wired instead of on the run's first observation; no state or random draw survives."""
        self.policy.act(obs, self.context(s))
        self.policy.reset(1, self.seed)
        if hasattr(self.policy, 'last_q'):
            self.policy.last_q = None

    def context(self, s: Situation) -> StepContext:
        env = np.array([s.env_index], np.int64)
        view = np.array([s.view], np.int64)
        mask = np.asarray(self.dynamics.valid_action_mask(env, view), bool).reshape(1, -1)
        return StepContext(env, view, np.array([s.t], np.int64), mask, self.dynamics)

    def act(
        self, obs: dict[str, np.ndarray], s: Situation
    ) -> tuple[int, list[float], list[float]]:
        """(flat action, q_type, q_range) for one observation."""
        ctx = self.context(s)
        action = int(np.asarray(self.policy.act(obs, ctx)).reshape(-1)[0])
        q = getattr(self.policy, 'last_q', None)
        q_type, q_range = ([], []) if q is None else split_q(np.asarray(q)[0], self.max_range)
        if self.epsilon > 0 and self.rng.random() < self.epsilon:
            k = ctx.action_mask.shape[1]
            allowed = (
                np.flatnonzero(ctx.action_mask[0])
                if self.dynamics.config.oob == 'mask'
                else np.arange(k)
            )
            action = int(self.rng.choice(allowed))
        return action, q_type, q_range

    def decision(
        self, stamp_ns: int, s: Situation, action: int, q_type: list[float], q_range: list[float]
    ) -> PolicyDecision:
        kind, rng = from_flat(action, self.max_range)
        cell = self.dynamics.grid.cell_of_index(s.view)
        d = displacement(kind, rng)
        target = tuple(c + x for c, x in zip(cell, d))
        is_stop = kind.name == 'STOP'
        return PolicyDecision(
            int(stamp_ns),
            self.name,
            s.t,
            'stop' if is_stop else 'move',
            kind.name.lower(),
            rng,
            self.max_range,
            cell,
            target,
            tuple(q_type),
            tuple(q_range),
        )
