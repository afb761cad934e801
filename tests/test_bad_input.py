"""Bad input through the real `ludo` CLI, in subprocesses, as a new user would type it (issue 12).
The ordinary mistakes refused while the command line is read run the same ``main`` in-process
(``ludo_in_process``): a new interpreter per case would add only its start-up.

Every case asserts the exit code (2 usage / missing input / unwritable output, 1 problems found,
0 clean), a message naming the file, flag or value, and that nothing already written was damaged
(a digest of the dataset and the artifacts before and after). Worlds are the small hand-made
trees of ``ros2_ws/src/ludo_sim/test/conftest.py`` (3 x 3 x 2 grid), written once per module and
copied where a case damages one.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LUDO = [sys.executable, '-m', 'ludo_bringup.cli']
ENV1 = '1-1-1'


def _fixtures():
    spec = importlib.util.spec_from_file_location(
        'ludo_sim_test_fixtures', REPO / 'ros2_ws/src/ludo_sim/test/conftest.py'
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


make_ludo_tree = _fixtures().make_ludo_tree


def ludo(*args: str | Path, cache: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, 'LUDO_CACHE_DIR': str(cache), 'PYTHONWARNINGS': 'default'}
    return subprocess.run(
        [*LUDO, *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout,
        cwd=cache.parent,
    )


def ludo_in_process(
    *args: str | Path, cache: Path, capsys, monkeypatch
) -> subprocess.CompletedProcess:
    """``ludo(...)``'s command run by ``ludo_bringup.cli.main`` in this process, for the mistakes
    refused while the command line is read: the same parser, checks, message and exit status
    (argparse's SystemExit(2) included), without a new interpreter's start-up for each case."""
    import warnings

    from ludo_bringup.cli import main

    monkeypatch.setenv('LUDO_CACHE_DIR', str(cache))
    monkeypatch.setenv('PYTHONWARNINGS', 'default')
    monkeypatch.chdir(cache.parent)
    monkeypatch.setattr(warnings, 'formatwarning', warnings.formatwarning)  # main() sets it
    capsys.readouterr()
    try:
        code = main([str(a) for a in args])
    except SystemExit as stop:
        code = stop.code
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess([*LUDO, *map(str, args)], code, out, err)


def digest(*roots: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """sha256 of every file under ``roots`` (names in ``skip`` excluded):
    the 'nothing damaged' check."""
    out = {}
    for root in roots:
        for p in sorted(Path(root).rglob('*')):
            if p.is_file() and not any(s in p.as_posix() for s in skip):
                out[p.as_posix()] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def no_traceback(res: subprocess.CompletedProcess) -> None:
    assert 'Traceback' not in res.stderr + res.stdout, res.stderr


@pytest.fixture(scope='module')
def base(tmp_path_factory) -> Path:
    """A clean tree with two trials (split 1: trial 1 trains, trial 2 tests)."""
    return make_ludo_tree(tmp_path_factory.mktemp('bad') / 'tree', trials=(1, 2))


@pytest.fixture
def tree(base: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(base, tmp_path / 'tree'))


@pytest.fixture
def cache(tmp_path: Path) -> Path:
    return tmp_path / 'index-cache'


# ------------------------------------------------------------------------------------ security


class _Boom:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, 'w'))  # runs on unpickling: creates the marker file


@pytest.mark.parametrize('where', ['default', 'explicit'])
def test_a_code_executing_pickle_in_the_index_cache_runs_nothing(
    tree, cache, tmp_path, where
) -> None:
    from ludo_sim.dataset import default_index_cache

    marker = tmp_path / 'pwned'
    os.environ['LUDO_CACHE_DIR'] = str(cache)  # default_index_cache reads it
    try:
        planted = default_index_cache(tree)
    finally:
        del os.environ['LUDO_CACHE_DIR']
    if where == 'explicit':
        planted = tmp_path / 'my-index.pkl'
    planted.parent.mkdir(parents=True, exist_ok=True)
    payload = pickle.dumps({'version': 7, 'x': _Boom(str(marker))})
    planted.write_bytes(payload)
    planted.with_suffix('.pkl').write_bytes(payload)  # the name older versions used
    extra = ('--index-cache', planted) if where == 'explicit' else ()
    before = digest(tree)
    res = ludo('dataset', 'info', '--data', tree, '--no-progress', *extra, cache=cache)
    no_traceback(res)
    assert res.returncode == 0 and not marker.exists(), 'the planted pickle ran'
    assert res.stderr.count('warning: ignoring unreadable index cache') == 1, res.stderr
    planted.write_bytes(payload)  # again, for check
    res = ludo('dataset', 'check', '--data', tree, '--no-progress', *extra, cache=cache)
    assert res.returncode == 0 and not marker.exists() and 'rebuilding it' in res.stderr
    again = ludo('dataset', 'info', '--data', tree, '--no-progress', *extra, cache=cache)
    # rebuilt once
    assert again.returncode == 0 and 'ignoring unreadable index cache' not in again.stderr
    assert not marker.exists() and digest(tree) == before


def test_a_purifier_path_that_is_not_a_purifier_is_refused(tree, cache, tmp_path) -> None:
    out = tmp_path / 'p.png'
    res = ludo(
        'perception',
        'purify-preview',
        '--data',
        tree,
        '--purifier',
        'os:system',
        '--out',
        out,
        cache=cache,
    )
    no_traceback(res)
    assert (
        res.returncode == 2
        and "purifier 'os:system' is a builtin_function_or_method, not a class" in res.stderr
    )
    assert not out.exists()


# ---------------------------------------------------------------------------- silent answers


def test_a_deleted_height_layer_is_reported_and_no_step_invented(tmp_path, cache) -> None:
    root = make_ludo_tree(tmp_path / 'four', zs=(120.0, 150.0, 180.0, 210.0))
    shutil.rmtree(root / '1/1-1/1-1-1/1-1-1-150')
    before = digest(root)
    res = ludo('dataset', 'check', '--data', root, '--no-progress', cache=cache)
    assert res.returncode == 1 and '[grid_gap] .: height layer z=150 missing' in res.stdout, (
        res.stdout
    )
    info = ludo('dataset', 'info', '--data', root, '--no-progress', cache=cache)
    assert info.returncode == 0 and 'z 120, 180, 210 (missing 150)' in info.stdout, info.stdout
    assert 'step 30' not in info.stdout.split('grid')[1].split('\n')[0].split('z ')[1]
    assert digest(root) == before


@pytest.mark.parametrize(
    'field, value',
    [
        ('visible_fraction', '5.0'),
        ('visible_fraction', 'nan'),
        ('uav_lat', 'inf'),
        ('target_lat', '500'),
    ],
)
def test_out_of_range_values_are_named(tree, cache, field, value) -> None:
    xml = next(tree.rglob('cut_datas/index_x_0_y_0_z_120_rav4_scene_1-1-1.xml'))
    xml.write_text(
        re.sub(rf'<{field}>[^<]*</{field}>', f'<{field}>{value}</{field}>', xml.read_text())
    )
    before = digest(tree)
    res = ludo('dataset', 'check', '--data', tree, '--no-progress', cache=cache)
    no_traceback(res)
    assert res.returncode == 1
    line = next(ln for ln in res.stdout.splitlines() if '[out_of_range]' in ln)
    assert xml.name in line and f"field '{field}'" in line and repr(float(value)) in line, line
    assert digest(tree) == before


def test_unreadable_world_json_fails_check(tree, cache) -> None:
    (tree / 'world.json').write_text('{"grid": [')
    res = ludo('dataset', 'check', '--data', tree, '--no-progress', cache=cache)
    assert (
        res.returncode == 1
        and '[malformed] world.json: world manifest cannot be read' in res.stdout
    )


def test_numeric_index_names_are_read(tree, cache) -> None:
    """``485_x_-40_y_0_z_120_rav4_scene_1-1-1.xml``:
    one number per viewpoint, in names and contents."""
    numbers: dict[tuple[str, str, str], int] = {}
    pattern = re.compile(r'index_x_(-?[\d.]+)_y_(-?[\d.]+)_z_')

    def renumber(hdir: str, text: str) -> str:
        return pattern.sub(
            lambda m: (
                f'{485 + numbers.setdefault((hdir, m[1], m[2]), len(numbers))}'
                f'_x_{m[1]}_y_{m[2]}_z_'
            ),
            text,
        )

    for hdir in sorted(tree.glob('*/*/*/*')):
        for path in sorted(hdir.rglob('*')):
            if path.is_file() and path.suffix in ('.xml', '.json', ''):
                path.write_text(renumber(hdir.name, path.read_text()))
            if path.is_file() and path.name.startswith('index_'):
                path.rename(path.with_name(renumber(hdir.name, path.name)))
    assert not list(tree.rglob('index_*')) and list(tree.rglob('485_x_*'))
    res = ludo('dataset', 'check', '--data', tree, '--no-progress', cache=cache)
    assert res.returncode == 0, res.stdout
    assert '72 views indexed' in res.stdout


def test_names_matching_no_rule_are_bad_names_and_nothing_found_says_why(
    tree, cache, tmp_path
) -> None:
    cut = tree / '1/1-1/1-1-1/1-1-1-120/cut_datas'
    (cut / 'notes.txt').write_text('mine')
    res = ludo('dataset', 'check', '--data', tree, '--no-progress', cache=cache)
    assert (
        res.returncode == 1
        and '[bad_name] 1/1-1/1-1-1/1-1-1-120/cut_datas/notes.txt' in res.stdout
    )
    for xml in tree.rglob('cut_datas/*.xml'):
        xml.rename(xml.with_name('slice' + xml.name[len('index') :]))
    res = ludo('dataset', 'info', '--data', tree, '--no-progress', cache=cache)
    no_traceback(res)
    assert res.returncode == 2
    assert (
        '4 height folder(s) and 72 annotation file(s) seen; rejected: 72 bad_name' in res.stderr
    ), res.stderr
    assert (cut / 'notes.txt').read_text() == 'mine'


def test_optional_parts_absent_everywhere_are_one_note(tree, cache) -> None:
    for d in tree.rglob('hw_datas'):
        shutil.rmtree(d)
    res = ludo('dataset', 'check', '--data', tree, '--no-progress', cache=cache)
    assert res.returncode == 0, res.stdout
    assert res.stdout.count('note: no infrared panoramas (hw_datas/) anywhere') == 1


def test_old_worlds_with_masks_in_cut_datas_still_read(tree, cache) -> None:
    assert list(tree.rglob('cut_datas/*.mask.png'))
    res = ludo('dataset', 'check', '--data', tree, '--no-progress', cache=cache)
    assert res.returncode == 0 and '[bad_name]' not in res.stdout, res.stdout


def _umask_022_and_default_sigint() -> None:
    """Child set-up: umask 022, and SIGINT back to its default. A test run started in the
    background by a non-interactive shell inherits SIGINT *ignored*, and Python then installs no
    KeyboardInterrupt handler, so the interrupt under test would never arrive."""
    os.umask(0o022)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
def test_an_interrupted_synth_is_marked_and_check_says_resume(tmp_path, cache) -> None:
    out = tmp_path / 'world'
    env = {**os.environ, 'LUDO_CACHE_DIR': str(cache)}
    proc = subprocess.Popen(
        [
            *LUDO,
            'dataset',
            'synth',
            '--out',
            str(out),
            '--preset',
            'tiny',
            '--threads',
            '2',
            '--no-progress',
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=_umask_022_and_default_sigint,
    )
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and not list(out.rglob('cut_datas/*.xml'))[:1]:
            time.sleep(0.5)
        assert list(out.rglob('cut_datas/*.xml')), 'synth wrote nothing within 240 s'
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130 and 'Traceback' not in err and 'KeyboardInterrupt' not in err, (
        err
    )
    assert err.count('incomplete world') == 1 and '--resume' in err
    assert json.loads((out / 'world.json').read_text())['complete'] is False
    written = [p for p in out.rglob('*') if p.is_file() and p.suffix in ('.xml', '.json', '.png')]
    modes = {oct(p.stat().st_mode & 0o777) for p in written}
    assert written and modes == {'0o644'}, modes  # annotations follow the umask like the images
    res = ludo('dataset', 'check', '--data', out, '--no-progress', '--no-images', cache=cache)
    assert (
        res.returncode == 1
        and '[incomplete] world.json: incomplete world (interrupted?)' in res.stdout
    )
    again = ludo(
        'dataset', 'synth', '--out', out, '--preset', 'tiny', '--no-progress', cache=cache
    )
    assert again.returncode == 2 and '--resume' in again.stderr


# ---------------------------------------------------------------- runaway sizes, bad locations


@pytest.mark.parametrize(
    'argv, message',
    [
        (
            ['dataset', 'stats', '--data', '{tree}', '--out', '{tmp}/s', '--t-max', '1000000'],
            "argument --t-max: '1000000' must be <= 64",
        ),
        (
            ['dataset', 'stats', '--data', '{tree}', '--out', '{tmp}/s', '--max-steps', '100000'],
            "argument --max-steps: '100000' must be <= 64",
        ),
        (
            ['dataset', 'stats', '--data', '{tree}', '--out', '/dev/null/s'],
            "argument --out: '/dev/null/s' cannot be created: /dev/null is not a directory",
        ),
        (
            ['dataset', 'preview', '--data', '{tree}', '--out', 'foo'],
            "argument --out: 'foo' has no image extension; use one of .png, .jpg, .jpeg",
        ),
        (
            ['dataset', 'preview', '--data', '{tree}', '--out', '{tmp}/x.xyz'],
            "has no image extension",
        ),
        (
            ['dataset', 'preview', '--data', '{tree}', '--env', '3-1-2', '--out', '{tmp}/p.png'],
            '--env 3-1-2: not in {tree}; environments: 1-1-1, 1-1-2',
        ),
        (
            ['perception', 'purify-preview', '--data', '{tree}', '--out', 'foo'],
            "argument --out: 'foo' has no image",
        ),
        (
            [
                'perception',
                'purify-preview',
                '--data',
                '{tree}',
                '--count',
                '100000',
                '--out',
                '{tmp}/p.png',
            ],
            "argument --count: '100000' must be <= 256",
        ),
        (
            ['dataset', 'synth', '--out', '/dev/null/w', '--preset', 'tiny'],
            '--out /dev/null/w: /dev/null is not a directory',
        ),
        (
            ['dataset', 'synth', '--out', '{tmp}/w', '--threads', '0'],
            "argument --threads: '0' must be >= 1",
        ),
        (
            ['perception', 'eval', '--data', '{tree}', '--artifacts', '{tmp}/a', '--threads', '0'],
            "argument --threads: '0' must be >= 1",
        ),
        (
            [
                'perception',
                'train',
                '--data',
                '{tree}',
                '--artifacts',
                '{tmp}/a',
                '--threads',
                '0',
            ],
            "argument --threads: '0' must be >= 1",
        ),
        (
            ['perception', 'train', '--data', '{tree}', '--artifacts', '/dev/null/a'],
            "argument --artifacts: '/dev/null/a' cannot be created: /dev/null is not a directory",
        ),
        (
            [
                'perception',
                'train',
                '--data',
                '{tree}',
                '--artifacts',
                '{tmp}/a',
                '--arch',
                'resnet9',
            ],
            "--arch 'resnet9' is unknown; known: resnet18",
        ),
        (
            [
                'cache',
                'build',
                '--data',
                '{tree}',
                '--artifacts',
                '{tmp}/a',
                '--feature-size',
                '100000',
            ],
            "argument --feature-size: '100000' must be <= 1024",
        ),
        (
            ['perception', 'eval', '--data', '{tree}', '--artifacts', '{tmp}/a', '--split', '3'],
            'argument --split: invalid choice: 3 (choose from 1, 2)',
        ),
        (
            ['dataset', 'splits', '--data', '{tree}', '--scheme', 'regions'],
            "argument --scheme: 'regions' is not one of trial, region",
        ),
        (['dataset', 'info'], '--data ROOT is required'),
        (['dataset', 'info', '{tree}', '--data', '{tmp}'], 'give the dataset once'),
    ],
)
def test_ordinary_mistakes_are_one_line_exit_2(
    argv, message, tree, cache, tmp_path, capsys, monkeypatch
) -> None:
    def fill(text: str) -> str:
        return text.replace('{tree}', str(tree)).replace('{tmp}', str(tmp_path))

    before = digest(tree)
    res = ludo_in_process(*[fill(a) for a in argv], cache=cache, capsys=capsys,
                          monkeypatch=monkeypatch)  # fmt: skip
    no_traceback(res)
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert fill(message) in res.stderr, res.stderr
    error_lines = [ln for ln in res.stderr.splitlines() if ln.startswith('ludo')]
    assert len(error_lines) == 1, res.stderr
    assert digest(tree) == before
    assert (
        not (tmp_path / 'a').exists()
        and not (tmp_path / 's').exists()
        and not (tmp_path / 'w').exists()
    )


def test_old_spellings_still_work(tree, cache, tmp_path) -> None:
    assert ludo('dataset', 'info', tree, '--no-progress', cache=cache).returncode == 0
    res = ludo(
        'dataset',
        'splits',
        tree,
        '--scheme',
        'trial',
        '--out',
        tmp_path / 's.json',
        '--no-progress',
        cache=cache,
    )
    assert res.returncode == 0 and 'split 1 (trial)' in res.stdout
    assert json.loads((tmp_path / 's.json').read_text())['train'] == [ENV1]
    res = ludo('dataset', 'info', '--data', tree, '--json', '--no-progress', cache=cache)
    assert res.returncode == 0 and json.loads(res.stdout)['views'] == 72


# ---------------------------------------------------------------- perception and cache recovery


def _cache_build(data: Path, art: Path) -> tuple[str | Path, ...]:
    """`ludo cache build` of ``data`` into ``art``: torch (the engines are test_inference's;
    OpenVINO converts each net), one thread, 32-px features, no purifier."""
    return ('cache', 'build', '--engine', 'torch', '--data', data, '--artifacts', art, '--threads',
            '1', '--feature-size', '32', '--purifier', 'none', '--no-progress')  # fmt: skip


@pytest.fixture(scope='module')
def built(base: Path, tmp_path_factory, ludo_index_cache) -> tuple[Path, Path]:
    """An artifacts folder with an (untrained) classifier and a cache built by the real CLI."""
    from ludo_bringup.cli import main
    from ludo_perception.models import Classifier
    from ludo_sim.artifacts import classifier_path

    art = tmp_path_factory.mktemp('art') / 'art'
    Classifier.create('resnet18', input_size=32).save(classifier_path(art, 1))
    cache = art.parent / 'index-cache'
    # the starting point of the cases below, not one of them: built by the same command, in
    # this process (a subprocess would add only an interpreter and torch starting, ~2.5 s)
    with ludo_index_cache(cache):
        assert main([str(a) for a in _cache_build(base, art)]) == 0
    return art, cache


@pytest.mark.slow
def test_skipped_views_are_said_once_and_strict_fails(built, tree, tmp_path) -> None:
    art = Path(shutil.copytree(built[0], tmp_path / 'art'))
    for n, xml in enumerate(sorted(tree.rglob('cut_datas/*tiger*.xml'))[:3]):
        xml.write_text(xml.read_text()[:100])
    before = digest(tree, art)
    res = ludo(
        'perception',
        'eval',
        '--data',
        tree,
        '--artifacts',
        art,
        '--threads',
        '1',
        '--max-per-level',
        '5',
        '--no-progress',
        cache=built[1],
    )
    assert res.returncode == 0, res.stderr
    assert res.stderr.count('3 bad view file(s) skipped') == 1, res.stderr
    strict = ludo(
        'perception',
        'eval',
        '--data',
        tree,
        '--artifacts',
        art,
        '--threads',
        '1',
        '--strict',
        '--no-progress',
        cache=built[1],
    )
    assert (
        strict.returncode == 1
        and 'refusing with --strict' in strict.stderr
        and '[malformed]' in strict.stderr
    )
    after = digest(tree, art, skip=('eval.json', 'confusion.png'))
    assert after == {
        k: v for k, v in before.items() if 'eval.json' not in k and 'confusion.png' not in k
    }


@pytest.mark.slow
def test_a_truncated_cache_array_is_rebuilt(built, base, tmp_path) -> None:
    art = Path(shutil.copytree(built[0], tmp_path / 'art'))
    feats = art / 'cache/split1/train/features.npy'
    feats.write_bytes(feats.read_bytes()[:-64])
    res = ludo(*_cache_build(base, art), cache=built[1])
    assert res.returncode == 0, res.stderr
    assert 'damaged (features.npy:' in res.stdout and 'truncated' in res.stdout, res.stdout
    assert 'test: up to date' in res.stdout or 'split1/test: up to date' in res.stdout
    from ludo_perception.cache import verify_cache
    from ludo_sim.aod.tables import load_tables

    assert verify_cache(art / 'cache/split1/train') == []
    assert load_tables(art, 1, 'train').features.shape[0] == 2


@pytest.mark.slow
def test_a_copied_artifacts_folder_keeps_its_cache_and_force_rebuilds(
    built, base, tmp_path
) -> None:
    art = Path(shutil.copytree(built[0], tmp_path / 'copied'))
    args = _cache_build(base, art)
    res = ludo(*args, cache=built[1])
    assert res.returncode == 0 and res.stdout.count('up to date') == 2, res.stdout
    res = ludo(*args, '--force', cache=built[1])
    assert res.returncode == 0 and res.stdout.count('rebuilding (--force)') == 2, res.stdout


@pytest.mark.slow
def test_a_second_cache_build_is_refused_while_one_holds_the_lock(built, base, tmp_path) -> None:
    from ludo_perception.cache import BuildLock
    from ludo_sim.artifacts import build_lock_path

    art = Path(shutil.copytree(built[0], tmp_path / 'art'))
    before = digest(art, skip=('.build.lock',))
    with BuildLock(build_lock_path(art), art):
        res = ludo(*_cache_build(base, art), cache=built[1])
    no_traceback(res)
    assert (
        res.returncode == 2 and f'another build holds {art} (pid {os.getpid()})' in res.stderr
    ), res.stderr
    assert digest(art, skip=('.build.lock',)) == before


# ------------------------------------------------- inputs of new
# kinds (issue 23): before any start


def one_error_line(res: subprocess.CompletedProcess, prog: str) -> str:
    """The single ``ludo <prog>: ...`` line of a refused command (no traceback, nothing else)."""
    no_traceback(res)
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith(f'ludo {prog}')]
    assert len(lines) == 1, res.stderr
    return lines[0]


@pytest.fixture(scope='module')
def other_world(tmp_path_factory) -> Path:
    """Another hand-made world whose environment names match ``base``'s (the targets swapped)."""
    return make_ludo_tree(
        tmp_path_factory.mktemp('other') / 'tree', trials=(1, 2), classes=('tiger', 'rav4')
    )


def _run_args(data: Path, art: Path, *extra: str | Path) -> list[str | Path]:
    return ['run', '--data', data, '--artifacts', art, '--split', '1', '--part', 'test',
            '--method', 'passive', '--episodes', '2', '--no-progress', *extra]  # fmt: skip


@pytest.mark.parametrize('how', ['same names, other views', 'a world.json the tables lack'])
def test_ludo_run_refuses_tables_of_another_world_before_anything_starts(
    built, base, other_world, tmp_path, how
) -> None:
    art, cache = built
    data = other_world
    if how == 'a world.json the tables lack':
        data = Path(shutil.copytree(base, tmp_path / 'regenerated'))
        (data / 'world.json').write_text(json.dumps({'preset': 'mine', 'seed': 1}))
    before = digest(art)
    res = ludo(*_run_args(data, art), cache=cache)
    line = one_error_line(res, 'run')
    assert res.returncode == 2, res.stderr
    assert 'started' not in res.stderr and 'serving' not in res.stderr, res.stderr
    assert f'built from {base.resolve()}, not from --data {data}' in line, line
    assert str(art / 'cache/split1/test') in line
    differs = 'world.json differs' if data != other_world else 'views_sha256 differ'
    assert differs in line, line
    assert digest(art) == before


def test_the_check_reads_the_data_not_its_place_and_guards_every_command(
    built, tree, other_world, tmp_path
) -> None:
    art, cache = built
    common = ('--artifacts', art, '--split', '1', '--episodes', '2', '--no-progress')
    moved = ludo('policy', 'eval', '--method', 'passive', '--data', tree, *common, cache=cache)
    assert moved.returncode == 0, moved.stderr  # a moved (copied) dataset is the same data
    wrong = ludo('policy', 'eval', '--method', 'passive', '--data', other_world, *common,
                 cache=cache)  # fmt: skip
    assert wrong.returncode == 2 and f'not from --data {other_world}' in one_error_line(
        wrong, 'policy'
    )
    demo = ludo('demo', '--data', other_world, '--artifacts', art, '--dry-run', cache=cache)
    assert demo.returncode == 2 and f'not from --data {other_world}' in one_error_line(
        demo, 'demo'
    )
    out = tmp_path / 'report'
    bench = ludo('benchmark', '--data', other_world, '--artifacts', art, '--splits', '1',
                 '--out', out, cache=cache)  # fmt: skip
    assert bench.returncode == 2 and f'not from --data {other_world}' in one_error_line(
        bench, 'benchmark'
    )
    assert not out.exists() or not any(out.iterdir())


def _not_checkpoints(tmp_path: Path) -> dict[str, Path]:
    import argparse

    import torch

    files = {'text': tmp_path / 'notes.pt', 'objects': tmp_path / 'objects.pt'}
    files['text'].write_text('not a checkpoint\n')
    torch.save({'args': argparse.Namespace(lr=1)}, files['objects'])  # unpickles Python objects
    files['tensors'] = tmp_path / 'tensors.pt'
    torch.save({'w': torch.zeros(2)}, files['tensors'])
    return files


@pytest.mark.parametrize(
    'kind, why',
    [
        ('text', "not a torch file (it begins b'not '"),
        ('objects', "format None, expected 'ludo-classifier/1'"),  # read as opcodes, not run
        ('tensors', "format None, expected 'ludo-classifier/1'"),
    ],
)
def test_a_classifier_that_is_not_a_checkpoint_is_refused_before_the_graph_starts(
    built, base, tmp_path, kind, why
) -> None:
    art, cache = built
    path = _not_checkpoints(tmp_path)[kind]
    res = ludo(*_run_args(base, art, '--classifier', path), cache=cache)
    line = one_error_line(res, 'run')
    assert res.returncode == 2 and 'started' not in res.stderr, res.stderr
    assert f'classifier checkpoint {path} is not a LUDO classifier checkpoint: {why}' in line, line
    assert 'weights_only' not in res.stderr and 'arbitrary code' not in res.stderr, res.stderr


def test_policy_compare_names_a_file_that_is_not_json(tmp_path, cache) -> None:
    binary = tmp_path / 'model.pt'
    binary.write_bytes(b'PK\x03\x04\xae\x00\xff' * 10)
    listed = tmp_path / 'list.json'
    listed.write_text('[1, 2]')
    for bad in (binary, listed):
        res = ludo('policy', 'compare', bad, cache=cache)
        line = one_error_line(res, 'policy')
        assert res.returncode == 2 and str(bad) in line and 'not a `ludo policy eval` JSON' in line
        assert 'codec' not in line
