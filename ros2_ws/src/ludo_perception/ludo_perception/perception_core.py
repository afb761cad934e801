"""The perception node's pure core: classify live observations exactly as the cache did.

``perception_node`` is the thin ROS shell. What a live frame goes through is what
``ludo_perception.cache`` did to the same slice when it built the tables (same functions, same
order): the classifier's input purifier on the whole slice (with the semantic mask when it needs
one), ``data.crop_box`` around the box, ``Classifier.predict``. So a live result equals the
cached prediction, which the graph-vs-evaluator consistency test relies on.

``FeatureExtractor`` does the same for a learned policy's observation: the frozen backbone of the
training cache (checked against the cache fingerprint) on the raw or purified slice, resized
with the cache's own resize, rounded to float16 like the stored features.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ludo_perception.data import check_bbox, crop_box
from ludo_perception.purify import get_purifier
from ludo_sim.images import resize_square

FALLBACKS = ('grabcut', 'none')


class PerceptionNodeError(ValueError):
    """Root of the perception node's errors (bad parameters, a checkpoint that cannot serve)."""


@dataclass(frozen=True, eq=False)
class Frame:
    """One observation to classify."""

    stamp_ns: int
    image: np.ndarray  # uint8 [H, W, 3] RGB
    box: tuple[float, float, float, float]
    mask: np.ndarray | None = None


def check_frame(frame: Frame, expected_size: tuple[int, int] | None = None) -> None:
    """ValueError naming what is wrong with a frame (dropped and counted by the node)."""
    img = frame.image
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f'image: expected uint8 [H, W, 3], got {img.dtype} {img.shape}')
    h, w = img.shape[:2]
    if expected_size is not None and (w, h) != tuple(expected_size):
        raise ValueError(
            f'image: {w}x{h}, expected '
            f'{expected_size[0]}x{expected_size[1]} (camera_info / parameter)'
        )
    if not all(np.isfinite(v) for v in frame.box):
        raise ValueError(f'box: {list(frame.box)} is not finite')
    x0, y0, x1, y1 = frame.box
    if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
        raise ValueError(f'box: {list(frame.box)} is not inside the {w}x{h} image')
    check_bbox(frame.box, w, h)
    if frame.mask is not None and frame.mask.shape[:2] != (h, w):
        raise ValueError(f'mask: shape {frame.mask.shape[:2]} differs from the image {h}x{w}')


class LiveClassifier:
    """A classifier checkpoint served frame by frame (batched when frames queue up)."""

    def __init__(
        self, classifier: Any, use_mask: bool = True, fallback: str = 'grabcut', log: Any = print
    ):
        if fallback not in FALLBACKS:
            raise PerceptionNodeError(
                f'parameter fallback_purifier: {fallback!r} is not one of {", ".join(FALLBACKS)}'
            )
        self.classifier = classifier
        self.purifier = classifier.input_purifier
        self.note = None
        if self.purifier is not None and self.purifier.needs_mask and not use_mask:
            self.purifier = None if fallback == 'none' else get_purifier(fallback)
            self.note = (
                'the classifier was trained on mask-purified slices but no mask topic is used: '
                f'falling back to purifier {fallback!r} (results '
                'will differ from the mask-purified cache)'
            )
            log(self.note)

    @classmethod
    def load(
        cls,
        path: str | Path,
        use_mask: bool = True,
        fallback: str = 'grabcut',
        log: Any = print,
        inference: Any = None,
    ) -> LiveClassifier:
        """``inference``: a ``ludo_perception.inference.Inference`` (default: auto / auto)."""
        from ludo_perception.models import Classifier

        path = Path(path)
        if not path.is_file():
            raise PerceptionNodeError(
                f'classifier {path}: no such file (ludo perception train makes it)'
            )
        clf = Classifier.load(path)
        if inference is not None:
            clf.inference = inference
        return cls(clf, use_mask, fallback, log)

    @property
    def needs_mask(self) -> bool:
        return self.purifier is not None and self.purifier.needs_mask

    @property
    def class_keys(self) -> tuple[str, ...]:
        return tuple(self.classifier.class_keys)

    def crop(self, frame: Frame) -> np.ndarray:
        """The classifier's input crop of one frame
        (ValueError for a frame that cannot be cropped)."""
        image = frame.image
        if self.purifier is not None:
            if self.purifier.needs_mask and frame.mask is None:
                raise ValueError(
                    'the classifier\'s purifier needs the mask of this observation, none arrived'
                )
            image = self.purifier.purify(image, frame.box, frame.mask)
        return crop_box(image, frame.box, self.classifier.crop_margin, self.classifier.input_size)

    def warm_up(self) -> None:
        """One pass on a blank crop: the engine's converted copy (OpenVINO: ~1-2 s) is made
        now, not on the first frame."""
        size = self.classifier.input_size
        self.classifier.predict(np.zeros((1, size, size, 3), np.uint8))

    def classify(self, frames: Sequence[Frame]) -> np.ndarray:
        """float32 [N, C] class probabilities (one forward pass for the batch)."""
        crops = np.stack([self.crop(f) for f in frames])
        return self.classifier.predict(crops, batch_size=max(1, len(frames)))


def recorded_inference(fingerprint: dict[str, Any]) -> Any:
    """The engine + precision a cache fingerprint says its backbone ran with, when this machine
    can run it (so live features are computed as the stored ones were); else auto."""
    from ludo_perception.inference import Inference

    rec = (fingerprint.get('inference') or {}).get('backbone') or {}
    try:
        return Inference(rec.get('precision', 'auto'), rec.get('engine', 'auto')).check()
    except ValueError:
        return Inference()


class FeatureExtractor:
    """A learned policy's observation from a live frame, as the training cache computed it."""

    def __init__(
        self,
        backbone: Any,
        purifier: Any,
        source: str,
        classifier: LiveClassifier | None = None,
        confidence: bool = True,
        predicted: bool = False,
    ):
        if source not in ('raw', 'purified'):
            raise PerceptionNodeError(f'feature source {source!r} must be raw or purified')
        self.backbone, self.purifier, self.source = backbone, purifier, source
        # for a policy that also observes the classifier's confidence (the cache's 'confidence')
        # and/or its predicted class (the cache's 'predicted'): the classifier runs for either
        if predicted and classifier is None:
            raise PerceptionNodeError('the predicted class needs the live classifier')
        self.classifier = classifier
        self.confidence = confidence and classifier is not None
        self.predicted = predicted

    @classmethod
    def for_fingerprint(
        cls,
        fingerprint: dict[str, Any],
        classifier_path: str | Path,
        source: str,
        confidence: bool = False,
        predicted: bool = False,
    ) -> FeatureExtractor:
        """The backbone of ``classifier_path`` checked against a cache fingerprint's backbone.

        ``confidence``: also give the classifier's max class probability, computed as the
        perception node (and the cache) compute it; ``predicted``: also its predicted class.
        """
        from ludo_perception.models import Classifier, FeatureBackbone
        from ludo_sim.files import file_sha256

        want = dict(fingerprint.get('backbone') or {})
        if not want:
            raise PerceptionNodeError('the policy\'s cache fingerprint names no backbone')
        if not str(want.get('name', '')).endswith('classifier-trunk'):
            raise PerceptionNodeError(
                f'backbone {want.get("name")!r} of the policy\'s cache is not served live '
                f'(only the classifier trunk is)'
            )
        if not classifier_path or not Path(classifier_path).is_file():
            raise PerceptionNodeError(
                f'classifier {classifier_path!r}: the learned policy needs the checkpoint whose '
                f'trunk made its features (parameter classifier)'
            )
        clf = Classifier.load(classifier_path)
        clf.inference = recorded_inference(fingerprint)
        backbone = FeatureBackbone.from_classifier(
            clf,
            int(want['input_size']),
            {'sha256': file_sha256(classifier_path), 'path': str(classifier_path)},
        )
        have = backbone.describe()
        diff = [k for k in ('name', 'dim', 'input_size', 'sha256') if have.get(k) != want.get(k)]
        if diff:
            raise PerceptionNodeError(
                f'backbone mismatch: the policy\'s training cache used {want} but classifier '
                f'{classifier_path} gives {have} (differs in {", ".join(diff)})'
            )
        pur = dict(fingerprint.get('purifier') or {'name': 'none'})
        purifier = get_purifier(pur.get('name', 'none'))
        if purifier.describe() != pur:
            raise PerceptionNodeError(
                f'purifier mismatch: the cache used {pur}, this build gives {purifier.describe()}'
            )
        live = LiveClassifier(clf) if confidence or predicted else None
        return cls(backbone, purifier, source, live, confidence, predicted)

    @property
    def needs_mask(self) -> bool:
        return (self.source == 'purified' and self.purifier.needs_mask) or (
            self.classifier is not None and self.classifier.needs_mask
        )

    def features(
        self, image: np.ndarray, box: Sequence[float], mask: np.ndarray | None
    ) -> np.ndarray:
        if self.source == 'purified':
            image = self.purifier.purify(image, box, mask)
        x = resize_square(image, self.backbone.input_size)  # as the cache build does
        return self.backbone.features(x[None]).astype(np.float16).astype(np.float32)

    def observation(
        self,
        image: np.ndarray,
        box: Sequence[float],
        mask: np.ndarray | None,
        azimuth_deg: float,
        t: int,
        prev_action: int,
        num_actions: int,
    ) -> dict[str, np.ndarray]:
        """The batched (B = 1) observation dict of ``VectorAODEnv`` in features mode."""
        h, w = image.shape[:2]
        bbox = (np.asarray(box, np.float32) / np.array([w, h, w, h], np.float32)).astype(
            np.float32
        )
        rad = np.deg2rad(np.float64(np.float32(azimuth_deg)))
        obs = {
            'features': self.features(image, box, mask),
            'bbox': bbox[None],
            'azimuth': np.array([[np.sin(rad), np.cos(rad)]], np.float32),
            'prev_action': np.array([num_actions if prev_action < 0 else prev_action], np.int64),
            'step': np.array([t], np.int64),
        }
        if self.classifier is not None:
            probs = self.classifier.classify([Frame(0, image, tuple(box), mask)])
            if self.confidence:
                obs['confidence'] = probs.max(axis=1).astype(np.float32)
            if self.predicted:
                obs['predicted'] = probs.argmax(axis=1).astype(np.int64)
        return obs
