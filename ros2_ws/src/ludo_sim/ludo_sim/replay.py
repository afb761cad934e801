"""The replay simulator's pure core: episodes over a dataset, decisions applied by the one rule
set.

``replay_node.ReplayNode`` is a thin ROS shell around this module; everything that decides what
happens in an episode lives here and is tested without rclpy:

* ``ReplayCore`` runs the evaluation episodes ``ludo_sim.aod.schedule.episode_starts`` schedules
  (the same function the in-process evaluator calls, so "episode k of seed s" is the same
  environment and start view in both), applies each ``PolicyDecision`` with
  ``Dynamics.transition`` (the rules of the Gymnasium env: there is no second copy here), and
  builds the ``EpisodeResult`` from the perception result of the final view.
* ``DatasetFrames`` reads what one observation shows (slice, semantic mask, target box, camera
  pose, geodetic fix) from a LUDO dataset; ``TableFrames`` draws stand-in frames from the tables
  alone (tests and benchmarks without a dataset).

Recognition: the episode's recognition is the *live* perception result of the final view (the
classifier node's ``ClassificationResult``), not the table's cached prediction. The final reward
is eq. 3 with that recognition (``ludo_sim.aod.reward.reward``); when the live result agrees
with the cache (it must, for the same classifier: the ROS path is tested against the
in-process evaluator) the episode is exactly the in-process one. A final view that is not
localisable, or an out-of-bounds ending, is never recognised; such an ``EpisodeResult`` has
``predicted_label = null``.

Final observation: an episode that ends on its T_max-th move ends at a view nobody has seen yet,
so the core asks for one more observation of that view (``Step.kind == 'final'``); perception
classifies it and no decision is taken on it (the policy node knows this from the same rules).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ludo_msgs_py.actions import from_flat
from ludo_msgs_py.classes import CLASS_KEYS
from ludo_msgs_py.params import NodeParams, Param, pick
from ludo_msgs_py.records import ClassificationResult, EpisodeResult, PolicyDecision
from ludo_sim.aod import reward as rewards
from ludo_sim.aod import rules
from ludo_sim.aod.core import Dynamics, EnvConfig
from ludo_sim.aod.tables import ViewTables, load_tables
from ludo_sim.images import crop_region, read_mask, read_rgb

MOTIONS = ('teleport', 'vehicle')
BOX_SOURCES = ('annotations', 'detector')  # where the box the patch is classified at comes from
# dataset ground sampling distance at the image centre, 120 m (docs/DESIGN.md §5)
NOMINAL_GSD_M = 0.09
NOMINAL_RANGE_M = 120.0


EPISODE_PARAMS: tuple[Param, ...] = (
    Param('artifacts', 'artifacts', 'holds cache/split<k>/<part> (the per-view tables)'),
    Param('tables', '', "a ViewTables directory instead of the artifacts' cache"),
    Param('split', 1, '1 (by trial) or 2 (by region)', choices=(1, 2)),
    Param('part', 'test', 'the part of the split', choices=('train', 'test')),
    Param('episodes', 20, 'episodes to run', low=1),
    Param('seed', 0, 'evaluation seed (same seed = the episodes of `ludo policy eval`)'),
    Param('env', '', "pin one environment, e.g. '3-1-4/2'"),
    Param('start_view', -1, 'pin the start view (-1: drawn from the seed)'),
    Param('t_max', rules.T_MAX, 'decisions per episode at most (T_max)', low=1),
    Param('max_range', rules.MAX_RANGE, 'moves of 1..A cells (A)', low=1),
    Param(
        'oob', rules.OOB, 'out-of-bounds moves: end the episode or masked', choices=rules.OOB_MODES
    ),
    Param('gamma', rules.GAMMA, 'discount of the return', low=0.0, high=1.0),
)
"""The episode parameters the replay and the policy node share (``ludo run`` sets both)."""

REPLAY_PARAMS = NodeParams(
    'replay_sim',
    (
        *pick(EPISODE_PARAMS, 'artifacts', 'tables'),
        Param('data', '', "dataset root; '' = stand-in frames drawn from the tables"),
        *pick(EPISODE_PARAMS, 'split', 'part', 'episodes', 'seed', 'env', 'start_view'),
        Param(
            'rate_hz',
            0.0,
            'most observations per second (0: as fast as the graph answers)',
            low=0.0,
            runtime=True,
        ),
        Param(
            'motion',
            'teleport',
            'teleport (decisions move the UAV at once) or vehicle (follow /ludo/vehicle/state)',
            choices=MOTIONS,
        ),
        *pick(EPISODE_PARAMS, 't_max', 'max_range', 'oob', 'gamma'),
        Param(
            'min_observation_subscribers',
            2,
            'wait for this many subscribers of the image (perception + policy)',
            low=0,
        ),
        Param('min_result_subscribers', 0, 'wait for this many subscribers of the results', low=0),
        Param(
            'result_timeout_s',
            10.0,
            "seconds for the final view's perception result",
            low=0.0,
            above=True,
            runtime=True,
        ),
        Param(
            'vehicle_timeout_s',
            60.0,
            'seconds for the vehicle to reach the decided cell',
            low=0.0,
            above=True,
            runtime=True,
        ),
        Param(
            'arrive_tolerance_m',
            2.0,
            'the vehicle is at the cell within this',
            low=0.0,
            above=True,
        ),
        Param('exit_when_done', False, 'exit after the last episode', runtime=True),
        Param('policy_name', '', "the policy's name in the results ('': from its decisions)"),
        Param('slice_size', 0, 'publish slices resized to N x N px (0: as stored)', low=0),
        Param(
            'boxes',
            'annotations',
            "annotations: publish the dataset's target box; detector: publish the full frame "
            'and the slice camera instead (the detection node finds the box)',
            choices=BOX_SOURCES,
        ),
        Param(
            'resend_after_s',
            2.0,
            'publish an unanswered observation again after this long, same stamp (0: never)',
            low=0.0,
            runtime=True,
        ),
    ),
)
"""Every parameter of the replay_sim node (``replay_node``), its YAML and ``--help``."""


def load_episode_tables(params: dict[str, Any]) -> ViewTables:
    """The tables a node's episodes run on: ``tables`` (a directory) when given, else the
    cache of ``artifacts``/``split``/``part`` (``ludo_sim.aod.tables.load_tables``)."""
    if params['tables']:
        return ViewTables.load(params['tables'])
    return load_tables(params['artifacts'], params['split'], params['part'])


@dataclass(frozen=True)
class EpisodePlan:
    """What a node's episode parameters (``EPISODE_PARAMS``) give: the tables, the environment,
    its dynamics and the scheduled episodes (env [N], start view [N])."""

    tables: ViewTables
    config: EnvConfig
    dynamics: Dynamics
    envs: np.ndarray
    starts: np.ndarray


def episode_plan(params: dict[str, Any]) -> EpisodePlan:
    """The replay's and the policy node's episodes from their (shared) episode parameters."""
    tables = load_episode_tables(params)
    config = EnvConfig(
        t_max=params['t_max'],
        max_range=params['max_range'],
        oob=params['oob'],
        reward=rewards.RewardConfig(gamma=params['gamma']),
    )
    dynamics = Dynamics(tables, config)
    envs, starts = schedule(
        tables,
        config,
        params['episodes'],
        params['seed'],
        params['env'],
        params['start_view'],
        dynamics,
    )
    return EpisodePlan(tables, config, dynamics, envs, starts)


class ReplayError(ValueError):
    """Root of the replay's errors (bad parameters, data that does not fit the tables)."""


class Unsynchronised(ReplayError):
    """A decision that does not belong to the observation being decided (dropped and counted)."""


class DropCounter:
    """Counts dropped input per (topic, reason) and reports it without flooding the log.

    docs/DESIGN.md §4: malformed, mistyped or unsynchronised input is dropped and counted, the node
    keeps running. The first ``verbose`` drops of each kind of problem (topic + message without its
    numbers) are reported in full, then every 100th. Shared by the replay, perception and policy
    nodes.
    """

    def __init__(self, report: Any = None, verbose: int = 3):
        self.report, self.verbose = report, int(verbose)
        self.counts: dict[str, int] = {}
        self.reasons: dict[str, int] = {}
        self._kinds: dict[tuple[str, str], int] = {}

    def __call__(self, topic: str, reason: str, detail: str) -> None:
        n = self.counts[topic] = self.counts.get(topic, 0) + 1
        self.reasons[reason] = self.reasons.get(reason, 0) + 1
        kind = (topic, re.sub(r'[-+0-9.e]+', '#', detail)[:60])
        m = self._kinds[kind] = self._kinds.get(kind, 0) + 1
        if self.report is not None and (m <= self.verbose or m % 100 == 0):
            self.report(f'dropped {reason} message on {topic} ({n} so far): {detail}')

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def summary(self) -> str:
        if not self.counts:
            return 'dropped 0 messages'
        return (
            f'dropped {self.total} messages ('
            + ', '.join(f'{t}: {n}' for t, n in sorted(self.counts.items()))
            + '; '
            + ', '.join(f'{r}: {n}' for r, n in sorted(self.reasons.items()))
            + ')'
        )


# --------------------------------------------------------------------------- frames
@dataclass(frozen=True, eq=False)
class Frame:
    """Everything the sim publishes for one (environment, view)."""

    image: np.ndarray  # uint8 [H, W, 3] RGB slice
    mask: np.ndarray | None  # uint8 [H, W] semantic ids, None when the data has none
    box: tuple[int, int, int, int]  # the region to classify, slice pixels
    position: tuple[float, float, float]  # ENU metres in ludo_map
    azimuth_deg: float
    pitch_deg: float
    geo: tuple[float, float, float] | None  # WGS-84 lat, lon (deg), alt (m above take-off)
    panorama: np.ndarray | None = None  # uint8 [H, W, 3] the full frame (``full_frames``)
    patch: tuple[float, float, float] | None = None  # the slice camera: focal, cx, cy (px)

    @property
    def size(self) -> tuple[int, int]:
        h, w = self.image.shape[:2]
        return w, h


class FrameSource(Protocol):
    def frame(self, env_index: int, view: int) -> Frame: ...


def nominal_intrinsics(width: int, height: int) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) of a patch: pinhole with the dataset's GSD at the nominal 120 m range.

    The dataset does not publish its camera; slices keep 0.09 m/px at 120 m, so f = 120 / 0.09 px.
    """
    f = NOMINAL_RANGE_M / NOMINAL_GSD_M
    return f, f, (width - 1) / 2.0, (height - 1) / 2.0


# the height above the ground of the point the dataset's slices are centred on (the target's
# 3-D box centre): 0.5 m puts the slice centre on the target's panorama box, mean offset
# -0.01 / -0.04 px (x / y) over 508 clear views of mini A 1-1-4 (0.2 / 0.16 px at 0 / 0.75 m)
TARGET_CENTRE_HEIGHT_M = 0.5


def patch_camera(ann: Any, origin: Any) -> tuple[float, float, float]:
    """(focal, cx, cy) of a slice's camera: the full frame's camera (same rotation and centre)
    with the dataset's slice focal and the principal point that puts the target's centre (its
    ground point ``target_lat/lon`` + ``TARGET_CENTRE_HEIGHT_M``) in the middle, as the synthetic
    world renders it. Where the patch camera looks, not where the target's box is."""
    from ludo_sim.geodesy import geodetic_to_enu
    from ludo_sim.grid import camera_rotation

    x, y, _ = geodetic_to_enu(ann.target_lat, ann.target_lon, origin.alt, origin)
    c = camera_rotation(ann.camera_azimuth, ann.camera_pitch) @ (
        np.array([x, y, TARGET_CENTRE_HEIGHT_M]) - np.array([ann.rel_x, ann.rel_y, ann.rel_z])
    )
    if c[2] <= 1e-6:
        raise ReplayError(f'{ann.slice_path}: the target is behind the camera')
    f = nominal_intrinsics(ann.image_width, ann.image_height)[0]
    return (
        f,
        (ann.image_width - 1) / 2 - f * c[0] / c[2],
        (ann.image_height - 1) / 2 - f * c[1] / c[2],
    )


class DatasetFrames:
    """Frames of a LUDO dataset for the environments
    of ``tables`` (names ``<env>/<target id>``); with ``full_frames`` also each view's
    panorama and its slice camera (``patch_camera``)."""

    def __init__(
        self,
        root: str | Path,
        tables: ViewTables,
        dataset: Any = None,
        cache_size: int = 64,
        full_frames: bool = False,
    ):
        from ludo_sim.dataset import LudoDataset

        self.root = Path(root)
        # only the tables' environments: the replay never reads the others (40 % of the mini
        # world is a split's test part)
        envs = {name.partition('/')[0] for name in tables.env_names}
        self.dataset = dataset if dataset is not None else LudoDataset.open(self.root, envs=envs)
        if self.dataset.grid != tables.grid:
            raise ReplayError(
                f'{self.root}: dataset grid {self.dataset.grid.shape} differs from the tables\' '
                f'grid {tables.grid.shape} (the cache was built from other data)'
            )
        self.views: list[Sequence[Any]] = []
        for name in tables.env_names:
            env, _, target = name.partition('/')
            try:
                self.views.append(self.dataset.target(env, int(target)).views)
            except (KeyError, ValueError) as exc:
                raise ReplayError(
                    f'{self.root}: environment {name!r} of the tables is not in the dataset '
                    f'({exc})'
                ) from None
        self._cache: dict[tuple[int, int], Frame] = {}
        self._cache_size = int(cache_size)
        self.full_frames = bool(full_frames)
        self._origins: dict[str, Any] = {}

    def frame(self, env_index: int, view: int) -> Frame:
        key = (int(env_index), int(view))
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        views = self.views[key[0]]
        ann = views[key[1]] if key[1] < len(views) else None
        if ann is None:
            raise ReplayError(f'environment index {key[0]} has no view {key[1]} in {self.root}')
        image = read_rgb(self.root / ann.slice_path)
        mask = read_mask(self.root / ann.mask_path) if ann.mask_path else None
        if mask is not None:
            mask = np.clip(mask, 0, 255).astype(np.uint8)
        box = crop_region(ann.bbox, ann.occlusion, ann.image_width, ann.image_height)
        geo = (ann.uav_lat, ann.uav_lon, ann.uav_alt)
        frame = Frame(
            image,
            mask,
            tuple(int(v) for v in box),
            (float(ann.rel_x), float(ann.rel_y), float(ann.rel_z)),
            float(ann.camera_azimuth),
            float(ann.camera_pitch),
            geo if all(math.isfinite(v) for v in geo) else None,
            *(self._full_frame(ann) if self.full_frames else ()),
        )
        if len(self._cache) >= self._cache_size:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = frame
        return frame

    def _full_frame(self, ann: Any) -> tuple[np.ndarray, tuple[float, float, float]]:
        """The view's panorama and slice camera; ReplayError when the data has neither."""
        from ludo_sim.geodesy import GeoOrigin

        env = str(ann.env)
        if env not in self._origins:
            found = self.dataset.origin(ann.env)
            if found is None:
                raise ReplayError(f'{self.root}: environment {env} has no origin.json')
            self._origins[env] = GeoOrigin.from_dict(found, f'{env} origin.json')
        path = self.dataset.panorama_image_path(ann.env, self.dataset.cell_of(ann))
        if not path.is_file():
            raise ReplayError(f'{path}: no panorama (full frame) of this view')
        return read_rgb(path), patch_camera(ann, self._origins[env])


def resized(frame: Frame, size: int) -> Frame:
    """The frame as if the slice were ``size`` x ``size`` px (image area/linear, mask nearest, box
    scaled): benchmarks at the dataset's 300 px from a world with smaller slices."""
    import cv2

    w, h = frame.size
    if size <= 0 or (w, h) == (size, size):
        return frame
    interp = cv2.INTER_AREA if size < w else cv2.INTER_LINEAR
    image = cv2.resize(frame.image, (size, size), interpolation=interp)
    mask = (
        None
        if frame.mask is None
        else cv2.resize(frame.mask, (size, size), interpolation=cv2.INTER_NEAREST)
    )
    sx, sy = size / w, size / h
    x0, y0, x1, y1 = frame.box
    box = (
        int(round(x0 * sx)),
        int(round(y0 * sy)),
        max(int(round(x1 * sx)), 1),
        max(int(round(y1 * sy)), 1),
    )
    patch = frame.patch
    if patch is not None:
        patch = (patch[0] * sx, (patch[1] + 0.5) * sx - 0.5, (patch[2] + 0.5) * sy - 0.5)
    return Frame(
        image,
        mask,
        box,
        frame.position,
        frame.azimuth_deg,
        frame.pitch_deg,
        frame.geo,
        frame.panorama,
        patch,
    )


def arrived(grid: Any, view: int, position_enu: Sequence[float], tolerance_m: float) -> bool:
    """Vehicle mode: the reported position snaps to the cell of ``view`` and is within
    tolerance."""
    target = grid.cell_of_index(int(view))
    if grid.nearest_cell(*position_enu) != target:
        return False
    return max(abs(a - b) for a, b in zip(grid.position(target), position_enu)) <= tolerance_m


class TableFrames:
    """Stand-in frames drawn from the tables alone: a grey patch with a white box at ``bbox``.

    For tests and benchmarks of the graph without a dataset (the perception node is then not
    meaningful: its result will not match the table's prediction).
    """

    def __init__(
        self, tables: ViewTables, size: int = 128, origin: tuple[float, float] = (31.2, 121.5)
    ):
        from ludo_sim.grid import look_at_centre

        self.tables, self.size, self.origin = tables, int(size), origin
        self._look = look_at_centre

    def frame(self, env_index: int, view: int) -> Frame:
        s = self.size
        rng = np.random.default_rng(env_index * 100_003 + view)
        image = rng.integers(40, 90, size=(s, s, 3), dtype=np.uint8)
        x0, y0, x1, y1 = (
            (np.asarray(self.tables.bbox[env_index, view], np.float64) * s).round().astype(int)
        )
        if not (x1 > x0 and y1 > y0):
            x0, y0, x1, y1 = s // 3, s // 3, 2 * s // 3, 2 * s // 3
        image[y0:y1, x0:x1] = 235
        mask = np.zeros((s, s), np.uint8)
        mask[y0:y1, x0:x1] = 1
        cell = self.tables.grid.cell_of_index(int(view))
        x, y, z = self.tables.grid.position(cell)
        azimuth, pitch = self._look(x, y, z)
        lat = self.origin[0] + y / 111_320.0
        lon = self.origin[1] + x / (111_320.0 * math.cos(math.radians(self.origin[0])))
        return Frame(
            image,
            mask,
            (int(x0), int(y0), int(x1), int(y1)),
            (x, y, z),
            azimuth,
            pitch,
            (lat, lon, z),
        )


# --------------------------------------------------------------------------- episodes
@dataclass(frozen=True)
class ObservationRequest:
    """One observation the node must publish (all its messages stamped ``stamp_ns``)."""

    stamp_ns: int
    episode: int
    env_index: int
    view: int
    t: int
    final: bool  # the final view of an episode: classified, never decided on


@dataclass
class Episode:
    index: int
    env_index: int
    start_view: int
    view: int
    t: int = 0
    actions: list[int] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    distance: int = 0
    terminated: bool = False
    out_of_bounds: bool = False
    last_is_stop: bool = False
    last_range: int = 0
    observation_stamp: int | None = None  # stamp of the observation awaiting a decision
    final_stamp: int | None = None  # stamp whose classification decides recognition
    stamps: list[int] = field(default_factory=list)


@dataclass(frozen=True)
class Step:
    """What the node does after a decision: 'observe' (next view), 'final' (publish the final
    view, then wait for its classification) or 'result' (wait for the classification of
    ``stamp_ns``, already published)."""

    kind: str
    view: int
    stamp_ns: int | None = None


@dataclass(frozen=True)
class Finished:
    """A finished episode: the record to publish and the row for reports."""

    result: EpisodeResult
    row: dict[str, Any]


def schedule(
    tables: ViewTables,
    config: EnvConfig,
    episodes: int,
    seed: int,
    env_name: str = '',
    start_view: int = -1,
    dynamics: Dynamics | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(env [N], start view [N]) of the replay's episodes.

    Default: ``episode_starts(dynamics, episodes, evaluation_seeds(seed)[0])``, exactly the
    episodes ``ludo policy eval --seed seed`` runs. ``env_name`` pins the environment (start views
    still drawn from the seed), ``start_view >= 0`` pins the start view too.
    """
    from ludo_sim.aod.schedule import episode_starts, evaluation_seeds

    dyn = dynamics if dynamics is not None else Dynamics(tables, config)
    env_seed, _ = evaluation_seeds(seed)
    if not env_name:
        envs, starts = episode_starts(dyn, episodes, env_seed)
    else:
        if env_name not in tables.env_names:
            raise ReplayError(
                f'env {env_name!r} is not one of the tables\' environments '
                f'({", ".join(tables.env_names[:6])}{", ..." if tables.num_envs > 6 else ""})'
            )
        env = tables.env_names.index(env_name)
        envs = np.full(int(episodes), env, np.int64)
        u = np.random.default_rng(env_seed).random(int(episodes))
        _, starts = dyn.sample_start(None, u, envs)
    starts = np.asarray(starts, np.int64)
    if start_view >= 0:
        e = int(envs[0])
        if not (
            start_view < tables.num_views
            and tables.valid[e, start_view]
            and tables.localisable[e, start_view]
        ):
            raise ReplayError(
                f'start_view {start_view} is not a valid, localisable view of '
                f'{tables.env_names[e]!r}'
            )
        starts = np.full(int(episodes), int(start_view), np.int64)
    return np.asarray(envs, np.int64), starts


_ENV_RE = re.compile(r'[A-Za-z0-9]+-[0-9]+-[0-9]+')


def _record_env(name: str) -> tuple[str, int]:
    """(env_id, target_id) of a tables name ``<region>-<sub>-<trial>/<target>`` for EpisodeResult.

    Names of synthetic tables that do not follow the dataset rule map to ``<alnum>-0-0``.
    """
    env, _, target = name.partition('/')
    if _ENV_RE.fullmatch(env) is None:
        env = (re.sub(r'[^A-Za-z0-9]', '', env) or 'env') + '-0-0'
    return env, int(target) if target.isdigit() else 0


class ReplayCore:
    """Runs scheduled episodes one observation at a time; no ROS, no clock, no I/O.

    The node calls ``next_request(stamp)`` to learn what to publish, ``apply(decision)`` when a
    decision arrives, ``offer_classification(result)`` for every perception result and
    ``finish()`` once ``ready()``; ``abort(reason)`` ends the current episode as a failure
    (perception or vehicle timeout).
    """

    def __init__(
        self,
        tables: ViewTables,
        config: EnvConfig,
        envs: np.ndarray,
        starts: np.ndarray,
        dynamics: Dynamics | None = None,
    ):
        self.tables, self.config = tables, config
        self.dynamics = (
            dynamics
            if dynamics is not None and dynamics.config == config
            else Dynamics(tables, config)
        )
        self.envs, self.starts = np.asarray(envs, np.int64), np.asarray(starts, np.int64)
        if self.envs.shape != self.starts.shape or self.envs.ndim != 1:
            raise ReplayError(
                f'envs and starts must be equal 1-d arrays, got {self.envs.shape} and '
                f'{self.starts.shape}'
            )
        self.episode: Episode | None = None
        self.next_index = 0
        self.finished = 0
        self.results: dict[int, ClassificationResult] = {}
        self.disagreements = 0  # live recognition differed from the cached prediction
        self.failures = 0  # episodes ended by abort()

    @property
    def num_episodes(self) -> int:
        return int(self.envs.size)

    @property
    def done(self) -> bool:
        return self.finished >= self.num_episodes and self.episode is None

    @property
    def awaiting(self) -> str:
        """'start' (publish the next episode), 'decision', 'result' or 'done'."""
        if self.episode is None:
            return 'done' if self.next_index >= self.num_episodes else 'start'
        return 'result' if self.episode.terminated else 'decision'

    # ---------------------------------------------------------------- publishing
    def next_request(self, stamp_ns: int) -> ObservationRequest | None:
        """The observation to publish now: the next episode's first view, or the view the last
        decision led to (``stamp_ns`` becomes its stamp). None when nothing is to be published."""
        ep = self.episode
        if ep is None:
            if self.next_index >= self.num_episodes:
                return None
            k = self.next_index
            self.next_index += 1
            ep = self.episode = Episode(
                k, int(self.envs[k]), int(self.starts[k]), int(self.starts[k])
            )
            self.results.clear()
        elif ep.observation_stamp is not None or (ep.terminated and ep.final_stamp is not None):
            return None  # already published, waiting
        stamp = int(stamp_ns)
        if ep.stamps and stamp <= ep.stamps[-1]:
            raise ReplayError(f'stamp {stamp} is not after the previous one {ep.stamps[-1]}')
        ep.stamps.append(stamp)
        if ep.terminated:
            ep.final_stamp = stamp
        else:
            ep.observation_stamp = stamp
        return ObservationRequest(stamp, ep.index, ep.env_index, ep.view, ep.t, ep.terminated)

    # ---------------------------------------------------------------- decisions
    def check(self, decision: PolicyDecision) -> None:
        """Raise ``Unsynchronised`` unless the decision answers the observation being decided."""
        ep = self.episode
        if ep is None or ep.terminated or ep.observation_stamp is None:
            raise Unsynchronised(
                f'decision for stamp {decision.stamp_ns}: no observation is awaiting a decision'
            )
        if decision.stamp_ns != ep.observation_stamp:
            raise Unsynchronised(
                f'decision for stamp {decision.stamp_ns}, the observation awaiting one has '
                f'stamp {ep.observation_stamp}'
            )
        if decision.step != ep.t:
            raise Unsynchronised(f'decision step {decision.step}, the episode is at step {ep.t}')
        cell = tuple(self.tables.grid.cell_of_index(ep.view))
        if tuple(decision.current_cell) != cell:
            raise Unsynchronised(
                f'decision from cell {list(decision.current_cell)}, the UAV is at {list(cell)}'
            )
        if decision.max_range != self.config.max_range:
            raise Unsynchronised(
                f'decision max_range {decision.max_range}, the environment has '
                f'{self.config.max_range}'
            )

    def apply(self, decision: PolicyDecision) -> Step:
        """Apply a decision with ``Dynamics.transition``; ``Unsynchronised`` if it does not fit."""
        self.check(decision)
        ep = self.episode
        assert ep is not None
        action = decision.flat_action
        tr = self.dynamics.transition(ep.env_index, ep.view, ep.t, action)
        old_view = ep.view
        ep.actions.append(int(action))
        ep.rewards.append(float(tr.reward))
        ep.view, ep.t = int(tr.view), int(tr.t)
        ep.distance += int(tr.distance)
        ep.last_is_stop = bool(self.dynamics.action_is_stop[action])
        ep.last_range = int(tr.distance)
        ep.observation_stamp = None
        if not bool(tr.terminated):
            return Step('observe', ep.view)
        ep.terminated = True
        ep.out_of_bounds = bool(tr.out_of_bounds)
        if ep.view != old_view:
            return Step('final', ep.view)
        ep.final_stamp = ep.stamps[-1]
        return Step('result', ep.view, ep.final_stamp)

    # ---------------------------------------------------------------- perception
    def offer_classification(self, result: ClassificationResult) -> bool:
        """Keep a perception result if it is about an observation of the current episode."""
        ep = self.episode
        if ep is None or result.stamp_ns not in ep.stamps:
            return False
        self.results[result.stamp_ns] = result
        return True

    def ready(self) -> bool:
        ep = self.episode
        return bool(
            ep is not None
            and ep.terminated
            and ep.final_stamp is not None
            and ep.final_stamp in self.results
        )

    def finish(self, policy: str, failure: str | None = None) -> Finished:
        """End the current episode; recognition from the final view's classification."""
        ep = self.episode
        if ep is None:
            raise ReplayError('finish: no episode is running')
        tables = self.tables
        label = CLASS_KEYS[int(tables.class_index[ep.env_index])]
        result = (
            None
            if failure
            else self.results.get(ep.final_stamp)
            if ep.final_stamp is not None
            else None
        )
        applies = (
            ep.terminated
            and not ep.out_of_bounds
            and failure is None
            and bool(tables.valid[ep.env_index, ep.view])
            and bool(tables.localisable[ep.env_index, ep.view])
        )
        predicted = result.label if (result is not None and applies) else None
        recognised = predicted == label
        cached = (
            bool(self.dynamics.recognisable[ep.env_index, ep.view])
            and ep.terminated
            and not ep.out_of_bounds
        )
        if failure is None and result is not None and recognised != cached:
            self.disagreements += 1
        rewards_ = self._final_rewards(ep, recognised)
        if failure is not None:
            self.failures += 1
        finished = self._finished(ep, policy, rewards_, recognised, label, predicted, failure)
        self.episode = None
        self.finished += 1
        self.results.clear()
        return finished

    def _final_rewards(self, ep: Episode, recognised: bool) -> list[float]:
        """The episode's rewards, the last one eq. 3 with the live recognition."""
        rewards_ = list(ep.rewards)
        if rewards_:
            rewards_[-1] = float(
                rewards.reward(
                    True, recognised, ep.last_is_stop, ep.last_range, self.config.reward
                )
            )
        return rewards_

    def _finished(
        self,
        ep: Episode,
        policy: str,
        rewards_: list[float],
        recognised: bool,
        label: str,
        predicted: str | None,
        failure: str | None,
    ) -> Finished:
        """The ``EpisodeResult`` record and the evaluator-style row of an ended episode."""
        tables, grid = self.tables, self.tables.grid
        stamp = ep.final_stamp if ep.final_stamp is not None else ep.stamps[-1]
        env_name = tables.env_names[ep.env_index]
        env_id, target = _record_env(env_name)
        start_cell = grid.cell_of_index(ep.start_view)
        final_cell = grid.cell_of_index(ep.view)
        record = EpisodeResult(
            int(stamp),
            env_id,
            target,
            ep.index,
            policy,
            len(ep.actions),
            ep.distance,
            float(sum(rewards_)),
            recognised,
            label,
            predicted,
            start_cell,
            final_cell,
            ep.out_of_bounds,
        )
        row = {
            'episode': ep.index,
            'env': env_name,
            'env_index': ep.env_index,
            'start_view': ep.start_view,
            'start_cell': list(start_cell),
            'final_view': ep.view,
            'final_cell': list(final_cell),
            'actions': list(ep.actions),
            'recognised': recognised,
            'out_of_bounds': ep.out_of_bounds,
            'return': rewards.discounted(rewards_, self.config.reward),
            'undiscounted_return': float(sum(rewards_)),
            'distance': ep.distance,
            'label': label,
            'predicted_label': predicted,
            'failure': failure,
        }
        return Finished(record, row)

    def describe_action(self, action: int) -> str:
        kind, rng = from_flat(int(action), self.config.max_range)
        return f'{kind.name.lower()} {rng}'


def rebuild_row(
    dynamics: Dynamics,
    episode: int,
    env_index: int,
    start_view: int,
    actions: Sequence[int],
    result: EpisodeResult,
) -> tuple[dict[str, Any], list[str]]:
    """The report row of a graph episode from its decisions and its ``EpisodeResult``.

    For a consumer that saw the graph's records only (``ludo run``): the actions are rolled
    through ``Dynamics.transition`` from the scheduled start (the same rules the replay applied),
    recognition is the live one the ``EpisodeResult`` reports, and the final reward is eq. 3
    with it, as ``ReplayCore.finish`` computes it. Returns (row, problems): problems list every
    way the rolled-out episode disagrees with the result (then the row is not trustworthy).
    """
    tables, cfg = dynamics.tables, dynamics.config
    grid = tables.grid
    view, t = int(start_view), 0
    rewards_: list[float] = []
    distance, terminated, oob, last_stop, last_range = 0, False, False, False, 0
    problems: list[str] = []
    for n, a in enumerate(actions):
        if terminated:
            problems.append(f'{len(actions)} decisions, the episode ended after {n}')
            break
        tr = dynamics.transition(int(env_index), view, t, int(a))
        rewards_.append(float(tr.reward))
        view, t = int(tr.view), int(tr.t)
        distance += int(tr.distance)
        terminated, oob = bool(tr.terminated), bool(tr.out_of_bounds)
        last_stop, last_range = bool(dynamics.action_is_stop[int(a)]), int(tr.distance)
    if not terminated and result.recognised:
        problems.append('the decisions do not end the episode but it was recognised')
    # the final decision's reward with the live recognition (ReplayCore.finish does the same)
    if rewards_:
        rewards_[-1] = float(
            rewards.reward(True, result.recognised, last_stop, last_range, cfg.reward)
        )
    checks = {
        'start_cell': (tuple(result.start_cell), grid.cell_of_index(int(start_view))),
        'final_cell': (tuple(result.final_cell), grid.cell_of_index(view)),
        'steps': (result.steps, len(actions)),
        'distance': (result.distance, distance),
        'out_of_bounds': (result.out_of_bounds, oob),
    }
    problems += [
        f'{k}: result {a}, decisions give {b}'
        for k, (a, b) in checks.items()
        if tuple(np.atleast_1d(a)) != tuple(np.atleast_1d(b))
    ]
    row = {
        'episode': int(episode),
        'env': tables.env_names[int(env_index)],
        'env_index': int(env_index),
        'start_view': int(start_view),
        'start_cell': list(grid.cell_of_index(int(start_view))),
        'final_view': view,
        'final_cell': list(grid.cell_of_index(view)),
        'actions': [int(a) for a in actions],
        'recognised': bool(result.recognised),
        'out_of_bounds': oob,
        'return': rewards.discounted(rewards_, cfg.reward),
        'undiscounted_return': float(sum(rewards_)),
        'distance': distance,
        'label': result.label,
        'predicted_label': result.predicted_label,
        'steps': len(actions),
    }
    return row, problems
