"""The LUDO topic table, QoS profiles and frame ids: the one place the ROS graph's wiring lives.

Every node takes its topic names, message types and QoS from here, so a rename or a QoS change
is one edit. Only common_interfaces types are used (Foxglove, rviz and rosbag tools read every
topic); the JSON records on ``std_msgs/String`` topics are defined in ``ludo_msgs_py.records``
and named here by their record name. Nothing in this module imports rclpy: QoS profiles are
described as data and built into ``rclpy.qos.QoSProfile`` only when a node asks for one.
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass
from typing import Any

# --- frames ---------------------------------------------------------------------------------
FRAME_MAP = 'ludo_map'
"""Local ENU frame of one subregion: x east, y north, z up, origin = subregion centre on the
ground."""
FRAME_UAV = 'ludo_uav'
"""UAV body frame (FLU). Poses on /ludo/uav/pose are this frame's pose in ``ludo_map``."""
FRAME_CAMERA = 'ludo_camera'
"""Camera frame of the target patch (image, box and intrinsics are stamped with it)."""
FRAME_GNSS = 'ludo_gnss'
"""GNSS antenna frame, the frame id of /ludo/uav/fix."""
FRAME_PANORAMA = 'ludo_panorama'
"""Camera frame of the full frame (the panorama the detector reads; other intrinsics)."""
FRAMES: tuple[str, ...] = (FRAME_MAP, FRAME_UAV, FRAME_CAMERA, FRAME_GNSS, FRAME_PANORAMA)


# --- QoS ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data (reliability, durability, KEEP_LAST depth)."""

    name: str
    reliability: str  # 'reliable' | 'best_effort'
    durability: str  # 'volatile' | 'transient_local'
    depth: int
    description: str

    def to_rclpy(self) -> Any:
        """The equivalent ``rclpy.qos.QoSProfile`` (imports rclpy lazily)."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.depth,
            reliability={
                'reliable': ReliabilityPolicy.RELIABLE,
                'best_effort': ReliabilityPolicy.BEST_EFFORT,
            }[self.reliability],
            durability={
                'volatile': DurabilityPolicy.VOLATILE,
                'transient_local': DurabilityPolicy.TRANSIENT_LOCAL,
            }[self.durability],
        )


QOS_SENSOR = QosSpec(
    'sensor',
    'reliable',
    'volatile',
    # a KEEP_LAST reader overwrites its oldest sample when full: at 10 a flood of other
    # publishers' frames (~100/s in the malformed-input test) pushed the replay's one awaited
    # frame out while a loaded node was busy, and the graph stalled; 100 is a second of flood
    100,
    'observation streams: the replay must not drop frames, so RELIABLE, not the '
    'best-effort qos_profile_sensor_data, and deep enough that other traffic cannot push a '
    'frame out of a busy reader',
)
QOS_LATCHED = QosSpec(
    'latched',
    'reliable',
    'transient_local',
    1,
    'static facts (camera_info, class list): a late joiner gets the last value',
)
QOS_EVENTS = QosSpec(
    'events',
    'reliable',
    'volatile',
    50,
    'decisions, results and state records: reliable with a deeper queue so a busy '
    'recorder does not lose an episode result',
)
QOS_PROFILES: dict[str, QosSpec] = {q.name: q for q in (QOS_SENSOR, QOS_LATCHED, QOS_EVENTS)}


def qos_profile(name: str) -> Any:
    """``rclpy.qos.QoSProfile`` of a named profile ('sensor', 'latched', 'events')."""
    try:
        spec = QOS_PROFILES[name]
    except KeyError:
        raise ValueError(
            f'unknown QoS profile {name!r}; known: {", ".join(QOS_PROFILES)}'
        ) from None
    return spec.to_rclpy()


# --- topics ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Topic:
    """One row of the topic table."""

    name: str
    msg_type: str  # 'pkg/msg/Type', the ROS 2 type string
    producers: tuple[str, ...]
    consumers: tuple[str, ...]
    qos: str  # key of QOS_PROFILES
    frame_id: str | None  # header.frame_id of the messages; None for headerless types
    description: str
    record: str | None = None  # ludo_msgs_py.records record name carried as JSON, if any

    @property
    def qos_spec(self) -> QosSpec:
        return QOS_PROFILES[self.qos]

    def qos_profile(self) -> Any:
        """The topic's ``rclpy.qos.QoSProfile``."""
        return self.qos_spec.to_rclpy()

    def message_class(self) -> type:
        """The message class of the topic (imports the interface package lazily)."""
        return message_class(self.msg_type)


CAMERA_IMAGE = Topic(
    '/ludo/camera/image',
    'sensor_msgs/msg/Image',
    ('sim',),
    ('perception', 'policy', 'recorder'),
    'sensor',
    FRAME_CAMERA,
    'local target patch (rgb8, 300x300 slice centred on the target)',
)
CAMERA_MASK = Topic(
    '/ludo/camera/mask',
    'sensor_msgs/msg/Image',
    ('sim',),
    ('perception', 'policy', 'recorder'),
    'sensor',
    FRAME_CAMERA,
    'semantic mask of the patch (mono8, ids of ludo_sim.annotations.MASK_CLASSES); '
    'stands in for a segmentation node',
)
CAMERA_INFO = Topic(
    '/ludo/camera/camera_info',
    'sensor_msgs/msg/CameraInfo',
    ('sim',),
    ('all',),
    'latched',
    FRAME_CAMERA,
    'intrinsics of the target patch (pinhole, no distortion)',
)
TARGET_BOX = Topic(
    '/ludo/target/box',
    'geometry_msgs/msg/PolygonStamped',
    ('sim', 'detection'),
    ('perception', 'policy'),
    'sensor',
    FRAME_CAMERA,
    'target bounding box as 4 corners in patch pixels (xmin,ymin)..(xmin,ymax): the '
    "dataset's annotation (sim) or the tracked detection mapped into the patch (detection, "
    '`ludo run --boxes detector`)',
)
CAMERA_SLICE_INFO = Topic(
    '/ludo/camera/slice_info',
    'sensor_msgs/msg/CameraInfo',
    ('sim',),
    ('detection', 'recorder'),
    'sensor',
    FRAME_CAMERA,
    "this observation's patch camera: a crop of the full frame's camera (same rotation and "
    'centre) with these intrinsics, so a full-frame ray lands on patch pixel K ray '
    '(`--boxes detector`)',
)
UAV_POSE = Topic(
    '/ludo/uav/pose',
    'geometry_msgs/msg/PoseStamped',
    ('sim', 'bridge'),
    ('all',),
    'sensor',
    FRAME_MAP,
    'UAV position in ludo_map (ENU); orientation = camera yaw/pitch',
)
UAV_FIX = Topic(
    '/ludo/uav/fix',
    'sensor_msgs/msg/NavSatFix',
    ('sim', 'bridge'),
    ('all',),
    'sensor',
    FRAME_GNSS,
    'geodetic (WGS-84) position of the UAV',
)
PERCEPTION_RESULT = Topic(
    '/ludo/perception/result',
    'std_msgs/msg/String',
    ('perception',),
    ('sim', 'recorder'),
    'events',
    None,
    'classification of one observation (JSON ClassificationResult)',
    record='ClassificationResult',
)
PERCEPTION_CLASSES = Topic(
    '/ludo/perception/classes',
    'std_msgs/msg/String',
    ('perception',),
    ('policy', 'recorder'),
    'latched',
    None,
    'class list in the classifier\'s output order (JSON ClassList)',
    record='ClassList',
)
POLICY_DECISION = Topic(
    '/ludo/policy/decision',
    'std_msgs/msg/String',
    ('policy',),
    ('sim', 'bridge', 'recorder'),
    'events',
    None,
    'move/stop decision for one observation (JSON PolicyDecision)',
    record='PolicyDecision',
)
POLICY_GOAL = Topic(
    '/ludo/policy/goal',
    'geometry_msgs/msg/PoseStamped',
    ('policy',),
    ('bridge',),
    'events',
    FRAME_MAP,
    'next viewpoint in ludo_map (a stop repeats the current one)',
)
EPISODE_RESULT = Topic(
    '/ludo/episode/result',
    'std_msgs/msg/String',
    ('sim',),
    ('detection', 'recorder'),
    'events',
    None,
    'outcome of one finished episode (JSON EpisodeResult)',
    record='EpisodeResult',
)
VEHICLE_STATE = Topic(
    '/ludo/vehicle/state',
    'std_msgs/msg/String',
    ('bridge',),
    ('sim', 'recorder'),
    'events',
    None,
    'vehicle position, mode and mission progress (JSON VehicleState)',
    record='VehicleState',
)
CAMERA_PANORAMA = Topic(
    '/ludo/camera/panorama',
    'sensor_msgs/msg/Image',
    ('sim',),
    ('detection', 'recorder'),
    'sensor',
    FRAME_PANORAMA,
    'full frame (rgb8 panorama, every vehicle of the trial): the detector\'s input',
)
DETECTION_BOXES = Topic(
    '/ludo/detection/boxes',
    'std_msgs/msg/String',
    ('detection',),
    ('recorder',),
    'events',
    None,
    'every vehicle found in one full frame (JSON DetectionList)',
    record='DetectionList',
)
DETECTION_TARGET = Topic(
    '/ludo/detection/target',
    'std_msgs/msg/String',
    ('detection',),
    ('recorder',),
    'events',
    None,
    'the chosen target\'s box in the full frame, kept across moves (JSON TargetTrack)',
    record='TargetTrack',
)

TOPICS: tuple[Topic, ...] = (
    CAMERA_IMAGE,
    CAMERA_MASK,
    CAMERA_INFO,
    TARGET_BOX,
    UAV_POSE,
    UAV_FIX,
    PERCEPTION_RESULT,
    PERCEPTION_CLASSES,
    POLICY_DECISION,
    POLICY_GOAL,
    EPISODE_RESULT,
    VEHICLE_STATE,
    CAMERA_PANORAMA,
    CAMERA_SLICE_INFO,
    DETECTION_BOXES,
    DETECTION_TARGET,
)
TOPICS_BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}
RECORD_TOPICS: tuple[Topic, ...] = tuple(t for t in TOPICS if t.record is not None)
OBSERVATION_TOPICS: tuple[Topic, ...] = (CAMERA_IMAGE, TARGET_BOX, UAV_POSE)
"""The messages that make up one observation; they share one header stamp (exact-time match)."""


def topic(name: str) -> Topic:
    """Table row of a topic name; ValueError lists the known names."""
    try:
        return TOPICS_BY_NAME[name]
    except KeyError:
        raise ValueError(f'unknown topic {name!r}; known: {", ".join(TOPICS_BY_NAME)}') from None


_TYPE_RE = re.compile(r'^([A-Za-z][A-Za-z0-9_]*)/(msg|srv|action)/([A-Z][A-Za-z0-9]*)$')


def message_class(type_string: str) -> type:
    """Message class of a ROS 2 type string such as 'sensor_msgs/msg/Image'.

    Also accepts the ROS 1 style 'sensor_msgs/Image'. ValueError if the string is malformed or
    the interface is not installed.
    """
    text = str(type_string)
    if text.count('/') == 1:
        pkg, _, name = text.partition('/')
        text = f'{pkg}/msg/{name}'
    match = _TYPE_RE.match(text)
    if match is None:
        raise ValueError(f'message type {type_string!r} is not of the form pkg/msg/Type')
    pkg, kind, name = match.groups()
    try:
        module = importlib.import_module(f'{pkg}.{kind}')
    except ImportError as exc:
        raise ValueError(
            f'message type {type_string!r}: interface package {pkg!r} not importable ({exc})'
        ) from None
    try:
        return getattr(module, name)
    except AttributeError:
        raise ValueError(f'message type {type_string!r}: {pkg}.{kind} has no {name!r}') from None
