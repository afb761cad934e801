"""foxglove_view: serve the running graph over the Foxglove WebSocket protocol (a live view).

A thin shell around ``ludo_bridge.live_view.LiveView``: one raw subscription per topic of the
topic table with the table's QoS (a latched topic TRANSIENT_LOCAL, so camera_info and the class
list arrive even when this node starts late), each message handed to the view as the CDR bytes
DDS delivered, with its reception time. Open ``ws://HOST:PORT`` in Foxglove (Open connection ->
Foxglove WebSocket).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any

from ludo_bridge.live_view import VIEW_PARAMS
from ludo_msgs_py.topics import TOPICS, message_class

NODE_NAME = 'foxglove_view'

USAGE = f"""usage: {NODE_NAME} [-h] --ros-args [-p host:=HOST] [-p port:=PORT]

Serve every LUDO topic (and Foxglove views of them: LocationFix, image annotations, the JSON
records) over the Foxglove WebSocket protocol, for the Foxglove app's live view. Stop with Ctrl-C.

{VIEW_PARAMS.usage()}"""


def _view_node_class() -> type:
    """The Node subclass, defined on demand so that importing this module needs no rclpy."""
    from rclpy.node import Node

    from ludo_bridge.live_view import LiveView
    from ludo_msgs_py.node_main import declare

    class LiveViewNode(Node):
        def __init__(self, **node_kwargs: Any) -> None:
            super().__init__(NODE_NAME, **node_kwargs)
            p = declare(self, VIEW_PARAMS)
            self.view = LiveView(p['host'], p['port'], name='ludo run')
            self.subs = []
            for row in TOPICS:
                self.view.add_topic(
                    row.name, row.msg_type, latched=row.qos_spec.durability == 'transient_local'
                )
                self.subs.append(
                    self.create_subscription(
                        message_class(row.msg_type),
                        row.name,
                        lambda data, info, name=row.name: self._on_message(name, data, info),
                        row.qos_profile(),
                        raw=True,
                    )
                )
            # the one line ludo run and a user look for
            self.get_logger().info(f'serving {len(TOPICS)} topics on {self.view.url}')

        def _on_message(self, name: str, data: bytes, info: Any) -> None:
            received = int(info.get('received_timestamp') or 0) if isinstance(info, dict) else 0
            self.view.write(name, data, received or time.time_ns())

        @property
        def received(self) -> int:
            """Messages served so far (``node_main`` drains the queues until it stops growing)."""
            return sum(self.view.counts.values())

        def summary(self) -> str:
            shown = ', '.join(f'{t} {n}' for t, n in self.view.counts.items())
            return f'served {sum(self.view.counts.values())} messages on {self.view.url}: {shown}'

        def close(self, reason: str) -> None:
            self.view.close()

    return LiveViewNode


def make_view_node(**node_kwargs: Any) -> Any:
    """A foxglove_view node (rclpy must be initialised); kwargs go to ``rclpy.node.Node``."""
    return _view_node_class()(**node_kwargs)


def main(args: Sequence[str] | None = None) -> int:
    from ludo_bridge.live_view import LiveViewError
    from ludo_msgs_py.node_main import node_main

    return node_main(
        args, USAGE, make_view_node, NODE_NAME, setup_errors=(LiveViewError,), drain=True
    )


if __name__ == '__main__':
    sys.exit(main())
