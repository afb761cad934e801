"""Classifier architectures, the self-describing checkpoint, and frozen feature backbones.

``Classifier`` bundles a network with everything inference needs (class list, input size,
normalisation, crop margin, the training config), so ``Classifier.load(path).predict(crops)``
works on a checkpoint alone. ``FeatureBackbone`` is the frozen encoder whose pooled features the
per-view caches store for the policy's memory encoder: by default the trained ResNet18 trunk,
or a torchvision ResNet50 state dict given by path (the paper's ImageNet setting).

Architectures come from torchvision and are trained here from scratch. ``*_cpu`` variants are
the same families scaled so five of them train on two CPU cores in minutes (see README).
"""

from __future__ import annotations

import pickle
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ludo_msgs_py.classes import CLASS_KEYS, NUM_CLASSES
from ludo_perception.checkpoint import CHECKPOINT_FORMAT, checkpoint_problem, format_problem
from ludo_perception.inference import Inference
from ludo_sim.files import atomic_write, file_sha256


def _tvm() -> Any:
    """torchvision.models, imported when first needed: ``import torchvision`` costs ~2 s (its
    ops import torch._dynamo), which loading a ResNet18 checkpoint avoids (``resnet.py``)."""
    from torchvision import models

    return models


# ImageNet statistics: the normalisation torchvision weights expect, so a user's pretrained
# state dict (``--weights``) sees the inputs it was trained on.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


# VGG16's layer plan (torchvision cfg 'D') with every width halved: same depth, 1/4 of the MACs.
_VGG16_HALF = [
    32,
    32,
    'M',
    64,
    64,
    'M',
    128,
    128,
    128,
    'M',
    256,
    256,
    256,
    'M',
    256,
    256,
    256,
    'M',
]


class _VGG16CPU(nn.Module):
    """VGG16 for two CPU cores: the 13-conv / 5-pool VGG16 layout at half width (32..256
    channels) with BatchNorm (torchvision's vgg16_bn flavour: plain VGG16 does not leave chance
    level in a few epochs from scratch), global-pooled,
    head 256-256-10 instead of 25088-4096-4096."""

    def __init__(self, num_classes: int):
        super().__init__()
        self.features = _tvm().vgg.make_layers(_VGG16_HALF, batch_norm=True)
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.classifier = nn.Sequential(
            nn.Linear(256, 256),
            nn.ReLU(True),
            nn.Dropout(0.3),
            nn.Linear(256, 256),
            nn.ReLU(True),
            nn.Dropout(0.3),
            nn.Linear(256, num_classes),
        )
        for m in self.modules():  # torchvision's VGG initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode='fan_out', nonlinearity='relu')
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, 0, 0.01)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.classifier(torch.flatten(self.avgpool(self.features(x)), 1))


def _vit_t4_cpu(num_classes: int, image_size: int) -> nn.Module:
    """A small ViT for small inputs: patch 4, ViT-Tiny width (192, 3 heads, MLP 768), 6 layers."""
    if image_size % 4:
        raise ValueError(f'vit_t4_cpu needs an input size divisible by 4, got {image_size}')
    return _tvm().VisionTransformer(
        image_size=image_size,
        patch_size=4,
        num_layers=6,
        num_heads=3,
        hidden_dim=192,
        mlp_dim=768,
        num_classes=num_classes,
    )


def _vit_b16(num_classes: int, image_size: int) -> nn.Module:
    if image_size % 16:
        raise ValueError(f'vit_b_16 needs an input size divisible by 16, got {image_size}')
    return _tvm().vit_b_16(weights=None, num_classes=num_classes, image_size=image_size)


# name -> builder(num_classes, image_size). Paper names use the torchvision definitions as is.
ARCHITECTURES: dict[str, Callable[[int, int], nn.Module]] = {
    'resnet18': lambda n, s: _tvm().resnet18(weights=None, num_classes=n),
    'resnet50': lambda n, s: _tvm().resnet50(weights=None, num_classes=n),
    'vgg16': lambda n, s: _tvm().vgg16(weights=None, num_classes=n),
    'vgg16_cpu': lambda n, s: _VGG16CPU(n),
    'convnext_tiny': lambda n, s: _tvm().convnext_tiny(weights=None, num_classes=n),
    'swin_b': lambda n, s: _tvm().swin_b(weights=None, num_classes=n),
    'vit_b_16': _vit_b16,
    'vit_t4_cpu': _vit_t4_cpu,
}


def build_model(arch: str, num_classes: int = NUM_CLASSES, image_size: int = 64) -> nn.Module:
    """A freshly initialised torchvision network; ValueError names an unknown architecture."""
    try:
        builder = ARCHITECTURES[arch]
    except KeyError:
        raise ValueError(
            f'unknown architecture {arch!r}; known: {", ".join(ARCHITECTURES)}'
        ) from None
    return builder(num_classes, image_size)


def _read_torch_file(path: Path, what: str, expected: str) -> Any:
    """torch.load restricted to tensors/containers; errors name the file and what it should be.

    The error is one line of our own: torch's text for a file holding other Python objects
    advises loading it with ``weights_only=False``, which would run whatever code it holds.
    """
    if not path.is_file():
        raise FileNotFoundError(f'{what} {path} does not exist')
    with open(path, 'rb') as fh:
        head = fh.read(4)
    if not (head == b'PK\x03\x04' or head[:1] == b'\x80'):  # torch's zip, or a legacy pickle
        raise ValueError(f'{what} {path} is not {expected}: not a torch file (it begins {head!r})')
    try:
        with warnings.catch_warnings():  # "Detected pickle protocol 4": noise for a user
            warnings.simplefilter('ignore')
            return torch.load(path, map_location='cpu', weights_only=True)
    except pickle.UnpicklingError:
        why = 'it holds Python objects other than tensors, which are never loaded (code could run)'
    except Exception as exc:  # a truncated or damaged file
        why = f'torch cannot read it ({type(exc).__name__}: truncated or damaged?)'
    raise ValueError(f'{what} {path} is not {expected}: {why}')


def read_classifier_checkpoint(path: str | Path) -> dict[str, Any]:
    """A classifier checkpoint's contents, checked to be one (first without torch,
    ``checkpoint.checkpoint_problem``); ValueError/FileNotFoundError name the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'classifier checkpoint {path} does not exist')
    problem = checkpoint_problem(path)
    if problem:
        raise ValueError(problem)
    payload = _read_torch_file(path, 'classifier checkpoint', 'a LUDO classifier checkpoint')
    found = payload.get('format') if isinstance(payload, dict) else type(payload).__name__
    if found != CHECKPOINT_FORMAT:
        raise ValueError(format_problem(path, found))
    return payload


def load_pretrained_weights(model: nn.Module, path: str | Path) -> list[str]:
    """Load a (torchvision) state dict, skipping tensors whose shape differs (the 1000-class head).

    Returns the names that were skipped so the caller can report them.
    """
    path = Path(path)
    state = _read_torch_file(path, 'weights file', 'a torch state dict')
    if isinstance(state, dict) and 'state_dict' in state and isinstance(state['state_dict'], dict):
        state = state['state_dict']
    if not isinstance(state, dict):
        raise ValueError(f'weights file {path} holds a {type(state).__name__}, not a state dict')
    own = model.state_dict()
    usable = {k: v for k, v in state.items() if k in own and tuple(v.shape) == tuple(own[k].shape)}
    if not usable:
        raise ValueError(f'weights file {path} shares no tensor (name and shape) with the model')
    skipped = sorted(k for k in own if k not in usable)
    model.load_state_dict(usable, strict=False)
    return skipped


def input_purifier(name: str):
    """The purifier a classifier applies to slices before cropping (None for 'none')."""
    if not name or name == 'none':
        return None
    from ludo_perception.purify import get_purifier

    return get_purifier(name)


def to_input_tensor(
    images: np.ndarray | torch.Tensor, size: int, mean: Sequence[float], std: Sequence[float]
) -> torch.Tensor:
    """uint8 NHWC RGB images -> normalised float NCHW at ``size`` px (resized if needed)."""
    x = torch.as_tensor(np.ascontiguousarray(images) if isinstance(images, np.ndarray) else images)
    if x.ndim == 3:
        x = x.unsqueeze(0)
    if x.ndim != 4 or x.shape[-1] != 3:
        raise ValueError(f'expected RGB images shaped [N, H, W, 3], got {tuple(x.shape)}')
    x = x.permute(0, 3, 1, 2).float().div_(255.0)
    if x.shape[-2:] != (size, size):
        x = nn.functional.interpolate(
            x, size=(size, size), mode='bilinear', align_corners=False, antialias=True
        )
    m = torch.tensor(mean, dtype=x.dtype).view(1, 3, 1, 1)
    s = torch.tensor(std, dtype=x.dtype).view(1, 3, 1, 1)
    return (x - m) / s


@dataclass
class Classifier:
    """A trained target classifier and the facts needed to run it (a checkpoint's content)."""

    model: nn.Module
    arch: str
    input_size: int
    crop_margin: float
    class_keys: tuple[str, ...] = CLASS_KEYS
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    config: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    # softmax temperature fitted on validation views after training (calibration; 1 = none)
    temperature: float = 1.0
    # engine + precision of predict (ludo_perception.inference; not saved: a run-time choice)
    inference: Inference = field(default_factory=Inference, compare=False)

    @classmethod
    def create(
        cls,
        arch: str = 'resnet18',
        input_size: int = 64,
        crop_margin: float = 0.15,
        config: dict[str, Any] | None = None,
    ) -> Classifier:
        return cls(
            build_model(arch, len(CLASS_KEYS), input_size),
            arch,
            input_size,
            crop_margin,
            config=dict(config or {}),
        )

    def save(self, path: str | Path) -> Path:
        """Write atomically (temp file + rename) so an
        interrupted save never leaves half a file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            'format': CHECKPOINT_FORMAT,
            'arch': self.arch,
            'input_size': int(self.input_size),
            'crop_margin': float(self.crop_margin),
            'class_keys': list(self.class_keys),
            'mean': list(self.mean),
            'std': list(self.std),
            'config': self.config,
            'metrics': self.metrics,
            'temperature': float(self.temperature),
            'state_dict': self.model.state_dict(),
        }
        return atomic_write(path, lambda f: torch.save(payload, f))

    @classmethod
    def load(cls, path: str | Path) -> Classifier:
        payload = read_classifier_checkpoint(path)
        keys = tuple(payload['class_keys'])
        if payload['arch'] == 'resnet18':  # without importing torchvision (~2 s; resnet.py)
            from ludo_perception.resnet import resnet18_with_weights

            model = resnet18_with_weights(len(keys), payload['state_dict'])
        else:
            model = build_model(payload['arch'], len(keys), int(payload['input_size']))
            model.load_state_dict(payload['state_dict'])
        # inference layout (faster CPU convs); frozen, so `auto` inference takes the fast path
        model.eval().requires_grad_(False).to(memory_format=torch.channels_last)
        return cls(
            model,
            payload['arch'],
            int(payload['input_size']),
            float(payload['crop_margin']),
            keys,
            tuple(payload['mean']),
            tuple(payload['std']),
            dict(payload['config']),
            dict(payload.get('metrics', {})),
            float(payload.get('temperature', 1.0)),  # checkpoints before calibration: 1
        )

    @property
    def input_purifier(self):
        """Purifier to apply to a slice before cropping (trained that way), or None."""
        return input_purifier(self.config.get('input_purifier', 'none'))

    def inputs(self, crops: np.ndarray | torch.Tensor) -> torch.Tensor:
        return to_input_tensor(crops, self.input_size, self.mean, self.std)

    @torch.inference_mode()
    def predict(self, crops: np.ndarray | torch.Tensor, batch_size: int = 128) -> np.ndarray:
        """Class probabilities float32 [N, C] for uint8 RGB crops [N, H, W, 3] (any H, W),
        computed as ``self.inference`` says (engine, precision), at ``self.temperature``."""
        if self.model.training:  # eval() walks every module: ~0.5 ms per call at batch 1
            self.model.eval()
        out = []
        for start in range(0, len(crops), batch_size):
            logits = self.inference.run(self.model, self.inputs(crops[start : start + batch_size]))
            logits = torch.from_numpy(logits) / self.temperature
            out.append(torch.softmax(logits, dim=1).numpy())
        if not out:
            return np.zeros((0, len(self.class_keys)), np.float32)
        return np.concatenate(out)


class FeatureBackbone:
    """A frozen CNN trunk giving global-pooled features of whole slices (never trained here).

    ``describe()`` is what cache manifests record, so a different backbone invalidates a cache.
    """

    def __init__(
        self,
        trunk: nn.Module,
        name: str,
        dim: int,
        input_size: int,
        mean: Sequence[float],
        std: Sequence[float],
        source: dict[str, Any],
        inference: Inference | None = None,
    ):
        self.inference = inference or Inference()  # engine + precision of features()
        # channels-last: ~20 % faster CPU convolutions (measured on ResNet18 at 64 px)
        self.trunk = trunk.eval().to(memory_format=torch.channels_last)
        for p in self.trunk.parameters():
            p.requires_grad_(False)
        self.name, self.dim, self.input_size = name, int(dim), int(input_size)
        self.mean, self.std = tuple(mean), tuple(std)
        self.source = source

    @classmethod
    def from_classifier(
        cls, classifier: Classifier, input_size: int, source: dict[str, Any]
    ) -> FeatureBackbone:
        """The trained classifier's trunk (ResNet: everything up to the pooled 512-d vector)."""
        if not classifier.arch.startswith('resnet'):
            raise ValueError(
                f'classifier trunk features need a ResNet classifier, got {classifier.arch!r}'
            )
        import copy

        trunk = copy.deepcopy(classifier.model)
        dim = trunk.fc.in_features
        trunk.fc = nn.Identity()
        return cls(
            trunk,
            f'{classifier.arch}-classifier-trunk',
            dim,
            input_size,
            classifier.mean,
            classifier.std,
            source,
            classifier.inference,
        )

    @classmethod
    def resnet50(
        cls, weights: str | Path, input_size: int = 224, inference: Inference | None = None
    ) -> FeatureBackbone:
        """torchvision ResNet50 from a state-dict file (e.g. ImageNet weights), 2048-d pooled."""
        net = _tvm().resnet50(weights=None)
        skipped = load_pretrained_weights(net, weights)
        missing_trunk = [k for k in skipped if not k.startswith('fc.')]
        if missing_trunk:
            raise ValueError(
                f'{weights}: not a ResNet50 state dict (missing {missing_trunk[:3]} ...)'
            )
        net.fc = nn.Identity()
        return cls(
            net,
            'resnet50',
            2048,
            input_size,
            IMAGENET_MEAN,
            IMAGENET_STD,
            {'weights': str(Path(weights).resolve()), 'sha256': file_sha256(weights)},
            inference,
        )

    def describe(self) -> dict[str, Any]:
        return {'name': self.name, 'dim': self.dim, 'input_size': self.input_size, **self.source}

    @torch.inference_mode()
    def features(self, images: np.ndarray | torch.Tensor, batch_size: int = 64) -> np.ndarray:
        """float32 [N, dim] for uint8 RGB images [N, H, W, 3] (resized to ``input_size``)."""
        out = []
        for start in range(0, len(images), batch_size):
            x = to_input_tensor(
                images[start : start + batch_size], self.input_size, self.mean, self.std
            )
            out.append(self.inference.run(self.trunk, x).reshape(len(x), -1))
        if not out:
            return np.zeros((0, self.dim), np.float32)
        return np.concatenate(out)
