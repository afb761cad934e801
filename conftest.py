"""Test-suite guards shared by every test under tests/ and ros2_ws/src/*/test.

The suite refuses to start without LOCALHOST discovery (DDS would multicast onto the network),
and gives each test run its own ROS_DOMAIN_ID so concurrent runs on one machine do not see each
other. Subprocesses inherit both.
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
        # 1..100: valid Fast DDS domains on Linux with room for many participants each.
        os.environ['LUDO_TEST_DOMAIN_ID'] = str(1 + os.getpid() % 100)
    os.environ['ROS_DOMAIN_ID'] = os.environ['LUDO_TEST_DOMAIN_ID']
