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
