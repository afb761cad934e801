"""Codecs: property round trips through real message objects, and clear errors on bad messages.

Messages are also pushed through rclpy's CDR serialisation (no DDS, no rclpy.init) so what is
compared is what a subscriber would decode.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ludo_msgs_py import codecs
from ludo_msgs_py.codecs import CameraPose, GeoFix, Intrinsics
from ludo_msgs_py.records import MAX_STAMP_NS, ClassificationResult
from ludo_msgs_py.testing import any_record
from ludo_msgs_py.topics import FRAME_CAMERA, FRAME_GNSS, FRAME_MAP, OBSERVATION_TOPICS

SETTINGS = settings(max_examples=60, deadline=None)


def wire(msg):
    """The message after CDR serialisation and back, as a subscriber receives it."""
    from rclpy.serialization import deserialize_message, serialize_message

    return deserialize_message(serialize_message(msg), type(msg))


def angle_gap(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


# --- stamps ---------------------------------------------------------------------------------
@SETTINGS
@given(st.integers(0, MAX_STAMP_NS))
def test_stamp_round_trip(ns: int) -> None:
    t = wire(codecs.ns_to_time(ns))
    assert codecs.time_to_ns(t) == ns and 0 <= t.nanosec < 10**9


@pytest.mark.parametrize(
    'bad,match',
    [
        (-1, 'outside 0'),
        (MAX_STAMP_NS + 1, 'int32 seconds'),
        (True, 'expected integer nanoseconds'),
        (1.5, 'got float'),
    ],
)
def test_bad_stamps(bad, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        codecs.ns_to_time(bad)


def test_bad_time_message_and_headerless_stamp() -> None:
    from builtin_interfaces.msg import Time
    from std_msgs.msg import String

    with pytest.raises(ValueError, match='stamp.sec: -3 is negative'):
        codecs.time_to_ns(Time(sec=-3, nanosec=0))
    bad = Time()
    bad.nanosec = 10**9  # the field accepts it; the decoder must not
    with pytest.raises(ValueError, match='stamp.nanosec: 1000000000 outside'):
        codecs.time_to_ns(bad)
    with pytest.raises(ValueError, match='String has no header'):
        codecs.stamp_of(String())


# --- images ---------------------------------------------------------------------------------
def images(encoding: str):
    def shape(hw):
        return hw if encoding == 'mono8' else (*hw, 3)

    return st.tuples(st.integers(1, 24), st.integers(1, 24)).flatmap(
        lambda hw: hnp.arrays(np.uint8, shape(hw))
    )


@SETTINGS
@given(
    st.sampled_from(['rgb8', 'bgr8', 'mono8']).flatmap(lambda e: st.tuples(st.just(e), images(e))),
    st.integers(0, MAX_STAMP_NS),
)
def test_image_round_trip(case, stamp: int) -> None:
    encoding, image = case
    msg = wire(codecs.image_to_msg(image, encoding, stamp))
    assert (msg.encoding, msg.height, msg.width, msg.header.frame_id) == (
        encoding,
        image.shape[0],
        image.shape[1],
        FRAME_CAMERA,
    )
    assert msg.step == image.shape[1] * (1 if encoding == 'mono8' else 3)
    back = codecs.msg_to_image(msg)
    assert back.dtype == np.uint8 and np.array_equal(back, image) and codecs.stamp_of(msg) == stamp
    view = codecs.msg_to_image(msg, copy=False)
    assert np.array_equal(view, image) and not view.flags.writeable


@SETTINGS
@given(hnp.arrays(np.uint8, (9, 11, 3)), st.integers(1, 3), st.integers(1, 3), st.booleans())
def test_non_contiguous_arrays_are_encoded_by_value(
    base: np.ndarray, sy: int, sx: int, flip: bool
) -> None:
    view = base[::sy, ::sx]
    if flip:
        view = view[:, :, ::-1]
    msg = codecs.image_to_msg(view, 'rgb8')
    assert np.array_equal(codecs.msg_to_image(wire(msg)), view)


@SETTINGS
@given(
    hnp.arrays(np.uint8, st.tuples(st.integers(1, 12), st.integers(1, 12), st.just(3))),
    st.integers(1, 9),
)
def test_padded_rows_are_decoded(image: np.ndarray, pad: int) -> None:
    """Publishers may pad rows (step > width * channels); the padding is skipped."""
    from sensor_msgs.msg import Image

    h, w, _ = image.shape
    rows = np.concatenate([image.reshape(h, w * 3), np.full((h, pad), 7, np.uint8)], axis=1)
    msg = Image(height=h, width=w, encoding='rgb8', step=w * 3 + pad, data=rows.tobytes())
    back = codecs.msg_to_image(wire(msg))
    assert np.array_equal(back, image) and back.flags.c_contiguous
    assert np.array_equal(codecs.msg_to_image(msg, copy=False), image)
    assert np.array_equal(codecs.msg_to_image(msg, 'bgr8'), image[:, :, ::-1])


def test_encoding_conversions() -> None:
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    msg = codecs.image_to_msg(rgb, 'rgb8')
    assert np.array_equal(codecs.msg_to_image(msg, 'bgr8'), rgb[:, :, ::-1])
    mono = rgb[:, :, 0].copy()
    as_rgb = codecs.msg_to_image(codecs.image_to_msg(mono[:, :, None], 'mono8'), 'rgb8')
    assert as_rgb.shape == (2, 3, 3) and np.array_equal(as_rgb[:, :, 2], mono)
    with pytest.raises(ValueError, match='converting rgb8 to mono8 is not supported'):
        codecs.msg_to_image(msg, 'mono8')
    with pytest.raises(ValueError, match="requested encoding: unsupported encoding 'yuv422'"):
        codecs.msg_to_image(msg, 'yuv422')


def _image_msg(**overrides):
    msg = codecs.image_to_msg(np.zeros((4, 5, 3), np.uint8), 'rgb8')
    for key, value in overrides.items():
        setattr(msg, key, value)
    return msg


@pytest.mark.parametrize(
    'overrides,match',
    [
        ({'data': bytes(59)}, r'image.data: 59 bytes, expected step\*height = 15\*4 = 60'),
        ({'step': 14, 'data': bytes(56)}, r'image.step: 14 is smaller than width\*channels = 15'),
        ({'encoding': '16UC1'}, r"image.encoding: unsupported encoding '16UC1'"),
        ({'height': 0, 'data': b''}, r'image: empty image'),
    ],
)
def test_bad_image_messages(overrides: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        codecs.msg_to_image(_image_msg(**overrides))


@pytest.mark.parametrize(
    'array,encoding,match',
    [
        (np.zeros((4, 5, 3), np.float32), 'rgb8', 'dtype float32, expected uint8'),
        (np.zeros((4, 5), np.uint8), 'rgb8', r'shape \(4, 5\) does not fit rgb8'),
        (np.zeros((4, 5, 4), np.uint8), 'bgr8', r'shape \(4, 5, 4\) does not fit bgr8'),
        (np.zeros((4, 5, 3), np.uint8), 'mono8', r'shape \(4, 5, 3\) does not fit mono8'),
        (np.zeros((0, 5, 3), np.uint8), 'rgb8', 'empty image'),
        (np.zeros((4, 5, 3), np.uint8), 'rgba8', "unsupported encoding 'rgba8'"),
        ([[1, 2]], 'mono8', 'expected a numpy array, got list'),
    ],
)
def test_bad_image_arrays(array, encoding: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        codecs.image_to_msg(array, encoding)


# --- boxes ----------------------------------------------------------------------------------
f32 = st.floats(-1e6, 1e6, width=32, allow_nan=False)


@SETTINGS
@given(
    st.one_of(
        st.lists(st.integers(-1000, 10000), min_size=4, max_size=4),
        st.lists(f32, min_size=4, max_size=4),
    ),
    st.integers(0, MAX_STAMP_NS),
)
def test_box_round_trip(values, stamp: int) -> None:
    xs, ys = sorted(values[0::2]), sorted(values[1::2])
    box = (xs[0], ys[0], xs[1], ys[1])
    msg = wire(codecs.box_to_polygon(box, stamp))
    assert len(msg.polygon.points) == 4 and codecs.stamp_of(msg) == stamp
    assert codecs.polygon_to_box(msg) == tuple(float(v) for v in box)


def test_box_corner_order_and_fully_occluded_box() -> None:
    msg = codecs.box_to_polygon((99, 99, 201, 201))
    assert [(p.x, p.y) for p in msg.polygon.points] == [(99, 99), (201, 99), (201, 201), (99, 201)]
    msg.polygon.points = list(reversed(msg.polygon.points))  # any corner order decodes
    assert codecs.polygon_to_box(msg) == (99.0, 99.0, 201.0, 201.0)


def test_bad_boxes() -> None:
    from geometry_msgs.msg import Point32

    with pytest.raises(ValueError, match=r'box: min exceeds max'):
        codecs.box_to_polygon((10, 0, 5, 4))
    with pytest.raises(ValueError, match=r'box.ymax: expected a finite number, got nan'):
        codecs.box_to_polygon((0, 0, 1, math.nan))
    with pytest.raises(ValueError, match=r'box.xmin: expected a number, got bool'):
        codecs.box_to_polygon((True, 0, 1, 1))
    with pytest.raises(ValueError, match=r'box.xmax: 1e\+39 is out of range'):
        codecs.box_to_polygon((0, 0, 1e39, 1))
    with pytest.raises(ValueError, match=r'expected \(xmin, ymin, xmax, ymax\), got 3'):
        codecs.box_to_polygon((0, 0, 1))
    msg = codecs.box_to_polygon((0, 0, 4, 4))
    msg.polygon.points = msg.polygon.points[:3]
    with pytest.raises(ValueError, match='polygon.points: 3 points'):
        codecs.polygon_to_box(msg)
    msg.polygon.points = [
        Point32(x=0.0, y=0.0),
        Point32(x=4.0, y=1.0),
        Point32(x=4.0, y=4.0),
        Point32(x=0.0, y=4.0),
    ]
    with pytest.raises(ValueError, match='not the corners of an axis-aligned box'):
        codecs.polygon_to_box(msg)


# --- camera pose ----------------------------------------------------------------------------
coords = st.floats(-1e4, 1e4, allow_nan=False)


@SETTINGS
@given(
    coords,
    coords,
    coords,
    st.floats(0.0, 360.0, exclude_max=True),
    st.floats(-90.0, 90.0),
    st.integers(0, MAX_STAMP_NS),
)
def test_pose_round_trip(
    x: float, y: float, z: float, azimuth: float, pitch: float, stamp: int
) -> None:
    pose = CameraPose(x, y, z, azimuth, pitch)
    msg = wire(codecs.pose_to_msg(pose, stamp))
    q = msg.pose.orientation
    assert math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, rel_tol=1e-12)
    back = codecs.msg_to_pose(msg)
    assert back.position == pose.position and msg.header.frame_id == FRAME_MAP
    assert codecs.stamp_of(msg) == stamp
    assert abs(back.pitch_deg - pitch) < 1e-7 and angle_gap(back.azimuth_deg, azimuth) < 1e-7
    assert 0.0 <= back.azimuth_deg < 360.0


@pytest.mark.parametrize(
    'azimuth,pitch,axis',
    [
        (0.0, 0.0, (0.0, 1.0, 0.0)),  # level, facing north
        (90.0, 0.0, (1.0, 0.0, 0.0)),  # facing east
        (180.0, -45.0, (0.0, -math.sqrt(0.5), -math.sqrt(0.5))),  # south and down
        (270.0, -90.0, (0.0, 0.0, -1.0)),  # straight down
    ],
)
def test_orientation_points_the_body_x_axis_along_the_optical_axis(azimuth, pitch, axis) -> None:
    x, y, z, w = codecs.camera_quaternion(azimuth, pitch)
    optical = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    assert all(abs(a - b) < 1e-12 for a, b in zip(optical, axis))
    assert angle_gap(codecs.quaternion_to_camera(x, y, z, w)[0], azimuth) < 1e-9


def test_azimuth_is_normalised_and_bad_poses_refused() -> None:
    assert CameraPose(0, 0, 0, -90.0, 0).azimuth_deg == 270.0
    assert CameraPose(0, 0, 0, 720.0, 0).azimuth_deg == 0.0
    with pytest.raises(
        ValueError, match=r'CameraPose.pitch_deg: -91.0 is below the minimum -90.0'
    ):
        CameraPose(0, 0, 0, 0, -91)
    with pytest.raises(ValueError, match=r'CameraPose.x: expected a finite number, got nan'):
        CameraPose(math.nan, 0, 0, 0, 0)
    msg = codecs.pose_to_msg(CameraPose(1, 2, 3, 0, -30))
    msg.pose.position.y = math.inf
    with pytest.raises(ValueError, match=r'pose.position.y: inf is not finite'):
        codecs.msg_to_pose(msg)
    msg.pose.position.y = 0.0
    o = msg.pose.orientation
    o.x = o.y = o.z = o.w = 0.0
    with pytest.raises(ValueError, match=r'orientation: .* is not a valid quaternion'):
        codecs.msg_to_pose(msg)
    with pytest.raises(ValueError, match='expected a CameraPose, got tuple'):
        codecs.pose_to_msg((1.0, 2.0, 3.0))


# --- geodetic fix, intrinsics ---------------------------------------------------------------
@SETTINGS
@given(st.floats(-90, 90), st.floats(-180, 180), st.floats(-500, 9000), st.booleans())
def test_fix_round_trip(lat: float, lon: float, alt: float, with_sigma: bool) -> None:
    sigmas = (2.0, 3.0) if with_sigma else (None, None)
    msg = wire(codecs.fix_to_msg(GeoFix(lat, lon, alt), 5, FRAME_GNSS, *sigmas))
    assert codecs.msg_to_fix(msg) == GeoFix(lat, lon, alt)
    assert msg.position_covariance_type == (2 if with_sigma else 0)
    if with_sigma:
        assert list(msg.position_covariance[[0, 4, 8]]) == [4.0, 4.0, 9.0]


def test_bad_fixes() -> None:
    from sensor_msgs.msg import NavSatStatus

    msg = codecs.fix_to_msg(GeoFix(30.0, 120.0, 10.0))
    msg.status.status = NavSatStatus.STATUS_NO_FIX
    with pytest.raises(ValueError, match='STATUS_NO_FIX'):
        codecs.msg_to_fix(msg)
    msg.status.status = NavSatStatus.STATUS_FIX
    msg.latitude = math.nan
    with pytest.raises(ValueError, match=r'^fix.latitude: expected a finite number, got nan'):
        codecs.msg_to_fix(msg)
    with pytest.raises(ValueError, match=r'GeoFix.longitude: 181.0 is out of range'):
        GeoFix(0.0, 181.0, 0.0)


@SETTINGS
@given(
    st.integers(1, 4096),
    st.integers(1, 4096),
    st.floats(1e-3, 1e5),
    st.floats(1e-3, 1e5),
    st.floats(-1e4, 1e4),
    st.floats(-1e4, 1e4),
)
def test_camera_info_round_trip(
    w: int, h: int, fx: float, fy: float, cx: float, cy: float
) -> None:
    intr = Intrinsics(w, h, fx, fy, cx, cy)
    assert codecs.camera_info_to_intrinsics(wire(codecs.intrinsics_to_camera_info(intr))) == intr


def test_bad_intrinsics() -> None:
    with pytest.raises(ValueError, match='Intrinsics.width: 0 is below the minimum 1'):
        Intrinsics(0, 10, 1.0, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match='focal lengths must be positive'):
        Intrinsics(10, 10, -1.0, 1.0, 0.0, 0.0)
    msg = codecs.intrinsics_to_camera_info(Intrinsics(10, 10, 5.0, 5.0, 5.0, 5.0))
    msg.d = [0.1, 0.0, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match='camera_info.d: non-zero distortion'):
        codecs.camera_info_to_intrinsics(msg)


# --- records on std_msgs/String -------------------------------------------------------------
@SETTINGS
@given(any_record)
def test_record_string_round_trip(record) -> None:
    msg = wire(codecs.record_to_msg(record))
    assert codecs.msg_to_record(msg, type(record)) == record
    assert codecs.msg_to_record(msg, type(record).__name__) == record


def test_record_codec_errors() -> None:
    from std_msgs.msg import String

    with pytest.raises(ValueError, match='expected a ludo_msgs_py.records record, got dict'):
        codecs.record_to_msg({'label': 'rav4'})
    with pytest.raises(ValueError, match=r'^ClassificationResult: not valid JSON'):
        codecs.msg_to_record(String(data='{oops'), ClassificationResult)


# --- a whole observation --------------------------------------------------------------------
@settings(max_examples=20, deadline=None)
@given(
    hnp.arrays(np.uint8, (6, 8, 3)),
    st.integers(0, MAX_STAMP_NS),
    st.floats(0, 360, exclude_max=True),
    st.floats(-90, 0),
)
def test_observation_round_trip(
    image: np.ndarray, stamp: int, azimuth: float, pitch: float
) -> None:
    obs = codecs.Observation(
        stamp, image, (1.0, 2.0, 5.0, 6.0), CameraPose(40.0, -80.0, 150.0, azimuth, pitch)
    )
    msgs = {name: wire(m) for name, m in codecs.encode_observation(obs).items()}
    assert set(msgs) == {t.name for t in OBSERVATION_TOPICS}
    back = codecs.decode_observation(msgs)
    assert back.stamp_ns == stamp and np.array_equal(back.image, image) and back.box == obs.box
    assert back.pose.position == obs.pose.position and abs(back.pose.pitch_deg - pitch) < 1e-7


def test_observation_decode_errors() -> None:
    obs = codecs.Observation(
        5, np.zeros((2, 2, 3), np.uint8), (0, 0, 1, 1), CameraPose(0, 0, 120, 0, -90)
    )
    msgs = codecs.encode_observation(obs)
    msgs['/ludo/target/box'].header.stamp.nanosec = 6
    with pytest.raises(ValueError, match='observation: stamps differ'):
        codecs.decode_observation(msgs)
    del msgs['/ludo/uav/pose']
    with pytest.raises(ValueError, match='observation: missing /ludo/uav/pose'):
        codecs.decode_observation(msgs)


def test_record_decoder_counts_and_reports_without_raising() -> None:
    from std_msgs.msg import String

    from ludo_msgs_py.records import examples
    from ludo_msgs_py.topics import CAMERA_IMAGE, POLICY_DECISION

    errors: list[str] = []
    decode = codecs.RecordDecoder(POLICY_DECISION, on_error=errors.append)
    good = examples()['PolicyDecision']
    assert decode(codecs.record_to_msg(good)) == good
    assert decode(String(data='{"schema_version": 1}')) is None
    # right type, wrong record
    assert decode(codecs.record_to_msg(examples()['ClassList'])) is None
    assert decode(object()) is None  # not even a String
    assert (decode.valid, decode.malformed) == (1, 3) and len(errors) == 3
    assert errors[0].startswith(
        'dropped malformed message on /ludo/policy/decision (1 so far): '
        'PolicyDecision.stamp_ns: missing field'
    )
    assert decode.last_error is not None and 'object' in decode.last_error
    with pytest.raises(ValueError, match="'/ludo/camera/image' is not a record topic"):
        codecs.RecordDecoder(CAMERA_IMAGE)
