"""Recognition accuracy of a classifier, by occlusion level and by class (confusion matrix).

Levels follow the dataset: ``none`` (clear view), ``partial``, ``full`` (not localisable: the
crop is the dataset's occluded box region, so "accuracy" there measures guessing). Evaluation
sets can be large (every view of every environment); ``max_per_level`` draws a seeded,
class-stratified subset per level so a CPU run stays short; the counts are reported.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ludo_msgs_py.classes import CLASS_KEYS, NUM_CLASSES
from ludo_perception.data import SliceSample, load_crops, subsample
from ludo_perception.models import Classifier
from ludo_sim.annotations import OCCLUSION_LEVELS


def by_level(
    samples: Sequence[SliceSample], max_per_level: int, seed: int
) -> dict[str, list[SliceSample]]:
    rng = np.random.default_rng(seed)
    out = {}
    for level in OCCLUSION_LEVELS:
        chosen = [s for s in samples if s.occlusion == level]
        out[level] = subsample(chosen, max_per_level, rng) if max_per_level else chosen
    return out


# Bins of the target's visible fraction (the world's labels: none >= 0.9, full < 0.1): accuracy
# by how much of the target is seen, which the three labels mix.
VISIBILITY_BINS: tuple[tuple[float, float], ...] = (
    (0.0, 0.25),
    (0.25, 0.5),
    (0.5, 0.75),
    (0.75, 1.0),
)
# Finer bins inside the 'partial' label (10-90 % visible): how a partial view's accuracy falls
# with what is hidden (issue 20, point 2; ludo_sim/SYNTH.md, occluder models).
PARTIAL_BINS: tuple[tuple[float, float], ...] = (
    (0.1, 0.25),
    (0.25, 0.5),
    (0.5, 0.75),
    (0.75, 0.9),
)
CALIBRATION_BINS = 15  # equal-width confidence bins of the expected calibration error


def expected_calibration_error(
    confidence: np.ndarray, correct: np.ndarray, bins: int = CALIBRATION_BINS
) -> float:
    """ECE (Guo et al. 2017): mean |accuracy - confidence| over equal-width confidence bins,
    weighted by the bins' share of the samples; nan for no samples."""
    confidence, correct = np.asarray(confidence, float), np.asarray(correct, float)
    if len(confidence) == 0:
        return float('nan')
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(confidence, edges[1:-1], right=True), 0, bins - 1)
    total = 0.0
    for b in range(bins):
        sel = which == b
        if sel.any():
            total += sel.mean() * abs(correct[sel].mean() - confidence[sel].mean())
    return float(total)


# Bins of the target's longest bbox side in slice pixels: how accuracy depends on target size.
SIZE_BINS: tuple[tuple[int, int], ...] = ((0, 8), (8, 12), (12, 16), (16, 24), (24, 10**6))


@dataclass
class LevelResult:
    count: int
    accuracy: float
    confusion: np.ndarray  # int64 [C, C], rows = true class, columns = predicted
    by_size: dict[str, dict[str, float | int | None]] | None = None
    ece: float | None = None  # expected calibration error of the top-class confidence
    by_visibility: dict[str, dict[str, float | int | None]] | None = None

    def to_dict(self) -> dict[str, Any]:
        per_class = {}
        for c, key in enumerate(CLASS_KEYS):
            n = int(self.confusion[c].sum())
            per_class[key] = {
                'count': n,
                'accuracy': float(self.confusion[c, c] / n) if n else None,
            }
        out = {
            'count': self.count,
            'accuracy': self.accuracy if self.count else None,
            'per_class': per_class,
            'confusion': self.confusion.tolist(),
            'ece': self.ece,
        }
        if self.by_size is not None:
            out['by_bbox_size_px'] = self.by_size
        if self.by_visibility is not None:
            out['by_visible_fraction'] = self.by_visibility
        return out


def size_table(
    samples: Sequence[SliceSample], correct: np.ndarray
) -> dict[str, dict[str, float | int | None]]:
    sides = np.array([max(s.bbox[2] - s.bbox[0], s.bbox[3] - s.bbox[1]) for s in samples])
    out = {}
    for lo, hi in SIZE_BINS:
        sel = (sides >= lo) & (sides < hi)
        name = f'{lo}-{hi}' if hi < 10**6 else f'{lo}+'
        out[name] = {
            'count': int(sel.sum()),
            'accuracy': float(correct[sel].mean()) if sel.any() else None,
        }
    return out


def visibility_table(
    samples: Sequence[SliceSample],
    correct: np.ndarray,
    bins: Sequence[tuple[float, float]] = VISIBILITY_BINS,
) -> dict[str, dict[str, float | int | None]] | None:
    """Accuracy per visible-fraction bin (a bin ending at 1.0 includes it); None when the data
    has no visible fractions (real data without the attribute)."""
    if not samples or any(s.visible_fraction is None for s in samples):
        return None
    vis = np.array([s.visible_fraction for s in samples], float)
    out = {}
    for lo, hi in bins:
        sel = (vis >= lo) & ((vis < hi) | (hi >= 1.0))
        out[f'{round(lo * 100)}-{round(hi * 100)}%'] = {
            'count': int(sel.sum()),
            'accuracy': float(correct[sel].mean()) if sel.any() else None,
        }
    return out


def predict_samples(
    classifier: Classifier,
    samples: Sequence[SliceSample],
    progress: bool = False,
    desc: str = 'eval',
    chunk: int = 512,
) -> np.ndarray:
    """Class probabilities float32 [N, C] per sample
    (crops loaded and classified chunk by chunk)."""
    probs = np.empty((len(samples), NUM_CLASSES), np.float32)
    purifier = classifier.input_purifier
    for start in range(0, len(samples), chunk):
        part = samples[start : start + chunk]
        crops = load_crops(
            part, classifier.crop_margin, classifier.input_size, progress, desc, purifier
        )
        probs[start : start + len(part)] = classifier.predict(crops)
    return probs


def score(labels: np.ndarray, probs: np.ndarray) -> LevelResult:
    preds = probs.argmax(1) if len(probs) else np.zeros(0, np.int64)
    confusion = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    np.add.at(confusion, (labels, preds), 1)
    correct = labels == preds
    return LevelResult(
        len(labels),
        float(correct.mean()) if len(labels) else float('nan'),
        confusion,
        ece=expected_calibration_error(probs.max(1), correct) if len(labels) else None,
    )


def evaluate(
    classifier: Classifier,
    samples_by_level: dict[str, list[SliceSample]],
    progress: bool = False,
    desc: str = '',
) -> dict[str, LevelResult]:
    """Results per occlusion level plus 'localisable' (none + partial) and 'all'."""
    results: dict[str, LevelResult] = {}
    labels_all, probs_all = [], []
    for level, samples in samples_by_level.items():
        labels = np.array([s.class_index for s in samples], np.int64)
        probs = predict_samples(classifier, samples, progress, f'{desc} {level}'.strip())
        results[level] = score(labels, probs)
        if level != 'full':  # the occluded box is a fixed region, its size says nothing
            results[level].by_size = size_table(samples, labels == probs.argmax(1))
        if level == 'partial':
            results[level].by_visibility = visibility_table(
                samples, labels == probs.argmax(1), PARTIAL_BINS
            )
        labels_all.append(labels)
        probs_all.append(probs)
    empty = np.zeros((0, NUM_CLASSES), np.float32)
    loc = [i for i, level in enumerate(samples_by_level) if level != 'full']
    results['localisable'] = score(
        np.concatenate([labels_all[i] for i in loc] or [np.zeros(0, np.int64)]),
        np.concatenate([probs_all[i] for i in loc] or [empty]),
    )
    labels, probs = np.concatenate(labels_all), np.concatenate(probs_all or [empty])
    results['all'] = score(labels, probs)
    every = [s for samples in samples_by_level.values() for s in samples]
    results['all'].by_visibility = visibility_table(every, labels == probs.argmax(1))
    return results


def summary_lines(part: str, results: dict[str, LevelResult]) -> list[str]:
    cells = [f'{k} {r.accuracy:.3f} (n={r.count})' for k, r in results.items() if r.count]
    lines = [f'{part:<6} ' + '  '.join(cells)]
    for level, words in (('all', 'visible'), ('partial', 'partial, visible')):
        table = results[level].by_visibility if level in results else None
        if table:
            bins = [
                f'{k} {v["accuracy"]:.3f} (n={v["count"]})' for k, v in table.items() if v['count']
            ]
            lines.append(f'{"":<6} {words} ' + '  '.join(bins))
    loc = results.get('localisable')
    if loc is not None and loc.ece is not None and loc.count:
        lines.append(f'{"":<6} calibration error (ECE, none + partial) {loc.ece:.3f}')
    return lines


def plot_confusions(panels: dict[str, LevelResult], path: str | Path, title: str) -> Path:
    """One confusion-matrix heat map per panel (row-normalised), side by side, as PNG."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    cols = min(2, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.4 * cols, 4.9 * rows), squeeze=False)
    for ax in axes.flat[len(panels) :]:
        ax.set_axis_off()
    for ax, (name, res) in zip(axes.flat, panels.items()):
        rows = res.confusion.sum(1, keepdims=True)
        norm = np.divide(
            res.confusion, rows, out=np.zeros_like(res.confusion, dtype=float), where=rows > 0
        )
        im = ax.imshow(norm, vmin=0, vmax=1, cmap='Blues')
        ax.set_xticks(range(NUM_CLASSES), CLASS_KEYS, rotation=60, fontsize=7)
        ax.set_yticks(range(NUM_CLASSES), CLASS_KEYS, fontsize=7)
        ax.set_xlabel('predicted')
        ax.set_ylabel('true')
        acc = f'{res.accuracy:.3f}' if res.count else 'n/a'
        ax.set_title(f'{name}: acc {acc} (n={res.count})', fontsize=9)
        for i in range(NUM_CLASSES):
            for j in range(NUM_CLASSES):
                if res.confusion[i, j]:
                    ax.text(
                        j,
                        i,
                        str(res.confusion[i, j]),
                        ha='center',
                        va='center',
                        fontsize=5,
                        color='white' if norm[i, j] > 0.5 else 'black',
                    )
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.6)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_json(obj: Any, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(json.dumps(obj, indent=1) + '\n')
    tmp.replace(path)
    return path
