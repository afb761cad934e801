"""What a LUDO classifier checkpoint is, looked at without torch.

``ludo perception train`` writes the checkpoint with ``torch.save`` (a zip holding ``data.pkl``);
``models.Classifier.load`` reads it with ``torch.load(weights_only=True)``. Commands that only
need to know, before anything starts, whether a file is one (``ludo run --classifier``) read the
zip's pickle as opcodes here, never executing it, so they need neither torch nor trust.
"""

from __future__ import annotations

import pickletools
import zipfile
from pathlib import Path

CHECKPOINT_FORMAT = 'ludo-classifier/1'
WHAT = 'classifier checkpoint'


def format_problem(path: str | Path, found: object) -> str:
    """The one line for a file whose recorded format is not ours."""
    return (
        f'{WHAT} {path} is not a LUDO classifier checkpoint: format {found!r}, expected '
        f'{CHECKPOINT_FORMAT!r} (written by `ludo perception train`)'
    )


def checkpoint_problem(path: str | Path) -> str | None:
    """Why ``path`` is not a LUDO classifier checkpoint (None when it looks like one): missing,
    not torch's zip format, or another format than ours."""
    path = Path(path)
    if not path.is_file():
        return f'{WHAT} {path} does not exist'
    try:
        with zipfile.ZipFile(path) as archive:
            name = next(
                (n for n in archive.namelist() if n.rsplit('/', 1)[-1] == 'data.pkl'), None
            )
            data = archive.read(name) if name else b''
    except (zipfile.BadZipFile, OSError, KeyError):
        with open(path, 'rb') as fh:
            head = fh.read(4)
        return (
            f'{WHAT} {path} is not a LUDO classifier checkpoint: not a torch file '
            f'(it begins {head!r})'
        )
    try:
        strings = [arg for _op, arg, _pos in pickletools.genops(data) if isinstance(arg, str)]
    except Exception:  # a damaged pickle: genops reads opcodes only
        return f'{WHAT} {path} is not a LUDO classifier checkpoint: its data.pkl is damaged'
    found = next((b for a, b in zip(strings, strings[1:]) if a == 'format'), None)
    return None if found == CHECKPOINT_FORMAT else format_problem(path, found)
