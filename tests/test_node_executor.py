"""Every node's ``executor`` parameter (ludo_msgs_py.node_main): rclpy's SingleThreadedExecutor
by default, the C++ EventsExecutor on request, and a wrong name is a one-line setup error."""

from __future__ import annotations

import time

import pytest
from std_msgs.msg import String

from ludo_msgs_py import echo_node
from ludo_msgs_py.node_main import make_executor

pytestmark = pytest.mark.ros


@pytest.mark.parametrize('kind', ['single', 'events'])
def test_the_named_executor_delivers_messages(kind: str) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    context = Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node(
            f'executor_{kind}',
            context=context,
            parameter_overrides=[Parameter('executor', value=kind)],
        )
        got: list[str] = []
        node.create_subscription(String, '/ludo_test/executor', lambda m: got.append(m.data), 10)
        pub = node.create_publisher(String, '/ludo_test/executor', 10)
        executor = make_executor(node)
        assert ('Events' in type(executor).__name__) == (kind == 'events')
        executor.add_node(node)
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            pub.publish(String(data=kind))
            executor.spin_once(timeout_sec=0.05)
        assert got and got[0] == kind
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_an_unknown_executor_is_a_setup_error(capsys: pytest.CaptureFixture) -> None:
    assert echo_node.main(['--ros-args', '-p', 'executor:=fast']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "ludo_echo: parameter executor: 'fast' is not one of single, events" in err
