"""The benchmark's static report page, ``REPORT/index.html``: open it from disk, no server.

It shows what ``ludo benchmark`` left in ``REPORT/``: ``tables.md`` (rendered), the curves the
runner drew (``figures/curves_<suite>_split<K>.png``), bar charts drawn here (test return and
strict recognition per method, mean +- 95 % CI over seeds, reference rows grey and hatched), per
suite test strict recognition against test distance (``recognition_distance_<suite>.png`` beside
``tables.md``: one marker per method and split, 95 % CIs both ways), a demo
strip per method (the views and decisions of one test episode, the same one for every method),
the failed cells with their errors, every cell with its provenance. Everything it references lives
under ``REPORT/`` (relative links, no external URL), and identical inputs give byte-identical
files (no timestamps; PNGs without a version string), so a no-op re-run rewrites the same page.
Any input may be missing: a failed cell, a cell without ``eval.json``, no ``tables.md``, no
dataset for the strips (then the strips are text) each degrade to a note, never a broken image.
"""

from __future__ import annotations

import html
import json
import re
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ludo_policy.benchmark.demo_strip import (
    PNG_METADATA,
    ViewImages,
    choose_episode,
    episode_steps,
    path_text,
    render_strip,
)
from ludo_policy.compare import mean_ci
from ludo_sim.files import atomic_write

FIGURES = 'figures'
INDEX = 'index.html'
OWN_FIGURES = ('bars_', 'demo_')  # figure prefixes this module writes (and prunes when stale)
# test strict recognition against test distance, one per suite, beside tables.md (REPORT/)
TRADEOFF = 'recognition_distance_'
SPLIT_MARKERS = ('o', 's', '^', 'D', 'v')  # split 1, 2, ... (then again)
METRICS = (
    ('return', 'test return (discounted)'),
    ('strict_recognition', 'test strict recognition'),
)
LEARNED_COLOR, REFERENCE_COLOR = '#2e75b6', '#a6a6a6'

CSS = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 1200px; padding: 0 1em; }
h1 { font-size: 1.6em; }
h2 { border-bottom: 1px solid #ccc; margin-top: 1.8em; }
h3 { margin-top: 1.3em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.88em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; }
th { background: #f0f0f0; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.failed td { background: #fbeaea; }
tr.reference td:first-child { color: #666; font-style: italic; }
img { max-width: 100%; display: block; margin: 0.4em 0; }
.note { color: #666; font-size: 0.9em; }
.path { font-family: monospace; font-size: 0.9em; }
pre { background: #f7f7f7; padding: 0.5em; font-size: 0.85em; white-space: pre-wrap; }
nav a { margin-right: 1em; }
.strip { margin-bottom: 1.2em; }
.wide { overflow-x: auto; }
.wide td { white-space: nowrap; }
"""


# ---------------------------------------------------------------- record helpers
def record_suites(record: dict[str, Any], suites: list[str]) -> list[str]:
    """The suites a record belongs to (``suites`` list or ``suite`` str; neither: every suite)."""
    if isinstance(record.get('suites'), list):
        return [s for s in record['suites'] if s in suites]
    if record.get('suite'):
        return [record['suite']] if record['suite'] in suites else []
    return list(suites)


def label(record: dict[str, Any]) -> str:
    """Row name of a cell: its method, plus its overrides (zeta sweep, purification, ...)."""
    over = record.get('overrides') or {}
    extra = ', '.join(f'{k}={over[k]}' for k in sorted(over))
    return f'{record.get("method", "?")} ({extra})' if extra else str(record.get('method', '?'))


def is_reference(method: str) -> bool:
    """Reference rows: the registry's heuristic/privileged methods; an unknown name is learned."""
    from ludo_policy.methods import ALL_METHODS

    kinds = {m.name: m.kind for m in ALL_METHODS}
    return kinds.get(method, 'learned') != 'learned'


def method_order(labels: set[str], records: list[dict[str, Any]]) -> list[str]:
    """Learned methods first (registry order, then by name), then the reference rows."""
    from ludo_policy.methods import ALL_METHODS

    rank = {m.name: n for n, m in enumerate(ALL_METHODS)}
    method_of = {label(r): str(r.get('method', '?')) for r in records}

    def key(lab: str) -> tuple:
        m = method_of.get(lab, lab)
        return (is_reference(m), rank.get(m, len(rank)), m, lab)

    return sorted(labels, key=key)


def fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return '\u2014'
    if isinstance(value, float):
        return f'{value:.{digits}f}'
    return str(value)


def natural(value: Any) -> tuple:
    """Sort key of a seed or split: numbers by value (2 before 10), anything else after them."""
    try:
        return (0, int(value), '')
    except (TypeError, ValueError):
        return (1, 0, str(value))


def slug(text: str) -> str:
    return re.sub(r'[^A-Za-z0-9]+', '-', str(text)).strip('-').lower() or 'x'


def e(text: Any) -> str:
    return html.escape(str(text), quote=True)


def cells_of(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per cell_id (first record of it), merged with the stages' numbers."""
    cells: dict[str, dict[str, Any]] = {}
    for r in records:
        cid = str(r.get('cell_id') or label(r) + f'-split{r.get("split")}-s{r.get("seed")}')
        cell = cells.setdefault(cid, {**r, 'cell_id': cid, 'stages': {}})
        if r.get('status') == 'failed':
            cell['status'], cell['error'] = 'failed', r.get('error') or cell.get('error')
        if r.get('stage'):
            cell['stages'][r['stage']] = r
    return sorted(
        cells.values(),
        key=lambda c: (natural(c.get('split')), label(c), natural(c.get('seed')), c['cell_id']),
    )


# ---------------------------------------------------------------- markdown tables -> HTML
def _inline(text: str) -> str:
    out = e(text)
    out = re.sub(r'`([^`]+)`', r'<code>\1</code>', out)
    out = re.sub(r'\*\*(.+?)\*\*', r'<strong>\1</strong>', out)
    return re.sub(r'(?<![\w*])\*(?!\s)(.+?)(?<!\s)\*(?![\w*])', r'<em>\1</em>', out)


def _row(line: str) -> list[str]:
    body = line.strip()
    body = body[1:] if body.startswith('|') else body
    body = body[:-1] if body.endswith('|') and not body.endswith('\\|') else body
    return [c.strip().replace('\\|', '|') for c in re.split(r'(?<!\\)\|', body)]


def markdown_to_html(text: str) -> str:
    """The subset ``tables.md`` uses: headings, pipe tables (with alignment), paragraphs, lists,
    ``**bold**``, ``*em*`` and ``code``. Headings move down one level (the page owns <h1>)."""
    out: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        stripped = line.strip()
        if not stripped:
            i += 1
            continue
        heading = re.match(r'^(#{1,5})\s+(.*)$', stripped)
        if heading:
            level = min(len(heading.group(1)) + 1, 6)
            out.append(f'<h{level}>{_inline(heading.group(2))}</h{level}>')
            i += 1
            continue
        if stripped.startswith('|'):
            block = []
            while i < len(lines) and lines[i].strip().startswith('|'):
                block.append(lines[i])
                i += 1
            out.append(_table(block))
            continue
        if re.match(r'^[-*]\s+', stripped):
            items = []
            while i < len(lines) and re.match(r'^\s*[-*]\s+', lines[i]):
                item = re.sub(r'^\s*[-*]\s+', '', lines[i])
                items.append(f'<li>{_inline(item)}</li>')
                i += 1
            out.append('<ul>' + ''.join(items) + '</ul>')
            continue
        para = []
        while (
            i < len(lines)
            and lines[i].strip()
            and not re.match(r'^(#|\||[-*]\s)', lines[i].strip())
        ):
            para.append(lines[i].strip())
            i += 1
        out.append(f'<p>{_inline(" ".join(para))}</p>')
    return '\n'.join(out)


def _table(block: list[str]) -> str:
    rows = [_row(b) for b in block]
    aligns: list[str] = []
    if len(rows) >= 2 and all(re.fullmatch(r':?-{1,}:?', c) for c in rows[1] if c):
        for c in rows[1]:
            aligns.append(
                'center'
                if c.startswith(':') and c.endswith(':')
                else 'right'
                if c.endswith(':')
                else 'left'
                if c.startswith(':')
                else ''
            )
        head, body = rows[0], rows[2:]
    else:
        head, body = None, rows

    def cells(row: list[str], tag: str) -> str:
        parts = []
        for n, c in enumerate(row):
            a = aligns[n] if n < len(aligns) and aligns[n] else ''
            style = f' style="text-align:{a}"' if a else ''
            parts.append(f'<{tag}{style}>{_inline(c)}</{tag}>')
        return '<tr>' + ''.join(parts) + '</tr>'

    thead = f'<thead>{cells(head, "th")}</thead>' if head is not None else ''
    rows_html = ''.join(cells(r, 'td') for r in body)
    return f'<div class="wide"><table>{thead}<tbody>{rows_html}</tbody></table></div>'


# ---------------------------------------------------------------- figures
def _plt():
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def bar_chart(
    path: Path,
    stats: list[tuple[str, bool, dict[str, tuple[float, float | None, int]]]],
    title: str,
) -> Path:
    """Test return and strict recognition per method: mean, 95 % CI over seeds (none: 1 seed)."""
    plt = _plt()
    from matplotlib.patches import Patch

    width = max(3.8, 0.55 * len(stats) + 1.2)  # per panel, inches
    fig, axes = plt.subplots(1, len(METRICS), figsize=(width * len(METRICS), 4.0))
    for ax, (key, name) in zip(axes, METRICS):
        xs = list(range(len(stats)))
        means = [s[2].get(key, (float('nan'), None, 0))[0] for s in stats]
        errs = [s[2].get(key, (0.0, None, 0))[1] or 0.0 for s in stats]
        colors = [REFERENCE_COLOR if ref else LEARNED_COLOR for _, ref, _ in stats]
        bars = ax.bar(
            xs, means, yerr=errs, color=colors, capsize=3, edgecolor='#333333', linewidth=0.5
        )
        for x, bar, (_, ref, _) in zip(xs, bars, stats):
            if ref:
                bar.set_hatch('//')
            if bar.get_height() != bar.get_height():  # NaN: every test episode left the grid
                ax.text(x, 0.0, 'n/a', ha='center', va='bottom', fontsize=8, color='#7b241c')
        ax.set_xticks(xs)
        ax.set_xlim(-0.6, len(stats) - 0.4)  # keeps the place of an n/a bar
        ax.set_xticklabels([s[0] for s in stats], rotation=35, ha='right', fontsize=8)
        ax.set_title(name, fontsize=10)
        ax.axhline(0.0, color='#333333', lw=0.6)
        ax.grid(axis='y', alpha=0.3)
        if key == 'strict_recognition':
            ax.set_ylim(0.0, 1.0)
    fig.legend(
        handles=[
            Patch(facecolor=LEARNED_COLOR, label='learned'),
            Patch(facecolor=REFERENCE_COLOR, hatch='//', label='reference row'),
        ],
        fontsize=8,
        loc='lower center',
        ncol=2,
        frameon=False,
    )
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0.0, 0.06, 1.0, 1.0))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, metadata=PNG_METADATA)
    plt.close(fig)
    return path


def seed_stats(records: list[dict[str, Any]]) -> dict[str, tuple[float, float | None, int]]:
    """metric -> (mean, 95 % CI half-width or None, seeds) over the ok test records of one row."""
    out = {}
    for key, _ in METRICS:
        values = [float(r[key]) for r in records if isinstance(r.get(key), (int, float))]
        if values:
            m, ci = mean_ci(values)
            out[key] = (m, ci, len(values))
    return out


@dataclass(frozen=True)
class TradeoffPoint:
    """One marker of the recognition / distance figure: a row on a split, over its seeds."""

    label: str  # the row (``label(record)``)
    split: str
    reference: bool
    distance: float  # mean test distance over seeds (grid units per episode)
    distance_ci: float | None  # 95 % Student-t half-width (None: one seed)
    strict_recognition: float  # mean test strict recognition rate over seeds
    strict_recognition_ci: float | None
    seeds: int


def tradeoff_points(records: list[dict[str, Any]]) -> list[TradeoffPoint]:
    """Per row and split, the finished test cells' strict recognition and distance: mean and
    95 % CI over seeds (``compare.mean_ci``). Rows in ``method_order``, splits in order; a row
    whose cells have no number for either is left out."""
    ok = [r for r in records if r.get('stage') == 'test' and r.get('status') == 'ok']
    points = []
    for split in sorted({str(r.get('split')) for r in ok}, key=natural):
        rows = [r for r in ok if str(r.get('split')) == split]
        for lab in method_order({label(r) for r in rows}, rows):
            mine = [r for r in rows if label(r) == lab]
            pairs = [
                (float(r['distance']), float(r['strict_recognition']))
                for r in mine
                if isinstance(r.get('distance'), (int, float))
                and isinstance(r.get('strict_recognition'), (int, float))
            ]
            if not pairs:
                continue
            x, x_ci = mean_ci([d for d, _ in pairs])
            y, y_ci = mean_ci([v for _, v in pairs])
            points.append(
                TradeoffPoint(
                    lab,
                    split,
                    is_reference(str(mine[0].get('method'))),
                    x,
                    x_ci,
                    y,
                    y_ci,
                    len(pairs),
                )
            )
    return points


def _overlap(a: Any, b: Any) -> float:
    w = min(a.x1, b.x1) - max(a.x0, b.x0)
    h = min(a.y1, b.y1) - max(a.y0, b.y0)
    return w * h if w > 0 and h > 0 else 0.0


def _place_labels(fig: Any, ax: Any, points: list[TradeoffPoint]) -> None:
    """Label each marker with its row and split, in display space: the first of a few offsets
    whose box hits no other label, marker, the legend or the frame (else the least overlap)."""
    from matplotlib.transforms import Bbox

    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    frame = ax.get_window_extent(renderer)
    taken = [ax.get_legend().get_window_extent(renderer)]
    for p in points:
        cx, cy = ax.transData.transform((p.distance, p.strict_recognition))
        taken.append(Bbox.from_bounds(cx - 5, cy - 5, 10, 10))
    offsets = [
        (r * dx, r * dy)
        for r in (6, 16, 28)
        for dx, dy in ((1, 1), (1, -1), (-1, 1), (-1, -1), (1, 0), (-1, 0), (0, 1), (0, -1))
    ]
    for p in points:
        best = None
        for dx, dy in offsets:
            text = ax.annotate(
                f'{p.label} ({p.split})',
                (p.distance, p.strict_recognition),
                xytext=(dx, dy),
                textcoords='offset points',
                ha='left' if dx > 0 else 'right' if dx < 0 else 'center',
                va='bottom' if dy > 0 else 'top' if dy < 0 else 'center',
                fontsize=7,
                color='#333333' if p.reference else '#1f4e79',
                bbox=dict(boxstyle='round,pad=0.1', fc='white', ec='none', alpha=0.7),
                arrowprops=dict(arrowstyle='-', lw=0.4, color='#999999')
                if abs(dx) > 6 or abs(dy) > 6
                else None,
                zorder=4,
            )
            box = text.get_window_extent(renderer)
            inside = (
                frame.x0 <= box.x0
                and box.x1 <= frame.x1
                and frame.y0 <= box.y0
                and box.y1 <= frame.y1
            )
            clash = sum(_overlap(box, t) for t in taken) + (0.0 if inside else 1e6)
            if best is None or clash < best[0]:
                if best is not None:
                    best[1].remove()
                best = (clash, text, box)
            else:
                text.remove()
            if clash == 0.0:
                break
        taken.append(best[2])


def tradeoff_figure(points: list[TradeoffPoint], title: str) -> Any:
    """The matplotlib figure of ``points``: test distance (x) against test strict recognition
    (y), error bars of both 95 % CIs, one marker per row and split (shape = split; learned blue,
    reference rows grey and hollow), each labelled with its row and split. Labels are placed
    greedily (the first of a few offsets that hits no other label, marker or the frame)."""
    plt = _plt()
    from matplotlib.lines import Line2D

    splits = list(dict.fromkeys(p.split for p in points))
    marker = {s: SPLIT_MARKERS[n % len(SPLIT_MARKERS)] for n, s in enumerate(splits)}
    fig, ax = plt.subplots(figsize=(9.0, 6.5))
    for p in points:
        color = REFERENCE_COLOR if p.reference else LEARNED_COLOR
        ax.errorbar(
            [p.distance],
            [p.strict_recognition],
            xerr=[[p.distance_ci or 0.0], [p.distance_ci or 0.0]],
            yerr=[[p.strict_recognition_ci or 0.0], [p.strict_recognition_ci or 0.0]],
            fmt=marker[p.split],
            markersize=6,
            color='#555555' if p.reference else color,
            markerfacecolor='white' if p.reference else color,
            ecolor=color,
            elinewidth=1.0,
            capsize=3,
            zorder=3,
        )
    ax.set_xlabel('test distance (grid units per episode, mean over seeds)')
    ax.set_ylabel('test strict recognition rate (mean over seeds)')
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.margins(0.12)
    # a rate and a distance: wide CIs (few seeds) are cut at what the numbers can be
    low, high = ax.get_ylim()
    ax.set_ylim(max(low, -0.02), min(high, 1.02))
    ax.set_xlim(left=max(ax.get_xlim()[0], -0.5))
    ax.text(
        0.01,
        0.99,
        'better: up and left',
        transform=ax.transAxes,
        ha='left',
        va='top',
        fontsize=8,
        color='#666666',
    )
    handles = [
        Line2D(
            [],
            [],
            marker=marker[s],
            ls='',
            color='#333333',
            label=f'split {s}' if s.isdigit() else s,
        )
        for s in splits
    ]
    handles += [
        Line2D([], [], marker='o', ls='', color=LEARNED_COLOR, label='learned'),
        Line2D(
            [],
            [],
            marker='o',
            ls='',
            color='#555555',
            markerfacecolor='white',
            label='reference row',
        ),
    ]
    ax.legend(handles=handles, fontsize=8, loc='lower right', framealpha=0.8)
    fig.tight_layout()
    _place_labels(fig, ax, points)  # last, against what is already drawn
    return fig


def tradeoff_chart(path: Path, points: list[TradeoffPoint], title: str) -> Path:
    """``tradeoff_figure`` as a PNG without a version string: same points, same bytes."""
    plt = _plt()
    fig = tradeoff_figure(points, title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, metadata=PNG_METADATA)
    plt.close(fig)
    return path


# ---------------------------------------------------------------- page sections
def _img(out_dir: Path, rel: str, alt: str) -> str:
    """An <img> only for a file that exists (a missing figure is a note, never a broken image)."""
    if not (out_dir / rel).is_file():
        return f'<p class="note">({e(alt)}: {e(rel)} is missing)</p>'
    return f'<img src="{e(rel)}" alt="{e(alt)}">'


def _suite_section(
    out_dir: Path, suite: str, records: list[dict[str, Any]], written: set[str]
) -> str:
    parts = [f'<h2 id="suite-{slug(suite)}">Suite {e(suite)}</h2>']
    mine = [r for r in records if suite in r['_suites']]
    splits = sorted({str(r.get('split')) for r in mine}, key=natural)
    if not splits:
        parts.append('<p class="note">No cell of this suite has a record.</p>')
    points = tradeoff_points(mine)
    if points:
        rel = f'{TRADEOFF}{slug(suite)}.png'
        seeds = sorted({p.seeds for p in points})
        tradeoff_chart(
            out_dir / rel,
            points,
            f'{suite}: test strict recognition against test distance, mean \u00b1 95 % CI over '
            f'{"/".join(map(str, seeds))} seed(s)',
        )
        written.add(rel)
        parts.append(
            '<p>Who finds the clear view, at what flying cost: test strict recognition rate '
            'against test distance per method and split (mean over seeds, 95 % CI both ways; '
            f'<a href="{e(rel)}">{e(rel)}</a>, beside tables.md).</p>'
        )
        parts.append(_img(out_dir, rel, f'{suite} recognition against distance'))
    for split in splits:
        rows = [r for r in mine if str(r.get('split')) == split]
        parts.append(f'<h3>Split {e(split)}</h3>')
        ok = [r for r in rows if r.get('stage') == 'test' and r.get('status') == 'ok']
        labels = method_order({label(r) for r in ok}, ok)
        if labels:
            stats = [
                (
                    lab,
                    is_reference(str(next(r for r in ok if label(r) == lab).get('method'))),
                    seed_stats([r for r in ok if label(r) == lab]),
                )
                for lab in labels
            ]
            seeds = sorted({n for _, _, s in stats for (_, _, n) in s.values()})
            rel = f'{FIGURES}/bars_{slug(suite)}_split{slug(split)}.png'
            bar_chart(
                out_dir / rel,
                stats,
                f'{suite}, split {split}: test, mean \u00b1 95 % CI over '
                f'{"/".join(map(str, seeds))} seed(s)',
            )
            written.add(rel)
            parts.append(_img(out_dir, rel, f'{suite} split {split} bars'))
        else:
            parts.append('<p class="note">No finished test cell: no bar chart.</p>')
        curves = f'{FIGURES}/curves_{suite}_split{split}.png'
        if (out_dir / curves).is_file():
            parts.append(_img(out_dir, curves, f'{suite} split {split} curves'))
        else:
            parts.append(
                f'<p class="note">No training curves ({e(curves)} not written: no learned '
                'method in this split, or the runner drew none).</p>'
            )
    return '\n'.join(parts)


def _eval_json(out_dir: Path, cell_id: str) -> dict[str, Any] | None:
    path = out_dir / 'cells' / cell_id / 'eval.json'
    try:
        return json.loads(path.read_text(encoding='utf-8'))
    except (OSError, json.JSONDecodeError):
        return None


def _demo_section(
    out_dir: Path, records: list[dict[str, Any]], data_root: Path | None, written: set[str]
) -> str:
    parts = [
        '<h2 id="demo">Demo episodes</h2>',
        '<p class="note">One test episode per method, view by view, with the decision taken at '
        'each view (the paper\'s demo figure). Evaluation seeds are fixed, so the episode '
        'starts at '
        'the same view for every method; the lowest finished seed of each method is shown. Yellow '
        'box: the target\'s annotated box; cells are (east, north, up) grid indices.</p>',
    ]
    ok = [r for r in records if r.get('stage') == 'test' and r.get('status') == 'ok']
    images, image_note = None, ''
    roots = [data_root] if data_root is not None else []
    for split in sorted({str(r.get('split')) for r in ok}, key=natural):
        rows = [r for r in ok if str(r.get('split')) == split]
        chosen: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {}
        for lab in method_order({label(r) for r in rows}, rows):
            for r in sorted(
                (r for r in rows if label(r) == lab),
                key=lambda r: (natural(r.get('seed')), str(r.get('cell_id'))),
            ):
                ev = _eval_json(out_dir, str(r.get('cell_id')))
                test = (ev or {}).get('test') or {}
                if test.get('records'):
                    chosen[lab] = (r, ev)
                    if data_root is None and (ev.get('config') or {}).get('data'):
                        roots.append(Path(ev['config']['data']))
                    break
        parts.append(f'<h3>Split {e(split)}</h3>')
        if not chosen:
            parts.append(
                '<p class="note">No cell of this split kept its per-episode test records.</p>'
            )
            continue
        if images is None and not image_note:
            images, image_note = _open_images(roots)
        k, why = choose_episode(
            {lab: ev['test']['records'] for lab, (_, ev) in chosen.items()}, images
        )
        parts.append(f'<p>{e(why)}{e(image_note)}</p>')
        if k is None:
            continue
        for lab, (r, ev) in chosen.items():
            row = ev['test']['records'][k]
            max_range = int((ev.get('config') or {}).get('max_range') or 4)
            steps = episode_steps(row, max_range, images.grid if images else None)
            text = path_text(row, steps)
            head = (
                f'<b>{e(lab)}</b> <span class="note">(seed {e(r.get("seed"))}, '
                f'env {e(row.get("env"))}, '
                f'return {fmt(row.get("return"), 2)}, distance {e(row.get("distance"))})</span>'
            )
            parts.append(f'<div class="strip">{head}<div class="path">{e(text)}</div>')
            if images is not None:
                rel = f'{FIGURES}/demo_split{slug(split)}_{slug(lab)}.png'
                if render_strip(out_dir / rel, row, steps, images, f'{lab}, episode {k}'):
                    written.add(rel)
                    parts.append(_img(out_dir, rel, f'demo strip {lab}'))
            parts.append('</div>')
    if len(parts) == 2:
        parts.append('<p class="note">No finished test cell.</p>')
    return '\n'.join(parts)


def _open_images(roots: list[Path]) -> tuple[ViewImages | None, str]:
    for root in roots:
        if root is not None and Path(root).is_dir():
            try:
                return ViewImages(Path(root)), ''
            except Exception as exc:  # the strips are a convenience: text instead, say why
                return (
                    None,
                    f' (no images: dataset {root} unreadable: {type(exc).__name__}: {exc})',
                )
    if roots:
        return None, f' (no images: dataset {roots[0]} not found; the strips are text)'
    return None, ' (no images: no dataset root given; the strips are text)'


# the paper's detection results (Fig. 14a / 15a): real 8000 x 6000 frames, 10 classes,
# MMDetection detectors pretrained on ImageNet (ludo_perception README, Full-frame detector)
PAPER_DETECTION = (
    ('all', 'SSD512 0.65, RetinaNet 0.63 (easy test; hard ~5 points lower)'),
    ('clear', 'SSD512 0.75, RetinaNet 0.73'),
    ('partial', 'YOLOX-L 0.38 (0.70 clear)'),
)


def _detection_section(artifacts: Path | None) -> str:
    """The full-frame detector's COCO AP on test environments (``ludo detector eval``'s
    ``ART/detector/split<k>/detector_eval.json``) beside the paper's published numbers."""
    from ludo_sim.artifacts import detector_eval_path

    parts = ['<h2 id="detection">Full-frame detection (issue 24)</h2>']
    found = [
        (k, json.loads(detector_eval_path(artifacts, k).read_text(encoding='utf-8')))
        for k in (1, 2)
        if artifacts is not None and detector_eval_path(artifacts, k).is_file()
    ]
    if not found:
        where = 'ART' if artifacts is None else str(artifacts)
        return parts[0] + (
            f'<p class="note">No detector evaluation under {e(where)}: run <code>ludo detector '
            'eval --data ROOT --split K --artifacts ART</code> first.</p>'
        )
    rows = []
    for split, report in found:
        for level, r in ((report.get('parts') or {}).get('test') or {}).items():
            rows.append(
                f'<tr><td>{split}</td><td>{e(level)}</td><td>{e(r.get("num_frames"))}</td>'
                f'<td>{e(r.get("num_gt"))}</td><td>{fmt(r.get("AP"))}</td>'
                f'<td>{fmt(r.get("AP50"))}</td><td>{fmt(r.get("AR100"))}</td></tr>'
            )
    paper = ''.join(f'<li>{e(level)}: {e(text)}</li>' for level, text in PAPER_DETECTION)
    parts += [
        '<p>COCO mAP@[.5:.95] (AP), AP50 and AR100 (pycocotools) of the class-agnostic vehicle '
        'detector on a seeded draw of the test environments\' panoramas, by occlusion level: '
        '<code>ludo detector eval --data ROOT --split K --artifacts ART --max-images 500 '
        '--sequences 100</code>.</p>',
        '<table><tr><th>split</th><th>level</th><th>frames</th><th>vehicles</th><th>AP</th>'
        '<th>AP50</th><th>AR100</th></tr>' + ''.join(rows) + '</table>',
        f'<p>The paper (Fig. 14a / 15a; real 8000 x 6000 frames, pretrained): <ul>{paper}</ul>'
        'Comparable as a shape only (vehicles of 1-7 px here, trained from scratch).</p>',
    ]
    return '\n'.join(parts)


def _failed_section(cells: list[dict[str, Any]]) -> str:
    failed = [c for c in cells if c.get('status') == 'failed']
    parts = [f'<h2 id="failed">Failed cells ({len(failed)})</h2>']
    if not failed:
        parts.append('<p>None: every cell finished.</p>')
    for c in failed:
        parts.append(
            f'<h3 class="failed">{e(c["cell_id"])}</h3>'
            f'<p>{e(label(c))}, split {e(c.get("split"))}, seed {e(c.get("seed"))}</p>'
            f'<pre>{e(c.get("error") or "(no error text recorded)")}</pre>'
        )
    return '\n'.join(parts)


def _cells_section(out_dir: Path, cells: list[dict[str, Any]]) -> str:
    head = (
        'cell',
        'method',
        'split',
        'seed',
        'status',
        'train return',
        'test return',
        'test strict reco.',
        'test episodes (oob)',
        'wall s',
        'config hash',
        'files',
    )
    rows = []
    for c in cells:
        test = c['stages'].get('test', {})
        train = c['stages'].get('train', {})
        links = []
        for rel, name in (
            (f'cells/{c["cell_id"]}/eval.json', 'eval.json'),
            (f'cells/{c["cell_id"]}/run/curves.png', 'curves'),
            (f'cells/{c["cell_id"]}/run/config.json', 'run config'),
        ):
            if (out_dir / rel).is_file():
                links.append(f'<a href="{e(rel)}">{name}</a>')
        klass = (
            ' class="failed"'
            if c.get('status') == 'failed'
            else (' class="reference"' if is_reference(str(c.get('method'))) else '')
        )
        # the runner gives each stage record the cell's whole wall time: the max, not the sum
        wall = max((float(s.get('wall_s') or 0.0) for s in c['stages'].values()), default=None)
        vals = [
            e(c['cell_id']),
            e(label(c)),
            e(c.get('split')),
            e(c.get('seed')),
            e(c.get('status')),
            fmt(train.get('return')),
            fmt(test.get('return')),
            fmt(test.get('strict_recognition')),
            f'{fmt(test.get("episodes"))} ({fmt(test.get("oob_episodes"))})',
            fmt(wall, 1),
            f'<code>{e(str(c.get("config_hash") or "")[:12])}</code>',
            ' '.join(links),
        ]
        rows.append(
            f'<tr{klass}>'
            + ''.join(
                f'<td class="num">{v}</td>' if 5 <= n <= 9 else f'<td>{v}</td>'
                for n, v in enumerate(vals)
            )
            + '</tr>'
        )
    return (
        f'<h2 id="cells">Cells ({len(cells)})</h2><div class="wide"><table><thead><tr>'
        + ''.join(f'<th>{h}</th>' for h in head)
        + '</tr></thead><tbody>'
        + ''.join(rows)
        + '</tbody></table></div>'
    )


def _provenance_section(records: list[dict[str, Any]]) -> str:
    parts = [
        '<h2 id="provenance">Provenance</h2><table><thead><tr><th>field</th><th>value</th>'
        '<th>records</th></tr></thead><tbody>'
    ]
    for key in ('config', 'package_version', 'backbone', 'cache_manifest_hash', 'config_hash'):
        counts: dict[str, int] = defaultdict(int)
        for r in records:
            counts[str(r.get(key) if r.get(key) is not None else '\u2014')] += 1
        if key == 'config_hash' and len(counts) > 4:
            parts.append(
                f'<tr><td>{key}</td><td>{len(counts)} distinct (one per method and override '
                f'set; per cell in the table above)</td><td class="num">{len(records)}</td></tr>'
            )
            continue
        for value in sorted(counts):
            parts.append(
                f'<tr><td>{key}</td><td><code>{e(value)}</code></td>'
                f'<td class="num">{counts[value]}</td></tr>'
            )
    parts.append('</tbody></table>')
    mixed = [
        k
        for k in ('package_version', 'backbone', 'cache_manifest_hash')
        if len({str(r.get(k)) for r in records}) > 1
    ]
    if mixed:
        parts.append(
            f'<p><strong>Mixed provenance</strong> in {", ".join(mixed)}: the cells were not all '
            'run from the same code, classifier or feature cache.</p>'
        )
    return '\n'.join(parts)


# ---------------------------------------------------------------- the page
def write_report(
    out_dir: Path,
    records: list[dict[str, Any]],
    suites: list[str],
    *,
    data_root: Path | None = None,
    artifacts: Path | None = None,
) -> Path:
    """Write ``out_dir/index.html`` (and its figures under ``out_dir/figures/``); returns its path.

    ``data_root``: the LUDO dataset the cells ran on, for the demo strips' images; without it
    the root in each cell's ``eval.json`` config (``data``) is tried, then the strips are text.
    ``artifacts``: where ``ludo detector eval`` wrote the detector's AP (its section).
    """
    out_dir = Path(out_dir)
    (out_dir / FIGURES).mkdir(parents=True, exist_ok=True)
    suites = list(suites)
    recs = [{**r, '_suites': record_suites(r, suites)} for r in records]
    cells = cells_of(records)
    written: set[str] = set()
    n_failed = sum(c.get('status') == 'failed' for c in cells)
    methods = sorted({label(c) for c in cells})
    seeds = sorted({str(c.get('seed')) for c in cells}, key=natural)
    tables = out_dir / 'tables.md'
    if tables.is_file():
        tables_html = markdown_to_html(tables.read_text(encoding='utf-8'))
    else:
        tables_html = (
            '<p class="note">tables.md is missing (the runner writes it after the cells).</p>'
        )
    body = [
        '<h1>LUDO benchmark report</h1>',
        f'<p>Suites: <b>{e(", ".join(suites))}</b>. {len(cells)} cells, '
        f'{len(cells) - n_failed} finished, <a href="#failed">{n_failed} failed</a>; '
        f'{len(methods)} methods; seeds {e(", ".join(seeds))}. Raw numbers: '
        '<a href="results.json">results.json</a>, <a href="tables.md">tables.md</a>.</p>',
        '<nav>'
        + '<a href="#tables">tables</a>'
        + ''.join(f'<a href="#suite-{slug(s)}">{e(s)}</a>' for s in suites)
        + '<a href="#demo">demo episodes</a><a href="#detection">detection</a>'
        '<a href="#failed">failed cells</a>'
        '<a href="#cells">cells</a>'
        '<a href="#provenance">provenance</a></nav>',
        '<h2 id="tables">Tables</h2>',
        tables_html,
        *(_suite_section(out_dir, s, recs, written) for s in suites),
        _demo_section(out_dir, recs, data_root, written),
        _detection_section(artifacts),
        _failed_section(cells),
        _cells_section(out_dir, cells),
        _provenance_section(records),
    ]
    page = (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f'<title>LUDO benchmark: {e(", ".join(suites))}</title>\n'
        # an empty icon: without it Chromium asks for favicon.ico and logs a failed load
        '<link rel="icon" href="data:,">\n'
        f'<style>{CSS}</style>\n</head>\n<body>\n' + '\n'.join(body) + '\n</body>\n</html>\n'
    )
    for stale in sorted((out_dir / FIGURES).glob('*.png')):
        rel = f'{FIGURES}/{stale.name}'
        if stale.name.startswith(OWN_FIGURES) and rel not in written:
            stale.unlink()
    for stale in sorted(out_dir.glob(f'{TRADEOFF}*.png')):
        if stale.name not in written:
            stale.unlink()
    return atomic_write(out_dir / INDEX, page)
