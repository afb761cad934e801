"""Per-view tables: everything the AOD environment needs, precomputed once per (env, viewpoint).

The environment steps over these arrays so that reward needs no CNN at run time: the
perception cache (``ludo cache build``) runs the shared classifier and the frozen backbone on
every slice once and writes a ``ViewTables`` with ``ViewTables.save``; the Gymnasium env, the
vector env, the oracle and the replay node all read the same tables.

On disk a table set is a directory of ``.npy`` files (one per array, memory-mapped on load) and
a small manifest ``tables.json`` (format version, grid, environment names, dtypes/shapes and
free-form ``meta`` such as model hashes).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ludo_sim.annotations import OCCLUSION_LEVELS
from ludo_sim.artifacts import cache_part_dir
from ludo_sim.files import atomic_write
from ludo_sim.grid import GridSpec

MANIFEST_NAME = 'tables.json'
FORMAT_NAME = 'ludo-view-tables'
FORMAT_VERSION = 1


class CacheMissingError(FileNotFoundError):
    """The per-view cache (the tables of a split part) a command needs has not been built."""


def load_tables(artifacts: str | Path, split: int, part: str, mmap: bool = True) -> ViewTables:
    """The cached ViewTables of one split part, ``ART/cache/split<k>/<part>``
    (``ludo_sim.artifacts``); CacheMissingError names the command that builds them."""
    directory = cache_part_dir(artifacts, split, part)
    if not (directory / MANIFEST_NAME).is_file():
        raise CacheMissingError(
            f'no per-view cache for split {split} {part} at {directory}: run '
            f'`ludo cache build --data ROOT --split {split} --artifacts {artifacts}` first'
        )
    return ViewTables.load(directory, mmap=mmap)


# Array fields: name -> (dtype, trailing shape after [N] or [N, V]; None means shape [N] only).
_PER_ENV = {'class_index': np.int64}
_PER_VIEW = {
    'valid': (np.bool_, ()),
    'localisable': (np.bool_, ()),
    'predicted': (np.int64, ()),
    'confidence': (np.float32, ()),
    'bbox': (np.float32, (4,)),
    'azimuth': (np.float32, ()),
    'occlusion': (np.int8, ()),
}
_FEATURE_FIELDS = ('features', 'features_purified')


@dataclass
class ViewTables:
    """N single-target environments x V viewpoints (V =
    grid.num_views), view-index order of the grid."""

    grid: GridSpec
    env_names: list[str]  # f"{env}/{target_id}" e.g. "3-1-4/2"
    class_index: np.ndarray  # int64 [N]    true class of each environment's target
    valid: np.ndarray  # bool  [N,V]  the view exists in the data
    localisable: np.ndarray  # bool  [N,V]  not fully occluded (episodes never START where False)
    predicted: np.ndarray  # int64 [N,V]  classifier's predicted class on the bbox-cropped slice
    confidence: np.ndarray  # float32 [N,V] max class probability
    bbox: np.ndarray  # float32 [N,V,4] xmin,ymin,xmax,ymax normalised to 0..1 by slice size
    azimuth: np.ndarray  # float32 [N,V] camera azimuth, degrees
    occlusion: np.ndarray  # int8 [N,V] index into annotations.OCCLUSION_LEVELS
    features: np.ndarray | None = None  # float16 [N,V,D] frozen-backbone features of the raw slice
    features_purified: np.ndarray | None = None  # float16 [N,V,D] ... of the scene-purified slice
    # provenance (model/backbone hashes, split, part)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    # ------------------------------------------------------------------ shape
    @property
    def num_envs(self) -> int:
        return len(self.env_names)

    @property
    def num_views(self) -> int:
        return self.grid.num_views

    @property
    def feature_dim(self) -> int | None:
        return None if self.features is None else int(self.features.shape[-1])

    @property
    def correct(self) -> np.ndarray:
        """bool [N,V]: the classifier recognises the target at this view."""
        return np.asarray(self.predicted) == np.asarray(self.class_index)[:, None]

    def validate(self, source: str = 'ViewTables') -> None:
        """Check every array's shape and dtype; ValueError names the field and what was found."""
        n, v = len(self.env_names), self.grid.num_views
        if not isinstance(self.env_names, list) or not all(
            isinstance(s, str) for s in self.env_names
        ):
            raise ValueError(f'{source}: env_names must be a list of str')
        for name, dtype in _PER_ENV.items():
            _check_array(source, name, getattr(self, name), (n,), dtype)
        for name, (dtype, tail) in _PER_VIEW.items():
            _check_array(source, name, getattr(self, name), (n, v) + tail, dtype)
        dims = set()
        for name in _FEATURE_FIELDS:
            arr = getattr(self, name)
            if arr is None:
                continue
            if arr.ndim != 3:
                raise ValueError(
                    f'{source}: field {name!r} must have shape [N, V, D], got {arr.shape}'
                )
            _check_array(source, name, arr, (n, v, arr.shape[2]), np.float16)
            dims.add(arr.shape[2])
        if len(dims) > 1:
            raise ValueError(
                f'{source}: features and features_purified differ in width: {sorted(dims)}'
            )
        occ = np.asarray(self.occlusion)
        if occ.size and (occ.min() < 0 or occ.max() >= len(OCCLUSION_LEVELS)):
            raise ValueError(
                f'{source}: field \'occlusion\' has values outside 0..{len(OCCLUSION_LEVELS) - 1} '
                f'(min {occ.min()}, max {occ.max()})'
            )
        if np.any(np.asarray(self.localisable) & ~np.asarray(self.valid)):
            raise ValueError(
                f'{source}: field \'localisable\' is True at views that are not valid'
            )

    # ------------------------------------------------------------------ selection
    def subset(self, indices: Sequence[int] | np.ndarray) -> ViewTables:
        """The tables of a subset of environments (in the given order); arrays are copied."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < -self.num_envs or idx.max() >= self.num_envs):
            raise ValueError(f'subset indices out of range 0..{self.num_envs - 1}: {idx.tolist()}')

        def take(arr: np.ndarray | None) -> np.ndarray | None:
            return None if arr is None else np.ascontiguousarray(np.asarray(arr)[idx])

        return ViewTables(
            grid=self.grid,
            env_names=[self.env_names[i] for i in idx.tolist()],
            class_index=take(self.class_index),
            valid=take(self.valid),
            localisable=take(self.localisable),
            predicted=take(self.predicted),
            confidence=take(self.confidence),
            bbox=take(self.bbox),
            azimuth=take(self.azimuth),
            occlusion=take(self.occlusion),
            features=take(self.features),
            features_purified=take(self.features_purified),
            meta=dict(self.meta),
        )

    # ------------------------------------------------------------------ files
    def save(self, directory: str | os.PathLike[str]) -> Path:
        """Write the arrays and the manifest into ``directory`` (created);
        the manifest last, atomically."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, dict[str, Any]] = {}
        for name in list(_PER_ENV) + list(_PER_VIEW) + list(_FEATURE_FIELDS):
            arr = getattr(self, name)
            if arr is None:
                continue
            arr = np.ascontiguousarray(arr)
            np.save(out / f'{name}.npy', arr, allow_pickle=False)
            arrays[name] = {'dtype': str(arr.dtype), 'shape': list(arr.shape)}
        manifest = {
            'format': FORMAT_NAME,
            'version': FORMAT_VERSION,
            'grid': {'xs': list(self.grid.xs), 'ys': list(self.grid.ys), 'zs': list(self.grid.zs)},
            'env_names': list(self.env_names),
            'num_envs': self.num_envs,
            'num_views': self.num_views,
            'feature_dim': self.feature_dim,
            'arrays': arrays,
            'meta': self.meta,
        }
        atomic_write(out / MANIFEST_NAME, json.dumps(manifest, indent=1, sort_keys=True) + '\n')
        return out

    @classmethod
    def load(cls, directory: str | os.PathLike[str], mmap: bool = True) -> ViewTables:
        """Read tables written by ``save``; arrays are memory-mapped (read-only) unless
        mmap=False."""
        src = Path(directory)
        manifest_path = src / MANIFEST_NAME
        if not manifest_path.is_file():
            raise FileNotFoundError(
                f'{manifest_path}: no view-tables manifest (expected {MANIFEST_NAME} '
                f'written by ViewTables.save)'
            )
        try:
            manifest = json.loads(manifest_path.read_text(encoding='utf-8'))
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f'{manifest_path}: unreadable manifest: {exc}') from None
        if manifest.get('format') != FORMAT_NAME:
            raise ValueError(
                f'{manifest_path}: field \'format\' is {manifest.get("format")!r}, expected '
                f'{FORMAT_NAME!r}'
            )
        if manifest.get('version') != FORMAT_VERSION:
            raise ValueError(
                f'{manifest_path}: field \'version\' is {manifest.get("version")!r}, '
                f'this reader understands {FORMAT_VERSION}'
            )
        try:
            g = manifest['grid']
            grid = GridSpec(
                tuple(map(float, g['xs'])), tuple(map(float, g['ys'])), tuple(map(float, g['zs']))
            )
            env_names = [str(s) for s in manifest['env_names']]
            listed = manifest['arrays']
        except (KeyError, TypeError) as exc:
            raise ValueError(f'{manifest_path}: missing or malformed field {exc}') from None
        values: dict[str, np.ndarray | None] = {}
        for name in list(_PER_ENV) + list(_PER_VIEW) + list(_FEATURE_FIELDS):
            path = src / f'{name}.npy'
            if name not in listed:
                if name in _FEATURE_FIELDS:
                    values[name] = None
                    continue
                raise ValueError(f'{manifest_path}: array {name!r} is not listed')
            if not path.is_file():
                raise FileNotFoundError(f'{path}: array file listed in {MANIFEST_NAME} is missing')
            try:
                values[name] = np.load(path, mmap_mode='r' if mmap else None, allow_pickle=False)
            except ValueError as exc:
                raise ValueError(f'{path}: unreadable array: {exc}') from None
        return cls(grid=grid, env_names=env_names, meta=dict(manifest.get('meta') or {}), **values)


def _check_array(source: str, name: str, arr: Any, shape: tuple[int, ...], dtype: Any) -> None:
    if not isinstance(arr, np.ndarray):
        raise ValueError(
            f'{source}: field {name!r} must be a numpy array, got {type(arr).__name__}'
        )
    if tuple(arr.shape) != tuple(shape):
        raise ValueError(
            f'{source}: field {name!r} has shape {tuple(arr.shape)}, expected {tuple(shape)}'
        )
    if arr.dtype != np.dtype(dtype):
        raise ValueError(
            f'{source}: field {name!r} has dtype {arr.dtype}, expected {np.dtype(dtype)}'
        )


def synthetic_tables(
    grid: GridSpec,
    num_envs: int,
    seed: int = 0,
    feature_dim: int | None = 16,
    num_classes: int = 10,
    missing_fraction: float = 0.05,
    occluded_fraction: float = 0.2,
    purified: bool = False,
) -> ViewTables:
    """Random but seeded tables with some structure, for tests and benchmarks (no perception
    needed).

    Recognition is likelier where the view is unoccluded and closer to a per-environment
    "best view", so a good policy has something to find; some views are missing and some fully
    occluded (never localisable).
    """
    rng = np.random.default_rng(seed)
    n, v = num_envs, grid.num_views
    cells = np.array(list(grid.cells()), dtype=np.float32)  # [V, 3] in view-index order
    valid = rng.random((n, v)) >= missing_fraction
    occl = np.where(
        rng.random((n, v)) < occluded_fraction, 2, np.where(rng.random((n, v)) < 0.3, 1, 0)
    )
    occl = np.where(valid, occl, 2).astype(np.int8)
    localisable = valid & (occl < 2)
    class_index = rng.integers(0, num_classes, size=n).astype(np.int64)
    best = rng.integers(0, np.array(grid.shape), size=(n, 3)).astype(np.float32)
    dist = np.linalg.norm(cells[None, :, :] - best[:, None, :], axis=2)
    p_correct = np.clip(0.9 - 0.12 * dist - 0.3 * (occl == 1), 0.05, 0.95)
    correct = (rng.random((n, v)) < p_correct) & localisable
    wrong = (class_index[:, None] + rng.integers(1, num_classes, size=(n, v))) % num_classes
    predicted = np.where(correct, class_index[:, None], wrong).astype(np.int64)
    confidence = np.where(
        correct, 0.5 + 0.5 * rng.random((n, v)), 0.2 + 0.5 * rng.random((n, v))
    ).astype(np.float32)
    centre = 0.3 + 0.4 * rng.random((n, v, 2))
    half = 0.05 + 0.1 * rng.random((n, v, 2))
    bbox = np.concatenate([centre - half, centre + half], axis=2).astype(np.float32)
    bbox[~localisable] = 0.0
    azimuth = (rng.random((n, v)) * 360.0).astype(np.float32)
    features = (
        None
        if feature_dim is None
        else rng.standard_normal((n, v, feature_dim)).astype(np.float16)
    )
    features_purified = None
    if purified and feature_dim is not None:
        features_purified = rng.standard_normal((n, v, feature_dim)).astype(np.float16)
    names = [f'syn-{i // 3}/{i % 3}' for i in range(n)]
    return ViewTables(
        grid=grid,
        env_names=names,
        class_index=class_index,
        valid=valid,
        localisable=localisable,
        predicted=predicted,
        confidence=confidence,
        bbox=bbox,
        azimuth=azimuth,
        occlusion=occl,
        features=features,
        features_purified=features_purified,
        meta={'source': 'synthetic_tables', 'seed': seed},
    )
