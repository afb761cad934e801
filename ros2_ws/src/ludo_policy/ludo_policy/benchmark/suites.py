"""The benchmark suites: which rows (method + config overrides) on which splits make each table.

One table, ``SUITES``, spells every suite; method names are the registry's
(``ludo_policy.methods``: the learners' ``VARIANTS`` plus ``sb3-dqn`` and the heuristic /
reference names), never respelled. A row's ``label`` is what the paper calls it.

- ``table2``: the paper's methods (MAP, MTL, SSL-MAP, IBE-MAP, WMPL) on both splits, then rows
  that are not in the paper (``EXTRA_GROUP``): SB3 DQN and ``wmpl+fb`` (learned, trained per seed
  like the paper's); the paper's reference rows (random, forward), then ours (passive,
  confident-stop, clear-view, fitted-q, oracle). Rows are keyed by method and overrides only
  (``cells.make_cell_id``), never by label, group or position, so adding rows leaves every
  existing cell as it is.
- ``table4``: the world-model SSL family on the MAP baseline, without and with scene purification
  (paper Table IV: split 1, test). "AOD-JEPA w/o SP" is ``jepa`` (raw inputs, raw target, the
  same number as Table V's JEPA); "MAP w/ SP" is ``ibe-map``; "AOD-JEPA w/ SP" is ``aod-jepa``.
- ``table5``: the ablation Vanilla (``map``), JEPA (``jepa``), SP (``ibe-map``), JEPA-IT
  (``jepa-it``), AOD-JEPA (``aod-jepa``), split 1.
- ``zeta``: WMPL under several auxiliary-loss weights zeta (eq. 10). The paper shows this sweep
  only as a figure (Fig. "Abla_2") whose values are not in its source, so ``ZETA_VALUES`` is our
  choice: a decade around the default 1.0, plus 0 (the world-model loss switched off).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from ludo_policy.benchmark.cells import canonical_overrides
from ludo_policy.methods import HEURISTIC_NAMES, LEARNED_NAMES
from ludo_sim.artifacts import PARTS

STAGES = PARTS  # a cell is evaluated on both parts of its split
ZETA_VALUES = (0.0, 0.1, 0.3, 1.0, 3.0)
# a row group: rows that are not in the paper's table (ours, or a --methods row a user added)
EXTRA_GROUP = 'not in the paper'


@dataclass(frozen=True)
class Row:
    """One row of a suite's table: a registry method, LearnerConfig overrides, the paper's name."""

    method: str
    overrides: tuple[tuple[str, Any], ...] = ()
    label: str = ''
    group: str = ''  # a row group of the paper's table (Table IV: 'w/o SP', 'w/ SP')

    @property
    def kind(self) -> str:
        return 'reference' if self.method in HEURISTIC_NAMES else 'learned'

    @property
    def name(self) -> str:
        """What the row is called in tables.md: the paper's label and the registry name."""
        ours = self.method + ''.join(f' {k}={v}' for k, v in self.overrides)
        return f'{self.label} ({ours})' if self.label and self.label != ours else ours


@dataclass(frozen=True)
class Suite:
    name: str
    title: str
    rows: tuple[Row, ...]  # learned rows first, then reference rows
    splits: tuple[int, ...]
    paper_stages: tuple[str, ...]  # the stages the paper's table reports

    def methods(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(r.method for r in self.rows))


def _rows(pairs: tuple[tuple[str, str], ...], group: str = '') -> tuple[Row, ...]:
    return tuple(Row(method, label=label, group=group) for method, label in pairs)


SUITES: dict[str, Suite] = {
    s.name: s
    for s in (
        Suite(
            'table2',
            'Table II: AOD policy learning methods, two dataset splits',
            # the paper's rows, as the paper has them (names and settings), first
            _rows(
                (
                    ('map', 'MAP'),
                    ('mtl', 'MTL'),
                    ('ssl-map', 'SSL-MAP'),
                    ('ibe-map', 'IBE-MAP'),
                    ('wmpl', 'WMPL'),
                )
            )
            + _rows((('sb3-dqn', 'SB3 DQN'), ('wmpl+fb', '')), EXTRA_GROUP)
            + _rows((('random', 'Random'), ('forward', 'Forward')))
            + _rows(
                (
                    ('passive', ''),
                    ('confident-stop', ''),
                    ('clear-view', ''),
                    ('fitted-q', ''),
                    ('oracle', ''),
                ),
                EXTRA_GROUP,
            ),
            splits=(1, 2),
            paper_stages=STAGES,
        ),
        Suite(
            'table4',
            'Table IV: world-model SSL architectures on the MAP baseline, without and with scene '
            'purification (SP)',
            _rows(
                (
                    ('map', 'MAP'),
                    ('contrastive', 'Contrastive learning'),
                    ('reward-model', 'Reward model'),
                    ('inverse-model', 'Inverse model'),
                    ('forward-model', 'Forward model'),
                    ('predictive-coding', 'Predictive coding'),
                    ('jepa', 'AOD-JEPA'),
                ),
                'w/o SP',
            )
            + _rows(
                (
                    ('ibe-map', 'MAP'),
                    ('contrastive+sp', 'Contrastive learning'),
                    ('reward-model+sp', 'Reward model'),
                    ('inverse-model+sp', 'Inverse model'),
                    ('forward-model+sp', 'Forward model'),
                    ('predictive-coding+sp', 'Predictive coding'),
                    ('aod-jepa', 'AOD-JEPA'),
                ),
                'w/ SP',
            ),
            splits=(1,),
            paper_stages=('test',),
        ),
        Suite(
            'table5',
            'Table V: WMPL ablation',
            _rows(
                (
                    ('map', 'Vanilla'),
                    ('jepa', 'JEPA'),
                    ('ibe-map', 'SP'),
                    ('jepa-it', 'JEPA-IT'),
                    ('aod-jepa', 'AOD-JEPA'),
                )
            ),
            splits=(1,),
            paper_stages=STAGES,
        ),
        Suite(
            'zeta',
            'WMPL under different auxiliary-loss weights zeta (eq. 10; the paper\'s Fig. Abla_2)',
            tuple(Row('wmpl', (('zeta', z),)) for z in ZETA_VALUES),
            splits=(1,),
            paper_stages=(),
        ),
    )
}
SUITE_CHOICES = (*SUITES, 'all')


def _check_registry() -> None:
    """Every row names a registry method (a typo here would otherwise surface mid-benchmark)."""
    known = set(HEURISTIC_NAMES) | set(LEARNED_NAMES)
    for suite in SUITES.values():
        bad = [r.method for r in suite.rows if r.method not in known]
        if bad:
            raise AssertionError(f'suite {suite.name}: methods not in ludo_policy.methods: {bad}')


_check_registry()


def parse_row(text: str) -> Row:
    """A ``--methods`` entry as ``describe()`` prints rows: a registry name, optionally with
    LearnerConfig overrides in brackets (``wmpl``, ``wmpl[zeta=0.3]``,
    ``wmpl+value-fixes+conf[mc_mix=0.5][val_fraction=0.2]``). Values stay text; they are typed
    and checked against the method's config by ``cells.canonical_overrides``."""
    name, bracket, rest = text.strip().partition('[')
    overrides: list[tuple[str, str]] = []
    if bracket:
        fields = rest[:-1].split('][') if rest.endswith(']') else []
        for item in fields:
            field, eq, value = item.partition('=')
            if not eq or not field.strip() or not value.strip() or '[' in item or ']' in item:
                fields = []
                break
            overrides.append((field.strip(), value.strip()))
        if not fields:
            raise ValueError(
                f'{text!r}: overrides go as NAME[field=value][field=value], e.g. wmpl[zeta=0.3]'
            )
    if not name.strip():
        raise ValueError(f'{text!r}: no method name before the overrides')
    return Row(name.strip(), tuple(overrides), group=EXTRA_GROUP)


def _requests(methods: list[str | Row]) -> list[Row]:
    return [m if isinstance(m, Row) else parse_row(m) for m in methods]


def selects(requested: list[str | Row], row: Row, config: str) -> bool:
    """Whether ``--methods`` keeps ``row``: a bare name keeps every row of that method (all of
    the zeta sweep for ``wmpl``), a name with overrides only the row with the same effective
    overrides (``wmpl[zeta=1.0]`` is the plain ``wmpl`` row)."""

    def key(r: Row) -> tuple:
        return canonical_overrides(r.method, r.overrides, config)

    return any(
        r.method == row.method and (not r.overrides or key(r) == key(row))
        for r in _requests(requested)
    )


def with_rows(suite: Suite, methods: list[str | Row], config: str = 'quick') -> Suite:
    """``suite`` with a row for each of ``methods`` it does not have (learned ones after its
    learned rows, references after its references): a new method, or a method with overrides,
    beside the paper's rows."""
    extra: list[Row] = []
    for request in _requests(methods):
        if not any(selects([request], r, config) for r in (*suite.rows, *extra)):
            extra.append(request)
    if not extra:
        return suite
    learned = [r for r in suite.rows if r.kind == 'learned'] + [
        r for r in extra if r.kind == 'learned'
    ]
    refs = [r for r in suite.rows if r.kind == 'reference'] + [
        r for r in extra if r.kind == 'reference'
    ]
    return replace(suite, rows=tuple(learned + refs))


def select(suite: str) -> list[Suite]:
    """The suites ``--suite NAME`` means ('all' = every suite, in table order)."""
    if suite == 'all':
        return list(SUITES.values())
    if suite not in SUITES:
        raise ValueError(f'--suite {suite}: unknown suite; known: {", ".join(SUITE_CHOICES)}')
    return [SUITES[suite]]


def describe() -> str:
    """The suites and their rows, for ``ludo benchmark --help``."""
    lines = []
    for s in SUITES.values():
        learned = ', '.join(
            r.method + ''.join(f'[{k}={v}]' for k, v in r.overrides)
            for r in s.rows
            if r.kind == 'learned'
        )
        refs = ', '.join(r.method for r in s.rows if r.kind == 'reference')
        lines.append(
            f'  {s.name:<7} splits {",".join(map(str, s.splits))}: {learned}'
            + (f'; references: {refs}' if refs else '')
        )
    return '\n'.join(lines)
