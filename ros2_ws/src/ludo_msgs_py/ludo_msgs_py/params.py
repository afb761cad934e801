"""One declaration per node parameter (issue 23, item 2): name, type, default, bounds, help.

Each node's pure core module holds its ``NodeParams``; from it come the node's
``declare_parameter`` calls (``ludo_msgs_py.node_main.declare``), the ``parameters:`` block of
its ``--help`` (``usage``), its ``<pkg>/config/<node>.yaml`` (``yaml_text``; a test keeps the
committed files equal to it) and the checks of a value (``problems``), which the ``ludo run``
plan is tested against. Pure Python: no rclpy here.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, replace
from typing import Any

USAGE_WIDTH = 96  # the --help lines are wrapped to this width

TYPES = ('string', 'int', 'double', 'bool', 'string[]', 'double[]')
"""The parameter types, as ``--help`` names them (ROS: STRING, INTEGER, DOUBLE, ...)."""


def _type_of(value: Any) -> str:
    if isinstance(value, bool):
        return 'bool'
    if isinstance(value, int):
        return 'int'
    if isinstance(value, float):
        return 'double'
    if isinstance(value, str):
        return 'string'
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, str) for v in value):
        return 'string[]'
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, float) for v in value):
        return 'double[]'
    raise TypeError(f'no parameter type for the default {value!r}')


@dataclass(frozen=True)
class Param:
    """One node parameter. ``default`` None: declared by ``type`` only (unset until given).

    ``low``/``high`` bound a number (``above``: strictly greater than ``low``; ``below``:
    strictly less than ``high``); ``choices`` lists the valid values; ``runtime``: settable
    while the node runs (else read-only); ``in_yaml``: written into the node's YAML (else only
    named there in a comment).
    """

    name: str
    default: Any
    help: str
    type: str = ''
    low: float | None = None
    high: float | None = None
    above: bool = False
    below: bool = False
    choices: tuple[Any, ...] = ()
    runtime: bool = False
    in_yaml: bool = True

    def __post_init__(self) -> None:
        if not self.type:
            object.__setattr__(self, 'type', _type_of(self.default))
        if self.type not in TYPES:
            raise ValueError(f'parameter {self.name}: type {self.type!r} is not one of {TYPES}')
        if isinstance(self.default, tuple):
            object.__setattr__(self, 'default', list(self.default))

    def rule(self) -> str:
        """The valid values in words ('' when any value of the type is)."""
        if self.choices:
            return 'one of ' + ', '.join(str(c) for c in self.choices)
        if self.low is not None and self.high is not None:
            return (
                f'in {"(" if self.above else "["}{_num(self.low)}, '
                f'{_num(self.high)}{")" if self.below else "]"}'
            )
        if self.low is not None:
            return f'{">" if self.above else ">="} {_num(self.low)}'
        if self.high is not None:
            return f'{"<" if self.below else "<="} {_num(self.high)}'
        return ''

    def problem(self, value: Any) -> str | None:
        """Why ``value`` is not valid here (one line naming the parameter), None when it is."""
        if not _has_type(value, self.type):
            return f'parameter {self.name}: {value!r} is not of type {self.type}'
        if self.choices and value not in self.choices:
            return f'parameter {self.name}: {value!r} must be {self.rule()}'
        if self.type in ('int', 'double') and not self._in_bounds(value):
            return f'parameter {self.name}: {value!r} must be {self.rule()}'
        return None

    def _in_bounds(self, value: float) -> bool:
        if isinstance(value, float) and not math.isfinite(value):
            return False
        low_ok = self.low is None or (value > self.low if self.above else value >= self.low)
        high_ok = self.high is None or (value < self.high if self.below else value <= self.high)
        return low_ok and high_ok


def _num(value: float) -> str:
    return f'{value:g}'


def _has_type(value: Any, kind: str) -> bool:
    if value is None:
        return False
    if kind == 'bool':
        return isinstance(value, bool)
    if kind == 'int':
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == 'double':
        return isinstance(value, float)
    if kind == 'string':
        return isinstance(value, str)
    item = str if kind == 'string[]' else float
    return isinstance(value, (list, tuple)) and all(isinstance(v, item) for v in value)


@dataclass(frozen=True)
class NodeParams:
    """The parameters of one node, in declaration order."""

    node: str
    params: tuple[Param, ...]

    def __post_init__(self) -> None:
        names = [p.name for p in self.params]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f'node {self.node}: parameters declared twice: {twice}')

    def __iter__(self) -> Iterator[Param]:
        return iter(self.params)

    def __contains__(self, name: object) -> bool:
        return any(p.name == name for p in self.params)

    def __getitem__(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(f'node {self.node} has no parameter {name!r}')

    def defaults(self) -> dict[str, Any]:
        """name -> default of every parameter that has one."""
        return {p.name: p.default for p in self.params if p.default is not None}

    def problems(self, values: Mapping[str, Any]) -> list[str]:
        """One line per invalid value of ``values`` (names this node does not declare included;
        an unset type-only parameter, value None, is valid)."""
        out = []
        for name, value in values.items():
            if name not in self:
                out.append(f'parameter {name}: node {self.node} has no such parameter')
            elif not (value is None and self[name].default is None):
                out.extend(filter(None, [self[name].problem(value)]))
        return out

    def usage(self) -> str:
        """The ``parameters:`` block of the node's ``--help``."""
        import textwrap

        width = max(len(p.name) for p in self.params) + 2
        lines = ['parameters (--ros-args -p NAME:=VALUE or --params-file FILE):']
        for p in self.params:
            facts = [f'default {_shown(p.default)}' if p.default is not None else 'unset']
            facts += [p.rule()] if p.rule() else []
            facts += ['settable while running'] if p.runtime else []
            lead = f'  {p.name:<{width}}{p.type:<10}'
            text = f'{p.help} ({"; ".join(facts)})'
            wrapped = textwrap.wrap(text, USAGE_WIDTH - len(lead)) or ['']
            lines.append(lead + wrapped[0])
            lines += [' ' * len(lead) + rest for rest in wrapped[1:]]
        return '\n'.join(lines) + '\n'

    def yaml_text(self, header: Iterable[str] = ()) -> str:
        """The node's ``config/<node>.yaml``: every ``in_yaml`` default, each help a comment."""
        import textwrap

        def comment(text: str, indent: str) -> list[str]:
            return textwrap.wrap(
                text, USAGE_WIDTH, initial_indent=indent + '# ', subsequent_indent=indent + '#   '
            )

        lines = [f'# {line}'.rstrip() for line in header]
        lines += [f'{self.node}:', '  ros__parameters:']
        for p in self.params:
            rule = f' ({p.rule()})' if p.rule() else ''
            if not p.in_yaml:
                lines += comment(f'{p.name}: not set here: {p.help}{rule}', '    ')
                continue
            lines += comment(f'{p.help}{rule}', '    ')
            lines.append(f'    {p.name}: {_yaml_value(p.default)}')
        return '\n'.join(lines) + '\n'


def _yaml_value(value: Any) -> str:
    """A default as YAML: strings always quoted (ROS's parser reads an unquoted ``on`` or
    ``1`` as another type), doubles with their point, lists in flow style."""
    import yaml  # PyYAML (pinned)

    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, list):
        return '[' + ', '.join(_yaml_value(v) for v in value) + ']'
    text = yaml.safe_dump(value, default_flow_style=True).strip()
    return text.removesuffix('\n...').removesuffix('...').strip()


def _shown(value: Any) -> str:
    if isinstance(value, str):
        return repr(value) if value == '' or ' ' in value else value
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


def pick(params: Iterable[Param], *names: str, **helps: str) -> tuple[Param, ...]:
    """The parameters ``names`` of ``params`` in that order (a shared set reused by a node),
    with ``helps`` replacing the help of some."""
    by_name = {p.name: p for p in params}
    return tuple(replace(by_name[n], help=helps[n]) if n in helps else by_name[n] for n in names)


EXECUTOR = Param(
    'executor',
    'single',
    "rclpy's executor: single (SingleThreadedExecutor) or events (EventsExecutor)",
    choices=('single', 'events'),
)
"""The parameter every node takes (``ludo_msgs_py.node_main.make_executor`` declares it)."""
