"""The ten ATRNet-LUDO target classes: the one place the class list lives.

Index order is the classifier's output order and the order of every class-score vector on the
wire. ``key`` is the token used in dataset file names (``..._<key>_scene_<r>-<s>-<t>``); it has no
underscore so names parse unambiguously. Sizes are public exterior spec-sheet figures (metres);
the synthetic world generator builds its meshes from them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass


@dataclass(frozen=True)
class VehicleClass:
    index: int
    key: str
    name: str
    family: str  # 'suv' | 'sedan' | 'pickup'
    length_m: float
    width_m: float
    height_m: float


CLASSES: tuple[VehicleClass, ...] = (
    VehicleClass(0, 'rav4', 'Toyota RAV4', 'suv', 4.60, 1.86, 1.69),
    VehicleClass(1, 'vezel', 'Honda Vezel', 'suv', 4.33, 1.79, 1.58),
    VehicleClass(2, 'carens', 'Kia Carens', 'suv', 4.54, 1.80, 1.71),
    VehicleClass(3, 'atsl', 'Cadillac ATS-L', 'sedan', 4.73, 1.82, 1.43),
    VehicleClass(4, 'verna', 'Hyundai VERNA', 'sedan', 4.38, 1.73, 1.46),
    VehicleClass(5, 'focus', 'Ford Focus', 'sedan', 4.65, 1.81, 1.46),
    VehicleClass(6, 'sagitar', 'VW Sagitar', 'sedan', 4.75, 1.80, 1.46),
    VehicleClass(7, 'sup', 'Foton SUP', 'pickup', 5.31, 1.88, 1.86),
    VehicleClass(8, 'rich', 'Dongfeng Rich', 'pickup', 5.30, 1.85, 1.80),
    VehicleClass(9, 'tiger', 'Zhongxing Tiger', 'pickup', 5.05, 1.72, 1.74),
)
NUM_CLASSES = len(CLASSES)
CLASS_KEYS: tuple[str, ...] = tuple(c.key for c in CLASSES)
CLASS_NAMES: tuple[str, ...] = tuple(c.name for c in CLASSES)
FAMILIES: tuple[str, ...] = ('suv', 'sedan', 'pickup')


def _norm(text: str) -> str:
    return re.sub(r'[^a-z0-9]', '', text.lower())


# Spellings a user's data may carry (full names, brand-less model names, punctuation variants).
_ALIASES: dict[str, int] = {}
for _c in CLASSES:
    for _alias in (_c.key, _c.name, _c.name.split(' ', 1)[1], f'{_c.index}'):
        _ALIASES[_norm(_alias)] = _c.index


def class_index(label: str | int) -> int:
    """Index of a class given its key, full name,
    model name or index; ValueError names the label."""
    if isinstance(label, int) and not isinstance(label, bool):
        if 0 <= label < NUM_CLASSES:
            return label
        raise ValueError(f'class index {label} out of range 0..{NUM_CLASSES - 1}')
    idx = _ALIASES.get(_norm(str(label)))
    if idx is None:
        raise ValueError(f'unknown class {label!r}; known: {", ".join(CLASS_KEYS)}')
    return idx


def by_key(key: str) -> VehicleClass:
    return CLASSES[class_index(key)]
