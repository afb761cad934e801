"""`ludo policy compare`: mean +- 95 % CI over seeds, the gap share."""

from __future__ import annotations

import json

import pytest

from ludo_bringup.cli import main
from ludo_policy.compare import mean_ci


def test_mean_ci_uses_student_t_over_seeds():
    m, ci = mean_ci([1.0, 2.0, 3.0])
    assert m == 2.0 and ci == pytest.approx(4.303 * 1.0 / 3**0.5, rel=1e-3)
    assert mean_ci([5.0]) == (5.0, None)


def test_compare_table_and_gap(tmp_path, capsys):
    def write(name, strict, ret):
        (tmp_path / name).write_text(
            json.dumps(
                {
                    'test': {
                        'return': ret,
                        'recognition_rate': strict,
                        'strict_recognition_rate': strict,
                        'distance': 1.0,
                        'oob_share': 0.0,
                    },
                    'config': {'method': 'x'},
                }
            )
        )

    for s, v in enumerate((0.50, 0.52, 0.48)):
        write(f'passive-s{s}.json', v, 0.0)
    for s, v in enumerate((0.80, 0.82, 0.78)):
        write(f'clear-view-s{s}.json', v, 0.3)
    for s, v in enumerate((0.74, 0.71, 0.77)):
        write(f'wmpl-s{s}.json', v, 0.2)
    out = tmp_path / 'table.md'
    assert (
        main(
            [
                'policy',
                'compare',
                *map(str, sorted(tmp_path.glob('*.json'))),
                '--order',
                'wmpl,passive',
                '--out',
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert text.splitlines()[2].startswith('| wmpl | test | 3 | 0.200 ±')
    assert (
        '80 % of the passive -> clear-view gap' in text and out.read_text().strip() == text.strip()
    )
    assert main(['policy', 'compare', str(tmp_path / 'nope.json')]) == 2


def test_curves_plot_from_real_runs(tmp_path, capsys):
    from ludo_policy.learners.config import make_config
    from ludo_policy.learners.loop import train
    from ludo_sim.aod.tables import synthetic_tables
    from ludo_sim.grid import GridSpec

    grid = GridSpec.regular(4, 4, 2)
    tables = synthetic_tables(grid, 3, seed=0, feature_dim=8, purified=True)
    runs = [
        train(
            make_config('map', 'smoke', seed=s),
            tables,
            tables,
            tmp_path / f'map-{s}',
            progress=False,
            log=lambda *a: None,
        )
        for s in (0, 1)
    ]
    ref = tmp_path / 'passive-s0.json'
    ref.write_text(json.dumps({'test': {'return': 0.1}, 'train': {'return': 0.1}}))
    png = tmp_path / 'fig.png'
    assert (
        main(['policy', 'compare', str(ref), '--curves', *map(str, runs), '--plot', str(png)]) == 0
    )
    assert png.stat().st_size > 10_000 and f'wrote {png}' in capsys.readouterr().out
    assert (
        main(['policy', 'compare', str(ref), '--curves', str(tmp_path), '--plot', str(png)]) == 2
    )


def test_curve_labels_tell_configurations_of_one_method_apart():
    """Seeds of one configuration are one curve; a --set override or another budget is another,
    named by what differs."""
    from ludo_policy.compare import _curve_label
    from ludo_policy.learners.config import make_config

    configs = [
        make_config('wmpl', 'quick', seed=0).to_dict(),
        make_config('wmpl', 'quick', seed=1).to_dict(),
        make_config('wmpl', 'quick', seed=0, double=True).to_dict(),
        make_config('wmpl', 'quick', seed=0, epochs=24).to_dict(),
        make_config('map', 'quick', seed=0, lr=1e-4).to_dict(),
    ]
    labels = [_curve_label(c, configs) for c in configs]
    assert labels[0] == labels[1] == 'wmpl (8 x 1500 ep., double=False)'
    assert labels[2] == 'wmpl (8 x 1500 ep., double=True)'
    assert labels[3] == 'wmpl (24 x 1500 ep., double=False)'
    assert labels[4] == 'map (8 x 1500 ep.)'  # the only map: nothing to tell apart


def test_occlusion_table_gives_return_and_share_by_start_level(tmp_path, capsys):
    """Where a policy wins or loses: strict recognition and strict return per start-view
    occlusion level, with each level's share of the episodes in the header."""

    def write(name, none_ret, partial_ret):
        levels = {
            'none': {
                'episodes': 75,
                'strict_recognition_rate': 0.7,
                'strict_return': none_ret,
                'moved_share': 0.5,
            },
            'partial': {
                'episodes': 25,
                'strict_recognition_rate': 0.3,
                'strict_return': partial_ret,
            },
        }
        metrics = dict.fromkeys(
            ('return', 'recognition_rate', 'strict_recognition_rate', 'distance', 'oob_share'), 0
        )
        (tmp_path / name).write_text(
            json.dumps({'test': dict(metrics, by_start_occlusion=levels), 'config': {}})
        )

    for s in range(2):
        write(f'passive-s{s}.json', 0.2, -0.24)
        write(f'wmpl-s{s}.json', 0.1 + 0.02 * s, -0.16)
    assert main(['policy', 'compare', *map(str, sorted(tmp_path.glob('*.json')))]) == 0
    text = capsys.readouterr().out
    assert (
        '| method (test) | start none (75 %): strict recognition | start none: strict return |'
        in text
    )
    assert 'start partial (25 %)' in text
    row = next(line for line in text.splitlines() if line.startswith('| wmpl | 0.700'))
    cells = [c.strip() for c in row.strip('|').split('|')]
    assert cells[2].startswith('0.110 ±') and cells[3] == '0.500 ± 0.000'
    assert cells[5] == '-0.160 ± 0.000' and cells[6] == '-'  # an older JSON without moved_share


def test_separation_sentence_is_computed_from_the_cis(tmp_path, capsys):
    """--separation: overlapping CIs say the evaluations do not tell the methods apart (with a
    pointer to the multi-seed tables), non-overlapping ones say on which side; one evaluation
    per method uses its CI over episodes."""

    def write(name, ret, ci):
        path = tmp_path / name
        path.write_text(json.dumps({'test': {'return': ret, 'return_ci95': ci}, 'config': {}}))
        return str(path)

    learned = write('wmpl+fb.json', 0.10, 0.01)
    passive = write('passive.json', 0.06, 0.01)
    tied = write('confident-stop.json', 0.095, 0.01)
    args = ['policy', 'compare', '--separation', 'wmpl+fb']
    assert main([*args, learned, passive, tied]) == 0
    text = ' '.join(capsys.readouterr().out.split())
    assert (
        'The learned policy wmpl+fb is not separated from confident-stop (their test return CIs '
        'overlap): these evaluations are too small to rank them (wmpl+fb is above passive' in text
    )
    assert 'wmpl+fb 0.100 ± 0.010, passive 0.060 ± 0.010, confident-stop 0.095 ± 0.010' in text
    assert 'episodes of one seed' in text and 'ros2_ws/src/ludo_policy/README.md' in text
    apart = write('confident-stop.json', 0.07, 0.01)
    assert main([*args, learned, passive, apart]) == 0
    text = ' '.join(capsys.readouterr().out.split())
    assert (
        'test return of wmpl+fb is above passive and confident-stop with non-overlapping' in text
    )
    assert 'One training seed' in text and 'not separated' not in text
    assert main([*args[:-1], 'nope', learned, passive]) == 2


def test_tradeoff_figure_has_one_point_per_method_and_results_folder(tmp_path, capsys):
    from ludo_policy.benchmark.report import tradeoff_points
    from ludo_policy.compare import tradeoff_records

    files = []
    for folder, shift in (('a-1', 0.0), ('b-1', 0.1)):
        (tmp_path / folder).mkdir()
        for method, strict, dist in (('passive', 0.5, 0.0), ('wmpl+fb', 0.7, 2.0)):
            for s in range(3):
                f = tmp_path / folder / f'{method}-s{s}.json'
                test = {'return': 0.1, 'recognition_rate': strict, 'oob_share': 0.0}
                test.update(strict_recognition_rate=strict - shift + 0.01 * s, distance=dist + s)
                f.write_text(json.dumps({'test': test}))
                files.append(f)
    points = {(p.label, p.split): p for p in tradeoff_points(tradeoff_records(files))}
    assert set(points) == {(m, g) for m in ('passive', 'wmpl+fb') for g in ('a-1', 'b-1')}
    learned = points['wmpl+fb', 'b-1']
    assert learned.seeds == 3 and not learned.reference and points['passive', 'a-1'].reference
    assert learned.distance == pytest.approx(3.0)
    assert learned.strict_recognition == pytest.approx(0.61)
    png = tmp_path / 'out' / 'tradeoff.png'
    assert main(['policy', 'compare', *map(str, files), '--tradeoff', str(png)]) == 0
    assert (
        png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and f'wrote {png}' in capsys.readouterr().out
    )
