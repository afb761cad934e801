"""Train a target classifier from scratch on bbox-cropped, unoccluded slices (paper Sec. IV-A).

One readable loop (CleanRL style): seed, data, network, optimiser, epochs with a held-out
validation set, early stopping on validation accuracy, the best weights kept. Every
hyper-parameter is a field of ``TrainConfig``; the config is printed on start and saved inside
the checkpoint (and as JSON beside it).
"""

from __future__ import annotations

import copy
import json
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from ludo_perception import configs
from ludo_perception.data import (
    Augment,
    SliceSample,
    batches,
    load_crops,
    split_train_val,
    subsample,
)
from ludo_perception.models import Classifier, input_purifier, load_pretrained_weights


@dataclass
class TrainConfig:
    arch: str = 'resnet18'  # torchvision architecture (ludo_perception.models.ARCHITECTURES)
    input_size: int = 48  # crop side in px fed to the network (mini targets: bbox side 5-18 px)
    crop_margin: float = 0.15  # bbox margin on each side, as a fraction of the longest bbox side
    epochs: int = 10  # upper bound; early stopping may end sooner
    batch_size: int = 64
    lr: float = 2e-3  # AdamW peak learning rate (cosine decay per step)
    weight_decay: float = 5e-4
    label_smoothing: float = 0.05
    max_samples: int = 3000  # cap on training crops (class-stratified draw); 0 = all
    val_fraction: float = 0.15  # share of target environments held out for validation
    patience: int = 3  # epochs without validation improvement before stopping
    rotation_deg: float = 10.0  # augmentation: random rotation range (+-)
    jitter: float = 0.2  # augmentation: brightness/contrast/saturation jitter
    crop_scale: float = 0.8  # augmentation: random-resized-crop minimum area
    include_open_area: bool = True  # add the open area (region k) slices, as the paper does
    # purify slices before cropping, at training AND inference: 'auto' = 'mask' when every
    # training view has a mask, else 'none' (the paper); 'mask' | 'grabcut' | 'none' (see README)
    input_purifier: str = 'auto'
    time_limit_s: float = 0.0  # stop after this much training time (0 = no limit)
    threads: int = 2  # torch.set_num_threads
    seed: int = 0
    weights: str = ''  # optional torchvision state dict to start from ('' = scratch)
    # fit a softmax temperature on the validation crops after training (Guo et al. 2017): the
    # policy reads the classifier's confidence, so it should mean what it says
    calibrate: bool = True
    # share of extra training crops (relative to the clear ones) drawn from the training
    # targets' partially occluded views (0: clear views only, as the paper trains); the
    # held-out targets' partial views stay for calibration
    partial_share: float = 0.0

    def __post_init__(self) -> None:
        if self.input_size < 16:
            raise ValueError(f'input_size must be >= 16, got {self.input_size}')
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(
                f'epochs and batch_size must be >= 1, got {self.epochs}, {self.batch_size}'
            )
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f'val_fraction must be in [0, 1), got {self.val_fraction}')
        if not 0.0 <= self.partial_share <= 4.0:
            raise ValueError(f'partial_share must be in [0, 4], got {self.partial_share}')


# Named configurations. 'default' trains on 9000 class-stratified crops for up to 8 epochs: ~11
# CPU-min on one thread on the mini world (680 s user, world A split 2 and world B split 1), and
# on mini world A split 1 reaches test clear 0.817 / partial 0.289 against 'quick''s 0.716 /
# 0.270 (perception README). 'quick' (3000 crops, 10 epochs, ~3 min on 2 cores) was the default
# before 2026-12-21 and is the demo's; 'long' (a hidden `--config` name now) is the name those
# experiments used for today's default; 'smoke' (tests, seconds) was 'tiny'. 'paper' is the
# full-data setting for the real 300-px slices (the paper gives no numbers beyond "ResNet18 on
# a small subset of unoccluded patches": standard ImageNet-style choices). Since 2026-12-21
# 'default' also trains on half as many partially occluded views of the training targets
# (partial_share 0.5, ~1.5x the time): on the detailed-vehicle worlds A3 and B3 (split 1 test
# environments) partial 0.434 -> 0.589 and 0.438 -> 0.609, clear 0.957 -> 0.964 and 0.979 ->
# 0.976, ECE 0.079 -> 0.049 and 0.092 -> 0.047 (ludo_sim/SYNTH.md, *Vehicle models*). As many
# partial views as clear ones (partial_share 1.0, the default since the run of 2026-12-21 that
# measured it; ~1.3x the time of 0.5: 24 min on one thread) add 0.589 -> 0.622 and 0.609 ->
# 0.647 on the partial level, clear 0.964 -> 0.962 and 0.976 -> 0.979, ECE 0.049 -> 0.045 and
# 0.047 -> 0.055. The caches and policy tables of the repo were made with 0.5 (named there).
_DEFAULT = TrainConfig(max_samples=9000, epochs=8, patience=4, partial_share=1.0)
CONFIGS: dict[str, TrainConfig] = {
    'default': _DEFAULT,
    'quick': TrainConfig(),
    'smoke': TrainConfig(epochs=1, max_samples=64, batch_size=16, patience=1, input_size=32),
    'paper': TrainConfig(
        input_size=224,
        epochs=60,
        batch_size=128,
        lr=1e-3,
        max_samples=0,
        patience=10,
        threads=8,
        input_purifier='none',
    ),
}


def named_config(name: str, **overrides: Any) -> TrainConfig:
    """A named config with some fields replaced (None values are ignored)."""
    return configs.pick(CONFIGS, name, 'config', **overrides)


def format_config(config: TrainConfig) -> str:
    return configs.describe(config)


def seed_everything(seed: int, threads: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)
    torch.set_num_threads(max(1, threads))


def fit_temperature(logits: torch.Tensor, labels: torch.Tensor) -> float:
    """The temperature T minimising the NLL of softmax(logits / T) (L-BFGS on log T, from 1)."""
    log_t = torch.zeros(1, requires_grad=True)
    optimiser = torch.optim.LBFGS([log_t], lr=0.1, max_iter=100, line_search_fn='strong_wolfe')
    nll = nn.CrossEntropyLoss()

    def closure() -> torch.Tensor:
        optimiser.zero_grad()
        loss = nll(logits / log_t.exp(), labels)
        loss.backward()
        return loss

    optimiser.step(closure)
    return float(log_t.detach().exp().clamp(0.05, 20.0))


@torch.no_grad()
def val_logits(classifier: Classifier, crops: np.ndarray, batch_size: int = 256) -> torch.Tensor:
    classifier.model.eval()
    parts = [
        classifier.model(classifier.inputs(crops[i : i + batch_size]))
        for i in range(0, len(crops), batch_size)
    ]
    return torch.cat(parts) if parts else torch.zeros(0, len(classifier.class_keys))


def calibrate(
    classifier: Classifier, crops: np.ndarray, labels: np.ndarray, log: Callable[[str], None]
) -> dict[str, float]:
    """Fit and set ``classifier.temperature`` on held-out crops; the ECE before and after."""
    from ludo_perception.evaluate import expected_calibration_error

    logits, y = val_logits(classifier, crops), torch.from_numpy(labels)
    temperature = fit_temperature(logits, y)
    correct = (logits.argmax(1) == y).numpy()
    before, after = (
        expected_calibration_error(torch.softmax(logits / t, 1).max(1).values.numpy(), correct)
        for t in (1.0, temperature)
    )
    classifier.temperature = temperature
    log(
        f'calibration: temperature {temperature:.3f} on {len(y)} validation crops, '
        f'ECE {before:.3f} -> {after:.3f}'
    )
    return {'temperature': temperature, 'val_ece_uncalibrated': before, 'val_ece': after}


@torch.no_grad()
def accuracy(classifier: Classifier, crops: np.ndarray, labels: np.ndarray) -> float:
    if len(labels) == 0:
        return float('nan')
    probs = classifier.predict(crops)
    return float((probs.argmax(1) == labels).mean())


def train_classifier(
    samples: Sequence[SliceSample],
    config: TrainConfig,
    progress: bool = True,
    log: Callable[[str], None] = print,
    used: list[SliceSample] | None = None,
    calibration_pool: Sequence[SliceSample] = (),
) -> Classifier:
    """Train on ``samples`` (already filtered to unoccluded views); returns the best classifier.

    ``used``, if given, receives the samples actually used (training + validation), so a
    benchmark can keep them out of its evaluation sets. ``calibration_pool`` holds other views
    of the same environments (e.g. partially occluded ones): the temperature is fitted on the
    validation crops plus as many of its views as belong to the validation targets (at most as
    many as there are validation crops), and with ``config.partial_share`` > 0 that share of
    extra training crops is drawn from its views of the training targets.

    Over 80 lines: the classifier training loop with calibration, one readable loop top to bottom.
    """
    seed_everything(config.seed, config.threads)
    rng = np.random.default_rng(config.seed)
    if not samples:
        raise ValueError('no training samples: the training environments have no unoccluded views')
    train_s, val_s = split_train_val(samples, config.val_fraction, rng)
    train_s = subsample(train_s, config.max_samples, rng)
    val_s = subsample(val_s, max(200, config.max_samples // 6) if config.max_samples else 0, rng)
    if config.partial_share > 0:
        train_envs = {s.env_name for s in train_s}
        occluded = [s for s in calibration_pool if s.env_name in train_envs]
        train_s = train_s + subsample(occluded, round(config.partial_share * len(train_s)), rng)
    if used is not None:
        used.extend(train_s + val_s)
    log(
        f'train: {len(train_s)} crops from {len({s.env_name for s in train_s})} targets, '
        f'validation: {len(val_s)} crops from {len({s.env_name for s in val_s})} held-out targets'
    )
    load_size = config.input_size
    if config.input_purifier == 'auto':
        chosen = 'mask' if all(s.mask_path is not None for s in train_s + val_s) else 'none'
        config = replace(config, input_purifier=chosen)
        log(f'input purifier: {chosen} (auto)')
    purifier = input_purifier(config.input_purifier)
    x_train = load_crops(
        train_s, config.crop_margin, load_size, progress, 'loading train crops', purifier
    )
    y_train = np.array([s.class_index for s in train_s], np.int64)
    x_val = load_crops(
        val_s, config.crop_margin, load_size, progress, 'loading val crops', purifier
    )
    y_val = np.array([s.class_index for s in val_s], np.int64)

    clf = Classifier.create(config.arch, config.input_size, config.crop_margin, asdict(config))
    if config.weights:
        skipped = load_pretrained_weights(clf.model, config.weights)
        log(
            f'loaded {config.weights} (skipped {len(skipped)} '
            f'tensors: {", ".join(skipped[:4])}...)'
        )

    augment = Augment(config.rotation_deg, config.jitter, config.crop_scale)
    gen = torch.Generator().manual_seed(config.seed)
    x_train_t, y_train_t = torch.from_numpy(x_train), torch.from_numpy(y_train)
    steps_per_epoch = max(1, len(y_train) // config.batch_size)
    optimiser = torch.optim.AdamW(
        clf.model.parameters(), lr=config.lr, weight_decay=config.weight_decay
    )
    total_steps = config.epochs * steps_per_epoch + 1
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimiser, max_lr=config.lr, total_steps=total_steps, pct_start=0.15
    )
    loss_fn = nn.CrossEntropyLoss(label_smoothing=config.label_smoothing)

    best_score, best_state, best_epoch, stale = -1.0, None, 0, 0
    history: list[dict[str, float]] = []
    started = time.monotonic()
    for epoch in range(1, config.epochs + 1):
        clf.model.train()
        losses, correct, seen = [], 0, 0
        bar = tqdm(
            batches(len(y_train), config.batch_size, gen),
            total=steps_per_epoch,
            desc=f'{config.arch} epoch {epoch}/{config.epochs}',
            unit='batch',
            disable=not progress,
            leave=False,
        )
        for idx in bar:
            xb, yb = augment(x_train_t[idx], gen), y_train_t[idx]
            logits = clf.model(clf.inputs(xb).contiguous())  # NCHW-contiguous: faster backward
            loss = loss_fn(logits, yb)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            schedule.step()
            losses.append(loss.item())
            correct += int((logits.argmax(1) == yb).sum())
            seen += len(yb)
            bar.set_postfix(loss=f'{np.mean(losses[-20:]):.3f}')
        train_acc = correct / max(seen, 1)
        val_acc = accuracy(clf, x_val, y_val)
        elapsed = time.monotonic() - started
        history.append(
            {
                'epoch': epoch,
                'loss': float(np.mean(losses)),
                'train_acc': train_acc,
                'val_acc': val_acc,
                'seconds': elapsed,
                'samples_per_s': seen * epoch / elapsed,
            }
        )
        log(
            f'epoch {epoch}: loss {np.mean(losses):.3f}  train acc {train_acc:.3f}  '
            f'val acc {val_acc:.3f}  ({seen / max(elapsed / epoch, 1e-9):.0f} crops/s)'
        )
        score = train_acc if np.isnan(val_acc) else val_acc
        if score > best_score:
            best_score, best_state, best_epoch, stale = (
                score,
                copy.deepcopy(clf.model.state_dict()),
                epoch,
                0,
            )
        else:
            stale += 1
        if stale >= config.patience:
            log(
                'early stop: no validation improvement for '
                f'{stale} epochs (best epoch {best_epoch})'
            )
            break
        if config.time_limit_s and elapsed > config.time_limit_s:
            log(f'time limit {config.time_limit_s:.0f} s reached after epoch {epoch}')
            break
    clf.model.load_state_dict(best_state)
    clf.model.eval()
    calibration = {}
    if config.calibrate and len(y_val) >= 50:
        val_envs = {s.env_name for s in val_s}
        extra = subsample([s for s in calibration_pool if s.env_name in val_envs], len(y_val), rng)
        x_cal = load_crops(
            extra, config.crop_margin, load_size, progress, 'loading calibration crops', purifier
        )
        y_cal = np.array([s.class_index for s in extra], np.int64)
        calibration = calibrate(
            clf, np.concatenate([x_val, x_cal]), np.concatenate([y_val, y_cal]), log
        )
        calibration['calibration_crops'] = {'clear': len(y_val), 'other': len(y_cal)}
    clf.metrics = {
        **calibration,
        'best_epoch': best_epoch,
        'best_val_acc': best_score,
        'history': history,
        'num_train': len(train_s),
        'num_val': len(val_s),
        'train_seconds': time.monotonic() - started,
    }
    return clf


def save_run(
    classifier: Classifier, out_dir: str | Path, extra: dict[str, Any] | None = None
) -> Path:
    """classifier.pt plus train_config.json / train_metrics.json beside it."""
    from ludo_sim.artifacts import CLASSIFIER_FILE, TRAIN_CONFIG_FILE, TRAIN_METRICS_FILE

    out_dir = Path(out_dir)
    path = classifier.save(out_dir / CLASSIFIER_FILE)
    (out_dir / TRAIN_CONFIG_FILE).write_text(json.dumps(classifier.config, indent=1) + '\n')
    (out_dir / TRAIN_METRICS_FILE).write_text(
        json.dumps({**classifier.metrics, **(extra or {})}, indent=1) + '\n'
    )
    return path
