"""Versioned JSON records carried on the ``std_msgs/String`` topics of the LUDO graph.

common_interfaces has no classification, decision or episode type, so these records are the
contract instead. Each record is a frozen dataclass whose fields are validated the same way,
whether it is built in Python or parsed from the wire: the field's type hint says what type is
accepted (``bool`` is not an ``int``, ``int`` is accepted where a float is expected, NaN/inf are
refused, lists become tuples) and ``spec(...)`` adds ranges, choices, lengths and patterns. A
record's own ``_check`` adds the few cross-field rules (label matches index, a move's target cell
is its current cell plus the action's displacement, ...). Every failure is a ``ValueError`` that
names the record, the field and the value, so a node can log it, drop the message, count it and
keep running.

On the wire a record is a JSON object: ``schema_version`` first, then every field, nothing else.
Parsing is strict: unknown version, missing or extra field, duplicate key, or wrong type fails.
"""

from __future__ import annotations

import functools
import json
import math
import numbers
import re
import types
import typing
from collections.abc import Sequence
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar, TypeVar, Union

from ludo_msgs_py import actions as _actions
from ludo_msgs_py import classes as _classes

# builtin_interfaces/Time carries int32 seconds: every stamp must fit it.
MAX_STAMP_NS = (2**31) * 1_000_000_000 - 1

R = TypeVar('R', bound='Record')


# --- the one validation mechanism -----------------------------------------------------------
@dataclass(frozen=True)
class FieldSpec:
    """Value constraints of one record field (applied to each element of a tuple field)."""

    lo: float | None = None
    hi: float | None = None
    hi_open: bool = False
    choices: tuple[Any, ...] | None = None
    length: int | None = None
    min_length: int | None = None
    pattern: str | None = None
    key: str | None = None  # JSON key when it differs from the field name (e.g. 'return')
    doc: str = ''


def spec(default: Any = MISSING, **constraints: Any) -> Any:
    """A dataclass field carrying a FieldSpec; without ``default`` the field is required."""
    meta = {'spec': FieldSpec(**constraints)}
    if default is MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


def _short(value: Any, limit: int = 60) -> str:
    """repr of a value for an error message, cut so one bad message does not flood a log."""
    text = repr(value)
    return text if len(text) <= limit else f'{text[: limit - 3]}...'


def _type_name(tp: Any) -> str:
    return getattr(tp, '__name__', str(tp))


def _coerce(where: str, tp: Any, value: Any, fspec: FieldSpec) -> Any:
    """Value checked against type hint ``tp`` and ``fspec``; ValueError names ``where``."""
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None:
            if type(None) in options:
                return None
            raise ValueError(f'{where}: must not be null')
        (inner,) = [o for o in options if o is not type(None)]
        return _coerce(where, inner, value, fspec)
    if origin is tuple:
        return _coerce_tuple(where, typing.get_args(tp), value, fspec)
    if tp is bool:
        if isinstance(value, bool) or type(value).__name__ == 'bool_':
            return bool(value)
        raise ValueError(
            f'{where}: expected a boolean, got {type(value).__name__} {_short(value)}'
        )
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ValueError(
                f'{where}: expected an integer, got {type(value).__name__} {_short(value)}'
            )
        return _check_scalar(where, int(value), fspec)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(
                f'{where}: expected a number, got {type(value).__name__} {_short(value)}'
            )
        number = float(value)
        if not math.isfinite(number):
            raise ValueError(f'{where}: expected a finite number, got {_short(value)}')
        return _check_scalar(where, number, fspec)
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(
                f'{where}: expected a string, got {type(value).__name__} {_short(value)}'
            )
        return _check_scalar(where, value, fspec)
    raise TypeError(f'{where}: unsupported field type {_type_name(tp)}')  # a bug in a record class


def _coerce_tuple(
    where: str, args: tuple[Any, ...], value: Any, fspec: FieldSpec
) -> tuple[Any, ...]:
    if hasattr(value, 'tolist') and not isinstance(value, (str, bytes)):
        value = value.tolist()  # numpy arrays from a model's output
    if not isinstance(value, (list, tuple)):
        raise ValueError(f'{where}: expected a list, got {type(value).__name__} {_short(value)}')
    if len(args) == 2 and args[1] is Ellipsis:
        element_types = [args[0]] * len(value)
        expected = fspec.length
    else:
        element_types = list(args)
        expected = len(args)
    if expected is not None and len(value) != expected:
        raise ValueError(f'{where}: expected {expected} elements, got {len(value)}')
    if fspec.min_length is not None and len(value) < fspec.min_length:
        raise ValueError(
            f'{where}: expected at least {fspec.min_length} elements, got {len(value)}'
        )
    return tuple(
        _coerce(f'{where}[{n}]', t, v, fspec) for n, (t, v) in enumerate(zip(element_types, value))
    )


def _check_scalar(where: str, value: Any, fspec: FieldSpec) -> Any:
    if fspec.choices is not None and value not in fspec.choices:
        shown = ', '.join(map(str, fspec.choices))
        raise ValueError(f'{where}: {_short(value)} is not one of {shown}')
    if isinstance(value, str):
        if fspec.min_length is not None and len(value) < fspec.min_length:
            raise ValueError(
                f'{where}: must not be empty'
                if fspec.min_length == 1
                else f'{where}: {_short(value)} is shorter than {fspec.min_length}'
            )
        if fspec.pattern is not None and re.fullmatch(fspec.pattern, value) is None:
            raise ValueError(f'{where}: {_short(value)} does not match {fspec.pattern}')
        return value
    if fspec.lo is not None and value < fspec.lo:
        raise ValueError(f'{where}: {_short(value)} is below the minimum {fspec.lo}')
    if fspec.hi is not None and (value >= fspec.hi if fspec.hi_open else value > fspec.hi):
        bound = f'below {fspec.hi}' if fspec.hi_open else f'at most {fspec.hi}'
        raise ValueError(f'{where}: {_short(value)} is out of range (must be {bound})')
    return value


def check_value(where: str, tp: Any, value: Any, **constraints: Any) -> Any:
    """One value checked like a record field (type hint ``tp``, FieldSpec constraints).

    For value types outside the records (codecs' CameraPose, GeoFix, ...), so every LUDO value
    is validated by one mechanism and fails with the same kind of message.
    """
    return _coerce(where, tp, value, FieldSpec(**constraints))


def _reject_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f'duplicate key {key!r}')
        out[key] = value
    return out


@functools.cache
def _field_plan(cls: type) -> tuple[tuple[str, str, Any, FieldSpec], ...]:
    """(field name, error prefix, type hint, spec) per field; resolved once per record class."""
    hints = typing.get_type_hints(cls)
    plan = []
    for f in fields(cls):
        fspec = f.metadata.get('spec', FieldSpec())
        # wire names
        plan.append((f.name, f'{cls.__name__}.{fspec.key or f.name}', hints[f.name], fspec))
    return tuple(plan)


@functools.cache
def _json_keys(cls: type) -> dict[str, str]:
    return {f.name: (f.metadata.get('spec') or FieldSpec()).key or f.name for f in fields(cls)}


class Record:
    """Base of every JSON record: validation on construction, strict (de)serialisation."""

    SCHEMA_VERSION: ClassVar[int] = 1

    def __post_init__(self) -> None:
        for name, where, tp, fspec in _field_plan(type(self)):
            object.__setattr__(self, name, _coerce(where, tp, getattr(self, name), fspec))
        self._check()

    def _check(self) -> None:
        """Cross-field rules of a record; raise ``self._error(field, message)``."""

    def _error(self, field_name: str, message: str) -> ValueError:
        key = _json_keys(type(self)).get(field_name, field_name)
        return ValueError(f'{type(self).__name__}.{key}: {message}')

    # --- wire format ---
    @classmethod
    def json_keys(cls) -> dict[str, str]:
        """Field name -> JSON key, in field order."""
        return dict(_json_keys(cls))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {'schema_version': self.SCHEMA_VERSION}
        for name, key in _json_keys(type(self)).items():
            value = getattr(self, name)
            out[key] = list(value) if isinstance(value, tuple) else value
        return out

    def to_json(self, indent: int | None = None) -> str:
        separators = None if indent is not None else (',', ':')
        return json.dumps(self.to_dict(), allow_nan=False, indent=indent, separators=separators)

    @classmethod
    def from_dict(cls: type[R], data: Any) -> R:
        name = cls.__name__
        if not isinstance(data, dict):
            raise ValueError(f'{name}: expected a JSON object, got {type(data).__name__}')
        if 'schema_version' not in data:
            raise ValueError(f'{name}.schema_version: missing field')
        version = data['schema_version']
        if isinstance(version, bool) or not isinstance(version, int):
            raise ValueError(f'{name}.schema_version: expected an integer, got {_short(version)}')
        if version != cls.SCHEMA_VERSION:
            raise ValueError(
                f'{name}.schema_version: unknown version {version!r} '
                f'(this build reads {cls.SCHEMA_VERSION})'
            )
        keys = _json_keys(cls)
        wire = set(keys.values())
        missing = [k for k in keys.values() if k not in data]
        if missing:
            raise ValueError(
                f'{name}.{missing[0]}: missing field'
                + (f' (also missing: {", ".join(missing[1:])})' if missing[1:] else '')
            )
        extra = sorted(k for k in data if k != 'schema_version' and k not in wire)
        if extra:
            raise ValueError(
                f'{name}.{extra[0]}: unknown field (value {_short(data[extra[0]])})'
                + (f'; also unknown: {", ".join(extra[1:])}' if extra[1:] else '')
            )
        return cls(**{field_name: data[key] for field_name, key in keys.items()})

    @classmethod
    def from_json(cls: type[R], text: str | bytes) -> R:
        try:
            data = json.loads(text, object_pairs_hook=_reject_duplicate_keys)
        except json.JSONDecodeError as exc:
            raise ValueError(f'{cls.__name__}: not valid JSON ({exc})') from None
        except ValueError as exc:
            raise ValueError(f'{cls.__name__}: {exc}') from None
        except (TypeError, RecursionError) as exc:
            raise ValueError(
                f'{cls.__name__}: not valid JSON ({type(exc).__name__}: {exc})'
            ) from None
        return cls.from_dict(data)


RECORDS: dict[str, type[Record]] = {}


def register(cls: type[R]) -> type[R]:
    RECORDS[cls.__name__] = cls
    return cls


def record_class(name: str) -> type[Record]:
    """Record class by name (the ``record`` column of the topic table)."""
    try:
        return RECORDS[name]
    except KeyError:
        raise ValueError(f'unknown record {name!r}; known: {", ".join(RECORDS)}') from None


_STAMP = dict(lo=0, hi=MAX_STAMP_NS, doc='header stamp of the observation, nanoseconds')
_CELL = dict(lo=0, doc='grid cell (i east, j north, k up)')
_ENV_ID = r'[A-Za-z0-9]+-[0-9]+-[0-9]+'


# --- the records ----------------------------------------------------------------------------
@register
@dataclass(frozen=True)
class ClassificationResult(Record):
    """The classifier's output for one observation (topic /ludo/perception/result)."""

    stamp_ns: int = spec(**_STAMP)
    label: str = spec(choices=_classes.CLASS_KEYS, doc='predicted class key')
    class_index: int = spec(lo=0, hi=_classes.NUM_CLASSES - 1, doc='index of label in CLASSES')
    confidence: float = spec(lo=0.0, hi=1.0, doc='probability of the predicted class')
    class_scores: tuple[float, ...] = spec(
        lo=0.0, hi=1.0, length=_classes.NUM_CLASSES, doc='softmax probabilities in CLASSES order'
    )

    def _check(self) -> None:
        if _classes.CLASS_KEYS[self.class_index] != self.label:
            raise self._error(
                'label',
                f'{self.label!r} does not match class_index {self.class_index} '
                f'({_classes.CLASS_KEYS[self.class_index]!r})',
            )

    @classmethod
    def from_scores(cls, stamp_ns: int, scores: Sequence[float]) -> ClassificationResult:
        """Result of a probability vector: label = argmax, confidence = its probability."""
        values = [float(s) for s in (scores.tolist() if hasattr(scores, 'tolist') else scores)]
        if len(values) != _classes.NUM_CLASSES:
            raise ValueError(
                f'ClassificationResult.class_scores: expected {_classes.NUM_CLASSES} '
                f'elements, got {len(values)}'
            )
        best = max(range(len(values)), key=values.__getitem__)
        return cls(stamp_ns, _classes.CLASS_KEYS[best], best, values[best], tuple(values))


@register
@dataclass(frozen=True)
class PolicyDecision(Record):
    """The policy's move/stop decision for one observation (topic /ludo/policy/decision).

    Q-values are the dual-branch scores (``q_type`` over the 7 types, ``q_range`` over
    1..max_range; q(type, range) = q_type + q_range); both are empty for policies without Q-values
    (random, forward, passive).
    """

    stamp_ns: int = spec(**_STAMP)
    policy: str = spec(min_length=1, doc='policy name, e.g. wmpl, random')
    step: int = spec(lo=0, doc='0-based decision index within the episode')
    decision: str = spec(choices=('move', 'stop'))
    action_type: str = spec(choices=_actions.ACTION_NAMES)
    action_range: int = spec(
        lo=1, key='range', doc='grid units; ignored for a stop (moves and costs nothing)'
    )
    max_range: int = spec(lo=1, doc='A, the largest range of the action space')
    current_cell: tuple[int, int, int] = spec(**_CELL)
    target_cell: tuple[int, int, int] = spec(doc='cell after the move (may be outside the grid)')
    q_type: tuple[float, ...] = spec()
    q_range: tuple[float, ...] = spec()

    def _check(self) -> None:
        if (self.decision == 'stop') != (self.action_type == 'stop'):
            raise self._error(
                'decision', f'{self.decision!r} contradicts action_type {self.action_type!r}'
            )
        if self.action_range > self.max_range:
            raise self._error(
                'action_range', f'{self.action_range} exceeds max_range {self.max_range}'
            )
        delta = _actions.displacement(self.action_type, self.action_range)
        expected = tuple(c + d for c, d in zip(self.current_cell, delta))
        if self.target_cell != expected:
            raise self._error(
                'target_cell',
                f'{list(self.target_cell)} is not current_cell '
                f'{list(self.current_cell)} moved by {self.action_type} '
                f'x{self.action_range} ({list(expected)})',
            )
        if self.q_type or self.q_range:
            if len(self.q_type) != _actions.NUM_TYPES:
                raise self._error(
                    'q_type', f'expected {_actions.NUM_TYPES} values, got {len(self.q_type)}'
                )
            if len(self.q_range) != self.max_range:
                raise self._error(
                    'q_range',
                    f'expected max_range={self.max_range} values, got {len(self.q_range)}',
                )

    @property
    def is_stop(self) -> bool:
        return self.decision == 'stop'

    @property
    def flat_action(self) -> int:
        """Index in the flat Discrete(7 * max_range) action space."""
        return _actions.to_flat(self.action_type, self.action_range, self.max_range)


@register
@dataclass(frozen=True)
class EpisodeResult(Record):
    """Outcome of one finished single-target episode (topic /ludo/episode/result)."""

    stamp_ns: int = spec(**_STAMP)
    env_id: str = spec(
        pattern=_ENV_ID, doc='multi-target environment <region>-<subregion>-<trial>'
    )
    target_id: int = spec(lo=0)
    episode: int = spec(lo=0)
    policy: str = spec(min_length=1)
    steps: int = spec(lo=0, doc='decisions taken, the final stop included')
    distance: int = spec(lo=0, doc='sum of move ranges, grid units (the paper metric)')
    episode_return: float = spec(key='return', doc='undiscounted sum of rewards')
    recognised: bool = spec()
    label: str = spec(choices=_classes.CLASS_KEYS, doc='true class key')
    predicted_label: str | None = spec(
        choices=_classes.CLASS_KEYS, doc='classifier output at the end'
    )
    start_cell: tuple[int, int, int] = spec(**_CELL)
    final_cell: tuple[int, int, int] = spec(**_CELL)
    out_of_bounds: bool = spec(doc='ended by a move out of the grid (excluded from metrics)')

    def _check(self) -> None:
        if self.recognised != (self.predicted_label == self.label):
            raise self._error(
                'recognised',
                f'{self.recognised} contradicts predicted_label '
                f'{self.predicted_label!r} vs label {self.label!r}',
            )


VEHICLE_MODES: tuple[str, ...] = (
    'unknown',
    'idle',
    'takeoff',
    'mission',
    'guided',
    'hold',
    'rtl',
    'land',
)


@register
@dataclass(frozen=True)
class VehicleState(Record):
    """Vehicle telemetry as the bridge sees it (topic /ludo/vehicle/state)."""

    stamp_ns: int = spec(**_STAMP)
    position_enu: tuple[float, float, float] = spec(doc='metres in ludo_map')
    latitude: float = spec(lo=-90.0, hi=90.0)
    longitude: float = spec(lo=-180.0, hi=180.0)
    altitude_m: float = spec(doc='metres above take-off')
    heading_deg: float = spec(lo=0.0, hi=360.0, hi_open=True, doc='clockwise from north')
    gimbal_pitch_deg: float = spec(lo=-90.0, hi=90.0, doc='0 level, -90 straight down')
    mode: str = spec(choices=VEHICLE_MODES)
    armed: bool = spec()
    mission_count: int = spec(lo=0, doc='items of the uploaded mission')
    mission_current: int = spec(lo=-1, doc='item being flown, -1 none')
    mission_reached: int = spec(lo=-1, doc='last item reached, -1 none')

    def _check(self) -> None:
        for name in ('mission_current', 'mission_reached'):
            value = getattr(self, name)
            if value >= self.mission_count and value != -1:
                raise self._error(name, f'{value} is not below mission_count {self.mission_count}')


@register
@dataclass(frozen=True)
class ClassList(Record):
    """The class list in a classifier's output order (latched topic /ludo/perception/classes)."""

    keys: tuple[str, ...] = spec(choices=_classes.CLASS_KEYS, min_length=1)
    names: tuple[str, ...] = spec(min_length=1)

    def _check(self) -> None:
        if len(set(self.keys)) != len(self.keys):
            raise self._error('keys', f'duplicate class keys in {list(self.keys)}')
        if len(self.names) != len(self.keys):
            raise self._error('names', f'{len(self.names)} names for {len(self.keys)} keys')

    @classmethod
    def local(cls) -> ClassList:
        """This build's class list (ludo_msgs_py.classes)."""
        return cls(_classes.CLASS_KEYS, _classes.CLASS_NAMES)

    def matches_local(self) -> bool:
        """True when a peer's class order equals ours, so score vectors line up."""
        return self.keys == _classes.CLASS_KEYS


_PIXEL = dict(lo=0.0, doc='xmin, ymin, xmax, ymax in frame pixels')
TRACK_STATUSES = ('acquired', 'tracked', 'lost')


def _check_frame_box(record: Record, name: str, box: Sequence[float], w: int, h: int) -> None:
    x0, y0, x1, y1 = box
    if not (x0 <= x1 <= w and y0 <= y1 <= h):
        raise record._error(name, f'{list(box)} is not a box inside the {w}x{h} frame')


@register
@dataclass(frozen=True)
class DetectionList(Record):
    """Every vehicle the detector found in one full frame (topic /ludo/detection/boxes)."""

    stamp_ns: int = spec(**_STAMP)
    width: int = spec(lo=1, doc='frame width, px')
    height: int = spec(lo=1, doc='frame height, px')
    boxes: tuple[tuple[float, float, float, float], ...] = spec(**_PIXEL)
    scores: tuple[float, ...] = spec(lo=0.0, hi=1.0, doc='detector score of each box')

    def _check(self) -> None:
        if len(self.scores) != len(self.boxes):
            raise self._error('scores', f'{len(self.scores)} scores for {len(self.boxes)} boxes')
        for n, box in enumerate(self.boxes):
            _check_frame_box(self, f'boxes[{n}]', box, self.width, self.height)


@register
@dataclass(frozen=True)
class TargetTrack(Record):
    """The chosen target's box in one full frame, kept across moves (/ludo/detection/target).

    ``acquired``: the first frame, box given; ``tracked``: a detection matched the box the grid
    geometry predicted from the previous frame; ``lost``: none did (box = the prediction)."""

    stamp_ns: int = spec(**_STAMP)
    status: str = spec(choices=TRACK_STATUSES)
    box: tuple[float, float, float, float] = spec(**_PIXEL)
    predicted: tuple[float, float, float, float] = spec(**_PIXEL)
    score: float = spec(lo=0.0, hi=1.0, doc='score of the matched detection, 0 when lost')
    iou: float = spec(lo=0.0, hi=1.0, doc='overlap of box and predicted')
    lost_frames: int = spec(lo=0, doc='frames in a row without a match')

    def _check(self) -> None:
        if self.status == 'lost' and self.lost_frames == 0:
            raise self._error('lost_frames', 'a lost target has lost_frames >= 1')
        if self.status != 'lost' and self.lost_frames != 0:
            raise self._error('lost_frames', f'{self.lost_frames} for status {self.status!r}')


def examples() -> dict[str, Record]:
    """One valid instance of every record, by name:
    the README's examples, test and bench inputs."""
    return {
        'ClassificationResult': ClassificationResult.from_scores(
            12_500_000_000, [0.02, 0.01, 0.05, 0.6, 0.1, 0.05, 0.07, 0.04, 0.03, 0.03]
        ),
        'PolicyDecision': PolicyDecision(
            12_500_000_000,
            'wmpl',
            1,
            'move',
            'north',
            2,
            4,
            (5, 3, 1),
            (5, 5, 1),
            (0.1, -0.2, 0.0, 0.3, -0.1, 0.05, 0.4),
            (0.2, 0.1, -0.1, -0.3),
        ),
        'EpisodeResult': EpisodeResult(
            14_000_000_000,
            '3-2-4',
            1,
            17,
            'wmpl',
            3,
            2,
            0.46,
            True,
            'focus',
            'focus',
            (5, 3, 1),
            (5, 5, 1),
            False,
        ),
        'VehicleState': VehicleState(
            13_000_000_000,
            (40.0, -80.0, 150.0),
            30.25,
            120.1,
            150.0,
            333.4,
            -61.8,
            'mission',
            True,
            3,
            1,
            0,
        ),
        'ClassList': ClassList.local(),
        'DetectionList': DetectionList(
            12_500_000_000,
            320,
            240,
            ((150.0, 112.5, 155.0, 116.0), (164.0, 112.0, 166.5, 116.0)),
            (0.91, 0.42),
        ),
        'TargetTrack': TargetTrack(
            12_500_000_000,
            'tracked',
            (150.0, 112.5, 155.0, 116.0),
            (150.5, 112.0, 155.5, 116.0),
            0.91,
            0.75,
            0,
        ),
    }


def parse_record(name: str, text: str | bytes) -> Record:
    """Parse JSON ``text`` as the record called ``name``."""
    return record_class(name).from_json(text)
