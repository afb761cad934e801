"""Scene purification (paper Sec. IV, AOD-JEPA): keep the target's pixels, flatten the rest.

The paper runs SAM3 offline, keeps the target pixels and paints every other object category in
one grey level, so the policy sees the target, its pose and the layout of what surrounds it,
without the colour and texture of the background. Here:

* ``MaskPurifier`` does exactly that from the semantic masks stored beside the slices
  (what SAM3 would produce; the synthetic world writes them);
* ``GrabCutPurifier`` is for data without masks: OpenCV GrabCut initialised from the bbox
  separates target from background, the background becomes one grey level;
* ``NonePurifier`` returns the image unchanged (the "w/o SP" setting).

A user with a SAM checkpoint plugs in a class of their own: any class with
``purify(image, bbox, mask=None) -> image``, ``needs_mask`` and ``describe()`` given to
``get_purifier('my_pkg.sam:SamPurifier')`` (constructed without arguments, or with keyword
arguments passed through).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np

from ludo_perception.data import check_bbox
from ludo_sim.annotations import MASK_CLASSES

# Semantic mask label ids (``ludo_sim.annotations.MASK_CLASSES``): one uint8 PNG per slice,
# pixel = label id. SAM3 output for real data would be converted to the same ids.
MASK_LABELS: dict[str, int] = dict(MASK_CLASSES)
# Grey level each non-target category is painted with (one level per category, as in the paper).
DEFAULT_GREY_LEVELS: dict[str, int] = {'ground': 64, 'vehicle': 224, 'tree': 112, 'building': 176}
UNKNOWN_GREY = 128  # labels outside MASK_LABELS


@runtime_checkable
class Purifier(Protocol):
    needs_mask: bool

    def purify(
        self, image: np.ndarray, bbox: Sequence[float], mask: np.ndarray | None = None
    ) -> np.ndarray:
        """uint8 RGB [H, W, 3] -> purified uint8 RGB of the same shape."""
        ...

    def describe(self) -> dict[str, Any]:
        """JSON-able identity (name + settings), recorded in cache manifests."""
        ...


def _check_image(image: np.ndarray) -> None:
    if (
        not isinstance(image, np.ndarray)
        or image.dtype != np.uint8
        or image.ndim != 3
        or image.shape[2] != 3
    ):
        shape = getattr(image, 'shape', None)
        dtype = getattr(image, 'dtype', None)
        raise ValueError(
            f'purify expects a uint8 RGB image [H, W, 3], got shape {shape} dtype {dtype}'
        )


class NonePurifier:
    """No purification: the raw slice."""

    needs_mask = False

    def purify(
        self, image: np.ndarray, bbox: Sequence[float], mask: np.ndarray | None = None
    ) -> np.ndarray:
        _check_image(image)
        return image.copy()

    def describe(self) -> dict[str, Any]:
        return {'name': 'none'}


class MaskPurifier:
    """Target pixels kept exactly; every other category painted in its own grey level."""

    needs_mask = True

    def __init__(
        self, labels: Mapping[str, int] | None = None, grey_levels: Mapping[str, int] | None = None
    ):
        self.labels = dict(MASK_LABELS if labels is None else labels)
        if 'target' not in self.labels:
            raise ValueError(f'mask labels {self.labels} have no \'target\' entry')
        self.grey_levels = dict(DEFAULT_GREY_LEVELS if grey_levels is None else grey_levels)
        lut = np.full(max(256, max(self.labels.values()) + 1), UNKNOWN_GREY, np.uint8)
        for name, label in self.labels.items():
            if name != 'target':
                lut[label] = self.grey_levels.get(name, UNKNOWN_GREY)
        self._lut = lut

    def purify(
        self, image: np.ndarray, bbox: Sequence[float], mask: np.ndarray | None = None
    ) -> np.ndarray:
        _check_image(image)
        if mask is None:
            raise ValueError(
                'MaskPurifier needs the semantic mask of the slice (none given); '
                'use --purifier grabcut for data without masks'
            )
        if mask.shape[:2] != image.shape[:2]:
            raise ValueError(
                f'mask shape {mask.shape[:2]} differs from image shape {image.shape[:2]}'
            )
        labels = mask.astype(np.int64, copy=False)
        labels = np.clip(labels, 0, len(self._lut) - 1)
        grey = self._lut[labels]
        out = np.repeat(grey[..., None], 3, axis=2)
        target = mask == self.labels['target']
        out[target] = image[target]
        return out

    def describe(self) -> dict[str, Any]:
        return {'name': 'mask', 'labels': self.labels, 'grey_levels': self.grey_levels}


class GrabCutPurifier:
    """GrabCut from the bbox: probable foreground inside, background outside, the bbox centre
    forced to foreground (targets are centred in their box); background -> one grey level."""

    needs_mask = False

    def __init__(
        self,
        iterations: int = 3,
        grey: int = UNKNOWN_GREY,
        core_fraction: float = 0.2,
        seed: int = 0,
    ):
        if iterations < 1:
            raise ValueError(f'grabcut iterations must be >= 1, got {iterations}')
        self.iterations, self.grey, self.core_fraction, self.seed = (
            int(iterations),
            int(grey),
            float(core_fraction),
            int(seed),
        )

    def segment(self, image: np.ndarray, bbox: Sequence[float]) -> np.ndarray:
        """bool [H, W] foreground estimate."""
        _check_image(image)
        h, w = image.shape[:2]
        x0, y0, x1, y1 = check_bbox(bbox, w, h)
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
        gc = np.full((h, w), cv2.GC_BGD, np.uint8)
        gc[y0:y1, x0:x1] = cv2.GC_PR_FGD
        cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
        hw, hh = (
            max(1.0, (x1 - x0) * self.core_fraction / 2),
            max(1.0, (y1 - y0) * self.core_fraction / 2),
        )
        core = (
            slice(int(cy - hh), int(np.ceil(cy + hh))),
            slice(int(cx - hw), int(np.ceil(cx + hw))),
        )
        gc[core] = cv2.GC_FGD
        has_bg = x0 > 0 or y0 > 0 or x1 < w or y1 < h
        if has_bg:
            cv2.setRNGSeed(self.seed)  # GrabCut's k-means init draws from OpenCV's RNG
            bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
            try:
                cv2.grabCut(
                    cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                    gc,
                    None,
                    bgd,
                    fgd,
                    self.iterations,
                    cv2.GC_INIT_WITH_MASK,
                )
            except cv2.error:
                pass  # degenerate colour statistics: keep the box itself as the estimate
        return (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)

    def purify(
        self, image: np.ndarray, bbox: Sequence[float], mask: np.ndarray | None = None
    ) -> np.ndarray:
        fg = self.segment(image, bbox)
        out = np.full_like(image, self.grey)
        out[fg] = image[fg]
        return out

    def describe(self) -> dict[str, Any]:
        return {
            'name': 'grabcut',
            'iterations': self.iterations,
            'grey': self.grey,
            'core_fraction': self.core_fraction,
            'seed': self.seed,
        }


PURIFIERS: dict[str, type] = {
    'none': NonePurifier,
    'mask': MaskPurifier,
    'grabcut': GrabCutPurifier,
}


def _protocol_gaps(obj: Any) -> list[str]:
    """What ``obj`` (a class or an instance) lacks of the Purifier protocol."""
    gaps = [
        f'{name}()' for name in ('purify', 'describe') if not callable(getattr(obj, name, None))
    ]
    if not hasattr(obj, 'needs_mask'):
        gaps.append('needs_mask')
    return gaps


def get_purifier(spec: str, **kwargs: Any) -> Purifier:
    """A purifier by registry name ('mask', 'grabcut', 'none') or class path 'module:Class'.

    A class path must name a class implementing the ``Purifier`` protocol (``purify``,
    ``describe``, ``needs_mask``); anything else (a function such as ``os:system``, a module
    constant) is refused with ValueError before it is called.
    """
    if spec in PURIFIERS:
        cls = PURIFIERS[spec]
    elif ':' in spec:
        module_name, _, attr = spec.partition(':')
        try:
            cls = getattr(importlib.import_module(module_name), attr)
        except (ImportError, AttributeError, ValueError) as exc:
            raise ValueError(f'purifier class {spec!r} cannot be imported: {exc}') from None
        if not isinstance(cls, type):
            raise ValueError(
                f'purifier {spec!r} is a {type(cls).__name__}, not a class implementing '
                'ludo_perception.purify.Purifier (purify(), describe(), needs_mask)'
            )
        gaps = _protocol_gaps(cls)
        if gaps:
            raise ValueError(
                f'purifier class {spec!r} does not implement the Purifier protocol: '
                f'no {", ".join(gaps)}'
            )
    else:
        raise ValueError(
            f'unknown purifier {spec!r}; use one of {", ".join(PURIFIERS)} or module:Class'
        )
    try:
        purifier = cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'purifier {spec!r} cannot be constructed: {exc}') from None
    gaps = _protocol_gaps(purifier)
    if gaps or not isinstance(purifier, Purifier):
        raise ValueError(
            f'purifier {spec!r} does not implement the Purifier protocol: no {", ".join(gaps)}'
        )
    if not isinstance(purifier.needs_mask, bool):
        raise ValueError(
            f'purifier {spec!r}: needs_mask is {purifier.needs_mask!r}, expected True or False'
        )
    identity = purifier.describe()
    if not isinstance(identity, dict) or 'name' not in identity:
        raise ValueError(
            f'purifier {spec!r}: describe() returned {identity!r}, expected a dict with a \'name\''
        )
    return purifier


def preview_image(
    pairs: Sequence[tuple[np.ndarray, np.ndarray]], titles: Sequence[str] = (), tile: int = 160
) -> np.ndarray:
    """One RGB image: a row per sample, raw on the left and purified on the right."""
    rows = []
    for n, (raw, pure) in enumerate(pairs):
        a = cv2.resize(raw, (tile, tile), interpolation=cv2.INTER_AREA)
        b = cv2.resize(pure, (tile, tile), interpolation=cv2.INTER_AREA)
        row = np.concatenate([a, np.full((tile, 4, 3), 255, np.uint8), b], axis=1)
        if n < len(titles):
            cv2.putText(
                row,
                titles[n],
                (4, 14),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.4,
                (255, 255, 0),
                1,
                cv2.LINE_AA,
            )
        rows.append(row)
        rows.append(np.full((4, row.shape[1], 3), 255, np.uint8))
    if not rows:
        raise ValueError('preview needs at least one image pair')
    header = np.full((20, rows[0].shape[1], 3), 255, np.uint8)
    cv2.putText(header, 'raw', (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(
        header,
        'purified',
        (tile + 8, 14),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    return np.concatenate([header] + rows[:-1], axis=0)
