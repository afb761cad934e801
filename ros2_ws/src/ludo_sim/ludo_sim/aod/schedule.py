"""Which evaluation episode starts where: one schedule for the in-process evaluator
(``ludo_policy.evaluate``), the ROS replay node (``ludo_sim.replay``) and bag replay
(``ludo_bridge.eval_bag``), so "episode k of seed s" is the same episode everywhere.
"""

from __future__ import annotations

import numpy as np

from ludo_sim.aod.core import Dynamics


def episode_starts(dynamics: Dynamics, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(env [N], start view [N]) of evaluation episodes 0..N-1: a pure function of (tables, N,
    seed).

    Environments are taken cyclically over the startable ones, each start view uniformly among
    the environment's valid, localisable views. Every consumer of "episode k of seed s" (the
    in-process evaluator, the ROS replay node) calls this, so they run the same episodes.
    """
    if int(episodes) < 1:
        raise ValueError(f'episodes must be >= 1, got {episodes}')
    envs = dynamics.startable_envs[np.arange(int(episodes)) % dynamics.startable_envs.size]
    u = np.random.default_rng(int(seed)).random(int(episodes))
    _, views = dynamics.sample_start(None, u, envs)
    return envs.astype(np.int64), np.asarray(views, dtype=np.int64)


def evaluation_seeds(seed: int) -> tuple[int, int]:
    """(start-view seed, policy seed) of an evaluation seed: one derivation for every consumer."""
    env_seed, policy_seed = (
        int(s.generate_state(1)[0]) for s in np.random.SeedSequence(int(seed)).spawn(2)
    )
    return env_seed, policy_seed
