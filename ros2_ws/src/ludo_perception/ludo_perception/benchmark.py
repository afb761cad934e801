"""Passive-recognition benchmark (paper Fig. 14b / 15b): how well do classifiers recognise the
target from a single view, on easy and hard slices, clear vs occluded?

Every architecture is trained here from scratch with the same recipe (``TrainConfig`` with the
benchmark's epochs/samples) on the classifier's training data: unoccluded views of the
split's training environments (+ open area). Evaluation:

* easy = views of the training environments that were NOT used for training (the paper trains
  on a 10 % sample of regions 1-5 and tests on the rest);
* hard = views of the test environments (unseen target layouts / scenes);

each split by occlusion level (none / partial / full), a seeded class-stratified subset of at
most ``max_per_level`` views per (set, level). The ``quick`` config (was ``cpu``) scales the
paper's models to two CPU cores (see ``BENCHMARKS`` and the package README); ``paper`` lists the
paper's five.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ludo_perception.data import SliceSample
from ludo_perception.evaluate import by_level, evaluate, write_json
from ludo_perception.train import TrainConfig, train_classifier


@dataclass
class BenchmarkConfig:
    models: tuple[str, ...]  # architectures (ludo_perception.models.ARCHITECTURES)
    train: TrainConfig  # recipe shared by every model (arch is overridden)
    max_per_level: int = 300  # evaluation views per (easy/hard, occlusion level); 0 = all
    seed: int = 0
    labels: dict[str, str] = field(default_factory=dict)  # arch -> display name


BENCHMARKS: dict[str, BenchmarkConfig] = {
    # Two (shared) CPU cores, mini world: all five in ~15-20 min (measured times in the README).
    'quick': BenchmarkConfig(
        models=('resnet18', 'resnet50', 'vgg16_cpu', 'convnext_tiny', 'vit_t4_cpu'),
        train=TrainConfig(
            input_size=32, epochs=4, max_samples=1000, patience=2, batch_size=64, lr=2e-3
        ),
        max_per_level=300,
        labels={
            'resnet18': 'ResNet18',
            'resnet50': 'ResNet50',
            'vgg16_cpu': 'VGG16-BN (half width)',
            'convnext_tiny': 'ConvNeXt-T',
            'vit_t4_cpu': 'ViT-T/4 (6 layers)',
        },
    ),
    # The paper's list (Fig. 14b) at ImageNet resolution: needs a GPU-class machine.
    'paper': BenchmarkConfig(
        models=('vgg16', 'resnet50', 'vit_b_16', 'swin_b', 'convnext_tiny', 'resnet18'),
        train=TrainConfig(
            input_size=224,
            epochs=60,
            max_samples=0,
            patience=10,
            batch_size=64,
            lr=5e-4,
            threads=8,
        ),
        max_per_level=0,
        labels={
            'vgg16': 'VGG16',
            'resnet50': 'ResNet50',
            'vit_b_16': 'ViT-B/16',
            'swin_b': 'Swin-B',
            'convnext_tiny': 'ConvNeXt-T',
            'resnet18': 'ResNet18',
        },
    ),
}


def get_benchmark(
    name: str, models: Sequence[str] | None = None, **train_overrides: Any
) -> BenchmarkConfig:
    if name not in BENCHMARKS:
        raise ValueError(f'unknown benchmark config {name!r}; known: {", ".join(BENCHMARKS)}')
    cfg = BENCHMARKS[name]
    if models:
        from ludo_perception.models import ARCHITECTURES

        bad = [m for m in models if m not in ARCHITECTURES]
        if bad:
            raise ValueError(f'unknown model(s) {bad}; known: {", ".join(ARCHITECTURES)}')
        cfg = replace(cfg, models=tuple(models))
    overrides = {k: v for k, v in train_overrides.items() if v is not None}
    if 'max_per_level' in overrides:
        cfg = replace(cfg, max_per_level=int(overrides.pop('max_per_level')))
    if overrides:
        cfg = replace(cfg, train=replace(cfg.train, **overrides))
    return cfg


@torch.no_grad()
def inference_ms(classifier, size: int, batch: int = 32, repeats: int = 3) -> float:
    """Median milliseconds per crop over a few batches
    (a rough figure; bench/ has the real one)."""
    x = np.random.default_rng(0).integers(0, 256, (batch, size, size, 3), dtype=np.uint8)
    classifier.predict(x[:4])
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        classifier.predict(x, batch_size=batch)
        times.append((time.perf_counter() - t) * 1000 / batch)
    return float(np.median(times))


def run_benchmark(
    config: BenchmarkConfig,
    train_samples: Sequence[SliceSample],
    easy_pool: Sequence[SliceSample],
    hard_pool: Sequence[SliceSample],
    out_dir: str | Path,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Train and evaluate every model; write benchmark.json and benchmark.png into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {
        'config': {
            'models': list(config.models),
            'train': asdict(config.train),
            'max_per_level': config.max_per_level,
            'seed': config.seed,
        },
        'models': {},
    }
    for arch in config.models:
        log(f'=== {arch} ===')
        tcfg = replace(config.train, arch=arch, seed=config.seed)
        started = time.monotonic()
        used: list[SliceSample] = []
        clf = train_classifier(train_samples, tcfg, progress=progress, log=log, used=used)
        train_s = time.monotonic() - started
        clf.save(out_dir / f'{arch}.pt')
        seen = {s.image_path for s in used}
        easy = [s for s in easy_pool if s.image_path not in seen]
        sets = {
            'easy': by_level(easy, config.max_per_level, config.seed),
            'hard': by_level(hard_pool, config.max_per_level, config.seed),
        }
        entry: dict[str, Any] = {
            'label': config.labels.get(arch, arch),
            'params_millions': sum(p.numel() for p in clf.model.parameters()) / 1e6,
            'train_seconds': train_s,
            'epochs_run': len(clf.metrics['history']),
            'best_val_acc': clf.metrics['best_val_acc'],
            'num_train': clf.metrics['num_train'],
            'inference_ms_per_crop': inference_ms(clf, tcfg.input_size),
        }
        for name, levels in sets.items():
            res = evaluate(clf, levels, progress, f'{arch} {name}')
            entry[name] = {
                k: {'accuracy': r.accuracy if r.count else None, 'count': r.count}
                for k, r in res.items()
            }
            log(
                f'{arch} {name}: '
                + '  '.join(
                    f'{k} {r.accuracy:.3f} (n={r.count})' for k, r in res.items() if r.count
                )
            )
        results['models'][arch] = entry
        write_json(results, out_dir / 'benchmark.json')  # partial results survive an interrupt
    plot_benchmark(results, out_dir / 'benchmark.png')
    return results


def plot_benchmark(results: dict[str, Any], path: str | Path) -> Path:
    """(a) easy vs hard accuracy per model (localisable
    views); (b) easy set: clear vs partial vs full."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    models = list(results['models'])
    labels = [results['models'][m]['label'] for m in models]

    def acc(m: str, part: str, level: str) -> float:
        v = results['models'][m][part][level]['accuracy']
        return np.nan if v is None else v

    x = np.arange(len(models))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4))
    panels = [
        (
            axes[0],
            [('easy', 'localisable', 'easy'), ('hard', 'localisable', 'hard')],
            '(a) easy vs hard (not fully occluded views)',
        ),
        (
            axes[1],
            [('easy', 'none', 'clear'), ('easy', 'partial', 'partial'), ('easy', 'full', 'full')],
            '(b) easy set by occlusion',
        ),
    ]
    for ax, bars, title in panels:
        width = 0.8 / len(bars)
        for b, (part, level, name) in enumerate(bars):
            vals = [acc(m, part, level) for m in models]
            pos = x - 0.4 + width * (b + 0.5)
            ax.bar(pos, vals, width, label=name)
            for px, v in zip(pos, vals):
                if not np.isnan(v):
                    ax.text(px, v + 0.01, f'{v:.2f}', ha='center', fontsize=6)
        ax.set_xticks(x, labels, rotation=15, fontsize=8)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel('recognition accuracy')
        ax.set_title(title, fontsize=10)
        ax.axhline(0.1, color='grey', lw=0.6, ls=':')  # chance level for 10 classes
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
