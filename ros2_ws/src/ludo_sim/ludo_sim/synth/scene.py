"""Procedural scenes: six scenario types, a static subregion, per-trial targets and lighting.

A subregion (region r, subregion s) is static across its trials: ground, buildings and trees
come from a seed derived from (world seed, r, s). Each trial resets the target layout and the
weather, like the real collection: targets are parked *next to* the existing occluders (under
a canopy edge, beside a wall, between trees, or in the open) so occlusion depends strongly on
the view direction. Every random draw comes from ``numpy.random.default_rng`` seeded by a tuple
of integers, so workers reproduce any trial independently and byte-identically.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from ludo_msgs_py.classes import CLASS_KEYS, by_key
from ludo_sim.annotations import MASK_BUILDING, MASK_TREE, MASK_VEHICLE
from ludo_sim.layout import EnvId
from ludo_sim.synth.meshes import WHITE_PAINT, Mesh, building_mesh, tree_meshes, vehicle_mesh

SCENARIO_TYPES = ('factory', 'campus', 'villa', 'village', 'farm', 'woodland')
# Ten regions over the six types; factories, woodland and villas take the larger share (paper).
REGION_SCENARIO: dict[str, str] = {
    '1': 'factory',
    '2': 'woodland',
    '3': 'villa',
    '4': 'campus',
    '5': 'factory',
    '6': 'farm',
    '7': 'woodland',
    '8': 'villa',
    '9': 'village',
    '10': 'factory',
    'k': 'open',
}
# How a target is parked relative to the occluders (probabilities per target).
PLACEMENTS = {
    'tree_edge': 0.28,
    'under_canopy': 0.10,
    'wall': 0.20,
    'between_trees': 0.10,
    'open': 0.32,
}


def stable_seed(*parts: object) -> list[int]:
    """Seed words for default_rng from any tuple of names/numbers (stable across processes)."""
    digest = hashlib.sha256('/'.join(map(str, parts)).encode()).digest()
    return [int.from_bytes(digest[i : i + 4], 'little') for i in range(0, 16, 4)]


@dataclass(frozen=True)
class Scenario:
    name: str
    ground: tuple[tuple[float, float, float], ...]  # base, secondary, paving colours (0..1 RGB)
    leaf: tuple[float, float, float]
    walls: tuple[tuple[float, float, float], ...]
    roofs: tuple[tuple[float, float, float], ...]
    core_trees: tuple[int, int]  # trees within the central 70 x 70 m (min, max)
    core_buildings: tuple[int, int]
    outer_trees: tuple[int, int]  # clutter further out (seen in panoramas and far slices)
    outer_buildings: tuple[int, int]
    building_size: tuple[float, float]  # footprint side range (m)
    building_height: tuple[float, float]
    gable: float  # share of gable roofs
    parked_cars: tuple[int, int]


SCENARIOS: dict[str, Scenario] = {
    'factory': Scenario(
        'factory',
        ((0.55, 0.55, 0.53), (0.36, 0.36, 0.37), (0.62, 0.61, 0.58)),
        (0.20, 0.36, 0.16),
        ((0.70, 0.72, 0.74), (0.62, 0.60, 0.57), (0.78, 0.78, 0.76)),
        ((0.35, 0.48, 0.62), (0.60, 0.62, 0.64), (0.50, 0.30, 0.25)),
        (6, 9),
        (2, 3),
        (10, 18),
        (5, 9),
        (9.0, 26.0),
        (6.0, 12.0),
        0.1,
        (3, 7),
    ),
    'campus': Scenario(
        'campus',
        ((0.33, 0.47, 0.22), (0.40, 0.52, 0.27), (0.66, 0.64, 0.60)),
        (0.18, 0.38, 0.15),
        ((0.80, 0.76, 0.68), (0.70, 0.42, 0.34), (0.85, 0.85, 0.82)),
        ((0.55, 0.55, 0.56), (0.65, 0.32, 0.25), (0.40, 0.42, 0.45)),
        (8, 12),
        (1, 2),
        (20, 30),
        (4, 7),
        (12.0, 30.0),
        (8.0, 18.0),
        0.2,
        (2, 5),
    ),
    'villa': Scenario(
        'villa',
        ((0.30, 0.46, 0.20), (0.36, 0.50, 0.24), (0.70, 0.66, 0.60)),
        (0.16, 0.34, 0.12),
        ((0.88, 0.84, 0.76), (0.80, 0.70, 0.58), (0.92, 0.92, 0.90)),
        ((0.58, 0.24, 0.18), (0.42, 0.26, 0.20), (0.30, 0.30, 0.34)),
        (9, 13),
        (2, 3),
        (25, 35),
        (6, 10),
        (9.0, 15.0),
        (6.0, 9.0),
        0.8,
        (1, 4),
    ),
    'village': Scenario(
        'village',
        ((0.52, 0.44, 0.32), (0.40, 0.44, 0.26), (0.60, 0.56, 0.48)),
        (0.20, 0.35, 0.14),
        ((0.72, 0.68, 0.62), (0.62, 0.55, 0.48), (0.80, 0.78, 0.74)),
        ((0.38, 0.38, 0.40), (0.50, 0.28, 0.20), (0.30, 0.32, 0.36)),
        (7, 11),
        (2, 4),
        (20, 30),
        (8, 14),
        (7.0, 12.0),
        (4.0, 7.5),
        0.7,
        (1, 3),
    ),
    'farm': Scenario(
        'farm',
        ((0.46, 0.50, 0.26), (0.62, 0.56, 0.32), (0.56, 0.48, 0.36)),
        (0.20, 0.38, 0.14),
        ((0.66, 0.64, 0.60), (0.58, 0.40, 0.30), (0.74, 0.74, 0.72)),
        ((0.45, 0.47, 0.50), (0.58, 0.30, 0.22), (0.62, 0.62, 0.64)),
        (6, 9),
        (1, 2),
        (8, 15),
        (2, 4),
        (8.0, 16.0),
        (4.0, 7.0),
        0.6,
        (0, 2),
    ),
    'woodland': Scenario(
        'woodland',
        ((0.22, 0.30, 0.14), (0.30, 0.28, 0.18), (0.48, 0.42, 0.32)),
        (0.13, 0.28, 0.10),
        ((0.70, 0.66, 0.60), (0.60, 0.56, 0.50), (0.75, 0.75, 0.72)),
        ((0.35, 0.30, 0.26), (0.42, 0.42, 0.44), (0.30, 0.34, 0.30)),
        (13, 18),
        (0, 1),
        (60, 90),
        (0, 2),
        (7.0, 11.0),
        (4.0, 6.0),
        0.6,
        (0, 2),
    ),
    'open': Scenario(
        'open',
        ((0.52, 0.52, 0.50), (0.46, 0.50, 0.34), (0.58, 0.57, 0.54)),
        (0.2, 0.36, 0.15),
        ((0.7, 0.7, 0.7),),
        ((0.5, 0.5, 0.5),),
        (0, 0),
        (0, 0),
        (0, 0),
        (0, 0),
        (10.0, 10.0),
        (5.0, 5.0),
        0.0,
        (0, 0),
    ),
}
PAINTS = (
    (0.08, 0.08, 0.09),
    (0.45, 0.46, 0.48),
    (0.62, 0.63, 0.65),
    (0.55, 0.08, 0.07),
    (0.10, 0.20, 0.45),
    (0.75, 0.72, 0.60),
    (0.20, 0.30, 0.22),
)


def scenario_of(region: str) -> Scenario:
    """The scenario type of a region folder (regions past 10 cycle through the six types)."""
    if region in REGION_SCENARIO:
        return SCENARIOS[REGION_SCENARIO[region]]
    if region.isdigit():
        return SCENARIOS[SCENARIO_TYPES[(int(region) - 1) % len(SCENARIO_TYPES)]]
    return SCENARIOS['open']


# ---------------------------------------------------------------------------------------------
# Footprints (2-D) for placement without interpenetration


@dataclass(frozen=True)
class Rect:
    x: float
    y: float
    heading: float  # compass degrees of the local +x (length) axis
    length: float
    width: float

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        h = math.radians(self.heading)
        return np.array([math.sin(h), math.cos(h)]), np.array([-math.cos(h), math.sin(h)])

    def distance_to_point(self, px: float, py: float) -> float:
        ax, ay = self.axes()
        d = np.array([px - self.x, py - self.y])
        u, v = abs(d @ ax) - self.length / 2, abs(d @ ay) - self.width / 2
        return math.hypot(max(u, 0.0), max(v, 0.0)) + min(max(u, v), 0.0)

    def corners(self) -> np.ndarray:
        ax, ay = self.axes()
        c = np.array([self.x, self.y])
        hl, hw = self.length / 2, self.width / 2
        return np.array(
            [
                c + ax * hl + ay * hw,
                c - ax * hl + ay * hw,
                c - ax * hl - ay * hw,
                c + ax * hl - ay * hw,
            ]
        )

    def overlaps(self, other: Rect, margin: float = 0.0) -> bool:
        """Separating-axis test of two oriented rectangles grown by ``margin``."""
        a, b = self.corners(), other.corners()
        for axis in (*self.axes(), *other.axes()):
            pa, pb = a @ axis, b @ axis
            if pa.max() + margin < pb.min() or pb.max() + margin < pa.min():
                return False
        return True


@dataclass(frozen=True)
class TreeSpec:
    x: float
    y: float
    radius: float  # canopy radius (m)
    base: float  # canopy bottom height (m)
    top: float  # canopy top height (m)

    @property
    def trunk(self) -> float:
        return 0.18 + 0.03 * self.radius + 0.15


@dataclass(frozen=True)
class BuildingSpec:
    rect: Rect
    height: float
    roof: str
    roof_height: float
    wall: tuple[float, float, float]
    roof_colour: tuple[float, float, float]


@dataclass(frozen=True)
class VehicleSpec:
    class_key: str
    x: float
    y: float
    heading: float
    paint: tuple[float, float, float]
    target_id: int | None  # None: a parked non-target vehicle
    placement: str = 'open'

    @property
    def rect(self) -> Rect:
        c = by_key(self.class_key)
        return Rect(self.x, self.y, self.heading, c.length_m, c.width_m)


@dataclass
class Subregion:
    region: str
    sub: int
    scenario: Scenario
    trees: list[TreeSpec]
    buildings: list[BuildingSpec]
    ground_seed: list[int]


@dataclass(frozen=True)
class Lighting:
    sun_azimuth: float  # compass degrees towards the sun
    sun_elevation: float  # degrees above the horizon
    ambient: float  # sky light share (0..1)
    direct: float  # sun light share
    tint: tuple[float, float, float]
    haze_colour: tuple[float, float, float]
    visibility: float  # metres at which haze reaches 1 - 1/e
    exposure: float

    @property
    def sun_vector(self) -> np.ndarray:
        a, e = math.radians(self.sun_azimuth), math.radians(self.sun_elevation)
        return np.array([math.cos(e) * math.sin(a), math.cos(e) * math.cos(a), math.sin(e)])


@dataclass
class Trial:
    env: EnvId
    subregion: Subregion
    targets: list[VehicleSpec]
    parked: list[VehicleSpec]
    lighting: Lighting
    vehicles: str = 'plain'  # a presets.VEHICLE_MODELS model (``--vehicles``)


CORE = 35.0  # targets live within +-CORE m of the subregion centre
TARGET_HALF = 30.0  # and their centres within +-TARGET_HALF m


CANOPY_RADIUS = (2.0, 6.0)  # m, the first generator's trees (presets.OCCLUDERS)


def build_subregion(
    seed: int, region: str, sub: int, canopy_radius: tuple[float, float] = CANOPY_RADIUS
) -> Subregion:
    sc = scenario_of(region)
    rng = np.random.default_rng(stable_seed('subregion', seed, region, sub))
    trees: list[TreeSpec] = []
    buildings: list[BuildingSpec] = []

    def free_for_building(rect: Rect) -> bool:
        if any(rect.overlaps(b.rect, 3.0) for b in buildings):
            return False
        return all(rect.distance_to_point(t.x, t.y) > t.radius * 0.8 + 0.5 for t in trees)

    def add_buildings(n: int, lo: float, hi: float) -> None:
        for _ in range(n):
            for _attempt in range(40):
                length = rng.uniform(*sc.building_size)
                width = rng.uniform(sc.building_size[0], max(sc.building_size[0], length * 0.8))
                r = math.hypot(length, width) / 2
                x, y = rng.uniform(lo, hi, size=2) * rng.choice([-1, 1], size=2)
                if max(abs(x), abs(y)) < lo or max(abs(x), abs(y)) > hi + r:
                    continue
                heading = float(rng.choice([0.0, 90.0]) + rng.normal(0, 8))
                rect = Rect(float(x), float(y), heading, length, width)
                if not free_for_building(rect):
                    continue
                gable = rng.random() < sc.gable
                buildings.append(
                    BuildingSpec(
                        rect,
                        float(rng.uniform(*sc.building_height)),
                        'gable' if gable else 'flat',
                        float(rng.uniform(1.5, 3.5)) if gable else 0.0,
                        tuple(sc.walls[int(rng.integers(len(sc.walls)))]),
                        tuple(sc.roofs[int(rng.integers(len(sc.roofs)))]),
                    )
                )
                break

    def add_trees(n: int, lo: float, hi: float) -> None:
        for _ in range(n):
            for _attempt in range(40):
                x, y = (float(v) for v in rng.uniform(-hi, hi, size=2))
                if max(abs(x), abs(y)) < lo:
                    continue
                radius = float(rng.uniform(*canopy_radius))
                if any(b.rect.distance_to_point(x, y) < radius + 0.5 for b in buildings):
                    continue
                if any(math.hypot(t.x - x, t.y - y) < 0.8 * (t.radius + radius) for t in trees):
                    continue
                base = float(rng.uniform(2.4, 4.0))
                top = base + float(rng.uniform(1.2, 1.9)) * radius
                trees.append(TreeSpec(x, y, radius, base, top))
                break

    add_buildings(int(rng.integers(sc.core_buildings[0], sc.core_buildings[1] + 1)), 8.0, CORE - 5)
    add_trees(int(rng.integers(sc.core_trees[0], sc.core_trees[1] + 1)), 0.0, CORE)
    add_buildings(
        int(rng.integers(sc.outer_buildings[0], sc.outer_buildings[1] + 1)), CORE + 8, 120.0
    )
    add_trees(int(rng.integers(sc.outer_trees[0], sc.outer_trees[1] + 1)), CORE + 3, 120.0)
    return Subregion(region, sub, sc, trees, buildings, stable_seed('ground', seed, region, sub))


def _lighting(rng: np.random.Generator, open_area: bool) -> Lighting:
    overcast = rng.random() < 0.25
    elevation = float(rng.uniform(25, 75))
    ambient = float(rng.uniform(0.55, 0.75) if overcast else rng.uniform(0.32, 0.5))
    direct = float((1.0 - ambient) * (0.35 if overcast else 1.0))
    warm = float(rng.uniform(-0.06, 0.08))
    haze = (
        0.72 + rng.uniform(-0.05, 0.05),
        0.76 + rng.uniform(-0.05, 0.05),
        0.82 + rng.uniform(-0.05, 0.08),
    )
    return Lighting(
        float(rng.uniform(0, 360)),
        elevation,
        ambient,
        direct,
        (1.0 + warm, 1.0, 1.0 - warm),
        tuple(float(h) for h in haze),
        float(rng.uniform(900, 2500) if not open_area else rng.uniform(2000, 4000)),
        float(rng.uniform(0.9, 1.1)),
    )


def build_trial(
    seed: int,
    env: EnvId,
    classes: tuple[str, ...],
    parked_cars: bool = True,
    canopy_radius: tuple[float, float] = CANOPY_RADIUS,
    vehicles: str = 'plain',
) -> Trial:
    """Targets of one trial (``classes[i]`` is target i) parked near the subregion's occluders.

    Over 80 lines: the six scenario types of a trial, one block each.
    """
    sub = build_subregion(seed, env.region, env.subregion, canopy_radius)
    rng = np.random.default_rng(stable_seed('trial', seed, env.region, env.subregion, env.trial))
    open_area = env.is_open_area or not sub.trees and not sub.buildings
    placed: list[VehicleSpec] = []

    def collides(rect: Rect, margin: float, limit: float = TARGET_HALF) -> bool:
        if max(abs(rect.x), abs(rect.y)) > limit:
            return True
        if any(rect.overlaps(v.rect, margin) for v in placed):
            return True
        if any(rect.overlaps(b.rect, 0.5) for b in sub.buildings):
            return True
        return any(rect.distance_to_point(t.x, t.y) < t.trunk + 0.2 for t in sub.trees)

    used_trees: set[int] = set()
    kinds = list(PLACEMENTS)
    probs = np.array([PLACEMENTS[k] for k in kinds])
    for tid, key in enumerate(classes):
        c = by_key(key)
        spec = None
        kind = 'open' if open_area else str(rng.choice(kinds, p=probs))
        for _attempt in range(60):
            heading = float(rng.uniform(0, 360))
            chosen_tree = None
            if kind in ('tree_edge', 'under_canopy', 'between_trees') and sub.trees:
                near = [
                    i
                    for i, t in enumerate(sub.trees)
                    if max(abs(t.x), abs(t.y)) < TARGET_HALF - 2
                    and i not in used_trees
                    and (kind != 'under_canopy' or t.radius > 3.5)
                ]
                if not near:
                    kind = 'wall' if sub.buildings else 'open'
                    continue
                i = int(rng.choice(near))
                t = sub.trees[i]
                a = rng.uniform(0, 2 * math.pi)
                if kind == 'under_canopy':
                    d = t.trunk + c.width_m / 2 + rng.uniform(0.2, 0.8)
                    heading = (
                        math.degrees(a) + 90.0 + rng.normal(0, 10)
                    ) % 360  # broadside to the trunk
                elif kind == 'tree_edge':
                    d = rng.uniform(0.45, 1.0) * t.radius + c.length_m * 0.3
                else:  # between two trees: next to this one, towards its nearest neighbour
                    others = sorted(
                        (math.hypot(o.x - t.x, o.y - t.y), j)
                        for j, o in enumerate(sub.trees)
                        if j != i
                    )
                    if not others or others[0][0] > 14:
                        kind = 'tree_edge'
                        continue
                    o = sub.trees[others[0][1]]
                    a = math.atan2(o.y - t.y, o.x - t.x) + rng.normal(0, 0.2)
                    d = others[0][0] / 2
                x, y = t.x + d * math.cos(a), t.y + d * math.sin(a)
                chosen_tree = i
            elif kind == 'wall' and sub.buildings:
                near = [
                    i
                    for i, b in enumerate(sub.buildings)
                    if b.rect.distance_to_point(0, 0) < TARGET_HALF
                ]
                if not near:
                    kind = 'tree_edge' if sub.trees else 'open'
                    continue
                i = int(rng.choice(near))
                b = sub.buildings[i]
                ax, ay = b.rect.axes()
                side = int(rng.integers(4))
                gap = rng.uniform(0.6, 2.2)
                if side < 2:  # along a long wall
                    s = 1 if side == 0 else -1
                    off = rng.uniform(-0.4, 0.4) * b.rect.length
                    p = (
                        np.array([b.rect.x, b.rect.y])
                        + ax * off
                        + ay * s * (b.rect.width / 2 + gap + c.width_m / 2)
                    )
                    heading = (b.rect.heading + (0 if rng.random() < 0.5 else 180)) % 360
                else:  # beside a short wall
                    s = 1 if side == 2 else -1
                    off = rng.uniform(-0.4, 0.4) * b.rect.width
                    p = (
                        np.array([b.rect.x, b.rect.y])
                        + ay * off
                        + ax * s * (b.rect.length / 2 + gap + c.width_m / 2)
                    )
                    heading = (b.rect.heading + 90 + (0 if rng.random() < 0.5 else 180)) % 360
                x, y = float(p[0]), float(p[1])
            else:
                kind = 'open'
                x, y = (float(v) for v in rng.uniform(-TARGET_HALF, TARGET_HALF, size=2))
                if any(math.hypot(t.x - x, t.y - y) < t.radius + 4 for t in sub.trees) or any(
                    b.rect.distance_to_point(x, y) < 8 for b in sub.buildings
                ):
                    continue
            cand = VehicleSpec(key, float(x), float(y), float(heading), WHITE_PAINT, tid, kind)
            if collides(cand.rect, 1.5):
                continue
            spec = cand
            if chosen_tree is not None:
                used_trees.add(chosen_tree)
            break
        if spec is None:  # crowded: anywhere free in the core
            for _attempt in range(500):
                x, y = (float(v) for v in rng.uniform(-TARGET_HALF, TARGET_HALF, size=2))
                cand = VehicleSpec(key, x, y, float(rng.uniform(0, 360)), WHITE_PAINT, tid, 'open')
                if not collides(cand.rect, 1.0):
                    spec = cand
                    break
        if spec is None:
            raise ValueError(f'trial {env}: cannot place target {tid} ({key}) without overlap')
        placed.append(spec)

    parked: list[VehicleSpec] = []
    if parked_cars and not open_area:
        sc = sub.scenario
        for _ in range(int(rng.integers(sc.parked_cars[0], sc.parked_cars[1] + 1))):
            for _attempt in range(30):
                key = str(rng.choice(CLASS_KEYS))
                r = rng.uniform(12, 80)
                a = rng.uniform(0, 2 * math.pi)
                paint = PAINTS[int(rng.integers(len(PAINTS)))]
                cand = VehicleSpec(
                    key,
                    float(r * math.cos(a)),
                    float(r * math.sin(a)),
                    float(rng.uniform(0, 360)),
                    paint,
                    None,
                    'parked',
                )
                if collides(cand.rect, 2.0, limit=120.0):
                    continue
                parked.append(cand)
                placed.append(cand)
                break
    targets = [v for v in placed if v.target_id is not None]
    return Trial(env, sub, targets, parked, _lighting(rng, open_area), vehicles)


# ---------------------------------------------------------------------------------------------
# Ground texture

WORLD_NOISE_EXTENT = 2048.0  # metres: large-scale ground noise lives on fixed world grids


def _world_noise(seed: list[int], cell: float, extent: float, res: float) -> np.ndarray:
    """Smooth noise in 0..1 defined on a fixed world grid of ``cell`` metres, sampled over
    +-extent/2 m at ``res`` m/px: textures of any extent/resolution agree where they overlap."""
    n_cells = int(WORLD_NOISE_EXTENT / cell) + 4
    field = (
        np.random.default_rng(seed + [int(cell * 100)])
        .random((n_cells, n_cells))
        .astype(np.float32)
    )
    n = int(round(extent / res))
    # output pixel u -> world x = -extent/2 + (u + 0.5) res -> cell index (x + W/2) / cell - 0.5
    scale = res / cell
    shift = (WORLD_NOISE_EXTENT / 2 - extent / 2 + 0.5 * res) / cell - 0.5
    m = np.array([[scale, 0, shift], [0, scale, shift]], np.float64)
    return cv2.warpAffine(
        field,
        m,
        (n, n),
        flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REFLECT,
    )


def _pixel_noise(rng: np.random.Generator, n: int, period_px: float) -> np.ndarray:
    cells = max(4, int(n / max(period_px, 1.0)))
    small = rng.random((cells, cells)).astype(np.float32)
    return cv2.resize(small, (n, n), interpolation=cv2.INTER_LINEAR)


def _paved(
    sub: Subregion,
    layout: np.random.Generator,
    n: int,
    to_px: Callable[[float, float], tuple[int, int]],
    res: float,
) -> np.ndarray:
    """The paved parts of the ground (n x n uint8, 255 = paved): straight roads or tracks
    (drawn from ``layout``), a factory's concrete yard, campus/villa paths, building plinths."""
    sc = sub.scenario
    paved = np.zeros((n, n), np.uint8)
    width = {
        'factory': 9.0,
        'campus': 7.0,
        'villa': 6.0,
        'village': 4.5,
        'farm': 4.0,
        'woodland': 3.5,
        'open': 0.0,
    }[sc.name]
    far = WORLD_NOISE_EXTENT
    # straight roads / tracks, avoiding the very centre
    for _ in range(int(layout.integers(1, 3))):
        off = float(layout.uniform(25, 60)) * float(layout.choice([-1, 1]))
        horizontal = layout.random() < 0.5
        if width <= 0:
            continue
        a, b = ((-far, off), (far, off)) if horizontal else ((off, -far), (off, far))
        cv2.line(paved, to_px(*a), to_px(*b), 255, max(1, int(round(width / res))))
    if sc.name == 'factory':  # concrete yard around the centre
        cv2.rectangle(paved, to_px(-45, 45), to_px(45, -45), 255, -1)
    if sc.name in ('campus', 'villa'):
        for bld in sub.buildings[:6]:
            cv2.line(
                paved,
                to_px(bld.rect.x, bld.rect.y),
                to_px(0, bld.rect.y),
                255,
                max(1, int(round(2.5 / res))),
            )
    for bld in sub.buildings:  # building plinths
        pts = np.array([to_px(*p) for p in bld.rect.corners()], np.int32)
        cv2.fillConvexPoly(paved, pts, 255)
    return paved


def ground_texture(sub: Subregion, extent: float, res: float) -> np.ndarray:
    """Unlit ground albedo (H x W x 3 float32, 0..1) covering +-extent/2 m, north up.

    Roads, paving and the noise coarser than ~2 m are defined in world coordinates, so the
    fine slice texture and the wide panorama texture show the same ground.

    The arithmetic runs in place on a few buffers: a slice texture is 2560 x 2560 x 3 floats,
    and each fresh temporary of that size costs more in page faults than its arithmetic (the
    first texture of a process took 4-9 s with one temporary per operation, 0.7 s warm). The
    operations and their order are those of the plain expressions, so the bytes are the same.
    """
    seed = list(sub.ground_seed)
    layout = np.random.default_rng(seed + [1])  # road layout: independent of extent/res
    detail = np.random.default_rng(seed + [2, int(extent), int(res * 1000)])
    n = int(round(extent / res))
    sc = sub.scenario
    base, second, paving = (np.array(c, dtype=np.float32) for c in sc.ground)
    # blend = clip(noise * 1.6 - 0.3, 0, 1); tex = base * (1 - blend) + second * blend
    blend = _world_noise(seed, 40.0, extent, res)
    blend *= 1.6
    blend -= 0.3
    np.clip(blend, 0, 1, out=blend)
    tex = np.multiply(1 - blend[..., None], base)
    tex += second * blend[..., None]
    del blend
    # fine = (noise - 0.5) * 0.22 [+ (pixel noise - 0.5) * 0.12]; tex *= 1 + fine
    fine = _world_noise(seed, 6.0, extent, res)
    fine -= 0.5
    fine *= 0.22
    if res < 1.0:  # sub-metre grain only where a slice can resolve it
        grain = _pixel_noise(detail, n, 1.0 / res)
        grain -= 0.5
        grain *= 0.12
        fine += grain
        del grain
    tex *= (1.0 + fine)[..., None]

    def to_px(x: float, y: float) -> tuple[int, int]:
        return int(round((x + extent / 2) / res)), int(round((extent / 2 - y) / res))

    paved = _paved(sub, layout, n, to_px, res)
    mask = cv2.GaussianBlur(paved, (0, 0), max(0.6 / res, 0.5)).astype(np.float32)
    mask /= 255.0
    # tex = tex * (1 - mask) + paving * (1 + fine * 0.5) * mask
    fine *= 0.5
    fine += 1.0
    pave_tex = np.multiply(paving, fine[..., None])
    del fine
    unpaved = 1 - mask
    tex *= unpaved[..., None]
    pave_tex *= mask[..., None]
    tex += pave_tex
    del pave_tex, mask
    # crop rows (1.6 m period) outside the paved parts; their mean when unresolved
    if sc.name == 'farm':
        if res <= 0.5:
            y = extent / 2 - (np.arange(n, dtype=np.float32)[:, None] + 0.5) * res
            rows = (0.5 + 0.5 * np.sin(y * 2 * math.pi / 1.6)).astype(np.float32)
        else:
            rows = np.float32(0.5)
        tex *= 1 - 0.18 * rows * unpaved[..., None]
    if sc.name == 'factory' and res <= 0.5:  # painted parking lines
        for k in range(-6, 7):
            cv2.line(
                tex,
                to_px(-40, k * 6.0),
                to_px(-30, k * 6.0),
                (0.85, 0.85, 0.8),
                max(1, int(0.15 / res)),
            )
    if sc.name == 'woodland':  # dark leaf litter under the canopy belt
        litter = _world_noise(seed, 10.0, extent, res)
        litter *= 2
        litter -= 0.6
        np.clip(litter, 0, 1, out=litter)
        tex *= 1 - 0.35 * litter[..., None]
    np.clip(tex, 0, 1, out=tex)
    return tex


# ---------------------------------------------------------------------------------------------
# Flattened scene arrays for the renderer


@dataclass
class SceneArrays:
    """All faces of a trial, in object-major draw order, with per-face lookup tables.

    Face ``f`` is written as ``f + FIRST_FACE_ID`` in the renderer's id buffer; id 0 is bare
    ground and id 1 is ground in a cast shadow.
    """

    verts: np.ndarray  # (N, 3)
    face_verts: list[np.ndarray]  # vertex indices per face
    face_pad: np.ndarray  # (F, K) indices, padded by repeating the last one
    face_normal: np.ndarray  # (F, 3)
    face_point: np.ndarray  # (F, 3) a point on the face (its centroid)
    face_obj: np.ndarray  # (F,) object index
    face_rgb: np.ndarray  # (F, 3) uint8 lit colour
    face_ir: np.ndarray  # (F,) uint8 infrared level
    obj_class: np.ndarray  # (O,) mask class id
    obj_target: np.ndarray  # (O,) target id or -1
    obj_centre: np.ndarray  # (O, 3) depth-sort point
    shadow_polys: list[np.ndarray]  # ground polygons (M, 3) in cast shadow
    target_obj: dict[int, int]  # target id -> object index
    target_centre: dict[int, np.ndarray]
    shadow_factor: float
    lighting: Lighting = field(repr=False, default=None)  # type: ignore[assignment]
    # (O, 2) canopy blob radii (horizontal, vertical) in m; 0 for every other object
    obj_foliage: np.ndarray | None = field(repr=False, default=None)


FIRST_FACE_ID = 2


def _light(albedo: np.ndarray, normals: np.ndarray, lt: Lighting) -> np.ndarray:
    lam = np.clip(normals @ lt.sun_vector, 0, None)
    sky = 0.75 + 0.25 * normals[:, 2]  # faces turned to the sky get more ambient light
    shade = (lt.ambient * sky + lt.direct * lam)[:, None] * np.array(lt.tint) * lt.exposure
    return np.clip(albedo * shade * 255.0 * 1.12, 0, 255).astype(np.uint8)


def trial_meshes(trial: Trial) -> list[tuple[Mesh, int, int]]:
    """(mesh placed in ENU, mask class, target id or -1) per depth-sorted object."""
    out: list[tuple[Mesh, int, int]] = []
    sub = trial.subregion
    rng = np.random.default_rng(sub.ground_seed[:2] + [7])
    for t in sub.trees:
        for m in tree_meshes(rng, t.x, t.y, t.radius, t.base, t.top, sub.scenario.leaf):
            out.append((m, MASK_TREE, -1))
    for b in sub.buildings:
        m = building_mesh(
            b.rect.length, b.rect.width, b.height, b.wall, b.roof_colour, b.roof, b.roof_height
        )
        out.append((m.transformed(b.rect.heading, b.rect.x, b.rect.y), MASK_BUILDING, -1))
    detailed = trial.vehicles == 'detailed'
    for v in trial.targets + trial.parked:
        m = vehicle_mesh(v.class_key, v.paint, detailed=detailed).transformed(v.heading, v.x, v.y)
        out.append((m, MASK_VEHICLE, -1 if v.target_id is None else v.target_id))
    return out


def build_arrays(trial: Trial) -> SceneArrays:
    lt = trial.lighting
    sun = lt.sun_vector
    verts, face_verts, normals, albedo, face_obj = [], [], [], [], []
    obj_class, obj_target, obj_centre, shadows, foliage = [], [], [], [], []
    target_obj, target_centre = {}, {}
    base = 0
    for o, (mesh, cls, tid) in enumerate(trial_meshes(trial)):
        v = mesh.vertex_array()
        verts.append(v)
        face_verts.extend(f + base for f in mesh.faces)
        normals.extend(mesh.normals)
        albedo.extend(mesh.albedo)
        face_obj.extend([o] * len(mesh.faces))
        obj_class.append(cls)
        obj_target.append(tid)
        foliage.append(mesh.foliage or (0.0, 0.0))
        lo, hi = v.min(axis=0), v.max(axis=0)
        obj_centre.append((lo + hi) / 2)
        if tid >= 0:
            target_obj[tid] = o
            target_centre[tid] = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] / 2])
        for s in mesh.shadow_sets:
            p = v[s]
            ground = p[:, :2] - (p[:, 2:3] / sun[2]) * sun[None, :2]
            hull = cv2.convexHull(ground.astype(np.float32)).reshape(-1, 2).astype(np.float64)
            if len(hull) >= 3:
                shadows.append(np.column_stack([hull, np.full(len(hull), 0.02)]))
        base += len(v)
    all_verts = np.concatenate(verts)
    k = max(len(f) for f in face_verts)
    pad = np.array(
        [np.concatenate([f, np.full(k - len(f), f[-1])]) for f in face_verts], dtype=np.int64
    )
    normals_a = np.array(normals)
    face_point = np.array([all_verts[f].mean(axis=0) for f in face_verts])
    albedo_a = np.array(albedo)
    rgb = _light(albedo_a, normals_a, lt)
    obj_class_a = np.array(obj_class, dtype=np.uint8)
    fo = np.array(face_obj, dtype=np.int64)
    lum = albedo_a.mean(axis=1) * (0.5 + 0.5 * np.clip(normals_a @ sun, 0, None))
    ir_base = np.select(
        [obj_class_a[fo] == MASK_VEHICLE, obj_class_a[fo] == MASK_TREE],
        [150 + 90 * lum, 70 + 40 * lum],
        110 + 80 * lum,
    )
    shadow_factor = lt.ambient / (
        lt.ambient + lt.direct * math.sin(math.radians(lt.sun_elevation))
    )
    return SceneArrays(
        all_verts,
        face_verts,
        pad,
        normals_a,
        face_point,
        fo,
        rgb,
        np.clip(ir_base, 0, 255).astype(np.uint8),
        obj_class_a,
        np.array(obj_target),
        np.array(obj_centre),
        shadows,
        target_obj,
        target_centre,
        shadow_factor,
        lt,
        np.array(foliage, dtype=np.float64).reshape(-1, 2),
    )


def lit_ground(tex: np.ndarray, lt: Lighting) -> np.ndarray:
    """Ground albedo lit by the trial's sun and sky (uint8 RGB)."""
    shade = (lt.ambient + lt.direct * math.sin(math.radians(lt.sun_elevation))) * lt.exposure
    out = tex * (np.array(lt.tint, dtype=np.float32) * shade * 255.0 * 1.12)
    return np.clip(out, 0, 255, out=out).astype(np.uint8)
