"""fitted-q: fitted Q iteration on the train tables, acting from the current view only."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ludo_bringup.cli import main
from ludo_policy.evaluate import evaluate
from ludo_policy.fitted_q import FittedQConfig, FittedQPolicy, fit_fitted_q
from ludo_policy.methods import TRAIN_TUNED_NAMES, build_policy
from ludo_policy.oracle import OraclePolicy, solve
from ludo_sim.aod.core import Dynamics, EnvConfig
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.aod.testing import TINY_GRID, hand_tables
from ludo_sim.grid import GridSpec

SMALL = FittedQConfig(hidden=64, epochs=40, batch_size=16, val_fraction=0.25)


def cue_tables(num_envs: int, seed: int):
    """Environment e's target is recognised exactly in column c_e of the grid (c_e drawn per
    environment), and every view's features say how far that column is (one-hot of c_e - j):
    the best memoryless policy reads the cue, flies there in one move and stops."""
    rng = np.random.default_rng(seed)
    column = rng.integers(0, 3, size=num_envs)
    cells = list(TINY_GRID.cells())
    correct = {
        e: [index for index, (_, j, _) in enumerate(cells) if j == column[e]]
        for e in range(num_envs)
    }
    tables = hand_tables(num_envs, correct_views=correct, feature_dim=None)
    features = np.zeros((num_envs, TINY_GRID.num_views, 8), np.float16)
    for e in range(num_envs):
        for index, (_, j, _) in enumerate(cells):
            features[e, index, column[e] - j + 2] = 1.0
    tables.features = features
    tables.validate()
    return tables


def test_it_reads_the_cue_and_earns_the_oracles_return_in_unseen_environments():
    train, test = cue_tables(16, seed=0), cue_tables(12, seed=1)
    config = EnvConfig()
    model = fit_fitted_q(train, config, SMALL)
    policy = FittedQPolicy(model, test, config.t_max)
    got = evaluate(policy, test, config, episodes=600, seed=3).summary()
    dynamics = Dynamics(test, config)
    oracle = evaluate(OraclePolicy(solve(dynamics)), test, config, episodes=600, seed=3)
    passive, _ = build_policy('passive', test, config)
    floor = evaluate(passive, test, config, episodes=600, seed=3).summary()
    assert got['strict_recognition_rate'] == 1.0
    assert got['return'] == pytest.approx(oracle.summary()['return'], abs=0.005)
    assert got['return'] > floor['return'] + 0.3
    assert [s['decisions_left'] for s in model.report['stages']] == [1, 2, 3, 4]


def test_it_is_fitted_on_the_train_tables_only():
    grid = GridSpec.regular(5, 5, 3)
    train = synthetic_tables(grid, 8, seed=0, feature_dim=16, purified=True)
    test = synthetic_tables(grid, 6, seed=1, feature_dim=16, purified=True)
    config = EnvConfig()
    assert 'fitted-q' in TRAIN_TUNED_NAMES
    policy, extra = build_policy('fitted-q', test, config, train_tables=train)
    # the same observations with every answer of the classifier changed: the same actions
    flipped = synthetic_tables(grid, 6, seed=1, feature_dim=16, purified=True)
    flipped.predicted[:] = (flipped.class_index[:, None] + 1) % 10
    other, _ = build_policy('fitted-q', flipped, config, train_tables=train)
    a = evaluate(policy, test, config, episodes=200, seed=0).records
    b = evaluate(other, flipped, config, episodes=200, seed=0).records
    assert (a.actions == b.actions).all()
    assert extra['fitted_q']['held_out_envs'] == 2


def test_the_same_seed_fits_the_same_networks_and_leaves_torch_as_it_was():
    import torch

    train = synthetic_tables(TINY_GRID, 6, seed=0, feature_dim=8, purified=True)
    config = EnvConfig()
    torch.manual_seed(123)
    threads = torch.get_num_threads()
    expected = torch.rand(1)
    torch.manual_seed(123)
    one = fit_fitted_q(train, config, FittedQConfig(hidden=16, epochs=2, seed=4))
    assert torch.rand(1) == expected and torch.get_num_threads() == threads
    two = fit_fitted_q(train, config, FittedQConfig(hidden=16, epochs=2, seed=4))
    x = one.inputs(train)
    for a, b in zip(one.stages, two.stages):
        assert torch.equal(a(x), b(x))


def test_tables_without_features_or_with_other_features_are_clear_errors():
    config = EnvConfig()
    with pytest.raises(ValueError, match='needs cached image features'):
        fit_fitted_q(hand_tables(4, feature_dim=None), config, FittedQConfig(epochs=1))
    model = fit_fitted_q(cue_tables(4, seed=0), config, FittedQConfig(hidden=8, epochs=1))
    with pytest.raises(ValueError, match='observation inputs'):
        FittedQPolicy(model, hand_tables(4, feature_dim=4), config.t_max)


def test_ludo_policy_eval_fits_it_on_the_train_part(tmp_path):
    grid = GridSpec.regular(5, 5, 3)
    for seed, part in enumerate(('train', 'test')):
        synthetic_tables(grid, 6, seed=seed, feature_dim=16, purified=True).save(
            tmp_path / 'cache' / 'split1' / part
        )
    out = tmp_path / 'eval.json'
    argv = ['policy', 'eval', '--method', 'fitted-q', '--artifacts', str(tmp_path)]
    argv += ['--parts', 'test', '--episodes', '100', '--json', str(out), '--no-progress']
    assert main(argv) == 0
    res = json.loads(out.read_text())
    assert res['test']['episodes'] == 100 and 'train' not in res
    assert len(res['test']['fitted_q']['stages']) == 4


def test_coverage_limits_the_transitions_it_regresses():
    train = cue_tables(16, seed=0)
    config = EnvConfig()
    whole = fit_fitted_q(train, config, FittedQConfig(hidden=8, epochs=1, val_fraction=0.25))
    part = fit_fitted_q(
        train, config, FittedQConfig(hidden=8, epochs=1, val_fraction=0.25, coverage=0.1)
    )
    assert part.report['transitions'] == pytest.approx(0.1 * whole.report['transitions'], rel=0.2)
    with pytest.raises(ValueError, match='coverage'):
        fit_fitted_q(train, config, FittedQConfig(coverage=0.0))


def _cached_train(tmp_path, seed: int = 0):
    """Synthetic train tables saved as a cache part and read back (memory-mapped), as
    ``ludo policy eval`` and the policy node read them."""
    from ludo_sim.aod.tables import ViewTables

    part = tmp_path / 'cache' / 'split1' / 'train'
    synthetic_tables(TINY_GRID, 6, seed=seed, feature_dim=8, purified=True).save(part)
    return ViewTables.load(part), part


def test_the_fit_is_kept_beside_the_cached_tables_and_read_back_bit_for_bit(tmp_path):
    import torch

    from ludo_policy.fitted_q import CACHE_FOLDER, cached_fit

    train, part = _cached_train(tmp_path)
    config, settings = EnvConfig(), FittedQConfig(hidden=8, epochs=1, seed=3)
    first = cached_fit(train, config, settings)
    (path,) = (part.parent / CACHE_FOLDER).glob('train-*.pt')
    assert first.loaded_from is None
    written = path.stat().st_mtime_ns
    again = cached_fit(train, config, settings)
    assert again.loaded_from == path and path.stat().st_mtime_ns == written  # read, not refitted
    assert again.report == first.report and np.array_equal(again.mean, first.mean)
    fresh = fit_fitted_q(train, config, settings)  # what a process without the file fits
    x = first.inputs(train)
    for a, b in zip(fresh.stages, again.stages):
        assert torch.equal(a(x), b(x))
    records = [
        evaluate(FittedQPolicy(m, train, config.t_max), train, config, episodes=60, seed=1).records
        for m in (fresh, again)
    ]
    assert (records[0].actions == records[1].actions).all()


def test_other_settings_other_tables_or_a_damaged_file_are_fitted_again(tmp_path):
    from dataclasses import replace

    from ludo_policy.fitted_q import CACHE_FOLDER, cached_fit

    train, part = _cached_train(tmp_path)
    config, settings = EnvConfig(), FittedQConfig(hidden=8, epochs=1)
    cached_fit(train, config, settings)
    assert cached_fit(train, config, replace(settings, seed=1)).loaded_from is None
    assert cached_fit(train, replace(config, t_max=3), settings).loaded_from is None
    assert len(list((part.parent / CACHE_FOLDER).glob('*.pt'))) == 3  # one per setting
    path = cached_fit(train, config, settings).loaded_from
    assert path is not None
    for damage in (b'', b'not a torch file', path.read_bytes()[:1000]):
        path.write_bytes(damage)
        assert cached_fit(train, config, settings).loaded_from is None  # refitted, rewritten
        assert cached_fit(train, config, settings).loaded_from == path
    rebuilt, _ = _cached_train(tmp_path, seed=1)  # the part rebuilt with other contents
    assert cached_fit(rebuilt, config, settings).loaded_from is None
    # not the files as loaded: fitted every time, nothing written
    before = sorted((part.parent / CACHE_FOLDER).glob('*.pt'))
    for other in (
        rebuilt.subset(np.arange(4)),
        replace(rebuilt, predicted=np.array(rebuilt.predicted)),
        synthetic_tables(TINY_GRID, 6, seed=1, feature_dim=8, purified=True),
    ):
        assert cached_fit(other, config, settings).loaded_from is None
    assert sorted((part.parent / CACHE_FOLDER).glob('*.pt')) == before


def test_new_fits_replace_the_oldest_files_of_their_part_and_nothing_else(tmp_path, monkeypatch):
    from dataclasses import replace
    from pathlib import Path

    from ludo_policy.fitted_q import CACHE_FOLDER, KEEP_FITS, cached_fit
    from ludo_sim.aod.tables import ViewTables

    train, part = _cached_train(tmp_path)
    synthetic_tables(TINY_GRID, 6, seed=2, feature_dim=8, purified=True).save(part.parent / 'test')
    folder = part.parent / CACHE_FOLDER
    config, settings = EnvConfig(), FittedQConfig(hidden=8, epochs=1)
    cached_fit(ViewTables.load(part.parent / 'test'), config, settings)
    (other_part,) = folder.glob('test-*.pt')
    other_bytes, other_mtime = other_part.read_bytes(), other_part.stat().st_mtime_ns
    keep = [folder / 'train-notes.pt', folder / 'notes.txt', folder / f'trainx-{"0" * 24}.pt']
    for p in keep:
        p.write_bytes(b'not a fit')
    cached_fit(train, config, settings)
    (old,) = folder.glob('train-????????????????????????.pt')
    for seed in range(1, KEEP_FITS + 1):  # as many setting changes: each refitted
        assert cached_fit(train, config, replace(settings, seed=seed)).loaded_from is None
    fits = sorted(folder.glob('train-????????????????????????.pt'))
    assert len(fits) == KEEP_FITS and old not in fits  # the newest KEEP_FITS are left
    assert cached_fit(train, config, replace(settings, seed=KEEP_FITS)).loaded_from in fits
    assert other_part.read_bytes() == other_bytes  # the other part's fit is untouched
    assert other_part.stat().st_mtime_ns == other_mtime
    assert all(p.read_bytes() == b'not a fit' for p in keep)  # and so is anything else

    def refuse(self, missing_ok=False):
        raise PermissionError(f'{self}: read-only')

    monkeypatch.setattr(Path, 'unlink', refuse)  # a file that cannot be deleted: still fitted
    assert cached_fit(train, config, settings).loaded_from is None
    left = sorted(folder.glob('train-????????????????????????.pt'))
    assert len(left) == KEEP_FITS + 1 and set(fits) < set(left)  # written; none could go


def test_acting_uses_one_torch_thread_and_gives_the_caller_its_threads_back():
    import torch

    train = synthetic_tables(TINY_GRID, 6, seed=0, feature_dim=8, purified=True)
    config = EnvConfig()
    model = fit_fitted_q(train, config, FittedQConfig(hidden=8, epochs=1))
    policy = FittedQPolicy(model, train, config.t_max)
    threads = torch.get_num_threads()
    records = evaluate(policy, train, config, episodes=40, seed=0).records
    assert torch.get_num_threads() == threads
    x = model.inputs(train).reshape(-1, model.mean.size)
    with torch.no_grad():
        many = [net(x) for net in model.stages]
        torch.set_num_threads(1)
        try:
            assert all(torch.equal(a, net(x)) for a, net in zip(many, model.stages))
        finally:
            torch.set_num_threads(threads)
    assert records.actions.shape[0] == 40
