"""Reference rows: confident-stop (tau from train envs only),
clear-view (occlusion labels), SB3 DQN."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from ludo_bringup.cli import main
from ludo_policy.evaluate import evaluate
from ludo_policy.learners.config import make_config
from ludo_policy.learners.loop import evaluate_parts
from ludo_policy.methods import HEURISTIC_NAMES, LEARNED_NAMES, build_policy
from ludo_policy.references import ConfidentStopPolicy, clear_view_policy, tune_confident_stop
from ludo_policy.sb3_baseline import SB3_FILE, SB3_LAST_FILE, SB3Policy, train_sb3
from ludo_policy.trained import load_run_policy
from ludo_sim.aod.core import EnvConfig
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.aod.testing import hand_tables, view
from ludo_sim.grid import GridSpec

GRID = GridSpec.regular(5, 5, 3)


def test_confident_stop_stops_exactly_where_confidence_reaches_tau():
    tables = hand_tables(1)
    conf = np.zeros((1, tables.num_views), np.float32)
    conf[0, view(1, 1, 0)] = 0.9
    policy = ConfidentStopPolicy(conf, 0.8, 4)
    res = evaluate(policy, tables, EnvConfig(), episodes=300, seed=0).records
    stopped_at_once = res.actions[:, 0] == 24  # flat stop = 6 * 4
    assert (stopped_at_once == (res.start_view == view(1, 1, 0))).all()
    assert res.out_of_bounds.sum() == 0  # random moves stay in bounds


def test_confident_stop_tau_is_tuned_on_train_tables_only():
    train = synthetic_tables(GRID, 6, seed=0, feature_dim=None)
    test = synthetic_tables(GRID, 6, seed=1, feature_dim=None)
    tau, sweep = tune_confident_stop(train, EnvConfig(), episodes=200)
    assert tau in sweep and sweep[tau] == max(sweep.values())
    policy, extra = build_policy('confident-stop', test, EnvConfig(), train_tables=train)
    assert extra['tau'] == tau and policy.confidence is test.confidence


def test_clear_view_flies_the_shortest_path_to_the_nearest_clear_view_and_stops():
    # every view is fully occluded except (0, 0, 0) (clear) and (2, 2, 1) (partial)
    tables = hand_tables(1)
    tables.occlusion[0, :] = 2
    tables.occlusion[0, view(0, 0, 0)] = 0
    tables.occlusion[0, view(2, 2, 1)] = 1
    tables.localisable[0] = tables.occlusion[0] < 2
    policy, _ = clear_view_policy(tables, EnvConfig())
    res = evaluate(policy, tables, EnvConfig(), episodes=50, seed=0).records
    assert (res.final_view == view(0, 0, 0)).all()
    # from the partial view (2,2,1) the shortest path to (0,0,0) is 5
    # units (west 2, south 2, down 1)
    start = res.start_view == view(2, 2, 1)
    assert start.any() and (res.distance[start] == 5).all()
    assert (
        res.actions[res.start_view == view(0, 0, 0), 0] == 24
    ).all()  # already clear: stop at once


def test_every_method_name_is_known_once():
    names = HEURISTIC_NAMES + LEARNED_NAMES
    assert len(names) == len(set(names))
    assert {'passive', 'random', 'forward', 'oracle', 'confident-stop', 'clear-view'} <= set(
        HEURISTIC_NAMES
    )
    assert {'map', 'mtl', 'ssl-map', 'ibe-map', 'wmpl', 'sb3-dqn'} <= set(LEARNED_NAMES)


@pytest.fixture()
def artifacts(tmp_path):
    for seed, part in enumerate(('train', 'test')):
        synthetic_tables(GRID, 6, seed=seed, feature_dim=16, purified=True).save(
            tmp_path / 'cache' / 'split1' / part
        )
    return tmp_path


@pytest.mark.parametrize('method', ['wmpl', 'sb3-dqn', 'sb3-dqn+conf'])
def test_train_then_eval_through_the_cli(artifacts, tmp_path, method, capsys):
    run = tmp_path / f'run-{method}'
    argv = [
        'policy',
        'train',
        '--method',
        method,
        '--artifacts',
        str(artifacts),
        '--config',
        'smoke',
        '--out',
        str(run),
        '--no-progress',
    ]
    if method.startswith('sb3-dqn'):
        argv += ['--set', 'epochs=1']
    assert main(argv) == 0
    out = tmp_path / 'eval.json'
    assert (
        main(
            [
                'policy',
                'eval',
                '--policy',
                str(run),
                '--artifacts',
                str(artifacts),
                '--episodes',
                '50',
                '--records',
                '--json',
                str(out),
                '--no-progress',
            ]
        )
        == 0
    )
    res = json.loads(out.read_text())
    assert len(res['test']['records']) == 50 and res['config']['policy'] == str(run)
    test = res['test']
    # the paper's recognition is undefined (None) when every episode left the grid (an untrained
    # smoke policy can): the strict one still counts them as failures
    assert 0.0 <= test['strict_recognition_rate'] <= 1.0
    if test['counted']:
        assert test['strict_recognition_rate'] <= test['recognition_rate'] <= 1.0
    else:
        assert test['recognition_rate'] is None and test['strict_recognition_rate'] == 0.0
    if method == 'wmpl':  # a second train into the same folder needs --resume
        assert main(argv) == 2 and '--resume' in capsys.readouterr().err
    if method.startswith('sb3-dqn'):  # '+conf' observes the confidence, trained and reloaded
        from ludo_sim.aod.tables import ViewTables

        policy = SB3Policy(run, ViewTables.load(artifacts / 'cache' / 'split1' / 'test'))
        conf = method == 'sb3-dqn+conf'
        assert policy.observation.confidence is conf and policy.name == method
        assert ('confidence' in policy.model.observation_space.spaces) is conf
        # the run records its whole config under the row's name, as the learners' runs do, so
        # `policy compare --curves` plots it beside them
        assert json.loads((run / 'config.json').read_text())['method'] == method
        png = tmp_path / 'curves.png'
        assert main(['policy', 'compare', str(out), '--curves', str(run), '--plot', str(png)]) == 0
        assert png.stat().st_size > 0
        (run / 'config.json').unlink()  # an incomplete run: one line naming it, not a traceback
        assert main(['policy', 'compare', str(out), '--curves', str(run), '--plot', str(png)]) == 2
        assert f'{run}: no config.json' in capsys.readouterr().err
        # the ROS policy node serves LUDO learners only: an SB3 run is a start-up error that
        # says where SB3 runs are evaluated (not a crash inside LearnedPolicy.load)
        from ludo_policy.policy_core import PolicyNodeError
        from ludo_policy.policy_node import load_learned

        for path in (run, run / SB3_FILE):
            with pytest.raises(PolicyNodeError, match='ludo policy eval --policy'):
                load_learned(str(path), str(tmp_path / 'classifier.pt'))


def test_bad_train_arguments_are_one_line_errors(artifacts, tmp_path, capsys):
    base = ['policy', 'train', '--artifacts', str(artifacts), '--config', 'smoke', '--no-progress']
    assert main(base + ['--out', str(tmp_path / 'r'), '--set', 'zeta=abc']) == 2
    assert 'zeta=abc' in capsys.readouterr().err
    assert main(base + ['--out', str(tmp_path / 'r'), '--set', 'nosuch=1']) == 2
    assert 'nosuch' in capsys.readouterr().err
    assert main(base + ['--out', '/dev/null/run']) == 2
    assert '/dev/null/run' in capsys.readouterr().err
    assert (
        main(
            [
                'policy',
                'train',
                '--artifacts',
                str(tmp_path / 'none'),
                '--out',
                str(tmp_path / 'r2'),
                '--no-progress',
            ]
        )
        == 2
    )
    assert 'ludo cache build' in capsys.readouterr().err


def test_load_run_policy_names_a_missing_run(tmp_path):
    with pytest.raises(FileNotFoundError, match='policy.pt'):
        load_run_policy(tmp_path, synthetic_tables(GRID, 2, seed=0, feature_dim=16))


def test_sb3_evaluates_every_epoch_and_keeps_the_best_train_epoch(tmp_path, monkeypatch):
    """SB3 DQN as our learners: one curves row per epoch (train and test evaluated by the
    shared evaluator), the policy file is the epoch of the best train strict return (the
    first of ties), the same seed gives the same curves; nothing is left in the temp dir."""
    import tempfile

    temp = tmp_path / 'temp'
    temp.mkdir()
    monkeypatch.setattr(tempfile, 'tempdir', str(temp))  # where SB3's default logger writes
    train = synthetic_tables(GRID, 6, seed=0, feature_dim=16)
    test = synthetic_tables(GRID, 4, seed=1, feature_dim=16)
    cfg = make_config('map', 'smoke', seed=0, epochs=3, episodes_per_epoch=30)
    runs = [train_sb3(cfg, train, tmp_path / f'run{i}', False, test) for i in range(2)]
    out = runs[0]
    rows = list(csv.DictReader((out / 'curves.csv').open()))
    assert [int(r['epoch']) for r in rows] == [1, 2, 3]
    assert int(rows[-1]['env_steps']) == int(cfg.epochs * cfg.episodes_per_epoch * 2.5)
    assert 0 < int(rows[0]['episodes']) < int(rows[-1]['episodes'])
    for r in rows:
        for key in ('train_strict_return', 'test_strict_return', 'test_recognition_rate'):
            assert r[key] not in ('', 'None')
        assert r['val_strict_return'] == ''
    scores = [float(r['train_strict_return']) for r in rows]
    meta = json.loads((out / 'sb3.json').read_text())
    assert meta['selected_by'] == 'train strict return'
    assert meta['selected_epoch'] == 1 + int(np.argmax(scores))  # argmax: the first of ties
    saved = torch.load(out / SB3_FILE, weights_only=True)
    assert saved['epoch'] == meta['selected_epoch']
    assert torch.load(out / SB3_LAST_FILE, weights_only=True)['epoch'] == cfg.epochs
    assert (out / 'curves.png').stat().st_size > 0
    # the saved file acts as the selected epoch did in training
    policy = SB3Policy(out, train)
    row = rows[meta['selected_epoch'] - 1]
    reeval = evaluate_parts(policy, {'train': train}, cfg)['train_strict_return']
    assert reeval == pytest.approx(float(row['train_strict_return']))
    timing = ('seconds', 'updates_per_s', 'steps_per_s')

    def strip(run):
        return [
            {k: v for k, v in r.items() if k not in timing}
            for r in csv.DictReader((run / 'curves.csv').open())
        ]

    assert strip(runs[0]) == strip(runs[1])
    assert list(temp.iterdir()) == []  # no SB3-<date> folder per run


def test_train_tables_for_gives_a_train_tuned_method_the_train_cache(tmp_path):
    from ludo_policy.methods import train_tables_for
    from ludo_sim.artifacts import cache_part_dir

    train = synthetic_tables(GRID, 3, seed=1, feature_dim=8)
    train.save(cache_part_dir(tmp_path, 1, 'train'))
    got = train_tables_for('confident-stop', str(tmp_path), 1, 'test')['train_tables']
    assert got.env_names == train.env_names
    assert train_tables_for('passive', str(tmp_path), 1, 'test') == {}  # not tuned on train
    assert train_tables_for('confident-stop', str(tmp_path), 1, 'train') == {}  # serves it
    assert train_tables_for('confident-stop', str(tmp_path / 'none'), 1, 'test') == {}
