"""`ludo dataset check`: each kind of damage gives its own clear problem naming the file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from ludo_bringup.cli import main as ludo
from ludo_sim.check import check_dataset, format_report
from ludo_sim.layout import EnvId, height_dir, view_stem

ENV = EnvId('1', 1, 1)


def _stem_path(root: Path, folder: str, ext: str, key: str = 'rav4', x=0, y=0, z=120) -> Path:
    return height_dir(root, ENV, z) / folder / f'{view_stem(x, y, z, key, ENV)}{ext}'


def _damage(root: Path, how: str) -> Path:
    xml = _stem_path(root, 'cut_datas', '.xml')
    if how == 'truncated_xml':
        xml.write_text(xml.read_text()[:150])
        return xml
    if how == 'missing_slice':
        p = _stem_path(root, 'cut_datas', '.png')
        p.unlink()
        return p
    if how == 'wrong_size':
        p = _stem_path(root, 'cut_datas', '.png')
        cv2.imwrite(str(p), np.zeros((10, 12, 3), np.uint8))
        return p
    if how == 'corrupt_image':
        p = _stem_path(root, 'cut_datas', '.png')
        p.write_bytes(b'\x89PNG garbage')
        return p
    if how == 'bbox_outside':
        xml.write_text(xml.read_text().replace('<ymax>22</ymax>', '<ymax>33</ymax>'))
        return xml
    if how == 'unknown_class':
        xml.write_text(xml.read_text().replace('<name>rav4</name>', '<name>lada</name>'))
        return xml
    if how == 'duplicate_view':
        dup = xml.with_name(xml.name.replace('_y_0_', '_y_0.0_'))
        shutil.copy(xml, dup)
        return dup
    if how == 'inconsistent_trial':
        xml.write_text(xml.read_text().replace('<env>1-1-1</env>', '<env>1-1-3</env>'))
        return xml
    if how == 'missing_view':
        xml.unlink()
        return height_dir(root, ENV, 120).parent  # reported per environment
    if how == 'truncated_panorama_json':
        p = _stem_path(root, 'temp', '.json', key='all')
        p.write_text(p.read_text()[:40])
        return p
    if how == 'missing_panorama_image':
        p = _stem_path(root, 'datas', '.jpg', key='all')
        p.unlink()
        return p
    if how == 'bad_fly_datas':
        p = height_dir(root, ENV, 150) / 'fly_datas'
        p.write_text(p.read_text().replace(',-60.0', ',steep', 1))
        return p
    if how == 'bad_origin':
        p = root / '1' / '1-1' / 'origin.json'
        p.write_text('{"lat": 1}')
        return p
    raise AssertionError(how)


CASES = [
    ('truncated_xml', 'malformed', 'malformed XML'),
    ('missing_slice', 'missing_file', 'slice image is missing'),
    ('wrong_size', 'wrong_size', 'slice image is 12x10, the annotation says 32x32'),
    ('corrupt_image', 'malformed', 'not a readable image'),
    ('bbox_outside', 'bbox_outside', 'outside the 32x32 slice'),
    ('unknown_class', 'unknown_class', "unknown class 'lada'"),
    ('duplicate_view', 'duplicate_view', 'already given by'),
    (
        'inconsistent_trial',
        'inconsistent_id',
        'annotation field env is 1-1-3, file name says 1-1-1',
    ),
    ('missing_view', 'missing_view', 'rav4#0: 1 of 18 viewpoints missing: (1, 1, 0)'),
    ('truncated_panorama_json', 'malformed', 'malformed JSON'),
    ('missing_panorama_image', 'missing_file', 'datas panorama image is missing'),
    ('bad_fly_datas', 'malformed', "field 'pitch' has value 'steep'"),
    ('bad_origin', 'malformed', 'expected {"lat"'),
]


def test_clean_tree_passes(ludo_tree: Path) -> None:
    report = check_dataset(ludo_tree)
    assert report.ok, format_report(report)
    assert report.views == 36 and report.images_checked == 36 and report.panoramas_checked == 18
    assert 'OK' in format_report(report)


@pytest.mark.parametrize('how, kind, text', CASES, ids=[c[0] for c in CASES])
def test_each_problem_is_specific(ludo_tree: Path, how: str, kind: str, text: str) -> None:
    named = _damage(ludo_tree, how)
    report = check_dataset(ludo_tree, use_cache=False)
    assert not report.ok
    matching = [p for p in report.problems if p.kind == kind and text in p.message]
    assert matching, format_report(report)
    rel = named.relative_to(ludo_tree).as_posix()
    assert any(p.path in (rel, str(ENV)) for p in matching), (rel, matching)


def test_default_mode_reports_all_and_counts_skipped(ludo_tree: Path) -> None:
    _damage(ludo_tree, 'truncated_xml')  # rav4 at (0, 0, 120)
    tiger = _stem_path(ludo_tree, 'cut_datas', '.xml', key='tiger')
    shutil.copy(tiger, tiger.with_name(tiger.name.replace('_y_0_', '_y_0.0_')))
    cv2.imwrite(
        str(_stem_path(ludo_tree, 'cut_datas', '.png', key='tiger', z=150)),
        np.zeros((5, 5, 3), np.uint8),
    )
    report = check_dataset(ludo_tree, use_cache=False)
    assert report.counts() == {
        'duplicate_view': 1,
        'malformed': 1,
        'missing_view': 1,
        'wrong_size': 1,
    }
    assert report.skipped_views == 2  # the truncated file and the duplicate
    assert report.views == 35
    strict = check_dataset(ludo_tree, strict=True, use_cache=False)
    assert len(strict.problems) == 1 and strict.problems[0].kind == 'malformed'


def test_wrong_size_found_when_annotation_is_fine(ludo_tree: Path) -> None:
    _damage(ludo_tree, 'wrong_size')
    report = check_dataset(ludo_tree, use_cache=False)
    assert report.counts() == {'wrong_size': 1}
    assert check_dataset(ludo_tree, use_cache=False, check_images=False).ok


def test_cli_exit_codes_and_json(
    ludo_tree: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert ludo(['dataset', 'check', str(ludo_tree), '--no-progress']) == 0
    _damage(ludo_tree, 'bbox_outside')
    out_json = tmp_path / 'report' / 'check.json'
    assert (
        ludo(['dataset', 'check', str(ludo_tree), '--no-progress', '--json', str(out_json)]) == 1
    )
    text = capsys.readouterr().out
    assert '[bbox_outside]' in text and 'index_x_0_y_0_z_120_rav4_scene_1-1-1.xml' in text
    doc = json.loads(out_json.read_text())
    assert doc['ok'] is False and doc['problem_counts']['bbox_outside'] == 1
    assert ludo(['dataset', 'check', str(ludo_tree), '--strict', '--no-progress']) == 1
    assert 'stopped at the first problem' in capsys.readouterr().out


def test_cli_never_tracebacks_on_garbage(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert ludo(['dataset', 'check', str(tmp_path / 'absent')]) == 2
    assert 'is not a directory' in capsys.readouterr().err
    junk = tmp_path / 'junk'
    (junk / 'a' / 'b').mkdir(parents=True)
    (junk / 'a' / 'b' / 'c.xml').write_text('<<<')
    assert ludo(['dataset', 'check', str(junk), '--no-progress']) == 1
    out = capsys.readouterr()
    assert 'Traceback' not in out.out + out.err and '[bad_name] a/b' in out.out
    assert ludo(['dataset', 'info', str(junk), '--no-progress']) == 2
    assert 'no slice annotations found' in capsys.readouterr().err


def test_cli_info(ludo_tree: Path, capsys: pytest.CaptureFixture) -> None:
    assert ludo(['dataset', 'info', str(ludo_tree), '--no-progress']) == 0
    out = capsys.readouterr().out
    assert 'single-target envs 2' in out and '3 x 3 x 2' in out and 'problems          0' in out
    assert ludo(['dataset', 'info', str(ludo_tree), '--json', '--no-progress']) == 0
    info = json.loads(capsys.readouterr().out)
    assert (
        info['views'] == 36
        and info['classes'] == ['rav4', 'tiger']
        and info['grid_shape'] == [3, 3, 2]
    )


def test_unreadable_or_incomplete_world_manifest(ludo_tree: Path) -> None:
    (ludo_tree / 'world.json').write_text('{"grid": ')
    report = check_dataset(ludo_tree, use_cache=False)
    assert report.counts() == {'malformed': 1} and report.problems[0].path == 'world.json'
    (ludo_tree / 'world.json').write_text(json.dumps({'complete': False}))
    report = check_dataset(ludo_tree, use_cache=False)
    assert report.counts() == {'incomplete': 1}
    assert (
        'incomplete world (interrupted?)' in report.problems[0].message
        and '--resume' in report.problems[0].message
    )


def test_a_layer_the_manifest_names_but_the_data_lacks(ludo_tree: Path) -> None:
    (ludo_tree / 'world.json').write_text(
        json.dumps(
            {
                'complete': True,
                'grid': {'xs': [-40, 0, 40], 'ys': [-40, 0, 40], 'zs': [120, 150, 180]},
            }
        )
    )
    report = check_dataset(ludo_tree, use_cache=False)
    assert (
        report.counts() == {'grid_gap': 1}
        and 'world.json lists z=180' in report.problems[0].message
    )


@pytest.mark.parametrize('part', ['hw_datas', 'temp', 'fly_datas'])
def test_an_optional_part_absent_everywhere_is_one_note(ludo_tree: Path, part: str) -> None:
    hdirs = [height_dir(ludo_tree, ENV, z) for z in (120, 150)]
    for hdir in hdirs[1:]:  # absent from some height folders only: problems
        (shutil.rmtree if (hdir / part).is_dir() else Path.unlink)(hdir / part)
    some = check_dataset(ludo_tree, use_cache=False)
    assert not some.ok and some.notes == []
    (shutil.rmtree if (hdirs[0] / part).is_dir() else Path.unlink)(hdirs[0] / part)
    report = check_dataset(ludo_tree, use_cache=False)
    assert report.ok, report.problems
    assert len(report.notes) == 1 and f'{part}' in report.notes[0]
    assert format_report(report).count('note:') == 1


def test_files_matching_no_rule_are_bad_names(ludo_tree: Path) -> None:
    cut = height_dir(ludo_tree, ENV, 120) / 'cut_datas'
    (cut / 'thumbs.db').write_bytes(b'')
    (cut / 'IMG_0001.png').write_bytes(b'')
    (height_dir(ludo_tree, ENV, 150) / 'datas' / 'pano.jpg').write_bytes(b'')
    report = check_dataset(ludo_tree, use_cache=False)
    bad = sorted(p.path.rsplit('/', 1)[-1] for p in report.problems if p.kind == 'bad_name')
    assert bad == ['IMG_0001.png', 'pano.jpg', 'thumbs.db'] and report.counts() == {'bad_name': 3}
