"""OpenVINO's converted model is cached (ludo_perception.inference): a second process running
the same frozen network reads it instead of tracing and converting again (seconds of a node's
start-up), gets the same outputs, and other weights are never served from another's entry."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from ludo_perception import inference as inf
from ludo_perception.inference import Inference, engine_available

pytestmark = pytest.mark.skipif(not engine_available('openvino'), reason='no openvino')


def _frozen(seed: int) -> nn.Module:
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Conv2d(3, 4, 3), nn.ReLU(), nn.AdaptiveAvgPool2d(1), nn.Flatten())
    for p in net.parameters():
        p.requires_grad_(False)
    return net.eval()


def test_a_converted_model_is_read_back_not_converted_again(tmp_path, monkeypatch) -> None:
    import openvino as ov

    monkeypatch.setenv('LUDO_CACHE_DIR', str(tmp_path))
    x = torch.rand(2, 3, 16, 16)
    first = Inference('fp32', 'openvino').run(_frozen(0), x)
    assert len(list((tmp_path / 'openvino').glob('*.xml'))) == 1

    def refuse(*_a, **_k):
        raise AssertionError('converted again although the model is cached')

    monkeypatch.setattr(ov, 'convert_model', refuse)
    again = Inference('fp32', 'openvino').run(_frozen(0), x)  # a new module, same weights
    np.testing.assert_allclose(again, first, rtol=1e-5, atol=1e-6)
    with torch.no_grad():
        np.testing.assert_allclose(first, _frozen(0)(x).numpy(), rtol=1e-4, atol=1e-5)

    monkeypatch.undo()
    monkeypatch.setenv('LUDO_CACHE_DIR', str(tmp_path))
    other = Inference('fp32', 'openvino').run(_frozen(1), x)  # other weights: its own entry
    assert len(list((tmp_path / 'openvino').glob('*.xml'))) == 2
    with torch.no_grad():
        np.testing.assert_allclose(other, _frozen(1)(x).numpy(), rtol=1e-4, atol=1e-5)


def test_a_damaged_entry_is_converted_again(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv('LUDO_CACHE_DIR', str(tmp_path))
    x = torch.rand(1, 3, 16, 16)
    net = _frozen(2)
    key = inf._ov_model_key(net, x)
    (tmp_path / 'openvino').mkdir()
    (tmp_path / 'openvino' / f'{key}.xml').write_text('<not an IR')
    out = Inference('fp32', 'openvino').run(net, x)
    with torch.no_grad():
        np.testing.assert_allclose(out, net(x).numpy(), rtol=1e-4, atol=1e-5)
