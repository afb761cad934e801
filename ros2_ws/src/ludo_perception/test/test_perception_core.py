"""The perception node's pure core: live frames go
through exactly the cache's path, batched or not."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ludo_perception.data import crop_box
from ludo_perception.models import Classifier, FeatureBackbone
from ludo_perception.perception_core import (
    FeatureExtractor,
    Frame,
    LiveClassifier,
    PerceptionNodeError,
    check_frame,
)
from ludo_perception.purify import MaskPurifier
from ludo_sim.files import file_sha256

torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _slices(slice_factory) -> None:
    global draw_slice
    draw_slice = slice_factory  # the package conftest's hand-made slices


@pytest.fixture(scope='module')
def classifier() -> Classifier:
    torch.manual_seed(0)
    clf = Classifier.create('resnet18', input_size=32, config={'input_purifier': 'mask'})
    clf.model.eval()
    return clf


def _frames(n: int) -> list[Frame]:
    rng = np.random.default_rng(1)
    out = []
    for k in range(n):
        image, mask, box = draw_slice(rng, k % 10)
        out.append(Frame(1000 + k, image, tuple(float(v) for v in box), mask))
    return out


def test_live_crop_is_the_caches_crop(classifier: Classifier) -> None:
    live = LiveClassifier(classifier)
    assert live.needs_mask
    for f in _frames(3):
        want = crop_box(
            MaskPurifier().purify(f.image, f.box, f.mask),
            f.box,
            classifier.crop_margin,
            classifier.input_size,
        )
        assert np.array_equal(live.crop(f), want)


def test_a_batch_gives_the_single_frame_results(classifier: Classifier) -> None:
    live = LiveClassifier(classifier)
    frames = _frames(5)
    batch = live.classify(frames)
    singles = np.concatenate([live.classify([f]) for f in frames])
    assert batch.shape == (5, 10)
    assert np.allclose(batch, singles, atol=1e-5) and (batch.argmax(1) == singles.argmax(1)).all()


def test_no_mask_topic_falls_back_and_says_so_once(classifier: Classifier) -> None:
    said: list[str] = []
    live = LiveClassifier(classifier, use_mask=False, fallback='grabcut', log=said.append)
    assert not live.needs_mask and live.purifier.describe()['name'] == 'grabcut'
    assert len(said) == 1 and 'falling back to purifier' in said[0]
    f = _frames(1)[0]
    live.classify([Frame(f.stamp_ns, f.image, f.box, None)])
    assert len(said) == 1
    assert (
        LiveClassifier(classifier, use_mask=False, fallback='none', log=said.append).purifier
        is None
    )
    with pytest.raises(PerceptionNodeError, match='fallback_purifier'):
        LiveClassifier(classifier, use_mask=False, fallback='sam')
    with pytest.raises(ValueError, match='needs the mask'):
        LiveClassifier(classifier).crop(Frame(f.stamp_ns, f.image, f.box, None))


@pytest.mark.parametrize(
    'change, match',
    [
        (dict(image=np.zeros((64, 64), np.uint8)), 'expected uint8'),
        (dict(image=np.zeros((64, 64, 3), np.float32)), 'expected uint8'),
        (dict(box=(10.0, 10.0, 80.0, 20.0)), 'not inside'),
        (dict(box=(float('nan'), 1.0, 2.0, 3.0)), 'not finite'),
        (dict(box=(10.0, 10.0, 10.0, 20.0)), 'not inside'),
        (dict(mask=np.zeros((32, 32), np.uint8)), 'mask: shape'),
    ],
)
def test_bad_frames_are_refused_with_a_reason(change: dict, match: str) -> None:
    f = _frames(1)[0]
    fields = {**dict(stamp_ns=f.stamp_ns, image=f.image, box=f.box, mask=f.mask), **change}
    with pytest.raises(ValueError, match=match):
        check_frame(Frame(**fields))
    with pytest.raises(ValueError, match='expected 32x32'):
        check_frame(f, expected_size=(32, 32))
    check_frame(f, expected_size=(64, 64))


def test_features_need_the_training_caches_backbone(classifier: Classifier, tmp_path) -> None:
    path = tmp_path / 'classifier.pt'
    classifier.save(path)
    trunk = FeatureBackbone.from_classifier(classifier, 32, {'sha256': file_sha256(path)})
    fingerprint = {'backbone': trunk.describe(), 'purifier': MaskPurifier().describe()}
    ex = FeatureExtractor.for_fingerprint(fingerprint, path, 'purified')
    f = _frames(1)[0]
    feats = ex.features(f.image, f.box, f.mask)
    # what the cache build does to a slice before the trunk
    from ludo_sim.images import resize_square

    pure = resize_square(MaskPurifier().purify(f.image, f.box, f.mask), 32)
    want = trunk.features(pure[None]).astype(np.float16).astype(np.float32)
    assert feats.shape == (1, 512) and np.array_equal(feats, want)
    obs = ex.observation(f.image, f.box, f.mask, 90.0, 1, 5, 28)
    assert obs['prev_action'].tolist() == [5] and obs['step'].tolist() == [1]
    assert np.allclose(obs['azimuth'], [[1.0, 0.0]], atol=1e-6)
    assert 'confidence' not in obs
    # a policy that also observes the classifier's confidence gets the perception node's number
    with_conf = FeatureExtractor.for_fingerprint(fingerprint, path, 'purified', confidence=True)
    conf = with_conf.observation(f.image, f.box, f.mask, 90.0, 1, 5, 28)['confidence']
    want_conf = LiveClassifier.load(path).classify([f]).max(axis=1)  # as the node loads it
    assert conf.shape == (1,) and conf.dtype == np.float32 and np.allclose(conf, want_conf)
    assert np.array_equal(
        conf, with_conf.observation(f.image, f.box, f.mask, 0.0, 0, -1, 28)['confidence']
    )
    # ... and one that observes the predicted class (label_input) gets the published label
    only_label = FeatureExtractor.for_fingerprint(fingerprint, path, 'purified', predicted=True)
    obs = only_label.observation(f.image, f.box, f.mask, 90.0, 1, 5, 28)
    want_label = LiveClassifier.load(path).classify([f]).argmax(axis=1)
    assert 'confidence' not in obs  # what the policy does not observe is not handed to it
    assert obs['predicted'].dtype == np.int64 and np.array_equal(obs['predicted'], want_label)
    for bad, match in [
        ({**fingerprint, 'backbone': {**fingerprint['backbone'], 'sha256': '0' * 64}}, 'sha256'),
        ({**fingerprint, 'backbone': {**fingerprint['backbone'], 'dim': 256}}, 'dim'),
        ({**fingerprint, 'purifier': {'name': 'grabcut'}}, 'purifier mismatch'),
        ({**fingerprint, 'backbone': {'name': 'resnet50', 'dim': 2048}}, 'not served live'),
    ]:
        with pytest.raises(PerceptionNodeError, match=match):
            FeatureExtractor.for_fingerprint(bad, path, 'purified')
