"""Per-viewpoint annotation records of a LUDO dataset and their on-disk formats.

``ViewAnnotation`` is what the synthetic generator knows as ground truth and what the reader
returns for one target seen from one viewpoint; the round trip generator -> files -> reader must
preserve every field. The writers here are the only code that spells the formats; the parsers
accept the writers' output and the field-name variants real annotation tools produce, through
the one alias table ``FIELD_ALIASES``. The formats are documented in the package README.

Files (per height directory, see ``ludo_sim.layout``):
    cut_datas/<slice stem>.xml   ViewAnnotation      one target in one slice (VOC + <ludo> block)
    Annotations/<pano stem>.xml  PanoramaAnnotation  all targets of one panorama (VOC + <ludo>)
    temp/<pano stem>.json        PanoramaAnnotation  that panorama as X-AnyLabeling/LabelMe shapes
    fly_datas                    FlyRecord           CSV, per panorama: stem,lon,lat,alt,yaw,pitch
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from ludo_msgs_py.classes import CLASS_KEYS, class_index
from ludo_sim.files import atomic_write
from ludo_sim.layout import (
    FLY_DATAS,
    LEGACY_MASK_SUFFIX,
    MASK_DIR,
    PANORAMA_TAG,
    EnvId,
    height_dir,
    parse_stem,
    view_stem,
)

# Bounding box the dataset uses for a fully occluded target: "target not localisable".
FULLY_OCCLUDED_BOX: tuple[int, int, int, int] = (99, 99, 201, 201)
OCCLUSION_LEVELS: tuple[str, ...] = ('none', 'partial', 'full')

# Semantic mask ids (uint8) of ``cut_masks/<stem>.png`` (older worlds:
# ``cut_datas/<stem>.mask.png``); 'vehicle' is any vehicle other than the slice's own target.
MASK_CLASSES: dict[str, int] = {'ground': 0, 'target': 1, 'vehicle': 2, 'tree': 3, 'building': 4}
MASK_GROUND, MASK_TARGET, MASK_VEHICLE, MASK_TREE, MASK_BUILDING = (
    MASK_CLASSES[k] for k in ('ground', 'target', 'vehicle', 'tree', 'building')
)
MASK_SUFFIX = LEGACY_MASK_SUFFIX  # masks inside cut_datas/ (worlds written before cut_masks/)
MASK_IMAGE_SUFFIX = '.png'  # cut_masks/<slice stem>.png
SLICE_IMAGE_SUFFIX = '.png'
PANORAMA_IMAGE_SUFFIX = '.jpg'
FORMAT_VERSION = '1'


@dataclass(frozen=True, slots=True)  # slots: a paper-size index holds ~1.2 M of these
class ViewAnnotation:
    env: EnvId  # multi-target environment (trial)
    target_id: int  # index of the target within its trial, 0-based
    class_key: str  # ludo_msgs_py.classes key
    rel_x: float  # viewpoint coordinates as written in the file name
    rel_y: float
    rel_z: float
    image_width: int  # slice size in pixels
    image_height: int
    # xmin, ymin, xmax, ymax in slice pixels (FULLY_OCCLUDED_BOX if full)
    bbox: tuple[int, int, int, int]
    occlusion: str  # one of OCCLUSION_LEVELS
    visible_fraction: float  # share of the target's silhouette that is visible, 0..1
    uav_lat: float  # WGS-84 degrees
    uav_lon: float
    uav_alt: float  # metres above take-off (ground)
    camera_azimuth: float  # degrees clockwise from north, [0, 360)
    camera_pitch: float  # degrees, -90 = straight down
    target_lat: float
    target_lon: float
    target_orientation: float  # vehicle heading, degrees clockwise from north
    slice_path: str  # relative to the dataset root
    mask_path: str | None = None  # semantic mask beside the slice, relative to the root

    @property
    def localisable(self) -> bool:
        return self.occlusion != 'full'


@dataclass(frozen=True)
class PanoramaObject:
    """One target as seen in a panorama (bbox in panorama pixels)."""

    target_id: int
    class_key: str
    bbox: tuple[int, int, int, int]
    occlusion: str
    visible_fraction: float


@dataclass(frozen=True)
class PanoramaAnnotation:
    """One viewpoint's panorama with all targets of the trial."""

    env: EnvId
    rel_x: float
    rel_y: float
    rel_z: float
    image_width: int
    image_height: int
    uav_lat: float
    uav_lon: float
    uav_alt: float
    camera_azimuth: float
    camera_pitch: float
    objects: tuple[PanoramaObject, ...]
    image_path: str  # relative to the dataset root

    @property
    def stem(self) -> str:
        return view_stem(self.rel_x, self.rel_y, self.rel_z, PANORAMA_TAG, self.env)


@dataclass(frozen=True)
class FlyRecord:
    """One line of ``fly_datas``: where the UAV was and where the camera looked for a panorama."""

    stem: str
    lon: float
    lat: float
    alt: float
    yaw: float
    pitch: float


# --------------------------------------------------------------------------------------------
# The one field-name table. Keys are canonical names; values are accepted spellings, compared
# after lower-casing and dropping every non-alphanumeric character ('Camera_Yaw' == 'camerayaw').
# Document-scope names are looked up outside <object>/shapes, object-scope names inside, so
# 'lat' means the UAV at document level and the target inside an object.
FIELD_ALIASES: dict[str, dict[str, tuple[str, ...]]] = {
    'document': {
        'env': ('env', 'envid', 'environment', 'environmentid', 'scene', 'sceneid'),
        'rel_x': ('relx', 'x', 'viewx', 'indexx'),
        'rel_y': ('rely', 'y', 'viewy', 'indexy'),
        'rel_z': ('relz', 'z', 'viewz', 'indexz'),
        'image_width': ('width', 'imagewidth', 'imgwidth'),
        'image_height': ('height', 'imageheight', 'imgheight'),
        'uav_lat': ('uavlat', 'uavlatitude', 'lat', 'latitude', 'dronelat', 'dronelatitude'),
        'uav_lon': (
            'uavlon',
            'uavlongitude',
            'lon',
            'lng',
            'longitude',
            'dronelon',
            'dronelongitude',
        ),
        'uav_alt': ('uavalt', 'uavaltitude', 'alt', 'altitude', 'relativealtitude', 'dronealt'),
        'camera_azimuth': ('cameraazimuth', 'azimuth', 'yaw', 'camerayaw', 'gimbalyaw', 'heading'),
        'camera_pitch': ('camerapitch', 'pitch', 'gimbalpitch'),
        'path': ('path', 'imagepath', 'slicepath'),
        'filename': ('filename', 'file', 'imagename'),
        'mask_path': ('maskpath', 'mask', 'semanticmask'),
    },
    'object': {
        'class_key': ('name', 'label', 'class', 'classkey', 'category', 'classname'),
        'target_id': ('targetid', 'target', 'groupid', 'objectid', 'trackid', 'id'),
        'occlusion': ('occlusion', 'occluded', 'occlusionlevel', 'occ'),
        'visible_fraction': ('visiblefraction', 'visibility', 'visibleratio', 'visible'),
        'target_lat': ('targetlat', 'targetlatitude', 'lat', 'latitude'),
        'target_lon': ('targetlon', 'targetlongitude', 'lon', 'lng', 'longitude'),
        'target_orientation': (
            'targetorientation',
            'orientation',
            'targetheading',
            'heading',
            'targetyaw',
            'yaw',
        ),
        'xmin': ('xmin', 'x1', 'left'),
        'ymin': ('ymin', 'y1', 'top'),
        'xmax': ('xmax', 'x2', 'right'),
        'ymax': ('ymax', 'y2', 'bottom'),
    },
    'fly': {
        'stem': ('stem', 'name', 'image', 'filename', 'file', 'imagename'),
        'lon': ('lon', 'lng', 'longitude', 'uavlon'),
        'lat': ('lat', 'latitude', 'uavlat'),
        'alt': ('alt', 'altitude', 'height', 'uavalt', 'relativealtitude'),
        'yaw': ('yaw', 'azimuth', 'camerayaw', 'cameraazimuth', 'gimbalyaw', 'heading'),
        'pitch': ('pitch', 'camerapitch', 'gimbalpitch'),
    },
}

# Occlusion spellings -> OCCLUSION_LEVELS (numbers are the X-AnyLabeling 0/1/2 convention).
OCCLUSION_ALIASES: dict[str, str] = {
    'none': 'none',
    'no': 'none',
    'false': 'none',
    '0': 'none',
    'unoccluded': 'none',
    'visible': 'none',
    'clear': 'none',
    'notoccluded': 'none',
    'partial': 'partial',
    'part': 'partial',
    'partially': 'partial',
    '1': 'partial',
    'partlyoccluded': 'partial',
    'partialocclusion': 'partial',
    'partiallyoccluded': 'partial',
    'full': 'full',
    'fully': 'full',
    '2': 'full',
    'complete': 'full',
    'total': 'full',
    'fullyoccluded': 'full',
    'fullocclusion': 'full',
    'invisible': 'full',
    'true': 'full',
}


# The one table of valid numeric ranges, inclusive: every number a parser reads is checked here
# (a value outside, NaN written out or an infinity is a named error; a field that is absent and
# has a documented default, e.g. an unknown UAV latitude, stays NaN). Keys are canonical names
# of FIELD_ALIASES; ``fly`` columns map onto them through FLY_RANGE_FIELDS.
FIELD_RANGES: dict[str, tuple[float, float]] = {
    'rel_x': (-1e5, 1e5),
    'rel_y': (-1e5, 1e5),
    'rel_z': (-1e5, 1e5),  # metres from the grid centre
    'image_width': (1, 100_000),
    'image_height': (1, 100_000),  # pixels
    'xmin': (-100_000, 100_000),
    'ymin': (-100_000, 100_000),  # pixels; bbox_outside is
    'xmax': (-100_000, 100_000),
    'ymax': (-100_000, 100_000),  # checked against the image
    'target_id': (0, 1_000_000),
    'visible_fraction': (0.0, 1.0),
    'uav_lat': (-90.0, 90.0),
    'uav_lon': (-180.0, 180.0),
    'uav_alt': (-1000.0, 20_000.0),
    'target_lat': (-90.0, 90.0),
    'target_lon': (-180.0, 180.0),
    'camera_azimuth': (-360.0, 360.0),
    'camera_pitch': (-90.0, 90.0),
    'target_orientation': (-360.0, 360.0),
}
FLY_RANGE_FIELDS = {
    'lon': 'uav_lon',
    'lat': 'uav_lat',
    'alt': 'uav_alt',
    'yaw': 'camera_azimuth',
    'pitch': 'camera_pitch',
}


def range_error(canonical: str, value: float) -> str | None:
    """Why ``value`` is not valid for field ``canonical`` (None when it is)."""
    lo, hi = FIELD_RANGES.get(canonical, (-math.inf, math.inf))
    if not math.isfinite(value):
        return f'has value {value!r}, which is not a finite number (valid: {lo:g}..{hi:g})'
    if not lo <= value <= hi:
        return f'has value {value!r}, outside the valid range {lo:g}..{hi:g}'
    return None


_NON_ALNUM = re.compile(r'[^a-z0-9]')


@lru_cache(maxsize=8192)
def _norm(name: str) -> str:
    """Spelling-insensitive field name:
    lower case, only letters and digits (tags repeat: cached)."""
    return _NON_ALNUM.sub('', str(name).lower())


def _lookup(fields: Mapping[str, Any], scope: str, canonical: str) -> Any:
    """First value whose key is a spelling of ``canonical`` (keys of ``fields`` are normalised)."""
    for alias in FIELD_ALIASES[scope][canonical]:
        if alias in fields and fields[alias] not in (None, ''):
            return fields[alias]
    return None


class _Fields:
    """Normalised field dict of one scope with errors that name the file and the field."""

    def __init__(
        self, source: Path, scope: str, fields: Mapping[str, Any], where: str = ''
    ) -> None:
        self.source, self.scope, self.fields, self.where = source, scope, fields, where

    def _err(self, canonical: str, problem: str) -> ValueError:
        return ValueError(f'{self.source}: field {canonical!r}{self.where} {problem}')

    def raw(self, canonical: str) -> Any:
        return _lookup(self.fields, self.scope, canonical)

    def text(self, canonical: str, required: bool = True) -> str | None:
        value = self.raw(canonical)
        if value is None:
            if required:
                raise self._err(
                    canonical,
                    'is missing (accepted names: '
                    f'{", ".join(FIELD_ALIASES[self.scope][canonical])})',
                )
            return None
        return str(value).strip()

    def number(self, canonical: str, default: float | None = None) -> float:
        value = self.raw(canonical)
        if value is None:
            if default is None:
                raise self._err(
                    canonical,
                    'is missing (accepted names: '
                    f'{", ".join(FIELD_ALIASES[self.scope][canonical])})',
                )
            return default
        try:
            number = float(str(value).strip())
        except ValueError:
            raise self._err(canonical, f'has value {value!r}, which is not a number') from None
        problem = range_error(canonical, number)
        if problem is not None:
            raise self._err(canonical, problem)
        return number

    def integer(self, canonical: str, default: int | None = None) -> int:
        value = self.number(canonical, None if default is None else float(default))
        if not math.isfinite(value) or value != int(value):
            raise self._err(
                canonical, f'has value {self.raw(canonical)!r}, which is not an integer'
            )
        return int(value)


def _parse_class(f: _Fields) -> str:
    label = f.text('class_key')
    try:
        return CLASS_KEYS[class_index(label)]
    except ValueError:
        raise f._err(
            'class_key', f'has unknown class {label!r}; known: {", ".join(CLASS_KEYS)}'
        ) from None


def _parse_occlusion(f: _Fields, bbox: tuple[int, int, int, int], slice_rule: bool = True) -> str:
    """Occlusion level; in a slice the fully-occluded box means 'full' whatever the field says."""
    text = f.text('occlusion', required=False)
    if slice_rule and bbox == FULLY_OCCLUDED_BOX:
        return 'full'
    if text is None:
        raise f._err('occlusion', f'is missing (one of {", ".join(OCCLUSION_LEVELS)})')
    level = OCCLUSION_ALIASES.get(_norm(text))
    if level is None:
        raise f._err(
            'occlusion', f'has value {text!r}; expected one of {", ".join(OCCLUSION_LEVELS)}'
        )
    return level


def _parse_bbox(f: _Fields) -> tuple[int, int, int, int]:
    box = tuple(int(round(f.number(k))) for k in ('xmin', 'ymin', 'xmax', 'ymax'))
    if box[2] < box[0] or box[3] < box[1]:
        raise f._err('bndbox', f'has xmax/ymax below xmin/ymin: {box}')
    return box  # type: ignore[return-value]


def _visible_fraction(f: _Fields, occlusion: str) -> float:
    """Unknown visible fraction: 1 for unoccluded, 0 for fully occluded, NaN for partial."""
    default = {'none': 1.0, 'full': 0.0}.get(occlusion, math.nan)
    return f.number('visible_fraction', default)


# --------------------------------------------------------------------------------------------
# Writing helpers


def _fmt(value: float | int | str | None) -> str:
    """Floats as repr so that reading back gives the identical float."""
    if isinstance(value, float):
        return repr(value)
    return '' if value is None else str(value)


def _sub(parent: ET.Element, tag: str, value: Any = None) -> ET.Element:
    el = ET.SubElement(parent, tag)
    if value is not None:
        el.text = _fmt(value)
    return el


def _write_xml(path: Path, root: ET.Element) -> None:
    ET.indent(root)
    # no fsync: a world writes thousands of these (atomic against a crash of the process)
    atomic_write(
        path, ET.tostring(root, encoding='utf-8', xml_declaration=True) + b'\n', fsync=False
    )


def _voc_header(
    root: ET.Element, folder: str, filename: str, path: str, width: int, height: int
) -> None:
    _sub(root, 'folder', folder)
    _sub(root, 'filename', filename)
    _sub(root, 'path', path)
    src = _sub(root, 'source')
    _sub(src, 'database', 'ATRNet-LUDO')
    size = _sub(root, 'size')
    _sub(size, 'width', width)
    _sub(size, 'height', height)
    _sub(size, 'depth', 3)
    _sub(root, 'segmented', 0)


def _ludo_block(
    root: ET.Element, env: EnvId, ann: ViewAnnotation | PanoramaAnnotation
) -> ET.Element:
    block = _sub(root, 'ludo')
    block.set('version', FORMAT_VERSION)
    for tag, value in (
        ('env', str(env)),
        ('rel_x', ann.rel_x),
        ('rel_y', ann.rel_y),
        ('rel_z', ann.rel_z),
        ('uav_lat', ann.uav_lat),
        ('uav_lon', ann.uav_lon),
        ('uav_alt', ann.uav_alt),
        ('camera_azimuth', ann.camera_azimuth),
        ('camera_pitch', ann.camera_pitch),
    ):
        _sub(block, tag, value)
    return block


def _voc_object(
    root: ET.Element,
    class_key: str,
    target_id: int,
    occlusion: str,
    visible: float,
    bbox: tuple[int, int, int, int],
) -> ET.Element:
    obj = _sub(root, 'object')
    _sub(obj, 'name', class_key)
    _sub(obj, 'target_id', target_id)
    _sub(obj, 'pose', 'Unspecified')
    _sub(obj, 'truncated', 0)
    _sub(obj, 'difficult', 1 if occlusion == 'full' else 0)
    _sub(obj, 'occlusion', occlusion)
    _sub(obj, 'visible_fraction', float(visible))
    box = _sub(obj, 'bndbox')
    for tag, v in zip(('xmin', 'ymin', 'xmax', 'ymax'), bbox):
        _sub(box, tag, int(v))
    return obj


def write_slice_annotation(xml_path: Path, ann: ViewAnnotation) -> None:
    """Write ``cut_datas/<stem>.xml`` for one target slice (VOC with LUDO fields)."""
    root = ET.Element('annotation')
    _voc_header(
        root,
        'cut_datas',
        Path(ann.slice_path).name,
        ann.slice_path,
        ann.image_width,
        ann.image_height,
    )
    block = _ludo_block(root, ann.env, ann)
    _sub(block, 'mask_path', ann.mask_path)
    obj = _voc_object(
        root, ann.class_key, ann.target_id, ann.occlusion, ann.visible_fraction, ann.bbox
    )
    # Target geo fields sit in the object, before the box, as X-AnyLabeling attributes would.
    bndbox = obj.find('bndbox')
    obj.remove(bndbox)
    _sub(obj, 'target_lat', ann.target_lat)
    _sub(obj, 'target_lon', ann.target_lon)
    _sub(obj, 'target_orientation', ann.target_orientation)
    obj.append(bndbox)
    _write_xml(Path(xml_path), root)


def write_panorama_annotation(height_dir: Path, ann: PanoramaAnnotation) -> None:  # noqa: F811 (contract name)
    """Write ``Annotations/<stem>.xml`` (VOC) and ``temp/<stem>.json`` (X-AnyLabeling shapes)."""
    hdir = Path(height_dir)
    stem = ann.stem
    root = ET.Element('annotation')
    _voc_header(
        root, 'datas', Path(ann.image_path).name, ann.image_path, ann.image_width, ann.image_height
    )
    _ludo_block(root, ann.env, ann)
    for o in ann.objects:
        _voc_object(root, o.class_key, o.target_id, o.occlusion, o.visible_fraction, o.bbox)
    _write_xml(hdir / 'Annotations' / f'{stem}.xml', root)

    doc = {
        'version': '2.4.0',
        'flags': {},
        'shapes': [
            {
                'label': o.class_key,
                'points': [
                    [float(o.bbox[0]), float(o.bbox[1])],
                    [float(o.bbox[2]), float(o.bbox[3])],
                ],
                'group_id': o.target_id,
                'description': '',
                'difficult': o.occlusion == 'full',
                'shape_type': 'rectangle',
                'flags': {},
                'attributes': {'occlusion': o.occlusion, 'visible_fraction': o.visible_fraction},
            }
            for o in ann.objects
        ],
        'imagePath': f'../datas/{Path(ann.image_path).name}',
        'imageData': None,
        'imageHeight': ann.image_height,
        'imageWidth': ann.image_width,
        'ludo': {
            'version': FORMAT_VERSION,
            'env': str(ann.env),
            'image_path': ann.image_path,
            'rel_x': ann.rel_x,
            'rel_y': ann.rel_y,
            'rel_z': ann.rel_z,
            'uav_lat': ann.uav_lat,
            'uav_lon': ann.uav_lon,
            'uav_alt': ann.uav_alt,
            'camera_azimuth': ann.camera_azimuth,
            'camera_pitch': ann.camera_pitch,
        },
    }
    text = json.dumps(doc, indent=2, allow_nan=True) + '\n'
    atomic_write(hdir / 'temp' / f'{stem}.json', text, fsync=False)


FLY_HEADER = ('stem', 'lon', 'lat', 'alt', 'yaw', 'pitch')


def write_fly_datas(height_dir: Path, rows: Sequence[PanoramaAnnotation]) -> None:  # noqa: F811 (contract name)
    """Write ``fly_datas``: a header line then ``stem,lon,lat,alt,yaw,pitch`` per panorama."""
    lines = [','.join(FLY_HEADER)]
    for r in rows:
        lines.append(
            ','.join(
                (
                    r.stem,
                    _fmt(float(r.uav_lon)),
                    _fmt(float(r.uav_lat)),
                    _fmt(float(r.uav_alt)),
                    _fmt(float(r.camera_azimuth)),
                    _fmt(float(r.camera_pitch)),
                )
            )
        )
    atomic_write(Path(height_dir) / FLY_DATAS, '\n'.join(lines) + '\n', fsync=False)


# --------------------------------------------------------------------------------------------
# Parsing helpers


def _flatten_xml(element: ET.Element, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """Leaf texts and attributes of a subtree, keyed by normalised tag; first occurrence wins."""
    out: dict[str, str] = {}
    for child in element:
        if skip and _norm(child.tag) in skip:
            continue
        for el in child.iter():
            if el.attrib:
                for k, v in el.attrib.items():
                    out.setdefault(_norm(k), v)
            if len(el) == 0:
                text = el.text
                if text is not None:
                    text = text.strip()
                    if text:
                        out.setdefault(_norm(el.tag), text)
    return out


def _load_xml(path: Path) -> ET.Element:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ValueError(f'{path}: malformed XML ({exc})') from None
    except OSError as exc:
        raise ValueError(f'{path}: cannot read ({exc.strerror or exc})') from None
    if _norm(root.tag) != 'annotation':
        raise ValueError(f'{path}: root element is <{root.tag}>, expected <annotation>')
    return root


def _load_json(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(Path(path).read_text(encoding='utf-8'))
    except json.JSONDecodeError as exc:
        raise ValueError(f'{path}: malformed JSON ({exc})') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f'{path}: cannot read ({exc})') from None
    if not isinstance(doc, dict):
        raise ValueError(f'{path}: top level is {type(doc).__name__}, expected an object')
    return doc


def _norm_dict(*dicts: Any) -> dict[str, Any]:
    """Merge dicts (earlier wins) with normalised keys; nested dicts are not descended."""
    out: dict[str, Any] = {}
    for d in dicts:
        if isinstance(d, Mapping):
            for k, v in d.items():
                if not isinstance(v, (Mapping, list)):
                    out.setdefault(_norm(k), v)
    return out


def _json_scopes(path: Path, doc: dict[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(document fields, per-shape object fields) of an X-AnyLabeling/LabelMe-like document."""
    # LabelMe's imagePath is relative to the JSON file, so only its base name is used; a path
    # relative to the dataset root comes from the ``ludo`` block.
    top = {k: v for k, v in doc.items() if _norm(k) != 'imagepath'}
    fields = _norm_dict(doc.get('ludo'), top, doc.get('flags'), doc.get('attributes'))
    if isinstance(doc.get('imagePath'), str) and doc['imagePath']:
        fields.setdefault('filename', Path(doc['imagePath'].replace('\\', '/')).name)
    shapes = doc.get('shapes', [])
    if not isinstance(shapes, list):
        raise ValueError(f'{path}: field "shapes" is {type(shapes).__name__}, expected a list')
    objects = []
    for n, shape in enumerate(shapes):
        if not isinstance(shape, dict):
            raise ValueError(f'{path}: shapes[{n}] is {type(shape).__name__}, expected an object')
        obj = _norm_dict(shape.get('attributes'), shape.get('flags'), shape)
        points = shape.get('points')
        if points is not None:
            try:
                xs = [float(p[0]) for p in points]
                ys = [float(p[1]) for p in points]
            except (TypeError, ValueError, IndexError):
                raise ValueError(
                    f'{path}: shapes[{n}].points has value {points!r}, expected [[x, y], ...]'
                ) from None
            if not xs:
                raise ValueError(f'{path}: shapes[{n}].points is empty')
            obj.update(xmin=min(xs), ymin=min(ys), xmax=max(xs), ymax=max(ys))
        objects.append(obj)
    return fields, objects


def _xml_scopes(root: ET.Element) -> tuple[dict[str, str], list[dict[str, str]]]:
    fields = _flatten_xml(root, skip=('object',))
    objects = [_flatten_xml(o) for o in root if _norm(o.tag) == 'object']
    return fields, objects


def _env_and_coords(
    f: _Fields, path: Path, stem: str
) -> tuple[EnvId, float, float, float, str | None]:
    """Env id and viewpoint coordinates from the fields, else from the file name (layout rule)."""
    try:
        parsed = parse_stem(stem)
    except ValueError:
        parsed = None
    env_text = f.text('env', required=parsed is None)
    if env_text is not None:
        try:
            env = parse_env(env_text)
        except ValueError as exc:
            raise f._err('env', f'has value {env_text!r}: {exc}') from None
    else:
        env = parsed.env
    coords = tuple(
        f.number(k, None if parsed is None else getattr(parsed, k[-1]))
        for k in ('rel_x', 'rel_y', 'rel_z')
    )
    return env, coords[0], coords[1], coords[2], None if parsed is None else parsed.tag


@lru_cache(maxsize=4096)
def parse_env(text: str) -> EnvId:
    """EnvId.parse, sharing one instance per id (an index holds hundreds of thousands of views)."""
    return EnvId.parse(text)


def _relative_to(path: Path, root: Path) -> str | None:
    try:
        return Path(os.path.abspath(path)).relative_to(os.path.abspath(root)).as_posix()
    except ValueError:
        return None


def mask_candidates(annotation: Path, stem: str) -> tuple[Path, Path]:
    """Where a slice's mask may be: ``cut_masks/<stem>.png``, else (older worlds)
    ``cut_datas/<stem>.mask.png`` beside the annotation."""
    cut = Path(annotation).parent
    return cut.parent / MASK_DIR / (stem + MASK_IMAGE_SUFFIX), cut / (stem + LEGACY_MASK_SUFFIX)


def read_slice_annotation(path: Path, root: Path | None = None) -> ViewAnnotation:
    """Parse one slice annotation (``.xml`` VOC or ``.json`` LabelMe-like).

    ``slice_path``/``mask_path`` come from the file; when absent they are the image/mask found
    beside the annotation (relative to ``root`` if given), else the layout's path.
    """
    path = Path(path)
    if path.suffix.lower() == '.json':
        doc_fields, objects = _json_scopes(path, _load_json(path))
    else:
        doc_fields, objects = _xml_scopes(_load_xml(path))
    if len(objects) != 1:
        raise ValueError(
            f'{path}: a slice annotation holds exactly one object, found {len(objects)}'
        )
    doc = _Fields(path, 'document', doc_fields)
    obj = _Fields(path, 'object', objects[0], ' of the object')
    stem = path.name[: -len(path.suffix)] if path.suffix else path.name
    env, rel_x, rel_y, rel_z, tag = _env_and_coords(doc, path, stem)
    class_key = _parse_class(obj)
    if tag is not None and tag != 'all':
        try:
            tag_key = CLASS_KEYS[class_index(tag)]
        except ValueError:
            tag_key = None
        if tag_key is not None and tag_key != class_key:
            raise obj._err('class_key', f'is {class_key!r} but the file name says {tag!r}')
    bbox = _parse_bbox(obj)
    occlusion = _parse_occlusion(obj, bbox)
    width, height = doc.integer('image_width'), doc.integer('image_height')
    if width <= 0 or height <= 0:
        raise doc._err('size', f'is {width}x{height}, expected positive')

    slice_path = doc.text('path', required=False)
    mask_path = doc.text('mask_path', required=False)
    if root is not None:
        if slice_path is None:
            beside = [path.with_name(stem + s) for s in (SLICE_IMAGE_SUFFIX, '.jpg', '.jpeg')]
            found = next((p for p in beside if p.exists()), beside[0])
            slice_path = _relative_to(found, root)
        if mask_path is None:
            found = next((p for p in mask_candidates(path, stem) if p.exists()), None)
            mask_path = None if found is None else _relative_to(found, root)
    if slice_path is None:
        filename = doc.text('filename', required=False) or stem + SLICE_IMAGE_SUFFIX
        slice_path = (
            height_dir(Path(''), env, rel_z) / 'cut_datas' / Path(filename).name
        ).as_posix()

    default_target = class_index(class_key)  # real data: one target per class in each trial
    return ViewAnnotation(
        env=env,
        target_id=obj.integer('target_id', default_target),
        class_key=sys.intern(class_key),
        rel_x=rel_x,
        rel_y=rel_y,
        rel_z=rel_z,
        image_width=width,
        image_height=height,
        bbox=bbox,
        occlusion=occlusion,
        visible_fraction=_visible_fraction(obj, occlusion),
        uav_lat=doc.number('uav_lat', math.nan),
        uav_lon=doc.number('uav_lon', math.nan),
        uav_alt=doc.number('uav_alt', rel_z),
        camera_azimuth=doc.number('camera_azimuth', math.nan),
        camera_pitch=doc.number('camera_pitch', math.nan),
        target_lat=obj.number('target_lat', math.nan),
        target_lon=obj.number('target_lon', math.nan),
        target_orientation=obj.number('target_orientation', math.nan),
        slice_path=slice_path,
        mask_path=mask_path,
    )


def read_panorama_annotation(path: Path) -> PanoramaAnnotation:
    """Parse ``Annotations/<stem>.xml`` or ``temp/<stem>.json`` into a PanoramaAnnotation."""
    path = Path(path)
    if path.suffix.lower() == '.json':
        doc_fields, objects = _json_scopes(path, _load_json(path))
    else:
        doc_fields, objects = _xml_scopes(_load_xml(path))
    doc = _Fields(path, 'document', doc_fields)
    stem = path.name[: -len(path.suffix)] if path.suffix else path.name
    env, rel_x, rel_y, rel_z, _ = _env_and_coords(doc, path, stem)
    parsed_objects = []
    for n, fields in enumerate(objects):
        obj = _Fields(path, 'object', fields, f' of object {n}')
        class_key = _parse_class(obj)
        bbox = _parse_bbox(obj)
        occlusion = _parse_occlusion(obj, bbox, slice_rule=False)
        parsed_objects.append(
            PanoramaObject(
                target_id=obj.integer('target_id', class_index(class_key)),
                class_key=class_key,
                bbox=bbox,
                occlusion=occlusion,
                visible_fraction=_visible_fraction(obj, occlusion),
            )
        )
    image_path = doc.text('path', required=False)
    if image_path is None:
        image_path = (
            height_dir(Path(''), env, rel_z)
            / 'datas'
            / (view_stem(rel_x, rel_y, rel_z, PANORAMA_TAG, env) + PANORAMA_IMAGE_SUFFIX)
        ).as_posix()
    return PanoramaAnnotation(
        env=env,
        rel_x=rel_x,
        rel_y=rel_y,
        rel_z=rel_z,
        image_width=doc.integer('image_width'),
        image_height=doc.integer('image_height'),
        uav_lat=doc.number('uav_lat', math.nan),
        uav_lon=doc.number('uav_lon', math.nan),
        uav_alt=doc.number('uav_alt', rel_z),
        camera_azimuth=doc.number('camera_azimuth', math.nan),
        camera_pitch=doc.number('camera_pitch', math.nan),
        objects=tuple(parsed_objects),
        image_path=image_path,
    )


def read_fly_datas(path: Path) -> list[FlyRecord]:
    """Parse ``fly_datas``: comma-, tab- or space-separated, header names via FIELD_ALIASES['fly'].

    Without a header line the columns are taken in the written order stem,lon,lat,alt,yaw,pitch.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding='utf-8').splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f'{path}: cannot read ({exc})') from None
    rows = [
        (n, re.split(r'[,\t; ]+', line.strip()))
        for n, line in enumerate(lines, 1)
        if line.strip() and not line.lstrip().startswith('#')
    ]
    if not rows:
        return []
    columns = {name: i for i, name in enumerate(FLY_HEADER)}
    first = [_norm(c) for c in rows[0][1]]
    if not _looks_numeric(rows[0][1][1:]):
        columns = {}
        for canonical, aliases in FIELD_ALIASES['fly'].items():
            idx = next((first.index(a) for a in aliases if a in first), None)
            if idx is None:
                raise ValueError(
                    f'{path}: line {rows[0][0]}: header has no {canonical!r} column '
                    f'(accepted names: {", ".join(aliases)}; found {rows[0][1]})'
                )
            columns[canonical] = idx
        rows = rows[1:]
    width = max(columns.values()) + 1
    records = []
    for lineno, cells in rows:
        if len(cells) < width:
            raise ValueError(f'{path}: line {lineno}: {len(cells)} columns, expected {width}')
        values = {}
        for name in ('lon', 'lat', 'alt', 'yaw', 'pitch'):
            text = cells[columns[name]]
            try:
                values[name] = float(text)
            except ValueError:
                raise ValueError(
                    f'{path}: line {lineno}: field {name!r} has value {text!r}, '
                    'which is not a number'
                ) from None
            problem = range_error(FLY_RANGE_FIELDS[name], values[name])
            if problem is not None:
                raise ValueError(f'{path}: line {lineno}: field {name!r} {problem}')
        stem = Path(cells[columns['stem']]).name
        for ext in (PANORAMA_IMAGE_SUFFIX, '.jpeg', '.png', '.JPG'):
            if stem.endswith(ext):
                stem = stem[: -len(ext)]
        records.append(FlyRecord(stem=stem, **values))
    return records


def _looks_numeric(cells: Sequence[str]) -> bool:
    try:
        [float(c) for c in cells]
    except ValueError:
        return False
    return bool(cells)
