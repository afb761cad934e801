"""Writing files so that a reader never sees half of one (issue 23: one helper for every copy),
and the hashes the packages key files and caches by (one home for each).

``atomic_write`` writes to a temporary file in the target's folder (same file system, so the
rename is atomic), flushes and by default fsyncs it, then ``os.replace``s it over the target.
A crash or an exception at any point leaves either the old file or the new one, never a mix,
and no temporary file behind (it is removed on an exception).

``file_sha256``, ``json_digest`` and ``array_digest`` are the sha256 of a file, of a JSON-able
value and of an array's bytes; the digests they give are the ones caches on disk are named
and checked by (perception's cache, fitted-q's fits, a recording's checkpoints): never change
what they hash.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

if TYPE_CHECKING:  # numpy is imported by array_digest only
    import numpy as np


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


def file_sha256(path: str | Path, block: int = 1 << 20) -> str:
    """The sha256 of the file at ``path`` (full hex), read ``block`` bytes at a time."""
    digest = hashlib.sha256()
    with open(path, 'rb') as fh:
        while chunk := fh.read(block):
            digest.update(chunk)
    return digest.hexdigest()


def json_digest(obj: Any, length: int = 16, *, default: Callable[[Any], Any] | None = str) -> str:
    """sha256 of ``json.dumps(obj, sort_keys=True, default=default)``: first ``length`` hex."""
    text = json.dumps(obj, sort_keys=True, default=default)
    return hashlib.sha256(text.encode()).hexdigest()[:length]


def array_digest(arr: np.ndarray, length: int = 16) -> str:
    """sha256 of ``np.ascontiguousarray(arr).tobytes()``: its first ``length`` hex chars."""
    import numpy as np

    return hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()[:length]
