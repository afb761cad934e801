"""Dataset statistics of paper Sec. III-E: occlusion per class (Fig. 9), image attributes per
environment (Fig. 10), centre GSD range, and the simulated trajectory count (Fig. 8).

Only ``image_attributes`` reads images (a seeded sample of slices per environment); the rest works
on the index.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ludo_msgs_py.classes import CLASS_KEYS
from ludo_sim.annotations import OCCLUSION_LEVELS
from ludo_sim.dataset import LudoDataset, TargetEnv

# Centre-GSD estimate without a world manifest: the paper's camera gives 0.036 m/px at 100 m on
# 8000 px wide panoramas, i.e. a focal length of 100 / 0.036 = 2778 px at that width; a reduced
# panorama scales it by width / 8000. The GSD at the image centre is slant range / focal length.
PAPER_GSD_AT_100M = 0.036
PAPER_PANORAMA_WIDTH = 8000
MANIFEST_NAMES = ('world.json', 'manifest.json', 'world_manifest.json')


# ---------------------------------------------------------------------------------------------
# Fig. 8: trajectory count by dynamic programming


def trajectory_counts(shape: Sequence[int], max_step: int, max_steps: int) -> list[int]:
    """Number of feasible trajectories with exactly L = 0..max_steps moves, summed over start
    views.

    A move goes 1..max_step cells in one of the 6 axis directions and must stay in the grid;
    a trajectory ends by stopping (any time, also before the first move) or after max_steps moves.
    ``f_L(c)`` = number of L-move paths starting at c, ``f_L(c) = sum over moves m of f_{L-1}(c +
    m)``. Python ints: exact for any size.
    """
    if max_step < 1 or max_steps < 0:
        raise ValueError(f'need max_step >= 1 and max_steps >= 0, got {max_step}, {max_steps}')
    f = np.ones(tuple(shape), dtype=object)
    counts = [int(f.sum())]
    for _ in range(max_steps):
        nxt = np.zeros_like(f)
        for axis in range(len(shape)):
            n = shape[axis]
            for r in range(1, min(max_step, n - 1) + 1):
                src = [slice(None)] * len(shape)
                dst = [slice(None)] * len(shape)
                # move +r: from cell c (index < n - r) to c + r
                dst[axis], src[axis] = slice(0, n - r), slice(r, n)
                nxt[tuple(dst)] += f[tuple(src)]
                # move -r
                dst[axis], src[axis] = slice(r, n), slice(0, n - r)
                nxt[tuple(dst)] += f[tuple(src)]
        f = nxt
        counts.append(int(f.sum()))
    return counts


def trajectory_table(
    shape: Sequence[int],
    max_steps_range: Sequence[int] = (1, 2, 3, 4, 5),
    max_step_range: Sequence[int] = (1, 2, 3, 4, 5),
    progress: bool = False,
) -> dict[str, dict[str, int]]:
    """{A: {T_max: trajectories with up to T_max moves (stops included)}} for one environment."""
    table: dict[str, dict[str, int]] = {}
    steps = list(max_step_range)
    if progress:
        from tqdm import tqdm

        steps = tqdm(
            steps, desc='trajectory table (A values)', unit='A', file=sys.stderr, leave=False
        )
    for a in steps:
        counts = trajectory_counts(shape, a, max(max_steps_range))
        table[str(a)] = {str(t): sum(counts[: t + 1]) for t in max_steps_range}
    return table


# ---------------------------------------------------------------------------------------------
# Fig. 9: occlusion share per class


def occlusion_by_class(ds: LudoDataset) -> dict[str, dict[str, float]]:
    """Per class: view counts and shares of none/partial/full
    over the AOD envs (open area excluded)."""
    counts = {k: dict.fromkeys(OCCLUSION_LEVELS, 0) for k in CLASS_KEYS}
    for v in ds.iter_views():
        counts[v.class_key][v.occlusion] += 1
    out: dict[str, dict[str, float]] = {}
    for key, c in counts.items():
        total = sum(c.values())
        if total:
            out[key] = {
                **{f'n_{lvl}': c[lvl] for lvl in OCCLUSION_LEVELS},
                'views': total,
                **{lvl: c[lvl] / total for lvl in OCCLUSION_LEVELS},
            }
    return out


def occluded_target_share(ds: LudoDataset) -> float:
    """Share of single-target envs whose target is occluded (partial or full) in some view."""
    targets = ds.single_target_envs()
    if not targets:
        return math.nan
    return sum(any(v.occlusion != 'none' for v in t.present()) for t in targets) / len(targets)


# ---------------------------------------------------------------------------------------------
# Fig. 10: brightness / contrast / saturation per environment


def patch_attributes(image_bgr: np.ndarray) -> tuple[float, float, float]:
    """(brightness = grey mean, contrast = grey std, saturation = std of the HSV S channel)."""
    import cv2

    grey = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY).astype(np.float64)
    sat = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)[:, :, 1].astype(np.float64)
    return float(grey.mean()), float(grey.std()), float(sat.std())


@dataclass(frozen=True)
class EnvAttributes:
    name: str  # '<env>/<target id>'
    samples: int
    # brightness, contrast, saturation averaged over the sampled views
    mean: tuple[float, float, float]
    std: tuple[float, float, float]  # their standard deviation over the sampled views


def image_attributes(
    ds: LudoDataset,
    samples_per_env: int = 16,
    seed: int = 0,
    progress: bool = False,
    targets: Sequence[TargetEnv] | None = None,
) -> list[EnvAttributes]:
    """Per single-target env, attributes of a seeded random sample of its slices (all if fewer)."""
    import cv2

    rng = np.random.default_rng(seed)
    targets = ds.single_target_envs() if targets is None else targets
    todo = []
    for t in targets:
        views = list(t.present())
        if len(views) > samples_per_env:
            views = [
                views[i] for i in sorted(rng.choice(len(views), samples_per_env, replace=False))
            ]
        todo.append((t, views))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=sum(len(v) for _, v in todo),
            desc='image attributes',
            unit='img',
            file=sys.stderr,
            leave=False,
        )
    out = []
    for t, views in todo:
        rows = []
        for v in views:
            img = cv2.imread(str(ds.slice_image_path(v)), cv2.IMREAD_COLOR)
            if bar is not None:
                bar.update()
            if img is None:
                continue  # missing/corrupt images are `ludo dataset check`'s business
            rows.append(patch_attributes(img))
        if rows:
            a = np.asarray(rows)
            out.append(
                EnvAttributes(
                    t.name, len(rows), tuple(map(float, a.mean(0))), tuple(map(float, a.std(0)))
                )
            )
    if bar is not None:
        bar.close()
    return out


# ---------------------------------------------------------------------------------------------
# centre GSD


def load_manifest(root: Path) -> dict | None:
    for name in MANIFEST_NAMES:
        path = Path(root) / name
        if path.exists():
            try:
                return json.loads(path.read_text(encoding='utf-8'))
            except ValueError as exc:
                raise ValueError(f'{path}: malformed JSON ({exc})') from None
    return None


def _find_number(doc: object, names: Sequence[str]) -> float | None:
    """First numeric value under any of ``names`` anywhere in a nested manifest."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            if k in names and isinstance(v, (int, float)) and not isinstance(v, bool):
                return float(v)
        for v in doc.values():
            found = _find_number(v, names)
            if found is not None:
                return found
    return None


def panorama_focal_px(ds: LudoDataset) -> tuple[float | None, str]:
    """Panorama focal length in pixels and where it came from (manifest, else the paper
    estimate)."""
    width = None
    for env in ds.all_env_ids:
        pano = ds.panorama(env, ds.grid.cell_of_index(0))
        if pano is not None:
            width = pano.image_width
            break
    manifest = load_manifest(ds.root)
    if manifest is not None:
        fx = _find_number(
            manifest, ('panorama_fx', 'panorama_focal_px', 'fx', 'focal_px', 'focal_length_px')
        )
        if fx is not None:
            return fx, 'world manifest (focal length in px)'
        hfov = _find_number(
            manifest, ('panorama_hfov_deg', 'hfov_deg', 'horizontal_fov_deg', 'fov_deg')
        )
        mw = _find_number(manifest, ('panorama_width',)) or width
        if hfov is not None and mw:
            return mw / (
                2.0 * math.tan(math.radians(hfov) / 2.0)
            ), 'world manifest (horizontal FOV)'
    if width is None:
        return None, 'no panorama annotation found'
    return (
        (100.0 / PAPER_GSD_AT_100M) * width / PAPER_PANORAMA_WIDTH,
        f'estimate: paper camera ({PAPER_GSD_AT_100M} m/px at 100 m on {PAPER_PANORAMA_WIDTH} px) '
        f'scaled to {width} px',
    )


def centre_gsd(ds: LudoDataset) -> dict:
    """GSD at the panorama centre for every grid viewpoint:
    slant range to the centre / focal px."""
    fx, source = panorama_focal_px(ds)
    if fx is None:
        return {'source': source}
    gsd = np.array(
        [
            math.sqrt(x * x + y * y + z * z) / fx
            for x, y, z in map(ds.grid.position, ds.grid.cells())
        ]
    )
    return {
        'source': source,
        'focal_px': fx,
        'min': float(gsd.min()),
        'max': float(gsd.max()),
        'mean': float(gsd.mean()),
        'median': float(np.median(gsd)),
        'values': [float(v) for v in gsd],
    }


# ---------------------------------------------------------------------------------------------


def compute_stats(
    ds: LudoDataset,
    samples_per_env: int = 16,
    seed: int = 0,
    progress: bool = False,
    max_step_range: Sequence[int] = (1, 2, 3, 4, 5),
    max_steps_range: Sequence[int] = (1, 2, 3, 4, 5),
) -> dict:
    attrs = image_attributes(ds, samples_per_env, seed, progress)
    table = trajectory_table(ds.grid.shape, max_steps_range, max_step_range, progress)
    a3t3 = table.get('3', {}).get('3')
    return {
        'root': str(ds.root),
        'grid_shape': list(ds.grid.shape),
        'occlusion_by_class': occlusion_by_class(ds),
        'occluded_target_share': occluded_target_share(ds),
        'image_attributes': {
            'samples_per_env': samples_per_env,
            'seed': seed,
            'attributes': ['brightness', 'contrast', 'saturation'],
            'envs': [
                {'name': a.name, 'samples': a.samples, 'mean': list(a.mean), 'std': list(a.std)}
                for a in attrs
            ],
        },
        'centre_gsd': centre_gsd(ds),
        'trajectories': {
            'rule': 'moves of 1..A cells in 6 directions inside the grid or stop, up to '
            'T_max moves, summed over all start views (zero-move trajectories included)',
            'table': table,
            'A3_T3': a3t3,
        },
    }


def write_plots(stats: dict, out_dir: Path) -> list[Path]:
    """PNG plots of Fig. 8, 9, 10 and the GSD histogram (matplotlib Agg)."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    written = []

    occ = stats['occlusion_by_class']
    if occ:
        fig, ax = plt.subplots(figsize=(8, 4))
        keys = list(occ)
        bottom = np.zeros(len(keys))
        for lvl, colour in zip(OCCLUSION_LEVELS, ('tab:green', 'tab:orange', 'tab:red')):
            vals = np.array([occ[k][lvl] for k in keys])
            ax.bar(keys, vals, bottom=bottom, label=lvl, color=colour)
            bottom += vals
        ax.set_ylabel('share of views')
        ax.set_title('Occlusion per class')
        ax.legend(loc='upper left', bbox_to_anchor=(1.0, 1.0))
        written.append(_save(fig, out_dir / 'occlusion_by_class.png'))

    envs = stats['image_attributes']['envs']
    if envs:
        fig = plt.figure(figsize=(10, 4.5))
        for n, (field, title) in enumerate(
            (('mean', '(a) per-environment mean'), ('std', '(b) per-environment std'))
        ):
            ax = fig.add_subplot(1, 2, n + 1, projection='3d')
            a = np.array([e[field] for e in envs])
            ax.scatter(a[:, 0], a[:, 1], a[:, 2], s=8)
            ax.set_xlabel('brightness')
            ax.set_ylabel('contrast')
            ax.set_zlabel('saturation')
            ax.set_title(title)
        written.append(_save(fig, out_dir / 'image_attributes.png'))

    table = stats['trajectories']['table']
    fig, ax = plt.subplots(figsize=(6, 4))
    for a, row in table.items():
        ax.plot([int(t) for t in row], list(row.values()), marker='o', label=f'A = {a}')
    ax.set_yscale('log')
    ax.set_xlabel('maximum steps T_max')
    ax.set_ylabel('trajectories per environment')
    ax.legend()
    ax.grid(True, which='both', alpha=0.3)
    written.append(_save(fig, out_dir / 'trajectories.png'))

    gsd = stats['centre_gsd']
    if 'values' in gsd:
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.hist(gsd['values'], bins=30)
        ax.set_xlabel('centre GSD (m/px)')
        ax.set_ylabel('viewpoints')
        ax.set_title(f'median {gsd["median"]:.3f} m/px')
        written.append(_save(fig, out_dir / 'centre_gsd.png'))
    return written


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_stats(stats: dict, out_dir: Path) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / 'stats.json'
    slim = json.loads(json.dumps(stats))
    slim['centre_gsd'].pop('values', None)  # per-view values only feed the histogram
    path.write_text(json.dumps(slim, indent=2) + '\n', encoding='utf-8')
    return path
