"""argparse value types shared by the ``ludo`` subcommands (one place for the wording).

A bad value is refused while the command line is parsed, before any work starts, with argparse's
one-line ``argument --flag: ...`` message and exit code 2. Output locations are checked the same
way (the nearest existing folder must be a writable directory), so a long job never fails at
its end because its output cannot be written.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable, Sequence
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
# torch / worker threads: more than this is a typo, not a machine
MAX_THREADS = 256
threads_int = int_at_least(1, MAX_THREADS)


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


IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg')
image_file = output_file(IMAGE_SUFFIXES)
json_file = output_file(('.json',))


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
