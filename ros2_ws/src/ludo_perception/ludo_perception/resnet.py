"""torchvision's ResNet18, module for module, for loading a trained checkpoint without torchvision.

``import torchvision`` costs ~2 s of CPU (``torchvision.ops`` imports ``torch._dynamo``, which
pulls in sympy): a third of a graph node's start-up (issue 21). A checkpoint's weights replace
every tensor anyway, so ``Classifier.load`` builds a ResNet18 from this copy of torchvision's
definition (``torchvision/models/resnet.py``: the same module names, hence the same state-dict
keys, the same layers in the same order, the same ``repr``) on the meta device, without
initialising it. Training still builds torchvision's own (``models.ARCHITECTURES``), whose
initialisation seeded runs depend on. The tensors are assigned from the state dict
(``Module.to_empty`` would import sympy, ~0.5 s). ``tests/test_resnet_copy.py`` checks that a
loaded copy computes exactly what torchvision's does.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn


def _conv3x3(in_planes: int, out_planes: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(
        in_planes, out_planes, kernel_size=3, stride=stride, padding=1, groups=1, bias=False
    )


class BasicBlock(nn.Module):
    expansion: int = 1

    def __init__(
        self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None
    ) -> None:
        super().__init__()
        self.conv1 = _conv3x3(inplanes, planes, stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample
        self.stride = stride

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        if self.downsample is not None:
            identity = self.downsample(x)
        out += identity
        return self.relu(out)


class ResNet(nn.Module):
    def __init__(self, layers: tuple[int, ...] = (2, 2, 2, 2), num_classes: int = 1000) -> None:
        super().__init__()
        self.inplanes = 64
        self.conv1 = nn.Conv2d(3, 64, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.layer1 = self._make_layer(64, layers[0])
        self.layer2 = self._make_layer(128, layers[1], stride=2)
        self.layer3 = self._make_layer(256, layers[2], stride=2)
        self.layer4 = self._make_layer(512, layers[3], stride=2)
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.fc = nn.Linear(512 * BasicBlock.expansion, num_classes)

    def _make_layer(self, planes: int, blocks: int, stride: int = 1) -> nn.Sequential:
        downsample = None
        if stride != 1 or self.inplanes != planes:
            downsample = nn.Sequential(
                nn.Conv2d(self.inplanes, planes, kernel_size=1, stride=stride, bias=False),
                nn.BatchNorm2d(planes),
            )
        layers = [BasicBlock(self.inplanes, planes, stride, downsample)]
        self.inplanes = planes
        layers += [BasicBlock(planes, planes) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.fc(torch.flatten(self.avgpool(x), 1))


def resnet18_with_weights(num_classes: int, state_dict: Mapping[str, torch.Tensor]) -> nn.Module:
    """A ResNet18 holding ``state_dict``'s tensors: built on the meta device (nothing allocated
    or initialised), then every parameter and buffer assigned from the state dict (strict: a
    missing or unexpected key is an error, so no tensor is left unwritten)."""
    with torch.device('meta'):
        model = ResNet((2, 2, 2, 2), num_classes)
    model.load_state_dict(state_dict, strict=True, assign=True)
    return model
