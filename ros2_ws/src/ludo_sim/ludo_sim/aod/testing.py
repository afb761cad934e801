"""Exact, hand-made ViewTables for tests of the AOD env, the oracle and the learners (no
randomness).

A 3 x 3 x 2 grid; environment e's target has class e % 10 and is recognised exactly at the views
listed in ``correct_views[e]``; ``missing`` views are absent from the data, ``occluded`` ones fully
occluded. ``synthetic_tables`` in ``tables`` is the random counterpart.
"""

from __future__ import annotations

import numpy as np

from ludo_sim.aod.tables import ViewTables
from ludo_sim.grid import GridSpec

TINY_GRID = GridSpec.regular(3, 3, 2)


def hand_tables(
    num_envs: int = 1,
    correct_views: dict[int, list[int]] | None = None,
    missing: dict[int, list[int]] | None = None,
    occluded: dict[int, list[int]] | None = None,
    feature_dim: int | None = 4,
) -> ViewTables:
    """Tables over TINY_GRID; see the module docstring."""
    n, v = num_envs, TINY_GRID.num_views
    class_index = (np.arange(n) % 10).astype(np.int64)
    predicted = np.tile(((class_index + 1) % 10)[:, None], (1, v)).astype(np.int64)
    valid = np.ones((n, v), dtype=bool)
    occlusion = np.zeros((n, v), dtype=np.int8)
    for e, views in (correct_views or {}).items():
        predicted[e, views] = class_index[e]
    for e, views in (missing or {}).items():
        valid[e, views] = False
        occlusion[e, views] = 2
    for e, views in (occluded or {}).items():
        occlusion[e, views] = 2
    localisable = valid & (occlusion < 2)
    bbox = np.tile(np.array([0.4, 0.4, 0.6, 0.6], dtype=np.float32), (n, v, 1))
    azimuth = np.tile(np.arange(v, dtype=np.float32) * 10.0, (n, 1))
    features = None
    if feature_dim:
        features = (
            (np.arange(n * v * feature_dim) % 7).reshape(n, v, feature_dim).astype(np.float16)
        )
    return ViewTables(
        grid=TINY_GRID,
        env_names=[f'1-1-{e}/0' for e in range(n)],
        class_index=class_index,
        valid=valid,
        localisable=localisable,
        predicted=predicted,
        confidence=np.full((n, v), 0.7, dtype=np.float32),
        bbox=bbox,
        azimuth=azimuth,
        occlusion=occlusion,
        features=features,
    )


def view(i: int, j: int, k: int) -> int:
    return TINY_GRID.view_index((i, j, k))
