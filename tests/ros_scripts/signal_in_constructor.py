"""A node that sends itself a signal in the middle of its own constructor, for node_main tests.

Run as its own process: ``python signal_in_constructor.py SIGINT`` (or ``SIGTERM``). The
constructor signals, then goes on building (a publisher, a timer) as a real node would; the
process must still finish the node, close it with the signal's reason, print its summary and
exit 0, like a node signalled while spinning.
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

    class SelfSignalling(Node):
        def __init__(self) -> None:
            super().__init__('ludo_test_self_signalling')
            os.kill(os.getpid(), signum)
            time.sleep(0.2)  # the signal is delivered while construction goes on
            self.publisher = self.create_publisher(String, 'ludo_test_chatter', 10)
            self.timer = self.create_timer(0.05, lambda: None)
            self.closed_for = ''

        def close(self, reason: str) -> None:
            self.closed_for = reason

        def summary(self) -> str:
            return f'built, closed for {self.closed_for}'

    return SelfSignalling()


if __name__ == '__main__':
    signum = getattr(signal, sys.argv[1])
    sys.exit(
        node_main(
            [],
            'usage: signal_in_constructor.py SIGNAL\n',
            lambda: factory(signum),
            'self_signalling',
        )
    )
