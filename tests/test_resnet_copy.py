"""ludo_perception.resnet: the copy of torchvision's ResNet18 that Classifier.load builds (so a
node loading a checkpoint never imports torchvision, ~2 s) is torchvision's network: the same
state-dict keys and repr, exactly the same outputs from the same weights, and the checkpoint
loads through it without importing torchvision."""

from __future__ import annotations

import subprocess
import sys

import torch

from ludo_perception.resnet import resnet18_with_weights


def _trained_like(num_classes: int = 10) -> torch.nn.Module:
    # imported here, not at the top: every test process collects this file, few run it (~1.5 s)
    from torchvision import models as tvm

    torch.manual_seed(0)
    net = tvm.resnet18(weights=None, num_classes=num_classes)
    with torch.no_grad():  # batch-norm statistics as training leaves them, not 0 / 1
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 1.5)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    return net.eval()


def test_the_copy_is_torchvisions_resnet18_exactly() -> None:
    ref = _trained_like()
    copy = resnet18_with_weights(10, ref.state_dict()).eval()
    assert repr(copy) == repr(ref)  # same modules, same order (and OpenVINO cache key)
    assert list(copy.state_dict()) == list(ref.state_dict())
    for name, t in copy.state_dict().items():
        assert t.device.type == 'cpu' and torch.equal(t, ref.state_dict()[name]), name
    x = torch.rand(3, 3, 48, 48)
    with torch.inference_mode():
        assert torch.equal(copy(x), ref(x))
        cl = x.contiguous(memory_format=torch.channels_last)
        assert torch.allclose(copy.to(memory_format=torch.channels_last)(cl), ref(x), atol=1e-5)


def test_a_missing_tensor_is_an_error_not_an_uninitialised_one() -> None:
    state = _trained_like().state_dict()
    del state['layer3.0.bn1.running_var']
    try:
        resnet18_with_weights(10, state)
    except RuntimeError as exc:
        assert 'layer3.0.bn1.running_var' in str(exc)
    else:
        raise AssertionError('a missing key was accepted')


def test_a_checkpoint_loads_without_torchvision(tmp_path) -> None:
    from ludo_perception.models import Classifier

    clf = Classifier.create('resnet18', input_size=48)
    path = clf.save(tmp_path / 'c.pt')
    code = (
        'import sys, torch\n'
        'from ludo_perception.models import Classifier\n'
        f'c = Classifier.load({str(path)!r})\n'
        'x = torch.zeros(1, 3, 48, 48)\n'
        'print(sorted(m for m in ("torchvision", "torch._dynamo", "sympy") if m in sys.modules))\n'
        'with torch.inference_mode():\n'
        '    print(float(c.model(x).sum()))\n'
    )
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    lines = out.stdout.strip().splitlines()
    assert lines[0] == '[]', out.stdout
    with torch.inference_mode():  # torchvision's own network, the one that was saved
        want = float(clf.model.eval()(torch.zeros(1, 3, 48, 48)).sum())
    assert abs(float(lines[1]) - want) < 1e-4
