"""The AOD reward, paper eq. 3, and the discounted return of eq. 5: the one place they are defined.

    R(s, a) = +D1 - sigma * range   if the episode ends and the target is recognised
              -D1 - sigma * range   if the episode ends and it is not
              -D2 - sigma * range   otherwise
    sigma   = 0 for stop, C for a move

Every function is plain arithmetic, so it accepts Python scalars and numpy arrays alike (the
single-episode core and the batched vector env call the same code).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ludo_sim.aod.rules import GAMMA

ArrayLike = Any  # scalar or numpy array


@dataclass(frozen=True)
class RewardConfig:
    d1: float = 0.5  # base reward: +D1 on a recognised final view, -D1 otherwise
    d2: float = 0.01  # base cost of each non-final decision
    c: float = 0.01  # movement cost per unit of range (sigma for a move)
    gamma: float = GAMMA  # discount of eq. 5 (return = sum_t gamma^t R_t)

    def __post_init__(self) -> None:
        for name in ('d1', 'd2', 'c'):
            if getattr(self, name) < 0:
                raise ValueError(f'reward field {name!r} must be >= 0, got {getattr(self, name)}')
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f'reward field \'gamma\' must be in (0, 1], got {self.gamma}')


PAPER_REWARD = RewardConfig()


def sigma(is_stop: ArrayLike, cfg: RewardConfig = PAPER_REWARD) -> ArrayLike:
    """Movement cost coefficient: 0 for stop, C for a move."""
    return (1 - is_stop) * cfg.c


def terminal_reward(
    recognised: ArrayLike, is_stop: ArrayLike, rng: ArrayLike, cfg: RewardConfig = PAPER_REWARD
) -> ArrayLike:
    """Reward of the decision that ends the episode: +-D1 - sigma * range."""
    return (2 * recognised - 1) * cfg.d1 - sigma(is_stop, cfg) * rng


def step_reward(is_stop: ArrayLike, rng: ArrayLike, cfg: RewardConfig = PAPER_REWARD) -> ArrayLike:
    """Reward of a decision after which the episode continues: -D2 - sigma * range."""
    return -cfg.d2 - sigma(is_stop, cfg) * rng


def reward(
    terminal: ArrayLike,
    recognised: ArrayLike,
    is_stop: ArrayLike,
    rng: ArrayLike,
    cfg: RewardConfig = PAPER_REWARD,
) -> ArrayLike:
    """Eq. 3 for any mix of terminal and non-terminal
    decisions (recognised is ignored when not terminal)."""
    base = terminal * (2 * (recognised * terminal) - 1) * cfg.d1 - (1 - terminal) * cfg.d2
    return base - sigma(is_stop, cfg) * rng


def discounted(rewards: list[float], cfg: RewardConfig = PAPER_REWARD) -> float:
    """Eq. 5 for one episode's rewards: sum_t gamma^t R_t."""
    return float(sum(r * cfg.gamma**t for t, r in enumerate(rewards)))
