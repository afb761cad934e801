"""The README's record examples are real: each ```json <Record> block parses and equals
examples()."""

from __future__ import annotations

import re
from pathlib import Path

from ludo_msgs_py.records import RECORDS, examples, record_class

README = Path(__file__).resolve().parents[1] / 'README.md'


def test_readme_json_examples_parse_and_match() -> None:
    blocks = re.findall(
        r'```json (\w+)\n(.*?)\n```', README.read_text(encoding='utf-8'), flags=re.S
    )
    assert {name for name, _ in blocks} == set(RECORDS)
    for name, text in blocks:
        assert record_class(name).from_json(text) == examples()[name]
