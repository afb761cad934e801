"""``ludo demo``: the main job end to end, as an ordered table of ``ludo ...`` command lines.

Each step is a :class:`Step` row of :data:`PIPELINE`: the ``ludo`` command path, its arguments
(with ``{data}``, ``{artifacts}``, ``{preset}``, ``{seed}``, ``{split}``, ``{episodes}``
placeholders) and an optional reason to skip it. A later issue adds a step by adding one row.

Before anything runs, every step that will run is parsed by the real ``ludo`` parser
(``cli.build_parser``), so an option or value its command refuses (e.g. a named config that
does not exist) stops the demo with that command's own one-line message, exit 2, before any
step starts. Steps run one by one as child ``ludo`` processes (a step's memory goes away with
it, and a crash names the step); the first failing step stops the pipeline.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ludo_msgs_py.cli_types import episodes_int, positive_int
from ludo_policy.learners.config import DEFAULT_METHOD  # torch-free


@dataclass(frozen=True)
class DemoConfig:
    data: Path
    artifacts: Path
    preset: str = 'tiny'
    seed: int = 0
    split: int = 1
    episodes: int = 300
    perception_config: str = 'quick'
    perception_time_limit: int = 300
    learner_config: str = 'demo'
    method: str = DEFAULT_METHOD  # the learned method trained, flown and evaluated
    run_episodes: int = 5

    def values(self) -> dict[str, str]:
        return {
            'data': str(self.data),
            'artifacts': str(self.artifacts),
            'preset': self.preset,
            'seed': str(self.seed),
            'split': str(self.split),
            'episodes': str(self.episodes),
            'perception_config': self.perception_config,
            'perception_time_limit': str(self.perception_time_limit),
            'learner_config': self.learner_config,
            'method': self.method,
            'run_episodes': str(self.run_episodes),
        }

    def path(self, template: str) -> Path:
        return Path(template.format(**self.values()))


def _never(_cfg: DemoConfig) -> str | None:
    return None


def _data_exists(cfg: DemoConfig) -> str | None:
    """Keep a world that is already there (generated earlier, or a real ATRNet-LUDO copy)."""
    if cfg.data.is_dir() and any(cfg.data.iterdir()):
        return f'{cfg.data} exists (delete it to regenerate)'
    return None


@dataclass(frozen=True)
class Step:
    name: str  # id for --from and the summary
    command: tuple[str, ...]  # `ludo` command path, e.g. ('dataset', 'synth')
    args: tuple[str, ...]  # arguments, with {placeholders} from DemoConfig
    what: str  # one line for the plan
    skip_if: Callable[[DemoConfig], str | None] = _never  # returns why the step is not needed
    result: str | None = None  # JSON file the step writes, shown in the final table
    output: str | None = None  # main file or folder the step writes, listed in the closing summary
    # run just before the step executes (never on a dry run); returns a note to print, if any
    prepare: Callable[[DemoConfig], str | None] = _never

    def argv(self, cfg: DemoConfig) -> list[str]:
        values = cfg.values()
        return [*self.command, *(a.format(**values) for a in self.args)]

    def result_path(self, cfg: DemoConfig) -> Path | None:
        return Path(self.result.format(**cfg.values())) if self.result else None

    def output_path(self, cfg: DemoConfig) -> Path | None:
        out = self.output or self.result
        return Path(out.format(**cfg.values())) if out else None


_DS = ('--data', '{data}', '--split', '{split}', '--artifacts', '{artifacts}')
_EVAL = (*_DS, '--episodes', '{episodes}', '--seed', '{seed}', '--json')
_EVAL_JSON = '{artifacts}/eval/split{split}/%s.json'
# Where the demo's own outputs go (the closing summary lists them).
CLASSIFIER = '{artifacts}/perception/split{split}/classifier.pt'
# tables.json: ludo_sim.aod.tables.MANIFEST_NAME
CACHE_MANIFEST = '{artifacts}/cache/split{split}/%s/tables.json'
POLICY_RUN = '{artifacts}/policy/split{split}/{method}-s{seed}'
POLICY_FILE = POLICY_RUN + '/policy.pt'
DEMO_DIR = '{artifacts}/demo'
RUN_MCAP = DEMO_DIR + '/run.mcap'
RUN_JSON = DEMO_DIR + '/run.json'
EVAL_BAG_JSON = DEMO_DIR + '/bag-eval.json'
REPORT = DEMO_DIR + '/report.md'
MISSION = DEMO_DIR + '/mission/episode0.%s'
MISSION_SUFFIX = {'plan': 'plan', 'wpl': 'waypoints', 'wpml': 'kmz'}
# the learned policy's row, named by its method (its eval JSON is METHOD.json)
LEARNED = '{method}'
# rows of the metrics table, in order: the learned policy beside the rows it has to beat
# (passive, confident-stop), the privileged clear-view reference and the bounds
COMPARED = (
    LEARNED,
    'passive',
    'confident-stop',
    'clear-view',
    'oracle',
    'random',
    'forward',
)


def _mtime(path: Path) -> float | None:
    try:
        return path.stat().st_mtime
    except OSError:
        return None


def _up_to_date(
    outputs: Sequence[str], inputs: Sequence[str]
) -> Callable[[DemoConfig], str | None]:
    """skip_if: every output exists and is newer than
    every input (a missing input: run the step)."""

    def check(cfg: DemoConfig) -> str | None:
        outs = [_mtime(cfg.path(o)) for o in outputs]
        ins = [_mtime(cfg.path(i)) for i in inputs]
        if None in outs or None in ins or min(outs) < max(ins, default=0.0):
            return None
        return f'up to date ({", ".join(str(cfg.path(o)) for o in outputs)}; delete to redo)'

    return check


def _set_aside_stale_run(cfg: DemoConfig) -> str | None:
    """A policy run trained on another cache (rebuilt since) must not be resumed: move it aside
    (nothing written is lost) so the step trains anew."""
    run, cache = cfg.path(POLICY_RUN), cfg.path(CACHE_MANIFEST % 'train')
    try:
        theirs = json.loads(cache.read_text()).get('meta', {}).get('fingerprint')
    except (OSError, json.JSONDecodeError, AttributeError):
        return None  # no cache: nothing to compare
    from ludo_policy.run_manifest import cache_differences

    differ = cache_differences(run, theirs)  # [] without a run
    if not differ:
        return None
    n = 1
    while (aside := run.with_name(f'{run.name}.stale-{n}')).exists():
        n += 1
    run.rename(aside)
    return f'{run} was trained on another cache ({", ".join(differ)}); moved to {aside}'


def tables_of_another_world(cfg: DemoConfig) -> str | None:
    """Why the artifacts' existing tables cannot serve ``cfg.data`` (None when they can or there
    are none yet). Checked before any step: otherwise the classifier of the other world would
    be kept (it is newer than this world.json) and its cache rebuilt over, for this world."""
    if not cfg.data.is_dir():
        return None  # the synth step makes it
    from ludo_perception.cache import cache_dir
    from ludo_perception.sources import tables_data_problem
    from ludo_sim.aod.tables import load_tables
    from ludo_sim.artifacts import PARTS

    for part in PARTS:
        where = cache_dir(cfg.artifacts, cfg.split, part)
        try:
            tables = load_tables(cfg.artifacts, cfg.split, part)
        except (OSError, ValueError):
            continue  # none yet, or damaged: the cache step builds them
        problem = tables_data_problem(tables, cfg.data, where)
        if problem:
            return problem
    return None


def eval_step_name(method: str) -> str:
    """The step that evaluates a COMPARED row (the learned one is `eval-policy`)."""
    return 'eval-policy' if method == LEARNED else f'eval-{method}'


def _eval_step(method: str, what: str) -> Step:
    learned = method == LEARNED
    source = ('--policy', POLICY_RUN) if learned else ('--method', method)
    inputs = (CACHE_MANIFEST % 'train', CACHE_MANIFEST % 'test') + (
        (POLICY_FILE,) if learned else ()
    )
    return Step(
        eval_step_name(method),
        ('policy', 'eval'),
        (*source, *_EVAL, _EVAL_JSON % method),
        what,
        skip_if=_up_to_date((_EVAL_JSON % method,), inputs),
        result=_EVAL_JSON % method,
    )


def _export_step(fmt: str) -> Step:
    out = MISSION % MISSION_SUFFIX[fmt]
    return Step(
        f'export-{fmt}',
        ('mission', 'export'),
        ('--episode', RUN_MCAP + ':0', '--data', '{data}', '--format', fmt, '--out', out),
        f'mission export of episode 0 ({fmt})',
        skip_if=_up_to_date((out,), (RUN_MCAP,)),
        output=out,
    )


# The main job, in order. One row per step.
PIPELINE: tuple[Step, ...] = (
    Step(
        'synth',
        ('dataset', 'synth'),
        ('--out', '{data}', '--preset', '{preset}', '--seed', '{seed}'),
        'generate the synthetic world',
        skip_if=_data_exists,
    ),
    Step('check', ('dataset', 'check'), ('--data', '{data}'), 'validate layout and annotations'),
    Step(
        'perception',
        ('perception', 'train'),
        (
            *_DS,
            '--seed',
            '{seed}',
            '--config',
            '{perception_config}',
            '--time-limit',
            '{perception_time_limit}',
        ),
        'train the ResNet18 classifier',
        skip_if=_up_to_date((CLASSIFIER,), ('{data}/world.json',)),
        output=CLASSIFIER,
    ),
    Step(
        'cache',
        ('cache', 'build'),
        _DS,
        'per-view predictions and backbone features (own up-to-date check)',
    ),
    Step(
        'policy',
        ('policy', 'train'),
        (
            '--method',
            '{method}',
            *_DS,
            '--config',
            '{learner_config}',
            '--seed',
            '{seed}',
            '--out',
            POLICY_RUN,
            '--resume',
        ),
        f'train the learned policy, {DEFAULT_METHOD} by default (resumes an interrupted run; '
        'one on another cache is set aside)',
        skip_if=_up_to_date(
            (POLICY_FILE, POLICY_RUN + '/curves.csv'),
            (CACHE_MANIFEST % 'train', CACHE_MANIFEST % 'test'),
        ),
        output=POLICY_RUN,
        prepare=_set_aside_stale_run,
    ),
    Step(
        'run',
        ('run',),
        (
            *_DS,
            '--part',
            'test',
            '--policy',
            POLICY_RUN,
            '--episodes',
            '{run_episodes}',
            '--seed',
            '{seed}',
            '--vehicle',
            'emulator',
            '--record',
            RUN_MCAP,
            '--json',
            RUN_JSON,
        ),
        'fly test episodes through the ROS graph over MAVLink (built-in vehicle), '
        'recorded to MCAP',
        skip_if=_up_to_date((RUN_MCAP, RUN_JSON), (POLICY_FILE,)),
        output=RUN_MCAP,
    ),
    _eval_step(LEARNED, 'benchmark: the trained policy'),
    _eval_step('passive', 'benchmark: passive (stop at once), same start views'),
    _eval_step('confident-stop', 'benchmark: confident-stop (tau tuned on train environments)'),
    _eval_step('clear-view', 'benchmark: clear-view (knows the occlusion labels)'),
    _eval_step('oracle', 'benchmark: oracle upper bound'),
    _eval_step('random', 'benchmark: random moves'),
    _eval_step('forward', 'benchmark: forward (north, 1 unit)'),
    Step(
        'compare',
        ('policy', 'compare'),
        (
            *(_EVAL_JSON % m for m in COMPARED),
            '--order',
            ','.join(COMPARED),
            '--gap',
            LEARNED,
            '--separation',
            LEARNED,
            '--out',
            REPORT,
        ),
        'metrics table: the learned policy against passive and the references, and whether '
        'its test return is separated from passive\'s and confident-stop\'s',
        output=REPORT,
    ),
    Step(
        'bag-info',
        ('bag', 'info'),
        (RUN_MCAP,),
        'topics, counts, episodes and metadata of the recording',
    ),
    _export_step('plan'),
    _export_step('wpl'),
    _export_step('wpml'),
    # last: the check of the recording against the run (a failure still leaves every file above)
    Step(
        'bag-eval',
        ('bag', 'eval'),
        (RUN_MCAP, '--json', EVAL_BAG_JSON),
        'recompute the run\'s metrics from its MCAP and check they agree',
        output=EVAL_BAG_JSON,
    ),
)

# ------------------------------------------------------------------------------ arguments


def argument_problem(step: Step, argv: Sequence[str]) -> str | None:
    """What the real ``ludo`` parser says of a step's filled-in command line (None: accepted).

    Its own message (``ludo policy train: error: argument --config: invalid choice: ...``), read
    from what argparse prints when it refuses, so the demo states no rule of its own."""
    from ludo_bringup import cli
    from ludo_msgs_py.cli_types import inputs_unchecked

    parser = cli.build_parser(only=step.command[0])
    said = io.StringIO()
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(said):
            with inputs_unchecked():  # made by the steps before: checked when the step runs
                parser.parse_args(list(argv))
    except SystemExit as exc:
        if not exc.code:  # --help, --version: accepted
            return None
        lines = said.getvalue().strip().splitlines()
        return lines[-1] if lines else f'`ludo {" ".join(argv)}` is refused'
    return None


# ------------------------------------------------------------------------------------ running


@dataclass
class StepRecord:
    name: str
    argv: list[str]
    status: str  # planned | skipped | refused | ok | failed | interrupted
    reason: str = ''
    returncode: int | None = None
    seconds: float | None = None


@dataclass
class Plan:
    config: DemoConfig
    records: list[StepRecord] = field(default_factory=list)

    @property
    def refused(self) -> list[StepRecord]:
        return [r for r in self.records if r.status == 'refused']


def make_plan(
    cfg: DemoConfig,
    steps: Sequence[Step] = PIPELINE,
    start: str | None = None,
) -> Plan:
    """Decide for each step: skipped (not needed / before --from), refused (its arguments, by
    its command's parser) or planned."""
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
        why = argument_problem(step, argv)
        plan.records.append(
            StepRecord(step.name, argv, 'refused' if why else 'planned', why or '')
        )
    return plan


def format_plan(plan: Plan, steps: Sequence[Step] = PIPELINE) -> str:
    c = plan.config
    lines = [
        f'ludo demo: preset {c.preset}, seed {c.seed}, '
        f'split {c.split}, data {c.data}, artifacts {c.artifacts}'
    ]
    what = {s.name: s.what for s in steps}
    width = max([13, *(len(r.name) for r in plan.records)])
    for n, r in enumerate(plan.records, 1):
        mark = {
            'planned': '',
            'skipped': f'  [skip: {r.reason}]',
            'refused': f'  [REFUSED: {r.reason}]',
        }.get(r.status, '')
        lines.append(f'{n:2d}. {r.name:<{width}} {what.get(r.name, "")}')
        lines.append(f'      ludo {" ".join(r.argv)}{mark}')
    return '\n'.join(lines)


def run_ludo(argv: Sequence[str]) -> int:
    """Run one `ludo` command line as a child process (output streams through)."""
    return subprocess.call([sys.executable, '-m', 'ludo_bringup.cli', *argv])


def execute(
    plan: Plan,
    runner: Callable[[Sequence[str]], int] = run_ludo,
    steps: Sequence[Step] = PIPELINE,
) -> int:
    """Run the planned steps in order; stop at the first failure. Returns the exit code."""
    todo = [r for r in plan.records if r.status == 'planned']
    by_name = {s.name: s for s in steps}
    for n, record in enumerate(todo, 1):
        print(f'\n=== [{n}/{len(todo)}] {record.name}: ludo {" ".join(record.argv)}', flush=True)
        step = by_name.get(record.name)
        note = step.prepare(plan.config) if step is not None else None
        if note:
            print(f'ludo demo: {note}', flush=True)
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
            print(
                f'ludo demo: step {record.name!r} failed (exit {rc}); fix it and resume with '
                f'`ludo demo --from {record.name}` (same options)',
                file=sys.stderr,
            )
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


RESULT_COLUMNS = (
    'return',
    'return_ci95',
    'recognition_rate',
    'distance',
    'counted',
    'episodes',
    'out_of_bounds',
)


def format_results(rows: Sequence[tuple[str, str, dict]]) -> str:
    """One line per (step, part); a metric the evaluator did not write shows as '-'."""

    def cell(v: object) -> str:
        return f'{v:.4f}' if isinstance(v, float) else ('-' if v is None else str(v))

    table = [('step', 'part', *RESULT_COLUMNS)] + [
        (name, part, *(cell(m.get(k)) for k in RESULT_COLUMNS)) for name, part, m in rows
    ]
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
    lines = [
        '  '.join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
        for r in table
    ]
    lines.insert(1, '-' * len(lines[0]))
    return '\n'.join(lines)


def write_summary(plan: Plan, path: Path, steps: Sequence[Step] = PIPELINE) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    outputs = {
        s.name: str(s.output_path(plan.config))
        for s in steps
        if s.output_path(plan.config) is not None
    }
    summary = {
        'config': {
            k: str(v) if isinstance(v, Path) else v for k, v in asdict(plan.config).items()
        },
        'steps': [dict(asdict(r), output=outputs.get(r.name)) for r in plan.records],
    }
    path.write_text(json.dumps(summary, indent=2) + '\n')


def format_closing(plan: Plan, summary: Path, steps: Sequence[Step] = PIPELINE) -> str:
    """Where the recording, the exports and the report are, and how long each stage took."""
    by_name = {s.name: s for s in steps}
    width = max([14, *(len(r.name) for r in plan.records)])
    lines = [f'{"stage":<{width}} status    seconds  output']
    for r in plan.records:
        step = by_name.get(r.name)
        out = step.output_path(plan.config) if step is not None else None
        secs = f'{r.seconds:8.1f}' if r.seconds is not None else '       -'
        note = '' if r.status != 'skipped' else f'  ({r.reason})'
        shown = str(out) if out is not None and out.exists() else ''
        lines.append(f'{r.name:<{width}} {r.status:<9} {secs}  {shown}{note}'.rstrip())
    total = sum(r.seconds or 0.0 for r in plan.records)
    lines.append(f'{"total":<{width}} {"":<9} {total:8.1f}')
    c = plan.config
    found = [
        (label, c.path(t))
        for label, t in (
            ('recording (MCAP)', RUN_MCAP),
            ('run results', RUN_JSON),
            ('bag eval check', EVAL_BAG_JSON),
            ('metrics report', REPORT),
            *((f'mission ({f})', MISSION % MISSION_SUFFIX[f]) for f in MISSION_SUFFIX),
            ('policy run', POLICY_RUN),
            ('step log', str(summary)),
        )
    ]
    lines.append('')
    lines += [
        f'{label:<18} {path}{"" if path.exists() else "  (not written)"}' for label, path in found
    ]
    return '\n'.join(lines)


# ---------------------------------------------------------------------------------------- CLI


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        'demo',
        help='run the main job end to end (world, classifier, cache, benchmarks)',
        description='Run the LUDO main job end to end: '
        + ' -> '.join(s.name for s in PIPELINE)
        + '. Every step is a `ludo` command line (see --dry-run). Exits 2 without running '
        'anything when a step\'s command refuses its arguments (e.g. an unknown named config).',
    )
    _add_world_options(p)
    _add_job_options(p)
    p.set_defaults(func=run)


def _add_world_options(p: argparse.ArgumentParser) -> None:
    """Where the demo works and on what: folders, world, seed, split, episodes."""
    p.add_argument(
        '--data',
        type=Path,
        default=None,
        help='dataset root; generated there when missing (default: data/ludo-PRESET)',
    )
    p.add_argument(
        '--artifacts',
        type=Path,
        default=Path('artifacts'),
        help='output directory (default: artifacts)',
    )
    p.add_argument(
        '--preset',
        default='tiny',
        help='world preset for `ludo dataset synth` (tiny, '
        'mini, paper; default tiny: the demo budget)',
    )
    p.add_argument('--seed', type=int, default=0, help='seed for every step (default 0)')
    p.add_argument(
        '--split',
        type=int,
        choices=(1, 2),
        default=1,
        help='1: by trial, 2: by region (default 1)',
    )
    p.add_argument(
        '--episodes',
        type=episodes_int,
        default=300,
        help='evaluation episodes per part (default 300)',
    )
    p.add_argument(
        '--run-episodes',
        type=episodes_int,
        default=5,
        help='test episodes flown through the ROS graph and recorded (default 5)',
    )


def _add_job_options(p: argparse.ArgumentParser) -> None:
    """How the steps run: the named configs, the method, resuming, the dry run."""
    p.add_argument(
        '--perception-config',
        default='quick',
        metavar='NAME',
        help='named config of `ludo perception train` (default: quick, ~3 min on the mini world; '
        'default: its better, ~11 CPU-min config)',
    )
    p.add_argument(
        '--perception-time-limit',
        type=positive_int,
        default=300,
        metavar='S',
        help='stop classifier training after the epoch that passes S seconds (default 300)',
    )
    p.add_argument(
        '--learner-config',
        default='demo',
        metavar='NAME',
        help='named budget of `ludo policy train` (demo, quick, smoke, paper; default demo)',
    )
    p.add_argument(
        '--method',
        default=DEFAULT_METHOD,
        metavar='NAME',
        help='learned method of `ludo policy train` that the demo trains, flies through the ROS '
        f'graph and evaluates (default {DEFAULT_METHOD}, the default of `ludo policy train`, '
        'not in the paper; the paper\'s methods keep their names, e.g. wmpl for the paper\'s '
        'WMPL; SB3 rows are not served by the policy node)',
    )
    p.add_argument(
        '--from',
        dest='start',
        metavar='STEP',
        choices=[s.name for s in PIPELINE],
        help='resume at this step (earlier steps are taken as done)',
    )
    p.add_argument(
        '--dry-run',
        action='store_true',
        help='print the plan (and a step whose arguments are refused); run nothing',
    )


def run(args: argparse.Namespace) -> int:
    from ludo_policy.methods import SB3_METHODS  # torch-free: the plan starts at once

    if args.method in SB3_METHODS:  # the run step's policy node serves LUDO learners only
        print(
            f'ludo demo: --method {args.method} is a Stable-Baselines3 row, which the policy node '
            f'does not serve; choose a LUDO learner (e.g. {DEFAULT_METHOD}, the default, or wmpl)',
            file=sys.stderr,
        )
        return 2
    data = args.data if args.data is not None else Path('data') / f'ludo-{args.preset}'
    cfg = DemoConfig(
        data=data,
        artifacts=args.artifacts,
        preset=args.preset,
        seed=args.seed,
        split=args.split,
        episodes=args.episodes,
        perception_config=args.perception_config,
        perception_time_limit=args.perception_time_limit,
        learner_config=args.learner_config,
        method=args.method,
        run_episodes=args.run_episodes,
    )
    try:
        problem = tables_of_another_world(cfg)
    except (OSError, ValueError) as exc:
        problem = f'--data {cfg.data}: {exc}'
    if problem:
        print(f'ludo demo: {problem}', file=sys.stderr)
        return 2
    plan = make_plan(cfg, start=args.start)
    print(format_plan(plan))
    if plan.refused:  # a bad --perception-config/--learner-config...: nothing has run yet
        first = plan.refused[0]
        print(f'ludo demo: step {first.name}: {first.reason}', file=sys.stderr)
        return 2
    if args.dry_run:
        return 0
    t0 = time.monotonic()
    summary = cfg.path(DEMO_DIR) / 'summary.json'
    try:
        rc = execute(plan)
    finally:  # also on Ctrl-C: what ran, and how long, is kept
        write_summary(plan, summary)
    rows = load_results(cfg)
    if rows:
        print('\n' + format_results(rows))
    status = 'done' if rc == 0 else 'stopped'
    print(
        f'\nludo demo: {status} in {time.monotonic() - t0:.1f} s\n' + format_closing(plan, summary)
    )
    return rc
