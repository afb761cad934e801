"""Full validation of a LUDO tree: everything the reader checks, plus the files it never opens.

The reader (``LudoDataset.open``) already reports malformed/unknown-class/inconsistent/duplicated
slice annotations and missing viewpoints. ``check_dataset`` adds: slice and mask images exist and
have the annotated size (image *headers* only, via PIL, no decoding), panorama annotations
(Annotations/*.xml and temp/*.json) parse, agree with each other and fit their image, panorama
and infrared images exist, fly_datas parses and lists the panoramas, origin.json parses.
"""
from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ludo_sim.annotations import (
    PANORAMA_IMAGE_SUFFIX, PanoramaAnnotation, read_fly_datas, read_panorama_annotation)
from ludo_sim.dataset import (
    BBOX_OUTSIDE, INCONSISTENT_ID, MALFORMED, MISSING_FILE, MISSING_VIEW, UNKNOWN_CLASS, WRONG_SIZE,
    DatasetError, LudoDataset, Problem, rel_path, iter_height_dirs)
from ludo_sim.layout import FLY_DATAS, EnvId, parse_stem


class _StopCheck(Exception):
    pass


@dataclass
class CheckReport:
    """Outcome of a check: every problem found, and how much was looked at."""
    root: str
    strict: bool
    problems: list[Problem] = field(default_factory=list)
    views: int = 0                  # slice views indexed without a problem
    images_checked: int = 0
    panoramas_checked: int = 0
    skipped_views: int = 0          # views the reader dropped because they are bad
    summary: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for p in self.problems:
            out[p.kind] = out.get(p.kind, 0) + 1
        return dict(sorted(out.items()))

    def to_dict(self) -> dict:
        return {'root': self.root, 'ok': self.ok, 'strict': self.strict, 'views': self.views,
                'images_checked': self.images_checked, 'panoramas_checked': self.panoramas_checked,
                'skipped_views': self.skipped_views, 'problem_counts': self.counts(),
                'problems': [p.to_dict() for p in self.problems], 'summary': self.summary}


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


def check_dataset(root: Path | str, strict: bool = False, progress: bool = False,
                  index_cache: Path | None = None, use_cache: bool = True,
                  check_images: bool = True) -> CheckReport:
    """Walk the whole tree and report every problem (``strict``: stop at the first one)."""
    root = Path(root)
    report = CheckReport(str(root), strict)
    out = _Collector(report)
    try:
        try:
            ds = LudoDataset.open(root, index_cache, use_cache=use_cache, strict=strict, progress=progress)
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
        if check_images:
            for ann in _bar(views, progress, 'checking slice images', 'img'):
                _check_slice_images(ds, ann, out)
                report.images_checked += 1
        for hdir, problems in _bar(list(iter_height_dirs(root)), progress, 'checking panoramas', 'dir'):
            if not problems:
                _check_height_dir(ds, hdir, out, report, check_images)
        _check_origins(ds, out)
    except _StopCheck:
        pass
    return report


def _check_slice_images(ds: LudoDataset, ann, out: _Collector) -> None:
    for kind, rel in (('slice', ann.slice_path), ('mask', ann.mask_path)):
        if rel is None:
            continue
        path = ds.root / rel
        if not path.exists():
            out.add(MISSING_FILE, rel, f'{kind} image is missing (annotated for {ann.class_key}#{ann.target_id})')
            continue
        try:
            size = image_size(path)
        except ValueError as exc:
            out.add(MALFORMED, rel, f'{kind} image: {exc}')
            continue
        if size != (ann.image_width, ann.image_height):
            out.add(WRONG_SIZE, rel, f'{kind} image is {size[0]}x{size[1]}, the annotation says '
                    f'{ann.image_width}x{ann.image_height}')


def _check_height_dir(ds: LudoDataset, hdir: Path, out: _Collector, report: CheckReport,
                      check_images: bool) -> None:
    root = ds.root
    env = EnvId.parse(hdir.name.rsplit('-', 1)[0])
    height = float(hdir.name.rsplit('-', 1)[1])
    xml = {p.stem: p for p in _files(hdir / 'Annotations', '.xml')}
    js = {p.stem: p for p in _files(hdir / 'temp', '.json')}
    parsed: dict[str, PanoramaAnnotation] = {}
    for stem in sorted(set(xml) | set(js)):
        anns = []
        for path in (xml.get(stem), js.get(stem)):
            if path is None:
                continue
            try:
                ann = read_panorama_annotation(path)
            except ValueError as exc:
                kind = UNKNOWN_CLASS if 'unknown class' in str(exc) else MALFORMED
                out.add(kind, rel_path(path, root), str(exc).replace(f'{path}: ', ''))
                continue
            if ann.env != env or ann.rel_z != height:
                out.add(INCONSISTENT_ID, rel_path(path, root), f'annotation says env {ann.env} height '
                        f'{ann.rel_z:g}, folder is {env} height {height:g}')
                continue
            anns.append((path, ann))
        if len(anns) == 2 and anns[0][1] != anns[1][1]:
            out.add(INCONSISTENT_ID, rel_path(anns[1][0], root),
                    f'JSON panorama annotation differs from {rel_path(anns[0][0], root)}')
        if not anns:
            continue
        path, ann = anns[0]
        parsed[stem] = ann
        report.panoramas_checked += 1
        for o in ann.objects:
            x0, y0, x1, y1 = o.bbox
            if x0 < 0 or y0 < 0 or x1 > ann.image_width or y1 > ann.image_height:
                out.add(BBOX_OUTSIDE, rel_path(path, root), f'object {o.class_key}#{o.target_id} bndbox {o.bbox} '
                        f'outside the {ann.image_width}x{ann.image_height} panorama')
        if check_images:
            for folder in ('datas', 'hw_datas'):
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
                    out.add(WRONG_SIZE, rel_path(img, root), f'panorama is {size[0]}x{size[1]}, the annotation '
                            f'says {ann.image_width}x{ann.image_height}')
    # every grid viewpoint of this layer should have a panorama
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
        out.add(MISSING_VIEW, rel_path(hdir, root), f'{len(missing)} of {len(expected)} panoramas of this '
                f'layer missing, e.g. x={missing[0][0]:g} y={missing[0][1]:g}')
    fly = hdir / FLY_DATAS
    if not fly.exists():
        out.add(MISSING_FILE, rel_path(fly, root), 'fly_datas is missing')
        return
    try:
        records = read_fly_datas(fly)
    except ValueError as exc:
        out.add(MALFORMED, rel_path(fly, root), str(exc).replace(f'{fly}: ', ''))
        return
    listed = {r.stem for r in records}
    unlisted = sorted(set(parsed) - listed)
    if unlisted:
        out.add(MISSING_VIEW, rel_path(fly, root), f'{len(unlisted)} panoramas have no fly_datas line, e.g. {unlisted[0]}')
    for r in records:
        ann = parsed.get(r.stem)
        if ann is not None and (r.lat, r.lon, r.alt) != (ann.uav_lat, ann.uav_lon, ann.uav_alt):
            out.add(INCONSISTENT_ID, rel_path(fly, root), f'line for {r.stem}: lat/lon/alt ({r.lat}, {r.lon}, {r.alt}) '
                    f'differ from the panorama annotation ({ann.uav_lat}, {ann.uav_lon}, {ann.uav_alt})')


def _check_origins(ds: LudoDataset, out: _Collector) -> None:
    for sub in sorted({(e.region, e.subregion) for e in ds.all_env_ids}):
        env = EnvId(sub[0], sub[1], 1)
        try:
            ds.origin(env)
        except ValueError as exc:
            out.add(MALFORMED, f'{sub[0]}/{sub[0]}-{sub[1]}/origin.json', str(exc).split(': ', 1)[-1])


def _files(folder: Path, suffix: str) -> Iterator[Path]:
    try:
        names = sorted(os.listdir(folder))
    except FileNotFoundError:
        return iter(())
    return (folder / n for n in names if n.endswith(suffix))


def _bar(items: list, enabled: bool, desc: str, unit: str):
    if not enabled:
        return items
    from tqdm import tqdm
    return tqdm(items, desc=desc, unit=unit, file=sys.stderr, leave=False)


def format_report(report: CheckReport, limit: int = 50) -> str:
    """Human-readable report: one line per problem (first ``limit``), then the counts."""
    lines = [str(p) for p in report.problems[:limit]]
    if len(report.problems) > limit:
        lines.append(f'... and {len(report.problems) - limit} more (use --json FILE for all)')
    verdict = 'OK' if report.ok else f'{len(report.problems)} problem(s)'
    counts = ', '.join(f'{k}: {v}' for k, v in report.counts().items())
    lines.append(f'{report.root}: {verdict}' + (f' ({counts})' if counts else '') +
                 f'; {report.views} views indexed, {report.skipped_views} bad views skipped, '
                 f'{report.images_checked} slice images and {report.panoramas_checked} panoramas checked'
                 + ('; stopped at the first problem (--strict)' if report.strict and not report.ok else ''))
    return '\n'.join(lines)
