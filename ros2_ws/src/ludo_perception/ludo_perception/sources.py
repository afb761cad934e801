"""Where perception's data comes from: a LUDO dataset, a split, and the artifacts directory.

Every derived file lives under ``--artifacts``, laid out by ``ludo_sim.artifacts``
(re-exported here: ``perception_dir``, ``classifier_path``, ``PARTS``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from ludo_msgs_py.classes import class_index
from ludo_sim.artifacts import PARTS, classifier_path, perception_dir
from ludo_sim.layout import EnvId
from ludo_sim.splits import SPLIT_IDS

if TYPE_CHECKING:  # data imports torch: the samples need it, the dataset and split checks not
    from ludo_perception.data import SliceSample
    from ludo_sim.aod.tables import ViewTables

__all__ = [
    'PARTS',
    'classifier_path',
    'perception_dir',
    'MissingArtifactError',
    'DataProblemsError',
    'require_classifier',
    'open_dataset',
    'split_of',
    'split_envs',
    'samples_of',
    'training_samples',
    'cache_targets',
    'tables_data_problem',
    'SPLIT_SCHEMES',
]


class MissingArtifactError(FileNotFoundError):
    """A file an earlier pipeline command makes is absent; the message names that command."""


def require_classifier(artifacts: str | Path, split: int, data: str | Path | None = None) -> Path:
    path = classifier_path(artifacts, split)
    if not path.is_file():
        raise MissingArtifactError(
            f'no classifier at {path}: run `ludo perception train --data {data or "ROOT"} --split '
            f'{split} --artifacts {artifacts}` first'
        )
    return path


class DataProblemsError(ValueError):
    """The dataset has bad views and the command was run with ``--strict``."""


def open_dataset(root: str | Path, progress: bool = False, strict: bool = False, log=None):
    """The dataset at ``root``; its bad views (skipped by the reader) are counted and said once.

    ``log`` receives the one summary line (default: stderr). With ``strict`` any problem of
    the data raises DataProblemsError instead, naming the first one.
    """
    from ludo_sim.dataset import LudoDataset

    ds = LudoDataset.open(root, progress=progress)
    if ds.problems:
        kinds: dict[str, int] = {}
        for p in ds.problems:
            kinds[p.kind] = kinds.get(p.kind, 0) + 1
        counts = ', '.join(f'{k}: {v}' for k, v in sorted(kinds.items()))
        line = (
            f'{root}: {ds.skipped} bad view file(s) skipped, {len(ds.problems)} problem(s) in all '
            f'({counts}; first: {ds.problems[0]}); `ludo dataset check --data {root}` lists them'
        )
        if strict:
            raise DataProblemsError(f'{line}; refusing with --strict')
        if log is None:
            from ludo_msgs_py.cli_types import say

            say(f'warning: {line}')
        else:
            log(line)
    return ds


SPLIT_SCHEMES = SPLIT_IDS  # --split k -> ludo_sim.splits scheme (one table, in ludo_sim.splits)


def split_of(dataset, split: int):
    """The ``ludo_sim.splits.Split`` for ``--split k`` (1: by trial, 2: by region)."""
    from ludo_sim.splits import make_split

    if split not in SPLIT_SCHEMES:
        raise ValueError(f'split {split!r} unknown; use 1 (by trial) or 2 (by region)')
    return make_split(dataset.all_env_ids, SPLIT_SCHEMES[split])


def split_envs(dataset, split: int) -> dict[str, list[EnvId]]:
    """{'train': [...], 'test': [...]} multi-target environments of a split."""
    s = split_of(dataset, split)
    out = {'train': list(s.train), 'test': list(s.test)}
    for part in PARTS:
        if not out[part]:
            raise ValueError(
                f'split {split} ({s.scheme}) has no {part} environments in {dataset.root} '
                f'(AOD environments found: {len(dataset.env_ids)})'
            )
    return out


def samples_of(
    dataset, envs: Sequence[EnvId], occlusions: Sequence[str] | None = None
) -> list[SliceSample]:
    """Every present view of the targets of ``envs`` (optionally only some occlusion levels)."""
    from ludo_perception.data import SliceSample

    out = []
    for target in dataset.single_target_envs(envs):
        for v, ann in enumerate(target.views):
            if ann is None or (occlusions is not None and ann.occlusion not in occlusions):
                continue
            out.append(SliceSample.from_annotation(dataset.root, ann, v))
    return out


def training_samples(dataset, split: int, include_open_area: bool = True) -> list[SliceSample]:
    """Unoccluded views of the split's training environments (+ the open area), as in the paper."""
    s = split_of(dataset, split)
    envs = list(s.classifier_train if include_open_area else s.train)
    if not s.train:
        raise ValueError(
            f'split {split} ({s.scheme}) has no training environments in {dataset.root}'
        )
    return samples_of(dataset, envs, occlusions=('none',))


def calibration_samples(dataset, split: int, include_open_area: bool = True) -> list[SliceSample]:
    """Partially occluded views of the classifier's training environments: the temperature is
    fitted on the held-out targets' clear *and* partial views (the policy reads the confidence
    of both), never trained on."""
    s = split_of(dataset, split)
    envs = list(s.classifier_train if include_open_area else s.train)
    return samples_of(dataset, envs, occlusions=('partial',))


def cache_targets(dataset, envs: Sequence[EnvId]):
    from ludo_perception.cache import CacheTarget

    return [
        CacheTarget(t.name, class_index(t.class_key), t.views)
        for t in dataset.single_target_envs(envs)
    ]


def tables_data_problem(tables: ViewTables, root: str | Path, where: str | Path) -> str | None:
    """Why ``tables`` (read from ``where``) were not built from the dataset at ``root``, or None.

    Tables of another world either fail deep inside a run ("target 4 not in environment ...")
    or, when the environment names happen to match, give wrong numbers without a word; so every
    command taking both ``--data`` and tables asks this before it starts. A world's world.json
    is compared first (cheap); only a dataset without one on either side (a recorded one) is
    opened to compare its environments and views. Locations are never compared: a moved
    dataset or a copied artifacts folder stays valid. Tables that record no data fingerprint
    (hand-made ones) are not judged.
    """
    recorded = (tables.meta.get('fingerprint') or {}).get('data')
    if not isinstance(recorded, dict):
        return None
    from ludo_perception.cache import data_fingerprint, fingerprint_differences, world_json_sha256

    have = world_json_sha256(root)
    if have is not None or recorded.get('world_json_sha256') is not None:
        differs = [] if have == recorded.get('world_json_sha256') else ['world.json']
    elif 'split' in tables.meta and 'part' in tables.meta:
        ds = open_dataset(root, log=lambda _line: None)
        envs = split_envs(ds, int(tables.meta['split']))[str(tables.meta['part'])]
        differs = fingerprint_differences(
            recorded, data_fingerprint(ds.root, ds.grid, cache_targets(ds, envs))
        )
    else:
        return None
    if not differs:
        return None
    return (
        f'--artifacts: the tables {where} were built from {recorded.get("root")}, not from '
        f'--data {root} ({", ".join(differs)} differ{"s" if len(differs) == 1 else ""}); give '
        f'--artifacts the folder built from {root}, or a new one'
    )
