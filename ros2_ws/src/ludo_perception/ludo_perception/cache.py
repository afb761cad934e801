"""Per-view caches: the classifier's verdict and frozen-backbone features of every view, once.

For every (single-target environment, viewpoint) the cache stores what the AOD environment and
the policy learners need so that neither runs a CNN during training:

* prediction + confidence (+ all class probabilities, ``probabilities.npy`` float16 [N, V, C])
  of the shared classifier on the bbox-cropped slice;
* frozen-backbone features (fp16) of the raw slice and of the scene-purified slice;
* bbox (normalised by slice size), camera azimuth, occlusion level, valid/localisable flags.

Written through ``ludo_sim.aod.tables.ViewTables.save`` under
``ARTIFACTS/cache/split<k>/<train|test>/``; ``tables.json``'s ``meta.fingerprint`` records the
classifier/backbone/purifier (file hashes + settings), the engine + precision they ran with
(``ludo_perception.inference``) and the data that produced it, by content
and never by location (a copied artifacts folder or a moved dataset stays valid). A build
whose fingerprint differs from the one on disk rebuilds (or refuses, with ``no_rebuild``); a
cache whose files do not match its manifest (a truncated or missing array, a changed small
array) is damaged and rebuilt; ``force`` rebuilds regardless. One build at a time per
artifacts folder holds ``ART/cache/.build.lock``.
The build is chunked: finished chunks sit in ``<part>/.partial/`` so an interrupted build
resumes where it stopped.

Fully occluded views (the dataset's [99, 99, 201, 201] box, scaled to the slice size) are
``localisable=False``; their ``predicted`` is the classifier's output on that crop region as is
(usually wrong, which is what "not recognisable from here" means). Views missing from the data
are ``valid=False``, ``predicted=-1`` (never equals a class, so counts as wrong), confidence 0.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

from ludo_sim.annotations import OCCLUSION_LEVELS
from ludo_sim.aod.tables import MANIFEST_NAME, CacheMissingError, ViewTables
from ludo_sim.artifacts import PARTS, build_lock_path, cache_part_dir  # noqa: F401 (PARTS re-exported)
from ludo_sim.files import array_digest, atomic_write, file_sha256, json_digest
from ludo_sim.grid import GridSpec

if TYPE_CHECKING:  # data and models import torch: only the build needs them
    from ludo_perception.models import Classifier, FeatureBackbone
    from ludo_perception.purify import Purifier

CACHE_VERSION = 1
PARTIAL_DIR = '.partial'
PROBABILITIES_FILE = 'probabilities.npy'


class CacheMismatchError(ValueError):
    """A cache exists but was built by a different model/backbone/purifier/data."""


class CacheLockedError(RuntimeError):
    """Another ``cache build`` holds the artifacts folder's build lock."""


# Fingerprint keys that say where something is, not what it is: never compared.
_LOCATION_KEYS = ('path', 'root')
# Keys added after caches were first built: compared only when both fingerprints have them.
_OPTIONAL_KEYS = ('views_sha256', 'inference')
# small arrays: hashed at build, verified on every reuse
_CHECKSUMMED = (
    'valid',
    'localisable',
    'predicted',
    'confidence',
    'bbox',
    'azimuth',
    'occlusion',
    'class_index',
)


def cache_dir(artifacts: str | Path, split: int, part: str) -> Path:
    """``ART/cache/split<k>/<part>`` (ludo_sim.artifacts spells the layout)."""
    return cache_part_dir(artifacts, split, part)


def load_probabilities(artifacts: str | Path, split: int, part: str) -> np.ndarray:
    """float16 [N, V, C] class probabilities written beside the tables (memory-mapped)."""
    path = cache_dir(artifacts, split, part) / PROBABILITIES_FILE
    if not path.is_file():
        raise CacheMissingError(
            f'{path} missing: run `ludo cache build --split {split} --artifacts {artifacts}`'
        )
    return np.load(path, mmap_mode='r', allow_pickle=False)


@dataclass(frozen=True)
class CacheTarget:
    """One single-target environment: its name, class and per-view annotations (None = no view)."""

    env_name: str
    class_index: int
    views: Sequence[Any]  # ViewAnnotation | None, indexed by grid view index


def _views_digest(targets: Sequence[CacheTarget]) -> str:
    """The annotations the cache is computed from (image, box, occlusion of every view)."""
    h = hashlib.sha256()
    for t in targets:
        h.update(f'{t.env_name}\0{t.class_index}\n'.encode())
        for v in t.views:
            h.update(
                b'-\n'
                if v is None
                else f'{v.slice_path}\0{tuple(v.bbox)}\0{v.occlusion}\0{v.mask_path}\n'.encode()
            )
    return h.hexdigest()[:16]


def fingerprint(
    classifier_path: str | Path,
    classifier: Classifier,
    backbone: FeatureBackbone,
    purifier: Purifier,
    root: str | Path,
    grid: GridSpec,
    targets: Sequence[CacheTarget],
) -> dict[str, Any]:
    """Everything that determines the cache's content; equal fingerprints = reusable cache.

    Paths are recorded for people reading the manifest but never compared (``same_fingerprint``).
    """
    return {
        'version': CACHE_VERSION,
        'classifier': {
            'path': str(Path(classifier_path).resolve()),
            'sha256': file_sha256(classifier_path),
            'arch': classifier.arch,
            'input_size': classifier.input_size,
            'crop_margin': classifier.crop_margin,
        },
        'backbone': backbone.describe(),
        # engine + precision that ran them (ludo_perception.inference): bf16 moves the numbers
        'inference': {
            'classifier': classifier.inference.describe(classifier.model),
            'backbone': backbone.inference.describe(backbone.trunk),
        },
        'purifier': purifier.describe(),
        'data': data_fingerprint(root, grid, targets),
    }


def world_json_sha256(root: str | Path) -> str | None:
    world = Path(root) / 'world.json'
    return file_sha256(world) if world.is_file() else None


def data_fingerprint(
    root: str | Path, grid: GridSpec, targets: Sequence[CacheTarget]
) -> dict[str, Any]:
    """The dataset part of a cache fingerprint (``meta.fingerprint.data`` in tables.json)."""
    return {
        'root': str(Path(root).resolve()),
        'grid': [list(grid.xs), list(grid.ys), list(grid.zs)],
        'envs': json_digest([t.env_name for t in targets]),
        'num_envs': len(targets),
        'views_sha256': _views_digest(targets),
        # a regenerated synthetic world in the same place is different data
        'world_json_sha256': world_json_sha256(root),
    }


def _differences(old: dict[str, Any], new: dict[str, Any], prefix: str = '') -> list[str]:
    """Fingerprint keys whose values differ (location keys ignored, optional keys only when
    both sides have them)."""
    out = []
    for key in sorted(set(old) | set(new)):
        if key in _LOCATION_KEYS or (key in _OPTIONAL_KEYS and (key not in old or key not in new)):
            continue
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f'{prefix}{key}.')
        elif a != b:
            out.append(f'{prefix}{key}')
    return out


def same_fingerprint(old: Any, new: dict[str, Any]) -> bool:
    return isinstance(old, dict) and not _differences(old, new)


def fingerprint_differences(old: Any, new: dict[str, Any]) -> list[str]:
    """The keys (dotted) in which two cache fingerprints differ;
    ['fingerprint'] if ``old`` is not one."""
    return _differences(old, new) if isinstance(old, dict) else ['fingerprint']


def _npy_header(path: Path) -> tuple[tuple[int, ...], np.dtype, int]:
    """(shape, dtype, data offset) from an .npy header, without reading the data."""
    with open(path, 'rb') as fh:
        version = np.lib.format.read_magic(fh)
        reader = (
            np.lib.format.read_array_header_1_0
            if version == (1, 0)
            else np.lib.format.read_array_header_2_0
        )
        shape, _fortran, dtype = reader(fh)
        return tuple(shape), dtype, fh.tell()


def verify_cache(directory: str | Path) -> list[str]:
    """What is wrong with the files of a built cache (empty when they match its manifest):
    every listed array present with the listed dtype and shape and its full size on disk
    (header + data), the probabilities beside it, and the small arrays' recorded hashes."""
    directory = Path(directory)
    try:
        manifest = json.loads((directory / MANIFEST_NAME).read_text())
        listed = dict(manifest['arrays'])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return [f'{MANIFEST_NAME}: unreadable ({exc})']
    meta = manifest.get('meta') or {}
    probs = meta.get('probabilities')
    if probs:
        listed.setdefault(Path(probs).stem, {'dtype': None, 'shape': None})
    problems = []
    for name, spec in sorted(listed.items()):
        path = directory / f'{name}.npy'
        try:
            shape, dtype, offset = _npy_header(path)
            size = path.stat().st_size
        except FileNotFoundError:
            problems.append(f'{path.name}: missing')
            continue
        except (OSError, ValueError) as exc:
            problems.append(f'{path.name}: unreadable header ({exc})')
            continue
        if spec.get('shape') is not None and list(shape) != list(spec['shape']):
            problems.append(f'{path.name}: shape {list(shape)}, the manifest says {spec["shape"]}')
        if spec.get('dtype') is not None and str(dtype) != spec['dtype']:
            problems.append(f'{path.name}: dtype {dtype}, the manifest says {spec["dtype"]}')
        expected = offset + int(np.prod(shape)) * dtype.itemsize
        if size != expected:
            problems.append(f'{path.name}: {size} bytes on disk, {expected} expected (truncated?)')
    for name, digest in sorted((meta.get('checksums') or {}).items()):
        path = directory / f'{name}.npy'
        if path.is_file() and not any(p.startswith(path.name) for p in problems):
            try:
                if array_digest(np.load(path, allow_pickle=False)) != digest:
                    problems.append(
                        f'{path.name}: content differs from the hash recorded at build time'
                    )
            except (OSError, ValueError) as exc:
                problems.append(f'{path.name}: unreadable ({exc})')
    return problems


class BuildLock:
    """An exclusive lock on ``ART/cache/.build.lock`` (flock; released when the process ends,
    even on a crash). The file holds the owner's pid for the refusal message."""

    def __init__(self, path: str | Path, artifacts: str | Path) -> None:
        self.path, self.artifacts, self._fh = Path(path), artifacts, None

    def __enter__(self) -> BuildLock:
        import fcntl
        import os

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(self.path, 'a+')
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            owner = fh.read().strip() or '?'
            fh.close()
            raise CacheLockedError(
                f'another build holds {self.artifacts} (pid {owner}); wait for it to '
                f'finish (lock: {self.path})'
            ) from None
        fh.seek(0)
        fh.truncate()
        fh.write(f'{os.getpid()}\n')
        fh.flush()
        self._fh = fh
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._fh is not None:
            self._fh.truncate(0)
            self._fh.close()  # closing releases the flock
            self._fh = None


def _compute_target(
    root: Path,
    target: CacheTarget,
    num_views: int,
    classifier: Classifier,
    backbone: FeatureBackbone,
    purifier: Purifier,
    batch_size: int,
) -> dict[str, np.ndarray]:
    """All per-view values of one environment (features returned as float16)."""
    from ludo_perception.data import crop_box
    from ludo_sim.images import crop_region, read_mask, read_rgb, resize_square

    v = num_views
    out = {
        'valid': np.zeros(v, bool),
        'localisable': np.zeros(v, bool),
        'predicted': np.full(v, -1, np.int64),
        'confidence': np.zeros(v, np.float32),
        'bbox': np.zeros((v, 4), np.float32),
        'azimuth': np.zeros(v, np.float32),
        'occlusion': np.full(v, OCCLUSION_LEVELS.index('full'), np.int8),
        'probabilities': np.zeros((v, len(classifier.class_keys)), np.float16),
        'features': np.zeros((v, backbone.dim), np.float16),
        'features_purified': np.zeros((v, backbone.dim), np.float16),
    }
    present = [i for i in range(min(v, len(target.views))) if target.views[i] is not None]
    clf_purifier = classifier.input_purifier
    same = clf_purifier is not None and clf_purifier.describe() == purifier.describe()
    for start in range(0, len(present), batch_size):
        idx = present[start : start + batch_size]
        crops, raws, pures = [], [], []
        for i in idx:
            ann = target.views[i]
            path = root / ann.slice_path
            image = read_rgb(path)
            box, full = (
                crop_region(ann.bbox, ann.occlusion, ann.image_width, ann.image_height),
                ann.occlusion == 'full',
            )
            h, w = image.shape[:2]
            try:
                mask = None
                if purifier.needs_mask or (clf_purifier is not None and clf_purifier.needs_mask):
                    if not ann.mask_path:
                        raise ValueError(
                            'the purifier needs a mask but the annotation has no mask_path '
                            '(use --purifier grabcut)'
                        )
                    mask = read_mask(root / ann.mask_path)
                pure = purifier.purify(image, box, mask)
                clf_image = (
                    image
                    if clf_purifier is None
                    else pure
                    if same
                    else clf_purifier.purify(image, box, mask)
                )
                crops.append(
                    crop_box(clf_image, box, classifier.crop_margin, classifier.input_size)
                )
            except ValueError as exc:
                raise ValueError(f'{path}: {exc}') from None
            size = backbone.input_size
            raws.append(resize_square(image, size))
            pures.append(resize_square(pure, size))
            out['valid'][i] = True
            out['localisable'][i] = not full
            out['occlusion'][i] = OCCLUSION_LEVELS.index(ann.occlusion)
            out['bbox'][i] = np.array(box, np.float32) / np.array([w, h, w, h], np.float32)
            out['azimuth'][i] = float(ann.camera_azimuth)
        probs = classifier.predict(np.stack(crops), batch_size=batch_size)
        out['predicted'][idx] = probs.argmax(1)
        out['confidence'][idx] = probs.max(1)
        out['probabilities'][idx] = probs.astype(np.float16)
        out['features'][idx] = backbone.features(np.stack(raws), batch_size).astype(np.float16)
        out['features_purified'][idx] = backbone.features(np.stack(pures), batch_size).astype(
            np.float16
        )
    return out


_SMALL = (
    'valid',
    'localisable',
    'predicted',
    'confidence',
    'bbox',
    'azimuth',
    'occlusion',
    'probabilities',
)


def build_tables(
    out_dir: str | Path,
    root: str | Path,
    grid: GridSpec,
    targets: Sequence[CacheTarget],
    classifier: Classifier,
    classifier_path: str | Path,
    backbone: FeatureBackbone,
    purifier: Purifier,
    *,
    chunk_envs: int = 4,
    batch_size: int = 128,
    no_rebuild: bool = False,
    progress: bool = True,
    extra_meta: dict[str, Any] | None = None,
    log: Callable[[str], None] = print,
    force: bool = False,
) -> ViewTables:
    """Build (or reuse, or resume) the ViewTables of ``targets`` in ``out_dir``.

    Reused only when the fingerprint matches and ``verify_cache`` finds the files intact;
    ``force`` rebuilds from scratch (also dropping a resumable partial build).
    """
    out_dir, root = Path(out_dir), Path(root)
    if not targets:
        raise ValueError(f'no single-target environments to cache for {out_dir}')
    fp = fingerprint(classifier_path, classifier, backbone, purifier, root, grid, targets)
    if _up_to_date(out_dir, fp, force, no_rebuild, log):
        return ViewTables.load(out_dir)
    n, v, d = len(targets), grid.num_views, backbone.dim
    partial = out_dir / PARTIAL_DIR
    feats = _open_partial(partial, fp, force, (n, v, d))
    chunks = [range(s, min(n, s + chunk_envs)) for s in range(0, n, chunk_envs)]
    todo = [c for c, r in enumerate(chunks) if not _chunk_ok(partial / f'chunk_{c:05d}.npz')]
    if len(todo) < len(chunks):
        log(f'{out_dir}: resuming, {len(chunks) - len(todo)}/{len(chunks)} chunks already done')
    bar = tqdm(
        total=sum(len(chunks[c]) for c in todo),
        desc=f'cache {out_dir.name}',
        unit='env',
        disable=not progress,
    )
    for c in todo:
        rows = {k: [] for k in _SMALL}
        for e in chunks[c]:
            values = _compute_target(
                root, targets[e], v, classifier, backbone, purifier, batch_size
            )
            feats['features'][e] = values['features']
            feats['features_purified'][e] = values['features_purified']
            for k in _SMALL:
                rows[k].append(values[k])
            bar.update(1)
        for arr in feats.values():
            arr.flush()
        # the chunk counts as done only once complete
        chunk = {k: np.stack(val) for k, val in rows.items()}
        atomic_write(partial / f'chunk_{c:05d}.npz', lambda f, chunk=chunk: np.savez(f, **chunk))
    bar.close()
    _finish_tables(out_dir, partial, len(chunks), grid, targets, feats, fp, extra_meta)
    del feats
    shutil.rmtree(partial)
    return ViewTables.load(out_dir)


def _up_to_date(
    out_dir: Path,
    fp: dict[str, Any],
    force: bool,
    no_rebuild: bool,
    log: Callable[[str], None],
) -> bool:
    """True when the cache in ``out_dir`` has this fingerprint and intact files; otherwise its
    manifest is removed (a half-rebuilt directory must never look valid) and False.
    CacheMismatchError for another setup under ``no_rebuild``."""
    manifest = out_dir / MANIFEST_NAME
    if not manifest.is_file():
        return False
    try:
        old = json.loads(manifest.read_text()).get('meta', {}).get('fingerprint')
    except (OSError, json.JSONDecodeError, AttributeError):
        old = None
    damage = verify_cache(out_dir)
    if force:
        log(f'{out_dir}: rebuilding (--force)')
    elif same_fingerprint(old, fp) and not damage:
        log(
            f'{out_dir}: up to date (same classifier, backbone, purifier and data; files verified)'
        )
        return True
    elif same_fingerprint(old, fp):
        log(
            f'{out_dir}: damaged '
            f'({"; ".join(damage[:3])}{" ..." if len(damage) > 3 else ""}); rebuilding'
        )
    else:
        changed = (
            _differences(old or {}, fp) if isinstance(old, dict) else ['(unreadable manifest)']
        )
        if no_rebuild:
            raise CacheMismatchError(
                f'{out_dir}: cache was built with a different setup (changed: '
                f'{", ".join(changed)}); run without --no-rebuild to rebuild it'
            )
        log(f'{out_dir}: rebuilding, changed since the last build: {", ".join(changed)}')
    manifest.unlink()  # a half-rebuilt directory must never look valid
    return False


def _open_partial(
    partial: Path, fp: dict[str, Any], force: bool, shape: tuple[int, int, int]
) -> dict[str, np.ndarray]:
    """The resumable build's folder (cleared when it is of another fingerprint) and its two
    feature memmaps; a damaged or absent one is recreated and every chunk recomputed."""
    stamp = partial / 'fingerprint.json'
    if partial.exists() and (force or not stamp.is_file() or not _stamp_matches(stamp, fp)):
        shutil.rmtree(partial)
    partial.mkdir(parents=True, exist_ok=True)
    if not stamp.is_file():
        stamp.write_text(json.dumps(fp, indent=1, sort_keys=True))
    feats = {}
    for name in ('features', 'features_purified'):
        path = partial / f'{name}.npy'
        if path.is_file() and verify_partial_array(path, shape):
            mode = 'r+'
        else:  # absent or damaged: every chunk is recomputed
            for chunk in partial.glob('chunk_*.npz'):
                chunk.unlink()
            mode = 'w+'
        feats[name] = np.lib.format.open_memmap(path, mode=mode, dtype=np.float16, shape=shape)
    return feats


def _finish_tables(
    out_dir: Path,
    partial: Path,
    num_chunks: int,
    grid: GridSpec,
    targets: Sequence[CacheTarget],
    feats: dict[str, np.ndarray],
    fp: dict[str, Any],
    extra_meta: dict[str, Any] | None,
) -> None:
    """Gather the chunks into the ViewTables and save them (tables.json last: from then on
    the cache is valid)."""
    small = {k: [] for k in _SMALL}
    for c in range(num_chunks):
        with np.load(partial / f'chunk_{c:05d}.npz', allow_pickle=False) as z:
            for k in _SMALL:
                small[k].append(z[k])
    small = {k: np.concatenate(val) for k, val in small.items()}
    checksums = {k: array_digest(small[k]) for k in _CHECKSUMMED if k in small}
    checksums['class_index'] = array_digest(np.array([t.class_index for t in targets], np.int64))
    meta = {
        'fingerprint': fp,
        'probabilities': PROBABILITIES_FILE,
        'checksums': checksums,
        **(extra_meta or {}),
    }
    tables = ViewTables(
        grid=grid,
        env_names=[t.env_name for t in targets],
        class_index=np.array([t.class_index for t in targets], np.int64),
        valid=small['valid'],
        localisable=small['localisable'],
        predicted=small['predicted'],
        confidence=small['confidence'],
        bbox=small['bbox'],
        azimuth=small['azimuth'],
        occlusion=small['occlusion'],
        features=feats['features'],
        features_purified=feats['features_purified'],
        meta=meta,
    )
    np.save(out_dir / PROBABILITIES_FILE, small['probabilities'])
    tables.save(out_dir)  # writes tables.json last: from here on the cache is valid
    del tables


def _stamp_matches(stamp: Path, fp: dict[str, Any]) -> bool:
    try:
        return same_fingerprint(json.loads(stamp.read_text()), fp)
    except (OSError, ValueError):
        return False


def verify_partial_array(path: Path, shape: tuple[int, ...]) -> bool:
    """A resumable feature memmap is usable: right header and full size on disk."""
    try:
        have, dtype, offset = _npy_header(path)
        return (
            tuple(have) == tuple(shape)
            and dtype == np.float16
            and path.stat().st_size == offset + int(np.prod(shape)) * 2
        )
    except (OSError, ValueError):
        return False


def _chunk_ok(path: Path) -> bool:
    """A finished chunk that also loads (a damaged one is recomputed)."""
    if not path.is_file():
        return False
    try:
        with np.load(path, allow_pickle=False) as z:
            return all(k in z.files for k in _SMALL)
    except Exception:  # noqa: BLE001 - zipfile.BadZipFile, EOFError, ValueError...: recompute it
        return False


def memory_per_env(tables: ViewTables) -> dict[str, float]:
    """Bytes per environment of each stored array (what a loaded cache costs)."""
    out = {}
    for name in (
        'valid',
        'localisable',
        'predicted',
        'confidence',
        'bbox',
        'azimuth',
        'occlusion',
        'features',
        'features_purified',
    ):
        arr = getattr(tables, name)
        if arr is not None:
            out[name] = arr.nbytes / max(1, tables.num_envs)
    out['total'] = sum(out.values())
    return out
