"""A node that sends its own process a signal, for node_main tests.

Run as its own process: ``python self_signalling_node.py WHERE SIGNAL`` with WHERE one of

- ``constructor``: the constructor signals, then goes on building (a publisher, a timer) as a
  real node would;
- ``callback``: its timer callback signals, waits until rclpy's handler has shut the context
  down (it does so from its own thread, while callbacks run), then publishes, as a node's state
  timer does: the publish fails on the dead context (the race that made mavlink_bridge exit 1
  under SIGINT);

and SIGNAL ``SIGINT`` or ``SIGTERM``. Either way the process must close the node with the
signal's reason, print its summary and exit 0, like a node signalled while it waits.
"""

from __future__ import annotations

import os
import signal
import sys
import time

from ludo_msgs_py.node_main import node_main


def factory(where: str, signum: int):
    from rclpy.node import Node
    from std_msgs.msg import String

    class SelfSignalling(Node):
        def __init__(self) -> None:
            super().__init__('ludo_test_self_signalling')
            if where == 'constructor':
                os.kill(os.getpid(), signum)
                time.sleep(0.2)  # the signal is delivered while construction goes on
            self.publisher = self.create_publisher(String, 'ludo_test_chatter', 10)
            self.timer = self.create_timer(0.05, self.tick)
            self.closed_for = ''

        def tick(self) -> None:
            if where != 'callback':
                return
            os.kill(os.getpid(), signum)
            deadline = time.monotonic() + 5.0
            while self.context.ok() and time.monotonic() < deadline:
                time.sleep(0.01)
            self.publisher.publish(String(data='published after the shutdown'))

        def close(self, reason: str) -> None:
            self.closed_for = reason

        def summary(self) -> str:
            return f'signalled in its {where}, closed for {self.closed_for}'

    return SelfSignalling()


if __name__ == '__main__':
    where, signum = sys.argv[1], getattr(signal, sys.argv[2])
    sys.exit(
        node_main(
            [],
            'usage: self_signalling_node.py constructor|callback SIGNAL\n',
            lambda: factory(where, signum),
            'self_signalling',
        )
    )
