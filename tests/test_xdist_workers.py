"""The suite's xdist set-up (root conftest.py): a module's tests that share a module-scoped
fixture run on one worker, so the fixture is built once (pytest-xdist 3.8 with pytest 9 ignored
the groups and built such fixtures on both workers); other tests go to either worker."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

PROBE = '''
import json, os
from pathlib import Path

import pytest

OUT = Path(__file__).with_name('ran')


def _record(kind):
    OUT.mkdir(exist_ok=True)
    worker = os.environ.get('PYTEST_XDIST_WORKER', '')
    (OUT / f'{kind}-{os.getpid()}-{len(list(OUT.iterdir()))}').write_text(worker)


@pytest.fixture(scope='module')
def built():
    _record('fixture')
    return 1


@pytest.mark.parametrize('i', range(6))
def test_shares_the_fixture(built, i):
    _record('shared')


@pytest.mark.parametrize('i', range(6))
def test_alone(i):
    _record('alone')
'''


def test_a_module_fixture_is_built_once_and_its_tests_share_one_worker(tmp_path: Path) -> None:
    (tmp_path / 'test_probe.py').write_text(PROBE)
    # only xdist and the root conftest as plugins: the venv's other plugins (hypothesis, ...)
    # made the two workers' start slow under load
    env = {**os.environ, 'PYTHONPATH': str(REPO), 'PYTEST_DISABLE_PLUGIN_AUTOLOAD': '1'}
    proc = subprocess.run(
        [sys.executable, '-m', 'pytest', '-q', '-p', 'xdist', '-n', '2', '--dist', 'loadgroup',
         '-p', 'conftest', '-o', 'addopts=', '--rootdir', str(tmp_path), str(tmp_path)],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    ran: dict[str, list[str]] = {}
    for path in (tmp_path / 'ran').iterdir():
        ran.setdefault(path.name.split('-')[0], []).append(path.read_text())
    assert len(ran['fixture']) == 1, json.dumps(ran)  # built once
    assert len(ran['shared']) == 6 and set(ran['shared']) == set(ran['fixture']), json.dumps(ran)
    assert len(ran['alone']) == 6 and all(w.startswith('gw') for w in ran['alone'])
