"""The ROS hygiene every process relies on: LOCALHOST discovery, a per-run domain id."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def worker_domain_id(run_domain: int, worker: str) -> int:
    """The root conftest's own function (a conftest is not importable by name)."""
    spec = importlib.util.spec_from_file_location('ludo_root_conftest', REPO / 'conftest.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.worker_domain_id(run_domain, worker)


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
    run_domain = int(os.environ['LUDO_TEST_DOMAIN_ID'])
    worker = os.environ.get('PYTEST_XDIST_WORKER')
    assert domain == (run_domain if not worker else worker_domain_id(run_domain, worker))


def test_xdist_workers_of_one_run_never_share_a_domain() -> None:
    for run_domain in (1, 57, 99, 100):
        domains = [worker_domain_id(run_domain, f'gw{n}') for n in range(99)]
        assert len(set(domains)) == 99 and all(1 <= d <= 100 for d in domains)
        assert run_domain not in domains  # nor the controller's
    assert worker_domain_id(42, '') == 42  # not under xdist: the run's own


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


def test_fast_dds_gets_ludos_profile_unless_the_user_names_one() -> None:
    from lxml import etree

    from ludo_msgs_py.rosenv import FASTDDS_PROFILE, FASTDDS_PROFILES_VAR, ensure_ros_env

    assert ensure_ros_env({})[FASTDDS_PROFILES_VAR] == str(FASTDDS_PROFILE)
    mine = {FASTDDS_PROFILES_VAR: '/etc/my_profiles.xml'}
    assert ensure_ros_env(mine)[FASTDDS_PROFILES_VAR] == '/etc/my_profiles.xml'
    other_rmw = ensure_ros_env({'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'})
    assert FASTDDS_PROFILES_VAR not in other_rmw
    # the writers' default profile, with a heartbeat period well under Fast DDS's 3 s
    ns = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    writer = etree.parse(str(FASTDDS_PROFILE)).find('p:data_writer', ns)
    assert writer.get('is_default_profile') == 'true'
    period = writer.find('p:times/p:heartbeatPeriod', ns)
    seconds = int(period.findtext('p:sec', namespaces=ns))
    seconds += int(period.findtext('p:nanosec', namespaces=ns)) / 1e9
    assert 0 < seconds <= 0.2


# ------------------------------------------------------------------ no environment trap (issue 21)
def _scrubbed_env(**extra: str) -> dict[str, str]:
    """A login shell's environment, as a new user runs `.venv/bin/ludo` (no scripts/ros-env):
    no AMENT_PREFIX_PATH, no RMW_IMPLEMENTATION; LOCALHOST discovery and the run's domain kept,
    so nothing here ever multicasts onto the network."""
    env = {
        'PATH': '/usr/bin:/bin',
        'HOME': os.environ.get('HOME', '/root'),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'ROS_DOMAIN_ID': os.environ['ROS_DOMAIN_ID'],
    }
    env.update(extra)
    return env


def test_the_ament_prefix_is_this_installation_and_the_users_comes_first() -> None:
    from ludo_msgs_py.rosenv import ensure_ros_env, own_ament_prefixes, ros_env_problem

    own = own_ament_prefixes()
    assert own and all(
        (Path(p) / 'share/ament_index/resource_index/packages').is_dir() for p in own
    )
    assert str(Path(sys.prefix).resolve()) in own  # the venv indexes rclpy's packages
    env = ensure_ros_env({})
    assert env['AMENT_PREFIX_PATH'].split(os.pathsep) == own
    assert ros_env_problem(env) is None
    kept = ensure_ros_env({'AMENT_PREFIX_PATH': '/opt/ros/jazzy'})['AMENT_PREFIX_PATH']
    assert kept.split(os.pathsep) == ['/opt/ros/jazzy', *own]
    again = ensure_ros_env({'AMENT_PREFIX_PATH': env['AMENT_PREFIX_PATH']})
    assert again['AMENT_PREFIX_PATH'] == env['AMENT_PREFIX_PATH']  # nothing appended twice


def test_a_broken_ros_environment_is_one_line_naming_what_and_the_fix() -> None:
    from ludo_msgs_py.rosenv import ensure_ros_env, ros_env_problem

    good = dict(ensure_ros_env({}))
    cases = {
        'AMENT_PREFIX_PATH': ({'AMENT_PREFIX_PATH': '/nowhere'}, 'scripts/setup.sh'),
        "ROS_DOMAIN_ID='abc'": ({'ROS_DOMAIN_ID': 'abc'}, 'export ROS_DOMAIN_ID='),
        "ROS_DOMAIN_ID='999'": ({'ROS_DOMAIN_ID': '999'}, 'export ROS_DOMAIN_ID='),
        'RMW_IMPLEMENTATION=rmw_nonesuch_cpp': (
            {'RMW_IMPLEMENTATION': 'rmw_nonesuch_cpp'},
            'export RMW_IMPLEMENTATION=rmw_fastrtps_cpp',
        ),
    }
    for what, (change, fix) in cases.items():
        problem = ros_env_problem({**good, **change})
        assert problem is not None and '\n' not in problem, what
        assert what in problem and fix in problem, problem


def test_ludo_run_in_a_broken_ros_environment_says_so_in_one_line(tmp_path: Path) -> None:
    """Checked before any work: exit 2, one line, no traceback (rcl would exit 102 or raise)."""
    ludo = str(Path(sys.executable).with_name('ludo'))
    args = [ludo, 'run', '--artifacts', str(tmp_path), '--method', 'forward', '--no-progress']
    proc = subprocess.run(
        args,
        env=_scrubbed_env(RMW_IMPLEMENTATION='rmw_nonesuch_cpp'),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in proc.stderr, proc.stderr
    assert 'RMW_IMPLEMENTATION=rmw_nonesuch_cpp is not installed' in lines[0]


@pytest.mark.slow
@pytest.mark.ros
def test_ludo_run_works_without_scripts_ros_env(trained_tiny_world, tmp_path: Path) -> None:
    """The trap of issue 21: `.venv/bin/ludo run` without scripts/ros-env died in a child with
    `OSError: Environment variable 'AMENT_PREFIX_PATH' is not set or empty`. Now the CLI sets
    the prefix to its own installation; the recorder (which reads .msg files through it) and
    the MAVLink bridge run too. The run is recorded to a rosbag2 bag directory, which rosbags'
    Reader opens and decodes."""
    w = trained_tiny_world
    bag = tmp_path / 'run'
    ludo = str(Path(sys.executable).with_name('ludo'))
    args = [ludo, 'run', '--data', str(w['root']), '--artifacts', str(w['art'])]
    args += ['--method', 'forward', '--episodes', '2', '--no-progress', '--vehicle', 'emulator']
    args += ['--record', str(bag), '--log-dir', str(tmp_path / 'logs')]
    proc = subprocess.run(
        args,
        env=_scrubbed_env(LUDO_CACHE_DIR=str(w['index'])),
        capture_output=True,
        text=True,
        timeout=600,
    )
    logs = ''.join(
        f'--- {log.name}\n' + ''.join(log.read_text().splitlines(True)[-8:])
        for log in sorted((tmp_path / 'logs').glob('*.log'))
    )
    assert proc.returncode == 0, proc.stderr[-3000:] + logs
    assert 'Traceback' not in proc.stderr and 'AMENT_PREFIX_PATH' not in proc.stderr
    assert '2 episodes through the graph' in proc.stdout
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    assert sorted(p.name for p in bag.iterdir()) == ['metadata.yaml', 'run_0.mcap']
    typestore = get_typestore(Stores.LATEST)
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        decoded = [typestore.deserialize_cdr(raw, c.msgtype) for c, _t, raw in reader.messages()]
        assert len(decoded) == sum(counts.values()) == reader.message_count
    assert counts['/ludo/episode/result'] == 2 and counts['/ludo/vehicle/state'] > 0
