"""A node whose timer callback is running when a signal shuts its context down, for node_main.

Run as its own process: ``python signal_in_callback.py SIGINT`` (or ``SIGTERM``). The callback
signals its own process, waits until rclpy's handler has shut the context down (it does so from
its own thread, while callbacks run), then publishes, as a node's state timer does: the publish
fails on the dead context. The process must still close the node with the signal's reason,
print its summary and exit 0. This is the race that made mavlink_bridge exit 1 under SIGINT.
"""

from __future__ import annotations

import os
import signal
import sys
import time

from ludo_msgs_py.node_main import node_main


def factory(signum: int):
    from rclpy.node import Node
    from std_msgs.msg import String

    class SignalledInCallback(Node):
        def __init__(self) -> None:
            super().__init__('ludo_test_signalled_in_callback')
            self.publisher = self.create_publisher(String, 'ludo_test_chatter', 10)
            self.timer = self.create_timer(0.05, self.tick)
            self.closed_for = ''

        def tick(self) -> None:
            os.kill(os.getpid(), signum)
            deadline = time.monotonic() + 5.0
            while self.context.ok() and time.monotonic() < deadline:
                time.sleep(0.01)
            self.publisher.publish(String(data='published after the shutdown'))

        def close(self, reason: str) -> None:
            self.closed_for = reason

        def summary(self) -> str:
            return f'closed for {self.closed_for}'

    return SignalledInCallback()


if __name__ == '__main__':
    signum = getattr(signal, sys.argv[1])
    sys.exit(
        node_main(
            [],
            'usage: signal_in_callback.py SIGNAL\n',
            lambda: factory(signum),
            'signalled_in_callback',
        )
    )
