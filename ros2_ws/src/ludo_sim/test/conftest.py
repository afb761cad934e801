"""Fixtures for the ludo_sim tests.

``make_ludo_tree`` writes a small hand-made ATRNet-LUDO tree with the real writers of
``ludo_sim.annotations`` (slices, masks, panoramas, VOC/JSON annotations, fly_datas,
origin.json), so the reader, checker, splits and statistics are tested on files, not on objects.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

from ludo_sim.annotations import (
    FULLY_OCCLUDED_BOX,
    MASK_SUFFIX,
    OCCLUSION_LEVELS,
    PanoramaAnnotation,
    PanoramaObject,
    ViewAnnotation,
    write_fly_datas,
    write_panorama_annotation,
    write_slice_annotation,
)
from ludo_sim.layout import EnvId, height_dir, view_stem

SMALL_XS = (-40.0, 0.0, 40.0)
SMALL_YS = (-40.0, 0.0, 40.0)
SMALL_ZS = (120.0, 150.0)


def make_ludo_tree(
    root: Path,
    regions: Sequence[str] = ('1',),
    subregions: Sequence[int] = (1,),
    trials: Sequence[int] = (1,),
    classes: Sequence[str] = ('rav4', 'tiger'),
    xs: Sequence[float] = SMALL_XS,
    ys: Sequence[float] = SMALL_YS,
    zs: Sequence[float] = SMALL_ZS,
    slice_size: int = 32,
    pano_size: tuple[int, int] = (64, 48),
    images: bool = True,
) -> Path:
    """Write a tree; occlusion cycles none/partial/full over the views, images are noise."""
    import cv2

    root = Path(root)
    rng = np.random.default_rng(0)
    for region in regions:
        for sub in subregions:
            sub_dir = root / region / f'{region}-{sub}'
            sub_dir.mkdir(parents=True, exist_ok=True)
            (sub_dir / 'origin.json').write_text(
                json.dumps({'lat': 30.0 + sub, 'lon': 120.0, 'alt': 10.0})
            )
            for trial in trials:
                env = EnvId(region, sub, trial)
                for z in zs:
                    hdir = height_dir(root, env, z)
                    rel_hdir = height_dir(Path(''), env, z)
                    panos = []
                    n = 0
                    for y in ys:
                        for x in xs:
                            objects = []
                            for tid, key in enumerate(classes):
                                occ = OCCLUSION_LEVELS[(n + tid) % 3]
                                bbox = (
                                    FULLY_OCCLUDED_BOX if occ == 'full' else (8, 9, 20 + tid, 22)
                                )
                                vis = {'none': 1.0, 'partial': 0.5, 'full': 0.0}[occ]
                                stem = view_stem(x, y, z, key, env)
                                ann = ViewAnnotation(
                                    env=env,
                                    target_id=tid,
                                    class_key=key,
                                    rel_x=x,
                                    rel_y=y,
                                    rel_z=z,
                                    image_width=slice_size,
                                    image_height=slice_size,
                                    bbox=bbox,
                                    occlusion=occ,
                                    visible_fraction=vis,
                                    uav_lat=30.0 + y * 1e-5,
                                    uav_lon=120.0 + x * 1e-5,
                                    uav_alt=z,
                                    camera_azimuth=(x + 360.0) % 360.0,
                                    camera_pitch=-60.0,
                                    target_lat=30.0,
                                    target_lon=120.0,
                                    target_orientation=90.0 * tid,
                                    slice_path=(rel_hdir / 'cut_datas' / f'{stem}.png').as_posix(),
                                    mask_path=(
                                        rel_hdir / 'cut_datas' / f'{stem}{MASK_SUFFIX}'
                                    ).as_posix(),
                                )
                                write_slice_annotation(hdir / 'cut_datas' / f'{stem}.xml', ann)
                                if images:
                                    img = rng.integers(
                                        0, 255, (slice_size, slice_size, 3), dtype=np.uint8
                                    )
                                    cv2.imwrite(str(hdir / 'cut_datas' / f'{stem}.png'), img)
                                    cv2.imwrite(
                                        str(hdir / 'cut_datas' / f'{stem}{MASK_SUFFIX}'),
                                        np.zeros((slice_size, slice_size), np.uint8),
                                    )
                                objects.append(
                                    PanoramaObject(tid, key, (4, 4, 14 + tid, 12), occ, vis)
                                )
                            pstem = view_stem(x, y, z, 'all', env)
                            pano = PanoramaAnnotation(
                                env=env,
                                rel_x=x,
                                rel_y=y,
                                rel_z=z,
                                image_width=pano_size[0],
                                image_height=pano_size[1],
                                uav_lat=30.0 + y * 1e-5,
                                uav_lon=120.0 + x * 1e-5,
                                uav_alt=z,
                                camera_azimuth=(x + 360.0) % 360.0,
                                camera_pitch=-60.0,
                                objects=tuple(objects),
                                image_path=(rel_hdir / 'datas' / f'{pstem}.jpg').as_posix(),
                            )
                            write_panorama_annotation(hdir, pano)
                            if images:
                                for folder in ('datas', 'hw_datas'):
                                    (hdir / folder).mkdir(exist_ok=True)
                                    cv2.imwrite(
                                        str(hdir / folder / f'{pstem}.jpg'),
                                        np.full((pano_size[1], pano_size[0], 3), 128, np.uint8),
                                    )
                            panos.append(pano)
                            n += 1
                    write_fly_datas(hdir, panos)
    return root


@pytest.fixture
def tree_factory(tmp_path: Path) -> Callable[..., Path]:
    counter = iter(range(1000))

    def factory(**kwargs) -> Path:
        return make_ludo_tree(tmp_path / f'ludo{next(counter)}', **kwargs)

    return factory


@pytest.fixture
def ludo_tree(tree_factory) -> Path:
    """One region, one subregion, one trial, two targets, a 3x3x2 grid (18 views per target)."""
    return tree_factory()


@pytest.fixture(autouse=True)
def _private_cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Index caches of tests go to the test's tmp dir, never to the user's cache."""
    monkeypatch.setenv('LUDO_CACHE_DIR', str(tmp_path / 'cache'))
