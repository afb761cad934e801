"""Codecs between LUDO domain values and common_interfaces messages.

Each concept has both directions here, so every node encodes and decodes the same way:

- stamps: integer nanoseconds <-> ``builtin_interfaces/Time``; ``stamp_of(msg)`` reads a header;
- images: numpy ``uint8`` arrays <-> ``sensor_msgs/Image`` (rgb8, bgr8, mono8; row padding and
  non-contiguous arrays handled, a wrong ``step`` or data length is refused);
- target box (xmin, ymin, xmax, ymax) <-> ``geometry_msgs/PolygonStamped`` (4 corners);
- camera pose (ENU position + compass azimuth + gimbal pitch) <-> ``geometry_msgs/PoseStamped``;
- geodetic fix <-> ``sensor_msgs/NavSatFix``; patch intrinsics <-> ``sensor_msgs/CameraInfo``;
- JSON records (``ludo_msgs_py.records``) <-> ``std_msgs/String``;
- a whole observation (image + box + pose, one stamp) <-> its three messages.

Message classes are imported inside the functions: importing this module needs neither rclpy
nor the interface packages. Decoders raise ``ValueError`` naming the message field and value.

Orientation convention (REP 103/105): the pose's orientation is that of a camera body frame
whose x axis is the optical axis, z up when level, in the ENU frame ``ludo_map``. It is built as
yaw about z then pitch about the new y, no roll: ``yaw_enu = 90 deg - azimuth`` (azimuth is a
compass heading, clockwise from north) and ``pitch_ros = -gimbal_pitch`` (gimbal pitch is 0
level, -90 straight down; a positive ROS pitch tips x downwards). Decoding ignores roll.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ludo_msgs_py.records import MAX_STAMP_NS, Record, check_value, record_class
from ludo_msgs_py.topics import (
    CAMERA_IMAGE,
    FRAME_CAMERA,
    FRAME_GNSS,
    FRAME_MAP,
    OBSERVATION_TOPICS,
    TARGET_BOX,
    UAV_POSE,
)

_NS = 1_000_000_000
FLOAT32_MAX = 3.4028234663852886e38


# --- stamps ---------------------------------------------------------------------------------
def ns_to_time(stamp_ns: int) -> Any:
    """``builtin_interfaces/Time`` of integer nanoseconds (0 .. int32 seconds)."""
    from builtin_interfaces.msg import Time

    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer)):
        raise ValueError(
            f'stamp: expected integer nanoseconds, got {type(stamp_ns).__name__} {stamp_ns!r}'
        )
    if not 0 <= int(stamp_ns) <= MAX_STAMP_NS:
        raise ValueError(f'stamp: {stamp_ns} ns outside 0..{MAX_STAMP_NS} (int32 seconds)')
    sec, nanosec = divmod(int(stamp_ns), _NS)
    return Time(sec=sec, nanosec=nanosec)


def time_to_ns(stamp: Any) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    if not 0 <= stamp.nanosec < _NS:
        raise ValueError(f'stamp.nanosec: {stamp.nanosec} outside 0..{_NS - 1}')
    if stamp.sec < 0:
        raise ValueError(f'stamp.sec: {stamp.sec} is negative')
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def make_header(stamp_ns: int, frame_id: str) -> Any:
    from std_msgs.msg import Header

    return Header(stamp=ns_to_time(stamp_ns), frame_id=str(frame_id))


def stamp_of(msg: Any) -> int:
    """Header stamp (ns) of a stamped message; ValueError for headerless types."""
    header = getattr(msg, 'header', None)
    if header is None:
        raise ValueError(f'{type(msg).__name__} has no header: cannot read its stamp')
    return time_to_ns(header.stamp)


# --- images ---------------------------------------------------------------------------------
IMAGE_CHANNELS: dict[str, int] = {'rgb8': 3, 'bgr8': 3, 'mono8': 1}


def _check_encoding(encoding: str, where: str) -> int:
    try:
        return IMAGE_CHANNELS[encoding]
    except KeyError:
        raise ValueError(
            f'{where}: unsupported encoding {encoding!r}; supported: {", ".join(IMAGE_CHANNELS)}'
        ) from None


def image_to_msg(
    image: np.ndarray, encoding: str = 'rgb8', stamp_ns: int = 0, frame_id: str = FRAME_CAMERA
) -> Any:
    """``sensor_msgs/Image`` of a uint8 array:
    (H, W, 3) for rgb8/bgr8, (H, W) or (H, W, 1) for mono8."""
    from sensor_msgs.msg import Image

    channels = _check_encoding(encoding, 'image')
    if not isinstance(image, np.ndarray):
        raise ValueError(f'image: expected a numpy array, got {type(image).__name__}')
    if image.dtype != np.uint8:
        raise ValueError(f'image: dtype {image.dtype}, expected uint8 for {encoding}')
    if channels == 1 and image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    expected_ndim = 3 if channels == 3 else 2
    if image.ndim != expected_ndim or (channels == 3 and image.shape[2] != 3):
        want = '(H, W, 3)' if channels == 3 else '(H, W) or (H, W, 1)'
        raise ValueError(f'image: shape {image.shape} does not fit {encoding}, expected {want}')
    height, width = image.shape[:2]
    if height == 0 or width == 0:
        raise ValueError(f'image: empty image of shape {image.shape}')
    msg = Image()
    msg.header = make_header(stamp_ns, frame_id)
    msg.height, msg.width = int(height), int(width)
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(width) * channels
    msg.data = np.ascontiguousarray(image).tobytes()
    return msg


def msg_to_image(msg: Any, encoding: str | None = None, copy: bool = True) -> np.ndarray:
    """uint8 array of a ``sensor_msgs/Image``, optionally converted to ``encoding``.

    Conversions: rgb8 <-> bgr8 and mono8 -> rgb8/bgr8 (colour to mono is refused: it is lossy
    and not needed by LUDO). ``copy=False`` returns a read-only view of the message buffer when
    no conversion or padding removal is needed.
    """
    channels = _check_encoding(msg.encoding, 'image.encoding')
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height == 0 or width == 0:
        raise ValueError(f'image: empty image (height={height}, width={width})')
    row_bytes = width * channels
    if step < row_bytes:
        raise ValueError(
            f'image.step: {step} is smaller than width*channels = {row_bytes} ({msg.encoding})'
        )
    if len(msg.data) != step * height:
        raise ValueError(
            f'image.data: {len(msg.data)} bytes, expected step*height = {step}*{height} '
            f'= {step * height}'
        )
    flat = np.frombuffer(msg.data, dtype=np.uint8)
    rows = flat.reshape(height, step)
    if step != row_bytes:
        rows = rows[:, :row_bytes]
    array = rows.reshape(height, width, channels) if channels == 3 else rows.reshape(height, width)
    target = msg.encoding if encoding is None else encoding
    if target != msg.encoding:
        _check_encoding(target, 'requested encoding')
        if msg.encoding == 'mono8':
            return np.repeat(array[:, :, None], 3, axis=2)  # a new contiguous array
        if target == 'mono8':
            raise ValueError(f'image: converting {msg.encoding} to mono8 is not supported')
        # fancy indexing copies, contiguous; ~4x faster than [..., ::-1]
        return array[:, :, [2, 1, 0]]
    if copy or not array.flags.c_contiguous:
        return np.array(array, order='C', copy=True)
    array.flags.writeable = False
    return array


# --- target box -----------------------------------------------------------------------------
Box = tuple[float, float, float, float]


def _finite_pixels(values: Sequence[Any], where: str) -> list[float]:
    return [
        check_value(f'{where}.{name}', float, v, lo=-FLOAT32_MAX, hi=FLOAT32_MAX)
        for name, v in zip(('xmin', 'ymin', 'xmax', 'ymax'), values)
    ]


def _set_checked(obj: Any, kind: type, names: Sequence[str], **constraints: Any) -> None:
    """Validate (and normalise to ``kind``) fields of a frozen value dataclass in place."""
    for name in names:
        value = check_value(
            f'{type(obj).__name__}.{name}', kind, getattr(obj, name), **constraints
        )
        object.__setattr__(obj, name, value)


def box_to_polygon(box: Sequence[float], stamp_ns: int = 0, frame_id: str = FRAME_CAMERA) -> Any:
    """``PolygonStamped`` with corners (xmin,ymin), (xmax,ymin), (xmax,ymax), (xmin,ymax).

    Point32 is float32: integer pixel boxes (the dataset's) are exact, fractions are rounded.
    """
    from geometry_msgs.msg import Point32, PolygonStamped

    if len(box) != 4:
        raise ValueError(f'box: expected (xmin, ymin, xmax, ymax), got {len(box)} values')
    xmin, ymin, xmax, ymax = _finite_pixels(box, 'box')
    if xmin > xmax or ymin > ymax:
        raise ValueError(f'box: min exceeds max in {tuple(box)!r}')
    msg = PolygonStamped()
    msg.header = make_header(stamp_ns, frame_id)
    msg.polygon.points = [
        Point32(x=x, y=y, z=0.0)
        for x, y in ((xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax))
    ]
    return msg


def polygon_to_box(msg: Any) -> Box:
    """(xmin, ymin, xmax, ymax) of a 4-corner axis-aligned ``PolygonStamped``."""
    points = msg.polygon.points
    if len(points) != 4:
        raise ValueError(f'polygon.points: {len(points)} points, expected the 4 corners of a box')
    xs = [float(p.x) for p in points]
    ys = [float(p.y) for p in points]
    for n, (x, y) in enumerate(zip(xs, ys)):
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f'polygon.points[{n}]: ({x}, {y}) is not finite')
    xmin, xmax, ymin, ymax = min(xs), max(xs), min(ys), max(ys)
    corners = sorted(zip(xs, ys))
    expected = sorted([(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)])
    if corners != expected:
        raise ValueError(
            f'polygon.points: {list(zip(xs, ys))} are not the corners of an axis-aligned box'
        )
    return xmin, ymin, xmax, ymax


# --- camera pose ----------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraPose:
    """Camera position in ENU metres and its aim as compass azimuth / gimbal pitch (degrees)."""

    x: float
    y: float
    z: float
    azimuth_deg: float  # clockwise from north, normalised to [0, 360)
    pitch_deg: float  # 0 level, -90 straight down, [-90, 90]

    def __post_init__(self) -> None:
        _set_checked(self, float, ('x', 'y', 'z', 'azimuth_deg'))
        _set_checked(self, float, ('pitch_deg',), lo=-90.0, hi=90.0)
        object.__setattr__(self, 'azimuth_deg', _wrap_degrees(self.azimuth_deg))

    @property
    def position(self) -> tuple[float, float, float]:
        return self.x, self.y, self.z


def _wrap_degrees(angle: float) -> float:
    wrapped = angle % 360.0
    return 0.0 if wrapped >= 360.0 else wrapped


def camera_quaternion(azimuth_deg: float, pitch_deg: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the camera orientation in ENU (see the module docstring)."""
    half_yaw = math.radians(90.0 - azimuth_deg) / 2.0
    half_pitch = math.radians(-pitch_deg) / 2.0
    sz, cz = math.sin(half_yaw), math.cos(half_yaw)
    sy, cy = math.sin(half_pitch), math.cos(half_pitch)
    return -sz * sy, cz * sy, sz * cy, cz * cy


def quaternion_to_camera(x: float, y: float, z: float, w: float) -> tuple[float, float]:
    """(azimuth_deg, pitch_deg) of a camera orientation quaternion; roll is ignored.

    Yaw comes from the body y axis (horizontal for a roll-free camera), so it stays defined when
    the camera looks straight down.
    """
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(norm) or norm < 1e-9:
        raise ValueError(f'orientation: ({x}, {y}, {z}, {w}) is not a valid quaternion')
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    axis_x = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    axis_y = (2 * (x * y - w * z), 1 - 2 * (x * x + z * z))
    yaw = math.atan2(-axis_y[0], axis_y[1])
    pitch = math.degrees(math.atan2(axis_x[2], math.hypot(axis_x[0], axis_x[1])))
    return _wrap_degrees(90.0 - math.degrees(yaw)), max(-90.0, min(90.0, pitch))


def pose_to_msg(pose: CameraPose, stamp_ns: int = 0, frame_id: str = FRAME_MAP) -> Any:
    """``geometry_msgs/PoseStamped`` of a camera pose (position in ``frame_id``, ENU)."""
    from geometry_msgs.msg import PoseStamped

    if not isinstance(pose, CameraPose):
        raise ValueError(f'pose: expected a CameraPose, got {type(pose).__name__}')
    msg = PoseStamped()
    msg.header = make_header(stamp_ns, frame_id)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = pose.x, pose.y, pose.z
    q = camera_quaternion(pose.azimuth_deg, pose.pitch_deg)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = q
    return msg


def msg_to_pose(msg: Any) -> CameraPose:
    """Camera pose of a ``PoseStamped`` written by ``pose_to_msg`` (or any roll-free pose)."""
    p, o = msg.pose.position, msg.pose.orientation
    for name in ('x', 'y', 'z'):
        if not math.isfinite(getattr(p, name)):
            raise ValueError(f'pose.position.{name}: {getattr(p, name)} is not finite')
    azimuth, pitch = quaternion_to_camera(o.x, o.y, o.z, o.w)
    return CameraPose(p.x, p.y, p.z, azimuth, pitch)


# --- geodetic fix ---------------------------------------------------------------------------
@dataclass(frozen=True)
class GeoFix:
    """WGS-84 latitude/longitude in degrees, altitude in metres (as the producer defines it)."""

    latitude: float
    longitude: float
    altitude: float

    def __post_init__(self) -> None:
        _set_checked(self, float, ('latitude',), lo=-90.0, hi=90.0)
        _set_checked(self, float, ('longitude',), lo=-180.0, hi=180.0)
        _set_checked(self, float, ('altitude',))


def fix_to_msg(
    fix: GeoFix,
    stamp_ns: int = 0,
    frame_id: str = FRAME_GNSS,
    horizontal_sigma_m: float | None = None,
    vertical_sigma_m: float | None = None,
) -> Any:
    """``sensor_msgs/NavSatFix`` (status FIX, service GPS);
    covariance diagonal if sigmas are given."""
    from sensor_msgs.msg import NavSatFix, NavSatStatus

    if not isinstance(fix, GeoFix):
        raise ValueError(f'fix: expected a GeoFix, got {type(fix).__name__}')
    msg = NavSatFix()
    msg.header = make_header(stamp_ns, frame_id)
    msg.status.status = NavSatStatus.STATUS_FIX
    msg.status.service = NavSatStatus.SERVICE_GPS
    msg.latitude, msg.longitude, msg.altitude = fix.latitude, fix.longitude, fix.altitude
    if horizontal_sigma_m is None or vertical_sigma_m is None:
        msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_UNKNOWN
    else:
        h2, v2 = float(horizontal_sigma_m) ** 2, float(vertical_sigma_m) ** 2
        msg.position_covariance = [h2, 0.0, 0.0, 0.0, h2, 0.0, 0.0, 0.0, v2]
        msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
    return msg


def msg_to_fix(msg: Any) -> GeoFix:
    """Geodetic position of a ``NavSatFix``; a message without a fix is refused."""
    from sensor_msgs.msg import NavSatStatus

    if msg.status.status == NavSatStatus.STATUS_NO_FIX:
        raise ValueError('fix.status: STATUS_NO_FIX, the message carries no position')
    try:
        return GeoFix(msg.latitude, msg.longitude, msg.altitude)
    except ValueError as exc:
        raise ValueError(str(exc).replace('GeoFix.', 'fix.')) from None


# --- camera intrinsics ----------------------------------------------------------------------
@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the target patch (pixels), no distortion."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        _set_checked(self, int, ('width', 'height'), lo=1)
        _set_checked(self, float, ('fx', 'fy', 'cx', 'cy'))
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(
                f'Intrinsics: focal lengths must be positive, got fx={self.fx}, fy={self.fy}'
            )


def intrinsics_to_camera_info(
    intr: Intrinsics, stamp_ns: int = 0, frame_id: str = FRAME_CAMERA
) -> Any:
    from sensor_msgs.msg import CameraInfo

    msg = CameraInfo()
    msg.header = make_header(stamp_ns, frame_id)
    msg.width, msg.height = intr.width, intr.height
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    msg.k = [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def camera_info_to_intrinsics(msg: Any) -> Intrinsics:
    k = [float(v) for v in msg.k]
    if k[8] == 0.0:
        raise ValueError('camera_info.k: K[2][2] is 0 (camera not calibrated)')
    if any(d != 0.0 for d in msg.d):
        raise ValueError(
            f'camera_info.d: non-zero distortion {list(msg.d)} is not supported for patches'
        )
    return Intrinsics(
        int(msg.width), int(msg.height), k[0] / k[8], k[4] / k[8], k[2] / k[8], k[5] / k[8]
    )


# --- JSON records ---------------------------------------------------------------------------
def record_to_msg(record: Record) -> Any:
    """``std_msgs/String`` carrying a record as compact JSON."""
    from std_msgs.msg import String

    if not isinstance(record, Record):
        raise ValueError(
            f'record: expected a ludo_msgs_py.records record, got {type(record).__name__}'
        )
    return String(data=record.to_json())


def msg_to_record(msg: Any, record: type[Record] | str) -> Record:
    """Strictly parsed record of a ``std_msgs/String``; ``record`` is the class or its name."""
    cls = record_class(record) if isinstance(record, str) else record
    return cls.from_json(msg.data)


# --- one observation ------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Observation:
    """What one observation carries on the wire: patch, target box and camera pose, one stamp."""

    stamp_ns: int
    image: np.ndarray  # (H, W, 3) uint8 rgb8
    box: Box  # xmin, ymin, xmax, ymax in patch pixels
    pose: CameraPose


def encode_observation(obs: Observation) -> dict[str, Any]:
    """Topic name -> message for each of ``topics.OBSERVATION_TOPICS``, all with
    ``obs.stamp_ns``."""
    return {
        CAMERA_IMAGE.name: image_to_msg(obs.image, 'rgb8', obs.stamp_ns, CAMERA_IMAGE.frame_id),
        TARGET_BOX.name: box_to_polygon(obs.box, obs.stamp_ns, TARGET_BOX.frame_id),
        UAV_POSE.name: pose_to_msg(obs.pose, obs.stamp_ns, UAV_POSE.frame_id),
    }


def decode_observation(msgs: dict[str, Any]) -> Observation:
    """Inverse of ``encode_observation`` (e.g. on a synchroniser's complete set);
    stamps must agree."""
    missing = [t.name for t in OBSERVATION_TOPICS if t.name not in msgs]
    if missing:
        raise ValueError(f'observation: missing {", ".join(missing)}')
    stamps = {t.name: stamp_of(msgs[t.name]) for t in OBSERVATION_TOPICS}
    if len(set(stamps.values())) != 1:
        raise ValueError(f'observation: stamps differ {stamps}')
    return Observation(
        stamps[CAMERA_IMAGE.name],
        msg_to_image(msgs[CAMERA_IMAGE.name], 'rgb8'),
        polygon_to_box(msgs[TARGET_BOX.name]),
        msg_to_pose(msgs[UAV_POSE.name]),
    )


class RecordDecoder:
    """Strict record decoding for a subscription callback: never raises on bad input.

    docs/DESIGN.md §4: a malformed record is dropped and counted and the node keeps running.
    Every node that subscribes to a record topic does exactly that, so it lives here once:
    ``decode = RecordDecoder(topics.PERCEPTION_RESULT, on_error=logger.warning)``, then
    ``record = decode(msg)`` is the record or None (counted in ``malformed``, reported).
    """

    def __init__(self, topic: Any, on_error: Callable[[str], None] | None = None) -> None:
        if getattr(topic, 'record', None) is None:
            raise ValueError(
                f'RecordDecoder: {getattr(topic, "name", topic)!r} is not a record topic'
            )
        self.topic = topic
        self.record_class = record_class(topic.record)
        self.on_error = on_error
        self.valid = 0
        self.malformed = 0
        self.last_error: str | None = None

    def __call__(self, msg: Any) -> Record | None:
        try:
            record = self.record_class.from_json(msg.data)
        except (ValueError, AttributeError, TypeError) as exc:  # not a String, or bad content
            self.malformed += 1
            self.last_error = str(exc)
            if self.on_error is not None:
                self.on_error(
                    f'dropped malformed message on {self.topic.name} '
                    f'({self.malformed} so far): {exc}'
                )
            return None
        self.valid += 1
        return record
