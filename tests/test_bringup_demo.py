"""`ludo demo`: the plan, the availability check against the real dispatcher, and execution of
real `ludo` command lines as child processes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from ludo_bringup import demo
from ludo_bringup.demo import DemoConfig, Step
from ludo_policy.learners.config import DEFAULT_METHOD

LUDO = Path(sys.executable).parent / 'ludo'


@pytest.fixture
def cfg(tmp_path: Path) -> DemoConfig:
    return DemoConfig(
        data=tmp_path / 'world',
        artifacts=tmp_path / 'art',
        preset='tiny',
        seed=7,
        split=2,
        episodes=11,
    )


def test_pipeline_is_ordered_as_the_main_job() -> None:
    names = [s.name for s in demo.PIPELINE]
    assert names[:6] == ['synth', 'check', 'perception', 'cache', 'policy', 'run']
    assert {'eval-policy', 'eval-oracle', 'eval-passive', 'eval-random', 'eval-forward'} <= set(
        names
    )
    assert names.index('compare') > max(names.index(demo.eval_step_name(m)) for m in demo.COMPARED)
    assert names[-5:] == ['bag-info', 'export-plan', 'export-wpl', 'export-wpml', 'bag-eval']
    assert len(set(names)) == len(names)


def test_every_step_is_built_and_accepts_its_arguments(cfg: DemoConfig) -> None:
    # the whole plan through the real `ludo` parser: option names, values, choices, types
    plan = demo.make_plan(cfg)
    assert plan.refused == [], [(r.name, r.reason) for r in plan.refused]
    assert [r.status for r in plan.records] == ['planned'] * len(demo.PIPELINE)


def test_run_step_flies_over_mavlink_and_records(cfg: DemoConfig) -> None:
    run = next(s for s in demo.PIPELINE if s.name == 'run').argv(cfg)
    assert run[0] == 'run' and run[run.index('--vehicle') + 1] == 'emulator'
    assert run[run.index('--record') + 1] == str(cfg.artifacts / 'demo' / 'run.mcap')
    assert run[run.index('--policy') + 1] == str(
        cfg.artifacts / 'policy' / 'split2' / f'{DEFAULT_METHOD}-s7'
    )
    bag = next(s for s in demo.PIPELINE if s.name == 'bag-eval').argv(cfg)
    assert bag[:3] == ['bag', 'eval', str(cfg.artifacts / 'demo' / 'run.mcap')]
    exports = [s.argv(cfg) for s in demo.PIPELINE if s.name.startswith('export-')]
    assert [a[a.index('--format') + 1] for a in exports] == ['plan', 'wpl', 'wpml']
    assert all(a[a.index('--episode') + 1] == f'{cfg.artifacts}/demo/run.mcap:0' for a in exports)


def test_wmpl_and_passive_see_the_same_start_views(cfg: DemoConfig) -> None:
    steps = {s.name: s.argv(cfg) for s in demo.PIPELINE}
    for opt in ('--seed', '--episodes', '--split', '--artifacts'):
        assert (
            steps['eval-policy'][steps['eval-policy'].index(opt) + 1]
            == steps['eval-passive'][steps['eval-passive'].index(opt) + 1]
        )
    policy = steps['policy']
    assert policy[policy.index('--config') + 1] == 'demo' and '--resume' in policy


def test_the_learned_method_names_its_run_its_row_and_its_policy(cfg: DemoConfig) -> None:
    """`--method M` trains M, flies that run through the graph and reports it as row M."""
    cfg = DemoConfig(cfg.data, cfg.artifacts, seed=3, method='wmpl+value-fixes+conf')
    steps = {s.name: s.argv(cfg) for s in demo.PIPELINE}
    run = str(cfg.artifacts / 'policy' / 'split1' / 'wmpl+value-fixes+conf-s3')
    train = steps['policy']
    assert train[train.index('--method') + 1] == 'wmpl+value-fixes+conf'
    assert train[train.index('--out') + 1] == run
    assert steps['run'][steps['run'].index('--policy') + 1] == run
    evaluated = steps['eval-policy']
    assert evaluated[evaluated.index('--policy') + 1] == run
    row_json = str(cfg.artifacts / 'eval' / 'split1' / 'wmpl+value-fixes+conf.json')
    assert evaluated[evaluated.index('--json') + 1] == row_json
    compare = steps['compare']
    assert row_json in compare
    assert compare[compare.index('--order') + 1].startswith('wmpl+value-fixes+conf,passive,')
    assert demo.make_plan(cfg).refused == []  # a method `policy train` accepts


def _dry_run(tmp_path: Path) -> subprocess.CompletedProcess:
    """`ludo demo --dry-run` on folders under tmp_path, as a user would type it."""
    return subprocess.run(
        [
            str(LUDO),
            'demo',
            '--dry-run',
            '--data',
            str(tmp_path / 'w'),
            '--artifacts',
            str(tmp_path / 'a'),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_default_method_is_the_default_of_policy_train(
    cfg: DemoConfig, tmp_path: Path
) -> None:
    """Without --method the demo trains, flies and reports `ludo policy train`'s default."""
    from ludo_bringup.cli import build_parser

    args = build_parser('demo').parse_args(['demo', '--dry-run'])
    assert args.method == cfg.method == DEFAULT_METHOD
    train = next(s for s in demo.PIPELINE if s.name == 'policy').argv(cfg)
    assert train[train.index('--method') + 1] == DEFAULT_METHOD
    proc = _dry_run(tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert f'--method {DEFAULT_METHOD} ' in proc.stdout
    assert f'policy/split1/{DEFAULT_METHOD}-s0' in proc.stdout


def test_report_sets_the_learned_policy_beside_the_references(cfg: DemoConfig) -> None:
    """The report (`policy compare`) has the learned row beside passive, confident-stop and
    clear-view, each evaluated by its own step, and says whether the learned row is separated."""
    compare = next(s for s in demo.PIPELINE if s.name == 'compare').argv(cfg)
    order = compare[compare.index('--order') + 1].split(',')
    assert order[:4] == [DEFAULT_METHOD, 'passive', 'confident-stop', 'clear-view']
    names = [s.name for s in demo.PIPELINE]
    for method in ('confident-stop', 'clear-view'):
        assert f'{cfg.artifacts}/eval/split2/{method}.json' in compare
        assert names.index(f'eval-{method}') < names.index('compare')
    assert compare[compare.index('--separation') + 1] == DEFAULT_METHOD
    assert compare[compare.index('--gap') + 1] == DEFAULT_METHOD


def test_option_values_outside_choices_are_refused_by_the_commands_parser(
    cfg: DemoConfig,
) -> None:
    step = Step('p', ('policy', 'train'), ('--config', '{learner_config}'), 'x')
    bad = DemoConfig(cfg.data, cfg.artifacts, learner_config='no-such-budget')
    reason = demo.argument_problem(step, step.argv(bad))
    assert reason is not None and "argument --config: invalid choice: 'no-such-budget'" in reason
    split = Step(
        's',
        ('policy', 'eval'),
        ('--method', 'passive', '--split', '{split}', '--artifacts', 'a'),
        'x',
    )
    # typed choices (int) compare as ints
    assert demo.argument_problem(split, split.argv(cfg)) is None


def test_up_to_date_outputs_skip_their_step(cfg: DemoConfig) -> None:
    import os

    check = demo._up_to_date(('{artifacts}/out.json',), ('{artifacts}/in.bin',))
    cfg.artifacts.mkdir()
    assert check(cfg) is None  # nothing there
    (cfg.artifacts / 'in.bin').write_text('x')
    assert check(cfg) is None  # no output yet
    (cfg.artifacts / 'out.json').write_text('{}')
    os.utime(cfg.artifacts / 'in.bin', (1, 1))
    assert 'up to date' in check(cfg)
    os.utime(cfg.artifacts / 'out.json', (0, 0))  # an input newer than the output: redo
    assert check(cfg) is None


def test_a_policy_run_on_a_rebuilt_cache_is_set_aside_not_resumed(cfg: DemoConfig) -> None:
    """After `cache build` made a new cache (another classifier), `policy train --resume` would
    continue a run on the old one: the demo moves that run aside first (nothing is deleted)."""
    step = next(s for s in demo.PIPELINE if s.name == 'policy')
    run, cache = cfg.path(demo.POLICY_RUN), cfg.path(demo.CACHE_MANIFEST % 'train')
    assert step.prepare(cfg) is None  # nothing there yet
    run.mkdir(parents=True)
    cache.parent.mkdir(parents=True)
    fp = {'classifier': {'sha256': 'aaa', 'path': '/a/classifier.pt'}}
    (run / 'manifest.json').write_text(json.dumps({'train_fingerprint': fp}))
    (run / 'policy.pt').write_text('weights')
    moved = {'classifier': {'sha256': 'aaa', 'path': '/b/classifier.pt'}}
    cache.write_text(json.dumps({'meta': {'fingerprint': moved}}))
    assert step.prepare(cfg) is None and run.is_dir()  # the same cache, copied elsewhere
    cache.write_text(json.dumps({'meta': {'fingerprint': {'classifier': {'sha256': 'bbb'}}}}))
    note = step.prepare(cfg)
    aside = run.with_name(run.name + '.stale-1')
    assert note and 'classifier.sha256' in note and str(aside) in note
    assert not run.exists() and (aside / 'policy.pt').read_text() == 'weights'


def test_up_to_date_inputs_are_files_the_steps_write(cfg: DemoConfig) -> None:
    # the skip checks compare against real output names (a wrong name would never skip)
    from ludo_policy.learners import loop
    from ludo_sim.aod.tables import MANIFEST_NAME

    assert demo.CACHE_MANIFEST.endswith('/' + MANIFEST_NAME)
    assert demo.POLICY_FILE.endswith('/' + loop.POLICY_FILE)


def test_closing_summary_lists_outputs_and_timings(cfg: DemoConfig) -> None:
    plan = demo.make_plan(cfg)
    plan.records[0].status, plan.records[0].seconds = 'ok', 12.5
    (cfg.artifacts / 'demo').mkdir(parents=True)
    (cfg.artifacts / 'demo' / 'run.mcap').write_bytes(b'')
    text = demo.format_closing(plan, cfg.artifacts / 'demo' / 'summary.json')
    assert 'synth' in text and '12.5' in text and 'total' in text
    assert f'recording (MCAP)   {cfg.artifacts}/demo/run.mcap\n' in text
    assert f'{cfg.artifacts}/demo/mission/episode0.kmz  (not written)' in text
    assert f'{cfg.artifacts}/demo/report.md  (not written)' in text


def test_placeholders_are_filled_per_argument(cfg: DemoConfig) -> None:
    synth = demo.PIPELINE[0]
    assert synth.argv(cfg) == [
        'dataset',
        'synth',
        '--out',
        str(cfg.data),
        '--preset',
        'tiny',
        '--seed',
        '7',
    ]
    oracle = next(s for s in demo.PIPELINE if s.name == 'eval-oracle')
    argv = oracle.argv(cfg)
    assert argv[:4] == ['policy', 'eval', '--method', 'oracle']
    assert argv[argv.index('--split') + 1] == '2' and argv[argv.index('--episodes') + 1] == '11'
    assert oracle.result_path(cfg) == cfg.artifacts / 'eval' / 'split2' / 'oracle.json'


def test_path_with_spaces_stays_one_argument(tmp_path: Path) -> None:
    spaced = DemoConfig(data=tmp_path / 'my world', artifacts=tmp_path / 'a b')
    assert str(tmp_path / 'my world') in demo.PIPELINE[1].argv(spaced)


def test_existing_world_is_not_regenerated(cfg: DemoConfig) -> None:
    assert demo.PIPELINE[0].skip_if(cfg) is None
    cfg.data.mkdir()
    assert demo.PIPELINE[0].skip_if(cfg) is None  # an empty directory is not a world
    (cfg.data / 'world.json').write_text('{}')
    assert 'exists' in demo.PIPELINE[0].skip_if(cfg)


# The check is the real parser's: `doctor` as a user would type it.
@pytest.mark.parametrize(
    'step, expected',
    [
        (Step('ok', ('doctor',), ('--json', '{artifacts}/d.json'), 'x'), None),
        (Step('help', ('doctor',), ('--help',), 'x'), None),
        (Step('sub', ('doctor', 'deeper'), (), 'x'), 'unrecognized arguments: deeper'),
        (Step('opt', ('doctor',), ('--no-such-option',), 'x'), 'unrecognized arguments'),
        (
            Step('reg', ('ludo-no-such-command',), (), 'x'),
            "invalid choice: 'ludo-no-such-command'",
        ),
    ],
)
def test_argument_problem_is_the_commands_own_message(step: Step, expected: str | None) -> None:
    reason = demo.argument_problem(step, step.argv(DemoConfig(Path('w'), Path('a'))))
    if expected is None:
        assert reason is None
    else:
        assert reason is not None and reason.startswith('ludo') and expected in reason, reason


def test_plan_marks_skipped_refused_and_planned(cfg: DemoConfig) -> None:
    steps = (
        Step('first', ('doctor',), ('--json', '{artifacts}/x.json'), 'x'),
        Step('gone', ('ludo-no-such-command',), (), 'x'),
        Step('done', ('doctor',), (), 'x', skip_if=lambda c: 'already done'),
    )
    plan = demo.make_plan(cfg, steps)
    assert [r.status for r in plan.records] == ['planned', 'refused', 'skipped']
    assert [r.name for r in plan.refused] == ['gone']
    text = demo.format_plan(plan, steps)
    assert f'ludo doctor --json {cfg.artifacts}/x.json' in text
    assert '[REFUSED: ludo: error: argument COMMAND: invalid choice' in text
    assert '[skip: already done]' in text


def test_from_skips_earlier_steps_and_rejects_unknown_names(cfg: DemoConfig) -> None:
    steps = (Step('a', ('doctor',), (), 'x'), Step('b', ('doctor',), (), 'x'))
    plan = demo.make_plan(cfg, steps, start='b')
    assert [r.status for r in plan.records] == ['skipped', 'planned']
    with pytest.raises(ValueError, match="--from 'zz': no such step"):
        demo.make_plan(cfg, steps, start='zz')


def test_execute_runs_real_commands_and_stops_at_the_first_failure(cfg: DemoConfig) -> None:
    steps = (
        Step('help', ('doctor',), ('--help',), 'x'),
        # a real command whose arguments parse and that then exits 2 (--episodes 0 would be
        # refused by the plan's own parse, before anything runs)
        Step('bad', ('dataset', 'check'), ('--data', '/nonexistent/ludo-world'), 'x'),
        Step('never', ('doctor',), ('--help',), 'x'),
    )
    plan = demo.make_plan(cfg, steps)
    rc = demo.execute(plan)
    assert rc == 2
    assert [(r.status, r.returncode) for r in plan.records] == [
        ('ok', 0),
        ('failed', 2),
        ('planned', None),
    ]
    demo.write_summary(plan, cfg.artifacts / 'demo' / 'summary.json')
    summary = json.loads((cfg.artifacts / 'demo' / 'summary.json').read_text())
    assert summary['config']['seed'] == 7 and [s['status'] for s in summary['steps']] == [
        'ok',
        'failed',
        'planned',
    ]


def test_results_table_reads_eval_json(cfg: DemoConfig) -> None:
    path = cfg.artifacts / 'eval' / 'split2' / 'oracle.json'
    path.parent.mkdir(parents=True)
    metrics = {
        'return': 0.41,
        'recognition_rate': 0.9,
        'distance': 1.5,
        'episodes': 11,
        'out_of_bounds': 0,
    }
    path.write_text(json.dumps({'train': metrics, 'test': dict(metrics, recognition_rate=0.75)}))
    rows = demo.load_results(cfg)
    assert [(name, part) for name, part, _ in rows] == [
        ('eval-oracle', 'train'),
        ('eval-oracle', 'test'),
    ]
    table = demo.format_results(rows)
    assert '0.7500' in table and '0.9000' in table and 'recognition_rate' in table


def test_demo_cli_dry_run_plans_every_step_and_writes_nothing(tmp_path: Path) -> None:
    proc = _dry_run(tmp_path)
    for step in demo.PIPELINE:
        assert f' {step.name} ' in proc.stdout
    assert proc.returncode == 0 and 'REFUSED' not in proc.stdout, proc.stderr
    # a dry run writes nothing
    assert not (tmp_path / 'w').exists() and not (tmp_path / 'a').exists()


def test_named_configs_reach_their_steps(tmp_path: Path) -> None:
    args = ['demo', '--dry-run', '--data', str(tmp_path / 'w'), '--artifacts', str(tmp_path / 'a')]
    proc = subprocess.run([str(LUDO), *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (
        '--preset tiny' in proc.stdout
        and '--config quick' in proc.stdout
        and '--config demo' in proc.stdout
    )
    assert '--episodes 5 ' in proc.stdout  # the recorded run
    proc = subprocess.run(
        [
            str(LUDO),
            *args,
            '--perception-config',
            'tiny',
            '--learner-config',
            'quick',
            '--run-episodes',
            '3',
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert (
        '--config tiny' in proc.stdout
        and '--config quick' in proc.stdout
        and '--episodes 3 ' in proc.stdout
    )
    proc = subprocess.run(
        [str(LUDO), *args, '--learner-config', 'nope'], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2 and "--config: invalid choice: 'nope'" in proc.stderr


@pytest.mark.parametrize(
    'args, code, message',
    [
        (['--from', 'nowhere'], 2, "invalid choice: 'nowhere'"),
        (['--episodes', '0'], 2, "argument --episodes: '0' must be >= 1"),
        (['--run-episodes', '0'], 2, "argument --run-episodes: '0' must be >= 1"),
        (['--perception-time-limit', '0'], 2, "argument --perception-time-limit: '0' must be"),
        (['--dry-run', '--method', 'sb3-dqn'], 2, 'sb3-dqn is a Stable-Baselines3 row'),
        (['--dry-run', '--method', 'no-such'], 2, "argument --method: invalid choice: 'no-such'"),
        (['--dry-run', '--learner-config', 'no-such'], 2, "--config: invalid choice: 'no-such'"),
    ],
)
def test_demo_cli_rejects_bad_options(args: list[str], code: int, message: str) -> None:
    proc = subprocess.run([str(LUDO), 'demo', *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == code and message in proc.stderr, proc.stderr


def test_interrupted_step_is_recorded(cfg: DemoConfig) -> None:
    steps = (
        Step('long', ('doctor',), ('--help',), 'x'),
        Step('after', ('doctor',), ('--help',), 'x'),
    )
    plan = demo.make_plan(cfg, steps)

    def interrupted(_argv):  # what subprocess.call raises when the user presses Ctrl-C
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        demo.execute(plan, runner=interrupted)
    assert [r.status for r in plan.records] == ['interrupted', 'planned']
