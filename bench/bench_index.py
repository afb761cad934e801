"""Dataset index benchmark: build time (no cache), re-open time (warm cache), index memory.

Usage:
    scripts/ros-env .venv/bin/python bench/bench_index.py [--root /tmp/ludo-mini] [--repeats 3]

If ROOT does not exist it is generated first with ``ludo dataset synth --preset mini``
(not timed). Prints medians over ``--repeats`` runs. Memory: tracemalloc peak/retained bytes of
one cold open (Python allocations of the index) and the process RSS delta (psutil).
"""

from __future__ import annotations

import argparse
import gc
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument('--root', type=Path, default=Path('/tmp/ludo-mini'))
    ap.add_argument('--preset', default='mini', help='preset used when ROOT must be generated')
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument(
        '--workers', type=int, default=2, help='generator workers if ROOT is generated'
    )
    args = ap.parse_args(argv)

    if not args.root.exists():
        print(f'generating {args.root} (--preset {args.preset}) ...', flush=True)
        subprocess.run(
            [
                sys.executable,
                '-m',
                'ludo_bringup.cli',
                'dataset',
                'synth',
                '--preset',
                args.preset,
                '--out',
                str(args.root),
                '--workers',
                str(args.workers),
                '--no-progress',
            ],
            check=True,
        )

    import psutil

    from ludo_sim.dataset import LudoDataset

    with tempfile.TemporaryDirectory() as tmp:
        cold, warm = [], []
        for n in range(args.repeats):
            cache = Path(tmp) / f'index{n}.pkl'
            t0 = time.perf_counter()
            ds = LudoDataset.open(args.root, cache)
            cold.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            ds2 = LudoDataset.open(args.root, cache)
            warm.append(time.perf_counter() - t0)
            assert ds2.cache_hits == ds2.height_dirs
        info = ds.summary()
        cache_bytes = cache.stat().st_size
        del ds, ds2
        gc.collect()

        proc = psutil.Process()
        rss0 = proc.memory_info().rss
        tracemalloc.start()
        # held (unused) while the memory is measured
        ds = LudoDataset.open(args.root, use_cache=False)  # noqa: F841
        current, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        rss1 = proc.memory_info().rss
        views = info['views']

    print(
        f'root {args.root}: {info["height_dirs"]} height dirs, {views} slice views, '
        f'{info["panoramas"]} panoramas, '
        f'grid {"x".join(map(str, info["grid_shape"]))}, problems {info["problems"]}'
    )
    print(
        f'index build (cold, no cache)   median {statistics.median(cold):.2f} s  '
        f'({statistics.median(cold) / views * 1e6:.0f} '
        f'us/view)  runs {[round(v, 2) for v in cold]}'
    )
    print(
        're-open (warm cache)           median '
        f'{statistics.median(warm):.3f} s  runs {[round(v, 3) for v in warm]}'
    )
    print(
        f'index memory (tracemalloc)     retained {current / 2**20:.1f} MiB '
        f'({current / views:.0f} B/view), peak {peak / 2**20:.1f} MiB'
    )
    print(f'process RSS delta of one open  {(rss1 - rss0) / 2**20:.1f} MiB')
    print(f'index cache file               {cache_bytes / 2**20:.1f} MiB')
    return 0


if __name__ == '__main__':
    sys.exit(main())
