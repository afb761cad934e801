"""``vehicle_emulator`` / ``ludo vehicle serve``: run the built-in MAVLink vehicle on 127.0.0.1."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Sequence

from ludo_bridge.emulator import (
    AUTOPILOTS,
    OFFBOARD_LOSS_MODES,
    Faults,
    VehicleConfig,
    VehicleEmulator,
)
from ludo_bridge.episode import EpisodeError, parse_origin
from ludo_msgs_py.cli_types import non_negative_float, non_negative_int, positive_float

DEFAULT_HOME = '28.22,112.99,45'


def _peer(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(':')
    if host != '127.0.0.1' or not port.isdigit():
        raise argparse.ArgumentTypeError(f'{text!r}: expected 127.0.0.1:PORT (loopback only)')
    return host, int(port)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The vehicle's options (port, manners, motion), then the link's (``_add_link_arguments``)."""
    p.add_argument(
        '--port', type=non_negative_int, default=14560, help='127.0.0.1 port (0: pick a free one)'
    )
    p.add_argument(
        '--tcp', action='store_true', help='listen on TCP (like SITL 5760) instead of UDP'
    )
    p.add_argument(
        '--autopilot',
        choices=AUTOPILOTS,
        default='ardupilot',
        help='whose manners: ardupilot (ArduCopter: silent until asked, GUIDED) or px4 (PX4: '
        'default streams, AUTO.MISSION, OFFBOARD)',
    )
    p.add_argument(
        '--offboard-loss',
        choices=tuple(OFFBOARD_LOSS_MODES),
        default='hold',
        help='px4: the failsafe when the OFFBOARD setpoint stream stops for 1 s (default hold: '
        "PX4's COM_OBL_RC_ACT default without RC)",
    )
    p.add_argument(
        '--speed-up', type=positive_float, default=1.0, help='simulated seconds per wall second'
    )
    p.add_argument(
        '--home',
        default=DEFAULT_HOME,
        metavar='LAT,LON,ALT',
        help=f'home = the environment origin (default {DEFAULT_HOME})',
    )
    p.add_argument(
        '--speed', type=positive_float, default=10.0, help='default horizontal speed, m/s'
    )
    p.add_argument('--climb', type=positive_float, default=5.0, help='climb/descent rate, m/s')
    p.add_argument(
        '--ekf-delay',
        type=non_negative_float,
        default=2.0,
        help='seconds before the estimator is ready (arming refused until then)',
    )
    _add_link_arguments(p)


def _add_link_arguments(p: argparse.ArgumentParser) -> None:
    """The link's peers, injected faults and signing."""
    p.add_argument(
        '--peer',
        type=_peer,
        action='append',
        default=[],
        metavar='127.0.0.1:PORT',
        help='UDP: also talk to this address from the start (a udpin: ground station)',
    )
    p.add_argument(
        '--junk-every',
        type=non_negative_int,
        default=0,
        help='fault: junk bytes before every N-th packet',
    )
    p.add_argument(
        '--drop-request',
        type=non_negative_int,
        action='append',
        default=[],
        metavar='SEQ',
        help='fault: lose the first MISSION_REQUEST of item SEQ (repeatable)',
    )
    p.add_argument(
        '--duplicate-requests', action='store_true', help='fault: send every MISSION_REQUEST twice'
    )
    p.add_argument(
        '--legacy-requests',
        action='store_true',
        help='ask for items with MISSION_REQUEST (not _INT)',
    )
    p.add_argument(
        '--nack-uploads', type=non_negative_int, default=0, help='fault: NACK the first N uploads'
    )
    p.add_argument(
        '--drop-acks',
        type=non_negative_int,
        default=0,
        help='fault: lose the first N COMMAND_ACKs',
    )
    p.add_argument(
        '--signing-key',
        metavar='FILE',
        help='MAVLink 2 signing key file: sign, accept only signed',
    )
    p.add_argument(
        '--duration',
        type=non_negative_float,
        default=0.0,
        help='exit after this many seconds (0: run until interrupted)',
    )


def build(args: argparse.Namespace) -> VehicleEmulator:
    from ludo_bridge.client import read_signing_key

    home = parse_origin(args.home)
    key = read_signing_key(args.signing_key) if args.signing_key else None
    config = VehicleConfig(
        home=home,
        port=args.port,
        tcp=args.tcp,
        speed_up=args.speed_up,
        speed_m_s=args.speed,
        climb_m_s=args.climb,
        ekf_delay_s=args.ekf_delay,
        peers=tuple(args.peer),
        signing_key=key,
        autopilot=args.autopilot,
        offboard_loss=args.offboard_loss,
    )
    faults = Faults(
        junk_every=args.junk_every,
        drop_requests=set(args.drop_request),
        duplicate_requests=args.duplicate_requests,
        nack_uploads=args.nack_uploads,
        legacy_requests=args.legacy_requests,
        drop_command_acks=args.drop_acks,
    )
    return VehicleEmulator(config, faults)


def serve(args: argparse.Namespace) -> int:
    try:
        emu = build(args)
    except EpisodeError as exc:
        print(f'vehicle_emulator: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'vehicle_emulator: cannot listen on 127.0.0.1:{args.port}: {exc}', file=sys.stderr)
        return 1
    stop = {'now': False}

    def on_signal(signum: int, _frame: object) -> None:
        stop['now'] = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    proto = 'tcp' if args.tcp else 'udp'
    url = f'tcp:127.0.0.1:{emu.port}' if args.tcp else f'udpout:127.0.0.1:{emu.port}'
    print(
        f'vehicle_emulator: listening on {proto} 127.0.0.1:{emu.port} (bridge URL {url}), home '
        f'{args.home}, speed-up {args.speed_up:g}, autopilot {args.autopilot}',
        flush=True,
    )
    end = time.monotonic() + args.duration if args.duration else None
    try:
        while not stop['now'] and (end is None or time.monotonic() < end):
            emu.step(0.01)
    finally:
        emu.close()
    print(f'vehicle_emulator: stopped; {emu.counters}', flush=True)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'vehicle', help='the built-in MAVLink vehicle (SITL-style dry runs)'
    )
    sub = parser.add_subparsers(dest='vehicle_command', metavar='SUBCOMMAND', required=True)
    p = sub.add_parser(
        'serve',
        help='run the built-in MAVLink 2 vehicle on 127.0.0.1',
        description='A small MAVLink 2 multicopter (ArduCopter or PX4 manners) on a loopback '
        'port.',
    )
    add_arguments(p)
    p.set_defaults(func=serve)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog='vehicle_emulator',
        description='The built-in MAVLink 2 vehicle on 127.0.0.1 (same as `ludo vehicle serve`).',
    )
    add_arguments(parser)
    argv = list(sys.argv[1:] if argv is None else argv)
    if '--ros-args' in argv:  # started like a node by an orchestrator: ROS arguments are not ours
        argv = argv[: argv.index('--ros-args')]
    return serve(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
