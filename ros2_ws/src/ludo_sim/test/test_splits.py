"""Splits: paper proportions, the refined-subset rule, open area kept out of AOD lists."""

from __future__ import annotations

import pytest

from ludo_sim.dataset import LudoDataset
from ludo_sim.layout import EnvId
from ludo_sim.splits import make_split, refined_subset, train_count

PAPER_ENVS = [EnvId(str(r), s, t) for r in range(1, 11) for s in range(1, 5) for t in range(1, 6)]
OPEN_AREA = [EnvId('k', 1, t) for t in range(1, 6)]


def test_split1_by_trial_paper_size() -> None:
    split = make_split(PAPER_ENVS + OPEN_AREA, 'trial')
    assert len(split.train) == 120 and len(split.test) == 80
    assert {e.trial for e in split.train} == {1, 2, 3} and {e.trial for e in split.test} == {4, 5}
    assert split.train_values == ('1', '2', '3')
    assert split.open_area == tuple(OPEN_AREA)
    assert not any(e.is_open_area for e in split.train + split.test)
    assert set(split.classifier_train) == set(split.train) | set(OPEN_AREA)


def test_split2_by_region_paper_size() -> None:
    split = make_split(PAPER_ENVS, 'region')
    assert {e.region for e in split.train} == {str(r) for r in range(1, 7)}
    # numeric, not lexicographic order
    assert {e.region for e in split.test} == {
        '7',
        '8',
        '9',
        '10',
    }
    assert len(split.train) == 120 and len(split.test) == 80


def test_refined_subset_is_50_diverse_and_deterministic() -> None:
    subset = refined_subset(PAPER_ENVS + OPEN_AREA)
    assert len(subset) == 50 and subset == refined_subset(list(reversed(PAPER_ENVS)))
    assert {e.region for e in subset} == {str(r) for r in range(1, 11)}
    assert {(e.region, e.trial) for e in subset} == {
        (str(r), t) for r in range(1, 11) for t in range(1, 6)
    }
    assert {(e.region, e.subregion) for e in subset} == {
        (str(r), s) for r in range(1, 11) for s in range(1, 5)
    }
    for scheme in ('trial', 'region'):
        split = make_split(PAPER_ENVS, scheme, refined=True)
        assert (len(split.train), len(split.test)) == (
            30,
            20,
        ) and split.name == f'{scheme}-refined'


def test_refined_subset_skips_absent_envs() -> None:
    envs = [e for e in PAPER_ENVS if not (e.region == '1' and e.subregion == 2)]
    subset = refined_subset(envs)
    assert len(subset) == 50 and all(e in set(envs) for e in subset)


@pytest.mark.parametrize(
    'n, train', [(0, 0), (1, 1), (2, 1), (3, 2), (4, 3), (5, 3), (10, 6), (7, 5)]
)
def test_train_count_keeps_the_paper_proportion(n: int, train: int) -> None:
    assert train_count(n) == train


def test_small_worlds_and_bad_scheme() -> None:
    envs = [EnvId(str(r), 1, t) for r in (1, 2, 3) for t in (1, 2)]
    split = make_split(envs, 'region')
    assert split.train_values == ('1', '2') and {e.region for e in split.test} == {'3'}
    split = make_split(envs, 'trial')
    assert {e.trial for e in split.train} == {1} and {e.trial for e in split.test} == {2}
    with pytest.raises(ValueError, match="split scheme 'random' unknown"):
        make_split(envs, 'random')


def test_split_of_a_dataset_and_cli(tree_factory, tmp_path, capsys) -> None:
    import json

    from ludo_bringup.cli import main as ludo

    root = tree_factory(regions=('1', '2', 'k'), trials=(1, 2, 3), classes=('vezel',), zs=(120.0,))
    ds = LudoDataset.open(root)
    split = make_split(ds.all_env_ids, 'region')
    assert (
        split.train_values == ('1',)
        and {e.region for e in split.test} == {'2'}
        and len(split.open_area) == 3
    )
    out = tmp_path / 'split.json'
    assert (
        ludo(
            [
                'dataset',
                'splits',
                str(root),
                '--scheme',
                'trial',
                '--out',
                str(out),
                '--no-progress',
            ]
        )
        == 0
    )
    doc = json.loads(out.read_text())
    assert doc['train'] == ['1-1-1', '1-1-2', '2-1-1', '2-1-2'] and doc['test'] == [
        '1-1-3',
        '2-1-3',
    ]
    assert doc['open_area'] == ['k-1-1', 'k-1-2', 'k-1-3']
    assert 'train 4 envs' in capsys.readouterr().out
