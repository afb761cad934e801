"""Evaluation bookkeeping (levels, confusions) and a miniature benchmark run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ludo_perception.benchmark import BENCHMARKS, get_benchmark, run_benchmark
from ludo_perception.data import SliceSample
from ludo_perception.evaluate import by_level, evaluate, plot_confusions, score
from ludo_perception.models import Classifier
from ludo_perception.train import TrainConfig

torch.set_num_threads(1)


def test_score_counts_and_confusion():
    labels = np.array([0, 0, 1, 2, 2, 2])
    preds = np.array([0, 1, 1, 2, 0, 2])
    probs = np.full((6, 10), 0.02, np.float32)
    probs[np.arange(6), preds] = 0.82  # every prediction 82 % sure, 4 of 6 right
    res = score(labels, probs)
    assert res.count == 6 and res.accuracy == pytest.approx(4 / 6)
    assert res.ece == pytest.approx(abs(4 / 6 - 0.82), abs=1e-6)  # one confidence bin
    assert res.confusion.sum() == 6 and res.confusion[2, 0] == 1 and res.confusion[0, 1] == 1
    d = res.to_dict()
    assert d['per_class']['rav4'] == {'count': 2, 'accuracy': 0.5}
    assert d['per_class']['sup']['accuracy'] is None  # class 7 absent


def test_expected_calibration_error_weights_bins_by_their_share():
    from ludo_perception.evaluate import expected_calibration_error

    confidence = np.array([0.95, 0.95, 0.95, 0.95, 0.55, 0.55])
    correct = np.array([1, 1, 1, 1, 0, 1])
    # bin of 0.95: accuracy 1.0 (gap 0.05, 4/6 of samples); bin of 0.55: 0.5 (gap 0.05, 2/6)
    assert expected_calibration_error(confidence, correct) == pytest.approx(0.05)
    assert expected_calibration_error(np.ones(3), np.ones(3)) == pytest.approx(0.0)
    assert np.isnan(expected_calibration_error(np.zeros(0), np.zeros(0)))


def test_evaluate_by_level_on_slices(tmp_path, world_factory):
    world = world_factory(tmp_path, num_targets=4, num_views=8, full_every=3)
    samples = [
        SliceSample.from_annotation(tmp_path, a, v)
        for _, _, views in world
        for v, a in enumerate(views)
        if a is not None
    ]
    levels = by_level(samples, max_per_level=5, seed=0)
    assert len(levels['none']) == 5 and len(levels['full']) == 5 and levels['partial'] == []
    assert all(s.bbox == (21, 21, 43, 43) for s in levels['full'])  # occluded box scaled to 64 px
    clf = Classifier.create('resnet18', 32)
    res = evaluate(clf, levels)
    assert res['all'].count == 10 and res['localisable'].count == 5 and res['partial'].count == 0
    bins = res['none'].to_dict()['by_bbox_size_px']
    assert (
        sum(b['count'] for b in bins.values())
        == 5
        == bins['12-16']['count'] + bins['16-24']['count']
    )
    assert res['full'].by_size is None
    vis = res['all'].to_dict()['by_visible_fraction']
    assert list(vis) == ['0-25%', '25-50%', '50-75%', '75-100%']
    assert sum(b['count'] for b in vis.values()) == 10  # every view in one bin
    preds = clf.predict(np.stack([np.zeros((32, 32, 3), np.uint8)]))
    assert preds.shape == (1, 10)
    png = plot_confusions({'none': res['none'], 'full': res['full']}, tmp_path / 'c.png', 't')
    assert png.stat().st_size > 1000


def test_partial_views_are_also_reported_in_finer_visibility_bins():
    from ludo_perception.evaluate import PARTIAL_BINS, LevelResult, summary_lines, visibility_table

    vis = [0.1, 0.2, 0.3, 0.6, 0.7, 0.8, 0.89]
    samples = [
        SliceSample(Path('x.png'), (0, 0, 4, 4), 0, 'partial', 'e/0', -1, None, v) for v in vis
    ]
    correct = np.array([0, 1, 0, 1, 1, 1, 0], bool)
    table = visibility_table(samples, correct, PARTIAL_BINS)
    assert list(table) == ['10-25%', '25-50%', '50-75%', '75-90%']
    assert [b['count'] for b in table.values()] == [2, 1, 2, 2]
    assert [b['accuracy'] for b in table.values()] == [0.5, 0.0, 1.0, 0.5]
    res = LevelResult(7, 4 / 7, np.zeros((10, 10), np.int64), by_visibility=table)
    lines = summary_lines('test', {'partial': res})
    assert lines[1].split() == [
        'partial,',
        'visible',
        '10-25%',
        '0.500',
        '(n=2)',
        '25-50%',
        '0.000',
        '(n=1)',
        '50-75%',
        '1.000',
        '(n=2)',
        '75-90%',
        '0.500',
        '(n=2)',
    ]
    assert res.to_dict()['by_visible_fraction'] == table


def test_benchmark_configs_are_valid():
    from ludo_perception.models import ARCHITECTURES

    for cfg in BENCHMARKS.values():
        assert set(cfg.models) <= set(ARCHITECTURES)
    assert len(BENCHMARKS['quick'].models) == 5
    cfg = get_benchmark('quick', ['resnet18'], epochs=2, max_per_level=7)
    assert cfg.models == ('resnet18',) and cfg.train.epochs == 2 and cfg.max_per_level == 7
    assert BENCHMARKS['quick'].train.epochs != 2  # the named config is not mutated
    with pytest.raises(ValueError, match='lenet'):
        get_benchmark('quick', ['lenet'])


@pytest.mark.slow
def test_miniature_benchmark_writes_json_and_png(tmp_path, world_factory):
    world = world_factory(tmp_path / 'd', num_targets=6, num_views=6)
    samples = [
        SliceSample.from_annotation(tmp_path / 'd', a, v)
        for _, _, views in world
        for v, a in enumerate(views)
        if a is not None
    ]
    train_envs = {name for name, _, _ in world[:4]}
    pool_easy = [s for s in samples if s.env_name in train_envs]
    pool_hard = [s for s in samples if s.env_name not in train_envs]
    cfg = get_benchmark('quick', ['resnet18', 'vit_t4_cpu'])
    cfg = type(cfg)(
        models=cfg.models,
        train=TrainConfig(input_size=32, epochs=1, max_samples=8, batch_size=4, threads=1),
        max_per_level=0,
    )
    results = run_benchmark(
        cfg, pool_easy, pool_easy, pool_hard, tmp_path / 'out', progress=False, log=lambda *_: None
    )
    saved = json.loads((tmp_path / 'out' / 'benchmark.json').read_text())
    assert list(saved['models']) == ['resnet18', 'vit_t4_cpu'] == list(results['models'])
    for entry in saved['models'].values():
        easy_n = entry['easy']['all']['count']
        assert 0 < easy_n < len(pool_easy)  # training/validation views excluded
        assert entry['hard']['all']['count'] == len(pool_hard)
        assert entry['params_millions'] > 1
    assert (tmp_path / 'out' / 'benchmark.png').stat().st_size > 1000
    assert (tmp_path / 'out' / 'vit_t4_cpu.pt').is_file()
