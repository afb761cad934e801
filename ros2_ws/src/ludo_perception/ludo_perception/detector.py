"""A full-frame vehicle detector: a CenterNet-style head on the project's ResNet18 trunk.

The panoramas (``*_all_scene_*``) of the synthetic world are small (mini: 320 x 240) and its
vehicles smaller still (1-7 px a side, median 3), so the detector keeps resolution: the trunk's
stem (stride 2), layer1 (4), layer2 (8) and optionally layer3 (16) are merged top-down (FPN
style) into one stride-2 map, and three small heads predict a vehicle-centre heat map, the
sub-cell offset of the centre and the log box size (Zhou et al. 2019, "Objects as Points").
Decoding is a 3 x 3 max-pool peak search, no NMS. It is class-agnostic ("vehicle"): at 3 px the
ten classes cannot be told apart; recognition stays the classifier's, on the slice.

Trained from scratch (no weights can be downloaded) on random crops of the training
environments' panoramas, centred on a vehicle most of the time, and evaluated on whole frames.
One readable loop (CleanRL style); every hyper-parameter is a field of ``DetectorConfig``,
printed on start and saved in the checkpoint; the checkpoint is read with
``torch.load(weights_only=True)`` only.
"""

from __future__ import annotations

import math
import pickle
import random
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from ludo_perception import configs
from ludo_perception.checkpoint import DETECTOR_FORMAT
from ludo_perception.models import IMAGENET_MEAN, IMAGENET_STD, build_model
from ludo_sim.files import atomic_write
from ludo_sim.images import read_rgb

DETECTED_LEVELS = ('none', 'partial')  # occlusion levels a detector is asked to find
# a box of a fully occluded vehicle is where it would be, not what the camera sees


@dataclass
class DetectorConfig:
    width: int = 48  # channels of the merged feature map and the heads
    use_layer3: bool = True  # merge the stride-16 layer3 too (context; ~+30 % compute)
    out_stride: int = 2  # stride of the output map: 2 (stem level) or 4 (layer1 level)
    crop_size: int = 128  # training crop side in px (divisible by 16); evaluation: whole frames
    object_crop_share: float = 0.8  # share of crops centred near a random vehicle
    flip: bool = True  # augmentation: random horizontal and vertical flips
    jitter: float = 0.2  # augmentation: brightness/contrast jitter (+- fraction)
    sigma: float = 0.8  # Gaussian radius of a centre on the heat map, in output cells
    size_weight: float = 0.1  # weight of the log-size L1 loss
    offset_weight: float = 1.0  # weight of the centre-offset L1 loss
    steps: int = 1200  # optimiser steps (the learning-rate schedule spans them)
    batch_size: int = 16
    lr: float = 2e-3  # AdamW peak learning rate (warm-up + cosine over steps or time limit)
    weight_decay: float = 1e-4
    max_images: int = 0  # cap on training panoramas (random draw); 0 = all
    max_dets: int = 100  # detections kept per frame (COCO's maxDets)
    score_threshold: float = 0.01  # lowest score kept by decode (evaluation keeps the low ones)
    time_limit_s: float = 0.0  # end after this much training time, annealed (0 = no limit)
    threads: int = 2  # torch.set_num_threads
    seed: int = 0

    def __post_init__(self) -> None:
        if self.out_stride not in (2, 4):
            raise ValueError(f'out_stride must be 2 or 4, got {self.out_stride}')
        if self.crop_size < 32 or self.crop_size % 16:
            raise ValueError(f'crop_size must be >= 32 and divisible by 16, got {self.crop_size}')
        if self.steps < 1 or self.batch_size < 1 or self.width < 8:
            raise ValueError(
                f'steps, batch_size must be >= 1 and width >= 8, got '
                f'{self.steps}, {self.batch_size}, {self.width}'
            )
        if not 0.0 <= self.object_crop_share <= 1.0:
            raise ValueError(f'object_crop_share must be in [0, 1], got {self.object_crop_share}')


# 'smoke': tests (seconds); 'quick': the demo (a few minutes on 2 cores); 'default': <= 30 min
# on 2 shared cores on the mini world (measured rates in the README).
CONFIGS: dict[str, DetectorConfig] = {
    # quick's model, trained longer: 1200 steps x 16 crops of 96 px (~15 min on 2 quiet cores);
    # the time limit keeps a loaded machine inside 30 min (fewer steps then, still annealed).
    # Chosen by measurement: in the same ~25 min of a loaded machine, quick's model (500 steps)
    # scored test AP50 0.141 where 'wide' (503 steps) scored 0.113 (README)
    'default': DetectorConfig(
        steps=1200, width=32, use_layer3=False, crop_size=96, time_limit_s=1680.0
    ),
    # the larger model: width 48, + layer3, 128 px crops, size weight 1 (was 'default' first)
    'wide': DetectorConfig(steps=1200, time_limit_s=1680.0, size_weight=1.0),
    'quick': DetectorConfig(steps=500, width=32, use_layer3=False, crop_size=96),
    'smoke': DetectorConfig(
        steps=12, batch_size=4, width=16, use_layer3=False, crop_size=64, threads=1
    ),
}


def named_config(name: str, **overrides: Any) -> DetectorConfig:
    """A named config with some fields replaced (None values are ignored)."""
    return configs.pick(CONFIGS, name, 'detector config', **overrides)


def format_config(config: DetectorConfig) -> str:
    return configs.describe(config)


# ------------------------------------------------------------------------------------ samples
@dataclass(frozen=True)
class FrameSample:
    """One panorama and its vehicles: boxes [N, 4] xmin, ymin, xmax, ymax (panorama px)."""

    image_path: Path
    boxes: np.ndarray  # float32 [N, 4]
    occlusions: tuple[str, ...]
    visible_fractions: tuple[float, ...]
    env: str
    view: int
    width: int
    height: int

    @property
    def detectable(self) -> np.ndarray:
        """Mask of the boxes a detector should find (not fully occluded)."""
        return np.array([o in DETECTED_LEVELS for o in self.occlusions], bool)


def frame_samples(dataset, envs: Sequence) -> list[FrameSample]:
    """Every panorama of ``envs`` with its annotation (read with ``ludo_sim``'s reader)."""
    out = []
    for env in envs:
        for cell in dataset.grid.cells():
            ann = dataset.panorama(env, cell)
            if ann is None:
                continue
            boxes = np.array([o.bbox for o in ann.objects], np.float32).reshape(-1, 4)
            out.append(
                FrameSample(
                    dataset.panorama_image_path(env, cell),
                    boxes,
                    tuple(o.occlusion for o in ann.objects),
                    tuple(float(o.visible_fraction) for o in ann.objects),
                    str(env),
                    dataset.grid.view_index(cell),
                    int(ann.image_width),
                    int(ann.image_height),
                )
            )
    return out


# -------------------------------------------------------------------------------------- model
class CenterNet(nn.Module):
    """ResNet18 trunk (torchvision, from scratch) + top-down merge + heat/offset/size heads."""

    def __init__(self, width: int = 64, use_layer3: bool = True, out_stride: int = 2):
        super().__init__()
        r = build_model('resnet18')
        self.out_stride = out_stride
        self.stem = nn.Sequential(r.conv1, r.bn1, r.relu)  # /2, 64
        self.layer1 = nn.Sequential(r.maxpool, r.layer1)  # /4, 64
        self.layer2 = r.layer2  # /8, 128
        self.layer3 = r.layer3 if use_layer3 else None  # /16, 256
        self.lateral = nn.ModuleDict(
            {'c0': nn.Conv2d(64, width, 1), 'c1': nn.Conv2d(64, width, 1)}
        )
        self.lateral['c2'] = nn.Conv2d(128, width, 1)
        if use_layer3:
            self.lateral['c3'] = nn.Conv2d(256, width, 1)
        self.smooth = nn.Sequential(
            nn.Conv2d(width, width, 3, padding=1, bias=False), nn.BatchNorm2d(width), nn.ReLU(True)
        )
        # 1 x 1 heads on the one smoothed map: at stride 2 a 3 x 3 conv per head would cost
        # more than the whole trunk (measured: see README)
        self.heat, self.offset, self.size = (nn.Conv2d(width, n, 1) for n in (1, 2, 2))
        nn.init.constant_(self.heat.bias, -2.19)  # prior 0.1 (CenterNet's focal-loss init)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        c0 = self.stem(x)
        c1 = self.layer1(c0)
        c2 = self.layer2(c1)
        levels = [('c2', c2), ('c1', c1)] + ([('c0', c0)] if self.out_stride == 2 else [])
        p = self.lateral['c3'](self.layer3(c2)) if self.layer3 is not None else None
        for name, c in levels:
            lat = self.lateral[name](c)
            p = lat if p is None else lat + F.interpolate(p, size=lat.shape[-2:], mode='nearest')
        p = self.smooth(p)
        return self.heat(p), self.offset(p), self.size(p)


def to_input(images: np.ndarray | torch.Tensor) -> torch.Tensor:
    """uint8 NHWC RGB -> normalised float NCHW (no resize: the detector is fully convolutional)."""
    x = torch.as_tensor(np.ascontiguousarray(images) if isinstance(images, np.ndarray) else images)
    if x.ndim == 3:
        x = x.unsqueeze(0)
    if x.ndim != 4 or x.shape[-1] != 3:
        raise ValueError(f'expected RGB images shaped [N, H, W, 3], got {tuple(x.shape)}')
    x = x.permute(0, 3, 1, 2).float().div_(255.0)
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return ((x - mean) / std).contiguous()


def pad_to(x: torch.Tensor, multiple: int = 16) -> torch.Tensor:
    """Pad NCHW on the right/bottom so both sides divide ``multiple`` (boxes stay put)."""
    h, w = x.shape[-2:]
    ph, pw = (-h) % multiple, (-w) % multiple
    return F.pad(x, (0, pw, 0, ph), mode='replicate') if ph or pw else x


@torch.no_grad()
def decode(
    heat: torch.Tensor,
    offset: torch.Tensor,
    size: torch.Tensor,
    stride: int,
    max_dets: int,
    score_threshold: float,
    image_size: tuple[int, int] | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Peaks of the heat map -> per image (boxes float32 [K, 4] xyxy px, scores float32 [K])."""
    prob = torch.sigmoid(heat[:, 0])
    peaks = prob * (F.max_pool2d(prob[:, None], 3, 1, 1)[:, 0] == prob)
    n, h, w = peaks.shape
    k = min(max_dets, h * w)
    scores, idx = peaks.view(n, -1).topk(k, dim=1)
    out = []
    for b in range(n):
        keep = scores[b] >= score_threshold
        s, i = scores[b][keep], idx[b][keep]
        ys, xs = (i // w).float(), (i % w).float()
        off = offset[b][:, i // w, i % w]
        wh = size[b][:, i // w, i % w].clamp(-3.0, 5.0).exp()
        cx, cy = (xs + off[0]) * stride, (ys + off[1]) * stride
        boxes = torch.stack([cx - wh[0] / 2, cy - wh[1] / 2, cx + wh[0] / 2, cy + wh[1] / 2], 1)
        if image_size is not None:
            width, height = image_size
            boxes[:, 0::2] = boxes[:, 0::2].clamp(0, width)
            boxes[:, 1::2] = boxes[:, 1::2].clamp(0, height)
        out.append((boxes.numpy().astype(np.float32), s.numpy().astype(np.float32)))
    return out


@dataclass
class Detector:
    """A trained detector and what inference needs (a checkpoint's content)."""

    model: CenterNet
    config: dict[str, Any]
    metrics: dict[str, Any]

    @classmethod
    def create(cls, config: DetectorConfig) -> Detector:
        model = CenterNet(config.width, config.use_layer3, config.out_stride)
        return cls(model, asdict(config), {})

    @property
    def stride(self) -> int:
        return self.model.out_stride

    def save(self, path: str | Path) -> Path:
        """Atomic write (temp file + rename): an interrupted save never leaves half a file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            'format': DETECTOR_FORMAT,
            'config': self.config,
            'metrics': self.metrics,
            'state_dict': self.model.state_dict(),
        }
        return atomic_write(path, lambda f: torch.save(payload, f))

    @classmethod
    def load(cls, path: str | Path) -> Detector:
        """Read with ``weights_only=True``; a file that is not ours is one line naming it."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f'detector checkpoint {path} does not exist')
        try:
            with warnings.catch_warnings():
                warnings.simplefilter('ignore')
                payload = torch.load(path, map_location='cpu', weights_only=True)
        except pickle.UnpicklingError:
            raise ValueError(
                f'detector checkpoint {path} holds Python objects other than tensors, which are '
                'never loaded (code could run)'
            ) from None
        except Exception as exc:
            raise ValueError(
                f'detector checkpoint {path} is not a torch file ({type(exc).__name__})'
            ) from None
        found = payload.get('format') if isinstance(payload, dict) else type(payload).__name__
        if found != DETECTOR_FORMAT:
            raise ValueError(
                f'detector checkpoint {path}: format {found!r}, expected {DETECTOR_FORMAT!r} '
                '(written by `ludo detector train`)'
            )
        config = DetectorConfig(**payload['config'])
        det = cls.create(config)
        det.model.load_state_dict(payload['state_dict'])
        det.model.eval().requires_grad_(False)
        det.metrics = dict(payload.get('metrics', {}))
        return det

    @torch.inference_mode()
    def detect(
        self,
        images: np.ndarray,
        score_threshold: float | None = None,
        max_dets: int | None = None,
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Boxes and scores of the vehicles in uint8 RGB frames [N, H, W, 3] (or one [H, W, 3])."""
        if self.model.training:
            self.model.eval()
        images = images[None] if images.ndim == 3 else images
        h, w = images.shape[1:3]
        x = pad_to(to_input(images))
        heat, offset, size = self.model(x)
        return decode(
            heat,
            offset,
            size,
            self.stride,
            self.config['max_dets'] if max_dets is None else max_dets,
            self.config['score_threshold'] if score_threshold is None else score_threshold,
            (w, h),
        )


# -------------------------------------------------------------------------------- training
def seed_everything(seed: int, threads: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)
    torch.set_num_threads(max(1, threads))


def _crop(
    sample: FrameSample, image: np.ndarray, config: DetectorConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A crop_size square of the frame (edge-padded where it leaves it) and its boxes."""
    size = config.crop_size
    h, w = image.shape[:2]
    boxes = sample.boxes[sample.detectable]
    if len(boxes) and rng.random() < config.object_crop_share:
        b = boxes[rng.integers(len(boxes))]
        cx = (b[0] + b[2]) / 2 + rng.uniform(-size / 2.5, size / 2.5)
        cy = (b[1] + b[3]) / 2 + rng.uniform(-size / 2.5, size / 2.5)
    else:
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    x0, y0 = int(round(cx - size / 2)), int(round(cy - size / 2))
    padded = np.pad(image, ((size, size), (size, size), (0, 0)), mode='edge')
    crop = padded[y0 + size : y0 + 2 * size, x0 + size : x0 + 2 * size]
    shifted = boxes - np.array([x0, y0, x0, y0], np.float32)
    inside = (shifted[:, 2] > 0) & (shifted[:, 3] > 0) & (shifted[:, 0] < size)
    inside &= shifted[:, 1] < size
    shifted = shifted[inside].clip(0, size)
    if config.flip and rng.random() < 0.5:
        crop = crop[:, ::-1]
        shifted = np.stack(
            [size - shifted[:, 2], shifted[:, 1], size - shifted[:, 0], shifted[:, 3]], 1
        )
    if config.flip and rng.random() < 0.5:
        crop = crop[::-1]
        shifted = np.stack(
            [shifted[:, 0], size - shifted[:, 3], shifted[:, 2], size - shifted[:, 1]], 1
        )
    return np.ascontiguousarray(crop), shifted.reshape(-1, 4).astype(np.float32)


def targets(
    boxes: Sequence[np.ndarray], out_h: int, out_w: int, stride: int, sigma: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(heat [B,1,H,W], offset [B,2,H,W], log-size [B,2,H,W], centre mask [B,H,W]) targets."""
    n = len(boxes)
    heat = np.zeros((n, out_h, out_w), np.float32)
    offset = np.zeros((n, 2, out_h, out_w), np.float32)
    size = np.zeros((n, 2, out_h, out_w), np.float32)
    mask = np.zeros((n, out_h, out_w), bool)
    ys, xs = np.mgrid[0:out_h, 0:out_w].astype(np.float32)
    for b, bx in enumerate(boxes):
        for x0, y0, x1, y1 in bx:
            cx, cy = (x0 + x1) / 2 / stride, (y0 + y1) / 2 / stride
            ix, iy = min(int(cx), out_w - 1), min(int(cy), out_h - 1)
            g = np.exp(-((xs - ix) ** 2 + (ys - iy) ** 2) / (2 * sigma**2))
            heat[b] = np.maximum(heat[b], g)
            offset[b, :, iy, ix] = (cx - ix, cy - iy)
            size[b, :, iy, ix] = (math.log(max(x1 - x0, 0.5)), math.log(max(y1 - y0, 0.5)))
            mask[b, iy, ix] = True
    return (
        torch.from_numpy(heat)[:, None],
        torch.from_numpy(offset),
        torch.from_numpy(size),
        torch.from_numpy(mask),
    )


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced pixel focal loss (alpha 2, beta 4), per positive."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1).float()
    pos_loss = torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = torch.log(1 - p) * p**2 * (1 - target) ** 4 * (1 - pos)
    return -(pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1.0)


def detector_loss(
    outputs: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    goal: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    config: DetectorConfig,
) -> tuple[torch.Tensor, dict[str, float]]:
    heat, offset, size = outputs
    t_heat, t_off, t_size, mask = goal
    l_heat = focal_loss(heat, t_heat)
    m = mask[:, None].expand_as(offset)
    n = mask.sum().clamp(min=1)
    l_off = (offset - t_off).abs()[m].sum() / n
    l_size = (size - t_size).abs()[m].sum() / n
    loss = l_heat + config.offset_weight * l_off + config.size_weight * l_size
    return loss, {'heat': l_heat.item(), 'offset': l_off.item(), 'size': l_size.item()}


def _jitter(x: np.ndarray, amount: float, rng: np.random.Generator) -> np.ndarray:
    if amount <= 0:
        return x
    gain = rng.uniform(1 - amount, 1 + amount, (len(x), 1, 1, 1))
    bias = rng.uniform(-amount, amount, (len(x), 1, 1, 1)) * 64
    return np.clip(x.astype(np.float32) * gain + bias, 0, 255).astype(np.uint8)


def learning_rate(config: DetectorConfig, progress: float) -> float:
    """Linear warm-up over the first 10 %, then cosine to 0. ``progress`` is the larger of the
    share of steps done and the share of ``time_limit_s`` used, so a run the time limit ends
    early still ends annealed."""
    warm = 0.1
    if progress < warm:
        return config.lr * max(progress, 0.01) / warm
    return config.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, (progress - warm) / (1 - warm))))


def train_detector(
    samples: Sequence[FrameSample],
    config: DetectorConfig,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> Detector:
    """Train on the panoramas of ``samples``; returns the detector after the last step."""
    seed_everything(config.seed, config.threads)
    rng = np.random.default_rng(config.seed)
    pool = [s for s in samples if s.detectable.any()] or list(samples)
    if not pool:
        raise ValueError('no training panoramas: the training environments have none')
    if config.max_images and len(pool) > config.max_images:
        pool = [pool[i] for i in sorted(rng.choice(len(pool), config.max_images, replace=False))]
    log(
        f'train: {len(pool)} panoramas of {len({s.env for s in pool})} environments, '
        f'{sum(int(s.detectable.sum()) for s in pool)} visible vehicles'
    )
    det = Detector.create(config)
    model = det.model.train()
    optimiser = torch.optim.AdamW(
        model.parameters(), lr=config.lr, weight_decay=config.weight_decay
    )
    out = config.crop_size // config.out_stride
    images: dict[int, np.ndarray] = {}  # decoded panoramas (mini: 230 KB each)
    history: list[dict[str, float]] = []
    started, seen = time.monotonic(), 0
    bar = tqdm(range(1, config.steps + 1), desc='detector', unit='step', disable=not progress)
    parts: dict[str, list[float]] = {'loss': [], 'heat': [], 'offset': [], 'size': []}
    share = 0.0  # of the run done: steps, or time when time_limit_s ends it sooner
    for step in bar:
        crops, boxes = [], []
        for i in rng.integers(len(pool), size=config.batch_size):
            if int(i) not in images:
                images[int(i)] = read_rgb(pool[int(i)].image_path)
            crop, bx = _crop(pool[int(i)], images[int(i)], config, rng)
            crops.append(crop)
            boxes.append(bx)
        x = to_input(_jitter(np.stack(crops), config.jitter, rng))
        goal = targets(boxes, out, out, config.out_stride, config.sigma)
        loss, terms = detector_loss(model(x), goal, config)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        for group in optimiser.param_groups:
            group['lr'] = learning_rate(config, share)
        optimiser.step()
        seen += len(crops)
        parts['loss'].append(loss.item())
        for k, v in terms.items():
            parts[k].append(v)
        bar.set_postfix(loss=f'{np.mean(parts["loss"][-50:]):.3f}')
        elapsed = time.monotonic() - started
        share = step / config.steps
        if config.time_limit_s:
            share = max(share, elapsed / config.time_limit_s)
        if step % max(1, config.steps // 10) == 0 or share >= 1.0:
            row = {k: float(np.mean(v[-50:])) for k, v in parts.items()}
            row.update(step=step, seconds=elapsed, crops_per_s=seen / max(elapsed, 1e-9))
            history.append(row)
            log(
                f'step {step}/{config.steps}: loss {row["loss"]:.3f} (heat {row["heat"]:.3f}, '
                f'offset {row["offset"]:.3f}, size {row["size"]:.3f})  '
                f'{row["crops_per_s"]:.1f} crops/s'
            )
        if share >= 1.0 and step < config.steps:
            log(f'time limit {config.time_limit_s:.0f} s reached after step {step}')
            break
    model.eval()
    det.metrics = {
        'history': history,
        'steps_done': step,
        'num_images': len(pool),
        'train_seconds': time.monotonic() - started,
    }
    return det
