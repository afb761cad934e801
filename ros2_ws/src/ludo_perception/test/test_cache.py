"""Per-view cache on a hand-made world: contents, resume, fingerprint invalidation, load_tables."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from ludo_perception.cache import (
    PARTIAL_DIR,
    BuildLock,
    CacheLockedError,
    CacheMismatchError,
    CacheTarget,
    build_tables,
    cache_dir,
    load_probabilities,
    memory_per_env,
    verify_cache,
)
from ludo_perception.inference import Inference
from ludo_perception.models import Classifier, FeatureBackbone
from ludo_perception.purify import MaskPurifier, NonePurifier
from ludo_sim.aod.tables import CacheMissingError, load_tables
from ludo_sim.grid import GridSpec

torch.set_num_threads(1)
GRID = GridSpec.regular(nx=3, ny=2, nz=1)  # 6 views


@pytest.fixture
def setup(tmp_path, world_factory):
    root = tmp_path / 'data'
    world = world_factory(root, num_targets=3, num_views=GRID.num_views, full_every=4)
    targets = [CacheTarget(name, cls, views) for name, cls, views in world]
    clf = Classifier.create('resnet18', input_size=32)
    clf_path = clf.save(tmp_path / 'art' / 'classifier.pt')
    clf = Classifier.load(clf_path)
    # The cache's logic is tested here, the engines in test_inference: fp32 torch, not auto's
    # OpenVINO (each fresh random network is converted and compiled again, ~3-8 s a build)
    clf.inference = Inference(precision='fp32', engine='torch')
    # = slice size: no resize; the trunk runs as the classifier does
    backbone = FeatureBackbone.from_classifier(clf, 64, {'sha256': 'test'})
    return root, targets, clf, clf_path, backbone


def build(out, setup, purifier=None, **kw):
    root, targets, clf, clf_path, backbone = setup
    kw.setdefault('log', lambda *_: None)
    return build_tables(
        out,
        root,
        GRID,
        targets,
        clf,
        clf_path,
        backbone,
        purifier or MaskPurifier(),
        chunk_envs=2,
        batch_size=4,
        progress=False,
        **kw,
    )


def test_cache_contents_match_the_data(tmp_path, setup):
    root, targets, clf, _, backbone = setup
    tables = build(tmp_path / 'cache', setup)
    assert tables.num_envs == 3 and tables.num_views == 6 and tables.feature_dim == 512
    assert isinstance(tables.features, np.memmap) and tables.features.dtype == np.float16
    np.testing.assert_array_equal(tables.class_index, [t.class_index for t in targets])
    # view 5 is missing in every env; view 3 is fully occluded
    assert not tables.valid[:, 5].any() and (tables.predicted[:, 5] == -1).all()
    assert tables.valid[:, :5].all()
    assert not tables.localisable[:, 3].any() and tables.localisable[:, [0, 1, 2, 4]].all()
    assert (tables.occlusion[:, 3] == 2).all() and (tables.occlusion[:, 0] == 0).all()
    np.testing.assert_allclose(tables.bbox[:, 3], [[0.33, 0.33, 0.67, 0.67]] * 3, atol=0.01)
    np.testing.assert_allclose(tables.azimuth[0, :5], [0, 10, 20, 30, 40])
    # predictions are the classifier's on the crop; features the backbone's on the slice
    from ludo_perception.data import crop_box
    from ludo_sim.images import read_rgb

    ann = targets[1].views[2]
    image = read_rgb(root / ann.slice_path)
    probs = clf.predict(crop_box(image, ann.bbox, clf.crop_margin, clf.input_size)[None])
    assert tables.predicted[1, 2] == probs.argmax()
    assert tables.confidence[1, 2] == pytest.approx(probs.max(), abs=1e-5)
    np.testing.assert_allclose(
        tables.features[1, 2], backbone.features(image[None])[0], rtol=1e-2, atol=1e-3
    )
    assert not np.array_equal(tables.features[1, 2], tables.features_purified[1, 2])
    probs_all = np.load(tmp_path / 'cache' / 'probabilities.npy')
    assert probs_all.shape == (3, 6, 10)
    assert not (tmp_path / 'cache' / PARTIAL_DIR).exists()
    assert memory_per_env(tables)['features'] == 6 * 512 * 2


def test_up_to_date_cache_is_reused_and_mismatch_rebuilds(tmp_path, setup):
    out = tmp_path / 'cache'
    build(out, setup)
    stamp = (out / 'tables.json').stat().st_mtime_ns
    build(out, setup)
    assert (out / 'tables.json').stat().st_mtime_ns == stamp  # reused, not rewritten
    with pytest.raises(CacheMismatchError, match='purifier.name'):
        build(out, setup, NonePurifier(), no_rebuild=True)
    rebuilt = build(out, setup, NonePurifier())
    assert rebuilt.meta['fingerprint']['purifier'] == {'name': 'none'}
    np.testing.assert_array_equal(rebuilt.features, rebuilt.features_purified)  # 'none' = raw


def test_interrupted_build_resumes_from_finished_chunks(tmp_path, setup, monkeypatch):
    import ludo_perception.cache as cache_mod

    out = tmp_path / 'cache'
    real = cache_mod._compute_target
    calls = []

    def failing(root, target, *a, **k):
        calls.append(target.env_name)
        if len(calls) == 3:
            raise RuntimeError('simulated crash')
        return real(root, target, *a, **k)

    monkeypatch.setattr(cache_mod, '_compute_target', failing)
    with pytest.raises(RuntimeError, match='simulated crash'):
        build(out, setup)
    assert (out / PARTIAL_DIR / 'chunk_00000.npz').is_file() and not (out / 'tables.json').exists()
    calls.clear()
    tables = build(out, setup)
    assert calls == [setup[1][2].env_name]  # only the unfinished chunk was recomputed
    monkeypatch.undo()
    reference = build(tmp_path / 'fresh', setup)
    np.testing.assert_array_equal(tables.predicted, reference.predicted)
    np.testing.assert_array_equal(tables.features, reference.features)


@pytest.mark.parametrize(
    'damage', ['truncate_features', 'delete_bbox', 'edit_predicted', 'truncate_probs']
)
def test_a_damaged_cache_is_found_and_rebuilt(tmp_path, setup, damage):
    out = tmp_path / 'cache'
    reference = np.array(build(out, setup).features)
    name = {
        'truncate_features': 'features',
        'delete_bbox': 'bbox',
        'edit_predicted': 'predicted',
        'truncate_probs': 'probabilities',
    }[damage]
    path = out / f'{name}.npy'
    if damage == 'delete_bbox':
        path.unlink()
    elif damage == 'edit_predicted':
        arr = np.load(path)
        arr[0, 0] = 7 if arr[0, 0] != 7 else 8
        np.save(path, arr)
    else:
        path.write_bytes(path.read_bytes()[:-100])
    problems = verify_cache(out)
    assert len(problems) == 1 and problems[0].startswith(f'{name}.npy'), problems
    logs = []
    tables = build(out, setup, log=logs.append)
    assert verify_cache(out) == [] and any('damaged' in m and f'{name}.npy' in m for m in logs), (
        logs
    )
    np.testing.assert_array_equal(tables.features, reference)


def test_force_rebuilds_and_a_copied_artifacts_folder_is_still_valid(tmp_path, setup):
    import shutil

    out = tmp_path / 'cache'
    build(out, setup)
    stamp = (out / 'tables.json').stat().st_mtime_ns
    logs = []
    build(out, setup, log=logs.append, force=True)
    assert (out / 'tables.json').stat().st_mtime_ns != stamp and 'rebuilding (--force)' in logs[0]
    # the classifier and the cache copied elsewhere: same content, so the cache is reused
    root, targets, clf, clf_path, backbone = setup
    shutil.copytree(clf_path.parent, tmp_path / 'moved_art')
    shutil.copytree(out, tmp_path / 'moved_cache')
    logs.clear()
    build_tables(
        tmp_path / 'moved_cache',
        root,
        GRID,
        targets,
        clf,
        tmp_path / 'moved_art' / clf_path.name,
        backbone,
        MaskPurifier(),
        chunk_envs=2,
        batch_size=4,
        progress=False,
        log=logs.append,
    )
    assert logs and 'up to date' in logs[0]


def test_a_second_build_is_refused_with_the_owner_pid(tmp_path):
    import os

    lock = tmp_path / 'art' / 'cache' / '.build.lock'
    with BuildLock(lock, tmp_path / 'art'):
        with pytest.raises(
            CacheLockedError,
            match=rf'another build holds {tmp_path / "art"} \(pid {os.getpid()}\)',
        ):
            with BuildLock(lock, tmp_path / 'art'):
                pass
    with BuildLock(lock, tmp_path / 'art'):  # released on exit
        pass


def test_load_tables_missing_names_the_command(tmp_path):
    with pytest.raises(CacheMissingError, match='ludo cache build'):
        load_tables(tmp_path / 'art', 1, 'test')
    with pytest.raises(ValueError, match='part'):
        cache_dir(tmp_path, 1, 'val')


def test_load_tables_reads_what_build_wrote(tmp_path, setup):
    out = cache_dir(tmp_path / 'art', 2, 'train')
    build(out, setup)
    tables = load_tables(tmp_path / 'art', 2, 'train')
    assert tables.env_names == [t.env_name for t in setup[1]]
    assert (
        json.loads((out / 'tables.json').read_text())['meta']['fingerprint']['backbone']['dim']
        == 512
    )
    assert load_probabilities(tmp_path / 'art', 2, 'train').shape == (3, 6, 10)


def test_mask_purifier_without_masks_is_a_clear_error(tmp_path, setup):
    from dataclasses import replace

    root, targets, clf, clf_path, backbone = setup
    stripped = [
        CacheTarget(
            t.env_name,
            t.class_index,
            [None if v is None else replace(v, mask_path=None) for v in t.views],
        )
        for t in targets
    ]
    with pytest.raises(ValueError, match='needs a mask'):
        build_tables(
            tmp_path / 'c',
            root,
            GRID,
            stripped,
            clf,
            clf_path,
            backbone,
            MaskPurifier(),
            progress=False,
            log=lambda *_: None,
        )


def test_classifier_input_purifier_is_applied_before_cropping(tmp_path, setup):
    from ludo_perception.data import SliceSample, crop_box, load_crops
    from ludo_sim.images import read_mask, read_rgb

    root, targets, _, _, backbone = setup
    clf = Classifier.create('resnet18', input_size=32, config={'input_purifier': 'mask'})
    clf_path = clf.save(tmp_path / 'purified.pt')
    clf = Classifier.load(clf_path)
    assert isinstance(clf.input_purifier, MaskPurifier)
    # exact arithmetic on both sides: an untrained network's probabilities are nearly uniform,
    # so bf16 rounding between a batch and a single crop could flip the argmax this compares
    from ludo_perception.inference import Inference

    clf.inference = Inference(precision='fp32', engine='torch')
    tables = build_tables(
        tmp_path / 'c',
        root,
        GRID,
        targets,
        clf,
        clf_path,
        backbone,
        NonePurifier(),
        progress=False,
        log=lambda *_: None,
    )
    ann = targets[0].views[1]
    image, mask = read_rgb(root / ann.slice_path), read_mask(root / ann.mask_path)
    crop = crop_box(MaskPurifier().purify(image, ann.bbox, mask), ann.bbox, clf.crop_margin, 32)
    probs = clf.predict(crop[None])
    assert tables.predicted[0, 1] == probs.argmax()
    assert tables.confidence[0, 1] == pytest.approx(probs.max(), abs=1e-5)
    sample = SliceSample.from_annotation(root, ann, 1)
    np.testing.assert_array_equal(
        load_crops([sample], clf.crop_margin, 32, purifier=MaskPurifier())[0], crop
    )
