"""``ludo dataset preview``: look at one target across the viewpoint grid.

Reads the files on disk (slice PNGs, masks, XML annotations through ``ludo_sim.annotations``),
so what it shows is what a reader of the dataset gets. Layout of the sheet:
  1. the 11 x 11 layer at ``--height`` (north up, east right), frame colour = occlusion level
     (green none, orange partial, red full), visible bbox drawn, visible fraction printed;
  2. one row per height layer along the west-east line through the centre (y = 0);
  3. raw | mask pairs for the centre column of every layer.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ludo_sim.annotations import MASK_CLASSES, read_slice_annotation
from ludo_sim.grid import GridSpec
from ludo_sim.layout import EnvId, parse_stem

LEVEL_BGR = {'none': (60, 200, 60), 'partial': (0, 160, 255), 'full': (40, 40, 230)}
MASK_BGR = {
    MASK_CLASSES['ground']: (90, 90, 90),
    MASK_CLASSES['target']: (255, 255, 255),
    MASK_CLASSES['vehicle']: (40, 40, 220),
    MASK_CLASSES['tree']: (40, 170, 40),
    MASK_CLASSES['building']: (200, 120, 40),
}
TILE = 96


def _find_env(root: Path) -> EnvId:
    for xml in sorted(root.glob('*/*/*/*/cut_datas/*.xml')):
        try:
            return parse_stem(xml.stem).env
        except ValueError:
            continue
    raise FileNotFoundError(f'{root}: no slice annotations (*/*/*/*/cut_datas/*.xml) found')


def _load_target(root: Path, env: EnvId, target: int) -> dict[tuple[float, float, float], tuple]:
    from ludo_sim.layout import trial_dir

    tdir = trial_dir(root, env)
    if not tdir.is_dir():
        have = sorted({p.parent.parent.name for p in root.glob('*/*/*/*/cut_datas')})
        shown = ', '.join(have[:20]) + (f' ... ({len(have)} in all)' if len(have) > 20 else '')
        raise FileNotFoundError(f'--env {env}: not in {root}; environments: {shown or "none"}')
    views = {}
    for xml in sorted(tdir.glob('*/cut_datas/*.xml')):
        ann = read_slice_annotation(xml, root)
        if ann.target_id != target:
            continue
        views[(ann.rel_x, ann.rel_y, ann.rel_z)] = (
            ann,
            root / ann.slice_path,
            root / ann.mask_path if ann.mask_path else None,
        )
    if not views:
        ids = sorted(
            {
                read_slice_annotation(x, root).target_id
                for x in sorted(tdir.glob('*/cut_datas/*.xml'))[:200]
            }
        )
        raise ValueError(
            f'--target {target}: environment {env} has no slices of it; targets: '
            f'{", ".join(map(str, ids)) or "none"}'
        )
    return views


def _tile(entry, size: int = TILE) -> np.ndarray:
    ann, img_path, _ = entry
    img = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f'{img_path}: cannot read slice image')
    s = size / img.shape[1]
    img = cv2.resize(img, (size, size), interpolation=cv2.INTER_NEAREST)
    colour = LEVEL_BGR.get(ann.occlusion, (200, 200, 200))
    if ann.occlusion != 'full':
        x0, y0, x1, y1 = ann.bbox
        cv2.rectangle(
            img, (int(x0 * s), int(y0 * s)), (int(x1 * s) - 1, int(y1 * s) - 1), colour, 1
        )
    cv2.rectangle(img, (0, 0), (size - 1, size - 1), colour, 3)
    cv2.putText(
        img,
        f'{ann.visible_fraction:.2f}',
        (5, 14),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.4,
        colour,
        1,
        cv2.LINE_AA,
    )
    return img


def _mask_tile(entry, size: int = TILE) -> np.ndarray:
    _, _, mask_path = entry
    mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE) if mask_path else None
    if mask is None:
        return np.zeros((size, size, 3), np.uint8)
    lut = np.zeros((256, 3), np.uint8)
    for k, c in MASK_BGR.items():
        lut[k] = c
    return cv2.resize(lut[mask], (size, size), interpolation=cv2.INTER_NEAREST)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((22, img.shape[1], 3), 30, np.uint8)
    cv2.putText(bar, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (240, 240, 240), 1, cv2.LINE_AA)
    return np.vstack([bar, img])


def _pad_to(img: np.ndarray, width: int) -> np.ndarray:
    if img.shape[1] >= width:
        return img
    return np.hstack([img, np.full((img.shape[0], width - img.shape[1], 3), 30, np.uint8)])


def write_preview(
    root: Path, out: Path, env: str | None = None, target: int = 0, height: float | None = None
) -> Path:
    """Over 80 lines: one contact-sheet figure, drawn top to bottom."""
    root, out = Path(root), Path(out)
    if not root.is_dir():
        raise FileNotFoundError(f'{root}: dataset root not found')
    try:
        env_id = EnvId.parse(env) if env else _find_env(root)
    except ValueError as exc:
        raise ValueError(f'--env {env}: {exc}') from None
    views = _load_target(root, env_id, target)
    grid = GridSpec.from_values(*zip(*views.keys()))
    z = grid.zs[0] if height is None else float(height)
    if z not in grid.zs:
        raise ValueError(
            f'--height {height} is not a layer of {env_id}; layers: {", ".join(map(str, grid.zs))}'
        )
    blank = np.zeros((TILE, TILE, 3), np.uint8)
    any_ann = next(iter(views.values()))[0]
    rows = []
    for y in reversed(grid.ys):  # north at the top
        rows.append(
            np.hstack([_tile(views[(x, y, z)]) if (x, y, z) in views else blank for x in grid.xs])
        )
    sheet = _label(
        np.vstack(rows),
        f'{env_id} target {target} ({any_ann.class_key}) - layer z={z:g} m, '
        f'x {grid.xs[0]:g}..{grid.xs[-1]:g} (east), y {grid.ys[-1]:g}..{grid.ys[0]:g} (north at '
        'top)',
    )
    y_mid = min(grid.ys, key=abs)
    layer_rows = [
        np.hstack(
            [_tile(views[(x, y_mid, zz)]) if (x, y_mid, zz) in views else blank for x in grid.xs]
        )
        for zz in grid.zs
    ]
    layers = _label(
        np.vstack(layer_rows),
        f'one row per layer {grid.zs[0]:g}..{grid.zs[-1]:g} m (top to bottom), y={y_mid:g}',
    )
    x_mid = min(grid.xs, key=abs)
    pairs = []
    for zz in grid.zs:
        for y in (grid.ys[0], y_mid, grid.ys[-1]):
            key = (x_mid, y, zz)
            if key in views:
                pairs.append(np.hstack([_tile(views[key]), _mask_tile(views[key])]))
    per_row = max(1, (len(grid.xs) * TILE) // (2 * TILE))
    mask_rows = []
    for n in range(0, len(pairs), per_row):
        chunk = pairs[n : n + per_row]
        mask_rows.append(np.hstack(chunk + [np.zeros_like(pairs[0])] * (per_row - len(chunk))))
    masks = _label(
        np.vstack(mask_rows),
        'raw | mask (white target, red other vehicle, green tree, blue building), '
        'x=0, y south/centre/north per layer',
    )
    width = max(sheet.shape[1], layers.shape[1], masks.shape[1])
    legend = np.full((24, width, 3), 30, np.uint8)
    for n, (lvl, c) in enumerate(LEVEL_BGR.items()):
        cv2.rectangle(legend, (8 + n * 130, 5), (24 + n * 130, 19), c, -1)
        cv2.putText(
            legend,
            lvl,
            (30 + n * 130, 18),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            (240, 240, 240),
            1,
            cv2.LINE_AA,
        )
    image = np.vstack(
        [
            _pad_to(legend, width),
            _pad_to(sheet, width),
            _pad_to(layers, width),
            _pad_to(masks, width),
        ]
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), image):
        raise ValueError(f'{out}: cannot write PNG')
    return out
