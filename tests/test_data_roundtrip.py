"""Acceptance: generator -> files -> reader. A `tiny` synthetic world passes `ludo dataset check`,
has 605 viewpoints per trial, all 10 classes and every occlusion level, and every field the
generator wrote is what the reader returns."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ludo_bringup.cli import main as ludo
from ludo_msgs_py.classes import CLASS_KEYS
from ludo_sim.annotations import OCCLUSION_LEVELS, read_panorama_annotation
from ludo_sim.dataset import LudoDataset
from ludo_sim.grid import PAPER_GRID
from ludo_sim.splits import make_split

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def world(tiny_world):
    """The tiny world (seed 0, the paper's grid), generated once per test run (conftest.py)."""
    return tiny_world


@pytest.fixture(scope='module')
def ds(world, tmp_path_factory: pytest.TempPathFactory) -> LudoDataset:
    # opened once for the module (indexing 12 100 slices took ~4 s per test); the tests only read
    return LudoDataset.open(world[0], tmp_path_factory.mktemp('index') / 'index.pkl')


def test_check_passes(world, capsys) -> None:
    assert ludo(['dataset', 'check', str(world[0]), '--no-progress', '--no-cache']) == 0, (
        capsys.readouterr().out
    )


def test_counts_grid_classes_occlusion(ds: LudoDataset, world) -> None:
    _, summary = world
    assert ds.problems == []
    assert ds.grid == PAPER_GRID
    for env in ds.all_env_ids:
        for t in ds.targets(env):
            assert len(t.views) == 605 and t.num_present == 605, t.name
    classes = {t.class_key for t in ds.single_target_envs(include_open_area=True)}
    assert classes == set(CLASS_KEYS)
    levels = {v.occlusion for v in ds.iter_views()}
    assert levels == set(OCCLUSION_LEVELS)
    manifest = summary.manifest
    assert len(ds.env_ids) == manifest['counts']['multi_target_envs']
    assert len(ds.open_area_envs) == manifest['counts']['open_area_envs']
    # synth = info
    assert ds.summary()['single_target_envs'] == manifest['counts']['single_target_envs']
    assert (
        sum(t.num_present for t in ds.single_target_envs(include_open_area=True))
        == manifest['counts']['slices']
    )
    assert ds.num_panoramas == manifest['counts']['panoramas']
    split = make_split(ds.all_env_ids, 'trial')
    assert split.open_area == tuple(ds.open_area_envs) and not set(split.open_area) & set(
        split.train + split.test
    )


def test_every_written_field_is_read_back(ds: LudoDataset, world) -> None:
    _, summary = world
    read = {
        (v.env, v.class_key, v.target_id, v.rel_x, v.rel_y, v.rel_z): v
        for t in ds.single_target_envs(include_open_area=True)
        for v in t.present()
    }
    assert len(read) == len(summary.annotations)
    for written in summary.annotations:
        got = read[
            (
                written.env,
                written.class_key,
                written.target_id,
                written.rel_x,
                written.rel_y,
                written.rel_z,
            )
        ]
        assert got == written, (written, got)
        assert ds.slice_image_path(got).exists() and ds.mask_path(got).exists()


def test_panoramas_fly_datas_and_origins_agree(ds: LudoDataset, world) -> None:
    root, summary = world
    origins = {e['env']: e['origin'] for e in summary.manifest['envs']}
    for env in ds.all_env_ids:
        assert ds.origin(env) == pytest.approx(origins[str(env)])
        for z in ds.grid.zs:
            fly = {r.stem: r for r in ds.fly_records(env, z)}
            assert len(fly) == 121
            for cell in (
                (0, 0, ds.grid.zs.index(z)),
                (5, 5, ds.grid.zs.index(z)),
                (10, 3, ds.grid.zs.index(z)),
            ):
                pano = ds.panorama(env, cell)
                twin = root / pano.image_path.replace('/datas/', '/temp/').replace('.jpg', '.json')
                assert read_panorama_annotation(twin) == pano
                r = fly[pano.stem]
                assert (r.lat, r.lon, r.alt, r.yaw, r.pitch) == (
                    pano.uav_lat,
                    pano.uav_lon,
                    pano.uav_alt,
                    pano.camera_azimuth,
                    pano.camera_pitch,
                )
                assert (root / pano.image_path).exists()
                ids = {o.target_id for o in pano.objects}
                assert ids == {t.target_id for t in ds.targets(env)}


def test_stats_on_the_world(ds: LudoDataset, world, tmp_path: Path) -> None:
    from ludo_sim.stats import compute_stats, write_plots, write_stats

    stats = compute_stats(
        ds, samples_per_env=4, max_step_range=(1, 2, 3), max_steps_range=(1, 2, 3)
    )
    assert stats['trajectories']['A3_T3'] == 1_645_469
    assert 'manifest' in stats['centre_gsd']['source']
    occ = stats['occlusion_by_class']
    assert all(abs(sum(occ[k][lvl] for lvl in OCCLUSION_LEVELS) - 1) < 1e-9 for k in occ)
    write_stats(stats, tmp_path)
    assert len(write_plots(stats, tmp_path)) == 4
    assert json.loads((tmp_path / 'stats.json').read_text())['grid_shape'] == [11, 11, 5]
