"""Per-view thumbnails: the pixel targets of the predictive-coding world model (paper Table IV).

Predictive coding reconstructs the *next observation itself*, so it needs pixels, not features:
``write_thumbnails`` stores every view's whole slice resized to ``size`` x ``size`` (area
interpolation, RGB uint8) as ``thumbnails.npy`` [N, V, S, S, 3] beside a part's ViewTables, with
``thumbnails.json`` recording the size and the tables' data fingerprint it belongs to. Views
missing from the data are black. ``load_thumbnails`` refuses a file made for other tables.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from ludo_sim.files import atomic_write
from ludo_sim.images import read_rgb

THUMBNAILS_FILE = 'thumbnails.npy'
THUMBNAILS_META = 'thumbnails.json'


def _data_key(tables_dir: Path) -> Any:
    manifest = json.loads((tables_dir / 'tables.json').read_text())
    return ((manifest.get('meta') or {}).get('fingerprint') or {}).get('data')


def thumbnails_up_to_date(tables_dir: str | Path, size: int) -> bool:
    d = Path(tables_dir)
    try:
        meta = json.loads((d / THUMBNAILS_META).read_text())
        header_ok = (
            np.load(d / THUMBNAILS_FILE, mmap_mode='r', allow_pickle=False).shape[2] == size
        )
    except (OSError, ValueError):
        return False
    return header_ok and meta.get('size') == size and meta.get('data') == _data_key(d)


def write_thumbnails(
    tables_dir: str | Path,
    root: str | Path,
    targets: Sequence[Any],
    num_views: int,
    size: int = 32,
    progress: bool = True,
) -> Path:
    """Write ``thumbnails.npy`` for the environments ``targets`` (same order as the tables)."""
    d, root = Path(tables_dir), Path(root)
    out = np.zeros((len(targets), num_views, size, size, 3), dtype=np.uint8)
    for n, target in enumerate(
        tqdm(targets, desc=f'thumbnails {d.name}', unit='env', disable=not progress, leave=False)
    ):
        for v, ann in enumerate(target.views):
            if ann is not None:
                out[n, v] = cv2.resize(
                    read_rgb(root / ann.slice_path), (size, size), interpolation=cv2.INTER_AREA
                )
    atomic_write(d / THUMBNAILS_FILE, lambda f: np.save(f, out, allow_pickle=False))
    atomic_write(
        d / THUMBNAILS_META,
        json.dumps({'size': size, 'data': _data_key(d)}, sort_keys=True) + '\n',
    )
    return d / THUMBNAILS_FILE


def load_thumbnails(tables_dir: str | Path, num_envs: int, num_views: int) -> np.ndarray:
    """uint8 [N, V, S, S, 3] (memory-mapped); a clear
    error when missing or made for other tables."""
    d = Path(tables_dir)
    path = d / THUMBNAILS_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f'{path}: no thumbnails; build them with `ludo cache build ... --thumbnails 32`'
        )
    meta = json.loads((d / THUMBNAILS_META).read_text()) if (d / THUMBNAILS_META).is_file() else {}
    if meta.get('data') != _data_key(d):
        raise ValueError(
            f'{path}: made for other tables than {d} (rebuild '
            'with `ludo cache build ... --thumbnails`)'
        )
    arr = np.load(path, mmap_mode='r', allow_pickle=False)
    if arr.shape[:2] != (num_envs, num_views) or arr.ndim != 5 or arr.dtype != np.uint8:
        raise ValueError(
            f'{path}: shape {arr.shape} {arr.dtype}, expected '
            f'uint8 ({num_envs}, {num_views}, S, S, 3)'
        )
    return arr
