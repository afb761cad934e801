"""`ludo benchmark`: suites, cell ids, tables.md, and real runs through the CLI (local pool, Ray).

The end-to-end tests run the command in a subprocess on synthetic tables saved where the
perception cache puts them (the `test_eval_cli.py` pattern), with the `smoke` budget.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from ludo_policy.benchmark import paper_numbers
from ludo_policy.benchmark.cells import FAULT_ENV, CellSpec, canonical_overrides, make_cell_id
from ludo_policy.benchmark.cli import plan
from ludo_policy.benchmark.suites import (
    EXTRA_GROUP,
    SUITES,
    ZETA_VALUES,
    Row,
    parse_row,
    select,
    with_rows,
)
from ludo_policy.benchmark.tables import format_tables
from ludo_policy.learners.config import VARIANTS
from ludo_policy.methods import HEURISTIC_NAMES, LEARNED_NAMES
from ludo_sim.aod.tables import synthetic_tables
from ludo_sim.grid import GridSpec

LUDO = [sys.executable, '-m', 'ludo_bringup.cli']
GRID = GridSpec.regular(5, 5, 3)
BACKBONE = {'name': 'test-trunk', 'sha256': 'ab' * 32, 'dim': 16}
RECORD_FIELDS = {
    'suites',
    'method',
    'overrides',
    'split',
    'seed',
    'stage',
    'return',
    'recognition',
    'strict_recognition',
    'distance',
    'episodes',
    'oob_episodes',
    'wall_s',
    'config_hash',
    'cache_manifest_hash',
    'backbone',
    'package_version',
    'status',
    'error',
    'cell_id',
}


# ---------------------------------------------------------------- suites, cells, tables (fast)


def test_suites_name_registry_methods_on_the_papers_splits():
    for suite in SUITES.values():
        for row in suite.rows:
            assert row.method in HEURISTIC_NAMES or row.method in LEARNED_NAMES
            assert row.kind == ('reference' if row.method in HEURISTIC_NAMES else 'learned')
    t2 = SUITES['table2']
    assert [r.method for r in t2.rows if r.kind == 'learned'] == [
        'map',
        'mtl',
        'ssl-map',
        'ibe-map',
        'wmpl',
        'sb3-dqn',
        'wmpl+fb',
    ]
    assert [r.method for r in t2.rows if r.kind == 'reference'] == [
        'random',
        'forward',
        'passive',
        'confident-stop',
        'clear-view',
        'fitted-q',
        'oracle',
    ]
    assert t2.splits == (1, 2)
    # the paper's rows as the paper has them (labels, no overrides, no group), then ours
    paper = [(r.method, r.label) for r in t2.rows if not r.group]
    assert paper == [
        ('map', 'MAP'),
        ('mtl', 'MTL'),
        ('ssl-map', 'SSL-MAP'),
        ('ibe-map', 'IBE-MAP'),
        ('wmpl', 'WMPL'),
        ('random', 'Random'),
        ('forward', 'Forward'),
    ]
    assert all(not r.overrides for r in t2.rows)
    assert {r.method for r in t2.rows if r.group} == {
        'sb3-dqn',
        'wmpl+fb',
        'passive',
        'confident-stop',
        'clear-view',
        'fitted-q',
        'oracle',
    }
    assert {r.group for r in t2.rows if r.group} == {EXTRA_GROUP}
    assert set(paper_numbers.PAPER['table2']) == {m for m, _ in paper}
    assert [r.method for r in SUITES['table5'].rows] == [
        'map',
        'jepa',
        'ibe-map',
        'jepa-it',
        'aod-jepa',
    ]
    t4 = [r.method for r in SUITES['table4'].rows]
    assert all(m in VARIANTS for m in t4) and {m for m in t4 if m.endswith('+sp')} == {
        f'{m}+sp'
        for m in (
            'contrastive',
            'reward-model',
            'inverse-model',
            'forward-model',
            'predictive-coding',
        )
    }
    assert [dict(r.overrides)['zeta'] for r in SUITES['zeta'].rows] == list(ZETA_VALUES)
    assert [s.name for s in select('all')] == list(SUITES)
    with pytest.raises(ValueError, match='table9'):
        select('table9')


def test_cell_ids_are_readable_and_a_shared_cell_is_planned_once(tmp_path):
    assert make_cell_id('wmpl', (('zeta', '0.5'),), 1, 0) == 'wmpl__zeta=0.5__split1__s0'
    # an override equal to the method's own value is no override: zeta=1.0 is the wmpl cell
    assert canonical_overrides('wmpl', (('zeta', 1.0),), 'quick') == ()
    assert canonical_overrides('wmpl', (('zeta', 3),), 'quick') == (('zeta', '3.0'),)
    with pytest.raises(ValueError, match='unknown field'):
        canonical_overrides('wmpl', (('zetta', 1),), 'quick')
    specs, member = plan(
        select('all'), [], [], 2, 'quick', str(tmp_path), str(tmp_path / 'out'), None, 1
    )
    ids = [s.cell_id for s in specs]
    assert len(ids) == len(set(ids))
    assert member['map__split1__s1'] == ['table2', 'table4', 'table5']
    assert member['wmpl__split1__s0'] == ['table2', 'zeta'] and 'wmpl__zeta=0.3__split1__s0' in ids
    assert 'oracle__split2__s1' in ids and not any(i.startswith('jepa__split2') for i in ids)
    # a registry method a suite does not have becomes a row of its own (learned before references)
    t5 = with_rows(SUITES['table5'], ['map', 'passive', 'wmpl+conf'])
    assert [r.method for r in t5.rows] == [
        'map',
        'jepa',
        'ibe-map',
        'jepa-it',
        'aod-jepa',
        'wmpl+conf',
        'passive',
    ]
    assert t5.rows[-2].group == 'not in the paper' and with_rows(t5, ['map']) == t5
    t5_cells, _ = plan(
        [t5], ['map', 'passive', 'wmpl+conf'], [], 1, 'quick', 'ART', 'OUT', None, 1
    )
    assert [s.cell_id for s in t5_cells] == [
        'map__split1__s0',
        'wmpl+conf__split1__s0',
        'passive__split1__s0',
    ]
    only, _ = plan(select('table2'), ['wmpl', 'oracle'], [1], 1, 'quick', 'ART', 'OUT', None, 1)
    assert [s.cell_id for s in only] == ['wmpl__split1__s0', 'oracle__split1__s0']


def test_table2s_new_rows_leave_the_existing_cells_as_they_were():
    """wmpl+fb (learned, per seed) and fitted-q are cells of their own; every cell of the rows
    that were there before keeps its id and its config hash (a finished one stays finished), and
    `--methods wmpl+fb` (how the row was run before it was a suite row) names the same cells."""
    t2 = SUITES['table2']
    new = {'wmpl+fb', 'fitted-q'}
    before = dataclasses.replace(t2, rows=tuple(r for r in t2.rows if r.method not in new))

    def planned(suite, methods=()):
        specs, _ = plan([suite], list(methods), [], 2, 'quick', 'ART', 'OUT', None, 1)
        return {s.cell_id: s for s in specs}

    now, then = planned(t2), planned(before)
    added = sorted(set(now) - set(then))
    assert added == sorted(f'{m}__split{k}__s{s}' for m in new for k in (1, 2) for s in (0, 1))
    assert all(now[c] == then[c] and now[c].config_hash() == then[c].config_hash() for c in then)
    assert now['wmpl+fb__split1__s0'].kind == 'learned'
    assert now['fitted-q__split2__s1'].kind == 'reference'
    assert now['wmpl+fb__split2__s1'].learner_config().seed == 1  # trained per seed
    extra = planned(with_rows(before, ['wmpl+fb', 'fitted-q']), ['wmpl+fb', 'fitted-q'])
    assert extra == {c: now[c] for c in added}


def test_methods_with_overrides_are_rows_of_their_own():
    """`--methods NAME[field=value][field=value]`: the row describe() prints, beside the
    paper's rows; a bare name keeps every row of its method."""
    clean = 'wmpl+value-fixes+conf[mc_mix=0.5][val_fraction=0.2]'
    row = parse_row(clean)
    assert row == Row(
        'wmpl+value-fixes+conf',
        (('mc_mix', '0.5'), ('val_fraction', '0.2')),
        group='not in the paper',
    )
    assert row.name == 'wmpl+value-fixes+conf mc_mix=0.5 val_fraction=0.2'
    for bad in ('wmpl[zeta]', 'wmpl[zeta=0.3', 'wmpl[zeta=0.3]x', 'wmpl[=1]', '[zeta=1]'):
        with pytest.raises(ValueError, match='NAME\\[field=value\\]|no method name'):
            parse_row(bad)
    zeta = SUITES['zeta']
    assert with_rows(zeta, ['wmpl[zeta=0.3]', 'wmpl']) == zeta  # typed 0.3 is text '0.3'
    table2 = with_rows(SUITES['table2'], [clean, 'wmpl[zeta=0.3]', 'wmpl+conf'])
    extra = [r for r in table2.rows if r not in SUITES['table2'].rows]
    assert {r.group for r in extra} == {'not in the paper'}
    assert [(r.method, r.overrides) for r in extra] == [
        (row.method, row.overrides),
        ('wmpl', (('zeta', '0.3'),)),
        ('wmpl+conf', ()),
    ]

    def cells(suites, methods):
        specs, _ = plan(suites, methods, [1], 1, 'quick', 'ART', 'OUT', None, 1)
        return [s.cell_id for s in specs]

    assert cells([zeta], ['wmpl[zeta=0.3]']) == ['wmpl__zeta=0.3__split1__s0']
    assert cells([zeta], ['wmpl[zeta=1.0]']) == ['wmpl__split1__s0']  # zeta=1.0 is wmpl
    assert len(cells([zeta], ['wmpl'])) == len(ZETA_VALUES)
    assert cells([table2], [clean, 'passive']) == [
        'wmpl+value-fixes+conf__mc_mix=0.5__val_fraction=0.2__split1__s0',
        'passive__split1__s0',
    ]


def test_config_hash_covers_what_decides_the_numbers_and_not_the_threads():
    def spec(method='wmpl', overrides=(), seed=0, config='quick', threads=1):
        return CellSpec(method, overrides, 1, seed, config, 'ART', 'OUT', None, threads)

    base = spec().config_hash()
    assert spec(threads=4).config_hash() == base
    assert (
        len(
            {
                base,
                spec(overrides=(('zeta', '0.5'),)).config_hash(),
                spec(seed=1).config_hash(),
                spec(config='smoke').config_hash(),
                spec(method='aod-jepa').config_hash(),
            }
        )
        == 5
    )
    # references: the evaluation settings of the budget (episodes, seed, T_max, A, ...)
    assert spec('oracle').config_payload()['evaluation'] == {
        'episodes': 1000,
        'seed': 10_000,
        'env': spec().config_payload()['evaluation']['env'],
    }
    assert spec('oracle', seed=1).config_hash() != spec('oracle').config_hash()


def test_paper_numbers_are_the_papers_tables():
    p = paper_numbers.paper_numbers
    assert p('table2', 'wmpl', 2, 'test') == (0.057, 0.592, 3.342)
    assert p('table2', 'forward', 2, 'train') == (-0.09, 0.460, 3.590)
    assert p('table2', 'oracle', 1, 'test') is None and p('table2', 'sb3-dqn', 1, 'test') is None
    assert (
        p('table4', 'inverse-model', 1, 'test') == (-0.037, 0.536, 5.726)
        and p('table4', 'map', 1, 'train') is None
    )
    assert p('table5', 'jepa', 1, 'train') == (0.189, 0.750, 3.098)
    # the same paper row in two tables has the same numbers
    assert (
        p('table4', 'aod-jepa', 1, 'test')
        == p('table5', 'aod-jepa', 1, 'test')
        == p('table2', 'wmpl', 1, 'test')
    )
    for suite, rows in paper_numbers.PAPER.items():
        assert set(rows) <= set(SUITES[suite].methods())


def _record(method, seed, stage, ret, status='ok', split=1, **extra):
    return {
        'method': method,
        'overrides': {},
        'split': split,
        'seed': seed,
        'stage': stage,
        'return': ret,
        'recognition': 0.5,
        'strict_recognition': 0.4,
        'distance': 2.0,
        'episodes': 40,
        'oob_episodes': 1,
        'status': status,
        'error': None if status == 'ok' else 'boom',
        'config': 'smoke',
        'cell_id': f'{method}__split{split}__s{seed}',
        **extra,
    }


def test_tables_bold_the_best_learned_row_and_keep_references_below():
    records = [
        _record(m, s, stage, r + 0.01 * s)
        for m, r in (
            ('map', 0.1),
            ('wmpl', 0.2),
            ('wmpl+fb', 0.15),
            ('random', -0.1),
            ('oracle', 0.9),
            ('fitted-q', 0.12),
        )
        for s in (0, 1)
        for stage in ('train', 'test')
    ]
    records += [
        {
            **_record('mtl', 0, stage, None, status='failed'),
            'recognition': None,
            'strict_recognition': None,
            'distance': None,
        }
        for stage in ('train', 'test')
    ]
    text = format_tables(records, [SUITES['table2']])
    lines = text.splitlines()
    wmpl = next(x for x in lines if x.startswith('| WMPL (wmpl)'))
    assert wmpl.split(' | ')[1:3] == ['2', '**0.205 ± 0.064**']  # mean, Student-t CI over 2 seeds
    assert '**' not in next(x for x in lines if x.startswith('| MAP (map)')).split(' | ')[2]
    oracle = next(x for x in lines if x.startswith('| oracle'))
    assert '0.905' in oracle and '**' not in oracle  # references are never bold
    # the paper's rows first, then ours below a "not in the paper" separator (learned and
    # references apart); wmpl+fb competes for bold with the paper's rows
    order = [
        next(n for n, x in enumerate(lines) if x.startswith(f'| {start}'))
        for start in (
            'MAP (map)',
            'WMPL (wmpl)',
            '*not in the paper*',
            'wmpl+fb',
            '*reference rows*',
            'Random (random)',
            '*reference rows, not in the paper*',
            'fitted-q',
            'oracle',
        )
    ]
    assert order == sorted(order)
    fb = next(x for x in lines if x.startswith('| wmpl+fb'))
    assert fb.split(' | ')[2] == '0.155 ± 0.064' and fb.split(' | ')[-1] == '- |'
    assert '-0.115 | 0.429 | 6.252' in next(x for x in lines if x.startswith('| Random'))
    assert '| MTL (mtl) | 0/1 | failed |' in text and '`mtl__split1__s0`: boom' in text
    assert '0.155 | 0.703 | 2.894' in wmpl  # the paper's split 1 train row
    assert 'split 2' not in text  # no record there
    assert format_tables(records, [SUITES['table2']]) == text


def test_table4_bolds_each_row_group_and_shows_only_the_papers_test_columns():
    records = [
        _record(m, 0, stage, r)
        for m, r in (('map', 0.1), ('jepa', 0.2), ('ibe-map', 0.05), ('aod-jepa', 0.01))
        for stage in ('train', 'test')
    ]
    lines = format_tables(records, [SUITES['table4']]).splitlines()
    head = next(x for x in lines if x.startswith('| method'))
    assert 'paper real-data test return' in head and 'paper real-data train' not in head

    def row(name):
        return next(x for x in lines if x.startswith(f'| {name}')).split(' | ')

    assert row('AOD-JEPA (jepa)')[2] == '**0.200**' and row('MAP (ibe-map)')[2] == '**0.050**'
    assert row('MAP (map)')[2] == '0.100' and row('AOD-JEPA (aod-jepa)')[2] == '0.010'
    assert lines.index(head) < lines.index(next(x for x in lines if x.startswith('| *w/ SP*')))


# ---------------------------------------------------------------- real runs through the CLI (slow)


@pytest.fixture(scope='module')
def artifacts(tmp_path_factory):
    art = tmp_path_factory.mktemp('art')
    for seed, part in enumerate(('train', 'test')):
        tables = synthetic_tables(
            GRID, 6 if part == 'train' else 4, seed=seed, feature_dim=16, purified=True
        )
        tables.meta['fingerprint'] = {'backbone': BACKBONE}
        tables.save(art / 'cache' / 'split1' / part)
    return art


def test_a_cell_from_before_a_new_learner_field_is_still_finished(artifacts, tmp_path):
    """LearnerConfig gains switches (off by default); a cell whose run predates one keeps its
    numbers (its config.json lacks the field), one that differs in a real field runs again."""
    from ludo_policy.benchmark.cells import cell_meta, read_finished

    spec = CellSpec('wmpl', (), 1, 0, 'smoke', str(artifacts), str(tmp_path), None, 1)
    meta = cell_meta(spec)
    (spec.directory / 'run').mkdir(parents=True)
    records = [{'stage': 'test', 'return': 0.1}]
    payload = {**meta, 'config_hash': 'f' * 64, 'records': records}  # hashed before the field
    (spec.directory / 'cell.json').write_text(json.dumps(payload))
    saved = spec.learner_config().to_dict()
    del saved['stop_counterfactuals']  # the run predates this switch
    saved['threads'] = 2  # how it ran, not what it computed
    (spec.directory / 'run' / 'config.json').write_text(json.dumps(saved))
    assert read_finished(spec, meta) == records
    (spec.directory / 'run' / 'config.json').write_text(json.dumps({**saved, 'lr': 0.1}))
    assert read_finished(spec, meta) is None
    (spec.directory / 'run' / 'config.json').unlink()
    assert read_finished(spec, meta) is None
    reference = CellSpec('passive', (), 1, 0, 'smoke', str(artifacts), str(tmp_path), None, 1)
    reference.directory.mkdir(parents=True)
    (reference.directory / 'cell.json').write_text(json.dumps(payload))
    assert read_finished(reference, cell_meta(reference)) is None  # references: hash only


def _command(artifacts, out, *extra):
    """`ludo benchmark` of table2, split 1, one seed, the smoke budget, no bar."""
    options = '--suite table2 --config smoke --seeds 1 --splits 1 --no-progress'.split()
    return [*LUDO, 'benchmark', *options, '--artifacts', str(artifacts), '--out', str(out), *extra]


def _loopback_only(command: list[str]) -> list[str]:
    """``command`` in a private network namespace whose only interface is loopback.

    A local Ray (2.60) binds its GCS, raylet and workers on every interface whatever
    ``_node_ip_address`` says; tests may only listen on 127.0.0.1. Inside the namespace there is
    nothing else to listen on (and Ray then binds 127.0.0.1 itself)."""
    wrapper = ['unshare', '-rn', 'sh', '-c', 'ip link set lo up && exec "$@"', 'sh']
    probe = subprocess.run([*wrapper, 'true'], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f'no private network namespace here ({probe.stderr.strip()[:200]})')
    return [*wrapper, *command]


def _benchmark(artifacts, out, *extra, env=None, timeout=240, loopback_only=False):
    command = _command(artifacts, out, *extra)
    return subprocess.run(
        _loopback_only(command) if loopback_only else command,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def _records(out):
    return json.loads((out / 'results.json').read_text())['records']


@pytest.fixture(scope='module')
def local_run(artifacts, tmp_path_factory):
    out = tmp_path_factory.mktemp('report')
    started = time.perf_counter()
    # one worker process runs both cells (two slots side by side: the crash and Ctrl-C tests)
    proc = _benchmark(artifacts, out, '--methods', 'map,passive', '--workers', '1')
    return out, proc, time.perf_counter() - started


@pytest.mark.slow
def test_benchmark_writes_records_tables_and_figures(local_run):
    out, proc, _ = local_run
    assert proc.returncode == 0, proc.stderr
    records = _records(out)
    assert [(r['cell_id'], r['stage']) for r in records] == [
        ('map__split1__s0', 'train'),
        ('map__split1__s0', 'test'),
        ('passive__split1__s0', 'train'),
        ('passive__split1__s0', 'test'),
    ]
    for r in records:
        assert RECORD_FIELDS <= set(r) and r['status'] == 'ok' and r['error'] is None
        assert (
            r['suites'] == ['table2']
            and r['episodes'] == 40
            and r['backbone'] == 'test-trunk:abababababab'
        )
        # return/recognition exclude out-of-bounds episodes (smoke policies may leave the grid)
        assert r['return'] is None or 0 <= r['strict_recognition'] <= r['recognition'] <= 1
        assert isinstance(r['strict_recognition'], float) and r['oob_episodes'] <= r['episodes']
        assert len(r['config_hash']) == len(r['cache_manifest_hash']) == 64
    evaluation = json.loads((out / 'cells' / 'map__split1__s0' / 'eval.json').read_text())
    assert (
        evaluation['test']['return'] == records[1]['return']
        and len(evaluation['test']['records']) == 40
    )
    assert evaluation['config']['seed'] == 10_000 and 'records' not in evaluation['train']
    # the same evaluation seed for every method: the same start views
    passive = json.loads((out / 'cells' / 'passive__split1__s0' / 'eval.json').read_text())
    assert [e['start_view'] for e in passive['test']['records']] == [
        e['start_view'] for e in evaluation['test']['records']
    ]
    assert (out / 'cells' / 'map__split1__s0' / 'run' / 'policy.pt').is_file()
    tables = (out / 'tables.md').read_text()
    assert (
        '| MAP (map) | 1 | **' in tables
        and '| passive | 1 |' in tables
        and 'paper real-data test return' in tables
    )
    assert (out / 'figures' / 'curves_table2_split1.png').stat().st_size > 0
    # the report page's recognition / distance figure, beside tables.md
    assert (out / 'recognition_distance_table2.png').stat().st_size > 0
    assert 'src="recognition_distance_table2.png"' in (out / 'index.html').read_text()


@pytest.mark.slow
def test_rerun_is_a_no_op_with_identical_files(artifacts, local_run):
    out, first, _ = local_run
    assert first.returncode == 0, first.stderr
    before = {name: (out / name).read_bytes() for name in ('results.json', 'tables.md')}
    cell_file = out / 'cells' / 'map__split1__s0' / 'cell.json'
    stamp = cell_file.stat().st_mtime_ns
    proc = _benchmark(artifacts, out, '--methods', 'map,passive')
    assert proc.returncode == 0, proc.stderr
    assert '2 of 2 cells already finished' in proc.stdout
    assert {name: (out / name).read_bytes() for name in before} == before
    assert cell_file.stat().st_mtime_ns == stamp


@pytest.mark.slow
def test_a_crashing_cell_is_retried_once_then_reported_while_the_others_land(artifacts, tmp_path):
    out = tmp_path / 'report'
    # real failures inside the workers: one raises, one kills its worker process
    proc = _benchmark(
        artifacts,
        out,
        '--methods',
        'random,forward,passive',
        '--workers',
        '2',
        env={FAULT_ENV: 'passive__*=exit,random__*=raise'},
    )
    assert proc.returncode == 1
    assert '2 of 3 cells failed' in proc.stderr and 'passive__split1__s0' in proc.stderr
    assert 'Traceback' not in proc.stderr
    by_cell = {r['cell_id']: r for r in _records(out)}
    assert by_cell['forward__split1__s0']['status'] == 'ok'
    assert by_cell['passive__split1__s0']['status'] == 'failed'
    assert 'worker process died (exit code 70)' in by_cell['passive__split1__s0']['error']
    assert 'injected failure' in by_cell['random__split1__s0']['error']
    assert by_cell['random__split1__s0']['return'] is None
    for cell in ('passive__split1__s0', 'random__split1__s0'):  # tried twice, never finished
        assert (out / 'cells' / cell / 'error.txt').read_text().count('--- attempt') == 2
        assert not (out / 'cells' / cell / 'cell.json').exists()
    assert '## Failed cells' in (out / 'tables.md').read_text()
    # without the fault the failed cells run; the finished one is skipped (one worker runs both:
    # two slots here would only start one more worker process)
    again = _benchmark(artifacts, out, '--methods', 'random,forward,passive', '--workers', '1')
    assert again.returncode == 0, again.stderr
    assert '1 of 3 cells already finished' in again.stdout
    assert {r['status'] for r in _records(out)} == {'ok'}


@pytest.mark.slow
def test_ctrl_c_stops_the_workers_and_keeps_the_finished_cells(artifacts, tmp_path):
    out = tmp_path / 'report'
    args = _command(artifacts, out, '--methods', 'forward,passive', '--workers', '2')
    proc = subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, FAULT_ENV: 'passive__*=hang'},
        # a test run started in the background by a non-interactive shell inherits SIGINT
        # ignored, and Python then installs no KeyboardInterrupt handler: give it back
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        start_new_session=True,  # its own process group: a failed test kills all of it below
    )
    try:
        finished = out / 'cells' / 'forward__split1__s0' / 'cell.json'
        deadline = time.monotonic() + 120
        while not finished.is_file() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        assert finished.is_file(), proc.communicate(timeout=30)
        workers = subprocess.run(
            ['pgrep', '-P', str(proc.pid)], capture_output=True, text=True
        ).stdout.split()
        proc.send_signal(signal.SIGINT)  # the parent only: it has to stop its workers itself
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 130 and 'interrupted' in err and 'Traceback' not in err
        assert [r['cell_id'] for r in _records(out)] == ['forward__split1__s0'] * 2
        assert not (out / 'cells' / 'passive__split1__s0' / 'cell.json').exists()
        time.sleep(1)
        alive = [
            pid
            for pid in workers
            if os.path.exists(f'/proc/{pid}')
            and open(f'/proc/{pid}/stat').read().split()[2] != 'Z'
        ]
        assert alive == []  # checked before the clean-up below, which would hide them
    finally:
        try:  # whatever happened, leave no benchmark or worker behind
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=10)


@pytest.mark.slow
def test_ray_local_gives_the_local_pools_records(artifacts, local_run, tmp_path):
    pytest.importorskip('ray')
    out, first, _ = local_run
    assert first.returncode == 0, first.stderr
    proc = _benchmark(
        artifacts,
        tmp_path / 'ray',
        *('--methods', 'map,passive', '--ray', 'local', '--workers', '2'),
        loopback_only=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert 'on Ray (local)' in proc.stdout

    def strip(records):
        return [{k: v for k, v in r.items() if k != 'wall_s'} for r in records]

    assert strip(_records(tmp_path / 'ray')) == strip(_records(out))


def test_bad_arguments_are_one_line_and_exit_2(artifacts, tmp_path, capsys):
    from ludo_bringup.cli import main

    base = [
        'benchmark',
        '--artifacts',
        str(artifacts),
        '--config',
        'smoke',
        '--out',
        str(tmp_path / 'r'),
        '--no-progress',
    ]
    assert main([*base, '--methods', 'wmpl,nope']) == 2
    assert (
        '--methods wmpl,nope: nope is not a method of ludo_policy.methods'
        in capsys.readouterr().err
    )
    for methods, message in (
        ('wmpl[zetta=1]', 'wmpl: zetta=1: unknown field'),
        ('passive[t_max=3]', 'passive: method \'passive\' is a reference policy'),
        ('wmpl[zeta=0.3', 'NAME[field=value][field=value]'),
    ):
        assert main([*base, '--methods', methods]) == 2
        err = capsys.readouterr().err
        assert f'--methods {methods}: ' in err and message in err, err
    assert main([*base, '--suite', 'table5', '--splits', '2']) == 2
    assert '--splits 2: suite table5 has splits 1' in capsys.readouterr().err
    world = tmp_path / 'world'  # --data must exist (checked while parsing)
    world.mkdir()
    assert main([*base, '--splits', '2', '--data', str(world)]) == 2  # no split-2 cache here
    err = capsys.readouterr().err
    assert (
        f'ludo cache build --data {world} --split 2' in err and len(err.strip().splitlines()) == 1
    )
    with pytest.raises(SystemExit) as stop:
        main(['benchmark', '--help'])
    text = capsys.readouterr().out
    assert stop.value.code == 0 and '--ray ADDRESS|local' in text
    assert (
        'table5  splits 1: map, jepa, ibe-map, jepa-it, aod-jepa' in text
        and 'wmpl[zeta=0.3]' in text
    )
    with pytest.raises(SystemExit) as stop:
        main([*base, '--seeds', '0'])
    assert stop.value.code == 2 and "--seeds: '0' must be >= 1" in capsys.readouterr().err
