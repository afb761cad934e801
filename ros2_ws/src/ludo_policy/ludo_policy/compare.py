"""``ludo policy compare``: one table of methods over seeds,
mean +- 95 % CI, from `ludo policy eval` JSONs.

Each input file is one (method, seed) evaluation (``ludo policy eval ... --json FILE``); files are
grouped by method (``config.method``, or the run directory's ``config.json`` method for
``--policy`` runs, or ``--label`` from the file name pattern ``<method>-s<seed>.json``). For every
method and part the per-seed metric values are averaged and given a 95 % confidence half-width
over seeds (Student t, n - 1 degrees of freedom): seeds, not episodes, are the unit of
replication of a learning result.
"""

from __future__ import annotations

import json
import math
import re
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any

from ludo_policy.run_manifest import RUN_CONFIG, run_method

COLUMNS = (
    ('return', 'return'),
    ('recognition_rate', 'recognition'),
    ('distance', 'distance'),
    ('oob_share', 'oob share'),
    ('strict_recognition_rate', 'strict recognition'),
)
# two-sided 95 % Student t quantiles by degrees of freedom (1..30); normal beyond
T95 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)


def mean_ci(values: list[float]) -> tuple[float, float | None]:
    n = len(values)
    m = sum(values) / n
    if n < 2:
        return m, None
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1))
    t = T95[n - 2] if n - 2 < len(T95) else 1.96
    return m, t * sd / math.sqrt(n)


def format_mean_ci(values: list[float]) -> str:
    """``mean ± CI`` to 3 decimals (the mean alone for one seed, '-' for none)."""
    if not values:
        return '-'
    m, ci = mean_ci(values)
    return f'{m:.3f}' if ci is None else f'{m:.3f} ± {ci:.3f}'


def method_of(path: Path, payload: dict[str, Any]) -> str:
    match = re.match(r'(.+?)-s\d+$', path.stem)
    if match:
        return match.group(1)
    cfg = payload.get('config', {})
    if cfg.get('method') and cfg['method'] != 'learned':
        return cfg['method']
    policy = cfg.get('policy')
    if policy and (Path(policy) / RUN_CONFIG).is_file():
        return run_method(policy) or Path(policy).name
    return path.stem


def collect(files: list[Path]) -> dict[str, dict[str, dict[str, list[float]]]]:
    """method -> part -> metric -> per-seed values (also ``return_ci95``, each evaluation's CI
    over its episodes, where it records one); per start-view occlusion level also
    ``<level>_start_strict_recognition``, ``<level>_start_strict_return``,
    ``<level>_start_moved_share`` (episodes that moved at all) and ``<level>_start_share`` (the
    level's share of the episodes)."""
    table: dict[str, dict[str, dict[str, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
    for path in files:
        try:
            payload = json.loads(path.read_text(encoding='utf-8'))
        except UnicodeDecodeError:
            raise ValueError(
                f'{path}: not a `ludo policy eval` JSON file (not UTF-8 text: a binary file?)'
            ) from None
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f'{path}: not a readable `ludo policy eval` JSON ({exc})') from None
        parts = (
            [payload.get(part) for part in ('train', 'test')] if isinstance(payload, dict) else []
        )
        if not any(isinstance(p, dict) for p in parts) or not all(
            p is None or isinstance(p, dict) for p in parts
        ):
            raise ValueError(
                f'{path}: not a `ludo policy eval` JSON file (expected an object with a "train" '
                'and/or "test" summary)'
            )
        method = method_of(path, payload)
        for part in ('train', 'test'):
            if part not in payload:
                continue
            for key in (*(k for k, _ in COLUMNS), 'return_ci95'):
                value = payload[part].get(key)
                if value is not None:
                    table[method][part][key].append(float(value))
            levels = payload[part].get('by_start_occlusion') or {}
            episodes = sum(int(row.get('episodes', 0)) for row in levels.values())
            for level, row in levels.items():
                metrics = table[method][part]
                metrics[f'{level}_start_strict_recognition'].append(
                    float(row['strict_recognition_rate'])
                )
                for key in ('strict_return', 'moved_share'):
                    if key in row:
                        metrics[f'{level}_start_{key}'].append(float(row[key]))
                if episodes:
                    metrics[f'{level}_start_share'].append(int(row['episodes']) / episodes)
    return table


def tradeoff_records(files: list[Path]) -> list[dict[str, Any]]:
    """One test record per file for the recognition / distance figure
    (``benchmark.report.tradeoff_points``): its method, its folder's name as the group (one
    results folder per world and split, e.g. ``res/a-1/``), test distance and strict
    recognition. Files are read as ``collect`` reads them (call it first: it names bad files)."""
    records = []
    for path in files:
        payload = json.loads(path.read_text(encoding='utf-8'))
        test = payload.get('test') if isinstance(payload, dict) else None
        if not isinstance(test, dict):
            continue
        records.append(
            {
                'stage': 'test',
                'status': 'ok',
                'method': method_of(path, payload),
                'split': path.resolve().parent.name,
                'distance': test.get('distance'),
                'strict_recognition': test.get('strict_recognition_rate'),
            }
        )
    return records


def format_markdown(
    table: dict[str, dict[str, dict[str, list[float]]]],
    order: list[str] | None = None,
    parts: tuple[str, ...] = ('train', 'test'),
) -> str:
    methods = [m for m in (order or []) if m in table] + sorted(
        m for m in table if m not in (order or [])
    )
    head = '| method | part | seeds | ' + ' | '.join(label for _, label in COLUMNS) + ' |'
    lines = [head, '|' + '---|' * (3 + len(COLUMNS))]
    for method in methods:
        for part in parts:
            metrics = table[method].get(part)
            if not metrics:
                continue
            cells = []
            seeds = max(len(v) for v in metrics.values())
            for key, _ in COLUMNS:
                cells.append(format_mean_ci(metrics.get(key, [])))
            lines.append(f'| {method} | {part} | {seeds} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def format_occlusion_markdown(
    table,
    order: list[str] | None = None,
    part: str = 'test',
    levels: tuple[str, ...] = ('none', 'partial'),
) -> str:
    """Strict recognition and strict return by the start view's occlusion level: where an
    active policy has to earn its keep (partial starts) and where moving can only cost (clear
    starts), and the share of episodes that moved at all when the evaluations record it. The
    header gives each level's share of the episodes."""
    methods = [m for m in (order or []) if m in table] + sorted(
        m for m in table if m not in (order or [])
    )

    shares = {}
    for lv in levels:
        values = [v for m in methods for v in table[m].get(part, {}).get(f'{lv}_start_share', [])]
        shares[lv] = f' ({100 * sum(values) / len(values):.0f} %)' if values else ''
    moved = any(
        table[m].get(part, {}).get(f'{lv}_start_moved_share') for m in methods for lv in levels
    )
    head = []
    for lv in levels:
        head += [f'start {lv}{shares[lv]}: strict recognition', f'start {lv}: strict return']
        head += [f'start {lv}: moved'] if moved else []
    lines = [f'| method ({part}) | ' + ' | '.join(head) + ' |', '|' + '---|' * (1 + len(head))]
    for method in methods:
        metrics = table[method].get(part, {})
        cells = []
        for lv in levels:
            cells.append(format_mean_ci(metrics.get(f'{lv}_start_strict_recognition', [])))
            cells.append(format_mean_ci(metrics.get(f'{lv}_start_strict_return', [])))
            if moved:
                cells.append(format_mean_ci(metrics.get(f'{lv}_start_moved_share', [])))
        if any(c != '-' for c in cells):
            lines.append(f'| {method} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def gap_closed(
    table,
    method: str,
    low: str = 'passive',
    high: str = 'clear-view',
    key: str = 'strict_recognition_rate',
    part: str = 'test',
) -> float | None:
    """Share of the low -> high gap (strict recognition, test) that ``method`` closes."""
    try:
        m = mean_ci(table[method][part][key])[0]
        lo = mean_ci(table[low][part][key])[0]
        hi = mean_ci(table[high][part][key])[0]
    except (KeyError, ZeroDivisionError):
        return None
    return None if hi == lo else (m - lo) / (hi - lo)


# the rows a learned policy has to beat to claim anything (`--separation`)
SEPARATION_REFERENCES = ('passive', 'confident-stop')
RESULTS_POINTER = (
    'the multi-seed mini-world tables in ros2_ws/src/ludo_policy/README.md '
    '("The default learner: wmpl+fb", Results)'
)


def return_interval(
    table, method: str, part: str = 'test'
) -> tuple[float, float | None, str] | None:
    """(mean, 95 % CI half-width, what the CI is over) of ``method``'s return on ``part``: over
    seeds with two or more, else over the episodes of its one evaluation (its ``return_ci95``;
    the spread between training seeds is not in that one). None without a return."""
    metrics = table.get(method, {}).get(part, {})
    values = metrics.get('return', [])
    if not values:
        return None
    m, ci = mean_ci(values)
    if ci is not None:
        return m, ci, f'{len(values)} seeds'
    episode_ci = metrics.get('return_ci95', [])
    return m, (episode_ci[0] if episode_ci else None), 'the episodes of one seed'


def _names(names: list[str]) -> str:
    return names[0] if len(names) == 1 else ', '.join(names[:-1]) + ' and ' + names[-1]


def separation(
    table,
    method: str,
    references: tuple[str, ...] = SEPARATION_REFERENCES,
    part: str = 'test',
) -> str | None:
    """One sentence, from the numbers: is ``method``'s return on ``part`` separated from each
    reference's (their 95 % CIs do not overlap), and on which side. Overlapping (or missing)
    CIs say the evaluations do not tell them apart, never that one wins. None when ``method``
    or every reference lacks a return."""
    own = return_interval(table, method, part)
    refs = [(r, return_interval(table, r, part)) for r in references if r != method]
    refs = [(r, iv) for r, iv in refs if iv is not None]
    if own is None or not refs:
        return None
    m, ci, _ = own

    def shown(name: str, iv: tuple[float, float | None, str]) -> str:
        return f'{name} {iv[0]:.3f}' + ('' if iv[1] is None else f' ± {iv[1]:.3f}')

    over = ' and '.join(sorted({iv[2] for iv in [own, *(iv for _, iv in refs)]}))
    numbers = (
        f'{part.capitalize()} return: '
        + ', '.join(shown(n, iv) for n, iv in [(method, own), *refs])
        + f' (95 % CIs over {over}).'
    )
    unknown = [r for r, iv in refs if ci is None or iv[1] is None]
    apart = {r: iv for r, iv in refs if r not in unknown and abs(m - iv[0]) > ci + iv[1]}
    tied = [r for r, _ in refs if r not in unknown and r not in apart]
    above = [r for r, iv in apart.items() if m > iv[0]]
    below = [r for r, iv in apart.items() if m < iv[0]]
    side = [
        f'{word} {_names(names)}' for word, names in (('above', above), ('below', below)) if names
    ]
    if tied or unknown:
        why = [f'{_names(tied)} (their {part} return CIs overlap)'] if tied else []
        why += [f'{_names(unknown)} (no CI to tell)'] if unknown else []
        text = (
            f'The learned policy {method} is not separated from '
            + ' nor from '.join(why)
            + ': these evaluations are too small to rank them'
        )
        if side:
            text += f' ({method} is {" and ".join(side)} with non-overlapping CIs)'
        return f'{text}. {numbers} See {RESULTS_POINTER}.'
    text = (
        f'On these evaluations the {part} return of {method} is {" and ".join(side)} with '
        f'non-overlapping 95 % CIs. {numbers}'
    )
    if over == 'the episodes of one seed':
        text += (
            ' One training seed: the spread between seeds is not in these CIs; see '
            f'{RESULTS_POINTER}.'
        )
    return text


_SEED_FIELDS = ('seed', 'threads')  # fields that make runs seeds of one configuration


def _config_defaults() -> dict:
    import dataclasses

    from ludo_policy.learners.config import LearnerConfig

    return {f.name: f.default for f in dataclasses.fields(LearnerConfig) if f.name != 'method'}


def _curve_label(cfg: dict, all_configs: list[dict]) -> str:
    """``method (epochs x episodes ep.)`` plus the fields in which this configuration differs
    from the other plotted ones of the same method (e.g. ``double=True``)."""
    same = [c for c in all_configs if c.get('method') == cfg.get('method')]
    varying = sorted(
        k
        for k in cfg
        if k not in (*_SEED_FIELDS, 'method', 'epochs', 'episodes_per_epoch')
        and len({json.dumps(c.get(k), sort_keys=True) for c in same}) > 1
    )
    extra = ''.join(f', {k}={cfg.get(k)}' for k in varying)
    return (
        f'{cfg.get("method")} ({cfg.get("epochs")} x {cfg.get("episodes_per_epoch")} ep.{extra})'
    )


def plot_curves(
    run_dirs: list[Path],
    out: Path,
    references: dict[str, dict[str, dict[str, list[float]]]] | None = None,
    key: str = 'return',
) -> Path:
    """Fig. 16 style: per method (runs grouped by their config.json method), the mean over seeds of
    ``train_<key>`` (solid) and ``test_<key>`` (dashed) against training episodes with a min-max
    band, and the test value of each reference method (from
    ``references``, a ``collect`` table) as a line."""
    import csv

    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    by_config: dict[str, list[dict[str, list[float]]]] = defaultdict(list)
    configs: dict[str, dict] = {}
    for run in run_dirs:
        curves = run / 'curves.csv'
        if not curves.is_file():
            raise ValueError(f'{run}: no curves.csv (not a LUDO learner run directory)')
        saved = run / 'config.json'
        if not saved.is_file():  # SB3 runs have one since it is written by train_sb3 too
            raise ValueError(f'{run}: no config.json (not a complete `ludo policy train` run)')
        # a field added after the run was made has its default there (the old behaviour)
        cfg = {**_config_defaults(), **json.loads(saved.read_text())}
        cfg.setdefault('method', run.name)
        # the seeds of one configuration are one curve; another budget or --set is another
        group = json.dumps({k: v for k, v in cfg.items() if k not in _SEED_FIELDS}, sort_keys=True)
        configs[group] = cfg
        with curves.open() as fh:
            rows = list(csv.DictReader(fh))
        by_config[group].append(
            {
                c: [float(r[c]) if r[c] not in ('', 'None') else np.nan for r in rows]
                for c in ('episodes', f'train_{key}', f'test_{key}')
            }
        )
    groups = {
        _curve_label(configs[g], list(configs.values())): runs for g, runs in by_config.items()
    }
    fig, (ax_train, ax_test) = plt.subplots(1, 2, figsize=(12, 5), sharey=True)
    for index, (method, runs) in enumerate(sorted(groups.items())):
        color = f'C{index}'
        n = min(len(r['episodes']) for r in runs)
        x = np.asarray(runs[0]['episodes'][:n])
        for ax, part in ((ax_train, 'train'), (ax_test, 'test')):
            y = np.asarray([r[f'{part}_{key}'][:n] for r in runs])
            with warnings.catch_warnings():  # an all-NaN epoch (every episode off the grid): a gap
                warnings.simplefilter('ignore', RuntimeWarning)
                mean, low, high = (f(y, axis=0) for f in (np.nanmean, np.nanmin, np.nanmax))
            ax.plot(x, mean, color=color, label=f'{method} ({len(runs)} seeds)')
            ax.fill_between(x, low, high, color=color, alpha=0.2)
    for index, (method, parts) in enumerate(sorted((references or {}).items())):
        for ax, part in ((ax_train, 'train'), (ax_test, 'test')):
            values = parts.get(part, {}).get(key)
            if values:
                ax.axhline(
                    mean_ci(values)[0], color=f'C{index + len(groups)}', ls=':', label=method
                )
    for ax, part in ((ax_train, 'train'), (ax_test, 'test')):
        ax.set_title(f'{part} environments')
        ax.set_xlabel('training episodes')
        ax.grid(alpha=0.3)
    ax_train.set_ylabel(key)
    # below the axes: inside, a long legend hides the curves
    handles, names = ax_test.get_legend_handles_labels()
    fig.legend(handles, names, fontsize=8, loc='lower center', ncol=2, frameon=False)
    fig.tight_layout(rect=(0, 0.045 * ((len(names) + 1) // 2), 1, 1))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
