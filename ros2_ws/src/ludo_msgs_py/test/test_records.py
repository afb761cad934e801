"""JSON records: exact round trips, and every kind of bad input refused with the field named."""

from __future__ import annotations

import json
import math
from dataclasses import fields, replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ludo_msgs_py.actions import ACTION_NAMES
from ludo_msgs_py.classes import CLASS_KEYS
from ludo_msgs_py.records import (
    RECORDS,
    ClassificationResult,
    ClassList,
    EpisodeResult,
    PolicyDecision,
    Record,
    examples,
    parse_record,
    record_class,
)
from ludo_msgs_py.testing import (
    any_record,
    class_lists,
    classification_results,
    episode_results,
    policy_decisions,
    vehicle_states,
)
from ludo_msgs_py.topics import RECORD_TOPICS

EXAMPLES = examples()


def test_every_registered_record_has_an_example_and_a_topic() -> None:
    assert set(EXAMPLES) == set(RECORDS)
    assert {t.record for t in RECORD_TOPICS} == set(RECORDS)


@settings(max_examples=60, deadline=None)
@given(any_record)
def test_json_round_trip_is_exact(record: Record) -> None:
    text = record.to_json()
    back = type(record).from_json(text)
    assert back == record
    assert back.to_json() == text
    assert json.loads(text)['schema_version'] == type(record).SCHEMA_VERSION


@settings(max_examples=30, deadline=None)
@given(
    st.one_of(
        classification_results(),
        policy_decisions(),
        episode_results(),
        vehicle_states(),
        class_lists(),
    )
)
def test_dict_round_trip_and_pretty_json(record: Record) -> None:
    assert type(record).from_dict(record.to_dict()) == record
    assert type(record).from_json(record.to_json(indent=2)) == record


def test_json_keys_follow_the_wire_names() -> None:
    decision = json.loads(EXAMPLES['PolicyDecision'].to_json())
    assert decision['range'] == 2 and 'action_range' not in decision
    episode = json.loads(EXAMPLES['EpisodeResult'].to_json())
    assert episode['return'] == 0.46 and list(episode)[0] == 'schema_version'


def test_from_scores_takes_the_argmax() -> None:
    result = EXAMPLES['ClassificationResult']
    assert result.label == 'atsl' and result.class_index == 3 and result.confidence == 0.6
    assert result.class_scores[3] == 0.6 and len(result.class_scores) == 10


def test_parse_record_by_name_and_unknown_name() -> None:
    text = EXAMPLES['VehicleState'].to_json()
    assert parse_record('VehicleState', text) == EXAMPLES['VehicleState']
    with pytest.raises(ValueError, match="unknown record 'Nope'"):
        record_class('Nope')


def test_policy_decision_helpers() -> None:
    decision = EXAMPLES['PolicyDecision']
    assert not decision.is_stop and decision.flat_action == 0 * 4 + 1
    stop = PolicyDecision(1, 'passive', 0, 'stop', 'stop', 1, 4, (1, 1, 1), (1, 1, 1), (), ())
    assert stop.is_stop and stop.flat_action == 6 * 4


# --- generic bad input, for every field of every record -------------------------------------
def _cases() -> list[tuple[str, str]]:
    return [(name, key) for name, cls in RECORDS.items() for key in cls.json_keys().values()]


@pytest.mark.parametrize('name,key', _cases())
def test_missing_field_is_named(name: str, key: str) -> None:
    data = EXAMPLES[name].to_dict()
    del data[key]
    with pytest.raises(ValueError, match=rf'^{name}\.{key}: missing field'):
        RECORDS[name].from_dict(data)


@pytest.mark.parametrize('name,key', _cases())
def test_wrong_type_is_named(name: str, key: str) -> None:
    data = EXAMPLES[name].to_dict()
    data[key] = {'not': 'a value'}
    with pytest.raises(ValueError, match=rf'^{name}\.{key}: expected'):
        RECORDS[name].from_dict(data)


def _numeric_cases(kind: type) -> list[tuple[str, str]]:
    out = []
    for name, cls in RECORDS.items():
        sample = EXAMPLES[name]
        for f in fields(cls):
            value = getattr(sample, f.name)
            scalar = value[0] if isinstance(value, tuple) and value else value
            if type(scalar) is kind:
                out.append((name, cls.json_keys()[f.name]))
    return out


@pytest.mark.parametrize('name,key', _numeric_cases(float))
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_nan_and_inf_are_refused(name: str, key: str, bad: float) -> None:
    data = EXAMPLES[name].to_dict()
    data[key] = [bad] * len(data[key]) if isinstance(data[key], list) else bad
    with pytest.raises(ValueError, match=rf'^{name}\.{key}(\[0\])?: expected a finite number'):
        RECORDS[name].from_dict(data)
    # NaN written by a non-strict JSON writer is parsed, then refused by the same check
    text = json.dumps(data)
    with pytest.raises(ValueError, match=rf'^{name}\.{key}'):
        RECORDS[name].from_json(text)


@pytest.mark.parametrize('name,key', _numeric_cases(int))
def test_bool_is_not_an_int(name: str, key: str) -> None:
    data = EXAMPLES[name].to_dict()
    data[key] = [True] * len(data[key]) if isinstance(data[key], list) else True
    with pytest.raises(
        ValueError, match=rf'^{name}\.{key}(\[0\])?: expected an integer, got bool'
    ):
        RECORDS[name].from_dict(data)


@pytest.mark.parametrize('name,key', _numeric_cases(int))
def test_float_is_not_an_int(name: str, key: str) -> None:
    data = EXAMPLES[name].to_dict()
    data[key] = [1.0] * len(data[key]) if isinstance(data[key], list) else 1.0
    with pytest.raises(
        ValueError, match=rf'^{name}\.{key}(\[0\])?: expected an integer, got float'
    ):
        RECORDS[name].from_dict(data)


def test_int_is_accepted_where_a_float_is_expected() -> None:
    data = EXAMPLES['EpisodeResult'].to_dict()
    data['return'] = 1
    parsed = EpisodeResult.from_dict(data)
    assert parsed.episode_return == 1.0 and type(parsed.episode_return) is float


@pytest.mark.parametrize('name', sorted(RECORDS))
def test_extra_field_is_named(name: str) -> None:
    data = EXAMPLES[name].to_dict()
    data['colour'] = 'white'
    with pytest.raises(ValueError, match=rf"^{name}\.colour: unknown field \(value 'white'\)"):
        RECORDS[name].from_dict(data)


@pytest.mark.parametrize('name', sorted(RECORDS))
@pytest.mark.parametrize('version', [0, 2, 99])
def test_unknown_schema_version(name: str, version: int) -> None:
    data = EXAMPLES[name].to_dict()
    data['schema_version'] = version
    with pytest.raises(ValueError, match=rf'^{name}\.schema_version: unknown version {version}'):
        RECORDS[name].from_dict(data)


@pytest.mark.parametrize('bad', [None, '1', True, 1.0])
def test_schema_version_must_be_an_int(bad: object) -> None:
    data = EXAMPLES['ClassList'].to_dict()
    data['schema_version'] = bad
    with pytest.raises(ValueError, match=r'^ClassList\.schema_version: expected an integer'):
        ClassList.from_dict(data)
    del data['schema_version']
    with pytest.raises(ValueError, match=r'^ClassList\.schema_version: missing field'):
        ClassList.from_dict(data)


@pytest.mark.parametrize(
    'text,match',
    [
        ('', 'not valid JSON'),
        ('{"schema_version": 1,', 'not valid JSON'),
        ('[1, 2]', 'expected a JSON object, got list'),
        ('"hello"', 'expected a JSON object, got str'),
        ('{"schema_version": 1, "schema_version": 1}', "duplicate key 'schema_version'"),
        (b'\xff\xfe', 'not valid JSON'),
    ],
)
def test_malformed_json(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=rf'^ClassificationResult: .*{match}'):
        ClassificationResult.from_json(text)


# --- value ranges and cross-field rules -----------------------------------------------------
GOOD_C, GOOD_P, GOOD_E, GOOD_V = (
    EXAMPLES[n]
    for n in ('ClassificationResult', 'PolicyDecision', 'EpisodeResult', 'VehicleState')
)


@pytest.mark.parametrize(
    'make,match',
    [
        (lambda: replace(GOOD_C, class_index=10), r'class_index: 10 is out of range'),
        (lambda: replace(GOOD_C, class_index=-1), r'class_index: -1 is below the minimum 0'),
        (lambda: replace(GOOD_C, label='beetle'), r"label: 'beetle' is not one of rav4"),
        (
            lambda: replace(GOOD_C, label='rav4'),
            r"label: 'rav4' does not match class_index 3 \('atsl'\)",
        ),
        (lambda: replace(GOOD_C, confidence=1.5), r'confidence: 1.5 is out of range'),
        (
            lambda: replace(GOOD_C, class_scores=(0.1,) * 9),
            r'class_scores: expected 10 elements, got 9',
        ),
        (
            lambda: replace(GOOD_C, class_scores=(0.1,) * 9 + (-0.1,)),
            r'class_scores\[9\]: -0.1 is below',
        ),
        (lambda: replace(GOOD_C, stamp_ns=-5), r'stamp_ns: -5 is below the minimum 0'),
        (lambda: replace(GOOD_C, stamp_ns=2**63), r'stamp_ns: \d+ is out of range'),
        (
            lambda: replace(GOOD_P, action_type='northeast'),
            r"action_type: 'northeast' is not one of north",
        ),
        (
            lambda: replace(GOOD_P, decision='stop'),
            r"decision: 'stop' contradicts action_type 'north'",
        ),
        (
            lambda: replace(GOOD_P, action_range=0),
            r'PolicyDecision.range: 0 is below the minimum 1',
        ),
        (lambda: replace(GOOD_P, action_range=5), r'range: 5 exceeds max_range 4'),
        (
            lambda: replace(GOOD_P, target_cell=(5, 4, 1)),
            r'target_cell: \[5, 4, 1\] is not current_cell',
        ),
        (
            lambda: replace(GOOD_P, current_cell=(5, -3, 1)),
            r'current_cell\[1\]: -3 is below the minimum 0',
        ),
        (
            lambda: replace(GOOD_P, current_cell=(5, 3)),
            r'current_cell: expected 3 elements, got 2',
        ),
        (lambda: replace(GOOD_P, q_type=(0.0,) * 6), r'q_type: expected 7 values, got 6'),
        (lambda: replace(GOOD_P, q_range=()), r'q_range: expected max_range=4 values, got 0'),
        (lambda: replace(GOOD_P, policy=''), r'policy: must not be empty'),
        (lambda: replace(GOOD_E, env_id='3_2_4'), r"env_id: '3_2_4' does not match"),
        (
            lambda: replace(GOOD_E, predicted_label='rich'),
            r'recognised: True contradicts predicted_label',
        ),
        (lambda: replace(GOOD_E, recognised=False), r'recognised: False contradicts'),
        (
            lambda: replace(GOOD_E, predicted_label=None),
            r'recognised: True contradicts predicted_label None',
        ),
        (
            lambda: replace(GOOD_E, label=None),
            r'EpisodeResult.label: expected a string, got NoneType None',
        ),
        (lambda: replace(GOOD_E, distance=-1), r'distance: -1 is below the minimum 0'),
        (lambda: replace(GOOD_V, latitude=91.0), r'latitude: 91.0 is out of range'),
        (
            lambda: replace(GOOD_V, heading_deg=360.0),
            r'heading_deg: 360.0 is out of range \(must be below 360.0\)',
        ),
        (lambda: replace(GOOD_V, mode='flying'), r"mode: 'flying' is not one of unknown"),
        (
            lambda: replace(GOOD_V, mission_current=3),
            r'mission_current: 3 is not below mission_count 3',
        ),
        (
            lambda: replace(GOOD_V, position_enu=(0.0, 0.0, math.nan)),
            r'position_enu\[2\]: expected a finite',
        ),
        (lambda: ClassList(('rav4', 'rav4'), ('a', 'b')), r'ClassList.keys: duplicate class keys'),
        (lambda: ClassList(('rav4',), ('a', 'b')), r'ClassList.names: 2 names for 1 keys'),
        (lambda: ClassList((), ()), r'ClassList.keys: expected at least 1 elements'),
        (
            lambda: ClassificationResult.from_scores(0, [0.5, 0.5]),
            r'class_scores: expected 10 elements, got 2',
        ),
    ],
)
def test_bad_values_name_the_field(make, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make()


def test_bad_values_are_refused_on_the_wire_too() -> None:
    data = GOOD_P.to_dict()
    data['action_type'] = 'hover'
    with pytest.raises(ValueError, match=r"^PolicyDecision\.action_type: 'hover' is not one of"):
        PolicyDecision.from_json(json.dumps(data))


def test_numpy_values_are_accepted_and_stored_as_python_types() -> None:
    import numpy as np

    scores = np.array([0.05] * 9 + [0.55], dtype=np.float32)
    result = ClassificationResult.from_scores(np.int64(12), scores)
    assert result.label == 'tiger' and type(result.stamp_ns) is int
    assert all(type(s) is float for s in result.class_scores)
    assert ClassificationResult.from_json(result.to_json()) == result


def test_class_list_matches_local() -> None:
    assert ClassList.local().matches_local()
    assert ClassList.local().keys == CLASS_KEYS
    assert not ClassList(('tiger', 'rav4'), ('Zhongxing Tiger', 'Toyota RAV4')).matches_local()


def test_action_names_are_the_action_module_s() -> None:
    with pytest.raises(ValueError):
        replace(GOOD_P, action_type=ACTION_NAMES[0].upper())


def test_error_messages_cut_huge_values() -> None:
    data = EXAMPLES['ClassificationResult'].to_dict()
    data['label'] = 'x' * 100_000
    with pytest.raises(ValueError) as info:
        ClassificationResult.from_dict(data)
    assert (
        str(info.value).startswith("ClassificationResult.label: 'xxx")
        and len(str(info.value)) < 300
    )
