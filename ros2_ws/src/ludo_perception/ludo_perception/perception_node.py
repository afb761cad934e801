"""perception: the shared target classifier as a ROS 2 node.

A thin shell around ``ludo_perception.perception_core.LiveClassifier``: it pairs image + box
(+ the semantic mask on ``/ludo/camera/mask`` when the checkpoint's input purifier needs one) by
exact stamp, and a worker thread crops and classifies them, in one batch when frames have queued
up, so the executor only ever decodes and enqueues. Each result is a ``ClassificationResult``
stamped with its observation's stamp; the class list is latched on ``/ludo/perception/classes``.
Malformed or unsynchronised input is dropped and counted; the node keeps running.
"""

from __future__ import annotations

import queue
import sys
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np

from ludo_msgs_py import codecs
from ludo_msgs_py.records import ClassificationResult, ClassList
from ludo_msgs_py.sync import ExactTimeSynchronizer, attach
from ludo_msgs_py.topics import (
    CAMERA_IMAGE,
    CAMERA_MASK,
    PERCEPTION_CLASSES,
    PERCEPTION_RESULT,
    TARGET_BOX,
)
from ludo_perception.perception_params import PERCEPTION_PARAMS

USAGE = f"""usage: perception [-h] [--ros-args -p NAME:=VALUE ... | --params-file FILE]

Classify every observation of the LUDO graph (/ludo/camera/image + /ludo/target/box, + the mask)
with a classifier checkpoint and publish /ludo/perception/result (JSON ClassificationResult).

{PERCEPTION_PARAMS.usage()}
example:
  perception --ros-args -p classifier:=ART/perception/split1/classifier.pt
"""

NODE_NAME = 'perception'


class PerceptionShell:
    """ROS shell of ``LiveClassifier`` (see the module docstring); ``PerceptionNode`` is this
    over rclpy's ``Node`` (``perception_node_class``), so importing the module needs no rclpy."""

    def __init__(self, **node_kwargs: Any) -> None:
        import torch

        from ludo_msgs_py.node_main import declare
        from ludo_sim.replay import DropCounter

        super().__init__(NODE_NAME, **node_kwargs)
        p = declare(self, PERCEPTION_PARAMS)
        torch.set_num_threads(int(p['threads']))
        path = self._load_classifier(p)
        self.expected = (
            (p['expected_width'], p['expected_height'])
            if p['expected_width'] > 0 and p['expected_height'] > 0
            else None
        )
        self.max_batch = int(p['max_batch'])
        self.drops = DropCounter(self.get_logger().warning)
        self.done = False
        self.classified = 0
        self.batches = 0
        rows = self._create_endpoints()
        self.queue: queue.Queue = queue.Queue()
        self.stop = threading.Event()
        self.worker = threading.Thread(target=self.work, name='perception-worker', daemon=True)
        self.worker.start()
        self.get_logger().info(
            f'classifier {path} ({self.live.classifier.arch}, '
            f'{self.live.classifier.input_size} px, purifier {self._purifier_name()}, '
            f'{self._inference_name()}), inputs '
            f'{", ".join(r.name for r in rows)}'
        )

    def _load_classifier(self, p: dict[str, Any]) -> str:
        """Load and warm the classifier up (``self.live``); returns its path."""
        from ludo_msgs_py.classes import CLASS_KEYS
        from ludo_perception.inference import Inference
        from ludo_perception.perception_core import LiveClassifier, PerceptionNodeError
        from ludo_sim.artifacts import classifier_path

        path = p['classifier'] or str(classifier_path(p['artifacts'], p['split']))
        try:
            inference = Inference(p['precision'], p['engine']).check()
        except ValueError as exc:
            raise PerceptionNodeError(f'parameter precision / engine: {exc}') from None
        self.live = LiveClassifier.load(
            path, p['use_mask'], p['fallback_purifier'], self.get_logger().warning, inference
        )
        self.live.warm_up()
        keys = self.live.class_keys
        if keys != CLASS_KEYS:
            raise PerceptionNodeError(
                f'classifier {path}: class order {list(keys)} differs from this build\'s '
                f'{list(CLASS_KEYS)}'
            )
        return path

    def _create_endpoints(self) -> list[Any]:
        """Publishers (the class list latched at once) and the synchronised inputs."""
        from std_msgs.msg import String

        from ludo_msgs_py.classes import CLASS_NAMES

        self.result_pub = self.create_publisher(
            String, PERCEPTION_RESULT.name, PERCEPTION_RESULT.qos_profile()
        )
        classes_pub = self.create_publisher(
            String, PERCEPTION_CLASSES.name, PERCEPTION_CLASSES.qos_profile()
        )
        classes_pub.publish(
            codecs.record_to_msg(ClassList(self.live.class_keys, tuple(CLASS_NAMES)))
        )
        self.classes_pub = classes_pub
        rows = [CAMERA_IMAGE, TARGET_BOX] + ([CAMERA_MASK] if self.live.needs_mask else [])
        self.sync = ExactTimeSynchronizer(
            [r.name for r in rows], self.on_observation, max_pending=32
        )
        attach(self, self.sync, rows)
        return rows

    def _inference_name(self) -> str:
        run = self.live.classifier.inference.describe(self.live.classifier.model)
        return f'{run["engine"]} {run["precision"]}'

    def _purifier_name(self) -> str:
        return 'none' if self.live.purifier is None else self.live.purifier.describe()['name']

    def on_observation(self, stamp_ns: int, msgs: dict[str, Any]) -> None:
        """Executor thread: decode and check only; inference happens on the worker."""
        from ludo_perception.perception_core import Frame, check_frame

        try:
            image = codecs.msg_to_image(msgs[CAMERA_IMAGE.name], 'rgb8')
            box = codecs.polygon_to_box(msgs[TARGET_BOX.name])
            mask = None
            if CAMERA_MASK.name in msgs:
                m = msgs[CAMERA_MASK.name]
                if m.encoding != 'mono8':
                    raise ValueError(f'mask: encoding {m.encoding!r}, expected mono8')
                mask = codecs.msg_to_image(m, 'mono8')
            frame = Frame(int(stamp_ns), image, box, mask)
            check_frame(frame, self.expected)
        except ValueError as exc:
            self.drops(CAMERA_IMAGE.name, 'invalid observation', str(exc))
            return
        self.queue.put(frame)

    def work(self) -> None:
        while not self.stop.is_set():
            try:
                first = self.queue.get(timeout=0.1)
            except queue.Empty:
                continue
            batch = [first]
            while len(batch) < self.max_batch:
                try:
                    batch.append(self.queue.get_nowait())
                except queue.Empty:
                    break
            try:
                probs = self.live.classify(batch)
            except ValueError as exc:  # one bad frame: classify the others one by one
                probs = None
                self.drops(CAMERA_IMAGE.name, 'unclassifiable', str(exc))
            if probs is None:
                good, rows = [], []
                for f in batch:
                    try:
                        rows.append(self.live.classify([f])[0])
                        good.append(f)
                    except ValueError:
                        pass
                batch, probs = good, np.array(rows)
            # a result nobody has matched yet is lost (volatile QoS): give discovery a moment
            waited = 0.0
            while (
                self.result_pub.get_subscription_count() == 0
                and waited < 5.0
                and not self.stop.is_set()
            ):
                self.stop.wait(0.01)
                waited += 0.01
            for f, row in zip(batch, probs):
                if self.stop.is_set():
                    return
                self.result_pub.publish(
                    codecs.record_to_msg(ClassificationResult.from_scores(f.stamp_ns, row))
                )
            self.classified += len(batch)
            self.batches += 1

    def summary(self) -> str:
        return (
            f'classified {self.classified} observations in {self.batches} batches; '
            f'{self.drops.summary()}; sync {self.sync.stats}'
        )

    def close(self, reason: str) -> None:
        self.stop.set()
        self.worker.join(timeout=5)


def perception_node_class() -> type:
    """``PerceptionShell`` over rclpy's ``Node`` (imports rclpy)."""
    from rclpy.node import Node

    return type('PerceptionNode', (PerceptionShell, Node), {'__doc__': PerceptionShell.__doc__})


def make_perception_node(**node_kwargs: Any) -> Any:
    return perception_node_class()(**node_kwargs)


def main(args: Sequence[str] | None = None) -> int:
    from ludo_msgs_py.node_main import node_main

    return node_main(args, USAGE, make_perception_node, NODE_NAME)


if __name__ == '__main__':
    sys.exit(main())
