"""Opening a run's recording: a bare ``.mcap`` or a rosbag2 bag directory, checked, its summary
and metadata read; the one-line failure of a ``ludo bag``/``bag eval`` command.

Below ``bag`` (info, recover, the ``ludo bag`` parser), ``bag_play`` and ``eval_bag``, which all
read recordings this way, so none of them imports another for it.
"""

from __future__ import annotations

import struct
import sys
from pathlib import Path
from typing import Any

from ludo_bridge.recorder import BagError

MAGIC = b'\x89MCAP0\r\n'


class BagInputError(BagError):
    """The input is missing or is not a file (exit
    2), as opposed to a file that fails to read (1)."""


def check_input(path: str | Path) -> Path:
    """The MCAP file of a bare ``.mcap`` or of a rosbag2 bag directory (the one storage file its
    metadata.yaml lists); BagInputError/BagError name the path and what is wrong otherwise."""
    from ludo_bridge.rosbag2 import Rosbag2Error, bag_files

    p = Path(path)
    if not p.exists():
        raise BagInputError(f'{p}: no such file or bag directory')
    if p.is_dir():
        try:
            files = bag_files(p)
        except Rosbag2Error as exc:
            raise BagInputError(str(exc)) from None
        if len(files) != 1:
            raise BagInputError(
                f'{p}: a bag of {len(files)} files (split bags are not read here; '
                f'give one of its .mcap files)'
            )
        p = files[0]
    try:
        with open(p, 'rb') as f:
            head = f.read(len(MAGIC))
    except OSError as exc:
        raise BagError(f'{p}: cannot read ({exc.strerror})') from None
    if head != MAGIC:
        what = 'empty file' if not head else 'no MCAP magic at the start'
        raise BagError(f'{p}: not an MCAP file ({what})')
    return p


def _reader(f: Any) -> Any:
    from mcap.reader import SeekingReader
    from mcap_ros2.decoder import DecoderFactory

    return SeekingReader(f, decoder_factories=[DecoderFactory()])


def read_summary(path: Path, f: Any) -> Any:
    from mcap.exceptions import McapError

    reader = _reader(f)
    try:
        header = reader.get_header()
        summary = reader.get_summary()
    except (McapError, struct.error, ValueError, EOFError) as exc:
        raise BagError(
            f'{path}: unreadable MCAP ({type(exc).__name__}: {exc}); '
            f'if the recorder was killed, try `ludo bag recover {path} FIXED.mcap`'
        ) from None
    if summary is None or summary.statistics is None:
        raise BagError(
            f'{path}: no summary section (the file was not closed: truncated or the recorder '
            f'was killed); restore it with `ludo bag recover {path} FIXED.mcap`'
        )
    return reader, header, summary


def read_metadata(reader: Any) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for record in reader.iter_metadata():
        name = record.name
        if name in out:  # several records of one name (e.g. two recover passes): keep each
            n = 2
            while f'{name}#{n}' in out:
                n += 1
            name = f'{name}#{n}'
        out[name] = dict(record.metadata)
    return out


def report_failure(command: str, exc: Exception) -> int:
    print(f'ludo bag {command}: {exc}', file=sys.stderr)
    return 2 if isinstance(exc, BagInputError) else 1
