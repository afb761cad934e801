"""ViewTables: validation, subset, save/load round trip (memory-mapped)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ludo_sim.aod.tables import MANIFEST_NAME, ViewTables, synthetic_tables
from ludo_sim.grid import GridSpec

GRID = GridSpec.regular(3, 3, 2)


def _fields(t: ViewTables) -> dict:
    return {
        k: getattr(t, k)
        for k in (
            'class_index',
            'valid',
            'localisable',
            'predicted',
            'confidence',
            'bbox',
            'azimuth',
            'occlusion',
            'features',
            'features_purified',
        )
    }


def test_round_trip_preserves_every_array(tmp_path):
    tables = synthetic_tables(GRID, 7, seed=3, feature_dim=8, purified=True)
    tables.meta['model_sha256'] = 'abc'
    tables.save(tmp_path / 't')
    loaded = ViewTables.load(tmp_path / 't')
    assert loaded.grid == GRID and loaded.env_names == tables.env_names
    assert loaded.meta['model_sha256'] == 'abc'
    assert isinstance(loaded.features, np.memmap)
    for name, arr in _fields(tables).items():
        np.testing.assert_array_equal(getattr(loaded, name), arr, err_msg=name)
        assert getattr(loaded, name).dtype == arr.dtype
    eager = ViewTables.load(tmp_path / 't', mmap=False)
    assert not isinstance(eager.features, np.memmap)


def test_without_features_round_trips(tmp_path):
    tables = synthetic_tables(GRID, 2, seed=0, feature_dim=None)
    loaded = ViewTables.load(tables.save(tmp_path))
    assert loaded.features is None and loaded.feature_dim is None


def test_correct_and_subset():
    tables = synthetic_tables(GRID, 5, seed=1)
    expected = tables.predicted == tables.class_index[:, None]
    np.testing.assert_array_equal(tables.correct, expected)
    sub = tables.subset([4, 1])
    assert sub.env_names == [tables.env_names[4], tables.env_names[1]]
    np.testing.assert_array_equal(sub.predicted, tables.predicted[[4, 1]])
    np.testing.assert_array_equal(sub.features, tables.features[[4, 1]])
    with pytest.raises(ValueError, match='out of range'):
        tables.subset([5])


def test_bad_shape_and_dtype_name_the_field():
    tables = synthetic_tables(GRID, 3, seed=0)
    kwargs = dict(grid=GRID, env_names=tables.env_names, **_fields(tables))
    with pytest.raises(ValueError, match="'bbox' has shape"):
        ViewTables(**{**kwargs, 'bbox': tables.bbox[:, :, :3]})
    with pytest.raises(ValueError, match="'predicted' has dtype"):
        ViewTables(**{**kwargs, 'predicted': tables.predicted.astype(np.int32)})
    with pytest.raises(ValueError, match="'localisable'"):
        ViewTables(**{**kwargs, 'valid': np.zeros_like(tables.valid)})


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=MANIFEST_NAME):
        ViewTables.load(tmp_path)
    synthetic_tables(GRID, 2, seed=0).save(tmp_path)
    (tmp_path / 'bbox.npy').unlink()
    with pytest.raises(FileNotFoundError, match='bbox.npy'):
        ViewTables.load(tmp_path)
    manifest = json.loads((tmp_path / MANIFEST_NAME).read_text())
    manifest['version'] = 99
    (tmp_path / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match='version'):
        ViewTables.load(tmp_path)
