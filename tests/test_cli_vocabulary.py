"""One command-line vocabulary (issue 23, item 1): the README's table against every parser.

The test reads the table under "One command-line vocabulary" in the top-level README and walks
every ``ludo`` subcommand's argparse parser (``ludo_bringup.cli.build_parser``, all packages):

- an option of the table has, in every command that takes it, the value (type and bounds, or
  choices) and the default of its row, or of the row's ``; COMMAND: X`` exception for that
  command; an exception naming a command that lacks the option, or equal to the row's own
  value, is stale and fails too;
- an option two or more commands take is in the table (a new shared word needs a row);
- a hidden spelling (a second option string, or an option whose help is suppressed) is listed in
  its row's old spellings for that command;
- every ``--config`` takes budget names of ``cli_types.BUDGETS`` (``add_config``), the ones its
  row lists for that command, and its hidden names are the row's old spellings;
- a command group (``ludo policy``, ``ludo bag``, ...) requires its subcommand;
- the old spellings of commands the README names (``old → new``) are ``cli.OLD_COMMANDS``:
  each new spelling is a command, no old one is, and an old one runs as the new one.
"""

from __future__ import annotations

import argparse
import os
import re
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from ludo_bringup.cli import OLD_COMMANDS, build_parser, new_spelling
from ludo_msgs_py import cli_types

README = Path(__file__).resolve().parents[1] / 'README.md'
SECTION = '## One command-line vocabulary'
NONE = '—'


@dataclass(frozen=True)
class Row:
    option: str
    value: str
    values: dict[str, str]  # command -> its value where it differs on purpose
    default: str
    defaults: dict[str, str]
    old: dict[str, set[str]]  # hidden spelling -> commands that accept it
    meaning: str = ''
    old_text: str = ''  # the old spellings cell


def _cells(line: str) -> list[str]:
    """The cells of a markdown table row; ``\\|`` is a pipe inside a cell."""
    parts = re.split(r'(?<!\\)\|', line.strip().strip('|'))
    return [c.strip().replace('\\|', '|') for c in parts]


def _split_exceptions(cell: str) -> tuple[str, dict[str, str]]:
    """``X; cmd a, cmd b: Y; cmd c: Z`` -> (X, {cmd a: Y, cmd b: Y, cmd c: Z})."""
    first, *rest = [part.strip() for part in cell.split(';')]
    exceptions: dict[str, str] = {}
    for part in rest:
        commands, sep, value = part.rpartition(':')
        assert sep, f'README vocabulary: exception {part!r} is not "COMMAND: VALUE"'
        for command in re.findall(r'`([^`]+)`', commands):
            exceptions[command] = value.strip()
    return first, exceptions


def _old_spellings(cell: str) -> dict[str, set[str]]:
    old: dict[str, set[str]] = {}
    for option, commands in re.findall(r'`(--[\w-]+)[^`]*`\s*\(([^)]*)\)', cell):
        old.setdefault(option, set()).update(re.findall(r'`([^`]+)`', commands))
    return old


def read_table(text: str) -> dict[str, Row]:
    section = text.split(SECTION, 1)[1].split('\n## ', 1)[0]
    lines = [line for line in section.splitlines() if line.startswith('| `--')]
    rows = {}
    for line in lines:
        option, meaning, value, default, old = _cells(line)
        name = option.strip('`')
        value, values = _split_exceptions(value)
        default, defaults = _split_exceptions(default)
        assert name not in rows, f'README vocabulary: {name} has two rows'
        rows[name] = Row(name, value, values, default, defaults, _old_spellings(old), meaning, old)
    return rows


def commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> Iterator[tuple]:
    """(command name, its parser, its sub-parsers action or None) for every parser in the tree."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    yield ' '.join(path), parser, subs[0] if subs else None
    for sub in subs:
        for name, child in sub.choices.items():
            yield from commands(child, (*path, name))


def value_of(action: argparse.Action) -> str:
    """What a user can give the option, in the table's words."""
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        return 'switch'
    if action.choices is not None:
        return '|'.join(str(c) for c in action.choices)
    kind = action.type
    if kind in (None, str, Path):
        name = 'text'
    elif kind is cli_types.output_dir:
        name = 'dir (written)'
    elif getattr(kind, '__qualname__', '').startswith('output_file.'):
        name = f'{kind.__name__} (written)'
    else:
        name = getattr(kind, '__name__', repr(kind))
    return f'{name} (optional)' if action.nargs == '?' else name


def default_of(action: argparse.Action) -> str:
    default = action.default
    if default is None or default is False or default == argparse.SUPPRESS:
        return NONE
    return str(default)


def _expected_default(text: str) -> str:
    return str(os.cpu_count() or 1) if text == 'CPU count' else text


@pytest.fixture(scope='module')
def table() -> dict[str, Row]:
    return read_table(README.read_text(encoding='utf-8'))


@pytest.fixture(scope='module')
def tree() -> list[tuple]:
    return list(commands(build_parser()))


def _options(tree: list[tuple]) -> Iterator[tuple[str, argparse.Action, list[str]]]:
    """(command, action, its long spellings) of every option; the first spelling is its name
    (short options such as ``-p`` are abbreviations, not spellings)."""
    for name, parser, _sub in tree:
        for action in parser._actions:
            longs = [o for o in action.option_strings if o.startswith('--')]
            if longs and not isinstance(action, argparse._HelpAction):
                yield name, action, longs


def _visible(action: argparse.Action) -> bool:
    return action.help != argparse.SUPPRESS


def test_the_readme_table_is_read(table: dict[str, Row]) -> None:
    # the parser of the table itself: the rows the rest of the file relies on are there
    assert {'--data', '--json', '--threads', '--workers', '--force', '--max-range'} <= set(table)
    assert table['--max-range'].value == 'int 1..16'
    assert table['--episodes'].defaults == {'run': '20', 'demo': '300'}
    assert table['--force'].old == {'--overwrite': {'dataset synth'}}
    assert _split_exceptions('a; `x y`, `z`: b') == ('a', {'x y': 'b', 'z': 'b'})


def test_every_shared_option_is_as_the_readme_says(table, tree) -> None:
    problems = []
    seen: dict[str, set[str]] = defaultdict(set)
    for command, action, spellings in _options(tree):
        option = spellings[0]
        row = table.get(option)
        if row is None or not _visible(action):
            continue
        seen[option].add(command)
        want = row.values.get(command, row.value)
        got = value_of(action)
        if want != got and not (want == 'choice' and action.choices is not None):
            problems.append(f'ludo {command} {option}: value {got!r}, README says {want!r}')
        want = _expected_default(row.defaults.get(command, row.default))
        got = default_of(action)
        if want != got:
            problems.append(f'ludo {command} {option}: default {got!r}, README says {want!r}')
    for option, row in table.items():
        for command in {*row.values, *row.defaults} - seen[option]:
            problems.append(f'README vocabulary: {option} names `{command}`, which lacks it')
        for command, value in row.values.items():
            if value == row.value:  # the command follows the row now: strike the exception
                problems.append(
                    f'README vocabulary: {option} `{command}`: {value} is no exception'
                )
        for command, default in row.defaults.items():
            if default == row.default:
                problems.append(
                    f'README vocabulary: {option} `{command}`: {default} is no exception'
                )
    assert not problems, '\n'.join(problems)


def test_an_option_two_commands_share_has_a_row(table, tree) -> None:
    users: dict[str, set[str]] = defaultdict(set)
    for command, action, spellings in _options(tree):
        if _visible(action):
            users[spellings[0]].add(command)
    missing = {o: sorted(c) for o, c in users.items() if len(c) > 1 and o not in table}
    assert not missing, f'shared options without a README vocabulary row: {missing}'


def test_every_hidden_spelling_is_a_listed_old_spelling(table, tree) -> None:
    listed = defaultdict(set)
    for row in table.values():
        for option, where in row.old.items():
            listed[option] |= where
    problems = []
    for command, action, spellings in _options(tree):
        hidden = spellings if not _visible(action) else spellings[1:]
        for option in hidden:
            if command not in listed.get(option, ()):
                problems.append(f'ludo {command} {option}: a hidden spelling the README lacks')
    assert not problems, '\n'.join(problems)


def test_a_command_group_requires_its_subcommand(tree) -> None:
    optional = [name for name, _p, sub in tree if name and sub is not None and not sub.required]
    assert not optional, f'command groups that run without a subcommand: {optional}'


def test_every_config_takes_the_budget_names_the_readme_lists(table, tree) -> None:
    row = table['--config']
    listed = {c: v.split('|') for c, v in re.findall(r'`([a-z ]+)`: ([a-z|]+)', row.meaning)}
    hidden = defaultdict(set)
    for names, where in re.findall(r'`--config ([a-z|]+)` \(`([a-z ]+)`', row.old_text):
        hidden[where] |= set(names.split('|'))
    assert all(f'{name} (' in row.meaning for name in cli_types.BUDGETS), row.meaning
    problems, seen = [], set()
    for command, action, spellings in _options(tree):
        if spellings[0] != '--config':
            continue
        seen.add(command)
        old = getattr(action.type, 'old', None)
        if old is None:
            problems.append(f'ludo {command} --config: not made by cli_types.add_config')
            continue
        names = action.metavar.strip('{}').split(',')
        if names != listed.get(command):
            problems.append(
                f'ludo {command} --config: {names}, README lists {listed.get(command)}'
            )
        if set(old) != hidden[command]:
            problems.append(
                f'ludo {command} --config: hidden {sorted(old)}, README {hidden[command]}'
            )
    if seen != set(listed):
        problems.append(f'README --config lists {sorted(listed)}; the commands are {sorted(seen)}')
    assert not problems, '\n'.join(problems)


def test_config_names_are_the_config_tables_keys(tree) -> None:
    """What a ``--config`` accepts (old names mapped) is what its command can look up."""
    from ludo_perception import benchmark, detector, train
    from ludo_policy.learners.config import CONFIGS

    tables = {
        'perception train': train.CONFIGS,
        'perception backbones': benchmark.BENCHMARKS,
        'detector train': detector.CONFIGS,
        'policy train': CONFIGS,
        'benchmark': CONFIGS,
    }
    for command, action, spellings in _options(tree):
        if spellings[0] == '--config':
            accepted = set(action.choices) | {action.type(n) for n in action.type.old}
            assert accepted <= set(tables[command]), command
            if command != 'benchmark':  # its cells take the budgets, not `demo`
                assert accepted == set(tables[command]), command


def test_old_command_spellings_are_the_readmes_and_run_as_the_new(tree) -> None:
    section = README.read_text(encoding='utf-8').split(SECTION, 1)[1].split('\n## ', 1)[0]
    listed = dict(re.findall(r'`([a-z -]+)` → `([a-z -]+)`', section))
    declared = {' '.join(old): ' '.join(new) for old, new in OLD_COMMANDS.items()}
    assert listed == declared, 'README vocabulary: old command spellings differ from cli'
    names = {name for name, _p, _s in tree}
    for old, new in OLD_COMMANDS.items():
        assert ' '.join(new) in names and ' '.join(old) not in names
        assert new_spelling([*old, 'X', '--json', 'f.json']) == [*new, 'X', '--json', 'f.json']
    assert new_spelling(['bag', 'eval-bag']) == ['bag', 'eval-bag']  # only at the start


@pytest.mark.parametrize(
    'argv, message',
    [
        (
            ['run', '--method', 'passive', '--data', '{tmp}/nope'],
            "'{tmp}/nope': no such dataset root",
        ),
        (['run', '--policy', '{tmp}/nope'], "'{tmp}/nope': no such run directory or policy file"),
        (['run', '--method', 'passive', '--data', '{tmp}/f'], "'{tmp}/f' is not a directory"),
        (
            ['policy', 'eval', '--artifacts', 'A', '--policy', '{tmp}/nope'],
            'no such run directory',
        ),
        (['bag', 'eval', 'x.mcap', '--policy', '{tmp}/nope'], 'no such run directory'),
        (['policy', 'train', '--artifacts', 'A', '--out', 'R', '--data', '{tmp}/nope'], 'no such'),
        (['dataset', 'check', '--data', '{tmp}/nope'], "argument --data: '{tmp}/nope': no such"),
        (
            [
                'mission',
                'export',
                '--episode',
                'r.json:0',
                '--format',
                'plan',
                '--out',
                '{tmp}/e.plan',
                '--data',
                '{tmp}/f',
            ],
            'is not a directory',
        ),
    ],
)
def test_a_missing_input_is_refused_while_parsing(argv, message, tmp_path, capsys) -> None:
    """``--data`` and ``--policy`` are checked before anything starts (``ludo run --policy``
    of a missing run used to start the graph and end with the policy node's death)."""
    (tmp_path / 'f').write_text('x')
    fill = [a.replace('{tmp}', str(tmp_path)) for a in argv]
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(fill)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert message.replace('{tmp}', str(tmp_path)) in err, err
    with cli_types.inputs_unchecked():  # `ludo demo`'s plan: made by the steps before
        build_parser().parse_args(fill)


@pytest.mark.parametrize(
    'cell, value, bad',
    [
        (cli_types.float_in(0.0, 1.0), '0.5', ['nan', 'inf', '-0.1', '1.5', 'x']),
        (cli_types.positive_float, '1e-3', ['0', '-inf', 'nan']),
        (cli_types.non_negative_float, '0', ['-1', 'inf']),
        (cli_types.max_range_int, '16', ['0', '17', '2.5']),
    ],
)
def test_the_shared_number_types_refuse_what_is_no_setting(cell, value, bad) -> None:
    assert cell(value) == float(value)
    for text in bad:
        with pytest.raises(argparse.ArgumentTypeError):
            cell(text)
