"""``ludo perception ...`` (train / eval / backbones / purify-preview) and ``ludo cache ...``.

Heavy modules (torch, the dataset reader) are imported only when a command runs, so
``ludo --help`` stays fast. Every command reads the dataset from ``--data ROOT`` and writes
under ``--artifacts ART`` (layout: ``ludo_sim.artifacts``); a missing earlier step is
reported with the command that makes it. Exit codes: 2 usage errors, missing inputs and
unwritable outputs (all checked before any work starts), 1 data problems under ``--strict``,
0 success. Bad views the reader skipped are counted and said once.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ludo_msgs_py.cli_types import (
    MAX_THREADS,
    add_config,
    dataset_root,
    image_file,
    int_at_least,
    non_negative_float,
    non_negative_int,
    output_dir,
    positive_float,
    threads_int,
)
from ludo_perception.cli_guard import guard
from ludo_sim.splits import SPLIT_HELP, SPLIT_IDS

# Size-like options: bounds past which a value is a typo, not a setting.
MAX_INPUT_SIZE = 1024
MAX_BATCH = 8192
MAX_EPOCHS = 10_000
MAX_PREVIEW_ROWS = 256
# --config names (cli_types.BUDGETS); the config tables import torch, so the names are here too
# (tests/test_cli_vocabulary.py checks them against train.CONFIGS and benchmark.BENCHMARKS)
TRAIN_CONFIGS = ('smoke', 'quick', 'default', 'paper')
BACKBONE_CONFIGS = ('quick', 'paper')


def _common(p: argparse.ArgumentParser, data: bool = True, writes: bool = True) -> None:
    if data:
        p.add_argument(
            '--data',
            type=dataset_root,
            required=True,
            metavar='ROOT',
            help='LUDO dataset root (read only)',
        )
    p.add_argument(
        '--split',
        type=int,
        choices=tuple(SPLIT_IDS),
        default=1,
        help=SPLIT_HELP + ' (default: %(default)s)',
    )
    p.add_argument(
        '--artifacts',
        type=output_dir if writes else Path,
        required=True,
        metavar='ART',
        help='folder of derived files (layout: ludo_sim.artifacts), as in `ludo policy eval`',
    )
    p.add_argument(
        '--threads',
        type=threads_int,
        default=2,
        metavar='N',
        help=f'torch threads, 1..{MAX_THREADS} (default: %(default)s)',
    )
    if data:
        p.add_argument(
            '--strict',
            action='store_true',
            help='fail (exit 1) when the data has bad or missing views instead of skipping them',
        )
    p.add_argument('--no-progress', action='store_true', help='no progress bars')


def _inference_args(p: argparse.ArgumentParser) -> None:
    from ludo_perception.inference_options import ENGINE_HELP, ENGINES, PRECISION_HELP, PRECISIONS

    p.add_argument(
        '--precision',
        choices=PRECISIONS,
        default='auto',
        help=f'inference precision: {PRECISION_HELP} (default: %(default)s)',
    )
    p.add_argument(
        '--engine',
        choices=ENGINES,
        default='auto',
        help=f'inference engine: {ENGINE_HELP} (default: %(default)s)',
    )


def _inference(args: argparse.Namespace):
    """The --precision / --engine setting, checked on this machine before any work."""
    from ludo_perception.inference import Inference

    return Inference(args.precision, args.engine).check()


def _prepare_out(directory: Path, flag: str = '--artifacts') -> Path:
    """Create an output folder before the work starts (so it never fails at the end)."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f'{flag}: cannot create {directory} ({exc.strerror or exc})') from None
    if not os.access(directory, os.W_OK | os.X_OK):
        raise ValueError(f'{flag}: {directory} is not writable')
    return directory


def _open(args: argparse.Namespace):
    from ludo_perception import sources

    return sources.open_dataset(
        args.data, progress=not args.no_progress, strict=getattr(args, 'strict', False)
    )


# ---------------------------------------------------------------------------------- perception
def register_perception(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        'perception',
        help='train/evaluate the target classifier, purification preview, passive recognition '
        'of several backbones',
    )
    sub = p.add_subparsers(dest='perception_command', metavar='SUBCOMMAND', required=True)
    for add in (_add_train, _add_eval, _add_backbones, _add_purify_preview):
        add(sub)


def _add_train(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser(
        'train',
        help='train the ResNet18 classifier on unoccluded slices of the training envs',
        description='Train the shared target classifier from scratch on bbox-cropped, '
        'unoccluded slices of the split\'s training environments plus the open '
        'area. Writes ARTIFACTS/perception/split<k>/classifier.pt.',
    )
    _common(t)
    add_config(  # ludo_perception.train.CONFIGS (not imported here: it imports torch)
        t,
        TRAIN_CONFIGS,
        'default',
        old={'tiny': 'smoke', 'long': 'default'},
        notes='quick = 3000 crops, ~3 min (the demo\'s), default = 9000 clear + 4500 '
        'partially occluded crops, ~16 CPU-min',
    )
    t.add_argument(
        '--arch',
        default=None,
        help='architecture (default: resnet18; a wrong name lists the known ones)',
    )
    t.add_argument(
        '--epochs', type=int_at_least(1, MAX_EPOCHS), default=None, help=f'1..{MAX_EPOCHS}'
    )
    t.add_argument(
        '--max-samples', type=non_negative_int, default=None, help='cap on training crops, 0 = all'
    )
    t.add_argument(
        '--input-size',
        type=int_at_least(16, MAX_INPUT_SIZE),
        default=None,
        help=f'crop side in px, 16..{MAX_INPUT_SIZE}',
    )
    t.add_argument(
        '--batch-size', type=int_at_least(1, MAX_BATCH), default=None, help=f'1..{MAX_BATCH}'
    )
    t.add_argument(
        '--lr',
        type=positive_float,
        default=None,
        help='peak learning rate (> 0)',
    )
    t.add_argument(
        '--patience',
        type=int_at_least(1, MAX_EPOCHS),
        default=None,
        help='early-stopping patience in epochs',
    )
    t.add_argument(
        '--time-limit',
        type=non_negative_float,
        default=None,
        help='stop after this many seconds of training (0 = no limit)',
    )
    t.add_argument(
        '--weights',
        default=None,
        help='torchvision state dict to start from (fc mismatch skipped)',
    )
    t.add_argument(
        '--no-open-area', action='store_true', help='do not add the open area (region k)'
    )
    t.add_argument(
        '--partial-share',
        type=non_negative_float,
        default=None,
        help='also train on partially occluded views of the training targets: this many per '
        'clear training crop, 0..4 (default: the config\'s; 0 = clear views only, the paper)',
    )
    t.add_argument(
        '--input-purifier',
        choices=('auto', 'mask', 'grabcut', 'none'),
        default=None,
        help='purify slices before cropping, in training and inference: auto (default: mask '
        'when the data has masks, else none), mask, grabcut, none (the paper)',
    )
    t.add_argument('--seed', type=int, default=None)
    t.set_defaults(func=guard('perception train')(_run_train))


def _add_eval(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser(
        'eval',
        help='accuracy by occlusion level and class on train/test envs (JSON + PNG)',
        description='Evaluate the trained classifier on every view (or a seeded per-level '
        'subset) of the training and test environments.',
    )
    _common(e)
    e.add_argument(
        '--max-per-level',
        type=non_negative_int,
        default=3000,
        help='views per (part, occlusion level), 0 = all (default: %(default)s)',
    )
    e.add_argument('--seed', type=int, default=0)
    _inference_args(e)
    e.set_defaults(func=guard('perception eval')(_run_eval))


def _add_backbones(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser(
        'backbones',
        help='passive recognition of several architectures trained alike (JSON + PNG)',
        description='Train each architecture with one shared recipe and report recognition '
        'accuracy on easy (training envs, unseen views) and hard (test envs) '
        'slices, by occlusion level (paper Fig. 14b/15b).',
    )
    _common(b)
    add_config(  # ludo_perception.benchmark.BENCHMARKS
        b,
        BACKBONE_CONFIGS,
        'quick',
        old={'cpu': 'quick'},
        notes='quick = five models scaled for 2 cores, ~10-20 min, paper = the paper\'s six',
    )
    b.add_argument(
        '--models',
        default=None,
        help='comma-separated architectures (default: the config\'s list, e.g. '
        'resnet18,resnet50,vgg16_cpu,convnext_tiny,vit_t4_cpu)',
    )
    b.add_argument(
        '--epochs', type=int_at_least(1, MAX_EPOCHS), default=None, help=f'1..{MAX_EPOCHS}'
    )
    b.add_argument('--max-samples', type=non_negative_int, default=None)
    b.add_argument('--max-per-level', type=non_negative_int, default=None)
    b.add_argument('--seed', type=int, default=0)
    b.set_defaults(func=guard('perception backbones')(_run_backbones))


def _add_purify_preview(sub: argparse._SubParsersAction) -> None:
    q = sub.add_parser(
        'purify-preview',
        help='PNG of raw vs scene-purified slices',
        description='Draw a few slices next to their scene-purified version.',
    )
    q.add_argument(
        '--data', type=dataset_root, required=True, metavar='ROOT', help='LUDO dataset root'
    )
    q.add_argument(
        '--purifier',
        default='auto',
        help='mask, grabcut, none, module:Class or auto '
        '(mask when masks exist) (default: %(default)s)',
    )
    q.add_argument('--env', default=None, help='only this environment r-s-t (default: any)')
    q.add_argument(
        '--count',
        type=int_at_least(1, MAX_PREVIEW_ROWS),
        default=8,
        help=f'rows, 1..{MAX_PREVIEW_ROWS} (default: %(default)s)',
    )
    q.add_argument('--seed', type=int, default=0)
    q.add_argument(
        '--strict', action='store_true', help='fail (exit 1) when the data has bad views'
    )
    q.add_argument('--no-progress', action='store_true', help='no progress bars')
    q.add_argument(
        '--out',
        type=image_file,
        required=True,
        metavar='FILE.png',
        help='image to write (.png/.jpg)',
    )
    q.set_defaults(func=guard('perception purify-preview')(_run_preview))


def _run_train(args: argparse.Namespace) -> int:
    from ludo_perception import sources
    from ludo_perception.models import ARCHITECTURES
    from ludo_perception.train import format_config, named_config, save_run, train_classifier

    if args.arch is not None and args.arch not in ARCHITECTURES:
        raise ValueError(f'--arch {args.arch!r} is unknown; known: {", ".join(ARCHITECTURES)}')
    if args.weights and not Path(args.weights).is_file():
        raise ValueError(f'--weights {args.weights}: no such file')
    out_dir = _prepare_out(sources.perception_dir(args.artifacts, args.split))
    config = named_config(
        args.config,
        arch=args.arch,
        epochs=args.epochs,
        max_samples=args.max_samples,
        input_size=args.input_size,
        batch_size=args.batch_size,
        lr=args.lr,
        time_limit_s=args.time_limit,
        weights=args.weights,
        seed=args.seed,
        patience=args.patience,
        input_purifier=args.input_purifier,
        threads=args.threads,
        include_open_area=False if args.no_open_area else None,
        partial_share=args.partial_share,
    )
    print(format_config(config))
    ds = _open(args)
    samples = sources.training_samples(ds, args.split, config.include_open_area)
    print(
        f'{len(samples)} unoccluded training views (split {args.split}'
        f'{" + open area" if config.include_open_area else ""})'
    )
    partial = sources.calibration_samples(ds, args.split, config.include_open_area)
    clf = train_classifier(
        samples, config, progress=not args.no_progress, calibration_pool=partial
    )
    out = save_run(clf, out_dir, {'data': str(Path(args.data).resolve()), 'split': args.split})
    print(
        f'best validation accuracy {clf.metrics["best_val_acc"]:.3f} (epoch '
        f'{clf.metrics["best_epoch"]}); wrote {out}'
    )
    return 0


def _run_eval(args: argparse.Namespace) -> int:
    import torch

    from ludo_perception import sources
    from ludo_perception.evaluate import (
        by_level,
        evaluate,
        plot_confusions,
        summary_lines,
        write_json,
    )
    from ludo_perception.models import Classifier

    torch.set_num_threads(args.threads)
    inference = _inference(args)
    clf = Classifier.load(sources.require_classifier(args.artifacts, args.split, args.data))
    clf.inference = inference
    _prepare_out(sources.perception_dir(args.artifacts, args.split))
    ds = _open(args)
    envs = sources.split_envs(ds, args.split)
    report = {
        'classifier': str(sources.classifier_path(args.artifacts, args.split)),
        'split': args.split,
        'data': str(Path(args.data).resolve()),
        'max_per_level': args.max_per_level,
        'inference': clf.inference.describe(clf.model),
        'parts': {},
    }
    panels = {}
    for part in sources.PARTS:
        levels = by_level(sources.samples_of(ds, envs[part]), args.max_per_level, args.seed)
        res = evaluate(clf, levels, not args.no_progress, part)
        report['parts'][part] = {k: r.to_dict() for k, r in res.items()}
        panels[f'{part}: clear views'] = res['none']
        panels[f'{part}: partial'] = res['partial']
        for line in summary_lines(part, res):
            print(line)
    from ludo_sim.artifacts import confusion_path, perception_eval_path

    write_json(report, perception_eval_path(args.artifacts, args.split))
    plot_confusions(
        panels, confusion_path(args.artifacts, args.split), f'{clf.arch} split {args.split}'
    )
    print(
        f'wrote {perception_eval_path(args.artifacts, args.split)} and '
        f'{confusion_path(args.artifacts, args.split)}'
    )
    return 0


def _run_backbones(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from ludo_perception import sources
    from ludo_perception.benchmark import get_benchmark, run_benchmark

    models = [m.strip() for m in args.models.split(',') if m.strip()] if args.models else None
    cfg = get_benchmark(
        args.config,
        models,
        epochs=args.epochs,
        max_samples=args.max_samples,
        max_per_level=args.max_per_level,
        threads=args.threads,
    )
    cfg = replace(cfg, seed=args.seed)
    print(
        f'benchmark {args.config}: models {", ".join(cfg.models)}; epochs {cfg.train.epochs}, '
        f'input {cfg.train.input_size} px, <= {cfg.train.max_samples or "all"} training crops, '
        f'<= {cfg.max_per_level or "all"} eval views per level'
    )
    from ludo_sim.artifacts import benchmark_dir

    out_dir = _prepare_out(benchmark_dir(args.artifacts, args.split))
    ds = _open(args)
    envs = sources.split_envs(ds, args.split)
    train = sources.training_samples(ds, args.split, cfg.train.include_open_area)
    easy = sources.samples_of(ds, envs['train'])
    hard = sources.samples_of(ds, envs['test'])
    results = run_benchmark(cfg, train, easy, hard, out_dir, progress=not args.no_progress)
    results['split'] = args.split
    print(f'wrote {out_dir / "benchmark.json"} and {out_dir / "benchmark.png"}')
    return 0


def _choose_purifier(spec: str, dataset):
    from ludo_perception.purify import get_purifier

    if spec != 'auto':
        return get_purifier(spec)
    first = next(dataset.iter_views(), None)
    return get_purifier('mask' if first is not None and first.mask_path else 'grabcut')


def _run_preview(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from ludo_perception.purify import preview_image
    from ludo_sim.images import crop_region, read_mask, read_rgb

    purifier = _choose_purifier(args.purifier, None) if args.purifier != 'auto' else None
    _prepare_out(args.out.parent, '--out')
    ds = _open(args)
    purifier = purifier or _choose_purifier(args.purifier, ds)
    envs = [args.env] if args.env else None
    views = [v for v in ds.iter_views(envs) if v.occlusion != 'full']
    if not views:
        raise ValueError(
            f'no localisable views in {args.data}' + (f' env {args.env}' if args.env else '')
        )
    rng = np.random.default_rng(args.seed)
    picked = [
        views[i]
        for i in sorted(rng.choice(len(views), min(args.count, len(views)), replace=False))
    ]
    pairs, titles = [], []
    for ann in picked:
        image = read_rgb(ds.slice_image_path(ann))
        mask = read_mask(ds.mask_path(ann)) if purifier.needs_mask and ann.mask_path else None
        box = crop_region(ann.bbox, ann.occlusion, ann.image_width, ann.image_height)
        pairs.append((image, purifier.purify(image, box, mask)))
        titles.append(f'{ann.env}/{ann.target_id} {ann.class_key} {ann.occlusion}')
    sheet = preview_image(pairs, titles)
    if not cv2.imwrite(str(args.out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise ValueError(f'--out {args.out}: cannot write the image')
    print(f'wrote {args.out} ({len(pairs)} slices, purifier {purifier.describe()["name"]})')
    return 0


# --------------------------------------------------------------------------------------- cache
def register_cache(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        'cache', help='per-view caches (classifier predictions + backbone features)'
    )
    sub = p.add_subparsers(dest='cache_command', metavar='SUBCOMMAND', required=True)
    b = sub.add_parser(
        'build',
        help='run classifier + frozen backbone over every view, write ViewTables',
        description='For every single-target environment and viewpoint of the split: the '
        'classifier\'s prediction on the bbox crop and frozen-backbone features of '
        'the raw and the scene-purified slice. Writes '
        'ARTIFACTS/cache/split<k>/{train,test}/; resumable; reuses an up-to-date '
        'cache whose files match its manifest; a different classifier/backbone/'
        'purifier/data, or a damaged file, rebuilds it; one build per ARTIFACTS '
        'at a time.',
    )
    _common(b)
    b.add_argument('--parts', default='train,test', help='which parts (default: %(default)s)')
    b.add_argument(
        '--purifier',
        default='auto',
        help='mask, grabcut, none, module:Class, or auto (mask when '
        'the data has masks) (default: %(default)s)',
    )
    b.add_argument(
        '--backbone',
        choices=('trunk', 'resnet50'),
        default='trunk',
        help='trunk: the trained classifier\'s ResNet18 trunk (512-d); resnet50: a torchvision '
        'ResNet50 state dict given by --backbone-weights (2048-d, the paper setting)',
    )
    b.add_argument('--backbone-weights', type=Path, default=None, help='ResNet50 state-dict file')
    b.add_argument(
        '--feature-size',
        type=int_at_least(16, MAX_INPUT_SIZE),
        default=48,
        help='slices are resized to this side for the backbone, '
        f'16..{MAX_INPUT_SIZE} (default: %(default)s)',
    )
    b.add_argument(
        '--chunk-envs',
        type=int_at_least(1, 100_000),
        default=4,
        help='environments per resumable chunk (default: %(default)s)',
    )
    b.add_argument(
        '--batch-size',
        type=int_at_least(1, MAX_BATCH),
        default=128,
        help=f'1..{MAX_BATCH} (default: %(default)s)',
    )
    b.add_argument(
        '--thumbnails',
        type=int_at_least(8, 128),
        default=None,
        metavar='SIZE',
        help='also store every view\'s slice as a SIZE x SIZE thumbnail (the pixel targets of the '
        'predictive-coding world model; 32 is the usual size)',
    )
    b.add_argument(
        '--no-rebuild', action='store_true', help='error instead of rebuilding a stale cache'
    )
    b.add_argument(
        '--force',
        action='store_true',
        help='rebuild even an up-to-date cache (a damaged one is always rebuilt)',
    )
    _inference_args(b)
    b.set_defaults(func=guard('cache build')(_run_cache_build))

    i = sub.add_parser('info', help='shapes, provenance and memory of a built cache')
    _common(i, data=False, writes=False)
    i.set_defaults(func=guard('cache info')(_run_cache_info))


def _cache_build_parts(args: argparse.Namespace) -> list[str]:
    """The --parts to build, once --parts, --purifier and the --backbone files are checked
    (ValueError: one line, before any work)."""
    from ludo_perception import sources

    parts = [p.strip() for p in args.parts.split(',') if p.strip()]
    bad = [p for p in parts if p not in sources.PARTS]
    if bad or not parts:
        raise ValueError(f'--parts {args.parts!r}: use train, test or train,test')
    if args.purifier != 'auto':
        _choose_purifier(args.purifier, None)  # a bad --purifier fails before any work
    if args.backbone == 'resnet50':
        if args.backbone_weights is None:
            raise ValueError(
                '--backbone resnet50 needs --backbone-weights '
                'PATH (a torchvision ResNet50 state dict)'
            )
        if not args.backbone_weights.is_file():
            raise ValueError(f'--backbone-weights {args.backbone_weights}: no such file')
    return parts


def _run_cache_build(args: argparse.Namespace) -> int:
    import torch

    from ludo_perception import sources
    from ludo_perception.cache import BuildLock, build_tables, cache_dir, memory_per_env
    from ludo_perception.models import Classifier, FeatureBackbone
    from ludo_sim.artifacts import build_lock_path
    from ludo_sim.files import file_sha256

    torch.set_num_threads(args.threads)
    parts = _cache_build_parts(args)
    inference = _inference(args)
    clf_path = sources.require_classifier(args.artifacts, args.split, args.data)
    with BuildLock(build_lock_path(args.artifacts), args.artifacts):
        clf = Classifier.load(clf_path)
        clf.inference = inference
        if args.backbone == 'resnet50':
            backbone = FeatureBackbone.resnet50(
                args.backbone_weights, args.feature_size, inference
            )
        else:  # identified by content: a copied artifacts folder keeps its cache
            backbone = FeatureBackbone.from_classifier(
                clf, args.feature_size, {'sha256': file_sha256(clf_path)}
            )
        ds = _open(args)
        purifier = _choose_purifier(args.purifier, ds)
        envs = sources.split_envs(ds, args.split)
        run = inference.describe(clf.model)
        print(
            f'classifier {clf_path} ({clf.arch}); backbone {backbone.name} ({backbone.dim}-d at '
            f'{backbone.input_size} px); purifier {purifier.describe()["name"]}; inference '
            f'{run["engine"]} {run["precision"]}'
        )
        for part in parts:
            targets = sources.cache_targets(ds, envs[part])
            out = _prepare_out(cache_dir(args.artifacts, args.split, part))
            tables = build_tables(
                out,
                ds.root,
                ds.grid,
                targets,
                clf,
                clf_path,
                backbone,
                purifier,
                chunk_envs=args.chunk_envs,
                batch_size=args.batch_size,
                no_rebuild=args.no_rebuild,
                progress=not args.no_progress,
                extra_meta={'split': args.split, 'part': part},
                force=args.force,
            )
            if args.thumbnails:
                from ludo_perception.thumbnails import thumbnails_up_to_date, write_thumbnails

                if args.force or not thumbnails_up_to_date(out, args.thumbnails):
                    write_thumbnails(
                        out,
                        ds.root,
                        targets,
                        tables.num_views,
                        args.thumbnails,
                        progress=not args.no_progress,
                    )
            mem = memory_per_env(tables)
            print(
                f'{part}: {tables.num_envs} envs x {tables.num_views} views, recognised at '
                f'{float(tables.correct[tables.localisable].mean()):.3f} of localisable views; '
                f'{mem["total"] / 1024:.0f} KiB per env -> {out}'
            )
    return 0


def _run_cache_info(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from ludo_perception.cache import memory_per_env
    from ludo_perception.sources import PARTS
    from ludo_sim.aod.tables import load_tables

    for part in PARTS:
        tables = load_tables(args.artifacts, args.split, part)
        mem = memory_per_env(tables)
        loc = np.asarray(tables.localisable)
        print(
            json.dumps(
                {
                    'part': part,
                    'num_envs': tables.num_envs,
                    'num_views': tables.num_views,
                    'feature_dim': tables.feature_dim,
                    'valid_views': int(np.asarray(tables.valid).sum()),
                    'localisable_views': int(loc.sum()),
                    'recognised_localisable': float(tables.correct[loc].mean())
                    if loc.any()
                    else None,
                    'kib_per_env': round(mem['total'] / 1024, 1),
                    'backbone': tables.meta.get('fingerprint', {}).get('backbone'),
                    'purifier': tables.meta.get('fingerprint', {}).get('purifier'),
                    'inference': tables.meta.get('fingerprint', {}).get('inference'),
                },
                indent=1,
            )
        )
    return 0
