"""argparse value types shared by the ``ludo`` subcommands (one place for the wording)."""
from __future__ import annotations

import argparse
from collections.abc import Callable


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse ``type`` accepting integers >= ``minimum`` with a message naming the value."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f'{text!r} must be >= {minimum}')
        return value
    parse.__name__ = f'int>={minimum}'  # argparse names the type in "invalid ... value" errors
    return parse


positive_int = int_at_least(1)
non_negative_int = int_at_least(0)
