"""Test-suite guards shared by every test under tests/ and ros2_ws/src/*/test.

The suite refuses to start without LOCALHOST discovery (DDS would multicast onto the network),
and gives each test run its own ROS_DOMAIN_ID so concurrent runs on one machine do not see each
other. Subprocesses inherit both. Under pytest-xdist (``scripts/run-tests.sh`` runs ``-n 2``) each
worker process has a domain of its own (the run's, shifted by the worker's number), so the ROS
tests of two workers never discover each other's nodes, and the tests of a module that share a
module-scoped fixture (a built cache, a recorded bag, a browser) run on one worker, which builds
the fixture once (``--dist loadgroup``); every other test goes to whichever worker is free.
"""

from __future__ import annotations

import os

import pytest


def pytest_configure(config: pytest.Config) -> None:
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        raise pytest.UsageError(
            'ROS_AUTOMATIC_DISCOVERY_RANGE must be LOCALHOST for the LUDO tests (DDS must not '
            'multicast onto the network). Run `make test`, '
            'or prefix the command with scripts/ros-env.'
        )
    if 'LUDO_TEST_DOMAIN_ID' not in os.environ:
        # 1..100: valid Fast DDS domains on Linux with room for many participants each. The
        # xdist workers inherit it from the controller, which configures first.
        os.environ['LUDO_TEST_DOMAIN_ID'] = str(1 + os.getpid() % 100)
    os.environ['ROS_DOMAIN_ID'] = str(worker_domain_id(int(os.environ['LUDO_TEST_DOMAIN_ID'])))
    if os.environ.get('PYTEST_XDIST_WORKER'):
        # one core per worker: torch's default of every core in two workers oversubscribes the
        # machine and starves the other worker's real-time tests (the vehicle emulator's
        # setpoint-stream and failsafe timings); a test or command asking for N threads gets N
        os.environ.setdefault('OMP_NUM_THREADS', '1')
    # pytest-xdist declares it; without xdist (-p no:xdist) the groups below are inert
    config.addinivalue_line('markers', 'xdist_group(name): run on the same xdist worker')


def worker_domain_id(run_domain: int, worker: str | None = None) -> int:
    """The ROS domain of this test process: the run's own, or under xdist worker ``gwN`` the
    run's shifted by N + 1 (wrapping within 1..100), so no two workers of a run share one."""
    worker = os.environ.get('PYTEST_XDIST_WORKER') if worker is None else worker
    if not worker:
        return run_domain
    return 1 + (run_domain + int(worker.removeprefix('gw'))) % 100


@pytest.hookimpl(tryfirst=True)  # before xdist's own hook reads the groups
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # scripts/run-tests.sh runs the suite in two phases: the parallel one without the tests
    # marked serial, then those alone in one process (LUDO_TEST_PHASE unset: everything)
    phase = os.environ.get('LUDO_TEST_PHASE')
    if phase in ('parallel', 'serial'):
        wanted = phase == 'serial'
        keep = [i for i in items if (i.get_closest_marker('serial') is not None) == wanted]
        dropped = [i for i in items if (i.get_closest_marker('serial') is not None) != wanted]
        if dropped:
            config.hook.pytest_deselected(items=dropped)
            items[:] = keep
    for item in items:
        info = getattr(item, '_fixtureinfo', None)
        defs = info.name2fixturedefs.values() if info is not None else ()
        if any(d[-1].scope in ('module', 'class') for d in defs if d):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split('::')[0]))
