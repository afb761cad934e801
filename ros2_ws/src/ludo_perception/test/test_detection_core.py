"""The detection node's core without DDS: the panorama camera is the world's, a box predicted
across a move lands where the target is, the associator keeps the target / loses it / finds it
again, frames are checked, and a detector checkpoint serves DetectionList records."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ludo_msgs_py.codecs import CameraPose
from ludo_msgs_py.records import DetectionList
from ludo_perception.detection_core import (
    LiveDetector,
    PanoramaCamera,
    PatchTarget,
    SliceCamera,
    TargetAssociator,
    check_panorama,
    iou,
    predict_box,
    slice_aim,
    to_slice,
    track_frames,
)
from ludo_sim.grid import look_at_centre

CAMERA = PanoramaCamera.from_hfov(320, 240, 84.0)


def pose_at(x: float, y: float, z: float) -> CameraPose:
    """The grid's camera: at (x, y, z), aimed at the subregion centre."""
    return CameraPose(x, y, z, *look_at_centre(x, y, z))


def box_of(point, pose: CameraPose, half: float = 2.0):
    u, v, _ = CAMERA.project(np.asarray(point, float), pose)
    return (u - half, v - half, u + half, v + half)


@pytest.mark.parametrize(
    'where', [(-160.0, 80.0, 150.0), (40.0, -200.0, 240.0), (0.0, -40.0, 120.0)]
)
def test_rotation_is_the_synthetic_worlds_camera(where) -> None:
    from ludo_sim.synth.render import camera_at

    np.testing.assert_allclose(PanoramaCamera.rotation(pose_at(*where)), camera_at(*where).rot)


def test_a_box_predicted_across_a_move_lands_on_the_target() -> None:
    target = (12.0, -7.0, 0.0)
    before, after = pose_at(-80.0, 40.0, 150.0), pose_at(-40.0, 120.0, 210.0)
    predicted = predict_box(box_of(target, before), before, after, CAMERA)
    truth = box_of(target, after)
    dx = (predicted[0] + predicted[2] - truth[0] - truth[2]) / 2
    dy = (predicted[1] + predicted[3] - truth[1] - truth[3]) / 2
    assert math.hypot(dx, dy) < 0.05  # the centre; the size follows the range
    # nearer camera, bigger box; farther, smaller (range ratio)
    near = predict_box(box_of(target, after), after, pose_at(0.0, -40.0, 120.0), CAMERA)
    assert (near[2] - near[0]) > 4.0
    assert CAMERA.ground_point(160.0, -500.0, before) is None  # above the horizon


def _frame(stamp: int, boxes, scores=None) -> DetectionList:
    boxes = tuple(tuple(float(v) for v in b) for b in boxes)
    return DetectionList(stamp, 320, 240, boxes, tuple(scores or [0.9] * len(boxes)))


def test_the_target_is_kept_lost_and_found_again() -> None:
    target, other = (10.0, 5.0, 0.0), (16.0, 5.0, 0.0)  # 6 m apart: a few px
    poses = [
        pose_at(-80.0, -80.0, 150.0),
        pose_at(-40.0, -80.0, 150.0),
        pose_at(0.0, -120.0, 180.0),
    ]
    poses += [pose_at(40.0, -120.0, 180.0)]
    frames = [
        _frame(1, [box_of(other, poses[0]), box_of(target, poses[0])]),
        # the distractor listed first and scored higher: nearness to the prediction decides
        _frame(2, [box_of(other, poses[1]), box_of(target, poses[1])], [0.99, 0.5]),
        _frame(3, [box_of(other, poses[2])]),  # the target hidden: the neighbour is not taken
        _frame(4, [box_of(target, poses[3]), box_of(other, poses[3])]),
    ]
    associator = TargetAssociator(CAMERA, min_iou=0.5, gate_px=2.0)
    tracks = track_frames(frames, poses, associator, ground_xy=target[:2])
    assert [t.status for t in tracks] == ['acquired', 'tracked', 'lost', 'tracked']
    assert [t.lost_frames for t in tracks] == [0, 0, 1, 0]
    for t, pose in zip(tracks, poses):
        assert iou(t.box, box_of(target, pose)) > 0.5, t
    assert tracks[1].score == 0.5
    associator.reset()
    assert not associator.active
    # no ground point: the detection nearest the image centre is taken
    first = track_frames(frames[:1], poses[:1], associator)[0]
    centre = CAMERA.centre
    dists = [
        math.hypot((b[0] + b[2]) / 2 - centre[0], (b[1] + b[3]) / 2 - centre[1])
        for b in frames[0].boxes
    ]
    assert first.box == frames[0].boxes[int(np.argmin(dists))]


def test_an_empty_first_frame_acquires_nothing() -> None:
    associator = TargetAssociator(CAMERA)
    assert associator.choose(_frame(1, []), pose_at(0.0, -80.0, 150.0)) is None
    assert not associator.active


@pytest.mark.parametrize(
    'image, expected, message',
    [
        (np.zeros((240, 320), np.uint8), None, 'expected uint8'),
        (np.zeros((240, 320, 3), np.float32), None, 'expected uint8'),
        (np.zeros((240, 320, 3), np.uint8), (160, 120), 'expected 160x120'),
        (np.zeros((8, 320, 3), np.uint8), None, 'too small'),
    ],
)
def test_bad_frames_are_named(image, expected, message) -> None:
    with pytest.raises(ValueError, match=message):
        check_panorama(image, expected)


def test_a_checkpoint_serves_detection_lists(tmp_path) -> None:
    from ludo_perception.detector import Detector, named_config

    path = Detector.create(named_config('smoke')).save(tmp_path / 'detector.pt')
    live = LiveDetector.load(str(path), score_threshold=0.0, max_dets=7)
    image = np.random.default_rng(0).integers(0, 255, (120, 160, 3), np.uint8)
    found = live.detect(42, image)
    assert isinstance(found, DetectionList) and found.stamp_ns == 42
    assert (found.width, found.height) == (160, 120) and len(found.boxes) == 7
    assert DetectionList.from_json(found.to_json()) == found
    with pytest.raises(ValueError, match='does not exist'):
        LiveDetector.load(str(tmp_path / 'missing.pt'))


def test_tracking_eval_scores_a_perfect_detector_on_target(tmp_path) -> None:
    """The tracking score on a tiny drawn 'world' whose detector returns the annotations."""
    from types import SimpleNamespace

    import cv2

    from ludo_perception.detector_eval import tracking_eval
    from ludo_sim.annotations import PanoramaAnnotation, PanoramaObject
    from ludo_sim.grid import GridSpec

    grid = GridSpec.regular(nx=3, ny=3, nz=1)
    target = (10.0, 5.0, 0.0)
    anns = {}
    image = tmp_path / 'frame.jpg'
    cv2.imwrite(str(image), np.zeros((240, 320, 3), np.uint8))
    for cell in grid.cells():
        x, y, z = grid.position(cell)
        pose = pose_at(x, y, z)
        box = tuple(round(v) for v in box_of(target, pose))
        obj = PanoramaObject(0, 'focus', box, 'none', 1.0)
        anns[cell] = PanoramaAnnotation(
            None, x, y, z, 320, 240, 0, 0, z, pose.azimuth_deg, pose.pitch_deg, (obj,), ''
        )
    dataset = SimpleNamespace(
        grid=grid,
        panorama=lambda env, cell: anns[cell],
        panorama_image_path=lambda env, cell: image,
    )
    order: list[tuple] = []  # the boxes of the frames read so far: a perfect detector

    def detect(n, img):
        return _frame(1, [order[-1]] if order else [])

    real_panorama = dataset.panorama

    def panorama(env, cell):
        ann = real_panorama(env, cell)
        order.append(tuple(float(v) for v in ann.objects[0].bbox))
        return ann

    dataset.panorama = panorama
    res = tracking_eval(dataset, ['1-1-1'], detect, sequences=5, moves=3, max_range=1)
    assert res['flights'] == 5
    assert res['on_target_first'] == res['on_target_later'] == res['on_target_last'] == 1.0
    assert res['lost_share'] == 0.0


# the mini world's patch: 128 px, the dataset's focal; the principal point puts the full frame's
# pixel (200.5, 100.5) at the patch centre
PATCH = SliceCamera(
    128,
    128,
    1333.3333,
    63.5 - (40.5 / CAMERA.focal) * 1333.3333,
    63.5 - (-19.5 / CAMERA.focal) * 1333.3333,
)


def test_a_full_frame_box_lands_in_the_patch_by_the_camera_models() -> None:
    u, v = slice_aim(CAMERA, PATCH)
    assert (u, v) == pytest.approx((200.5, 100.5))
    s = PATCH.focal / CAMERA.focal
    box = to_slice((199.5, 99.5, 201.5, 102.5), CAMERA, PATCH)  # 2 x 3 px around the aim
    assert box == pytest.approx((64 - s, 64 - s, 64 + s, 64 + 2 * s))
    # off the patch: it hugs the border, two pixels a side (the crop shows no target)
    far = to_slice((10.0, 10.0, 12.0, 12.0), CAMERA, PATCH)
    assert far == (0.0, 0.0, 2.0, 2.0)
    # a sliver with half-pixel edges still spans a pixel once rounded ([11.5, 12.5] would not)
    u0 = CAMERA.width / 2 + (11.5 - 0.5 - PATCH.cx) * CAMERA.focal / PATCH.focal
    x0, _, x1, _ = to_slice((u0, 100.0, u0, 101.0), CAMERA, PATCH)
    assert round(x1) - round(x0) >= 1


def test_the_patch_target_is_acquired_where_the_patch_looks_then_tracked_or_lost() -> None:
    pose = pose_at(80.0, 40.0, 150.0)
    u, v = slice_aim(CAMERA, PATCH)
    near = (u - 1.0, v - 1.0, u + 1.5, v + 1.0)  # within the gate of the aim
    other = (u + 6.0, v, u + 8.0, v + 2.0)  # a neighbour outside it
    target = PatchTarget(TargetAssociator(CAMERA), prior_size_m=4.5)
    track, box = target.step(_frame(1, [other, near]), pose, PATCH)
    assert track.status == 'acquired' and track.box == near
    assert box == pytest.approx(to_slice(near, CAMERA, PATCH))
    track, _ = target.step(_frame(2, [other, near]), pose, PATCH)  # the same view again
    assert track.status == 'tracked' and track.box == pytest.approx(near)
    track, box = target.step(_frame(3, [other]), pose, PATCH)
    assert track.status == 'lost' and track.lost_frames == 1  # the prediction carries on
    assert box == pytest.approx(to_slice(track.box, CAMERA, PATCH))
    target.reset()  # an episode ended: nothing where the patch looks -> the prior box there
    track, box = target.step(_frame(4, [other]), pose, PATCH)
    assert track.status == 'lost' and track.lost_frames == 1 and track.score == 0.0
    x0, y0, x1, y1 = track.box
    assert ((x0 + x1) / 2, (y0 + y1) / 2) == pytest.approx((u, v))
    rng = np.linalg.norm(CAMERA.ground_point(u, v, pose) - np.array(pose.position))
    assert x1 - x0 == pytest.approx(CAMERA.focal * 4.5 / rng)
    # the per-view rule (ludo detector cache): every frame acquires anew, no track kept
    fresh = PatchTarget(TargetAssociator(CAMERA), track=False)
    fresh.step(_frame(5, [near]), pose, PATCH)
    assert fresh.step(_frame(6, [other]), pose, PATCH)[0].status == 'lost'
    assert fresh.step(_frame(7, [near]), pose, PATCH)[0].status == 'acquired'
