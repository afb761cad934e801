"""The bridge core against the built-in vehicle
over real MAVLink 2 bytes on 127.0.0.1 (UDP and TCP).

The vehicle runs in a thread of this process with its own sockets; the bridge talks to it only
through pymavlink connection URLs, as it would to ArduPilot. Faults (junk bytes, lost, duplicated
and delayed MISSION_REQUESTs, NACKs, silence) are injected on the vehicle's side of the link.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Iterator

import pytest

from ludo_bridge.bridge import Bridge, BridgeConfig
from ludo_bridge.client import (
    CommandRejected,
    LinkError,
    MavlinkClient,
    MissionRejected,
    Timeouts,
    mavlink,
)
from ludo_bridge.emulator import Faults, VehicleConfig, VehicleEmulator, free_port
from ludo_bridge.mission import build_mission
from ludo_bridge.waypoint import Geofence, WaypointPlanner
from ludo_sim.geodesy import GeoOrigin
from ludo_sim.grid import PAPER_GRID

HOME = GeoOrigin(28.2311, 113.0045, 52.5)
FAST = Timeouts(
    connect_s=5.0,
    heartbeat_timeout_s=2.5,
    command_s=0.4,
    command_retries=3,
    mission_item_s=0.4,
    mission_retries=5,
    upload_attempts=3,
    arm_attempts=8,
    arm_backoff_s=0.2,
    arm_backoff_max_s=0.8,
)
GOALS = [PAPER_GRID.position(c) for c in [(5, 5, 0), (5, 7, 0), (5, 7, 1), (3, 7, 1)]]


@pytest.fixture
def rig() -> Iterator:
    """rig(tcp=..., faults=..., url_kind=...) -> (vehicle,
    client, bridge); all closed afterwards."""
    made: list = []

    def build(
        tcp: bool = False,
        faults: Faults | None = None,
        udpin: bool = False,
        fly_mode: str = 'mission',
        ekf_delay_s: float = 0.6,
        speed_up: float = 20.0,
        timeouts: Timeouts = FAST,
        logs: list | None = None,
        fence: Geofence = Geofence(),
        autopilot: str = 'ardupilot',
    ):
        port = free_port(tcp)
        peers = ()
        if udpin:
            gcs_port = free_port()
            peers = (('127.0.0.1', gcs_port),)
        emu = VehicleEmulator(
            VehicleConfig(
                home=HOME,
                port=port,
                tcp=tcp,
                speed_up=speed_up,
                ekf_delay_s=ekf_delay_s,
                peers=peers,
                autopilot=autopilot,
            ),
            faults,
        )
        made.append(emu)
        emu.start()
        url = (
            f'tcp:127.0.0.1:{port}'
            if tcp
            else (f'udpin:127.0.0.1:{gcs_port}' if udpin else f'udpout:127.0.0.1:{port}')
        )
        log = logs.append if logs is not None else (lambda text: None)
        client = MavlinkClient(url, timeouts, log=log)
        made.append(client)
        bridge = Bridge(
            client,
            WaypointPlanner(HOME),
            fence,
            BridgeConfig(fly_mode=fly_mode, reach_timeout_s=20.0),
            log=log,
        )
        return emu, client, bridge

    try:
        yield build
    finally:
        for thing in reversed(made):
            thing.close()


def _fly_all(bridge: Bridge, goals=GOALS) -> list:
    results = [bridge.fly_to(*g) for g in goals]
    assert all(r.reached for r in results), [r.reason for r in results]
    return results


def _at(bridge: Bridge, goal) -> bool:
    return math.dist(bridge.position_enu(), goal) < 1.0


@pytest.mark.parametrize('transport', ['udpout', 'udpin', 'tcp'])
def test_mission_mode_refused_arming_then_flight(rig, transport: str) -> None:
    logs: list[str] = []
    emu, client, bridge = rig(tcp=transport == 'tcp', udpin=transport == 'udpin', logs=logs)
    bridge.start()
    results = _fly_all(bridge)
    assert (
        emu.counters['arm_refused'] >= 1
        and client.counters['arm_refusals'] == emu.counters['arm_refused']
    )
    assert any('arming refused' in line and 'PreArm: EKF3 still aligning' in line for line in logs)
    assert _at(bridge, GOALS[-1]) and emu.armed and emu.mode == 3  # AUTO
    state = bridge.state(1)
    assert state.mode == 'mission' and state.mission_reached == state.mission_current >= 1
    wp = bridge.planner.waypoint(*GOALS[-1])
    assert state.heading_deg == pytest.approx(wp.heading_deg, abs=0.01)
    assert emu.heading == pytest.approx(wp.heading_deg) and emu.gimbal_pitch == pytest.approx(
        wp.gimbal_pitch_deg
    )
    assert emu.photos >= len(GOALS) - 1  # the last photo follows the hover, after "reached"
    assert all(r.upload_s is not None and r.upload_s < 2.0 for r in results)
    # the vehicle's own copy of the mission: item 0 reported as home (ArduPilot style),
    # the rest as sent
    items = client.download_mission()
    sent = build_mission([wp], bridge.planner.home).items
    assert (
        items[0].command == 16
        and items[0].x == pytest.approx(HOME.lat)
        and items[0].z == pytest.approx(HOME.alt)
    )
    assert [(i.command, round(i.x, 7), round(i.y, 7)) for i in items[1:]] == [
        (i.command, round(i.x, 7), round(i.y, 7)) for i in sent[1:]
    ]


def test_guided_mode_over_tcp(rig) -> None:
    emu, client, bridge = rig(tcp=True, fly_mode='guided')
    bridge.start()
    _fly_all(bridge)
    assert _at(bridge, GOALS[-1]) and emu.mode == 4  # GUIDED
    state = bridge.state(5)
    assert (state.mode, state.mission_count, state.mission_current, state.mission_reached) == (
        'guided',
        1,
        0,
        0,
    )
    assert emu.photos == len(GOALS) and not emu.mission


def test_telemetry_streams_only_when_asked(rig) -> None:
    emu, client, _ = rig()
    client.connect()
    client.sleep(1.2)
    assert client.tel.position_time is None  # no GLOBAL_POSITION_INT without SET_MESSAGE_INTERVAL
    client.request_interval(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 20.0)
    client.wait(lambda: client.tel.position_time is not None, 2.0, 'position')
    assert client.tel.lat == pytest.approx(HOME.lat, abs=1e-7)


def test_junk_bytes_duplicate_and_legacy_requests(rig) -> None:
    faults = Faults(junk_every=2, duplicate_requests=True, legacy_requests=True)
    emu, client, bridge = rig(faults=faults)
    bridge.start()
    _fly_all(bridge)
    assert client.counters['bad_data'] > 10 and emu.counters['junk_bytes'] > 0
    assert client.counters['duplicate_requests'] > 0
    assert emu.counters['uploads'] == len(GOALS)


def test_dropped_mission_request_is_recovered_by_retry(rig) -> None:
    faults = Faults(drop_requests={0, 3})
    emu, client, bridge = rig(faults=faults)
    bridge.start()
    result = bridge.fly_to(*GOALS[0])
    assert result.reached, result.reason
    assert emu.counters['requests_dropped'] == 2
    assert client.counters['mission_resends'] >= 2  # COUNT re-sent, then item 2 re-sent
    # recovered by the bridge, not by the vehicle
    assert result.upload_s < emu.config.request_timeout_s


def test_delayed_requests_and_a_nack_are_survived(rig) -> None:
    faults = Faults(request_delay_s=0.15, nack_uploads=1)
    emu, client, bridge = rig(faults=faults)
    bridge.start()
    result = bridge.fly_to(*GOALS[0])
    assert result.reached, result.reason
    assert emu.counters['uploads_nacked'] == 1 and client.counters['upload_retries'] == 1


def test_permanent_nack_fails_with_its_name(rig) -> None:
    emu, client, bridge = rig()
    client.connect()
    emu.config.max_items = 3
    wp = bridge.planner.waypoint(*GOALS[0])
    with pytest.raises(MissionRejected, match='MAV_MISSION_NO_SPACE'):
        client.upload_mission(build_mission([wp], bridge.planner.home).items)
    bridge.start()
    result = bridge.fly_to(*GOALS[0])
    assert not result.reached and 'MAV_MISSION_NO_SPACE' in result.reason


def test_arming_refused_for_good_names_the_reason(rig) -> None:
    timeouts = Timeouts(**{**FAST.__dict__, 'arm_attempts': 2})
    emu, client, bridge = rig(ekf_delay_s=60.0, timeouts=timeouts)
    bridge.start()
    with pytest.raises(CommandRejected) as info:
        client.arm()
    assert 'refused 2 times' in str(info.value) and any('PreArm' in r for r in info.value.reasons)
    result = bridge.fly_to(*GOALS[0])
    assert not result.reached and 'PreArm: EKF3 still aligning' in result.reason


def test_heartbeat_loss_holds_and_recovers(rig) -> None:
    logs: list[str] = []
    emu, client, bridge = rig(logs=logs)
    bridge.start()
    assert bridge.fly_to(*GOALS[0]).reached
    emu.config.speed_up = 1.0  # the next flight lasts longer than the heartbeat timeout
    emu.mute(4.0)
    far = bridge.fly_to(*GOALS[2])  # silence begins mid-flight: the goal stops with a named reason
    assert not far.reached and 'no heartbeat' in far.reason and 'holding' in far.reason
    refused = bridge.fly_to(*GOALS[1])  # while silent: nothing is sent
    assert not refused.reached and 'no heartbeat' in refused.reason
    assert bridge.state(1).mode == 'unknown'
    client.wait(lambda: client.link_ok, 8.0, 'link back', check_link=False)
    bridge.service(0.1)
    assert emu.mode == 5 and any('heartbeat back' in line for line in logs)  # held in LOITER first
    emu.config.speed_up = 20.0
    assert bridge.fly_to(*GOALS[1]).reached
    assert bridge.counters.link_refused == 2


def test_geofence_refuses_every_out_of_volume_goal_and_sends_nothing(rig) -> None:
    emu, client, bridge = rig()
    bridge.start()
    assert bridge.fly_to(*GOALS[0]).reached
    uploads, received = emu.counters['uploads'], len(emu.mission)
    rng = random.Random(9)
    (x0, x1), (y0, y1), (z0, z1) = bridge.fence.box()
    goals = []
    for _ in range(200):
        goal = [rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(z0, z1)]
        axis = rng.randrange(3)
        lo, hi = ((x0, x1), (y0, y1), (z0, z1))[axis]
        goal[axis] = rng.choice([lo - rng.uniform(0.01, 300), hi + rng.uniform(0.01, 300)])
        goals.append(goal)
    results = [bridge.fly_to(*g) for g in goals]
    # all of them (100 %)
    assert sum(not r.reached and r.reason.startswith('geofence') for r in results) == len(goals)
    assert bridge.counters.geofence_refused == len(goals)
    client.sleep(0.3)
    # nothing reached the vehicle
    assert emu.counters['uploads'] == uploads and len(emu.mission) == received
    assert _at(bridge, GOALS[0])


@pytest.mark.parametrize('autopilot', ['ardupilot', 'px4'])
def test_signed_link_flies_and_an_unsigned_ground_station_is_ignored(
    rig, tmp_path, autopilot: str
) -> None:
    from ludo_bridge.client import ProtocolTimeout, read_signing_key

    key_file = tmp_path / 'link.key'
    key_file.write_text('ludo bench passphrase\n')
    key = read_signing_key(key_file)
    assert len(key) == 32
    port = free_port()
    emu = VehicleEmulator(
        VehicleConfig(
            home=HOME,
            port=port,
            speed_up=20.0,
            ekf_delay_s=0.0,
            signing_key=key,
            autopilot=autopilot,
        )
    )
    signed = MavlinkClient(f'udpout:127.0.0.1:{port}', FAST, signing_key=key)
    unsigned = MavlinkClient(f'udpout:127.0.0.1:{port}', FAST)
    try:
        emu.start()
        fly_mode = 'guided' if autopilot == 'px4' else 'mission'  # PX4: signed OFFBOARD setpoints
        bridge = Bridge(
            signed,
            WaypointPlanner(HOME),
            Geofence(),
            BridgeConfig(fly_mode=fly_mode, reach_timeout_s=20.0),
        )
        bridge.start()
        assert bridge.fly_to(*GOALS[0]).reached
        assert (emu.mode == 101) == (autopilot == 'px4')  # OFFBOARD on PX4
        unsigned.connect()  # it hears the (signed) heartbeats ...
        with pytest.raises(ProtocolTimeout, match='no COMMAND_ACK'):
            unsigned.command(
                mavlink.MAV_CMD_REQUEST_MESSAGE, [mavlink.MAVLINK_MSG_ID_HOME_POSITION]
            )
        assert emu.counters['bad_data'] > 0  # ... but its commands are refused by the vehicle
    finally:
        unsigned.close()
        signed.close()
        emu.close()


def test_lost_command_acks_are_retried_and_not_executed_twice(rig) -> None:
    emu, client, bridge = rig(faults=Faults(drop_command_acks=4), ekf_delay_s=0.0)
    bridge.start()  # SET_MESSAGE_INTERVAL x2 and REQUEST_MESSAGE lose their ACKs
    result = bridge.fly_to(*GOALS[0])  # ... and so does one more command (set mode)
    assert result.reached, result.reason
    assert emu.counters['acks_dropped'] == 4 and client.counters['command_retries'] == 4


def test_vehicle_serve_cli_answers_a_ground_station() -> None:
    import subprocess
    import sys
    from pathlib import Path

    port = free_port(tcp=True)
    proc = subprocess.Popen(
        [
            str(Path(sys.executable).with_name('ludo')),
            'vehicle',
            'serve',
            '--port',
            str(port),
            '--tcp',
            '--speed-up',
            '20',
            '--ekf-delay',
            '0',
            '--duration',
            '20',
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    client = None
    try:
        line = proc.stdout.readline()
        assert f'listening on tcp 127.0.0.1:{port}' in line, line + proc.stderr.read()
        client = MavlinkClient(f'tcp:127.0.0.1:{port}', FAST)
        bridge = Bridge(
            client,
            WaypointPlanner(GeoOrigin(28.22, 112.99, 45.0)),
            Geofence(),
            BridgeConfig(fly_mode='guided', reach_timeout_s=20.0),
        )
        bridge.start()
        assert bridge.fly_to(*GOALS[0]).reached
    finally:
        if client is not None:
            client.close()
        proc.terminate()
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and 'stopped' in out, err


def test_parameters_download_and_set(rig) -> None:
    emu, client, _ = rig()
    client.connect()
    got: dict[str, float] = {}
    conn = client.conn
    conn.mav.param_request_list_send(client.target_system, client.target_component)
    deadline = time.monotonic() + 3.0
    count = None
    while time.monotonic() < deadline and (count is None or len(got) < count):
        msg = conn.recv_match(type='PARAM_VALUE', blocking=True, timeout=0.2)
        if msg is not None:
            got[msg.param_id] = msg.param_value
            count = msg.param_count
    assert count == len(got) == 5 and got['WPNAV_SPEED'] == 1000.0 and got['SIM_SPEEDUP'] == 20.0
    conn.mav.param_set_send(
        client.target_system,
        client.target_component,
        b'WPNAV_SPEED',
        600.0,
        mavlink.MAV_PARAM_TYPE_REAL32,
    )
    echo = conn.recv_match(type='PARAM_VALUE', blocking=True, timeout=2.0)
    assert echo is not None and echo.param_id == 'WPNAV_SPEED' and echo.param_value == 600.0
    assert emu.speed == 6.0


def test_a_mavproxy_style_ground_station_flies_our_wpl_export(rig, tmp_path) -> None:
    """pymavlink's mavwp (MAVProxy's waypoint loader) reads the exported WPL; a plain mavutil
    ground station (legacy MISSION_ITEM, none of our client code) uploads it, arms, takes off and
    flies it in AUTO: every viewpoint is reached and photographed."""
    from pymavlink import mavutil, mavwp

    from ludo_bridge.exports import export_bytes

    emu, _client, _ = rig(ekf_delay_s=0.0)
    emu.config.speed_up = 40.0
    cells = [(5, 5, 0), (5, 6, 0), (6, 6, 1)]
    planner = WaypointPlanner(HOME)
    wps = [planner.waypoint_of_cell(c) for c in cells]
    path = tmp_path / 'ep.waypoints'
    path.write_bytes(export_bytes('wpl', wps, planner.home))
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == loader.count() > len(cells) * 5
    gcs = mavutil.mavlink_connection(f'udpout:127.0.0.1:{emu.port}', source_system=254)
    try:
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert gcs.wait_heartbeat(timeout=5) is not None
        ts, tc = gcs.target_system, gcs.target_component
        gcs.mav.mission_count_send(ts, tc, loader.count())
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            msg = gcs.recv_match(
                type=['MISSION_REQUEST', 'MISSION_REQUEST_INT', 'MISSION_ACK'],
                blocking=True,
                timeout=1,
            )
            if msg is None:
                continue
            if msg.get_type() == 'MISSION_ACK':
                assert msg.type == mavlink.MAV_MISSION_ACCEPTED
                break
            item = loader.wp(msg.seq)
            item.target_system, item.target_component = ts, tc
            gcs.mav.send(item)
        else:
            raise AssertionError('upload did not finish')
        gcs.set_mode_apm('GUIDED')
        gcs.arducopter_arm()
        assert gcs.recv_match(type='COMMAND_ACK', blocking=True, timeout=3) is not None
        gcs.mav.command_long_send(ts, tc, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 20)
        gcs.set_mode_apm('AUTO')
        last = max(i for i, it in enumerate(loader.wpoints) if it.command == 16 and i > 0)
        reached = set()
        deadline = time.monotonic() + 30
        while last not in reached and time.monotonic() < deadline:
            msg = gcs.recv_match(type='MISSION_ITEM_REACHED', blocking=True, timeout=1)
            if msg is not None:
                reached.add(msg.seq)
        assert last in reached, f'reached {sorted(reached)}, last waypoint item {last}'
        nav = [i for i, it in enumerate(loader.wpoints) if it.command == 16 and i > 0]
        assert len(nav) == len(cells) and set(nav) <= set(emu.reached)
        assert emu.photos >= len(cells) - 1  # the last photo follows the last hover
    finally:
        gcs.close()


def test_a_peer_that_asks_for_item_0_forever_is_given_up_on_with_a_named_reason() -> None:
    """A misbehaving vehicle (raw socket + pymavlink encoder) answers every message with a request
    for item 0: the upload ends by its overall budget, not never."""
    import socket
    import threading

    from pymavlink.dialects.v20 import ardupilotmega as dialect

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(('127.0.0.1', 0))
    sock.settimeout(0.05)
    stop = threading.Event()

    class Sink:
        data = b''

        def write(self, data):
            Sink.data = bytes(data)

    enc = dialect.MAVLink(Sink(), 1, 1)
    parser = dialect.MAVLink(None, 1, 1)

    def vehicle() -> None:
        peer, next_hb = None, 0.0
        while not stop.is_set():
            try:
                data, peer = sock.recvfrom(4096)
                msgs = parser.parse_buffer(data) or []
            except socket.timeout:
                msgs = []
            if peer is None:
                continue
            out = []
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 0.5
                out.append(
                    enc.heartbeat_encode(
                        dialect.MAV_TYPE_QUADROTOR,
                        dialect.MAV_AUTOPILOT_ARDUPILOTMEGA,
                        dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                        4,
                        3,
                    )
                )
            if any(m.get_type() in ('MISSION_COUNT', 'MISSION_ITEM_INT') for m in msgs):
                out.append(enc.mission_request_int_encode(255, 190, 0))
            for m in out:
                enc.send(m)
                sock.sendto(Sink.data, peer)

    thread = threading.Thread(target=vehicle, daemon=True)
    thread.start()
    timeouts = Timeouts(**{**FAST.__dict__, 'mission_item_s': 0.1, 'mission_retries': 1})
    client = MavlinkClient(f'udpout:127.0.0.1:{sock.getsockname()[1]}', timeouts)
    try:
        client.connect()
        wp = WaypointPlanner(HOME).waypoint(*GOALS[0])
        t0 = time.monotonic()
        with pytest.raises(LinkError, match='not transferred within'):
            client.upload_mission(build_mission([wp], (HOME.lat, HOME.lon, HOME.alt)).items)
        assert time.monotonic() - t0 < 10.0 and client.counters['duplicate_requests'] > 10
    finally:
        client.close()
        stop.set()
        thread.join(timeout=2)
        sock.close()


def test_lost_mission_item_reached_is_covered_by_mission_current(rig) -> None:
    emu, client, bridge = rig(faults=Faults(drop_reached=10))
    bridge.start()
    t0 = time.monotonic()
    _fly_all(bridge, GOALS[:3])
    assert emu.faults.drop_reached == 10 - 3  # every waypoint's MISSION_ITEM_REACHED was lost
    assert not client.tel.reached and time.monotonic() - t0 < 15.0


# --- PX4: the same bridge, the autopilot read from the HEARTBEAT --------------------------------
def test_px4_mission_mode_starts_past_the_home_item(rig) -> None:
    logs: list[str] = []
    emu, client, bridge = rig(autopilot='px4', logs=logs)
    bridge.start()
    assert bridge.modes.auto == 'MISSION' and any('MAV_AUTOPILOT_PX4' in line for line in logs)
    _fly_all(bridge)
    assert _at(bridge, GOALS[-1]) and emu.mode == 3  # AUTO.MISSION
    assert 0 not in emu.reached  # item 0 (home, on the ground) was never flown
    state = bridge.state(1)
    assert state.mode == 'mission' and state.mission_reached == state.mission_current >= 1


@pytest.mark.serial  # PX4 OFFBOARD stream and failsafe timings: the machine to itself
def test_px4_guided_flies_offboard_and_holds_on_exit(rig) -> None:
    emu, client, bridge = rig(autopilot='px4', fly_mode='guided')
    bridge.start()
    _fly_all(bridge)
    assert _at(bridge, GOALS[-1]) and emu.mode == 101  # OFFBOARD
    assert emu.counters['offboard_refused'] == 0  # streamed long enough before the switch
    assert emu.counters['offboard_failsafes'] == 0 and emu.photos == len(GOALS)
    state = bridge.state(1)
    assert (state.mode, state.mission_reached) == ('guided', 0)
    sent = client.counters['setpoints']
    assert sent > 0 and emu.counters['setpoints'] >= sent - 2
    bridge.close()  # hold on exit, then the stream stops
    emu.step(0.0)
    assert emu.mode == 5 and emu.counters['offboard_failsafes'] == 0  # Hold, not a failsafe


def test_px4_offboard_refused_is_a_named_error(rig, monkeypatch) -> None:
    import ludo_bridge.bridge as bridge_module

    monkeypatch.setattr(bridge_module, 'OFFBOARD_LEAD_S', 0.3)  # twice: still under PX4's 1 s
    emu, client, bridge = rig(autopilot='px4', fly_mode='guided')
    bridge.start()
    result = bridge.fly_to(*GOALS[0])
    assert not result.reached and 'OFFBOARD refused 2 times' in result.reason
    assert 'MAV_RESULT_TEMPORARILY_REJECTED' in result.reason and 'holding' in result.reason
    assert not client.streaming and emu.counters['offboard_refused'] == 2
    assert emu.mode == 5  # still holding where it took off


@pytest.mark.serial  # PX4 OFFBOARD stream and failsafe timings: the machine to itself
def test_px4_setpoint_stream_lost_mid_goal_fails_it_by_name_then_recovers(rig) -> None:
    import threading

    emu, client, bridge = rig(autopilot='px4', fly_mode='guided')
    bridge.start()
    assert bridge.fly_to(*GOALS[0]).reached
    emu.config.speed_up = 1.0  # the next flight lasts longer than COM_OF_LOSS_T
    # the stream stalls (as a frozen ground station would) while the next goal is flown
    threading.Timer(0.5, lambda: client.stream(None)).start()
    result = bridge.fly_to(*GOALS[2])  # 30 m up at 5 m/s: long enough
    assert not result.reached and 'OFFBOARD ended by the vehicle (now LOITER)' in result.reason
    assert emu.counters['offboard_failsafes'] == 1 and emu.mode == 5  # Hold
    emu.config.speed_up = 20.0
    assert bridge.fly_to(*GOALS[1]).reached  # streams again, OFFBOARD again
