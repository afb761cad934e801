"""World writer: layout, determinism, manifest,
CLI errors (on a sub-tiny grid), full tiny (slow)."""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import pytest

from ludo_msgs_py.classes import CLASS_KEYS
from ludo_sim.annotations import (
    OCCLUSION_LEVELS,
    read_fly_datas,
    read_panorama_annotation,
    read_slice_annotation,
)
from ludo_sim.geodesy import GeoOrigin
from ludo_sim.grid import GridSpec
from ludo_sim.layout import EnvId, height_dir, parse_stem
from ludo_sim.synth import cli as synth_cli
from ludo_sim.synth.presets import get_preset
from ludo_sim.synth.world import MANIFEST, generate_world, subregion_origin, trial_classes

SMALL_GRID = GridSpec.regular(3, 3, 2, spacing_xy=100.0)
SMALL = get_preset(
    'tiny',
    slice_size=32,
    panorama_size=(48, 36),
    targets=2,
    trials=1,
    open_targets=1,
    texture_res_m=1.0,
)


def _digest(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob('*'))
        if p.is_file()
    }


@pytest.fixture(scope='module')
def small_world(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp('synth') / 'w'
    return root, generate_world(root, SMALL, seed=5, workers=1, progress=False, grid=SMALL_GRID)


def test_same_seed_same_bytes_whatever_the_worker_count(small_world, tmp_path: Path) -> None:
    root, _ = small_world
    again = tmp_path / 'again'
    generate_world(again, SMALL, seed=5, workers=2, progress=False, grid=SMALL_GRID)
    assert _digest(again) == _digest(root)
    other = tmp_path / 'other'
    generate_world(other, SMALL, seed=6, workers=1, progress=False, grid=SMALL_GRID)
    a, b = _digest(root), _digest(other)
    assert a.keys() == b.keys()
    differing = [k for k in a if a[k] != b[k] and k.endswith('.png') and '/cut_datas/' in k]
    assert len(differing) > 0.9 * sum(1 for k in a if k.endswith('.png') and '/cut_datas/' in k)


def test_layout_names_parse_and_annotations_read_back(small_world) -> None:
    root, summary = small_world
    envs = {EnvId('1', 1, 1), EnvId('k', 1, 1)}
    assert {a.env for a in summary.annotations} == envs
    assert len(summary.annotations) == 3 * SMALL_GRID.num_views
    for ann in summary.annotations:
        xml = root / ann.slice_path.replace('.png', '.xml')
        stem = parse_stem(xml.stem)
        assert (stem.x, stem.y, stem.z, stem.tag, stem.env) == (
            ann.rel_x,
            ann.rel_y,
            ann.rel_z,
            ann.class_key,
            ann.env,
        )
        assert read_slice_annotation(xml, root) == ann
        assert (root / ann.slice_path).stat().st_size > 0 and (
            root / ann.mask_path
        ).stat().st_size > 0
        assert ann.image_width == ann.image_height == 32
        x0, y0, x1, y1 = ann.bbox
        if ann.occlusion != 'full':
            assert 0 <= x0 < x1 <= 32 and 0 <= y0 < y1 <= 32
        assert 0.0 <= ann.visible_fraction <= 1.0 and ann.occlusion in OCCLUSION_LEVELS
    for env in envs:
        for z in SMALL_GRID.zs:
            hdir = height_dir(root, env, z)
            rows = read_fly_datas(hdir / 'fly_datas')
            assert len(rows) == 9
            for r in rows:
                assert parse_stem(r.stem).is_panorama
                pano = read_panorama_annotation(hdir / 'Annotations' / f'{r.stem}.xml')
                assert read_panorama_annotation(hdir / 'temp' / f'{r.stem}.json') == pano
                assert (root / pano.image_path).exists() and (
                    hdir / 'hw_datas' / f'{r.stem}.jpg'
                ).exists()
                assert (r.lat, r.lon, r.yaw, r.pitch) == (
                    pano.uav_lat,
                    pano.uav_lon,
                    pano.camera_azimuth,
                    pano.camera_pitch,
                )
                assert {o.target_id for o in pano.objects} == ({0} if env.is_open_area else {0, 1})
                for o in pano.objects:
                    assert 0 <= o.bbox[0] < o.bbox[2] <= 48 and 0 <= o.bbox[1] < o.bbox[3] <= 36


def test_manifest_and_origins(small_world) -> None:
    root, summary = small_world
    manifest = json.loads((root / MANIFEST).read_text())
    assert manifest == summary.manifest
    assert manifest['counts'] == {
        'multi_target_envs': 1,
        'open_area_envs': 1,
        'single_target_envs': 2,
        'open_area_single_target_envs': 1,
        'slices': 54,
        'panoramas': 36,
    }
    assert sum(manifest['occlusion_share'].values()) == pytest.approx(1.0, abs=1e-3)
    assert manifest['occlusion_share_open_area']['none'] > 0.9  # the open area has no occluders
    for e in manifest['envs']:
        env = EnvId.parse(e['env'])
        on_disk = json.loads(
            (root / env.region / f'{env.region}-{env.subregion}' / 'origin.json').read_text()
        )
        assert GeoOrigin.from_dict(on_disk) == subregion_origin(env.region, env.subregion)
        assert [t['class'] for t in e['targets']] == list(
            trial_classes(1 if env.is_open_area else 2, env)
        )


def test_trial_classes_cover_every_class() -> None:
    for preset in ('tiny', 'mini'):
        p = get_preset(preset)
        seen = set()
        for t in range(1, p.trials + 1):
            seen |= set(trial_classes(p.targets, EnvId(p.regions[0], 1, t)))
        assert seen == set(CLASS_KEYS), preset


def test_refuses_to_write_into_a_non_empty_directory(tmp_path: Path) -> None:
    (tmp_path / 'keep.txt').write_text('mine')
    with pytest.raises(FileExistsError, match='not empty'):
        generate_world(tmp_path, SMALL, seed=0, workers=1, progress=False, grid=SMALL_GRID)
    assert (tmp_path / 'keep.txt').read_text() == 'mine'


def test_masks_live_beside_the_official_folders(small_world) -> None:
    root, summary = small_world
    assert not list(root.rglob('cut_datas/*.mask.png'))  # cut_datas/*.png are slices only
    cut = list(root.rglob('cut_datas/*.png'))
    masks = list(root.rglob('cut_masks/*.png'))
    assert len(cut) == len(masks) == len(summary.annotations)
    assert all('/cut_masks/' in a.mask_path for a in summary.annotations)
    assert json.loads((root / MANIFEST).read_text())['complete'] is True


def test_an_interrupted_world_is_marked_incomplete_and_resumes(
    small_world, tmp_path: Path, monkeypatch
) -> None:
    from ludo_sim.synth import world as world_mod

    real, calls = world_mod.render_layer, []

    def stop_on_third(task):
        calls.append(task)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(world_mod, 'render_layer', stop_on_third)
    out = tmp_path / 'w'
    with pytest.raises(KeyboardInterrupt):
        generate_world(out, SMALL, seed=5, workers=1, progress=False, grid=SMALL_GRID)
    assert json.loads((out / MANIFEST).read_text())['complete'] is False
    with pytest.raises(FileExistsError, match='--resume'):
        generate_world(out, SMALL, seed=5, workers=1, progress=False, grid=SMALL_GRID)
    with pytest.raises(ValueError, match="started with seed=5; this run has seed=6"):
        generate_world(out, SMALL, seed=6, workers=1, progress=False, grid=SMALL_GRID, resume=True)
    calls.clear()
    generate_world(out, SMALL, seed=5, workers=1, progress=False, grid=SMALL_GRID, resume=True)
    assert len(calls) == 2 * len(SMALL_GRID.zs) - 2  # the two finished layers were kept
    assert _digest(out) == _digest(small_world[0])  # same bytes as an uninterrupted run
    with pytest.raises(ValueError, match='complete world; nothing to resume'):
        generate_world(out, SMALL, seed=5, workers=1, progress=False, grid=SMALL_GRID, resume=True)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='ludo dataset')
    synth_cli.add_parsers(p.add_subparsers(dest='cmd'))
    return p


def test_cli_errors_are_messages_not_tracebacks(tmp_path: Path, capsys) -> None:
    p = _parser()
    with pytest.raises(SystemExit) as exc:
        p.parse_args(['synth', '--out', str(tmp_path), '--panorama-size', '320by240'])
    assert (
        exc.value.code == 2 and "--panorama-size '320by240' is not WxH" in capsys.readouterr().err
    )
    (tmp_path / 'x').write_text('')
    args = p.parse_args(['synth', '--out', str(tmp_path), '--preset', 'tiny', '--no-progress'])
    assert args.func(args) == 2
    assert 'is not empty' in capsys.readouterr().err
    args = p.parse_args(['preview', str(tmp_path / 'missing'), '--out', str(tmp_path / 'p.png')])
    assert args.func(args) == 2 and 'is not a directory' in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        get_preset('huge')


def test_preview_of_the_small_world(small_world, tmp_path: Path) -> None:
    import cv2

    root, _ = small_world
    p = _parser()
    args = p.parse_args(
        ['preview', str(root), '--env', '1-1-1', '--target', '1', '--out', str(tmp_path / 'p.png')]
    )
    assert args.func(args) == 0
    img = cv2.imread(str(tmp_path / 'p.png'))
    assert img is not None and img.shape[0] > 3 * 96 and img.shape[1] >= 3 * 96
    args = p.parse_args(
        [
            'preview',
            str(root),
            '--env',
            '1-1-1',
            '--height',
            '999',
            '--out',
            str(tmp_path / 'q.png'),
        ]
    )
    assert args.func(args) == 2


@pytest.mark.slow
def test_tiny_world_has_every_class_and_occlusion_level(tiny_world) -> None:
    # generate_world(root, get_preset('tiny'), seed=0, workers=2): built once per test run
    # (the root conftest.py), the round trip of tests/test_data_roundtrip.py reads it too
    _, summary = tiny_world
    anns = summary.annotations
    assert {a.class_key for a in anns} == set(CLASS_KEYS)
    assert {a.class_key for a in anns if not a.env.is_open_area} == set(CLASS_KEYS)
    assert {a.occlusion for a in anns if not a.env.is_open_area} == set(OCCLUSION_LEVELS)
    per_target: dict = {}
    for a in anns:
        per_target.setdefault((a.env, a.target_id), set()).add((a.rel_x, a.rel_y, a.rel_z))
    assert all(len(v) == 605 for v in per_target.values())
    occ = summary.manifest['occlusion_share']
    assert 0.2 <= occ['partial'] + occ['full'] <= 0.7 and 0.02 <= occ['full'] <= 0.3
    assert summary.manifest['recoverable_share'] > 0.5
