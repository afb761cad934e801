"""What the agent observes at a view (paper:
image I, bbox b, lens azimuth alpha), shared by both env faces.

Keys of an observation (batched with a leading [B] axis in the vector env):
- ``features`` float32 [D] (or float16, ``feature_dtype``): frozen-backbone features of the slice
  (default; raw or scene-purified),
  or ``image`` uint8 [H, W, C] from a loader callback when features are not wanted/cached;
  neither in ``geometry`` mode.
- ``bbox`` float32 [4]: xmin, ymin, xmax, ymax normalised to 0..1.
- ``azimuth`` float32 [2]: (sin, cos) of the camera azimuth (continuous across north).
- ``prev_action`` int: the previous flat action, ``num_actions`` before the first decision.
- ``step`` int: decisions taken so far (0..T_max-1), so a policy can know the deadline.
- ``confidence`` float32 (only with ``ObservationConfig.confidence``): the classifier's max class
  probability on the view's crop, what the perception node publishes with its label.
- ``predicted`` int64 (only with ``ObservationConfig.predicted``): that label, the classifier's
  predicted class index (``ludo_msgs_py.classes``): a policy with memory can tell whether the
  views it has seen agree.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ludo_sim.aod.tables import ViewTables

ImageLoader = Callable[[int, int], np.ndarray]  # (env index, view index) -> uint8 [H, W, C]
OBS_MODES = ('features', 'image', 'geometry')
FEATURE_SOURCES = ('raw', 'purified')


@dataclass(frozen=True)
class ObservationConfig:
    mode: str = 'features'  # 'features' | 'image' | 'geometry'
    feature_source: str = 'raw'  # 'raw' -> tables.features, 'purified' -> tables.features_purified
    image_shape: tuple[int, int, int] = (224, 224, 3)  # for mode 'image'
    prev_action: bool = True
    # 'float16' skips numpy's slow half->float conversion (vector env)
    feature_dtype: str = 'float32'
    confidence: bool = False  # add the classifier's confidence at the view (``confidence``)
    predicted: bool = False  # add the classifier's predicted class at the view (``predicted``)

    def __post_init__(self) -> None:
        if self.feature_dtype not in ('float32', 'float16'):
            raise ValueError(
                'observation field \'feature_dtype\' must be '
                f'float32 or float16, got {self.feature_dtype!r}'
            )
        if self.mode not in OBS_MODES:
            raise ValueError(
                f'observation field \'mode\' must be one of {OBS_MODES}, got {self.mode!r}'
            )
        if self.feature_source not in FEATURE_SOURCES:
            raise ValueError(
                f'observation field \'feature_source\' must be one of {FEATURE_SOURCES}, '
                f'got {self.feature_source!r}'
            )


class Observer:
    """Builds observations from the tables (and an image loader in image mode)."""

    def __init__(
        self,
        tables: ViewTables,
        config: ObservationConfig,
        num_actions: int,
        image_loader: ImageLoader | None = None,
    ):
        self.config = config
        self.num_actions = num_actions
        self.image_loader = image_loader
        self.features: np.ndarray | None = None
        if config.mode == 'features':
            self.features = (
                tables.features if config.feature_source == 'raw' else tables.features_purified
            )
            if self.features is None:
                field = 'features' if config.feature_source == 'raw' else 'features_purified'
                raise ValueError(
                    f'observation mode \'features\' needs tables.{field}, which these tables do '
                    'not have; rebuild the cache with features, or use mode \'image\' with an '
                    f'image loader, or mode \'geometry\''
                )
        if config.mode == 'image' and image_loader is None:
            raise ValueError(
                'observation mode \'image\' needs an image_loader(env_index, view_index)'
            )
        self.feature_dtype = np.dtype(config.feature_dtype)
        self._flat_features = (
            None if self.features is None else self.features.reshape(-1, self.features.shape[-1])
        )
        self._num_views = tables.num_views
        self.bbox = np.asarray(tables.bbox, dtype=np.float32)
        rad = np.deg2rad(np.asarray(tables.azimuth, dtype=np.float64))
        # [N, V, 2]
        self.azimuth = np.stack([np.sin(rad), np.cos(rad)], axis=-1).astype(np.float32)
        self.confidence = np.asarray(tables.confidence, dtype=np.float32)  # [N, V]
        self.predicted = np.asarray(tables.predicted, dtype=np.int64)  # [N, V]

    @property
    def feature_dim(self) -> int | None:
        return None if self.features is None else int(self.features.shape[-1])

    def observe(self, env: Any, view: Any, t: Any, prev_action: Any) -> dict[str, Any]:
        """Observation for scalars (one env) or [B] arrays (batched,
        features/geometry modes only)."""
        obs: dict[str, Any] = {}
        if self.features is not None:
            # a copy
            rows = np.take(self._flat_features, np.asarray(env) * self._num_views + view, axis=0)
            obs['features'] = (
                rows if rows.dtype == self.feature_dtype else rows.astype(self.feature_dtype)
            )
        elif self.config.mode == 'image':
            if np.ndim(env):
                obs['image'] = np.stack([self._image(int(e), int(v)) for e, v in zip(env, view)])
            else:
                obs['image'] = self._image(int(env), int(view))
        obs['bbox'] = np.array(self.bbox[env, view])  # copies: callers may keep what they get
        obs['azimuth'] = np.array(self.azimuth[env, view])
        if self.config.prev_action:
            obs['prev_action'] = np.asarray(
                np.where(np.asarray(prev_action) < 0, self.num_actions, prev_action),
                dtype=np.int64,
            )
        obs['step'] = np.asarray(t, dtype=np.int64)
        if self.config.confidence:
            obs['confidence'] = np.array(self.confidence[env, view])
        if self.config.predicted:
            obs['predicted'] = np.array(self.predicted[env, view])
        return obs

    def _image(self, env: int, view: int) -> np.ndarray:
        assert self.image_loader is not None
        img = np.asarray(self.image_loader(env, view))
        if img.shape != tuple(self.config.image_shape) or img.dtype != np.uint8:
            raise ValueError(
                f'image loader returned {img.dtype} {img.shape} for env {env} view {view}; '
                f'expected uint8 {tuple(self.config.image_shape)}'
            )
        return img
