"""mcap_recorder: record every /ludo topic of the graph to one MCAP file (the stack's rosbag2).

A thin shell around ``ludo_bridge.recorder.McapRecorder``: one raw subscription per topic of the
topic table (``ludo_msgs_py.topics.TOPICS``) with the table's QoS, so the CDR bytes go to the
file exactly as DDS delivered them, never deserialised. With ``discover`` (default on) it also
records every other topic under /ludo/ that appears in the graph (e.g. the bridge's MAVLink
summary, a mask topic), matching the publishers' offered QoS. SIGINT or SIGTERM stops it
cleanly: the messages DDS already delivered are taken first (``node_main(drain=True)``), then the
summary section and the index are written and the file is complete.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ludo_bridge.recorder import DISCOVER_PREFIX, RECORDER_PARAMS
from ludo_msgs_py.topics import Topic, message_class, topic

NODE_NAME = 'mcap_recorder'

USAGE = f"""usage: mcap_recorder [-h] --ros-args -p output:=FILE.mcap [-p NAME:=VALUE ...]

Record the LUDO topics to one MCAP file (ros2 profile: ros2msg schemas, CDR messages, small
compressed chunks). Stop with Ctrl-C or SIGTERM: the file is then complete (summary + index).
After a SIGKILL, `ludo bag recover FILE FIXED.mcap` restores everything but the last chunk.

{RECORDER_PARAMS.usage()}
example:
  mcap_recorder --ros-args -p output:=runs/r1/run.mcap \\
    -p metadata:='{{"config": {{"episodes": 20}}}}'
"""


def command_line(
    output: str | Path,
    metadata: dict[str, Any] | None = None,
    params_file: str | Path | None = None,
    executable: str | Path | None = None,
    **params: Any,
) -> list[str]:
    """The argv that starts an mcap_recorder process (for an orchestrator such as ``ludo run``).

    ``metadata`` is the run-metadata object (config, checkpoints, dataset_root, ...); it is passed
    as a YAML-quoted JSON string so ROS does not parse it as a mapping. Extra ``params`` are
    ``-p name:=value`` pairs (booleans lower-cased).
    """
    exe = Path(executable) if executable is not None else Path(sys.executable).with_name(NODE_NAME)
    argv = [str(exe), '--ros-args']
    if params_file is not None:
        argv += ['--params-file', str(params_file)]
    argv += ['-p', f'output:={output}']
    if metadata is not None:
        text = json.dumps(metadata, sort_keys=True, default=str).replace("'", "''")
        argv += ['-p', f"metadata:='{text}'"]
    for name, value in params.items():
        shown = str(value).lower() if isinstance(value, bool) else value
        argv += ['-p', f'{name}:={shown}']
    return argv


def _qos_data(qos: Any, profile: str | None) -> dict[str, Any]:
    """QoS as the plain data the recorder stores (reliability, durability, depth)."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    return {
        'reliability': 'best_effort'
        if qos.reliability == ReliabilityPolicy.BEST_EFFORT
        else 'reliable',
        'durability': 'transient_local'
        if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        else 'volatile',
        'depth': int(qos.depth),
        'profile': profile,
    }


class RecorderShell:
    """ROS shell of ``McapRecorder`` (see the module docstring); ``RecorderNode`` is this over
    rclpy's ``Node`` (``recorder_node_class``), so importing the module needs no rclpy."""

    def __init__(self, **node_kwargs: Any) -> None:
        from ludo_msgs_py.node_main import declare

        super().__init__(NODE_NAME, **node_kwargs)
        p = declare(self, RECORDER_PARAMS)
        self.discover = bool(p['discover'])
        if not p['output']:
            raise ValueError('parameter output: required, e.g. --ros-args -p output:=run.mcap')
        rows: list[Topic] = []
        for name in p['topics']:
            row = topic(name)  # ValueError names an unknown topic
            if row in rows:
                raise ValueError(f'parameter topics: {name} is listed twice')
            rows.append(row)
        if not rows and not self.discover:
            raise ValueError('parameter topics: empty and discover is false, nothing to record')
        self._open_recorder(p, rows)
        self.subscribed: dict[str, Any] = {}
        for row in rows:
            self._subscribe(row.name, row.msg_type, row.qos_profile(), row.qos)
        flush_period = float(p['flush_period'])
        self.create_timer(
            max(0.05, min(flush_period, 0.5)) if flush_period > 0 else 0.5, self._tick
        )
        if self.discover:
            self._discover()
            self.create_timer(1.0, self._discover)
        self.get_logger().info(f'recording {len(self.subscribed)} topics to {p["output"]}')

    def _open_recorder(self, p: dict[str, Any], rows: list[Topic]) -> None:
        from ludo_bridge.recorder import McapRecorder, metadata_from_json

        self.recorder = McapRecorder(
            p['output'],
            compression=p['compression'],
            chunk_size=int(p['chunk_size']),
            flush_period_s=float(p['flush_period']),
            overwrite=bool(p['overwrite']),
            metadata=metadata_from_json(p['metadata']),
        )
        self.recorder.add_metadata(
            'ludo.recorder.topics',
            {
                'requested': ','.join(r.name for r in rows),
                'discover': str(self.discover).lower(),
            },
        )

    def _subscribe(self, name: str, msg_type: str, qos: Any, profile: str | None) -> None:
        self.recorder.add_topic(name, msg_type, _qos_data(qos, profile))
        self.subscribed[name] = self.create_subscription(
            message_class(msg_type),
            name,
            lambda data, info, name=name: self._on_message(name, data, info),
            qos,
            raw=True,
        )

    def _on_message(self, name: str, data: bytes, info: Any) -> None:
        received = int(info.get('received_timestamp') or 0) if isinstance(info, dict) else 0
        source = int(info.get('source_timestamp') or 0) if isinstance(info, dict) else 0
        log_time = received or time.time_ns()
        self.recorder.write(name, data, log_time, source or log_time)

    def _tick(self) -> None:
        self.recorder.maybe_flush()

    def _discover(self) -> None:
        """Subscribe to new /ludo/* topics, with the QoS their publishers offer."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        for name, types in self.get_topic_names_and_types():
            if not name.startswith(DISCOVER_PREFIX) or name in self.subscribed or not types:
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue
            best_effort = any(
                p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in publishers
            )
            latched = all(
                p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers
            )
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=1 if latched else 50,
                reliability=ReliabilityPolicy.BEST_EFFORT
                if best_effort
                else ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL
                if latched
                else DurabilityPolicy.VOLATILE,
            )
            try:
                self._subscribe(name, types[0], qos, None)
            except ValueError as exc:  # a type whose .msg is not installed here
                self.get_logger().warning(f'not recording {name} ({types[0]}): {exc}')
                self.subscribed[name] = None
                continue
            self.get_logger().info(f'discovered {name} ({types[0]}), recording it')

    @property
    def received(self) -> int:
        """Messages taken so far (``node_main`` drains the queues until it stops growing)."""
        return self.recorder.message_count

    def summary(self) -> str:
        r = self.recorder
        per_topic = ', '.join(f'{t} {n}' for t, n in r.counts().items() if n)
        return (
            f'recorded {r.message_count} messages on '
            f'{sum(1 for n in r.counts().values() if n)} topics to '
            f'{r.bag_dir or r.path} '
            f'({r.bytes_written / 1e6:.2f} MB)' + (f': {per_topic}' if per_topic else '')
        )

    def close(self, reason: str) -> None:
        r = self.recorder
        if r.closed:
            return
        r.add_metadata(
            'ludo.recorder.stop',
            {
                'stopped_ns': str(time.time_ns()),
                'reason': reason,
                'messages': str(r.message_count),
                **{f'count:{t}': str(n) for t, n in r.counts().items()},
            },
        )
        r.close()


def recorder_node_class() -> type:
    """``RecorderShell`` over rclpy's ``Node`` (imports rclpy)."""
    from rclpy.node import Node

    return type('RecorderNode', (RecorderShell, Node), {'__doc__': RecorderShell.__doc__})


def make_recorder_node(**node_kwargs: Any) -> Any:
    """An mcap_recorder node (rclpy must be initialised); kwargs go to ``rclpy.node.Node``."""
    return recorder_node_class()(**node_kwargs)


def main(args: Sequence[str] | None = None) -> int:
    from ludo_bridge.recorder import BagError
    from ludo_msgs_py.node_main import node_main

    return node_main(
        args, USAGE, make_recorder_node, NODE_NAME, fatal_errors=(BagError,), drain=True
    )


if __name__ == '__main__':
    sys.exit(main())
