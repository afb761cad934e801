"""Write a synthetic world in the ATRNet-LUDO layout (``generate_world``).

Work is split into (trial, height layer) tasks run by a process pool; each task rebuilds its
trial from seeds derived from (seed, region, subregion, trial), so the bytes written do not
depend on the number of workers or on the order tasks finish. Per viewpoint the scene is
projected once and reused for every target's slice.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ludo_msgs_py.classes import CLASS_KEYS
from ludo_sim.annotations import (
    MASK_IMAGE_SUFFIX,
    OCCLUSION_LEVELS,
    PANORAMA_IMAGE_SUFFIX,
    SLICE_IMAGE_SUFFIX,
    PanoramaAnnotation,
    PanoramaObject,
    ViewAnnotation,
    read_slice_annotation,
    write_fly_datas,
    write_panorama_annotation,
    write_slice_annotation,
)
from ludo_sim.geodesy import GeoOrigin, enu_to_geodetic
from ludo_sim.grid import PAPER_GRID, GridSpec
from ludo_sim.layout import (
    FLY_DATAS,
    MASK_DIR,
    SUBDIRS,
    EnvId,
    height_dir,
    subregion_dir,
    view_stem,
)
from ludo_sim.synth.presets import (
    FIRST_OCCLUDERS,
    FIRST_VEHICLES,
    OCCLUDERS,
    PANORAMA_HFOV_DEG,
    PRESETS,
    Preset,
)
from ludo_sim.synth.render import GroundTexture, SceneRenderer, camera_at
from ludo_sim.synth.scene import (
    Trial,
    build_arrays,
    build_trial,
    ground_texture,
    lit_ground,
    stable_seed,
)

ORIGIN_FILE = 'origin.json'
MANIFEST = 'world.json'
# a fixed reference near the collection area
BASE_LAT, BASE_LON, BASE_ALT = (
    28.2200,
    112.9900,
    45.0,
)
# ~2x faster than the defaults
PNG_PARAMS = [
    cv2.IMWRITE_PNG_COMPRESSION,
    1,
    cv2.IMWRITE_PNG_FILTER,
    cv2.IMWRITE_PNG_FILTER_SUB,
    cv2.IMWRITE_PNG_STRATEGY,
    cv2.IMWRITE_PNG_STRATEGY_RLE,
]
JPG_PARAMS = [cv2.IMWRITE_JPEG_QUALITY, 90]
TEXTURE_EXTENT = 256.0
PANORAMA_TEXTURE_EXTENT = 1500.0


def subregion_origin(region: str, sub: int) -> GeoOrigin:
    """Deterministic WGS-84 origin of a subregion centre (independent of the world seed)."""
    if region.isdigit():
        r = int(region) - 1
        lat, lon = BASE_LAT + 0.011 * (r % 4), BASE_LON + 0.014 * (r // 4)
    else:
        words = stable_seed('region-origin', region)
        lat, lon = (
            BASE_LAT - 0.02 - (words[0] % 100) * 1e-4,
            BASE_LON - 0.02 - (words[1] % 100) * 1e-4,
        )
    alt = BASE_ALT + (sum(map(ord, region)) % 11)
    east, north = (((sub - 1) % 2) * 2 - 1) * 50.0, (((sub - 1) // 2) * 2 - 1) * 50.0
    lat, lon, alt = enu_to_geodetic(east, north, 0.0, GeoOrigin(lat, lon, alt))
    return GeoOrigin(round(lat, 9), round(lon, 9), round(alt, 4))


def trial_classes(preset_targets: int, env: EnvId) -> tuple[str, ...]:
    """Classes of a trial's targets: rotated over trials so that every class appears."""
    if preset_targets >= len(CLASS_KEYS):
        rng = np.random.default_rng(stable_seed('classes', env))
        return tuple(CLASS_KEYS[i] for i in rng.permutation(len(CLASS_KEYS)))
    start = ((env.trial - 1) * preset_targets + (env.region_number or 0) * 3) % len(CLASS_KEYS)
    return tuple(CLASS_KEYS[(start + i) % len(CLASS_KEYS)] for i in range(preset_targets))


def plan_envs(preset: Preset) -> list[tuple[EnvId, tuple[str, ...]]]:
    envs = []
    for region in preset.regions:
        for sub in range(1, preset.subregions + 1):
            for trial in range(1, preset.trials + 1):
                env = EnvId(region, sub, trial)
                envs.append((env, trial_classes(preset.targets, env)))
    for trial in range(1, preset.open_trials + 1):
        env = EnvId('k', 1, trial)
        envs.append((env, trial_classes(preset.open_targets, env)))
    return envs


@dataclass
class WorldSummary:
    root: Path
    preset: Preset
    seed: int
    annotations: list[ViewAnnotation] = field(repr=False, default_factory=list)
    manifest: dict = field(default_factory=dict)

    def describe(self) -> str:
        m = self.manifest
        occ = m['occlusion_share']
        c = m['counts']
        return (
            f"wrote {c['slices']} slices, {c['panoramas']} panoramas to {self.root}: "
            f"{c['single_target_envs']} single-target envs in {c['multi_target_envs']} "
            f"multi-target envs (+ {c['open_area_single_target_envs']} open-area targets in "
            f"{c['open_area_envs']} open-area trials; the words and counts of `ludo dataset "
            f"info`)\n  occlusion (occluded regions): none {occ['none']:.1%}, partial "
            f"{occ['partial']:.1%}, full {occ['full']:.1%}; clear view within 4 grid steps from "
            f"{m['recoverable_share']:.1%} of occluded start views"
        )


# ---------------------------------------------------------------------------------------------
# Worker side

_CACHE: dict = {}


def make_renderer(
    trial: Trial, texture_res: float, noise_seed: list[int], foliage_extinction: float = 0.0
) -> SceneRenderer:
    """Renderer of one trial: scene arrays and the lit ground texture (fine near the centre for
    slices, coarse and wide for panoramas; both sample the same world-fixed ground);
    ``foliage_extinction`` > 0 makes the canopies porous (``presets.FOLIAGE``)."""
    arrays = build_arrays(trial)
    tex = lit_ground(ground_texture(trial.subregion, TEXTURE_EXTENT, texture_res), trial.lighting)
    small_res = 1.5
    far = lit_ground(
        ground_texture(trial.subregion, PANORAMA_TEXTURE_EXTENT, small_res), trial.lighting
    )
    return SceneRenderer(
        arrays,
        GroundTexture(tex, TEXTURE_EXTENT, texture_res),
        GroundTexture(far, far.shape[0] * small_res, small_res),
        noise_seed=noise_seed,
        foliage_extinction=foliage_extinction,
    )


def preset_trial(seed: int, preset: Preset, env: EnvId, classes: tuple[str, ...]) -> Trial:
    """The trial ``env`` of a world of ``preset`` and ``seed`` (its targets ``classes``)."""
    return build_trial(
        seed,
        env,
        classes,
        parked_cars=preset.parked_cars,
        canopy_radius=preset.canopy_radius,
        vehicles=preset.vehicles,
    )


def _renderer(
    seed: int, preset: Preset, env: EnvId, classes: tuple[str, ...]
) -> tuple[Trial, SceneRenderer]:
    key = (seed, preset, env)
    if _CACHE.get('key') != key:
        _CACHE.clear()
        trial = preset_trial(seed, preset, env, classes)
        renderer = make_renderer(
            trial,
            preset.texture_res,
            stable_seed('noise', seed, env),
            preset.foliage_extinction,
        )
        _CACHE.update(key=key, value=(trial, renderer))
    return _CACHE['value']


def _write(path: Path, ext: str, image: np.ndarray, params: list[int]) -> None:
    ok, buf = cv2.imencode(ext, image, params)
    if not ok:
        raise ValueError(f'cannot encode {path}')
    path.write_bytes(buf.tobytes())


def render_layer(args: tuple) -> list[ViewAnnotation]:
    """Render and write one height layer of one trial; returns its slice annotations.

    Over 80 lines: renders one height layer (views, masks, annotations) in one pass.
    """
    root, preset, seed, env, classes, k, grid = args
    root = Path(root)
    cv2.setNumThreads(1)  # parallelism comes from the worker processes
    trial, renderer = _renderer(seed, preset, env, classes)
    origin = subregion_origin(env.region, env.subregion)
    z = grid.zs[k]
    hdir = height_dir(root, env, z)
    rel_hdir = height_dir(Path(''), env, z)
    for sub in (*SUBDIRS, MASK_DIR):
        (hdir / sub).mkdir(parents=True, exist_ok=True)
    size, focal = preset.slice_size, preset.slice_focal
    pw, ph = preset.panorama_size
    pano_focal = (pw / 2) / math.tan(math.radians(PANORAMA_HFOV_DEG) / 2)
    targets = {t.target_id: t for t in trial.targets}
    target_geo = {tid: enu_to_geodetic(t.x, t.y, 0.0, origin) for tid, t in targets.items()}
    out: list[ViewAnnotation] = []
    rows: list[PanoramaAnnotation] = []
    nx, ny, _ = grid.shape
    for j in range(ny):
        for i in range(nx):
            x, y = grid.xs[i], grid.ys[j]
            cam = camera_at(x, y, z)
            view = renderer.project(cam)
            lat, lon, _alt = enu_to_geodetic(x, y, z, origin)
            view_index = grid.view_index((i, j, k))
            objects = []
            pano_rgb, pano_ir, pano_ids = view.render_panorama(pw, ph, PANORAMA_HFOV_DEG)
            for tid in sorted(targets):
                t = targets[tid]
                sl = view.render_slice(tid, size, focal, noise_key=view_index * 16 + tid)
                stem = view_stem(x, y, z, t.class_key, env)
                rel_slice = (rel_hdir / 'cut_datas' / (stem + SLICE_IMAGE_SUFFIX)).as_posix()
                rel_mask = (rel_hdir / MASK_DIR / (stem + MASK_IMAGE_SUFFIX)).as_posix()
                _write(
                    hdir / 'cut_datas' / (stem + SLICE_IMAGE_SUFFIX),
                    '.png',
                    cv2.cvtColor(sl.rgb, cv2.COLOR_RGB2BGR),
                    PNG_PARAMS,
                )
                _write(hdir / MASK_DIR / (stem + MASK_IMAGE_SUFFIX), '.png', sl.mask, PNG_PARAMS)
                tlat, tlon, _ = target_geo[tid]
                ann = ViewAnnotation(
                    env=env,
                    target_id=tid,
                    class_key=t.class_key,
                    rel_x=float(x),
                    rel_y=float(y),
                    rel_z=float(z),
                    image_width=size,
                    image_height=size,
                    bbox=tuple(int(v) for v in sl.bbox),
                    occlusion=sl.occlusion,
                    visible_fraction=round(sl.visible_fraction, 4),
                    uav_lat=lat,
                    uav_lon=lon,
                    uav_alt=float(z),
                    camera_azimuth=round(cam.azimuth, 6),
                    camera_pitch=round(cam.pitch, 6),
                    target_lat=tlat,
                    target_lon=tlon,
                    target_orientation=round(t.heading % 360.0, 4),
                    slice_path=rel_slice,
                    mask_path=rel_mask,
                )
                write_slice_annotation(hdir / 'cut_datas' / f'{stem}.xml', ann)
                out.append(ann)
                box = view.amodal_box(tid, pw, ph, pano_focal)
                if box is None:
                    continue
                if sl.occlusion != 'full':
                    sel = (
                        renderer.lut_obj[pano_ids[box[1] : box[3], box[0] : box[2]]]
                        == renderer.s.target_obj[tid]
                    )
                    if sel.any():
                        bx, by, bw, bh = cv2.boundingRect(sel.view(np.uint8))
                        box = (box[0] + bx, box[1] + by, box[0] + bx + bw, box[1] + by + bh)
                objects.append(
                    PanoramaObject(
                        tid, t.class_key, box, sl.occlusion, round(sl.visible_fraction, 4)
                    )
                )
            pstem = view_stem(x, y, z, 'all', env)
            _write(
                hdir / 'datas' / (pstem + PANORAMA_IMAGE_SUFFIX),
                '.jpg',
                cv2.cvtColor(pano_rgb, cv2.COLOR_RGB2BGR),
                JPG_PARAMS,
            )
            _write(
                hdir / 'hw_datas' / (pstem + PANORAMA_IMAGE_SUFFIX), '.jpg', pano_ir, JPG_PARAMS
            )
            pano = PanoramaAnnotation(
                env=env,
                rel_x=float(x),
                rel_y=float(y),
                rel_z=float(z),
                image_width=pw,
                image_height=ph,
                uav_lat=lat,
                uav_lon=lon,
                uav_alt=float(z),
                camera_azimuth=round(cam.azimuth, 6),
                camera_pitch=round(cam.pitch, 6),
                objects=tuple(objects),
                image_path=(rel_hdir / 'datas' / (pstem + PANORAMA_IMAGE_SUFFIX)).as_posix(),
            )
            write_panorama_annotation(hdir, pano)
            rows.append(pano)
    write_fly_datas(hdir, rows)  # written last: a layer with fly_datas is complete (--resume)
    return out


def _read_layer(args: tuple) -> list[ViewAnnotation] | None:
    """The slice annotations of a layer finished by an earlier run, None if it must be redone."""
    root, preset, seed, env, classes, k, grid = args
    hdir = height_dir(Path(root), env, grid.zs[k])
    if not (hdir / FLY_DATAS).is_file():
        return None
    try:
        anns = [read_slice_annotation(p, root) for p in sorted((hdir / 'cut_datas').glob('*.xml'))]
    except ValueError:
        return None
    return anns if len(anns) == grid.shape[0] * grid.shape[1] * len(classes) else None


def _ignore_sigint() -> None:
    """Pool workers leave Ctrl-C to the parent, which stops them: no traceback per worker."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


# ---------------------------------------------------------------------------------------------
# Statistics


def occlusion_stats(
    annotations: Iterable[ViewAnnotation], grid: GridSpec = PAPER_GRID, reach: int = 4
) -> dict:
    """Occlusion shares (all / occluded regions / per layer) and how often a clear view is near.

    ``recoverable_share``: of the start views that are not clear (partial or full), the share
    from which some 'none' view lies within ``reach`` grid steps (Manhattan distance).
    """
    anns = list(annotations)
    by_env: dict[tuple[EnvId, int], dict] = {}
    for a in anns:
        by_env.setdefault((a.env, a.target_id), {})[
            grid.nearest_cell(a.rel_x, a.rel_y, a.rel_z)
        ] = a.occlusion

    def shares(items: list[str]) -> dict[str, float]:
        c = Counter(items)
        n = max(len(items), 1)
        return {lvl: round(c[lvl] / n, 4) for lvl in OCCLUSION_LEVELS}

    occluded_region = [a.occlusion for a in anns if not a.env.is_open_area]
    per_layer = {}
    for z in grid.zs:
        per_layer[str(int(z) if float(z).is_integer() else z)] = shares(
            [a.occlusion for a in anns if not a.env.is_open_area and abs(a.rel_z - z) < 1e-6]
        )
    hard = recoverable = 0
    offsets = [
        (di, dj, dk)
        for di in range(-reach, reach + 1)
        for dj in range(-reach, reach + 1)
        for dk in range(-reach, reach + 1)
        if abs(di) + abs(dj) + abs(dk) <= reach
    ]
    for (env, _tid), cells in by_env.items():
        if env.is_open_area:
            continue
        for (i, j, k), level in cells.items():
            if level == 'none':
                continue
            hard += 1
            if any(cells.get((i + di, j + dj, k + dk)) == 'none' for di, dj, dk in offsets):
                recoverable += 1
    targets_occluded = {
        key
        for key, cells in by_env.items()
        if not key[0].is_open_area and any(lv != 'none' for lv in cells.values())
    }
    n_targets = sum(1 for key in by_env if not key[0].is_open_area)
    return {
        'occlusion_share': shares(occluded_region),
        'occlusion_share_all': shares([a.occlusion for a in anns]),
        'occlusion_share_open_area': shares([a.occlusion for a in anns if a.env.is_open_area]),
        'occlusion_share_per_layer': per_layer,
        'targets_occluded_somewhere': round(len(targets_occluded) / max(n_targets, 1), 4),
        'recoverable_share': round(recoverable / max(hard, 1), 4),
    }


# ---------------------------------------------------------------------------------------------
# Driver


def generator_fields(preset: Preset) -> dict:
    """What a world records beyond the preset's name when it differs from the named preset or
    from the first generator: the regions of a ``--regions`` world, and for occluders other
    than 'v1' the generator version and the occluder parameters. Empty for every world the
    first generator wrote, so their manifests (and sha256) are unchanged."""
    from ludo_sim.synth.render import LEAF_CLUMP_M

    out: dict = {}
    named = PRESETS.get(preset.name)
    if named is not None and preset.regions != named.regions:
        out['regions'] = list(preset.regions)
    if preset.occluders != FIRST_OCCLUDERS or preset.vehicles != FIRST_VEHICLES:
        out['generator_version'] = preset.generator_version
    if preset.vehicles != FIRST_VEHICLES:
        out['vehicles'] = {'model': preset.vehicles, 'components': 'meshes.VEHICLE_DETAILS'}
    if preset.occluders != FIRST_OCCLUDERS:
        occ = OCCLUDERS[preset.occluders]
        out['occluders'] = {
            'model': preset.occluders,
            'foliage_extinction_per_m': occ.foliage_extinction,
            'leaf_clump_m': LEAF_CLUMP_M,
            'canopy_radius_m': list(occ.canopy_radius),
        }
    return out


def _identity(preset: Preset, seed: int, grid: GridSpec) -> dict:
    """What a resumed run must share with the run that started the world."""
    return {
        'preset': preset.name,
        'seed': int(seed),
        'slice_size': preset.slice_size,
        'panorama_size': list(preset.panorama_size),
        'grid': {'xs': list(grid.xs), 'ys': list(grid.ys), 'zs': list(grid.zs)},
        **generator_fields(preset),
    }


def check_out(out: Path, overwrite: bool = False, resume: bool = False) -> None:
    """Refuse an unusable --out before any work: not a directory, not creatable, not
    writable, or not empty (unless --force / --resume)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f'--out {out} exists and is not a directory')
    parent = next((p for p in (out, *out.parents) if p.exists()), None)
    if parent is None or not parent.is_dir():
        raise ValueError(f'--out {out}: {parent} is not a directory')
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f'--out {out}: {parent} is not writable')
    if resume:
        if not (out / MANIFEST).is_file():
            raise ValueError(
                f'--resume: {out} holds no world started by `ludo dataset synth` '
                f'(no {MANIFEST}); run without --resume'
            )
        return
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(
            f'--out {out} is not empty (pass --force to write into it, or '
            '--resume to finish an interrupted world)'
        )


def _model_options(identity: dict, diff: list[str]) -> str:
    """The `dataset synth` options that give a started world's models, where they differ:
    a world without the fields is the first generator's (``v1`` / ``plain``), the defaults
    before v2 / detailed."""
    if not {'generator_version', 'occluders', 'vehicles'} & set(diff):
        return ''
    occluders = (identity.get('occluders') or {}).get('model', FIRST_OCCLUDERS)
    vehicles = (identity.get('vehicles') or {}).get('model', FIRST_VEHICLES)
    return f': --occluders {occluders} --vehicles {vehicles}'


def _start_manifest(out: Path, identity: dict, resume: bool) -> None:
    path = out / MANIFEST
    if resume:
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f'--resume: cannot read {path} ({exc}); use --force') from None
        if old.get('complete', True) and 'identity' not in old:
            raise ValueError(f'--resume: {out} is a complete world; nothing to resume')
        theirs = old.get('identity', {k: old.get(k) for k in identity})
        diff = sorted(k for k in {*identity, *theirs} if theirs.get(k) != identity.get(k))
        if diff:
            raise ValueError(
                f'--resume: {out} was started with '
                + ', '.join(f'{k}={theirs.get(k)!r}' for k in diff)
                + '; this run has '
                + ', '.join(f'{k}={identity.get(k)!r}' for k in diff)
                + f' (pass the same options{_model_options(theirs, diff)}, or --force)'
            )
    # complete=False until the very end: a reader of an interrupted world is told so
    path.write_text(
        json.dumps(
            {'generator': 'ludo_sim.synth', 'complete': False, 'identity': identity, **identity},
            indent=1,
        )
        + '\n'
    )


def generate_world(
    out: Path,
    preset: Preset,
    seed: int = 0,
    workers: int | None = None,
    progress: bool = True,
    overwrite: bool = False,
    grid: GridSpec = PAPER_GRID,
    resume: bool = False,
) -> WorldSummary:
    """Render and write a whole world; returns every slice annotation and the manifest.

    ``world.json`` says ``"complete": false`` from the first file written until the last, so
    an interrupted run leaves a world that ``ludo dataset check`` reports as incomplete;
    ``resume=True`` keeps the layers an earlier run finished (same preset/seed/grid) and
    renders the rest.

    Over 80 lines: the resumable world build, layer by layer.
    """
    out = Path(out)
    preset.validate()
    check_out(out, overwrite, resume)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f'--out {out}: cannot create it ({exc.strerror or exc})') from None
    _start_manifest(out, _identity(preset, seed, grid), resume)
    envs = plan_envs(preset)
    for env, _ in envs:
        sdir = subregion_dir(out, env)
        sdir.mkdir(parents=True, exist_ok=True)
        (sdir / ORIGIN_FILE).write_text(
            json.dumps(subregion_origin(env.region, env.subregion).to_dict()) + '\n'
        )
    tasks = [
        (str(out), preset, int(seed), env, classes, k, grid)
        for env, classes in envs
        for k in range(len(grid.zs))
    ]
    annotations: list[ViewAnnotation] = []
    if resume:
        todo = []
        for t in tasks:
            done = _read_layer(t)
            if done is None:
                todo.append(t)
            else:
                annotations.extend(done)
        tasks = todo
    per_task = grid.shape[0] * grid.shape[1]
    total = sum(per_task * len(t[4]) for t in tasks)
    workers = max(1, min(int(workers or os.cpu_count() or 1), max(1, len(tasks))))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit='slice', desc=f'synth {preset.name}', smoothing=0.05)
        if resume:
            bar.write(
                f'resuming: {len(annotations)} slices of finished layers kept, {total} to render'
            )
    pool = None
    try:
        if workers == 1:
            results = map(render_layer, tasks)
        else:
            ctx = mp.get_context('fork' if 'fork' in mp.get_all_start_methods() else 'spawn')
            pool = ctx.Pool(workers, initializer=_ignore_sigint)
            # whole trials per worker when there are many (each worker builds a trial's scene once)
            chunk = len(grid.zs) if len(envs) >= 4 * workers else 1
            results = pool.imap(render_layer, tasks, chunksize=chunk)
        for res in results:
            annotations.extend(res)
            if bar is not None:
                bar.update(len(res))
        if pool is not None:
            pool.close()
            pool.join()
            pool = None
    finally:
        if pool is not None:  # an error or Ctrl-C: stop the workers, keep what was written
            pool.terminate()
            pool.join()
        if bar is not None:
            bar.close()
    manifest = {
        'generator': 'ludo_sim.synth',
        'complete': True,
        'format_version': 1,
        'mask_dir': MASK_DIR,
        'preset': preset.name,
        **generator_fields(preset),
        'seed': int(seed),
        'slice_size': preset.slice_size,
        'slice_focal_px': round(preset.slice_focal, 4),
        'panorama_size': list(preset.panorama_size),
        'panorama_hfov_deg': PANORAMA_HFOV_DEG,
        'panorama_focal_px': round(
            (preset.panorama_size[0] / 2) / math.tan(math.radians(PANORAMA_HFOV_DEG) / 2), 4
        ),
        'grid': {'xs': list(grid.xs), 'ys': list(grid.ys), 'zs': list(grid.zs)},
        'counts': {  # as `ludo dataset info` counts them: AOD envs, open area apart
            'multi_target_envs': sum(1 for e, _ in envs if not e.is_open_area),
            'open_area_envs': sum(1 for e, _ in envs if e.is_open_area),
            'single_target_envs': sum(len(c) for e, c in envs if not e.is_open_area),
            'open_area_single_target_envs': sum(len(c) for e, c in envs if e.is_open_area),
            'slices': len(annotations),
            'panoramas': len(envs) * grid.num_views,
        },
        'envs': [
            {
                'env': str(env),
                'classes': list(classes),
                'origin': subregion_origin(env.region, env.subregion).to_dict(),
            }
            for env, classes in envs
        ],
    }
    manifest.update(occlusion_stats(annotations, grid))
    manifest['envs'] = _env_details(seed, preset, envs)
    tmp = out / f'.{MANIFEST}.tmp'
    tmp.write_text(json.dumps(manifest, indent=1) + '\n')
    tmp.replace(out / MANIFEST)  # the last write: from here on the world is complete
    return WorldSummary(out, preset, int(seed), annotations, manifest)


def _env_details(
    seed: int, preset: Preset, envs: list[tuple[EnvId, tuple[str, ...]]]
) -> list[dict]:
    details = []
    for env, classes in envs:
        trial = preset_trial(seed, preset, env, classes)
        lt = trial.lighting
        details.append(
            {
                'env': str(env),
                'scenario': trial.subregion.scenario.name,
                'origin': subregion_origin(env.region, env.subregion).to_dict(),
                'targets': [
                    {
                        'target_id': t.target_id,
                        'class': t.class_key,
                        'x': round(t.x, 3),
                        'y': round(t.y, 3),
                        'heading': round(t.heading % 360, 3),
                        'placement': t.placement,
                    }
                    for t in trial.targets
                ],
                'lighting': {
                    'sun_azimuth': round(lt.sun_azimuth, 2),
                    'sun_elevation': round(lt.sun_elevation, 2),
                    'visibility_m': round(lt.visibility, 1),
                },
            }
        )
    return details
