"""The cost of not cheating (issue 24, item 4): the policy table on annotation boxes beside
detector boxes, paired on the same episodes.

For every row (a trained policy run per seed, or a reference method) and seed, ``ludo policy
eval`` runs on the test part of the annotation cache (``--annotations ART``) and of the
detector-box cache ``ludo detector cache`` wrote (``--detector-boxes OUT``), with the same
evaluation seed, so both see the same start views. Printed: mean +- 95 % CI over seeds
(``ludo_policy.compare.mean_ci``) of return, recognition, strict recognition, the share of
episodes whose final view had no detection at the target (``lost.npy``), and the paired
difference detector - annotation of the return and of strict recognition.

    scripts/ros-env .venv/bin/python bench/bench_detector_boxes.py \
        --annotations /work/art/a1L --detector-boxes /work/art/det24 \
        --policy '/work/runs/a-1L/wmpl+fb+th128-s{seed}' --seeds 0-4 --seed-offset 100 \
        --out /work/res/det24
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from ludo_perception.detector_cache import LOST_FILE, lost_share
from ludo_policy.compare import mean_ci
from ludo_sim.artifacts import cache_part_dir

LUDO = Path(sys.executable).with_name('ludo')
REFERENCES = ('passive', 'confident-stop', 'clear-view')


def evaluate(row: str, seed: int, args: argparse.Namespace, art: Path, out: Path) -> dict:
    """``ludo policy eval`` of one row at one seed on one cache (cached in ``out``)."""
    path = out / f'{row.replace("/", "_")}-s{seed}.json'
    if not path.is_file():
        what = (
            ['--policy', args.policy.format(seed=seed)] if row == 'learned' else ['--method', row]
        )
        argv = [str(LUDO), 'policy', 'eval', *what, '--artifacts', str(art), '--split', '1']
        argv += ['--parts', 'test', '--episodes', str(args.episodes)]
        argv += ['--seed', str(args.seed_offset + seed), '--records', '--json', str(path)]
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    return json.loads(path.read_text())['test']


def fmt(values: list[float]) -> str:
    mean, ci = mean_ci(values)
    return f'{mean:.3f}' + ('' if ci is None else f' ± {ci:.3f}')


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--annotations', type=Path, required=True, help='ART with the annotation cache')
    p.add_argument('--detector-boxes', type=Path, required=True, help='OUT of ludo detector cache')
    p.add_argument('--policy', required=True, help='run directory pattern with {seed}')
    p.add_argument('--seeds', default='0-4', help='a-b: the policy seeds')
    p.add_argument('--seed-offset', type=int, default=100, help='evaluation seed = offset + seed')
    p.add_argument('--episodes', type=int, default=3000)
    p.add_argument('--out', type=Path, required=True, help='where the eval JSONs go')
    args = p.parse_args()
    lo, _, hi = args.seeds.partition('-')
    seeds = list(range(int(lo), int(hi or lo) + 1))
    lost = np.load(cache_part_dir(args.detector_boxes, 1, 'test') / LOST_FILE)
    print(
        '| row | boxes | return | recognition | strict recognition | target lost at the final '
        'view | paired det − ann: return / strict |'
    )
    print('|---|---|---|---|---|---|---|')
    for row in ('learned', *REFERENCES):
        got = {}
        for boxes, art in (('annotations', args.annotations), ('detector', args.detector_boxes)):
            out = args.out / boxes
            out.mkdir(parents=True, exist_ok=True)
            got[boxes] = [evaluate(row, s, args, art, out) for s in seeds]
        for boxes, runs in got.items():
            cells = [
                fmt([r[k] for r in runs])
                for k in ('return', 'recognition_rate', 'strict_recognition_rate')
            ]
            lost_cell = (
                '—'
                if boxes == 'annotations'
                else fmt([lost_share(r['records'], lost) for r in runs])
            )
            paired = (
                ''
                if boxes == 'annotations'
                else ' / '.join(
                    fmt([d[k] - a[k] for d, a in zip(runs, got['annotations'])])
                    for k in ('return', 'strict_recognition_rate')
                )
            )
            print(f'| {row} | {boxes} | ' + ' | '.join(cells) + f' | {lost_cell} | {paired} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
