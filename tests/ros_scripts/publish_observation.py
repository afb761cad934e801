"""Publish one LUDO observation (image + box + pose, one stamp) over DDS, for two-process tests.

Run as its own process: ``python publish_observation.py --seed 3``. It waits until every topic
has a subscriber, then re-publishes the same observation every ``--period`` seconds (a reliable
writer can still lose the first sample to a reader that has not matched it yet) until it is
killed or ``--timeout`` passes. Topic names and QoS come from ludo_msgs_py.topics; the values
come from ``make_observation(seed)``, which the test imports to know what to expect. The pose is
published first and the image last, so the receiver's synchroniser really has to regroup.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from ludo_msgs_py.codecs import CameraPose, Observation, encode_observation
from ludo_msgs_py.topics import CAMERA_IMAGE, TARGET_BOX, UAV_POSE

PUBLISH_ORDER = (UAV_POSE, TARGET_BOX, CAMERA_IMAGE)  # not the synchroniser's topic order


def make_observation(seed: int) -> Observation:
    """Deterministic observation content of a seed (a 300x300 patch like the dataset's slices)."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, size=(300, 300, 3), dtype=np.uint8)
    x0, y0 = (int(v) for v in rng.integers(0, 150, size=2))
    box = (x0, y0, x0 + int(rng.integers(10, 150)), y0 + int(rng.integers(10, 150)))
    pose = CameraPose(
        float(rng.uniform(-200, 200)),
        float(rng.uniform(-200, 200)),
        float(rng.choice([120.0, 150.0, 180.0, 210.0, 240.0])),
        float(rng.uniform(0, 360)),
        float(rng.uniform(-89, -20)),
    )
    stamp_ns = 1_000_000_000 * (1 + seed) + int(rng.integers(0, 10**9))
    return Observation(stamp_ns, image, box, pose)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument(
        '--period', type=float, default=0.2, help='seconds between re-publications'
    )
    parser.add_argument(
        '--timeout', type=float, default=30.0, help='give up after this many seconds'
    )
    args = parser.parse_args(argv)

    from ludo_msgs_py.rosenv import ensure_ros_env

    ensure_ros_env()
    import rclpy

    encoded = encode_observation(make_observation(args.seed))
    msgs = [(row, encoded[row.name]) for row in PUBLISH_ORDER]
    rclpy.init()
    node = rclpy.create_node('ludo_test_observation_publisher')
    try:
        pubs = [
            (node.create_publisher(row.message_class(), row.name, row.qos_profile()), msg)
            for row, msg in msgs
        ]
        deadline = time.monotonic() + args.timeout
        while any(p.get_subscription_count() == 0 for p, _ in pubs):
            if time.monotonic() > deadline:
                print('publish_observation: no subscriber matched in time', file=sys.stderr)
                return 1
            rclpy.spin_once(node, timeout_sec=0.05)
        print('publish_observation: matched, publishing', flush=True)
        while time.monotonic() < deadline:
            for pub, msg in pubs:
                pub.publish(msg)
            rclpy.spin_once(node, timeout_sec=args.period)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
