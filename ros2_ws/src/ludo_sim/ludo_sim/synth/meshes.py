"""Small polyhedral meshes of the synthetic world: the ten vehicle classes, trees, buildings.

Every mesh is a list of convex parts in *bottom-up draw order* plus coplanar decals (windows,
wheel arches, sunroofs, the open pickup bed). The renderer is a painter's rasteriser: with
back-face culling the front faces of one convex part never overlap, a part resting on top of
an earlier one can only cover it from a camera above (every LUDO viewpoint is >= 120 m up),
and a decal is drawn right after its part and culled with its parent face's normal. So a
mesh's stored face order is a correct draw order for every viewpoint above it.

Vehicle frame: x forward (front bumper at +L/2), y left, z up, origin on the ground under the
body centre. Shapes are parametrised per class (``VEHICLE_SHAPES``) from the spec-sheet
L x W x H in ``ludo_msgs_py.classes``: SUVs a tall two-box body with a steep rear hatch,
sedans a lower three-box body with a trunk step, pickups a cab plus an open bed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ludo_msgs_py.classes import CLASSES, VehicleClass, by_key

WHITE_PAINT = (0.90, 0.90, 0.88)
GLASS = (0.10, 0.12, 0.15)
TYRE = (0.06, 0.06, 0.06)
TRIM = (0.25, 0.25, 0.26)


@dataclass
class Mesh:
    """Faces in draw order; each face has an albedo (linear 0..1 RGB) and an outward normal."""

    verts: list[np.ndarray] = field(default_factory=list)  # (n, 3) blocks, concatenated lazily
    faces: list[np.ndarray] = field(default_factory=list)  # global vertex indices per face
    albedo: list[tuple[float, float, float]] = field(default_factory=list)
    normals: list[np.ndarray] = field(default_factory=list)
    # vertex indices of each convex part
    shadow_sets: list[np.ndarray] = field(default_factory=list)
    _count: int = 0
    # a canopy blob: its (horizontal, vertical) radii in m, for porous foliage (render.py)
    foliage: tuple[float, float] | None = None

    # -- building -------------------------------------------------------------------------
    def _add_verts(self, v: np.ndarray) -> int:
        base = self._count
        self.verts.append(np.asarray(v, dtype=np.float64).reshape(-1, 3))
        self._count += len(self.verts[-1])
        return base

    def add_part(
        self, verts: np.ndarray, faces: list[list[int]], albedo, shadow: bool = True
    ) -> list[int]:
        """A convex part; normals are oriented away from the part centroid (no winding rules).

        Faces are planar convex polygons whose first three vertices are not collinear.
        """
        verts = np.asarray(verts, dtype=np.float64)
        base = self._add_verts(verts)
        centre = verts.mean(axis=0)
        tri = np.array([f[:3] for f in faces])
        normals = np.cross(
            verts[tri[:, 1]] - verts[tri[:, 0]], verts[tri[:, 2]] - verts[tri[:, 0]]
        )
        length = np.linalg.norm(normals, axis=1)
        if (length < 1e-12).any():
            raise ValueError(f'degenerate face in part with vertices {verts.tolist()}')
        normals /= length[:, None]
        centroids = np.array([verts[f].mean(axis=0) for f in faces])
        flip = ((centroids - centre) * normals).sum(axis=1) < 0
        normals[flip] *= -1
        ids = []
        for n, f in enumerate(faces):
            colour = albedo[n] if isinstance(albedo, list) else albedo
            ids.append(self._add_face(np.asarray(f) + base, colour, normals[n]))
        if shadow:
            self.shadow_sets.append(np.arange(base, base + len(verts)))
        return ids

    def _add_face(self, idx: np.ndarray, colour, normal: np.ndarray) -> int:
        self.faces.append(np.asarray(idx, dtype=np.int64))
        self.albedo.append(tuple(float(c) for c in colour))
        self.normals.append(np.asarray(normal, dtype=np.float64))
        return len(self.faces) - 1

    def face_points(self, face_id: int) -> np.ndarray:
        return self.vertex_array()[self.faces[face_id]]

    def add_decal(self, parent_face: int, pts: np.ndarray, colour) -> int:
        """A coplanar polygon drawn over ``parent_face`` and culled with it."""
        base = self._add_verts(pts)
        return self._add_face(np.arange(base, base + len(pts)), colour, self.normals[parent_face])

    def inset_decal(self, parent_face: int, scale: float, colour) -> int:
        pts = self.face_points(parent_face)
        c = pts.mean(axis=0)
        return self.add_decal(parent_face, c + scale * (pts - c), colour)

    def vertex_array(self) -> np.ndarray:
        if len(self.verts) > 1:
            self.verts = [np.concatenate(self.verts)]
        return self.verts[0] if self.verts else np.zeros((0, 3))

    def extend(self, other: Mesh) -> None:
        base = self._count
        self._add_verts(other.vertex_array())
        for f, a, n in zip(other.faces, other.albedo, other.normals):
            self._add_face(f + base, a, n)
        self.shadow_sets.extend(s + base for s in other.shadow_sets)

    def transformed(self, heading_deg: float, x: float, y: float, z: float = 0.0) -> Mesh:
        """Copy placed in ENU:
        rotated so local +x points at compass ``heading_deg``, then moved."""
        h = math.radians(heading_deg)
        fwd = np.array([math.sin(h), math.cos(h), 0.0])  # local +x
        left = np.array([-math.cos(h), math.sin(h), 0.0])  # local +y
        rot = np.stack([fwd, left, [0.0, 0.0, 1.0]], axis=1)  # columns: images of local axes
        out = Mesh()
        out._add_verts(self.vertex_array() @ rot.T + np.array([x, y, z]))
        out.faces = [f.copy() for f in self.faces]
        out.albedo = list(self.albedo)
        out.normals = [rot @ n for n in self.normals]
        out.shadow_sets = [s.copy() for s in self.shadow_sets]
        return out


# ---------------------------------------------------------------------------------------------
# Convex primitives


def prism(
    profile_xz: list[tuple[float, float]],
    half_width: float,
    taper: float = 0.0,
    z_ref: float = 0.0,
    y0: float = 0.0,
) -> tuple[np.ndarray, list[list[int]]]:
    """Convex profile (x, z) extruded across y; half width ``half_width - taper * (z - z_ref)``.

    The sides lie in the planes y = +-w(z), so a tapered (tumblehome) prism is still planar-
    faced and convex. Returns (verts, faces): the two sides, then one quad per profile edge.
    """
    n = len(profile_xz)
    left = [(x, y0 + half_width - taper * (z - z_ref), z) for x, z in profile_xz]
    right = [(x, y0 - half_width + taper * (z - z_ref), z) for x, z in profile_xz]
    verts = np.array(left + right)
    faces = [list(range(n)), list(range(2 * n - 1, n - 1, -1))]
    for i in range(n):
        j = (i + 1) % n
        faces.append([i, j, n + j, n + i])
    return verts, faces


def box(
    x0: float, x1: float, y0: float, y1: float, z0: float, z1: float
) -> tuple[np.ndarray, list[list[int]]]:
    """Axis-aligned box; faces: +y, -y, then bottom, +x, top, -x (prism order)."""
    return prism([(x0, z0), (x1, z0), (x1, z1), (x0, z1)], (y1 - y0) / 2.0, y0=(y0 + y1) / 2.0)


def ellipsoid(
    cx: float,
    cy: float,
    cz: float,
    rx: float,
    ry: float,
    rz: float,
    n_lon: int = 8,
    n_lat: int = 4,
    phase: float = 0.0,
) -> tuple[np.ndarray, list[list[int]]]:
    """Low-poly UV ellipsoid (planar trapezoid quads between rings, triangle caps)."""
    verts = [(cx, cy, cz + rz)]
    for i in range(1, n_lat):
        theta = math.pi * i / n_lat
        for j in range(n_lon):
            phi = 2 * math.pi * j / n_lon + phase
            verts.append(
                (
                    cx + rx * math.sin(theta) * math.cos(phi),
                    cy + ry * math.sin(theta) * math.sin(phi),
                    cz + rz * math.cos(theta),
                )
            )
    verts.append((cx, cy, cz - rz))
    bottom = len(verts) - 1
    faces = []
    for j in range(n_lon):
        faces.append([0, 1 + j, 1 + (j + 1) % n_lon])
    for i in range(n_lat - 2):
        r0, r1 = 1 + i * n_lon, 1 + (i + 1) * n_lon
        for j in range(n_lon):
            k = (j + 1) % n_lon
            faces.append([r0 + j, r1 + j, r1 + k, r0 + k])
    last = 1 + (n_lat - 2) * n_lon
    for j in range(n_lon):
        faces.append([last + j, bottom, last + (j + 1) % n_lon])
    return np.array(verts), faces


# ---------------------------------------------------------------------------------------------
# Vehicles


@dataclass(frozen=True)
class VehicleShape:
    """Per-class proportions (metres unless noted) on top of the spec-sheet L x W x H."""

    hood: float  # front bumper -> windshield base
    windshield: float  # horizontal run of the windshield
    roof: float  # roof length (sedan, pickup cab; an SUV roof always runs to the hatch)
    rear_glass: float  # horizontal run of the rear window / hatch
    belt: float  # beltline height as a fraction of H
    hood_drop: float = 0.12
    trunk_drop: float = 0.06
    rails: bool = False
    sunroof: float = 0.0  # sunroof length (0: none; >1 m reads as a panoramic roof)
    spoiler: bool = False
    bed: bool = False  # pickup: open bed behind the cab
    sports_bar: bool = False
    wheelbase: float = 2.7


VEHICLE_SHAPES: dict[str, VehicleShape] = {
    # SUVs: short hood, long roof, near-vertical hatch at the very back.
    'rav4': VehicleShape(
        hood=1.05,
        windshield=0.70,
        roof=2.15,
        rear_glass=0.25,
        belt=0.56,
        rails=True,
        wheelbase=2.69,
    ),
    'vezel': VehicleShape(
        hood=1.10,
        windshield=0.75,
        roof=1.55,
        rear_glass=0.62,
        belt=0.57,
        sunroof=1.15,
        wheelbase=2.61,
    ),
    'carens': VehicleShape(
        hood=0.85,
        windshield=0.95,
        roof=2.20,
        rear_glass=0.22,
        belt=0.53,
        rails=True,
        trunk_drop=0.03,
        wheelbase=2.78,
    ),
    # Sedans: longer hood, cabin in the middle, trunk deck behind it.
    'atsl': VehicleShape(
        hood=1.50,
        windshield=0.85,
        roof=1.20,
        rear_glass=0.62,
        belt=0.63,
        sunroof=0.70,
        wheelbase=2.91,
    ),
    'verna': VehicleShape(
        hood=1.18, windshield=0.80, roof=1.25, rear_glass=0.58, belt=0.62, wheelbase=2.60
    ),
    'focus': VehicleShape(
        hood=1.25,
        windshield=0.82,
        roof=1.30,
        rear_glass=0.78,
        belt=0.62,
        spoiler=True,
        wheelbase=2.70,
    ),
    'sagitar': VehicleShape(
        hood=1.30,
        windshield=0.82,
        roof=1.40,
        rear_glass=0.60,
        belt=0.62,
        sunroof=0.55,
        wheelbase=2.73,
    ),
    # Pickups: cab over the front half, open bed at the back.
    'sup': VehicleShape(
        hood=1.30,
        windshield=0.70,
        roof=1.45,
        rear_glass=0.05,
        belt=0.56,
        bed=True,
        sports_bar=True,
        wheelbase=3.10,
    ),
    'rich': VehicleShape(
        hood=1.25,
        windshield=0.72,
        roof=1.55,
        rear_glass=0.05,
        belt=0.57,
        bed=True,
        rails=True,
        wheelbase=3.08,
    ),
    'tiger': VehicleShape(
        hood=1.20, windshield=0.68, roof=1.15, rear_glass=0.05, belt=0.58, bed=True, wheelbase=3.02
    ),
}


@dataclass(frozen=True)
class VehicleDetails:
    """A model's components under ``--vehicles detailed`` (each >= ~0.2 m: 2+ px at 120 m), as
    the real set's ten physical all-white vehicles have them: the plain meshes differ only in
    whole-body proportions, so an occluder hides what tells twins apart."""

    front: str  # 'lamps' (corner units) | 'band' (full-width lamp band) | 'scoop' | 'creases'
    rear: str  # 'none' | 'tail_bar' | 'garnish' | 'roof_spoiler' | 'toolbox' | 'tonneau'
    cladding: bool = False  # black plastic sills and arch flares
    roof_bar: bool = False  # a lamp bar across the front of the roof
    shape: dict = field(default_factory=dict)  # VehicleShape overrides (sunroofs)


# Twins in proportions (RAV4/Carens, ATS-L/Sagitar, VERNA/Focus, SUP/Tiger) differ here in each
# third of the body, so half a car is still evidence of its model.
VEHICLE_DETAILS: dict[str, VehicleDetails] = {
    'rav4': VehicleDetails('band', 'roof_spoiler', cladding=True),
    'vezel': VehicleDetails('lamps', 'none', cladding=True),
    'carens': VehicleDetails('creases', 'none', shape={'sunroof': 0.8}),
    'atsl': VehicleDetails('scoop', 'tail_bar'),
    'verna': VehicleDetails('lamps', 'garnish'),
    'focus': VehicleDetails('creases', 'none', shape={'sunroof': 0.6}),
    'sagitar': VehicleDetails('band', 'garnish', shape={'sunroof': 1.2}),
    'sup': VehicleDetails('scoop', 'none', cladding=True),
    'rich': VehicleDetails('creases', 'toolbox'),
    'tiger': VehicleDetails('band', 'tonneau', roof_bar=True),
}
LAMP = (0.16, 0.18, 0.22)  # lamp glass behind clear covers
CLADDING = (0.12, 0.12, 0.12)


def vehicle_mesh(
    cls: VehicleClass | str,
    paint: tuple[float, float, float] = WHITE_PAINT,
    scale: float = 1.0,
    detailed: bool = False,
) -> Mesh:
    """Mesh of one vehicle class in the vehicle frame (see module docstring); ``detailed``
    adds the model's components (``VEHICLE_DETAILS``).

    Over 80 lines: the ten vehicle shapes, one block each.
    """
    vc = by_key(cls) if isinstance(cls, str) else cls
    s = VEHICLE_SHAPES[vc.key]
    details = VEHICLE_DETAILS[vc.key] if detailed else None
    if details is not None and details.shape:
        s = replace(s, **details.shape)
    L, W, H = vc.length_m * scale, vc.width_m * scale, vc.height_m * scale
    c = 0.20 * scale  # ground clearance
    hb = s.belt * H  # beltline
    front, rear = L / 2, -L / 2
    x_ws = front - s.hood
    roof_front = x_ws - s.windshield
    roof_rear = roof_front - s.roof
    cab_rear = roof_rear - s.rear_glass
    if vc.family == 'suv':  # two-box: the roof runs back to a hatch at the very rear
        cab_rear = rear + 0.04
        roof_rear = cab_rear + s.rear_glass
    elif cab_rear < rear + 0.05:
        cab_rear = rear + 0.08
        roof_rear = max(roof_rear, cab_rear + 0.02)
    m = Mesh()

    # wheels first: the body covers their tops; they show below the sills and in the arches
    wb = s.wheelbase * scale
    for xw in (wb / 2 - 0.05 * L, -wb / 2 - 0.05 * L):
        for side in (1, -1):
            y_out = side * (W / 2 - 0.03)
            y_in = side * (W / 2 - 0.25)
            v, f = box(xw - 0.33, xw + 0.33, min(y_in, y_out), max(y_in, y_out), 0.0, 0.66 * scale)
            m.add_part(v, f, TYRE, shadow=False)

    # lower body: nose bevel, hood, deck, tail bevel
    trunk_drop = 0.0 if s.bed else s.trunk_drop  # a pickup's bed rim is level
    zf = c + 0.55 * (hb - c)
    zr = c + 0.60 * (hb - c)
    profile = [
        (rear, c),
        (front, c),
        (front, zf),
        (front - 0.14, hb - s.hood_drop),
        (x_ws, hb),
        (rear + 0.12, hb - trunk_drop),
        (rear, zr),
    ]
    v, f = prism(profile, W / 2)
    body = m.add_part(v, f, paint)
    left_side, right_side, _bottom, front_face, nose, hood, deck, tail_top, rear_face = body
    # wheel arches (tyre black) on both sides
    for xw in (wb / 2 - 0.05 * L, -wb / 2 - 0.05 * L):
        for face, y in ((left_side, W / 2), (right_side, -W / 2)):
            arch = [
                (xw - 0.42, c),
                (xw + 0.42, c),
                (xw + 0.38, c + 0.26),
                (xw + 0.2, c + 0.42),
                (xw - 0.2, c + 0.42),
                (xw - 0.38, c + 0.26),
            ]
            m.add_decal(face, np.array([(x, y, z) for x, z in arch]), TYRE)
    # lamps and grille
    m.inset_decal(front_face, 0.7, TRIM if s.bed or vc.family == 'suv' else (0.45, 0.45, 0.47))
    m.inset_decal(rear_face, 0.55, (0.55, 0.08, 0.07))
    if s.bed:  # open bed: rim in paint, inner walls grey, floor dark
        bed_front = cab_rear - 0.06
        yi = W / 2 - 0.06
        m.add_decal(
            deck,
            np.array(
                [
                    (rear + 0.18, yi, hb),
                    (bed_front, yi, hb),
                    (bed_front, -yi, hb),
                    (rear + 0.18, -yi, hb),
                ]
            ),
            (0.32, 0.32, 0.33),
        )
        yi2 = W / 2 - 0.22
        m.add_decal(
            deck,
            np.array(
                [
                    (rear + 0.32, yi2, hb),
                    (bed_front - 0.14, yi2, hb),
                    (bed_front - 0.14, -yi2, hb),
                    (rear + 0.32, -yi2, hb),
                ]
            ),
            (0.16, 0.16, 0.17),
        )

    # cabin / cab with tumblehome, glass on every face but the roof
    w_base, w_top = W / 2 * 0.94, W / 2 * 0.78
    geometry = None
    if details is not None:  # on the lower body: drawn before the cab, which may hide them
        geometry = _BodyGeometry(
            W,
            H,
            c,
            hb,
            front,
            rear,
            x_ws,
            roof_front,
            roof_rear,
            cab_rear,
            w_top,
            s.bed,
            hood_line=((front - 0.14, hb - s.hood_drop), (x_ws, hb)),
            deck_line=((x_ws, hb), (rear + 0.12, hb - trunk_drop)),
        )
        body_faces = {'left': left_side, 'right': right_side, 'hood': hood, 'deck': deck}
        _add_body_details(m, details, geometry, body_faces, paint)
    taper = (w_base - w_top) / max(H - hb, 1e-3)
    cab_profile = [(cab_rear, hb), (x_ws, hb), (roof_front, H), (roof_rear, H)]
    v, f = prism(cab_profile, w_base, taper=taper, z_ref=hb)
    cab = m.add_part(v, f, paint)
    cab_left, cab_right, _cab_bottom, windshield, roof, rear_window = cab
    m.inset_decal(windshield, 0.86, GLASS)
    if s.rear_glass > 0.1:
        m.inset_decal(rear_window, 0.82, GLASS)
    for face, sign in ((cab_left, 1), (cab_right, -1)):
        m.inset_decal(face, 0.80, GLASS)
        # B pillar (and C pillar for long cabins) in paint over the side glass
        span = x_ws - cab_rear
        pillars = (0.52,) if span < 2.2 else (0.42, 0.74)
        for t in pillars:
            xp = x_ws - t * span
            z0, z1 = hb + 0.04, H - 0.04
            y0 = sign * (w_base - taper * (z0 - hb))
            y1 = sign * (w_base - taper * (z1 - hb))
            m.add_decal(
                face,
                np.array(
                    [
                        (xp - 0.07, y0, z0),
                        (xp + 0.07, y0, z0),
                        (xp + 0.07, y1, z1),
                        (xp - 0.07, y1, z1),
                    ]
                ),
                paint,
            )
    if s.sunroof > 0:
        half = 0.50 if s.sunroof > 1.0 else 0.36
        x0 = roof_front - 0.12
        x1 = max(x0 - s.sunroof, roof_rear + 0.1)
        m.add_decal(
            roof, np.array([(x1, half, H), (x0, half, H), (x0, -half, H), (x1, -half, H)]), GLASS
        )
    if s.rails:
        for y in (w_top - 0.10, -(w_top - 0.10)):
            v, f = box(roof_rear + 0.08, roof_front - 0.12, y - 0.03, y + 0.03, H, H + 0.07)
            m.add_part(v, f, TRIM, shadow=False)
    if s.spoiler:
        v, f = box(rear + 0.02, rear + 0.20, -W / 2 * 0.8, W / 2 * 0.8, hb - trunk_drop, hb + 0.06)
        m.add_part(v, f, paint, shadow=False)
    if s.sports_bar:
        v, f = box(cab_rear - 0.22, cab_rear - 0.12, -W / 2 * 0.85, W / 2 * 0.85, hb, hb + 0.38)
        m.add_part(v, f, TRIM, shadow=False)
    if geometry is not None:  # on top of the roof: drawn last
        _add_roof_details(m, details, geometry)
    return m


@dataclass(frozen=True)
class _BodyGeometry:
    """The x stations and heights of one vehicle body (metres, vehicle frame)."""

    W: float
    H: float
    clearance: float
    belt: float
    front: float
    rear: float
    x_ws: float
    roof_front: float
    roof_rear: float
    cab_rear: float
    w_top: float
    bed: bool
    hood_line: tuple  # two (x, z) points of the sloped hood face
    deck_line: tuple  # two (x, z) points of the deck (trunk lid, bed rim)


def _rect_on(line, x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """The rectangle [x0, x1] x [y0, y1] lying on the sloped profile face through ``line``."""
    (xa, za), (xb, zb) = line

    def z(x: float) -> float:
        return za + (zb - za) * (x - xa) / (xb - xa)

    return np.array([(x0, y0, z(x0)), (x1, y0, z(x1)), (x1, y1, z(x1)), (x0, y1, z(x0))])


def _add_body_details(m: Mesh, d: VehicleDetails, g: _BodyGeometry, faces: dict, paint) -> None:
    """The components of ``VEHICLE_DETAILS`` on the lower body: hood, deck, bed and sides."""
    hood, deck = g.hood_line, g.deck_line
    hood_front, hood_back = hood[0][0], hood[1][0]
    run = hood_front - hood_back
    half = g.W / 2
    # front third: lamp units or a full-width lamp band; a hood scoop or two hood creases
    if d.front == 'band':
        m.add_decal(
            faces['hood'],
            _rect_on(hood, hood_front - 0.22, hood_front, 0.06 - half, half - 0.06),
            LAMP,
        )
    else:
        for sign in (1, -1):
            y0, y1 = sorted((sign * (half - 0.08), sign * (half - 0.46)))
            m.add_decal(faces['hood'], _rect_on(hood, hood_front - 0.24, hood_front, y0, y1), LAMP)
    if d.front == 'scoop':
        m.add_decal(
            faces['hood'],
            _rect_on(hood, hood_back + 0.35 * run, hood_back + 0.75 * run, -0.32, 0.32),
            TRIM,
        )
    elif d.front == 'creases':
        for y in (0.30, -0.30):
            m.add_decal(
                faces['hood'],
                _rect_on(hood, hood_back + 0.1 * run, hood_front - 0.3, y - 0.06, y + 0.06),
                TRIM,
            )
    # rear third
    if d.rear == 'tail_bar':  # a lamp band across the trunk lid's rear edge
        m.add_decal(
            faces['deck'],
            _rect_on(deck, g.rear + 0.13, g.rear + 0.36, 0.06 - half, half - 0.06),
            LAMP,
        )
    elif d.rear == 'garnish':  # a dark panel in the middle of the trunk lid
        m.add_decal(faces['deck'], _rect_on(deck, g.rear + 0.15, g.rear + 0.55, -0.40, 0.40), TRIM)
    elif d.rear == 'toolbox' and g.bed:  # a white box across the front of the bed
        v, f = box(
            g.cab_rear - 0.60, g.cab_rear - 0.10, 0.10 - half, half - 0.10, g.belt, g.belt + 0.30
        )
        m.add_part(v, f, paint)
    elif d.rear == 'tonneau' and g.bed:  # a flat black cover over the whole bed
        v, f = box(
            g.rear + 0.10, g.cab_rear - 0.08, 0.05 - half, half - 0.05, g.belt, g.belt + 0.03
        )
        m.add_part(v, f, CLADDING, shadow=False)
    # sides: black sills and arch flares
    if d.cladding:
        for name, y in (('left', half), ('right', -half)):
            z0, z1 = g.clearance, g.clearance + 0.28
            x0, x1 = g.rear + 0.1, g.front - 0.1
            m.add_decal(
                faces[name],
                np.array([(x0, y, z0), (x1, y, z0), (x1, y, z1), (x0, y, z1)]),
                CLADDING,
            )


def _add_roof_details(m: Mesh, d: VehicleDetails, g: _BodyGeometry) -> None:
    """The components of ``VEHICLE_DETAILS`` that sit on the roof (drawn after the cab)."""
    if d.roof_bar:  # a lamp bar across the roof's front edge
        v, f = box(
            g.roof_front - 0.30,
            g.roof_front - 0.10,
            0.08 - g.w_top,
            g.w_top - 0.08,
            g.H,
            g.H + 0.10,
        )
        m.add_part(v, f, TRIM, shadow=False)
    if d.rear == 'roof_spoiler':  # a black spoiler over the hatch
        v, f = box(
            g.roof_rear - 0.02, g.roof_rear + 0.30, 0.04 - g.w_top, g.w_top - 0.04, g.H, g.H + 0.06
        )
        m.add_part(v, f, CLADDING, shadow=False)


def vehicle_outline(cls: VehicleClass | str, scale: float = 1.0) -> tuple[float, float]:
    """(length, width) of the footprint rectangle, for placement and collision checks."""
    vc = by_key(cls) if isinstance(cls, str) else cls
    return vc.length_m * scale, vc.width_m * scale


ALL_VEHICLE_KEYS = tuple(c.key for c in CLASSES)


# ---------------------------------------------------------------------------------------------
# Occluders


def tree_meshes(
    rng: np.random.Generator,
    x: float,
    y: float,
    radius: float,
    base: float,
    top: float,
    leaf: tuple[float, float, float],
    bark=(0.30, 0.22, 0.15),
) -> list[Mesh]:
    """A tree as separate meshes (trunk, then 1-3 canopy blobs), each depth-sorted on its own."""
    out = []
    trunk = Mesh()
    tw = 0.18 + 0.03 * radius
    v, f = box(x - tw, x + tw, y - tw, y + tw, 0.0, base + 0.6 * (top - base) / 2)
    trunk.add_part(v, f, bark)
    out.append(trunk)
    rz = (top - base) / 2
    blobs = [(x, y, base + rz, radius, radius, rz)]
    for _ in range(int(rng.integers(1, 4))):
        a = rng.uniform(0, 2 * math.pi)
        d = rng.uniform(0.25, 0.5) * radius
        r = rng.uniform(0.45, 0.7) * radius
        rzb = min(r * rng.uniform(0.7, 1.0), rz)
        blobs.append(
            (
                x + d * math.cos(a),
                y + d * math.sin(a),
                base + rzb + rng.uniform(0, max(rz - rzb, 0.01)),
                r,
                r,
                rzb,
            )
        )
    for bx, by, bz, rx, ry, rzb in blobs:
        blob = Mesh()
        v, f = ellipsoid(
            bx, by, bz, rx, ry, rzb, n_lon=7, n_lat=3, phase=float(rng.uniform(0, math.pi))
        )
        shade = rng.uniform(0.85, 1.15, size=(len(f), 1)) * np.array(leaf)
        blob.add_part(v, f, [tuple(np.clip(c, 0, 1)) for c in shade])
        blob.foliage = (float(max(rx, ry)), float(rzb))
        out.append(blob)
    return out


def building_mesh(
    length: float,
    width: float,
    height: float,
    wall,
    roof_colour,
    roof: str = 'flat',
    roof_height: float = 0.0,
) -> Mesh:
    """A building in its local frame (x along ``length``): box walls and a flat or gable roof."""
    m = Mesh()
    v, f = box(-length / 2, length / 2, -width / 2, width / 2, 0.0, height)
    walls = m.add_part(v, f, [wall, wall, wall, wall, roof_colour, wall])
    left, right, _bottom, front, top, back = walls
    for face in (left, right, front, back):  # a darker band of windows on every wall
        pts = m.face_points(face)
        c = pts.mean(axis=0)
        lo, hi = pts[:, 2].min(), pts[:, 2].max()
        z0, z1 = lo + 0.45 * (hi - lo), lo + 0.70 * (hi - lo)
        axis = np.abs(pts[:, :2] - c[:2]).max(axis=0)
        k = 0 if axis[0] > axis[1] else 1
        a0, a1 = c[k] - 0.8 * axis[k], c[k] + 0.8 * axis[k]
        quad = np.repeat(c[None], 4, axis=0)
        quad[:, k] = [a0, a1, a1, a0]
        quad[:, 2] = [z0, z0, z1, z1]
        m.add_decal(face, quad, tuple(0.45 * np.array(wall)))
    if roof == 'gable' and roof_height > 0:
        o = 0.3
        prof = [(-width / 2 - o, height), (width / 2 + o, height), (0.0, height + roof_height)]
        v, f = prism(prof, length / 2 + o)
        # prism extrudes along y; rotate the profile axis onto y so the ridge runs along x
        v = v[:, [1, 0, 2]]
        m.add_part(v, f, roof_colour)
    else:
        m.inset_decal(top, 0.92, tuple(0.8 * np.array(roof_colour)))
    return m
