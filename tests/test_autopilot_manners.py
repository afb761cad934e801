"""The built-in vehicle's autopilot manners, seen from plain pymavlink ground stations.

ArduPilot personality: silent until asked; the legacy REQUEST_DATA_STREAM exactly as MAVProxy
sends it (``set_stream_rates`` in mavproxy.py: MAV_DATA_STREAM_ALL at ``streamrate``, default 4,
start_stop 1, to the vehicle's ids; ``set streamrate 0`` sends the same with rate 0) and stream by
stream with start_stop 0 ending one. The vehicle runs in a thread with its own UDP socket on
127.0.0.1; only MAVLink bytes pass.
"""

from __future__ import annotations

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
    heard = _seen(gcs, 1.5)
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
    heard = _seen(gcs, 1.5)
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
    heard = _seen(gcs, 1.2)
    assert not (set(heard) & (wanted - {'SYS_STATUS'})), heard
    assert mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT not in emu.intervals


def test_streams_one_by_one_with_ardupilots_grouping_and_start_stop_0(ardupilot) -> None:
    emu, gcs = ardupilot
    ts, tc = gcs.target_system, gcs.target_component
    gcs.mav.request_data_stream_send(ts, tc, mavlink.MAV_DATA_STREAM_POSITION, 5, 1)
    heard = _seen(gcs, 1.2)
    assert POSITION <= set(heard) and 'ATTITUDE' not in heard and 'VFR_HUD' not in heard
    gcs.mav.request_data_stream_send(ts, tc, mavlink.MAV_DATA_STREAM_EXTRA1, 5, 1)
    gcs.mav.request_data_stream_send(ts, tc, mavlink.MAV_DATA_STREAM_EXTRA2, 5, 1)
    assert {'ATTITUDE', 'VFR_HUD'} | POSITION <= set(_seen(gcs, 1.2))
    # start_stop 0 ends POSITION only; a SET_MESSAGE_INTERVAL on its message restarts that one
    gcs.mav.request_data_stream_send(ts, tc, mavlink.MAV_DATA_STREAM_POSITION, 5, 0)
    _seen(gcs, 0.3)
    heard = _seen(gcs, 1.2)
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
    heard = _seen(gcs, 1.2)
    assert 'GLOBAL_POSITION_INT' in heard and 'LOCAL_POSITION_NED' not in heard
    # ids the vehicle has no stream for, and start_stop values other than 0/1, are ignored
    gcs.mav.request_data_stream_send(ts, tc, 99, 5, 1)
    gcs.mav.request_data_stream_send(ts, tc, mavlink.MAV_DATA_STREAM_POSITION, 5, 7)
    _seen(gcs, 0.3)
    assert mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED not in emu.intervals
    assert 99 not in emu.stream_rates
