"""``ludo detector train|eval`` end to end on the generator's tiny world: the smoke config trains
and saves, the evaluation writes COCO scores per occlusion level and a tracking score, and a
missing checkpoint is one line naming the command that makes it (exit 2)."""

from __future__ import annotations

import json

import pytest

pytestmark = [pytest.mark.slow]  # shares the session's tiny world (built once per run)


def test_train_then_eval_writes_scores_by_level(trained_tiny_world, tmp_path, capsys) -> None:
    from ludo_bringup.cli import main

    root, art = trained_tiny_world['root'], tmp_path / 'art'
    common = ['--data', str(root), '--split', '1', '--artifacts', str(art), '--no-progress']
    common += ['--threads', '1']
    assert main(['detector', 'eval', *common]) == 2
    assert 'run `ludo detector train' in capsys.readouterr().err
    assert main(['detector', 'train', '--config', 'smoke', *common]) == 0
    assert (art / 'detector/split1/detector.pt').is_file()
    out = tmp_path / 'eval.json'
    args = ['detector', 'eval', '--max-images', '12', '--sequences', '3', '--json', str(out)]
    assert main([*args, *common]) == 0
    report = json.loads(out.read_text())
    levels = report['parts']['test']
    assert set(levels) == {'all', 'none', 'partial'}
    assert levels['all']['num_frames'] == 12
    assert levels['all']['num_gt'] == levels['none']['num_gt'] + levels['partial']['num_gt'] > 0
    for level in levels.values():
        assert 0.0 <= level['AP50'] <= 1.0 or level['num_gt'] == 0
    assert report['tracking']['test']['flights'] == 3
    assert json.loads((art / 'detector/split1/detector_eval.json').read_text()) == report
