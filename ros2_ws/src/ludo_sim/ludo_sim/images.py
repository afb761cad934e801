"""A view's pixels: the dataset's slice and mask files as arrays, and where a view is cropped.

The one reader of the dataset's images for every package (the replay node publishes them, the
classifier and the cache crop them), so a bad file reads the same everywhere: ValueError naming
it. Numpy and OpenCV only (no torch).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from ludo_sim.annotations import FULLY_OCCLUDED_BOX


def read_rgb(path: str | Path) -> np.ndarray:
    """uint8 RGB [H, W, 3]; ValueError names a missing or unreadable file."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f'cannot read image {path} (missing or not an image)')
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_mask(path: str | Path) -> np.ndarray:
    """Semantic label image as stored (uint8/uint16 [H, W]); ValueError names a bad file."""
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise ValueError(f'cannot read mask {path} (missing or not an image)')
    if mask.ndim == 3:
        mask = mask[..., 0]
    return mask


def crop_region(
    bbox: Sequence[float], occlusion: str, width: int, height: int
) -> tuple[int, int, int, int]:
    """Where to crop a view: its bbox, or for a fully occluded view the dataset's occluded box
    [99, 99, 201, 201] (defined on 300-px slices) scaled to this slice's size."""
    box = tuple(int(v) for v in bbox)
    if occlusion == 'full' and box == FULLY_OCCLUDED_BOX and (width, height) != (300, 300):
        return scale_occluded_box(width, height)
    return box


def resize_square(image: np.ndarray, size: int) -> np.ndarray:
    """A whole slice (or mask) resized to ``size`` x ``size`` as the cache's backbone sees it
    (area interpolation when shrinking); unchanged when it already is that size."""
    if image.shape[:2] == (size, size):
        return image
    interp = cv2.INTER_AREA if image.shape[0] > size else cv2.INTER_LINEAR
    return cv2.resize(image, (size, size), interpolation=interp)


def scale_occluded_box(width: int, height: int) -> tuple[int, int, int, int]:
    """The dataset's fully-occluded box [99, 99, 201, 201] is defined for 300-px slices; on
    smaller/larger slices the same relative region is used."""
    sx, sy = width / 300.0, height / 300.0
    x0, y0, x1, y1 = FULLY_OCCLUDED_BOX
    return (
        int(round(x0 * sx)),
        int(round(y0 * sy)),
        max(int(round(x1 * sx)), 1),
        max(int(round(y1 * sy)), 1),
    )
