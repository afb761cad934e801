"""Synthetic renderer: mesh sanity, class geometry in pixels, occlusion from 3-D geometry."""

from __future__ import annotations

import numpy as np
import pytest

from ludo_msgs_py.classes import CLASS_KEYS, CLASSES, by_key
from ludo_sim.annotations import FULLY_OCCLUDED_BOX, MASK_CLASSES
from ludo_sim.layout import EnvId
from ludo_sim.synth.meshes import building_mesh, tree_meshes, vehicle_mesh
from ludo_sim.synth.presets import get_preset
from ludo_sim.synth.render import camera_at, occlusion_level
from ludo_sim.synth.scene import (
    SCENARIOS,
    BuildingSpec,
    Lighting,
    Rect,
    Subregion,
    TreeSpec,
    Trial,
    VehicleSpec,
    build_trial,
)
from ludo_sim.synth.world import make_renderer

LIGHT = Lighting(135.0, 60.0, 0.4, 0.6, (1.0, 1.0, 1.0), (0.75, 0.78, 0.83), 2000.0, 1.0)


def _trial(vehicles: list[VehicleSpec], trees=(), buildings=()) -> Trial:
    sub = Subregion('9', 1, SCENARIOS['open'], list(trees), list(buildings), [1, 2, 3, 4])
    return Trial(EnvId('9', 1, 1), sub, vehicles, [], LIGHT)


def _car(
    key: str = 'rav4', x: float = 0.0, y: float = 0.0, heading: float = 90.0, tid: int = 0
) -> VehicleSpec:
    return VehicleSpec(key, x, y, heading, (0.9, 0.9, 0.88), tid)


def _planar(points: np.ndarray) -> float:
    c = points.mean(axis=0)
    _, s, _ = np.linalg.svd(points - c)
    return float(s[-1])


@pytest.mark.parametrize('key', CLASS_KEYS)
def test_vehicle_meshes_are_planar_faced_and_match_the_spec_box(key: str) -> None:
    m = vehicle_mesh(key)
    v = m.vertex_array()
    for f in m.faces:
        assert _planar(v[f]) < 1e-9
    c = by_key(key)
    size = v.max(axis=0) - v.min(axis=0)
    assert size[0] == pytest.approx(c.length_m, abs=1e-6)
    assert size[1] == pytest.approx(c.width_m, abs=0.1)
    assert c.height_m - 0.01 <= size[2] <= c.height_m + 0.08  # roof rails may stick out a little
    assert np.allclose(np.linalg.norm(np.array(m.normals), axis=1), 1.0)


def test_families_differ_in_shape_not_only_size() -> None:
    def cabin_rear_height(key: str) -> float:
        """Highest vertex within 0.7 m of the rear bumper (tall hatch vs trunk step / open bed)."""
        v = vehicle_mesh(key).vertex_array()
        L = by_key(key).length_m
        near_rear = v[v[:, 0] < -L / 2 + 0.7]
        return float(near_rear[:, 2].max() / by_key(key).height_m)

    suv = [cabin_rear_height(c.key) for c in CLASSES if c.family == 'suv']
    rest = [cabin_rear_height(c.key) for c in CLASSES if c.family != 'suv']
    assert min(suv) > 0.9 and max(rest) < 0.75  # SUVs: full-height hatch at the back


def test_tree_and_building_meshes_are_planar() -> None:
    meshes = tree_meshes(np.random.default_rng(0), 0, 0, 4.0, 3.0, 9.0, (0.2, 0.4, 0.1))
    meshes.append(building_mesh(12, 8, 6, (0.7,) * 3, (0.5, 0.2, 0.2), 'gable', 2.0))
    for m in meshes:
        v = m.vertex_array()
        assert all(_planar(v[f]) < 1e-9 for f in m.faces)


def test_rendered_lengths_follow_the_class_lengths() -> None:
    """Every class broadside, seen from straight above at fine GSD: pixels ~ spec length."""
    vehicles = [
        _car(c.key, x=-22.5 + 5.0 * i, y=0.0, heading=0.0, tid=i) for i, c in enumerate(CLASSES)
    ]
    r = make_renderer(_trial(vehicles), 1.0, [0])
    view = r.project(camera_at(0.0, 0.0, 120.0))
    focal = 120.0 / 0.02  # 2 cm per pixel at the ground
    lengths = []
    for i, c in enumerate(CLASSES):
        s = view.render_slice(i, 320, focal)
        assert s.occlusion == 'none' and s.visible_fraction == 1.0
        target = s.mask == MASK_CLASSES['target']
        rows = np.nonzero(target.any(axis=1))[0]
        lengths.append((rows.max() - rows.min() + 1) * 0.02 * (120 - c.height_m / 2) / 120)
    for c, px_len in zip(CLASSES, lengths):
        assert px_len == pytest.approx(c.length_m, abs=0.12), c.key
    spec = [c.length_m for c in CLASSES]
    for a in range(len(CLASSES)):
        for b in range(len(CLASSES)):
            if spec[a] > spec[b] + 0.1:
                assert lengths[a] > lengths[b], (CLASSES[a].key, CLASSES[b].key)


def test_slice_scale_follows_height() -> None:
    r = make_renderer(_trial([_car('rav4', heading=0.0)]), 1.0, [0])
    focal = get_preset('mini').slice_focal
    low = r.project(camera_at(0.0, 0.0, 120.0)).render_slice(0, 128, focal)
    high = r.project(camera_at(0.0, 0.0, 240.0)).render_slice(0, 128, focal)
    len_low, len_high = low.bbox[3] - low.bbox[1], high.bbox[3] - high.bbox[1]
    # the dataset's GSD: ~51 px at 120 m, ~25 px at 240 m
    assert 46 <= len_low <= 56 and 22 <= len_high <= 28
    assert low.silhouette_pixels > 2.5 * high.silhouette_pixels  # ~4x the area at half the range


def test_occlusion_depends_on_the_view_direction() -> None:
    """A 10 m building just west of the car hides it from the west, not from the east or above."""
    wall = BuildingSpec(Rect(-4.5, 0.0, 0.0, 14.0, 6.0), 10.0, 'flat', 0.0, (0.7,) * 3, (0.5,) * 3)
    r = make_renderer(_trial([_car('sagitar', heading=0.0)], buildings=[wall]), 1.0, [0])
    size, focal = 128, 128 * (120 / 0.09) / 300
    west = r.project(camera_at(-200.0, 0.0, 120.0)).render_slice(0, size, focal)
    east = r.project(camera_at(200.0, 0.0, 120.0)).render_slice(0, size, focal)
    above = r.project(camera_at(0.0, 0.0, 150.0)).render_slice(0, size, focal)
    assert (
        west.occlusion == 'full'
        and west.bbox == FULLY_OCCLUDED_BOX
        and west.visible_fraction < 0.1
    )
    assert east.occlusion == 'none' and above.occlusion == 'none'
    assert (west.mask == MASK_CLASSES['building']).mean() > 0.03


def test_tree_canopy_gives_partial_occlusion_and_consistent_mask_and_bbox() -> None:
    tree = TreeSpec(2.2, 0.0, 3.5, 2.6, 8.0)
    r = make_renderer(_trial([_car('focus', heading=0.0)], trees=[tree]), 1.0, [0])
    size, focal = 128, 128 * (120 / 0.09) / 300
    levels = set()
    for x, y in ((-200, 0), (200, 0), (0, 0), (0, 200), (120, -80)):
        s = r.project(camera_at(float(x), float(y), 120.0)).render_slice(0, size, focal)
        levels.add(s.occlusion)
        target = s.mask == MASK_CLASSES['target']
        assert int(target.sum()) == s.visible_pixels
        assert set(np.unique(s.mask)) <= set(MASK_CLASSES.values())
        if s.occlusion != 'full':
            x0, y0, x1, y1 = s.bbox
            assert 0 <= x0 < x1 <= size and 0 <= y0 < y1 <= size
            ys, xs = np.nonzero(target)
            assert (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1) == s.bbox
        assert s.rgb.shape == (size, size, 3) and s.rgb.dtype == np.uint8
    assert 'partial' in levels and 'none' in levels


def test_occlusion_level_thresholds() -> None:
    assert occlusion_level(1.0, 300) == 'none'
    assert occlusion_level(0.5, 300) == 'partial'
    assert occlusion_level(0.05, 30) == 'full'
    assert occlusion_level(0.5, 2) == 'full'  # too few pixels to localise


def test_trials_are_deterministic_and_targets_do_not_overlap() -> None:
    a = build_trial(3, EnvId('1', 1, 2), CLASS_KEYS)
    b = build_trial(3, EnvId('1', 1, 2), CLASS_KEYS)
    assert a.targets == b.targets and a.lighting == b.lighting
    c = build_trial(4, EnvId('1', 1, 2), CLASS_KEYS)
    assert c.targets != a.targets
    cars = a.targets + a.parked
    for i, p in enumerate(cars):
        for q in cars[i + 1 :]:
            assert not p.rect.overlaps(q.rect)
        for bld in a.subregion.buildings:
            assert not p.rect.overlaps(bld.rect)
    assert [t.class_key for t in a.targets] == list(CLASS_KEYS)
