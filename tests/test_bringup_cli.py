"""The `ludo` dispatcher: help lists every command, unknown commands are usage errors, and a
command whose module does not import is shown as unavailable and fails only when invoked."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ludo_bringup import cli

LUDO = Path(sys.executable).parent / 'ludo'


def run_ludo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(LUDO), *args], capture_output=True, text=True, timeout=120)


def test_help_lists_every_command_of_the_table() -> None:
    proc = run_ludo('--help')
    assert proc.returncode == 0, proc.stderr
    for name in cli._command_table():
        assert f'    {name}' in proc.stdout, f'`ludo --help` does not list {name}:\n{proc.stdout}'
    assert {'demo', 'doctor'} <= set(cli._command_table())


def test_every_subcommand_help_renders_its_percent_signs() -> None:
    """argparse %-formats argument help but not descriptions: a '%%' written into a
    description shows as '%%'. Every help page of every command, rendered as a user sees it."""
    import argparse

    def pages(parser: argparse.ArgumentParser, path: str):
        yield path, parser.format_help()
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield from pages(sub, f'{path} {name}')

    rendered = dict(pages(cli.build_parser(), 'ludo'))
    assert 'ludo policy compare' in rendered and len(rendered) > 20
    assert [path for path, text in rendered.items() if '%%' in text] == []


def test_unknown_command_is_a_usage_error() -> None:
    proc = run_ludo('no-such-command')
    assert proc.returncode == 2
    assert 'invalid choice' in proc.stderr and "'no-such-command'" in proc.stderr


def test_builtin_command_help_exits_zero() -> None:
    proc = run_ludo('doctor', '--help')
    assert proc.returncode == 0 and '--json' in proc.stdout


@pytest.fixture
def table_with_broken_command(monkeypatch: pytest.MonkeyPatch) -> None:
    # The dispatcher is what is under test; the entry table is its input.
    table = {
        'broken': 'ludo_no_such_module_xyz:register',
        'doctor': 'ludo_bringup.doctor:register',
    }
    monkeypatch.setattr(cli, '_command_table', lambda: dict(table))


@pytest.mark.usefixtures('table_with_broken_command')
def test_broken_command_is_listed_as_unavailable(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(['--help'])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert 'broken' in out and "(unavailable: No module named 'ludo_no_such_module_xyz')" in out
    assert 'check the installation' in out  # the working command still has its own help line


@pytest.mark.usefixtures('table_with_broken_command')
def test_broken_command_fails_only_when_invoked(capsys: pytest.CaptureFixture) -> None:
    assert cli.main(['broken']) == 1
    err = capsys.readouterr().err
    assert 'ludo broken: cannot load ludo_no_such_module_xyz:register' in err
    assert 'ModuleNotFoundError' in err
    with pytest.raises(SystemExit) as exit_info:  # the other command is untouched
        cli.main(['doctor', '--help'])
    assert exit_info.value.code == 0


@pytest.mark.usefixtures('table_with_broken_command')
def test_only_the_invoked_command_is_imported(monkeypatch: pytest.MonkeyPatch) -> None:
    loaded: list[str] = []
    real_load = cli._load
    monkeypatch.setattr(cli, '_load', lambda target: loaded.append(target) or real_load(target))
    with pytest.raises(SystemExit):
        cli.main(['doctor', '--help'])
    assert loaded == ['ludo_bringup.doctor:register']


def test_no_command_prints_help_and_exits_zero(capsys: pytest.CaptureFixture) -> None:
    assert cli.main([]) == 0
    assert 'usage: ludo' in capsys.readouterr().out


def test_cli_records_which_ros_variables_it_defaulted(monkeypatch: pytest.MonkeyPatch) -> None:
    """`ludo doctor` must see the user's shell, not the defaults the CLI filled in."""
    from ludo_bringup import doctor

    seen: list[tuple[str, ...]] = []

    def record(args) -> int:
        seen.append(args.ros_env_defaulted)
        return 0

    monkeypatch.delenv('RMW_IMPLEMENTATION', raising=False)
    monkeypatch.setattr(cli, '_command_table', lambda: {'doctor': 'ludo_bringup.doctor:register'})
    monkeypatch.setattr(doctor, 'run', record)
    assert cli.main(['doctor']) == 0
    assert seen == [('RMW_IMPLEMENTATION',)]


def test_a_stopped_child_gets_one_sigint_however_often_it_is_interrupted(tmp_path) -> None:
    """``ludo run`` interrupts a whole stop stage, then stops each child: the child must see
    SIGINT once, or its clean-up (the node summary the run reports) is cut short."""
    from ludo_bringup.run import Child, NodeSpec

    script = tmp_path / 'count_sigints.py'
    script.write_text(
        'import signal, sys, time\n'
        'count = 0\n'
        'def on_int(*_):\n'
        '    global count\n'
        '    count += 1\n'
        'signal.signal(signal.SIGINT, on_int)\n'
        'print("ready", flush=True)\n'
        'while count == 0:\n'
        '    time.sleep(0.01)\n'
        'time.sleep(0.5)  # a node writing its summary\n'
        'print(f"sigints {count}", flush=True)\n'
    )
    spec = NodeSpec('counter', 'none', 'none', '', 'test', ros=False)
    child = Child(spec, [sys.executable, str(script)], dict(os.environ), None)
    deadline = time.monotonic() + 20
    while 'ready' not in child.tail and time.monotonic() < deadline:
        time.sleep(0.01)
    child.interrupt()
    child.interrupt()
    assert child.stop(grace=10) == 0
    assert list(child.tail)[-1] == 'sigints 1'
