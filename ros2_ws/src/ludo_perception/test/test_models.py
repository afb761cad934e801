"""Architectures, checkpoint round trip, pretrained-weight loading, feature backbones."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ludo_perception.inference import Inference
from ludo_perception.models import (
    ARCHITECTURES,
    Classifier,
    FeatureBackbone,
    build_model,
    load_pretrained_weights,
)

torch.set_num_threads(1)

CPU_ARCHS = ['resnet18', 'resnet50', 'vgg16_cpu', 'convnext_tiny', 'vit_t4_cpu']


@pytest.mark.parametrize('arch', CPU_ARCHS)
def test_forward_shape_on_small_inputs(arch):
    net = build_model(arch, 10, 32).eval()
    with torch.no_grad():
        out = net(torch.randn(2, 3, 32, 32))
    assert out.shape == (2, 10)


def test_unknown_architecture_is_named():
    with pytest.raises(ValueError, match='alexnet'):
        build_model('alexnet')
    assert 'resnet18' in ARCHITECTURES


def test_checkpoint_round_trip_keeps_predictions(tmp_path, rng):
    clf = Classifier.create('resnet18', input_size=32, crop_margin=0.2, config={'lr': 0.1})
    clf.metrics = {'best_val_acc': 0.5}
    crops = rng.integers(0, 256, (5, 40, 40, 3), dtype=np.uint8)  # resized to 32 internally
    before = clf.predict(crops)
    path = clf.save(tmp_path / 'sub' / 'classifier.pt')
    loaded = Classifier.load(path)
    assert (loaded.arch, loaded.input_size, loaded.crop_margin) == ('resnet18', 32, 0.2)
    assert loaded.config == {'lr': 0.1} and loaded.metrics['best_val_acc'] == 0.5
    assert loaded.class_keys == clf.class_keys
    # the model being trained ran torch fp32 (auto); the loaded (frozen) one would take the fast
    # path, whose agreement test_inference.py states: compare the weights on the same path
    loaded.inference = Inference('fp32', 'torch')
    np.testing.assert_allclose(loaded.predict(crops), before, atol=1e-6)
    assert before.shape == (5, 10)
    np.testing.assert_allclose(before.sum(1), 1.0, atol=1e-5)


def test_load_rejects_foreign_files(tmp_path):
    bad = tmp_path / 'x.pt'
    torch.save({'format': 'something-else'}, bad)
    with pytest.raises(ValueError, match='something-else'):
        Classifier.load(bad)
    with pytest.raises(FileNotFoundError, match='nope.pt'):
        Classifier.load(tmp_path / 'nope.pt')


def _torchvision_models():
    """torchvision.models, imported by the tests that use it, not when this file is collected
    (by every test process: ~1.5 s of CPU each)."""
    from torchvision import models

    return models


def test_pretrained_weights_skip_head_mismatch(tmp_path):
    tvm = _torchvision_models()
    source = tvm.resnet18(weights=None)  # 1000-class head, like torchvision's files
    torch.save(source.state_dict(), tmp_path / 'r18.pth')
    net = build_model('resnet18', 10)
    skipped = load_pretrained_weights(net, tmp_path / 'r18.pth')
    assert skipped == ['fc.bias', 'fc.weight']
    assert torch.equal(net.conv1.weight, source.conv1.weight)


def test_backbones_give_pooled_features(tmp_path, rng):
    from ludo_perception.inference import Inference

    tvm = _torchvision_models()
    # shapes and provenance of the trunks (the engines are test_inference's): fp32 torch, not
    # auto's OpenVINO, which converted a fresh ResNet50 here (~6 s)
    fp32 = Inference(precision='fp32', engine='torch')
    clf = Classifier.create('resnet18', input_size=32)
    clf.inference = fp32
    trunk = FeatureBackbone.from_classifier(clf, input_size=32, source={'sha256': 'x'})
    images = rng.integers(0, 256, (3, 48, 48, 3), dtype=np.uint8)
    feats = trunk.features(images)
    assert feats.shape == (3, 512) and trunk.describe()['dim'] == 512
    torch.save(tvm.resnet50(weights=None).state_dict(), tmp_path / 'r50.pth')
    r50 = FeatureBackbone.resnet50(tmp_path / 'r50.pth', input_size=32, inference=fp32)
    assert r50.features(images).shape == (3, 2048)
    assert len(r50.describe()['sha256']) == 64
    torch.save(tvm.resnet18(weights=None).state_dict(), tmp_path / 'r18.pth')
    with pytest.raises(ValueError, match='not a ResNet50'):
        FeatureBackbone.resnet50(tmp_path / 'r18.pth')


def test_checkpoints_are_judged_in_our_words_and_never_unpickled_unsafely(tmp_path):
    import argparse

    from ludo_perception.checkpoint import checkpoint_problem

    good = Classifier.create('resnet18', input_size=32).save(tmp_path / 'c.pt')
    assert checkpoint_problem(good) is None  # opcodes read, nothing run, no torch needed
    text = tmp_path / 'notes.pt'
    text.write_text('not a checkpoint\n')
    assert "not a torch file (it begins b'not '" in checkpoint_problem(text)
    spoof = tmp_path / 'spoof.pt'  # our format string, but a Python object beside it
    torch.save({'format': 'ludo-classifier/1', 'args': argparse.Namespace(lr=1)}, spoof)
    assert checkpoint_problem(spoof) is None
    with pytest.raises(ValueError) as err:
        Classifier.load(spoof)
    message = str(err.value)
    assert f'classifier checkpoint {spoof} is not a LUDO classifier checkpoint' in message
    assert 'holds Python objects other than tensors' in message
    assert 'weights_only' not in message and '\n' not in message
