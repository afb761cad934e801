"""The interface contract over real DDS, between two processes.

1. A publisher process (tests/ros_scripts/publish_observation.py) sends one observation, image +
   box + pose with one stamp, on the topic table's names and QoS; this process receives it,
   regroups it with the exact-time synchroniser and decodes values equal to what was sent.
2. ``ludo_echo`` (the installed console script) gets malformed records and valid ones: it drops
   and counts the bad ones, keeps running, and prints the valid ones intact.

ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the per-run ROS_DOMAIN_ID come from the root
conftest and are inherited by the child processes.
"""

from __future__ import annotations

import importlib.util
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ludo_msgs_py.codecs import decode_observation, record_to_msg
from ludo_msgs_py.records import ClassificationResult
from ludo_msgs_py.sync import ExactTimeSynchronizer, attach
from ludo_msgs_py.topics import OBSERVATION_TOPICS, PERCEPTION_RESULT

pytestmark = [pytest.mark.ros, pytest.mark.slow]

HERE = Path(__file__).resolve().parent
PUBLISHER = HERE / 'ros_scripts' / 'publish_observation.py'
TIMEOUT_S = 20.0


def _load_publisher_module():
    spec = importlib.util.spec_from_file_location('ludo_test_publish_observation', PUBLISHER)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _spin_until(node, done, timeout: float = TIMEOUT_S) -> bool:
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    deadline = time.monotonic() + timeout
    try:
        while not done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.remove_node(node)
        executor.shutdown()
    return done()


def test_observation_crosses_processes_intact_and_synchronised(ros_node, stop_process) -> None:
    seed = 7
    expected = _load_publisher_module().make_observation(seed)
    received: list[tuple[int, dict]] = []
    sync = ExactTimeSynchronizer(
        [t.name for t in OBSERVATION_TOPICS], lambda s, m: received.append((s, m))
    )
    attach(ros_node, sync, OBSERVATION_TOPICS)
    proc = subprocess.Popen(
        [sys.executable, str(PUBLISHER), '--seed', str(seed), '--timeout', str(TIMEOUT_S)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        got = _spin_until(ros_node, lambda: bool(received) or proc.poll() is not None)
    finally:
        out, err = stop_process(proc)
    assert got and received, (
        f'no complete observation within {TIMEOUT_S} s\nstdout: {out}\nstderr: {err}'
    )
    stamp, msgs = received[0]
    obs = decode_observation(msgs)
    assert stamp == obs.stamp_ns == expected.stamp_ns
    assert obs.image.shape == (300, 300, 3) and np.array_equal(obs.image, expected.image)
    assert obs.box == tuple(float(v) for v in expected.box)
    assert obs.pose.position == expected.pose.position
    assert abs(obs.pose.pitch_deg - expected.pose.pitch_deg) < 1e-9
    assert abs((obs.pose.azimuth_deg - expected.pose.azimuth_deg + 180) % 360 - 180) < 1e-9
    assert {m.header.frame_id for m in msgs.values()} == {t.frame_id for t in OBSERVATION_TOPICS}
    # re-sends of the stamp are 'late'
    assert sync.stats.completed == 1 and sync.stats.orphan_sets == 0


def _start_echo(ros_node, stop_process, *params: str) -> tuple[object, subprocess.Popen]:
    """(a perception-result publisher of ``ros_node``, a ``ludo_echo`` subscribed to it)."""
    from std_msgs.msg import String

    echo = Path(sys.executable).with_name('ludo_echo')
    assert echo.exists(), f'{echo} missing: run bash scripts/setup.sh'
    pub = ros_node.create_publisher(
        String, PERCEPTION_RESULT.name, PERCEPTION_RESULT.qos_profile()
    )
    args = [str(echo), '--ros-args', '-p', f'topics:=[{PERCEPTION_RESULT.name}]']
    for param in params:
        args += ['-p', param]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    matched = _spin_until(
        ros_node, lambda: pub.get_subscription_count() > 0 or proc.poll() is not None
    )
    if not (matched and proc.poll() is None):
        stop_process(proc)
        raise AssertionError('ludo_echo did not subscribe')
    return pub, proc


def test_ludo_echo_drops_malformed_records_and_keeps_running(ros_node, stop_process) -> None:
    from std_msgs.msg import String

    good = ClassificationResult.from_scores(42_000_000_123, [0.01] * 9 + [0.91])
    bad_version = json.dumps({**good.to_dict(), 'schema_version': 9})
    bad_nan = good.to_json().replace('0.91', 'NaN')
    garbage = ['{not json', bad_version, bad_nan]
    pub, proc = _start_echo(ros_node, stop_process, 'max_count:=2')
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while proc.poll() is None and time.monotonic() < deadline:
            for (
                text
            ) in garbage:  # in-order reliable delivery: garbage always precedes the next good one
                pub.publish(String(data=text))
            pub.publish(record_to_msg(good))
            _spin_until(ros_node, lambda: proc.poll() is not None, timeout=0.3)
        rc = proc.wait(timeout=5)
    finally:
        out, err = stop_process(proc)
    assert rc == 0, err
    lines = [line for line in out.splitlines() if line.startswith(PERCEPTION_RESULT.name + ' ')]
    assert len(lines) == 2, out
    assert all(ClassificationResult.from_json(line.split(' ', 1)[1]) == good for line in lines)
    assert 'dropped malformed message on /ludo/perception/result' in err
    assert 'ClassificationResult: not valid JSON' in err
    assert 'ClassificationResult.schema_version: unknown version 9' in err
    assert 'ClassificationResult.confidence: expected a finite number, got nan' in err
    summary = [line for line in err.splitlines() if 'received 2 valid' in line]
    assert summary, err
    malformed = int(summary[0].split('received 2 valid, ')[1].split(' malformed')[0])
    assert malformed >= len(garbage)


def test_a_node_signalled_repeatedly_still_prints_its_summary_and_exits_0(
    ros_node, stop_process
) -> None:
    """A supervisor (or an impatient Ctrl-C) may send SIGINT again while a node is closing: the
    node's summary, which a user and ``ludo run`` read, must still be printed, exit 0."""
    _, proc = _start_echo(ros_node, stop_process)
    try:
        for _ in range(5):
            proc.send_signal(signal.SIGINT)
            time.sleep(0.02)
        rc = proc.wait(timeout=10)
    finally:
        out, err = stop_process(proc)
    assert rc == 0, err
    assert '[ludo_echo] received 0 valid, 0 malformed' in err, err
    assert 'KeyboardInterrupt' not in err, err


@pytest.mark.parametrize(('signame', 'reason'), [('SIGINT', 'SIGINT'), ('SIGTERM', 'signal')])
@pytest.mark.parametrize('where', ['constructor', 'callback'])
def test_a_node_signalled_while_it_builds_or_runs_a_callback_is_closed_summarised_exit_0(
    where: str, signame: str, reason: str
) -> None:
    """A Ctrl-C or a supervisor's SIGTERM can land while a node is still being built (a
    subscription is already visible then), or under a running callback: rclpy's handler shuts
    the context down from its own thread, so the callback (a state timer) can publish on the
    dead context, or the next wait set be built on it (mavlink_bridge exited 1 on it in CI).
    Either way the node is finished, closed with the signal's reason and summarised, exit 0."""
    proc = subprocess.run(
        [sys.executable, str(HERE / 'ros_scripts' / 'self_signalling_node.py'), where, signame],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert f'[self_signalling] signalled in its {where}, closed for {reason}' in proc.stderr, (
        proc.stderr
    )
    assert 'Traceback' not in proc.stderr, proc.stderr
