"""Full validation of a LUDO tree: everything the reader checks, plus the files it never opens.

The reader (``LudoDataset.open``) already reports malformed/unknown-class/inconsistent/duplicated
slice annotations and missing viewpoints. ``check_dataset`` adds: slice and mask images exist and
have the annotated size (image *headers* only, via PIL, no decoding), panorama annotations
(Annotations/*.xml and temp/*.json) parse, agree with each other and fit their image, panorama
and infrared images exist, fly_datas parses and lists the panoramas, origin.json parses,
``world.json`` parses (and a generated world says it is complete), every file in the data folders
follows a naming rule (else ``bad_name``).

Optional parts (infrared ``hw_datas/``, the ``temp/`` JSON copies, ``fly_datas``) absent from
the whole tree are said once as a note, not as one problem per view; a part present for some
views and missing for others stays a problem.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ludo_sim.annotations import (
    MASK_IMAGE_SUFFIX,
    PANORAMA_IMAGE_SUFFIX,
    PanoramaAnnotation,
    read_fly_datas,
    read_panorama_annotation,
)
from ludo_sim.dataset import (
    BAD_NAME,
    BBOX_OUTSIDE,
    GRID_GAP,
    INCOMPLETE,
    INCONSISTENT_ID,
    MALFORMED,
    MISSING_FILE,
    MISSING_VIEW,
    UNKNOWN_CLASS,
    WRONG_SIZE,
    DatasetError,
    LudoDataset,
    Problem,
    iter_height_dirs,
    rel_path,
)
from ludo_sim.layout import (
    FLY_DATAS,
    LEGACY_MASK_SUFFIX,
    MASK_DIR,
    EnvId,
    format_coord,
    parse_stem,
)

MANIFEST_NAMES = ('world.json', 'manifest.json', 'world_manifest.json')
# Optional parts: absent everywhere -> one note; absent in some height folders -> problems.
OPTIONAL_PARTS = {
    'hw_datas': 'infrared panoramas (hw_datas/)',
    'temp': 'JSON panorama annotations (temp/)',
    FLY_DATAS: 'flight records (fly_datas)',
}
IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg')


class _StopCheck(Exception):
    pass


@dataclass
class CheckReport:
    """Outcome of a check: every problem found, and how much was looked at."""

    root: str
    strict: bool
    problems: list[Problem] = field(default_factory=list)
    views: int = 0  # slice views indexed without a problem
    images_checked: int = 0
    panoramas_checked: int = 0
    skipped_views: int = 0  # views the reader dropped because they are bad
    summary: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)  # said once; do not make the check fail

    @property
    def ok(self) -> bool:
        return not self.problems

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for p in self.problems:
            out[p.kind] = out.get(p.kind, 0) + 1
        return dict(sorted(out.items()))

    def to_dict(self) -> dict:
        return {
            'root': self.root,
            'ok': self.ok,
            'strict': self.strict,
            'views': self.views,
            'images_checked': self.images_checked,
            'panoramas_checked': self.panoramas_checked,
            'skipped_views': self.skipped_views,
            'problem_counts': self.counts(),
            'notes': self.notes,
            'problems': [p.to_dict() for p in self.problems],
            'summary': self.summary,
        }


class _Collector:
    def __init__(self, report: CheckReport) -> None:
        self.report = report

    def add(self, kind: str, path: str, message: str) -> None:
        self.report.problems.append(Problem(kind, path, message))
        if self.report.strict:
            raise _StopCheck


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the image header; ValueError if it is not a readable image."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return im.size
    except (UnidentifiedImageError, OSError) as exc:
        raise ValueError(f'not a readable image ({exc})') from None


def check_dataset(
    root: Path | str,
    strict: bool = False,
    progress: bool = False,
    index_cache: Path | None = None,
    use_cache: bool = True,
    check_images: bool = True,
) -> CheckReport:
    """Walk the whole tree and report every problem (``strict``: stop at the first one)."""
    root = Path(root)
    report = CheckReport(str(root), strict)
    out = _Collector(report)
    try:
        manifest = _check_manifest(root, out)
        try:
            ds = LudoDataset.open(
                root, index_cache, use_cache=use_cache, strict=strict, progress=progress
            )
        except DatasetError as exc:
            report.problems.append(exc.problem)
            return report
        except ValueError as exc:
            # nothing usable: still say which folders are misnamed, they are the likely cause
            for _, problems in iter_height_dirs(root):
                for p in problems:
                    out.add(p.kind, p.path, p.message)
            out.add(MALFORMED, '.', str(exc).replace(f'{root}: ', ''))
            return report
        report.problems.extend(ds.problems)
        report.skipped_views = ds.skipped
        report.summary = ds.summary()
        views = [v for t in ds.single_target_envs(include_open_area=True) for v in t.present()]
        report.views = len(views)
        _check_manifest_grid(ds, manifest, out)
        if check_images:
            with _bar(views, progress, 'checking slice images', 'img') as bar:
                for ann in bar:
                    _check_slice_images(ds, ann, out)
                    report.images_checked += 1
        hdirs = [hdir for hdir, problems in iter_height_dirs(root) if not problems]
        absent = _absent_parts(hdirs)
        for part in sorted(absent):
            report.notes.append(
                f'no {OPTIONAL_PARTS[part]} anywhere in the tree: not checked '
                '(optional; present for some views only would be a problem)'
            )
        # in `with`: a bar is closed when --strict stops the check mid-loop
        with _bar(hdirs, progress, 'checking panoramas', 'dir') as bar:
            for hdir in bar:
                _check_names(ds, hdir, out)
                _check_height_dir(ds, hdir, out, report, check_images, absent)
        _check_origins(ds, out)
    except _StopCheck:
        pass
    return report


def _check_manifest(root: Path, out: _Collector) -> dict | None:
    """world.json (or another manifest name): must parse; a generated world must be complete."""
    import json

    for name in MANIFEST_NAMES:
        path = root / name
        if not path.exists():
            continue
        try:
            doc = json.loads(path.read_text(encoding='utf-8'))
            if not isinstance(doc, dict):
                raise ValueError(f'top level is {type(doc).__name__}, expected an object')
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            out.add(
                MALFORMED,
                name,
                f'world manifest cannot be read ({exc}); `ludo dataset stats` needs it',
            )
            return None
        if doc.get('complete') is False:
            out.add(
                INCOMPLETE,
                name,
                'incomplete world (interrupted?): re-run `ludo dataset synth --out '
                f'{root} --resume` with the same options, or --force to start again',
            )
        return doc
    return None


def _check_manifest_grid(ds: LudoDataset, manifest: dict | None, out: _Collector) -> None:
    """A generated world names its grid: planes the data lacks are grid gaps (the reader sees
    only evenly spaced gaps; with the manifest, a lost end layer or a 2-value axis shows too)."""
    grid = (manifest or {}).get('grid')
    if not isinstance(grid, dict) or any(p.kind == GRID_GAP for p in ds.problems):
        return
    for axis, letter in (('xs', 'x'), ('ys', 'y'), ('zs', 'z')):
        try:
            want = {float(v) for v in grid.get(axis, [])}
        except (TypeError, ValueError):
            continue
        lacking = sorted(want - set(getattr(ds.grid, axis)))
        if lacking:
            out.add(
                GRID_GAP,
                '.',
                f'world.json lists {letter}={", ".join(format_coord(v) for v in lacking)}, '
                'which the data lacks (data: '
                f'{", ".join(format_coord(v) for v in getattr(ds.grid, axis))})',
            )


def _absent_parts(hdirs: list[Path]) -> set[str]:
    """Optional parts missing from every height folder."""
    absent = set()
    for part in OPTIONAL_PARTS:
        if part == FLY_DATAS:
            present = any((h / FLY_DATAS).exists() for h in hdirs)
        else:
            suffix = '.json' if part == 'temp' else PANORAMA_IMAGE_SUFFIX
            present = any(next(_files(h / part, suffix), None) is not None for h in hdirs)
        if not present:
            absent.add(part)
    return absent


def _name_ok(name: str, folder: str) -> bool:
    """Does a file name follow a rule of its folder (annotations are the reader's business)?"""
    if folder == 'cut_datas':
        if name.endswith(LEGACY_MASK_SUFFIX):
            stem = name[: -len(LEGACY_MASK_SUFFIX)]
        elif name.lower().endswith(IMAGE_SUFFIXES + ('.xml', '.json')):
            stem = name.rsplit('.', 1)[0]
        else:
            return False
        want_panorama = False
    elif folder == MASK_DIR:
        if not name.endswith(MASK_IMAGE_SUFFIX):
            return False
        stem, want_panorama = name[: -len(MASK_IMAGE_SUFFIX)], False
    else:  # datas, hw_datas: panorama images; Annotations, temp: panorama annotations
        if not name.lower().endswith(
            {'Annotations': ('.xml',), 'temp': ('.json',)}.get(folder, IMAGE_SUFFIXES)
        ):
            return False
        stem, want_panorama = name.rsplit('.', 1)[0], True
    try:
        return parse_stem(stem).is_panorama == want_panorama
    except ValueError:
        return False


def _check_names(ds: LudoDataset, hdir: Path, out: _Collector) -> None:
    """bad_name for every file of the data folders that matches no rule (annotation files the
    reader already rejected are not reported twice)."""
    expected = {
        'cut_datas': '<index>_x_<X>_y_<Y>_z_<Z>_<class>_scene_<r>-<s>-<t>.{xml,json,png,jpg}',
        MASK_DIR: '<slice stem>.png',
        'datas': '<panorama stem>.jpg',
        'hw_datas': '<panorama stem>.jpg',
        'Annotations': '<index>_x_<X>_y_<Y>_z_<Z>_all_scene_<r>-<s>-<t>.xml',
        'temp': '<panorama stem>.json',
    }
    for folder, rule in expected.items():
        try:
            names = sorted(os.listdir(hdir / folder))
        except (FileNotFoundError, NotADirectoryError):
            continue
        for name in names:
            if folder in ('cut_datas', 'Annotations', 'temp') and name.endswith(('.xml', '.json')):
                continue  # reported by the reader
            if not _name_ok(name, folder):
                out.add(
                    BAD_NAME,
                    rel_path(hdir / folder / name, ds.root),
                    f'matches no naming rule of {folder}/ (expected {rule})',
                )


def _check_slice_images(ds: LudoDataset, ann, out: _Collector) -> None:
    for kind, rel in (('slice', ann.slice_path), ('mask', ann.mask_path)):
        if rel is None:
            continue
        path = ds.root / rel
        if not path.exists():
            out.add(
                MISSING_FILE,
                rel,
                f'{kind} image is missing (annotated for {ann.class_key}#{ann.target_id})',
            )
            continue
        try:
            size = image_size(path)
        except ValueError as exc:
            out.add(MALFORMED, rel, f'{kind} image: {exc}')
            continue
        if size != (ann.image_width, ann.image_height):
            out.add(
                WRONG_SIZE,
                rel,
                f'{kind} image is {size[0]}x{size[1]}, the annotation says '
                f'{ann.image_width}x{ann.image_height}',
            )


def _check_height_dir(
    ds: LudoDataset,
    hdir: Path,
    out: _Collector,
    report: CheckReport,
    check_images: bool,
    absent: set[str] = frozenset(),
) -> None:
    root = ds.root
    env = EnvId.parse(hdir.name.rsplit('-', 1)[0])
    height = float(hdir.name.rsplit('-', 1)[1])
    xml = {p.stem: p for p in _files(hdir / 'Annotations', '.xml')}
    js = {p.stem: p for p in _files(hdir / 'temp', '.json')}
    parsed: dict[str, PanoramaAnnotation] = {}
    for stem in sorted(set(xml) | set(js)):
        paths = (xml.get(stem), js.get(stem))
        anns = _read_annotations(paths, env, height, root, out)
        if 'temp' not in absent and stem in xml and stem not in js:
            out.add(
                MISSING_FILE,
                rel_path(hdir / 'temp' / f'{stem}.json', root),
                'JSON panorama annotation missing (other views have one)',
            )
        if len(anns) == 2 and anns[0][1] != anns[1][1]:
            out.add(
                INCONSISTENT_ID,
                rel_path(anns[1][0], root),
                f'JSON panorama annotation differs from {rel_path(anns[0][0], root)}',
            )
        if not anns:
            continue
        path, ann = anns[0]
        parsed[stem] = ann
        report.panoramas_checked += 1
        _check_panorama(hdir, stem, path, ann, root, out, check_images, absent)
    _check_layer_views(ds, hdir, parsed, height, out)
    if FLY_DATAS not in absent:
        _check_fly_datas(hdir / FLY_DATAS, parsed, root, out)


def _read_annotations(
    paths: tuple[Path | None, ...], env: EnvId, height: float, root: Path, out: _Collector
) -> list[tuple[Path, PanoramaAnnotation]]:
    """The readable annotations (XML, JSON) of one panorama that belong to this folder."""
    anns = []
    for path in paths:
        if path is None:
            continue
        try:
            ann = read_panorama_annotation(path)
        except ValueError as exc:
            kind = UNKNOWN_CLASS if 'unknown class' in str(exc) else MALFORMED
            out.add(kind, rel_path(path, root), str(exc).replace(f'{path}: ', ''))
            continue
        if ann.env != env or ann.rel_z != height:
            out.add(
                INCONSISTENT_ID,
                rel_path(path, root),
                f'annotation says env {ann.env} height '
                f'{ann.rel_z:g}, folder is {env} height {height:g}',
            )
            continue
        anns.append((path, ann))
    return anns


def _check_panorama(
    hdir: Path,
    stem: str,
    path: Path,
    ann: PanoramaAnnotation,
    root: Path,
    out: _Collector,
    check_images: bool,
    absent: set[str],
) -> None:
    """One panorama: its boxes inside the image, its optical / infrared images and size."""
    for o in ann.objects:
        x0, y0, x1, y1 = o.bbox
        if x0 < 0 or y0 < 0 or x1 > ann.image_width or y1 > ann.image_height:
            out.add(
                BBOX_OUTSIDE,
                rel_path(path, root),
                f'object {o.class_key}#{o.target_id} bndbox {o.bbox} '
                f'outside the {ann.image_width}x{ann.image_height} panorama',
            )
    if not check_images:
        return
    for folder in ('datas', 'hw_datas'):
        if folder in absent:
            continue
        img = hdir / folder / f'{stem}{PANORAMA_IMAGE_SUFFIX}'
        if not img.exists():
            out.add(MISSING_FILE, rel_path(img, root), f'{folder} panorama image is missing')
            continue
        try:
            size = image_size(img)
        except ValueError as exc:
            out.add(MALFORMED, rel_path(img, root), str(exc))
            continue
        if folder == 'datas' and size != (ann.image_width, ann.image_height):
            out.add(
                WRONG_SIZE,
                rel_path(img, root),
                f'panorama is {size[0]}x{size[1]}, the annotation '
                f'says {ann.image_width}x{ann.image_height}',
            )


def _check_layer_views(
    ds: LudoDataset,
    hdir: Path,
    parsed: dict[str, PanoramaAnnotation],
    height: float,
    out: _Collector,
) -> None:
    """Every grid viewpoint of this layer should have a panorama."""
    expected = {(x, y) for x in ds.grid.xs for y in ds.grid.ys} if height in ds.grid.zs else set()
    have = set()
    for stem in parsed:
        try:
            p = parse_stem(stem)
            have.add((p.x, p.y))
        except ValueError:
            pass
    missing = sorted(expected - have)
    if missing:
        out.add(
            MISSING_VIEW,
            rel_path(hdir, ds.root),
            f'{len(missing)} of {len(expected)} panoramas of this '
            f'layer missing, e.g. x={missing[0][0]:g} y={missing[0][1]:g}',
        )


def _check_fly_datas(
    fly: Path, parsed: dict[str, PanoramaAnnotation], root: Path, out: _Collector
) -> None:
    """The layer's fly_datas: present, readable, a line per panorama, the annotations' pose."""
    if not fly.exists():
        out.add(
            MISSING_FILE,
            rel_path(fly, root),
            'fly_datas is missing (other height folders have one)',
        )
        return
    try:
        records = read_fly_datas(fly)
    except ValueError as exc:
        out.add(MALFORMED, rel_path(fly, root), str(exc).replace(f'{fly}: ', ''))
        return
    listed = {r.stem for r in records}
    unlisted = sorted(set(parsed) - listed)
    if unlisted:
        out.add(
            MISSING_VIEW,
            rel_path(fly, root),
            f'{len(unlisted)} panoramas have no fly_datas line, e.g. {unlisted[0]}',
        )
    for r in records:
        ann = parsed.get(r.stem)
        if ann is not None and (r.lat, r.lon, r.alt) != (ann.uav_lat, ann.uav_lon, ann.uav_alt):
            out.add(
                INCONSISTENT_ID,
                rel_path(fly, root),
                f'line for {r.stem}: lat/lon/alt ({r.lat}, {r.lon}, {r.alt}) '
                f'differ from the panorama annotation ({ann.uav_lat}, {ann.uav_lon}, '
                f'{ann.uav_alt})',
            )


def _check_origins(ds: LudoDataset, out: _Collector) -> None:
    for sub in sorted({(e.region, e.subregion) for e in ds.all_env_ids}):
        env = EnvId(sub[0], sub[1], 1)
        try:
            ds.origin(env)
        except ValueError as exc:
            out.add(
                MALFORMED, f'{sub[0]}/{sub[0]}-{sub[1]}/origin.json', str(exc).split(': ', 1)[-1]
            )


def _files(folder: Path, suffix: str) -> Iterator[Path]:
    try:
        names = sorted(os.listdir(folder))
    except FileNotFoundError:
        return iter(())
    return (folder / n for n in names if n.endswith(suffix))


def _bar(items: list, enabled: bool, desc: str, unit: str):
    """A tqdm bar over ``items`` (a silent one unless ``enabled``): use it in ``with``, so an
    early stop closes it."""
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit=unit, file=sys.stderr, leave=False, disable=not enabled)


def format_report(report: CheckReport, limit: int = 50) -> str:
    """Human-readable report: one line per problem (first ``limit``), then the counts."""
    lines = [str(p) for p in report.problems[:limit]]
    if len(report.problems) > limit:
        lines.append(f'... and {len(report.problems) - limit} more (use --json FILE for all)')
    verdict = 'OK' if report.ok else f'{len(report.problems)} problem(s)'
    lines += [f'note: {n}' for n in report.notes]
    counts = ', '.join(f'{k}: {v}' for k, v in report.counts().items())
    lines.append(
        f'{report.root}: {verdict}'
        + (f' ({counts})' if counts else '')
        + f'; {report.views} views indexed, {report.skipped_views} bad views skipped, '
        f'{report.images_checked} slice images and {report.panoramas_checked} panoramas checked'
        + ('; stopped at the first problem (--strict)' if report.strict and not report.ok else '')
    )
    return '\n'.join(lines)
