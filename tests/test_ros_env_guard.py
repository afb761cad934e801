"""The ROS hygiene every process relies on: LOCALHOST discovery, a per-run domain id."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _env_without(*names: str) -> dict[str, str]:
    env = dict(os.environ)
    for name in names:
        env.pop(name, None)
    return env


def test_suite_refuses_to_start_without_localhost_discovery() -> None:
    env = _env_without('ROS_AUTOMATIC_DISCOVERY_RANGE')
    target = f'{Path(__file__).relative_to(REPO)}::test_run_has_its_own_domain_id'
    proc = subprocess.run(
        [sys.executable, '-m', 'pytest', '-q', target],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    assert 'ROS_AUTOMATIC_DISCOVERY_RANGE must be LOCALHOST' in proc.stdout + proc.stderr


def test_run_has_its_own_domain_id() -> None:
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    domain = int(os.environ['ROS_DOMAIN_ID'])
    assert 1 <= domain <= 100
    assert os.environ['LUDO_TEST_DOMAIN_ID'] == str(domain)


def test_ros_env_wrapper_sets_localhost_and_keeps_a_user_value() -> None:
    wrapper = str(REPO / 'scripts' / 'ros-env')
    printenv = ['bash', '-c', 'echo "$ROS_AUTOMATIC_DISCOVERY_RANGE"']
    unset = subprocess.run(
        [wrapper, *printenv],
        env=_env_without('ROS_AUTOMATIC_DISCOVERY_RANGE'),
        capture_output=True,
        text=True,
        check=True,
    )
    assert unset.stdout.strip() == 'LOCALHOST'
    kept = subprocess.run(
        [wrapper, *printenv],
        env={**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'OFF'},
        capture_output=True,
        text=True,
        check=True,
    )
    assert kept.stdout.strip() == 'OFF'


def test_python_entry_points_get_the_same_default() -> None:
    from ludo_msgs_py.rosenv import ensure_ros_env

    env = ensure_ros_env({})
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert (
        ensure_ros_env({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})[
            'ROS_AUTOMATIC_DISCOVERY_RANGE'
        ]
        == 'SUBNET'
    )
