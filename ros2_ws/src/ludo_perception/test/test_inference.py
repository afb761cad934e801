"""Inference engines and precisions:
what `auto` picks, how far bf16 is from fp32, what is recorded.

Tolerances (stated here, measured on the trained mini-world ResNet18 in the README's table):
bf16 class probabilities within 0.03 of fp32 (absolute), features within 3 % of the largest
feature; the other engines' fp32 within 1e-4 of torch fp32. A path's results do not depend on
the batch size (the perception node classifies one frame, the cache build 128 at a time).
No timing here: speed is bench/bench_perception.py's job.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from ludo_perception import inference as inf
from ludo_perception.inference import Inference, bf16_capability, engine_available
from ludo_perception.models import Classifier, FeatureBackbone

torch.set_num_threads(1)
needs_bf16 = pytest.mark.skipif(bf16_capability() is None, reason='CPU has no AMX/AVX512-BF16')
FP32_PATHS = [('torch', 'fp32'), ('openvino', 'fp32'), ('onnxruntime', 'fp32')]
BF16_PATHS = [('torch', 'bf16'), ('openvino', 'bf16')]


def _runnable(engine: str, precision: str) -> None:
    if not engine_available(engine):
        pytest.skip(f'{engine} not installed')
    if precision == 'bf16' and bf16_capability() is None:
        pytest.skip('CPU has no AMX/AVX512-BF16')


@pytest.fixture(scope='module')
def frozen(tmp_path_factory) -> Classifier:
    """A seeded ResNet18 saved and loaded (frozen, as every inference user gets it), with its
    logits scaled up so the probabilities are not all ~0.1 (a fixed batch that can disagree)."""
    torch.manual_seed(0)
    clf = Classifier.create('resnet18', input_size=32)
    with torch.no_grad():
        clf.model.fc.weight.mul_(10.0)
    return Classifier.load(clf.save(tmp_path_factory.mktemp('inf') / 'classifier.pt'))


@pytest.fixture(scope='module')
def crops() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (24, 32, 32, 3), dtype=np.uint8)


def _predict(clf: Classifier, crops: np.ndarray, engine: str, precision: str, **kw) -> np.ndarray:
    clf.inference = Inference(precision, engine)
    return clf.predict(crops, **kw)


def test_auto_picks_bf16_only_where_the_cpu_has_it(monkeypatch, frozen):
    monkeypatch.setattr(inf, 'bf16_capability', lambda: None)
    assert inf.resolve_precision('auto') == 'fp32'
    assert inf.resolve_precision('fp32') == 'fp32'
    with pytest.raises(ValueError, match='neither AMX nor AVX512-BF16'):
        inf.resolve_precision('bf16')
    with pytest.raises(ValueError, match='neither AMX'):
        Inference('bf16').check()
    assert Inference().describe(frozen.model)['precision'] == 'fp32'
    for cap in ('AMX', 'AVX512-BF16'):
        monkeypatch.setattr(inf, 'bf16_capability', lambda cap=cap: cap)
        assert inf.resolve_precision('auto') == 'bf16' and inf.resolve_precision('bf16') == 'bf16'
        assert inf.resolve_precision('fp32') == 'fp32'
        assert Inference().describe(frozen.model)['precision'] == 'bf16'


def test_the_real_cpu_check_matches_torch():
    cap = bf16_capability()
    native = torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    assert (cap is not None) == (native and torch.backends.mkldnn.is_available())


def test_auto_engine_and_a_model_being_trained(monkeypatch, frozen):
    monkeypatch.setattr(inf, 'bf16_capability', lambda: 'AMX')
    want = 'openvino' if engine_available('openvino') else 'torch'
    assert Inference().resolved(frozen.model) == (want, 'bf16')
    # a network whose weights still train is evaluated as it trains: torch fp32
    training = Classifier.create('resnet18', input_size=32)
    assert Inference().resolved(training.model) == ('torch', 'fp32')
    assert Inference('bf16', 'torch').resolved(training.model) == ('torch', 'bf16')  # explicit
    monkeypatch.setattr(inf, 'engine_available', lambda e: e == 'torch')
    assert Inference().resolved(frozen.model) == ('torch', 'bf16')
    with pytest.raises(ValueError, match='not installed'):
        Inference('auto', 'openvino').check()
    for bad in (dict(precision='fp16'), dict(engine='tensorrt')):
        with pytest.raises(ValueError, match='is not one of'):
            Inference(**bad)


@pytest.mark.parametrize('engine,precision', FP32_PATHS[1:] + BF16_PATHS)
def test_every_path_agrees_with_fp32_on_a_fixed_batch(frozen, crops, engine, precision):
    _runnable(engine, precision)
    ref = _predict(frozen, crops, 'torch', 'fp32')
    got = _predict(frozen, crops, engine, precision)
    assert got.shape == ref.shape and got.dtype == np.float32
    np.testing.assert_allclose(got.sum(1), 1.0, atol=1e-5)
    tol = 0.03 if precision == 'bf16' else 1e-4
    assert np.abs(got - ref).max() <= tol
    sure = ref.max(1) - np.sort(ref, 1)[:, -2] > 2 * tol  # top class ahead by more than 2 tol
    assert sure.sum() >= len(ref) // 2
    assert (got.argmax(1)[sure] == ref.argmax(1)[sure]).all()
    # the trunk features of the cache, same path
    backbone = FeatureBackbone.from_classifier(frozen, 32, {})
    backbone.inference = Inference('fp32', 'torch')
    f_ref = backbone.features(crops)
    backbone.inference = Inference(precision, engine)
    f_got = backbone.features(crops)
    assert (
        np.abs(f_got - f_ref).max()
        <= (0.03 if precision == 'bf16' else 1e-4) * np.abs(f_ref).max()
    )


@pytest.mark.parametrize('engine,precision', FP32_PATHS + BF16_PATHS)
def test_a_path_gives_the_same_numbers_one_frame_at_a_time(frozen, crops, engine, precision):
    """The perception node classifies frame by frame, the cache 128 at a time: equal results."""
    _runnable(engine, precision)
    batch = _predict(frozen, crops, engine, precision, batch_size=16)
    single = np.concatenate([frozen.predict(crops[i : i + 1]) for i in range(6)])
    np.testing.assert_allclose(single, batch[:6], atol=1e-5)


@pytest.mark.skipif(not engine_available('openvino'), reason='openvino not installed')
def test_a_converted_copy_follows_weight_changes(crops):
    clf = Classifier.create('resnet18', input_size=32)
    clf.model.requires_grad_(False)  # frozen: auto would convert it too
    clf.inference = Inference('fp32', 'openvino')
    before = clf.predict(crops[:4])
    with torch.no_grad():
        clf.model.fc.bias.add_(torch.arange(10.0))
    after = clf.predict(crops[:4])
    clf.inference = Inference('fp32', 'torch')
    np.testing.assert_allclose(after, clf.predict(crops[:4]), atol=1e-4)
    assert np.abs(after - before).max() > 0.1


def test_the_cache_records_its_inference_path_and_rebuilds_on_a_change(tmp_path, world_factory):
    from ludo_perception.cache import CacheMismatchError, CacheTarget, build_tables
    from ludo_perception.purify import MaskPurifier
    from ludo_sim.grid import GridSpec

    grid = GridSpec.regular(nx=2, ny=1, nz=1)
    world = world_factory(tmp_path / 'data', num_targets=2, num_views=grid.num_views)
    targets = [CacheTarget(name, cls, views) for name, cls, views in world]
    path = Classifier.create('resnet18', input_size=32).save(tmp_path / 'classifier.pt')
    clf = Classifier.load(path)
    backbone = FeatureBackbone.from_classifier(clf, 32, {'sha256': 'x'})

    def build(**kw):
        # fmt: skip
        return build_tables(
            tmp_path / 'cache',
            tmp_path / 'data',
            grid,
            targets,
            clf,
            path,
            backbone,
            MaskPurifier(),
            progress=False,
            log=lambda *_: None,
            **kw,
        )

    clf.inference = backbone.inference = Inference('fp32', 'torch')
    tables = build()
    rec = json.loads((tmp_path / 'cache' / 'tables.json').read_text())['meta']['fingerprint']
    assert rec['inference'] == tables.meta['fingerprint']['inference']
    assert rec['inference'] == {
        'classifier': {'engine': 'torch', 'precision': 'fp32'},
        'backbone': {'engine': 'torch', 'precision': 'fp32'},
    }
    other = 'bf16' if bf16_capability() else None
    if other:
        clf.inference = backbone.inference = Inference(other, 'torch')
        with pytest.raises(CacheMismatchError, match='inference.backbone.precision'):
            build(no_rebuild=True)
        rebuilt = build()
        assert rebuilt.meta['fingerprint']['inference']['classifier']['precision'] == 'bf16'
    # a cache written before the key existed stays valid
    from ludo_perception.cache import same_fingerprint

    fp = dict(rec)
    old = {k: v for k, v in fp.items() if k != 'inference'}
    assert same_fingerprint(old, fp)


def test_live_features_follow_the_caches_recorded_path(monkeypatch):
    from ludo_perception.perception_core import recorded_inference

    fp = {'inference': {'backbone': {'engine': 'torch', 'precision': 'fp32'}}}
    assert recorded_inference(fp) == Inference('fp32', 'torch')
    assert recorded_inference({}) == Inference()
    monkeypatch.setattr(inf, 'bf16_capability', lambda: None)
    fp = {'inference': {'backbone': {'engine': 'torch', 'precision': 'bf16'}}}
    assert recorded_inference(fp) == Inference()  # not runnable here: auto


@needs_bf16
def test_bf16_is_really_used_on_this_cpu(frozen, crops):
    """On a bf16 CPU, bf16 moves the numbers (it is not silently fp32)."""
    ref = _predict(frozen, crops, 'torch', 'fp32')
    assert np.abs(_predict(frozen, crops, 'torch', 'bf16') - ref).max() > 1e-5


def test_the_cli_refuses_bf16_where_the_cpu_lacks_it(monkeypatch, tmp_path, capsys):
    from ludo_bringup.cli import main

    monkeypatch.setattr(inf, 'bf16_capability', lambda: None)
    art = tmp_path / 'art'
    for cmd in (['perception', 'eval'], ['cache', 'build']):
        argv = [*cmd, '--data', str(tmp_path), '--artifacts', str(art), '--precision', 'bf16']
        assert main(argv) == 2
        assert 'neither AMX nor AVX512-BF16' in capsys.readouterr().err
    with pytest.raises(SystemExit):  # an unknown engine is refused while parsing
        main(['cache', 'build', '--data', str(tmp_path), '--artifacts', str(art), '--engine', 'x'])


def test_the_perception_and_cache_parsers_need_no_torch() -> None:
    # --help and a usage error of `ludo perception/cache` import no torch (~2 s of CPU each):
    # the engine and precision choices come from the torch-free inference_options
    import subprocess
    import sys

    code = (
        'import sys\n'
        'from ludo_bringup.cli import build_parser\n'
        'build_parser("perception"); build_parser("cache")\n'
        'assert "torch" not in sys.modules, "torch imported"\n'
    )
    subprocess.run([sys.executable, '-c', code], check=True, timeout=60)
    assert (inf.ENGINES, inf.PRECISIONS) == (
        ('auto', 'torch', 'openvino', 'onnxruntime'),
        ('auto', 'fp32', 'bf16'),
    )
