"""Lazy reader of an ATRNet-LUDO tree (real or synthetic): an index of every slice annotation.

Opening a dataset walks ``<region>/<r>-<s>/<r>-<s>-<t>/<r>-<s>-<t>-<h>/`` and parses the slice
annotations in ``cut_datas/`` (never an image), discovers the viewpoint grid from the sorted unique
relX/relY/relZ values, and groups views into targets identified by (env, class_key, target_id).
Panoramas, fly_datas and origins are parsed only when asked for.

Bad data never raises in the default mode: the offending view is skipped and a ``Problem`` is
recorded in ``dataset.problems``; ``strict=True`` raises ``DatasetError`` on the first problem.

The parsed index is cached per height directory (an ``.npz`` of plain arrays + JSON, read
with ``allow_pickle=False``: a cache file can never run code), keyed by the absolute root and the
names/sizes/mtimes of the annotation files, under the user's cache directory (never inside the
dataset root, which may be read-only), so a second open only re-stats files.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import warnings
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ludo_sim.annotations import (
    FULLY_OCCLUDED_BOX,
    PANORAMA_IMAGE_SUFFIX,
    FlyRecord,
    PanoramaAnnotation,
    ViewAnnotation,
    parse_env,
    read_fly_datas,
    read_panorama_annotation,
    read_slice_annotation,
)
from ludo_sim.files import atomic_write
from ludo_sim.grid import Cell, GridSpec, axis_spacing
from ludo_sim.layout import (
    FLY_DATAS,
    PANORAMA_TAG,
    EnvId,
    ParsedStem,
    format_coord,
    parse_stem,
    view_stem,
)

# 6: .npz (allow_pickle=False) + JSON instead of a pickle; 7: ranges, numeric index
CACHE_VERSION = 7
_HEIGHT_RE = re.compile(r'^(?P<env>[A-Za-z0-9]+-\d+-\d+)-(?P<h>-?\d+(?:\.\d+)?)$')

# Problem kinds (stable codes: the check report and tests use them).
MALFORMED = 'malformed'  # XML/JSON cannot be parsed or a field is invalid
UNKNOWN_CLASS = 'unknown_class'
BAD_NAME = 'bad_name'  # file/folder name does not follow the layout
INCONSISTENT_ID = 'inconsistent_id'  # env/height differ between folder, file name and annotation
DUPLICATE_VIEW = 'duplicate_view'
MISSING_VIEW = 'missing_view'
BBOX_OUTSIDE = 'bbox_outside'
MISSING_FILE = 'missing_file'
WRONG_SIZE = 'wrong_size'
OUT_OF_RANGE = 'out_of_range'  # a number outside annotations.FIELD_RANGES (or NaN/inf)
GRID_GAP = 'grid_gap'  # a whole height layer / row / column of the grid is absent
INCOMPLETE = 'incomplete'  # a generated world whose writing did not finish
PROBLEM_KINDS = (
    MALFORMED,
    UNKNOWN_CLASS,
    BAD_NAME,
    INCONSISTENT_ID,
    DUPLICATE_VIEW,
    MISSING_VIEW,
    BBOX_OUTSIDE,
    MISSING_FILE,
    WRONG_SIZE,
    OUT_OF_RANGE,
    GRID_GAP,
    INCOMPLETE,
)
AXIS_NAMES = {'xs': ('x', 'column'), 'ys': ('y', 'row'), 'zs': ('z', 'height layer')}


@dataclass(frozen=True)
class Problem:
    """One thing wrong with the data: where (file) and what."""

    kind: str
    path: str
    message: str

    def __str__(self) -> str:
        return f'[{self.kind}] {self.path}: {self.message}'

    def to_dict(self) -> dict[str, str]:
        return {'kind': self.kind, 'path': self.path, 'message': self.message}


class DatasetError(ValueError):
    """Raised in strict mode; carries the Problem."""

    def __init__(self, problem: Problem) -> None:
        super().__init__(str(problem))
        self.problem = problem


@dataclass(frozen=True)
class TargetEnv:
    """A single-target environment: one target of one trial seen from every grid viewpoint.

    ``views[grid.view_index(cell)]`` is the target's annotation at that cell, or None when the
    viewpoint is missing (or was skipped as bad).
    """

    env: EnvId
    target_id: int
    class_key: str
    views: tuple[ViewAnnotation | None, ...]

    @property
    def name(self) -> str:
        return f'{self.env}/{self.target_id}'

    @property
    def num_present(self) -> int:
        return sum(v is not None for v in self.views)

    def present(self) -> Iterator[ViewAnnotation]:
        return (v for v in self.views if v is not None)


@dataclass
class _HeightIndex:
    """What one height directory contributes: parsed slice views, panorama stems, problems."""

    rel: str  # height dir relative to the root (posix)
    signature: str
    views: list[ViewAnnotation]
    sources: list[str]  # annotation file of each view, relative to root
    panoramas: dict[str, str]  # stem -> annotation path relative to root
    problems: list[Problem]


def default_cache_dir() -> Path:
    """``$LUDO_CACHE_DIR`` or ``$XDG_CACHE_HOME/ludo``
    or ``~/.cache/ludo`` (index files live here)."""
    if os.environ.get('LUDO_CACHE_DIR'):
        return Path(os.environ['LUDO_CACHE_DIR'])
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return Path(base) / 'ludo'


def default_index_cache(root: Path) -> Path:
    digest = hashlib.sha1(os.path.abspath(root).encode('utf-8')).hexdigest()[:16]
    return default_cache_dir() / 'index' / f'{Path(root).name or "root"}-{digest}.npz'


def _dir_signature(hdir: Path) -> str:
    """What the index of a height dir depends on: names, sizes and mtimes of the slice
    annotations (any edit, addition or removal changes it) and the names of the panorama
    annotations (the index keeps only their paths, so their content does not matter)."""
    parts = []
    try:
        with os.scandir(hdir / 'cut_datas') as it:
            for e in it:
                if e.name.endswith(('.xml', '.json')):
                    st = e.stat()
                    parts.append(f'{e.name}\0{st.st_size}\0{st.st_mtime_ns}')
    except FileNotFoundError:
        parts.append('-no cut_datas-')
    for sub in ('Annotations', 'temp'):
        try:
            parts.extend(
                f'{sub}/{n}' for n in os.listdir(hdir / sub) if n.endswith(('.xml', '.json'))
            )
        except FileNotFoundError:
            parts.append(f'-no {sub}-')
    parts.sort()
    return hashlib.sha1('\n'.join(parts).encode('utf-8', 'surrogateescape')).hexdigest()


def rel_path(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` as posix text (for problem reports and the index)."""
    p, r = str(path), str(root).rstrip('/')
    if p.startswith(r + '/') and os.sep == '/':
        return p[len(r) + 1 :]
    try:
        return path.relative_to(root).as_posix()
    except ValueError:
        return path.as_posix()


def _subdirs(path: Path) -> list[Path]:
    return sorted(p for p in path.iterdir() if p.is_dir() and not p.name.startswith(('.', '_')))


def _name_problem(path: Path, root: Path, pattern: str, expected: str) -> Problem:
    """A folder whose name has the right shape but wrong ids is inconsistent, else misnamed."""
    kind = INCONSISTENT_ID if re.fullmatch(pattern, path.name) else BAD_NAME
    return Problem(kind, rel_path(path, root), f'folder should be named {expected}')


def iter_height_dirs(root: Path) -> Iterator[tuple[Path, list[Problem]]]:
    """Height directories under root in sorted order; misnamed folders come with their problem."""
    root = Path(root)
    for region in _subdirs(root):
        for sub in _subdirs(region):
            if not re.fullmatch(rf'{re.escape(region.name)}-\d+', sub.name):
                yield sub, [_name_problem(sub, root, r'[A-Za-z0-9]+-\d+', f'{region.name}-<sub>')]
                continue
            for trial in _subdirs(sub):
                if not re.fullmatch(rf'{re.escape(sub.name)}-\d+', trial.name):
                    yield (
                        trial,
                        [
                            _name_problem(
                                trial, root, r'[A-Za-z0-9]+-\d+-\d+', f'{sub.name}-<trial>'
                            )
                        ],
                    )
                    continue
                for hdir in _subdirs(trial):
                    m = _HEIGHT_RE.match(hdir.name)
                    if not m or m['env'] != trial.name:
                        yield (
                            hdir,
                            [
                                _name_problem(
                                    hdir, root, _HEIGHT_RE.pattern[1:-1], f'{trial.name}-<height>'
                                )
                            ],
                        )
                        continue
                    yield hdir, []


def _slice_files(cut_dir: Path) -> list[Path]:
    """Slice annotation files: every .xml, plus .json ones without an .xml of the same stem."""
    try:
        names = sorted(os.listdir(cut_dir))
    except FileNotFoundError:
        return []
    xml_stems = {n[:-4] for n in names if n.endswith('.xml')}
    return [
        cut_dir / n
        for n in names
        if n.endswith('.xml') or (n.endswith('.json') and n[:-5] not in xml_stems)
    ]


def _classify_error(message: str) -> str:
    if 'unknown class' in message:
        return UNKNOWN_CLASS
    if 'outside the valid range' in message or 'not a finite number' in message:
        return OUT_OF_RANGE
    return MALFORMED


def index_height_dir(root: Path, hdir: Path, signature: str) -> _HeightIndex:
    """Parse the slice annotations of one height dir, checking them against the folder names."""
    root = Path(root)
    m = _HEIGHT_RE.match(hdir.name)
    folder_env, folder_h = EnvId.parse(m['env']), float(m['h'])
    views: list[ViewAnnotation] = []
    sources: list[str] = []
    problems: list[Problem] = []
    for path in _slice_files(hdir / 'cut_datas'):
        rel = rel_path(path, root)
        stem = path.name.rsplit('.', 1)[0]
        try:
            parsed = parse_stem(stem)
        except ValueError as exc:
            problems.append(Problem(BAD_NAME, rel, str(exc)))
            continue
        if parsed.is_panorama:
            problems.append(
                Problem(BAD_NAME, rel, 'a panorama name (tag "all") inside cut_datas/')
            )
            continue
        try:
            ann = read_slice_annotation(path, root)
        except ValueError as exc:
            problems.append(
                Problem(_classify_error(str(exc)), rel, str(exc).replace(f'{path}: ', ''))
            )
            continue
        mismatch = _slice_mismatch(parsed, ann, folder_env, folder_h)
        if mismatch:
            problems.append(Problem(INCONSISTENT_ID, rel, '; '.join(mismatch)))
            continue
        x0, y0, x1, y1 = ann.bbox
        if ann.bbox != FULLY_OCCLUDED_BOX and (
            x0 < 0 or y0 < 0 or x1 > ann.image_width or y1 > ann.image_height
        ):
            problems.append(
                Problem(
                    BBOX_OUTSIDE,
                    rel,
                    f'bndbox {ann.bbox} outside the {ann.image_width}x{ann.image_height} slice',
                )
            )
            continue
        views.append(ann)
        sources.append(rel)
    panoramas = _panorama_names(root, hdir, problems)
    return _HeightIndex(rel_path(hdir, root), signature, views, sources, panoramas, problems)


def _slice_mismatch(
    parsed: ParsedStem, ann: ViewAnnotation, folder_env: EnvId, folder_h: float
) -> list[str]:
    """How a slice's file name, annotation and folder disagree (empty: they agree)."""
    mismatch = []
    if parsed.env != folder_env:
        mismatch.append(f'file name says env {parsed.env}, folder says {folder_env}')
    if ann.env != parsed.env:
        mismatch.append(f'annotation field env is {ann.env}, file name says {parsed.env}')
    if (ann.rel_x, ann.rel_y, ann.rel_z) != (parsed.x, parsed.y, parsed.z):
        mismatch.append(
            f'annotation viewpoint ({format_coord(ann.rel_x)}, {format_coord(ann.rel_y)}, '
            f'{format_coord(ann.rel_z)}) differs from the file name '
            f'({format_coord(parsed.x)}, {format_coord(parsed.y)}, {format_coord(parsed.z)})'
        )
    if parsed.z != folder_h:
        mismatch.append(
            f'file name height {format_coord(parsed.z)} differs from the folder height '
            f'{format_coord(folder_h)}'
        )
    return mismatch


def _panorama_names(root: Path, hdir: Path, problems: list[Problem]) -> dict[str, str]:
    """stem -> relative path of each panorama annotation (Annotations/ first, then temp/); a
    misnamed one is a problem."""
    panoramas = {}
    for sub in ('Annotations', 'temp'):
        try:
            names = sorted(os.listdir(hdir / sub))
        except FileNotFoundError:
            continue
        for n in names:
            if not n.endswith(('.xml', '.json')):
                continue
            stem = n.rsplit('.', 1)[0]
            try:
                parsed = parse_stem(stem)
            except ValueError as exc:
                problems.append(Problem(BAD_NAME, rel_path(hdir / sub / n, root), str(exc)))
                continue
            if not parsed.is_panorama:
                problems.append(
                    Problem(
                        BAD_NAME,
                        rel_path(hdir / sub / n, root),
                        f'a slice name (tag {parsed.tag!r}) inside {sub}/, expected tag "all"',
                    )
                )
                continue
            panoramas.setdefault(stem, rel_path(hdir / sub / n, root))
    return panoramas


class LudoDataset:
    """Index of a LUDO tree. Use ``LudoDataset.open(root)``; nothing here decodes an image."""

    def __init__(
        self,
        root: Path,
        heights: list[_HeightIndex],
        folder_problems: list[Problem],
        strict: bool = False,
        cache_hits: int = 0,
    ) -> None:
        self.root = Path(root)
        self.strict = strict
        self.cache_hits = cache_hits  # height dirs taken from the index cache
        self.height_dirs = len(heights)
        self.problems: list[Problem] = list(folder_problems)
        self._panoramas: dict[tuple[EnvId, float, float, float], str] = {}
        self._height_rel: dict[tuple[EnvId, float], str] = {}
        views: list[ViewAnnotation] = []
        sources: list[str] = []
        # Bad files dropped from the index (each problem of a height dir is one skipped file);
        # duplicates found while grouping are added below.
        self.skipped = sum(len(h.problems) for h in heights)
        self.skipped_folders = len(folder_problems)
        for h in heights:
            self.problems.extend(h.problems)
            views.extend(h.views)
            sources.extend(h.sources)
            for stem, rel in h.panoramas.items():
                try:
                    p = parse_stem(stem)
                except ValueError:
                    continue
                if p.is_panorama:
                    self._panoramas.setdefault((p.env, p.x, p.y, p.z), rel)
            m = _HEIGHT_RE.match(Path(h.rel).name)
            self._height_rel[(EnvId.parse(m['env']), float(m['h']))] = h.rel
        if strict and self.problems:
            raise DatasetError(self.problems[0])
        if not views:
            raise ValueError(_nothing_found(self.root, heights, self.problems))
        self.grid = GridSpec.from_values(
            (v.rel_x for v in views), (v.rel_y for v in views), (v.rel_z for v in views)
        )
        for axis, (letter, what) in AXIS_NAMES.items():
            values = getattr(self.grid, axis)
            step, missing = axis_spacing(values)
            shown = ', '.join(format_coord(v) for v in values)
            if missing:
                self._problem(
                    Problem(
                        GRID_GAP,
                        '.',
                        f'{what} {letter}='
                        f'{", ".join(format_coord(v) for v in missing)} missing: the data has '
                        f'{letter} = {shown} (step {format_coord(step)})',
                    )
                )
            elif step is None and len(values) > 2:
                self._problem(
                    Problem(
                        GRID_GAP,
                        '.',
                        f'{letter} values {shown} are not evenly spaced '
                        '(a missing or extra grid plane?)',
                    )
                )
        self._targets: dict[EnvId, list[TargetEnv]] = {}
        self._build_targets(views, sources)

    # ---------------------------------------------------------------------------------------
    @classmethod
    def open(
        cls,
        root: Path | str,
        index_cache: Path | str | None = None,
        *,
        use_cache: bool = True,
        strict: bool = False,
        progress: bool = False,
        envs: Iterable[EnvId | str] | None = None,
    ) -> LudoDataset:
        """Index the tree at ``root``.

        ``index_cache``: index cache file (.npz, never unpickled), or an existing directory to hold
        it (default ``default_index_cache(root)``, under the user's cache dir); ``use_cache=False``
        neither reads nor writes one. ``strict`` raises DatasetError on the first problem instead
        of skipping and recording it. ``envs``: index only these environments
        (``<region>-<sub>-<trial>``): the height directories of the others are neither checked
        nor parsed, and their targets and problems are absent (a replay of one part's
        environments opens 40 % of the mini world); their cached entries are kept.
        """
        root = Path(root)
        wanted = None if envs is None else {str(e) for e in envs}
        if not root.is_dir():
            raise ValueError(f'dataset root {root} is not a directory')
        cache_path = Path(index_cache) if index_cache is not None else default_index_cache(root)
        if cache_path.is_dir():  # a directory given: the default file name inside it
            cache_path = cache_path / default_index_cache(root).name
        cached = _load_cache(cache_path, root, wanted) if use_cache else {}
        heights: list[_HeightIndex] = []
        folder_problems: list[Problem] = []
        hits = 0
        found = [
            (hdir, problems)
            for hdir, problems in iter_height_dirs(root)
            if wanted is None or (not problems and _height_env(hdir.name) in wanted)
        ]
        bar = _progress(found, progress, 'indexing height dirs')
        for hdir, problems in bar:
            if problems:
                if strict:
                    raise DatasetError(problems[0])
                folder_problems.extend(problems)
                continue
            sig = _dir_signature(hdir)
            rel = rel_path(hdir, root)
            entry = cached.get(rel)
            if entry is not None and entry.signature == sig:
                hits += 1
            else:
                entry = index_height_dir(root, hdir, sig)
                if strict and entry.problems:
                    raise DatasetError(entry.problems[0])
            heights.append(entry)
        if use_cache and (hits != len(heights) or len(cached) != len(heights)):
            if wanted is not None:  # keep the other environments' entries
                merged = _load_cache(cache_path, root)
                merged.update({h.rel: h for h in heights})
                _save_cache(cache_path, root, list(merged.values()))
            else:
                _save_cache(cache_path, root, heights)
        return cls(root, heights, folder_problems, strict=strict, cache_hits=hits)

    def _build_targets(self, views: list[ViewAnnotation], sources: list[str]) -> None:
        grid = self.grid
        nx, ny, _ = grid.shape
        index_of = {
            axis: {v: n for n, v in enumerate(vals)}
            for axis, vals in (('x', grid.xs), ('y', grid.ys), ('z', grid.zs))
        }
        slots: dict[tuple[EnvId, str, int], list[ViewAnnotation | None]] = {}
        first_source: dict[tuple[EnvId, str, int, int], str] = {}
        for ann, source in zip(views, sources):
            key = (ann.env, ann.class_key, ann.target_id)
            row = slots.get(key)
            if row is None:
                row = slots[key] = [None] * grid.num_views
            cell = (index_of['x'][ann.rel_x], index_of['y'][ann.rel_y], index_of['z'][ann.rel_z])
            idx = (cell[2] * ny + cell[1]) * nx + cell[0]  # grid.view_index without its checks
            if row[idx] is not None:
                kept = first_source[(*key, idx)]
                if _is_canonical(source, ann) and not _is_canonical(kept, row[idx]):
                    # keep the file named by the layout rule, report the variant spelling
                    row[idx], first_source[(*key, idx)], ann, source = ann, source, row[idx], kept
                self._problem(
                    Problem(
                        DUPLICATE_VIEW,
                        source,
                        f'target {ann.class_key}#{ann.target_id} of {ann.env} at cell {cell} '
                        f'already given by {first_source[(*key, idx)]}; skipped',
                    )
                )
                self.skipped += 1
                continue
            row[idx] = ann
            first_source[(*key, idx)] = source
        by_env: dict[EnvId, list[TargetEnv]] = defaultdict(list)
        for (env, class_key, target_id), row in sorted(
            slots.items(), key=lambda kv: (kv[0][0], kv[0][2], kv[0][1])
        ):
            by_env[env].append(TargetEnv(env, target_id, class_key, tuple(row)))
        ids_seen: dict[tuple[EnvId, int], str] = {}
        for env, targets in by_env.items():
            for t in targets:
                other = ids_seen.setdefault((env, t.target_id), t.class_key)
                if other != t.class_key:
                    self._problem(
                        Problem(
                            INCONSISTENT_ID,
                            str(env),
                            f'target id {t.target_id} is both {other!r} and {t.class_key!r}',
                        )
                    )
                missing = [grid.cell_of_index(i) for i, v in enumerate(t.views) if v is None]
                if missing:
                    shown = ', '.join(map(str, missing[:5])) + (' ...' if len(missing) > 5 else '')
                    self._problem(
                        Problem(
                            MISSING_VIEW,
                            str(env),
                            f'target {t.class_key}#{t.target_id}: {len(missing)} of '
                            f'{grid.num_views} viewpoints missing: {shown}',
                        )
                    )
        self._targets = dict(sorted(by_env.items()))

    def _problem(self, problem: Problem) -> None:
        if self.strict:
            raise DatasetError(problem)
        self.problems.append(problem)

    # ---------------------------------------------------------------------------------------
    @property
    def all_env_ids(self) -> list[EnvId]:
        return list(self._targets)

    @property
    def env_ids(self) -> list[EnvId]:
        """Multi-target AOD environments (one per trial), open-area trials excluded."""
        return [e for e in self._targets if not e.is_open_area]

    @property
    def open_area_envs(self) -> list[EnvId]:
        """Open-area trials (region ``k``): classifier-training data, never AOD train/test."""
        return [e for e in self._targets if e.is_open_area]

    def targets(self, env: EnvId | str) -> list[TargetEnv]:
        env = EnvId.parse(env) if isinstance(env, str) else env
        try:
            return list(self._targets[env])
        except KeyError:
            have = [str(e) for e in self._targets]
            shown = ', '.join(have[:20]) + (f' ... ({len(have)} in all)' if len(have) > 20 else '')
            raise KeyError(
                f'environment {env} not in dataset {self.root}; environments: {shown}'
            ) from None

    def target(self, env: EnvId | str, target_id: int) -> TargetEnv:
        targets = self.targets(env)
        for t in targets:
            if t.target_id == target_id:
                return t
        raise KeyError(
            f'target {target_id} not in environment {env} of {self.root}; targets: '
            f'{", ".join(str(t.target_id) for t in targets)}'
        )

    def single_target_envs(
        self, envs: Iterable[EnvId | str] | None = None, include_open_area: bool = False
    ) -> list[TargetEnv]:
        """Every target of the given multi-target envs (default: all AOD envs)."""
        if envs is None:
            envs = self.all_env_ids if include_open_area else self.env_ids
        return [t for e in envs for t in self.targets(e)]

    def view(self, env: EnvId | str, target_id: int, cell: Cell) -> ViewAnnotation | None:
        return self.target(env, target_id).views[self.grid.view_index(cell)]

    def cell_of(self, ann: ViewAnnotation | PanoramaAnnotation) -> Cell:
        return self.grid.cell_at(ann.rel_x, ann.rel_y, ann.rel_z)

    def iter_views(self, envs: Iterable[EnvId] | None = None) -> Iterator[ViewAnnotation]:
        """Every present view of the given envs (default: the AOD envs, open area excluded)."""
        for t in self.single_target_envs(envs):
            yield from t.present()

    def slice_image_path(self, ann: ViewAnnotation) -> Path:
        return self.root / ann.slice_path

    def mask_path(self, ann: ViewAnnotation) -> Path | None:
        return None if ann.mask_path is None else self.root / ann.mask_path

    # panoramas, fly_datas, origins: parsed on demand --------------------------------------
    def panorama_annotation_path(self, env: EnvId | str, cell: Cell) -> Path | None:
        env = EnvId.parse(env) if isinstance(env, str) else env
        rel = self._panoramas.get((env, *self.grid.position(cell)))
        return None if rel is None else self.root / rel

    def panorama(self, env: EnvId | str, cell: Cell) -> PanoramaAnnotation | None:
        path = self.panorama_annotation_path(env, cell)
        return None if path is None else _read_panorama_cached(str(path))

    def panorama_image_path(self, env: EnvId | str, cell: Cell) -> Path:
        env = EnvId.parse(env) if isinstance(env, str) else env
        x, y, z = self.grid.position(cell)
        rel = self._height_rel.get((env, z))
        base = self.root / rel if rel else self.root
        annotation = self._panoramas.get((env, x, y, z))
        # the image shares its annotation's stem (which may carry a numeric index, 485_x_...)
        stem = (
            annotation.rsplit('/', 1)[-1].rsplit('.', 1)[0]
            if annotation
            else view_stem(x, y, z, PANORAMA_TAG, env)
        )
        return base / 'datas' / (stem + PANORAMA_IMAGE_SUFFIX)

    @property
    def num_panoramas(self) -> int:
        return len(self._panoramas)

    def fly_records(self, env: EnvId | str, height: float) -> list[FlyRecord]:
        env = EnvId.parse(env) if isinstance(env, str) else env
        rel = self._height_rel.get((env, float(height)))
        if rel is None or not (self.root / rel / FLY_DATAS).exists():
            return []
        return read_fly_datas(self.root / rel / FLY_DATAS)

    def origin(self, env: EnvId | str) -> dict[str, float] | None:
        """The subregion's WGS-84 origin from ``<region>/<r>-<s>/origin.json`` if present."""
        env = EnvId.parse(env) if isinstance(env, str) else env
        path = self.root / env.region / f'{env.region}-{env.subregion}' / 'origin.json'
        if not path.exists():
            return None
        try:
            data = json.loads(path.read_text(encoding='utf-8'))
            return {k: float(data[k]) for k in ('lat', 'lon', 'alt')}
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(
                f'{path}: expected {{"lat": .., "lon": .., "alt": ..}} ({exc})'
            ) from None

    def summary(self) -> dict:
        """Counts for ``ludo dataset info``."""
        targets = self.single_target_envs(include_open_area=True)
        classes = sorted({t.class_key for t in targets})
        kinds: dict[str, int] = defaultdict(int)
        for p in self.problems:
            kinds[p.kind] += 1
        regions = sorted({e.region for e in self.env_ids}, key=lambda r: (len(r), r))
        return {
            'root': str(self.root),
            'regions': regions,
            'open_area_regions': sorted({e.region for e in self.open_area_envs}),
            'subregions': len({(e.region, e.subregion) for e in self.env_ids}),
            'multi_target_envs': len(self.env_ids),
            'open_area_envs': len(self.open_area_envs),
            'single_target_envs': sum(len(self.targets(e)) for e in self.env_ids),
            'open_area_single_target_envs': sum(len(self.targets(e)) for e in self.open_area_envs),
            'views': sum(t.num_present for t in targets),
            'panoramas': self.num_panoramas,
            'classes': classes,
            'grid_shape': list(self.grid.shape),
            'grid_xs': list(self.grid.xs),
            'grid_ys': list(self.grid.ys),
            'grid_zs': list(self.grid.zs),
            'height_dirs': self.height_dirs,
            'index_cache_hits': self.cache_hits,
            'problems': dict(sorted(kinds.items())),
        }


def _nothing_found(root: Path, heights: list[_HeightIndex], problems: list[Problem]) -> str:
    """The 'no slice annotations' message: what was seen and why each kind was rejected."""
    files = sum(len(h.sources) + len(h.problems) for h in heights)
    kinds: dict[str, list[Problem]] = defaultdict(list)
    for p in problems:
        kinds[p.kind].append(p)
    why = '; '.join(
        f'{len(ps)} {k} (e.g. {ps[0].path}: {ps[0].message})' for k, ps in sorted(kinds.items())
    )
    return (
        f'{root}: no slice annotations found under '
        f'<region>/<r>-<s>/<r>-<s>-<t>/<r>-<s>-<t>-<h>/cut_datas/: {len(heights)} height '
        f'folder(s) and {files} annotation file(s) seen' + (f'; rejected: {why}' if why else '')
    )


def _is_canonical(source: str, ann: ViewAnnotation) -> bool:
    stem = source.rsplit('/', 1)[-1].rsplit('.', 1)[0]
    return stem == view_stem(ann.rel_x, ann.rel_y, ann.rel_z, ann.class_key, ann.env)


@lru_cache(maxsize=4096)
def _read_panorama_cached(path: str) -> PanoramaAnnotation:
    return read_panorama_annotation(Path(path))


def _progress(items: list, enabled: bool, desc: str):
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit='dir', file=sys.stderr, leave=False)


# ViewAnnotation fields by storage column: numbers go to numpy arrays, text to the JSON header.
_FLOAT_FIELDS = (
    'rel_x',
    'rel_y',
    'rel_z',
    'visible_fraction',
    'uav_lat',
    'uav_lon',
    'uav_alt',
    'camera_azimuth',
    'camera_pitch',
    'target_lat',
    'target_lon',
    'target_orientation',
)
_INT_FIELDS = ('target_id', 'image_width', 'image_height')
_TEXT_FIELDS = ('env', 'class_key', 'occlusion', 'slice_path', 'mask_path')


def _height_env(name: str) -> str | None:
    """The environment id of a height directory's name (None when it is misnamed)."""
    m = _HEIGHT_RE.match(name)
    return m['env'] if m else None


def _load_cache(path: Path, root: Path, wanted: set[str] | None = None) -> dict[str, _HeightIndex]:
    """Read an index cache written by ``_save_cache`` (with ``wanted``: only the height
    directories of those environments; the others' views are not even built).

    The file is an ``.npz`` read with ``allow_pickle=False``: numbers in plain arrays, text in
    one JSON document stored as bytes. Nothing in it can run code; a file that does not parse
    (a pickle from an older version, a truncated write, anything foreign) is a cache miss,
    rebuilt, with one warning.
    """
    if not path.exists():
        return {}
    try:
        header, floats, ints, bboxes = _read_cache_arrays(path)
    except Exception as exc:  # a corrupt or foreign cache is rebuilt, never trusted
        _warn_unreadable(path, exc)
        return {}
    if header.get('version') != CACHE_VERSION or header.get('root') != os.path.abspath(root):
        return {}
    try:
        return _cache_heights(header, floats, ints, bboxes, wanted)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        _warn_unreadable(path, exc)
        return {}


def _warn_unreadable(path: Path, exc: BaseException) -> None:
    """The one warning of a cache that is rebuilt (pointing at ``_load_cache``'s caller's
    caller, as before)."""
    warnings.warn(
        f'ignoring unreadable index cache {path} ({type(exc).__name__}: {exc}); rebuilding it',
        stacklevel=4,
    )


def _read_cache_arrays(path: Path) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """(JSON header, floats, ints, bboxes) of an index cache file; raises on anything else."""
    with np.load(path, allow_pickle=False) as z:
        header = json.loads(bytes(z['header']).decode('utf-8'))
        floats, ints, bboxes = z['floats'], z['ints'], z['bbox']
    if not isinstance(header, dict):
        raise ValueError('header is not a JSON object')
    return header, floats, ints, bboxes


def _cache_heights(
    header: dict,
    floats: np.ndarray,
    ints: np.ndarray,
    bboxes: np.ndarray,
    wanted: set[str] | None,
) -> dict[str, _HeightIndex]:
    """The height indexes of a parsed cache (only ``wanted`` environments' when given);
    KeyError / TypeError / ValueError / IndexError when its columns do not fit together."""
    text = header['text']
    n = len(floats)
    if (
        ints.shape != (n, len(_INT_FIELDS))
        or bboxes.shape != (n, 4)
        or floats.shape != (n, len(_FLOAT_FIELDS))
        or any(len(text[k]) != n for k in _TEXT_FIELDS)
    ):
        raise ValueError(f'column lengths differ ({n} rows)')
    spans, start = [], 0
    for h in header['heights']:
        stop = start + int(h['num_views'])
        if not (0 <= start <= stop <= n) or len(h['sources']) != stop - start:
            raise ValueError(f'height {h.get("rel")!r} points outside the arrays')
        if wanted is None or _height_env(h['rel'].rsplit('/', 1)[-1]) in wanted:
            spans.append((h, start, stop))
        start = stop
    rows = [i for _, a, b in spans for i in range(a, b)]
    views = _cache_views(text, rows, floats, ints, bboxes)
    out, done = {}, 0
    for h, a, b in spans:
        out[h['rel']] = _HeightIndex(
            h['rel'],
            h['signature'],
            views[done : done + b - a],
            list(h['sources']),
            dict(h['panoramas']),
            [Problem(*p) for p in h['problems']],
        )
        done += b - a
    return out


def _cache_views(
    text: dict, rows: list[int], floats: np.ndarray, ints: np.ndarray, bboxes: np.ndarray
) -> list[ViewAnnotation]:
    """The ``ViewAnnotation`` of each cache row in ``rows``."""
    fl, it = floats[rows].tolist(), ints[rows].tolist()
    bb = [tuple(b) for b in bboxes[rows].tolist()]
    env_of: dict[str, EnvId] = {}
    return [
        ViewAnnotation(
            env=env_of.get(text['env'][i])
            or env_of.setdefault(text['env'][i], parse_env(text['env'][i])),
            target_id=it[j][0],
            class_key=sys.intern(text['class_key'][i]),
            rel_x=fl[j][0],
            rel_y=fl[j][1],
            rel_z=fl[j][2],
            image_width=it[j][1],
            image_height=it[j][2],
            bbox=bb[j],
            occlusion=sys.intern(text['occlusion'][i]),
            visible_fraction=fl[j][3],
            uav_lat=fl[j][4],
            uav_lon=fl[j][5],
            uav_alt=fl[j][6],
            camera_azimuth=fl[j][7],
            camera_pitch=fl[j][8],
            target_lat=fl[j][9],
            target_lon=fl[j][10],
            target_orientation=fl[j][11],
            slice_path=text['slice_path'][i],
            mask_path=text['mask_path'][i],
        )
        for j, i in enumerate(rows)
    ]


def _save_cache(path: Path, root: Path, heights: list[_HeightIndex]) -> None:
    views = [v for h in heights for v in h.views]
    header = {
        'version': CACHE_VERSION,
        'root': os.path.abspath(root),
        'heights': [
            {
                'rel': h.rel,
                'signature': h.signature,
                'num_views': len(h.views),
                'sources': h.sources,
                'panoramas': h.panoramas,
                'problems': [(p.kind, p.path, p.message) for p in h.problems],
            }
            for h in heights
        ],
        'text': {
            k: [str(getattr(v, k)) if k == 'env' else getattr(v, k) for v in views]
            for k in _TEXT_FIELDS
        },
    }
    floats = np.array([[getattr(v, f) for f in _FLOAT_FIELDS] for v in views], np.float64)
    ints = np.array([[getattr(v, f) for f in _INT_FIELDS] for v in views], np.int64)
    bbox = np.array([v.bbox for v in views], np.int64)
    try:
        atomic_write(
            path,
            lambda fh: np.savez(
                fh,
                header=np.frombuffer(json.dumps(header).encode('utf-8'), np.uint8),
                floats=floats.reshape(-1, len(_FLOAT_FIELDS)),
                ints=ints.reshape(-1, len(_INT_FIELDS)),
                bbox=bbox.reshape(-1, 4),
            ),
        )
    except OSError as exc:
        warnings.warn(f'could not write index cache {path}: {exc}', stacklevel=3)
