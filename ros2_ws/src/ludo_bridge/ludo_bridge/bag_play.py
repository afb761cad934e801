"""``ludo bag play BAG --foxglove [HOST:]PORT``: serve a recording as the live view serves a run.

The bag (a bare ``.mcap`` or a rosbag2 bag directory, ``ludo_bridge.bag_file.check_input``) is read
with the ``mcap`` library and every message goes to a ``ludo_bridge.live_view.LiveView`` with the
bag's own schemas and CDR bytes, in log-time order and at the recorded pace (``--rate`` scales
it; 0 = as fast as the server takes them), with each message's recorded log time. Playback
starts once a client has subscribed and its burst of subscriptions has settled (no new one for
``SUBSCRIBE_SETTLE_S``: Foxglove subscribes to its panels' topics in one go), or at once with
``--no-wait``, so a Foxglove window opened after the command sees the run from its first
message. After the last message the server keeps
serving (Foxglove keeps what it received) until Ctrl-C; ``--exit`` ends the command instead.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from ludo_msgs_py.cli_types import EXIT_FAILURE as EXIT_FAIL
from ludo_msgs_py.cli_types import EXIT_OK, EXIT_USAGE, non_negative_float


def _latched(channel: Any) -> bool:
    """A channel recorded from a TRANSIENT_LOCAL topic (LUDO's name for it, or rosbag2's QoS)."""
    if channel.metadata.get('ludo_qos') == 'latched':
        return True
    return 'durability: transient_local' in channel.metadata.get('offered_qos_profiles', '')


def play(
    bag: str | Path,
    address: str,
    rate: float = 1.0,
    wait: bool = True,
    stay: bool = True,
    out: Any = sys.stderr,
    stop: threading.Event | None = None,
) -> int:
    """Serve ``bag`` on ``address``; returns the number of messages played."""
    from ludo_bridge.bag_file import check_input, read_summary
    from ludo_bridge.live_view import LiveView, parse_address

    host, port = parse_address(address)
    path = check_input(bag)
    stop = stop or threading.Event()
    played = 0
    with open(path, 'rb') as f:
        reader, _header, summary = read_summary(path, f)
        view = LiveView(host, port, name=f'ludo bag play {Path(bag).name}')
        try:
            for channel in summary.channels.values():
                schema = summary.schemas.get(channel.schema_id)
                if schema is None or channel.message_encoding != 'cdr':
                    continue
                view.add_topic(
                    channel.topic,
                    schema.name,
                    schema.data.decode('utf-8'),
                    latched=_latched(channel),
                )
            total = int(summary.statistics.message_count) if summary.statistics else 0
            print(
                f'ludo bag play: serving {bag} ({total} messages on {len(summary.channels)} '
                f'topics + views) on {view.url}',
                file=out,
                flush=True,
            )
            if wait:
                print('ludo bag play: waiting for a Foxglove client to subscribe', file=out)
                if not view.wait_for_subscriptions(stop):
                    return played
            t0, first = time.monotonic(), None
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                if stop.is_set():
                    break
                if first is None:
                    first = message.log_time
                if rate > 0:
                    due = t0 + (message.log_time - first) / 1e9 / rate
                    if stop.wait(max(0.0, due - time.monotonic())):
                        break
                view.write(channel.topic, message.data, message.log_time)
                played += 1
            print(
                f'ludo bag play: played {played} messages'
                + ('; still serving, Ctrl-C to stop' if stay and not stop.is_set() else ''),
                file=out,
                flush=True,
            )
            if stay:
                stop.wait()
        finally:
            view.close()
    return played


def add_parser(sub: argparse._SubParsersAction) -> None:
    from ludo_bridge.live_view import add_foxglove_argument

    p = sub.add_parser(
        'play',
        help='serve a recording over the Foxglove WebSocket protocol, as `ludo run --foxglove`',
        description='Serve a bag (FILE.mcap or a rosbag2 bag directory) to Foxglove at the '
        'recorded pace: the same channels and views as `ludo run --foxglove`.',
    )
    p.add_argument('bag', metavar='RUN.mcap|BAG_DIR')
    add_foxglove_argument(p, '; required: playing into ROS topics is not built')
    p.add_argument(
        '--rate', type=non_negative_float, default=1.0, help='pace factor (0: as fast as possible)'
    )
    p.add_argument('--no-wait', action='store_true', help='start before a client subscribes')
    p.add_argument('--exit', action='store_true', help='exit after the last message')
    p.set_defaults(func=run_play)


def run_play(args: argparse.Namespace) -> int:
    from ludo_bridge.bag_file import report_failure
    from ludo_bridge.live_view import LiveViewError, parse_address
    from ludo_bridge.recorder import BagError

    def usage(message: str) -> int:
        print(f'ludo bag play: {message}', file=sys.stderr)
        return EXIT_USAGE

    if not args.foxglove:
        return usage('give --foxglove [HOST:]PORT (playing into ROS topics is not built)')
    try:
        parse_address(args.foxglove)
    except ValueError as exc:
        return usage(f'--foxglove {exc}')
    if args.rate < 0:
        return usage(f'--rate {args.rate}: must be >= 0 (0: as fast as possible)')
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_a: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        play(args.bag, args.foxglove, args.rate, not args.no_wait, not args.exit, stop=stop)
    except BagError as exc:
        return report_failure('play', exc)
    except LiveViewError as exc:
        print(f'ludo bag play: {exc}', file=sys.stderr)
        return EXIT_FAIL
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
    return EXIT_OK
