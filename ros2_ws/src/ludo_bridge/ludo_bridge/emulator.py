"""The built-in vehicle: a small MAVLink 2 multicopter on a loopback port (the SITL-style peer).

It speaks the *vehicle* side of MAVLink the way ArduPilot Copter does where the protocol leaves
room, so the bridge (and any ground station) needs no special case for it:

- HEARTBEAT at 1 Hz (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, Copter custom modes),
  SYS_STATUS and EKF_STATUS_REPORT at 1 Hz. The estimator is "aligning" for ``ekf_delay_s``
  after start: arming before that is refused with COMMAND_ACK FAILED and a ``PreArm:`` STATUSTEXT.
- Modes by MAV_CMD_DO_SET_MODE or SET_MODE (STABILIZE, GUIDED, AUTO, LOITER, RTL, LAND, BRAKE);
  arming/disarming (MAV_CMD_COMPONENT_ARM_DISARM; not armable in AUTO, as Copter); take-off
  (MAV_CMD_NAV_TAKEOFF in GUIDED, armed).
- Mission protocol, both directions: MISSION_COUNT -> MISSION_REQUEST_INT (or legacy
  MISSION_REQUEST) per item -> MISSION_ACK; MISSION_ITEM_INT and MISSION_ITEM accepted;
  MISSION_REQUEST_LIST served; MISSION_CLEAR_ALL. Item 0 is home: a download returns home as
  item 0 and AUTO starts at item 1. Re-requests on its own timeout; a resent MISSION_COUNT
  restarts the transfer; a resent last item re-sends the final ACK. Fence/rally: UNSUPPORTED.
- AUTO flies NAV_WAYPOINT / NAV_TAKEOFF / NAV_LOITER_TIME / NAV_LAND / NAV_RETURN_TO_LAUNCH at the
  set speed (DO_CHANGE_SPEED), executes CONDITION_YAW, DO_GIMBAL_MANAGER_PITCHYAW,
  DO_MOUNT_CONTROL, IMAGE_START_CAPTURE / DO_DIGICAM_CONTROL, skips other items (as Copter skips
  unsupported ones), sends MISSION_CURRENT on change and MISSION_ITEM_REACHED on arrival.
- GUIDED follows SET_POSITION_TARGET_GLOBAL_INT (position, optional yaw) and
  MAV_CMD_DO_REPOSITION (COMMAND_INT; into GUIDED with the change-mode flag, as Copter).
- Telemetry streams (GLOBAL_POSITION_INT, ATTITUDE, MISSION_CURRENT, HOME_POSITION, ...) only
  at the rate a ground station asks for, with MAV_CMD_SET_MESSAGE_INTERVAL or the legacy
  REQUEST_DATA_STREAM (ArduPilot's stream grouping, ``DATA_STREAMS``: what MAVProxy, Mission
  Planner and QGroundControl send); MAV_CMD_REQUEST_MESSAGE and MAV_CMD_GET_HOME_POSITION answer
  once; AUTOPILOT_VERSION on request.
- Kinematics: limited horizontal speed and climb rate; simulated time runs ``speed_up`` times
  faster than the wall clock, so a flight takes time proportional to distance.
- A few parameters (PARAM_REQUEST_LIST / _READ / PARAM_SET): SYSID_THISMAV, WPNAV_SPEED,
  WPNAV_SPEED_UP, SIM_SPEEDUP (settable, as on ArduPilot SITL), MIS_TOTAL.

``VehicleConfig(autopilot='px4')`` (``--autopilot px4``) gives it PX4's manners instead:
MAV_AUTOPILOT_PX4 and PX4's custom_mode (main mode << 16 | sub mode << 24, px4_custom_mode.h);
boots in Hold (AUTO.LOITER); PX4's default ground-link streams from the first second, unasked
(``PX4_DEFAULT_STREAMS``); NAV_TAKEOFF to an AMSL altitude (NaN: MIS_TAKEOFF_ALT) via
AUTO.TAKEOFF, then Hold; DO_REPOSITION in Hold; missions from item 0 (no home item) in
AUTO.MISSION; OFFBOARD only after a SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT stream above
2 Hz for at least 1 s, and the failsafe (``offboard_loss``, default Hold: what COM_OBL_RC_ACT's
default comes to without RC) 1 s (COM_OF_LOSS_T) after the stream stops; integer parameters
bytewise.

UDP (default): bound to 127.0.0.1:PORT, it answers whoever sends it MAVLink (and ``peers`` given
up front, like SITL's ``--out``). TCP: it listens on 127.0.0.1:PORT like SITL's 5760 and serves
every connected client. ``Faults`` inject link trouble for tests: junk bytes, dropped, duplicated
or delayed MISSION_REQUESTs, lost COMMAND_ACKs, NACKed uploads and silence (heartbeat loss).
A COMMAND_LONG re-sent with a higher ``confirmation`` gets the previous ACK again and is not
executed twice.
"""

from __future__ import annotations

import math
import random
import select
import socket
import struct
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ludo_bridge import mission as M
from ludo_sim.geodesy import GeoOrigin, enu_to_geodetic, geodetic_to_enu

# Copter custom modes (ArduCopter defines.h), the subset this vehicle flies
STABILIZE, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 3, 4, 5, 6, 9, 17
MODE_NAMES = {
    STABILIZE: 'STABILIZE',
    AUTO: 'AUTO',
    GUIDED: 'GUIDED',
    LOITER: 'LOITER',
    RTL: 'RTL',
    LAND: 'LAND',
    BRAKE: 'BRAKE',
}
ARMABLE_MODES = {STABILIZE, GUIDED, LOITER, BRAKE}
AUTOPILOTS = ('ardupilot', 'px4')
# The PX4 personality's modes: LOITER (AUTO.LOITER, "Hold"), AUTO (AUTO.MISSION), RTL and LAND
# are shared with the Copter ones; these two exist only there (not Copter numbers).
TAKEOFF, OFFBOARD = 100, 101
# internal mode -> PX4 (main mode, sub mode) of px4_custom_mode.h
PX4_MODES = {
    LOITER: (4, 3),
    AUTO: (4, 4),
    RTL: (4, 5),
    LAND: (4, 6),
    TAKEOFF: (4, 2),
    OFFBOARD: (6, 0),
}
PX4_ARMABLE = {LOITER, AUTO, TAKEOFF, OFFBOARD}
PX4_AUTO_FLAGS = (
    mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
)
# PX4 streams these unasked (mavlink_main.cpp configure_streams_to_default, MAVLINK_MODE_NORMAL:
# the ground-station link), the subset this vehicle has, in Hz; MISSION_CURRENT comes from its
# mission manager
PX4_DEFAULT_STREAMS = {
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}
# OFFBOARD (PX4 docs, Offboard Mode): a setpoint stream above 2 Hz for at least 1 s before the
# switch; COM_OF_LOSS_T (default 1 s) without one is a lost stream. COM_OBL_RC_ACT's default
# (0, Position mode) needs manual control, which a PX4 SITL without RC does not have: PX4's
# failsafe then falls back to Hold. 'land' / 'rtl' are COM_OBL_RC_ACT 4 / 3.
OFFBOARD_MIN_HZ = 2.0
OFFBOARD_WARMUP_S = 1.0
OFFBOARD_LOSS_S = 1.0
OFFBOARD_LOSS_MODES = {'hold': LOITER, 'land': LAND, 'rtl': RTL}
OBL_RC_ACT = {'hold': 0, 'land': 4, 'rtl': 3}  # the COM_OBL_RC_ACT value each stands for
PX4_TAKEOFF_ALT_M = 2.5  # MIS_TAKEOFF_ALT default
HEALTHY_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
EKF_GOOD = (
    mavlink.EKF_ATTITUDE
    | mavlink.EKF_VELOCITY_HORIZ
    | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_HORIZ_REL
    | mavlink.EKF_POS_HORIZ_ABS
    | mavlink.EKF_POS_VERT_ABS
    | mavlink.EKF_PRED_POS_HORIZ_REL
    | mavlink.EKF_PRED_POS_HORIZ_ABS
)
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
STREAMABLE = {
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink.MAVLINK_MSG_ID_VFR_HUD,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
}
# ArduCopter's legacy REQUEST_DATA_STREAM groups (libraries GCS_MAVLink, ArduCopter GCS_Mavlink.cpp
# STREAM_*_msgs), reduced to the messages this vehicle has. A stream rate sets the interval of
# each of its messages, as a SET_MESSAGE_INTERVAL would: the later request wins per message.
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: (),  # RAW_IMU, SCALED_PRESSURE, ...: no sensors here
    # + POWER_STATUS, MEMINFO, GPS_RTK, GPS2_*, FENCE_STATUS, POSITION_TARGET_GLOBAL_INT
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
    ),
    mavlink.MAV_DATA_STREAM_RC_CHANNELS: (),  # SERVO_OUTPUT_RAW, RC_CHANNELS: no radio here
    mavlink.MAV_DATA_STREAM_RAW_CONTROLLER: (),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),  # + SIMSTATE, AHRS2, ...
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    # + AHRS, WIND, RANGEFINDER, VIBRATION, ...
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
        mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    ),
}
MAX_STREAM_HZ = 50.0  # ArduPilot's SRx_ parameter range
POSITION_MASK = 0b111  # SET_POSITION_TARGET type_mask: ignore x, y, z
YAW_IGNORE = 1 << 10


@dataclass
class Faults:
    """Link trouble to inject (tests and demos of the bridge's recovery)."""

    junk_every: int = 0  # put random non-MAVLink bytes before every N-th packet (0: never)
    # seqs whose first MISSION_REQUEST is lost
    drop_requests: set[int] = field(default_factory=set)
    duplicate_requests: bool = False  # send every MISSION_REQUEST twice
    request_delay_s: float = 0.0  # wall delay before each MISSION_REQUEST / final ACK
    nack_uploads: int = 0  # NACK (MAV_MISSION_ERROR) the next N uploads at MISSION_COUNT
    # ask for items with MISSION_REQUEST instead of MISSION_REQUEST_INT
    legacy_requests: bool = False
    drop_command_acks: int = 0  # lose the next N COMMAND_ACKs (the command itself is executed)
    drop_reached: int = 0  # lose the next N MISSION_ITEM_REACHED messages


@dataclass
class VehicleConfig:
    home: GeoOrigin = GeoOrigin(28.22, 112.99, 45.0)
    port: int = 14560
    tcp: bool = False
    host: str = '127.0.0.1'
    speed_up: float = 1.0  # simulated seconds per wall second
    speed_m_s: float = 10.0  # default horizontal speed (WPNAV_SPEED)
    max_speed_m_s: float = 15.0
    climb_m_s: float = 5.0
    ekf_delay_s: float = 2.0  # wall seconds before the estimator is ready (arming refused)
    request_timeout_s: float = 3.0  # vehicle-side MISSION_REQUEST re-send timeout
    max_items: int = 700  # mission capacity (MAV_MISSION_NO_SPACE above)
    sysid: int = 1
    compid: int = 1
    peers: tuple[tuple[str, int], ...] = ()  # UDP addresses to talk to without waiting for them
    seed: int = 0
    # MAVLink 2 signing: sign everything, accept only signed packets
    signing_key: bytes | None = None
    # 'ardupilot' (ArduCopter manners) or 'px4' (PX4's ids, modes, streams, OFFBOARD)
    autopilot: str = 'ardupilot'
    offboard_loss: str = 'hold'  # px4: the mode a lost OFFBOARD setpoint stream leads to


class _Capture:
    """File-like sink: pymavlink's ``MAVLink.send`` packs (seq, signing) and writes here."""

    def __init__(self) -> None:
        self.data = b''

    def write(self, data: bytes) -> None:
        self.data = bytes(data)


class VehicleEmulator:
    """The vehicle. ``start()`` runs it in a thread; ``step()`` runs one loop pass."""

    def __init__(
        self, config: VehicleConfig = VehicleConfig(), faults: Faults | None = None
    ) -> None:
        if config.autopilot not in AUTOPILOTS:
            raise ValueError(
                f'autopilot {config.autopilot!r}: expected one of {", ".join(AUTOPILOTS)}'
            )
        if config.offboard_loss not in OFFBOARD_LOSS_MODES:
            raise ValueError(
                f'offboard_loss {config.offboard_loss!r}: expected one of '
                f'{", ".join(OFFBOARD_LOSS_MODES)}'
            )
        self.config = config
        self.px4 = config.autopilot == 'px4'
        # ArduPilot keeps home as mission item 0 and flies from 1; PX4 flies from 0
        self.first_item = 0 if self.px4 else 1
        self.faults = faults or Faults()
        self._rng = random.Random(config.seed)
        self._sink = _Capture()
        self._mav = mavlink.MAVLink(self._sink, config.sysid, config.compid)
        if config.signing_key is not None:
            self._mav.signing.secret_key = config.signing_key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.link_id = 1
            # 10 us since 2015
            self._mav.signing.timestamp = int((time.time() - 1420070400) * 100000)
        self._init_link()
        self._init_state()
        self._open()

    def _init_link(self) -> None:
        """The transport's state: lock, thread, clock, sockets, clients."""
        config = self.config
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._wall_last = self._t0
        self.sim_time = 0.0
        self._sock: socket.socket | None = None
        self._tcp_clients: dict[socket.socket, mavlink.MAVLink] = {}
        self._udp_clients: dict[tuple[str, int], mavlink.MAVLink] = {}
        for peer in config.peers:
            self._udp_clients[peer] = self._parser()
        self._packets = 0
        self._mute_until = 0.0

    def _init_state(self) -> None:
        """The vehicle's state (as it boots) and the counters."""
        config = self.config
        # vehicle state
        self.mode = LOITER if self.px4 else STABILIZE  # PX4: COM_FLTMODE_BOOT 4, Hold
        self.takeoff_alt = PX4_TAKEOFF_ALT_M
        self.setpoint: tuple[float, float, float] | None = None  # latest offboard position
        self.setpoint_yaw: float | None = None
        self._sp_first: float | None = None  # wall time the unbroken setpoint stream began
        self._sp_last: float | None = None
        self.armed = False
        self.pos = [0.0, 0.0, 0.0]  # ENU metres relative to home
        self.vel = [0.0, 0.0, 0.0]
        self.heading = 0.0
        self.gimbal_pitch = 0.0
        self.speed = config.speed_m_s
        self.target: tuple[float, float, float] | None = None
        self.mission: list[M.MissionItem] = []
        self.current = 0
        self.mission_complete = False
        self._hold_until: float | None = None
        self._nav_active = False
        self.photos = 0
        self.reached: list[int] = []
        self.intervals: dict[int, float] = {}  # msg id -> interval (s)
        self.stream_rates: dict[int, float] = {}  # REQUEST_DATA_STREAM id -> Hz (0: stopped)
        if self.px4:  # PX4 streams from the first second, unasked
            self.intervals.update({m: 1.0 / hz for m, hz in PX4_DEFAULT_STREAMS.items()})
        self._next_send: dict[int, float] = {}
        self._next_hb = 0.0
        self._upload: dict | None = None
        self._last_upload: dict | None = None
        self._delayed: list[tuple[float, object, object]] = []
        self._last_ack: dict[object, tuple[int, int, float]] = {}
        self.counters = {
            'received': 0,
            'bad_data': 0,
            'sent': 0,
            'junk_bytes': 0,
            'requests_dropped': 0,
            'uploads': 0,
            'uploads_nacked': 0,
            'arm_refused': 0,
            'acks_dropped': 0,
            'malformed': 0,
            'setpoints': 0,
            'offboard_refused': 0,
            'offboard_failsafes': 0,
        }

    # --- transport ---------------------------------------------------------------------------
    def _parser(self) -> mavlink.MAVLink:
        p = mavlink.MAVLink(None, self.config.sysid, self.config.compid)
        p.robust_parsing = True
        if self.config.signing_key is not None:
            # unsigned or badly signed packets are refused
            p.signing.secret_key = self.config.signing_key
        return p

    def _open(self) -> None:
        c = self.config
        if c.tcp:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind((c.host, c.port))
            self._sock.listen(4)
        else:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind((c.host, c.port))
        self._sock.setblocking(False)
        self.port = self._sock.getsockname()[1]

    def close(self) -> None:
        self.stop()
        for s in list(self._tcp_clients):
            s.close()
        self._tcp_clients.clear()
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> VehicleEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> VehicleEmulator:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(
                target=self.serve_forever, name='vehicle-emulator', daemon=True
            )
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def serve_forever(self) -> None:
        while not self._stop.is_set():
            self.step(0.01)

    def mute(self, seconds: float) -> None:
        """Send nothing (no heartbeat) for ``seconds``:
        a link loss as the ground station sees it."""
        self._mute_until = time.monotonic() + seconds

    @property
    def muted(self) -> bool:
        return time.monotonic() < self._mute_until

    def _send(self, msg: object, to: Iterable | None = None) -> None:
        if self.muted or self._sock is None:
            return
        with self._lock:
            self._mav.send(msg)
            data = self._sink.data
        self._packets += 1
        f = self.faults
        if f.junk_every and self._packets % f.junk_every == 0:
            junk = bytes(
                self._rng.choice(b'\x00\x13\x37\x42\xab\xcd\x55\xaa hello') for _ in range(7)
            )
            junk = junk.replace(b'\xfd', b'\x00').replace(b'\xfe', b'\x00')
            self.counters['junk_bytes'] += len(junk)
            data = junk + data
        self.counters['sent'] += 1
        targets = (
            list(to)
            if to is not None
            else (list(self._tcp_clients) if self.config.tcp else list(self._udp_clients))
        )
        for t in targets:
            try:
                if isinstance(t, socket.socket):
                    t.sendall(data)
                else:
                    self._sock.sendto(data, t)
            except OSError:
                if isinstance(t, socket.socket):
                    self._drop_tcp(t)

    def _drop_tcp(self, s: socket.socket) -> None:
        self._tcp_clients.pop(s, None)
        try:
            s.close()
        except OSError:
            pass

    def _receive(self, timeout: float) -> None:
        sock = self._sock
        if sock is None:
            return
        readable = [sock, *self._tcp_clients]
        try:
            ready, _, _ = select.select(readable, [], [], timeout)
        except (OSError, ValueError):
            return
        for s in ready:
            if s is sock and self.config.tcp:
                try:
                    conn, _ = sock.accept()
                    conn.setblocking(False)
                    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    self._tcp_clients[conn] = self._parser()
                except OSError:
                    pass
                continue
            if s is sock:
                while True:
                    try:
                        data, addr = sock.recvfrom(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    parser = self._udp_clients.get(addr)
                    if parser is None:
                        parser = self._udp_clients[addr] = self._parser()
                    self._feed(parser, data, addr)
            else:
                try:
                    data = s.recv(65535)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    data = b''
                if not data:
                    self._drop_tcp(s)
                    continue
                self._feed(self._tcp_clients[s], data, s)

    def _feed(self, parser: mavlink.MAVLink, data: bytes, source: object) -> None:
        try:
            msgs = parser.parse_buffer(data) or []
        except mavlink.MAVError:
            self.counters['bad_data'] += 1
            return
        for msg in msgs:
            if msg.get_type() == 'BAD_DATA':
                self.counters['bad_data'] += 1
                continue
            self.counters['received'] += 1
            self._handle(msg, source)

    # --- loop --------------------------------------------------------------------------------
    @property
    def wall(self) -> float:
        return time.monotonic() - self._t0

    @property
    def ekf_ready(self) -> bool:
        return self.wall >= self.config.ekf_delay_s

    def step(self, timeout: float = 0.0) -> None:
        self._receive(timeout)
        now = time.monotonic()
        dt = (now - self._wall_last) * self.config.speed_up
        self._wall_last = now
        with self._lock:
            self._physics(dt)
            self._periodic()
            self._upload_timeouts()
            due = [d for d in self._delayed if d[0] <= now]
            self._delayed = [d for d in self._delayed if d[0] > now]
        for _, msg, to in due:
            self._send(msg, to)

    def _later(self, msg: object, to: object, delay: float) -> None:
        if delay > 0:
            self._delayed.append((time.monotonic() + delay, msg, [to]))
        else:
            self._send(msg, [to])

    def _periodic(self) -> None:
        t = self.wall
        if t >= self._next_hb:
            self._next_hb = t + 1.0
            self._send(self._heartbeat())
            if not self.px4:  # PX4's SYS_STATUS is one of its default streams
                self._send(self._sys_status())
                self._send(self._ekf_status())
        for msg_id, interval in self.intervals.items():
            if t >= self._next_send.get(msg_id, 0.0):
                self._next_send[msg_id] = t + interval
                msg = self._message(msg_id)
                if msg is not None:
                    self._send(msg)

    # --- messages ----------------------------------------------------------------------------
    def _heartbeat(self) -> object:
        if self.px4:
            main, sub = PX4_MODES[self.mode]
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | PX4_AUTO_FLAGS
            if self.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            return self._mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_PX4,
                base,
                (main << 16) | (sub << 24),
                mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY,
            )
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode in (GUIDED, AUTO, LOITER, RTL, LAND, BRAKE):
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return self._mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            base,
            self.mode,
            status,
        )

    def _ekf_status(self) -> object:
        return self._mav.ekf_status_report_encode(
            EKF_GOOD if self.ekf_ready else 0, 0.1, 0.1, 0.1, 0.1, 0
        )

    def _sys_status(self) -> object:
        health = (
            HEALTHY_SENSORS
            if self.ekf_ready
            else HEALTHY_SENSORS
            & ~(mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        )
        return self._mav.sys_status_encode(
            HEALTHY_SENSORS, HEALTHY_SENSORS, health, 100, 16800, 500, 90, 0, 0, 0, 0, 0, 0
        )

    def geodetic(self) -> tuple[float, float, float]:
        return enu_to_geodetic(self.pos[0], self.pos[1], self.pos[2], self.config.home)

    def _message(self, msg_id: int) -> object | None:
        """The message ``msg_id`` as this vehicle would send it now (None: not one it sends);
        position and navigation here, the rest in ``_status_message``."""
        home = self.config.home
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = self.geodetic()
            return self._mav.global_position_int_encode(
                int(self.wall * 1000) & 0xFFFFFFFF,
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                int(round(alt * 1000)),
                int(round((alt - home.alt) * 1000)),
                int(round(self.vel[1] * 100)),
                int(round(self.vel[0] * 100)),
                int(round(-self.vel[2] * 100)),
                int(round(self.heading * 100)) % 36000,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            e, n, u = self.pos  # local origin = home; NED
            ve, vn, vu = self.vel
            return self._mav.local_position_ned_encode(
                int(self.wall * 1000) & 0xFFFFFFFF, n, e, -u, vn, ve, -vu
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT:
            dist = math.dist(self.pos, self.target) if self.target is not None else 0.0
            return self._mav.nav_controller_output_encode(
                0.0,
                0.0,
                int(self.heading),
                int(self.heading),
                min(int(dist), 65535),
                0.0,
                0.0,
                0.0,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            yaw = math.radians(self.heading)
            yaw = math.atan2(math.sin(yaw), math.cos(yaw))
            return self._mav.attitude_encode(
                int(self.wall * 1000) & 0xFFFFFFFF, 0.0, 0.0, yaw, 0.0, 0.0, 0.0
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            return self._mav.home_position_encode(
                int(round(home.lat * 1e7)),
                int(round(home.lon * 1e7)),
                int(round(home.alt * 1000)),
                0.0,
                0.0,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_VFR_HUD:
            lat, lon, alt = self.geodetic()
            return self._mav.vfr_hud_encode(
                math.hypot(self.vel[0], self.vel[1]),
                math.hypot(self.vel[0], self.vel[1]),
                int(self.heading) % 360,
                50 if self.armed else 0,
                alt,
                self.vel[2],
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            lat, lon, alt = self.geodetic()
            return self._mav.gps_raw_int_encode(
                int(self.wall * 1e6),
                3 if self.ekf_ready else 1,
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                int(round(alt * 1000)),
                80,
                120,
                0,
                0,
                14,
            )
        return self._status_message(msg_id)

    def _status_message(self, msg_id: int) -> object | None:
        """The state and status messages (time, battery, EKF, mission, system, version)."""
        if msg_id == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:
            return self._mav.system_time_encode(
                int(time.time() * 1e6), int(self.wall * 1000) & 0xFFFFFFFF
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
            return self._mav.battery_status_encode(
                0, 0, 0, 32767, [4200, 4200, 4200, 4200] + [65535] * 6, 500, -1, -1, 90
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT:
            return self._ekf_status()
        if msg_id == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self._mission_current()
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            return self._sys_status()
        if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed = (
                mavlink.MAV_LANDED_STATE_IN_AIR
                if self.pos[2] > 0.3
                else mavlink.MAV_LANDED_STATE_ON_GROUND
            )
            return self._mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            px4_caps = (
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            )
            return self._mav.autopilot_version_encode(
                CAPABILITIES | (px4_caps if self.px4 else 0),
                ((1 << 24) | (15 << 16)) if self.px4 else ((4 << 24) | (5 << 16)),
                0,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0x1209,
                0x5740,
                0x4C55444F,
            )
        return None

    def _mission_current(self) -> object:
        # ArduPilot leaves home (item 0) out of the total; PX4 counts every item
        total = max(len(self.mission) - self.first_item, 0)
        state = (
            mavlink.MISSION_STATE_NO_MISSION
            if total == 0
            else mavlink.MISSION_STATE_COMPLETE
            if self.mission_complete
            else mavlink.MISSION_STATE_ACTIVE
            if self.mode == AUTO
            else mavlink.MISSION_STATE_PAUSED
        )
        # the last item once complete, as ArduPilot
        seq = min(self.current, max(len(self.mission) - 1, 0))
        return self._mav.mission_current_encode(seq, total, state, 1 if self.mode == AUTO else 0)

    def _ack(self, command: int, result: int, to: object) -> None:
        self._last_ack[to] = (command, result, time.monotonic())
        if self.faults.drop_command_acks > 0:
            self.faults.drop_command_acks -= 1
            self.counters['acks_dropped'] += 1
            return
        self._send(self._mav.command_ack_encode(command, result), [to])

    def _text(
        self, text: str, severity: int = mavlink.MAV_SEVERITY_CRITICAL, to: object | None = None
    ) -> None:
        self._send(
            self._mav.statustext_encode(severity, text.encode()[:50]), None if to is None else [to]
        )

    # --- handling ----------------------------------------------------------------------------
    def _handle(self, msg: object, source: object) -> None:
        kind = msg.get_type()
        target = getattr(msg, 'target_system', None)
        if target not in (None, 0, self.config.sysid):
            return
        with self._lock:
            handler = getattr(self, f'_on_{kind.lower()}', None)
            if handler is None:
                return
            try:
                handler(msg, source)
            except (ValueError, OverflowError):  # NaN / inf where a whole number must be
                self.counters['malformed'] += 1
                if kind in ('COMMAND_LONG', 'COMMAND_INT'):
                    self._ack(msg.command, mavlink.MAV_RESULT_DENIED, source)

    def _on_command_long(self, msg: object, source: object) -> None:
        last = self._last_ack.get(source)
        if (
            msg.confirmation > 0
            and last is not None
            and last[0] == msg.command
            and time.monotonic() - last[2] < 3.0
        ):
            # a re-transmission (confirmation incremented): answer again, do not execute twice
            self._send(self._mav.command_ack_encode(msg.command, last[1]), [source])
            return
        self._command(
            msg.command,
            [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7],
            source,
        )

    def _on_command_int(self, msg: object, source: object) -> None:
        if msg.command == mavlink.MAV_CMD_DO_REPOSITION:  # COMMAND_INT only, as on ArduPilot
            return self._reposition(msg, source)
        self._command(
            msg.command,
            [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z],
            source,
        )

    def _command(self, cmd: int, p: list[float], src: object) -> None:
        """COMMAND_LONG / COMMAND_INT, one group at a time; an unknown one is UNSUPPORTED."""
        for group in (self._cmd_arm, self._cmd_flight, self._cmd_stream, self._cmd_payload):
            if group(cmd, p, src):
                return
        self._ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED, src)

    def _cmd_arm(self, cmd: int, p: list[float], src: object) -> bool:
        """Arming and disarming (True: the command was this group's, answered)."""
        A = mavlink
        if cmd == A.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                refused = A.MAV_RESULT_TEMPORARILY_REJECTED if self.px4 else A.MAV_RESULT_FAILED
                if not self.ekf_ready:
                    self.counters['arm_refused'] += 1
                    left = self.config.ekf_delay_s - self.wall
                    self._text(
                        f'Arming denied: estimator not ready ({left:.1f} s)'
                        if self.px4
                        else f'PreArm: EKF3 still aligning ({left:.1f} s)',
                        to=src,
                    )
                    self._ack(cmd, refused, src)
                    return True
                if self.mode not in (PX4_ARMABLE if self.px4 else ARMABLE_MODES):
                    self._text('Arm: Mode not armable', to=src)
                    self._ack(cmd, refused, src)
                    return True
                self.armed = True
                self._text(
                    'Armed by external command' if self.px4 else 'Arming motors',
                    A.MAV_SEVERITY_INFO,
                    to=src,
                )
            else:
                if self.pos[2] > 0.3 and int(p[1]) != 21196:
                    self._text('Disarm: vehicle is flying', to=src)
                    self._ack(cmd, A.MAV_RESULT_DENIED, src)
                    return True
                self.armed = False
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            return True
        return False

    def _cmd_flight(self, cmd: int, p: list[float], src: object) -> bool:
        """Modes, take-off, the mission, return and land."""
        A = mavlink
        if cmd == A.MAV_CMD_DO_SET_MODE:
            if self.px4:  # param2 main mode, param3 sub mode
                ok = self._set_mode(self._px4_mode(int(p[1]), int(p[2])), src)
                self._ack(
                    cmd, A.MAV_RESULT_ACCEPTED if ok else A.MAV_RESULT_TEMPORARILY_REJECTED, src
                )
                return True
            self._ack(
                cmd,
                A.MAV_RESULT_ACCEPTED if self._set_mode(int(p[1])) else A.MAV_RESULT_DENIED,
                src,
            )
            return True
        if cmd == A.MAV_CMD_NAV_TAKEOFF and self.px4:
            # PX4: armed on the ground, any mode -> AUTO.TAKEOFF; param7 is AMSL (NaN: the
            # MIS_TAKEOFF_ALT above home); then Hold
            if not self.armed or self.pos[2] > 0.5:
                self._text('Takeoff denied: not armed on the ground', to=src)
                self._ack(cmd, A.MAV_RESULT_TEMPORARILY_REJECTED, src)
                return True
            alt = p[6] - self.config.home.alt if math.isfinite(p[6]) else self.takeoff_alt
            self._set_mode(TAKEOFF)
            self.target = (self.pos[0], self.pos[1], max(float(alt), 1.0))
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            return True
        if cmd == A.MAV_CMD_NAV_TAKEOFF:
            if not self.armed or self.mode != GUIDED or self.pos[2] > 0.5:
                self._text(
                    'Takeoff: not armed in GUIDED on the ground'
                    if not self.armed or self.mode != GUIDED
                    else 'Takeoff: already flying',
                    to=src,
                )
                self._ack(cmd, A.MAV_RESULT_FAILED, src)
                return True
            self.target = (self.pos[0], self.pos[1], max(float(p[6]), 1.0))
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            return True
        if cmd == A.MAV_CMD_MISSION_START:
            if len(self.mission) < 2 or not self.armed:
                self._ack(cmd, A.MAV_RESULT_FAILED, src)
                return True
            self.current = max(self.first_item, int(p[0]))
            self.mission_complete = False
            self._nav_active = False
            self._set_mode(AUTO)
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            return True
        if cmd == A.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = int(p[0])
            if not 0 <= seq < max(len(self.mission), 1):
                self._ack(cmd, A.MAV_RESULT_DENIED, src)
                return True
            self._set_current(max(seq, self.first_item))
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            return True
        if cmd == A.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._set_mode(RTL)
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            return True
        if cmd == A.MAV_CMD_NAV_LAND:
            self._set_mode(LAND)
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            return True
        return False

    def _cmd_stream(self, cmd: int, p: list[float], src: object) -> bool:
        """Message intervals and requested messages."""
        A = mavlink
        if cmd == A.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = int(p[0]), p[1]
            if msg_id not in STREAMABLE:
                self._ack(cmd, A.MAV_RESULT_UNSUPPORTED, src)
                return True
            # -1 stops, 0 asks for the default rate (4 Hz here), else microseconds
            self._set_interval(msg_id, None if interval < 0 else interval / 1e6 or 0.25)
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            return True
        if cmd in (A.MAV_CMD_REQUEST_MESSAGE, A.MAV_CMD_GET_HOME_POSITION):
            msg_id = (
                A.MAVLINK_MSG_ID_HOME_POSITION if cmd == A.MAV_CMD_GET_HOME_POSITION else int(p[0])
            )
            reply = self._message(msg_id)
            self._ack(
                cmd, A.MAV_RESULT_ACCEPTED if reply is not None else A.MAV_RESULT_UNSUPPORTED, src
            )
            if reply is not None:
                self._send(reply, [src])
            return True
        if cmd == A.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            self._send(self._message(A.MAVLINK_MSG_ID_AUTOPILOT_VERSION), [src])
            return True
        return False

    def _cmd_payload(self, cmd: int, p: list[float], src: object) -> bool:
        """Yaw, gimbal, camera and speed."""
        A = mavlink
        if cmd == A.MAV_CMD_CONDITION_YAW:
            self.heading = float(p[0]) % 360.0
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            return True
        if cmd in (A.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, A.MAV_CMD_DO_MOUNT_CONTROL):
            if math.isfinite(p[0]):
                self.gimbal_pitch = max(-90.0, min(30.0, float(p[0])))
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            return True
        if cmd in (A.MAV_CMD_IMAGE_START_CAPTURE, A.MAV_CMD_DO_DIGICAM_CONTROL):
            self.photos += 1
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            return True
        if cmd == A.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] > 0:
                self.speed = min(float(p[1]), self.config.max_speed_m_s)
            self._ack(cmd, A.MAV_RESULT_ACCEPTED, src)
            return True
        return False

    def _on_request_data_stream(self, msg: object, source: object) -> None:
        """Legacy stream rates (MAVProxy, Mission Planner, QGroundControl on ArduPilot).

        As ArduPilot: start_stop 1 sets the stream's rate, 0 (or a rate of 0) ends it; ALL sets
        every stream; unknown stream ids and other start_stop values are ignored; no answer."""
        if msg.start_stop not in (0, 1):
            return
        rate = min(float(msg.req_message_rate), MAX_STREAM_HZ) if msg.start_stop == 1 else 0.0
        if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL:
            streams = list(DATA_STREAMS)
        elif msg.req_stream_id in DATA_STREAMS:
            streams = [msg.req_stream_id]
        else:
            return
        for stream in streams:
            for msg_id in DATA_STREAMS[stream]:
                self._set_interval(msg_id, 1.0 / rate if rate > 0 else None)
        self.stream_rates.update(dict.fromkeys(streams, rate))

    def _set_interval(self, msg_id: int, interval: float | None) -> None:
        """Stream ``msg_id`` every ``interval`` s (None: stop)."""
        if interval is None:
            self.intervals.pop(msg_id, None)
        else:
            self.intervals[msg_id] = max(interval, 0.01)  # 100 Hz at most
            self._next_send[msg_id] = 0.0

    def _on_set_mode(self, msg: object, source: object) -> None:
        if self.px4:
            c = int(msg.custom_mode)
            self._set_mode(self._px4_mode((c >> 16) & 0xFF, (c >> 24) & 0xFF), source)
        else:
            self._set_mode(int(msg.custom_mode))

    @staticmethod
    def _px4_mode(main: int, sub: int) -> int | None:
        """The internal mode of a PX4 (main, sub) mode; None: one this vehicle does not fly."""
        for mode, (m, s) in PX4_MODES.items():
            if m == main and (s == sub or main == 6):
                return mode
        return None

    def offboard_stream_ok(self) -> bool:
        """A setpoint stream above 2 Hz has run for at least 1 s (PX4's OFFBOARD condition)."""
        if self._sp_last is None or self.wall - self._sp_last > 1.0 / OFFBOARD_MIN_HZ:
            return False
        return self._sp_last - self._sp_first >= OFFBOARD_WARMUP_S

    def _rtl_alt(self) -> float:
        return 60.0 if self.px4 else 15.0  # PX4 RTL_RETURN_ALT, ArduCopter RTL_ALT (m)

    def _set_mode(self, mode: int | None, src: object | None = None) -> bool:
        if mode not in (PX4_MODES if self.px4 else MODE_NAMES):
            if self.px4:
                self._text('Switching to this mode is currently not possible', to=src)
            return False
        if mode == self.mode:
            return True
        if mode == OFFBOARD and not self.offboard_stream_ok():
            self.counters['offboard_refused'] += 1
            self._text(
                'Switching to Offboard is currently not possible: no offboard signal', to=src
            )
            return False
        self.mode = mode
        if mode == AUTO:
            if self.mission_complete or self.current < self.first_item:
                self._set_current(self.first_item)
            self._nav_active = False
        elif mode in (GUIDED, LOITER, BRAKE):
            self.target = tuple(self.pos) if self.pos[2] > 0.3 else None
        elif mode == OFFBOARD:
            self.target = self.setpoint
            if self.setpoint_yaw is not None:
                self.heading = self.setpoint_yaw
        elif mode == TAKEOFF:
            self.target = (self.pos[0], self.pos[1], max(self.pos[2], self.takeoff_alt))
        elif mode == RTL:
            self.target = (0.0, 0.0, max(self.pos[2], self._rtl_alt()))
        elif mode == LAND:
            self.target = (self.pos[0], self.pos[1], 0.0)
        self._send(self._heartbeat())
        return True

    def _set_current(self, seq: int) -> None:
        self.current = seq
        self.mission_complete = False
        self._nav_active = False
        self._hold_until = None
        self._send(self._mission_current())

    def _on_mission_set_current(self, msg: object, source: object) -> None:
        if 0 <= msg.seq < max(len(self.mission), 1):
            self._set_current(max(int(msg.seq), self.first_item))

    def _global_target(
        self, lat_e7: int, lon_e7: int, alt: float, frame: int
    ) -> tuple[float, float, float] | None:
        """A global position (altitude relative or AMSL) as an ENU target; None: another frame."""
        home = self.config.home
        if frame in (
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        ):
            rel = float(alt)
        elif frame in (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL):
            rel = float(alt) - home.alt
        else:
            return None
        x, y, _ = geodetic_to_enu(lat_e7 / 1e7, lon_e7 / 1e7, home.alt + rel, home)
        return x, y, rel

    def _on_set_position_target_global_int(self, msg: object, source: object) -> None:
        target = None
        if msg.type_mask & POSITION_MASK != POSITION_MASK:
            target = self._global_target(msg.lat_int, msg.lon_int, msg.alt, msg.coordinate_frame)
        self._setpoint(msg, target)

    def _on_set_position_target_local_ned(self, msg: object, source: object) -> None:
        target = None
        if (
            msg.type_mask & POSITION_MASK != POSITION_MASK
            and msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
            and all(math.isfinite(v) for v in (msg.x, msg.y, msg.z))
        ):
            target = (float(msg.y), float(msg.x), -float(msg.z))  # NED from home -> ENU
        self._setpoint(msg, target)

    def _setpoint(self, msg: object, target: tuple[float, float, float] | None) -> None:
        """A position setpoint: PX4 counts every one toward the OFFBOARD stream and flies it in
        OFFBOARD; Copter flies it only in GUIDED, flying."""
        if target is not None and not all(math.isfinite(v) for v in target):
            target = None  # a NaN altitude flies nowhere
        yaw = None
        if not msg.type_mask & YAW_IGNORE and math.isfinite(msg.yaw):
            yaw = math.degrees(msg.yaw) % 360.0
        if self.px4:
            now = self.wall
            self.counters['setpoints'] += 1
            if self._sp_last is None or now - self._sp_last > 1.0 / OFFBOARD_MIN_HZ:
                self._sp_first = now  # a gap: the stream starts again
            self._sp_last = now
            if target is not None:
                self.setpoint = target
            if yaw is not None:
                self.setpoint_yaw = yaw
            if self.mode != OFFBOARD or not self.armed:
                return
        elif self.mode != GUIDED or not self.armed or self.pos[2] < 0.5:
            return  # Copter ignores guided targets unless flying in GUIDED
        if target is not None:
            self.target = target
        if yaw is not None:
            self.heading = yaw

    def _reposition(self, msg: object, source: object) -> None:
        """MAV_CMD_DO_REPOSITION as ArduCopter (MAVSDK's goto_location sends it).

        Accepted in GUIDED, or with the change-mode flag (then into GUIDED), when flying; the
        position becomes the guided target. Copter ignores the speed and yaw: so does this."""
        A = mavlink
        flags = int(msg.param2) if math.isfinite(msg.param2) else 0
        change_mode = flags & A.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        target = self._global_target(msg.x, msg.y, msg.z, msg.frame)
        hold = LOITER if self.px4 else GUIDED  # PX4 repositions in Hold (AUTO.LOITER)
        if (self.mode != hold and not change_mode) or target is None:
            return self._ack(msg.command, A.MAV_RESULT_DENIED, source)
        if not self.armed or self.pos[2] < 0.5:
            return self._ack(msg.command, A.MAV_RESULT_FAILED, source)
        self._set_mode(hold)
        self.target = target
        return self._ack(msg.command, A.MAV_RESULT_ACCEPTED, source)

    # --- parameters (ground stations such as QGroundControl download them on connect) --------
    def _params(self) -> list[tuple[str, float, int]]:
        c = self.config
        if self.px4:
            return [
                ('MAV_SYS_ID', float(c.sysid), mavlink.MAV_PARAM_TYPE_INT32),
                ('MIS_TAKEOFF_ALT', self.takeoff_alt, mavlink.MAV_PARAM_TYPE_REAL32),
                ('MPC_XY_CRUISE', self.speed, mavlink.MAV_PARAM_TYPE_REAL32),
                ('MPC_Z_VEL_MAX_UP', c.climb_m_s, mavlink.MAV_PARAM_TYPE_REAL32),
                ('COM_OF_LOSS_T', OFFBOARD_LOSS_S, mavlink.MAV_PARAM_TYPE_REAL32),
                (
                    'COM_OBL_RC_ACT',
                    float(OBL_RC_ACT[c.offboard_loss]),
                    mavlink.MAV_PARAM_TYPE_INT32,
                ),
                ('SYS_HITL', 0.0, mavlink.MAV_PARAM_TYPE_INT32),
            ]
        return [
            ('SYSID_THISMAV', float(c.sysid), mavlink.MAV_PARAM_TYPE_INT32),
            ('WPNAV_SPEED', self.speed * 100.0, mavlink.MAV_PARAM_TYPE_REAL32),
            ('WPNAV_SPEED_UP', c.climb_m_s * 100.0, mavlink.MAV_PARAM_TYPE_REAL32),
            ('SIM_SPEEDUP', float(c.speed_up), mavlink.MAV_PARAM_TYPE_REAL32),
            ('MIS_TOTAL', float(max(len(self.mission) - 1, 0)), mavlink.MAV_PARAM_TYPE_INT32),
        ]

    def _param_value(self, index: int, to: object) -> None:
        params = self._params()
        name, value, kind = params[index]
        if self.px4 and kind == mavlink.MAV_PARAM_TYPE_INT32:
            # PX4 sends integers bytewise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
            value = struct.unpack('<f', struct.pack('<i', int(value)))[0]
        self._send(
            self._mav.param_value_encode(name.encode(), value, kind, len(params), index), [to]
        )

    def _on_param_request_list(self, msg: object, source: object) -> None:
        for index in range(len(self._params())):
            self._param_value(index, source)

    def _on_param_request_read(self, msg: object, source: object) -> None:
        names = [p[0] for p in self._params()]
        name = (
            msg.param_id
            if isinstance(msg.param_id, str)
            else msg.param_id.decode('utf-8', 'replace')
        )
        name = name.rstrip('\x00')
        index = (
            msg.param_index
            if 0 <= msg.param_index < len(names)
            else (names.index(name) if name in names else -1)
        )
        if index >= 0:
            self._param_value(index, source)

    def _on_param_set(self, msg: object, source: object) -> None:
        name = (
            msg.param_id
            if isinstance(msg.param_id, str)
            else msg.param_id.decode('utf-8', 'replace')
        )
        name = name.rstrip('\x00')
        if name == 'WPNAV_SPEED' and msg.param_value > 0:
            self.speed = min(msg.param_value / 100.0, self.config.max_speed_m_s)
        elif name == 'WPNAV_SPEED_UP' and msg.param_value > 0:
            self.config.climb_m_s = msg.param_value / 100.0
        elif name == 'SIM_SPEEDUP' and msg.param_value > 0:
            self.config.speed_up = float(msg.param_value)
        elif name == 'MIS_TAKEOFF_ALT' and self.px4 and msg.param_value > 0:
            self.takeoff_alt = float(msg.param_value)
        elif name == 'MPC_XY_CRUISE' and self.px4 and msg.param_value > 0:
            self.speed = min(float(msg.param_value), self.config.max_speed_m_s)
        names = [p[0] for p in self._params()]
        if name in names:
            self._param_value(names.index(name), source)  # the echo is the acknowledgement

    # --- mission protocol (vehicle side) -----------------------------------------------------
    def _on_mission_count(self, msg: object, source: object) -> None:
        mtype = getattr(msg, 'mission_type', 0)
        if mtype != mavlink.MAV_MISSION_TYPE_MISSION:
            return self._later(
                self._mav.mission_ack_encode(0, 0, mavlink.MAV_MISSION_UNSUPPORTED, mtype),
                source,
                0,
            )
        if self.faults.nack_uploads > 0:
            self.faults.nack_uploads -= 1
            self.counters['uploads_nacked'] += 1
            return self._later(
                self._mav.mission_ack_encode(0, 0, mavlink.MAV_MISSION_ERROR), source, 0
            )
        if msg.count > self.config.max_items:
            return self._later(
                self._mav.mission_ack_encode(0, 0, mavlink.MAV_MISSION_NO_SPACE), source, 0
            )
        if msg.count == 0:
            self._commit([])
            return self._later(
                self._mav.mission_ack_encode(0, 0, mavlink.MAV_MISSION_ACCEPTED), source, 0
            )
        self._upload = {
            'count': int(msg.count),
            'items': [],
            'client': source,
            'retries': 0,
            'sysid': msg.get_srcSystem(),
            'compid': msg.get_srcComponent(),
        }
        self._request(0)

    def _request(self, seq: int) -> None:
        up = self._upload
        up['next'], up['sent_at'] = seq, time.monotonic()
        f = self.faults
        if seq in f.drop_requests:
            f.drop_requests.discard(seq)
            self.counters['requests_dropped'] += 1
            return
        if f.legacy_requests:
            req = self._mav.mission_request_encode(up['sysid'], up['compid'], seq)
        else:
            req = self._mav.mission_request_int_encode(up['sysid'], up['compid'], seq)
        for _ in range(2 if f.duplicate_requests else 1):
            self._later(req, up['client'], f.request_delay_s)

    def _upload_timeouts(self) -> None:
        up = self._upload
        if up is None or time.monotonic() - up['sent_at'] < self.config.request_timeout_s:
            return
        up['retries'] += 1
        if up['retries'] > 5:
            self._later(
                self._mav.mission_ack_encode(
                    up['sysid'], up['compid'], mavlink.MAV_MISSION_OPERATION_CANCELLED
                ),
                up['client'],
                0,
            )
            self._upload = None
            return
        self._request(up['next'])

    def _on_mission_item_int(self, msg: object, source: object) -> None:
        frame = msg.frame
        x, y = msg.x, msg.y
        if frame in M.GLOBAL_FRAMES:
            x, y = x / 1e7, y / 1e7
        frame = M.NON_INT_FRAME.get(frame, frame)
        self._item(
            msg,
            M.MissionItem(
                msg.seq,
                frame,
                msg.command,
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                float(x),
                float(y),
                msg.z,
                msg.current,
                msg.autocontinue,
            ),
            source,
        )

    def _on_mission_item(self, msg: object, source: object) -> None:
        self._item(
            msg,
            M.MissionItem(
                msg.seq,
                msg.frame,
                msg.command,
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                msg.x,
                msg.y,
                msg.z,
                msg.current,
                msg.autocontinue,
            ),
            source,
        )

    def _item(self, msg: object, item: M.MissionItem, source: object) -> None:
        up = self._upload
        if getattr(msg, 'mission_type', 0) != mavlink.MAV_MISSION_TYPE_MISSION:
            return
        if up is None:
            last = self._last_upload
            if last is not None and item.seq == last['count'] - 1 and source == last['client']:
                self._later(
                    self._mav.mission_ack_encode(0, 0, mavlink.MAV_MISSION_ACCEPTED), source, 0
                )
            return
        if source != up['client']:
            return
        if item.seq != up['next']:
            # A re-sent item means our request was lost: ask again for the one we need, but not
            # for every copy of a duplicate (that would multiply the traffic), only when the
            # request is old.
            if time.monotonic() - up['sent_at'] >= 0.25:
                self._request(up['next'])
            return
        up['items'].append(item)
        if len(up['items']) == up['count']:
            self._commit(up['items'])
            self._last_upload, self._upload = up, None
            self.counters['uploads'] += 1
            self._later(
                self._mav.mission_ack_encode(
                    up['sysid'], up['compid'], mavlink.MAV_MISSION_ACCEPTED
                ),
                source,
                self.faults.request_delay_s,
            )
        else:
            self._request(up['next'] + 1)

    def _commit(self, items: list[M.MissionItem]) -> None:
        home = self.config.home
        if self.px4:  # PX4 keeps every item as sent
            self.mission = list(items)
        else:  # ArduPilot replaces item 0 with home
            self.mission = (
                [M.home_item(home.lat, home.lon, home.alt)] + list(items[1:]) if items else []
            )
        self.current = self.first_item if len(self.mission) > self.first_item else 0
        self.mission_complete = False
        self._nav_active = False
        self._hold_until = None

    def _on_mission_clear_all(self, msg: object, source: object) -> None:
        mtype = getattr(msg, 'mission_type', 0)
        if mtype in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self._commit([])
        self._send(
            self._mav.mission_ack_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), mavlink.MAV_MISSION_ACCEPTED, mtype
            ),
            [source],
        )

    def _on_mission_request_list(self, msg: object, source: object) -> None:
        mtype = getattr(msg, 'mission_type', 0)
        count = len(self.mission) if mtype == mavlink.MAV_MISSION_TYPE_MISSION else 0
        self._send(
            self._mav.mission_count_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), count, mtype
            ),
            [source],
        )

    def _download_item(self, msg: object, source: object, as_int: bool) -> None:
        if getattr(
            msg, 'mission_type', 0
        ) != mavlink.MAV_MISSION_TYPE_MISSION or not 0 <= msg.seq < len(self.mission):
            self._send(
                self._mav.mission_ack_encode(
                    msg.get_srcSystem(),
                    msg.get_srcComponent(),
                    mavlink.MAV_MISSION_INVALID_SEQUENCE,
                ),
                [source],
            )
            return
        it = self.mission[msg.seq]
        current = 1 if msg.seq == self.current else 0
        s, c = msg.get_srcSystem(), msg.get_srcComponent()
        if as_int:
            x, y = it.int_coords()
            # ArduPilot answers a download in the stored (non-_INT) frames 0/3 with the
            # coordinates as integers x 1e7, whatever frame the item was uploaded in; PX4 in
            # the _INT frames
            out = self._mav.mission_item_int_encode(
                s,
                c,
                it.seq,
                it.int_frame() if self.px4 else it.frame,
                it.command,
                current,
                it.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                x,
                y,
                it.z,
            )
        else:
            out = self._mav.mission_item_encode(
                s,
                c,
                it.seq,
                it.frame,
                it.command,
                current,
                it.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
            )
        self._send(out, [source])

    def _on_mission_request_int(self, msg: object, source: object) -> None:
        self._download_item(msg, source, True)

    def _on_mission_request(self, msg: object, source: object) -> None:
        self._download_item(msg, source, False)

    # --- flight ------------------------------------------------------------------------------
    def _item_target(self, it: M.MissionItem) -> tuple[float, float, float]:
        home = self.config.home
        if it.frame in (M.FRAME_GLOBAL_RELATIVE_ALT, M.FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt_rel = it.z
        elif it.frame in (M.FRAME_GLOBAL, M.FRAME_GLOBAL_INT):
            alt_rel = it.z - home.alt
        else:
            return tuple(self.pos)  # type: ignore[return-value]
        lat, lon = (it.x, it.y) if (it.x or it.y) else self.geodetic()[:2]
        x, y, _ = geodetic_to_enu(lat, lon, home.alt + alt_rel, home)
        return x, y, alt_rel

    def _run_mission(self) -> None:
        """Advance AUTO: start the current item, or finish it when its condition is met."""
        for _ in range(len(self.mission) + 1):  # DO items complete at once: run several per pass
            if self.mission_complete or not self.first_item <= self.current < len(self.mission):
                if len(self.mission) > self.first_item and not self.mission_complete:
                    self.mission_complete = True
                    self._send(self._mission_current())
                return
            it = self.mission[self.current]
            cmd = it.command
            if cmd in (
                M.CMD_NAV_WAYPOINT,
                M.CMD_NAV_TAKEOFF,
                M.CMD_NAV_LOITER_TIME,
                M.CMD_NAV_LAND,
                M.CMD_NAV_RETURN_TO_LAUNCH,
            ):
                if not self._nav_active:
                    self._nav_active, self._hold_until = True, None
                    if cmd == M.CMD_NAV_LOITER_TIME:
                        self.target = tuple(self.pos)
                    elif cmd == M.CMD_NAV_RETURN_TO_LAUNCH:
                        self.target = (0.0, 0.0, max(self.pos[2], self._rtl_alt()))
                    elif cmd == M.CMD_NAV_LAND:
                        self.target = (self.pos[0], self.pos[1], 0.0)
                    elif cmd == M.CMD_NAV_TAKEOFF:
                        self.target = (self.pos[0], self.pos[1], float(it.z))
                    else:
                        self.target = self._item_target(it)
                    return
                if not self._arrived():
                    return
                if self._hold_until is None:
                    if self.px4 and cmd == M.CMD_NAV_WAYPOINT and math.isfinite(it.param4):
                        self.heading = float(it.param4) % 360.0  # PX4 honours the item's yaw
                    if cmd in (M.CMD_NAV_WAYPOINT, M.CMD_NAV_TAKEOFF):
                        self.reached.append(it.seq)
                        if self.faults.drop_reached > 0:
                            self.faults.drop_reached -= 1
                        else:
                            self._send(self._mav.mission_item_reached_encode(it.seq))
                    if cmd == M.CMD_NAV_RETURN_TO_LAUNCH and self.pos[2] > 0.05:
                        self.target = (0.0, 0.0, 0.0)
                        return
                    hold = it.param1 if cmd in (M.CMD_NAV_WAYPOINT, M.CMD_NAV_LOITER_TIME) else 0.0
                    self._hold_until = self.sim_time + max(0.0, hold)
                if self.sim_time < self._hold_until:
                    return
                if cmd in (M.CMD_NAV_LAND, M.CMD_NAV_RETURN_TO_LAUNCH):
                    self.armed = False
            elif cmd == M.CMD_DO_CHANGE_SPEED:
                if it.param2 > 0:
                    self.speed = min(float(it.param2), self.config.max_speed_m_s)
            elif cmd == M.CMD_CONDITION_YAW:
                self.heading = (
                    float(it.param1) if not it.param4 else self.heading + it.param1
                ) % 360.0
            elif cmd in (M.CMD_DO_GIMBAL_MANAGER_PITCHYAW, M.CMD_DO_MOUNT_CONTROL):
                if math.isfinite(it.param1):
                    self.gimbal_pitch = max(-90.0, min(30.0, float(it.param1)))
            elif cmd in (M.CMD_IMAGE_START_CAPTURE, M.CMD_DO_DIGICAM_CONTROL):
                self.photos += 1
            # anything else is skipped, as Copter skips commands it does not support
            self.current += 1
            self._nav_active, self._hold_until = False, None
            if self.current < len(self.mission):
                self._send(self._mission_current())

    def _arrived(self) -> bool:
        return self.target is None or math.dist(self.pos, self.target) < 0.05

    def _physics(self, dt: float) -> None:
        self.sim_time += dt
        if self.mode == TAKEOFF and self.armed and self._arrived():
            self._set_mode(LOITER)  # PX4 holds once the take-off altitude is reached
        if (
            self.mode == OFFBOARD
            and self._sp_last is not None
            and self.wall - self._sp_last > OFFBOARD_LOSS_S
        ):
            self.counters['offboard_failsafes'] += 1
            loss = self.config.offboard_loss
            # the mode first, then the text: a ground station that reacts to the text finds the
            # vehicle already holding (the other way round, it could still read OFFBOARD)
            self._set_mode(OFFBOARD_LOSS_MODES[loss])
            self._text(f'Failsafe activated: no offboard signal, {loss}')
        if self.mode == AUTO and self.armed:
            self._run_mission()
        elif self.mode == LAND and self.armed and self.pos[2] <= 0.05:
            self.armed = False
        elif self.mode == RTL and self.armed and self._arrived():
            if self.pos[2] > 0.05:
                self.target = (0.0, 0.0, 0.0)
            else:
                self.armed = False
        if not self.armed or self.target is None or dt <= 0:
            self.vel = [0.0, 0.0, 0.0]
            return
        tx, ty, tz = self.target
        dx, dy, dz = tx - self.pos[0], ty - self.pos[1], tz - self.pos[2]
        horiz = math.hypot(dx, dy)
        step_h = min(horiz, self.speed * dt)
        step_v = math.copysign(min(abs(dz), self.config.climb_m_s * dt), dz)
        if horiz > 1e-9:
            self.pos[0] += dx / horiz * step_h
            self.pos[1] += dy / horiz * step_h
        self.pos[2] += step_v
        if horiz - step_h < 1e-6:
            self.pos[0], self.pos[1] = tx, ty
        if abs(dz) - abs(step_v) < 1e-6:
            self.pos[2] = tz
        self.vel = [
            dx / horiz * step_h / dt if horiz > 1e-9 else 0.0,
            dy / horiz * step_h / dt if horiz > 1e-9 else 0.0,
            step_v / dt,
        ]


def free_port(tcp: bool = False) -> int:
    """A free 127.0.0.1 port (for tests and `ludo run`)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM if tcp else socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]
