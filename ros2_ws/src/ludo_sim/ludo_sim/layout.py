"""ATRNet-LUDO directory and file-name rules (docs/DESIGN.md §5): the one place they are spelled.

    <root>/<region>/<region>-<sub>/<region>-<sub>-<trial>/<region>-<sub>-<trial>-<height>/
        Annotations/ cut_datas/ datas/ hw_datas/ temp/ fly_datas

Panorama stem: ``<index>_x_<relX>_y_<relY>_z_<relZ>_all_scene_<r>-<s>-<t>``
Slice stem:    ``<index>_x_<relX>_y_<relY>_z_<relZ>_<class>_scene_<r>-<s>-<t>``
``<index>`` is either the literal word ``index`` (what this project writes) or a non-negative
number (``485_x_-200_...``, what some exports of the public set use); both are read.
Regions are ``1``..``N`` plus optional open-area folders such as ``k``.

Semantic masks are not part of the official layout: they live in a sibling folder
``cut_masks/<slice stem>.png`` so that ``cut_datas/`` holds exactly what the dataset defines.
Worlds written before that keep ``cut_datas/<slice stem>.mask.png``, which is still read.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

SUBDIRS = ('Annotations', 'cut_datas', 'datas', 'hw_datas', 'temp')  # the official folders
MASK_DIR = 'cut_masks'  # semantic masks (ours, beside the official folders)
LEGACY_MASK_SUFFIX = '.mask.png'  # masks inside cut_datas/ in worlds written before cut_masks/
FLY_DATAS = 'fly_datas'
PANORAMA_TAG = 'all'
OPEN_AREA_REGIONS = ('k',)

_NUM = r'-?\d+(?:\.\d+)?'
_STEM_RE = re.compile(
    rf'^(?P<index>index|\d+)_x_(?P<x>{_NUM})_y_(?P<y>{_NUM})_z_(?P<z>{_NUM})_(?P<tag>[A-Za-z0-9][A-Za-z0-9_.-]*?)'
    r'_scene_(?P<env>[A-Za-z0-9]+-\d+-\d+)$'
)


@dataclass(frozen=True, order=True)
class EnvId:
    """One trial of one subregion: a multi-target environment, written ``r-s-t``."""

    region: str
    subregion: int
    trial: int

    def __str__(self) -> str:
        return f'{self.region}-{self.subregion}-{self.trial}'

    @classmethod
    def parse(cls, text: str) -> EnvId:
        parts = str(text).split('-')
        if len(parts) != 3 or not parts[0] or not parts[1].isdigit() or not parts[2].isdigit():
            raise ValueError(f'environment id {text!r} is not <region>-<subregion>-<trial>')
        return cls(parts[0], int(parts[1]), int(parts[2]))

    @property
    def is_open_area(self) -> bool:
        return self.region in OPEN_AREA_REGIONS or not self.region.isdigit()

    @property
    def region_number(self) -> int | None:
        return int(self.region) if self.region.isdigit() else None


def format_coord(value: float) -> str:
    """Coordinates are written without a trailing '.0' when integral (``-200``, ``120``)."""
    v = float(value)
    return str(int(v)) if v.is_integer() else repr(v)


def view_stem(x: float, y: float, z: float, tag: str, env: EnvId) -> str:
    """File stem of a viewpoint's panorama (tag ``all``) or of a target slice (tag = class key)."""
    return f'index_x_{format_coord(x)}_y_{format_coord(y)}_z_{format_coord(z)}_{tag}_scene_{env}'


@dataclass(frozen=True)
class ParsedStem:
    x: float
    y: float
    z: float
    tag: str  # 'all' for panoramas, the class token for slices
    env: EnvId
    # the numeric index of names like ``485_x_...``; None for ``index_x_``
    index: int | None = None

    @property
    def is_panorama(self) -> bool:
        return self.tag == PANORAMA_TAG


def parse_stem(stem: str) -> ParsedStem:
    """Parse a panorama/slice file stem;
    ValueError quotes the name that does not follow the rule."""
    m = _STEM_RE.match(stem)
    if not m:
        raise ValueError(
            f'file name {stem!r} does not follow '
            '<index>_x_<X>_y_<Y>_z_<Z>_<tag>_scene_<r>-<s>-<t> (<index>: the word "index" or a '
            'number)'
        )
    index = None if m['index'] == 'index' else int(m['index'])
    return ParsedStem(
        float(m['x']), float(m['y']), float(m['z']), m['tag'], EnvId.parse(m['env']), index
    )


def region_dir(root: Path, env: EnvId) -> Path:
    return Path(root) / env.region


def subregion_dir(root: Path, env: EnvId) -> Path:
    return region_dir(root, env) / f'{env.region}-{env.subregion}'


def trial_dir(root: Path, env: EnvId) -> Path:
    return subregion_dir(root, env) / str(env)


def height_dir(root: Path, env: EnvId, height: float) -> Path:
    return trial_dir(root, env) / f'{env}-{format_coord(height)}'
