"""Detector variants side by side: training crops/s and whole-frame inference ms (CPU).

    scripts/ros-env .venv/bin/python bench/bench_detector.py --threads 2 --models ours,torchvision

Random inputs (speed does not depend on content); every variant is a ``DetectorConfig`` of
``ludo_perception.detector`` with some fields changed. Medians over ``--rounds``; absolute
figures move with the machine's load, the ratios much less (run variants back to back).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from ludo_perception.detector import (
    Detector,
    detector_loss,
    named_config,
    pad_to,
    targets,
    to_input,
)

VARIANTS = {
    'quick (w32, s2, no l3, crop 96)': {'config': 'quick'},
    'wide (w48, s2, l3, crop 128)': {'config': 'wide'},
    'wide at stride 4': {'config': 'wide', 'out_stride': 4},
    'wide without layer3': {'config': 'wide', 'use_layer3': False},
}


def bench(variant: dict, threads: int, rounds: int, steps: int, frame: tuple[int, int]) -> dict:
    over = {k: v for k, v in variant.items() if k != 'config'}
    config = named_config(variant['config'], threads=threads, **over)
    torch.set_num_threads(threads)
    det = Detector.create(config)
    model = det.model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)
    size, out = config.crop_size, config.crop_size // config.out_stride
    crops = rng.integers(0, 255, (config.batch_size, size, size, 3), np.uint8)
    boxes = [np.array([[10, 10, 14, 13], [40, 30, 45, 34]], np.float32)] * config.batch_size
    goal = targets(boxes, out, out, config.out_stride, config.sigma)
    train_rates = []
    for _ in range(rounds + 1):  # the first round warms oneDNN up and is dropped
        start = time.perf_counter()
        for _ in range(steps):
            loss, _ = detector_loss(model(to_input(crops)), goal, config)
            opt.zero_grad()
            loss.backward()
            opt.step()
        train_rates.append(steps * config.batch_size / (time.perf_counter() - start))
    train_rates = train_rates[1:]
    model.eval()
    image = rng.integers(0, 255, (1, frame[1], frame[0], 3), np.uint8)
    infer = []
    with torch.inference_mode():
        for _ in range(rounds + 1):
            start = time.perf_counter()
            for _ in range(steps):
                model(pad_to(to_input(image)))
            infer.append((time.perf_counter() - start) / steps * 1000)
        infer = infer[1:]
    params = sum(p.numel() for p in model.parameters())
    return {
        'train crops/s': float(np.median(train_rates)),
        'frame ms': float(np.median(infer)),
        'params M': params / 1e6,
    }


TORCHVISION = {
    'torchvision fasterrcnn_mobilenet_v3_large_fpn': 'fasterrcnn_mobilenet_v3_large_fpn',
    'torchvision retinanet_resnet50_fpn': 'retinanet_resnet50_fpn',
    'torchvision ssdlite320_mobilenet_v3_large': 'ssdlite320_mobilenet_v3_large',
}


def bench_torchvision(
    name: str, threads: int, rounds: int, steps: int, crop: int, batch: int, frame: tuple[int, int]
) -> dict:
    """The same measurement for a torchvision detection model, from scratch (no weights)."""
    from torchvision.models import detection

    torch.set_num_threads(threads)
    kw = {'weights': None, 'weights_backbone': None, 'num_classes': 2}
    if not name.startswith('ssd'):
        kw.update(min_size=crop, max_size=crop)  # no up-scaling of the 128 px crop to 800 px
    model = getattr(detection, name)(**kw).train()
    opt = torch.optim.SGD(model.parameters(), lr=1e-3)
    images = [torch.rand(3, crop, crop) for _ in range(batch)]
    goal = [
        {
            'boxes': torch.tensor([[10.0, 10, 14, 13], [40, 30, 45, 34]]),
            'labels': torch.tensor([1, 1]),
        }
        for _ in range(batch)
    ]
    rates = []
    for _ in range(rounds + 1):
        start = time.perf_counter()
        for _ in range(steps):
            loss = sum(model(images, goal).values())
            opt.zero_grad()
            loss.backward()
            opt.step()
        rates.append(steps * batch / (time.perf_counter() - start))
    model.eval()
    if not name.startswith('ssd'):
        model.transform.min_size, model.transform.max_size = (min(frame),), max(frame)
    infer = []
    with torch.inference_mode():
        for _ in range(rounds + 1):
            start = time.perf_counter()
            for _ in range(steps):
                model([torch.rand(3, frame[1], frame[0])])
            infer.append((time.perf_counter() - start) / steps * 1000)
    params = sum(p.numel() for p in model.parameters())
    return {
        'train crops/s': float(np.median(rates[1:])),
        'frame ms': float(np.median(infer[1:])),
        'params M': params / 1e6,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--threads', type=int, default=2)
    p.add_argument('--rounds', type=int, default=3)
    p.add_argument('--steps', type=int, default=5, help='steps (and frames) per round')
    p.add_argument('--frame', default='320x240', help='inference frame WxH (mini: 320x240)')
    p.add_argument(
        '--models', default='ours', help='ours, torchvision or ours,torchvision (default: ours)'
    )
    args = p.parse_args()
    frame = tuple(int(v) for v in args.frame.split('x'))
    print(f'{"variant":<34} {"train crops/s":>14} {"frame ms":>9} {"params M":>9}')
    rows = []
    if 'ours' in args.models:
        rows += [
            (n, lambda v=v: bench(v, args.threads, args.rounds, args.steps, frame))
            for n, v in VARIANTS.items()
        ]
    if 'torchvision' in args.models:
        rows += [
            (
                n,
                lambda b=b: bench_torchvision(
                    b, args.threads, args.rounds, args.steps, 128, 16, frame
                ),
            )
            for n, b in TORCHVISION.items()
        ]
    for name, run in rows:
        r = run()
        print(
            f'{name:<34} {r["train crops/s"]:>14.1f} {r["frame ms"]:>9.1f} {r["params M"]:>9.2f}',
            flush=True,
        )


if __name__ == '__main__':
    main()
