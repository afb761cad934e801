"""What a LUDO classifier (or detector) checkpoint is, looked at without torch.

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
DETECTOR_FORMAT = 'ludo-detector/1'  # ludo_perception.detector's checkpoints
# format -> (what it is, the command that writes it)
KINDS = {
    CHECKPOINT_FORMAT: ('classifier', 'ludo perception train'),
    DETECTOR_FORMAT: ('detector', 'ludo detector train'),
}


def format_problem(path: str | Path, found: object, fmt: str = CHECKPOINT_FORMAT) -> str:
    """The one line for a file whose recorded format is not ours."""
    kind, maker = KINDS[fmt]
    return (
        f'{kind} checkpoint {path} is not a LUDO {kind} checkpoint: format {found!r}, expected '
        f'{fmt!r} (written by `{maker}`)'
    )


def checkpoint_problem(path: str | Path, fmt: str = CHECKPOINT_FORMAT) -> str | None:
    """Why ``path`` is not a LUDO checkpoint of format ``fmt`` (None when it looks like one):
    missing, not torch's zip format, or another format than ours."""
    path = Path(path)
    kind = KINDS[fmt][0]
    what = f'{kind} checkpoint'
    if not path.is_file():
        return f'{what} {path} does not exist'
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
            f'{what} {path} is not a LUDO {kind} checkpoint: not a torch file (it begins {head!r})'
        )
    try:
        strings = [arg for _op, arg, _pos in pickletools.genops(data) if isinstance(arg, str)]
    except Exception:  # a damaged pickle: genops reads opcodes only
        return f'{what} {path} is not a LUDO {kind} checkpoint: its data.pkl is damaged'
    found = next((b for a, b in zip(strings, strings[1:]) if a == 'format'), None)
    return None if found == fmt else format_problem(path, found, fmt)
