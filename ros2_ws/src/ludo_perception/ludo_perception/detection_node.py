"""detection: the full-frame vehicle detector as a ROS 2 node, with the target kept across moves.

A thin shell around ``ludo_perception.detection_core``: it pairs ``/ludo/camera/panorama`` with
``/ludo/uav/pose`` by exact stamp, a worker thread detects every vehicle
(``/ludo/detection/boxes``, JSON ``DetectionList``) and the associator keeps the chosen target
(``/ludo/detection/target``, JSON ``TargetTrack``); an ``/ludo/episode/result`` ends the track
(the next frame acquires a new target). With ``slice_boxes`` each frame is also paired with
``/ludo/camera/slice_info`` and the target's box goes into the patch (``PatchTarget``) on
``/ludo/target/box``, the box perception and the policy read (``ludo run --boxes detector``);
a frame always gets one, ``lost`` ones too. Malformed or unsynchronised input is dropped, counted
and logged; the node keeps running.
"""

from __future__ import annotations

import queue
import sys
import threading
from collections.abc import Sequence
from typing import Any

from ludo_msgs_py import codecs
from ludo_msgs_py.records import EpisodeResult
from ludo_msgs_py.sync import ExactTimeSynchronizer, attach
from ludo_msgs_py.topics import (
    CAMERA_PANORAMA,
    CAMERA_SLICE_INFO,
    DETECTION_BOXES,
    DETECTION_TARGET,
    EPISODE_RESULT,
    TARGET_BOX,
    UAV_POSE,
)
from ludo_perception.detection_core import (
    DETECTION_PARAMS,
    DetectionNodeError,
    PanoramaCamera,
    PatchTarget,
    SliceCamera,
    TargetAssociator,
    check_panorama,
)

USAGE = f"""usage: detection [-h] [--ros-args -p NAME:=VALUE ... | --params-file FILE]

Detect every vehicle in each full frame (/ludo/camera/panorama + /ludo/uav/pose) and keep the
chosen target across moves; publish /ludo/detection/boxes (JSON DetectionList) and
/ludo/detection/target (JSON TargetTrack).

{DETECTION_PARAMS.usage()}
example:
  detection --ros-args -p detector:=ART/detector/split1/detector.pt
"""

NODE_NAME = 'detection'


class DetectionShell:
    """ROS shell of ``LiveDetector`` and ``TargetAssociator`` (see the module docstring);
    ``DetectionNode`` is this over rclpy's ``Node`` (``detection_node_class``), so importing the
    module needs no rclpy."""

    def __init__(self, **node_kwargs: Any) -> None:
        import torch

        from ludo_msgs_py.node_main import declare
        from ludo_perception.detection_core import LiveDetector
        from ludo_sim.artifacts import detector_path
        from ludo_sim.replay import DropCounter

        super().__init__(NODE_NAME, **node_kwargs)
        p = declare(self, DETECTION_PARAMS)
        target = p['target_enu']
        if target is not None and len(target) not in (0, 2):
            raise DetectionNodeError(f'parameter target_enu: [x, y] or [], got {list(target)}')
        self.target_xy = tuple(target) if target is not None and len(target) == 2 else None
        torch.set_num_threads(int(p['threads']))
        path = p['detector'] or str(detector_path(p['artifacts'], p['split']))
        self.live = LiveDetector.load(path, float(p['score_threshold']), int(p['max_dets']))
        self.live.warm_up()
        self.hfov, self.min_iou, self.gate_px = p['hfov_deg'], p['min_iou'], p['gate_px']
        self.associator: TargetAssociator | None = None
        self.slice_boxes, self.prior_size_m = bool(p['slice_boxes']), p['prior_size_m']
        self.min_box_subscribers = int(p['min_box_subscribers'])
        self.patch_target: PatchTarget | None = None
        self.expected = (
            (p['expected_width'], p['expected_height'])
            if p['expected_width'] > 0 and p['expected_height'] > 0
            else None
        )
        self.drops = DropCounter(self.get_logger().warning)
        self.done = False
        self.detected = 0
        self.statuses: dict[str, int] = {}
        rows = self._create_endpoints()
        self.queue: queue.Queue = queue.Queue()
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.worker = threading.Thread(target=self.work, name='detection-worker', daemon=True)
        self.worker.start()
        self.get_logger().info(
            f'detector {path} (stride {self.live.detector.stride}, score >= '
            f'{self.live.score_threshold}), inputs {", ".join(r.name for r in rows)}'
        )

    def _create_endpoints(self) -> list[Any]:
        from std_msgs.msg import String

        self.boxes_pub = self.create_publisher(
            String, DETECTION_BOXES.name, DETECTION_BOXES.qos_profile()
        )
        self.target_pub = self.create_publisher(
            String, DETECTION_TARGET.name, DETECTION_TARGET.qos_profile()
        )
        rows = [CAMERA_PANORAMA, UAV_POSE] + ([CAMERA_SLICE_INFO] if self.slice_boxes else [])
        if self.slice_boxes:
            self.box_pub = self.create_publisher(
                TARGET_BOX.message_class(), TARGET_BOX.name, TARGET_BOX.qos_profile()
            )
        self.sync = ExactTimeSynchronizer([r.name for r in rows], self.on_frame, max_pending=32)
        attach(self, self.sync, rows)
        self.episode_sub = self.create_subscription(
            String, EPISODE_RESULT.name, self.on_episode, EPISODE_RESULT.qos_profile()
        )
        return rows

    def on_frame(self, stamp_ns: int, msgs: dict[str, Any]) -> None:
        """Executor thread: decode and check only; detection happens on the worker."""
        try:
            image = codecs.msg_to_image(msgs[CAMERA_PANORAMA.name], 'rgb8')
            check_panorama(image, self.expected)
            pose = codecs.msg_to_pose(msgs[UAV_POSE.name])
            patch = slice_camera(msgs[CAMERA_SLICE_INFO.name]) if self.slice_boxes else None
        except ValueError as exc:
            self.drops(CAMERA_PANORAMA.name, 'invalid frame', str(exc))
            return
        self.queue.put((int(stamp_ns), image, pose, patch))

    def on_episode(self, msg: Any) -> None:
        try:
            codecs.msg_to_record(msg, EpisodeResult)
        except ValueError as exc:
            self.drops(EPISODE_RESULT.name, 'malformed record', str(exc))
            return
        with self.lock:
            if self.associator is not None:
                self.associator.reset()
            if self.patch_target is not None:
                self.patch_target.reset()

    def work(self) -> None:
        while not self.stop.is_set():
            try:
                stamp_ns, image, pose, patch = self.queue.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                found = self.live.detect(stamp_ns, image)
            except ValueError as exc:
                self.drops(CAMERA_PANORAMA.name, 'undetectable', str(exc))
                continue
            with self.lock:
                if self.associator is None or self.associator.camera.width != found.width:
                    camera = PanoramaCamera.from_hfov(found.width, found.height, self.hfov)
                    self.associator = TargetAssociator(camera, self.min_iou, self.gate_px)
                    self.patch_target = PatchTarget(self.associator, self.prior_size_m)
                a = self.associator
                if patch is not None:
                    track, box = self.patch_target.step(found, pose, patch)
                else:
                    track = (
                        a.update(found, pose)
                        if a.active
                        else a.choose(found, pose, self.target_xy)
                    )
            self.boxes_pub.publish(codecs.record_to_msg(found))
            if patch is not None:
                self._wait_for_box_readers()
                self.box_pub.publish(codecs.box_to_polygon(box, stamp_ns, TARGET_BOX.frame_id))
            if track is not None:
                self.target_pub.publish(codecs.record_to_msg(track))
                self.statuses[track.status] = self.statuses.get(track.status, 0) + 1
            self.detected += 1

    def _wait_for_box_readers(self) -> None:
        """A box nobody has matched yet is lost (volatile QoS): give discovery a moment."""
        waited = 0.0
        while (
            self.box_pub.get_subscription_count() < self.min_box_subscribers
            and waited < 5.0
            and not self.stop.is_set()
        ):
            self.stop.wait(0.01)
            waited += 0.01

    def summary(self) -> str:
        tracks = ', '.join(f'{k} {v}' for k, v in sorted(self.statuses.items())) or 'none'
        return (
            f'detected in {self.detected} frames; target: {tracks}; '
            f'{self.drops.summary()}; sync {self.sync.stats}'
        )

    def close(self, reason: str) -> None:
        self.stop.set()
        self.worker.join(timeout=5)


def slice_camera(msg: Any) -> SliceCamera:
    """The patch camera of a ``/ludo/camera/slice_info`` CameraInfo (ValueError if unusable)."""
    intr = codecs.camera_info_to_intrinsics(msg)
    if intr.fx != intr.fy:
        raise ValueError(f'slice_info: fx {intr.fx} != fy {intr.fy} (square pixels expected)')
    return SliceCamera(intr.width, intr.height, intr.fx, intr.cx, intr.cy)


def detection_node_class() -> type:
    """``DetectionShell`` over rclpy's ``Node`` (imports rclpy)."""
    from rclpy.node import Node

    return type('DetectionNode', (DetectionShell, Node), {'__doc__': DetectionShell.__doc__})


def make_detection_node(**node_kwargs: Any) -> Any:
    return detection_node_class()(**node_kwargs)


def main(args: Sequence[str] | None = None) -> int:
    from ludo_msgs_py.node_main import node_main

    return node_main(args, USAGE, make_detection_node, NODE_NAME)


if __name__ == '__main__':
    sys.exit(main())
