"""``ludo dataset synth`` and ``ludo dataset preview``: write and inspect a synthetic LUDO world.

The heavy modules are imported only when a command runs, so ``ludo dataset --help`` stays fast.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ludo_sim.cli_types import positive_int

PRESET_NAMES = ('tiny', 'mini', 'paper')


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split('x'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'--panorama-size {text!r} is not WxH, e.g. 320x240') from None
    if w < 16 or h < 16 or w > 8000 or h > 6000:
        raise argparse.ArgumentTypeError(f'--panorama-size {text!r} outside 16x16..8000x6000')
    return w, h



def add_parsers(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        'synth', help='generate a procedural synthetic LUDO world in the official layout',
        description='Render a procedural 3-D world (10 white vehicle classes, trees, buildings, six '
                    'scenario types) from every grid viewpoint and write slices, masks, annotations, '
                    'panoramas, infrared panoramas and fly_datas in the ATRNet-LUDO layout. '
                    'Same seed + preset -> byte-identical files.')
    p.add_argument('--out', type=Path, required=True, help='dataset root to write (created; must be empty or absent unless --overwrite)')
    p.add_argument('--preset', choices=PRESET_NAMES, default='mini',
                   help='tiny: 1 region/1 trial for tests; mini: 10 regions x 5 trials x 4 targets (demo default); '
                        'paper: 10 x 4 x 5 x 10 targets at 300 px (default: %(default)s)')
    p.add_argument('--seed', type=int, default=0, help='world seed (default: %(default)s)')
    p.add_argument('--slice-size', type=positive_int, default=None, help='slice side in px (default: preset, 128 for mini, 300 for paper)')
    p.add_argument('--panorama-size', type=_size, default=None, metavar='WxH', help='reduced panorama size (default: preset, 320x240)')
    p.add_argument('--workers', type=positive_int, default=os.cpu_count() or 1, help='worker processes (default: %(default)s = CPU count)')
    p.add_argument('--overwrite', action='store_true', help='allow writing into a non-empty --out directory')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.set_defaults(func=_run_synth)

    q = subparsers.add_parser(
        'preview', help='contact sheet of one target across the viewpoint grid (+ raw vs mask panel)',
        description='Draw one target of one environment as an 11x11 contact sheet of one height layer, '
                    'one row per layer along the x axis, and a raw-vs-mask panel; occlusion level marked '
                    'by the frame colour (green none, orange partial, red full).')
    q.add_argument('root', type=Path, help='dataset root written by `ludo dataset synth`')
    q.add_argument('--env', default=None, help='environment id r-s-t (default: first one found)')
    q.add_argument('--target', type=int, default=0, help='target index within the trial, 0-based (default: %(default)s)')
    q.add_argument('--height', type=float, default=None, help='layer for the 11x11 sheet in m (default: lowest)')
    q.add_argument('--out', type=Path, required=True, help='PNG file to write')
    q.set_defaults(func=_run_preview)


def _run_synth(args: argparse.Namespace) -> int:
    from ludo_sim.synth.presets import get_preset
    from ludo_sim.synth.world import generate_world

    try:
        preset = get_preset(args.preset, slice_size=args.slice_size, panorama_size=args.panorama_size)
        summary = generate_world(args.out, preset, args.seed, workers=args.workers,
                                 progress=not args.no_progress, overwrite=args.overwrite)
    except (ValueError, FileExistsError) as exc:
        print(f'ludo dataset synth: {exc}', file=sys.stderr)
        return 2
    print(summary.describe())
    return 0


def _run_preview(args: argparse.Namespace) -> int:
    from ludo_sim.synth.preview import write_preview

    try:
        path = write_preview(args.root, args.out, env=args.env, target=args.target, height=args.height)
    except (ValueError, FileNotFoundError) as exc:
        print(f'ludo dataset preview: {exc}', file=sys.stderr)
        return 2
    print(f'wrote {path}')
    return 0
