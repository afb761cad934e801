"""Classifier and backbone inference speed (ms per slice), CPU, median over repeats.

    scripts/ros-env .venv/bin/python bench/bench_perception.py [--artifacts ART --split 1]
        [--data ROOT] [--threads 2] [--repeats 7]

Uses ART/perception/split<k>/classifier.pt when it exists (else a freshly initialised ResNet18 at
48 px: same cost, random weights; the line says which). Reports, for batch sizes 1 / 32 / 128:
classifier ms per crop, trunk-feature ms per slice; with --data also the end-to-end ms per view
(PNG decode + crop + classify) on real slices of the dataset.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch


def median_ms(fn, n_items: int, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1000.0 / n_items)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument('--artifacts', type=Path, default=Path('artifacts'))
    ap.add_argument('--split', type=int, default=1)
    ap.add_argument('--data', type=Path, default=None)
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--repeats', type=int, default=7)
    ap.add_argument('--feature-size', type=int, default=48)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from ludo_perception.models import Classifier, FeatureBackbone
    from ludo_perception.sources import classifier_path

    path = classifier_path(args.artifacts, args.split)
    if path.is_file():
        clf, source = Classifier.load(path), str(path)
    else:
        clf, source = Classifier.create('resnet18', 48), 'untrained resnet18 (no checkpoint found)'
    backbone = FeatureBackbone.from_classifier(clf, args.feature_size, {})
    print(
        f'classifier: {source}; arch {clf.arch}, input {clf.input_size} px; threads '
        f'{args.threads}; median of {args.repeats}'
    )
    rng = np.random.default_rng(0)
    for batch in (1, 32, 128):
        crops = rng.integers(0, 256, (batch, clf.input_size, clf.input_size, 3), dtype=np.uint8)
        slices = rng.integers(
            0, 256, (batch, args.feature_size, args.feature_size, 3), dtype=np.uint8
        )
        c = median_ms(lambda: clf.predict(crops, batch_size=batch), batch, args.repeats)
        f = median_ms(lambda: backbone.features(slices, batch_size=batch), batch, args.repeats)
        print(
            f'batch {batch:>3}: classifier {c:7.3f} ms/crop   trunk features ({args.feature_size} '
            f'px) {f:7.3f} ms/slice'
        )
    if args.data is not None:
        from ludo_perception.data import SliceSample, load_crops
        from ludo_perception.sources import open_dataset

        ds = open_dataset(args.data)
        views = [
            SliceSample.from_annotation(ds.root, a) for _, a in zip(range(256), ds.iter_views())
        ]
        e2e = median_ms(
            lambda: clf.predict(load_crops(views, clf.crop_margin, clf.input_size)),
            len(views),
            max(3, args.repeats // 2),
        )
        print(
            f'end to end on {len(views)} dataset slices (decode + crop + classify, batch 128): '
            f'{e2e:.3f} ms/view'
        )


if __name__ == '__main__':
    main()
