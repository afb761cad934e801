"""Function size (issue 23, item 4): no new function over 80 lines in the six packages.

The functions longer than ``LIMIT`` lines (``def`` to last line, docstring included) are listed
below, each with the reason it is still long. The list may only shrink: a function over the
limit that is not listed fails, and so does a listed one that is now within the limit or gone
(strike it from the list). The issue's goal is at most 10, each with its reason in its own
docstring. The node classes are module-level shells over their cores now (``ReplayShell``
etc.; the factory only adds rclpy's ``Node``), none of their methods over the limit.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'src'
LIMIT = 80

_LEARNER = 'the learner loop, one readable CleanRL-style loop top to bottom (the lead works there)'
LONG = {
    'ludo_perception/train.py:train_classifier': 'the classifier training loop with calibration',
    'ludo_policy/evaluate.py:evaluate': 'the vectorised episode loop of the evaluator',
    'ludo_policy/fitted_q.py:fit_fitted_q': _LEARNER,
    'ludo_policy/learners/loop.py:Learner.update': _LEARNER,
    'ludo_policy/learners/loop.py:train': _LEARNER,
    'ludo_sim/synth/meshes.py:vehicle_mesh': 'the ten vehicle shapes, one block each',
    'ludo_sim/synth/preview.py:write_preview': 'one contact-sheet figure, drawn top to bottom',
    'ludo_sim/synth/scene.py:build_trial': 'the six scenario types of a trial, one block each',
    'ludo_sim/synth/world.py:render_layer': 'renders one height layer: views, masks, annotations',
    'ludo_sim/synth/world.py:generate_world': 'the resumable world build, layer by layer',
}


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


def long_functions() -> dict[str, int]:
    found = {}
    for path in sorted(SRC.glob('*/ludo_*/**/*.py')):
        module = path.relative_to(SRC).as_posix().split('/', 1)[1]
        for name, node in functions(ast.parse(path.read_text(encoding='utf-8'))):
            lines = node.end_lineno - node.lineno + 1
            if lines > LIMIT:
                found[f'{module}:{name}'] = lines
    return found


def test_no_new_function_over_the_limit() -> None:
    new = {k: v for k, v in long_functions().items() if k not in LONG}
    assert not new, (
        f'functions over {LIMIT} lines (split them, or list them in LONG with a reason): {new}'
    )


def test_the_list_of_long_functions_only_shrinks() -> None:
    found = long_functions()
    stale = sorted(k for k in LONG if k not in found)
    assert not stale, f'within {LIMIT} lines now (or gone): strike them from LONG: {stale}'


def test_every_listed_function_has_a_reason() -> None:
    assert all(reason.strip() for reason in LONG.values())
    assert len(LONG) <= 16  # 48 in the issue, 47 when the list was made; lower it as it shrinks
