"""Throughput of the ludo_msgs_py codecs (one process, no DDS).

    scripts/ros-env .venv/bin/python bench/bench_codecs.py [--repeats 7] [--number 200]

Prints the median over ``--repeats`` runs (each of ``--number`` calls) of:
- rgb8 image encode (numpy -> sensor_msgs/Image) and decode (Image -> numpy, with and without a
  copy), for 128x128 and 300x300 patches, plus the CDR serialise/deserialise a subscriber pays;
- JSON record serialise (to_json) and strict parse (from_json) per second, for each record type;
- the exact-time synchroniser, complete 3-topic sets per second.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from ludo_msgs_py import codecs
from ludo_msgs_py.records import examples
from ludo_msgs_py.sync import ExactTimeSynchronizer


def median_rate(fn: Callable[[], object], number: int, repeats: int) -> float:
    """Median calls per second of ``fn`` over ``repeats`` timed batches of ``number`` calls."""
    fn()  # warm-up
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        rates.append(number / (time.perf_counter() - start))
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        '--repeats', type=int, default=7, help='timed batches; the median is printed'
    )
    parser.add_argument('--number', type=int, default=200, help='calls per batch')
    args = parser.parse_args()
    from rclpy.serialization import deserialize_message, serialize_message

    rng = np.random.default_rng(0)
    print(f'median of {args.repeats} x {args.number} calls')
    for size in (128, 300):
        image = rng.integers(0, 256, size=(size, size, 3), dtype=np.uint8)
        msg = codecs.image_to_msg(image, 'rgb8', 1)
        raw = serialize_message(msg)
        mb = image.nbytes / 1e6
        rows = [
            ('encode image_to_msg', lambda: codecs.image_to_msg(image, 'rgb8', 1)),
            ('decode msg_to_image (copy)', lambda: codecs.msg_to_image(msg)),
            ('decode msg_to_image (view)', lambda: codecs.msg_to_image(msg, copy=False)),
            ('decode to bgr8', lambda: codecs.msg_to_image(msg, 'bgr8')),
            ('CDR serialize_message', lambda: serialize_message(msg)),
            ('CDR deserialize_message', lambda: deserialize_message(raw, type(msg))),
        ]
        for label, fn in rows:
            rate = median_rate(fn, args.number, args.repeats)
            throughput = 'zero-copy' if 'view' in label else f'{rate * mb:8.0f} MB/s'
            print(f'image {size}x{size} rgb8  {label:28s} {rate:10.0f} /s  {throughput:>12s}')
    for name, record in examples().items():
        text = record.to_json()
        cls = type(record)
        ser = median_rate(record.to_json, args.number * 5, args.repeats)
        par = median_rate(lambda: cls.from_json(text), args.number * 5, args.repeats)
        print(
            f'record {name:22s} to_json {ser:9.0f} /s   '
            f'from_json {par:9.0f} /s   ({len(text)} bytes)'
        )

    sink: list[int] = []
    sync = ExactTimeSynchronizer(('image', 'box', 'pose'), lambda s, m: sink.append(s))
    counter = iter(range(10**9))

    def one_set() -> None:
        stamp = next(counter)
        sync.add('pose', stamp, None)
        sync.add('box', stamp, None)
        sync.add('image', stamp, None)

    print(
        'sync ExactTimeSynchronizer 3 topics  '
        f'{median_rate(one_set, args.number * 5, args.repeats):10.0f} sets/s'
    )


if __name__ == '__main__':
    main()
