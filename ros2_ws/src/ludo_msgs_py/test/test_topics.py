"""The topic table: consistent, resolvable,
the QoS the design asks for, importable without rclpy."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ludo_msgs_py import topics
from ludo_msgs_py.records import RECORDS
from ludo_msgs_py.topics import (
    OBSERVATION_TOPICS,
    QOS_PROFILES,
    RECORD_TOPICS,
    TOPICS,
    message_class,
    qos_profile,
    topic,
)


def test_names_are_unique_and_namespaced() -> None:
    names = [t.name for t in TOPICS]
    assert len(set(names)) == len(names)
    assert all(n.startswith('/ludo/') for n in names)
    assert topic('/ludo/camera/image') is topics.CAMERA_IMAGE


@pytest.mark.parametrize('row', TOPICS, ids=lambda t: t.name)
def test_every_row_resolves(row: topics.Topic) -> None:
    cls = row.message_class()
    assert f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}' == row.msg_type
    assert row.qos in QOS_PROFILES
    has_header = 'header' in cls.get_fields_and_field_types()
    assert (row.frame_id is not None) == has_header
    assert row.frame_id is None or row.frame_id in topics.FRAMES
    assert (row.record is not None) == (row.msg_type == 'std_msgs/msg/String')
    assert row.record is None or row.record in RECORDS
    assert row.producers and row.consumers and row.description


def test_observation_topics_share_a_header() -> None:
    assert [t.name for t in OBSERVATION_TOPICS] == [
        '/ludo/camera/image',
        '/ludo/target/box',
        '/ludo/uav/pose',
    ]
    assert all(t.frame_id is not None and t.qos == 'sensor' for t in OBSERVATION_TOPICS)
    assert {t.record for t in RECORD_TOPICS} == set(RECORDS)


def test_qos_profiles_are_what_the_design_asks_for() -> None:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    sensor = qos_profile('sensor')
    assert (sensor.reliability, sensor.durability, sensor.history, sensor.depth) == (
        ReliabilityPolicy.RELIABLE,
        DurabilityPolicy.VOLATILE,
        HistoryPolicy.KEEP_LAST,
        100,
    )
    latched = topics.CAMERA_INFO.qos_profile()
    assert (latched.reliability, latched.durability, latched.depth) == (
        ReliabilityPolicy.RELIABLE,
        DurabilityPolicy.TRANSIENT_LOCAL,
        1,
    )
    assert topics.PERCEPTION_CLASSES.qos == 'latched'
    assert qos_profile('events').depth >= 10
    with pytest.raises(ValueError, match="unknown QoS profile 'fast'"):
        qos_profile('fast')


@pytest.mark.parametrize(
    'text,expected',
    [
        ('sensor_msgs/msg/Image', 'Image'),
        ('std_msgs/String', 'String'),
        ('geometry_msgs/msg/PoseStamped', 'PoseStamped'),
    ],
)
def test_message_class(text: str, expected: str) -> None:
    assert message_class(text).__name__ == expected


@pytest.mark.parametrize(
    'text,match',
    [
        ('Image', 'not of the form pkg/msg/Type'),
        ('sensor_msgs/msg/image', 'not of the form'),
        ('nope_msgs/msg/Thing', "interface package 'nope_msgs' not importable"),
        ('sensor_msgs/msg/Lidar', "sensor_msgs.msg has no 'Lidar'"),
    ],
)
def test_message_class_errors(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        message_class(text)
    with pytest.raises(ValueError, match="unknown topic '/ludo/nope'"):
        topic('/ludo/nope')


def test_core_modules_import_without_rclpy_or_message_packages() -> None:
    code = (
        'import sys\n'
        'import ludo_msgs_py.topics, ludo_msgs_py.records, ludo_msgs_py.codecs, '
        'ludo_msgs_py.sync, ludo_msgs_py.echo_node\n'
        'loaded = [m for m in ("rclpy", "sensor_msgs", "geometry_msgs", "std_msgs", "ludo_sim") '
        'if m in sys.modules]\n'
        'assert not loaded, loaded\n'
    )
    subprocess.run([sys.executable, '-c', code], check=True, timeout=60)
