"""Training loop: configs, and that a few epochs really learn a separable problem."""

from __future__ import annotations

from dataclasses import asdict, replace

import numpy as np
import pytest

from ludo_perception.data import SliceSample, crop_box, split_train_val, subsample
from ludo_perception.train import (
    CONFIGS,
    TrainConfig,
    format_config,
    named_config,
    save_run,
    train_classifier,
)


def test_named_configs_and_overrides():
    assert named_config('default').arch == 'resnet18'
    assert named_config('paper').input_size == 224
    assert named_config('default', epochs=3, lr=None).epochs == 3  # None = keep the default
    with pytest.raises(ValueError, match='nosuch'):
        named_config('nosuch')
    with pytest.raises(ValueError, match='learning_rate'):
        named_config('default', learning_rate=1.0)
    with pytest.raises(ValueError, match='input_size'):
        TrainConfig(input_size=8)
    text = format_config(CONFIGS['default'])
    assert all(k in text for k in asdict(CONFIGS['default']))
    import argparse

    from ludo_perception.cli import register_perception

    # `perception train --config` offers exactly the named configs (spelled in the parser so
    # --help needs no torch)
    root = argparse.ArgumentParser()
    register_perception(root.add_subparsers())
    with pytest.raises(SystemExit):
        root.parse_args(
            ['perception', 'train', '--data', '.', '--artifacts', '.', '--config', 'x']
        )
    for name in CONFIGS:
        args = root.parse_args(
            ['perception', 'train', '--data', '.', '--artifacts', '.', '--config', name]
        )
        assert args.config == name


def test_validation_holds_out_whole_targets_and_subsample_is_stratified(tmp_path):
    samples = [
        SliceSample(tmp_path / f'{e}-{v}.png', (0, 0, 4, 4), e % 3, 'none', f'env/{e}', v)
        for e in range(10)
        for v in range(6)
    ]
    train, val = split_train_val(samples, 0.2, np.random.default_rng(0))
    assert {s.env_name for s in train}.isdisjoint({s.env_name for s in val})
    assert len(val) == 12 and len(train) == 48
    picked = subsample(train, 9, np.random.default_rng(0))
    counts = np.bincount([s.class_index for s in picked], minlength=3)
    assert counts.max() - counts.min() <= 1 and len(set(picked)) == 9


def test_crop_is_square_around_the_box_and_edge_padded():
    image = np.zeros((40, 40, 3), np.uint8)
    image[10:20, 5:35] = 255  # a 30 x 10 white bar
    crop = crop_box(image, (5, 10, 35, 20), margin=0.0, size=30)
    assert crop.shape == (30, 30, 3)
    assert crop[15, :].min() == 255  # the bar spans the full width ...
    assert crop[:5, 15].max() == 0 and crop[-5:, 15].max() == 0  # ... and a third of the height
    edge = crop_box(image, (0, 0, 6, 6), margin=0.5, size=12)  # leaves the image: padded
    assert edge.shape == (12, 12, 3)
    with pytest.raises(ValueError, match='outside'):
        crop_box(image, (50, 50, 60, 60), 0.1, 8)


@pytest.mark.slow
def test_a_few_epochs_learn_two_separable_classes(tmp_path, world_factory, slice_factory):
    # classes 0..9 twice, 13 views each
    world = world_factory(tmp_path, num_targets=20, num_views=14)
    samples = [
        SliceSample.from_annotation(tmp_path, a, v)
        for _, cls, views in world
        for v, a in enumerate(views)
        if a is not None and cls in (0, 5)
    ]
    config = TrainConfig(
        input_size=32,
        epochs=8,
        batch_size=16,
        # 2e-3 (the configs' rate) learned this problem at seed 0 on an Intel AVX-512 machine;
        # on an AMD AVX2 one it failed it (one class for every crop) at seeds 0 and 2 of 0-3,
        # and with 16 epochs still at seeds 4 and 5 of 0-5: ~26 steps from scratch on 52 crops.
        # 5e-4 learned it at all 16 seeds tried there
        lr=5e-4,
        max_samples=0,
        val_fraction=0.0,
        patience=8,
        threads=1,
        rotation_deg=0.0,
    )
    clf = train_classifier(samples, config, progress=False, log=lambda *_: None)
    rng = np.random.default_rng(1)
    # class 0: 14 x 6 px, class 5: 14 x 8 px: after the bbox-scaled crop only the aspect differs
    test = [slice_factory(rng, c) for c in (0, 5) * 15]  # fresh slices, same drawing
    assert clf.config['input_purifier'] == 'mask'  # 'auto' with masks present
    pur = clf.input_purifier
    crops = np.stack(
        [crop_box(pur.purify(img, box, mask), box, clf.crop_margin, 32) for img, mask, box in test]
    )
    acc = (clf.predict(crops).argmax(1) == np.array([0, 5] * 15)).mean()
    assert acc >= 0.8, acc
    path = save_run(clf, tmp_path / 'run')
    assert path.name == 'classifier.pt' and (tmp_path / 'run' / 'train_metrics.json').is_file()


def test_augment_is_seeded_and_keeps_shape_and_range(rng):
    import torch

    from ludo_perception.data import Augment, batches

    x = torch.from_numpy(rng.integers(0, 256, (6, 24, 24, 3), dtype=np.uint8))
    aug = Augment(rotation_deg=10, jitter=0.3, crop_scale=0.7)
    a = aug(x, torch.Generator().manual_seed(3))
    b = aug(x, torch.Generator().manual_seed(3))
    assert a.shape == (6, 24, 24, 3) and torch.equal(a, b)
    assert float(a.min()) >= 0 and float(a.max()) <= 255
    assert not torch.equal(a, aug(x, torch.Generator().manual_seed(4)))
    identity = Augment(rotation_deg=0, jitter=0, crop_scale=1.0)(
        x, torch.Generator().manual_seed(0)
    )
    # without rotation/zoom/jitter only flips remain: each image equals a flip of its input
    for i in range(6):
        flips = [x[i], x[i].flip(0), x[i].flip(1), x[i].flip(0).flip(1)]
        assert any(torch.allclose(identity[i], f.float(), atol=1e-3) for f in flips)
    order = torch.cat(list(batches(10, 4, torch.Generator().manual_seed(0))))
    assert len(order) == 8 and len(set(order.tolist())) == 8


def test_temperature_scaling_recovers_an_overconfident_scale_and_is_saved(tmp_path):
    import torch

    from ludo_perception.inference import Inference
    from ludo_perception.models import Classifier
    from ludo_perception.train import fit_temperature

    gen = torch.Generator().manual_seed(0)
    true_logits = 2.0 * torch.randn(4000, 10, generator=gen)
    labels = torch.multinomial(torch.softmax(true_logits, 1), 1, generator=gen).squeeze(1)
    # a network 3x too sure of itself: the fitted temperature undoes exactly that
    assert fit_temperature(3.0 * true_logits, labels) == pytest.approx(3.0, rel=0.08)
    clf = Classifier.create('resnet18', 32)
    clf.temperature = 2.5
    crops = np.random.default_rng(0).integers(0, 255, (3, 32, 32, 3), dtype=np.uint8)
    loaded = Classifier.load(clf.save(tmp_path / 'c.pt'))
    assert loaded.temperature == 2.5
    loaded.inference = Inference(precision='fp32', engine='torch')  # same arithmetic as clf
    np.testing.assert_allclose(loaded.predict(crops), clf.predict(crops), atol=1e-5)
    sharp = Classifier.load(tmp_path / 'c.pt')
    sharp.inference = loaded.inference
    sharp.temperature = 1.0  # a lower temperature gives sharper probabilities
    assert sharp.predict(crops).max(1).mean() > loaded.predict(crops).max(1).mean()


def _samples(root, world) -> list[SliceSample]:
    return [
        SliceSample.from_annotation(root, a, v)
        for _, _, views in world
        for v, a in enumerate(views)
        if a is not None
    ]


def test_temperature_is_fitted_on_the_held_out_targets_views_of_the_calibration_pool(
    tmp_path, world_factory
):
    samples = _samples(tmp_path, world_factory(tmp_path, num_targets=20, num_views=14))
    config = TrainConfig(
        input_size=32, epochs=1, batch_size=16, max_samples=0, val_fraction=0.3, threads=1
    )
    train_envs = {s.env_name for s in split_train_val(samples, 0.3, np.random.default_rng(0))[0]}
    # the pool: two training targets' views and every view of the held-out ones
    pool = [s for s in samples if s.env_name in sorted(train_envs)[:2]] + [
        s for s in samples if s.env_name not in train_envs
    ]
    clf = train_classifier(
        samples, config, progress=False, log=lambda *_: None, calibration_pool=pool
    )
    held_out = sum(s.env_name not in train_envs for s in samples)
    # only the held-out targets' pool views join the validation crops, never a training one
    assert clf.metrics['calibration_crops'] == {'clear': held_out, 'other': held_out}
    assert clf.temperature == pytest.approx(clf.metrics['temperature']) and clf.temperature > 0


def test_partial_share_adds_only_the_training_targets_occluded_views(tmp_path, world_factory):
    samples = _samples(tmp_path, world_factory(tmp_path, num_targets=20, num_views=14))
    clear, occluded = samples[::2], samples[1::2]  # stand-ins for the two occlusion levels
    config = TrainConfig(
        input_size=32, epochs=1, batch_size=16, max_samples=40, val_fraction=0.3, threads=1
    )
    used: list = []
    train_classifier(
        clear,
        replace(config, partial_share=0.5),
        progress=False,
        log=lambda *_: None,
        used=used,
        calibration_pool=occluded,
    )
    train_envs = {s.env_name for s in split_train_val(clear, 0.3, np.random.default_rng(0))[0]}
    extra = [s for s in used if s in occluded]
    assert len(extra) == 20  # half as many as the 40 clear training crops
    assert {s.env_name for s in extra} <= train_envs  # never a held-out target's view
    baseline: list = []
    train_classifier(
        clear,
        config,
        progress=False,
        log=lambda *_: None,
        used=baseline,
        calibration_pool=occluded,
    )
    assert not any(s in occluded for s in baseline)  # the default trains on clear views only
    with pytest.raises(ValueError, match='partial_share'):
        TrainConfig(partial_share=-0.1)
