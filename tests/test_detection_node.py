"""The detection node over real DDS: the installed ``detection`` console script with a
smoke-sized checkpoint, fed full frames + poses by a test node, answers each frame with a
DetectionList and a TargetTrack on its stamp, drops a malformed frame (counted, logged) and
keeps running, and ends its track on an episode result.

ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the per-run ROS_DOMAIN_ID come from the root conftest
and are inherited by the child process.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]  # a node process: ~15 s quiet, 60 s loaded

NODE = Path(sys.executable).with_name('detection')
TIMEOUT_S = 60.0


def _spin_until(executor, proc, stop_process, cond, what: str) -> None:
    """Spin until ``cond()``; fails (with the node's output) if its process died, or after
    TIMEOUT_S."""
    deadline = time.monotonic() + TIMEOUT_S
    while not cond():
        assert proc.poll() is None, stop_process(proc)
        assert time.monotonic() < deadline, f'timed out waiting for {what}'
        executor.spin_once(timeout_sec=0.05)


def test_detection_node_answers_every_frame_and_survives_bad_input(
    ros_node, stop_process, tmp_path
) -> None:
    import rclpy
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    from ludo_msgs_py import codecs
    from ludo_msgs_py.codecs import CameraPose
    from ludo_msgs_py.records import DetectionList, EpisodeResult, TargetTrack, examples
    from ludo_msgs_py.topics import (
        CAMERA_PANORAMA,
        DETECTION_BOXES,
        DETECTION_TARGET,
        EPISODE_RESULT,
        UAV_POSE,
    )
    from ludo_perception.detector import Detector, named_config
    from ludo_sim.grid import look_at_centre

    checkpoint = Detector.create(named_config('smoke')).save(tmp_path / 'detector.pt')
    proc = subprocess.Popen(
        [str(NODE), '--ros-args', '-p', f'detector:={checkpoint}', '-p', 'score_threshold:=0.0']
        + ['-p', 'max_dets:=5'],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    got: dict[str, list] = {DETECTION_BOXES.name: [], DETECTION_TARGET.name: []}
    try:
        for row, record in ((DETECTION_BOXES, DetectionList), (DETECTION_TARGET, TargetTrack)):
            ros_node.create_subscription(
                String,
                row.name,
                lambda m, n=row.name, r=record: got[n].append(codecs.msg_to_record(m, r)),
                row.qos_profile(),
            )
        image_pub = ros_node.create_publisher(
            Image, CAMERA_PANORAMA.name, CAMERA_PANORAMA.qos_profile()
        )
        pose_pub = ros_node.create_publisher(
            UAV_POSE.message_class(), UAV_POSE.name, UAV_POSE.qos_profile()
        )
        episode_pub = ros_node.create_publisher(
            String, EPISODE_RESULT.name, EPISODE_RESULT.qos_profile()
        )
        executor = rclpy.executors.SingleThreadedExecutor(context=ros_node.context)
        executor.add_node(ros_node)

        _spin_until(
            executor,
            proc,
            stop_process,
            lambda: (
                image_pub.get_subscription_count() > 0
                and pose_pub.get_subscription_count() > 0
                and ros_node.count_publishers(DETECTION_TARGET.name) > 0
            ),
            'the node to match',
        )
        time.sleep(0.5)  # a writer sees its reader before the reader has matched it
        rng = np.random.default_rng(0)

        def send(stamp: int, image: np.ndarray, rows: int = 0) -> None:
            x, y, z = -40.0 * (stamp % 3), 40.0, 150.0
            pose = CameraPose(x, y, z, *look_at_centre(x, y, z))
            pose_pub.publish(codecs.pose_to_msg(pose, stamp, UAV_POSE.frame_id))
            msg = codecs.image_to_msg(image, 'rgb8', stamp, CAMERA_PANORAMA.frame_id)
            msg.height = rows or msg.height  # another height: data of the wrong size
            image_pub.publish(msg)

        frames = [rng.integers(0, 255, (120, 160, 3), np.uint8) for _ in range(3)]
        send(1_000_000_000, frames[0])
        send(1_100_000_000, frames[0], rows=119)  # malformed: dropped
        send(1_200_000_000, frames[1])
        _spin_until(
            executor,
            proc,
            stop_process,
            lambda: len(got[DETECTION_TARGET.name]) >= 2,
            'two target tracks',
        )
        result = examples()['EpisodeResult']
        assert isinstance(result, EpisodeResult)
        episode_pub.publish(codecs.record_to_msg(result))
        executor.spin_once(timeout_sec=0.3)
        time.sleep(0.5)  # the reset reaches the node before the next frame
        send(1_300_000_000, frames[2])
        _spin_until(
            executor,
            proc,
            stop_process,
            lambda: len(got[DETECTION_TARGET.name]) >= 3,
            'the third track',
        )
        executor.spin_once(timeout_sec=0.2)
    finally:
        out, err = stop_process(proc)
    boxes, tracks = got[DETECTION_BOXES.name], got[DETECTION_TARGET.name]
    stamps = [1_000_000_000, 1_200_000_000, 1_300_000_000]
    assert [b.stamp_ns for b in boxes] == stamps, err
    assert [t.stamp_ns for t in tracks] == stamps, err
    assert all((b.width, b.height) == (160, 120) and len(b.boxes) == 5 for b in boxes)
    # the first frame acquires, the second follows it; the episode's end starts a new track
    assert [t.status for t in tracks][0] == 'acquired' and tracks[1].status != 'acquired'
    assert tracks[2].status == 'acquired', [t.status for t in tracks]
    assert proc.returncode == 0, err
    assert 'dropped invalid frame message on /ludo/camera/panorama (1 so far)' in err, err
    assert 'detected in 3 frames' in err, err


def test_with_slice_boxes_every_frame_gets_a_patch_box_and_a_bad_patch_camera_is_dropped(
    ros_node, stop_process, tmp_path
) -> None:
    """``ludo run --boxes detector``'s mode: frame + pose + patch camera in, the target's box in
    the patch out on /ludo/target/box at the frame's stamp (lost ones too: perception must
    answer every observation); a patch camera without a focal is dropped and counted."""
    import rclpy
    from std_msgs.msg import String

    from ludo_msgs_py import codecs
    from ludo_msgs_py.codecs import CameraPose, Intrinsics
    from ludo_msgs_py.records import TargetTrack
    from ludo_msgs_py.topics import (
        CAMERA_PANORAMA,
        CAMERA_SLICE_INFO,
        DETECTION_TARGET,
        TARGET_BOX,
        UAV_POSE,
    )
    from ludo_perception.detector import Detector, named_config
    from ludo_sim.grid import look_at_centre

    checkpoint = Detector.create(named_config('smoke')).save(tmp_path / 'detector.pt')
    proc = subprocess.Popen(
        [str(NODE), '--ros-args', '-p', f'detector:={checkpoint}', '-p', 'slice_boxes:=true'],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    boxes, tracks = [], []
    try:
        ros_node.create_subscription(
            TARGET_BOX.message_class(),
            TARGET_BOX.name,
            lambda m: boxes.append((codecs.stamp_of(m), codecs.polygon_to_box(m))),
            TARGET_BOX.qos_profile(),
        )
        ros_node.create_subscription(
            String,
            DETECTION_TARGET.name,
            lambda m: tracks.append(codecs.msg_to_record(m, TargetTrack)),
            DETECTION_TARGET.qos_profile(),
        )
        pubs = {
            row.name: ros_node.create_publisher(row.message_class(), row.name, row.qos_profile())
            for row in (CAMERA_PANORAMA, UAV_POSE, CAMERA_SLICE_INFO)
        }
        executor = rclpy.executors.SingleThreadedExecutor(context=ros_node.context)
        executor.add_node(ros_node)

        _spin_until(
            executor,
            proc,
            stop_process,
            lambda: (
                all(p.get_subscription_count() > 0 for p in pubs.values())
                and ros_node.count_publishers(TARGET_BOX.name) > 0
            ),
            'the node to match',
        )
        time.sleep(0.5)
        image = np.random.default_rng(0).integers(0, 255, (120, 160, 3), np.uint8)
        x, y, z = -40.0, 40.0, 150.0
        pose = CameraPose(x, y, z, *look_at_centre(x, y, z))

        def send(stamp: int, focal: float) -> None:
            info = codecs.intrinsics_to_camera_info(
                Intrinsics(64, 64, 1333.3, 1333.3, 31.5, 31.5), stamp, CAMERA_SLICE_INFO.frame_id
            )
            info.k[0] = info.k[4] = focal  # 0: no camera model, dropped
            pubs[CAMERA_SLICE_INFO.name].publish(info)
            pubs[UAV_POSE.name].publish(codecs.pose_to_msg(pose, stamp, UAV_POSE.frame_id))
            pubs[CAMERA_PANORAMA.name].publish(
                codecs.image_to_msg(image, 'rgb8', stamp, CAMERA_PANORAMA.frame_id)
            )

        send(1_000_000_000, 1333.3)
        send(1_100_000_000, 0.0)
        send(1_200_000_000, 1333.3)
        _spin_until(
            executor,
            proc,
            stop_process,
            lambda: len(boxes) >= 2 and len(tracks) >= 2,
            'two patch boxes',
        )
        executor.spin_once(timeout_sec=0.2)
    finally:
        out, err = stop_process(proc)
    assert [s for s, _ in boxes] == [1_000_000_000, 1_200_000_000], err
    assert [t.stamp_ns for t in tracks] == [1_000_000_000, 1_200_000_000], err
    for _, (x0, y0, x1, y1) in boxes:  # inside the 64 px patch, at least two pixels a side
        assert 0 <= x0 < x1 <= 64 and 0 <= y0 < y1 <= 64
    assert proc.returncode == 0, err
    assert 'dropped invalid frame message on /ludo/camera/panorama (1 so far)' in err, err
    assert 'detected in 2 frames' in err, err
