"""Waypoints as MAVLink mission items: the one layout the bridge uploads and the exports write.

Each waypoint becomes a group of items, in this order:

1. ``MAV_CMD_DO_CHANGE_SPEED``        ground speed of the leg;
2. ``MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW`` (or ``MAV_CMD_DO_MOUNT_CONTROL``) gimbal pitch, set
   while flying the leg;
3. ``MAV_CMD_CONDITION_YAW``           absolute heading aimed at the subregion centre, turned
   during the leg (ArduPilot ignores NAV_WAYPOINT's yaw, hence this item);
4. ``MAV_CMD_NAV_WAYPOINT``            position (relative altitude), hold = hover time, yaw =
   heading (PX4 honours param4);
5. ``MAV_CMD_IMAGE_START_CAPTURE``     one photo
after the hover (only when the waypoint takes one).

Sequence 0 is home, as ArduPilot stores it (it overwrites item 0 with home on upload): the
bridge always sends a home item first, so a mission means the same on ArduPilot and PX4.
Numbers are the MAVLink ``common.xml`` values, spelled once here so the pure core needs no
pymavlink import.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from ludo_bridge.waypoint import BridgeError, Waypoint

# MAV_FRAME
FRAME_GLOBAL = 0  # absolute altitude (AMSL), degrees
FRAME_MISSION = 2  # not a coordinate: a DO/CONDITION command
FRAME_GLOBAL_RELATIVE_ALT = 3  # altitude relative to home, degrees
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6  # what MISSION_ITEM_INT carries (lat/lon * 1e7)
# frames whose x, y are latitude/longitude (MISSION_ITEM_INT: degrees * 1e7 in all of them)
GLOBAL_FRAMES = (
    FRAME_GLOBAL,
    FRAME_GLOBAL_RELATIVE_ALT,
    FRAME_GLOBAL_INT,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
)
# the _INT frames and the plain ones they stand for (the project stores the plain ones)
INT_FRAME = {
    FRAME_GLOBAL: FRAME_GLOBAL_INT,
    FRAME_GLOBAL_RELATIVE_ALT: FRAME_GLOBAL_RELATIVE_ALT_INT,
}
NON_INT_FRAME = {v: k for k, v in INT_FRAME.items()}
# MAV_CMD
CMD_NAV_WAYPOINT = 16
CMD_NAV_LOITER_TIME = 19
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_CONDITION_YAW = 115
CMD_DO_CHANGE_SPEED = 178
CMD_DO_DIGICAM_CONTROL = 203
CMD_DO_MOUNT_CONTROL = 205
CMD_DO_GIMBAL_MANAGER_PITCHYAW = 1000
CMD_IMAGE_START_CAPTURE = 2000
NAV_COMMANDS = frozenset(
    {
        CMD_NAV_WAYPOINT,
        CMD_NAV_LOITER_TIME,
        CMD_NAV_RETURN_TO_LAUNCH,
        CMD_NAV_LAND,
        CMD_NAV_TAKEOFF,
    }
)
GIMBAL_COMMANDS = ('pitchyaw', 'mount')
ACCEPTANCE_RADIUS_M = 1.0


class MissionError(BridgeError):
    """A mission that cannot be built or read back."""


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM carries it (lat/lon in degrees, x/y unused = 0)."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0  # latitude (degrees) or param5
    y: float = 0.0  # longitude (degrees) or param6
    z: float = 0.0  # altitude (m) or param7
    current: int = 0
    autocontinue: int = 1

    @property
    def params(self) -> tuple[float, ...]:
        return (self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z)

    @property
    def is_nav(self) -> bool:
        return self.command in NAV_COMMANDS

    def int_coords(self) -> tuple[int, int]:
        """(x, y) as MISSION_ITEM_INT carries them: degrees * 1e7 for a global frame."""
        if self.frame in GLOBAL_FRAMES:
            return int(round(self.x * 1e7)), int(round(self.y * 1e7))
        return int(round(self.x)), int(round(self.y))

    def int_frame(self) -> int:
        """The *_INT frame MISSION_ITEM_INT uses for this item's frame."""
        return INT_FRAME.get(self.frame, self.frame)


def home_item(lat: float, lon: float, alt_amsl: float) -> MissionItem:
    """Sequence 0: home, absolute altitude (what ArduPilot reports back as item 0)."""
    return MissionItem(0, FRAME_GLOBAL, CMD_NAV_WAYPOINT, x=lat, y=lon, z=alt_amsl, current=0)


def waypoint_items(wp: Waypoint, gimbal: str = 'pitchyaw') -> list[MissionItem]:
    """The item group of one waypoint (sequence numbers 0-based within the group)."""
    if gimbal not in GIMBAL_COMMANDS:
        raise MissionError(
            f'gimbal command {gimbal!r}: expected one of {", ".join(GIMBAL_COMMANDS)}'
        )
    nan = math.nan
    items = [MissionItem(0, FRAME_MISSION, CMD_DO_CHANGE_SPEED, 1.0, wp.speed_m_s, -1.0, 0.0)]
    if gimbal == 'pitchyaw':
        # pitch, yaw 0 in the vehicle frame (flags 0: body-relative yaw), rates unused, device 0
        items.append(
            MissionItem(
                0,
                FRAME_MISSION,
                CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                wp.gimbal_pitch_deg,
                0.0,
                nan,
                nan,
                0.0,
                0.0,
                0.0,
            )
        )
    else:
        # pitch, roll, yaw (deg), mode 2 = MAV_MOUNT_MODE_MAVLINK_TARGETING
        items.append(
            MissionItem(
                0,
                FRAME_MISSION,
                CMD_DO_MOUNT_CONTROL,
                wp.gimbal_pitch_deg,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                2.0,
            )
        )
    items.append(MissionItem(0, FRAME_MISSION, CMD_CONDITION_YAW, wp.heading_deg, 0.0, 0.0, 0.0))
    items.append(
        MissionItem(
            0,
            FRAME_GLOBAL_RELATIVE_ALT,
            CMD_NAV_WAYPOINT,
            wp.hover_s,
            ACCEPTANCE_RADIUS_M,
            0.0,
            wp.heading_deg,
            wp.latitude,
            wp.longitude,
            wp.altitude_rel_m,
        )
    )
    if wp.take_photo:
        # camera id 0 (all), interval 0, 1 image, sequence number 0
        items.append(MissionItem(0, FRAME_MISSION, CMD_IMAGE_START_CAPTURE, 0.0, 0.0, 1.0, 0.0))
    return items


@dataclass(frozen=True)
class Mission:
    """A numbered item list (item 0 = home) and the sequence of each waypoint's NAV item."""

    items: tuple[MissionItem, ...]
    waypoint_seqs: tuple[int, ...]

    def __len__(self) -> int:
        return len(self.items)


def build_mission(
    waypoints: Sequence[Waypoint],
    home: tuple[float, float, float],
    gimbal: str = 'pitchyaw',
    takeoff: bool = False,
    rtl: bool = False,
) -> Mission:
    """Home, an optional take-off to the first waypoint's
    altitude, the waypoint groups, optional RTL."""
    if not waypoints:
        raise MissionError('a mission needs at least one waypoint')
    items: list[MissionItem] = [home_item(*home)]
    if takeoff:
        items.append(
            MissionItem(
                0,
                FRAME_GLOBAL_RELATIVE_ALT,
                CMD_NAV_TAKEOFF,
                0.0,
                0.0,
                0.0,
                math.nan,
                home[0],
                home[1],
                waypoints[0].altitude_rel_m,
            )
        )
    seqs = []
    for wp in waypoints:
        for item in waypoint_items(wp, gimbal):
            if item.command == CMD_NAV_WAYPOINT:
                seqs.append(len(items))
            items.append(item)
    if rtl:
        items.append(MissionItem(0, FRAME_MISSION, CMD_NAV_RETURN_TO_LAUNCH))
    numbered = tuple(replace(item, seq=n) for n, item in enumerate(items))
    return Mission(numbered, tuple(seqs))


def waypoints_from_items(items: Sequence[MissionItem]) -> list[Waypoint]:
    """Waypoints read back from an item list in ``build_mission``'s layout (item 0 = home).

    The speed, gimbal pitch and heading of a waypoint are the last values set before its
    NAV_WAYPOINT (heading: CONDITION_YAW, else the item's yaw); the photo is an
    IMAGE_START_CAPTURE between it and the next NAV item.
    """
    out: list[Waypoint] = []
    speed, pitch, yaw = math.nan, 0.0, None
    pending: dict | None = None

    def flush() -> None:
        if pending is not None:
            out.append(Waypoint(**pending))

    for item in list(items)[1:]:
        if item.command == CMD_DO_CHANGE_SPEED:
            speed = item.param2
        elif item.command in (CMD_DO_GIMBAL_MANAGER_PITCHYAW, CMD_DO_MOUNT_CONTROL):
            pitch = item.param1
        elif item.command == CMD_NAV_WAYPOINT:
            flush()
            if item.frame not in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
                raise MissionError(
                    f'item {item.seq}: NAV_WAYPOINT in frame '
                    f'{item.frame}, expected relative altitude'
                )
            heading = item.param4 if yaw is None else yaw
            pending = dict(
                latitude=item.x,
                longitude=item.y,
                altitude_rel_m=item.z,
                heading_deg=heading % 360.0,
                gimbal_pitch_deg=pitch,
                speed_m_s=speed,
                hover_s=item.param1,
                take_photo=False,
            )
            yaw = None
        elif item.command == CMD_CONDITION_YAW:
            yaw = item.param1
        elif (
            item.command in (CMD_IMAGE_START_CAPTURE, CMD_DO_DIGICAM_CONTROL)
            and pending is not None
        ):
            pending['take_photo'] = True
        elif item.is_nav:
            flush()
            pending = None
    flush()
    return out
