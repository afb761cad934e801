"""Test support for any package: Hypothesis strategies of valid LUDO records, for property
tests, and ``plain(message)``, the nested plain values of a decoded message, to compare what two
readers decoded (rclpy, rosbags, mcap_ros2) value by value.

Test-only: importing it needs hypothesis (in the venv, not a runtime dependency).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from hypothesis import strategies as st

from ludo_msgs_py.actions import ACTION_NAMES, NUM_TYPES, displacement
from ludo_msgs_py.classes import CLASS_KEYS, CLASS_NAMES, NUM_CLASSES
from ludo_msgs_py.records import (
    MAX_STAMP_NS,
    VEHICLE_MODES,
    ClassificationResult,
    ClassList,
    EpisodeResult,
    PolicyDecision,
    VehicleState,
)

stamps = st.integers(0, MAX_STAMP_NS)
finite = st.floats(allow_nan=False, allow_infinity=False)
probabilities = st.floats(0.0, 1.0)
cells = st.tuples(st.integers(0, 20), st.integers(0, 20), st.integers(0, 10))
names = st.text(st.characters(codec='utf-8', exclude_categories=('Cs',)), min_size=1, max_size=12)


@st.composite
def classification_results(draw: st.DrawFn) -> ClassificationResult:
    index = draw(st.integers(0, NUM_CLASSES - 1))
    scores = draw(st.lists(probabilities, min_size=NUM_CLASSES, max_size=NUM_CLASSES))
    return ClassificationResult(
        draw(stamps), CLASS_KEYS[index], index, draw(probabilities), tuple(scores)
    )


@st.composite
def policy_decisions(draw: st.DrawFn) -> PolicyDecision:
    max_range = draw(st.integers(1, 6))
    kind = draw(st.sampled_from(ACTION_NAMES))
    rng = draw(st.integers(1, max_range))
    current = draw(cells)
    target = tuple(c + d for c, d in zip(current, displacement(kind, rng)))
    with_q = draw(st.booleans())
    q_type = (
        tuple(draw(st.lists(finite, min_size=NUM_TYPES, max_size=NUM_TYPES))) if with_q else ()
    )
    q_range = (
        tuple(draw(st.lists(finite, min_size=max_range, max_size=max_range))) if with_q else ()
    )
    return PolicyDecision(
        draw(stamps),
        draw(names),
        draw(st.integers(0, 100)),
        'stop' if kind == 'stop' else 'move',
        kind,
        rng,
        max_range,
        current,
        target,
        q_type,
        q_range,
    )


@st.composite
def episode_results(draw: st.DrawFn) -> EpisodeResult:
    label = draw(st.sampled_from(CLASS_KEYS))
    predicted = draw(st.one_of(st.none(), st.sampled_from(CLASS_KEYS)))
    region = draw(st.sampled_from(['1', '7', '10', 'k']))
    env = f'{region}-{draw(st.integers(1, 4))}-{draw(st.integers(1, 5))}'
    return EpisodeResult(
        draw(stamps),
        env,
        draw(st.integers(0, 9)),
        draw(st.integers(0, 10**6)),
        draw(names),
        draw(st.integers(0, 50)),
        draw(st.integers(0, 200)),
        draw(finite),
        predicted == label,
        label,
        predicted,
        draw(cells),
        draw(cells),
        draw(st.booleans()),
    )


@st.composite
def vehicle_states(draw: st.DrawFn) -> VehicleState:
    count = draw(st.integers(0, 50))
    item = st.integers(-1, count - 1)
    return VehicleState(
        draw(stamps),
        tuple(draw(st.lists(finite, min_size=3, max_size=3))),
        draw(st.floats(-90, 90)),
        draw(st.floats(-180, 180)),
        draw(finite),
        draw(st.floats(0, 360, exclude_max=True)),
        draw(st.floats(-90, 90)),
        draw(st.sampled_from(VEHICLE_MODES)),
        draw(st.booleans()),
        count,
        draw(item),
        draw(item),
    )


@st.composite
def class_lists(draw: st.DrawFn) -> ClassList:
    order = draw(st.permutations(range(NUM_CLASSES)))
    size = draw(st.integers(1, NUM_CLASSES))
    chosen = order[:size]
    return ClassList(tuple(CLASS_KEYS[i] for i in chosen), tuple(CLASS_NAMES[i] for i in chosen))


any_record = st.one_of(
    classification_results(),
    policy_decisions(),
    episode_results(),
    vehicle_states(),
    class_lists(),
)


def plain(value: Any) -> Any:
    """Nested plain values (dicts, lists, Python numbers) of an rclpy message or a rosbags /
    mcap_ros2 message, for comparison."""
    if hasattr(value, 'get_fields_and_field_types'):
        return {k: plain(getattr(value, k)) for k in value.get_fields_and_field_types()}
    if dataclasses.is_dataclass(value):
        # rosbags lists constants as fields
        return {
            f.name: plain(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if f.name != '__msgtype__' and not f.name.isupper()
        }
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, np.ndarray) or type(value).__name__ == 'array':
        # numbers: numpy's own tolist (Python ints/floats, as .item() gives one by one), not a
        # call of this function per pixel (seconds for a run's images)
        numbers = np.asarray(value)
        return numbers.tolist() if numbers.dtype != object else [plain(v) for v in value]
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
