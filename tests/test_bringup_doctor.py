"""`ludo doctor`: the check functions on given environments, and the command end to end."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ludo_bringup import doctor
from ludo_bringup.doctor import FAIL, OK, SKIP, WARN

LUDO = Path(sys.executable).parent / 'ludo'


def test_discovery_range_must_be_localhost() -> None:
    assert (
        doctor.check_discovery_range({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}).status == OK
    )
    missing = doctor.check_discovery_range({})
    assert missing.status == FAIL and 'multicast' in missing.detail
    assert 'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST' in missing.fix
    assert doctor.check_discovery_range({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}).status == FAIL


@pytest.mark.parametrize(
    'value, status',
    [
        (None, OK),
        ('0', OK),
        ('42', OK),
        ('101', OK),
        ('150', WARN),
        ('233', FAIL),
        ('-1', FAIL),
        ('abc', FAIL),
    ],
)
def test_domain_id_range(value: str | None, status: str) -> None:
    env = {} if value is None else {'ROS_DOMAIN_ID': value}
    result = doctor.check_domain_id(env)
    assert result.status == status, result
    if status != OK:
        assert result.fix.startswith('export ROS_DOMAIN_ID=')


def test_python_version() -> None:
    assert doctor.check_python((3, 11, 7)).status == OK
    wrong = doctor.check_python((3, 12, 1))
    assert wrong.status == FAIL and '3.12.1' in wrong.detail


def test_library_check_reports_import_failures_and_versions() -> None:
    assert doctor.check_library('numpy', 'numpy').status == OK
    broken = doctor.check_library('ludo_no_such_module_xyz', 'ludo-no-such-dist')
    assert broken.status == FAIL and 'ModuleNotFoundError' in broken.detail
    import numpy

    off_pin = doctor.check_library('numpy', 'numpy', {'numpy': '0.0.1'})
    assert (
        off_pin.status == WARN
        and numpy.__version__ in off_pin.detail
        and '0.0.1' in off_pin.detail
    )


def test_requirements_pins_are_read(tmp_path: Path) -> None:
    req = tmp_path / 'requirements.txt'
    req.write_text(
        '# comment\ntorch==2.14.1\nros-jazzy-rclpy[fastrtps]==7.1.6\nmcap_ros2_support==0.6.0 ; '
        'python_version>"3"\n'
    )
    assert doctor._pins(req) == {
        'torch': '2.14.1',
        'ros-jazzy-rclpy': '7.1.6',
        'mcap-ros2-support': '0.6.0',
    }
    assert doctor.find_requirements() == Path(__file__).resolve().parents[1] / 'requirements.txt'


def test_ludo_packages_and_missing_package() -> None:
    for pkg in doctor.LUDO_PACKAGES:
        assert doctor.check_ludo_package(pkg).status == OK, pkg
    assert doctor.check_ludo_package('ludo_no_such_pkg').status == FAIL


def test_rmw_mismatch_is_a_failure() -> None:
    assert doctor.check_rmw({}, 'rmw_fastrtps_cpp').status == OK
    assert (
        doctor.check_rmw({'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}, 'rmw_fastrtps_cpp').status
        == OK
    )
    bad = doctor.check_rmw({'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}, 'rmw_fastrtps_cpp')
    assert bad.status == FAIL and bad.fix == 'export RMW_IMPLEMENTATION=rmw_fastrtps_cpp'


def test_uninstalled_rmw_is_caught_in_the_child() -> None:
    """rcl aborts a process that asks for an RMW it does not have; the doctor survives it."""
    env = dict(os.environ, RMW_IMPLEMENTATION='rmw_cyclonedds_cpp')
    results = doctor.check_ros_wheels(env)
    assert [r.status for r in results] == [FAIL]
    assert 'rmw_cyclonedds_cpp' in results[0].detail and 'rmw_fastrtps_cpp' in results[0].fix


def test_ros_wheels_import_in_the_test_env() -> None:
    results = {r.check: r for r in doctor.check_ros_wheels(os.environ)}
    for name in doctor.ROS_MODULES:
        assert results[f'ros: {name}'].status == OK, results[f'ros: {name}']
    assert results['ros: message type support'].status == OK
    assert results['RMW implementation'].status == OK


def test_rclpy_probe_is_not_started_without_localhost(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_child(*_a, **_k):
        raise AssertionError('the rclpy probe must not start without LOCALHOST discovery')

    monkeypatch.setattr(doctor, 'run_probe', no_child)
    for env in ({}, {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}):
        result = doctor.check_rclpy_node(env)
        assert result.status == SKIP and 'LOCALHOST' in result.fix


@pytest.mark.ros
def test_rclpy_probe_starts_a_node() -> None:
    result = doctor.check_rclpy_node(os.environ)
    assert result.status == OK, result
    assert f"domain {os.environ['ROS_DOMAIN_ID']}" in result.detail


def test_probe_env_always_forces_localhost() -> None:
    assert (
        doctor._probe_env({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})[
            'ROS_AUTOMATIC_DISCOVERY_RANGE'
        ]
        == 'LOCALHOST'
    )


def test_user_environment_drops_cli_defaults() -> None:
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'HOME': '/h'}
    assert doctor.user_environment(env, ['ROS_AUTOMATIC_DISCOVERY_RANGE']) == {'HOME': '/h'}


def test_table_has_fix_column_for_problems_only() -> None:
    rows = [
        doctor.CheckResult('a', OK, 'fine', 'ignored'),
        doctor.CheckResult('b', FAIL, 'broken', 'do this'),
    ]
    table = doctor.format_table(rows).splitlines()
    assert table[0].split(' | ') == ['check', 'status', 'detail', 'fix']
    assert 'ignored' not in table[2] and table[3].endswith('do this')


@pytest.mark.slow
@pytest.mark.ros
def test_doctor_passes_in_the_test_env(tmp_path: Path) -> None:
    out = tmp_path / 'doctor.json'
    proc = subprocess.run(
        [str(LUDO), 'doctor', '--json', str(out)], capture_output=True, text=True, timeout=180
    )
    report = json.loads(out.read_text())
    failed = [c for c in report['checks'] if c['status'] == FAIL]
    assert proc.returncode == 0 and report['ok'] and not failed, failed or proc.stderr
    statuses = {c['check']: c['status'] for c in report['checks']}
    assert statuses['rclpy init/node/shutdown'] == OK
    assert statuses['ROS_AUTOMATIC_DISCOVERY_RANGE'] == OK
    header = proc.stdout.splitlines()[0].split(' | ')
    assert [h.strip() for h in header] == ['check', 'status', 'detail', 'fix']


@pytest.mark.slow
def test_doctor_fails_without_localhost_and_never_starts_rclpy() -> None:
    env = {k: v for k, v in os.environ.items() if k != 'ROS_AUTOMATIC_DISCOVERY_RANGE'}
    proc = subprocess.run(
        [str(LUDO), 'doctor', '--json'], env=env, capture_output=True, text=True, timeout=180
    )
    assert proc.returncode == 1
    report = json.loads(proc.stdout)
    statuses = {c['check']: c for c in report['checks']}
    assert statuses['ROS_AUTOMATIC_DISCOVERY_RANGE']['status'] == FAIL
    assert statuses['rclpy init/node/shutdown']['status'] == SKIP
    assert 'fix: export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST' in proc.stderr
