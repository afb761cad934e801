"""detection: the full-frame vehicle detector as a ROS 2 node, with the target kept across moves.

A thin shell around ``ludo_perception.detection_core``: it pairs ``/ludo/camera/panorama`` with
``/ludo/uav/pose`` by exact stamp, a worker thread detects every vehicle
(``/ludo/detection/boxes``, JSON ``DetectionList``) and the associator keeps the chosen target
(``/ludo/detection/target``, JSON ``TargetTrack``); an ``/ludo/episode/result`` ends the track
(the next frame acquires a new target). Malformed or unsynchronised input is dropped, counted
and logged; the node keeps running.
"""

from __future__ import annotations

import queue
import sys
import threading
from collections.abc import Sequence
from typing import Any

USAGE = """usage: detection [-h] [--ros-args -p NAME:=VALUE ... | --params-file FILE]

Detect every vehicle in each full frame (/ludo/camera/panorama + /ludo/uav/pose) and keep the
chosen target across moves; publish /ludo/detection/boxes (JSON DetectionList) and
/ludo/detection/target (JSON TargetTrack).

parameters:
  detector           string  checkpoint (default ARTIFACTS/detector/split<k>/detector.pt)
  artifacts, split           where the default checkpoint lives
  score_threshold    double  lowest detection score published (default 0.3)
  max_dets           int     most boxes per frame (default 100)
  hfov_deg           double  horizontal field of view of the full frame (default 84, the world's)
  target_enu         double[] ground point (x, y in ludo_map) of the target to acquire; empty:
                             the detection nearest the image centre (the camera aims there)
  gate_px            double  a detection whose centre is this near the predicted box's matches
                             (default 2.5; the nearest one wins)
  min_iou            double  so does one overlapping it this much (default 0.5)
  threads            int     torch threads (default 1)
  expected_width, expected_height  int  refuse frames of another size (0 = any)

example:
  detection --ros-args -p detector:=ART/detector/split1/detector.pt
"""

NODE_NAME = 'detection'


def _detection_node_class() -> type:
    import torch
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.node import Node
    from std_msgs.msg import String

    from ludo_msgs_py import codecs
    from ludo_msgs_py.records import EpisodeResult
    from ludo_msgs_py.sync import ExactTimeSynchronizer, attach
    from ludo_msgs_py.topics import (
        CAMERA_PANORAMA,
        DETECTION_BOXES,
        DETECTION_TARGET,
        EPISODE_RESULT,
        UAV_POSE,
    )
    from ludo_perception.detection_core import (
        DetectionNodeError,
        LiveDetector,
        PanoramaCamera,
        TargetAssociator,
        check_panorama,
    )
    from ludo_sim.replay import DropCounter

    class DetectionNode(Node):
        def __init__(self, **node_kwargs: Any) -> None:
            super().__init__(NODE_NAME, **node_kwargs)
            ro = ParameterDescriptor(read_only=True)
            defaults: dict[str, Any] = {
                'detector': '',
                'artifacts': 'artifacts',
                'split': 1,
                'score_threshold': 0.3,
                'max_dets': 100,
                'hfov_deg': 84.0,
                'min_iou': 0.5,
                'gate_px': 2.5,
                'threads': 1,
                'expected_width': 0,
                'expected_height': 0,
            }
            p = {k: self.declare_parameter(k, v, ro).value for k, v in defaults.items()}
            from rclpy.parameter import Parameter

            target = self.declare_parameter('target_enu', Parameter.Type.DOUBLE_ARRAY, ro).value
            if target is not None and len(target) not in (0, 2):
                raise DetectionNodeError(f'parameter target_enu: [x, y] or [], got {list(target)}')
            self.target_xy = tuple(target) if target is not None and len(target) == 2 else None
            if p['threads'] < 1 or not 1.0 <= p['hfov_deg'] < 179.0:
                raise DetectionNodeError(
                    f'parameters threads {p["threads"]} must be >= 1 and hfov_deg '
                    f'{p["hfov_deg"]} in [1, 179)'
                )
            torch.set_num_threads(int(p['threads']))
            from ludo_sim.artifacts import detector_path

            path = p['detector'] or str(detector_path(p['artifacts'], p['split']))
            self.live = LiveDetector.load(path, float(p['score_threshold']), int(p['max_dets']))
            self.live.warm_up()
            self.hfov, self.min_iou, self.gate_px = p['hfov_deg'], p['min_iou'], p['gate_px']
            if not 0.0 <= self.min_iou <= 1.0 or self.gate_px < 0:
                raise DetectionNodeError(
                    f'parameters min_iou {self.min_iou} must be in [0, 1], '
                    f'gate_px {self.gate_px} >= 0'
                )
            self.associator: TargetAssociator | None = None
            self.expected = (
                (p['expected_width'], p['expected_height'])
                if p['expected_width'] > 0 and p['expected_height'] > 0
                else None
            )
            self.drops = DropCounter(self.get_logger().warning)
            self.done = False
            self.detected = 0
            self.statuses: dict[str, int] = {}
            self.boxes_pub = self.create_publisher(
                String, DETECTION_BOXES.name, DETECTION_BOXES.qos_profile()
            )
            self.target_pub = self.create_publisher(
                String, DETECTION_TARGET.name, DETECTION_TARGET.qos_profile()
            )
            rows = [CAMERA_PANORAMA, UAV_POSE]
            self.sync = ExactTimeSynchronizer(
                [r.name for r in rows], self.on_frame, max_pending=32
            )
            attach(self, self.sync, rows)
            self.episode_sub = self.create_subscription(
                String, EPISODE_RESULT.name, self.on_episode, EPISODE_RESULT.qos_profile()
            )
            self.queue: queue.Queue = queue.Queue()
            self.stop = threading.Event()
            self.lock = threading.Lock()
            self.worker = threading.Thread(target=self.work, name='detection-worker', daemon=True)
            self.worker.start()
            self.get_logger().info(
                f'detector {path} (stride {self.live.detector.stride}, score >= '
                f'{self.live.score_threshold}), inputs {", ".join(r.name for r in rows)}'
            )

        def on_frame(self, stamp_ns: int, msgs: dict[str, Any]) -> None:
            """Executor thread: decode and check only; detection happens on the worker."""
            try:
                image = codecs.msg_to_image(msgs[CAMERA_PANORAMA.name], 'rgb8')
                check_panorama(image, self.expected)
                pose = codecs.msg_to_pose(msgs[UAV_POSE.name])
            except ValueError as exc:
                self.drops(CAMERA_PANORAMA.name, 'invalid frame', str(exc))
                return
            self.queue.put((int(stamp_ns), image, pose))

        def on_episode(self, msg: Any) -> None:
            try:
                codecs.msg_to_record(msg, EpisodeResult)
            except ValueError as exc:
                self.drops(EPISODE_RESULT.name, 'malformed record', str(exc))
                return
            with self.lock:
                if self.associator is not None:
                    self.associator.reset()

        def work(self) -> None:
            while not self.stop.is_set():
                try:
                    stamp_ns, image, pose = self.queue.get(timeout=0.1)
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
                    a = self.associator
                    track = (
                        a.update(found, pose)
                        if a.active
                        else a.choose(found, pose, self.target_xy)
                    )
                self.boxes_pub.publish(codecs.record_to_msg(found))
                if track is not None:
                    self.target_pub.publish(codecs.record_to_msg(track))
                    self.statuses[track.status] = self.statuses.get(track.status, 0) + 1
                self.detected += 1

        def summary(self) -> str:
            tracks = ', '.join(f'{k} {v}' for k, v in sorted(self.statuses.items())) or 'none'
            return (
                f'detected in {self.detected} frames; target: {tracks}; '
                f'{self.drops.summary()}; sync {self.sync.stats}'
            )

        def close(self, reason: str) -> None:
            self.stop.set()
            self.worker.join(timeout=5)

    return DetectionNode


def make_detection_node(**node_kwargs: Any) -> Any:
    return _detection_node_class()(**node_kwargs)


def main(args: Sequence[str] | None = None) -> int:
    from ludo_msgs_py.node_main import node_main

    return node_main(args, USAGE, make_detection_node, NODE_NAME)


if __name__ == '__main__':
    sys.exit(main())
