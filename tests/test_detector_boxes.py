"""Detector boxes instead of annotation boxes (issue 24, items 3-4), on the generator's tiny world.

The patch camera the replay publishes puts the slice's centre where the target is in the full
frame; ``ludo detector cache`` (smoke-sized detector) writes view tables that ``ludo policy
eval`` runs on, the same episodes as on the annotation cache; ``ludo run --boxes detector``
refuses a missing or foreign detector in one line before anything starts, and (slow) flies
episodes end to end through the detection node, recorded and evaluated by ``ludo bag eval``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ludo_bringup.cli import main

LUDO = Path(sys.executable).with_name('ludo')


@pytest.fixture(scope='module')
def detector_world(trained_tiny_world, tmp_path_factory, ludo_index_cache):
    """The tiny world, a smoke-sized detector and its detector-box tables (test part)."""
    root, art = trained_tiny_world['root'], trained_tiny_world['art']
    base = tmp_path_factory.mktemp('detector_boxes')
    det_art, out = base / 'det', base / 'out'
    common = ['--data', str(root), '--split', '1', '--no-progress', '--threads', '1']
    with ludo_index_cache(trained_tiny_world['index']):
        assert (
            main(['detector', 'train', '--config', 'smoke', '--artifacts', str(det_art)] + common)
            == 0
        )
        detector = det_art / 'detector' / 'split1' / 'detector.pt'
        cache = ['detector', 'cache', '--artifacts', str(art), '--out', str(out)] + common
        assert main(cache + ['--detector', str(detector)]) == 0
    return {**trained_tiny_world, 'detector': detector, 'out': out}


def test_the_patch_camera_looks_where_the_target_is_in_the_full_frame(
    detector_world, ludo_index_cache
) -> None:
    from ludo_perception.detection_core import PanoramaCamera, SliceCamera, slice_aim
    from ludo_sim.dataset import LudoDataset
    from ludo_sim.geodesy import GeoOrigin
    from ludo_sim.replay import patch_camera

    root = detector_world['root']
    world = json.loads((root / 'world.json').read_text())
    camera = PanoramaCamera.from_hfov(*world['panorama_size'], world['panorama_hfov_deg'])
    with ludo_index_cache(detector_world['index']):
        ds = LudoDataset.open(root)
    errors = []
    for env in ds.env_ids[:2]:
        origin = GeoOrigin.from_dict(ds.origin(env))
        for target in ds.targets(env):
            for ann in target.views:
                if ann is None or ann.occlusion != 'none':
                    continue
                obj = next(
                    o
                    for o in ds.panorama(env, ds.cell_of(ann)).objects
                    if o.target_id == target.target_id
                )
                patch = SliceCamera(ann.image_width, ann.image_height, *patch_camera(ann, origin))
                u, v = slice_aim(camera, patch)
                x0, y0, x1, y1 = obj.bbox
                errors.append(np.hypot(u - (x0 + x1) / 2, v - (y0 + y1) / 2))
    assert len(errors) > 50
    # the annotated panorama box is whole pixels (its centre on a 0.5 px lattice)
    assert np.median(errors) < 0.5 and np.percentile(errors, 95) < 1.0, np.percentile(errors, 95)


def test_detector_cache_writes_tables_policy_eval_runs_on(detector_world, tmp_path) -> None:
    from ludo_perception.detector_cache import LOST_FILE, lost_share
    from ludo_sim.aod.tables import load_tables

    out, art = detector_world['out'], detector_world['art']
    det, ann = load_tables(out, 1, 'test'), load_tables(art, 1, 'test')
    assert det.env_names == ann.env_names
    assert (det.valid == ann.valid).all() and (det.localisable == ann.localisable).all()
    assert det.meta['boxes']['source'] == 'detector'
    lost = np.load(out / 'cache' / 'split1' / 'test' / LOST_FILE)
    assert lost.shape == det.valid.shape and lost.dtype == bool
    assert (out / 'perception' / 'split1' / 'classifier.pt').is_file()
    runs = {}
    for name, where in (('det', out), ('ann', art)):
        path = tmp_path / f'{name}.json'
        argv = ['policy', 'eval', '--method', 'passive', '--artifacts', str(where), '--split', '1']
        argv += ['--parts', 'test', '--episodes', '40', '--records', '--json', str(path)]
        assert main(argv) == 0
        runs[name] = json.loads(path.read_text())['test']['records']
    # the same episodes on both tables (the flags that schedule them are the annotation cache's)
    assert [(r['env'], r['start_view']) for r in runs['det']] == [
        (r['env'], r['start_view']) for r in runs['ann']
    ]
    assert 0.0 <= lost_share(runs['det'], lost) <= 1.0


@pytest.mark.parametrize(
    'extra, message',
    [
        (['--detector', 'NOPE.pt'], 'detector checkpoint NOPE.pt does not exist'),
        (['--detector', 'WORLD'], 'is not a LUDO detector checkpoint: not a torch file'),
        ([], 'detector checkpoint ART/detector/split1/detector.pt does not exist'),
    ],
)
def test_run_with_detector_boxes_refuses_a_bad_detector_before_anything_starts(
    detector_world, extra, message, capsys
) -> None:
    root, art = detector_world['root'], detector_world['art']
    extra = [str(root / 'world.json') if e == 'WORLD' else e for e in extra]
    argv = ['run', '--data', str(root), '--artifacts', str(art), '--method', 'oracle']
    assert main(argv + ['--boxes', 'detector', *extra]) == 2
    err = capsys.readouterr().err
    assert message.replace('ART', str(art)) in err and len(err.strip().splitlines()) == 1, err
    assert 'started' not in err


def test_detector_flag_needs_detector_boxes(detector_world, capsys) -> None:
    root, art = detector_world['root'], detector_world['art']
    argv = ['run', '--data', str(root), '--artifacts', str(art), '--method', 'oracle']
    assert main(argv + ['--detector', str(detector_world['detector'])]) == 2
    assert '--detector: only with --boxes detector' in capsys.readouterr().err


@pytest.mark.slow  # the graph with the detection node: ~20 s quiet, a minute loaded
@pytest.mark.ros
def test_run_with_detector_boxes_end_to_end_recorded_and_evaluated(
    detector_world, tmp_path
) -> None:
    root, out = detector_world['root'], detector_world['out']
    bag, result = tmp_path / 'run.mcap', tmp_path / 'run.json'
    env = {**os.environ, 'LUDO_CACHE_DIR': str(detector_world['index'])}
    argv = [str(LUDO), 'run', '--data', str(root), '--artifacts', str(out), '--method', 'oracle']
    argv += [
        '--episodes',
        '5',
        '--boxes',
        'detector',
        '--detector',
        str(detector_world['detector']),
    ]
    argv += ['--record', str(bag), '--json', str(result), '--no-progress']
    argv += ['--log-dir', str(tmp_path / 'logs')]
    res = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    logs = ''.join(p.read_text()[-2000:] for p in sorted((tmp_path / 'logs').glob('*.log')))
    assert res.returncode == 0, res.stdout + res.stderr + logs
    assert 'detection (pid' in res.stderr
    # every frame got a box from the detection node; lost ones are counted, not skipped
    assert '[detection] detected in ' in logs and 'target: ' in logs
    assert ' 0 failed' in logs  # the replay: every episode answered by perception
    records = json.loads(result.read_text())['test']['records']
    assert len(records) == 5
    evaluated = tmp_path / 'eval.json'
    res = subprocess.run(
        [str(LUDO), 'bag', 'eval', str(bag), '--json', str(evaluated)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert 'target lost (no detection at it) at ' in res.stdout
    summary = json.loads(evaluated.read_text())['test']
    lost = summary['target_lost']
    assert lost['final_views'] == 5 and 0.0 <= lost['final_lost_share'] <= 1.0
    counted = [r['recognised'] for r in records if not r['out_of_bounds']]
    assert summary['recognition_rate'] == pytest.approx(np.mean(counted))
