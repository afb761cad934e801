"""A learner run's ``manifest.json``: the fingerprints of the caches it was trained and
evaluated on. Torch-free, so ``ludo demo`` can check a run without loading a learner."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

RUN_MANIFEST = 'manifest.json'
RUN_CONFIG = 'config.json'  # the LearnerConfig the run was trained with


def run_method(run: str | Path | None) -> str | None:
    """The method a run directory was trained as (its config.json); None without a readable
    one naming it."""
    try:
        method = json.loads((Path(str(run or '')) / RUN_CONFIG).read_text()).get('method')
    except (OSError, ValueError, AttributeError):
        return None
    return method if isinstance(method, str) and method else None


def cache_differences(run: str | Path, fingerprint: Any) -> list[str]:
    """The fingerprint keys in which ``fingerprint`` (a train cache's) differs from the one
    ``run`` was trained on; [] when there is nothing to compare (no manifest, no fingerprint)."""
    from ludo_perception.cache import fingerprint_differences

    if not isinstance(fingerprint, dict):
        return []
    try:
        mine = json.loads((Path(run) / RUN_MANIFEST).read_text()).get('train_fingerprint')
    except (OSError, json.JSONDecodeError, AttributeError):
        return []
    if mine is None:
        return []
    # compared as the manifest stored it (JSON, non-JSON values as strings)
    return fingerprint_differences(mine, json.loads(json.dumps(fingerprint, default=str)))
