"""ludo_echo in-process: parameters validated, records parsed and printed, malformed ones counted.

The message handler is called directly (no DDS traffic); the two-process test in
tests/test_msgs_ros.py covers the same over real DDS.
"""

from __future__ import annotations

import json

import pytest

from ludo_msgs_py import echo_node
from ludo_msgs_py.records import ClassificationResult, examples
from ludo_msgs_py.rosenv import wants_help
from ludo_msgs_py.topics import PERCEPTION_RESULT, POLICY_DECISION, RECORD_TOPICS

pytestmark = pytest.mark.ros


def test_help_exits_zero_without_starting_rclpy(capsys: pytest.CaptureFixture) -> None:
    assert echo_node.main(['--help']) == 0
    assert capsys.readouterr().out.startswith('usage: ludo_echo')
    assert wants_help(['-h', '--ros-args', '-p', 'x:=1'])
    assert not wants_help(['--ros-args', '-p', 'x:=--help'])


@pytest.fixture
def make_node():
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    context = Context()
    rclpy.init(context=context)
    nodes = []

    def build(**params):
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        node = echo_node.make_echo_node(context=context, parameter_overrides=overrides)
        nodes.append(node)
        return node

    try:
        yield build
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_defaults_subscribe_to_every_record_topic(make_node) -> None:
    node = make_node()
    assert [r.name for r in node.rows] == [t.name for t in RECORD_TOPICS]
    assert {s.topic_name for s in node.subscriptions} == {t.name for t in RECORD_TOPICS}


def test_valid_records_print_and_malformed_ones_are_counted(make_node, capsys) -> None:
    from std_msgs.msg import String

    node = make_node(topics=[PERCEPTION_RESULT.name, POLICY_DECISION.name], max_count=2)
    good = examples()['ClassificationResult']
    node.on_message(node.rows[0], String(data='garbage'))
    node.on_message(node.rows[0], String(data=good.to_json()))
    assert not node.done
    node.on_message(node.rows[1], String(data=good.to_json()))  # a result on the decision topic
    node.on_message(node.rows[1], String(data=examples()['PolicyDecision'].to_json()))
    assert node.done
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(' ', 1)[0] for line in lines] == [
        PERCEPTION_RESULT.name,
        POLICY_DECISION.name,
    ]
    assert ClassificationResult.from_json(lines[0].split(' ', 1)[1]) == good
    assert node.malformed == {PERCEPTION_RESULT.name: 1, POLICY_DECISION.name: 1}
    assert 'received 2 valid, 2 malformed' in node.summary()


def test_pretty_output(make_node, capsys) -> None:
    from std_msgs.msg import String

    node = make_node(topics=[PERCEPTION_RESULT.name], pretty=True)
    node.on_message(node.rows[0], String(data=examples()['ClassificationResult'].to_json()))
    out = capsys.readouterr().out
    assert out.count('\n') > 3 and json.loads(out.split(' ', 1)[1])['label'] == 'atsl'


@pytest.mark.parametrize(
    'params,match',
    [
        ({'topics': ['/ludo/nope']}, "unknown topic '/ludo/nope'"),
        ({'topics': ['/ludo/camera/image']}, 'carries sensor_msgs/msg/Image, not a JSON record'),
        ({'max_count': -1}, 'max_count: -1 must be >= 0'),
        ({'topics': ['/ludo/policy/decision', '/ludo/policy/decision']}, 'listed twice'),
    ],
)
def test_bad_parameters(make_node, params: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_node(**params)


def test_runtime_parameter_changes_are_validated(make_node) -> None:
    from rclpy.parameter import Parameter

    node = make_node(topics=[PERCEPTION_RESULT.name])
    assert not node.set_parameters([Parameter('max_count', value=-3)])[0].successful
    assert (
        node.set_parameters([Parameter('max_count', value=5)])[0].successful
        and node.max_count == 5
    )
    assert (
        node.set_parameters([Parameter('pretty', value=True)])[0].successful and node.indent == 2
    )
    assert not node.set_parameters([Parameter('topics', value=['/ludo/policy/decision'])])[
        0
    ].successful
