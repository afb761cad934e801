"""``ludo demo``: the main job end to end, as an ordered table of ``ludo ...`` command lines.

Each step is a :class:`Step` row of :data:`PIPELINE`: the ``ludo`` command path, its arguments
(with ``{data}``, ``{artifacts}``, ``{preset}``, ``{seed}``, ``{split}``, ``{episodes}``
placeholders) and an optional reason to skip it. A later issue adds a step by adding one row.

Before anything runs, every step that will run is checked against the dispatcher itself: the
command must be in ``ludo``'s table, its module must load, each sub-command must exist and
each ``--option`` the step passes must be one the command accepts. A step that fails that check
is reported as "not built yet" and the demo exits 1 without running anything: it never stands
in for a missing part. Steps run one by one as child ``ludo`` processes (a step's memory goes
away with it, and a crash names the step); the first failing step stops the pipeline.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class DemoConfig:
    data: Path
    artifacts: Path
    preset: str = 'mini'
    seed: int = 0
    split: int = 1
    episodes: int = 300
    perception_config: str = 'default'

    def values(self) -> dict[str, str]:
        return {'data': str(self.data), 'artifacts': str(self.artifacts), 'preset': self.preset,
                'seed': str(self.seed), 'split': str(self.split), 'episodes': str(self.episodes),
                'perception_config': self.perception_config}


def _never(_cfg: DemoConfig) -> str | None:
    return None


def _data_exists(cfg: DemoConfig) -> str | None:
    """Keep a world that is already there (generated earlier, or a real ATRNet-LUDO copy)."""
    if cfg.data.is_dir() and any(cfg.data.iterdir()):
        return f'{cfg.data} exists (delete it to regenerate)'
    return None


@dataclass(frozen=True)
class Step:
    name: str                   # id for --from and the summary
    command: tuple[str, ...]    # `ludo` command path, e.g. ('dataset', 'synth')
    args: tuple[str, ...]       # arguments, with {placeholders} from DemoConfig
    what: str                   # one line for the plan
    skip_if: Callable[[DemoConfig], str | None] = _never  # returns why the step is not needed
    result: str | None = None   # JSON file the step writes, shown in the final table

    def argv(self, cfg: DemoConfig) -> list[str]:
        values = cfg.values()
        return [*self.command, *(a.format(**values) for a in self.args)]

    def result_path(self, cfg: DemoConfig) -> Path | None:
        return Path(self.result.format(**cfg.values())) if self.result else None


_DS = ('--data', '{data}', '--split', '{split}', '--artifacts', '{artifacts}')
_EVAL = (*_DS, '--episodes', '{episodes}', '--seed', '{seed}', '--json')
_EVAL_JSON = '{artifacts}/eval/split{split}/%s.json'

# The main job, in order. One row per step.
PIPELINE: tuple[Step, ...] = (
    Step('synth', ('dataset', 'synth'), ('--out', '{data}', '--preset', '{preset}', '--seed', '{seed}'),
         'generate the synthetic world', skip_if=_data_exists),
    Step('check', ('dataset', 'check'), ('--data', '{data}'), 'validate layout and annotations'),
    Step('perception', ('perception', 'train'), (*_DS, '--seed', '{seed}', '--config', '{perception_config}'),
         'train the ResNet18 classifier'),
    Step('cache', ('cache', 'build'), _DS, 'per-view predictions and backbone features'),
    Step('eval-oracle', ('policy', 'eval'), ('--method', 'oracle', *_EVAL, _EVAL_JSON % 'oracle'),
         'benchmark: oracle upper bound', result=_EVAL_JSON % 'oracle'),
    Step('eval-passive', ('policy', 'eval'), ('--method', 'passive', *_EVAL, _EVAL_JSON % 'passive'),
         'benchmark: passive (stop at once)', result=_EVAL_JSON % 'passive'),
    Step('eval-random', ('policy', 'eval'), ('--method', 'random', *_EVAL, _EVAL_JSON % 'random'),
         'benchmark: random moves', result=_EVAL_JSON % 'random'),
    Step('eval-forward', ('policy', 'eval'), ('--method', 'forward', *_EVAL, _EVAL_JSON % 'forward'),
         'benchmark: forward (north, 1 unit)', result=_EVAL_JSON % 'forward'),
    # later: policy train (WMPL), run (ROS graph + MAVLink bridge + MCAP), eval-bag
)

# Stages of the main job that no issue has built yet: printed with every plan so a user sees
# exactly how far the demo goes. A stage leaves this list when its PIPELINE row is added.
NOT_BUILT_YET: tuple[str, ...] = (
    'policy train (WMPL / baselines)',
    'run (ROS graph: replay sim, perception node, policy node)',
    'MAVLink bridge + vehicle emulator',
    'MCAP run logs and eval-bag',
)


# ------------------------------------------------------------------------------ availability

def _subparsers(parser: argparse.ArgumentParser) -> argparse._SubParsersAction | None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    return None


def missing_reason(step: Step, table: Mapping[str, str] | None = None) -> str | None:
    """Why ``step`` cannot run with the commands installed now (None when it can)."""
    from ludo_bringup import cli

    table = cli._command_table() if table is None else table
    head, *rest = step.command
    if head not in table:
        return f'`ludo {head}` is not registered (no `ludo.commands` entry point): not built yet'
    root = argparse.ArgumentParser(prog='ludo')
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            cli._load(table[head])(root.add_subparsers(dest='command'))
    except Exception as exc:
        return f'`ludo {head}` does not load ({table[head]}: {type(exc).__name__}: {exc}): not built yet'
    parser = _subparsers(root).choices.get(head)
    if parser is None:
        return f'{table[head]} did not add a `{head}` parser'
    path = [head]
    for word in rest:
        sub = _subparsers(parser)
        if sub is None or word not in sub.choices:
            return f'`ludo {" ".join(path)} {word}` does not exist: not built yet'
        parser = sub.choices[word]
        path.append(word)
    unknown = [a for a in step.args if a.startswith('--') and a not in parser._option_string_actions]
    if unknown:
        return f'`ludo {" ".join(step.command)}` does not accept {", ".join(unknown)} (yet)'
    return None


# ------------------------------------------------------------------------------------ running

@dataclass
class StepRecord:
    name: str
    argv: list[str]
    status: str                 # planned | skipped | missing | ok | failed | interrupted
    reason: str = ''
    returncode: int | None = None
    seconds: float | None = None


@dataclass
class Plan:
    config: DemoConfig
    records: list[StepRecord] = field(default_factory=list)

    @property
    def missing(self) -> list[StepRecord]:
        return [r for r in self.records if r.status == 'missing']


def make_plan(cfg: DemoConfig, steps: Sequence[Step] = PIPELINE, start: str | None = None,
              table: Mapping[str, str] | None = None) -> Plan:
    """Decide for each step: skipped (not needed / before --from), missing, or planned."""
    names = [s.name for s in steps]
    if start is not None and start not in names:
        raise ValueError(f'--from {start!r}: no such step (steps: {", ".join(names)})')
    plan = Plan(cfg)
    started = start is None
    for step in steps:
        started = started or step.name == start
        argv = step.argv(cfg)
        if not started:
            plan.records.append(StepRecord(step.name, argv, 'skipped', f'before --from {start}'))
            continue
        why_skip = step.skip_if(cfg)
        if why_skip:
            plan.records.append(StepRecord(step.name, argv, 'skipped', why_skip))
            continue
        why_missing = missing_reason(step, table)
        plan.records.append(StepRecord(step.name, argv, 'missing' if why_missing else 'planned', why_missing or ''))
    return plan


def format_plan(plan: Plan, steps: Sequence[Step] = PIPELINE) -> str:
    c = plan.config
    lines = [f'ludo demo: preset {c.preset}, seed {c.seed}, split {c.split}, data {c.data}, artifacts {c.artifacts}']
    what = {s.name: s.what for s in steps}
    for n, r in enumerate(plan.records, 1):
        mark = {'planned': '', 'skipped': f'  [skip: {r.reason}]', 'missing': '  [MISSING: not built yet]'}.get(r.status, '')
        lines.append(f'{n:2d}. {r.name:<13} {what.get(r.name, "")}')
        lines.append(f'      ludo {" ".join(r.argv)}{mark}')
    return '\n'.join(lines)


def run_ludo(argv: Sequence[str]) -> int:
    """Run one `ludo` command line as a child process (output streams through)."""
    return subprocess.call([sys.executable, '-m', 'ludo_bringup.cli', *argv])


def execute(plan: Plan, runner: Callable[[Sequence[str]], int] = run_ludo) -> int:
    """Run the planned steps in order; stop at the first failure. Returns the exit code."""
    todo = [r for r in plan.records if r.status == 'planned']
    for n, record in enumerate(todo, 1):
        print(f'\n=== [{n}/{len(todo)}] {record.name}: ludo {" ".join(record.argv)}', flush=True)
        t0 = time.monotonic()
        try:
            rc = runner(record.argv)
        except KeyboardInterrupt:
            record.status, record.seconds = 'interrupted', round(time.monotonic() - t0, 2)
            raise
        record.seconds = round(time.monotonic() - t0, 2)
        record.returncode = rc
        record.status = 'ok' if rc == 0 else 'failed'
        if rc != 0:
            print(f'ludo demo: step {record.name!r} failed (exit {rc}); fix it and resume with '
                  f'`ludo demo --from {record.name}` (same options)', file=sys.stderr)
            return rc
    return 0


def load_results(cfg: DemoConfig, steps: Sequence[Step] = PIPELINE) -> list[tuple[str, str, dict]]:
    """(step, part, metrics) rows from the JSON files the result-writing steps produced."""
    rows = []
    for step in steps:
        path = step.result_path(cfg)
        if path is None or not path.is_file():
            continue
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            print(f'ludo demo: cannot read {path}: {exc}', file=sys.stderr)
            continue
        for part in ('train', 'test'):
            if isinstance(data.get(part), dict):
                rows.append((step.name, part, data[part]))
    return rows


RESULT_COLUMNS = ('return', 'return_ci95', 'recognition_rate', 'distance', 'counted', 'episodes', 'out_of_bounds')


def format_results(rows: Sequence[tuple[str, str, dict]]) -> str:
    """One line per (step, part); a metric the evaluator did not write shows as '-'."""
    def cell(v: object) -> str:
        return f'{v:.4f}' if isinstance(v, float) else ('-' if v is None else str(v))

    table = [('step', 'part', *RESULT_COLUMNS)] + [(name, part, *(cell(m.get(k)) for k in RESULT_COLUMNS))
                                                   for name, part, m in rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
    lines = ['  '.join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
             for r in table]
    lines.insert(1, '-' * len(lines[0]))
    return '\n'.join(lines)


def write_summary(plan: Plan, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    summary = {'config': {k: str(v) if isinstance(v, Path) else v for k, v in asdict(plan.config).items()},
               'steps': [asdict(r) for r in plan.records]}
    path.write_text(json.dumps(summary, indent=2) + '\n')


# ---------------------------------------------------------------------------------------- CLI

def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        'demo', help='run the main job end to end (world, classifier, cache, benchmarks)',
        description='Run the LUDO main job end to end: ' + ' -> '.join(s.name for s in PIPELINE) +
                    '. Every step is a `ludo` command line (see --dry-run). Exits 1 without running '
                    'anything when a step\'s command is not built yet.')
    p.add_argument('--data', type=Path, default=None,
                   help='dataset root; generated there when missing (default: data/ludo-PRESET)')
    p.add_argument('--artifacts', type=Path, default=Path('artifacts'), help='output directory (default: artifacts)')
    p.add_argument('--preset', default='mini', help='world preset for `ludo dataset synth` (tiny, mini, paper; default mini)')
    p.add_argument('--seed', type=int, default=0, help='seed for every step (default 0)')
    p.add_argument('--split', type=int, choices=(1, 2), default=1, help='1: by trial, 2: by region (default 1)')
    p.add_argument('--episodes', type=int, default=300, help='evaluation episodes per part (default 300)')
    p.add_argument('--perception-config', default=None, metavar='NAME',
                   help='named config of `ludo perception train` (default: tiny for --preset tiny, else default)')
    p.add_argument('--from', dest='start', metavar='STEP', choices=[s.name for s in PIPELINE],
                   help='resume at this step (earlier steps are taken as done)')
    p.add_argument('--dry-run', action='store_true', help='print the plan and what is missing; run nothing')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        print(f'ludo demo: --episodes must be >= 1, got {args.episodes}', file=sys.stderr)
        return 2
    data = args.data if args.data is not None else Path('data') / f'ludo-{args.preset}'
    perception_config = args.perception_config or ('tiny' if args.preset == 'tiny' else 'default')
    cfg = DemoConfig(data=data, artifacts=args.artifacts, preset=args.preset, seed=args.seed,
                     split=args.split, episodes=args.episodes, perception_config=perception_config)
    plan = make_plan(cfg, start=args.start)
    print(format_plan(plan))
    print('not part of the demo yet (not built): ' + '; '.join(NOT_BUILT_YET))
    if plan.missing:
        print('\nludo demo: parts not built yet (nothing was run):', file=sys.stderr)
        by_reason: dict[str, list[str]] = {}
        for r in plan.missing:
            by_reason.setdefault(r.reason, []).append(r.name)
        for reason, names in by_reason.items():
            print(f'  - step {", ".join(names)}: {reason}', file=sys.stderr)
        return 1
    if args.dry_run:
        return 0
    t0 = time.monotonic()
    summary = cfg.artifacts / 'demo' / 'summary.json'
    try:
        rc = execute(plan)
    finally:  # also on Ctrl-C: what ran, and how long, is kept
        write_summary(plan, summary)
    rows = load_results(cfg)
    if rows:
        print('\n' + format_results(rows))
    status = 'done' if rc == 0 else 'stopped'
    print(f'\nludo demo: {status} in {time.monotonic() - t0:.1f} s; step log in {summary}')
    return rc
