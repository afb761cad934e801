"""Statistics: trajectory DP against brute force, occlusion shares, image attributes, GSD, CLI."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from ludo_sim.dataset import LudoDataset
from ludo_sim.stats import (
    centre_gsd,
    compute_stats,
    image_attributes,
    occluded_target_share,
    occlusion_by_class,
    patch_attributes,
    trajectory_counts,
    trajectory_table,
)

DIRS = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]


def _brute_force(shape, a, t_max) -> int:
    """Enumerate every trajectory explicitly (start, then up to t_max in-grid moves)."""

    def walk(cell, left):
        total = 1  # stop here (or the step budget is used up)
        if left == 0:
            return total
        for d, r in itertools.product(DIRS, range(1, a + 1)):
            nxt = tuple(c + r * k for c, k in zip(cell, d))
            if all(0 <= v < n for v, n in zip(nxt, shape)):
                total += walk(nxt, left - 1)
        return total

    return sum(walk(c, t_max) for c in itertools.product(*(range(n) for n in shape)))


@pytest.mark.parametrize('shape, a, t', [((4, 3, 2), 2, 3), ((5, 5, 1), 3, 2), ((3, 3, 3), 1, 4)])
def test_dynamic_programme_matches_enumeration(shape, a, t) -> None:
    assert sum(trajectory_counts(shape, a, t)) == _brute_force(shape, a, t)


def test_paper_grid_counts() -> None:
    counts = trajectory_counts((11, 11, 5), 3, 3)
    assert counts[0] == 605
    assert counts[1] == sum(  # one move: per cell the in-grid moves of 1..3 cells in 6 directions
        sum(min(3, c) + min(3, n - 1 - c) for c, n in zip(cell, (11, 11, 5)))
        for cell in itertools.product(range(11), range(11), range(5))
    )
    table = trajectory_table((11, 11, 5), (1, 2, 3), (1, 2, 3))
    assert table['3']['3'] == sum(counts) == 1_645_469
    assert (
        table['1']['1'] < table['2']['1'] < table['3']['1'] and table['3']['1'] < table['3']['2']
    )
    with pytest.raises(ValueError):
        trajectory_counts((3, 3, 3), 0, 2)


def test_occlusion_shares(tree_factory) -> None:
    ds = LudoDataset.open(tree_factory(regions=('1', 'k')))
    occ = occlusion_by_class(ds)
    # the fixture cycles none/partial/full over 18 views (open area not counted)
    assert occ['rav4']['views'] == 18 and occ['rav4']['n_none'] == occ['rav4']['n_full'] == 6
    assert math.isclose(occ['tiger']['partial'], 1 / 3)
    assert occluded_target_share(ds) == 1.0


def test_patch_attributes_known_values() -> None:
    img = np.zeros((4, 4, 3), np.uint8)
    img[:2] = 200  # half grey 200, half black: mean 100, std 100, saturation 0
    assert patch_attributes(img) == (100.0, 100.0, 0.0)
    red = np.zeros((4, 4, 3), np.uint8)
    red[:, :2, 2] = 255  # half pure red (S = 255), half black (S = 0)
    assert patch_attributes(red)[2] == pytest.approx(127.5)


def test_image_attributes_sampled_and_seeded(ludo_tree) -> None:
    ds = LudoDataset.open(ludo_tree)
    a = image_attributes(ds, samples_per_env=5, seed=1)
    assert [e.samples for e in a] == [5, 5] and a == image_attributes(
        ds, samples_per_env=5, seed=1
    )
    assert a != image_attributes(ds, samples_per_env=5, seed=2)
    assert 100 < a[0].mean[0] < 155  # uniform noise images


def test_centre_gsd_estimate_and_manifest(ludo_tree) -> None:
    ds = LudoDataset.open(ludo_tree)
    est = centre_gsd(ds)
    fx = 100 / 0.036 * 64 / 8000
    assert est['min'] == pytest.approx(120 / fx) and est['max'] == pytest.approx(
        math.sqrt(40**2 * 2 + 150**2) / fx
    )
    assert est['source'].startswith('estimate')
    (ludo_tree / 'world.json').write_text(json.dumps({'camera': {'panorama': {'fx': 500.0}}}))
    man = centre_gsd(ds)
    assert (
        man['focal_px'] == 500.0
        and man['min'] == pytest.approx(120 / 500)
        and 'manifest' in man['source']
    )


def test_stats_cli_writes_json_and_plots(ludo_tree, tmp_path, capsys) -> None:
    from ludo_bringup.cli import main as ludo

    out = tmp_path / 'stats'
    assert (
        ludo(
            [
                'dataset',
                'stats',
                str(ludo_tree),
                '--out',
                str(out),
                '--samples-per-env',
                '3',
                '--max-step',
                '3',
                '--max-steps',
                '3',
                '--no-progress',
            ]
        )
        == 0
    )
    doc = json.loads((out / 'stats.json').read_text())
    assert doc['trajectories']['A3_T3'] == sum(trajectory_counts((3, 3, 2), 3, 3))
    assert len(doc['image_attributes']['envs']) == 2 and 'values' not in doc['centre_gsd']
    for name in ('occlusion_by_class', 'image_attributes', 'trajectories', 'centre_gsd'):
        assert (out / f'{name}.png').stat().st_size > 1000
    assert 'trajectories per environment with A = T_max = 3' in capsys.readouterr().out
    assert compute_stats(LudoDataset.open(ludo_tree), samples_per_env=3)['grid_shape'] == [3, 3, 2]
