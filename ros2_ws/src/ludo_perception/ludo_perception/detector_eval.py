"""COCO-style evaluation of the full-frame detector (pycocotools), split by occlusion level.

Like the paper's Fig. 14a/15a: AP = mAP@[.5:.95] and AP50 on the test environments' panoramas,
for every visible vehicle ('all') and for the clear ('none') and partially occluded ('partial')
ones alone. In a level's evaluation the other levels' vehicles are COCO "crowd" regions
(``iscrowd=1``): a detection on them is neither a hit nor a false positive, the standard way to
score a subset. Fully occluded vehicles are crowd regions in every evaluation (not visible).
The detector is class-agnostic, so there is one category ('vehicle').
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ludo_perception.detector import DETECTED_LEVELS

EVAL_LEVELS = ('all', 'none', 'partial')
CATEGORY = {'id': 1, 'name': 'vehicle'}
# the names of COCOeval.stats[0..11] (maxDets 1, 10, 100)
STAT_NAMES = (
    'AP',
    'AP50',
    'AP75',
    'AP_small',
    'AP_medium',
    'AP_large',
    'AR1',
    'AR10',
    'AR100',
    'AR_small',
    'AR_medium',
    'AR_large',
)


@dataclass(frozen=True)
class FrameTruth:
    """Ground truth of one frame: boxes [N, 4] xyxy and each box's occlusion level."""

    boxes: np.ndarray
    occlusions: tuple[str, ...]


def _coco_gt(truths: Sequence[FrameTruth], level: str, width: int, height: int) -> dict:
    images, annotations = [], []
    for i, t in enumerate(truths):
        images.append({'id': i + 1, 'width': width, 'height': height})
        for box, occ in zip(np.asarray(t.boxes, float).reshape(-1, 4), t.occlusions):
            real = occ in DETECTED_LEVELS if level == 'all' else occ == level
            w, h = float(box[2] - box[0]), float(box[3] - box[1])
            annotations.append(
                {
                    'id': len(annotations) + 1,
                    'image_id': i + 1,
                    'category_id': CATEGORY['id'],
                    'bbox': [float(box[0]), float(box[1]), w, h],
                    'area': w * h,
                    'iscrowd': 0 if real else 1,
                }
            )
    return {'images': images, 'annotations': annotations, 'categories': [CATEGORY]}


def coco_eval(
    truths: Sequence[FrameTruth],
    detections: Sequence[tuple[np.ndarray, np.ndarray]],
    level: str = 'all',
    width: int = 320,
    height: int = 240,
) -> dict[str, float]:
    """pycocotools' bbox statistics (``STAT_NAMES``) of ``detections`` (per frame: boxes xyxy,
    scores) against ``truths``; also the counts of real ground-truth boxes and detections."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    if level not in EVAL_LEVELS:
        raise ValueError(f'level {level!r} is not one of {", ".join(EVAL_LEVELS)}')
    if len(truths) != len(detections):
        raise ValueError(f'{len(truths)} frames of truth but {len(detections)} of detections')
    gt = _coco_gt(truths, level, width, height)
    results = []
    for i, (boxes, scores) in enumerate(detections):
        for box, score in zip(np.asarray(boxes, float).reshape(-1, 4), np.asarray(scores, float)):
            results.append(
                {
                    'image_id': i + 1,
                    'category_id': CATEGORY['id'],
                    'bbox': [
                        float(box[0]),
                        float(box[1]),
                        float(box[2] - box[0]),
                        float(box[3] - box[1]),
                    ],
                    'score': float(score),
                }
            )
    num_gt = sum(1 for a in gt['annotations'] if not a['iscrowd'])
    out = {'num_frames': len(truths), 'num_gt': num_gt, 'num_detections': len(results)}
    if num_gt == 0:
        return {**out, **{k: float('nan') for k in STAT_NAMES}}
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints its progress
        coco_gt = COCO()
        coco_gt.dataset = gt
        coco_gt.createIndex()
        coco_dt = coco_gt.loadRes(results) if results else COCO()
        if not results:
            return {**out, **{k: 0.0 for k in STAT_NAMES}}
        ev = COCOeval(coco_gt, coco_dt, 'bbox')
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    stats = {k: float(v) for k, v in zip(STAT_NAMES, ev.stats)}
    return {**out, **stats}


def evaluate_levels(
    truths: Sequence[FrameTruth],
    detections: Sequence[tuple[np.ndarray, np.ndarray]],
    width: int,
    height: int,
) -> dict[str, dict[str, float]]:
    """``coco_eval`` at every level of ``EVAL_LEVELS``."""
    return {lv: coco_eval(truths, detections, lv, width, height) for lv in EVAL_LEVELS}


def summary_lines(part: str, results: dict[str, dict[str, float]]) -> list[str]:
    lines = [f'{part}: level     frames  vehicles  AP      AP50    AR100']
    for level, r in results.items():
        lines.append(
            f'{part}: {level:<8} {r["num_frames"]:>7} {r["num_gt"]:>9}  {r["AP"]:.3f}   '
            f'{r["AP50"]:.3f}   {r["AR100"]:.3f}'
        )
    return lines


# ------------------------------------------------------------------------------------ tracking
ON_TARGET_PX = 2.0  # a track box whose centre is this close to the target's box is on it


def tracking_eval(
    dataset,
    envs: Sequence,
    detect,
    sequences: int = 100,
    moves: int = 4,
    max_range: int = 2,
    seed: int = 0,
    hfov_deg: float = 84.0,
    progress: bool = False,
) -> dict[str, float]:
    """The associator on detector boxes over random flights, scored against the annotations.

    A flight: a random target of ``envs`` at a random cell where it is visible, then ``moves``
    random moves of 1..``max_range`` cells that stay in the grid (the AOD environment's moves).
    The first frame acquires the detection nearest the target's annotated box (the task gives
    the target's approximate location); every later frame goes through
    ``TargetAssociator.update``. ``detect(image) -> DetectionList`` is the detector. Scored on
    the frames where the target is visible: the share whose track box centre is within
    ``ON_TARGET_PX`` of the annotated box centre, at the first frame, at every later frame and
    at the last (the view the classifier would judge); the share of frames reported lost; and
    the same on-target share for the geometry alone (the first box carried by
    ``predict_box``, no detector), which says what the detections add.
    """
    rng = np.random.default_rng(seed)
    cells = list(dataset.grid.cells())
    counts = dict.fromkeys(('first', 'later', 'last', 'lost', 'geometry'), 0)
    totals = dict.fromkeys(('first', 'later', 'last', 'frames', 'geometry'), 0)
    done = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=sequences, desc='tracking', unit='flight')
    attempts = 0
    while done < sequences and attempts < sequences * 50:
        attempts += 1
        flight = _random_flight(rng, dataset, envs, cells, moves, max_range)
        if flight is None:
            continue
        _score_flight(dataset, *flight, detect, hfov_deg, counts, totals)
        done += 1
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()

    def share(k: str, total: str) -> float:
        return counts[k] / totals[total] if totals[total] else float('nan')

    return {
        'flights': done,
        'moves': moves,
        'max_range': max_range,
        'on_target_first': share('first', 'first'),
        'on_target_later': share('later', 'later'),
        'on_target_last': share('last', 'last'),
        'lost_share': share('lost', 'frames'),
        'geometry_only_on_target_later': share('geometry', 'geometry'),
        'visible_frames': totals['first'] + totals['later'],
    }


def _random_flight(
    rng: np.random.Generator, dataset, envs: Sequence, cells: list, moves: int, max_range: int
) -> tuple[Any, list, Any] | None:
    """(env, path of cells, the target's annotation in the first view) of one random flight,
    or None when the drawn start does not show the target (the draws are then retried)."""
    env = envs[int(rng.integers(len(envs)))]
    cell = cells[int(rng.integers(len(cells)))]
    first = dataset.panorama(env, cell)
    if first is None or not first.objects:
        return None
    target = first.objects[int(rng.integers(len(first.objects)))]
    if target.occlusion == 'full':
        return None
    path = [cell]
    while len(path) <= moves:
        axis, sign = int(rng.integers(3)), int(rng.choice((-1, 1)))
        step = [0, 0, 0]
        step[axis] = sign * int(rng.integers(1, max_range + 1))
        nxt = tuple(c + d for c, d in zip(path[-1], step))
        if dataset.grid.contains(nxt):
            path.append(nxt)
    return env, path, target


def _score_flight(
    dataset,
    env: Any,
    path: list,
    target: Any,
    detect,
    hfov_deg: float,
    counts: dict[str, int],
    totals: dict[str, int],
) -> None:
    """Fly one path with the associator on ``detect``'s boxes; add its hits to ``counts``."""
    from ludo_msgs_py.codecs import CameraPose
    from ludo_perception.detection_core import PanoramaCamera, TargetAssociator, predict_box
    from ludo_sim.images import read_rgb

    camera = associator = geometry = None
    last_pose = None
    for n, c in enumerate(path):
        ann = dataset.panorama(env, c)
        if ann is None:
            break
        if camera is None:
            camera = PanoramaCamera.from_hfov(ann.image_width, ann.image_height, hfov_deg)
            associator = TargetAssociator(camera)
        pose = CameraPose(ann.rel_x, ann.rel_y, ann.rel_z, ann.camera_azimuth, ann.camera_pitch)
        obj = next((o for o in ann.objects if o.target_id == target.target_id), None)
        found = detect(n, read_rgb(dataset.panorama_image_path(env, c)))
        truth = None if obj is None or obj.occlusion == 'full' else obj.bbox
        if n == 0:
            x0, y0, x1, y1 = target.bbox
            track = associator.choose(found, pose, aim_px=((x0 + x1) / 2, (y0 + y1) / 2))
            geometry = tuple(float(v) for v in target.bbox)
            if track is None:  # nothing detected: start from the annotated box
                associator.box, associator.pose = geometry, pose
        else:
            track = associator.update(found, pose)
            geometry = predict_box(geometry, last_pose, pose, camera)
        last_pose = pose
        if truth is None:
            continue
        hit = track is not None and _near(track.box, truth)
        key = 'first' if n == 0 else 'later'
        counts[key] += hit
        totals[key] += 1
        if n == len(path) - 1:
            counts['last'] += hit
            totals['last'] += 1
        if n > 0:
            counts['lost'] += track.status == 'lost'
            totals['frames'] += 1
            counts['geometry'] += _near(geometry, truth)
            totals['geometry'] += 1


def _near(box: Sequence[float], truth: Sequence[float]) -> bool:
    dx = (box[0] + box[2] - truth[0] - truth[2]) / 2
    dy = (box[1] + box[3] - truth[1] - truth[3]) / 2
    return bool(np.hypot(dx, dy) <= ON_TARGET_PX)
