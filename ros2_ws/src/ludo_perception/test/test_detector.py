"""The full-frame detector without a dataset: COCO scoring by occlusion level (pycocotools),
targets -> decode round trip, training at smoke budget on drawn frames, the checkpoint."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ludo_perception.detector import (
    Detector,
    FrameSample,
    decode,
    named_config,
    targets,
    train_detector,
)
from ludo_perception.detector_eval import FrameTruth, coco_eval, evaluate_levels


def _truths() -> list[FrameTruth]:
    """Three frames, each: a clear, a partial and a fully occluded vehicle."""
    out = []
    for i in range(3):
        boxes = np.array(
            [[10 + i, 10, 16 + i, 14], [40, 30 + i, 45, 36 + i], [70, 70, 76, 74]], np.float32
        )
        out.append(FrameTruth(boxes, ('none', 'partial', 'full')))
    return out


def _dets(truths, keep=('none', 'partial', 'full'), shift=0.0, score=0.9):
    out = []
    for t in truths:
        sel = [k for k, o in enumerate(t.occlusions) if o in keep]
        out.append((t.boxes[sel] + shift, np.full(len(sel), score, np.float32)))
    return out


def test_perfect_detections_score_one_at_every_level():
    truths = _truths()
    res = evaluate_levels(truths, _dets(truths), 100, 100)
    for level in ('all', 'none', 'partial'):
        assert res[level]['AP'] == pytest.approx(1.0)
        assert res[level]['AP50'] == pytest.approx(1.0)
    assert res['all']['num_gt'] == 6  # the fully occluded ones are not asked for
    assert res['none']['num_gt'] == res['partial']['num_gt'] == 3


def test_levels_are_scored_apart_and_crowd_regions_are_no_false_positives():
    truths = _truths()
    # only the clear vehicles found (plus the invisible ones: crowd, neither hit nor miss)
    res = evaluate_levels(truths, _dets(truths, keep=('none', 'full')), 100, 100)
    assert res['none']['AP'] == pytest.approx(1.0)
    assert res['partial']['AP'] == pytest.approx(0.0)
    assert 0.3 < res['all']['AP'] < 0.7  # recall 1/2 of the visible vehicles


def test_a_false_positive_above_the_hits_lowers_ap():
    truths = _truths()
    dets = _dets(truths, score=0.5)
    boxes, scores = dets[0]
    dets[0] = (np.vstack([boxes, [[90, 90, 95, 95]]]), np.append(scores, 0.99))
    assert coco_eval(truths, dets, 'all', 100, 100)['AP'] < 0.99


def test_ap50_accepts_what_strict_ious_refuse():
    truths = _truths()
    # 1 px shift sideways of a 6 x 4 px box: IoU 20/28 = 0.71, a hit at 0.5..0.7, not above
    res = coco_eval(truths, _dets(truths, shift=np.array([1.0, 0, 1, 0])), 'none', 100, 100)
    assert res['AP50'] == pytest.approx(1.0)
    assert res['AP75'] == pytest.approx(0.0)
    assert res['AP'] == pytest.approx(0.5)  # 5 of the 10 thresholds .50:.05:.95
    far = coco_eval(truths, _dets(truths, shift=20.0), 'none', 100, 100)
    assert far['AP50'] == pytest.approx(0.0)


def test_targets_decode_back_to_the_boxes():
    boxes = [np.array([[10, 12, 14, 15], [30.0, 40, 37, 43]], np.float32)]
    heat, offset, size, mask = targets(boxes, 32, 32, 2, 0.8)
    assert int(mask.sum()) == 2
    logits = torch.logit(heat.clamp(1e-4, 1 - 1e-4))  # the ideal network's output
    ((found, scores),) = decode(logits, offset, size, 2, 10, 0.5)
    assert len(found) == 2
    order = np.argsort(found[:, 0])
    np.testing.assert_allclose(found[order], boxes[0], atol=1e-3)


def _drawn_frames(rng: np.random.Generator, tmp_path, n: int = 6) -> list[FrameSample]:
    """Noisy green ground with 2-4 white 3-6 px vehicles: what a mini panorama holds."""
    import cv2

    out = []
    for i in range(n):
        img = rng.normal(90, 10, (64, 64, 3)).clip(0, 255).astype(np.uint8)
        img[..., 1] = np.clip(img[..., 1].astype(int) + 30, 0, 255)
        boxes = []
        for _ in range(rng.integers(2, 5)):
            w, h = rng.integers(3, 7, size=2)
            x, y = rng.integers(4, 56, size=2)
            img[y : y + h, x : x + w] = 245
            boxes.append((x, y, x + w, y + h))
        path = tmp_path / f'f{i}.jpg'
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        out.append(
            FrameSample(
                path,
                np.array(boxes, np.float32),
                ('none',) * len(boxes),
                (1.0,) * len(boxes),
                '1-1-1',
                i,
                64,
                64,
            )
        )
    return out


def test_training_at_smoke_budget_learns_and_round_trips(tmp_path, rng):
    frames = _drawn_frames(rng, tmp_path)
    config = named_config('smoke', steps=60, lr=5e-3)
    lines: list[str] = []
    det = train_detector(frames, config, progress=False, log=lines.append)
    history = det.metrics['history']
    assert history[-1]['heat'] < 0.6 * history[0]['heat'], lines
    path = det.save(tmp_path / 'detector.pt')
    again = Detector.load(path)
    image = np.asarray(__import__('cv2').imread(str(frames[0].image_path)))[..., ::-1]
    a, b = det.detect(image), again.detect(image)
    np.testing.assert_allclose(a[0][0], b[0][0], atol=1e-5)
    np.testing.assert_allclose(a[0][1], b[0][1], atol=1e-6)
    assert again.config == det.config


def test_checkpoint_refuses_other_files(tmp_path):
    text = tmp_path / 'notes.pt'
    text.write_text('hello')
    with pytest.raises(ValueError, match='not a torch file'):
        Detector.load(text)
    other = tmp_path / 'other.pt'
    torch.save({'format': 'ludo-classifier/1'}, other)
    with pytest.raises(ValueError, match="expected 'ludo-detector/1'"):
        Detector.load(other)
    with pytest.raises(FileNotFoundError):
        Detector.load(tmp_path / 'missing.pt')


def test_config_checks_its_fields():
    with pytest.raises(ValueError, match='crop_size'):
        named_config('smoke', crop_size=50)
    with pytest.raises(ValueError, match='unknown detector config field'):
        named_config('smoke', epochs=3)
    assert not math.isnan(named_config('quick').lr)


def test_the_schedule_warms_up_and_anneals_by_steps_or_time():
    from ludo_perception.detector import learning_rate

    config = named_config('smoke', lr=1e-3)
    assert learning_rate(config, 0.05) == pytest.approx(5e-4)
    assert learning_rate(config, 0.1) == pytest.approx(1e-3)
    assert learning_rate(config, 1.0) == pytest.approx(0.0, abs=1e-12)
    assert learning_rate(config, 0.55) == pytest.approx(5e-4)


def test_a_time_limit_ends_training_early(tmp_path, rng):
    frames = _drawn_frames(rng, tmp_path, n=2)
    lines: list[str] = []
    det = train_detector(
        frames, named_config('smoke', steps=10_000, time_limit_s=1.0), False, lines.append
    )
    assert det.metrics['steps_done'] < 10_000
    assert any('time limit' in line for line in lines)
    assert det.metrics['history'][-1]['step'] == det.metrics['steps_done']
