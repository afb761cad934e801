"""ROS environment defaults for every Python entry point that may start rclpy.

scripts/ros-env does the same for shell entry points. Without LOCALHOST discovery Fast DDS
multicasts onto the network, which is forbidden on the machines this runs on. The ament prefix
is this installation's own (the venv that holds the ROS 2 wheels, and a colcon install this
package was installed to), so ``ludo run``, the nodes and ``ros2 run``-style look-ups work
whether or not a shell sourced anything: the ``ludo`` CLI must not depend on a wrapper.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Mapping, MutableMapping, Sequence
from pathlib import Path

DEFAULTS = {
    'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
    'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
}
AMENT_PREFIX_PATH = 'AMENT_PREFIX_PATH'
# Fast DDS (2.x) reads its default XML profile from this variable. LUDO's file shortens the
# reliable writers' heartbeat period (3 s -> 100 ms): a stopping node waits for its readers'
# acknowledgements, which come only when a heartbeat asks (the file says why). A user's own file
# is kept (and then their heartbeat period: each node may take up to 2 s more to stop).
FASTDDS_PROFILES_VAR = 'FASTRTPS_DEFAULT_PROFILES_FILE'
FASTDDS_PROFILE = Path(__file__).with_name('fastdds_profile.xml')
# rcl refuses other ids; Linux maps ids above 101 into the ephemeral port range
DOMAIN_ID_MAX = 232
_INDEX = Path('share', 'ament_index', 'resource_index')
_SETUP_FIX = 'run `bash scripts/setup.sh` (or `make setup`) to install the ROS 2 wheels'


def _indexed_prefix(start: Path, package: str, levels: int = 6) -> Path | None:
    """The nearest parent of ``start`` whose ament index lists ``package``."""
    for parent in list(start.parents)[:levels]:
        if (parent / _INDEX / 'packages' / package).is_file():
            return parent
    return None


def own_ament_prefixes() -> list[str]:
    """The ament prefixes of this installation, as ``source install/setup.bash`` would add them.

    The prefix that indexes rclpy (the venv: the ROS 2 wheels install their index there), and,
    when LUDO itself was installed by ``colcon build``, every package prefix of that install
    base (colcon marks a base with ``.colcon_install_layout``). An editable install has no index
    of its own: nodes are then found in the venv's ``bin/``.
    """
    prefixes: list[Path] = []
    rclpy = importlib.util.find_spec('rclpy')  # located, not imported
    if rclpy is not None and rclpy.origin:
        prefix = _indexed_prefix(Path(rclpy.origin).resolve(), 'rclpy')
        if prefix is not None:
            prefixes.append(prefix)
    if (Path(sys.prefix) / _INDEX / 'packages' / 'rclpy').is_file():
        prefixes.append(Path(sys.prefix).resolve())
    own = _indexed_prefix(Path(__file__).resolve(), __package__ or 'ludo_msgs_py')
    if own is not None:
        base = own.parent
        if (base / '.colcon_install_layout').is_file():
            prefixes += sorted(p for p in base.iterdir() if (p / _INDEX).is_dir())
        else:
            prefixes.append(own)
    unique = dict.fromkeys(str(p) for p in prefixes)
    return list(unique)


def ensure_ros_env(environ: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Set LUDO's ROS defaults where the user has not set them (with Fast DDS, LUDO's XML
    profile too: ``FASTDDS_PROFILE``), and append this installation's ament prefixes the user's
    ``AMENT_PREFIX_PATH`` lacks (kept first); returns the mapping."""
    env = os.environ if environ is None else environ
    for key, value in DEFAULTS.items():
        env.setdefault(key, value)
    if env['RMW_IMPLEMENTATION'] == DEFAULTS['RMW_IMPLEMENTATION'] and FASTDDS_PROFILE.is_file():
        env.setdefault(FASTDDS_PROFILES_VAR, str(FASTDDS_PROFILE))
    have = [p for p in env.get(AMENT_PREFIX_PATH, '').split(os.pathsep) if p]
    missing = [p for p in own_ament_prefixes() if p not in have]
    if missing:
        env[AMENT_PREFIX_PATH] = os.pathsep.join(have + missing)
    return env


def installed_rmw_implementations(environ: Mapping[str, str]) -> list[str]:
    """RMW implementations registered in the ament index of the prefixes (and this venv)."""
    prefixes = [p for p in environ.get(AMENT_PREFIX_PATH, '').split(os.pathsep) if p]
    found = set()
    for prefix in [*prefixes, sys.prefix]:
        index = Path(prefix) / _INDEX / 'rmw_typesupport'
        if index.is_dir():
            found.update(p.name for p in index.iterdir() if p.name.startswith('rmw_'))
    found.discard('rmw_implementation')  # the loader, which indexes itself there too
    return sorted(found)


def ros_env_problem(environ: Mapping[str, str] | None = None) -> str | None:
    """What would make rclpy fail to start in this environment, as one line with its fix; None
    when nothing does. Cheap (no rclpy import): the checks rcl itself would fail or abort on."""
    env = os.environ if environ is None else environ
    if importlib.util.find_spec('rclpy') is None:
        return f'rclpy is not installed for {sys.executable}: {_SETUP_FIX}'
    prefixes = [p for p in env.get(AMENT_PREFIX_PATH, '').split(os.pathsep) if p]
    if not any((Path(p) / _INDEX / 'packages' / 'rclpy').is_file() for p in prefixes):
        return (
            f'no prefix on AMENT_PREFIX_PATH ({env.get(AMENT_PREFIX_PATH) or "unset"}) indexes '
            f'rclpy, so ROS cannot find its packages: {_SETUP_FIX}'
        )
    raw = env.get('ROS_DOMAIN_ID', '')
    if raw.strip():
        try:
            domain = int(raw)
        except ValueError:
            domain = -1
        if not 0 <= domain <= DOMAIN_ID_MAX:
            return (
                f'ROS_DOMAIN_ID={raw!r} is not a domain id (0..{DOMAIN_ID_MAX}): export '
                f'ROS_DOMAIN_ID=<0..101>, or unset it (`ludo run` then picks a private one)'
            )
    wanted = env.get('RMW_IMPLEMENTATION', '')
    installed = installed_rmw_implementations(env)
    if wanted and installed and wanted not in installed:
        return (
            f'RMW_IMPLEMENTATION={wanted} is not installed (installed: {", ".join(installed)}): '
            f'export RMW_IMPLEMENTATION={installed[0]}, or unset it'
        )
    return None


def wants_help(argv: Sequence[str]) -> bool:
    """``-h``/``--help`` among a node's own arguments (those before ``--ros-args``), so a node can
    print its usage without starting rclpy; ``-p x:=--help`` after ``--ros-args`` is a
    parameter."""
    own = list(argv)
    if '--ros-args' in own:
        own = own[: own.index('--ros-args')]
    return '-h' in own or '--help' in own
