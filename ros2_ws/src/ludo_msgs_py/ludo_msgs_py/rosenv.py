"""ROS environment defaults for every Python entry point that may start rclpy.

scripts/ros-env does the same for shell entry points. Without LOCALHOST discovery Fast DDS
multicasts onto the network, which is forbidden on the machines this runs on.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping, Sequence

DEFAULTS = {
    'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
    'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
}


def ensure_ros_env(environ: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Set LUDO's ROS defaults where the user has not set them; returns the mapping."""
    env = os.environ if environ is None else environ
    for key, value in DEFAULTS.items():
        env.setdefault(key, value)
    return env


def wants_help(argv: Sequence[str]) -> bool:
    """``-h``/``--help`` among a node's own arguments (those before ``--ros-args``), so a node can
    print its usage without starting rclpy; ``-p x:=--help`` after ``--ros-args`` is a
    parameter."""
    own = list(argv)
    if '--ros-args' in own:
        own = own[: own.index('--ros-args')]
    return '-h' in own or '--help' in own
