"""The episode options every evaluating command shares (`ludo policy eval`, `ludo run`): one
declaration of ``--t-max``, ``--max-range``, ``--oob`` and ``--gamma`` and the ``EnvConfig``
they make. Importing this module costs no numpy (the commands' ``--help`` stays fast)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ludo_msgs_py.cli_types import MAX_RANGE, MAX_T_MAX, max_range_int, probability, t_max_int
from ludo_sim.aod import rules

if TYPE_CHECKING:
    from ludo_sim.aod.core import EnvConfig


def add_episode_options(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--t-max``, ``--max-range``, ``--oob`` and ``--gamma``, with the paper's defaults."""
    p.add_argument(
        '--t-max',
        type=t_max_int,
        default=rules.T_MAX,
        help=f'decisions per episode at most (T_max), 1..{MAX_T_MAX}',
    )
    p.add_argument(
        '--max-range',
        type=max_range_int,
        default=rules.MAX_RANGE,
        help=f'action ranges 1..A, A in 1..{MAX_RANGE}',
    )
    p.add_argument(
        '--oob',
        choices=rules.OOB_MODES,
        default=rules.OOB,
        help="out-of-bounds moves: "
        "'discard' ends and excludes the episode (paper), 'mask' forbids them",
    )
    p.add_argument(
        '--gamma',
        type=probability,
        default=rules.GAMMA,
        help='discount of the reported return and of the oracle\'s objective (paper: 0.9)',
    )


def env_config_from_args(args: argparse.Namespace) -> EnvConfig:
    """The ``EnvConfig`` of parsed ``add_episode_options`` (ValueError: a bad combination)."""
    from ludo_sim.aod.core import EnvConfig
    from ludo_sim.aod.reward import RewardConfig

    return EnvConfig(
        t_max=args.t_max,
        max_range=args.max_range,
        oob=args.oob,
        reward=RewardConfig(gamma=args.gamma),
    )
