"""A third-party subscriber of a running LUDO graph:
rclpy + common_interfaces only, no LUDO import.

Subscribes to every LUDO topic with its message type and a compatible QoS (reliable; transient
local for the latched ones, so their last value arrives too), waits until each has delivered a
message or ``--timeout`` passes, and prints one JSON line: {topic: {"count", "first"}} where
"first" is a short description of the first message (what Foxglove or `ros2 topic echo` would
show). Exit 0 when every topic delivered, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import rclpy
from geometry_msgs.msg import PolygonStamped, PoseStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, NavSatFix
from std_msgs.msg import String

TOPICS = {
    '/ludo/camera/image': (Image, False),
    '/ludo/camera/mask': (Image, False),
    '/ludo/camera/camera_info': (CameraInfo, True),
    '/ludo/target/box': (PolygonStamped, False),
    '/ludo/uav/pose': (PoseStamped, False),
    '/ludo/uav/fix': (NavSatFix, False),
    '/ludo/perception/result': (String, False),
    '/ludo/perception/classes': (String, True),
    '/ludo/policy/decision': (String, False),
    '/ludo/policy/goal': (PoseStamped, False),
    '/ludo/episode/result': (String, False),
}


def describe(msg) -> str:
    if isinstance(msg, String):
        return json.loads(msg.data).get('schema_version', '?') and msg.data[:120]
    if isinstance(msg, Image):
        return f'{msg.width}x{msg.height} {msg.encoding} frame {msg.header.frame_id}'
    if isinstance(msg, NavSatFix):
        return f'lat {msg.latitude:.6f} lon {msg.longitude:.6f} alt {msg.altitude:.1f}'
    if isinstance(msg, PoseStamped):
        p = msg.pose.position
        return f'{msg.header.frame_id} ({p.x:.1f}, {p.y:.1f}, {p.z:.1f})'
    if isinstance(msg, CameraInfo):
        return f'{msg.width}x{msg.height} fx {msg.k[0]:.1f}'
    if isinstance(msg, PolygonStamped):
        return f'{len(msg.polygon.points)} corners'
    return type(msg).__name__


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument('--timeout', type=float, default=60.0)
    args = parser.parse_args()
    rclpy.init()
    node = rclpy.create_node('third_party_listener')
    seen: dict[str, dict] = {t: {'count': 0, 'first': None} for t in TOPICS}

    def on(topic: str, msg) -> None:
        entry = seen[topic]
        entry['count'] += 1
        if entry['first'] is None:
            entry['first'] = describe(msg)

    for topic, (kind, latched) in TOPICS.items():
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=10,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )
        node.create_subscription(kind, topic, lambda m, t=topic: on(t, m), qos)
    deadline = time.monotonic() + args.timeout
    while time.monotonic() < deadline and not all(e['count'] for e in seen.values()):
        rclpy.spin_once(node, timeout_sec=0.1)
    print(json.dumps(seen), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0 if all(e['count'] for e in seen.values()) else 1


if __name__ == '__main__':
    sys.exit(main())
