"""The detection node's pure core: detect every vehicle in a full frame, keep the chosen target.

``LiveDetector`` checks a frame and turns the detector's output into a ``DetectionList``.
``TargetAssociator`` keeps one target across moves: the UAV's pose before and after a move and
the panorama camera's pinhole model put the previous box's centre on the ground (z = 0 of
``ludo_map``) and back into the new frame (``predict_box``: the grid geometry), scaled by the
change of range; the detection nearest that prediction, among those within ``gate_px`` of it
or overlapping it by ``min_iou``, is the target (for boxes of a few pixels a one-pixel error
leaves little overlap, so the centre distance decides). None: the target is ``lost`` and the
prediction carries on. On the mini world the geometry alone lands within 0.5 px (median) of the
annotated box after a move, so the gate is small: a wider one took neighbours. Imports
without rclpy; ``detection_node`` is its ROS shell.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ludo_msgs_py.codecs import CameraPose
from ludo_msgs_py.params import NodeParams, Param
from ludo_msgs_py.records import DetectionList, TargetTrack
from ludo_sim.grid import camera_rotation

Box = tuple[float, float, float, float]


DETECTION_PARAMS = NodeParams(
    'detection',
    (
        Param('detector', '', "checkpoint ('': ARTIFACTS/detector/split<k>/detector.pt)"),
        Param('artifacts', 'artifacts', 'where the default checkpoint lives'),
        Param('split', 1, 'the split of the default checkpoint'),
        Param('score_threshold', 0.3, 'lowest detection score published'),
        Param('max_dets', 100, 'most boxes per frame'),
        Param(
            'hfov_deg',
            84.0,
            "full frame's horizontal field of view (the synthetic world's)",
            low=1.0,
            high=179.0,
            below=True,
        ),
        Param(
            'target_enu',
            None,
            'ground point [x, y] in ludo_map of the target to acquire; unset or []: the '
            'detection nearest the image centre (the camera aims there)',
            type='double[]',
            in_yaml=False,
        ),
        Param('gate_px', 2.5, "a detection this near the predicted box's centre matches", low=0.0),
        Param(
            'min_iou',
            0.5,
            'so does one overlapping it this much (the nearest wins)',
            low=0.0,
            high=1.0,
        ),
        Param(
            'slice_boxes',
            False,
            'also publish the target\'s box in the patch on /ludo/target/box (pairs each frame '
            'with /ludo/camera/slice_info: `ludo run --boxes detector`)',
        ),
        Param(
            'min_box_subscribers',
            0,
            "with slice_boxes: wait (up to 5 s) for this many readers of the patch box before "
            "publishing one (ludo run: perception, policy + listeners), so none misses one",
            low=0,
        ),
        Param(
            'prior_size_m',
            4.5,
            'side of the box drawn where the target should be while no detection is there',
            low=0.0,
            above=True,
        ),
        Param('threads', 1, 'torch threads', low=1),
        Param('expected_width', 0, 'refuse frames of another width (0 = any size)'),
        Param('expected_height', 0, 'refuse frames of another height (0 = any size)'),
    ),
)
"""Every parameter of the detection node (executable ``detection``), its YAML and ``--help``."""


class DetectionNodeError(ValueError):
    """Root of the detection node's errors (bad parameters, a checkpoint that cannot serve)."""


# ---------------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class PanoramaCamera:
    """Pinhole model of the full frame (no roll, no distortion), principal point at the centre
    as ``ludo_sim.synth.render`` draws it."""

    width: int
    height: int
    focal: float

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float) -> PanoramaCamera:
        return cls(width, height, (width / 2) / math.tan(math.radians(hfov_deg) / 2))

    @property
    def centre(self) -> tuple[float, float]:
        return (self.width - 1) / 2, (self.height - 1) / 2

    @staticmethod
    def rotation(pose: CameraPose) -> np.ndarray:
        """Rows: image right, image down, optical axis (world ENU -> camera)."""
        return camera_rotation(pose.azimuth_deg, pose.pitch_deg)

    def ground_point(self, u: float, v: float, pose: CameraPose) -> np.ndarray | None:
        """Where the ray through pixel (u, v) meets the ground z = 0 (None above the horizon)."""
        cx, cy = self.centre
        ray = self.rotation(pose).T @ np.array([(u - cx) / self.focal, (v - cy) / self.focal, 1])
        if ray[2] >= -1e-6:
            return None
        t = -pose.z / ray[2]
        return np.array(pose.position) + t * ray

    def project(self, point: np.ndarray, pose: CameraPose) -> tuple[float, float, float] | None:
        """(u, v, depth) of a world point (None behind the camera)."""
        c = self.rotation(pose) @ (np.asarray(point, float) - np.array(pose.position))
        if c[2] <= 1e-6:
            return None
        cx, cy = self.centre
        return self.focal * c[0] / c[2] + cx, self.focal * c[1] / c[2] + cy, float(c[2])


def predict_box(box: Box, before: CameraPose, after: CameraPose, camera: PanoramaCamera) -> Box:
    """Where ``box`` seen from ``before`` is seen from ``after``: its centre through the ground
    and its size times the range ratio. Unchanged when the geometry has no answer."""
    x0, y0, x1, y1 = box
    ground = camera.ground_point((x0 + x1) / 2, (y0 + y1) / 2, before)
    if ground is None:
        return box
    seen = camera.project(ground, after)
    if seen is None:
        return box
    u, v, depth = seen
    scale = float(np.linalg.norm(ground - np.array(before.position))) / max(depth, 1e-6)
    w, h = (x1 - x0) * scale, (y1 - y0) * scale
    return clip_box((u - w / 2, v - h / 2, u + w / 2, v + h / 2), camera.width, camera.height)


def clip_box(box: Sequence[float], width: int, height: int) -> Box:
    x0, y0, x1, y1 = (float(v) for v in box)
    x0, x1 = min(max(x0, 0.0), width), min(max(x1, 0.0), width)
    y0, y1 = min(max(y0, 0.0), height), min(max(y1, 0.0), height)
    return x0, y0, max(x0, x1), max(y0, y1)


def iou(a: Sequence[float], b: Sequence[float]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def _centre_distance(a: Sequence[float], b: Sequence[float]) -> float:
    return math.hypot((a[0] + a[2] - b[0] - b[2]) / 2, (a[1] + a[3] - b[1] - b[3]) / 2)


# ------------------------------------------------------------------------------ the patch
@dataclass(frozen=True)
class SliceCamera:
    """The target patch's camera (``/ludo/camera/slice_info``): a crop of the full frame's
    camera, the same rotation and centre, with its own focal and principal point (pixel-centre
    coordinates), so a full-frame ray lands on patch pixel ``focal * ray + (cx, cy)``."""

    width: int
    height: int
    focal: float
    cx: float
    cy: float


def to_slice(box: Sequence[float], camera: PanoramaCamera, patch: SliceCamera) -> Box:
    """A full-frame box (pixel-edge coordinates) in patch pixels, clipped to the patch and at
    least two pixels a side, so it still spans a pixel once the crop rounds its edges (a box off
    the patch hugs its border: the patch does not show it)."""
    s = patch.focal / camera.focal
    u0, v0 = camera.width / 2, camera.height / 2  # the principal point, pixel-edge coordinates
    x0, y0, x1, y1 = (
        (box[0] - u0) * s + patch.cx + 0.5,
        (box[1] - v0) * s + patch.cy + 0.5,
        (box[2] - u0) * s + patch.cx + 0.5,
        (box[3] - v0) * s + patch.cy + 0.5,
    )
    w, h = patch.width, patch.height
    x0, x1 = min(max(x0, 0.0), w - 2.0), min(max(x1, 2.0), float(w))
    y0, y1 = min(max(y0, 0.0), h - 2.0), min(max(y1, 2.0), float(h))
    return x0, y0, max(x1, x0 + 2.0), max(y1, y0 + 2.0)


def slice_aim(camera: PanoramaCamera, patch: SliceCamera) -> tuple[float, float]:
    """Where the patch's centre is in the full frame (pixel-edge coordinates): where the patch
    camera looks, the approximate location of the target the task gives."""
    s = camera.focal / patch.focal
    return (
        camera.width / 2 + ((patch.width - 1) / 2 - patch.cx) * s,
        camera.height / 2 + ((patch.height - 1) / 2 - patch.cy) * s,
    )


def prior_box(camera: PanoramaCamera, pose: CameraPose, at: Sequence[float], size_m: float) -> Box:
    """A square of ``size_m`` on the ground at pixel ``at``: the box drawn where the target
    should be when no detection is there (its size from the range alone)."""
    ground = camera.ground_point(at[0], at[1], pose)
    rng = (
        float(np.linalg.norm(ground - np.array(pose.position)))
        if ground is not None
        else abs(pose.z)
    )
    half = camera.focal * size_m / max(rng, 1e-6) / 2
    return clip_box(
        (at[0] - half, at[1] - half, at[0] + half, at[1] + half), camera.width, camera.height
    )


# ------------------------------------------------------------------------------- association
class TargetAssociator:
    """Keeps one target's box across frames (see the module docstring)."""

    def __init__(self, camera: PanoramaCamera, min_iou: float = 0.5, gate_px: float = 2.5):
        if not 0.0 <= min_iou <= 1.0 or gate_px < 0:
            raise DetectionNodeError(
                f'min_iou {min_iou} must be in [0, 1], gate_px {gate_px} >= 0'
            )
        self.camera, self.min_iou, self.gate_px = camera, min_iou, gate_px
        self.box: Box | None = None
        self.pose: CameraPose | None = None
        self.lost_frames = 0

    def reset(self) -> None:
        self.box, self.pose, self.lost_frames = None, None, 0

    @property
    def active(self) -> bool:
        return self.box is not None

    def choose(
        self,
        detections: DetectionList,
        pose: CameraPose,
        ground_xy: Sequence[float] | None = None,
        aim_px: Sequence[float] | None = None,
    ) -> TargetTrack | None:
        """Acquire the target in a first frame: the detection nearest the pixel ``aim_px``, or
        the ground point ``ground_xy`` (ludo_map), else nearest the image centre (the camera
        aims at the subregion's centre). None when the frame has no detection."""
        if not detections.boxes:
            return None
        if aim_px is not None:
            aim = tuple(aim_px)
        elif ground_xy is not None:
            seen = self.camera.project(np.array([ground_xy[0], ground_xy[1], 0.0]), pose)
            aim = self.camera.centre if seen is None else seen[:2]
        else:
            aim = self.camera.centre
        point = (aim[0], aim[1], aim[0], aim[1])
        if aim_px is not None or ground_xy is not None:  # told where: only a detection there
            n = self._nearest(detections, point)
            if n is None:
                return None
        else:
            n = min(
                range(len(detections.boxes)),
                key=lambda k: _centre_distance(detections.boxes[k], point),
            )
        self.box, self.pose, self.lost_frames = tuple(detections.boxes[n]), pose, 0
        return TargetTrack(
            detections.stamp_ns, 'acquired', self.box, self.box, detections.scores[n], 1.0, 0
        )

    def _nearest(self, detections: DetectionList, aim: Sequence[float]) -> int | None:
        """Index of the detection nearest ``aim`` (a box) among those within ``gate_px`` of it
        or overlapping it by ``min_iou``; ties go to the higher score. None: no such one."""
        found = [
            (_centre_distance(box, aim), -detections.scores[n], n)
            for n, box in enumerate(detections.boxes)
            if _centre_distance(box, aim) <= self.gate_px
            or (self.min_iou > 0 and iou(box, aim) >= self.min_iou)
        ]
        return min(found)[2] if found else None

    def update(self, detections: DetectionList, pose: CameraPose) -> TargetTrack:
        """The target in a new frame (``choose`` must have acquired it)."""
        if self.box is None or self.pose is None:
            raise DetectionNodeError('update before the target was acquired')
        predicted = predict_box(self.box, self.pose, pose, self.camera)
        best = self._nearest(detections, predicted)
        best_iou = 0.0 if best is None else iou(detections.boxes[best], predicted)
        self.pose = pose
        if best is None:
            self.box, self.lost_frames = predicted, self.lost_frames + 1
            return TargetTrack(
                detections.stamp_ns, 'lost', predicted, predicted, 0.0, 1.0, self.lost_frames
            )
        self.box, self.lost_frames = tuple(detections.boxes[best]), 0
        return TargetTrack(
            detections.stamp_ns,
            'tracked',
            self.box,
            predicted,
            detections.scores[best],
            best_iou,
            0,
        )


class PatchTarget:
    """The target's box in each observation's patch, from the detections of its full frame.

    The first frame of an episode acquires the detection nearest where the patch camera looks
    (``slice_aim``, within the associator's gate); later frames keep it with
    ``TargetAssociator.update`` (``track=False``: every frame acquires anew, the per-view rule
    of ``ludo detector cache``). No detection there yet: ``lost``, and the box is
    ``prior_box`` at the aim. The full-frame box goes into the patch with ``to_slice``: the
    annotations are never read. ``detection_node`` and ``ludo detector cache`` share this.
    """

    def __init__(
        self,
        associator: TargetAssociator,
        prior_size_m: float = 4.5,
        track: bool = True,
    ):
        if not prior_size_m > 0:
            raise DetectionNodeError(f'prior_size_m {prior_size_m} must be > 0')
        self.associator, self.prior_size_m, self.track = associator, prior_size_m, track
        self.misses = 0

    def reset(self) -> None:
        self.associator.reset()
        self.misses = 0

    def step(
        self, detections: DetectionList, pose: CameraPose, patch: SliceCamera
    ) -> tuple[TargetTrack, Box]:
        """(the full-frame track record, the target's box in patch pixels)."""
        a = self.associator
        if a.active and self.track:
            track = a.update(detections, pose)
        else:
            aim = slice_aim(a.camera, patch)
            track = a.choose(detections, pose, aim_px=aim)
            if track is None:
                self.misses += 1
                box = prior_box(a.camera, pose, aim, self.prior_size_m)
                track = TargetTrack(detections.stamp_ns, 'lost', box, box, 0.0, 1.0, self.misses)
            else:
                self.misses = 0
        return track, to_slice(track.box, a.camera, patch)


# ---------------------------------------------------------------------------------- detector
def check_panorama(image: np.ndarray, expected: tuple[int, int] | None = None) -> None:
    """ValueError naming what is wrong with a full frame (dropped and counted by the node)."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f'panorama: expected uint8 [H, W, 3], got {image.dtype} {image.shape}')
    h, w = image.shape[:2]
    if expected is not None and (w, h) != tuple(expected):
        raise ValueError(f'panorama: {w}x{h}, expected {expected[0]}x{expected[1]}')
    if min(h, w) < 16:
        raise ValueError(f'panorama: {w}x{h} is too small to detect in (min 16 px a side)')


class LiveDetector:
    """A ``Detector`` checkpoint serving frames: image in, ``DetectionList`` out."""

    def __init__(self, detector, score_threshold: float = 0.3, max_dets: int = 100):
        if not 0.0 <= score_threshold <= 1.0 or max_dets < 1:
            raise DetectionNodeError(
                f'score_threshold {score_threshold} must be in [0, 1] and max_dets {max_dets} >= 1'
            )
        self.detector, self.score_threshold, self.max_dets = detector, score_threshold, max_dets

    @classmethod
    def load(cls, path: str, score_threshold: float = 0.3, max_dets: int = 100) -> LiveDetector:
        from ludo_perception.detector import Detector

        try:
            return cls(Detector.load(path), score_threshold, max_dets)
        except (ValueError, FileNotFoundError) as exc:
            raise DetectionNodeError(str(exc)) from None

    def warm_up(self, width: int = 320, height: int = 240) -> None:
        self.detector.detect(np.zeros((height, width, 3), np.uint8))

    def detect(self, stamp_ns: int, image: np.ndarray) -> DetectionList:
        ((boxes, scores),) = self.detector.detect(image, self.score_threshold, self.max_dets)
        h, w = image.shape[:2]
        rows = tuple(clip_box(b, w, h) for b in boxes.tolist())
        return DetectionList(int(stamp_ns), w, h, rows, tuple(float(s) for s in scores))


def track_frames(
    detections: Sequence[DetectionList],
    poses: Sequence[CameraPose],
    associator: TargetAssociator,
    ground_xy: Sequence[float] | None = None,
    on_track: Callable[[TargetTrack], None] | None = None,
) -> list[TargetTrack | None]:
    """Run the associator over a sequence (the node does it one frame at a time)."""
    out: list[TargetTrack | None] = []
    for det, pose in zip(detections, poses):
        track = (
            associator.update(det, pose)
            if associator.active
            else associator.choose(det, pose, ground_xy)
        )
        out.append(track)
        if track is not None and on_track is not None:
            on_track(track)
    return out
