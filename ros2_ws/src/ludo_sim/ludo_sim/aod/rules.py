"""The paper's episode rules as defaults, declared once: ``EnvConfig``, ``RewardConfig``, the
evaluating commands' options (``options.py``) and the replay/policy node parameters
(``replay.EPISODE_PARAMS``) all take them from here. No numpy, so ``--help`` stays fast."""

from __future__ import annotations

from ludo_msgs_py.actions import DEFAULT_MAX_RANGE

T_MAX = 4  # decisions per episode at most (paper T_max)
MAX_RANGE = DEFAULT_MAX_RANGE  # A: moves of 1..A cells
OOB_MODES = ('discard', 'mask')  # leaving the data region: end and exclude the episode / forbid
OOB = 'discard'  # the paper's
GAMMA = 0.9  # discount of eq. 5
