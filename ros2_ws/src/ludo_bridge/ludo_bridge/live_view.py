"""The live view core: LUDO topics served over the Foxglove WebSocket protocol, without rclpy.

``LiveView`` starts a ``foxglove-sdk`` WebSocket server (``foxglove.start_server``, default
127.0.0.1:8765: never every interface unless a host is given) and serves two kinds of channel:

- **the topics themselves**: one channel per ROS topic, message encoding ``cdr`` with the
  ``ros2msg`` schema the recorder stores (the type's full concatenated definition), carrying the
  very CDR bytes DDS delivered (the live node) or the bag holds (``ludo bag play``), so the live
  view and the recording never disagree; Foxglove decodes them itself (Image panel on
  ``/ludo/camera/image``, 3D/Plot on ``/ludo/uav/pose`` and ``/ludo/policy/goal``, ...);
- **views** made from them, under ``/ludo/view/``, in Foxglove's own schemas (protobuf, encoded by
  the SDK) or JSON: ``/ludo/view/uav/location`` (``foxglove.LocationFix`` of ``/ludo/uav/fix``,
  for the Map panel), ``/ludo/view/camera/annotations`` (``foxglove.ImageAnnotations``: the target
  box of ``/ludo/target/box`` and, once the classifier's result for that image arrives, its class
  and confidence, stamped with the image's stamp so the Image panel overlays it), and one JSON
  channel per JSON-record topic (``/ludo/view/policy/decision``, ``/ludo/view/episode/result``,
  ``/ludo/view/perception/result``, ...: the record as published, for the Plot and Raw Messages
  panels).

Every message is logged with ``log_time`` = the time the source message was received (the bag's
log time), the same clock the recording uses. A latched topic (TRANSIENT_LOCAL: camera_info, the
class list) is sent again to a client when it subscribes, as DDS gives a late joiner the last
sample. Messages are decoded (for the views only) with ``mcap_ros2``'s decoder built from the
same schema text that is advertised.
"""

from __future__ import annotations

import json
import threading
import time
from collections import OrderedDict
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ludo_msgs_py.params import NodeParams, Param
from ludo_msgs_py.topics import PERCEPTION_RESULT, TARGET_BOX, TOPICS, UAV_FIX

DEFAULT_HOST, DEFAULT_PORT = '127.0.0.1', 8765
DEFAULT_ADDRESS = f'{DEFAULT_HOST}:{DEFAULT_PORT}'

VIEW_PARAMS = NodeParams(
    'foxglove_view',
    (
        Param(
            'host',
            DEFAULT_HOST,
            'interface to listen on (127.0.0.1: this machine only; 0.0.0.0 serves every '
            'interface, only if asked)',
        ),
        Param(
            'port',
            DEFAULT_PORT,
            'the Foxglove WebSocket port (0: any free port)',
            low=0,
            high=65535,
        ),
    ),
)
"""Every parameter of the foxglove_view node (``live_view_node``), its YAML and ``--help``."""
VIEW_PREFIX = '/ludo/view/'
LOCATION_VIEW = VIEW_PREFIX + 'uav/location'
ANNOTATIONS_VIEW = VIEW_PREFIX + 'camera/annotations'
RECORD_TOPICS = {t.name: t.record for t in TOPICS if t.record}
_KEEP_BOXES = 64  # boxes waiting for their classification (one per recent image stamp)
SUBSCRIBE_SETTLE_S = 0.5  # ``wait_for_subscriptions``: a client's subscriptions have settled


class LiveViewError(Exception):
    """The server cannot start (address in use, bad address): the message says which."""


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); the host defaults to 127.0.0.1 (this machine only)."""
    raw = str(text).strip()
    host, sep, port_text = raw.rpartition(':')
    if not sep:
        host, port_text = DEFAULT_HOST, raw
    host = host.strip('[]') or DEFAULT_HOST  # [::1]:8765
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f'{text!r}: expected [HOST:]PORT, e.g. 8765 or 127.0.0.1:8765') from None
    if not 0 <= port <= 65535:
        raise ValueError(f'{text!r}: port {port} outside 0..65535 (0: any free port)')
    return host, port


def add_foxglove_argument(parser: Any, required_note: str = '') -> None:
    """``--foxglove [HOST:]PORT``, spelt once for ``ludo run`` and ``ludo bag play``."""
    parser.add_argument(
        '--foxglove',
        nargs='?',
        const=DEFAULT_ADDRESS,
        metavar='[HOST:]PORT',
        help='serve over the Foxglove WebSocket protocol (camera image, target box and class, '
        'decisions, goals, pose, location fix, episode results); alone: '
        f'{DEFAULT_ADDRESS}, this machine only (0.0.0.0:PORT serves every interface)'
        + required_note,
    )


def json_view_topic(topic: str) -> str:
    """The JSON view of a record topic: /ludo/policy/decision -> /ludo/view/policy/decision."""
    return VIEW_PREFIX + topic.removeprefix('/ludo/')


class LiveView:
    """A Foxglove WebSocket server for LUDO topics (see the module docstring)."""

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        name: str = 'ludo',
        definitions_search: Iterable[Path] | None = None,
        playback_time_range: tuple[int, int] | None = None,
    ) -> None:
        import foxglove

        from ludo_bridge.recorder import share_dirs

        self.host = host
        self._search = list(definitions_search) if definitions_search else share_dirs()
        self._lock = threading.Lock()
        self._raw: dict[str, Any] = {}  # topic -> foxglove Channel
        self._decoders: dict[str, Any] = {}
        self._latched: dict[int, tuple[Any, bytes, int]] = {}  # channel id -> last message
        self._latched_topics: set[str] = set()
        self._boxes: OrderedDict[int, tuple[float, float, float, float]] = OrderedDict()
        self.counts: dict[str, int] = {}
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name=name,
                host=host,
                port=int(port),
                context=self.context,
                server_listener=self,
                playback_time_range=playback_time_range,
            )
        except Exception as exc:  # the SDK raises RuntimeError/OSError-like errors
            raise LiveViewError(f'cannot serve on {host}:{port}: {exc}') from None
        self.port = int(self.server.port)
        self.url = f'ws://{host}:{self.port}'
        self.subscribed = threading.Event()  # set at a client's first subscription
        self._last_subscribe = 0.0  # monotonic time of the latest subscription
        self._views = self._make_views()

    # --- set-up -----------------------------------------------------------------------------
    def _make_views(self) -> dict[str, Any]:
        from foxglove import Channel, Schema
        from foxglove.channels import ImageAnnotationsChannel, LocationFixChannel

        views: dict[str, Any] = {
            LOCATION_VIEW: LocationFixChannel(LOCATION_VIEW, context=self.context),
            ANNOTATIONS_VIEW: ImageAnnotationsChannel(ANNOTATIONS_VIEW, context=self.context),
        }
        for topic, record in RECORD_TOPICS.items():
            schema = {'title': f'ludo_msgs_py.records.{record}', 'type': 'object'}
            views[json_view_topic(topic)] = Channel(
                json_view_topic(topic),
                message_encoding='json',
                schema=Schema(
                    name=f'ludo/{record}', encoding='jsonschema', data=json.dumps(schema).encode()
                ),
                context=self.context,
            )
        return views

    def topics(self) -> list[str]:
        """Every channel this server advertises (raw topics, then the views)."""
        return [*self._raw, *self._views]

    def add_topic(
        self, topic: str, msg_type: str, schema_text: str | None = None, latched: bool = False
    ) -> None:
        """Advertise a ROS topic's channel (``cdr`` + ``ros2msg``); ``schema_text`` defaults to
        the installed definition (a bag passes its own)."""
        from foxglove import Channel, Schema
        from mcap.records import Schema as McapSchema
        from mcap_ros2.decoder import DecoderFactory

        from ludo_bridge.recorder import message_definition, normalise_type

        if topic in self._raw:
            return
        full = normalise_type(msg_type)
        text = schema_text if schema_text is not None else message_definition(full, self._search)
        self._raw[topic] = Channel(
            topic,
            message_encoding='cdr',
            schema=Schema(name=full, encoding='ros2msg', data=text.encode('utf-8')),
            context=self.context,
        )
        if topic in (UAV_FIX.name, TARGET_BOX.name, *RECORD_TOPICS):
            mcap_schema = McapSchema(id=1, name=full, encoding='ros2msg', data=text.encode())
            self._decoders[topic] = DecoderFactory().decoder_for('cdr', mcap_schema)
        if latched:
            self._latched_topics.add(topic)

    # --- serving ----------------------------------------------------------------------------
    def write(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """Serve one CDR message of an added topic and the views made from it."""
        channel = self._raw.get(topic)
        if channel is None:
            return
        data = bytes(data)
        channel.log(data, log_time=int(log_time_ns))
        self.counts[topic] = self.counts.get(topic, 0) + 1
        if topic in self._latched_topics:
            with self._lock:
                self._latched[channel.id()] = (channel, data, int(log_time_ns))
        decode = self._decoders.get(topic)
        if decode is None:
            return
        try:
            msg = decode(data)
            if topic == UAV_FIX.name:
                self._log_view(LOCATION_VIEW, _location_fix(msg), log_time_ns)
            elif topic == TARGET_BOX.name:
                self._on_box(msg, log_time_ns)
            else:
                text = str(msg.data)
                self._log_view(json_view_topic(topic), text.encode('utf-8'), log_time_ns)
                if topic == PERCEPTION_RESULT.name:
                    self._on_classification(text, log_time_ns)
        except (ValueError, AttributeError, KeyError, TypeError):
            self.counts['bad messages'] = self.counts.get('bad messages', 0) + 1

    def _log_view(self, topic: str, msg: Any, log_time_ns: int) -> None:
        self._views[topic].log(msg, log_time=int(log_time_ns))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _on_box(self, msg: Any, log_time_ns: int) -> None:
        from ludo_msgs_py.codecs import polygon_to_box, time_to_ns

        stamp = time_to_ns(msg.header.stamp)
        box = polygon_to_box(msg)
        self._boxes[stamp] = box
        while len(self._boxes) > _KEEP_BOXES:
            self._boxes.popitem(last=False)
        self._log_view(ANNOTATIONS_VIEW, _annotations(stamp, box, 'target'), log_time_ns)

    def _on_classification(self, text: str, log_time_ns: int) -> None:
        from ludo_msgs_py.records import parse_record

        result = parse_record(RECORD_TOPICS[PERCEPTION_RESULT.name], text)
        box = self._boxes.get(result.stamp_ns)
        if box is not None:
            label = f'{result.label} {result.confidence:.2f}'
            self._log_view(
                ANNOTATIONS_VIEW, _annotations(result.stamp_ns, box, label), log_time_ns
            )

    # --- foxglove.websocket.ServerListener ---------------------------------------------------
    def on_subscribe(self, client: Any, channel: Any) -> None:
        """A latched topic's last message again, for the client that just subscribed."""
        with self._lock:
            self._last_subscribe = time.monotonic()
            last = self._latched.get(channel.id)
        self.subscribed.set()
        if last is not None:
            source, data, log_time = last
            source.log(data, log_time=log_time)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None

    def wait_for_subscriptions(self, stop: threading.Event) -> bool:
        """Block until a client subscribed and no subscription came for SUBSCRIBE_SETTLE_S
        (a client subscribes to all it shows in one burst); False when ``stop`` is set first."""
        while not self.subscribed.wait(0.1):
            if stop.is_set():
                return False
        while True:
            with self._lock:
                quiet = time.monotonic() - self._last_subscribe
            if quiet >= SUBSCRIBE_SETTLE_S:
                return True
            if stop.wait(SUBSCRIBE_SETTLE_S - quiet):
                return False

    def close(self) -> None:
        self.server.stop()


def _timestamp(stamp_ns: int) -> Any:
    from foxglove.messages import Timestamp

    return Timestamp(sec=int(stamp_ns // 1_000_000_000), nsec=int(stamp_ns % 1_000_000_000))


# NavSatFix.COVARIANCE_TYPE_* -> foxglove.LocationFix's PositionCovarianceType
_COVARIANCE_TYPES = {0: 'Unknown', 1: 'Approximated', 2: 'DiagonalKnown', 3: 'Known'}


def _location_fix(msg: Any) -> Any:
    """``foxglove.LocationFix`` of a decoded ``sensor_msgs/NavSatFix``."""
    from foxglove.messages import LocationFix, LocationFixPositionCovarianceType

    from ludo_msgs_py.codecs import time_to_ns

    return LocationFix(
        timestamp=_timestamp(time_to_ns(msg.header.stamp)),
        frame_id=str(msg.header.frame_id),
        latitude=float(msg.latitude),
        longitude=float(msg.longitude),
        altitude=float(msg.altitude),
        position_covariance=[float(c) for c in msg.position_covariance],
        position_covariance_type=getattr(
            LocationFixPositionCovarianceType,
            _COVARIANCE_TYPES.get(int(msg.position_covariance_type), 'Unknown'),
        ),
    )


def _annotations(stamp_ns: int, box: tuple[float, float, float, float], label: str) -> Any:
    """``foxglove.ImageAnnotations``: the box as a closed outline and its label above it."""
    from foxglove.messages import (
        Color,
        ImageAnnotations,
        Point2,
        PointsAnnotation,
        PointsAnnotationType,
        TextAnnotation,
    )

    xmin, ymin, xmax, ymax = box
    when = _timestamp(stamp_ns)
    green = Color(r=0.1, g=0.9, b=0.2, a=1.0)
    return ImageAnnotations(
        timestamp=when,
        points=[
            PointsAnnotation(
                timestamp=when,
                type=PointsAnnotationType.LineLoop,
                points=[
                    Point2(x=xmin, y=ymin),
                    Point2(x=xmax, y=ymin),
                    Point2(x=xmax, y=ymax),
                    Point2(x=xmin, y=ymax),
                ],
                outline_color=green,
                thickness=2.0,
            )
        ],
        texts=[
            TextAnnotation(
                timestamp=when,
                position=Point2(x=xmin, y=max(0.0, ymin - 2.0)),
                text=label,
                font_size=12.0,
                text_color=green,
                background_color=Color(r=0.0, g=0.0, b=0.0, a=0.6),
            )
        ],
    )
