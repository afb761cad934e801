"""`ludo run` end to end: real node processes over DDS on the generator's tiny world.

One module fixture renders the tiny world on a 5 x 5 x 2 grid, trains a 1-epoch classifier and
builds the cache (as tests/test_perception_pipeline.py does, ~15 s). Then:

1. consistency: `ludo run --split 1 --part test --episodes N --seed S` gives, episode by episode,
   what `ludo policy eval --split 1 --parts test --episodes N --seed S --records` gives (forward
   and oracle; perception runs live, so this also proves the live classifier equals the cache);
   during the oracle run garbage is injected on every subscribed topic of every node: it is
   dropped and counted, the nodes keep running, the results are still equal;
2. a third-party subscriber (rclpy + common_interfaces only) reads every topic of a running graph,
   and SIGINT stops the run cleanly;
3. `kill -9` of one node: the run fails naming that node with its last log lines; SIGTERM and
   `kill -9` of `ludo run` itself: no process survives, ever.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ludo_policy.learners.config import DEFAULT_METHOD

pytestmark = [pytest.mark.slow, pytest.mark.ros]

HERE = Path(__file__).resolve().parent
LISTENER = HERE / 'ros_scripts' / 'third_party_listener.py'
RECORD_KEYS = (
    'env',
    'env_index',
    'start_view',
    'final_view',
    'actions',
    'recognised',
    'out_of_bounds',
    'distance',
)


@pytest.fixture(scope='module')
def world(trained_tiny_world, ludo_index_cache):
    with ludo_index_cache(trained_tiny_world['index']):
        yield trained_tiny_world


def _eval_records(world, method: str, episodes: int, seed: int, tmp_path: Path) -> dict:
    from ludo_bringup.cli import main

    out = tmp_path / f'eval_{method}.json'
    assert (
        main(
            [
                'policy',
                'eval',
                '--method',
                method,
                '--artifacts',
                str(world['art']),
                '--split',
                '1',
                '--parts',
                'test',
                '--episodes',
                str(episodes),
                '--seed',
                str(seed),
                '--records',
                '--json',
                str(out),
                '--no-progress',
            ]
        )
        == 0
    )
    return json.loads(out.read_text())['test']


class Run:
    """A `ludo run` subprocess whose stderr is read as it comes (node pids, readiness)."""

    def __init__(self, args: list[str]):
        self.proc = subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.err: list[str] = []
        self.out: list[str] = []
        self.readers = [
            threading.Thread(target=self._read, args=(self.proc.stderr, self.err), daemon=True),
            threading.Thread(target=self._read, args=(self.proc.stdout, self.out), daemon=True),
        ]
        for reader in self.readers:
            reader.start()

    @staticmethod
    def _read(stream, lines: list[str]) -> None:
        for line in stream:
            lines.append(line)

    def wait_for(self, pattern: str, timeout: float = 120.0) -> re.Match:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.err):
                m = re.search(pattern, line)
                if m:
                    return m
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f'{pattern!r} not seen; stderr:\n{"".join(self.err)[-3000:]}')

    def node_pids(self) -> dict[str, int]:
        m = self.wait_for(r'started (.*) on ROS_DOMAIN_ID')
        return {name: int(pid) for name, pid in re.findall(r'(\w+) \(pid (\d+)\)', m.group(1))}

    def finish(self, timeout: float = 60.0) -> tuple[int, str, str]:
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for reader in self.readers:
            reader.join(timeout=5)
        return self.proc.returncode, ''.join(self.out), ''.join(self.err)


@pytest.fixture
def runs():
    started: list[Run] = []
    yield started
    for run in started:  # whatever a test did: nothing it started survives it
        if run.proc.poll() is None:
            run.proc.kill()
        run.proc.wait(timeout=10)


# ----------------------------------------------------------------------------- garbage
def _garbage_messages(stamp: int) -> list[tuple[str, object]]:
    """Malformed, mistyped or unsynchronised input for every topic a LUDO node subscribes to."""
    from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    from ludo_msgs_py.codecs import CameraPose, box_to_polygon, image_to_msg, pose_to_msg
    from ludo_msgs_py.records import ClassificationResult, PolicyDecision

    s = stamp
    out: list[tuple[str, object]] = []
    img = np.zeros((64, 64, 3), np.uint8)
    bad_encoding = image_to_msg(img, 'rgb8', s)
    bad_encoding.encoding = '32FC1'
    out += [
        ('/ludo/camera/image', bad_encoding),
        ('/ludo/target/box', box_to_polygon((10, 10, 20, 20), s)),
        ('/ludo/uav/pose', pose_to_msg(CameraPose(0.0, 0.0, 120.0, 0.0, -45.0), s)),
    ]
    short = image_to_msg(img, 'rgb8', s + 1)
    short.data = bytes(short.data)[:100]  # wrong size for its height/step
    out += [
        ('/ludo/camera/image', short),
        ('/ludo/target/box', box_to_polygon((10, 10, 20, 20), s + 1)),
        ('/ludo/uav/pose', pose_to_msg(CameraPose(0.0, 0.0, 120.0, 0.0, -45.0), s + 1)),
    ]
    out += [
        ('/ludo/camera/image', image_to_msg(img, 'rgb8', s + 2)),  # box outside the image
        ('/ludo/target/box', box_to_polygon((500, 500, 600, 600), s + 2)),
        ('/ludo/uav/pose', pose_to_msg(CameraPose(0.0, 0.0, 120.0, 0.0, -45.0), s + 2)),
    ]
    nan_box = PolygonStamped()
    nan_box.header = box_to_polygon((1, 1, 2, 2), s + 3).header
    nan_box.polygon.points = [Point32(x=math.nan, y=1.0, z=0.0)] * 4
    nan_pose = PoseStamped()
    nan_pose.header = pose_to_msg(CameraPose(0.0, 0.0, 120.0, 0.0, -45.0), s + 7).header
    nan_pose.pose.position.x = math.nan
    out += [
        ('/ludo/camera/image', image_to_msg(img, 'rgb8', s + 3)),
        ('/ludo/target/box', nan_box),
        ('/ludo/uav/pose', pose_to_msg(CameraPose(0.0, 0.0, 120.0, 0.0, -45.0), s + 3)),
    ]
    out += [
        ('/ludo/camera/image', image_to_msg(img, 'rgb8', s + 7)),
        ('/ludo/target/box', box_to_polygon((1, 1, 9, 9), s + 7)),
        ('/ludo/uav/pose', nan_pose),
    ]
    # perception pairs image + box + mask (its classifier is mask-purified):
    # every set gets a good mask
    out += [
        ('/ludo/camera/mask', image_to_msg(np.zeros((64, 64), np.uint8), 'mono8', s + n))
        for n in (0, 1, 2, 3)
    ]
    mask = Image()
    mask.header = image_to_msg(img, 'rgb8', s + 4).header
    mask.encoding, mask.height, mask.width, mask.step, mask.data = (
        'rgb8',
        64,
        64,
        192,
        bytes(64 * 192),
    )
    # + unsynchronised
    out += [
        ('/ludo/camera/image', image_to_msg(img, 'rgb8', s + 4)),
        ('/ludo/target/box', box_to_polygon((1, 1, 9, 9), s + 4)),
        ('/ludo/camera/mask', mask),
        ('/ludo/target/box', box_to_polygon((5, 5, 9, 9), s + 5)),
    ]
    good = PolicyDecision(s + 6, 'garbage', 0, 'stop', 'stop', 1, 4, (0, 0, 0), (0, 0, 0), (), ())
    result = ClassificationResult.from_scores(s + 6, [0.1] * 10)
    out += [
        ('/ludo/policy/decision', String(data='{not json')),
        (
            '/ludo/policy/decision',
            String(data=json.dumps({**good.to_dict(), 'schema_version': 9})),
        ),
        ('/ludo/policy/decision', String(data=good.to_json().replace('"range":1', '"range":NaN'))),
        ('/ludo/policy/decision', String(data=good.to_json())),  # valid, for no observation
        ('/ludo/perception/result', String(data='[1, 2')),
        (
            '/ludo/perception/result',
            String(data=result.to_json().replace('"confidence":0.1', '"confidence":NaN')),
        ),
        ('/ludo/episode/result', String(data='{"schema_version": 1}')),
    ]
    return out


class Injector:
    """Publishes the garbage over and over from this process until stopped."""

    def __init__(self):
        import rclpy
        from rclpy.context import Context

        from ludo_msgs_py.topics import CAMERA_MASK, topic

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('garbage_injector', context=self.context)
        rows = {
            r.name: r
            for r in [
                topic(n)
                for n in (
                    '/ludo/camera/image',
                    '/ludo/target/box',
                    '/ludo/uav/pose',
                    '/ludo/policy/decision',
                    '/ludo/perception/result',
                    '/ludo/episode/result',
                )
            ]
        }
        rows[CAMERA_MASK.name] = CAMERA_MASK
        self.pubs = {
            name: self.node.create_publisher(r.message_class(), name, r.qos_profile())
            for name, r in rows.items()
        }
        self.stop = threading.Event()
        self.sent = 0
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        n = 0
        while not self.stop.is_set():
            for name, msg in _garbage_messages(1_000 + 10 * n):
                self.pubs[name].publish(msg)
                self.sent += 1
            n += 1
            self.stop.wait(0.05)

    def close(self) -> None:
        import rclpy

        self.stop.set()
        self.thread.join(timeout=5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


# ----------------------------------------------------------------------------- tests
@pytest.mark.parametrize(
    'method, garbage', [('forward', False), ('oracle', True), ('fitted-q', False)]
)
def test_graph_equals_in_process_evaluator_episode_by_episode(
    world, tmp_path, runs, ludo_run_args, method, garbage
) -> None:
    episodes, seed = 15, 4
    out = tmp_path / 'run.json'
    logs = tmp_path / 'logs'
    injector = Injector() if garbage else None
    try:
        run = Run(
            ludo_run_args(
                world,
                method,
                episodes,
                seed,
                '--json',
                str(out),
                '--log-dir',
                str(logs),
                '--no-progress',
                *(['--rate', '15'] if garbage else []),
            )
        )
        runs.append(run)
        code, stdout, stderr = run.finish(timeout=300)
    finally:
        if injector is not None:
            injector.close()
    assert code == 0, f'stdout:\n{stdout}\nstderr:\n{stderr[-4000:]}'
    graph = json.loads(out.read_text())
    want = _eval_records(world, method, episodes, seed, tmp_path)
    got = graph['test']
    assert len(got['records']) == len(want['records']) == episodes
    for g, w in zip(got['records'], want['records']):
        for key in RECORD_KEYS:
            assert g[key] == w[key], (key, g, w)
        assert g['return'] == pytest.approx(w['return'], abs=1e-6)
        assert g['undiscounted_return'] == pytest.approx(w['undiscounted_return'], abs=1e-6)
        assert (
            g['predicted_label'] is None or (g['predicted_label'] == g['label']) == g['recognised']
        )
    for key in (
        'return',
        'recognition_rate',
        'distance',
        'episodes',
        'counted',
        'out_of_bounds',
        'strict_recognition_rate',
        'strict_return',
    ):
        assert got[key] == (
            pytest.approx(want[key], abs=1e-6) if want[key] is not None else None
        ), key
    assert graph['config']['seed'] == seed and graph['config']['method'] == method
    assert f'{method:<8} test' in stdout
    replay_log = (logs / 'replay_sim.log').read_text()
    assert '0 failed, 0 live/cached recognition disagreements' in replay_log  # no timeouts either
    if garbage:
        assert injector.sent > 0
        perception_log, policy_log = (
            (logs / 'perception.log').read_text(),
            (logs / 'policy.log').read_text(),
        )
        for text, expected in [
            (perception_log, 'dropped invalid observation message on /ludo/camera/image'),
            (perception_log, "unsupported encoding '32FC1'"),
            (perception_log, 'expected step*height'),
            (perception_log, 'is not inside the 64x64 image'),
            (perception_log, 'is not finite'),
            (perception_log, "mask: encoding 'rgb8'"),
            (policy_log, 'dropped invalid observation message on /ludo/camera/image'),
            (policy_log, 'pose.position.x: nan is not finite'),
            (policy_log, 'dropped malformed message on /ludo/episode/result'),
            (replay_log, 'dropped malformed message on /ludo/policy/decision'),
            (replay_log, 'PolicyDecision.schema_version: unknown version 9'),
            (replay_log, 'dropped unsynchronised message on /ludo/policy/decision'),
            (replay_log, 'dropped malformed message on /ludo/perception/result'),
            (replay_log, 'ClassificationResult.confidence: expected a finite number'),
        ]:
            assert expected in text, f'{expected!r} not logged'
        summary = [line for line in policy_log.splitlines() if 'resynchronisations' in line][-1]
        assert '0 resynchronisations' in summary and 'dropped' in summary


# wmpl+conf is wmpl with the confidence input (here also with the label and its agreement count,
# label_input), the default (wmpl+fb) wmpl with its moves masked: between them every input and
# option the plain wmpl has (a graph each)
@pytest.mark.parametrize(
    'method, overrides',
    [('wmpl+conf', {'label_input': True}), (DEFAULT_METHOD, {})],
    ids=['wmpl+conf+label', DEFAULT_METHOD],
)
def test_learned_policy_through_the_graph_equals_the_evaluator(
    world, tmp_path, runs, ludo_run_args, method, overrides
) -> None:
    """A learned (recurrent, purified-feature) policy: the policy node computes its features from
    the live image and mask with the cache's backbone and purifier (wmpl+conf: and the classifier's
    confidence and label, as the cache computed them, the label's agreement counted over the
    episode as the evaluator counts it; the default method: its moves masked to the data
    region); episodes equal the evaluator's."""
    agent = pytest.importorskip(
        'ludo_policy.learners.agent', reason='ludo_policy.learners not in this build'
    )
    import torch

    from ludo_policy.evaluate import evaluate
    from ludo_policy.learners.config import make_config
    from ludo_sim.aod.tables import load_tables

    tables = load_tables(world['art'], 1, 'test')
    cfg = make_config(method, 'smoke', seed=0, **overrides)
    torch.manual_seed(3)  # untrained weights: an arbitrary but fixed function of what it sees
    policy = agent.LearnedPolicy(
        agent.build_network(cfg, tables.feature_dim), cfg, tables.meta['fingerprint']
    )
    run_dir = tmp_path / f'{method}-run'
    run_dir.mkdir()
    policy.save(run_dir / agent.POLICY_FILE)
    (run_dir / 'config.json').write_text(json.dumps(cfg.to_dict()))  # names its method
    episodes, seed = 12, 2
    want = evaluate(
        agent.LearnedPolicy.load(run_dir),
        tables,
        agent.env_config_of(cfg),
        episodes=episodes,
        seed=seed,
    ).records.to_json(tables)
    from ludo_bringup.cli import main  # and the CLI, `ludo policy eval --policy RUN/ --records`

    cli_json = tmp_path / 'eval.json'
    assert (
        main(
            [
                'policy',
                'eval',
                '--policy',
                str(run_dir),
                '--artifacts',
                str(world['art']),
                '--split',
                '1',
                '--parts',
                'test',
                '--episodes',
                str(episodes),
                '--seed',
                str(seed),
                '--records',
                '--json',
                str(cli_json),
                '--no-progress',
            ]
        )
        == 0
    )
    cli = json.loads(cli_json.read_text())['test']['records']
    assert [{k: r[k] for k in RECORD_KEYS} for r in cli] == [
        {k: r[k] for k in RECORD_KEYS} for r in want
    ]
    out = tmp_path / 'run.json'
    args = ludo_run_args(world, 'x', episodes, seed, '--json', str(out), '--no-progress')
    args[args.index('--method') : args.index('--method') + 2] = ['--policy', str(run_dir)]
    run = Run(args)
    runs.append(run)
    code, stdout, stderr = run.finish(timeout=300)
    assert code == 0, f'stdout:\n{stdout}\nstderr:\n{stderr[-4000:]}'
    assert f'ludo run: serving learned policy {method} from {run_dir}\n' in stderr
    got = json.loads(out.read_text())
    assert got['config']['method'] == f'{method}-run'
    assert got['test']['return'] == pytest.approx(
        json.loads(cli_json.read_text())['test']['return'], abs=1e-6
    )
    assert len({tuple(r['actions']) for r in want}) > 1, (
        'a policy that always does the same proves little'
    )
    for g, w in zip(got['test']['records'], want):
        for key in RECORD_KEYS:
            assert g[key] == w[key], (key, g, w)
        assert g['return'] == pytest.approx(w['return'], abs=1e-6)


def test_third_party_subscriber_reads_every_topic_then_sigint_stops_cleanly(
    world, ludo_run_args, runs, wait_dead
) -> None:
    run = Run(ludo_run_args(world, 'oracle', 5000, 0, '--rate', '20', '--no-progress'))
    runs.append(run)
    pids = run.node_pids()
    assert set(pids) == {'replay_sim', 'perception', 'policy'}
    run.wait_for('graph ready')
    listener = subprocess.run(
        [sys.executable, str(LISTENER), '--timeout', '60'],
        capture_output=True,
        text=True,
        timeout=90,
    )
    seen = json.loads(listener.stdout.strip().splitlines()[-1])
    assert listener.returncode == 0, seen
    assert seen['/ludo/camera/image']['first'].endswith('rgb8 frame ludo_camera')
    assert 'mono8' in seen['/ludo/camera/mask']['first']
    assert seen['/ludo/uav/pose']['first'].startswith('ludo_map')
    assert '"keys":["rav4"' in seen['/ludo/perception/classes']['first']
    assert run.proc.poll() is None, 'the graph stopped by itself'
    run.proc.send_signal(signal.SIGINT)
    code, _, stderr = run.finish(timeout=60)
    assert code == 128 + signal.SIGINT, stderr[-2000:]
    assert 'SIGINT: stopping the graph' in stderr
    assert wait_dead(list(pids.values())) == []


def test_a_crashed_node_is_named_with_its_last_log_lines(
    world, ludo_run_args, runs, wait_dead
) -> None:
    run = Run(ludo_run_args(world, 'forward', 5000, 0, '--rate', '20', '--no-progress'))
    runs.append(run)
    pids = run.node_pids()
    run.wait_for('graph ready')
    os.kill(pids['policy'], signal.SIGKILL)
    code, _, stderr = run.finish(timeout=60)
    assert code == 1, stderr[-2000:]
    assert f'node policy (policy, pid {pids["policy"]}) died with exit code -9' in stderr
    assert 'policy| ' in stderr and 'policy forward (method)' in stderr  # its own last log lines
    assert wait_dead(list(pids.values())) == []


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGKILL])
def test_no_orphans_when_ludo_run_is_terminated_or_killed(
    world, ludo_run_args, runs, wait_dead, sig
) -> None:
    run = Run(ludo_run_args(world, 'passive', 5000, 0, '--rate', '20', '--no-progress'))
    runs.append(run)
    pids = run.node_pids()
    run.wait_for('graph ready')
    run.proc.send_signal(sig)
    code, _, stderr = run.finish(timeout=60)
    assert code == (128 + sig if sig == signal.SIGTERM else -signal.SIGKILL), stderr[-2000:]
    assert wait_dead(list(pids.values())) == [], 'a node outlived ludo run'
