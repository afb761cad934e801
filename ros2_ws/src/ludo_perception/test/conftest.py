"""Hand-made slices for the perception tests: no generator needed.

Each "target" is a white rectangle whose length/width depend on its class, drawn on a noisy
ground at a random position of a 64-px slice, with a semantic mask (MASK_CLASSES ids) and a
grey "tree" blob beside it; occlusion 'full' views get the dataset's occluded box.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from ludo_msgs_py.classes import CLASS_KEYS
from ludo_sim.annotations import FULLY_OCCLUDED_BOX, MASK_CLASSES, ViewAnnotation
from ludo_sim.layout import EnvId

SLICE = 64


def draw_slice(rng: np.random.Generator, cls: int, occluded: bool = False):
    """(image RGB uint8, mask uint8, bbox) of one synthetic target of class ``cls``."""
    img = (rng.normal(90, 12, (SLICE, SLICE, 3))).clip(0, 255).astype(np.uint8)
    img[..., 1] = np.clip(img[..., 1].astype(int) + 30, 0, 255)
    mask = np.full((SLICE, SLICE), MASK_CLASSES['ground'], np.uint8)
    length, width = 14 + 2 * (cls % 5), 6 + 2 * (cls // 5)
    cx, cy = rng.integers(20, SLICE - 20, size=2)
    x0, y0, x1, y1 = cx - length // 2, cy - width // 2, cx + length // 2, cy + width // 2
    cv2.circle(img, (int(cx) + 14, int(cy) + 14), 6, (30, 110, 40), -1)
    cv2.circle(mask, (int(cx) + 14, int(cy) + 14), 6, MASK_CLASSES['tree'], -1)
    cv2.rectangle(img, (int(x0), int(y0)), (int(x1) - 1, int(y1) - 1), (245, 245, 245), -1)
    cv2.rectangle(mask, (int(x0), int(y0)), (int(x1) - 1, int(y1) - 1), MASK_CLASSES['target'], -1)
    bbox = (int(x0), int(y0), int(x1), int(y1))
    if occluded:
        cv2.circle(img, (int(cx), int(cy)), 16, (30, 110, 40), -1)
        cv2.circle(mask, (int(cx), int(cy)), 16, MASK_CLASSES['tree'], -1)
        bbox = FULLY_OCCLUDED_BOX
    return img, mask, bbox


def write_world(
    root: Path, num_targets: int, num_views: int, seed: int = 0, full_every: int = 0
) -> list[tuple[str, int, list[ViewAnnotation | None]]]:
    """Write slices + masks under ``root``; returns (env_name, class, views) per target."""
    rng = np.random.default_rng(seed)
    out = []
    for t in range(num_targets):
        env = EnvId('1', 1, 1 + t // 10)
        cls = t % len(CLASS_KEYS)
        views: list[ViewAnnotation | None] = []
        for v in range(num_views):
            if v == num_views - 1 and num_views > 2:
                views.append(None)  # a view missing from the data
                continue
            full = bool(full_every) and v % full_every == full_every - 1
            img, mask, bbox = draw_slice(rng, cls, occluded=full)
            rel = f'{env}/{t}/v{v}'
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(root / f'{rel}.png'), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(root / f'{rel}.mask.png'), mask)
            views.append(
                ViewAnnotation(
                    env=env,
                    target_id=t,
                    class_key=CLASS_KEYS[cls],
                    rel_x=float(v),
                    rel_y=0.0,
                    rel_z=120.0,
                    image_width=SLICE,
                    image_height=SLICE,
                    bbox=bbox,
                    occlusion='full' if full else 'none',
                    visible_fraction=0.0 if full else 1.0,
                    uav_lat=0.0,
                    uav_lon=0.0,
                    uav_alt=120.0,
                    camera_azimuth=float(10 * v),
                    camera_pitch=-60.0,
                    target_lat=0.0,
                    target_lon=0.0,
                    target_orientation=0.0,
                    slice_path=f'{rel}.png',
                    mask_path=f'{rel}.mask.png',
                )
            )
        out.append((f'{env}/{t}', cls, views))
    return out


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture
def slice_factory():
    """draw_slice(rng, cls, occluded=False) -> (image, mask, bbox)."""
    return draw_slice


@pytest.fixture
def world_factory():
    """write_world(root, num_targets, num_views, seed=0, full_every=0) -> [(env, cls, views)]."""
    return write_world
