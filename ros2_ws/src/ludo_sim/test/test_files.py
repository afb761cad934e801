"""ludo_sim.files.atomic_write: the one atomic file write (temp file, fsync, os.replace)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from ludo_sim import files
from ludo_sim.files import atomic_write


def test_bytes_text_and_a_writer_function(tmp_path: Path) -> None:
    assert atomic_write(tmp_path / 'a' / 'b.bin', b'\x00\x01') == tmp_path / 'a' / 'b.bin'
    assert (tmp_path / 'a' / 'b.bin').read_bytes() == b'\x00\x01'
    atomic_write(tmp_path / 't.txt', 'grüße\n')
    assert (tmp_path / 't.txt').read_text(encoding='utf-8') == 'grüße\n'
    atomic_write(tmp_path / 'f.bin', lambda fh: fh.write(b'from a writer'))
    assert (tmp_path / 'f.bin').read_bytes() == b'from a writer'
    assert sorted(p.name for p in tmp_path.rglob('*')) == ['a', 'b.bin', 'f.bin', 't.txt']


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / 'x.json'
    target.write_text('old')

    def broken(fh: object) -> None:
        fh.write(b'half of the new')  # type: ignore[attr-defined]
        raise RuntimeError('interrupted')

    with pytest.raises(RuntimeError, match='interrupted'):
        atomic_write(target, broken)
    assert target.read_text() == 'old'
    assert [p.name for p in tmp_path.iterdir()] == ['x.json']


def test_fsync_unless_asked_not_to(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synced = []
    real = os.fsync
    monkeypatch.setattr(files.os, 'fsync', lambda fd: synced.append(fd) or real(fd))
    atomic_write(tmp_path / 'a', b'1')
    assert len(synced) == 1
    atomic_write(tmp_path / 'b', b'2', fsync=False)
    assert len(synced) == 1


def test_the_file_mode_follows_the_umask_like_open(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        atomic_write(tmp_path / 'm', b'')
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / 'm').stat().st_mode) == 0o644
