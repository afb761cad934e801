"""``ludo perception ...`` (train / eval / benchmark / purify-preview) and ``ludo cache ...``.

Heavy modules (torch, the dataset reader) are imported only when a command runs, so
``ludo --help`` stays fast. Every command reads the dataset from ``--data`` and writes under
``--artifacts`` (see ``ludo_perception.sources``); a missing earlier step is reported with
the command that makes it, exit code 2.
"""
from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

from ludo_sim.cli_types import non_negative_int, positive_int


def _common(p: argparse.ArgumentParser, data: bool = True) -> None:
    if data:
        p.add_argument('--data', type=Path, required=True, help='LUDO dataset root (read only)')
    p.add_argument('--split', type=int, choices=(1, 2), default=1,
                   help='1: by trial (1-3 train, 4-5 test); 2: by region (default: %(default)s)')
    p.add_argument('--artifacts', type=Path, default=Path('artifacts'),
                   help='where derived files go (default: %(default)s)')
    p.add_argument('--threads', type=int, default=2, help='torch threads (default: %(default)s)')
    p.add_argument('--no-progress', action='store_true', help='no progress bars')


def _guard(name: str):
    """Turn expected failures into one clear line on stderr and exit code 2."""
    def wrap(func):
        @functools.wraps(func)
        def run(args: argparse.Namespace) -> int:
            from ludo_sim.dataset import DatasetError
            try:
                return func(args)
            except (ValueError, FileNotFoundError, KeyError, DatasetError) as exc:
                msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
                print(f'ludo {name}: {msg}', file=sys.stderr)
                return 2
        return run
    return wrap


# ---------------------------------------------------------------------------------- perception
def register_perception(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser('perception', help='train/evaluate the target classifier, purification preview, '
                                                 'passive-recognition benchmark')
    sub = p.add_subparsers(dest='perception_command', metavar='SUBCOMMAND', required=True)

    t = sub.add_parser('train', help='train the ResNet18 classifier on unoccluded slices of the training envs',
                       description='Train the shared target classifier from scratch on bbox-cropped, '
                                   'unoccluded slices of the split\'s training environments plus the open '
                                   'area. Writes ARTIFACTS/perception/split<k>/classifier.pt.')
    _common(t)
    t.add_argument('--config', default='default', help='named config: default, tiny, paper (default: %(default)s)')
    t.add_argument('--arch', default=None, help='architecture (default: resnet18)')
    t.add_argument('--epochs', type=positive_int, default=None)
    t.add_argument('--max-samples', type=non_negative_int, default=None, help='cap on training crops, 0 = all')
    t.add_argument('--input-size', type=positive_int, default=None, help='crop side in px')
    t.add_argument('--batch-size', type=positive_int, default=None)
    t.add_argument('--lr', type=float, default=None)
    t.add_argument('--patience', type=positive_int, default=None, help='early-stopping patience in epochs')
    t.add_argument('--time-limit', type=float, default=None, help='stop after this many seconds of training')
    t.add_argument('--weights', default=None, help='torchvision state dict to start from (fc mismatch skipped)')
    t.add_argument('--no-open-area', action='store_true', help='do not add the open area (region k)')
    t.add_argument('--input-purifier', default=None,
                   help='purify slices before cropping, in training and inference: auto (default: mask '
                        'when the data has masks, else none), mask, grabcut, none (the paper)')
    t.add_argument('--seed', type=int, default=None)
    t.set_defaults(func=_guard('perception train')(_run_train))

    e = sub.add_parser('eval', help='accuracy by occlusion level and class on train/test envs (JSON + PNG)',
                       description='Evaluate the trained classifier on every view (or a seeded per-level '
                                   'subset) of the training and test environments.')
    _common(e)
    e.add_argument('--max-per-level', type=non_negative_int, default=3000,
                   help='views per (part, occlusion level), 0 = all (default: %(default)s)')
    e.add_argument('--seed', type=int, default=0)
    e.set_defaults(func=_guard('perception eval')(_run_eval))

    b = sub.add_parser('benchmark', help='passive-recognition benchmark over several architectures (JSON + PNG)',
                       description='Train each architecture with one shared recipe and report recognition '
                                   'accuracy on easy (training envs, unseen views) and hard (test envs) '
                                   'slices, by occlusion level (paper Fig. 14b/15b).')
    _common(b)
    b.add_argument('--config', default='cpu', help='cpu (scaled for 2 cores) or paper (default: %(default)s)')
    b.add_argument('--models', default=None,
                   help='comma-separated architectures (default: the config\'s list, e.g. '
                        'resnet18,resnet50,vgg16_cpu,convnext_tiny,vit_t4_cpu)')
    b.add_argument('--epochs', type=positive_int, default=None)
    b.add_argument('--max-samples', type=non_negative_int, default=None)
    b.add_argument('--max-per-level', type=non_negative_int, default=None)
    b.add_argument('--seed', type=int, default=0)
    b.set_defaults(func=_guard('perception benchmark')(_run_benchmark))

    q = sub.add_parser('purify-preview', help='PNG of raw vs scene-purified slices',
                       description='Draw a few slices next to their scene-purified version.')
    q.add_argument('--data', type=Path, required=True, help='LUDO dataset root')
    q.add_argument('--purifier', default='auto', help='mask, grabcut, none, module:Class or auto '
                                                      '(mask when masks exist) (default: %(default)s)')
    q.add_argument('--env', default=None, help='only this environment r-s-t (default: any)')
    q.add_argument('--count', type=positive_int, default=8, help='rows (default: %(default)s)')
    q.add_argument('--seed', type=int, default=0)
    q.add_argument('--out', type=Path, required=True, help='PNG to write')
    q.set_defaults(func=_guard('perception purify-preview')(_run_preview))


def _run_train(args: argparse.Namespace) -> int:
    from ludo_perception import sources
    from ludo_perception.train import format_config, named_config, save_run, train_classifier

    config = named_config(args.config, arch=args.arch, epochs=args.epochs, max_samples=args.max_samples,
                          input_size=args.input_size, batch_size=args.batch_size, lr=args.lr,
                          time_limit_s=args.time_limit, weights=args.weights, seed=args.seed,
                          patience=args.patience, input_purifier=args.input_purifier,
                          threads=args.threads, include_open_area=False if args.no_open_area else None)
    print(format_config(config))
    ds = sources.open_dataset(args.data, progress=not args.no_progress)
    samples = sources.training_samples(ds, args.split, config.include_open_area)
    print(f'{len(samples)} unoccluded training views (split {args.split}'
          f'{" + open area" if config.include_open_area else ""})')
    clf = train_classifier(samples, config, progress=not args.no_progress)
    out = save_run(clf, sources.perception_dir(args.artifacts, args.split),
                   {'data': str(Path(args.data).resolve()), 'split': args.split})
    print(f'best validation accuracy {clf.metrics["best_val_acc"]:.3f} (epoch {clf.metrics["best_epoch"]}); '
          f'wrote {out}')
    return 0


def _run_eval(args: argparse.Namespace) -> int:
    import torch

    from ludo_perception import sources
    from ludo_perception.evaluate import by_level, evaluate, plot_confusions, summary_lines, write_json
    from ludo_perception.models import Classifier

    torch.set_num_threads(args.threads)
    clf = Classifier.load(sources.require_classifier(args.artifacts, args.split, args.data))
    ds = sources.open_dataset(args.data, progress=not args.no_progress)
    envs = sources.split_envs(ds, args.split)
    report = {'classifier': str(sources.classifier_path(args.artifacts, args.split)), 'split': args.split,
              'data': str(Path(args.data).resolve()), 'max_per_level': args.max_per_level, 'parts': {}}
    panels = {}
    for part in sources.PARTS:
        levels = by_level(sources.samples_of(ds, envs[part]), args.max_per_level, args.seed)
        res = evaluate(clf, levels, not args.no_progress, part)
        report['parts'][part] = {k: r.to_dict() for k, r in res.items()}
        panels[f'{part}: clear views'] = res['none']
        panels[f'{part}: partial'] = res['partial']
        for line in summary_lines(part, res):
            print(line)
    out_dir = sources.perception_dir(args.artifacts, args.split)
    write_json(report, out_dir / 'eval.json')
    plot_confusions(panels, out_dir / 'confusion.png', f'{clf.arch} split {args.split}')
    print(f'wrote {out_dir / "eval.json"} and {out_dir / "confusion.png"}')
    return 0


def _run_benchmark(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from ludo_perception import sources
    from ludo_perception.benchmark import get_benchmark, run_benchmark

    models = [m.strip() for m in args.models.split(',') if m.strip()] if args.models else None
    cfg = get_benchmark(args.config, models, epochs=args.epochs, max_samples=args.max_samples,
                        max_per_level=args.max_per_level, threads=args.threads)
    cfg = replace(cfg, seed=args.seed)
    print(f'benchmark {args.config}: models {", ".join(cfg.models)}; epochs {cfg.train.epochs}, '
          f'input {cfg.train.input_size} px, <= {cfg.train.max_samples or "all"} training crops, '
          f'<= {cfg.max_per_level or "all"} eval views per level')
    ds = sources.open_dataset(args.data, progress=not args.no_progress)
    envs = sources.split_envs(ds, args.split)
    train = sources.training_samples(ds, args.split, cfg.train.include_open_area)
    easy = sources.samples_of(ds, envs['train'])
    hard = sources.samples_of(ds, envs['test'])
    out_dir = sources.perception_dir(args.artifacts, args.split) / 'benchmark'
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

    from ludo_perception import sources
    from ludo_perception.data import crop_region, read_mask, read_rgb
    from ludo_perception.purify import preview_image

    ds = sources.open_dataset(args.data)
    purifier = _choose_purifier(args.purifier, ds)
    envs = [args.env] if args.env else None
    views = [v for v in ds.iter_views(envs) if v.occlusion != 'full']
    if not views:
        raise ValueError(f'no localisable views in {args.data}' + (f' env {args.env}' if args.env else ''))
    rng = np.random.default_rng(args.seed)
    picked = [views[i] for i in sorted(rng.choice(len(views), min(args.count, len(views)), replace=False))]
    pairs, titles = [], []
    for ann in picked:
        image = read_rgb(ds.slice_image_path(ann))
        mask = read_mask(ds.mask_path(ann)) if purifier.needs_mask and ann.mask_path else None
        box = crop_region(ann.bbox, ann.occlusion, ann.image_width, ann.image_height)
        pairs.append((image, purifier.purify(image, box, mask)))
        titles.append(f'{ann.env}/{ann.target_id} {ann.class_key} {ann.occlusion}')
    sheet = preview_image(pairs, titles)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(args.out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise ValueError(f'cannot write {args.out}')
    print(f'wrote {args.out} ({len(pairs)} slices, purifier {purifier.describe()["name"]})')
    return 0


# --------------------------------------------------------------------------------------- cache
def register_cache(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser('cache', help='per-view caches (classifier predictions + backbone features)')
    sub = p.add_subparsers(dest='cache_command', metavar='SUBCOMMAND', required=True)
    b = sub.add_parser('build', help='run classifier + frozen backbone over every view, write ViewTables',
                       description='For every single-target environment and viewpoint of the split: the '
                                   'classifier\'s prediction on the bbox crop and frozen-backbone features of '
                                   'the raw and the scene-purified slice. Writes '
                                   'ARTIFACTS/cache/split<k>/{train,test}/; resumable; reuses an up-to-date '
                                   'cache; a different classifier/backbone/purifier rebuilds it.')
    _common(b)
    b.add_argument('--parts', default='train,test', help='which parts (default: %(default)s)')
    b.add_argument('--purifier', default='auto', help='mask, grabcut, none, module:Class, or auto (mask when '
                                                      'the data has masks) (default: %(default)s)')
    b.add_argument('--backbone', choices=('trunk', 'resnet50'), default='trunk',
                   help='trunk: the trained classifier\'s ResNet18 trunk (512-d); resnet50: a torchvision '
                        'ResNet50 state dict given by --backbone-weights (2048-d, the paper setting)')
    b.add_argument('--backbone-weights', type=Path, default=None, help='ResNet50 state-dict file')
    b.add_argument('--feature-size', type=positive_int, default=48,
                   help='slices are resized to this side for the backbone (default: %(default)s)')
    b.add_argument('--chunk-envs', type=positive_int, default=4, help='environments per resumable chunk')
    b.add_argument('--batch-size', type=positive_int, default=128)
    b.add_argument('--no-rebuild', action='store_true', help='error instead of rebuilding a stale cache')
    b.set_defaults(func=_guard('cache build')(_run_cache_build))

    i = sub.add_parser('info', help='shapes, provenance and memory of a built cache')
    _common(i, data=False)
    i.set_defaults(func=_guard('cache info')(_run_cache_info))


def _run_cache_build(args: argparse.Namespace) -> int:
    import torch

    from ludo_perception import sources
    from ludo_perception.cache import build_tables, cache_dir, memory_per_env
    from ludo_perception.models import Classifier, FeatureBackbone, file_sha256

    torch.set_num_threads(args.threads)
    parts = [p.strip() for p in args.parts.split(',') if p.strip()]
    bad = [p for p in parts if p not in sources.PARTS]
    if bad or not parts:
        raise ValueError(f'--parts {args.parts!r}: use train, test or train,test')
    clf_path = sources.require_classifier(args.artifacts, args.split, args.data)
    clf = Classifier.load(clf_path)
    if args.backbone == 'resnet50':
        if args.backbone_weights is None:
            raise ValueError('--backbone resnet50 needs --backbone-weights PATH (a torchvision ResNet50 state dict)')
        backbone = FeatureBackbone.resnet50(args.backbone_weights, args.feature_size)
    else:
        backbone = FeatureBackbone.from_classifier(clf, args.feature_size,
                                                   {'sha256': file_sha256(clf_path), 'path': str(clf_path)})
    ds = sources.open_dataset(args.data, progress=not args.no_progress)
    purifier = _choose_purifier(args.purifier, ds)
    envs = sources.split_envs(ds, args.split)
    print(f'classifier {clf_path} ({clf.arch}); backbone {backbone.name} ({backbone.dim}-d at '
          f'{backbone.input_size} px); purifier {purifier.describe()["name"]}')
    for part in parts:
        targets = sources.cache_targets(ds, envs[part])
        out = cache_dir(args.artifacts, args.split, part)
        tables = build_tables(out, ds.root, ds.grid, targets, clf, clf_path, backbone, purifier,
                              chunk_envs=max(1, args.chunk_envs), batch_size=max(1, args.batch_size),
                              no_rebuild=args.no_rebuild, progress=not args.no_progress,
                              extra_meta={'split': args.split, 'part': part})
        mem = memory_per_env(tables)
        print(f'{part}: {tables.num_envs} envs x {tables.num_views} views, recognised at '
              f'{float(tables.correct[tables.localisable].mean()):.3f} of localisable views; '
              f'{mem["total"] / 1024:.0f} KiB per env -> {out}')
    return 0


def _run_cache_info(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from ludo_perception.cache import load_tables, memory_per_env
    from ludo_perception.sources import PARTS

    for part in PARTS:
        tables = load_tables(args.artifacts, args.split, part)
        mem = memory_per_env(tables)
        loc = np.asarray(tables.localisable)
        print(json.dumps({
            'part': part, 'num_envs': tables.num_envs, 'num_views': tables.num_views,
            'feature_dim': tables.feature_dim, 'valid_views': int(np.asarray(tables.valid).sum()),
            'localisable_views': int(loc.sum()),
            'recognised_localisable': float(tables.correct[loc].mean()) if loc.any() else None,
            'kib_per_env': round(mem['total'] / 1024, 1),
            'backbone': tables.meta.get('fingerprint', {}).get('backbone'),
            'purifier': tables.meta.get('fingerprint', {}).get('purifier'),
        }, indent=1))
    return 0
