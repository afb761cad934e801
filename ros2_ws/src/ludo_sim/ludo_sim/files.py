"""Writing files so that a reader never sees half of one (issue 23: one helper for every copy).

``atomic_write`` writes to a temporary file in the target's folder (same file system, so the
rename is atomic), flushes and by default fsyncs it, then ``os.replace``s it over the target.
A crash or an exception at any point leaves either the old file or the new one, never a mix,
and no temporary file behind (it is removed on an exception).
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def atomic_write(
    path: str | Path,
    data: bytes | str | Callable[[BinaryIO], object],
    *,
    fsync: bool = True,
    encoding: str = 'utf-8',
) -> Path:
    """Replace ``path`` with ``data`` (bytes, text in ``encoding``, or a function that writes
    into the binary file it is given, e.g. ``lambda f: torch.save(obj, f)``); returns the path.

    The parent folder is created. The temporary file ``.NAME.PID.RANDOM.tmp`` is made with mode
    0666 filtered by the umask, like a plain ``open()``'s (``tempfile.mkstemp`` would force
    0600). ``fsync=False`` skips the fsync: still atomic against a crash of the process, not
    against a power loss (for bulk writes such as a world's thousands of annotations, where
    the fsync would dominate: ~3 ms a file here).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp')
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, 'wb') as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data.encode(encoding) if isinstance(data, str) else data)
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
