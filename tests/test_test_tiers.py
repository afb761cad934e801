"""The test tiers (root conftest.py): `make test-fast` runs the fast tier, `make test` all three.
Every entry of the integration table names a test file, or a test in one, that exists: a
renamed file or test must not slip back into the fast tier unnoticed."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _root_conftest():
    spec = importlib.util.spec_from_file_location('ludo_root_conftest', REPO / 'conftest.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_integration_entry_names_a_test_that_exists() -> None:
    table = _root_conftest().INTEGRATION
    assert table
    for entry, why in table.items():
        module, _, name = entry.partition('::')
        path = REPO / module
        assert path.is_file() and path.name.startswith('test_'), entry
        if name:
            assert re.search(rf'^def {re.escape(name)}\(', path.read_text(), re.M), entry
        assert why.strip(), entry


def test_make_test_fast_leaves_out_exactly_the_slow_and_integration_tiers() -> None:
    makefile = (REPO / 'Makefile').read_text()
    fast = next(line for line in makefile.splitlines() if 'run-tests.sh -m' in line)
    assert '-m "not slow and not integration"' in fast, fast
    test = makefile.split('\ntest:', 1)[1].split('\n\n', 1)[0]
    assert 'run-tests.sh $(PYTEST_ARGS)' in test and ' -m ' not in test, test
