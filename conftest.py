"""Test-suite guards shared by every test under tests/ and ros2_ws/src/*/test.

The suite refuses to start without LOCALHOST discovery (DDS would multicast onto the network),
and gives each test run its own ROS_DOMAIN_ID so concurrent runs on one machine do not see each
other. Subprocesses inherit both. Under pytest-xdist (``scripts/run-tests.sh`` runs ``-n 2``) each
worker process has a domain of its own (the run's, shifted by the worker's number), so the ROS
tests of two workers never discover each other's nodes.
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


def worker_domain_id(run_domain: int, worker: str | None = None) -> int:
    """The ROS domain of this test process: the run's own, or under xdist worker ``gwN`` the
    run's shifted by N + 1 (wrapping within 1..100), so no two workers of a run share one."""
    worker = os.environ.get('PYTEST_XDIST_WORKER') if worker is None else worker
    if not worker:
        return run_domain
    return 1 + (run_domain + int(worker.removeprefix('gw'))) % 100
