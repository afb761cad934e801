"""`ludo policy train`: the default method, the line naming what is trained, --resume of a run
of another method."""

from __future__ import annotations

import json

from ludo_bringup.cli import build_parser, main
from ludo_policy.learners.config import DEFAULT_METHOD, VARIANTS
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.grid import GridSpec

GRID = GridSpec.regular(4, 4, 2)


def test_train_without_method_trains_the_default(capsys):
    parser = build_parser('policy')
    args = parser.parse_args(['policy', 'train', '--artifacts', 'a', '--out', 'r'])
    assert args.method == DEFAULT_METHOD and DEFAULT_METHOD in VARIANTS
    assert (
        parser.parse_args(
            ['policy', 'train', '--method', 'wmpl', '--artifacts', 'a', '--out', 'r']
        ).method
        == 'wmpl'
    )
    try:
        parser.parse_args(['policy', 'train', '--help'])
    except SystemExit:
        pass
    text = ' '.join(capsys.readouterr().out.split())
    assert f'(default: {DEFAULT_METHOD})' in text and 'wmpl (the paper\'s WMPL)' in text


def test_train_names_the_method_and_resume_keeps_the_runs(tmp_path, capsys):
    """A smoke run through main() without --method: one line names the default before training
    and its config.json records it; --resume under another method is refused, naming the run's."""
    for seed, part in enumerate(('train', 'test')):
        tables = synthetic_tables(GRID, 3, seed=seed, feature_dim=8, purified=True)
        tables.save(tmp_path / 'cache' / 'split1' / part)
    run = tmp_path / 'run'
    base = ['policy', 'train', '--artifacts', str(tmp_path), '--out', str(run), '--no-progress']
    assert main([*base, '--config', 'smoke']) == 0
    out = capsys.readouterr().out
    first = next(line for line in out.splitlines() if line.startswith('training '))
    assert first == (
        f'training {DEFAULT_METHOD} (the default; paper WMPL is --method wmpl): '
        f'config smoke, seed 0 -> {run}'
    )
    assert json.loads((run / 'config.json').read_text())['method'] == DEFAULT_METHOD
    assert main([*base, '--config', 'smoke', '--method', 'wmpl', '--resume']) == 2
    err = capsys.readouterr().err
    assert f'is a {DEFAULT_METHOD} run, not wmpl' in err and f'--method {DEFAULT_METHOD}' in err
