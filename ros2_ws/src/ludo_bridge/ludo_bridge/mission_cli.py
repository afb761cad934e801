"""``ludo mission export``: one episode of a run record as a mission file (plan | wpl | wpml)."""

from __future__ import annotations

import argparse
import math
import sys

from ludo_bridge.episode import (
    EpisodeError,
    dataset_origin,
    episode_path,
    episode_waypoints,
    load_any,
    parse_episode_ref,
    parse_origin,
)
from ludo_bridge.exports import FORMATS, SUFFIX, export_bytes, read_export
from ludo_bridge.waypoint import BridgeError, WaypointPlanner
from ludo_msgs_py.actions import DEFAULT_MAX_RANGE
from ludo_msgs_py.cli_types import (
    MAX_RANGE,
    dataset_root,
    max_range_int,
    non_negative_float,
    output_file,
    positive_float,
)

EPILOG = """examples:
  ludo mission export --episode run.json:3 --data data/mini --format plan --out ep3.plan
  ludo mission export --episode run.json:3 --origin 28.22,112.99,45 --format wpml --out ep3.kmz
  ludo mission export --episode run.mcap:3 --data data/mini --format wpl --out ep3.waypoints

The origin (home, the subregion centre on the ground) comes from the dataset's
<region>/<r>-<s>/origin.json (--data) or from --origin. Exit 0 on success, 2 on a usage error
(bad --episode, missing origin), 1 when the record cannot be exported."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'mission', help='mission files of a run (QGroundControl .plan, WPL, DJI WPML)'
    )
    sub = parser.add_subparsers(dest='mission_command', metavar='SUBCOMMAND', required=True)
    p = sub.add_parser(
        'export',
        help='write one episode of a `ludo run --json` record as a mission file',
        description='Write the viewpoints one episode flew as a mission: QGroundControl .plan, '
        '"QGC WPL 110" text, or a DJI WPML .kmz (Mavic 3 Enterprise).',
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        '--episode',
        required=True,
        metavar='RUN.json:K',
        help='run record (`ludo run --json` file, a recorded RUN.mcap or bag directory) and '
        'episode number',
    )
    p.add_argument('--format', required=True, choices=FORMATS, help='mission file format')
    p.add_argument('--out', required=True, type=output_file(), metavar='FILE', help='output file')
    p.add_argument(
        '--data',
        type=dataset_root,
        metavar='ROOT',
        help='dataset root (reads the subregion origin.json)',
    )
    p.add_argument(
        '--origin', metavar='LAT,LON[,ALT]', help='geodetic origin instead of the dataset\'s'
    )
    p.add_argument(
        '--speed', type=positive_float, default=8.0, help='cruise speed, m/s (default 8)'
    )
    p.add_argument(
        '--hover',
        type=non_negative_float,
        default=2.0,
        help='hover at each viewpoint, s (default 2)',
    )
    p.add_argument(
        '--max-range',
        type=max_range_int,
        default=DEFAULT_MAX_RANGE,
        help=f'A, the largest action range, 1..{MAX_RANGE} (default {DEFAULT_MAX_RANGE})',
    )
    p.add_argument(
        '--no-photo', action='store_true', help='no take-photo action at the viewpoints'
    )
    p.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    try:
        path, k = parse_episode_ref(args.episode)
        row = load_any(path, k)
        if args.origin:
            origin = parse_origin(args.origin)
        elif args.data:
            origin = dataset_origin(args.data, row['env'])
        else:
            print(
                'ludo mission export: give --data ROOT (the '
                'dataset with origin.json) or --origin LAT,LON,ALT',
                file=sys.stderr,
            )
            return 2
    except EpisodeError as exc:
        print(f'ludo mission export: {exc}', file=sys.stderr)
        return 2
    try:
        planner = WaypointPlanner(
            origin, speed_m_s=args.speed, hover_s=args.hover, take_photo=not args.no_photo
        )
        ep = episode_path(row, planner.grid, args.max_range)
        waypoints = episode_waypoints(ep, planner)
        distance = sum(
            math.dist(planner.grid.position(a), planner.grid.position(b))
            for a, b in zip(ep.cells, ep.cells[1:])
        )
        data = export_bytes(args.format, waypoints, planner.home, distance)
        read_export(args.format, data)  # never write a file our own reader refuses
    except (BridgeError, ValueError) as exc:
        print(f'ludo mission export: {exc}', file=sys.stderr)
        return 1
    if args.out.suffix != SUFFIX[args.format]:
        print(
            f'ludo mission export: note: {args.format} files usually end in {SUFFIX[args.format]}',
            file=sys.stderr,
        )
    try:  # the parse-time check cannot see everything (a read-only or special file system)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_bytes(data)
    except OSError as exc:
        print(
            f'ludo mission export: --out {args.out}: cannot write: {exc.strerror or exc}',
            file=sys.stderr,
        )
        return 2
    print(
        f'{args.out}: {args.format}, episode {k} of {path} (env {ep.env}), {len(waypoints)} '
        f'waypoints, {distance:.0f} m, home {origin.lat:.7f},{origin.lon:.7f},{origin.alt:.2f}'
    )
    return 0
