"""Per-view cache build throughput (slices/s) and memory per environment.

    scripts/ros-env .venv/bin/python bench/bench_cache.py --data ROOT [--artifacts ART --split 1]
        [--envs 8] [--purifier auto] [--feature-size 48] [--repeats 3] [--threads 2]
        [--precision auto|fp32|bf16] [--engine auto|torch|openvino|onnxruntime]

Builds the cache of the first ``--envs`` single-target environments of the split's test part
into a temporary directory ``--repeats`` times (fresh each time) and prints the median
slices/s (views present / wall time, including PNG decode, purification, classifier and two
backbone passes), the bytes per environment of the stored arrays, the projection to the whole
split, and the peak RSS of this process. Uses the trained classifier in ART when present.
``--precision`` / ``--engine``: the inference path (``ludo_perception.inference``), as
``ludo cache build`` takes them; the first line says which ran.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import tempfile
import time
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument('--data', type=Path, required=True)
    ap.add_argument('--artifacts', type=Path, default=Path('artifacts'))
    ap.add_argument('--split', type=int, default=1)
    ap.add_argument('--envs', type=int, default=8)
    ap.add_argument('--purifier', default='auto')
    ap.add_argument('--feature-size', type=int, default=48)
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--precision', default='auto')
    ap.add_argument('--engine', default='auto')
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from ludo_perception import sources
    from ludo_perception.cache import build_tables, memory_per_env
    from ludo_perception.cli import _choose_purifier
    from ludo_perception.inference import Inference
    from ludo_perception.models import Classifier, FeatureBackbone

    ds = sources.open_dataset(args.data)
    purifier = _choose_purifier(args.purifier, ds)
    envs = sources.split_envs(ds, args.split)
    all_targets = sources.cache_targets(ds, envs['test'])
    targets = all_targets[: args.envs]
    views = sum(sum(v is not None for v in t.views) for t in targets)
    with tempfile.TemporaryDirectory() as tmp:
        clf_path = sources.classifier_path(args.artifacts, args.split)
        if not clf_path.is_file():
            clf_path = Classifier.create('resnet18', 48).save(Path(tmp) / 'untrained.pt')
        clf = Classifier.load(clf_path)
        clf.inference = Inference(args.precision, args.engine).check()
        backbone = FeatureBackbone.from_classifier(clf, args.feature_size, {'path': str(clf_path)})
        print(
            f'{len(targets)} envs, {views} views, purifier {purifier.describe()["name"]}, '
            f'classifier {clf_path}, features {backbone.dim}-d '
            f'at {args.feature_size} px, threads {args.threads}, inference '
            f'{" ".join(clf.inference.describe(clf.model).values())}'
        )
        rates = []
        for r in range(args.repeats):
            start = time.perf_counter()
            tables = build_tables(
                Path(tmp) / f'run{r}',
                ds.root,
                ds.grid,
                targets,
                clf,
                clf_path,
                backbone,
                purifier,
                progress=False,
                log=lambda *_: None,
            )
            rates.append(views / (time.perf_counter() - start))
        mem = memory_per_env(tables)
    print(
        f'cache build: median {statistics.median(rates):.1f} slices/s over {args.repeats} runs '
        f'(min {min(rates):.1f}, max {max(rates):.1f})'
    )
    print(
        f'memory per env: {mem["total"] / 1024:.1f} KiB (features {mem["features"] / 1024:.1f} '
        f'KiB + purified {mem["features_purified"] / 1024:.1f} KiB + tables '
        f'{(mem["total"] - mem["features"] - mem["features_purified"]) / 1024:.1f} KiB)'
    )
    n_split = len(all_targets) + len(sources.cache_targets(ds, envs['train']))
    print(
        f'whole split {args.split} ({n_split} envs): {mem["total"] * n_split / 2**20:.1f} MiB on '
        f'disk, ~{views / len(targets) * n_split / statistics.median(rates) / 60:.1f} min to build'
    )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        'peak RSS of this process: '
        f'{peak:.0f} MiB (features are written to and read from memory maps)'
    )


if __name__ == '__main__':
    main()
