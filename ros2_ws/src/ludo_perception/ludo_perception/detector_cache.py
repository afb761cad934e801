"""Detector-box view tables: the classifier's verdict at the box the detector finds, per view.

``ludo cache build`` classifies each view at its annotated box. A drone has no annotation: here
every view's full frame goes through the detector, ``PatchTarget`` (the detection node's rule,
``track=False``: each view acquires the detection nearest where the patch camera looks, within
the gate, else ``lost`` with ``prior_box``) picks the target's box, ``to_slice`` maps it into
the slice, and the classifier crops there exactly as the perception node does
(``LiveClassifier.crop``). Everything else (features, flags, occlusion, azimuth) is the
annotation cache's: the features are of the whole slice and do not depend on the box.

Written like a cache (``ViewTables.save`` + ``probabilities.npy``) plus ``lost.npy`` (bool
[N, V]: no detection at the target), so ``ludo policy eval --artifacts OUT`` runs the policy
table on detector boxes, episode for episode the same as on the annotation cache (the same
valid / localisable flags give the same start views). The per-view rule is the steady state of
the node's tracker (after a move the graph's prediction lands within ~0.5 px of the target);
``ludo run --boxes detector --artifacts OUT`` counts where the two differ (the replay's
live/cached disagreements).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

LOST_FILE = 'lost.npy'


def _track_views(
    dataset: Any,
    trial: Any,
    targets: Sequence[Any],
    detector: Any,
    targeter_for: Any,
) -> dict[tuple[int, int], tuple[Any, tuple[float, float, float, float]]]:
    """(target index in ``targets``, view) -> (TargetTrack, patch box) for one trial: each
    panorama detected once, every target of the trial looked for in it."""
    from ludo_msgs_py.codecs import CameraPose
    from ludo_perception.detection_core import SliceCamera
    from ludo_sim.geodesy import GeoOrigin
    from ludo_sim.images import read_rgb
    from ludo_sim.replay import patch_camera

    origin = GeoOrigin.from_dict(dataset.origin(trial), f'{trial} origin.json')
    out = {}
    views = max(len(t.views) for t in targets)
    for v in range(views):
        anns = [(k, t.views[v]) for k, t in enumerate(targets) if v < len(t.views)]
        anns = [(k, a) for k, a in anns if a is not None]
        if not anns:
            continue
        image = read_rgb(dataset.panorama_image_path(trial, dataset.cell_of(anns[0][1])))
        found = detector.detect(v, image)
        targeter = targeter_for(found.width, found.height)
        for k, ann in anns:
            pose = CameraPose(
                ann.rel_x, ann.rel_y, ann.rel_z, ann.camera_azimuth, ann.camera_pitch
            )
            patch = SliceCamera(ann.image_width, ann.image_height, *patch_camera(ann, origin))
            out[(k, v)] = targeter.step(found, pose, patch)
    return out


def detector_tables(
    root: str | Path,
    tables: Any,
    classifier: Any,
    detector: Any,
    params: dict[str, Any],
    dataset: Any = None,
    progress: bool = False,
) -> tuple[Any, np.ndarray, np.ndarray]:
    """(ViewTables, probabilities float16 [N, V, C], lost bool [N, V]) of ``tables``' views
    classified at the detector's boxes. ``detector``: a ``LiveDetector``; ``params``: the
    detection node's ``hfov_deg``, ``gate_px``, ``min_iou``, ``prior_size_m``."""
    from tqdm import tqdm

    from ludo_perception.detection_core import PanoramaCamera, PatchTarget, TargetAssociator
    from ludo_perception.perception_core import Frame, LiveClassifier
    from ludo_sim.dataset import LudoDataset
    from ludo_sim.images import read_mask, read_rgb

    root = Path(root)
    trials = sorted({n.partition('/')[0] for n in tables.env_names})
    ds = dataset if dataset is not None else LudoDataset.open(root, envs=set(trials))
    live = LiveClassifier(classifier)
    n, v = tables.num_envs, tables.num_views
    predicted = np.array(tables.predicted, np.int64)
    confidence = np.array(tables.confidence, np.float32)
    bbox = np.array(tables.bbox, np.float32)
    probs = np.zeros((n, v, len(classifier.class_keys)), np.float16)
    lost = np.zeros((n, v), bool)

    def targeter_for(width: int, height: int) -> PatchTarget:
        camera = PanoramaCamera.from_hfov(width, height, params['hfov_deg'])
        associator = TargetAssociator(camera, params['min_iou'], params['gate_px'])
        return PatchTarget(associator, params['prior_size_m'], track=False)

    for trial in tqdm(trials, desc='detector boxes', unit='trial', disable=not progress):
        rows = [i for i, name in enumerate(tables.env_names) if name.partition('/')[0] == trial]
        targets = [ds.target(trial, int(tables.env_names[i].partition('/')[2])) for i in rows]
        tracks = _track_views(ds, trial, targets, detector, targeter_for)
        for k, i in enumerate(rows):
            views = [w for w in range(v) if (k, w) in tracks]
            frames = []
            for w in views:
                ann = targets[k].views[w]
                mask = read_mask(root / ann.mask_path) if live.needs_mask else None
                image = read_rgb(root / ann.slice_path)
                frames.append(Frame(0, image, tracks[(k, w)][1], mask))
                lost[i, w] = tracks[(k, w)][0].status == 'lost'
                bbox[i, w] = np.array(tracks[(k, w)][1], np.float32) / np.array(
                    [image.shape[1], image.shape[0]] * 2, np.float32
                )
            for s in range(0, len(frames), 128):
                p = live.classify(frames[s : s + 128])
                idx = views[s : s + 128]
                predicted[i, idx], confidence[i, idx] = p.argmax(1), p.max(1)
                probs[i, idx] = p.astype(np.float16)
    out = replace(tables, predicted=predicted, confidence=confidence, bbox=bbox)
    return out, probs, lost


def lost_share(records: Sequence[dict[str, Any]], lost: np.ndarray) -> float:
    """Share of episodes (``policy eval --records`` rows) whose final view had no detection at
    the target."""
    if not records:
        return float('nan')
    return float(np.mean([bool(lost[r['env_index'], r['final_view']]) for r in records]))
