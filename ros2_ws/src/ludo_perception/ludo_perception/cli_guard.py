"""``guard(name)``: the perception commands' one error exit (``ludo perception``, ``ludo cache``,
``ludo detector``).

Expected failures become one line ``ludo <name>: ...`` on stderr (``report_error``): exit 2 for
what stopped the command from running (a bad value, a missing or unwritable file, a dataset that
cannot be read, a cache another build holds), 1 for data problems refused under ``--strict``.
A module of its own because ``cli`` registers ``detector_cli``, which therefore cannot import it.
"""

from __future__ import annotations

import argparse
import functools
from collections.abc import Callable

from ludo_msgs_py.cli_types import EXIT_FAILURE as EXIT_PROBLEMS  # the data has problems
from ludo_msgs_py.cli_types import EXIT_USAGE, report_error


def guard(name: str) -> Callable[[Callable[[argparse.Namespace], int]], Callable[..., int]]:
    """Wrap a command's ``func(args)`` so that its expected failures are one line and an exit
    status (2 usage / input / output, 1 data problems) instead of a traceback."""

    def wrap(func: Callable[[argparse.Namespace], int]) -> Callable[..., int]:
        @functools.wraps(func)
        def run(args: argparse.Namespace) -> int:
            from ludo_perception.cache import CacheLockedError
            from ludo_perception.sources import DataProblemsError
            from ludo_sim.dataset import DatasetError

            try:
                return func(args)
            except DataProblemsError as exc:
                report_error(name, exc)
                return EXIT_PROBLEMS
            except (
                ValueError,
                FileNotFoundError,
                KeyError,
                DatasetError,
                CacheLockedError,
            ) as exc:
                msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
                report_error(name, msg)
                return EXIT_USAGE
            except OSError as exc:  # an output that became unwritable mid-run
                report_error(name, f'{exc.filename or ""}: {exc.strerror or exc}')
                return EXIT_USAGE

        return run

    return wrap
