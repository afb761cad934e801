"""Named world sizes: ``tiny`` (tests),
``mini`` (demo/benchmarks), ``paper`` (the real set's size)."""

from __future__ import annotations

from dataclasses import dataclass, replace

# Slice optics: every slice has the dataset's GSD, 0.09 m/px at 120 m range (focal 1333 px);
# the slice size only sets how much ground around the target a slice shows (300 px: 27 m,
# 128 px: 11.5 m). A 4.6 m car is ~51 px long at 120 m and ~25 px at 240 m in every preset:
# keeping the real resolution is what keeps clear low views recognisable and high ones hard.
REFERENCE_GSD = 0.09
REFERENCE_RANGE = 120.0
PANORAMA_HFOV_DEG = 84.0  # Mavic 3E wide camera


@dataclass(frozen=True)
class Occluders:
    """How a generator version draws the trees (``--occluders``)."""

    generator_version: int
    # Beer-Lambert extinction per metre of crown a ray crosses (render.py); 0: opaque crowns
    foliage_extinction: float
    canopy_radius: tuple[float, float]  # m, uniform range of a tree's crown radius


# 'v1' is every world written before 2026-12-21 and stays the default, so those worlds
# regenerate byte-identically. 'v2' (generator version 2): porous crowns (leaf gaps, thin at a
# crown's rim and rare through its centre: a leaf area index of ~4 over a ~4 m deep crown with
# G = 0.5 gives ~0.5 per m) and the crowns of yard and street trees (radius 1.5-4 m instead of
# 2-6 m); measured in ludo_sim/SYNTH.md.
OCCLUDERS: dict[str, Occluders] = {
    'v1': Occluders(1, 0.0, (2.0, 6.0)),
    'v2': Occluders(2, 0.5, (1.5, 4.0)),
}

# How the vehicles are built (``--vehicles``), model -> generator version: 'plain' is every world
# before 2026-12-21 (the classes differ only in whole-body proportions); 'detailed' adds each
# model's own components front to rear (``meshes.VEHICLE_DETAILS``).
VEHICLE_MODELS: dict[str, int] = {'plain': 1, 'detailed': 3}


@dataclass(frozen=True)
class Preset:
    name: str
    regions: tuple[str, ...]
    subregions: int
    trials: int
    targets: int  # targets per trial (<= 10: one per class, rotated over trials)
    slice_size: int
    panorama_size: tuple[int, int]
    open_trials: int = 0  # trials of the open area k/ (0: none)
    open_targets: int = 10
    parked_cars: bool = True
    texture_res_m: float = 0.1  # ground texture m/px: about the slice GSD at 120 m
    occluders: str = 'v1'  # an OCCLUDERS model (generator version)
    vehicles: str = 'plain'  # a VEHICLE_MODELS model

    @property
    def generator_version(self) -> int:
        return max(OCCLUDERS[self.occluders].generator_version, VEHICLE_MODELS[self.vehicles])

    @property
    def foliage_extinction(self) -> float:
        return OCCLUDERS[self.occluders].foliage_extinction

    @property
    def canopy_radius(self) -> tuple[float, float]:
        return OCCLUDERS[self.occluders].canopy_radius

    @property
    def slice_focal(self) -> float:
        return REFERENCE_RANGE / REFERENCE_GSD

    @property
    def texture_res(self) -> float:
        return self.texture_res_m

    def validate(self) -> None:
        if not 1 <= self.targets <= 10 or not 1 <= self.open_targets <= 10:
            raise ValueError(
                f'preset {self.name}: targets per trial must be 1..10 (got {self.targets}, '
                f'{self.open_targets})'
            )
        if not 16 <= self.slice_size <= 1024:
            raise ValueError(
                f'preset {self.name}: slice size {self.slice_size} outside 16..1024 px'
            )
        if self.occluders not in OCCLUDERS:
            raise ValueError(
                f'preset {self.name}: occluders {self.occluders!r} unknown; known: '
                f'{", ".join(OCCLUDERS)}'
            )
        if self.vehicles not in VEHICLE_MODELS:
            raise ValueError(
                f'preset {self.name}: vehicles {self.vehicles!r} unknown; known: '
                f'{", ".join(VEHICLE_MODELS)}'
            )
        if not self.regions:
            raise ValueError(f'preset {self.name}: no regions')
        w, h = self.panorama_size
        if w < 16 or h < 16:
            raise ValueError(f'preset {self.name}: panorama size {w}x{h} too small')


PRESETS: dict[str, Preset] = {
    'tiny': Preset('tiny', ('1',), 1, 2, 5, 64, (160, 120), open_trials=1, open_targets=10),
    'mini': Preset(
        'mini', tuple(str(r) for r in range(1, 11)), 1, 5, 4, 128, (320, 240), open_trials=1
    ),
    'paper': Preset(
        'paper', tuple(str(r) for r in range(1, 11)), 4, 5, 10, 300, (640, 480), open_trials=5
    ),
}


def get_preset(
    name: str,
    slice_size: int | None = None,
    panorama_size: tuple[int, int] | None = None,
    **overrides,
) -> Preset:
    """A named preset with optional overrides; ValueError names an unknown preset."""
    if name not in PRESETS:
        raise ValueError(f'unknown preset {name!r}; known: {", ".join(PRESETS)}')
    p = PRESETS[name]
    if slice_size is not None:
        overrides['slice_size'] = int(slice_size)
    if panorama_size is not None:
        overrides['panorama_size'] = tuple(panorama_size)
    p = replace(p, **overrides) if overrides else p
    p.validate()
    return p
