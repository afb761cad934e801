"""``ludo benchmark``: the paper's tables and curves in one command, resumable, local pool or Ray.

``ludo benchmark --data ROOT --artifacts ART --suite table2 --config quick --seeds 3
--out REPORT/`` expands the suite into cells (``suites.py``), runs the unfinished ones
(``runner.py``), then writes ``REPORT/results.json`` (every record, sorted),
``REPORT/tables.md`` (``tables.py``), ``REPORT/figures/curves_<suite>_split<K>.png`` and,
when ``benchmark.report`` is there, ``REPORT/index.html``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from ludo_msgs_py.cli_types import (
    EXIT_FAILURE,
    EXIT_USAGE,
    add_config,
    dataset_root,
    fail,
    int_at_least,
    output_dir,
    threads_int,
)
from ludo_policy.benchmark.cells import RUN_DIR, CellSpec, canonical_overrides
from ludo_policy.benchmark.suites import (
    STAGES,
    SUITE_CHOICES,
    Row,
    Suite,
    describe,
    parse_row,
    select,
    selects,
    with_rows,
)
from ludo_sim.files import atomic_write
from ludo_sim.splits import SPLIT_IDS

RESULTS_FILE = 'results.json'
TABLES_FILE = 'tables.md'
FIGURES_DIR = 'figures'
CELL_BUDGETS = ('smoke', 'quick', 'paper')  # of learners.config.CONFIGS
MAX_SEEDS = 100
DESCRIPTION = '''\
Train and evaluate every (method, split, seed) cell of a suite on the cached per-view
tables, then write REPORT/results.json (one record per cell and stage), REPORT/tables.md
(the paper's layout, mean +- 95 % CI over seeds, the paper's real-data numbers beside
ours) and REPORT/figures/curves_<suite>_split<K>.png. Finished cells are skipped on a
re-run; a failing cell is retried once, then reported (exit 1). Needs the cache:
`ludo cache build --data ROOT --split K --artifacts ART`.'''


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        'benchmark',
        help="the paper's tables and curves in one command (local pool or Ray)",
        description=DESCRIPTION,
        epilog='suites (ludo_policy.methods names; learned ones are trained, then evaluated):\n'
        + describe(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        '--data',
        type=dataset_root,
        metavar='ROOT',
        help='dataset root: the tables under ART must have been built from it (checked)',
    )
    p.add_argument(
        '--artifacts', metavar='ART', required=True, help='artifacts directory holding cache/'
    )
    p.add_argument(
        '--suite', choices=SUITE_CHOICES, default='table2', help='which table (default: table2)'
    )
    add_config(
        p, CELL_BUDGETS, 'quick', notes='every learned cell trains with it, as in `policy train`'
    )
    p.add_argument(
        '--seeds',
        type=int_at_least(1, MAX_SEEDS),
        default=3,
        help='seeds 0..N-1 per cell (default: 3)',
    )
    p.add_argument(
        '--out', metavar='REPORT/', type=output_dir, required=True, help='report directory'
    )
    p.add_argument(
        '--methods',
        metavar='A,B',
        help='only these rows (ludo_policy.methods names, optionally with LearnerConfig '
        'overrides as NAME[field=value][field=value]); a row the suite does not have becomes a '
        'row of its own',
    )
    p.add_argument('--splits', metavar='1,2', help="only these of the suite's splits")
    p.add_argument(
        '--workers',
        type=threads_int,
        help='worker processes: cells at once (default: cores // threads-per-cell)',
    )
    p.add_argument(
        '--threads-per-cell',
        type=threads_int,
        default=1,
        help='torch threads of each cell (default: 1)',
    )
    p.add_argument(
        '--ray',
        metavar='ADDRESS|local',
        help="run the cells as Ray tasks: on the cluster at ADDRESS, or 'local' "
        '(ray.init(num_cpus=...)); '
        'needs `pip install -r requirements-ray.txt`',
    )
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.set_defaults(func=run_benchmark)


def _csv(text: str | None) -> list[str]:
    return [t.strip() for t in (text or '').split(',') if t.strip()]


def plan(
    suites: list[Suite],
    methods: list[str | Row],
    splits: list[int],
    seeds: int,
    config: str,
    artifacts: str,
    out: str,
    data: str | None,
    threads: int,
) -> tuple[list[CellSpec], dict[str, list[str]]]:
    """The cells of the suites (a cell shared by two suites once) and the suites of each cell."""
    specs: dict[str, CellSpec] = {}
    member: dict[str, list[str]] = {}
    for suite in suites:
        for row in suite.rows:
            if methods and not selects(methods, row, config):
                continue
            overrides = canonical_overrides(row.method, row.overrides, config)
            for split in suite.splits:
                if splits and split not in splits:
                    continue
                for seed in range(seeds):
                    spec = CellSpec(
                        row.method,
                        overrides,
                        split,
                        seed,
                        config,
                        str(artifacts),
                        str(out),
                        data,
                        threads,
                    )
                    specs.setdefault(spec.cell_id, spec)
                    member.setdefault(spec.cell_id, [])
                    if suite.name not in member[spec.cell_id]:
                        member[spec.cell_id].append(suite.name)
    return list(specs.values()), member


def _sort_key(record: dict[str, Any]) -> tuple:
    return (
        record['method'],
        sorted(record['overrides'].items()),
        record['split'],
        record['seed'],
        STAGES.index(record['stage']),
    )


def write_results(out: Path, records: list[dict[str, Any]], suites: list[str]) -> Path:
    from ludo_policy.cli import write_json

    path = out / RESULTS_FILE
    write_json(
        path,
        {'format': 'ludo-benchmark-results', 'version': 1, 'suites': suites, 'records': records},
    )
    return path


def write_tables(out: Path, records: list[dict[str, Any]], suites: list[Suite]) -> Path:
    from ludo_policy.benchmark.tables import format_tables

    return atomic_write(out / TABLES_FILE, format_tables(records, suites))


def write_figures(
    out: Path, records: list[dict[str, Any]], suites: list[Suite], specs: list[CellSpec]
) -> list[Path]:
    """figures/curves_<suite>_split<K>.png: each learned row's train/test return over training
    episodes (mean over seeds, min-max band), the suite's reference rows as lines."""
    from ludo_policy.compare import plot_curves

    ok = {r['cell_id'] for r in records if r['status'] == 'ok'}
    by_id = {s.cell_id: s for s in specs}
    written = []
    for suite in suites:
        for split in suite.splits:
            with tempfile.TemporaryDirectory() as tmp:
                runs, references = [], {}
                for row in suite.rows:
                    key = (
                        canonical_overrides(
                            row.method, row.overrides, next(iter(by_id.values())).config
                        )
                        if by_id
                        else ()
                    )
                    cells = [
                        s
                        for s in specs
                        if s.method == row.method
                        and s.overrides == key
                        and s.split == split
                        and s.cell_id in ok
                    ]
                    for spec in cells:
                        run = spec.directory / RUN_DIR
                        if row.kind == 'learned' and (run / 'curves.csv').is_file():
                            # plot_curves names a curve by its config.json method: the row's name
                            link = Path(tmp) / spec.cell_id
                            link.mkdir()
                            cfg = json.loads((run / 'config.json').read_text())
                            (link / 'config.json').write_text(
                                json.dumps({**cfg, 'method': row.name})
                            )
                            shutil.copyfile(run / 'curves.csv', link / 'curves.csv')
                            runs.append(link)
                    if row.kind == 'reference':
                        rows = [r for r in records if r['cell_id'] in {s.cell_id for s in cells}]
                        references[row.name] = {
                            stage: {'return': [r['return'] for r in rows if r['stage'] == stage]}
                            for stage in STAGES
                        }
                if runs:
                    path = out / FIGURES_DIR / f'curves_{suite.name}_split{split}.png'
                    written.append(plot_curves(runs, path, references))
    return written


def _check_inputs(args: argparse.Namespace, splits: list[int]) -> str | None:
    from ludo_sim.aod.tables import MANIFEST_NAME
    from ludo_sim.artifacts import cache_part_dir as cache_dir

    for split in splits:
        for part in STAGES:
            if not (cache_dir(args.artifacts, split, part) / MANIFEST_NAME).is_file():
                return (
                    f'--artifacts {args.artifacts}: no per-view cache for split {split} {part} '
                    f'(build it with `ludo cache build --data {args.data or "ROOT"} '
                    f'--split {split} '
                    f'--artifacts {args.artifacts}`)'
                )
            if args.data:  # tables of another world would fill the report with wrong numbers
                from ludo_perception.sources import tables_data_problem
                from ludo_sim.aod.tables import load_tables

                where = cache_dir(args.artifacts, split, part)
                try:
                    tables = load_tables(args.artifacts, split, part)
                    problem = tables_data_problem(tables, args.data, where)
                except (OSError, ValueError) as exc:
                    return f'--artifacts {args.artifacts}: {exc}'
                if problem:
                    return problem
    return None


class _UsageError(Exception):
    """A --methods/--splits value the suite cannot use (one line, exit 2)."""


def _rows_and_splits(args: argparse.Namespace) -> tuple[list[Any], list[Suite], list[int]]:
    """The --methods rows, the suites with them, and the --splits, each checked."""
    from ludo_policy.methods import HEURISTIC_NAMES, LEARNED_NAMES

    try:
        methods = [parse_row(m) for m in _csv(args.methods)]
    except ValueError as exc:
        raise _UsageError(f'--methods {args.methods}: {exc}') from None
    unknown = [
        m.method
        for m in methods
        if m.method not in HEURISTIC_NAMES and m.method not in LEARNED_NAMES
    ]
    if args.methods is not None and (unknown or not methods):
        raise _UsageError(
            f'--methods {args.methods}: {", ".join(unknown) or "empty"} is not a method of '
            f'ludo_policy.methods (known: {", ".join((*LEARNED_NAMES, *HEURISTIC_NAMES))})'
        )
    for m in methods:  # a field or value the method's config does not take names itself here
        try:
            canonical_overrides(m.method, m.overrides, args.config)
        except ValueError as exc:
            reason = str(exc).removeprefix('--set ')  # the field=value is the entry's own
            raise _UsageError(f'--methods {args.methods}: {m.method}: {reason}') from None
    # a method (or method with overrides) the suite does not have is a row of its own
    suites = [with_rows(s, methods, args.config) for s in select(args.suite)]
    known_splits = sorted({k for s in suites for k in s.splits})
    try:
        splits = [int(k) for k in _csv(args.splits)]
    except ValueError:
        raise _UsageError(
            f'--splits {args.splits}: not a comma-separated list of split numbers'
        ) from None
    bad = [k for k in splits if k not in known_splits or k not in SPLIT_IDS]
    if args.splits is not None and (bad or not splits):
        raise _UsageError(
            f'--splits {args.splits}: suite {args.suite} has splits '
            f'{",".join(map(str, known_splits))}'
        )
    return methods, suites, splits


def run_benchmark(args: argparse.Namespace) -> int:
    from ludo_policy.benchmark.runner import RAY_HINT, RayStartError, default_workers, run_cells

    try:
        methods, suites, splits = _rows_and_splits(args)
    except _UsageError as exc:
        return fail('benchmark', exc, EXIT_USAGE)
    out = Path(args.out)
    specs, member = plan(
        suites,
        methods,
        splits,
        args.seeds,
        args.config,
        args.artifacts,
        str(out),
        str(args.data) if args.data else None,
        args.threads_per_cell,
    )
    if not specs:
        return fail(
            'benchmark',
            f'--methods {args.methods} --splits {args.splits}: '
            f'no cell of suite {args.suite} is left',
            EXIT_USAGE,
        )
    problem = _check_inputs(args, sorted({s.split for s in specs}))
    if problem:
        return fail('benchmark', problem, EXIT_USAGE)
    if args.ray is not None and importlib.util.find_spec('ray') is None:
        return fail(
            'benchmark', f'--ray {args.ray}: Ray is not installed ({RAY_HINT})', EXIT_USAGE
        )
    workers = args.workers or default_workers(args.threads_per_cell)
    learned = sum(s.kind == 'learned' for s in specs)
    where = f'Ray ({args.ray})' if args.ray else f'{workers} local worker(s)'
    print(
        f'benchmark {args.suite} (config {args.config}, {args.seeds} seed(s)): {len(specs)} cells '
        f'({learned} learned, {len(specs) - learned} reference) on {where}, '
        f'{args.threads_per_cell} thread(s) each -> {out}'
    )
    out.mkdir(parents=True, exist_ok=True)
    try:
        outcome = run_cells(
            specs, workers, args.threads_per_cell, args.ray, progress=not args.no_progress
        )
    except RayStartError as exc:
        return fail('benchmark', str(exc), EXIT_USAGE)
    records = [
        {**r, 'suites': member[cell_id]} for cell_id, rs in outcome.records.items() for r in rs
    ]
    records.sort(key=_sort_key)
    suite_names = [s.name for s in suites]
    print(f'wrote {write_results(out, records, suite_names)}')
    print(f'wrote {write_tables(out, records, suites)}')
    for path in write_figures(out, records, suites, specs):
        print(f'wrote {path}')
    code = _report_page(out, records, suite_names, Path(args.artifacts))
    if outcome.interrupted:
        print(
            f'ludo benchmark: interrupted; {len(outcome.records)} of {len(specs)} cells '
            f'are in {out} '
            f'(run the same command again to continue)',
            file=sys.stderr,
        )
        return 130
    if outcome.failed:
        return fail(
            'benchmark',
            f'{len(outcome.failed)} of {len(specs)} cells failed (retried once each): '
            + '; '.join(f'{cell}: {error}' for cell, error in sorted(outcome.failed.items())),
            EXIT_FAILURE,
        )
    return code


def _report_page(
    out: Path, records: list[dict[str, Any]], suites: list[str], artifacts: Path | None = None
) -> int:
    if importlib.util.find_spec('ludo_policy.benchmark.report') is None:
        print('report page: not available')
        return 0
    try:
        from ludo_policy.benchmark.report import write_report
    except ImportError:
        print('report page: not available')
        return 0
    try:
        print(f'wrote {write_report(out, records, suites, artifacts=artifacts)}')
    except Exception as exc:  # the results are written already; say what went wrong with the page
        return fail('benchmark', f'report page: {type(exc).__name__}: {exc}', EXIT_FAILURE)
    return 0
