"""The artifacts layout: where every derived file
of the pipeline lives (the one place it is spelled).

Everything derived from a dataset goes under one folder ``ART`` (``--artifacts ART``), never into
the dataset root::

    ART/perception/split<k>/classifier.pt        trained classifier (ludo perception train)
                            train_config.json, train_metrics.json
                            eval.json, confusion.png                  (ludo perception eval)
                            benchmark/benchmark.json, benchmark.png   (ludo perception backbones)
    ART/detector/split<k>/detector.pt             full-frame vehicle detector (ludo detector train)
                          detector_eval.json                          (ludo detector eval)
    ART/cache/split<k>/<train|test>/             per-view ViewTables   (ludo cache build)
    ART/cache/.build.lock                        held while a cache build runs
    ART/eval/split<k>/<method>.json              policy evaluation     (ludo policy eval, the demo)

It lives in ludo_sim, beside ``ludo_sim.layout`` (which spells the dataset's layout the same
way), so every layer can find a file of the pipeline: the replay node (ludo_sim) reads the cache
that ludo_perception writes. Functions only build paths; none creates anything.
"""

from __future__ import annotations

from pathlib import Path

PARTS = ('train', 'test')  # the two halves of a split
PERCEPTION = 'perception'
CACHE = 'cache'
EVAL = 'eval'
CLASSIFIER_FILE = 'classifier.pt'
TRAIN_CONFIG_FILE = 'train_config.json'
TRAIN_METRICS_FILE = 'train_metrics.json'
EVAL_FILE = 'eval.json'
CONFUSION_FILE = 'confusion.png'
BENCHMARK_DIR = 'benchmark'
BUILD_LOCK = '.build.lock'
DETECTOR = 'detector'
DETECTOR_FILE = 'detector.pt'
DETECTOR_EVAL_FILE = 'detector_eval.json'


def split_name(split: int) -> str:
    return f'split{int(split)}'


def perception_dir(artifacts: str | Path, split: int) -> Path:
    return Path(artifacts) / PERCEPTION / split_name(split)


def classifier_path(artifacts: str | Path, split: int) -> Path:
    return perception_dir(artifacts, split) / CLASSIFIER_FILE


def perception_eval_path(artifacts: str | Path, split: int) -> Path:
    return perception_dir(artifacts, split) / EVAL_FILE


def confusion_path(artifacts: str | Path, split: int) -> Path:
    return perception_dir(artifacts, split) / CONFUSION_FILE


def benchmark_dir(artifacts: str | Path, split: int) -> Path:
    return perception_dir(artifacts, split) / BENCHMARK_DIR


def detector_dir(artifacts: str | Path, split: int) -> Path:
    return Path(artifacts) / DETECTOR / split_name(split)


def detector_path(artifacts: str | Path, split: int) -> Path:
    return detector_dir(artifacts, split) / DETECTOR_FILE


def detector_eval_path(artifacts: str | Path, split: int) -> Path:
    return detector_dir(artifacts, split) / DETECTOR_EVAL_FILE


def cache_root(artifacts: str | Path) -> Path:
    return Path(artifacts) / CACHE


def cache_part_dir(artifacts: str | Path, split: int, part: str) -> Path:
    if part not in PARTS:
        raise ValueError(f'cache part {part!r} is not one of {", ".join(PARTS)}')
    return cache_root(artifacts) / split_name(split) / part


def build_lock_path(artifacts: str | Path) -> Path:
    return cache_root(artifacts) / BUILD_LOCK


def policy_eval_path(artifacts: str | Path, split: int, method: str) -> Path:
    return Path(artifacts) / EVAL / split_name(split) / f'{method}.json'
