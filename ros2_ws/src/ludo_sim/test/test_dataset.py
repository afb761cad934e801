"""LudoDataset: discovery, lookups, laziness, problems in default/strict mode, the index cache."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

from ludo_sim.annotations import read_slice_annotation
from ludo_sim.dataset import (
    BAD_NAME,
    BBOX_OUTSIDE,
    DUPLICATE_VIEW,
    GRID_GAP,
    INCONSISTENT_ID,
    MALFORMED,
    MISSING_VIEW,
    OUT_OF_RANGE,
    UNKNOWN_CLASS,
    DatasetError,
    LudoDataset,
    default_index_cache,
)
from ludo_sim.layout import EnvId, height_dir, view_stem

ENV = EnvId('1', 1, 1)


def _xml(root: Path, x=0, y=0, z=120, key='rav4', env=ENV) -> Path:
    return height_dir(root, env, z) / 'cut_datas' / f'{view_stem(x, y, z, key, env)}.xml'


def test_discovers_grid_envs_targets_and_views(ludo_tree: Path) -> None:
    ds = LudoDataset.open(ludo_tree)
    assert ds.grid.shape == (3, 3, 2) and ds.grid.zs == (120.0, 150.0)
    assert ds.env_ids == [ENV] and ds.open_area_envs == []
    targets = ds.targets(ENV)
    assert [(t.target_id, t.class_key) for t in targets] == [(0, 'rav4'), (1, 'tiger')]
    assert all(len(t.views) == 18 and t.num_present == 18 for t in targets)
    cell = (2, 0, 1)
    view = ds.view(ENV, 1, cell)
    assert view == read_slice_annotation(_xml(ludo_tree, 40, -40, 150, 'tiger'), ludo_tree)
    assert ds.cell_of(view) == cell and targets[1].views[ds.grid.view_index(cell)] is view
    assert ds.slice_image_path(view).exists() and ds.mask_path(view).exists()
    assert ds.problems == [] and ds.skipped == 0
    assert len(ds.single_target_envs()) == 2


def test_panoramas_fly_datas_origin_on_demand(ludo_tree: Path) -> None:
    ds = LudoDataset.open(ludo_tree)
    pano = ds.panorama(ENV, (0, 0, 0))
    assert (pano.rel_x, pano.rel_y, pano.rel_z) == (-40.0, -40.0, 120.0) and len(pano.objects) == 2
    assert ds.panorama_image_path(ENV, (0, 0, 0)) == ludo_tree / pano.image_path
    assert len(ds.fly_records(ENV, 150)) == 9
    assert ds.origin(ENV) == {'lat': 31.0, 'lon': 120.0, 'alt': 10.0}
    assert ds.num_panoramas == 18


def test_units_discovered_from_file_names(tree_factory) -> None:
    root = tree_factory(xs=(0, 1, 2, 3), ys=(5, 6), zs=(1,), classes=('focus',))
    ds = LudoDataset.open(root)
    assert ds.grid.xs == (0.0, 1.0, 2.0, 3.0) and ds.grid.shape == (4, 2, 1)
    assert ds.targets(ENV)[0].num_present == 8


def test_open_area_envs_are_separate(tree_factory) -> None:
    root = tree_factory(regions=('1', 'k'), trials=(1, 2))
    ds = LudoDataset.open(root)
    assert ds.env_ids == [EnvId('1', 1, 1), EnvId('1', 1, 2)]
    assert ds.open_area_envs == [EnvId('k', 1, 1), EnvId('k', 1, 2)]
    assert all(not t.env.is_open_area for t in ds.single_target_envs())
    assert len(ds.single_target_envs(include_open_area=True)) == 8


def test_indexing_never_reads_images(ludo_tree: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import cv2
    from PIL import Image

    def refuse(*a, **k):
        raise AssertionError('image read during indexing')

    monkeypatch.setattr(cv2, 'imread', refuse)
    monkeypatch.setattr(Image, 'open', refuse)
    for png in ludo_tree.rglob('*.png'):
        png.unlink()
    ds = LudoDataset.open(ludo_tree, use_cache=False)
    assert ds.problems == [] and ds.targets(ENV)[0].num_present == 18


def test_index_cache_reused_and_invalidated(ludo_tree: Path) -> None:
    cache = default_index_cache(ludo_tree)
    before = sorted(p.relative_to(ludo_tree) for p in ludo_tree.rglob('*'))
    first = LudoDataset.open(ludo_tree)
    assert first.cache_hits == 0 and cache.exists()
    assert str(cache).startswith(os.environ['LUDO_CACHE_DIR'])  # never inside the dataset root
    assert sorted(p.relative_to(ludo_tree) for p in ludo_tree.rglob('*')) == before
    second = LudoDataset.open(ludo_tree)
    assert second.cache_hits == second.height_dirs == 2
    assert second.view(ENV, 0, (1, 1, 0)) == first.view(ENV, 0, (1, 1, 0))

    # edit one annotation in place: only its height dir is re-parsed and the change is seen
    path = _xml(ludo_tree, 0, 0, 120, 'rav4')
    text = path.read_text().replace(
        '<target_orientation>0.0</target_orientation>',
        '<target_orientation>12.5</target_orientation>',
    )
    path.write_text(text)
    os.utime(path, ns=(1, 1))
    third = LudoDataset.open(ludo_tree)
    assert third.cache_hits == 1
    assert third.view(ENV, 0, (1, 1, 0)).target_orientation == 12.5

    # removing a file invalidates too
    path.unlink()
    fourth = LudoDataset.open(ludo_tree)
    assert fourth.cache_hits == 1 and fourth.view(ENV, 0, (1, 1, 0)) is None


def test_open_only_some_environments(tree_factory) -> None:
    """envs=: only those environments are indexed (the replay's part); the cache keeps the
    others, and an edit inside a chosen environment is still seen."""
    root = tree_factory(trials=(1, 2, 3))
    full = LudoDataset.open(root)
    assert full.env_ids == [EnvId('1', 1, t) for t in (1, 2, 3)]
    some = LudoDataset.open(root, envs=['1-1-2'])
    assert some.env_ids == [EnvId('1', 1, 2)] and some.grid == full.grid
    assert some.cache_hits == some.height_dirs == 2
    assert some.targets('1-1-2') == full.targets('1-1-2')
    path = _xml(root, 0, 0, 120, 'rav4', EnvId('1', 1, 2))
    path.write_text(
        path.read_text().replace(
            '<target_orientation>0.0</target_orientation>',
            '<target_orientation>12.5</target_orientation>',
        )
    )
    os.utime(path, ns=(1, 1))
    edited = LudoDataset.open(root, envs={'1-1-2'})
    assert edited.cache_hits == 1
    assert edited.view('1-1-2', 0, (1, 1, 0)).target_orientation == 12.5
    again = LudoDataset.open(root)  # the other environments' entries survived that save
    assert again.cache_hits == again.height_dirs == 6
    assert again.view('1-1-2', 0, (1, 1, 0)).target_orientation == 12.5


def test_explicit_cache_path_and_corrupt_cache(ludo_tree: Path, tmp_path: Path) -> None:
    cache = tmp_path / 'my' / 'index.pkl'
    LudoDataset.open(ludo_tree, cache)
    assert cache.exists()
    assert LudoDataset.open(ludo_tree, cache).cache_hits == 2
    cache.write_bytes(b'not a pickle')
    with pytest.warns(UserWarning, match='ignoring unreadable index cache'):
        ds = LudoDataset.open(ludo_tree, cache)
    assert ds.cache_hits == 0 and ds.targets(ENV)[0].num_present == 18
    assert LudoDataset.open(ludo_tree, cache).cache_hits == 2  # rewritten
    LudoDataset.open(ludo_tree, tmp_path)  # a directory: the default file name inside it
    assert (tmp_path / default_index_cache(ludo_tree).name).exists()


class _Boom:
    """Unpickling this runs ``open(MARKER, 'w')``: proof that a loader executed the file."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, 'w'))


@pytest.mark.parametrize('where', ['default', 'explicit'])
def test_a_code_executing_pickle_in_the_cache_runs_nothing(
    ludo_tree: Path, tmp_path: Path, where: str
) -> None:
    import pickle

    marker = tmp_path / 'pwned'
    cache = default_index_cache(ludo_tree) if where == 'default' else tmp_path / 'index.pkl'
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_bytes(pickle.dumps({'version': 7, 'payload': _Boom(str(marker))}))
    # the old pickle name beside it, as an older version would have left it
    cache.with_suffix('.pkl').write_bytes(cache.read_bytes())
    with pytest.warns(UserWarning, match='ignoring unreadable index cache'):
        ds = LudoDataset.open(ludo_tree, None if where == 'default' else cache)
    assert not marker.exists()
    assert ds.cache_hits == 0 and ds.targets(ENV)[0].num_present == 18
    again = LudoDataset.open(ludo_tree, None if where == 'default' else cache)  # rebuilt as .npz
    assert again.cache_hits == 2 and not marker.exists()
    assert again.single_target_envs() == ds.single_target_envs()  # every field round-trips


def test_cache_of_a_moved_copy_is_not_trusted(ludo_tree: Path, tmp_path: Path) -> None:
    cache = tmp_path / 'index.pkl'
    LudoDataset.open(ludo_tree, cache)
    copy = tmp_path / 'copy'
    shutil.copytree(ludo_tree, copy)
    ds = LudoDataset.open(copy, cache)
    assert ds.cache_hits == 0 and ds.root == copy


def _corrupt(root: Path, how: str) -> Path:
    """Apply one kind of damage; returns the file that should be named."""
    path = _xml(root, 0, 0, 120, 'rav4')
    text = path.read_text()
    if how == 'truncated':
        path.write_text(text[:200])
    elif how == 'unknown_class':
        target = path.with_name(path.name.replace('_rav4_', '_trabant_'))
        path.rename(target)
        target.write_text(text.replace('<name>rav4</name>', '<name>trabant</name>'))
        return target
    elif how == 'bbox_outside':
        path.write_text(text.replace('<xmax>20</xmax>', '<xmax>400</xmax>'))
    elif how == 'inconsistent_env':
        path.write_text(text.replace('<env>1-1-1</env>', '<env>1-1-2</env>'))
    elif how == 'duplicate':
        dup = path.with_name(path.name.replace('_x_0_', '_x_0.0_'))
        shutil.copy(path, dup)
        return dup
    elif how == 'bad_name':
        bad = path.with_name('slice_0001.xml')
        shutil.copy(path, bad)
        return bad
    elif how == 'visible_5':
        path.write_text(re.sub(r'<visible_fraction>[^<]*<', '<visible_fraction>5.0<', text))
    elif how == 'visible_nan':
        path.write_text(re.sub(r'<visible_fraction>[^<]*<', '<visible_fraction>nan<', text))
    elif how == 'lat_inf':
        path.write_text(re.sub(r'<uav_lat>[^<]*</uav_lat>', '<uav_lat>inf</uav_lat>', text))
    elif how == 'lat_500':
        path.write_text(
            re.sub(r'<target_lat>[^<]*</target_lat>', '<target_lat>500</target_lat>', text)
        )
    elif how == 'pano_bad_name':
        pano = path.parents[1] / 'Annotations' / 'notes.xml'
        pano.write_text('<annotation/>')
        return pano
    return path


@pytest.mark.parametrize(
    'how, kind',
    [
        ('truncated', MALFORMED),
        ('unknown_class', UNKNOWN_CLASS),
        ('bbox_outside', BBOX_OUTSIDE),
        ('inconsistent_env', INCONSISTENT_ID),
        ('duplicate', DUPLICATE_VIEW),
        ('bad_name', BAD_NAME),
        ('visible_5', OUT_OF_RANGE),
        ('visible_nan', OUT_OF_RANGE),
        ('lat_inf', OUT_OF_RANGE),
        ('lat_500', OUT_OF_RANGE),
        ('pano_bad_name', BAD_NAME),
    ],
)
def test_default_mode_skips_and_counts_strict_raises(ludo_tree: Path, how: str, kind: str) -> None:
    named = _corrupt(ludo_tree, how)
    ds = LudoDataset.open(ludo_tree, use_cache=False)
    found = [p for p in ds.problems if p.kind == kind]
    assert len(found) == 1 and ds.skipped == 1, ds.problems
    assert found[0].path.endswith(named.name)
    rav4 = ds.target(ENV, 0)
    if how == 'duplicate':
        assert rav4.num_present == 18  # the first copy is kept
    elif how not in ('bad_name', 'pano_bad_name'):
        assert rav4.num_present == 17 and rav4.views[ds.grid.view_index((1, 1, 0))] is None
        assert any(p.kind == MISSING_VIEW and 'rav4#0: 1 of 18' in p.message for p in ds.problems)
    with pytest.raises(DatasetError) as err:
        LudoDataset.open(ludo_tree, use_cache=False, strict=True)
    assert err.value.problem.kind == kind


def test_misnamed_folders_are_reported_not_fatal(ludo_tree: Path) -> None:
    src = ludo_tree / '1' / '1-1' / '1-1-1'
    shutil.copytree(src, ludo_tree / '1' / '1-1' / '2-1-1')
    (ludo_tree / '1' / 'notes').mkdir()
    ds = LudoDataset.open(ludo_tree, use_cache=False)
    kinds = sorted(p.kind for p in ds.problems)
    assert kinds == [BAD_NAME, INCONSISTENT_ID], ds.problems
    assert ds.targets(ENV)[0].num_present == 18


def test_clear_errors_for_unusable_roots(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match='not a directory'):
        LudoDataset.open(tmp_path / 'absent')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(ValueError, match='no slice annotations found'):
        LudoDataset.open(tmp_path / 'empty')


def test_numeric_index_names_are_read(ludo_tree: Path) -> None:
    """``485_x_-40_y_0_z_120_rav4_scene_1-1-1.xml`` follows the rule as much as ``index_x_...``."""
    numbers: dict[str, int] = {}  # one number per viewpoint, shared by all its files
    for path in sorted(ludo_tree.rglob('index_x_*')):
        view = path.name.split('_scene_')[0].rsplit('_', 1)[0] + path.parts[-3]
        n = numbers.setdefault(view, len(numbers))
        path.rename(path.with_name(path.name.replace('index_', f'{n}_', 1)))
    (ludo_tree / '1/1-1/1-1-1/1-1-1-120/fly_datas').unlink()  # its stems name the old files
    ds = LudoDataset.open(ludo_tree, use_cache=False)
    assert [p for p in ds.problems if p.kind != MISSING_VIEW] == []
    assert ds.targets(ENV)[0].num_present == 18 and ds.num_panoramas == 18
    assert ds.panorama_image_path(ENV, (0, 0, 0)).is_file()


def test_nothing_found_says_what_was_seen_and_why(ludo_tree: Path) -> None:
    for path in ludo_tree.rglob('cut_datas/*.xml'):
        path.rename(path.with_name('slice_' + path.name[len('index_x_') :]))
    with pytest.raises(ValueError) as err:
        LudoDataset.open(ludo_tree, use_cache=False)
    message = str(err.value)
    assert 'no slice annotations found' in message
    assert '2 height folder(s) and 36 annotation file(s) seen' in message
    assert 'rejected: 36 bad_name (e.g. 1/1-1/1-1-1/1-1-1-120/cut_datas/slice_' in message


@pytest.mark.parametrize(
    'drop, text',
    [
        (150.0, None),
        (None, 'x=0 missing'),
    ],
)
def test_a_missing_layer_or_column_is_reported_never_bridged(tree_factory, drop, text) -> None:
    root = tree_factory(zs=(120.0, 150.0, 180.0, 210.0), xs=(-40.0, 0.0, 40.0, 80.0))
    if drop is not None:
        shutil.rmtree(height_dir(root, ENV, drop))
        text = 'height layer z=150 missing: the data has z = 120, 180, 210 (step 30)'
    else:
        for path in root.rglob('*_x_0_*'):
            path.unlink()
    ds = LudoDataset.open(root, use_cache=False)
    gaps = [p for p in ds.problems if p.kind == GRID_GAP]
    assert len(gaps) == 1 and text in gaps[0].message, ds.problems
    with pytest.raises(DatasetError, match='missing'):
        LudoDataset.open(root, use_cache=False, strict=True)


def test_unknown_env_lookup_is_a_clear_key_error(ludo_tree: Path) -> None:
    ds = LudoDataset.open(ludo_tree)
    with pytest.raises(KeyError, match='environment 9-9-9 not in dataset'):
        ds.targets('9-9-9')
    with pytest.raises(KeyError, match='target 5 not in environment'):
        ds.target(ENV, 5)
