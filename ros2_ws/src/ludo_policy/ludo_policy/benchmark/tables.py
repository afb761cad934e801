"""tables.md: each suite in the paper's layout, ours (mean +- 95 % CI over seeds) by the paper's.

One markdown table per (suite, split): methods as rows (learned ones, then the reference rows
below a separator; Table IV's "w/o SP" / "w/ SP" groups as separators too, and a "not in the
paper" one above the learned and above the reference rows the paper's table does not have), and
column groups train / test of return and recognition (the paper's metrics, out-of-bounds episodes
excluded), strict recognition (out-of-bounds episodes count as failures) and movement distance.
The best learned row per column (and per row group) is bold (highest; lowest distance). The
paper's published real-data numbers stand in their own column group, labelled as such. Nothing
here depends on when it was written, so the same records always give the same bytes.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

from ludo_policy.benchmark.cells import canonical_overrides
from ludo_policy.benchmark.paper_numbers import PAPER_COLUMN, PAPER_LABEL, paper_numbers
from ludo_policy.benchmark.suites import EXTRA_GROUP, STAGES, Row, Suite
from ludo_policy.compare import format_mean_ci, mean_ci

# (record field, column label, higher is better)
OUR_METRICS = (
    ('return', 'return', True),
    ('recognition', 'recognition', True),
    ('strict_recognition', 'strict recognition', True),
    ('distance', 'distance', False),
)
REFERENCES = 'reference rows'  # the separator above a suite's reference rows
# the paper's table columns, in paper_numbers order
PAPER_METRICS = (
    'return',
    'accuracy',
    'distance',
)


def _row_key(row: Row, config: str) -> tuple[str, tuple[tuple[str, str], ...]]:
    return row.method, canonical_overrides(row.method, row.overrides, config)


def _index(records: list[dict[str, Any]]) -> dict[tuple, list[dict[str, Any]]]:
    out: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in records:
        key = (
            r['method'],
            tuple(sorted((r.get('overrides') or {}).items())),
            r['split'],
            r['stage'],
        )
        out[key].append(r)
    return out


def _contest(row: Row, first: str) -> str:
    """The row group a row's numbers compete in for bold (a user's rows: the first group)."""
    return first if row.group == EXTRA_GROUP else row.group


def _best_learned(
    rows: list[tuple[Row, dict[str, list[dict[str, Any]]]]],
    cells: dict[int, dict[str, list[float]]],
) -> tuple[str, dict[tuple[str, str], str]]:
    """The best learned row's mean per (row group, column), as formatted, within each of the
    paper's row groups (Table IV bolds w/o SP and w/ SP apart); rows a user added compete in
    the suite's first group, returned first."""
    first = next((r.group for r, _ in rows if r.kind == 'learned'), '')
    best: dict[tuple[str, str], str] = {}
    for stage in STAGES:
        for _, label, higher in OUR_METRICS:
            column = f'{stage} {label}'
            for group in {_contest(r, first) for r, _ in rows if r.kind == 'learned'}:
                means = [
                    mean_ci(cells[i][column])[0]
                    for i, (row, _) in enumerate(rows)
                    if row.kind == 'learned' and _contest(row, first) == group and cells[i][column]
                ]
                if means:
                    best[group, column] = f'{(max if higher else min)(means):.3f}'
    return first, best


def format_suite(
    suite: Suite, split: int, records: list[dict[str, Any]], config: str
) -> str | None:
    """The markdown table of one suite on one split (None when no record belongs to it)."""
    index = _index(records)
    rows = [
        (row, {stage: index.get((*_row_key(row, config), split, stage), []) for stage in STAGES})
        for row in suite.rows
    ]
    rows = [(row, by_stage) for row, by_stage in rows if any(by_stage.values())]
    if not rows:
        return None
    paper_stages = [
        s
        for s in suite.paper_stages
        if any(paper_numbers(suite.name, row.method, split, s) for row, _ in rows)
    ]
    head = ['method', 'seeds'] + [
        f'{stage} {label}' for stage in STAGES for _, label, _ in OUR_METRICS
    ]
    head += [
        f'{PAPER_COLUMN} {stage} {label}' for stage in paper_stages for label in PAPER_METRICS
    ]
    # per row and column: the per-seed values of the cells that finished
    cells: dict[int, dict[str, list[float]]] = {}
    for i, (row, by_stage) in enumerate(rows):
        cells[i] = {
            f'{stage} {label}': [
                float(r[field])
                for r in by_stage[stage]
                if r['status'] == 'ok' and r[field] is not None
            ]
            for stage in STAGES
            for field, label, _ in OUR_METRICS
        }
    first, best = _best_learned(rows, cells)
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    group = None
    for i, (row, by_stage) in enumerate(rows):
        separator = row.group
        if row.kind == 'reference':
            separator = (
                f'reference rows, {EXTRA_GROUP}' if row.group == EXTRA_GROUP else REFERENCES
            )
        if separator and separator != group:
            lines.append('| ' + ' | '.join([f'*{separator}*'] + [''] * (len(head) - 1)) + ' |')
        group = separator
        seeds = {r['seed'] for stage in STAGES for r in by_stage[stage]}
        ok = {r['seed'] for stage in STAGES for r in by_stage[stage] if r['status'] == 'ok'}
        out = [row.name, str(len(ok)) if ok == seeds else f'{len(ok)}/{len(seeds)}']
        for stage in STAGES:
            for _, label, _ in OUR_METRICS:
                column = f'{stage} {label}'
                values = cells[i][column]
                if not values:
                    out.append('failed' if by_stage[stage] else '-')
                    continue
                text = format_mean_ci(values)
                mean = f'{mean_ci(values)[0]:.3f}'
                bold = row.kind == 'learned' and best.get((_contest(row, first), column)) == mean
                out.append(f'**{text}**' if bold else text)
        for stage in paper_stages:
            numbers = paper_numbers(suite.name, row.method, split, stage)
            out += [f'{v:.3f}' for v in numbers] if numbers else ['-'] * len(PAPER_METRICS)
        lines.append('| ' + ' | '.join(out) + ' |')
    return '\n'.join(lines)


def format_tables(records: list[dict[str, Any]], suites: list[Suite]) -> str:
    """The whole tables.md for these suites."""
    configs = sorted({r['config'] for r in records}) or ['-']
    episodes = sorted({r['episodes'] for r in records if r.get('episodes') is not None})
    out = [
        '# LUDO benchmark',
        '',
        f'Budget `{", ".join(configs)}`; {", ".join(map(str, episodes)) or "-"} evaluation '
        'episodes per part and seed, the same start views for every method of a seed. '
        'Mean ± 95 % CI over seeds (Student t). `return` (discounted, eq. 5) and `recognition` '
        "are the paper's metrics (out-of-bounds episodes excluded); `strict recognition` counts "
        'out-of-bounds episodes as failures; `distance` is the movement distance in grid units. '
        'Bold: the best learned method per column (per row group). '
        f"Rows below a *{EXTRA_GROUP}* separator are ours, not rows of the paper's table. "
        f'The `{PAPER_COLUMN}` columns are the numbers the paper publishes ({PAPER_LABEL}), '
        'not ours; '
        "'-' where it has none.",
    ]
    config = configs[0]
    for suite in suites:
        for split in suite.splits:
            table = format_suite(suite, split, records, config)
            if table is None:
                continue
            out += ['', f'## {suite.title}: split {split}', '']
            if not suite.paper_stages:
                out += [
                    '(the paper reports this one as a figure only: '
                    'no published numbers to set beside ours)',
                    '',
                ]
            out.append(table)
    failed = sorted({(r['cell_id'], r['error']) for r in records if r['status'] != 'ok'})
    if failed:
        out += ['', '## Failed cells', ''] + [f'- `{cell}`: {error}' for cell, error in failed]
    return '\n'.join(out) + '\n'
