"""ludo_msgs_py.cli_types: messages printed while a progress bar is open."""

from __future__ import annotations

import io

from tqdm import tqdm

from ludo_msgs_py.cli_types import say


def test_a_message_is_never_glued_onto_an_open_bar() -> None:
    out = io.StringIO()
    bar = tqdm(total=10, file=out, desc='work', ascii=True)
    bar.update(3)
    say('ludo x: broken', file=out)
    bar.close()
    lines = out.getvalue().replace('\r', '\n').splitlines()
    assert 'ludo x: broken' in lines, out.getvalue()
    assert not any(ln.endswith('ludo x: broken') and ln != 'ludo x: broken' for ln in lines)
