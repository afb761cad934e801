"""Where perception's data comes from: a LUDO dataset, a split, and the artifacts directory.

Every derived file lives under ``--artifacts`` (never in the dataset root):

    ART/perception/split<k>/classifier.pt (+ train_config.json, train_metrics.json)
    ART/perception/split<k>/eval.json, confusion.png
    ART/perception/split<k>/benchmark/benchmark.json, benchmark.png (+ one checkpoint per model)
    ART/cache/split<k>/<train|test>/   ViewTables (see ludo_perception.cache)
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ludo_msgs_py.classes import class_index
from ludo_perception.data import SliceSample
from ludo_sim.layout import EnvId

PARTS = ('train', 'test')


class MissingArtifactError(FileNotFoundError):
    """A file an earlier pipeline command makes is absent; the message names that command."""


def perception_dir(artifacts: str | Path, split: int) -> Path:
    return Path(artifacts) / 'perception' / f'split{int(split)}'


def classifier_path(artifacts: str | Path, split: int) -> Path:
    return perception_dir(artifacts, split) / 'classifier.pt'


def require_classifier(artifacts: str | Path, split: int, data: str | Path | None = None) -> Path:
    path = classifier_path(artifacts, split)
    if not path.is_file():
        raise MissingArtifactError(
            f'no classifier at {path}: run `ludo perception train --data {data or "ROOT"} --split {split} '
            f'--artifacts {artifacts}` first')
    return path


def open_dataset(root: str | Path, progress: bool = False):
    from ludo_sim.dataset import LudoDataset
    return LudoDataset.open(root, progress=progress)


SPLIT_SCHEMES = {1: 'trial', 2: 'region'}   # --split k -> ludo_sim.splits scheme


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
            raise ValueError(f'split {split} ({s.scheme}) has no {part} environments in {dataset.root} '
                             f'(AOD environments found: {len(dataset.env_ids)})')
    return out


def samples_of(dataset, envs: Sequence[EnvId], occlusions: Sequence[str] | None = None) -> list[SliceSample]:
    """Every present view of the targets of ``envs`` (optionally only some occlusion levels)."""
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
        raise ValueError(f'split {split} ({s.scheme}) has no training environments in {dataset.root}')
    return samples_of(dataset, envs, occlusions=('none',))


def cache_targets(dataset, envs: Sequence[EnvId]):
    from ludo_perception.cache import CacheTarget
    return [CacheTarget(t.name, class_index(t.class_key), t.views) for t in dataset.single_target_envs(envs)]
