"""A MAVLink 2 ground-station client (pymavlink) with a timeout and bounded retries on every step.

It behaves toward an autopilot as a careful ground station does and knows nothing of the
built-in vehicle:

- waits for the autopilot's HEARTBEAT and takes its system/component id from it; sends its own
  GCS heartbeat at 1 Hz (a ``udpout:`` link needs that to be heard at all);
- asks for the telemetry it needs with MAV_CMD_SET_MESSAGE_INTERVAL instead of assuming a stream;
- commands (COMMAND_LONG) are retried with an incremented ``confirmation`` until a COMMAND_ACK;
- arming is retried with back-off while the autopilot refuses it (estimator not ready), and the
  STATUSTEXT reasons it gives are collected and passed on;
- the mission upload answers MISSION_REQUEST_INT *and* legacy MISSION_REQUEST, re-sends
  MISSION_COUNT or the last item on a timeout, tolerates duplicated requests, retries a NACKed
  upload a bounded number of times and fails with the MAV_MISSION_RESULT name otherwise;
- non-MAVLink bytes on the link are skipped (pymavlink robust parsing) and counted;
- a heartbeat older than ``heartbeat_timeout_s`` stops whatever step is waiting
  (``HeartbeatLost``): the caller holds and reports, it never flies blind.

Optional MAVLink 2 signing with a 32-byte key file.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# pymavlink picks the MAVLink 2 dialect from this at import
os.environ.setdefault('MAVLINK20', '1')
from pymavlink import mavutil  # noqa: E402

from ludo_bridge.mission import GLOBAL_FRAMES, NON_INT_FRAME, MissionItem  # noqa: E402
from ludo_bridge.waypoint import BridgeError  # noqa: E402

mavlink = mavutil.mavlink
URL_SCHEMES = ('udpin:', 'udpout:', 'tcp:')
GCS_SYSID, GCS_COMPID = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER


class LinkError(BridgeError):
    """A MAVLink step that failed; the message names the step and the reason."""


class ProtocolTimeout(LinkError):
    pass


class HeartbeatLost(LinkError):
    pass


class CommandRejected(LinkError):
    def __init__(
        self, message: str, result: int | None = None, reasons: Sequence[str] = ()
    ) -> None:
        super().__init__(message)
        self.result = result
        self.reasons = list(reasons)


class MissionRejected(LinkError):
    def __init__(self, message: str, result: int | None = None) -> None:
        super().__init__(message)
        self.result = result


def enum_name(enum: str, value: int | None) -> str:
    """'MAV_RESULT_DENIED' for (MAV_RESULT, 2); the number when unknown."""
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f'{enum}({value})'


def check_url(url: str) -> str:
    if not isinstance(url, str) or not url.startswith(URL_SCHEMES):
        raise LinkError(
            f'connection URL {url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT'
        )
    host_port = url.split(':', 1)[1]
    host, _, port = host_port.rpartition(':')
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise LinkError(f'connection URL {url!r}: expected HOST:PORT after the scheme')
    return url


def read_signing_key(path: str | Path) -> bytes:
    """32-byte signing key: a 32-byte binary file, 64 hex digits, or a passphrase (SHA-256 of it,
    as MAVProxy's ``signing setup`` derives a key)."""
    raw = Path(path).read_bytes()
    if len(raw) == 32:
        return raw
    text = raw.decode('utf-8', 'replace').strip()
    try:
        key = bytes.fromhex(text)
        if len(key) == 32:
            return key
    except ValueError:
        pass
    if not text:
        raise LinkError(f'signing key file {path}: empty')
    return hashlib.sha256(text.encode()).digest()


@dataclass(frozen=True)
class Timeouts:
    """Seconds per protocol step and how often a step is retried."""

    connect_s: float = 10.0
    heartbeat_timeout_s: float = 3.0
    command_s: float = 1.0
    command_retries: int = 3
    mission_item_s: float = 1.0
    mission_retries: int = 5  # re-sends of COUNT / an item within one upload
    upload_attempts: int = 3  # whole uploads after a NACK
    arm_attempts: int = 8
    arm_backoff_s: float = 0.5  # first wait after a refused arming; doubles, capped
    arm_backoff_max_s: float = 4.0


@dataclass
class Telemetry:
    """What the ground station knows of the vehicle (updated by every received message)."""

    heartbeat_time: float | None = None
    autopilot: int | None = None
    vehicle_type: int | None = None
    base_mode: int = 0
    custom_mode: int = 0
    mode_name: str = 'UNKNOWN'
    armed: bool = False
    lat: float | None = None
    lon: float | None = None
    alt_amsl: float | None = None
    alt_rel: float | None = None
    heading_deg: float = 0.0
    ground_speed: float = 0.0
    position_time: float | None = None
    mission_current: int = -1
    mission_total: int = 0
    mission_state: int = 0
    reached: list[int] = field(default_factory=list)
    home: tuple[float, float, float] | None = None
    statustexts: deque = field(default_factory=lambda: deque(maxlen=50))


class MavlinkClient:
    """One MAVLink link to one autopilot (not thread-safe: one thread drives it)."""

    def __init__(
        self,
        url: str,
        timeouts: Timeouts = Timeouts(),
        log: Callable[[str], None] | None = None,
        signing_key: bytes | None = None,
        source_system: int = GCS_SYSID,
        source_component: int = GCS_COMPID,
    ) -> None:
        self.url = check_url(url)
        self.timeouts = timeouts
        self.log = log or (lambda text: None)
        self.conn = mavutil.mavlink_connection(
            url,
            source_system=source_system,
            source_component=source_component,
            robust_parsing=True,
            autoreconnect=url.startswith('tcp:'),
        )
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.target_system = 0
        self.target_component = 0
        self.tel = Telemetry()
        self.counters = {
            'received': 0,
            'bad_data': 0,
            'command_retries': 0,
            'mission_resends': 0,
            'duplicate_requests': 0,
            'upload_retries': 0,
            'arm_refusals': 0,
            'setpoints': 0,
        }
        self._next_hb = 0.0
        self._stream: Callable[[], None] | None = None
        self._stream_period = 0.05
        self._next_stream = 0.0
        self._acks: dict[int, Any] = {}
        self._mission_msgs: deque = deque()
        self._confirmation = 0

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass

    # --- receiving ---------------------------------------------------------------------------
    def _heartbeat_out(self) -> None:
        now = time.monotonic()
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            self.conn.mav.heartbeat_send(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
            )

    def stream(self, send: Callable[[], None] | None, rate_hz: float = 20.0) -> None:
        """Call ``send`` every ``1 / rate_hz`` s for as long as the link is pumped (every wait,
        sleep and command keeps it going); None stops it. PX4's OFFBOARD needs such a stream
        of setpoints before and during the mode."""
        if send is not None and not rate_hz > 0:
            raise LinkError(f'setpoint stream rate {rate_hz!r} Hz: must be > 0')
        self._stream, self._stream_period = send, 1.0 / rate_hz if send else self._stream_period
        self._next_stream = 0.0
        self._stream_out()

    @property
    def streaming(self) -> bool:
        return self._stream is not None

    def _stream_out(self) -> None:
        now, send = time.monotonic(), self._stream
        if send is not None and now >= self._next_stream:
            self._next_stream = now + self._stream_period
            self.counters['setpoints'] += 1
            send()

    def pump(self, timeout: float) -> None:
        """Receive and track messages for up to ``timeout``
        seconds (returns after the first batch)."""
        self._heartbeat_out()
        self._stream_out()
        if self._stream is not None:  # wake up for the next setpoint
            timeout = min(timeout, max(self._next_stream - time.monotonic(), 0.0))
        msg = self.conn.recv_match(blocking=True, timeout=max(timeout, 0.0))
        while msg is not None:
            self._track(msg)
            msg = self.conn.recv_match(blocking=False)

    def _track(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == 'BAD_DATA':
            self.counters['bad_data'] += 1
            return
        self.counters['received'] += 1
        src = msg.get_srcSystem()
        if kind == 'HEARTBEAT':
            if msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return
            if self.target_system == 0:
                self.target_system, self.target_component = src, msg.get_srcComponent()
            if src != self.target_system:
                return
            t = self.tel
            t.heartbeat_time = time.monotonic()
            t.autopilot, t.vehicle_type = msg.autopilot, msg.type
            t.base_mode, t.custom_mode = msg.base_mode, msg.custom_mode
            t.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            t.mode_name = mavutil.mode_string_v10(msg)
            return
        if self.target_system and src != self.target_system:
            return
        t = self.tel
        if kind == 'GLOBAL_POSITION_INT':
            t.lat, t.lon = msg.lat / 1e7, msg.lon / 1e7
            t.alt_amsl, t.alt_rel = msg.alt / 1000.0, msg.relative_alt / 1000.0
            if msg.hdg != 65535:
                t.heading_deg = msg.hdg / 100.0
            t.ground_speed = math.hypot(msg.vx, msg.vy) / 100.0
            t.position_time = time.monotonic()
        elif kind == 'HOME_POSITION':
            t.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        elif kind == 'MISSION_CURRENT':
            t.mission_current, t.mission_total = msg.seq, getattr(msg, 'total', 0)
            t.mission_state = getattr(msg, 'mission_state', 0)
        elif kind == 'MISSION_ITEM_REACHED':
            t.reached.append(msg.seq)
        elif kind == 'STATUSTEXT':
            text = msg.text if isinstance(msg.text, str) else msg.text.decode('utf-8', 'replace')
            text = text.rstrip('\x00')
            t.statustexts.append((time.monotonic(), msg.severity, text))
            self.log(f'vehicle: {text}')
        elif kind == 'COMMAND_ACK':
            self._acks[msg.command] = msg
        elif kind in (
            'MISSION_REQUEST',
            'MISSION_REQUEST_INT',
            'MISSION_ACK',
            'MISSION_COUNT',
            'MISSION_ITEM_INT',
            'MISSION_ITEM',
        ):
            self._mission_msgs.append(msg)

    def heartbeat_age(self) -> float:
        t = self.tel.heartbeat_time
        return math.inf if t is None else time.monotonic() - t

    @property
    def link_ok(self) -> bool:
        return self.heartbeat_age() <= self.timeouts.heartbeat_timeout_s

    def wait(
        self, done: Callable[[], bool], timeout: float, step: str, check_link: bool = True
    ) -> None:
        """Pump until ``done()``; ProtocolTimeout / HeartbeatLost name ``step``."""
        deadline = time.monotonic() + timeout
        while not done():
            if check_link and not self.link_ok:
                raise HeartbeatLost(
                    f'{step}: no heartbeat from the vehicle for {self.heartbeat_age():.1f} s'
                )
            left = deadline - time.monotonic()
            if left <= 0:
                raise ProtocolTimeout(f'{step}: no answer within {timeout:g} s')
            self.pump(min(left, 0.05))

    def sleep(self, seconds: float) -> None:
        """Wait while keeping the link serviced (telemetry tracked, GCS heartbeat sent)."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.pump(min(left, 0.05))

    # --- connection and commands -------------------------------------------------------------
    def connect(self, timeout: float | None = None) -> None:
        """Wait for the autopilot's heartbeat."""
        self.wait(
            lambda: self.tel.heartbeat_time is not None,
            self.timeouts.connect_s if timeout is None else timeout,
            f'connect {self.url}',
            check_link=False,
        )
        self.log(
            f'connected to system {self.target_system} ({self.tel.mode_name}) over {self.url}'
        )

    def command(
        self,
        cmd: int,
        params: Sequence[float] = (),
        step: str | None = None,
        accept: Sequence[int] = (mavlink.MAV_RESULT_ACCEPTED,),
    ) -> int:
        """COMMAND_LONG with retries until an ACK;
        returns the MAV_RESULT (raises if not accepted)."""
        name = step or enum_name('MAV_CMD', cmd)
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(self.timeouts.command_retries + 1):
            self._acks.pop(cmd, None)
            if attempt:
                self.counters['command_retries'] += 1
            self.conn.mav.command_long_send(
                self.target_system, self.target_component, cmd, attempt, *p
            )
            try:
                self.wait(lambda: cmd in self._acks, self.timeouts.command_s, name)
            except ProtocolTimeout:
                continue
            result = self._acks.pop(cmd).result
            if result == mavlink.MAV_RESULT_IN_PROGRESS:
                self.wait(lambda: cmd in self._acks, self.timeouts.command_s * 5, name)
                result = self._acks.pop(cmd).result
            if result not in accept:
                raise CommandRejected(f'{name}: {enum_name("MAV_RESULT", result)}', result)
            return result
        raise ProtocolTimeout(
            f'{name}: no COMMAND_ACK after {self.timeouts.command_retries + 1} attempts '
            f'of {self.timeouts.command_s:g} s'
        )

    def request_interval(self, msg_id: int, rate_hz: float) -> None:
        interval_us = -1 if rate_hz <= 0 else 1e6 / rate_hz
        self.command(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            [msg_id, interval_us],
            step=f'SET_MESSAGE_INTERVAL {msg_id}',
        )

    def request_message(self, msg_id: int) -> None:
        self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, [msg_id], step=f'REQUEST_MESSAGE {msg_id}')

    def mode_number(self, name: str) -> tuple[int, int, int]:
        """(base_mode, custom_mode, custom_submode) of a mode name for this autopilot."""
        mapping = self.conn.mode_mapping() or {}
        if name not in mapping:
            raise LinkError(
                f'mode {name!r} unknown to this autopilot (known: {", ".join(sorted(mapping))})'
            )
        value = mapping[name]
        if isinstance(value, tuple):  # PX4: (base mode flags, main mode, sub mode)
            return int(value[0]), int(value[1]), int(value[2])
        return mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(value), 0

    def set_mode(self, name: str) -> None:
        if self.tel.mode_name == name:
            return
        base, custom, sub = self.mode_number(name)
        self.command(mavlink.MAV_CMD_DO_SET_MODE, [base, custom, sub], step=f'set mode {name}')
        self.wait(
            lambda: self.tel.mode_name == name,
            self.timeouts.command_s * 3,
            f'mode {name} in HEARTBEAT',
        )

    def arm(self) -> None:
        """Arm, retrying with back-off while refused;
        CommandRejected carries the STATUSTEXT reasons."""
        if self.tel.armed:
            return
        delay = self.timeouts.arm_backoff_s
        reasons: list[str] = []
        last = None
        for attempt in range(self.timeouts.arm_attempts):
            since = time.monotonic()
            try:
                self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1], step='arm')
                self.wait(
                    lambda: self.tel.armed, self.timeouts.command_s * 3, 'armed flag in HEARTBEAT'
                )
                return
            except CommandRejected as exc:
                last = exc
                self.counters['arm_refusals'] += 1
                self.sleep(0.05)  # the STATUSTEXT may trail the ACK
                now_reasons = [text for t, _, text in self.tel.statustexts if t >= since - 0.01]
                reasons.extend(r for r in now_reasons if r not in reasons)
                self.log(
                    f'arming refused ({exc}; {"; ".join(now_reasons) or "no reason given"}), '
                    f'retry {attempt + 1}/{self.timeouts.arm_attempts} in {delay:.1f} s'
                )
                self.sleep(delay)
                delay = min(delay * 2, self.timeouts.arm_backoff_max_s)
        raise CommandRejected(
            f'arm: refused {self.timeouts.arm_attempts} times ({last}); vehicle said: '
            f'{"; ".join(reasons) or "nothing"}',
            getattr(last, 'result', None),
            reasons,
        )

    @property
    def is_px4(self) -> bool:
        """The HEARTBEAT says PX4 (its modes, NAV_TAKEOFF in AMSL, missions from item 0)."""
        return self.tel.autopilot == mavlink.MAV_AUTOPILOT_PX4

    def takeoff(self, alt_rel: float, timeout: float) -> None:
        if self.is_px4:
            # PX4 reads param7 as AMSL and param5/6 as lat/lon (NaN: here)
            t = self.tel
            if t.alt_amsl is None or t.alt_rel is None:
                raise LinkError('takeoff: no GLOBAL_POSITION_INT yet (PX4 needs AMSL)')
            params = [0, 0, 0, math.nan, math.nan, math.nan, t.alt_amsl - t.alt_rel + alt_rel]
        else:
            params = [0, 0, 0, math.nan, 0, 0, alt_rel]
        self.command(mavlink.MAV_CMD_NAV_TAKEOFF, params, step='takeoff')
        self.wait(
            lambda: self.tel.alt_rel is not None and self.tel.alt_rel >= alt_rel - 1.0,
            timeout,
            f'climb to {alt_rel:.1f} m',
        )

    # --- mission protocol (ground-station side) ----------------------------------------------
    def _next_mission_msg(self, timeout: float, step: str) -> Any | None:
        try:
            self.wait(lambda: bool(self._mission_msgs), timeout, step)
        except ProtocolTimeout:
            return None
        return self._mission_msgs.popleft()

    def _send_item(self, item: MissionItem, use_int: bool) -> None:
        ts, tc = self.target_system, self.target_component
        if use_int:
            x, y = item.int_coords()
            self.conn.mav.mission_item_int_send(
                ts,
                tc,
                item.seq,
                item.int_frame(),
                item.command,
                item.current,
                item.autocontinue,
                item.param1,
                item.param2,
                item.param3,
                item.param4,
                x,
                y,
                item.z,
                mavlink.MAV_MISSION_TYPE_MISSION,
            )
        else:
            self.conn.mav.mission_item_send(
                ts,
                tc,
                item.seq,
                item.frame,
                item.command,
                item.current,
                item.autocontinue,
                item.param1,
                item.param2,
                item.param3,
                item.param4,
                item.x,
                item.y,
                item.z,
                mavlink.MAV_MISSION_TYPE_MISSION,
            )

    def clear_mission(self) -> None:
        for attempt in range(self.timeouts.mission_retries + 1):
            self._mission_msgs.clear()
            self.conn.mav.mission_clear_all_send(
                self.target_system, self.target_component, mavlink.MAV_MISSION_TYPE_MISSION
            )
            deadline = time.monotonic() + self.timeouts.mission_item_s
            while (left := deadline - time.monotonic()) > 0:
                msg = self._next_mission_msg(left, 'MISSION_CLEAR_ALL')
                if msg is not None and msg.get_type() == 'MISSION_ACK':
                    if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                        raise MissionRejected(
                            f'MISSION_CLEAR_ALL: {enum_name("MAV_MISSION_RESULT", msg.type)}',
                            msg.type,
                        )
                    return
            self.counters['mission_resends'] += 1
        raise ProtocolTimeout(
            f'MISSION_CLEAR_ALL: no MISSION_ACK after {self.timeouts.mission_retries + 1} tries'
        )

    def upload_mission(self, items: Sequence[MissionItem]) -> float:
        """Upload ``items`` (item 0 = home); returns the
        seconds it took. NACKs retried, then raised."""
        start = time.monotonic()
        last_exc: LinkError | None = None
        for attempt in range(self.timeouts.upload_attempts):
            if attempt:
                self.counters['upload_retries'] += 1
                self.log(
                    'mission upload retry '
                    f'{attempt}/{self.timeouts.upload_attempts - 1} after: {last_exc}'
                )
            try:
                self._upload_once(items)
                return time.monotonic() - start
            except MissionRejected as exc:
                if exc.result in (
                    mavlink.MAV_MISSION_NO_SPACE,
                    mavlink.MAV_MISSION_UNSUPPORTED,
                    mavlink.MAV_MISSION_DENIED,
                ):
                    raise  # permanent: retrying cannot help
                last_exc = exc
            except ProtocolTimeout as exc:
                last_exc = exc
        raise (last_exc if last_exc is not None else ProtocolTimeout('mission upload'))

    def _upload_once(self, items: Sequence[MissionItem]) -> None:
        count = len(items)
        self._mission_msgs.clear()
        ts, tc = self.target_system, self.target_component
        last_sent: MissionItem | None = None
        served: set[int] = set()
        resends = 0

        def send_count() -> None:
            self.conn.mav.mission_count_send(ts, tc, count, mavlink.MAV_MISSION_TYPE_MISSION)

        send_count()
        # a bound on the whole transfer too: a peer that keeps asking for the same items
        # must not hold us forever
        budget = self.timeouts.mission_item_s * (count + 1) * (self.timeouts.mission_retries + 1)
        deadline = time.monotonic() + budget
        while True:
            if time.monotonic() > deadline:
                raise ProtocolTimeout(
                    f'mission upload: {count} items not transferred within {budget:g} s'
                )
            msg = self._next_mission_msg(self.timeouts.mission_item_s, 'mission upload')
            if msg is None:
                resends += 1
                self.counters['mission_resends'] += 1
                if resends > self.timeouts.mission_retries:
                    where = f'item {last_sent.seq}' if last_sent is not None else 'MISSION_COUNT'
                    raise ProtocolTimeout(
                        f'mission upload: no request or ACK after {where} '
                        f'({self.timeouts.mission_retries} re-sends of '
                        f'{self.timeouts.mission_item_s:g} s)'
                    )
                if last_sent is None:
                    send_count()
                else:
                    self._send_item(last_sent, True)
                continue
            kind = msg.get_type()
            if kind in ('MISSION_REQUEST_INT', 'MISSION_REQUEST'):
                if getattr(msg, 'mission_type', 0) != mavlink.MAV_MISSION_TYPE_MISSION:
                    continue
                if not 0 <= msg.seq < count:
                    raise MissionRejected(
                        f'mission upload: vehicle asked for item {msg.seq} of {count}'
                    )
                if msg.seq in served:
                    self.counters['duplicate_requests'] += 1
                served.add(msg.seq)
                last_sent = items[msg.seq]
                self._send_item(last_sent, kind == 'MISSION_REQUEST_INT')
                resends = 0
            elif kind == 'MISSION_ACK':
                if getattr(msg, 'mission_type', 0) != mavlink.MAV_MISSION_TYPE_MISSION:
                    continue
                if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                    if last_sent is not None and last_sent.seq == count - 1:
                        return
                    continue  # a stale ACK (e.g. of a MISSION_CLEAR_ALL): keep going
                raise MissionRejected(
                    f'mission upload: {enum_name("MAV_MISSION_RESULT", msg.type)}', msg.type
                )

    def download_mission(self) -> list[MissionItem]:
        """Read the vehicle's mission back (MISSION_REQUEST_LIST / REQUEST_INT)."""
        ts, tc = self.target_system, self.target_component
        self._mission_msgs.clear()
        count = None
        for _ in range(self.timeouts.mission_retries + 1):
            self.conn.mav.mission_request_list_send(ts, tc, mavlink.MAV_MISSION_TYPE_MISSION)
            msg = self._next_mission_msg(self.timeouts.mission_item_s, 'MISSION_REQUEST_LIST')
            if msg is not None and msg.get_type() == 'MISSION_COUNT':
                count = msg.count
                break
        if count is None:
            raise ProtocolTimeout('MISSION_REQUEST_LIST: no MISSION_COUNT')
        out: list[MissionItem] = []
        for seq in range(count):
            for _ in range(self.timeouts.mission_retries + 1):
                self.conn.mav.mission_request_int_send(
                    ts, tc, seq, mavlink.MAV_MISSION_TYPE_MISSION
                )
                msg = self._next_mission_msg(
                    self.timeouts.mission_item_s, f'MISSION_REQUEST_INT {seq}'
                )
                if msg is not None and msg.get_type() == 'MISSION_ITEM_INT' and msg.seq == seq:
                    # MISSION_ITEM_INT carries lat/lon x 1e7 in every global frame: ArduPilot
                    # answers in 0/3 (GLOBAL, GLOBAL_RELATIVE_ALT), others in the _INT ones
                    glob = msg.frame in GLOBAL_FRAMES
                    x, y = (msg.x / 1e7, msg.y / 1e7) if glob else (msg.x, msg.y)
                    out.append(
                        MissionItem(
                            seq,
                            NON_INT_FRAME.get(msg.frame, msg.frame),
                            msg.command,
                            msg.param1,
                            msg.param2,
                            msg.param3,
                            msg.param4,
                            x,
                            y,
                            msg.z,
                            msg.current,
                            msg.autocontinue,
                        )
                    )
                    break
            else:
                raise ProtocolTimeout(f'mission download: no item {seq}')
        self.conn.mav.mission_ack_send(
            ts, tc, mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_MISSION
        )
        return out

    def goto(self, lat: float, lon: float, alt_rel: float, yaw_deg: float | None = None) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT (relative altitude), position and optionally yaw."""
        mask = (
            mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        )
        if yaw_deg is None:
            mask |= mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        yaw = 0.0 if yaw_deg is None else math.radians(yaw_deg)
        self.conn.mav.set_position_target_global_int_send(
            0,
            self.target_system,
            self.target_component,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mask,
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            alt_rel,
            0,
            0,
            0,
            0,
            0,
            0,
            yaw,
            0,
        )
