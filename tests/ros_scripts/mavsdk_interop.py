"""A third-party ground station flies the built-in vehicle: MAVSDK against ``vehicle_emulator``.

MAVSDK here is PyPI ``mavsdk`` 4.x: MAVSDK's C++ core through its C API (no ``mavsdk_server``,
no gRPC). No LUDO import: the vehicle is the installed console script in its own process, so
only MAVLink bytes pass between the two.

Starts ``vehicle_emulator --port 0`` (127.0.0.1, UDP; it answers whoever sends it MAVLink),
connects MAVSDK with ``udpout://127.0.0.1:PORT`` and runs the ArduPilot user's path:
discovery, a refused arm while the estimator aligns (and its STATUSTEXT), telemetry rates
(``set_rate_*``: the vehicle streams only what is asked, as ArduPilot with SRx = 0), telemetry
at home, arm, take-off, ``goto_location``, a MissionRaw upload (item 0 = home, ArduPilot style),
download, start and end, and RTL to a landed, disarmed vehicle. Every wait has a timeout.

``--autopilot px4`` runs the PX4 user's path against ``vehicle_emulator --autopilot px4``
instead, on MAVSDK's defaults (no rate requested: PX4 streams its telemetry unasked): discovery,
telemetry, arm, ``set_takeoff_altitude`` (the MIS_TAKEOFF_ALT parameter) and ``takeoff``,
``goto_location``, the Offboard plugin (``set_position_ned`` first, as its docs ask; MAVSDK
streams it at 20 Hz; ``start`` after PX4's second of setpoints; ``stop`` into Hold), a
MissionRaw upload from item 0 (PX4 keeps no home item), download, start, progress to the last
item, and ``land`` to a landed, disarmed vehicle.

Prints one JSON line of what it observed; exit 0 when every step ran, 1 when one failed (then
the JSON has "error" and the observations up to there). Run it in a loopback-only network
namespace: MAVSDK's UDP socket is not bound to 127.0.0.1.
"""

from __future__ import annotations

import argparse
import ast
import asyncio
import json
import math
import signal
import sys
import time
from pathlib import Path

from mavsdk import __version__ as mavsdk_version
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mission_raw import MissionItem

HOME = (28.22, 112.99, 45.0)
EARTH_R = 6378137.0  # WGS-84 equatorial radius: local offsets, metres <-> degrees (a few metres)
TAKEOFF_M = 10.0
GOTO_EN = (30.0, 0.0, 15.0)  # east, north, relative altitude (m)
WAYPOINTS_EN = ((0.0, 40.0, 15.0), (-20.0, 0.0, 15.0))
WAYPOINT_HOLD_S = 1.0
OFFBOARD_NED = (20.0, 10.0, -15.0)  # north, east, down from home (m)
OFFBOARD_WARMUP_S = 1.5  # MAVSDK streams the setpoint meanwhile; PX4 wants >= 1 s of it


class StepFailed(Exception):
    pass


def offset(east: float, north: float) -> tuple[float, float]:
    lat0, lon0, _ = HOME
    lat = lat0 + math.degrees(north / EARTH_R)
    lon = lon0 + math.degrees(east / (EARTH_R * math.cos(math.radians(lat0))))
    return lat, lon


def distance_m(lat: float, lon: float, lat2: float, lon2: float) -> float:
    north = math.radians(lat2 - lat) * EARTH_R
    east = math.radians(lon2 - lon) * EARTH_R * math.cos(math.radians(lat))
    return math.hypot(north, east)


def mission_items() -> list[MissionItem]:
    """Home (item 0, as ArduPilot keeps it), DO_CHANGE_SPEED + NAV_WAYPOINT (with a hold) per
    waypoint, and one IMAGE_START_CAPTURE at the end."""

    def item(seq, frame, command, p=(0.0, 0.0, 0.0, 0.0), x=0, y=0, z=0.0):
        # current = 1 on item 0 only (MAVSDK refuses a plan without exactly one current item)
        return MissionItem(seq, frame, command, int(seq == 0), 1, *p, x, y, z, 0)

    lat0, lon0, alt0 = HOME
    items = [item(0, 0, 16, x=round(lat0 * 1e7), y=round(lon0 * 1e7), z=alt0)]  # GLOBAL, AMSL
    for east, north, up in WAYPOINTS_EN:
        lat, lon = offset(east, north)
        items.append(item(len(items), 2, 178, (1.0, 8.0, -1.0, 0.0)))  # DO_CHANGE_SPEED 8 m/s
        hold = (WAYPOINT_HOLD_S, 1.0, 0.0, math.nan)  # hold, acceptance radius, pass, yaw
        # NAV_WAYPOINT, GLOBAL_RELATIVE_ALT (the frame QGroundControl and MAVSDK use)
        items.append(item(len(items), 3, 16, hold, round(lat * 1e7), round(lon * 1e7), up))
    items.append(item(len(items), 2, 2000, (0.0, 0.0, 1.0, 0.0)))  # IMAGE_START_CAPTURE, 1 image
    return items


def px4_mission_items() -> list[MissionItem]:
    """PX4 style, as QGroundControl plans it for PX4: the first waypoint is item 0 (no home
    item), GLOBAL_RELATIVE_ALT_INT (6), a speed change, a hold, a camera item at the end."""

    def item(seq, frame, command, p=(0.0, 0.0, 0.0, 0.0), x=0, y=0, z=0.0):
        return MissionItem(seq, frame, command, int(seq == 0), 1, *p, x, y, z, 0)

    items = []
    for east, north, up in WAYPOINTS_EN:
        lat, lon = offset(east, north)
        hold = (WAYPOINT_HOLD_S, 1.0, 0.0, math.nan)
        items.append(item(len(items), 6, 16, hold, round(lat * 1e7), round(lon * 1e7), up))
        items.append(item(len(items), 2, 178, (1.0, 8.0, -1.0, 0.0)))
    items[-1] = item(len(items) - 1, 2, 2000, (0.0, 0.0, 1.0, 0.0))  # IMAGE_START_CAPTURE
    return items


def describe(it: MissionItem) -> dict:
    return {'seq': it.seq, 'frame': it.frame, 'command': it.command, 'x': it.x, 'y': it.y}


class Scenario:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.obs: dict = {'mavsdk': mavsdk_version, 'steps': []}
        self.latest: dict = {}
        self.seen: dict[str, list] = {'flight_mode': [], 'armed': [], 'mission_current': []}
        self.status_texts: list[str] = []
        self.max_rel_alt = 0.0
        self.t0 = 0.0

    # --- helpers --------------------------------------------------------------------------
    async def step(self, name: str, coro, timeout: float = 10.0):
        try:
            result = await asyncio.wait_for(coro, timeout)
        except TimeoutError:
            raise StepFailed(f'{name}: no answer within {timeout:g} s') from None
        self.obs['steps'].append(name)
        return result

    async def until(self, name: str, predicate, timeout: float) -> float:
        """Wait for predicate() (plain or a coroutine function); the wall seconds it took."""
        start = time.monotonic()
        while not (await predicate() if asyncio.iscoroutinefunction(predicate) else predicate()):
            if time.monotonic() - start > timeout:
                raise StepFailed(f'{name}: not within {timeout:g} s (latest {self.snapshot()})')
            await asyncio.sleep(0.02)
        self.obs['steps'].append(name)
        return round(time.monotonic() - start, 3)

    def snapshot(self) -> dict:
        pos = self.latest.get('position')
        return {
            'rel_alt': None if pos is None else round(pos.relative_altitude_m, 2),
            'flight_mode': self.latest.get('flight_mode'),
            'armed': self.latest.get('armed'),
            'landed_state': self.latest.get('landed_state'),
        }

    def _record(self, key: str, value) -> None:
        self.latest[key] = value
        if key == 'position' and math.isfinite(value.relative_altitude_m):
            self.max_rel_alt = max(self.max_rel_alt, value.relative_altitude_m)
        if key == 'status_text':
            self.status_texts.append(value.text)
        history = self.seen.get(key)
        if history is not None and (not history or history[-1] != value):
            history.append(value)

    async def _collect(self, key: str, agen, convert=lambda v: v) -> None:
        async for value in agen:
            self._record(key, convert(value))

    def here(self) -> tuple[float, float, float]:
        pos = self.latest['position']
        return pos.latitude_deg, pos.longitude_deg, pos.relative_altitude_m

    def near(self, east: float, north: float, up: float, tol: float = 1.0) -> bool:
        if 'position' not in self.latest:
            return False
        lat, lon, alt = self.here()
        return distance_m(lat, lon, *offset(east, north)) < tol and abs(alt - up) < tol

    # --- the scenario ---------------------------------------------------------------------
    async def run(self, port: int) -> None:
        """Connect, discover, subscribe to telemetry,
        then ``fly``; observations kept on failure."""
        obs = self.obs
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        mavsdk = Mavsdk(config)
        self.tasks: list[asyncio.Task] = []
        try:
            await self.step('connect', mavsdk.add_any_connection(f'udpout://127.0.0.1:{port}'))
            system = await self.step('discover', mavsdk.first_autopilot(timeout_s=10.0), 12.0)
            if system is None:
                raise StepFailed('discover: no autopilot within 10 s')
            obs['discovered_s'] = round(time.monotonic() - self.t0, 2)
            obs['connected'] = await system.is_connected()
            obs['system_id'] = await system.get_system_id()
            obs['autopilot'] = (await system.autopilot_type()).name
            obs['vehicle'] = (await system.vehicle_type()).name
            tel, mission = TelemetryAsync(system), MissionRawAsync(system)
            self.tasks = [
                asyncio.create_task(self._collect('status_text', tel.subscribe_status_text())),
                asyncio.create_task(self._collect('armed', tel.subscribe_armed())),
                asyncio.create_task(
                    self._collect('flight_mode', tel.subscribe_flight_mode(), lambda m: m.name)
                ),
                asyncio.create_task(
                    self._collect('landed_state', tel.subscribe_landed_state(), lambda s: s.name)
                ),
                asyncio.create_task(self._collect('in_air', tel.subscribe_in_air())),
                asyncio.create_task(self._collect('health', tel.subscribe_health())),
                asyncio.create_task(self._collect('position', tel.subscribe_position())),
                asyncio.create_task(self._collect('home', tel.subscribe_home())),
                asyncio.create_task(self._collect('gps_info', tel.subscribe_gps_info())),
                asyncio.create_task(
                    self._collect(
                        'mission_current',
                        mission.subscribe_mission_progress(),
                        lambda p: p.current,
                    )
                ),
            ]
            await self.fly(system, tel, mission)
            obs['completed'] = True
        finally:
            for task in self.tasks:
                task.cancel()
            await asyncio.gather(*self.tasks, return_exceptions=True)
            obs['max_relative_altitude_m'] = round(self.max_rel_alt, 3)
            obs['status_texts'] = self.status_texts
            obs['seen'] = self.seen
            mavsdk.destroy()

    async def fly_mission(self, mission, items: list[MissionItem]) -> None:
        """MissionRaw: upload, download, start, until finished; the progress at the end."""
        obs = self.obs
        await self.step('upload_mission', mission.upload_mission(items), 20.0)
        down = await self.step('download_mission', mission.download_mission(), 20.0)
        obs['mission_uploaded'] = [describe(i) for i in items]
        obs['mission_downloaded'] = [describe(i) for i in down]
        await self.step('start_mission', mission.start_mission())
        obs['mission_s'] = await self.until('mission finished', mission.is_mission_finished, 30.0)
        progress = await self.step('mission_progress', mission.mission_progress())
        obs['mission_progress'] = [progress.current, progress.total]
        obs['after_mission'] = {
            **self.snapshot(),
            'at_last_waypoint': self.near(*WAYPOINTS_EN[-1]),
        }

    async def arm_and_take_off(self, action) -> None:
        await self.step('arm', action.arm())
        await self.until('armed', lambda: self.latest.get('armed') is True, 5.0)
        await self.step('set_takeoff_altitude', action.set_takeoff_altitude(TAKEOFF_M))
        await self.step('takeoff', action.takeoff())
        self.obs['takeoff_s'] = await self.until(
            'take-off altitude', lambda: self.near(0.0, 0.0, TAKEOFF_M, 0.3), 20.0
        )

    async def fly_goto(self, action) -> None:
        """goto_location (AMSL altitude): MAV_CMD_DO_REPOSITION."""
        lat, lon = offset(GOTO_EN[0], GOTO_EN[1])
        await self.step(
            'goto_location', action.goto_location(lat, lon, HOME[2] + GOTO_EN[2], 90.0)
        )
        self.obs['goto_s'] = await self.until('goto reached', lambda: self.near(*GOTO_EN), 20.0)
        self.obs['after_goto'] = self.snapshot()

    async def fly(self, system, tel, mission) -> None:
        """The ArduPilot user's path."""
        obs = self.obs
        action = ActionAsync(system)
        # 1. arming while the estimator aligns: refused, with the reason as STATUSTEXT
        obs['early_arm_at_s'] = round(time.monotonic() - self.t0, 2)
        try:
            await self.step('early arm', action.arm())
            obs['early_arm'] = 'SUCCESS'
        except ActionError as exc:
            obs['early_arm'] = exc.result.name
        await self.until('prearm text', lambda: any('PreArm' in t for t in self.status_texts), 5.0)

        # 2. telemetry at the rates asked (the vehicle streams nothing unasked)
        rates = {}
        for name in ('position', 'home', 'in_air', 'gps_info'):
            await self.step(f'set_rate_{name}', getattr(tel, f'set_rate_{name}')(10.0))
            rates[name] = 'SUCCESS'
        obs['rates'] = rates
        wanted = {'position', 'home', 'gps_info', 'health', 'armed', 'flight_mode'}
        await self.until('telemetry', lambda: wanted <= self.latest.keys(), 10.0)
        pos, home, gps = self.latest['position'], self.latest['home'], self.latest['gps_info']
        obs['at_start'] = {
            'position': [pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m],
            'relative_altitude_m': pos.relative_altitude_m,
            'home': [home.latitude_deg, home.longitude_deg, home.absolute_altitude_m],
            'gps': [gps.fix_type.name, gps.num_satellites],
            'battery_percent': (await tel.battery()).remaining_percent,
            **self.snapshot(),
            'armable': self.latest['health'].is_armable,
        }

        # 3. once the estimator is ready: arm, take off
        obs['armable_after_s'] = await self.until(
            'armable', lambda: self.latest['health'].is_armable, self.args.ekf_delay + 10.0
        )
        # GPS_RAW_INT reports the fix with the estimator (a moment after SYS_STATUS)
        await self.until('gps fix', lambda: self.latest['gps_info'].fix_type.name == 'FIX_3D', 3.0)
        gps = self.latest['gps_info']
        obs['gps_when_armable'] = [gps.fix_type.name, gps.num_satellites]
        await self.arm_and_take_off(action)
        obs['after_takeoff'] = {**self.snapshot(), 'in_air': self.latest.get('in_air')}

        # 4. goto_location (AMSL altitude): MAV_CMD_DO_REPOSITION
        await self.fly_goto(action)

        # 5. a mission: upload, download (home as item 0), start, end
        await self.fly_mission(mission, mission_items())

        # 6. return to launch: home, landed, disarmed
        await self.step('return_to_launch', action.return_to_launch())
        obs['rtl_s'] = await self.until(
            'landed and disarmed',
            lambda: self.latest.get('armed') is False and self.near(0.0, 0.0, 0.0, 0.3),
            30.0,
        )
        await self.until(
            'on the ground', lambda: self.latest.get('landed_state') == 'ON_GROUND', 5.0
        )
        lat, lon, alt = self.here()
        obs['after_rtl'] = {
            **self.snapshot(),
            'home_distance_m': distance_m(lat, lon, HOME[0], HOME[1]),
        }


class Px4Scenario(Scenario):
    """The PX4 user's path: MAVSDK's defaults, no rate asked."""

    async def fly(self, system, tel, mission) -> None:
        obs = self.obs
        action, offboard = ActionAsync(system), OffboardAsync(system)
        # 1. telemetry on MAVSDK's defaults: nothing asked, PX4 streams it
        wanted = {'position', 'home', 'gps_info', 'health', 'armed', 'flight_mode'}
        await self.until('telemetry', lambda: wanted <= self.latest.keys(), 10.0)
        pos, home = self.latest['position'], self.latest['home']
        obs['at_start'] = {
            'position': [pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m],
            'relative_altitude_m': pos.relative_altitude_m,
            'home': [home.latitude_deg, home.longitude_deg, home.absolute_altitude_m],
            'battery_percent': (await tel.battery()).remaining_percent,
            **self.snapshot(),
        }

        # 2. arm, take off to the altitude set as MIS_TAKEOFF_ALT
        await self.until(
            'armable', lambda: self.latest['health'].is_armable, self.args.ekf_delay + 10.0
        )
        await self.arm_and_take_off(action)
        await self.until('hold', lambda: self.latest.get('flight_mode') == 'HOLD', 5.0)
        obs['after_takeoff'] = {**self.snapshot(), 'in_air': self.latest.get('in_air')}

        # 3. goto_location (AMSL altitude): DO_REPOSITION, flown in Hold
        await self.fly_goto(action)

        # 4. Offboard: a setpoint first (MAVSDK streams it), then start, fly, stop (Hold)
        north, east, down = OFFBOARD_NED
        # fmt: skip
        await self.step(
            'set_position_ned',
            offboard.set_position_ned(PositionNedYaw(north, east, down, 0.0)),
        )
        await asyncio.sleep(OFFBOARD_WARMUP_S)
        try:
            await self.step('offboard start', offboard.start())
            obs['offboard_start'] = 'SUCCESS'
        except OffboardError as exc:
            obs['offboard_start'] = exc.result.name
            raise StepFailed(f'offboard start: {exc.result.name}') from None
        obs['offboard_active'] = await offboard.is_active()
        await self.until(
            'offboard mode', lambda: self.latest.get('flight_mode') == 'OFFBOARD', 5.0
        )
        obs['offboard_s'] = await self.until(
            'offboard reached', lambda: self.near(east, north, -down), 20.0
        )
        await self.step('offboard stop', offboard.stop())
        await self.until(
            'hold after offboard', lambda: self.latest.get('flight_mode') == 'HOLD', 5.0
        )
        obs['after_offboard'] = self.snapshot()

        # 5. a mission from item 0: upload, download, start, progress to the last item
        await self.fly_mission(mission, px4_mission_items())

        # 6. land: landed, disarmed
        await self.step('land', action.land())
        obs['land_s'] = await self.until(
            'landed and disarmed',
            lambda: (
                self.latest.get('armed') is False
                and self.latest.get('position') is not None
                and self.latest['position'].relative_altitude_m < 0.3
            ),
            40.0,
        )
        await self.until(
            'on the ground', lambda: self.latest.get('landed_state') == 'ON_GROUND', 5.0
        )
        obs['after_land'] = self.snapshot()


async def main_async(args: argparse.Namespace) -> int:
    emulator = args.emulator or str(Path(sys.executable).parent / 'vehicle_emulator')
    command = [emulator, '--port', '0', '--speed-up', f'{args.speed_up:g}']
    command += ['--ekf-delay', f'{args.ekf_delay:g}', '--home', ','.join(map(str, HOME))]
    command += ['--autopilot', args.autopilot]
    proc = await asyncio.create_subprocess_exec(
        *command, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
    )
    scenario = (Px4Scenario if args.autopilot == 'px4' else Scenario)(args)
    obs = scenario.obs
    code = 1
    try:
        first = (await asyncio.wait_for(proc.stdout.readline(), 15.0)).decode()
        scenario.t0 = time.monotonic()
        obs['emulator_banner'] = first.strip()
        port = int(first.split('127.0.0.1:')[1].split()[0])
        await asyncio.wait_for(scenario.run(port), args.timeout)
        code = 0
    except Exception as exc:  # any failure: reported in the JSON line, exit 1
        obs['error'] = f'{type(exc).__name__}: {exc}'
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGINT)
        try:
            out, err = await asyncio.wait_for(proc.communicate(), 10.0)
        except TimeoutError:
            proc.kill()
            out, err = await proc.communicate()
        obs['emulator_returncode'] = proc.returncode
        for line in out.decode().splitlines():
            if 'stopped; ' in line:
                obs['emulator_counters'] = ast.literal_eval(line.split('stopped; ', 1)[1])
        if err.strip():
            obs['emulator_stderr'] = err.decode()[-2000:]
    print(json.dumps(obs, default=str), flush=True)
    return code


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--emulator', help='vehicle_emulator executable (default: next to python)')
    p.add_argument('--speed-up', type=float, default=5.0)
    p.add_argument('--ekf-delay', type=float, default=5.0, help='wall s before arming is allowed')
    p.add_argument('--timeout', type=float, default=60.0, help='the whole scenario, wall s')
    p.add_argument('--autopilot', choices=('ardupilot', 'px4'), default='ardupilot')
    return asyncio.run(main_async(p.parse_args()))


if __name__ == '__main__':
    sys.exit(main())
