"""``ludo dataset synth`` and ``ludo dataset preview``: write and inspect a synthetic LUDO world.

The heavy modules are imported only when a command runs, so ``ludo dataset --help`` stays fast.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ludo_msgs_py.cli_types import MAX_THREADS, image_file, int_at_least, report_error, threads_int
from ludo_sim.dataset_cli import add_data_arg


def _preset_names() -> tuple[str, ...]:
    from ludo_sim.synth.presets import PRESETS

    return tuple(PRESETS)


PRESET_NAMES = _preset_names()  # every preset of ludo_sim.synth.presets, never a second list


def _preset_help() -> str:
    """Preset sizes from the presets themselves (never a hand-written copy that can drift)."""
    from ludo_sim.synth.presets import PRESETS

    parts = []
    for name in PRESET_NAMES:
        p = PRESETS[name]
        trials = len(p.regions) * p.subregions * p.trials
        parts.append(
            f'{name}: {len(p.regions)} region(s) x {p.subregions} subregion(s) x {p.trials} '
            f'trials x {p.targets} targets = {trials * p.targets} single-target envs'
            + (
                f' (+ {p.open_trials} open-area trial(s) x {p.open_targets} targets)'
                if p.open_trials
                else ''
            )
            + f', {p.slice_size} px slices'
        )
    return '; '.join(parts) + ' (default: %(default)s)'


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split('x'))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'--panorama-size {text!r} is not WxH, e.g. 320x240'
        ) from None
    if w < 16 or h < 16 or w > 8000 or h > 6000:
        raise argparse.ArgumentTypeError(f'--panorama-size {text!r} outside 16x16..8000x6000')
    return w, h


def _occluder_names() -> tuple[str, ...]:
    from ludo_sim.synth.presets import OCCLUDERS

    return tuple(OCCLUDERS)


def _vehicle_models() -> tuple[str, ...]:
    from ludo_sim.synth.presets import VEHICLE_MODELS

    return tuple(VEHICLE_MODELS)


def _regions(text: str) -> tuple[str, ...]:
    names = tuple(r.strip() for r in text.split(',') if r.strip())
    if not names or any(not (r.isdigit() and int(r) >= 1) for r in names):
        raise argparse.ArgumentTypeError(
            f'--regions {text!r}: expected region numbers 1, 2, ... separated by commas'
        )
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f'--regions {text!r}: a region is named twice')
    return tuple(sorted(names, key=int))


def add_parsers(subparsers: argparse._SubParsersAction) -> None:
    """``dataset synth`` and ``dataset preview``."""
    _add_synth(subparsers)
    _add_preview(subparsers)


def _add_generator_options(p: argparse.ArgumentParser) -> None:
    """What `synth` generates beyond the preset: occluder and vehicle models, regions."""
    from ludo_sim.synth.presets import DEFAULT_OCCLUDERS, DEFAULT_VEHICLES

    p.add_argument(
        '--occluders',
        choices=_occluder_names(),
        default=DEFAULT_OCCLUDERS,
        help='v2 (porous crowns, Beer-Lambert leaf gaps, radius 1.5-4 m; generator version 2) '
        'or v1 (opaque tree crowns, radius 2-6 m; every world before 2026-12-21); recorded in '
        'world.json (default: %(default)s)',
    )
    p.add_argument(
        '--vehicles',
        choices=_vehicle_models(),
        default=DEFAULT_VEHICLES,
        help='detailed (own components front to rear; generator version 3) or plain (models '
        'differ in proportions only; every world before 2026-12-21); recorded in world.json '
        '(default: %(default)s)',
    )
    p.add_argument(
        '--regions',
        type=_regions,
        default=None,
        metavar='R1,R2,...',
        help='only these regions of the preset (e.g. 1,2,3,4,6,9: one of each scenario type), '
        'recorded in world.json (default: all of the preset\'s)',
    )


def _add_synth(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        'synth',
        help='generate a procedural synthetic LUDO world in the official layout',
        description='Render a procedural 3-D world (10 white vehicle classes, trees, buildings, '
        'six scenario types) from every grid viewpoint and write slices, masks, annotations, '
        'panoramas, infrared panoramas and fly_datas in the ATRNet-LUDO layout. '
        'Same seed + preset -> byte-identical files.',
    )
    p.add_argument(
        '--out',
        type=Path,
        required=True,
        metavar='ROOT',
        help='dataset root to write (created; must be empty or absent unless --force or --resume)',
    )
    p.add_argument('--preset', choices=PRESET_NAMES, default='mini', help=_preset_help())
    p.add_argument('--seed', type=int, default=0, help='world seed (default: %(default)s)')
    p.add_argument(
        '--slice-size',
        type=int_at_least(16, 1024),
        default=None,
        help='slice side in px, 16..1024 (default: the preset\'s: 64 tiny, 128 mini, 300 paper)',
    )
    p.add_argument(
        '--panorama-size',
        type=_size,
        default=None,
        metavar='WxH',
        help='reduced panorama size (default: preset, 320x240)',
    )
    _add_generator_options(p)
    p.add_argument(
        '--workers',
        type=threads_int,
        default=os.cpu_count() or 1,
        metavar='N',
        help='parallel worker processes, 1..%d (default: %%(default)s = CPU count)' % MAX_THREADS,
    )
    # the old spelling of --workers (--threads is torch threads in every other command)
    p.add_argument(
        '--threads',
        dest='workers',
        type=threads_int,
        default=argparse.SUPPRESS,
        help=argparse.SUPPRESS,
    )
    p.add_argument(
        '--force', action='store_true', help='allow writing into a non-empty --out directory'
    )
    # the old spelling of --force
    p.add_argument('--overwrite', dest='force', action='store_true', help=argparse.SUPPRESS)
    p.add_argument(
        '--resume',
        action='store_true',
        help='finish an interrupted world: keep the layers already written (same preset, seed and '
        'sizes), render the rest',
    )
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.set_defaults(func=_run_synth)


def _add_preview(subparsers: argparse._SubParsersAction) -> None:
    q = subparsers.add_parser(
        'preview',
        help='contact sheet of one target across the viewpoint grid (+ raw vs mask panel)',
        description='Draw one target of one environment as an 11x11 contact sheet of one height '
        'layer, one row per layer along the x axis, and a raw-vs-mask panel; occlusion level '
        'marked by the frame colour (green none, orange partial, red full).',
    )
    add_data_arg(q, 'dataset root written by `ludo dataset synth`')
    q.add_argument('--env', default=None, help='environment id r-s-t (default: first one found)')
    q.add_argument(
        '--target',
        type=int_at_least(0),
        default=0,
        help='target index within the trial, 0-based (default: %(default)s)',
    )
    q.add_argument(
        '--height',
        type=float,
        default=None,
        help='layer for the 11x11 sheet in m (default: lowest)',
    )
    q.add_argument(
        '--out',
        type=image_file,
        required=True,
        metavar='FILE.png',
        help='image to write (.png, .jpg or .jpeg)',
    )
    q.set_defaults(func=_run_preview)


def _run_synth(args: argparse.Namespace) -> int:
    from ludo_sim.synth.presets import get_preset
    from ludo_sim.synth.world import generate_world

    if args.resume and args.force:
        report_error('dataset synth', '--resume and --force exclude each other')
        return 2
    try:
        extra = {'occluders': args.occluders, 'vehicles': args.vehicles}
        if args.regions is not None:
            extra['regions'] = args.regions
        preset = get_preset(
            args.preset, slice_size=args.slice_size, panorama_size=args.panorama_size, **extra
        )
        summary = generate_world(
            args.out,
            preset,
            args.seed,
            workers=args.workers,
            progress=not args.no_progress,
            overwrite=args.force,
            resume=args.resume,
        )
    except (ValueError, FileExistsError) as exc:
        report_error('dataset synth', f'{exc}')
        return 2
    except OSError as exc:
        report_error(
            'dataset synth',
            f'cannot write under --out {args.out}: {exc}; the world is incomplete: '
            're-run with --resume once fixed',
        )
        return 1
    except KeyboardInterrupt:
        report_error(
            'dataset synth',
            f'interrupted; {args.out} is an incomplete world: re-run with --resume '
            '(same options) to finish it, or --force to start again',
        )
        return 130
    print(summary.describe())
    return 0


def _run_preview(args: argparse.Namespace) -> int:
    from ludo_sim.dataset_cli import data_root
    from ludo_sim.synth.preview import write_preview

    if data_root(args, 'preview') is None:
        return 2
    try:
        path = write_preview(
            args.root, args.out, env=args.env, target=args.target, height=args.height
        )
    except (ValueError, FileNotFoundError) as exc:
        report_error('dataset preview', f'{exc}')
        return 2
    print(f'wrote {path}')
    return 0
