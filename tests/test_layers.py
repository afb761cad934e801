"""The house's layer rules, read from the code's own imports (every import, also those inside
functions): packages import only packages below them, no module takes another module's private
names, and no modules import each other in a circle. docs/DESIGN.md §2 draws the layers;
`farm-studio look` draws the same from the imports.

``KNOWN`` lists what is left to mend (issue 23, item 3); it must shrink, never grow: a
violation not in it fails, and so does an entry that no longer occurs (remove it).
"""

from __future__ import annotations

import ast
from pathlib import Path

from ludo_msgs_py.packages import PACKAGES

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / 'ros2_ws' / 'src'
# lowest first: a package may import only the ones before it (the one list of the packages)
LAYERS = PACKAGES
KNOWN_PRIVATE: set[tuple[str, str, str]] = set()
KNOWN_CIRCLES: set[frozenset[str]] = set()


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in LAYERS:
        for path in sorted((SRC / pkg / pkg).rglob('*.py')):
            parts = path.relative_to(SRC / pkg).with_suffix('').parts
            name = '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)
            out[name] = path
    return out


MODULES = _modules()


def _imports(path: Path) -> list[tuple[str, str | None]]:
    """(module, name) pairs: ``import m`` -> (m, None); ``from m import n`` -> (m, n)."""
    out: list[tuple[str, str | None]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        if isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out += [(node.module, a.name) for a in node.names]
    return [(m, n) for m, n in out if m.split('.')[0] in LAYERS]


def _target(module: str, name: str | None) -> str:
    """The module file an import reaches: ``from pkg import submodule`` reaches the submodule."""
    if name and f'{module}.{name}' in MODULES:
        return f'{module}.{name}'
    while module not in MODULES and '.' in module:
        module = module.rsplit('.', 1)[0]
    return module


def test_packages_import_only_packages_below_them() -> None:
    wrong = sorted(
        f'{mod} imports {target} ({target.split(".")[0]} is not below {mod.split(".")[0]})'
        for mod, path in MODULES.items()
        for target in {_target(m, n) for m, n in _imports(path)}
        if LAYERS.index(target.split('.')[0]) > LAYERS.index(mod.split('.')[0])
    )
    assert wrong == [], '\n'.join(wrong)


def test_no_module_takes_another_modules_private_names() -> None:
    found = {
        (mod, _target(m, n), n)
        for mod, path in MODULES.items()
        for m, n in _imports(path)
        if n and n.startswith('_') and not n.startswith('__') and _target(m, n) != mod
    }
    assert found - KNOWN_PRIVATE == set(), f'new private imports: {sorted(found - KNOWN_PRIVATE)}'
    assert KNOWN_PRIVATE - found == set(), f'mended, drop from KNOWN: {KNOWN_PRIVATE - found}'


def _circles(graph: dict[str, set[str]]) -> set[frozenset[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: set[frozenset[str]] = set()

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                out.add(frozenset(component))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_modules_import_each_other_in_a_circle() -> None:
    graph = {
        mod: {_target(m, n) for m, n in _imports(path)} - {mod} for mod, path in MODULES.items()
    }
    # a package's __init__ only names its modules; an import of the package itself is no loop
    graph = {v: {w for w in ws if not MODULES[w].name == '__init__.py'} for v, ws in graph.items()}
    found = _circles(graph)
    assert found - KNOWN_CIRCLES == set(), (
        f'new circles: {[sorted(c) for c in found - KNOWN_CIRCLES]}'
    )
    assert KNOWN_CIRCLES - found == set(), f'mended, drop from KNOWN: {KNOWN_CIRCLES - found}'
