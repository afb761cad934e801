"""``ludo detector train|eval``: the full-frame vehicle detector (``ludo_perception.detector``).

The options are the perception commands' vocabulary (``--data``, ``--split``, ``--artifacts``,
``--config``, ``--seed``, ``--threads``, ``--json FILE``); files go where ``ludo_sim.artifacts``
says (``ART/detector/split<k>/``). Every input is checked before work starts; exit 2 for a bad
option or a missing input, 0 on success, each failure one line (``ludo_perception.cli_guard``,
as for ``ludo perception``). torch is imported only when a command runs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ludo_msgs_py.cli_types import (
    add_config,
    dataset_root,
    int_at_least,
    json_file,
    non_negative_float,
    non_negative_int,
    output_dir,
    threads_int,
)
from ludo_perception.cli_guard import guard
from ludo_sim.splits import SPLIT_HELP, SPLIT_IDS

# --config names (cli_types.BUDGETS) of ludo_perception.detector.CONFIGS (it imports torch);
# 'wide', the larger model, is no budget: accepted, not listed
DETECTOR_CONFIGS = ('smoke', 'quick', 'default')
MAX_STEPS = 1_000_000


def _shared(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        '--data', type=dataset_root, required=True, metavar='ROOT', help='LUDO dataset root'
    )
    p.add_argument(
        '--split', type=int, choices=tuple(SPLIT_IDS), default=1, help=SPLIT_HELP + ' (default 1)'
    )
    p.add_argument(
        '--artifacts', type=output_dir, required=True, metavar='ART', help='derived files folder'
    )
    p.add_argument('--threads', type=threads_int, default=2, metavar='N', help='torch threads')
    p.add_argument('--seed', type=int, default=None, help='seed (default: the config\'s)')
    p.add_argument('--json', type=json_file, default=None, metavar='FILE', help='write results')
    p.add_argument('--no-progress', action='store_true', help='no progress bars')


def register_detector(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        'detector', help='train / evaluate the full-frame vehicle detector (COCO AP by occlusion)'
    )
    sub = p.add_subparsers(dest='detector_command', metavar='SUBCOMMAND', required=True)
    t = sub.add_parser(
        'train',
        help='train the detector from scratch on the training environments\' panoramas',
        description='CenterNet-style head on the ResNet18 trunk, trained on the split\'s '
        'training panoramas (*_all_scene_*). Writes ART/detector/split<k>/detector.pt.',
    )
    _shared(t)
    add_config(
        t,
        DETECTOR_CONFIGS,
        'default',
        old={'wide': 'wide'},
        notes='quick = 500 steps, default = 1200 steps (<= 28 min)',
    )
    t.add_argument(
        '--steps', type=int_at_least(1, MAX_STEPS), default=None, help='optimiser steps'
    )
    t.add_argument(
        '--max-images', type=non_negative_int, default=None, help='cap on panoramas, 0 = all'
    )
    t.add_argument(
        '--time-limit',
        type=non_negative_float,
        default=None,
        metavar='S',
        help='stop after S s of training',
    )
    t.set_defaults(func=guard('detector train')(_run_train))
    e = sub.add_parser(
        'eval',
        help='COCO AP / AP50 (pycocotools) on the test environments, by occlusion level',
        description='Detects every vehicle in a seeded draw of the panoramas of each part and '
        'scores it with pycocotools: all visible vehicles, clear ones, partially occluded ones. '
        'Writes ART/detector/split<k>/detector_eval.json.',
    )
    _shared(e)
    e.add_argument(
        '--parts', default='test', help='train,test or one of them (default: %(default)s)'
    )
    e.add_argument(
        '--max-images',
        type=non_negative_int,
        default=2000,
        help='panoramas per part (seeded draw), 0 = all (default: %(default)s)',
    )
    e.add_argument(
        '--sequences',
        type=non_negative_int,
        default=100,
        help='random flights per part for the target tracking score, 0 = none '
        '(default: %(default)s)',
    )
    e.add_argument(
        '--tracking-only', action='store_true', help='only the tracking score (no COCO AP)'
    )
    e.add_argument(
        '--score-threshold',
        type=float,
        default=0.3,
        help='detections kept for tracking, as the node (default: %(default)s)',
    )
    e.set_defaults(func=guard('detector eval')(_run_eval))
    _register_cache(sub)


def _register_cache(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser(
        'cache',
        help='view tables with the classifier at the detector\'s boxes (the policy table '
        'without annotation boxes)',
        description='Detects every view\'s full frame, takes the detection where the patch '
        'camera looks (the detection node\'s rule), maps it into the slice and classifies '
        'the crop there. Reads ART/cache/split<k>/<part>/ and ART\'s classifier; writes '
        'OUT/cache/split<k>/<part>/ (+ lost.npy) and a copy of the classifier, so '
        '`ludo policy eval --artifacts OUT` evaluates on detector boxes.',
    )
    _shared(c)
    c.add_argument('--out', type=output_dir, required=True, metavar='OUT', help='output folder')
    c.add_argument(
        '--parts', default='test', help='train,test or one of them (default: %(default)s)'
    )
    c.add_argument(
        '--detector',
        type=Path,
        default=None,
        metavar='PATH',
        help='detector checkpoint (default: ART/detector/split<k>/detector.pt)',
    )
    c.set_defaults(func=guard('detector cache')(_run_cache))


def _write(report: dict, *paths: Path | None) -> None:
    for path in paths:
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(report, indent=1, allow_nan=True) + '\n')


def _run_train(args: argparse.Namespace) -> int:
    from ludo_perception import sources
    from ludo_perception.detector import format_config, frame_samples, named_config, train_detector
    from ludo_sim.artifacts import detector_path

    config = named_config(
        args.config,
        steps=args.steps,
        max_images=args.max_images,
        time_limit_s=args.time_limit,
        threads=args.threads,
        seed=args.seed,
    )
    print(format_config(config))
    ds = sources.open_dataset(args.data, progress=not args.no_progress)
    samples = frame_samples(ds, sources.split_envs(ds, args.split)['train'])
    det = train_detector(samples, config, progress=not args.no_progress)
    det.metrics.update(data=str(Path(args.data).resolve()), split=args.split)
    out = det.save(detector_path(args.artifacts, args.split))
    _write({'config': det.config, 'metrics': det.metrics, 'checkpoint': str(out)}, args.json)
    print(
        f'trained {det.metrics["steps_done"]} steps in {det.metrics["train_seconds"]:.0f} s; '
        f'wrote {out}'
    )
    return 0


def _run_eval(args: argparse.Namespace) -> int:
    import numpy as np
    import torch
    from tqdm import tqdm

    from ludo_perception import sources
    from ludo_perception.detector import Detector, frame_samples
    from ludo_perception.detector_eval import FrameTruth, evaluate_levels, summary_lines
    from ludo_sim.artifacts import PARTS, detector_eval_path, detector_path
    from ludo_sim.images import read_rgb

    parts = [p.strip() for p in args.parts.split(',') if p.strip()]
    bad = [p for p in parts if p not in PARTS]
    if bad or not parts:
        raise ValueError(f'--parts {args.parts!r}: use {", ".join(PARTS)} (comma-separated)')
    path = detector_path(args.artifacts, args.split)
    if not path.is_file():
        raise FileNotFoundError(
            f'no detector at {path}: run `ludo detector train --data {args.data} --split '
            f'{args.split} --artifacts {args.artifacts}` first'
        )
    torch.set_num_threads(args.threads)
    det = Detector.load(path)
    ds = sources.open_dataset(args.data, progress=not args.no_progress)
    envs = sources.split_envs(ds, args.split)
    seed = 0 if args.seed is None else args.seed
    report = {
        'detector': str(path),
        'split': args.split,
        'data': str(Path(args.data).resolve()),
        'max_images': args.max_images,
        'seed': seed,
        'parts': {},
    }
    for part in parts:
        samples = frame_samples(ds, envs[part])
        if args.max_images and len(samples) > args.max_images:
            pick = np.random.default_rng(seed).choice(len(samples), args.max_images, replace=False)
            samples = [samples[i] for i in sorted(pick)]
        detections = []
        frames = [] if args.tracking_only else samples
        for sample in tqdm(frames, desc=f'detect {part}', unit='frame', disable=args.no_progress):
            detections += det.detect(read_rgb(sample.image_path))
        if not args.tracking_only:
            truths = [FrameTruth(s.boxes, s.occlusions) for s in samples]
            width, height = samples[0].width, samples[0].height
            report['parts'][part] = evaluate_levels(truths, detections, width, height)
            for line in summary_lines(part, report['parts'][part]):
                print(line)
        if args.sequences:
            _tracking_report(args, ds, envs[part], det, part, seed, report)
    # a tracking-only run leaves the AP report in place (written to --json only)
    out = None if args.tracking_only else detector_eval_path(args.artifacts, args.split)
    _write(report, out, args.json)
    written = [str(p) for p in (out, args.json) if p is not None]
    print(f'wrote {" and ".join(written)}' if written else 'wrote nothing (no --json)')
    return 0


def _tracking_report(
    args: argparse.Namespace, ds: Any, envs: Any, det: Any, part: str, seed: int, report: dict
) -> None:
    """``--sequences``: the associator's tracking score on ``part`` into ``report``, one line."""
    from ludo_perception.detection_core import LiveDetector
    from ludo_perception.detector_eval import tracking_eval

    live = LiveDetector(det, args.score_threshold)
    track = tracking_eval(
        ds,
        envs,
        live.detect,
        args.sequences,
        seed=seed,
        progress=not args.no_progress,
    )
    report.setdefault('tracking', {})[part] = {
        **track,
        'score_threshold': args.score_threshold,
    }
    print(
        f'{part}: tracking {track["flights"]} flights: on target first '
        f'{track["on_target_first"]:.3f}, later {track["on_target_later"]:.3f}, last '
        f'{track["on_target_last"]:.3f}; lost {track["lost_share"]:.3f}; geometry alone '
        f'{track["geometry_only_on_target_later"]:.3f}'
    )


def _run_cache(args: argparse.Namespace) -> int:
    import shutil

    import numpy as np
    import torch

    from ludo_perception.cache import PROBABILITIES_FILE
    from ludo_perception.detection_core import DETECTION_PARAMS, LiveDetector
    from ludo_perception.detector_cache import LOST_FILE, detector_tables
    from ludo_perception.models import Classifier
    from ludo_sim.aod.tables import load_tables
    from ludo_sim.artifacts import PARTS, cache_part_dir, classifier_path, detector_path

    parts = [p.strip() for p in args.parts.split(',') if p.strip()]
    if not parts or any(p not in PARTS for p in parts):
        raise ValueError(f'--parts {args.parts!r}: use {", ".join(PARTS)} (comma-separated)')
    if Path(args.out).resolve() == Path(args.artifacts).resolve():
        raise ValueError(f'--out {args.out}: must differ from --artifacts (its cache is read)')
    det_path = args.detector or detector_path(args.artifacts, args.split)
    clf_path = classifier_path(args.artifacts, args.split)
    tables = {part: load_tables(args.artifacts, args.split, part) for part in parts}
    torch.set_num_threads(args.threads)
    live = LiveDetector.load(str(det_path), DETECTION_PARAMS['score_threshold'].default)
    if not clf_path.is_file():
        raise FileNotFoundError(f'no classifier at {clf_path} (ludo perception train makes it)')
    classifier = Classifier.load(clf_path)
    params = {k: DETECTION_PARAMS[k].default for k in ('hfov_deg', 'gate_px', 'min_iou')}
    params['prior_size_m'] = DETECTION_PARAMS['prior_size_m'].default
    copy = classifier_path(args.out, args.split)
    copy.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(clf_path, copy)
    for part, src in tables.items():
        out, probs, lost = detector_tables(
            args.data, src, classifier, live, params, progress=not args.no_progress
        )
        meta = dict(out.meta or {})
        meta['boxes'] = {'source': 'detector', 'detector': str(det_path), **params}
        out.meta = meta
        directory = out.save(cache_part_dir(args.out, args.split, part))
        np.save(directory / PROBABILITIES_FILE, probs, allow_pickle=False)
        np.save(directory / LOST_FILE, lost, allow_pickle=False)
        valid = src.valid & src.localisable
        agree = (out.predicted == src.predicted)[valid].mean()
        print(
            f'{part}: {directory}: lost at {lost[valid].mean():.3f} of the localisable views; '
            f'recognised {out.correct[valid].mean():.3f} (annotation boxes '
            f'{src.correct[valid].mean():.3f}); same prediction {agree:.3f}'
        )
    _write({'detector': str(det_path), 'params': params, 'parts': parts}, args.json)
    return 0
