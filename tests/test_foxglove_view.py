"""The Foxglove live view over a real WebSocket:
`ludo bag play --foxglove` and `ludo run --foxglove`.

A client written here from the Foxglove WebSocket protocol spec (ws-protocol ``docs/spec.md``;
RFC 6455 framing, nothing of ours) connects over a real socket on 127.0.0.1, subscribes to every
advertised channel and decodes every message it gets with independent decoders: rosbags'
typestore for the ``cdr`` channels, protobuf built from the advertised FileDescriptorSet for
Foxglove's schemas, ``json`` for the JSON ones. The handshake offers ``foxglove.sdk.v1`` (what the
foxglove-sdk server speaks; the same protocol as ``foxglove.websocket.v1`` under a new name) and
``foxglove.websocket.v1``, as the Foxglove app does.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from ludo_bridge.live_view import ANNOTATIONS_VIEW, LOCATION_VIEW, RECORD_TOPICS, json_view_topic
from ludo_msgs_py.topics import CAMERA_IMAGE, PERCEPTION_RESULT, TARGET_BOX, TOPICS, UAV_FIX

LUDO = str(Path(sys.executable).with_name('ludo'))
SUBPROTOCOLS = 'foxglove.sdk.v1, foxglove.websocket.v1'
_WS_GUID = '258EAFA5-E914-47DA-95CA-C5AB0DC85B11'  # RFC 6455 section 1.3


class FoxgloveClient:
    """The client side of the Foxglove WebSocket protocol over a plain socket (RFC 6455)."""

    def __init__(self, host: str, port: int, timeout: float = 60.0) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f'GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n'
                f'Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n'
                f'Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SUBPROTOCOLS}\r\n\r\n'
            ).encode()
        )
        head = b''
        while not head.endswith(b'\r\n\r\n'):
            head += self._read(1)
        status, *lines = head.decode('latin-1').strip().split('\r\n')
        assert status.split()[1] == '101', status
        headers = {k.strip().lower(): v.strip() for k, v in (x.split(':', 1) for x in lines)}
        accept = base64.b64encode(hashlib.sha1((key + _WS_GUID).encode()).digest()).decode()
        assert headers['sec-websocket-accept'] == accept
        self.subprotocol = headers.get('sec-websocket-protocol')

    def _read(self, n: int) -> bytes:
        buf = b''
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError('server closed the connection')
            buf += chunk
        return buf

    def _send(self, opcode: int, payload: bytes) -> None:
        mask, n = os.urandom(4), len(payload)  # client frames are masked
        if n < 126:
            length = bytes([0x80 | n])
        elif n < 1 << 16:
            length = bytes([0x80 | 126]) + struct.pack('>H', n)
        else:
            length = bytes([0x80 | 127]) + struct.pack('>Q', n)
        body = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(bytes([0x80 | opcode]) + length + mask + body)

    def send_json(self, obj: dict) -> None:
        self._send(0x1, json.dumps(obj).encode())

    def recv(self) -> tuple[str, Any]:
        """('text', dict) | ('binary', bytes) | ('close', None); answers pings."""
        data, kind = b'', 0
        while True:
            b0, b1 = self._read(2)
            opcode, n = b0 & 0x0F, b1 & 0x7F
            if n == 126:
                n = struct.unpack('>H', self._read(2))[0]
            elif n == 127:
                n = struct.unpack('>Q', self._read(8))[0]
            mask = self._read(4) if b1 & 0x80 else b''
            payload = self._read(n)
            if mask:
                payload = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
            if opcode == 0x8:
                return 'close', None
            if opcode == 0x9:
                self._send(0xA, payload)
                continue
            if opcode == 0xA:
                continue
            kind = opcode or kind  # 0 = continuation
            data += payload
            if b0 & 0x80:
                return ('text', json.loads(data)) if kind == 0x1 else ('binary', data)

    def close(self) -> None:
        try:
            self._send(0x8, b'')
        except OSError:
            pass
        self.sock.close()


class Decoders:
    """Decode a channel's payloads from what its Advertise says, with outside libraries only."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.typestore = get_typestore(Stores.LATEST)
        self._protobuf: dict[str, Any] = {}

    def __call__(self, channel: dict, payload: bytes) -> Any:
        encoding = channel['encoding']
        if encoding == 'cdr':
            assert channel['schemaEncoding'] == 'ros2msg' and channel['schema'].strip()
            return self.typestore.deserialize_cdr(payload, channel['schemaName'])
        if encoding == 'json':
            assert channel['schemaEncoding'] == 'jsonschema'
            return json.loads(payload)
        if encoding == 'protobuf':
            return self._protobuf_class(channel).FromString(payload)
        raise AssertionError(f'{channel["topic"]}: unexpected encoding {encoding}')

    def _protobuf_class(self, channel: dict) -> Any:
        name = channel['schemaName']
        if name not in self._protobuf:
            from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

            files = descriptor_pb2.FileDescriptorSet.FromString(
                base64.b64decode(channel['schema'])
            )
            pool = descriptor_pool.DescriptorPool()
            for proto in files.file:
                pool.Add(proto)
            desc = pool.FindMessageTypeByName(name)
            self._protobuf[name] = message_factory.GetMessageClass(desc)
        return self._protobuf[name]


def watch(client: FoxgloveClient, done, stop: threading.Event | None = None) -> dict:
    """Subscribe to every advertised channel (in one Subscribe) and decode what arrives until
    ``done(messages)``; returns {topic: [(log_time, payload, decoded), ...]} and the channels."""
    channels: dict[int, dict] = {}
    kind, info = client.recv()
    assert kind == 'text' and info['op'] == 'serverInfo', info
    while not channels:  # the Advertise of the channels that exist, right after serverInfo
        kind, msg = client.recv()
        if kind == 'text' and msg['op'] == 'advertise':
            channels.update({c['id']: c for c in msg['channels']})
    by_sub = dict(enumerate(channels.values()))
    client.send_json(
        {
            'op': 'subscribe',
            'subscriptions': [{'id': i, 'channelId': c['id']} for i, c in by_sub.items()],
        }
    )
    decode = Decoders()
    got: dict[str, list] = {c['topic']: [] for c in channels.values()}
    while not done(got):
        kind, msg = client.recv()
        if kind == 'binary' and msg[0] == 0x01:  # Message Data: sub id, log time, payload
            sub, log_time = struct.unpack_from('<IQ', msg, 1)
            channel, payload = by_sub[sub], msg[13:]
            got[channel['topic']].append((log_time, payload, decode(channel, payload)))
        elif kind == 'close':
            break
    return {'messages': got, 'channels': {c['topic']: c for c in channels.values()}}


def _expected_views(run) -> dict[str, int]:
    """How many view messages a synthetic run makes: a location per fix, an annotation per box
    and one more per classification of a boxed image, one JSON record per record message."""
    counts = run.counts()
    out = {
        LOCATION_VIEW: counts[UAV_FIX.name],
        ANNOTATIONS_VIEW: counts[TARGET_BOX.name] + counts[PERCEPTION_RESULT.name],
    }
    for topic in RECORD_TOPICS:
        out[json_view_topic(topic)] = counts[topic]
    return out


def _write_bag(path: Path, run) -> None:
    from ludo_bridge.recorder import McapRecorder

    with McapRecorder(path, flush_period_s=0) as rec:
        for row in TOPICS:
            qos = row.qos_spec
            rec.add_topic(
                row.name,
                row.msg_type,
                {'reliability': qos.reliability, 'durability': qos.durability, 'depth': qos.depth},
            )
        for i, (name, msg) in enumerate(run.messages):
            rec.write_message(name, msg, log_time_ns=1_000_000_000 + i * 1_000_000)


def _url_port(proc: subprocess.Popen, pattern: str) -> tuple[int, list[str]]:
    lines = []
    for line in proc.stderr:
        lines.append(line)
        match = re.search(pattern, line)
        if match:
            return int(match.group(1)), lines
    raise AssertionError(f'no server URL in the output: {"".join(lines)}')


def test_bag_play_serves_every_topic_and_view_and_they_equal_the_bag(tmp_path) -> None:
    """Every channel of the bag (same schema name, same CDR bytes, same log times) and every
    view, each decoded by an outside decoder and equal to the recorded message it came from."""
    from ludo_bridge.recorder_load import synthetic_run

    run = synthetic_run(4, 3, image_px=32)
    bag = tmp_path / 'run'  # a rosbag2 bag directory
    _write_bag(bag, run)
    proc = subprocess.Popen(
        [LUDO, 'bag', 'play', str(bag), '--foxglove', '127.0.0.1:0', '--rate', '0'],
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        port, _ = _url_port(proc, r'on ws://127\.0\.0\.1:(\d+)')
        client = FoxgloveClient('127.0.0.1', port)
        assert client.subprotocol == 'foxglove.sdk.v1'
        want = {**run.counts(), **_expected_views(run)}
        seen = watch(client, lambda got: all(len(got.get(t, [])) >= n for t, n in want.items()))
        client.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    got, channels = seen['messages'], seen['channels']
    assert {t: len(v) for t, v in got.items()} == want  # nothing more, nothing less
    assert set(channels) == set(want)
    sent: dict[str, list] = {}
    for i, (name, msg) in enumerate(run.messages):
        sent.setdefault(name, []).append((1_000_000_000 + i * 1_000_000, msg))
    from mcap.reader import make_reader

    (mcap_file,) = bag.glob('*.mcap')
    in_file: dict[str, list] = {}
    with open(mcap_file, 'rb') as f:
        for _s, channel, message in make_reader(f).iter_messages(log_time_order=True):
            in_file.setdefault(channel.topic, []).append((message.log_time, message.data))
    for row in TOPICS:  # the file's own bytes and log times, decodable by an outside decoder
        assert channels[row.name]['schemaName'] == row.msg_type
        assert [(t, p) for t, p, _d in got[row.name]] == in_file[row.name], row.name
    images = [m for _t, m in sent[CAMERA_IMAGE.name]]
    assert [bytes(d.data) for _t, _p, d in got[CAMERA_IMAGE.name]] == [
        bytes(m.data) for m in images
    ]
    assert [(d.height, d.width, d.encoding) for _t, _p, d in got[CAMERA_IMAGE.name]] == [
        (m.height, m.width, m.encoding) for m in images
    ]
    fixes = [m for _t, m in sent[UAV_FIX.name]]
    assert [(d.latitude, d.longitude, d.altitude) for _t, _p, d in got[LOCATION_VIEW]] == [
        (f.latitude, f.longitude, f.altitude) for f in fixes
    ]
    assert channels[LOCATION_VIEW]['schemaName'] == 'foxglove.LocationFix'
    boxes = [m for _t, m in sent[TARGET_BOX.name]]
    first = got[ANNOTATIONS_VIEW][0][2]
    assert [(p.x, p.y) for p in first.points[0].points] == [
        (p.x, p.y) for p in boxes[0].polygon.points
    ]
    labels = [d.texts[0].text for _t, _p, d in got[ANNOTATIONS_VIEW]]
    results = [json.loads(m.data) for _t, m in sent[PERCEPTION_RESULT.name]]
    assert labels.count('target') == len(boxes)
    assert sorted(x for x in labels if x != 'target') == sorted(
        f'{r["label"]} {r["confidence"]:.2f}' for r in results
    )
    for topic in RECORD_TOPICS:
        assert [d for _t, _p, d in got[json_view_topic(topic)]] == [
            json.loads(m.data) for _t, m in sent[topic]
        ], topic


def test_bag_play_bad_input_is_one_line(tmp_path) -> None:
    for args, words in (
        ([str(tmp_path / 'none.mcap'), '--foxglove'], 'no such file'),
        ([str(tmp_path), '--foxglove', 'x:y'], "expected [HOST:]PORT"),
        ([str(tmp_path)], 'give --foxglove'),
    ):
        proc = subprocess.run(
            [LUDO, 'bag', 'play', *args], capture_output=True, text=True, timeout=60
        )
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and words in proc.stderr, proc.stderr


@pytest.mark.slow
@pytest.mark.ros
def test_ludo_run_foxglove_serves_the_live_graph(trained_tiny_world, tmp_path) -> None:
    """`ludo run --foxglove`: a client connected while the graph starts gets every topic the run
    publishes and every view, and each decodes; the JSON views are the records of the run."""
    w = trained_tiny_world
    logs = tmp_path / 'logs'
    args = [LUDO, 'run', '--data', str(w['root']), '--artifacts', str(w['art'])]
    args += ['--method', 'forward', '--episodes', '3', '--no-progress', '--rate', '5']
    args += [
        '--foxglove',
        '127.0.0.1:0',
        '--log-dir',
        str(logs),
        '--json',
        str(tmp_path / 'r.json'),
    ]
    env = {**os.environ, 'LUDO_CACHE_DIR': str(w['index'])}
    proc = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    stop = threading.Event()
    try:
        log = logs / 'foxglove_view.log'
        port = None
        while port is None and proc.poll() is None:  # the node logs its URL once it serves
            text = log.read_text() if log.exists() else ''
            match = re.search(r'serving \d+ topics on ws://127\.0\.0\.1:(\d+)', text)
            port = int(match.group(1)) if match else None
            stop.wait(0.1)
        assert port is not None, proc.communicate()[1]
        client = FoxgloveClient('127.0.0.1', port)
        finished = lambda got: len(got.get(json_view_topic('/ludo/episode/result'), [])) >= 3  # noqa: E731
        seen = watch(client, finished)
        client.close()
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    tails = ''.join(
        f'--- {f.name}\n' + ''.join(f.read_text().splitlines(True)[-8:])
        for f in sorted(logs.glob('*.log'))
    )
    assert proc.returncode == 0, err + tails
    got = seen['messages']
    # no vehicle here; no full frames nor detection node either (`--boxes annotations`)
    unpublished = {'/ludo/vehicle/state', '/ludo/camera/panorama', '/ludo/camera/slice_info'}
    published = {
        t.name
        for t in TOPICS
        if t.name not in unpublished and ('sim' in t.producers or 'detection' not in t.producers)
    }
    for topic in published | {LOCATION_VIEW, ANNOTATIONS_VIEW}:
        assert got[topic], f'{topic}: no message'
    records = json.loads((tmp_path / 'r.json').read_text())['test']['records']
    results = [d for _t, _p, d in got[json_view_topic('/ludo/episode/result')]]
    assert [r['episode'] for r in results] == [0, 1, 2]
    assert [(r['steps'], r['distance'], r['recognised'], r['out_of_bounds']) for r in results] == [
        (len(r['actions']), r['distance'], r['recognised'], r['out_of_bounds']) for r in records
    ]
