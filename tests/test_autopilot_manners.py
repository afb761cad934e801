"""The built-in vehicle's autopilot manners, seen from plain pymavlink ground stations.

ArduPilot personality: silent until asked; the legacy REQUEST_DATA_STREAM exactly as MAVProxy
sends it (``set_stream_rates`` in mavproxy.py: MAV_DATA_STREAM_ALL at ``streamrate``, default 4,
start_stop 1, to the vehicle's ids; ``set streamrate 0`` sends the same with rate 0) and stream by
stream with start_stop 0 ending one. The vehicle runs in a thread with its own UDP socket on
127.0.0.1; only MAVLink bytes pass.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator

import pytest

os.environ.setdefault('MAVLINK20', '1')
from pymavlink import mavutil  # noqa: E402

from ludo_bridge.emulator import VehicleConfig, VehicleEmulator, free_port  # noqa: E402
from ludo_sim.geodesy import GeoOrigin  # noqa: E402

mavlink = mavutil.mavlink
HOME = GeoOrigin(28.2311, 113.0045, 52.5)
POSITION = {'GLOBAL_POSITION_INT', 'LOCAL_POSITION_NED'}
MAVPROXY_STREAMRATE = 4  # MAVProxy's default `streamrate` setting


def _seen(gcs, seconds: float) -> dict[str, int]:
    """Message types heard in ``seconds`` (GCS heartbeats sent meanwhile), with counts."""
    counts: dict[str, int] = {}
    end = time.monotonic() + seconds
    next_hb = 0.0
    while (left := end - time.monotonic()) > 0:
        if time.monotonic() >= next_hb:
            next_hb = time.monotonic() + 1.0
            gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        msg = gcs.recv_match(blocking=True, timeout=min(left, 0.1))
        if msg is not None:
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    return counts


@pytest.fixture
def ardupilot() -> Iterator:
    port = free_port()
    emu = VehicleEmulator(VehicleConfig(home=HOME, port=port, speed_up=10.0, ekf_delay_s=0.0))
    emu.start()
    gcs = mavutil.mavlink_connection(f'udpout:127.0.0.1:{port}', source_system=255)
    try:
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = gcs.wait_heartbeat(timeout=5)
        assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        yield emu, gcs
    finally:
        gcs.close()
        emu.close()


def test_ardupilot_is_silent_until_asked(ardupilot) -> None:
    _emu, gcs = ardupilot
    heard = _seen(gcs, 1.2)
    assert set(heard) <= {'HEARTBEAT', 'SYS_STATUS', 'EKF_STATUS_REPORT'}, heard


def test_mavproxy_stream_request_starts_every_stream_and_rate_0_stops_them(ardupilot) -> None:
    emu, gcs = ardupilot
    # mavproxy.py set_stream_rates(): REQUEST_DATA_STREAM(target, ALL, streamrate, 1)
    gcs.mav.request_data_stream_send(
        gcs.target_system,
        gcs.target_component,
        mavlink.MAV_DATA_STREAM_ALL,
        MAVPROXY_STREAMRATE,
        1,
    )
    heard = _seen(gcs, 1.0)
    wanted = POSITION | {
        'ATTITUDE',
        'VFR_HUD',
        'SYS_STATUS',
        'GPS_RAW_INT',
        'MISSION_CURRENT',
        'NAV_CONTROLLER_OUTPUT',
        'SYSTEM_TIME',
        'BATTERY_STATUS',
    }
    assert wanted <= set(heard), sorted(wanted - set(heard))
    assert emu.intervals[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] == pytest.approx(0.25)
    assert emu.stream_rates[mavlink.MAV_DATA_STREAM_POSITION] == MAVPROXY_STREAMRATE
    msg = gcs.recv_match(type='GLOBAL_POSITION_INT', blocking=True, timeout=2)
    assert msg.lat == round(HOME.lat * 1e7) and msg.relative_alt == 0
    # `set streamrate 0`: the same message with rate 0 ends every stream
    gcs.mav.request_data_stream_send(
        gcs.target_system, gcs.target_component, mavlink.MAV_DATA_STREAM_ALL, 0, 1
    )
    _seen(gcs, 0.3)  # what was in flight
    heard = _seen(gcs, 0.8)
    assert not (set(heard) & (wanted - {'SYS_STATUS'})), heard
    assert mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT not in emu.intervals


def test_streams_one_by_one_with_ardupilots_grouping_and_start_stop_0(ardupilot) -> None:
    emu, gcs = ardupilot
    ts, tc = gcs.target_system, gcs.target_component
    gcs.mav.request_data_stream_send(ts, tc, mavlink.MAV_DATA_STREAM_POSITION, 5, 1)
    heard = _seen(gcs, 0.8)
    assert POSITION <= set(heard) and 'ATTITUDE' not in heard and 'VFR_HUD' not in heard
    gcs.mav.request_data_stream_send(ts, tc, mavlink.MAV_DATA_STREAM_EXTRA1, 5, 1)
    gcs.mav.request_data_stream_send(ts, tc, mavlink.MAV_DATA_STREAM_EXTRA2, 5, 1)
    assert {'ATTITUDE', 'VFR_HUD'} | POSITION <= set(_seen(gcs, 0.8))
    # start_stop 0 ends POSITION only; a SET_MESSAGE_INTERVAL on its message restarts that one
    gcs.mav.request_data_stream_send(ts, tc, mavlink.MAV_DATA_STREAM_POSITION, 5, 0)
    _seen(gcs, 0.3)
    heard = _seen(gcs, 0.8)
    assert not (POSITION & set(heard)) and {'ATTITUDE', 'VFR_HUD'} <= set(heard)
    gcs.mav.command_long_send(
        ts,
        tc,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        0,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        1e6 / 5,
        0,
        0,
        0,
        0,
        0,
    )
    heard = _seen(gcs, 0.8)
    assert 'GLOBAL_POSITION_INT' in heard and 'LOCAL_POSITION_NED' not in heard
    # ids the vehicle has no stream for, and start_stop values other than 0/1, are ignored
    gcs.mav.request_data_stream_send(ts, tc, 99, 5, 1)
    gcs.mav.request_data_stream_send(ts, tc, mavlink.MAV_DATA_STREAM_POSITION, 5, 7)
    _seen(gcs, 0.3)
    assert mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED not in emu.intervals
    assert 99 not in emu.stream_rates


# --- the PX4 personality --------------------------------------------------------------------
PX4_LOITER, PX4_MISSION, PX4_OFFBOARD = (4 << 16) | (3 << 24), (4 << 16) | (4 << 24), 6 << 16


@pytest.fixture
def px4() -> Iterator:
    port = free_port()
    emu = VehicleEmulator(
        VehicleConfig(home=HOME, port=port, speed_up=10.0, ekf_delay_s=0.0, autopilot='px4')
    )
    emu.start()
    gcs = mavutil.mavlink_connection(f'udpout:127.0.0.1:{port}', source_system=255)
    try:
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert gcs.wait_heartbeat(timeout=5) is not None
        yield emu, gcs
    finally:
        gcs.close()
        emu.close()


def _command(gcs, cmd: int, *params: float) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    gcs.mav.command_long_send(gcs.target_system, gcs.target_component, cmd, 0, *p)
    ack = gcs.recv_match(type='COMMAND_ACK', blocking=True, timeout=3)
    assert ack is not None and ack.command == cmd
    return ack.result


def _heartbeat(gcs):
    return gcs.recv_match(type='HEARTBEAT', blocking=True, timeout=3)


def _setpoints(gcs, seconds: float, hz: float, north: float, east: float, up: float) -> None:
    """Stream SET_POSITION_TARGET_LOCAL_NED (position only) as MAVSDK's Offboard plugin does."""
    mask = 0b0000_1101_1111_1000  # use x, y, z; ignore velocity, acceleration, yaw rate
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        # fmt: skip
        gcs.mav.set_position_target_local_ned_send(
            0,
            gcs.target_system,
            gcs.target_component,
            mavlink.MAV_FRAME_LOCAL_NED,
            mask,
            north,
            east,
            -up,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
        _seen(gcs, 1.0 / hz)


@pytest.mark.serial  # stream rates against each other (15 / 5 / 1 Hz): the machine to itself
def test_px4_identity_custom_mode_and_default_streams_unasked(px4) -> None:
    emu, gcs = px4
    hb = _heartbeat(gcs)
    assert (hb.autopilot, hb.type) == (mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_TYPE_QUADROTOR)
    assert hb.custom_mode == PX4_LOITER and mavutil.mode_string_v10(hb) == 'LOITER'  # Hold
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    heard = _seen(gcs, 2.2)  # nothing asked
    defaults = {'GLOBAL_POSITION_INT', 'ATTITUDE', 'SYS_STATUS', 'GPS_RAW_INT', 'VFR_HUD'}
    defaults |= {'HOME_POSITION', 'EXTENDED_SYS_STATE', 'LOCAL_POSITION_NED', 'BATTERY_STATUS'}
    assert defaults <= set(heard), sorted(defaults - set(heard))
    assert 'EKF_STATUS_REPORT' not in heard  # ArduPilot's, not PX4's
    assert heard['ATTITUDE'] > heard['GLOBAL_POSITION_INT'] > heard['SYS_STATUS']  # 15 / 5 / 1 Hz


def test_px4_mission_mode_flies_from_item_0(px4) -> None:
    emu, gcs = px4
    assert _command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    nan = float('nan')
    emu.config.speed_up = 1.0  # a 2 s climb: a 1 Hz heartbeat shows AUTO.TAKEOFF
    takeoff = (0, 0, 0, nan, nan, nan, HOME.alt + 10.0)  # PX4: param7 AMSL
    assert _command(gcs, mavlink.MAV_CMD_NAV_TAKEOFF, *takeoff) == mavlink.MAV_RESULT_ACCEPTED
    modes = [mavutil.mode_string_v10(_heartbeat(gcs))]
    deadline = time.monotonic() + 10
    while not ('TAKEOFF' in modes and modes[-1] == 'LOITER') and time.monotonic() < deadline:
        modes.append(mavutil.mode_string_v10(_heartbeat(gcs)))
    assert 'TAKEOFF' in modes  # AUTO.TAKEOFF, then Hold at the take-off altitude
    assert emu.pos[2] == pytest.approx(10.0, abs=0.05)
    emu.config.speed_up = 10.0
    lat, lon = round(HOME.lat * 1e7) + 900, round(HOME.lon * 1e7)  # ~10 m north
    items = [(0, 16, lat, lon, 10.0), (1, 16, lat + 900, lon, 12.0)]
    gcs.mav.mission_count_send(gcs.target_system, gcs.target_component, len(items))
    for _ in items:
        req = gcs.recv_match(type='MISSION_REQUEST_INT', blocking=True, timeout=3)
        seq, cmd, x, y, z = items[req.seq]
        gcs.mav.mission_item_int_send(
            gcs.target_system, gcs.target_component, seq, 6, cmd, 0, 1, 0, 1, 0, nan, x, y, z
        )
    assert gcs.recv_match(type='MISSION_ACK', blocking=True, timeout=3).type == 0
    base, main, sub = mavutil.px4_map['MISSION']
    assert _command(gcs, mavlink.MAV_CMD_DO_SET_MODE, base, main, sub) == 0
    got: dict[str, list] = {}
    deadline = time.monotonic() + 15
    while 1 not in [m.seq for m in got.get('MISSION_ITEM_REACHED', [])]:
        assert time.monotonic() < deadline, got.get('MISSION_ITEM_REACHED')
        msg = gcs.recv_match(type=['MISSION_ITEM_REACHED', 'HEARTBEAT', 'MISSION_CURRENT'])
        if msg is not None:
            got.setdefault(msg.get_type(), []).append(msg)
        else:
            time.sleep(0.01)
    # item 0 is a waypoint on PX4, not home
    assert [m.seq for m in got['MISSION_ITEM_REACHED']] == [0, 1]
    assert _heartbeat(gcs).custom_mode == PX4_MISSION  # done: PX4 holds in AUTO.MISSION
    assert got['MISSION_CURRENT'][-1].total == 2  # PX4 counts every item
    gcs.mav.mission_request_int_send(gcs.target_system, gcs.target_component, 0)
    item0 = gcs.recv_match(type='MISSION_ITEM_INT', blocking=True, timeout=3)
    assert (item0.x, item0.frame) == (lat, 6)  # as sent, in the _INT frame


@pytest.mark.serial  # PX4 OFFBOARD stream and failsafe timings: the machine to itself
def test_px4_offboard_needs_a_stream_for_1_s_and_holds_when_it_stops(px4) -> None:
    emu, gcs = px4
    assert _command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert _command(gcs, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, HOME.alt + 5.0) == 0
    base, main, sub = mavutil.px4_map['OFFBOARD']
    # no setpoints yet: refused
    refused = _command(gcs, mavlink.MAV_CMD_DO_SET_MODE, base, main, sub)
    assert refused == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    # a 10 Hz stream for 0.4 s: still refused; 1.5 s more: accepted (1.5 s, not 0.6, so a
    # refusal's round trip slowed past the 0.5 s gap limit on a loaded machine, which restarts
    # the stream, still leaves more than 1 s of it)
    _setpoints(gcs, 0.4, 10.0, 20.0, 0.0, 5.0)
    assert _command(gcs, mavlink.MAV_CMD_DO_SET_MODE, base, main, sub) == refused
    _setpoints(gcs, 1.5, 10.0, 20.0, 0.0, 5.0)
    assert _command(gcs, mavlink.MAV_CMD_DO_SET_MODE, base, main, sub) == 0
    _setpoints(gcs, 0.3, 10.0, 20.0, 0.0, 5.0)
    assert _heartbeat(gcs).custom_mode == PX4_OFFBOARD
    assert emu.counters['offboard_refused'] == 2
    # the stream stops: after COM_OF_LOSS_T (1 s) the failsafe holds (COM_OBL_RC_ACT without RC)
    texts = []
    deadline = time.monotonic() + 5
    # (the refusals above said "...not possible: no offboard signal" too: wait for the failsafe's
    # own text, not a refusal's still queued on a loaded machine)
    failsafe = 'Failsafe activated: no offboard signal'
    while not any(failsafe in t for t in texts) and time.monotonic() < deadline:
        msg = gcs.recv_match(type='STATUSTEXT', blocking=True, timeout=0.5)
        if msg is not None:
            texts.append(msg.text)
    assert emu.mode == 5 and emu.counters['offboard_failsafes'] == 1  # LOITER: Hold
    assert any(failsafe in t for t in texts), texts
    _setpoints(gcs, 1.5, 1.0, 0.0, 0.0, 5.0)  # a 1 Hz stream is below PX4's 2 Hz: refused
    assert _command(gcs, mavlink.MAV_CMD_DO_SET_MODE, base, main, sub) == refused


@pytest.mark.parametrize('autopilot', ['ardupilot', 'px4'])
def test_malformed_commands_are_denied_and_the_vehicle_keeps_flying(autopilot: str) -> None:
    port = free_port()
    emu = VehicleEmulator(
        VehicleConfig(home=HOME, port=port, speed_up=10.0, ekf_delay_s=0.0, autopilot=autopilot)
    )
    emu.start()
    gcs = mavutil.mavlink_connection(f'udpout:127.0.0.1:{port}', source_system=255)
    try:
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert gcs.wait_heartbeat(timeout=5) is not None
        nan = float('nan')
        denied = _command(gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, nan, nan)  # mode number NaN
        assert denied == mavlink.MAV_RESULT_DENIED and emu.counters['malformed'] == 1
        # fmt: skip
        gcs.mav.set_position_target_global_int_send(
            0,
            1,
            1,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            0b110111111000,
            round(HOME.lat * 1e7),
            round(HOME.lon * 1e7),
            nan,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
        assert _command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0  # still answering
        assert all(math.isfinite(v) for v in emu.pos) and emu.setpoint is None
    finally:
        gcs.close()
        emu.close()
