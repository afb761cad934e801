"""`ludo policy probe`: logistic probes of what an observation input says about a view."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ludo_bringup.cli import main
from ludo_policy.probe import roc_auc, run_probes
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.grid import GridSpec

GRID = GridSpec.regular(5, 5, 3)


def test_roc_auc_known_values_and_ties():
    assert roc_auc(np.array([0.1, 0.2, 0.3, 0.4]), np.array([0, 0, 1, 1])) == 1.0
    assert roc_auc(np.array([0.4, 0.3, 0.2, 0.1]), np.array([0, 0, 1, 1])) == 0.0
    assert roc_auc(np.array([1.0, 1.0, 1.0, 1.0]), np.array([0, 1, 0, 1])) == 0.5  # all tied
    # one positive above one of two negatives: 0.5; ties count half
    assert roc_auc(np.array([0.0, 1.0, 0.5]), np.array([0, 0, 1])) == 0.5
    assert np.isnan(roc_auc(np.array([0.1, 0.2]), np.array([1, 1])))


def _tables(seed: int):
    """Tables whose confidence reveals the classifier's correctness, whose features do not."""
    tables = synthetic_tables(GRID, 8, seed=seed, feature_dim=8, purified=True)
    rng = np.random.default_rng(seed)
    right = np.asarray(tables.predicted) == np.asarray(tables.class_index)[:, None]
    tables.confidence = np.where(right, 0.7, 0.3).astype(np.float32) + rng.normal(
        0, 0.05, right.shape
    ).astype(np.float32)
    tables.features = rng.normal(size=np.shape(tables.features)).astype(np.float16)
    return tables


def test_probe_finds_the_input_that_carries_the_answer():
    rows = {(r.input, r.question): r for r in run_probes(_tables(0), _tables(1))}
    assert rows['confidence', 'correct'].test_auc > 0.95
    assert abs(rows['raw', 'correct'].test_auc - 0.5) < 0.1  # noise features: nothing to learn
    assert {r.question for r in rows.values()} == {'correct', 'partial'}


def test_probe_cli_prints_and_writes_json(tmp_path, capsys):
    for seed, part in enumerate(('train', 'test')):
        _tables(seed).save(tmp_path / 'cache' / 'split1' / part)
    out = tmp_path / 'probe.json'
    assert main(['policy', 'probe', '--artifacts', str(tmp_path), '--json', str(out)]) == 0
    text = capsys.readouterr().out
    assert '| confidence | correct |' in text
    rows = json.loads(out.read_text())['rows']
    assert {r['input'] for r in rows} == {'confidence', 'raw', 'purified', 'raw-norm', 'bbox'}


def test_agreement_rows_count_every_move_and_who_is_right_where_labels_agree():
    from ludo_msgs_py.actions import stop_mask
    from ludo_policy.probe import agreement_rows
    from ludo_sim.aod.core import move_table
    from ludo_sim.aod.testing import hand_tables, view

    # one environment, the classifier right at one view only (confidence 0.7 everywhere): a
    # move between two wrong views agrees (same wrong label), a move into or out of it does not
    target = view(1, 1, 0)
    tables = hand_tables(1, correct_views={0: [target]})
    table, moves = move_table(tables.grid, 4), np.flatnonzero(~np.array(stop_mask(4)))
    pairs = [
        (s, d) for s in range(tables.num_views) for d in table[s, moves] if d < len(table) - 1
    ]
    into = sum(d == target for _, d in pairs)
    out_of = sum(s == target for s, _ in pairs)
    rows = {r.confidence: r for r in agreement_rows(tables, 'train')}
    assert sum(r.moves for r in rows.values()) == rows['0.70-0.90'].moves == len(pairs)
    r = rows['0.70-0.90']
    assert r.agree_share == pytest.approx(1 - (into + out_of) / len(pairs))
    assert r.right_if_agree == 0.0 and r.right_if_disagree == pytest.approx(into / (into + out_of))
    assert np.isnan(rows['0.00-0.50'].right_if_agree)  # an empty bin says so


def test_probe_cli_agreement_prints_and_writes_its_rows(tmp_path, capsys):
    for seed, part in enumerate(('train', 'test')):
        _tables(seed).save(tmp_path / 'cache' / 'split1' / part)
    out = tmp_path / 'probe.json'
    argv = ['policy', 'probe', '--artifacts', str(tmp_path), '--agreement', '--json', str(out)]
    assert main(argv) == 0
    assert '| right if they agree |' in capsys.readouterr().out
    rows = json.loads(out.read_text())['agreement']
    assert {r['part'] for r in rows} == {'train', 'test'} and len(rows) == 10


def test_probe_cli_missing_cache_is_exit_2(tmp_path, capsys):
    assert main(['policy', 'probe', '--artifacts', str(tmp_path / 'none')]) == 2
    assert 'ludo cache build' in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        main(['policy', 'probe', '--artifacts', str(tmp_path), '--json', str(tmp_path)])
    assert stop.value.code == 2


class _ConstantQ:
    """A Q-policy whose values favour stopping (or moving north) everywhere: the first-decision
    values and their outcome are then known exactly."""

    name = 'constant-q'

    def __init__(self, prefer_stop: bool, k: int = 28, max_range: int = 4):
        self.q = np.full(k, 0.1, np.float32)
        self.q[6 * max_range if prefer_stop else 0] = 0.3  # stop range 1, or north range 1
        self.last_q = None

    def reset(self, num_envs, seed):
        pass

    def act(self, obs, ctx):
        b = len(ctx.t)
        self.last_q = np.tile(self.q, (b, 1))
        return self.last_q.argmax(1)


def test_first_decision_values_of_a_stopping_policy_are_what_stopping_pays():
    from ludo_policy.probe import first_decision_values
    from ludo_sim.aod.core import EnvConfig

    tables = _tables(0)
    stop = first_decision_values(_ConstantQ(True), tables, EnvConfig(), 'test', 400, seed=3)
    assert sum(r.episodes for r in stop) == 400 and {r.level for r in stop} <= {'none', 'partial'}
    for r in stop:
        assert r.moved == 0 and r.q_chosen == pytest.approx(0.3) and r.q_stop == pytest.approx(0.3)
        assert r.realised == pytest.approx(r.true_stop)  # it stops at once: earns exactly that
        assert r.move_minus_stop == pytest.approx(-0.2)
    move = first_decision_values(_ConstantQ(False), tables, EnvConfig(), 'test', 400, seed=3)
    assert all(r.moved == 1 and r.move_minus_stop == pytest.approx(0.2) for r in move)
    assert [r.true_stop for r in move] == [r.true_stop for r in stop]  # same start views


def _smoke_run(tmp_path, method: str, parts=None):
    """A `smoke` run of ``method`` trained through the CLI on cached ``parts`` (train, test)."""
    for part, tables in zip(('train', 'test'), parts or (_tables(0), _tables(1))):
        tables.save(tmp_path / 'cache' / 'split1' / part)
    run = tmp_path / method
    train = ['policy', 'train', '--method', method, '--artifacts', str(tmp_path), '--split', '1']
    assert main([*train, '--config', 'smoke', '--out', str(run), '--no-progress']) == 0
    return run


def test_probe_cli_reads_a_trained_policys_values(tmp_path, capsys):
    run = _smoke_run(tmp_path, 'map')
    out = tmp_path / 'probe.json'
    args = ['policy', 'probe', '--artifacts', str(tmp_path), '--policy', str(run)]
    assert main([*args, '--episodes', '60', '--json', str(out)]) == 0
    assert '| Q of the action taken | return earned |' in capsys.readouterr().out
    values = json.loads(out.read_text())['values']
    assert {v['part'] for v in values} == {'train', 'test'}
    for part in ('train', 'test'):
        assert sum(v['episodes'] for v in values if v['part'] == part) == 60
    assert all(0 <= v['moved'] <= 1 for v in values)
    with pytest.raises(SystemExit) as stop:  # a missing --policy: refused while parsing
        main([*args[:-1], str(tmp_path / 'nope')])
    assert stop.value.code == 2


def _cell_tables(seed: int):
    """Tables whose purified features encode the view's grid cell (the same code in every
    environment) and whose classifier is right exactly at the lowest altitude level: the true
    next features then tell where a move leads and whether the classifier will be right there."""
    tables = synthetic_tables(GRID, 8, seed=seed, feature_dim=8, purified=True)
    cells = np.array(list(GRID.cells()), np.float32)  # [V, 3] (i, j, k)
    low = cells[:, 2] == 0
    code = np.zeros((GRID.num_views, 8), np.float32)
    code[:, :3] = cells / np.array(GRID.shape, np.float32)
    code[:, 3], code[:, 4] = low, ~low
    tables.features_purified = np.broadcast_to(code, tables.features_purified.shape).astype(
        np.float16
    )
    truth = np.asarray(tables.class_index)[:, None]
    tables.predicted = np.where(low[None, :], truth, (truth + 1) % 10).astype(
        tables.predicted.dtype
    )
    return tables, code


def test_world_model_probe_measures_the_predictor_it_reads(tmp_path, capsys):
    """A trained WMPL run whose l_psi is then set to predict one constant vector c: its cosine
    to the true next features is known exactly, and so is the probe's verdict on the rest."""
    import torch

    from ludo_policy.learners.loop import CHECKPOINT_FILE
    from ludo_sim.aod.core import move_table

    (train, code), (test, _) = _cell_tables(0), _cell_tables(1)
    parts = {'train': train, 'test': test}
    run = _smoke_run(tmp_path, 'wmpl', (train, test))
    state = torch.load(run / CHECKPOINT_FILE, weights_only=True)
    c = torch.tensor(code[7])  # the code of view 7, as the prediction of every move
    state['aux']['predictor.net.4.weight'].zero_()
    state['aux']['predictor.net.4.bias'].copy_(c)
    torch.save(state, run / CHECKPOINT_FILE)
    out = tmp_path / 'probe.json'
    args = ['policy', 'probe', '--artifacts', str(tmp_path), '--world-model', str(run)]
    assert main([*args, '--episodes', '5000', '--json', str(out)]) == 0
    assert "| error / copy's | centred cos: predicted | copy |" in capsys.readouterr().out
    model = json.loads(out.read_text())['world_model']
    rows = {r['part']: r for r in model if r['level'] == 'all'}
    for part in parts:  # and per start occlusion level, which add up to all starts
        levels = [r for r in model if r['part'] == part and r['level'] != 'all']
        assert {r['level'] for r in levels} <= {'none', 'partial'} and len(levels) >= 1
        assert sum(r['starts'] for r in levels) == rows[part]['starts']

    def unit(x):
        return x / np.linalg.norm(x, axis=-1, keepdims=True)

    train_ok = np.asarray(train.valid) & np.asarray(train.localisable)
    centre = unit(code)[np.nonzero(train_ok)[1]].mean(0)  # the train views' mean feature

    def centred(x):
        return unit(unit(x) - centre)

    nxt = move_table(GRID, 4)[:, :24]  # every move (stop is 24..27)
    for part, tables in parts.items():
        r = rows[part]
        ok = np.asarray(tables.valid) & np.asarray(tables.localisable)
        assert r['starts'] == int(ok.sum())  # fewer start views than asked: all of them
        env, view = np.nonzero(ok)
        to = nxt[view]
        real = np.concatenate([ok, np.zeros((8, 1), bool)], 1)[env[:, None], to]
        assert r['transitions'] == int(real.sum())
        going = centred(code[np.where(real, to, 0)])  # [S, M, D] where each move leads
        want = (going @ centred(c.numpy()))[real]
        assert r['cos_predicted'] == pytest.approx(want.mean(), abs=2e-3)
        copy = (centred(code[view])[:, None] * going).sum(-1)[real]
        assert r['cos_copy'] == pytest.approx(copy.mean(), abs=2e-3)
        # eq. 9's error of the constant prediction over the error of copying the current view
        true_unit = unit(code[np.where(real, to, 0)])
        err_pred = ((unit(c.numpy()) - true_unit) ** 2).sum(-1)[real].mean()
        err_copy = ((unit(code[view])[:, None] - true_unit) ** 2).sum(-1)[real].mean()
        assert r['err_ratio'] == pytest.approx(err_pred / err_copy, rel=1e-3)
        # the true next features say exactly where the classifier is right (the lowest level)
        assert r['auc_actual'] > 0.99 and r['pick_actual'] > r['pick_random']
        assert r['auc_predicted'] == pytest.approx(0.5)  # one score for every move: no ranking
        assert r['stay'] == pytest.approx(float(tables.correct[env, view].mean()))
        assert 0 <= r['own_moves'] <= 1
        if r['own_moves'] > 0:  # the constant prediction, scored on the policy's own moves
            assert min(want) - 1e-3 <= r['own_cos_predicted'] <= max(want) + 1e-3


def test_world_model_probe_refuses_a_run_without_a_predictor(tmp_path, capsys):
    run = _smoke_run(tmp_path, 'map')
    args = ['policy', 'probe', '--artifacts', str(tmp_path), '--world-model']
    assert main([*args, str(run)]) == 2
    assert "method 'map' has no feature predictor" in capsys.readouterr().err
    assert main([*args, str(tmp_path / 'nope')]) == 2
    assert 'no such run directory' in capsys.readouterr().err
