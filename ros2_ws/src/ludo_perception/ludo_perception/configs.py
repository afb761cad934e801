"""Named training configs: one lookup and one printout for the classifier's and the detector's
config dataclasses (``train.CONFIGS``, ``detector.CONFIGS``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, fields, replace
from typing import Any, TypeVar

Config = TypeVar('Config')


def pick(configs: Mapping[str, Config], name: str, what: str, **overrides: Any) -> Config:
    """``configs[name]`` with some fields replaced (None values keep the named config's);
    an unknown name or field is a ValueError naming it and what is known (``what``: 'config',
    'detector config', ...)."""
    if name not in configs:
        raise ValueError(f'unknown {what} {name!r}; known: {", ".join(configs)}')
    base = configs[name]
    known = {f.name for f in fields(base)}
    bad = sorted(k for k in overrides if k not in known)
    if bad:
        raise ValueError(f'unknown {what} field(s) {bad}; known: {sorted(known)}')
    return replace(base, **{k: v for k, v in overrides.items() if v is not None})


def describe(config: Any) -> str:
    """'config:' then one ``field value`` line per field."""
    return 'config:\n' + '\n'.join(f'  {k:<18} {v}' for k, v in asdict(config).items())
