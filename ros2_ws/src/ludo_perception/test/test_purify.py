"""Scene purifiers on synthetic slices: exact target pixels, one grey per category, GrabCut."""

from __future__ import annotations

import re

import numpy as np
import pytest

from ludo_perception.purify import (
    DEFAULT_GREY_LEVELS,
    GrabCutPurifier,
    MaskPurifier,
    NonePurifier,
    Purifier,
    get_purifier,
    preview_image,
)
from ludo_sim.annotations import MASK_CLASSES


def test_mask_purifier_keeps_target_and_greys_each_class(rng, slice_factory):
    img, mask, bbox = slice_factory(rng, 3)
    out = MaskPurifier().purify(img, bbox, mask)
    target = mask == MASK_CLASSES['target']
    assert target.any()
    np.testing.assert_array_equal(out[target], img[target])
    for name in ('ground', 'tree'):
        region = mask == MASK_CLASSES[name]
        assert region.any()
        assert (out[region] == DEFAULT_GREY_LEVELS[name]).all()
    assert out.shape == img.shape and out.dtype == np.uint8


def test_mask_purifier_needs_a_matching_mask(rng, slice_factory):
    img, mask, bbox = slice_factory(rng, 0)
    with pytest.raises(ValueError, match='needs the semantic mask'):
        MaskPurifier().purify(img, bbox)
    with pytest.raises(ValueError, match='differs'):
        MaskPurifier().purify(img, bbox, mask[:10])


def test_grabcut_keeps_bbox_centre_and_greys_far_background(rng, slice_factory):
    img, mask, bbox = slice_factory(rng, 4)
    pur = GrabCutPurifier()
    out = pur.purify(img, bbox)
    cx, cy = (bbox[0] + bbox[2]) // 2, (bbox[1] + bbox[3]) // 2
    np.testing.assert_array_equal(out[cy, cx], img[cy, cx])
    fg = pur.segment(img, bbox)
    outside = np.ones_like(fg)
    outside[bbox[1] : bbox[3], bbox[0] : bbox[2]] = False
    assert not fg[outside].any()  # nothing outside the box is foreground
    target = mask == MASK_CLASSES['target']
    assert fg[target].mean() > 0.8  # most of the white car is found
    np.testing.assert_array_equal(pur.purify(img, bbox), out)  # deterministic


def test_none_and_registry():
    img = np.zeros((8, 8, 3), np.uint8)
    assert np.array_equal(NonePurifier().purify(img, (0, 0, 4, 4)), img)
    assert isinstance(get_purifier('mask'), MaskPurifier)
    assert isinstance(
        get_purifier('ludo_perception.purify:GrabCutPurifier', iterations=2), GrabCutPurifier
    )
    assert isinstance(get_purifier('none'), Purifier)
    with pytest.raises(ValueError, match='sam'):
        get_purifier('sam')
    with pytest.raises(ValueError, match='cannot be imported'):
        get_purifier('no_such_module:Sam')
    with pytest.raises(ValueError, match='uint8 RGB'):
        NonePurifier().purify(np.zeros((8, 8)), (0, 0, 4, 4))


@pytest.mark.parametrize(
    'spec, message',
    [
        ('os:system', 'is a builtin_function_or_method, not a class'),
        ('os:sep', 'is a str, not a class'),
        ('collections:OrderedDict', 'no purify(), describe(), needs_mask'),
        (
            'ludo_perception.purify:Purifier',
            'does not implement the Purifier protocol: no needs_mask',
        ),
    ],
)
def test_a_class_path_must_implement_the_protocol(spec, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # os:system would create files here if it ran
    with pytest.raises(ValueError, match=re.escape(message)):
        get_purifier(spec)
    assert list(tmp_path.iterdir()) == []


def test_preview_has_one_row_per_pair(rng, slice_factory):
    img, mask, bbox = slice_factory(rng, 1)
    sheet = preview_image(
        [(img, MaskPurifier().purify(img, bbox, mask))] * 3, ['a', 'b', 'c'], tile=50
    )
    assert sheet.shape == (20 + 3 * 50 + 2 * 4, 104, 3)
