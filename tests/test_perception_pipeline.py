"""End to end on the generator's tiny world: synth -> train -> eval -> cache build -> load_tables.

The world is the ``tiny`` preset rendered on a 5 x 5 x 2 viewpoint grid (50 views instead of
605, so the test takes seconds, not minutes). The real `ludo` perception commands run
in-process (the dispatcher's main), with 1 training epoch on a handful of crops: it proves
the pieces fit (file layout, splits, shapes, resumable cache, error messages), not that the
classifier is good (bench/ and the package README report that on the mini world).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from ludo_bringup.cli import main

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def tiny_world(trained_tiny_world):
    return trained_tiny_world['root']  # the session's tiny world (read only here)


@pytest.fixture(autouse=True)
def _private_index_cache(tmp_path, monkeypatch):
    monkeypatch.setenv('LUDO_CACHE_DIR', str(tmp_path / 'index'))


def test_pipeline_on_tiny_world(tiny_world, tmp_path, capsys):
    from ludo_perception.sources import split_envs
    from ludo_sim.aod.tables import load_tables
    from ludo_sim.dataset import LudoDataset

    art = tmp_path / 'art'
    base = [
        '--data',
        str(tiny_world),
        '--split',
        '1',
        '--artifacts',
        str(art),
        '--no-progress',
        '--threads',
        '1',
    ]
    assert main(['cache', 'build'] + base) == 2
    assert 'ludo perception train' in capsys.readouterr().err

    assert main(['perception', 'train', '--config', 'smoke', '--max-samples', '48'] + base) == 0
    assert (art / 'perception' / 'split1' / 'classifier.pt').is_file()
    assert (
        json.loads((art / 'perception' / 'split1' / 'train_config.json').read_text())['epochs']
        == 1
    )

    assert main(['perception', 'eval', '--max-per-level', '20'] + base) == 0
    report = json.loads((art / 'perception' / 'split1' / 'eval.json').read_text())
    assert set(report['parts']) == {'train', 'test'}
    assert (art / 'perception' / 'split1' / 'confusion.png').stat().st_size > 0

    with pytest.raises(FileNotFoundError, match='ludo cache build'):
        load_tables(art, 1, 'train')
    assert main(['cache', 'build', '--chunk-envs', '2', '--feature-size', '32'] + base) == 0
    ds = LudoDataset.open(tiny_world)
    envs = split_envs(ds, 1)
    for part in ('train', 'test'):
        tables = load_tables(art, 1, part)
        assert tables.num_views == ds.grid.num_views
        assert tables.num_envs == len(ds.single_target_envs(envs[part])) > 0
        assert tables.features.shape == (tables.num_envs, ds.grid.num_views, 512)
        assert tables.features.dtype == np.float16
        assert tables.valid.any() and (tables.localisable <= tables.valid).all()
        assert set(np.unique(tables.predicted[tables.valid])) <= set(range(10))
        assert tables.meta['fingerprint']['purifier']['name'] == 'mask'
    # rerun: up to date, nothing rebuilt
    capsys.readouterr()
    assert main(['cache', 'build', '--feature-size', '32'] + base) == 0
    assert 'up to date' in capsys.readouterr().out
    # a different backbone input size is a different cache: refused with --no-rebuild
    assert main(['cache', 'build', '--no-rebuild'] + base) == 2
    assert 'backbone.input_size' in capsys.readouterr().err


def test_thumbnails_feed_a_predictive_coding_learner(trained_tiny_world, tmp_path, capsys):
    from ludo_perception.thumbnails import load_thumbnails

    tiny_world = trained_tiny_world['root']
    # the session's classifier and its cache without thumbnails (`perception train --config
    # smoke --max-samples 48`, `cache build --feature-size 32`: what the test above runs and
    # checks), copied: this test adds the thumbnails to it
    art = Path(shutil.copytree(trained_tiny_world['art'], tmp_path / 'art'))
    base = [
        '--data',
        str(tiny_world),
        '--split',
        '1',
        '--artifacts',
        str(art),
        '--no-progress',
        '--threads',
        '1',
    ]
    run = tmp_path / 'run'
    train = [
        'policy',
        'train',
        '--method',
        'predictive-coding',
        '--config',
        'smoke',
        '--artifacts',
        str(art),
        '--out',
        str(run),
        '--no-progress',
    ]
    assert main(train) == 2  # a missing input
    assert '--thumbnails' in capsys.readouterr().err  # says how to build the pixel targets
    assert main(['cache', 'build', '--feature-size', '32', '--thumbnails', '16'] + base) == 0
    tables_dir = art / 'cache' / 'split1' / 'train'
    from ludo_sim.aod.tables import load_tables

    tables = load_tables(art, 1, 'train')
    thumbs = load_thumbnails(tables_dir, tables.num_envs, tables.num_views)
    assert thumbs.shape[2:] == (16, 16, 3) and thumbs[tables.valid].mean() > 10  # real pixels
    assert main(train) == 0
    assert json.loads((run / 'config.json').read_text())['thumbnail_size'] == 16
    assert (
        main(
            [
                'policy',
                'eval',
                '--policy',
                str(run),
                '--artifacts',
                str(art),
                '--episodes',
                '20',
                '--no-progress',
            ]
        )
        == 0
    )
