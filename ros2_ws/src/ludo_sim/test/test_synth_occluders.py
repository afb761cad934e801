"""Occluder models of the generator (``--occluders``): v1 unchanged, v2 porous and smaller crowns
recorded in the manifest, and what they do to occlusion (issue 20, point 2)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ludo_sim.annotations import MASK_CLASSES
from ludo_sim.layout import EnvId
from ludo_sim.synth import cli as synth_cli
from ludo_sim.synth.presets import DEFAULT_OCCLUDERS, OCCLUDERS, PRESETS, get_preset
from ludo_sim.synth.render import camera_at
from ludo_sim.synth.scene import (
    SCENARIOS,
    Subregion,
    TreeSpec,
    Trial,
    VehicleSpec,
    build_subregion,
    build_trial,
)
from ludo_sim.synth.testing import FOCAL, LIGHT, SMALL_GRID, small_preset
from ludo_sim.synth.world import (
    MANIFEST,
    generate_world,
    generator_fields,
    make_renderer,
    occlusion_stats,
)


def test_named_presets_default_to_v2_and_v1_keeps_the_first_generator() -> None:
    for name, preset in PRESETS.items():
        assert preset.occluders == DEFAULT_OCCLUDERS == 'v2', name
        assert generator_fields(preset)['occluders']['model'] == 'v2', name
        # the old models on demand: the first generator's manifest, byte-identical worlds
        first = get_preset(name, occluders='v1', vehicles='plain')
        assert generator_fields(first) == {}, name
    assert OCCLUDERS['v1'].foliage_extinction == 0.0
    assert OCCLUDERS['v1'].canopy_radius == (2.0, 6.0)
    assert OCCLUDERS['v2'].generator_version == 2 > OCCLUDERS['v1'].generator_version
    with pytest.raises(ValueError, match="occluders 'v9' unknown; known: v1, v2"):
        get_preset('tiny', occluders='v9')


@pytest.mark.parametrize('model', list(OCCLUDERS))
def test_crown_radii_stay_in_the_models_bounds(model: str) -> None:
    lo, hi = OCCLUDERS[model].canopy_radius
    radii = [
        t.radius
        for region in ('1', '2', '7')  # factory, woodland x2: hundreds of trees
        for t in build_subregion(11, region, 1, (lo, hi)).trees
    ]
    assert len(radii) > 100
    assert lo <= min(radii) and max(radii) <= hi
    assert max(radii) - min(radii) > 0.8 * (hi - lo)  # the whole range is drawn


def test_v1_trees_are_the_first_generators() -> None:
    a = build_subregion(3, '4', 1)
    b = build_subregion(3, '4', 1, OCCLUDERS['v1'].canopy_radius)
    assert a.trees == b.trees and a.buildings == b.buildings
    v2 = build_subregion(3, '4', 1, OCCLUDERS['v2'].canopy_radius)
    assert max(t.radius for t in v2.trees) <= 4.0 < max(t.radius for t in a.trees)


def _tree_trial() -> Trial:
    tree = TreeSpec(2.0, 0.0, 3.5, 2.6, 8.0)
    car = VehicleSpec('focus', 0.0, 0.0, 0.0, (0.9, 0.9, 0.88), 0)
    sub = Subregion('9', 1, SCENARIOS['open'], [tree], [], [1, 2, 3, 4])
    return Trial(EnvId('9', 1, 1), sub, [car], [], LIGHT)


VIEWS = [
    (float(x), float(y), z)
    for x in (-200, -80, 0, 80, 200)
    for y in (-120, 0, 120)
    for z in (120.0, 240.0)
]


def test_porous_crowns_open_gaps_thin_at_the_rim_and_keep_mask_and_bbox_consistent() -> None:
    solid = make_renderer(_tree_trial(), 1.0, [0])
    porous = make_renderer(_tree_trial(), 1.0, [0], OCCLUDERS['v2'].foliage_extinction)
    gained = 0
    for xyz in VIEWS:
        a = solid.project(camera_at(*xyz)).render_slice(0, 128, FOCAL)
        view = porous.project(camera_at(*xyz))
        b = view.render_slice(0, 128, FOCAL)
        assert a.silhouette_pixels == b.silhouette_pixels
        assert b.visible_pixels >= a.visible_pixels  # gaps only ever reveal
        gained += b.visible_pixels > a.visible_pixels
        target = b.mask == MASK_CLASSES['target']
        assert int(target.sum()) == b.visible_pixels
        if b.occlusion != 'full':
            ys, xs = np.nonzero(target)
            assert (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1) == b.bbox
        # Beer-Lambert: the gap probability falls with the chord through the crown
        p = view.gap_lut[view.gap_lut > 0]
        assert 0 < p.min() < 0.1 and 0.3 < p.max() <= 1.0
    assert gained >= 5  # the car is seen through the crown from several viewpoints
    # solid crowns have no gaps at all
    assert solid.project(camera_at(*VIEWS[0])).gap_lut is None


def test_porous_rendering_is_deterministic() -> None:
    one = make_renderer(_tree_trial(), 1.0, [0], 0.5).project(camera_at(80.0, 0.0, 120.0))
    two = make_renderer(_tree_trial(), 1.0, [0], 0.5).project(camera_at(80.0, 0.0, 120.0))
    a, b = one.render_slice(0, 128, FOCAL), two.render_slice(0, 128, FOCAL)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.mask, b.mask)


def _shares(occluders: str) -> dict:
    """Occlusion shares of two trials of a woodland region, in memory, every 6th view."""
    from ludo_sim.grid import PAPER_GRID

    preset = get_preset('mini', occluders=occluders)
    anns = []
    for trial_no in (1, 2):
        env = EnvId('2', 1, trial_no)
        classes = ('rav4', 'focus', 'sup', 'verna')
        trial = build_trial(0, env, classes, canopy_radius=preset.canopy_radius)
        r = make_renderer(trial, 1.0, [trial_no], preset.foliage_extinction)
        for idx in range(0, PAPER_GRID.num_views, 6):
            i, j, k = PAPER_GRID.cell_of_index(idx)
            x, y, z = PAPER_GRID.xs[i], PAPER_GRID.ys[j], PAPER_GRID.zs[k]
            view = r.project(camera_at(x, y, z))
            for t in trial.targets:
                s = view.render_slice(t.target_id, 64, FOCAL)
                anns.append(
                    SimpleNamespace(
                        env=env,
                        target_id=t.target_id,
                        rel_x=x,
                        rel_y=y,
                        rel_z=z,
                        occlusion=s.occlusion,
                    )
                )
    return occlusion_stats(anns)


def test_v2_keeps_partial_dominant_and_fewer_views_fully_hidden() -> None:
    v1, v2 = _shares('v1'), _shares('v2')
    s1, s2 = v1['occlusion_share'], v2['occlusion_share']
    assert s2['full'] < s1['full']  # porous, smaller crowns hide fewer targets completely
    assert s2['partial'] > s2['full']  # the paper's Fig. 9: partial occlusion dominates
    assert s2['none'] < 0.8  # a woodland stays occluded (not an open area)
    assert v2['targets_occluded_somewhere'] >= 0.7  # the paper: > 70 % of targets


# the sub-tiny world of test_synth_world: 3 x 3 x 2 views, 32-px slices, two targets
def test_manifest_records_the_generator_version_and_resume_refuses_another(tmp_path: Path) -> None:
    old = tmp_path / 'v1'
    first = small_preset(occluders='v1', vehicles='plain')
    generate_world(old, first, seed=5, workers=1, progress=False, grid=SMALL_GRID)
    m1 = json.loads((old / MANIFEST).read_text())
    assert 'generator_version' not in m1 and 'occluders' not in m1 and 'regions' not in m1
    new = tmp_path / 'v2'
    generate_world(
        new,
        small_preset(occluders='v2', vehicles='plain', regions=('2',)),
        seed=5,
        workers=1,
        progress=False,
        grid=SMALL_GRID,
    )
    m2 = json.loads((new / MANIFEST).read_text())
    assert m2['generator_version'] == 2 and m2['regions'] == ['2']
    assert m2['occluders'] == {
        'model': 'v2',
        'foliage_extinction_per_m': 0.5,
        'leaf_clump_m': 0.4,
        'canopy_radius_m': [1.5, 4.0],
    }
    assert [e['env'] for e in m2['envs']] == ['2-1-1', 'k-1-1']
    # an interrupted v2 world resumes only as v2
    m2['complete'] = False
    m2['identity'] = {
        k: m2[k]
        for k in (
            'preset',
            'seed',
            'slice_size',
            'panorama_size',
            'grid',
            'generator_version',
            'occluders',
            'regions',
        )
    }
    (new / MANIFEST).write_text(json.dumps(m2))
    with pytest.raises(ValueError, match='started with generator_version=2') as refused:
        generate_world(
            new,
            small_preset(occluders='v1', vehicles='plain', regions=('2',)),
            seed=5,
            workers=1,
            progress=False,
            grid=SMALL_GRID,
            resume=True,
        )
    assert 'pass the same options: --occluders v2 --vehicles plain' in str(refused.value)


def test_cli_occluders_and_regions(capsys) -> None:
    import argparse

    p = argparse.ArgumentParser(prog='ludo dataset')
    synth_cli.add_parsers(p.add_subparsers(dest='cmd'))
    args = p.parse_args(['synth', '--out', 'x', '--occluders', 'v2', '--regions', '9,2,4'])
    assert args.occluders == 'v2' and args.regions == ('2', '4', '9')
    assert p.parse_args(['synth', '--out', 'x']).occluders == 'v2'
    assert p.parse_args(['synth', '--out', 'x', '--occluders', 'v1']).occluders == 'v1'
    for bad in ('2,2', 'a', ''):
        with pytest.raises(SystemExit):
            p.parse_args(['synth', '--out', 'x', '--regions', bad])
    assert '--regions' in capsys.readouterr().err
