"""Heuristic baselines of the benchmark: passive (stop at once), random, forward (north, 1 unit).

They see nothing but the step context (the action mask in mask mode), so they show what the
environment gives for free: passive = the recognition rate of the first view, random and
forward = the paper's heuristic rows (Table III).
"""

from __future__ import annotations

import numpy as np

from ludo_msgs_py.actions import ActionType, to_flat
from ludo_policy.evaluate import StepContext


class PassivePolicy:
    """Stop at once: classify from the first view (traditional passive perception)."""

    name = 'passive'

    def __init__(self, max_range: int):
        self.stop = to_flat(ActionType.STOP, 1, max_range)

    def reset(self, num_envs: int, seed: int) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray], ctx: StepContext) -> np.ndarray:
        return np.full(ctx.view.shape[0], self.stop, dtype=np.int64)


class RandomPolicy:
    """Uniform over all 7 * A actions (over the unmasked ones when ``masked``), seeded."""

    name = 'random'

    def __init__(self, max_range: int, masked: bool = False):
        self.max_range = max_range
        self.masked = masked
        self.rng = np.random.default_rng(0)

    def reset(self, num_envs: int, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, obs: dict[str, np.ndarray], ctx: StepContext) -> np.ndarray:
        b, k = ctx.action_mask.shape
        if not self.masked:
            return self.rng.integers(0, k, size=b)
        # uniform among allowed actions: the argmax of masked uniform noise
        noise = np.where(ctx.action_mask, self.rng.random((b, k)), -1.0)
        return noise.argmax(axis=1)


class ForwardPolicy:
    """Always north by one unit until T_max ends the episode (paper's "forward" heuristic).

    In mask mode a masked north move becomes stop (the drone cannot go on); in discard mode it
    leaves the data region like any other move would.
    """

    name = 'forward'

    def __init__(self, max_range: int, masked: bool = False):
        self.north = to_flat(ActionType.NORTH, 1, max_range)
        self.stop = to_flat(ActionType.STOP, 1, max_range)
        self.masked = masked

    def reset(self, num_envs: int, seed: int) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray], ctx: StepContext) -> np.ndarray:
        actions = np.full(ctx.view.shape[0], self.north, dtype=np.int64)
        if self.masked:
            actions[~ctx.action_mask[:, self.north]] = self.stop
        return actions
