"""Painter's rasteriser: slices, semantic masks, occlusion and panoramas from one projection.

Per viewpoint the whole trial is projected once (``ViewProjection``): back-face culling,
objects sorted far-to-near by the distance of their centre to the camera, faces of an object in
their stored (bottom-up) order. A slice is then a pinhole crop of that view: the same rotation,
focal ``f_slice`` and a principal point that puts the target's centre in the middle, i.e. what
cropping an 8000-px panorama around the target gives. Faces are filled with
``cv2.fillConvexPoly`` (4 bits of sub-pixel precision) into a uint16 *face-id* buffer; colour,
infrared, the semantic mask and the target's visible pixels are all lookups of that one buffer,
so image, mask, bbox and occlusion can never disagree. The target alone is rasterised once more
into a scratch buffer: visible_fraction = visible target pixels / silhouette pixels.

The ground is the lit texture warped by the ground-plane homography; shadows are the sun
projections of every convex part onto the ground (drawn as id 1 before any object).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ludo_sim.annotations import FULLY_OCCLUDED_BOX, MASK_GROUND, MASK_TARGET
from ludo_sim.grid import camera_rotation, look_at_centre
from ludo_sim.synth.scene import FIRST_FACE_ID, SceneArrays

SHIFT = 4
SCALE = float(1 << SHIFT)
NONE_MIN_VISIBLE = 0.9  # visible_fraction >= this: occlusion 'none'
FULL_MAX_VISIBLE = 0.1  # below this (or too few visible pixels): 'full' (not localisable)
MIN_VISIBLE_PIXELS = 4
# Porous foliage (opt-in, ``Preset.foliage``): a canopy pixel is a gap with the Beer-Lambert
# probability exp(-extinction * path), the path being the ray's chord through the blob at that
# face (2 r cos(angle to the normal), r the blob's radius along the ray): thick at the canopy's
# centre, thin at its rim. Gaps come in leaf clumps of LEAF_CLUMP_M and show what is beneath
# every canopy (ground, a vehicle, a shadow).
LEAF_CLUMP_M = 0.4


def occlusion_level(visible_fraction: float, visible_pixels: int) -> str:
    if visible_fraction < FULL_MAX_VISIBLE or visible_pixels < MIN_VISIBLE_PIXELS:
        return 'full'
    return 'none' if visible_fraction >= NONE_MIN_VISIBLE else 'partial'


@dataclass(frozen=True)
class Camera:
    centre: np.ndarray  # ENU position
    rot: np.ndarray  # rows: image right, image down, optical axis (world -> camera)
    azimuth: float
    pitch: float


def camera_at(x: float, y: float, z: float) -> Camera:
    """Camera at a grid node aimed at the subregion centre (grid.look_at_centre angles)."""
    az, pitch = look_at_centre(x, y, z)
    return Camera(np.array([x, y, z], dtype=np.float64), camera_rotation(az, pitch), az, pitch)


@dataclass
class GroundTexture:
    image: np.ndarray  # lit uint8 RGB, north up
    extent: float  # metres covered (centred on the subregion centre)
    res: float  # metres per pixel

    @property
    def pixel_to_world(self) -> np.ndarray:
        return np.array(
            [[self.res, 0, -self.extent / 2], [0, -self.res, self.extent / 2], [0, 0, 1]]
        )


@dataclass
class RenderedSlice:
    rgb: np.ndarray
    mask: np.ndarray
    visible_fraction: float
    visible_pixels: int
    silhouette_pixels: int
    occlusion: str
    bbox: tuple[int, int, int, int]
    ir: np.ndarray | None = None


class SceneRenderer:
    """Holds the per-trial lookup tables; ``project`` a viewpoint, then render slices of it."""

    def __init__(
        self,
        scene: SceneArrays,
        ground: GroundTexture,
        ground_small: GroundTexture,
        noise_sigma: float = 3.0,
        noise_seed: list[int] | None = None,
        foliage_extinction: float = 0.0,
    ) -> None:
        self.s = scene
        self.foliage_extinction = float(foliage_extinction)
        foliage = scene.obj_foliage
        self.porous = None  # per face: canopy of a porous tree (None: every canopy is solid)
        if self.foliage_extinction > 0 and foliage is not None and (foliage[:, 0] > 0).any():
            self.porous = foliage[scene.face_obj, 0] > 0
        words = [int(w) & 0xFFFFFFFF for w in (noise_seed or [0])]
        self.leaf_seed = int(np.bitwise_xor.reduce(np.array(words + [0x5EED], np.uint64)))
        self.ground, self.ground_small = ground, ground_small
        n_faces = len(scene.face_obj)
        self.lut_rgb = np.zeros((n_faces + FIRST_FACE_ID, 3), np.uint8)
        self.lut_rgb[FIRST_FACE_ID:] = scene.face_rgb
        self.lut_ir = np.zeros(n_faces + FIRST_FACE_ID, np.uint8)
        self.lut_ir[FIRST_FACE_ID:] = scene.face_ir
        self.lut_class = np.full(n_faces + FIRST_FACE_ID, MASK_GROUND, np.uint8)
        self.lut_class[FIRST_FACE_ID:] = scene.obj_class[scene.face_obj]
        self.lut_obj = np.full(n_faces + FIRST_FACE_ID, -1, np.int32)
        self.lut_obj[FIRST_FACE_ID:] = scene.face_obj
        # shadow polygons packed like faces
        if scene.shadow_polys:
            k = max(len(p) for p in scene.shadow_polys)
            self.shadow_verts = np.concatenate(scene.shadow_polys)
            offsets = np.cumsum([0] + [len(p) for p in scene.shadow_polys])
            self.shadow_pad = np.array(
                [
                    np.concatenate([np.arange(o, o + len(p)), np.full(k - len(p), o + len(p) - 1)])
                    for o, p in zip(offsets, scene.shadow_polys)
                ]
            )
        else:
            self.shadow_verts = np.zeros((0, 3))
            self.shadow_pad = np.zeros((0, 3), np.int64)
        rng = np.random.default_rng(noise_seed or [0])
        noise = np.round(rng.normal(0.0, noise_sigma, size=(512, 512, 3)))
        self.noise_pos = np.clip(noise, 0, 255).astype(np.uint8)
        self.noise_neg = np.clip(-noise, 0, 255).astype(np.uint8)
        self._veils: dict[tuple[int, int], np.ndarray] = {}
        self.face_range = {}
        for o in range(len(scene.obj_class)):
            idx = np.nonzero(scene.face_obj == o)[0]
            self.face_range[o] = (int(idx[0]), int(idx[-1]) + 1) if len(idx) else (0, 0)

    def veil(self, h: int, w: int) -> np.ndarray:
        """Constant haze-colour image of a size (cached)."""
        if (h, w) not in self._veils:
            colour = np.clip(np.array(self.s.lighting.haze_colour) * 255.0, 0, 255).astype(
                np.uint8
            )
            self._veils[(h, w)] = np.broadcast_to(colour, (h, w, 3)).copy()
        return self._veils[(h, w)]

    # -- per viewpoint ------------------------------------------------------------------------
    def project(self, cam: Camera) -> ViewProjection:
        return ViewProjection(self, cam)


class ViewProjection:
    """Everything about one viewpoint that all its slices share."""

    def __init__(self, r: SceneRenderer, cam: Camera) -> None:
        s = r.s
        self.r, self.cam = r, cam
        xc = (s.verts - cam.centre) @ cam.rot.T
        z = xc[:, 2]
        zs = np.maximum(z, 1e-3)
        self.un, self.vn = xc[:, 0] / zs, xc[:, 1] / zs
        front = ((cam.centre - s.face_point) * s.face_normal).sum(axis=1) > 1e-9
        in_front = (z[s.face_pad] > 0.5).all(axis=1)
        dist = np.linalg.norm(s.obj_centre - cam.centre, axis=1)
        obj_rank = np.empty(len(dist), np.int64)
        obj_rank[np.argsort(-dist, kind='stable')] = np.arange(len(dist))
        faces = np.nonzero(front & in_front)[0]
        order = np.lexsort((faces, obj_rank[s.face_obj[faces]]))
        self.draw = faces[order]  # face indices in paint order
        fu, fv = self.un[s.face_pad[self.draw]], self.vn[s.face_pad[self.draw]]
        self.umin, self.umax = fu.min(axis=1), fu.max(axis=1)
        self.vmin, self.vmax = fv.min(axis=1), fv.max(axis=1)
        self.uv_draw = np.stack([fu, fv], axis=-1)  # (n, K, 2)
        # shadows
        sx = (r.shadow_verts - cam.centre) @ cam.rot.T
        szs = np.maximum(sx[:, 2], 1e-3)
        su, sv = sx[:, 0] / szs, sx[:, 1] / szs
        ok = (sx[r.shadow_pad, 2] > 0.5).all(axis=1) if len(r.shadow_pad) else np.zeros(0, bool)
        self.shadow_uv = np.stack([su[r.shadow_pad], sv[r.shadow_pad]], axis=-1)[ok]
        self.s_umin, self.s_umax = (
            self.shadow_uv[..., 0].min(axis=1, initial=np.inf),
            self.shadow_uv[..., 0].max(axis=1, initial=-np.inf),
        )
        self.s_vmin, self.s_vmax = (
            self.shadow_uv[..., 1].min(axis=1, initial=np.inf),
            self.shadow_uv[..., 1].max(axis=1, initial=-np.inf),
        )
        # ground plane: camera-from-ground-XY matrix [r1 r2 -R C]
        self.ground_cols = np.column_stack([cam.rot[:, 0], cam.rot[:, 1], -cam.rot @ cam.centre])
        self.gap_lut = self._gap_probabilities() if r.porous is not None else None

    def _gap_probabilities(self) -> np.ndarray:
        """Gap probability per id of the face-id buffer (0 for every non-porous face)."""
        r, s = self.r, self.r.s
        faces = self.draw[r.porous[self.draw]]
        ray = s.face_point[faces] - self.cam.centre
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        cos = np.abs((ray * s.face_normal[faces]).sum(axis=1))
        radii = s.obj_foliage[s.face_obj[faces]]
        along = 1.0 / np.sqrt(
            (ray[:, 0] ** 2 + ray[:, 1] ** 2) / radii[:, 0] ** 2
            + ray[:, 2] ** 2 / radii[:, 1] ** 2
        )
        lut = np.zeros(len(s.face_obj) + FIRST_FACE_ID, np.float32)
        lut[faces + FIRST_FACE_ID] = np.exp(-r.foliage_extinction * 2.0 * along * cos)
        return lut

    def _leaf_noise(
        self, width: int, height: int, cx: float, cy: float, cell: float
    ) -> np.ndarray:
        """Uniform 0..1 per pixel, constant over leaf clumps of ``cell`` px on the view's grid
        (cells anchored at the principal point, so slices of one view share their clumps)."""
        ix = np.floor((np.arange(width) - cx) / cell).astype(np.int64)
        iy = np.floor((np.arange(height) - cy) / cell).astype(np.int64)
        c = self.cam.centre
        view = int(round(c[0] * 8)) * 1_000_003 + int(round(c[1] * 8)) * 7919 + int(round(c[2]))
        h = (
            iy[:, None].astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
            ^ ix[None, :].astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
            ^ np.uint64((view * 0x165667B1 + self.r.leaf_seed) & 0xFFFFFFFFFFFFFFFF)
        )
        h ^= h >> np.uint64(33)  # splitmix64 finaliser
        h *= np.uint64(0xFF51AFD7ED558CCD)
        h ^= h >> np.uint64(33)
        h *= np.uint64(0xC4CEB9FE1A85EC53)
        h ^= h >> np.uint64(33)
        return (h >> np.uint64(40)).astype(np.float32) / np.float32(1 << 24)

    def _ids(
        self, width: int, height: int, focal: float, cx: float, cy: float, cell: float
    ) -> np.ndarray:
        """Face-id buffer of a window with the porous canopies' gaps opened."""
        ids = self._raster(width, height, focal, cx, cy)
        if self.gap_lut is None:
            return ids
        p = self.gap_lut[ids]
        porous = p > 0
        if not porous.any():
            return ids
        gap = porous & (self._leaf_noise(width, height, cx, cy, cell) < p)
        if not gap.any():
            return ids
        under = self._raster(width, height, focal, cx, cy, skip_porous=True)
        return np.where(gap, under, ids)

    def normalised(self, point: np.ndarray) -> tuple[float, float, float]:
        xc = self.cam.rot @ (np.asarray(point) - self.cam.centre)
        return (
            xc[0] / xc[2],
            xc[1] / xc[2],
            float(np.linalg.norm(np.asarray(point) - self.cam.centre)),
        )

    # -- rasterisation ----------------------------------------------------------------------
    def _raster(
        self,
        width: int,
        height: int,
        focal: float,
        cx: float,
        cy: float,
        only_obj: int | None = None,
        skip_porous: bool = False,
    ) -> np.ndarray:
        """Face-id buffer of a window (ids: 0 ground, 1 shadow, f + 2 face f)."""
        u0, u1 = (-1 - cx) / focal, (width - cx) / focal
        v0, v1 = (-1 - cy) / focal, (height - cy) / focal
        buf = np.zeros((height, width), np.uint16)
        offset = np.array([cx, cy])
        if only_obj is None:
            ssel = np.nonzero(
                (self.s_umax >= u0)
                & (self.s_umin <= u1)
                & (self.s_vmax >= v0)
                & (self.s_vmin <= v1)
            )[0]
            if len(ssel):
                pts = np.round((self.shadow_uv[ssel] * focal + offset) * SCALE).astype(np.int32)
                for p in pts:  # one call per convex hull: overlapping shadows stay shadow
                    cv2.fillConvexPoly(buf, p, 1, cv2.LINE_8, SHIFT)
        sel = np.nonzero(
            (self.umax >= u0) & (self.umin <= u1) & (self.vmax >= v0) & (self.vmin <= v1)
        )[0]
        if only_obj is not None:
            sel = sel[self.r.s.face_obj[self.draw[sel]] == only_obj]
        if skip_porous and self.r.porous is not None:
            sel = sel[~self.r.porous[self.draw[sel]]]
        if len(sel):
            pts = np.round((self.uv_draw[sel] * focal + offset) * SCALE).astype(np.int32)
            ids = (self.draw[sel] + FIRST_FACE_ID).tolist()
            fill = cv2.fillConvexPoly
            for p, i in zip(pts, ids):
                fill(buf, p, i, cv2.LINE_8, SHIFT)
        return buf

    def _ground(
        self, tex: GroundTexture, width: int, height: int, focal: float, cx: float, cy: float
    ) -> np.ndarray:
        k = np.array([[focal, 0, cx], [0, focal, cy], [0, 0, 1.0]])
        h = k @ self.ground_cols @ tex.pixel_to_world
        return cv2.warpPerspective(
            tex.image, h, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )

    def render_slice(
        self, target_id: int, size: int, focal: float, noise_key: int = 0, with_ir: bool = False
    ) -> RenderedSlice:
        r, s = self.r, self.r.s
        ut, vt, dist = self.normalised(s.target_centre[target_id])
        c = (size - 1) / 2.0
        cx, cy = c - focal * ut, c - focal * vt
        ids = self._ids(size, size, focal, cx, cy, max(LEAF_CLUMP_M * focal / dist, 1.0))
        obj = s.target_obj[target_id]
        target_px = r.lut_obj[ids] == obj
        visible = int(np.count_nonzero(target_px))
        silhouette = int(np.count_nonzero(self._raster(size, size, focal, cx, cy, only_obj=obj)))
        fraction = visible / silhouette if silhouette else 0.0
        level = occlusion_level(fraction, visible)
        if level == 'full':
            bbox = FULLY_OCCLUDED_BOX
        else:
            x, y, w, h = cv2.boundingRect(target_px.view(np.uint8))
            bbox = (x, y, x + w, y + h)
        mask = r.lut_class[ids]
        mask[target_px] = MASK_TARGET
        haze = 1.0 - math.exp(-dist / s.lighting.visibility)
        rgb = self._compose(
            ids, self._ground(r.ground, size, size, focal, cx, cy), haze, noise_key
        )
        ir = (
            self._compose_ir(ids, self._ground(r.ground, size, size, focal, cx, cy))
            if with_ir
            else None
        )
        return RenderedSlice(rgb, mask, float(fraction), visible, silhouette, level, bbox, ir)

    def _compose(
        self, ids: np.ndarray, ground: np.ndarray, haze: float | np.ndarray, noise_key: int
    ) -> np.ndarray:
        """Colour image from the id buffer:
        lit faces, ground (darkened in shadow), blur, noise, haze."""
        r, s = self.r, self.r.s
        out = r.lut_rgb[ids]
        cv2.copyTo(ground, (ids == 0).view(np.uint8), out)
        shadow = (ids == 1).view(np.uint8)
        if shadow.any():
            cv2.copyTo(cv2.convertScaleAbs(ground, alpha=s.shadow_factor), shadow, out)
        out = cv2.GaussianBlur(out, (3, 3), 0.6)
        h, w = ids.shape
        n = r.noise_pos.shape[0]
        if h <= n and w <= n:  # sensor noise: a window of the trial's noise tiles
            oy = (noise_key * 7919) % (n - h + 1)
            ox = (noise_key * 104729) % (n - w + 1)
            out = cv2.subtract(
                cv2.add(out, r.noise_pos[oy : oy + h, ox : ox + w]),
                r.noise_neg[oy : oy + h, ox : ox + w],
            )
        if np.ndim(haze) == 0:
            veil = r.veil(h, w)
            return cv2.addWeighted(out, float(1 - haze), veil, float(haze), 0)
        hz = np.ascontiguousarray(haze, dtype=np.float32)
        return cv2.blendLinear(out, r.veil(h, w), 1.0 - hz, hz)

    def _compose_ir(self, ids: np.ndarray, ground: np.ndarray) -> np.ndarray:
        r = self.r
        g = cv2.cvtColor(ground, cv2.COLOR_RGB2GRAY)
        g = (g.astype(np.float32) * 0.55 + 60).astype(np.uint8)
        shadow = ids == 1
        g[shadow] = (g[shadow] * 0.82).astype(np.uint8)
        out = np.where(ids <= 1, g, r.lut_ir[ids])
        return cv2.GaussianBlur(out, (0, 0), 1.2)

    def render_panorama(
        self, width: int, height: int, hfov_deg: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb, infrared, face-id buffer) of the whole frame at the reduced resolution."""
        r, s = self.r, self.r.s
        focal = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        cx, cy = (width - 1) / 2, (height - 1) / 2
        ids = self._ids(width, height, focal, cx, cy, 1.0)  # clumps are sub-pixel here
        ground = self._ground(r.ground_small, width, height, focal, cx, cy)
        # The camera has no roll, so a ray's elevation depends on the image row only: sky above
        # the horizon row, haze from the range to the ground hit along the centre column.
        rows = np.arange(height, dtype=np.float64)
        m = self.cam.rot.T @ np.array(
            [[1 / focal, 0, -cx / focal], [0, 1 / focal, -cy / focal], [0, 0, 1]]
        )
        d = m @ np.stack([np.full(height, cx), rows, np.ones(height)])
        dz = d[2]
        sky_rows = dz > -0.02
        rng = np.where(
            sky_rows, 1e6, self.cam.centre[2] / np.maximum(-dz, 1e-3) * np.linalg.norm(d, axis=0)
        )
        haze_rows = (1.0 - np.exp(-rng / s.lighting.visibility)).astype(np.float32)
        haze = np.broadcast_to(haze_rows[:, None], (height, width))
        ir_ground = ground.copy()
        rgb = self._compose(ids, ground, haze, noise_key=0)
        lt = s.lighting
        rgb[sky_rows] = (np.array(lt.haze_colour) * 255 * 1.05).clip(0, 255).astype(np.uint8)
        ir = self._compose_ir(ids, ir_ground)
        ir[sky_rows] = 40
        return rgb, ir, ids

    def amodal_box(
        self, target_id: int, width: int, height: int, focal: float
    ) -> tuple[int, int, int, int] | None:
        """Image box of the target's full projected mesh (pixel-edge coordinates, clipped)."""
        s = self.r.s
        a, b = self.r.face_range[s.target_obj[target_id]]
        idx = np.unique(s.face_pad[a:b])
        u = self.un[idx] * focal + (width - 1) / 2
        v = self.vn[idx] * focal + (height - 1) / 2
        x0, x1 = int(np.floor(u.min() + 0.5)), int(np.ceil(u.max() + 0.5))
        y0, y1 = int(np.floor(v.min() + 0.5)), int(np.ceil(v.max() + 0.5))
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
        if x1 <= x0 or y1 <= y0:
            return None
        return x0, y0, x1, y1
