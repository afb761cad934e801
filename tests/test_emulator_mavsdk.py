"""The built-in vehicle against a third-party MAVLink implementation: MAVSDK.

``tests/ros_scripts/mavsdk_interop.py`` flies ``vehicle_emulator`` (its own process) with MAVSDK
(PyPI ``mavsdk`` 4.x: MAVSDK's C++ core, no LUDO code on the ground side) inside a private
network namespace whose only interface is loopback: discovery, a refused arm while the
estimator aligns, telemetry, arm, take-off, goto, a MissionRaw upload/download/run and RTL. The
script prints what it observed as one JSON line; these tests check it, one aspect each. With
``--autopilot px4`` (the ``px4_flight`` fixture) the same script flies the PX4 personality the
PX4 way, on MAVSDK's defaults: telemetry unasked, take-off, goto, the Offboard plugin, a MissionRaw
mission from item 0 and land.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip('mavsdk', minversion='4.0')  # the native binding (3.x was the gRPC one)

pytestmark = pytest.mark.slow

SCRIPT = Path(__file__).parent / 'ros_scripts' / 'mavsdk_interop.py'
HOME = (28.22, 112.99, 45.0)  # the script's --home
EKF_DELAY_S = 5.0


def _loopback_only(command: list[str]) -> list[str]:
    """``command`` in a private network namespace whose only interface is loopback (MAVSDK's UDP
    socket is not bound to 127.0.0.1; tests may only listen there)."""
    wrapper = ['unshare', '-rn', 'sh', '-c', 'ip link set lo up && exec "$@"', 'sh']
    probe = subprocess.run([*wrapper, 'true'], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f'no private network namespace here ({probe.stderr.strip()[:200]})')
    return [*wrapper, *command]


def _fly(*extra: str) -> dict:
    command = [sys.executable, str(SCRIPT), '--speed-up', '5', '--ekf-delay', f'{EKF_DELAY_S:g}']
    command += list(extra)
    started = time.monotonic()
    proc = subprocess.run(
        _loopback_only([*command, '--timeout', '60']),
        capture_output=True,
        text=True,
        timeout=90,
    )
    lines = [line for line in proc.stdout.splitlines() if line.startswith('{')]
    assert lines, (
        f'no JSON line (exit {proc.returncode}): {proc.stdout[-2000:]}{proc.stderr[-2000:]}'
    )
    obs = json.loads(lines[-1])
    obs['wall_s'] = time.monotonic() - started
    obs['returncode'] = proc.returncode
    return obs


@pytest.fixture(scope='module')
def flight() -> dict:
    return _fly()


@pytest.fixture(scope='module')
def px4_flight() -> dict:
    return _fly('--autopilot', 'px4')


def _ok(obs: dict, step: str) -> None:
    assert step in obs['steps'], f'{step!r} not reached: {obs.get("error")}'


def test_scenario_ran_to_its_end_and_the_vehicle_stopped_cleanly(flight):
    assert flight['returncode'] == 0 and flight.get('completed'), flight.get('error')
    assert flight['wall_s'] < 60
    assert flight['mavsdk'].startswith('4.')
    assert flight['emulator_returncode'] == 0 and 'emulator_stderr' not in flight
    counters = flight['emulator_counters']
    assert counters['bad_data'] == 0 and counters['uploads'] == 1 and counters['arm_refused'] == 1


def test_mavsdk_discovers_an_ardupilot_multicopter(flight):
    _ok(flight, 'discover')
    assert flight['connected'] is True and flight['system_id'] == 1
    assert (flight['autopilot'], flight['vehicle']) == ('ARDUPILOT', 'MULTICOPTER')


def test_telemetry_at_home_at_the_rates_asked(flight):
    _ok(flight, 'telemetry')
    assert set(flight['rates'].values()) == {'SUCCESS'}
    start = flight['at_start']
    for got in (start['position'], start['home']):
        assert got[0] == pytest.approx(HOME[0], abs=1e-7)
        assert got[1] == pytest.approx(HOME[1], abs=1e-7)
        assert got[2] == pytest.approx(HOME[2], abs=0.01)
    assert start['relative_altitude_m'] == pytest.approx(0.0, abs=0.01)
    assert (start['flight_mode'], start['armed'], start['landed_state']) == (
        'STABILIZED',
        False,
        'ON_GROUND',
    )
    assert start['battery_percent'] == pytest.approx(90.0)
    assert flight['gps_when_armable'] == ['FIX_3D', 14]


def test_arming_is_refused_while_the_estimator_aligns_with_the_reason(flight):
    _ok(flight, 'prearm text')
    assert flight['early_arm_at_s'] < EKF_DELAY_S - 0.5  # else the test proves nothing
    assert flight['early_arm'] == 'FAILED'  # COMMAND_ACK MAV_RESULT_FAILED
    assert any(t.startswith('PreArm: EKF3 still aligning') for t in flight['status_texts'])
    assert flight['at_start']['armable'] is False
    _ok(flight, 'armable')


def test_arm_and_take_off_to_the_asked_altitude(flight):
    _ok(flight, 'take-off altitude')
    after = flight['after_takeoff']
    assert after['armed'] is True and after['in_air'] is True and after['landed_state'] == 'IN_AIR'
    assert after['rel_alt'] == pytest.approx(10.0, abs=0.3)
    assert after['flight_mode'] == 'OFFBOARD'  # MAVSDK's name for ArduPilot's GUIDED
    assert 'Arming motors' in flight['status_texts']


def test_goto_location_flies_there(flight):
    _ok(flight, 'goto reached')  # within 1 m of 30 m east, 15 m up
    assert flight['after_goto']['rel_alt'] == pytest.approx(15.0, abs=1.0)
    assert flight['after_goto']['flight_mode'] == 'OFFBOARD'


def test_mission_upload_download_and_run(flight):
    _ok(flight, 'mission finished')
    up, down = flight['mission_uploaded'], flight['mission_downloaded']
    assert len(down) == len(up) == 6
    # item 0 comes back as home; the rest as sent, in the frames ArduPilot answers with
    # (0 = GLOBAL, 3 = GLOBAL_RELATIVE_ALT, never their deprecated *_INT twins 5/6)
    for u, d in zip(up, down, strict=True):
        assert (d['seq'], d['command'], d['x'], d['y']) == (u['seq'], u['command'], u['x'], u['y'])
        assert d['frame'] == u['frame']
    assert (down[0]['x'], down[0]['y']) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7))
    assert flight['mission_progress'] == [5, 6]  # MAVSDK counts home in the total
    current = flight['seen']['mission_current']
    assert current == sorted(current) and current[-1] == 5
    after = flight['after_mission']
    assert after['flight_mode'] == 'MISSION' and after['at_last_waypoint'] is True


def test_return_to_launch_lands_and_disarms_at_home(flight):
    _ok(flight, 'on the ground')
    after = flight['after_rtl']
    assert after['armed'] is False and after['landed_state'] == 'ON_GROUND'
    assert after['rel_alt'] == pytest.approx(0.0, abs=0.5) and after['home_distance_m'] < 1.0
    assert flight['seen']['flight_mode'] == [
        'STABILIZED',
        'OFFBOARD',
        'MISSION',
        'RETURN_TO_LAUNCH',
    ]
    assert flight['seen']['armed'] == [False, True, False]
    assert flight['max_relative_altitude_m'] == pytest.approx(15.0, abs=0.5)


# --- PX4 personality, MAVSDK on its defaults ------------------------------------------------
def test_px4_scenario_ran_to_its_end_without_asking_for_any_rate(px4_flight):
    assert px4_flight['returncode'] == 0 and px4_flight.get('completed'), px4_flight.get('error')
    assert px4_flight['emulator_returncode'] == 0 and 'emulator_stderr' not in px4_flight
    assert 'rates' not in px4_flight  # nothing asked: PX4 streams unasked
    counters = px4_flight['emulator_counters']
    assert counters['bad_data'] == 0 and counters['uploads'] == 1
    assert counters['offboard_refused'] == 0 and counters['offboard_failsafes'] == 0


def test_px4_discovered_and_telemetry_at_home_on_defaults(px4_flight):
    _ok(px4_flight, 'telemetry')
    assert (px4_flight['autopilot'], px4_flight['vehicle']) == ('PX4', 'MULTICOPTER')
    start = px4_flight['at_start']
    for got in (start['position'], start['home']):
        assert got[0] == pytest.approx(HOME[0], abs=1e-7)
        assert got[1] == pytest.approx(HOME[1], abs=1e-7)
        assert got[2] == pytest.approx(HOME[2], abs=0.01)
    assert (start['flight_mode'], start['armed']) == ('HOLD', False)  # PX4 boots in Hold
    assert start['battery_percent'] == pytest.approx(90.0)  # BATTERY_STATUS, a default stream


def test_px4_takeoff_to_mis_takeoff_alt_then_goto_in_hold(px4_flight):
    _ok(px4_flight, 'goto reached')
    assert px4_flight['after_takeoff']['rel_alt'] == pytest.approx(10.0, abs=0.3)
    assert px4_flight['after_takeoff']['flight_mode'] == 'HOLD'  # AUTO.TAKEOFF, then Hold
    assert px4_flight['after_goto']['rel_alt'] == pytest.approx(15.0, abs=1.0)


def test_px4_offboard_plugin_starts_flies_and_stops_into_hold(px4_flight):
    _ok(px4_flight, 'hold after offboard')
    assert px4_flight['offboard_start'] == 'SUCCESS' and px4_flight['offboard_active'] is True
    assert px4_flight['after_offboard']['rel_alt'] == pytest.approx(15.0, abs=1.0)
    assert px4_flight['emulator_counters']['setpoints'] > 20  # MAVSDK's 20 Hz stream


def test_px4_mission_from_item_0_uploaded_downloaded_and_run_to_its_last_item(px4_flight):
    _ok(px4_flight, 'mission finished')
    up, down = px4_flight['mission_uploaded'], px4_flight['mission_downloaded']
    assert up == down and up[0]['command'] == 16  # item 0 is the first waypoint, kept as sent
    assert px4_flight['mission_progress'] == [len(up) - 1, len(up)]
    current = px4_flight['seen']['mission_current']
    assert current == sorted(current) and current[-1] == len(up) - 1
    after = px4_flight['after_mission']
    assert after['flight_mode'] == 'MISSION' and after['at_last_waypoint'] is True


def test_px4_land_lands_and_disarms(px4_flight):
    _ok(px4_flight, 'on the ground')
    assert px4_flight['after_land']['armed'] is False
    assert px4_flight['after_land']['rel_alt'] == pytest.approx(0.0, abs=0.3)
    assert px4_flight['seen']['flight_mode'] == [
        'HOLD',
        'TAKEOFF',
        'HOLD',
        'OFFBOARD',
        'HOLD',
        'MISSION',
        'LAND',
    ]
    assert px4_flight['seen']['armed'] == [False, True, False]
