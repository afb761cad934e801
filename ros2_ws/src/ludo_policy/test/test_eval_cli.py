"""`ludo policy eval` on synthetic tables saved where the perception cache puts them."""

from __future__ import annotations

import json

import pytest

from ludo_bringup.cli import main
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.grid import GridSpec

GRID = GridSpec.regular(5, 5, 3)


@pytest.fixture()
def artifacts(tmp_path):
    for seed, part in enumerate(('train', 'test')):
        synthetic_tables(GRID, 6, seed=seed, feature_dim=None).save(
            tmp_path / 'cache' / 'split1' / part
        )
    return tmp_path


@pytest.mark.parametrize('method', ['passive', 'random', 'forward', 'oracle'])
def test_eval_writes_train_and_test_metrics(artifacts, tmp_path, method, capsys):
    out = tmp_path / 'res' / f'{method}.json'
    argv = [
        'policy',
        'eval',
        '--method',
        method,
        '--split',
        '1',
        '--artifacts',
        str(artifacts),
        '--episodes',
        '200',
        '--seed',
        '3',
        '--json',
        str(out),
        '--no-progress',
    ]
    assert main(argv) == 0
    table = capsys.readouterr().out
    assert f'{method:<8} train' in table and f'{method:<8} test' in table
    res = json.loads(out.read_text())
    for part in ('train', 'test'):
        s = res[part]
        assert s['episodes'] == 200 and s['counted'] + s['out_of_bounds'] == 200
        for key in ('return', 'recognition_rate', 'distance', 'return_ci95'):
            assert isinstance(s[key], float)
    assert (
        res['config']['t_max'] == 4
        and res['config']['oob'] == 'discard'
        and res['config']['method'] == method
    )
    if method == 'oracle':
        assert res['test']['out_of_bounds'] == 0 and 'expected_return' in res['test']
    # same seed -> same numbers
    assert main(argv) == 0
    again = json.loads(out.read_text())
    assert {p: again[p]['return'] for p in ('train', 'test')} == {
        p: res[p]['return'] for p in ('train', 'test')
    }


def test_eval_options_reach_the_env(artifacts, tmp_path):
    out = tmp_path / 'r.json'
    assert (
        main(
            [
                'policy',
                'eval',
                '--method',
                'forward',
                '--artifacts',
                str(artifacts),
                '--episodes',
                '50',
                '--t-max',
                '2',
                '--max-range',
                '2',
                '--oob',
                'mask',
                '--parts',
                'test',
                '--json',
                str(out),
                '--no-progress',
            ]
        )
        == 0
    )
    res = json.loads(out.read_text())
    assert (
        'train' not in res and res['test']['out_of_bounds'] == 0 and res['test']['distance'] <= 2
    )
    assert res['config']['max_range'] == 2


def test_missing_cache_names_the_build_command(tmp_path, capsys):
    # a missing input
    (tmp_path / 'w').mkdir()
    assert (
        main(
            [
                'policy',
                'eval',
                '--method',
                'passive',
                '--split',
                '2',
                '--artifacts',
                str(tmp_path),
                '--data',
                str(tmp_path / 'w'),
                '--no-progress',
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert 'ludo cache build' in err and '--split 2' in err and 'Traceback' not in err


def test_bad_arguments_are_clear(artifacts, capsys):
    with pytest.raises(SystemExit) as stop:  # refused while parsing, naming it
        main(['policy', 'eval', '--policy', 'runs/x', '--artifacts', str(artifacts)])
    assert stop.value.code == 2 and "--policy: 'runs/x': no such run" in capsys.readouterr().err
    assert (
        main(
            [
                'policy',
                'eval',
                '--policy',
                str(artifacts),
                '--method',
                'passive',
                '--artifacts',
                str(artifacts),
            ]
        )
        == 2
    )
    assert 'exactly one' in capsys.readouterr().err
    assert main(['policy', 'eval', '--artifacts', str(artifacts)]) == 2
    assert '--method' in capsys.readouterr().err
    for flag, value in (
        ('--t-max', '0'),
        ('--t-max', '1000000'),
        ('--max-range', '99'),
        ('--episodes', '0'),
    ):
        with pytest.raises(SystemExit) as stop:  # refused while parsing, before any work
            main(
                [
                    'policy',
                    'eval',
                    '--method',
                    'oracle',
                    '--artifacts',
                    str(artifacts),
                    flag,
                    value,
                ]
            )
        assert stop.value.code == 2 and f'{flag}: {value!r}' in capsys.readouterr().err
    assert (
        main(
            [
                'policy',
                'eval',
                '--method',
                'passive',
                '--artifacts',
                str(artifacts),
                '--parts',
                'val',
            ]
        )
        == 2
    )
    (artifacts / 'cache' / 'split1' / 'train' / 'bbox.npy').unlink()
    assert (
        main(
            [
                'policy',
                'eval',
                '--method',
                'passive',
                '--artifacts',
                str(artifacts),
                '--no-progress',
            ]
        )
        == 2
    )
    assert 'bbox.npy' in capsys.readouterr().err
