"""Vehicle models of the generator (``--vehicles``): 'plain' unchanged, 'detailed' (generator
version 3) gives each model components in every third of its body (issue 20, point 2)."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest

from ludo_msgs_py.classes import CLASS_KEYS, by_key
from ludo_sim.annotations import MASK_CLASSES
from ludo_sim.layout import EnvId
from ludo_sim.synth import cli as synth_cli
from ludo_sim.synth.meshes import VEHICLE_DETAILS, vehicle_mesh
from ludo_sim.synth.presets import DEFAULT_VEHICLES, PRESETS, VEHICLE_MODELS, get_preset
from ludo_sim.synth.render import camera_at
from ludo_sim.synth.scene import (
    SCENARIOS,
    Subregion,
    Trial,
    VehicleSpec,
    trial_meshes,
)
from ludo_sim.synth.testing import FOCAL, LIGHT, SMALL_GRID, small_preset
from ludo_sim.synth.world import MANIFEST, generate_world, generator_fields, make_renderer

# pairs whose plain meshes differ least (the clear-view confusions of the plain worlds)
TWINS = (
    ('rav4', 'carens'),
    ('atsl', 'sagitar'),
    ('verna', 'focus'),
    ('sup', 'tiger'),
    ('sup', 'rich'),
)


@functools.lru_cache(maxsize=None)  # the twins tests share their renders
def _nadir(key: str, vehicles: str) -> tuple[np.ndarray, np.ndarray]:
    """A car heading north seen straight down from 120 m: (grey image, target mask)."""
    car = VehicleSpec(key, 0.0, 0.0, 0.0, (0.9, 0.9, 0.88), 0)
    sub = Subregion('9', 1, SCENARIOS['open'], [], [], [1, 2, 3, 4])
    trial = Trial(EnvId('9', 1, 1), sub, [car], [], LIGHT, vehicles)
    view = make_renderer(trial, 1.0, [0]).project(camera_at(0.0, 0.0, 120.0))
    s = view.render_slice(0, 128, FOCAL)
    return s.rgb.astype(np.float64).mean(axis=2), s.mask == MASK_CLASSES['target']


def test_named_presets_are_detailed_and_every_model_has_details() -> None:
    assert all(p.vehicles == DEFAULT_VEHICLES == 'detailed' for p in PRESETS.values())
    assert VEHICLE_MODELS == {'plain': 1, 'detailed': 3}
    assert set(VEHICLE_DETAILS) == set(CLASS_KEYS)
    with pytest.raises(ValueError, match="vehicles 'shiny' unknown; known: plain, detailed"):
        get_preset('tiny', vehicles='shiny')
    preset = get_preset('tiny', vehicles='detailed')
    assert preset.generator_version == 3
    assert generator_fields(preset)['vehicles']['model'] == 'detailed'
    assert generator_fields(get_preset('tiny', vehicles='plain'))['generator_version'] == 2
    assert 'vehicles' not in generator_fields(get_preset('tiny', vehicles='plain'))


@pytest.mark.parametrize('key', CLASS_KEYS)
def test_detailed_vehicles_keep_their_footprint_and_add_components(key: str) -> None:
    plain, detailed = vehicle_mesh(key), vehicle_mesh(key, detailed=True)
    assert len(detailed.faces) > len(plain.faces)
    vc = by_key(key)
    v = detailed.vertex_array()
    # placement, collisions and the annotations' boxes use the spec-sheet footprint
    assert np.abs(v[:, 0]).max() <= vc.length_m / 2 + 1e-9
    assert np.abs(v[:, 1]).max() <= vc.width_m / 2 + 1e-9
    assert v[:, 2].max() <= vc.height_m + 0.12  # roof bars and spoilers sit low
    # a plain trial builds the same meshes as before the option existed
    car = VehicleSpec(key, 0.0, 0.0, 0.0, (0.9, 0.9, 0.88), 0)
    sub = Subregion('9', 1, SCENARIOS['open'], [], [], [1, 2, 3, 4])
    ((mesh, _, _),) = trial_meshes(Trial(EnvId('9', 1, 1), sub, [car], [], LIGHT))
    np.testing.assert_array_equal(mesh.vertex_array(), plain.transformed(0, 0, 0).vertex_array())


@pytest.mark.parametrize('a,b', TWINS)
def test_twins_differ_at_the_front_end_and_at_the_rear_end(a: str, b: str) -> None:
    """Either end of a detailed car alone tells twins apart far better than the plain ones."""

    def ends(key: str, vehicles: str) -> tuple[np.ndarray, np.ndarray]:
        img, mask = _nadir(key, vehicles)
        rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
        body = img[:, cols.min() : cols.max() + 1]
        n = (rows.max() - rows.min()) // 4  # a quarter of the length (heading north: front up)
        return body[rows.min() : rows.min() + n], body[rows.max() + 1 - n : rows.max() + 1]

    def difference(vehicles: str) -> np.ndarray:
        (fa, ra), (fb, rb) = ends(a, vehicles), ends(b, vehicles)
        w = min(fa.shape[1], fb.shape[1])
        return np.array([np.abs(x[:, :w] - y[:, :w]).mean() for x, y in ((fa, fb), (ra, rb))])

    plain, detailed = difference('plain'), difference('detailed')
    # mean grey-level difference of the twins' front quarters and of their rear quarters
    assert (detailed > 25.0).all() and (detailed > plain + 10.0).all(), (plain, detailed)


@pytest.mark.integration  # generates a (sub-tiny) world
def test_manifest_records_the_vehicle_model_and_resume_refuses_another(tmp_path: Path) -> None:
    out = tmp_path / 'v3'
    generate_world(
        out, small_preset(vehicles='detailed'), seed=5, workers=1, progress=False, grid=SMALL_GRID
    )
    m = json.loads((out / MANIFEST).read_text())
    assert m['generator_version'] == 3 and m['vehicles']['model'] == 'detailed'
    m['complete'] = False
    m['identity'] = {
        k: m[k]
        for k in ('preset', 'seed', 'slice_size', 'panorama_size', 'grid', 'generator_version')
    } | {'vehicles': m['vehicles']}
    (out / MANIFEST).write_text(json.dumps(m))
    with pytest.raises(ValueError, match='started with'):
        generate_world(
            out, small_preset(), seed=5, workers=1, progress=False, grid=SMALL_GRID, resume=True
        )


def test_cli_vehicles() -> None:
    import argparse

    p = argparse.ArgumentParser(prog='ludo dataset')
    synth_cli.add_parsers(p.add_subparsers(dest='cmd'))
    assert p.parse_args(['synth', '--out', 'x']).vehicles == 'detailed'
    assert p.parse_args(['synth', '--out', 'x', '--vehicles', 'plain']).vehicles == 'plain'
    with pytest.raises(SystemExit):
        p.parse_args(['synth', '--out', 'x', '--vehicles', 'v3'])
