"""``ludo dataset check|info|stats|splits``: validate, count, summarise and split a LUDO tree.

Bad data gives a message naming the file and what is wrong and a non-zero exit code, never a
traceback: 2 when the command cannot run (usage, missing input, unwritable output), 1 when it
ran and found problems, 0 when clean. Heavy modules are imported only when a command runs.

The dataset is ``--data ROOT`` as in every other ``ludo`` command; the positional ROOT of
earlier versions is still accepted (hidden), as are ``--max-step``/``--max-steps`` (now
``--max-range``/``--t-max``) and ``--scheme trial|region`` (now ``--split 1|2``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ludo_msgs_py.cli_types import EXIT_FAILURE as EXIT_PROBLEMS  # the data has problems
from ludo_msgs_py.cli_types import (
    EXIT_USAGE,
    MAX_RANGE,
    MAX_T_MAX,
    add_json_or_stdout,
    dataset_root,
    int_at_least,
    json_file,
    max_range_int,
    output_dir,
    positive_int,
    report_error,
    t_max_int,
)
from ludo_sim.splits import SPLIT_HELP
from ludo_sim.splits import SPLIT_IDS as SPLIT_SCHEMES

# Trajectory-table bounds are the shared ones (cli_types.MAX_T_MAX, MAX_RANGE): moves longer than
# the grid's longest axis add nothing, T_max beyond 64 is astronomically many trajectories, and
# the exact counts cost O(T_max x A x cells) big-integer additions (T_max = 100000 ran for hours).
MAX_SAMPLES_PER_ENV = 10_000


def add_data_arg(
    p: argparse.ArgumentParser,
    help: str = 'dataset root (the folder holding the region folders)',
    positional_alias: bool = True,
) -> None:
    """``--data ROOT`` (the one spelling), plus the positional ROOT of earlier versions, hidden."""
    p.add_argument(
        '--data', type=dataset_root, default=None, metavar='ROOT', help=f'{help} (required)'
    )
    if positional_alias:
        p.add_argument('root', type=Path, nargs='?', default=None, help=argparse.SUPPRESS)


def data_root(args: argparse.Namespace, prog: str) -> Path | None:
    """The dataset root from --data (or the old positional);
    None after printing the usage error."""
    data, root = getattr(args, 'data', None), getattr(args, 'root', None)
    if data is not None and root is not None and data != root:
        report_error(f'dataset {prog}', f'give the dataset once: --data {data} or {root}')
        return None
    chosen = data if data is not None else root
    if chosen is None:
        report_error(f'dataset {prog}', '--data ROOT is required (the dataset root)')
        return None
    if not chosen.is_dir():
        report_error(f'dataset {prog}', f'--data {chosen}: dataset root is not a directory')
        return None
    args.root = args.data = chosen
    return chosen


def _add_cache_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        '--index-cache',
        type=Path,
        default=None,
        metavar='FILE',
        help='index cache file (default: under $LUDO_CACHE_DIR or ~/.cache/ludo, never in ROOT)',
    )
    p.add_argument('--no-cache', action='store_true', help='neither read nor write an index cache')
    p.add_argument('--no-progress', action='store_true', help='no progress bars')


def add_parsers(subparsers: argparse._SubParsersAction) -> None:
    """``dataset check``, ``info``, ``stats`` and ``splits``."""
    for add in (_add_check, _add_info, _add_stats, _add_splits):
        add(subparsers)


def _add_check(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        'check',
        help='validate a dataset tree (annotations, images, names, grid coverage)',
        description='Walk ROOT and report every problem with its file: malformed XML/JSON, '
        'missing or wrongly sized images (headers only), bbox outside the image, unknown class, '
        'missing or duplicated viewpoints, trial ids that differ between folder, file name and '
        'annotation, fly_datas and origin.json errors. Exit 0 only when clean, 1 on problems, '
        '2 if the check cannot run.',
    )
    add_data_arg(p)
    p.add_argument('--strict', action='store_true', help='stop at the first problem')
    p.add_argument(
        '--json',
        type=json_file,
        default=None,
        metavar='FILE',
        help='also write the full report as JSON',
    )
    p.add_argument('--no-images', action='store_true', help='skip the image existence/size checks')
    p.add_argument(
        '--limit', type=positive_int, default=50, help='problems printed (default: %(default)s)'
    )
    _add_cache_args(p)
    p.set_defaults(func=_run_check)


def _add_info(subparsers: argparse._SubParsersAction) -> None:
    q = subparsers.add_parser(
        'info',
        help='counts: regions, environments, targets, views, classes, grid',
        description='Index ROOT (no image is read) and print its counts and problems.',
    )
    add_data_arg(q)
    add_json_or_stdout(q, 'the counts')
    _add_cache_args(q)
    q.set_defaults(func=_run_info)


def _add_stats(subparsers: argparse._SubParsersAction) -> None:
    s = subparsers.add_parser(
        'stats',
        help='occlusion per class, image attributes, centre GSD, trajectory counts (+ plots)',
        description='Compute the statistics of the paper (Fig. 8, 9, 10, centre GSD) and write '
        'stats.json and PNG plots to --out. Image attributes read a seeded sample of '
        'slices per single-target environment.',
    )
    add_data_arg(s)
    s.add_argument(
        '--out', type=output_dir, required=True, metavar='DIR', help='output directory (created)'
    )
    s.add_argument(
        '--samples-per-env',
        type=int_at_least(1, MAX_SAMPLES_PER_ENV),
        default=16,
        help='slices sampled per single-target env for brightness/contrast/saturation, '
        f'1..{MAX_SAMPLES_PER_ENV} (default: %(default)s)',
    )
    s.add_argument('--seed', type=int, default=0, help='sampling seed (default: %(default)s)')
    s.add_argument(
        '--max-range',
        type=max_range_int,
        default=5,
        metavar='A',
        help=f'largest action range A (cells per move) in the trajectory table, 1..{MAX_RANGE} '
        '(default: %(default)s)',
    )
    s.add_argument(
        '--max-step',
        dest='max_range',
        type=max_range_int,
        default=argparse.SUPPRESS,
        help=argparse.SUPPRESS,
    )
    s.add_argument(
        '--t-max',
        type=t_max_int,
        default=5,
        metavar='T',
        help=f'largest T_max (moves per episode) in the trajectory table, 1..{MAX_T_MAX} '
        '(default: %(default)s)',
    )
    s.add_argument(
        '--max-steps',
        dest='t_max',
        type=t_max_int,
        default=argparse.SUPPRESS,
        help=argparse.SUPPRESS,
    )
    s.add_argument('--no-plots', action='store_true', help='write stats.json only')
    _add_cache_args(s)
    s.set_defaults(func=_run_stats)


def _add_splits(subparsers: argparse._SubParsersAction) -> None:
    t = subparsers.add_parser(
        'splits',
        help='train/test environment lists (split 1 by trial, split 2 by region, refined subset)',
        description='Print or write the AOD train/test environment ids. Open-area (k) '
        'environments are listed separately as classifier-only data.',
    )
    add_data_arg(t)
    t.add_argument(
        '--split',
        type=int,
        choices=tuple(SPLIT_SCHEMES),
        default=1,
        help=SPLIT_HELP + ' (default: %(default)s)',
    )
    t.add_argument(
        '--scheme', dest='split', type=_scheme, default=argparse.SUPPRESS, help=argparse.SUPPRESS
    )
    t.add_argument('--refined', action='store_true', help='apply the split to the refined subset')
    t.add_argument(
        '--json',
        '--out',
        dest='out',
        type=json_file,
        default=None,
        metavar='FILE',
        help='write the split as JSON (--out is the old spelling)',
    )
    _add_cache_args(t)
    t.set_defaults(func=_run_splits)


def _scheme(text: str) -> int:
    """The old ``--scheme trial|region`` spelling of ``--split 1|2``."""
    for k, name in SPLIT_SCHEMES.items():
        if text == name:
            return k
    raise argparse.ArgumentTypeError(
        f'{text!r} is not one of {", ".join(SPLIT_SCHEMES.values())} '
        '(use --split 1 for trial, --split 2 for region)'
    )


def _open(args: argparse.Namespace, prog: str):
    from ludo_sim.dataset import LudoDataset

    if data_root(args, prog) is None:
        return None
    try:
        return LudoDataset.open(
            args.root, args.index_cache, use_cache=not args.no_cache, progress=not args.no_progress
        )
    except (ValueError, OSError) as exc:
        report_error(f'dataset {prog}', exc)
        return None


def _run_check(args: argparse.Namespace) -> int:
    from ludo_sim.check import check_dataset, format_report

    if data_root(args, 'check') is None:
        return EXIT_USAGE
    try:
        report = check_dataset(
            args.root,
            strict=args.strict,
            progress=not args.no_progress,
            index_cache=args.index_cache,
            use_cache=not args.no_cache,
            check_images=not args.no_images,
        )
    except OSError as exc:
        report_error('dataset check', f'{exc}')
        return EXIT_USAGE
    print(format_report(report, args.limit))
    if args.json is not None:
        try:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(report.to_dict(), indent=2) + '\n', encoding='utf-8')
        except OSError as exc:
            report_error('dataset check', f'cannot write {args.json}: {exc}')
            return EXIT_USAGE
    return 0 if report.ok else EXIT_PROBLEMS


def _run_info(args: argparse.Namespace) -> int:
    ds = _open(args, 'info')
    if ds is None:
        return EXIT_USAGE
    info = ds.summary()
    if args.json is not None:
        text = json.dumps(info, indent=2)
        if args.json == '-':
            print(text)
            return 0
        try:
            path = json_file(args.json)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text + '\n', encoding='utf-8')
        except (argparse.ArgumentTypeError, OSError) as exc:
            report_error('dataset info', f'--json {args.json}: {exc}')
            return EXIT_USAGE
        print(f'wrote {path}')
        return 0
    print(f'root              {info["root"]}')
    print(
        f'regions           {len(info["regions"])} ({", ".join(info["regions"])})'
        + (
            f' + open area {", ".join(info["open_area_regions"])}'
            if info['open_area_regions']
            else ''
        )
    )
    print(f'subregions        {info["subregions"]}')
    print(f'multi-target envs {info["multi_target_envs"]} (+ {info["open_area_envs"]} open-area)')
    print(
        f'single-target envs {info["single_target_envs"]}'
        + (
            f' (+ {info["open_area_single_target_envs"]} open-area)'
            if info['open_area_envs']
            else ''
        )
    )
    print(f'views (slices)    {info["views"]}')
    print(f'panoramas         {info["panoramas"]}')
    print(f'classes           {len(info["classes"])} ({", ".join(info["classes"])})')
    print(
        f'grid              {" x ".join(map(str, info["grid_shape"]))}: x '
        f'{_span(info["grid_xs"])}, y {_span(info["grid_ys"])}, z {_span(info["grid_zs"])}'
    )
    problems = info['problems']
    print(
        f'problems          {sum(problems.values())}'
        + (
            f' ({", ".join(f"{k}: {v}" for k, v in problems.items())}; run `ludo dataset check`)'
            if problems
            else ''
        )
    )
    return 0


def _span(values: list[float]) -> str:
    """'120..240 step 30' only for an evenly spaced axis; otherwise the values themselves (a step
    is never invented: a missing layer shows as 'missing 180')."""
    from ludo_sim.grid import axis_spacing

    step, missing = axis_spacing(values)
    if len(values) == 1:
        return f'{values[0]:g}'
    if step is not None and not missing:
        return f'{values[0]:g}..{values[-1]:g} step {step:g}'
    listed = ', '.join(f'{v:g}' for v in values)
    return listed + (
        f' (missing {", ".join(f"{v:g}" for v in missing)})' if missing else ' (uneven)'
    )


def _run_stats(args: argparse.Namespace) -> int:
    from ludo_sim.stats import compute_stats, write_plots, write_stats

    ds = _open(args, 'stats')
    if ds is None:
        return EXIT_USAGE
    try:
        stats = compute_stats(
            ds,
            samples_per_env=args.samples_per_env,
            seed=args.seed,
            progress=not args.no_progress,
            max_step_range=range(1, args.max_range + 1),
            max_steps_range=range(1, args.t_max + 1),
        )
        path = write_stats(stats, args.out)
        plots = [] if args.no_plots else write_plots(stats, args.out)
    except (ValueError, OSError) as exc:
        report_error('dataset stats', f'{exc}')
        return EXIT_USAGE
    gsd = stats['centre_gsd']
    print(f'wrote {path}' + ''.join(f', {p.name}' for p in plots))
    print(f'occluded targets: {stats["occluded_target_share"]:.1%} of single-target envs')
    if 'min' in gsd:
        print(
            f'centre GSD {gsd["min"]:.3f}..{gsd["max"]:.3f} m/px, median {gsd["median"]:.3f} '
            f'({gsd["source"]})'
        )
    if stats['trajectories']['A3_T3'] is not None:
        print(
            f'trajectories per environment with A = T_max = 3: {stats["trajectories"]["A3_T3"]:,}'
        )
    return 0


def _run_splits(args: argparse.Namespace) -> int:
    from ludo_sim.splits import make_split

    ds = _open(args, 'splits')
    if ds is None:
        return EXIT_USAGE
    scheme = SPLIT_SCHEMES[args.split]
    split = make_split(ds.all_env_ids, scheme, refined=args.refined)
    doc = split.to_dict()
    if args.out is not None:
        try:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(doc, indent=2) + '\n', encoding='utf-8')
        except OSError as exc:
            report_error('dataset splits', f'cannot write {args.out}: {exc}')
            return EXIT_USAGE
    print(
        f'split {args.split} ({split.name}): train {len(split.train)} envs ({scheme}s '
        f'{", ".join(split.train_values)}), test {len(split.test)}, open-area (classifier only) '
        f'{len(split.open_area)}'
    )
    if args.out is None:
        print('train:', ' '.join(doc['train']))
        print('test: ', ' '.join(doc['test']))
    return 0
