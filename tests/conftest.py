"""Fixtures shared by the end-to-end tests under tests/.

``trained_tiny_world``: the generator's tiny world on a 5 x 5 x 2 grid, a tiny classifier and
its split-1 per-view cache, built once per test run (about a minute) for the graph and bridge
tests, which only read it: under pytest-xdist the first worker to ask builds it into the run's
shared temporary folder while the others wait on a lock, then all of them read that one copy
(``build_once``, the root conftest.py).
``ludo_index_cache`` points ``LUDO_CACHE_DIR`` (the dataset index cache) of a module's processes
at the world's own folder for as long as the module runs.
``ros_node``: an rclpy node in its own context. ``stop_process``: SIGINT a child, kill it if it
hangs, return its output. ``ludo_run_args``: the ``ludo run`` command line on such a world.
``node_pids``: the node processes a ``ludo run`` said it started; ``wait_dead``: which of some
pids are still alive after a grace period (none, once a run has stopped).
"""

from __future__ import annotations

import contextlib
import itertools
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest


@contextlib.contextmanager
def _index_cache(path: Path) -> Iterator[None]:
    old = os.environ.get('LUDO_CACHE_DIR')
    os.environ['LUDO_CACHE_DIR'] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop('LUDO_CACHE_DIR', None)
        else:
            os.environ['LUDO_CACHE_DIR'] = old


@pytest.fixture(scope='session')
def trained_tiny_world(build_once) -> dict[str, Any]:
    base = build_once('trained_tiny_world', _build_tiny_world)
    root, art, index = base / 'world', base / 'art', base / 'index'
    return {'root': root, 'art': art, 'base': base, 'index': index}


def _build_tiny_world(base: Path) -> None:
    from ludo_bringup.cli import main
    from ludo_sim.grid import GridSpec
    from ludo_sim.synth.presets import get_preset
    from ludo_sim.synth.world import generate_world

    root, art, index = base / 'world', base / 'art', base / 'index'
    with _index_cache(index):
        generate_world(
            root,
            get_preset('tiny'),
            seed=0,
            workers=1,
            progress=False,
            grid=GridSpec.regular(nx=5, ny=5, nz=2),
        )
        common = ['--data', str(root), '--split', '1', '--artifacts', str(art)]
        common += ['--no-progress', '--threads', '1']
        train = ['perception', 'train', '--config', 'smoke', '--max-samples', '48']
        assert main(train + common) == 0
        assert main(['cache', 'build', '--chunk-envs', '2', '--feature-size', '32'] + common) == 0


@pytest.fixture(scope='session')
def ludo_index_cache():
    """``with ludo_index_cache(path):`` sets LUDO_CACHE_DIR for the block (module fixtures)."""
    return _index_cache


_node_numbers = itertools.count()


@pytest.fixture
def ros_node() -> Iterator[Any]:
    """An rclpy node in its own context (shut down afterwards whatever happens)."""
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f'ludo_test_{os.getpid()}_{next(_node_numbers)}', context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> tuple[str, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.communicate(timeout=5)


@pytest.fixture(scope='session')
def stop_process():
    """``stop_process(proc) -> (stdout, stderr)``: SIGINT, wait, then kill if it hangs."""
    return _stop_process


def _ludo_run_args(world: dict, method: str, episodes: int, seed: int, *extra: str) -> list[str]:
    return [
        str(Path(sys.executable).with_name('ludo')),
        'run',
        '--data',
        str(world['root']),
        '--artifacts',
        str(world['art']),
        '--split',
        '1',
        '--part',
        'test',
        '--method',
        method,
        '--episodes',
        str(episodes),
        '--seed',
        str(seed),
        *extra,
    ]


@pytest.fixture(scope='session')
def ludo_run_args():
    """``ludo_run_args(world, method, episodes, seed, *extra)``:
    a ``ludo run`` on split 1, test."""
    return _ludo_run_args


def _node_pids(stderr: str) -> dict[str, int]:
    m = re.search(r'started (.*) on ROS_DOMAIN_ID', stderr)
    assert m, f'no "started ... on ROS_DOMAIN_ID" line; stderr:\n{stderr[-3000:]}'
    return {name: int(pid) for name, pid in re.findall(r'(\w+) \(pid (\d+)\)', m.group(1))}


@pytest.fixture(scope='session')
def node_pids():
    """``node_pids(stderr) -> {node: pid}``: the nodes ``ludo run`` said it started."""
    return _node_pids


def _alive(pid: int) -> bool:
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state not in ('Z', 'X')


def _wait_dead(pids: list[int], timeout: float = 15.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


@pytest.fixture(scope='session')
def wait_dead():
    """``wait_dead(pids, timeout=15) -> [pid, ...]``: those still alive (not zombies) after
    waiting up to ``timeout`` seconds for all of them to end."""
    return _wait_dead
