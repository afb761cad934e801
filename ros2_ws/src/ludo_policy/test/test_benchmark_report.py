"""The benchmark report page (``ludo_policy.benchmark.report``) rendered in real headless Chromium.

The REPORT/ directory is written by hand here (results.json records, cells/<id>/eval.json with
per-episode rows, tables.md, a curves figure): the page is under test, not the runner. The demo
strips read real slices of a tiny synthetic world (the ``tiny`` preset on a 3 x 3 x 2 grid, two
targets, ~5 s). Chromium is Debian's (/usr/bin/chromium, ``scripts/install-chromium.sh``, which
``scripts/setup.sh`` runs), driven by Playwright's bundled driver; Playwright never downloads a
browser of its own here.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from ludo_msgs_py.actions import to_flat
from ludo_policy.benchmark.demo_strip import ViewImages, choose_episode, episode_steps, path_text
from ludo_policy.benchmark.report import markdown_to_html, write_report
from ludo_policy.cli import write_json

CHROMIUM = Path('/usr/bin/chromium')
# The machine's closed network: no background connections, no component updates, no QUIC.
CHROMIUM_ARGS = [
    '--no-sandbox',
    '--disable-gpu',
    '--disable-quic',
    '--no-first-run',
    '--disable-background-networking',
    '--disable-component-update',
    '--disable-sync',
]
SUITE = 'table2'
FAILED_CELL = 'table2-wmpl-split1-s1'
FAILED_ERROR = 'RuntimeError: loss is NaN at epoch 3 (retried once)'

# (env, start cell) of the three test episodes every method sees (fixed evaluation seeds), and
# each method's decisions in them. Episode 2 is the first whose start view is partially occluded.
STARTS = [('1-1-1/0', (1, 1, 0)), ('1-1-1/1', (2, 0, 0)), ('1-1-1/1', (0, 0, 0))]
DECISIONS = {
    'passive': [[('stop', 1)]] * 3,
    'random': [
        [('north', 1), ('stop', 1)],
        [('west', 1), ('up', 1), ('stop', 1)],
        [('north', 1), ('east', 4)],
    ],
    'wmpl': [
        [('up', 1), ('stop', 1)],
        [('north', 1), ('stop', 1)],
        [('east', 1), ('north', 1), ('up', 1), ('stop', 1)],
    ],
}
RECOGNISED = {
    'passive': [True, True, False],
    'random': [True, False, False],
    'wmpl': [True, True, True],
}
# test return, strict reco.
NUMBERS = {
    'passive': (0.61, 0.55),
    'random': (-0.42, 0.31),
    'wmpl': (0.93, 0.82),
}


def episode_rows(method: str) -> list[dict]:
    rows = []
    for k, ((env, start), decisions) in enumerate(zip(STARTS, DECISIONS[method])):
        actions = [to_flat(kind, rng) for kind, rng in decisions]
        oob = method == 'random' and k == 2
        row = {
            'episode': k,
            'env': env,
            'env_index': int(env[-1]),
            'start_view': 0,
            'start_cell': list(start),
            'actions': actions,
            'recognised': RECOGNISED[method][k] and not oob,
            'out_of_bounds': oob,
            'return': 1.0 if RECOGNISED[method][k] else -1.0,
            'distance': sum(r for kind, r in decisions if kind != 'stop'),
        }
        steps = episode_steps(row, 4)
        row['final_cell'] = list(steps[-1].cell or steps[-2].cell)
        rows.append(row)
    return rows


def make_report(root: Path) -> list[dict]:
    """REPORT/ as the runner leaves it: 3 methods x 2 splits x 2 seeds, one failed cell."""
    records = []
    for split in (1, 2):
        for method in ('passive', 'random', 'wmpl'):
            for seed in (0, 1):
                cell_id = f'{SUITE}-{method}-split{split}-s{seed}'
                failed = cell_id == FAILED_CELL
                ret, strict = NUMBERS[method]
                common = {
                    'suite': SUITE,
                    'method': method,
                    'overrides': {},
                    'split': split,
                    'seed': seed,
                    'config_hash': hashlib.sha256(f'{method}{split}'.encode()).hexdigest(),
                    'cache_manifest_hash': 'c0ffee' * 10,
                    'backbone': 'resnet18-3f2a',
                    'package_version': '0.1.0',
                    'cell_id': cell_id,
                }
                for stage in ('train', 'test'):
                    shift = 0.05 * seed + (0.1 if stage == 'train' else 0.0) - 0.1 * (split - 1)
                    records.append(
                        {
                            **common,
                            'stage': stage,
                            'status': 'failed' if failed else 'ok',
                            'error': FAILED_ERROR if failed else None,
                            'return': None if failed else ret + shift,
                            'recognition': None if failed else min(1.0, strict + 0.05 + shift),
                            'strict_recognition': None if failed else min(1.0, strict + shift),
                            'distance': None if failed else 1.5 + 0.5 * seed,
                            'episodes': 3,
                            'oob_episodes': 0,
                            'wall_s': 12.5,
                        }
                    )
                if failed:
                    continue
                summary = {'return': ret, 'strict_recognition_rate': strict, 'episodes': 3}
                write_json(
                    root / 'cells' / cell_id / 'eval.json',
                    {
                        'train': summary,
                        'test': {**summary, 'records': episode_rows(method)},
                        'config': {
                            'method': method,
                            'split': split,
                            'seed': seed,
                            'max_range': 4,
                            't_max': 10,
                            'oob': 'discard',
                        },
                    },
                )
                if method == 'wmpl':
                    save_png(root / 'cells' / cell_id / 'run' / 'curves.png', seed)
    write_json(root / 'results.json', {'records': records})
    (root / 'tables.md').write_text(
        '# Table II (split 1)\n\nmean \u00b1 95 % CI over 2 seeds; *paper* figures are real-data '
        'numbers.\n\n| method | test return | strict reco. |\n|:--|--:|--:|\n'
        '| **wmpl** | **0.93 \u00b1 0.3** | **0.82** |\n'
        '| passive | 0.61 \u00b1 0.3 | 0.55 |\n| random | -0.42 \u00b1 0.3 | 0.31 |\n',
        encoding='utf-8',
    )
    save_png(root / 'figures' / f'curves_{SUITE}_split1.png', 0)  # split 2 has none: a note
    return records


def save_png(path: Path, seed: int) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(4, 2.5))
    ax.plot(np.arange(10), np.cumsum(np.random.default_rng(seed).normal(size=10)))
    fig.savefig(path, dpi=60, metadata={'Software': None})
    plt.close(fig)


@pytest.fixture(scope='module')
def world(tmp_path_factory) -> Path:
    from ludo_sim.grid import GridSpec
    from ludo_sim.synth.presets import get_preset
    from ludo_sim.synth.world import generate_world

    root = tmp_path_factory.mktemp('report_world') / 'world'
    # the first generator's models: STARTS were picked for their occlusion labels in this world
    preset = dataclasses.replace(
        get_preset('tiny', occluders='v1', vehicles='plain'), trials=1, targets=2, open_trials=0
    )
    generate_world(
        root, preset, seed=0, workers=1, progress=False, grid=GridSpec.regular(nx=3, ny=3, nz=2)
    )
    return root


@pytest.fixture(scope='module')
def report(tmp_path_factory, world) -> tuple[Path, list[dict]]:
    """A written report (read-only for the tests: the ones that damage it work on a copy)."""
    out = tmp_path_factory.mktemp('REPORT')
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv('LUDO_CACHE_DIR', str(out.parent / 'cache'))
        records = make_report(out)
        write_report(out, records, [SUITE], data_root=world)
    return out, records


@pytest.fixture(scope='module')
def browser():
    if not CHROMIUM.is_file():
        pytest.skip(
            f'{CHROMIUM} is missing and scripts/install-chromium.sh could not install it '
            '(not root, or apt-get failed): the report page is not rendered'
        )
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:  # a pinned test requirement: not installed means setup was not re-run
        pytest.fail('playwright is not installed: run scripts/setup.sh (requirements-test.txt)')

    with tempfile.TemporaryDirectory(prefix='ludo-chromium-') as profile, sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            profile,
            executable_path=str(CHROMIUM),
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={'width': 1280, 'height': 900},
        )
        try:
            yield context
        finally:
            context.close()


def page_problems(context, index: Path) -> tuple[list[str], dict]:
    """Render ``index`` from disk; every problem a reader would see, and what was measured."""
    from PIL import Image

    page = context.new_page()
    problems: list[str] = []
    page.on(
        'console',
        lambda m: problems.append(f'console {m.type}: {m.text}') if m.type == 'error' else None,
    )
    page.on('pageerror', lambda exc: problems.append(f'page error: {exc}'))
    page.on(
        'requestfailed', lambda req: problems.append(f'failed request: {req.url} ({req.failure})')
    )
    try:
        page.goto(index.resolve().as_uri(), wait_until='load')
        images = page.evaluate(
            'Array.from(document.images).map(i => [i.getAttribute("src"), i.complete, '
            'i.naturalWidth])'
        )
        problems += [
            f'image not loaded: {src}'
            for src, complete, width in images
            if not complete or width == 0
        ]
        shot = np.asarray(
            Image.open(io.BytesIO(page.screenshot(full_page=True))).convert('L'), dtype=np.float64
        )
    finally:
        page.close()
    if shot.size == 0 or shot.std() < 5.0 or (shot < 200).mean() < 0.005:
        problems.append(
            f'blank screenshot: std {shot.std():.2f}, dark share {(shot < 200).mean():.4f}'
        )
    return problems, {'images': images, 'std': float(shot.std()), 'shape': shot.shape}


def test_report_renders_in_chromium(report, browser):
    out, _ = report
    problems, seen = page_problems(browser, out / 'index.html')
    assert problems == []
    srcs = {src for src, _, _ in seen['images']}
    assert {
        f'recognition_distance_{SUITE}.png',
        f'figures/bars_{SUITE}_split1.png',
        f'figures/bars_{SUITE}_split2.png',
        f'figures/curves_{SUITE}_split1.png',
    } <= srcs
    assert {f'figures/demo_split{s}_{m}.png' for s in (1, 2) for m in DECISIONS} <= srcs
    assert seen['shape'][0] > 900  # a full page, not the viewport of an empty one


def test_page_content(report):
    out, _ = report
    page = (out / 'index.html').read_text(encoding='utf-8')
    assert FAILED_CELL in page and FAILED_ERROR in page  # listed as failed, with its error
    # and no image or link to what it lacks
    assert f'cells/{FAILED_CELL}/run/curves.png' not in page
    assert '<strong>wmpl</strong>' in page and 'text-align:right' in page  # tables.md rendered
    assert 'c0ffee' * 10 in page and 'resnet18-3f2a' in page and '0.1.0' in page  # provenance
    assert (
        'episode 2: the first test episode where a method that moved recognises the target and '
        'one that stopped at once does not (start view partially occluded)'
    ) in page
    assert 'No training curves' in page  # split 2: the runner drew none
    for ref in ('http:', 'https:', '//cdn', 'src="/', 'href="/'):
        assert ref not in page  # nothing outside REPORT/


def test_recognition_against_distance_figure(report, tmp_path):
    """REPORT/recognition_distance_<suite>.png beside tables.md, on the page: one marker per
    method and split at (mean test distance, mean test strict recognition) over the finished
    seeds, 95 % CI bars both ways, labelled; pruned once its suite has no record."""
    from PIL import Image

    from ludo_policy.benchmark.report import TradeoffPoint, tradeoff_figure, tradeoff_points

    out, records = report
    png = out / f'recognition_distance_{SUITE}.png'
    assert (out / 'tables.md').is_file() and Image.open(png).size == (900, 650)
    page = (out / 'index.html').read_text(encoding='utf-8')
    assert f'<img src="recognition_distance_{SUITE}.png"' in page
    assert 'Who finds the clear view, at what flying cost' in page
    # the test records: strict = NUMBERS + 0.05 * seed - 0.1 * (split - 1), distance 1.5 + 0.5 *
    # seed; wmpl's split-1 seed 1 failed, so that marker is one seed without bars
    points = tradeoff_points(records)
    assert all(isinstance(p, TradeoffPoint) for p in points)
    assert [(p.label, p.split, p.reference, p.seeds) for p in points] == [
        (m, str(k), m != 'wmpl', 1 if (m, k) == ('wmpl', 1) else 2)
        for k in (1, 2)
        for m in ('wmpl', 'passive', 'random')  # learned first, then the reference rows
    ]
    for p in points:
        seeds = range(p.seeds)
        strict = [NUMBERS[p.label][1] + 0.05 * s - 0.1 * (int(p.split) - 1) for s in seeds]
        assert p.strict_recognition == pytest.approx(sum(strict) / len(strict))
        assert p.distance == pytest.approx(1.5 + 0.25 * (p.seeds - 1))
        if p.seeds == 1:
            assert p.strict_recognition_ci is None and p.distance_ci is None
        else:  # Student t, 1 degree of freedom: 12.706 sd / sqrt(2), sd = 0.05 (0.5) / sqrt(2)
            assert p.strict_recognition_ci == pytest.approx(12.706 * 0.025)
            assert p.distance_ci == pytest.approx(12.706 * 0.25)
    assert points[0].strict_recognition == pytest.approx(0.82)  # wmpl, split 1, seed 0 alone
    # what is drawn: the markers where the points are, their bars both ways, one label each
    import matplotlib.pyplot as plt

    fig = tradeoff_figure(points, 'test')
    ax = fig.axes[0]
    drawn = [c.lines[0].get_xydata().tolist() for c in ax.containers]
    assert drawn == [[[p.distance, p.strict_recognition]] for p in points]
    xbar, ybar = ax.containers[1].lines[2]  # passive on split 1
    x, y = points[1].distance, points[1].strict_recognition
    x_ci, y_ci = points[1].distance_ci, points[1].strict_recognition_ci
    assert ybar.get_segments()[0] == pytest.approx(np.array([[x, y - y_ci], [x, y + y_ci]]))
    assert xbar.get_segments()[0] == pytest.approx(np.array([[x - x_ci, y], [x + x_ci, y]]))
    labels = sorted(t.get_text() for t in ax.texts if t.get_text() != 'better: up and left')
    assert labels == sorted(f'{m} ({k})' for m in NUMBERS for k in (1, 2))
    assert ax.get_xlabel().startswith('test distance') and 'strict recognition' in ax.get_ylabel()
    plt.close(fig)
    # a report of another suite draws none of this one and prunes the stale file
    copy = shutil.copytree(out, tmp_path / 'REPORT')
    write_report(copy, records, ['table5'])
    assert not (copy / png.name).exists()


def test_missing_image_is_caught(report, browser, tmp_path):
    """The check can fail: a figure deleted after the page was written is reported by name."""
    out = shutil.copytree(report[0], tmp_path / 'REPORT')
    (out / 'figures' / f'bars_{SUITE}_split2.png').unlink()
    problems, _ = page_problems(browser, out / 'index.html')
    assert any(f'image not loaded: figures/bars_{SUITE}_split2.png' in p for p in problems), (
        problems
    )
    assert any('ERR_FILE_NOT_FOUND' in p or 'failed request' in p for p in problems), problems


def test_without_dataset_strips_are_text(report, browser, tmp_path):
    """No dataset, no tables.md, a cell without eval.json: notes and text, never a broken image."""
    out = shutil.copytree(report[0], tmp_path / 'REPORT')
    records = json.loads((out / 'results.json').read_text())['records']
    (out / 'tables.md').unlink()
    shutil.rmtree(out / 'cells' / f'{SUITE}-random-split1-s0')
    write_report(out, records, [SUITE])
    page = (out / 'index.html').read_text(encoding='utf-8')
    assert not list((out / 'figures').glob('demo_*.png'))  # stale strips of the first run pruned
    assert 'no dataset root given' in page and 'tables.md is missing' in page
    assert (
        'episode 2: the first test episode where a method that moved recognises the target and '
        'one that stopped at once does not (start-view occlusion unknown)'
    ) in page
    assert (
        '(0,0,0) \u2014east 1\u2192 (1,0,0) \u2014north 1\u2192 (1,1,0) \u2014up 1\u2192 (1,1,1) '
        '\u2014stop\u2192 \u21d2 recognised'
    ) in page  # wmpl
    problems, _ = page_problems(browser, out / 'index.html')
    assert problems == []


def test_rewrite_is_byte_identical(report, world, tmp_path, monkeypatch):
    out = shutil.copytree(report[0], tmp_path / 'REPORT')
    monkeypatch.setenv('LUDO_CACHE_DIR', str(tmp_path / 'cache'))

    def digest(root: Path) -> dict[str, str]:
        return {
            p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob('*'))
            if p.is_file()
        }

    before = digest(out)
    write_report(
        out, json.loads((out / 'results.json').read_text())['records'], [SUITE], data_root=world
    )
    assert digest(out) == before


def test_dataset_root_from_eval_json(report, world, tmp_path, monkeypatch):
    """Without ``data_root`` the strips find the dataset where each cell's eval.json says it is."""
    out = shutil.copytree(report[0], tmp_path / 'REPORT')
    monkeypatch.setenv('LUDO_CACHE_DIR', str(tmp_path / 'cache'))
    for path in (out / 'cells').glob('*/eval.json'):
        payload = json.loads(path.read_text())
        payload['config']['data'] = str(world)
        write_json(path, payload)
    for png in (out / 'figures').glob('demo_*.png'):
        png.unlink()
    write_report(out, json.loads((out / 'results.json').read_text())['records'], [SUITE])
    assert len(list((out / 'figures').glob('demo_*.png'))) == 6


def test_paths_and_episode_choice(world, monkeypatch, tmp_path):
    monkeypatch.setenv('LUDO_CACHE_DIR', str(tmp_path / 'cache'))
    images = ViewImages(world)
    assert [images.occlusion(env, cell) for env, cell in STARTS] == ['none', 'none', 'partial']
    oob = episode_rows('random')[2]
    steps = episode_steps(oob, 4, images.grid)
    assert [s.cell for s in steps] == [(0, 0, 0), (0, 1, 0), None]
    assert path_text(oob, steps).endswith('off the data region \u21d2 out of bounds')


def test_episode_choice_prefers_partial_starts_then_moving_paying():
    class Occlusion:  # the start views' occlusion labels, as ViewImages gives them
        def occlusion(self, env, cell):
            return {0: 'none', 1: 'none', 2: 'partial', 3: 'partial'}[cell[0]]

    def row(k, actions, recognised):
        return {
            'env': 'e/0',
            'start_cell': [k, 0, 0],
            'actions': actions,
            'recognised': recognised,
        }

    stop, north = to_flat('stop', 1), to_flat('north', 1)
    rows = {
        'passive': [row(k, [stop], r) for k, r in enumerate((True, False, True, False))],
        'wmpl': [row(k, [north, stop], r) for k, r in enumerate((False, True, False, True))],
    }
    assert choose_episode(rows, Occlusion())[0] == 3  # partial, and moving paid
    assert choose_episode(rows, None)[0] == 1  # no labels: the first where moving paid
    rows['wmpl'][3]['recognised'] = False
    k, why = choose_episode(rows, Occlusion())
    assert k == 2 and 'one method recognises and another does not' in why


def test_markdown_tables():
    got = markdown_to_html('## T\n\n| a | b |\n|---|:-:|\n| **1** | `x\\|y` |\n\ntext *em* <b>\n')
    assert got == (
        '<h3>T</h3>\n<div class="wide"><table><thead><tr><th>a</th>'
        '<th style="text-align:center">b</th></tr></thead>'
        '<tbody><tr><td><strong>1</strong></td><td style="text-align:center"><code>x|y</code></td>'
        '</tr></tbody></table></div>\n<p>text <em>em</em> &lt;b&gt;</p>'
    )


def test_detection_section_shows_the_detectors_ap_beside_the_papers(report, tmp_path):
    """``ludo detector eval``'s AP by occlusion level, under ``artifacts``, is a section of the
    page with its command and the paper's numbers; without it the section says what to run."""
    from ludo_sim.artifacts import detector_eval_path

    out, records = report
    copy = tmp_path / 'report'
    shutil.copytree(out, copy)
    art = tmp_path / 'art'
    levels = {
        'all': {'num_frames': 500, 'num_gt': 1740, 'AP': 0.045, 'AP50': 0.201, 'AR100': 0.116},
        'none': {'num_frames': 500, 'num_gt': 1204, 'AP': 0.058, 'AP50': 0.255, 'AR100': 0.14},
    }
    path = detector_eval_path(art, 1)
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({'parts': {'test': levels}}))
    page = write_report(copy, records, [SUITE], artifacts=art).read_text()
    section = page[page.index('id="detection"') :]
    assert '<td>1</td><td>all</td><td>500</td><td>1740</td><td>0.045</td><td>0.201</td>' in section
    assert 'ludo detector eval --data ROOT --split K --artifacts ART' in section
    assert 'SSD512 0.65' in section and 'href="#detection"' in page
    empty = write_report(copy, records, [SUITE], artifacts=tmp_path / 'none').read_text()
    assert 'No detector evaluation under' in empty
