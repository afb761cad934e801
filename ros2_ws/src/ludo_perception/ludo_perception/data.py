"""Slice samples, target crops and training augmentation.

A ``SliceSample`` is one target seen from one viewpoint: the slice file, its bbox, class and
occlusion level. Crops are square around the bbox centre (side = longest bbox side x
(1 + 2 * margin)), padded with edge pixels where they leave the slice, then resized: square
keeps the vehicle's length/width ratio, the fine-grained cue between the ten classes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ludo_msgs_py.classes import class_index
from ludo_sim.annotations import OCCLUSION_LEVELS
from ludo_sim.images import crop_region, read_mask, read_rgb


@dataclass(frozen=True)
class SliceSample:
    image_path: Path
    bbox: tuple[int, int, int, int]  # xmin, ymin, xmax, ymax in slice pixels
    class_index: int
    occlusion: str  # one of OCCLUSION_LEVELS
    env_name: str  # "<env>/<target_id>"
    view: int = -1  # grid view index, -1 when unknown
    mask_path: Path | None = None
    visible_fraction: float | None = None  # share of the target's silhouette visible, 0..1

    @classmethod
    def from_annotation(cls, root: str | Path, ann, view: int = -1) -> SliceSample:
        """From a ludo_sim ``ViewAnnotation`` (paths in it are relative to the dataset root)."""
        root = Path(root)
        box = crop_region(ann.bbox, ann.occlusion, ann.image_width, ann.image_height)
        return cls(
            root / ann.slice_path,
            box,
            class_index(ann.class_key),
            ann.occlusion,
            f'{ann.env}/{ann.target_id}',
            view,
            root / ann.mask_path if ann.mask_path else None,
            float(ann.visible_fraction),
        )


def check_bbox(
    bbox: Sequence[float], width: int, height: int, where: str = 'bbox'
) -> tuple[int, int, int, int]:
    if len(bbox) != 4:
        raise ValueError(f'{where}: expected 4 values xmin,ymin,xmax,ymax, got {list(bbox)}')
    x0, y0, x1, y1 = (int(round(float(v))) for v in bbox)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f'{where}: empty box {list(bbox)}')
    if x1 <= 0 or y1 <= 0 or x0 >= width or y0 >= height:
        raise ValueError(f'{where}: box {list(bbox)} lies outside the {width}x{height} image')
    return x0, y0, x1, y1


def crop_box(image: np.ndarray, bbox: Sequence[float], margin: float, size: int) -> np.ndarray:
    """Square crop around the bbox (with margin), edge-padded, resized to ``size`` x ``size``."""
    h, w = image.shape[:2]
    x0, y0, x1, y1 = check_bbox(bbox, w, h)
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    side = max(x1 - x0, y1 - y0) * (1.0 + 2.0 * margin)
    side = max(side, 4.0)
    left, top = int(round(cx - side / 2)), int(round(cy - side / 2))
    s = int(round(side))
    pad = max(0, -left, -top, left + s - w, top + s - h)
    if pad:
        image = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
        left, top = left + pad, top + pad
    crop = image[top : top + s, left : left + s]
    interp = cv2.INTER_AREA if s > size else cv2.INTER_LINEAR
    return cv2.resize(crop, (size, size), interpolation=interp)


def load_crops(
    samples: Sequence[SliceSample],
    margin: float,
    size: int,
    progress: bool = False,
    desc: str = 'crops',
    purifier=None,
) -> np.ndarray:
    """uint8 [N, size, size, 3] crops of the samples' targets (bbox of each sample as stored);
    with a ``purifier`` (ludo_perception.purify) the slice is purified before cropping."""
    from tqdm import tqdm

    out = np.empty((len(samples), size, size, 3), np.uint8)
    for n, s in enumerate(
        tqdm(samples, desc=desc, unit='slice', disable=not progress, leave=False)
    ):
        try:
            image = read_rgb(s.image_path)
            if purifier is not None:
                mask = None
                if purifier.needs_mask:
                    if s.mask_path is None:
                        raise ValueError(
                            'the classifier\'s input purifier needs a mask, the view has none'
                        )
                    mask = read_mask(s.mask_path)
                image = purifier.purify(image, s.bbox, mask)
            out[n] = crop_box(image, s.bbox, margin, size)
        except ValueError as exc:
            raise ValueError(f'{s.image_path}: {exc}') from None
    return out


def occlusion_index(level: str) -> int:
    try:
        return OCCLUSION_LEVELS.index(level)
    except ValueError:
        raise ValueError(
            f'unknown occlusion level {level!r}; known: {", ".join(OCCLUSION_LEVELS)}'
        ) from None


def subsample(
    samples: Sequence[SliceSample], limit: int | None, rng: np.random.Generator
) -> list[SliceSample]:
    """At most ``limit`` samples, drawn without replacement, class-stratified (round robin)."""
    samples = list(samples)
    if limit is None or limit <= 0 or len(samples) <= limit:
        return samples
    by_class: dict[int, list[SliceSample]] = {}
    for s in samples:
        by_class.setdefault(s.class_index, []).append(s)
    pools = []
    for c in sorted(by_class):
        pool = by_class[c]
        order = rng.permutation(len(pool))
        pools.append([pool[i] for i in order])
    picked: list[SliceSample] = []
    depth = 0
    while len(picked) < limit:
        for pool in pools:
            if depth < len(pool) and len(picked) < limit:
                picked.append(pool[depth])
        depth += 1
    return picked


def split_train_val(
    samples: Sequence[SliceSample],
    val_fraction: float,
    rng: np.random.Generator,
) -> tuple[list[SliceSample], list[SliceSample]]:
    """Hold out whole target environments (not single views), so validation is not a near-copy
    of an adjacent training view of the same vehicle."""
    envs = sorted({s.env_name for s in samples})
    if len(envs) < 2 or val_fraction <= 0:
        return list(samples), []
    order = rng.permutation(len(envs))
    n_val = min(len(envs) - 1, max(1, int(round(val_fraction * len(envs)))))
    val_envs = {envs[i] for i in order[:n_val]}
    train = [s for s in samples if s.env_name not in val_envs]
    val = [s for s in samples if s.env_name in val_envs]
    return train, val


@dataclass(frozen=True)
class Augment:
    """Batched training augmentation on uint8 NHWC tensors (one affine warp per batch, so it
    costs far less than the network step): random horizontal/vertical flip, rotation within
    +-``rotation_deg``, random zoom-in crop keeping >= ``crop_scale`` of the area (random
    position), and brightness/contrast/saturation jitter of +-``jitter``. Returns float NHWC in
    0..255, which ``Classifier.inputs`` normalises like uint8."""

    rotation_deg: float = 10.0
    jitter: float = 0.2
    crop_scale: float = 0.8

    def __call__(self, x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        b = x.shape[0]
        img = x.permute(0, 3, 1, 2).float()

        def uniform(lo: float, hi: float) -> torch.Tensor:
            return lo + (hi - lo) * torch.rand(b, generator=gen)

        angle = torch.deg2rad(uniform(-self.rotation_deg, self.rotation_deg))
        scale = torch.sqrt(uniform(self.crop_scale, 1.0))  # side fraction kept
        flip_x = torch.where(torch.rand(b, generator=gen) < 0.5, -1.0, 1.0)
        flip_y = torch.where(torch.rand(b, generator=gen) < 0.5, -1.0, 1.0)
        shift = (1.0 - scale)[:, None] * (2 * torch.rand(b, 2, generator=gen) - 1)
        cos, sin = torch.cos(angle) * scale, torch.sin(angle) * scale
        theta = torch.stack(
            [
                torch.stack([cos * flip_x, -sin * flip_y, shift[:, 0]], 1),
                torch.stack([sin * flip_x, cos * flip_y, shift[:, 1]], 1),
            ],
            1,
        )
        grid = torch.nn.functional.affine_grid(theta, list(img.shape), align_corners=False)
        img = torch.nn.functional.grid_sample(
            img, grid, mode='bilinear', padding_mode='reflection', align_corners=False
        )
        j = self.jitter
        if j > 0:
            img = img * uniform(1 - j, 1 + j).view(b, 1, 1, 1)  # brightness
            grey = (img * torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)).sum(
                1, keepdim=True
            )
            mean = grey.mean((2, 3), keepdim=True)
            img = (img - mean) * uniform(1 - j, 1 + j).view(b, 1, 1, 1) + mean  # contrast
            grey = (img * torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)).sum(
                1, keepdim=True
            )
            img = grey + (img - grey) * uniform(1 - j, 1 + j).view(b, 1, 1, 1)  # saturation
        return img.clamp_(0, 255).permute(0, 2, 3, 1)


def batches(num: int, batch_size: int, gen: torch.Generator, drop_last: bool = True):
    """Shuffled index batches for one epoch (drop_last
    keeps BatchNorm away from 1-sample batches)."""
    order = torch.randperm(num, generator=gen)
    stop = num - num % batch_size if drop_last and num > batch_size else num
    for start in range(0, stop, batch_size):
        yield order[start : start + batch_size]
