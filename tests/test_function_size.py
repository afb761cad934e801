"""Function size (issue 23, item 4): no new function over 80 lines in the six packages.

The functions longer than ``LIMIT`` lines (``def`` to last line, docstring included) are listed
below, at most 10 (the issue's goal), each saying why it is still long in its own docstring
("Over 80 lines: ..."). The list may only shrink: a function over the limit that is not listed
fails, and so does a listed one that is now within the limit or gone (strike it). The node
classes are module-level shells over their cores now (``ReplayShell`` etc.; the factory only
adds rclpy's ``Node``), none of their methods over the limit.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'src'
LIMIT = 80

# the functions still over the limit; each says why in its docstring ("Over 80 lines: ...")
LONG = {
    'ludo_perception/train.py:train_classifier',
    'ludo_policy/evaluate.py:evaluate',
    'ludo_policy/fitted_q.py:fit_fitted_q',
    'ludo_policy/learners/loop.py:Learner.update',
    'ludo_policy/learners/loop.py:train',
    'ludo_sim/synth/meshes.py:vehicle_mesh',
    'ludo_sim/synth/preview.py:write_preview',
    'ludo_sim/synth/scene.py:build_trial',
    'ludo_sim/synth/world.py:render_layer',
    'ludo_sim/synth/world.py:generate_world',
}
REASON = 'Over 80 lines: '


def functions(tree: ast.AST, prefix: str = '') -> Iterator[tuple[str, ast.AST]]:
    """(qualified name, node) of every function, nested ones and methods included."""
    for child in ast.iter_child_nodes(tree):
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            name = f'{prefix}{child.name}'
            if not isinstance(child, ast.ClassDef):
                yield name, child
            yield from functions(child, f'{name}.')
        else:
            yield from functions(child, prefix)


def long_functions() -> dict[str, tuple[int, str]]:
    """'module:qualified name' -> (lines, docstring) of every function over ``LIMIT`` lines."""
    found = {}
    for path in sorted(SRC.glob('*/ludo_*/**/*.py')):
        module = path.relative_to(SRC).as_posix().split('/', 1)[1]
        for name, node in functions(ast.parse(path.read_text(encoding='utf-8'))):
            lines = node.end_lineno - node.lineno + 1
            if lines > LIMIT:
                found[f'{module}:{name}'] = (lines, ast.get_docstring(node) or '')
    return found


def test_no_new_function_over_the_limit() -> None:
    new = {k: lines for k, (lines, _) in long_functions().items() if k not in LONG}
    assert not new, (
        f'functions over {LIMIT} lines (split them, or list them in LONG with a reason in '
        f'their docstring): {new}'
    )


def test_the_list_of_long_functions_only_shrinks() -> None:
    found = long_functions()
    stale = sorted(k for k in LONG if k not in found)
    assert not stale, f'within {LIMIT} lines now (or gone): strike them from LONG: {stale}'
    assert len(LONG) <= 10  # the goal; 48 in the issue, 10 since 2026-12-21


def test_every_listed_function_says_why_in_its_docstring() -> None:
    found = long_functions()
    silent = sorted(
        k
        for k in LONG
        if k in found
        and not any(
            line.startswith(REASON) and len(line) > len(REASON) + 10
            for line in found[k][1].splitlines()
        )
    )
    assert not silent, f'no "{REASON}<why>" line in the docstring of {silent}'
