"""`ludo run --priority`: the graph's processes get the scheduling priority the OS allows, and a
refusal degrades to the next one with one line, never a failure."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from ludo_bringup import priority
from ludo_bringup.priority import NICE, Priority


@pytest.fixture
def child():
    proc = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(30)'])
    yield proc.pid
    proc.kill()
    proc.wait()


def _refuse(*_args):
    raise PermissionError(1, 'Operation not permitted')


def test_nice_is_applied_to_every_thread(child: int) -> None:
    if os.geteuid() != 0:
        pytest.skip('lowering nice needs root or CAP_SYS_NICE')
    prio = Priority('nice')
    assert prio.apply(child) == 'nice' and prio.note == ''
    for tid in os.listdir(f'/proc/{child}/task'):
        assert os.getpriority(os.PRIO_PROCESS, int(tid)) == NICE


def test_rt_refused_degrades_to_nice_with_one_line(child, monkeypatch) -> None:
    monkeypatch.setattr(priority.os, 'sched_setscheduler', _refuse)
    monkeypatch.setattr(priority.os, 'setpriority', lambda *a: None)
    prio = Priority('rt')
    assert prio.apply(child) == 'nice'
    assert prio.note.startswith('--priority rt not permitted (rt: Operation not permitted')
    assert prio.note.endswith('the graph runs at nice -10 priority')
    assert prio.apply(child) == 'nice'  # the later children: the same, without trying rt again


def test_auto_without_any_privilege_runs_normal(child, monkeypatch) -> None:
    monkeypatch.setattr(priority.os, 'sched_setscheduler', _refuse)
    monkeypatch.setattr(priority.os, 'setpriority', _refuse)
    prio = Priority('auto')
    assert prio.apply(child) == 'normal' and prio.describe() == 'normal'
    assert prio.note.startswith('no scheduling priority permitted') and '\n' not in prio.note


def test_a_process_already_gone_is_not_an_error(monkeypatch) -> None:
    def gone(*_args):
        raise ProcessLookupError(3, 'No such process')

    monkeypatch.setattr(priority.os, 'sched_setscheduler', gone)
    assert Priority('rt').apply(2**22 + 12345) == 'rt'


def test_unknown_request_is_refused() -> None:
    with pytest.raises(ValueError, match="priority 'max'"):
        Priority('max')


@pytest.mark.parametrize(
    'extra, want',
    [
        ([], ('auto', True)),  # lock-step batch run: for the start-up only
        (['--rate', '30'], ('auto', False)),
        (['--vehicle', 'emulator'], ('auto', False)),
        (['--priority', 'rt'], ('rt', False)),
        (['--rate', '30', '--priority', 'normal'], None),
    ],
)
def test_auto_is_real_time_for_paced_and_vehicle_runs(extra, want) -> None:
    from ludo_bringup import cli
    from ludo_bringup.run import graph_priority

    argv = ['run', '--artifacts', 'a', '--method', 'passive', *extra]
    got = graph_priority(cli.build_parser(only='run').parse_args(argv))
    assert ((got.request, got.startup_only) if got is not None else None) == want


def test_restore_returns_every_thread_to_normal(child: int) -> None:
    if os.geteuid() != 0:
        pytest.skip('real-time priority needs root or CAP_SYS_NICE')
    prio = Priority('rt', startup_only=True)
    assert prio.apply(child) == 'rt'
    assert os.sched_getscheduler(child) == os.SCHED_RR
    prio.restore(child)
    for tid in os.listdir(f'/proc/{child}/task'):
        assert os.sched_getscheduler(int(tid)) == os.SCHED_OTHER
        assert os.getpriority(os.PRIO_PROCESS, int(tid)) == 0
