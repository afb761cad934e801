"""argparse value types shared by the ``ludo`` subcommands (one place for the wording).

A bad value is refused while the command line is parsed, before any work starts, with argparse's
one-line ``argument --flag: ...`` message and exit code 2. Output locations are checked the same
way (the nearest existing folder must be a writable directory), so a long job never fails at
its end because its output cannot be written.

One type per kind: integers (``int_at_least``), finite floats (``float_in``: NaN and infinity are
refused everywhere), output directories and files, inputs that must exist (``input_path``:
``dataset_root`` for ``--data``, ``policy_run`` for ``--policy``). The shared options' bounds
live here too (``MAX_THREADS``, ``MAX_EPISODES``, ``MAX_T_MAX``, ``MAX_RANGE``), and the README's
vocabulary table names these types; ``tests/test_cli_vocabulary.py`` holds every subcommand to
it. Every ``--config`` is ``add_config``'s: budget names of ``BUDGETS``, one meaning in every
command. Errors found after parsing go through ``fail`` (one ``ludo <command>: ...`` line, then
the exit code).
"""

from __future__ import annotations

import argparse
import contextlib
import contextvars
import math
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TextIO


def int_at_least(minimum: int, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse ``type`` accepting integers in
    ``minimum..maximum`` with a message naming the value."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f'{text!r} must be >= {minimum}')
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f'{text!r} must be <= {maximum}')
        return value

    # argparse names the type in "invalid ... value" errors
    parse.__name__ = f'int>={minimum}' if maximum is None else f'int {minimum}..{maximum}'
    return parse


positive_int = int_at_least(1)
non_negative_int = int_at_least(0)
# torch threads / worker processes: more than this is a typo, not a machine
MAX_THREADS = 256
threads_int = int_at_least(1, MAX_THREADS)
# Size bounds of the episode options (a T_max or A beyond these is a typo on an 11 x 11 x 5
# grid, and the oracle's tables grow with T_max x environments x views).
MAX_EPISODES = 1_000_000
MAX_T_MAX = 64
MAX_RANGE = 16
episodes_int = int_at_least(1, MAX_EPISODES)
t_max_int = int_at_least(1, MAX_T_MAX)
max_range_int = int_at_least(1, MAX_RANGE)

# Exit codes of every command: 2 = usage error, missing input, unwritable output (nothing was
# done); 1 = the command ran and failed or found problems; 0 = clean.
EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2


def float_in(
    minimum: float | None = None, maximum: float | None = None, *, above: bool = False
) -> Callable[[str], float]:
    """An argparse ``type`` accepting finite numbers in ``minimum..maximum`` (``above``: strictly
    greater than ``minimum``); NaN and infinity are never a setting."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f'{text!r} is not a finite number')
        if minimum is not None and (value <= minimum if above else value < minimum):
            raise argparse.ArgumentTypeError(
                f'{text!r} must be {">" if above else ">="} {minimum:g}'
            )
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f'{text!r} must be <= {maximum:g}')
        return value

    if minimum is None and maximum is None:
        parse.__name__ = 'number'
    elif maximum is None:
        parse.__name__ = f'number{">" if above else ">="}{minimum:g}'
    else:
        low = '' if minimum is None else f'{minimum:g}'
        parse.__name__ = f'number {low}..{maximum:g}'
    return parse


finite_float = float_in()
positive_float = float_in(0.0, above=True)
non_negative_float = float_in(0.0)
probability = float_in(0.0, 1.0)


def _writable_location(path: Path) -> str | None:
    """Why ``path`` cannot be created/written (None when it can): the nearest existing ancestor
    must be a writable directory and ``path`` itself, if it exists, of the right kind."""
    parent = next((p for p in path.absolute().parents if p.exists()), None)
    if parent is None or not parent.is_dir():
        return f'{parent} is not a directory'
    if not os.access(parent, os.W_OK | os.X_OK):
        return f'{parent} is not writable'
    return None


def output_dir(text: str) -> Path:
    """A directory to create or write into (checked, not created, at parse time)."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f'{text!r} exists and is not a directory')
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise argparse.ArgumentTypeError(f'{text!r} is not writable')
        return path
    why = _writable_location(path)
    if why:
        raise argparse.ArgumentTypeError(f'{text!r} cannot be created: {why}')
    return path


def output_file(suffixes: Sequence[str] | None = None) -> Callable[[str], Path]:
    """A file to write; with ``suffixes`` its extension must be one of them (case-insensitive)."""

    def parse(text: str) -> Path:
        path = Path(text)
        if suffixes and path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(
                f'{text!r} has no image extension; use one of {", ".join(suffixes)}'
            )
        if path.is_dir():
            raise argparse.ArgumentTypeError(f'{text!r} is a directory, expected a file name')
        if path.exists() and not os.access(path, os.W_OK):
            raise argparse.ArgumentTypeError(f'{text!r} is not writable')
        why = _writable_location(path)
        if why:
            raise argparse.ArgumentTypeError(f'{text!r} cannot be written: {why}')
        return path

    parse.__name__ = 'file' if not suffixes else '/'.join(suffixes) + ' file'
    return parse


def input_path(what: str, kind: str = 'dir') -> Callable[[str], Path]:
    """An input that must exist, checked while parsing (before any work, even a long job's
    start-up): ``kind`` 'dir' (a folder) or 'path' (a folder or a file). The one-line refusal
    names the path and ``what`` it should be."""

    def parse(text: str) -> Path:
        path = Path(text)
        if not _CHECK_INPUTS.get():
            return path
        if not path.exists():
            raise argparse.ArgumentTypeError(f'{text!r}: no such {what}')
        if kind == 'dir' and not path.is_dir():
            raise argparse.ArgumentTypeError(f'{text!r} is not a directory (a {what})')
        if not os.access(path, os.R_OK):
            raise argparse.ArgumentTypeError(f'{text!r} is not readable')
        return path

    parse.__name__ = f'{kind} (read)'
    return parse


_CHECK_INPUTS = contextvars.ContextVar('check_inputs', default=True)


@contextlib.contextmanager
def inputs_unchecked() -> Iterator[None]:
    """Parse without ``input_path``'s existence checks: ``ludo demo`` plans every step's command
    line before the steps that make those inputs have run (each command checks when it runs)."""
    token = _CHECK_INPUTS.set(False)
    try:
        yield
    finally:
        _CHECK_INPUTS.reset(token)


dataset_root = input_path('dataset root')  # --data
policy_run = input_path('run directory or policy file', 'path')  # --policy


IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg')
image_file = output_file(IMAGE_SUFFIXES)
json_file = output_file(('.json',))
STDOUT = '-'
_any_file = output_file()


def json_file_or_stdout(text: str) -> Path | str:
    """``-`` (stdout) or a file to write, as ``output_file`` checks it."""
    return STDOUT if text == STDOUT else _any_file(text)


json_file_or_stdout.__name__ = 'file or -'


def add_json_or_stdout(p: argparse.ArgumentParser, what: str) -> None:
    """``--json [FILE]`` of the commands whose JSON can go to stdout (``dataset info``,
    ``doctor``, ``bag info``): a bare ``--json`` or ``--json -`` prints it there instead of the
    text. Everywhere else ``--json`` is always a ``.json`` FILE (``json_file``)."""
    p.add_argument(
        '--json',
        type=json_file_or_stdout,
        nargs='?',
        const=STDOUT,
        default=None,
        metavar='FILE',
        help=f'write {what} as JSON to FILE (or to stdout with `--json -` or a bare --json)',
    )


# The one vocabulary of ``--config``: budget names, cheapest first, each with one meaning in every
# command that takes it (a command takes the names that apply to it; the README's vocabulary
# table and tests/test_cli_vocabulary.py hold every ``--config`` to this).
BUDGETS: dict[str, str] = {
    'smoke': 'seconds: the tests, results mean nothing',
    'demo': 'what `ludo demo` trains, where less than quick',
    'quick': 'minutes on 2 CPU cores: a first real result',
    'default': 'the measured recommendation, where more than quick',
    'paper': "the paper's setting: full data, hours",
}


def add_config(
    p: argparse.ArgumentParser,
    names: Sequence[str],
    default: str,
    *,
    old: dict[str, str] | None = None,
    notes: str = '',
) -> None:
    """``--config NAME`` of a command: ``names`` (budgets of ``BUDGETS``, listed in its order)
    and ``old``, hidden names still accepted (an old name -> the budget it is now, or -> itself
    for a hidden config that is no budget); ``notes``: what the names cost in this command."""
    old = dict(old or {})
    unknown = [n for n in names if n not in BUDGETS]
    if unknown or default not in names:
        raise ValueError(f'--config {unknown or default!r}: not a budget of {", ".join(BUDGETS)}')
    names = [n for n in BUDGETS if n in names]
    if set(old) & set(names):
        raise ValueError(f'--config: {sorted(set(old) & set(names))} both budget and old name')

    def config_name(text: str) -> str:
        return old.get(text, text)

    config_name.old = old  # type: ignore[attr-defined]  # the vocabulary test reads them
    meanings = ', '.join(f'{n} ({BUDGETS[n]})' for n in names)
    p.add_argument(
        '--config',
        type=config_name,
        choices=(*names, *(v for v in dict.fromkeys(old.values()) if v not in names)),
        default=default,
        metavar='{' + ','.join(names) + '}',
        help=f'budget: {meanings}{". Here: " + notes if notes else ""} (default: %(default)s)',
    )


def say(message: str, file: TextIO | None = None) -> None:
    """``message`` (default: on stderr) on a line of its own, never glued onto an open tqdm bar
    (an error raised mid-loop would be): ``tqdm.write``, tqdm's public way, clears the bars,
    prints and draws them again below."""
    import sys

    file = sys.stderr if file is None else file
    tqdm_module = sys.modules.get('tqdm')  # no bar can be open when tqdm was never imported
    if tqdm_module is None:
        print(message, file=file)
    else:
        tqdm_module.tqdm.write(message, file=file)


def report_error(prog: str, message: object) -> None:
    """``ludo <prog>: <message>`` on stderr, on a line of its own."""
    say(f'ludo {prog}: {message}')


def fail(prog: str, message: object, code: int = EXIT_FAILURE) -> int:
    """Report ``message`` as ``report_error`` does and return ``code`` (``return fail(...)``
    ends a command): the one error/exit helper of the ``ludo`` commands."""
    report_error(prog, message)
    return code
