"""The mcap_recorder node over real DDS, between processes.

1. A publisher process (``python -m ludo_bridge.recorder_load``) sends a synthetic run on every
   topic of the table; the installed ``mcap_recorder`` console script records it and stops on
   SIGINT. rosbags and mcap_ros2 (independent readers) decode every message, the per-topic
   counts equal what was published, the decoded values equal what the publisher built, and
   ``ludo bag eval`` on the recording agrees with the run's truth.
2. The recorder is SIGKILLed while a long run is being recorded: the file has no summary,
   ``ludo bag recover`` restores it, and what it restores is, per topic, exactly the first N
   messages the publisher sent, with nothing missing older than the last flush period.

ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the per-run ROS_DOMAIN_ID come from the root conftest
and are inherited by the child processes.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ludo_bridge.recorder_load import synthetic_run
from ludo_bridge.recorder_node import command_line
from ludo_bringup.cli import main as ludo
from ludo_msgs_py.testing import plain
from ludo_msgs_py.topics import CAMERA_IMAGE, TOPICS

pytestmark = [pytest.mark.ros, pytest.mark.slow]

RECORDER = Path(sys.executable).with_name('mcap_recorder')
PARAMS = Path(__file__).resolve().parents[1] / 'ros2_ws/src/ludo_bridge/config/recorder.yaml'
TIMEOUT_S = 40.0


def start_recorder(output: Path | None, *params: str) -> subprocess.Popen:
    assert RECORDER.exists(), f'{RECORDER} missing: run bash scripts/setup.sh'
    args = [str(RECORDER), '--ros-args', '--params-file', str(PARAMS)]
    if output is not None:
        args += ['-p', f'output:={output}']
    for p in params:
        args += ['-p', p]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def start_publisher(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-m', 'ludo_bridge.recorder_load', *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def finish(
    proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 15
) -> tuple[int, str, str]:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=5)
    return proc.returncode, out, err


def by_topic(path: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader

    got: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for conn, _t, raw in reader.messages():
            got.setdefault(conn.topic, []).append(plain(reader.deserialize(raw, conn.msgtype)))
    return got


def test_recorder_node_records_every_topic_a_publisher_process_sends(tmp_path) -> None:
    out = tmp_path / 'run.mcap'
    seed, episodes, px = 11, 3, 300
    truth = synthetic_run(seed, episodes, image_px=px)
    # started the way an orchestrator would: recorder_node.command_line
    # (metadata as a quoted string)
    argv = command_line(
        out,
        {'config': truth.config, "operator's note": {'text': "it's quoted"}},
        PARAMS,
        executable=RECORDER,
        discover=False,
    )
    rec = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # 30 observations/s, the camera rate; lingering past Fast DDS's 3 s heartbeat period lets the
    # reliable writers repair any sample the transport dropped before the publisher exits.
    pub = start_publisher(
        '--seed',
        str(seed),
        '--episodes',
        str(episodes),
        '--image-px',
        str(px),
        '--rate',
        '30',
        '--linger',
        '4.0',
        '--timeout',
        str(TIMEOUT_S),
    )
    try:
        pub_out, pub_err = pub.communicate(timeout=TIMEOUT_S + 20)
    finally:
        if pub.poll() is None:
            pub.kill()
        # two SIGINTs back to back, as `ludo run` stops a stage: still a clean close
        if rec.poll() is None:
            rec.send_signal(signal.SIGINT)
            time.sleep(0.05)
        rc, rec_out, rec_err = finish(rec)
    assert pub.returncode == 0, pub_err
    assert rc == 0, rec_err
    sent = json.loads(pub_out.strip().splitlines()[-1])['sent']
    assert sent == truth.counts() and set(sent) == {t.name for t in TOPICS}
    assert f'recorded {sum(sent.values())} messages' in rec_err, rec_err

    got = by_topic(out)  # rosbags: needs the summary, so the clean stop wrote it
    assert {k: len(v) for k, v in got.items()} == sent
    expected: dict[str, list] = {}
    for name, msg in truth.messages:
        expected.setdefault(name, []).append(plain(msg))
    for name in expected:
        assert got[name] == expected[name], name

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(out, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        images = [m for _s, _c, _m, m in reader.iter_decoded_messages(topics=[CAMERA_IMAGE.name])]
    first = truth.messages[[n for n, _ in truth.messages].index(CAMERA_IMAGE.name)][1]
    assert bytes(images[0].data) == bytes(first.data) and (images[0].height, images[0].width) == (
        px,
        px,
    )

    result = tmp_path / 'eval.json'
    assert ludo(['bag', 'eval', str(out), '--json', str(result)]) == 0
    data = json.loads(result.read_text())
    assert data['bag']['checks']['agree'] and data['test']['episodes'] == episodes
    counted = [e for e in truth.episodes if not e.out_of_bounds]
    assert data['test']['recognition_rate'] == pytest.approx(
        np.mean([e.recognised for e in counted])
    )
    assert ludo(['bag', 'info', str(out)]) == 0
    from ludo_bridge.bag import bag_info

    meta = bag_info(out).metadata
    assert json.loads(meta['ludo.run.config']['json']) == truth.config
    assert meta["ludo.run.operator's note"] == {'text': "it's quoted"}
    assert (
        meta['ludo.recorder.stop']['reason'].startswith('signal')
        or meta['ludo.recorder.stop']['reason'] == 'SIGINT'
    )


def test_sigkill_then_recover_restores_everything_but_the_last_chunk(tmp_path, capsys) -> None:
    out = tmp_path / 'killed.mcap'
    seed, episodes, flush = 4, 4, 0.25
    truth = synthetic_run(seed, episodes, image_px=64)
    rec = start_recorder(out, 'discover:=false', f'flush_period:={flush}', 'chunk_size:=1000000')
    pub = start_publisher(
        '--seed',
        str(seed),
        '--episodes',
        str(episodes),
        '--image-px',
        '64',
        '--rate',
        '40',
        '--repeat',
        '50',
        '--linger',
        '0',
        '--timeout',
        str(TIMEOUT_S),
    )
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 300_000):
            assert pub.poll() is None, pub.communicate()[1]
            time.sleep(0.1)
        assert out.exists() and out.stat().st_size >= 300_000, 'the recorder wrote too little'
        time.sleep(0.5)
        killed_ns = time.time_ns()
        rec.send_signal(signal.SIGKILL)
        rec.wait(timeout=5)
    finally:
        for proc in (pub, rec):
            if proc.poll() is None:
                proc.kill()
            proc.communicate(timeout=10)
    assert rec.returncode == -signal.SIGKILL

    assert ludo(['bag', 'info', str(out)]) == 1
    assert 'ludo bag recover' in capsys.readouterr().err
    fixed = tmp_path / 'fixed.mcap'
    assert ludo(['bag', 'recover', str(out), str(fixed)]) == 0
    print(capsys.readouterr().out)

    got = by_topic(fixed)
    cycle: dict[str, list] = {}
    for name, msg in truth.messages:
        cycle.setdefault(name, []).append(plain(msg))
    total = 0
    for name, msgs in got.items():
        n = len(cycle[name])
        # the publisher sends the run 50 times over: message i of a topic is cycle[i % n]
        # a prefix, none missing
        assert msgs == [cycle[name][i % n] for i in range(len(msgs))], name
        total += len(msgs)
    assert total > 200
    from mcap.reader import make_reader

    with open(fixed, 'rb') as f:
        last_log = max(
            m.log_time for _s, _c, m in make_reader(f).iter_messages(log_time_order=False)
        )
    # only the chunk open at the kill is lost: it is at most `flush` + one timer tick old; 1.5 s
    # more of slack for a recorder starved of CPU by other jobs on this 2-core machine
    gap = (killed_ns - last_log) / 1e9
    print(f'recovered {total} messages; newest {gap:.3f} s before the SIGKILL')
    assert gap < flush + 0.25 + 1.5, gap


def exit_of(proc: subprocess.Popen) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=5)
    return proc.returncode, out, err


def test_recorder_node_bad_parameters_fail_with_one_line_naming_the_problem(tmp_path) -> None:
    rc, _out, err = exit_of(start_recorder(None))  # the YAML default output: ''
    assert rc == 2 and 'parameter output: required' in err, err
    taken = tmp_path / 'taken.mcap'
    taken.write_bytes(b'keep me')
    rc, _out, err = exit_of(start_recorder(taken))
    assert rc == 1 and f'{taken}: exists' in err, err
    assert taken.read_bytes() == b'keep me'
    rc, _out, err = exit_of(start_recorder(tmp_path / 'x.mcap', 'topics:=[/ludo/nope]'))
    assert rc == 2 and "unknown topic '/ludo/nope'" in err, err
    assert not (tmp_path / 'x.mcap').exists()
