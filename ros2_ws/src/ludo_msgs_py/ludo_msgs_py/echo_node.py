"""ludo_echo: print the JSON records of the LUDO graph, the ``ros2 topic echo`` for our records.

There is no ros2cli on this machine. This node subscribes to the record topics of the topic
table, parses every message strictly (ludo_msgs_py.records) and prints one line per record:
``<topic> <json>``. A malformed message is logged, counted and dropped; the node keeps running.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

from ludo_msgs_py.codecs import RecordDecoder
from ludo_msgs_py.params import NodeParams, Param
from ludo_msgs_py.topics import RECORD_TOPICS, Topic, topic

ECHO_PARAMS = NodeParams(
    'ludo_echo',
    (
        Param('topics', [t.name for t in RECORD_TOPICS], 'record topics to echo'),
        Param(
            'max_count',
            0,
            'exit after this many valid records (0 = run until interrupted)',
            low=0,
            runtime=True,
        ),
        Param('pretty', False, 'indent the JSON over several lines', runtime=True),
    ),
)
"""Every parameter of the ludo_echo node and its ``--help`` (no YAML: not part of ``ludo run``)."""

USAGE = f"""usage: ludo_echo [-h] [--ros-args -p NAME:=VALUE ...]

Print the LUDO JSON records (std_msgs/String topics) as they arrive, one line per record:
"<topic> <json>". Malformed messages are logged to stderr, counted and dropped.

{ECHO_PARAMS.usage()}
example:
  ludo_echo --ros-args -p topics:="['/ludo/policy/decision']" -p max_count:=10
"""


class EchoShell:
    """The echo (see the module docstring); ``EchoNode`` is this over rclpy's ``Node``
    (``echo_node_class``), so importing the module needs no rclpy."""

    def __init__(self, **node_kwargs: Any) -> None:
        from std_msgs.msg import String

        from ludo_msgs_py.node_main import declare

        super().__init__('ludo_echo', **node_kwargs)
        p = declare(self, ECHO_PARAMS)
        self.max_count = int(p['max_count'])
        self.indent = 2 if p['pretty'] else None
        self.rows: list[Topic] = []
        for name in p['topics']:
            row = topic(name)  # ValueError names an unknown topic
            if row in self.rows:
                raise ValueError(f'parameter topics: {name} is listed twice')
            if row.record is None:
                raise ValueError(
                    f'parameter topics: {name} carries {row.msg_type}, not a JSON record'
                )
            self.rows.append(row)
        if not self.rows:
            raise ValueError('parameter topics: empty, nothing to echo')
        log = self.get_logger()
        self.decoders = {row.name: RecordDecoder(row, on_error=log.warning) for row in self.rows}
        self.done = False
        for row in self.rows:
            self.create_subscription(
                String,
                row.name,
                lambda msg, row=row: self.on_message(row, msg),
                row.qos_profile(),
            )
        self.add_on_set_parameters_callback(self.on_parameters)
        self.get_logger().info(f'echoing {", ".join(r.name for r in self.rows)}')

    def on_parameters(self, params: list[Any]) -> Any:
        """max_count and pretty may change at run time; a negative max_count is refused."""
        from rcl_interfaces.msg import SetParametersResult

        from ludo_msgs_py.node_main import refuse_invalid

        refused = refuse_invalid(params, ECHO_PARAMS)
        if refused is not None:
            return refused
        for p in params:
            if p.name == 'max_count':
                self.max_count = p.value
            elif p.name == 'pretty':
                self.indent = 2 if p.value else None
        return SetParametersResult(successful=True)

    def on_message(self, row: Topic, msg: Any) -> None:
        record = self.decoders[row.name](msg)  # None: logged, counted, dropped
        if record is None:
            return
        print(f'{row.name} {record.to_json(indent=self.indent)}', flush=True)
        if self.max_count and sum(d.valid for d in self.decoders.values()) >= self.max_count:
            self.done = True

    @property
    def malformed(self) -> dict[str, int]:
        return {name: d.malformed for name, d in self.decoders.items() if d.malformed}

    def summary(self) -> str:
        decoders = self.decoders.values()
        return (
            f'received {sum(d.valid for d in decoders)} valid, '
            f'{sum(d.malformed for d in decoders)} malformed'
            + ''.join(
                f'; {name}: {d.valid} valid, {d.malformed} malformed'
                for name, d in self.decoders.items()
                if d.valid or d.malformed
            )
        )


def echo_node_class() -> type:
    """``EchoShell`` over rclpy's ``Node`` (imports rclpy)."""
    from rclpy.node import Node

    return type('EchoNode', (EchoShell, Node), {'__doc__': EchoShell.__doc__})


def make_echo_node(**node_kwargs: Any) -> Any:
    """A ludo_echo node (rclpy must be initialised); kwargs go to ``rclpy.node.Node``."""
    return echo_node_class()(**node_kwargs)


def main(args: Sequence[str] | None = None) -> int:
    from ludo_msgs_py.node_main import node_main

    return node_main(args, USAGE, make_echo_node, 'ludo_echo')


if __name__ == '__main__':
    sys.exit(main())
