"""Fixed lighting, optics and a sub-tiny world for the generator's tests (test-only helpers)."""

from __future__ import annotations

from ludo_sim.grid import GridSpec
from ludo_sim.synth.presets import Preset, get_preset
from ludo_sim.synth.scene import Lighting

LIGHT = Lighting(135.0, 60.0, 0.4, 0.6, (1.0, 1.0, 1.0), (0.75, 0.78, 0.83), 2000.0, 1.0)
FOCAL = 120 / 0.09  # px: the dataset's GSD at 120 m
SMALL_GRID = GridSpec.regular(3, 3, 2, spacing_xy=100.0)  # with small_preset: seconds


def small_preset(**overrides) -> Preset:
    """The tiny preset cut down further (32-px slices, 2 targets, 1 trial, coarse ground)."""
    return get_preset(
        'tiny', 32, (48, 36), targets=2, trials=1, open_targets=1, texture_res_m=1.0, **overrides
    )
