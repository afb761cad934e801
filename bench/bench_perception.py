"""Classifier / backbone inference paths side by side: ms per image and accuracy vs fp32.

    scripts/ros-env .venv/bin/python bench/bench_perception.py [--artifacts ART --split 1]
        [--data ROOT] [--threads 1] [--rounds 7] [--max-per-level 1000] [--frames 300]

Every inference path (engine x precision of ``ludo_perception.inference``: torch fp32 = the
reference, torch bf16, OpenVINO fp32 / bf16, ONNX Runtime fp32) on the same machine in one
process, timed in interleaved rounds (path A, B, C, ... then again), so a machine whose speed
drifts (shared cores) moves every path alike; figures are medians over the rounds. A path whose
package is not installed, or bf16 on a CPU without AMX / AVX512-BF16, says so and is skipped.

* batch 1 / 16 / 128, random crops: classifier ms per crop and trunk-feature ms per slice;
* with ``--data`` (real views of the split's test environments):
  - perception node: a 128 px slice -> the classifier's purifier -> crop -> classifier, one frame
    at a time (``LiveClassifier.classify``, what the node runs per frame): p50 / p99 ms, and ms
    per frame when 16 frames are queued (the node's max_batch);
  - cache build: ``cache._compute_target`` on one environment (PNG decode, purification, one
    classifier pass and two trunk passes per view at batch 128): views per second;
  - accuracy by occlusion level on up to ``--max-per-level`` test views per level, every path
    vs torch fp32 (points), and how many predictions agree.

Uses ART/perception/split<k>/classifier.pt when it exists (else a freshly initialised ResNet18
at 48 px: same cost, random weights; the line says which).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch

PATHS = (
    ('torch', 'fp32'),
    ('torch', 'bf16'),
    ('openvino', 'fp32'),
    ('openvino', 'bf16'),
    ('onnxruntime', 'fp32'),
)
BATCHES = (1, 16, 128)


def available_paths() -> tuple[list[tuple[str, str]], list[str]]:
    """(runnable paths, lines saying which were skipped and why)."""
    from ludo_perception.inference import bf16_capability, engine_available

    ok, skipped = [], []
    for engine, precision in PATHS:
        if not engine_available(engine):
            skipped.append(f'{engine} {precision}: not installed, skipped')
        elif precision == 'bf16' and bf16_capability() is None:
            skipped.append(f'{engine} {precision}: CPU has no AMX / AVX512-BF16, skipped')
        else:
            ok.append((engine, precision))
    return ok, skipped


def name(path: tuple[str, str]) -> str:
    return f'{path[0]} {path[1]}'


def interleaved(fns: dict, rounds: int) -> dict[str, list[float]]:
    """Seconds of every call, the functions called in turn ``rounds`` times (after a warm-up)."""
    for fn in fns.values():
        fn()
    times = {k: [] for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    return times


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument('--artifacts', type=Path, default=Path('artifacts'))
    ap.add_argument('--split', type=int, default=1)
    ap.add_argument('--data', type=Path, default=None)
    ap.add_argument('--threads', type=int, default=1)
    ap.add_argument('--rounds', type=int, default=7)
    ap.add_argument('--feature-size', type=int, default=48)
    ap.add_argument('--frames', type=int, default=300, help='node frames per path')
    ap.add_argument('--max-per-level', type=int, default=1000)
    ap.add_argument('--skip', default='', help='comma-separated sections: micro,node,cache,acc')
    args = ap.parse_args()
    skip = {s.strip() for s in args.skip.split(',') if s.strip()}
    torch.set_num_threads(args.threads)

    from ludo_perception.inference import Inference, bf16_capability
    from ludo_perception.models import Classifier, FeatureBackbone
    from ludo_perception.sources import classifier_path

    path = classifier_path(args.artifacts, args.split)
    if path.is_file():
        clf, source = Classifier.load(path), str(path)
    else:
        clf, source = Classifier.create('resnet18', 48), 'untrained resnet18 (no checkpoint found)'
        clf.model.requires_grad_(False)
    backbone = FeatureBackbone.from_classifier(clf, args.feature_size, {})
    paths, skipped = available_paths()
    print(
        f'classifier: {source}; arch {clf.arch}, input {clf.input_size} px; threads '
        f'{args.threads}; CPU bf16: {bf16_capability() or "none"}; torch {torch.__version__}; '
        f'load average {os.getloadavg()[0]:.2f} (1 min) at start'
    )
    for line in skipped:
        print(line)
    default = Inference().describe(clf.model)
    print(f'default (auto): {default["engine"]} {default["precision"]}')

    settings = {p: Inference(p[1], p[0]) for p in paths}  # one each: converted copies kept

    def use(p: tuple[str, str]) -> None:
        clf.inference = backbone.inference = settings[p]

    if 'micro' not in skip:
        rng = np.random.default_rng(0)
        print(f'\nms per image, random inputs, median of {args.rounds} interleaved rounds')
        print(f'{"path":<18}' + ''.join(f'{f"clf b{b}":>10}{f"trunk b{b}":>11}' for b in BATCHES))
        rows = {name(p): [] for p in paths}
        for b in BATCHES:
            crops = rng.integers(0, 256, (b, clf.input_size, clf.input_size, 3), np.uint8)
            sl = rng.integers(0, 256, (b, args.feature_size, args.feature_size, 3), np.uint8)
            fns = {}
            for p in paths:
                fns[(name(p), 'c')] = lambda p=p: (use(p), clf.predict(crops, batch_size=b))
                fns[(name(p), 't')] = lambda p=p: (use(p), backbone.features(sl, batch_size=b))
            t = interleaved(fns, args.rounds)
            for p in paths:
                rows[name(p)] += [
                    statistics.median(t[(name(p), k)]) * 1000 / b for k in ('c', 't')
                ]
        for k, vals in rows.items():
            print(
                f'{k:<18}'
                + ''.join(
                    f'{v:>10.3f}' if i % 2 == 0 else f'{v:>11.3f}' for i, v in enumerate(vals)
                )
            )

    if args.data is None:
        print(f'load average {os.getloadavg()[0]:.2f} (1 min) at end')
        return
    from ludo_perception import sources
    from ludo_perception.cache import _compute_target
    from ludo_perception.cli import _choose_purifier
    from ludo_perception.data import load_crops
    from ludo_perception.evaluate import by_level
    from ludo_perception.perception_core import Frame, LiveClassifier
    from ludo_sim.images import read_mask, read_rgb

    ds = sources.open_dataset(args.data)
    envs = sources.split_envs(ds, args.split)
    test = sources.samples_of(ds, envs['test'])

    if 'node' not in skip:
        live = LiveClassifier(clf)
        rng = np.random.default_rng(1)
        chosen = [test[i] for i in rng.choice(len(test), min(args.frames, len(test)), False)]
        chosen = [s for s in chosen if s.occlusion != 'full']
        frames = [
            Frame(
                0,
                read_rgb(s.image_path),
                tuple(float(v) for v in s.bbox),
                read_mask(s.mask_path) if s.mask_path else None,
            )
            for s in chosen
        ]
        h, w = frames[0].image.shape[:2]
        print(
            f'\nperception node, {len(frames)} real {w}x{h} px frames per path (purifier '
            f'{live.purifier.describe()["name"] if live.purifier else "none"} -> crop -> '
            'classifier), interleaved in blocks of 10 frames'
        )
        lat = {name(p): [] for p in paths}
        for p in paths:  # warm-up (conversion) outside the timing
            use(p)
            live.classify(frames[:1])
        for start in range(0, len(frames), 10):
            for p in paths:
                use(p)
                for f in frames[start : start + 10]:
                    t = time.perf_counter()
                    live.classify([f])
                    lat[name(p)].append(time.perf_counter() - t)
        queued = interleaved(
            {name(p): lambda p=p: (use(p), live.classify(frames[:16])) for p in paths},
            args.rounds,
        )
        print(f'{"path":<18}{"p50 ms":>9}{"p99 ms":>9}{"max ms":>9}{"ms/frame @16":>14}')
        for p in paths:
            v = lat[name(p)]
            print(
                f'{name(p):<18}{percentile(v, 50) * 1e3:>9.2f}{percentile(v, 99) * 1e3:>9.2f}'
                f'{max(v) * 1e3:>9.2f}{statistics.median(queued[name(p)]) * 1e3 / 16:>14.2f}'
            )

    if 'cache' not in skip:
        purifier = _choose_purifier('auto', ds)
        target = sources.cache_targets(ds, envs['test'])[0]
        views = sum(v is not None for v in target.views)
        rounds = max(3, args.rounds // 2)
        t = interleaved(
            {
                name(p): lambda p=p: (
                    use(p),
                    _compute_target(
                        ds.root, target, ds.grid.num_views, clf, backbone, purifier, 128
                    ),
                )
                for p in paths
            },
            rounds,
        )
        print(
            f'\ncache build pattern: one environment ({views} views: decode, purify, 1 classifier '
            f'+ 2 trunk passes per view, batch 128), median of {rounds} interleaved rounds'
        )
        base = statistics.median(t[name(paths[0])])
        for p in paths:
            m = statistics.median(t[name(p)])
            print(f'{name(p):<18}{views / m:>8.1f} views/s  x{base / m:.2f} vs {name(paths[0])}')

    if 'acc' not in skip:
        levels = by_level(test, args.max_per_level, 0)
        print(
            f'\naccuracy on test views (split {args.split}; up to {args.max_per_level} per level, '
            f'seed 0): {", ".join(f"{k} {len(v)}" for k, v in levels.items())}'
        )
        labels = {k: np.array([s.class_index for s in v], np.int64) for k, v in levels.items()}
        crops = {  # loaded once: what the eval feeds the classifier (purified, cropped)
            k: load_crops(v, clf.crop_margin, clf.input_size, purifier=clf.input_purifier)
            for k, v in levels.items()
        }
        preds = {}
        for p in paths:
            use(p)
            preds[name(p)] = {k: clf.predict(c).argmax(1) for k, c in crops.items()}
        ref = preds[name(paths[0])]
        print(f'{"path":<18}' + ''.join(f'{k:>9}{"d pts":>7}' for k in levels) + f'{"agree":>8}')
        for p in paths:
            cells, same, total = '', 0, 0
            for k in levels:
                acc = float((preds[name(p)][k] == labels[k]).mean())
                d = (acc - float((ref[k] == labels[k]).mean())) * 100
                cells += f'{acc:>9.4f}{d:>+7.2f}'
                same += int((preds[name(p)][k] == ref[k]).sum())
                total += len(ref[k])
            print(f'{name(p):<18}{cells}{same / max(1, total):>8.4f}')
    print(f'load average {os.getloadavg()[0]:.2f} (1 min) at end')


if __name__ == '__main__':
    main()
