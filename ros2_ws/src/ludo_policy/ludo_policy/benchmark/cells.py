"""One benchmark cell = (method, config overrides, split, seed, budget): train, evaluate, record.

``run_cell(spec)`` is what a worker process (or a Ray task) runs. It trains a learned method
with the shared loop (``learners.loop.train``, or ``sb3_baseline.train_sb3`` for ``sb3-dqn``)
into ``REPORT/cells/<cell_id>/run/``, then evaluates the run's ``policy.pt`` (or builds the
reference policy, ``methods.build_policy``) on the split's train and test tables with the shared
evaluator, and writes

- ``eval.json``: the ``ludo policy eval --json`` shape (``train``, ``test`` summaries, ``config``),
  the test part carrying one record per episode (the report's demo strip reads them);
- ``cell.json``, written atomically and last: it marks the cell finished and holds its records.

Fixed evaluation seeds: every method, references included, is evaluated with the learner's
convention ``seed + eval_seed_offset`` and the budget's ``eval_episodes``, so for a given seed
index all methods start from the same views. The torch thread count is pinned per cell
(``threads``; OMP/MKL in the worker's environment too) so parallel cells do not oversubscribe
the cores.

``LUDO_BENCHMARK_FAULT='GLOB=raise,GLOB2=exit'`` makes every cell whose id matches GLOB raise
(GLOB2: its worker process die; ``=hang``: sleep) before it starts: how the tests exercise the
retry-then-fail and Ctrl-C paths with real workers.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ludo_policy.methods import HEURISTIC_NAMES
from ludo_sim.artifacts import PARTS

CELLS_DIR = 'cells'
CELL_FILE = 'cell.json'
EVAL_FILE = 'eval.json'
RUN_DIR = 'run'
ERROR_FILE = 'error.txt'
FAULT_ENV = 'LUDO_BENCHMARK_FAULT'
# metric in the record <- key of EvalResult.summary()
METRICS = (
    ('return', 'return'),
    ('recognition', 'recognition_rate'),
    ('strict_recognition', 'strict_recognition_rate'),
    ('distance', 'distance'),
    ('episodes', 'episodes'),
    ('oob_episodes', 'out_of_bounds'),
)
# LearnerConfig fields that say how a cell runs, not what it computes: not hashed
EXECUTION_FIELDS = ('threads',)


def _format_value(value: Any) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def canonical_overrides(method: str, overrides: Any, config: str) -> tuple[tuple[str, str], ...]:
    """Overrides as sorted ``(field, text)`` pairs, typed by LearnerConfig and without the ones
    equal to the method's own value under this budget (``wmpl zeta=1.0`` *is* ``wmpl``)."""
    pairs = dict(overrides or ())
    if not pairs:
        return ()
    if method in HEURISTIC_NAMES:
        raise ValueError(
            f'method {method!r} is a reference policy: it takes no config overrides ({pairs})'
        )
    base = _base_config(method, config, 0)
    applied = base.with_overrides({k: _format_value(v) for k, v in pairs.items()})
    return tuple(
        (k, _format_value(getattr(applied, k)))
        for k in sorted(pairs)
        if getattr(applied, k) != getattr(base, k)
    )


def make_cell_id(
    method: str, overrides: tuple[tuple[str, str], ...], split: int, seed: int
) -> str:
    """Readable and deterministic: ``wmpl__zeta=0.5__split1__s0``."""
    return '__'.join([method, *(f'{k}={v}' for k, v in overrides), f'split{split}', f's{seed}'])


def _base_config(method: str, config: str, seed: int, threads: int = 1):
    # SB3 rows take MAP's budget (methods.run_config); references take the evaluation
    # settings (episodes, seed offset, T_max, A) of the budget
    from ludo_policy.methods import run_config

    if method in HEURISTIC_NAMES:
        return run_config('map', config, seed=seed, threads=threads).with_overrides(
            {'method': method}
        )
    return run_config(method, config, seed=seed, threads=threads)


@dataclass(frozen=True)
class CellSpec:
    """Everything a worker needs to run one cell (picklable; paths as strings)."""

    method: str
    overrides: tuple[tuple[str, str], ...]  # canonical_overrides()
    split: int
    seed: int
    config: str  # budget name (learners.config.CONFIGS)
    artifacts: str
    out: str  # the REPORT directory
    data: str | None = None  # only named in messages
    threads: int = 1

    @property
    def cell_id(self) -> str:
        return make_cell_id(self.method, self.overrides, self.split, self.seed)

    @property
    def kind(self) -> str:
        return 'reference' if self.method in HEURISTIC_NAMES else 'learned'

    @property
    def directory(self) -> Path:
        return Path(self.out) / CELLS_DIR / self.cell_id

    def learner_config(self):
        """The LearnerConfig of a learned cell (a reference: the budget's evaluation settings)."""
        return _base_config(self.method, self.config, self.seed, self.threads).with_overrides(
            dict(self.overrides)
        )

    def config_payload(self) -> dict[str, Any]:
        """What decides the cell's numbers (hashed into config_hash)."""
        from ludo_policy.learners.config import env_config_of

        cfg = self.learner_config()
        evaluation = {
            'episodes': cfg.eval_episodes,
            'seed': cfg.seed + cfg.eval_seed_offset,
            'env': env_config_of(cfg).to_dict(),
        }
        if self.kind == 'reference':
            return {'method': self.method, 'evaluation': evaluation}
        learner = {k: v for k, v in cfg.to_dict().items() if k not in EXECUTION_FIELDS}
        return {'method': self.method, 'learner': learner, 'evaluation': evaluation}

    def config_hash(self) -> str:
        return _sha256(
            json.dumps(self.config_payload(), sort_keys=True, separators=(',', ':')).encode()
        )


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def cache_manifest_hash(artifacts: str | Path, split: int) -> str:
    """sha256 over the split's train and test cache manifests (``tables.json``), in that order."""
    from ludo_sim.aod.tables import MANIFEST_NAME
    from ludo_sim.artifacts import cache_part_dir as cache_dir

    h = hashlib.sha256()
    for part in PARTS:
        h.update((cache_dir(artifacts, split, part) / MANIFEST_NAME).read_bytes())
    return h.hexdigest()


def backbone_of(artifacts: str | Path, split: int) -> str | None:
    """``name:sha256[:12]`` of the frozen backbone the split's train cache was built with."""
    from ludo_sim.aod.tables import MANIFEST_NAME
    from ludo_sim.artifacts import cache_part_dir as cache_dir

    manifest = json.loads((cache_dir(artifacts, split, 'train') / MANIFEST_NAME).read_text())
    backbone = ((manifest.get('meta') or {}).get('fingerprint') or {}).get('backbone')
    if not isinstance(backbone, dict):
        return None
    sha = backbone.get('sha256')
    return f'{backbone.get("name")}:{sha[:12]}' if sha else str(backbone.get('name'))


def package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version('ludo_policy')
    except PackageNotFoundError:
        return 'unknown'


def _identity(spec: CellSpec) -> dict[str, Any]:
    return {
        'cell_id': spec.cell_id,
        'method': spec.method,
        'overrides': dict(spec.overrides),
        'split': spec.split,
        'seed': spec.seed,
        'config': spec.config,
    }


def cell_meta(spec: CellSpec) -> dict[str, Any]:
    """The provenance fields every record of the cell carries."""
    return {
        **_identity(spec),
        'config_hash': spec.config_hash(),
        'cache_manifest_hash': cache_manifest_hash(spec.artifacts, spec.split),
        'backbone': backbone_of(spec.artifacts, spec.split),
        'package_version': package_version(),
    }


def failed_records(
    spec: CellSpec, error: str, wall_s: float | None = None
) -> list[dict[str, Any]]:
    """The records of a cell that could not run (metrics null): reported, never dropped."""
    try:
        meta = cell_meta(spec)
    except (OSError, ValueError) as exc:  # the cache itself is unreadable: still a record
        unknown = ('config_hash', 'cache_manifest_hash', 'backbone')
        meta = {**_identity(spec), **dict.fromkeys(unknown), 'package_version': package_version()}
        error = f'{error}; and {exc}'
    return [
        {
            **meta,
            'stage': stage,
            **{name: None for name, _ in METRICS},
            'wall_s': wall_s,
            'status': 'failed',
            'error': error,
        }
        for stage in PARTS
    ]


def read_finished(spec: CellSpec, meta: dict[str, Any]) -> list[dict[str, Any]] | None:
    """The records of a finished cell if its cell.json matches this config and cache, else None."""
    path = spec.directory / CELL_FILE
    try:
        payload = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if payload.get('cache_manifest_hash') != meta['cache_manifest_hash']:
        return None
    if payload.get('config_hash') != meta['config_hash'] and not _same_learner(spec):
        return None
    records = payload.get('records')
    return records if isinstance(records, list) and records else None


def _same_learner(spec: CellSpec) -> bool:
    """A learned cell whose hash differs only because LearnerConfig gained fields since it ran:
    the run's own config.json, with the fields it lacks at their (behaviour-keeping, off)
    defaults, equals this cell's config. Adding a switch then does not re-run a benchmark."""
    from ludo_policy.learners.config import LearnerConfig

    if spec.kind != 'learned':
        return False
    try:
        saved = json.loads((spec.directory / RUN_DIR / 'config.json').read_text())
        then = LearnerConfig.from_dict(saved).to_dict()
    except (OSError, ValueError, TypeError):
        return False
    now = spec.learner_config().to_dict()
    return all(then[k] == now[k] for k in now if k not in EXECUTION_FIELDS)


def pin_threads(threads: int, torch_too: bool = True) -> None:
    """One cell, ``threads`` cores: torch and the BLAS/OpenMP pools it may start (reference cells
    never import torch: ``torch_too=False`` keeps their workers light)."""

    for name in ('OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'OPENBLAS_NUM_THREADS'):
        os.environ[name] = str(threads)
    if torch_too or 'torch' in sys.modules:
        import torch

        torch.set_num_threads(threads)


def _inject_fault(cell_id: str) -> None:
    for rule in filter(None, os.environ.get(FAULT_ENV, '').split(',')):
        pattern, _, action = rule.rpartition('=')
        if pattern and fnmatch.fnmatchcase(cell_id, pattern):
            if action == 'exit':
                os._exit(70)
            if action == 'hang':  # until the runner stops it (the Ctrl-C test)
                time.sleep(3600)
            raise RuntimeError(f'{FAULT_ENV}: injected failure of cell {cell_id} ({rule})')


def _thumbnails(spec: CellSpec, train_tables: Any):
    from ludo_perception.thumbnails import load_thumbnails
    from ludo_sim.artifacts import cache_part_dir as cache_dir

    return load_thumbnails(
        cache_dir(spec.artifacts, spec.split, 'train'),
        train_tables.num_envs,
        train_tables.num_views,
    )


def _train(spec: CellSpec, train_tables: Any, test_tables: Any, log) -> Any:
    """Train (or reuse the finished / resume the interrupted) run of a learned cell; its config."""
    from ludo_policy.learners.loop import CHECKPOINT_FILE, train
    from ludo_policy.sb3_baseline import SB3_METHODS, train_sb3

    cfg = spec.learner_config()
    thumbnails = None
    # predictive coding reconstructs the cache's thumbnails (as `ludo policy train`)
    if cfg.aux == 'pixel':
        thumbnails = _thumbnails(spec, train_tables)
        cfg = cfg.with_overrides({'thumbnail_size': str(thumbnails.shape[2])})
    run = spec.directory / RUN_DIR
    saved = run / 'config.json'
    if run.exists() and not (saved.is_file() and json.loads(saved.read_text()) == cfg.to_dict()):
        shutil.rmtree(run)  # another config's run, or one that never got going: start again
    # no checkpoints: config.json is written once the policy is saved
    if spec.method in SB3_METHODS:
        if not saved.is_file():  # train_sb3 writes config.json last
            train_sb3(cfg, train_tables, run, progress=False, test_tables=test_tables)
        return cfg
    train(
        cfg,
        train_tables,
        test_tables,
        run,
        resume=(run / CHECKPOINT_FILE).is_file(),
        progress=False,
        thumbnails=thumbnails,
        log=log,
    )
    return cfg


def _evaluate_part(spec: CellSpec, cfg: Any, tables: dict[str, Any], part: str) -> dict[str, Any]:
    """One part's (train or test) evaluation summary of a cell: the trained run's policy or the
    reference method, ``cfg.eval_episodes`` cyclic episodes at the cell's evaluation seed."""
    from ludo_policy.evaluate import evaluate
    from ludo_policy.learners.config import env_config_of
    from ludo_policy.methods import build_policy
    from ludo_policy.trained import load_run_policy

    env_cfg = env_config_of(cfg)
    eval_seed = cfg.seed + cfg.eval_seed_offset
    part_started = time.perf_counter()
    if spec.kind == 'learned':
        policy, extra = load_run_policy(spec.directory / RUN_DIR, tables[part])
    else:
        policy, extra = build_policy(
            spec.method, tables[part], env_cfg, tables['train'], seed=eval_seed
        )
    result = evaluate(
        policy,
        tables[part],
        env_cfg,
        episodes=cfg.eval_episodes,
        seed=eval_seed,
        batch_size=1024,
        cyclic=True,
        progress=False,
    )
    summary = {**result.summary(), **extra}
    if part == 'test' and result.records is not None:
        summary['records'] = result.records.to_json(tables[part])
    summary['environments'] = tables[part].num_envs
    summary['seconds'] = round(time.perf_counter() - part_started, 3)
    return summary


def run_cell(spec: CellSpec) -> list[dict[str, Any]]:
    """Train (learned) and evaluate one cell; writes eval.json, then cell.json; its records."""
    from ludo_policy.cli import write_json
    from ludo_policy.learners.config import env_config_of
    from ludo_sim.aod.tables import load_tables

    _inject_fault(spec.cell_id)
    started = time.perf_counter()
    pin_threads(spec.threads, torch_too=spec.kind == 'learned')
    meta = cell_meta(spec)
    directory = spec.directory
    directory.mkdir(parents=True, exist_ok=True)
    (directory / CELL_FILE).unlink(missing_ok=True)
    tables = {part: load_tables(spec.artifacts, spec.split, part) for part in PARTS}
    if spec.kind == 'learned':
        with (directory / 'log.txt').open('a', encoding='utf-8') as log_file:

            def log(*args: Any) -> None:
                print(*args, file=log_file, flush=True)

            cfg = _train(spec, tables['train'], tables['test'], log)
    else:
        cfg = spec.learner_config()
    env_cfg = env_config_of(cfg)
    eval_seed = cfg.seed + cfg.eval_seed_offset
    results: dict[str, Any] = {}
    for part in PARTS:
        results[part] = _evaluate_part(spec, cfg, tables, part)
    results['config'] = {
        'method': spec.method,
        'policy': str(directory / RUN_DIR) if spec.kind == 'learned' else None,
        'split': spec.split,
        'artifacts': spec.artifacts,
        'data': spec.data,
        'episodes': cfg.eval_episodes,
        'seed': eval_seed,
        'return': 'discounted (paper eq. 5)',
        'cell_id': spec.cell_id,
        'budget': spec.config,
        'overrides': dict(spec.overrides),
        **env_cfg.to_dict(),
    }
    write_json(directory / EVAL_FILE, _plain(results))
    wall_s = round(time.perf_counter() - started, 1)
    records = [
        {
            **meta,
            'stage': part,
            **{name: _plain(results[part].get(key)) for name, key in METRICS},
            'wall_s': wall_s,
            'status': 'ok',
            'error': None,
        }
        for part in PARTS
    ]
    write_cell_file(spec, records)
    return records


def write_cell_file(spec: CellSpec, records: list[dict[str, Any]]) -> Path:
    """``cell.json`` (atomic): the cell is finished; its hashes decide whether it stays so."""
    from ludo_policy.cli import write_json

    path = spec.directory / CELL_FILE
    write_json(
        path,
        {
            'cell_id': spec.cell_id,
            'spec': asdict(spec),
            'config_hash': records[0]['config_hash'],
            'cache_manifest_hash': records[0]['cache_manifest_hash'],
            'records': records,
        },
    )
    return path


def _plain(value: Any) -> Any:
    """numpy scalars and containers -> JSON-ready Python values."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, 'item') and not isinstance(value, (str, bytes)):
        return value.item()
    return value
