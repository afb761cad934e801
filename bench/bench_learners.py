"""Speed and memory of the learners: gradient updates/s of WMPL vs MAP (same run, interleaved),
wall time and peak RSS of one training run.

    scripts/ros-env .venv/bin/python bench/bench_learners.py [--repeats 5] [--updates 40]
    scripts/ros-env .venv/bin/python bench/bench_learners.py --run wmpl --artifacts ART
        [--config quick]

Updates/s: a ``Learner`` per method (``--methods``, default map, wmpl and wmpl+fb, whose full
backup regresses every action at each history) on synthetic tables shaped like the perception
cache (120 train environments x 605 views, 512-d float16 raw + purified features), a replay
filled with random episodes, then ``--updates`` gradient steps per method, alternating them
``--repeats`` times; the medians and their ratio are printed (one core, torch 1 thread).
``--run``: one full ``ludo policy train`` in a child process on a real cache; prints its wall
time and the child's peak RSS. ``--fitted-q``: wall time of fitting the fitted-q reference
(``ludo_policy.fitted_q``, default settings, one thread) on the same synthetic tables, median
over ``--repeats`` fits, and this process's peak RSS.

    scripts/ros-env .venv/bin/python bench/bench_learners.py --fitted-q [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

os.environ.setdefault('OMP_NUM_THREADS', '1')

import numpy as np  # noqa: E402
import torch  # noqa: E402

from ludo_policy.learners.config import make_config  # noqa: E402
from ludo_policy.learners.loop import FeatureBank, Learner, TableBackup  # noqa: E402
from ludo_policy.learners.replay import SequenceReplay, fill_with_random_episodes  # noqa: E402
from ludo_sim.aod.tables import synthetic_tables  # noqa: E402
from ludo_sim.grid import PAPER_GRID  # noqa: E402


def updates_per_second(
    config: str, repeats: int, updates: int, methods: tuple[str, ...] = ('map', 'wmpl', 'wmpl+fb')
) -> None:
    torch.set_num_threads(1)
    tables = synthetic_tables(PAPER_GRID, 120, seed=0, feature_dim=512, purified=True)
    bank = FeatureBank(tables)
    rng = np.random.default_rng(0)
    setups = {}
    for method in methods:
        cfg = make_config(method, config)
        replay = SequenceReplay(cfg.buffer_size, cfg.t_max, cfg.prioritized)
        backup = TableBackup(tables, cfg) if cfg.full_backup else None
        setups[method] = (
            cfg,
            Learner(cfg, 512, backup),
            fill_with_random_episodes(replay, tables, cfg.learning_starts),
        )
    rates: dict[str, list[float]] = {m: [] for m in setups}
    for _ in range(repeats):
        for method, (cfg, learner, replay) in setups.items():
            start = time.perf_counter()
            for _ in range(updates):
                batch = replay.sample(cfg.batch_size, rng, 0.4)
                _, td = learner.update(batch, bank)
                replay.update_priorities(batch.index, td)
            rates[method].append(updates / (time.perf_counter() - start))
    med = {m: statistics.median(v) for m, v in rates.items()}
    batch = setups[methods[0]][0].batch_size
    print(f'config {config}: batch {batch}, {repeats} x {updates} updates per method, 1 thread')
    for method, rate in med.items():
        print(
            f'  {method:<8} {rate:8.1f} updates/s (median; runs: '
            f'{", ".join(f"{r:.1f}" for r in rates[method])})'
        )
    for method in methods[1:]:
        print(f'  {method} / {methods[0]} update-rate ratio: {med[method] / med[methods[0]]:.3f}')
    print(
        '  benchmark process peak RSS: '
        f'{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB'
    )


def fitted_q_fit_time(repeats: int) -> None:
    from ludo_policy.fitted_q import FittedQConfig, fit_fitted_q
    from ludo_sim.aod.core import EnvConfig

    tables = synthetic_tables(PAPER_GRID, 120, seed=0, feature_dim=512, purified=True)
    walls = []
    for seed in range(repeats):
        start = time.perf_counter()
        fit_fitted_q(tables, EnvConfig(), FittedQConfig(seed=seed))
        walls.append(time.perf_counter() - start)
    print(
        f'fitted-q fit on {tables.num_envs} x {tables.num_views} views, 512-d, 1 thread: '
        f'{statistics.median(walls):.1f} s median (fits: {", ".join(f"{w:.1f}" for w in walls)})'
    )
    print(
        '  benchmark process peak RSS: '
        f'{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB'
    )


def one_run(method: str, artifacts: str, config: str, split: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            sys.executable,
            '-m',
            'ludo_bringup.cli',
            'policy',
            'train',
            '--method',
            method,
            '--artifacts',
            artifacts,
            '--split',
            str(split),
            '--config',
            config,
            '--out',
            f'{tmp}/run',
            '--no-progress',
        ]
        start = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - start
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f'{method} {config} split {split}: wall {wall:.1f} s, child peak RSS {rss:.0f} MiB')


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--config', default='quick')
    p.add_argument('--repeats', type=int, default=5)
    p.add_argument('--updates', type=int, default=40)
    p.add_argument(
        '--run', metavar='METHOD', help='time one full training run of METHOD on --artifacts'
    )
    p.add_argument(
        '--fitted-q', action='store_true', help='time fitting the fitted-q reference instead'
    )
    p.add_argument(
        '--methods', default='map,wmpl,wmpl+fb', help='comma-separated; ratios are to the first'
    )
    p.add_argument('--artifacts')
    p.add_argument('--split', type=int, default=1)
    args = p.parse_args()
    if args.run:
        if not args.artifacts:
            p.error('--run needs --artifacts ART (a built cache)')
        one_run(args.run, args.artifacts, args.config, args.split)
    elif args.fitted_q:
        fitted_q_fit_time(args.repeats)
    else:
        updates_per_second(args.config, args.repeats, args.updates, tuple(args.methods.split(',')))


if __name__ == '__main__':
    main()
