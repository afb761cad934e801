"""The bridge core: a goal pose in ``ludo_map`` -> a fenced waypoint -> flown over MAVLink.

Pure Python (no rclpy): ``mavlink_bridge`` (the ROS node) is a thin shell that feeds goals in
and publishes ``state()``. Two ways to fly a goal, chosen by ``BridgeConfig.fly_mode``:

- ``mission``: GUIDED (hold) -> upload [home, speed, gimbal, NAV_WAYPOINT, yaw, photo] ->
  AUTO -> wait for MISSION_ITEM_REACHED of the waypoint and the position within tolerance;
- ``guided``: GUIDED -> SET_POSITION_TARGET_GLOBAL_INT (re-sent every second as ground stations
  do), CONDITION_YAW, DO_GIMBAL_MANAGER_PITCHYAW -> wait for the position -> IMAGE_START_CAPTURE.

The autopilot is read from its HEARTBEAT. ArduPilot: as above. PX4: take-off from Hold
(NAV_TAKEOFF in AMSL), missions in MISSION started at item 1 (past the home item, which PX4
would fly), and ``guided`` as OFFBOARD: position setpoints (SET_POSITION_TARGET_GLOBAL_INT,
relative altitude, yaw) streamed at ``setpoint_hz`` (>= 10) for ``OFFBOARD_LEAD_S`` before and
while switching (MAV_CMD_DO_SET_MODE, custom main mode 6; asked again once after another lead if
refused), and on while flying and between goals as long as ``service()`` pumps the link (the node
does; the vehicle holds on the last target, and without it PX4's failsafe holds); a refused
switch or the vehicle leaving OFFBOARD (its failsafe when the stream was lost) fails the goal with
a named reason; ``close()`` commands Hold before the stream stops.

Before the first goal the vehicle is armed (retried with back-off while the estimator is not
ready) and takes off in GUIDED to the goal's altitude. Every goal passes the geofence first: a
goal outside the environment's grid volume (plus margin), above the altitude limit or faster than
the speed limit is refused, logged and counted, and nothing is sent. Without a fresh heartbeat
the bridge holds: it refuses goals (``no heartbeat``), and when the link comes back it commands
the hold mode before anything else. It never flies blind.

Goal progress in ``VehicleState``: ``mission_count`` items of the current goal's mission (1 in
guided mode), ``mission_current`` the goal's NAV item (0 in guided mode), ``mission_reached``
equal to it once the goal is reached, -1 before.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from ludo_bridge.client import (
    CommandRejected,
    HeartbeatLost,
    LinkError,
    MavlinkClient,
    ProtocolTimeout,
    enum_name,
    mavlink,
)
from ludo_bridge.mission import GIMBAL_COMMANDS, build_mission, waypoint_items
from ludo_bridge.waypoint import Geofence, Waypoint, WaypointPlanner
from ludo_msgs_py.params import NodeParams, Param
from ludo_msgs_py.records import VehicleState

FLY_MODES = ('mission', 'guided')

BRIDGE_PARAMS = NodeParams(
    'mavlink_bridge',
    (
        Param(
            'connection_url',
            'udpout:127.0.0.1:14560',
            'udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT',
        ),
        Param(
            'fly_mode',
            'mission',
            'mission (upload + AUTO) or guided (ArduPilot GUIDED targets; PX4 OFFBOARD setpoints)',
            choices=FLY_MODES,
        ),
        Param('origin', [28.22, 112.99, 45.0], 'home = environment origin [lat, lon, alt AMSL]'),
        Param(
            'data_root',
            '',
            'dataset root: the geofence uses its grid; with env, its origin.json overrides origin',
        ),
        Param('env', '', 'environment id (e.g. 3-1-4) whose origin is read from data_root'),
        Param('speed_m_s', 8.0, 'cruise speed of each waypoint'),
        Param('hover_s', 2.0, 'hover time at each waypoint'),
        Param('take_photo', True, 'take a photo at each waypoint'),
        Param(
            'gimbal',
            'pitchyaw',
            'gimbal command: pitchyaw (DO_GIMBAL_MANAGER_PITCHYAW) or mount (DO_MOUNT_CONTROL)',
            choices=GIMBAL_COMMANDS,
        ),
        Param('geofence_margin_m', 5.0, 'margin around the grid volume that is still allowed'),
        Param('max_altitude_m', 260.0, 'no waypoint above this relative altitude'),
        Param('max_speed_m_s', 15.0, 'no waypoint faster than this'),
        Param('reach_tolerance_m', 1.0, 'a goal is reached within this distance'),
        Param('reach_timeout_s', 120.0, 'give a goal up after this long'),
        Param('telemetry_hz', 10.0, 'GLOBAL_POSITION_INT rate asked with SET_MESSAGE_INTERVAL'),
        Param(
            'state_rate_hz',
            5.0,
            'rate of /ludo/vehicle/state, /ludo/uav/pose, /ludo/uav/fix',
            low=0.0,
            above=True,
        ),
        Param('connect_timeout_s', 30.0, 'wait this long for the first heartbeat'),
        Param('heartbeat_timeout_s', 3.0, 'a heartbeat older than this is a lost link (hold)'),
        Param('command_timeout_s', 1.0, 'COMMAND_ACK timeout per attempt'),
        Param('command_retries', 3, 'retries of a command without ACK'),
        Param('mission_item_timeout_s', 1.0, 'mission protocol timeout per step'),
        Param('mission_retries', 5, 're-sends per mission step'),
        Param('arm_attempts', 8, 'arming attempts (back-off between them)'),
        Param(
            'mode_guided',
            '',
            "take-off/hold mode name; empty: the autopilot's (ArduPilot GUIDED, PX4 LOITER)",
        ),
        Param(
            'mode_auto',
            '',
            "mission mode name; empty: the autopilot's (ArduPilot AUTO, PX4 MISSION)",
        ),
        Param(
            'mode_hold',
            '',
            "hold mode name; empty: the autopilot's (ArduPilot LOITER, PX4 LOITER)",
        ),
        Param('setpoint_hz', 20.0, 'PX4 OFFBOARD position setpoint stream rate (10..50 Hz)'),
        Param(
            'signing_key_file',
            '',
            'MAVLink 2 signing key file (32 bytes, 64 hex digits or a passphrase)',
        ),
    ),
)
"""Every parameter of the mavlink_bridge node (``bridge_node``), its YAML and ``--help``."""
OFFBOARD_LEAD_S = 1.5  # setpoints streamed before asking for OFFBOARD (PX4 wants >= 1 s)
OFFBOARD_ATTEMPTS = 2  # a refused switch is asked again after another lead (a stream hiccup)


@dataclass(frozen=True)
class AutopilotModes:
    """The mode names the bridge commands on one autopilot (pymavlink's names)."""

    guided: str  # take-off and hold while a mission is replaced
    auto: str  # missions
    hold: str  # after a lost link, and on exit
    offboard: bool  # fly_mode guided as PX4 OFFBOARD (else ArduPilot GUIDED position targets)


AUTOPILOT_MODES = {
    mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: AutopilotModes('GUIDED', 'AUTO', 'LOITER', False),
    mavlink.MAV_AUTOPILOT_PX4: AutopilotModes('LOITER', 'MISSION', 'LOITER', True),
}


@dataclass(frozen=True)
class BridgeConfig:
    fly_mode: str = 'mission'
    reach_tolerance_m: float = 1.0
    reach_timeout_s: float = 120.0
    telemetry_hz: float = 10.0
    # '' = the autopilot's own (AUTOPILOT_MODES, from its HEARTBEAT); a name overrides it
    mode_guided: str = ''
    mode_auto: str = ''
    mode_hold: str = ''
    gimbal: str = 'pitchyaw'
    setpoint_hz: float = 20.0  # PX4 OFFBOARD setpoint stream

    def __post_init__(self) -> None:
        if self.fly_mode not in FLY_MODES:
            raise ValueError(f'fly_mode {self.fly_mode!r}: expected one of {", ".join(FLY_MODES)}')
        if not self.reach_tolerance_m > 0 or not self.reach_timeout_s > 0:
            raise ValueError('reach_tolerance_m and reach_timeout_s must be > 0')
        if not 10.0 <= self.setpoint_hz <= 50.0:
            raise ValueError(f'setpoint_hz {self.setpoint_hz!r}: must be in 10..50 (PX4 OFFBOARD)')


@dataclass
class GoalResult:
    reached: bool
    reason: str | None
    waypoint: Waypoint | None
    seconds: float = 0.0
    upload_s: float | None = None


@dataclass
class BridgeCounters:
    goals: int = 0
    reached: int = 0
    failed: int = 0
    geofence_refused: int = 0
    link_refused: int = 0
    malformed: int = 0
    reasons: list[str] = field(default_factory=list)


class Bridge:
    """Flies goals through one ``MavlinkClient``; one thread drives it."""

    def __init__(
        self,
        client: MavlinkClient,
        planner: WaypointPlanner,
        fence: Geofence,
        config: BridgeConfig = BridgeConfig(),
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.client = client
        self.planner = planner
        self.fence = fence
        self.config = config
        self.log = log or (lambda text: None)
        self.counters = BridgeCounters()
        self.phase = 'idle'
        self.mission_count = 0
        self.mission_current = -1
        self.mission_reached = -1
        self.gimbal_pitch = 0.0
        self._link_was_lost = False
        self._previous: dict | None = None
        self.started = False
        self.modes = AUTOPILOT_MODES[mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA]

    # --- set-up ------------------------------------------------------------------------------
    def start(self) -> None:
        """Wait for the vehicle and ask for the telemetry the bridge needs."""
        c = self.client
        c.connect()
        cfg = self.config
        own = AUTOPILOT_MODES.get(
            c.tel.autopilot, AUTOPILOT_MODES[mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA]
        )
        self.modes = AutopilotModes(
            cfg.mode_guided or own.guided,
            cfg.mode_auto or own.auto,
            cfg.mode_hold or own.hold,
            own.offboard,
        )
        self.log(
            f'autopilot {enum_name("MAV_AUTOPILOT", c.tel.autopilot)}: modes guided '
            f'{self.modes.guided}, mission {self.modes.auto}, hold {self.modes.hold}'
            + (', fly_mode guided as OFFBOARD' if own.offboard else '')
        )
        c.request_interval(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, self.config.telemetry_hz)
        c.request_interval(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, 2.0)
        try:
            c.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        except LinkError as exc:  # optional: home is also known from the environment
            self.log(f'HOME_POSITION not available: {exc}')
        c.wait(
            lambda: c.tel.position_time is not None,
            c.timeouts.connect_s,
            'first GLOBAL_POSITION_INT',
        )
        self.started = True

    def service(self, seconds: float = 0.05) -> None:
        """Keep the link serviced between goals; on a heartbeat that comes back, hold."""
        self.client.pump(seconds)
        self._check_link()

    def close(self) -> None:
        """Hold on exit: out of OFFBOARD into the hold mode while the setpoints still flow,
        then stop them and close the link."""
        c = self.client
        try:
            if c.streaming and c.link_ok and c.tel.mode_name == 'OFFBOARD':
                c.set_mode(self.modes.hold)
        except LinkError as exc:
            self.log(f'hold on exit failed: {exc}')
        finally:
            c.stream(None)
            c.close()

    def _check_link(self) -> bool:
        c = self.client
        if not c.link_ok:
            c.stream(None)  # the vehicle's own failsafe takes over; nothing flies blind
            if not self._link_was_lost and c.tel.heartbeat_time is not None:
                self._link_was_lost = True
                self.log(
                    f'heartbeat lost ({c.heartbeat_age():.1f} s): holding, no goal will be sent'
                )
            return False
        if self._link_was_lost:
            self._link_was_lost = False
            self.log('heartbeat back: commanding hold before anything else')
            try:
                if c.tel.armed:
                    c.set_mode(self.modes.hold)
            except LinkError as exc:
                self.log(f'hold after link loss failed: {exc}')
        return True

    # --- goals -------------------------------------------------------------------------------
    def fly_to(self, x: float, y: float, z: float) -> GoalResult:
        """Fly to ENU (x, y, z) of ``ludo_map``; never
        raises for link trouble (the reason is named)."""
        t0 = time.monotonic()
        self.counters.goals += 1
        wp = self.planner.waypoint(x, y, z)
        reason = self.fence.violation(x, y, z, wp.speed_m_s)
        if reason is not None:
            self.counters.geofence_refused += 1
            return self._fail(
                f'geofence refused goal ({x:.1f}, {y:.1f}, {z:.1f}): {reason}', wp, t0, count=False
            )
        if not self._check_link():
            self.counters.link_refused += 1
            return self._fail(
                f'no heartbeat for {self.client.heartbeat_age():.1f} s: holding, goal not sent',
                wp,
                t0,
            )
        upload_s = None
        try:
            self._airborne(wp.altitude_rel_m)
            if self.config.fly_mode == 'mission':
                upload_s = self._fly_mission(wp)
            elif self.modes.offboard:
                self._fly_offboard(wp)
            else:
                self._fly_guided(wp)
        except HeartbeatLost as exc:
            self._link_was_lost = True
            self.counters.link_refused += 1
            self.phase = 'hold'
            return self._fail(f'{exc}: holding', wp, t0)
        except LinkError as exc:
            return self._fail(str(exc), wp, t0)
        self.counters.reached += 1
        self.phase = self.config.fly_mode
        return GoalResult(True, None, wp, time.monotonic() - t0, upload_s)

    def _fail(self, reason: str, wp: Waypoint | None, t0: float, count: bool = True) -> GoalResult:
        if count:
            self.counters.failed += 1
        self.counters.reasons.append(reason)
        self.log(reason)
        return GoalResult(False, reason, wp, time.monotonic() - t0)

    def _airborne(self, alt_rel: float) -> None:
        c = self.client
        if c.tel.armed and (c.tel.alt_rel or 0.0) > 1.0:
            return
        self.phase = 'takeoff'
        c.set_mode(self.modes.guided)
        try:
            c.arm()
        except CommandRejected:
            self.phase = 'idle'
            raise
        c.takeoff(alt_rel, self.config.reach_timeout_s)

    def _check_items(self, items) -> None:
        """Defence in depth: every NAV item about to be sent is inside the fence."""
        for it in items:
            if it.command == 16 and it.seq > 0:
                x, y, z = self.planner.enu_of_geodetic(it.x, it.y, it.z)
                self.fence.check(x, y, z)

    def _finish_previous(self) -> None:
        """Let the previous goal's hover and photo finish before its mission is replaced.

        "Reached" is reported on arrival, so the policy can decide during the hover; the next goal
        waits here until the vehicle reports the mission complete (MISSION_CURRENT.mission_state,
        or the last item for autopilots that do not fill it). Not fatal: a late vehicle is logged.
        """
        prev = self._previous
        if prev is None:
            return
        self._previous = None
        c = self.client
        last = prev['count'] - 1

        def done() -> bool:
            if c.tel.mission_state == mavlink.MISSION_STATE_COMPLETE:
                return True
            return (
                c.tel.mission_state == 0
                and c.tel.mission_current >= last
                and time.monotonic() - prev['reached_at'] >= prev['hover_s']
            )

        try:
            c.wait(done, prev['hover_s'] + 10.0, 'hover and photo of the previous waypoint')
        except ProtocolTimeout as exc:
            self.log(f'{exc}; replacing its mission anyway')

    def _fly_mission(self, wp: Waypoint) -> float:
        c, cfg = self.client, self.config
        mission = build_mission([wp], self.planner.home, gimbal=cfg.gimbal)
        self._check_items(mission.items)
        self._finish_previous()
        c.set_mode(self.modes.guided)  # hold where we are while the mission changes
        self.mission_count, self.mission_current, self.mission_reached = len(mission), -1, -1
        nav = mission.waypoint_seqs[0]
        upload_s = c.upload_mission(mission.items)
        c.tel.reached.clear()
        c.tel.mission_current, c.tel.mission_state = -1, 0  # stale values are of the old mission
        if c.is_px4:  # PX4 flies item 0 too: start past the home item
            c.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, [1], step='mission current 1')
        self.phase = 'mission'
        self.mission_current = nav
        c.set_mode(self.modes.auto)
        self.gimbal_pitch = wp.gimbal_pitch_deg

        # MISSION_ITEM_REACHED is not retransmitted: if it is lost, the mission moving past the
        # item (MISSION_CURRENT) with the position at the waypoint says the same.
        def reached() -> bool:
            passed = (
                nav in c.tel.reached
                or c.tel.mission_current > nav
                or c.tel.mission_state == mavlink.MISSION_STATE_COMPLETE
            )
            return passed and self._near(wp)

        c.wait(reached, cfg.reach_timeout_s, f'reach waypoint (item {nav})')
        self.mission_reached = nav
        self._previous = {
            'count': len(mission),
            'hover_s': wp.hover_s,
            'reached_at': time.monotonic(),
        }
        return upload_s

    def _fly_offboard(self, wp: Waypoint) -> None:
        """PX4 OFFBOARD: the setpoint stream first, then the switch, then the flight."""
        c, cfg = self.client, self.config
        self.phase = 'guided'
        self.mission_count, self.mission_current, self.mission_reached = 1, 0, -1
        pitch_cmd = waypoint_items(wp, cfg.gimbal)[1]
        c.command(pitch_cmd.command, list(pitch_cmd.params), step='gimbal pitch')
        self.gimbal_pitch = wp.gimbal_pitch_deg
        c.stream(
            lambda: c.goto(wp.latitude, wp.longitude, wp.altitude_rel_m, wp.heading_deg),
            cfg.setpoint_hz,
        )
        try:
            for attempt in range(1, OFFBOARD_ATTEMPTS + 1):
                if c.tel.mode_name == 'OFFBOARD':
                    break
                c.sleep(OFFBOARD_LEAD_S)
                try:
                    c.set_mode('OFFBOARD')
                except CommandRejected as exc:
                    if attempt == OFFBOARD_ATTEMPTS:
                        raise LinkError(
                            f'OFFBOARD refused {attempt} times ({exc}), each after '
                            f'{OFFBOARD_LEAD_S:g} s of setpoints '
                            f'at {cfg.setpoint_hz:g} Hz: holding'
                        ) from None
                    self.log(f'OFFBOARD refused ({exc}); streaming on and asking again')
            c.wait(
                lambda: self._near(wp) or c.tel.mode_name != 'OFFBOARD',
                cfg.reach_timeout_s,
                f'reach OFFBOARD target within {cfg.reach_tolerance_m:g} m',
            )
            if c.tel.mode_name != 'OFFBOARD':
                raise LinkError(
                    f'OFFBOARD ended by the vehicle (now {c.tel.mode_name}): setpoint stream '
                    'lost or a failsafe; holding'
                )
        except HeartbeatLost:
            c.stream(None)  # nothing to hold with: the vehicle's failsafe takes over
            raise
        except LinkError:
            try:  # hold on exit: out of OFFBOARD while the setpoints still flow
                if c.tel.mode_name == 'OFFBOARD':
                    c.set_mode(self.modes.hold)
            finally:
                c.stream(None)
            raise
        if wp.take_photo:
            c.command(
                mavlink.MAV_CMD_IMAGE_START_CAPTURE, [0, 0, 1, 0], step='IMAGE_START_CAPTURE'
            )
        self.mission_reached = 0

    def _fly_guided(self, wp: Waypoint) -> None:
        c, cfg = self.client, self.config
        c.set_mode(self.modes.guided)
        self.phase = 'guided'
        self.mission_count, self.mission_current, self.mission_reached = 1, 0, -1
        c.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, [1, wp.speed_m_s, -1], step='DO_CHANGE_SPEED')
        pitch_cmd = waypoint_items(wp, cfg.gimbal)[1]
        c.command(pitch_cmd.command, list(pitch_cmd.params), step='gimbal pitch')
        self.gimbal_pitch = wp.gimbal_pitch_deg
        deadline = time.monotonic() + cfg.reach_timeout_s
        while not self._near(wp):
            c.goto(wp.latitude, wp.longitude, wp.altitude_rel_m, wp.heading_deg)
            end = min(time.monotonic() + 1.0, deadline)
            while time.monotonic() < end and not self._near(wp):
                if not c.link_ok:
                    raise HeartbeatLost(
                        f'reach guided target: no heartbeat for {c.heartbeat_age():.1f} s'
                    )
                c.pump(0.05)
            if time.monotonic() >= deadline and not self._near(wp):
                raise LinkError(
                    f'reach guided target: not within {cfg.reach_tolerance_m:g} m after '
                    f'{cfg.reach_timeout_s:g} s'
                )
        c.command(mavlink.MAV_CMD_CONDITION_YAW, [wp.heading_deg, 0, 0, 0], step='CONDITION_YAW')
        if wp.take_photo:
            c.command(
                mavlink.MAV_CMD_IMAGE_START_CAPTURE, [0, 0, 1, 0], step='IMAGE_START_CAPTURE'
            )
        self.mission_reached = 0

    def _near(self, wp: Waypoint) -> bool:
        tel = self.client.tel
        if tel.lat is None:
            return False
        here = self.planner.enu_of_geodetic(tel.lat, tel.lon, tel.alt_rel)
        there = self.planner.enu(wp)
        return math.dist(here, there) <= self.config.reach_tolerance_m

    # --- reporting ---------------------------------------------------------------------------
    def position_enu(self) -> tuple[float, float, float] | None:
        tel = self.client.tel
        if tel.lat is None:
            return None
        return self.planner.enu_of_geodetic(tel.lat, tel.lon, tel.alt_rel)

    def vehicle_mode(self) -> str:
        tel = self.client.tel
        if not self.client.link_ok:
            return 'unknown'
        if self.phase == 'takeoff':
            return 'takeoff'
        name = tel.mode_name.upper()
        table = {
            'GUIDED': 'guided',
            'OFFBOARD': 'guided',
            'AUTO': 'mission',
            'MISSION': 'mission',
            'LOITER': 'hold',
            'BRAKE': 'hold',
            'POSHOLD': 'hold',
            'HOLD': 'hold',
            'RTL': 'rtl',
            'SMART_RTL': 'rtl',
            'LAND': 'land',
            'TAKEOFF': 'takeoff',
        }
        mode = table.get(name.split('.')[-1], 'unknown')
        if not tel.armed and mode in ('unknown', 'hold', 'guided'):
            return 'idle'
        return mode

    def state(self, stamp_ns: int) -> VehicleState | None:
        """The VehicleState record of the latest telemetry (None before the first position)."""
        tel = self.client.tel
        pos = self.position_enu()
        if pos is None:
            return None
        count = self.mission_count
        cur = self.mission_current if 0 <= self.mission_current < count else -1
        reached = self.mission_reached if 0 <= self.mission_reached < count else -1
        return VehicleState(
            stamp_ns,
            pos,
            tel.lat,
            tel.lon,
            tel.alt_rel,
            tel.heading_deg % 360.0,
            max(-90.0, min(90.0, self.gimbal_pitch)),
            self.vehicle_mode(),
            tel.armed,
            count,
            cur,
            reached,
        )
