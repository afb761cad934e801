"""Speed of the AOD environment faces and of the oracle, on cached-feature tables (one core).

    scripts/ros-env .venv/bin/python bench/bench_env.py [--envs 120] [--feature-dim 512]
        [--repeats 5]

Prints the median over ``--repeats`` runs of: steps/s of the single-episode core and of the
Gymnasium env (random actions, resets included), steps/s of the vector env at B = 1024 and
4096 (without observations, and with float32 or float16 feature observations), and the oracle's
solve time. Tables are synthetic (``synthetic_tables``) with the paper's 11 x 11 x 5 grid, shaped
like the perception cache (float16 features).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault('OMP_NUM_THREADS', '1')

import numpy as np  # noqa: E402

from ludo_policy.oracle import solve  # noqa: E402
from ludo_sim.aod.core import AODCore, Dynamics, EnvConfig  # noqa: E402
from ludo_sim.aod.gym_env import LudoAODEnv  # noqa: E402
from ludo_sim.aod.observation import ObservationConfig  # noqa: E402
from ludo_sim.aod.tables import synthetic_tables  # noqa: E402
from ludo_sim.aod.vector_env import VectorAODEnv  # noqa: E402
from ludo_sim.grid import PAPER_GRID  # noqa: E402


def core_rate(tables, config, steps: int, seed: int) -> float:
    core = AODCore(tables, config, seed=seed)
    actions = np.random.default_rng(seed).integers(0, config.num_actions, size=steps).tolist()
    core.reset()
    start = time.perf_counter()
    for a in actions:
        if core.step(a).terminated:
            core.reset()
    return steps / (time.perf_counter() - start)


def gym_rate(tables, config, steps: int, seed: int) -> float:
    env = LudoAODEnv(tables, config, seed=seed)
    actions = np.random.default_rng(seed).integers(0, config.num_actions, size=steps).tolist()
    env.reset(seed=seed)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, _, _ = env.step(a)
        if terminated:
            env.reset()
    return steps / (time.perf_counter() - start)


def vector_rate(
    tables,
    config,
    batch: int,
    iters: int,
    seed: int,
    observe: bool,
    feature_dtype: str = 'float32',
) -> float:
    venv = VectorAODEnv(
        tables, batch, config, ObservationConfig(feature_dtype=feature_dtype), seed=seed
    )
    actions = np.random.default_rng(seed).integers(0, config.num_actions, size=(iters, batch))
    venv.reset()
    start = time.perf_counter()
    for a in actions:
        venv.step(a, observe=observe)
    return batch * iters / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        '--envs', type=int, default=120, help='single-target environments in the tables'
    )
    parser.add_argument(
        '--feature-dim', type=int, default=512, help='cached feature width (ResNet18 trunk: 512)'
    )
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    tables = synthetic_tables(PAPER_GRID, args.envs, seed=args.seed, feature_dim=args.feature_dim)
    config = EnvConfig()
    print(
        f'tables: {args.envs} envs x {tables.num_views} views, features {args.feature_dim} x '
        f'float16; T_max {config.t_max}, A {config.max_range}, '
        f'oob {config.oob}; median of {args.repeats}'
    )

    def median(fn) -> float:
        return statistics.median(fn(r) for r in range(args.repeats))

    rows = [
        (
            'core (AODCore.step), single env',
            median(lambda r: core_rate(tables, config, 50_000, r)),
            'steps/s',
        ),
        (
            'gym (LudoAODEnv.step, features obs)',
            median(lambda r: gym_rate(tables, config, 20_000, r)),
            'steps/s',
        ),
    ]
    for batch in (1024, 4096):
        iters = max(20, 400_000 // batch)
        rows.append(
            (
                f'vector B={batch}, no obs',
                median(lambda r: vector_rate(tables, config, batch, iters, r, False)),
                'steps/s',
            )
        )
        for dtype in ('float32', 'float16'):
            rows.append(
                (
                    f'vector B={batch}, {dtype} features obs',
                    median(lambda r: vector_rate(tables, config, batch, iters, r, True, dtype)),
                    'steps/s',
                )
            )

    def oracle_seconds(_r: int) -> float:
        dynamics = Dynamics(tables, config)
        start = time.perf_counter()
        solve(dynamics)
        return time.perf_counter() - start

    rows.append(
        (
            f'oracle solve (N={args.envs}, V={tables.num_views}, T_max {config.t_max})',
            median(oracle_seconds),
            's',
        )
    )
    width = max(len(name) for name, _, _ in rows)
    for name, value, unit in rows:
        shown = f'{value:,.0f}' if unit == 'steps/s' else f'{value:.3f}'
        print(f'{name:<{width}}  {shown:>12} {unit}')


if __name__ == '__main__':
    main()
