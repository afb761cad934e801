"""Synthetic world generator speed: slices per second, all-in and render-only.

All-in = one full height layer of one trial written to disk exactly as `ludo dataset synth`
does (121 viewpoints: panorama + infrared + their annotations, and per target the slice PNG,
mask PNG and XML), on one core. Render-only = ``render_slice`` alone on a fixed set of views.
Prints medians over ``--runs`` runs; the scene set-up (mesh building, ground texture) is timed
separately because a worker pays it once per trial.

    scripts/ros-env .venv/bin/python bench/bench_synth.py            # 128 px and 300 px
    scripts/ros-env .venv/bin/python bench/bench_synth.py --sizes 128 --runs 5
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import cv2

from ludo_sim.grid import PAPER_GRID
from ludo_sim.synth.presets import get_preset
from ludo_sim.synth.render import camera_at
from ludo_sim.synth.world import _CACHE, _renderer, plan_envs, render_layer


def bench(size: int, runs: int, seed: int) -> dict[str, float]:
    preset = get_preset('mini', slice_size=size)
    env, classes = plan_envs(preset)[0]
    setup = []
    for _ in range(runs):
        _CACHE.clear()
        t0 = time.perf_counter()
        _renderer(seed, preset, env, classes)
        setup.append(time.perf_counter() - t0)
    trial, renderer = _renderer(seed, preset, env, classes)
    n_targets = len(trial.targets)

    layer, layer_cpu = [], []
    for _ in range(runs):
        out = Path(tempfile.mkdtemp(prefix='bench_synth_'))
        try:
            t0, c0 = time.perf_counter(), time.process_time()
            anns = render_layer((str(out), preset, seed, env, classes, 0, PAPER_GRID))
            layer.append(time.perf_counter() - t0)
            layer_cpu.append(time.process_time() - c0)
        finally:
            shutil.rmtree(out, ignore_errors=True)
    n_slices = len(anns)

    views = [
        camera_at(x, y, z)
        for z in PAPER_GRID.zs[::2]
        for y in PAPER_GRID.ys[::5]
        for x in PAPER_GRID.xs[::5]
    ]
    projections = [renderer.project(c) for c in views]
    render = []
    for _ in range(runs):
        t0 = time.perf_counter()
        for v in projections:
            for tid in range(n_targets):
                v.render_slice(tid, size, preset.slice_focal)
        render.append((time.perf_counter() - t0) / (len(projections) * n_targets))
    project = []
    for _ in range(runs):
        t0 = time.perf_counter()
        for c in views:
            renderer.project(c)
        project.append((time.perf_counter() - t0) / len(views))
    layer_s = statistics.median(layer)
    return {
        'slice_px': size,
        'targets': n_targets,
        'faces': len(renderer.s.face_obj),
        'setup_s': statistics.median(setup),
        'layer_s': layer_s,
        'slices_per_s_all_in': n_slices / layer_s,
        'ms_per_slice_all_in': 1000 * layer_s / n_slices,
        'cpu_ms_per_slice_all_in': 1000 * statistics.median(layer_cpu) / n_slices,
        'ms_per_slice_render_only': 1000 * statistics.median(render),
        'ms_per_view_projection': 1000 * statistics.median(project),
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        '--sizes',
        type=int,
        nargs='+',
        default=[128, 300],
        help='slice sizes in px (default: 128 300)',
    )
    ap.add_argument(
        '--runs',
        type=int,
        default=3,
        help='runs per measurement; medians are printed (default: 3)',
    )
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    print(
        'synthetic world generator, one core, '
        'env 1-1-1 of the mini preset, layer z=120 m (121 views)'
    )
    results = {}
    for size in args.sizes:
        r = results[size] = bench(size, args.runs, args.seed)
        print(
            f"{r['slice_px']:4d} px: {r['slices_per_s_all_in']:7.1f} slices/s all-in "
            f"({r['ms_per_slice_all_in']:.2f} ms/slice wall, {r['cpu_ms_per_slice_all_in']:.2f} "
            f"ms CPU, incl. its share of panoramas and files; layer of {r['targets']} targets "
            f"{r['layer_s']:.2f} s) | render only {r['ms_per_slice_render_only']:.2f} ms/slice | "
            f"projection {r['ms_per_view_projection']:.2f} ms/view | trial set-up "
            f"{r['setup_s']:.2f} s ({r['faces']} faces)"
        )
    # what the mini preset costs on 2 cores, from the all-in figure
    mini = get_preset('mini')
    slices = sum(len(c) for _, c in plan_envs(mini)) * PAPER_GRID.num_views
    per = (results.get(mini.slice_size) or bench(mini.slice_size, 1, args.seed))[
        'cpu_ms_per_slice_all_in'
    ]
    print(
        f'mini preset estimate: {slices} slices x {per:.2f} CPU ms / 2 cores = '
        f'{slices * per / 2000 / 60:.1f} min (excluding per-trial set-up; '
        'wall time grows with other load on the machine)'
    )


if __name__ == '__main__':
    main()
