"""Fixtures shared by the end-to-end tests under tests/.

``trained_tiny_world``: the generator's tiny world on a 5 x 5 x 2 grid, a tiny classifier and
its split-1 per-view cache, built once per session (about a minute) for the graph and bridge
tests, which only read it. ``ludo_index_cache`` points ``LUDO_CACHE_DIR`` (the dataset index
cache) of a module's processes at the world's own folder for as long as the module runs.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest


@contextlib.contextmanager
def _index_cache(path: Path) -> Iterator[None]:
    old = os.environ.get('LUDO_CACHE_DIR')
    os.environ['LUDO_CACHE_DIR'] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop('LUDO_CACHE_DIR', None)
        else:
            os.environ['LUDO_CACHE_DIR'] = old


@pytest.fixture(scope='session')
def trained_tiny_world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from ludo_bringup.cli import main
    from ludo_sim.grid import GridSpec
    from ludo_sim.synth.presets import get_preset
    from ludo_sim.synth.world import generate_world

    base = tmp_path_factory.mktemp('trained_tiny_world')
    root, art, index = base / 'world', base / 'art', base / 'index'
    with _index_cache(index):
        generate_world(
            root,
            get_preset('tiny'),
            seed=0,
            workers=1,
            progress=False,
            grid=GridSpec.regular(nx=5, ny=5, nz=2),
        )
        common = ['--data', str(root), '--split', '1', '--artifacts', str(art)]
        common += ['--no-progress', '--threads', '1']
        train = ['perception', 'train', '--config', 'tiny', '--max-samples', '48']
        assert main(train + common) == 0
        assert main(['cache', 'build', '--chunk-envs', '2', '--feature-size', '32'] + common) == 0
    return {'root': root, 'art': art, 'base': base, 'index': index}


@pytest.fixture(scope='session')
def ludo_index_cache():
    """``with ludo_index_cache(path):`` sets LUDO_CACHE_DIR for the block (module fixtures)."""
    return _index_cache
