"""Where the detector's box costs (issue 24, item 4): the classifier at four boxes of the same
clear views where a detection is at the target (the detection node's acquisition rule): the
detector's box mapped into the patch, a ``prior_box`` of 4.5 m on the detection's centre, the
same box on the patch camera's aim, and the annotated box.

    scripts/ros-env .venv/bin/python bench/bench_patch_boxes.py --data /work/data/mini-a \
        --artifacts /work/art/a1L --detector /work/art/det/default/detector/split1/detector.pt
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from ludo_msgs_py.codecs import CameraPose
from ludo_perception.detection_core import (
    LiveDetector,
    PanoramaCamera,
    SliceCamera,
    TargetAssociator,
    prior_box,
    slice_aim,
    to_slice,
)
from ludo_perception.models import Classifier
from ludo_perception.perception_core import Frame, LiveClassifier
from ludo_sim.aod.tables import load_tables
from ludo_sim.artifacts import classifier_path
from ludo_sim.dataset import LudoDataset
from ludo_sim.geodesy import GeoOrigin
from ludo_sim.images import read_mask, read_rgb
from ludo_sim.replay import patch_camera


def boxes_of(found, ann, origin, size_m: float) -> dict | None:
    """The four boxes of one view (None: no detection at the target)."""
    pose = CameraPose(ann.rel_x, ann.rel_y, ann.rel_z, ann.camera_azimuth, ann.camera_pitch)
    patch = SliceCamera(ann.image_width, ann.image_height, *patch_camera(ann, origin))
    camera = PanoramaCamera.from_hfov(found.width, found.height, 84.0)
    aim = slice_aim(camera, patch)
    track = TargetAssociator(camera).choose(found, pose, aim_px=aim)
    if track is None:
        return None
    x0, y0, x1, y1 = track.box
    centre = ((x0 + x1) / 2, (y0 + y1) / 2)
    return {
        'detector box': to_slice(track.box, camera, patch),
        'prior size at the detection': to_slice(
            prior_box(camera, pose, centre, size_m), camera, patch
        ),
        'prior size at the aim': to_slice(prior_box(camera, pose, aim, size_m), camera, patch),
        'annotated box': tuple(float(v) for v in ann.bbox),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--data', required=True)
    p.add_argument('--artifacts', required=True, help='annotation cache + classifier')
    p.add_argument('--detector', required=True)
    p.add_argument('--trial-step', type=int, default=5, help='every k-th test trial')
    p.add_argument('--view-step', type=int, default=3, help='every k-th view')
    args = p.parse_args()
    torch.set_num_threads(1)
    tables = load_tables(args.artifacts, 1, 'test')
    trials = sorted({n.partition('/')[0] for n in tables.env_names})[:: args.trial_step]
    ds = LudoDataset.open(args.data, envs=set(trials))
    live = LiveClassifier(Classifier.load(classifier_path(args.artifacts, 1)))
    detector = LiveDetector.load(args.detector, 0.3)
    hits: dict[str, list[bool]] = {}
    for trial in trials:
        origin = GeoOrigin.from_dict(ds.origin(trial))
        rows = [i for i, n in enumerate(tables.env_names) if n.partition('/')[0] == trial]
        targets = [ds.target(trial, int(tables.env_names[i].partition('/')[2])) for i in rows]
        for v in range(0, tables.num_views, args.view_step):
            anns = [
                (k, t.views[v])
                for k, t in enumerate(targets)
                if v < len(t.views) and t.views[v] is not None and t.views[v].occlusion == 'none'
            ]
            if not anns:
                continue
            image = read_rgb(ds.panorama_image_path(trial, ds.cell_of(anns[0][1])))
            found = detector.detect(v, image)
            for k, ann in anns:
                boxes = boxes_of(found, ann, origin, 4.5)
                if boxes is None:
                    continue
                patch = read_rgb(f'{args.data}/{ann.slice_path}')
                mask = read_mask(f'{args.data}/{ann.mask_path}') if live.needs_mask else None
                probs = live.classify([Frame(0, patch, b, mask) for b in boxes.values()])
                label = int(tables.class_index[rows[k]])
                for name, pred in zip(boxes, probs.argmax(1)):
                    hits.setdefault(name, []).append(bool(pred == label))
    print(f'trials {", ".join(trials)}; clear views with a detection at the target:')
    for name, got in hits.items():
        print(f'  {name:<28} recognised {np.mean(got):.3f} of {len(got)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
