"""MAVLink bridge against the built-in vehicle (``vehicle_emulator``, own process, UDP 127.0.0.1).

    scripts/ros-env .venv/bin/python bench/bench_bridge.py [--repeats 5] [--goals 4]

Prints:
- mission upload time (MISSION_COUNT .. MISSION_ACK, the bridge's retrying client) for missions
  of N waypoints (5 items each + home), median over ``--repeats``, per item and per waypoint;
- goal -> waypoint-reached latency of ``Bridge.fly_to`` for one-grid-step goals (40 m across or
  30 m up), in mission and guided mode, at vehicle speed-up 1 and 10, against the ArduPilot and
  the PX4 personality (``--autopilots``; PX4 guided = OFFBOARD); with the pure flight time
  (distance / speed / speed-up of the emulator's kinematics) and the overhead above it
  (mode changes, upload, the previous hover, telemetry period).
"""

from __future__ import annotations

import argparse
import math
import statistics
import subprocess
import sys
import time
from pathlib import Path

from ludo_bridge.bridge import Bridge, BridgeConfig
from ludo_bridge.client import MavlinkClient, Timeouts
from ludo_bridge.emulator import free_port
from ludo_bridge.mission import build_mission
from ludo_bridge.waypoint import Geofence, WaypointPlanner
from ludo_sim.geodesy import GeoOrigin
from ludo_sim.grid import PAPER_GRID

HOME = GeoOrigin(28.22, 112.99, 45.0)
SPEED, CLIMB = 8.0, 5.0  # waypoint speed (the bridge's default) and the emulator's climb rate
BIN = Path(sys.executable).parent


def start_vehicle(speed_up: float, autopilot: str = 'ardupilot') -> tuple[subprocess.Popen, int]:
    port = free_port()
    proc = subprocess.Popen(
        [
            str(BIN / 'vehicle_emulator'),
            '--port',
            str(port),
            '--speed-up',
            str(speed_up),
            '--home',
            f'{HOME.lat},{HOME.lon},{HOME.alt}',
            '--ekf-delay',
            '0.5',
            '--climb',
            str(CLIMB),
            '--speed',
            str(SPEED),  # PX4 OFFBOARD flies at the vehicle's own speed: the same 8 m/s
            '--autopilot',
            autopilot,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    return proc, port


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.communicate(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


def bench_upload(repeats: int) -> None:
    proc, port = start_vehicle(1.0)
    client = MavlinkClient(f'udpout:127.0.0.1:{port}', Timeouts())
    try:
        client.connect()
        planner = WaypointPlanner(HOME)
        cells = list(PAPER_GRID.cells())
        print('mission upload (UDP loopback, vehicle in its own process)')
        print(f'{"waypoints":>10} {"items":>6} {"median s":>9} {"ms/item":>8} {"ms/waypoint":>12}')
        for n in (1, 10, 50, 100):
            wps = [planner.waypoint_of_cell(cells[(7 * i) % len(cells)]) for i in range(n)]
            items = build_mission(wps, planner.home).items
            times = [client.upload_mission(items) for _ in range(repeats)]
            med = statistics.median(times)
            print(
                f'{n:>10} {len(items):>6} {med:>9.4f} '
                f'{1000 * med / len(items):>8.2f} {1000 * med / n:>12.2f}'
            )
        print(f'  retries during the runs: {client.counters}')
    finally:
        client.close()
        stop(proc)


def bench_latency(speed_up: float, fly_mode: str, goals: int, autopilot: str) -> None:
    proc, port = start_vehicle(speed_up, autopilot)
    client = MavlinkClient(f'udpout:127.0.0.1:{port}', Timeouts())
    bridge = Bridge(
        client,
        WaypointPlanner(HOME, speed_m_s=SPEED, hover_s=2.0),
        Geofence(),
        BridgeConfig(fly_mode=fly_mode, reach_timeout_s=300.0),
    )
    try:
        bridge.start()
        start = PAPER_GRID.position((5, 5, 1))
        first = bridge.fly_to(*start)  # arming + take-off, not timed
        if not first.reached:
            raise SystemExit(f'bench: first goal not reached: {first.reason}')
        lat, ideal = [], []
        cell = (5, 5, 1)
        moves = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (-1, 0, 0), (0, -1, 0), (0, 0, -1)]
        for n in range(goals):
            d = moves[n % len(moves)]
            nxt = (cell[0] + d[0], cell[1] + d[1], cell[2] + d[2])
            a, b = PAPER_GRID.position(cell), PAPER_GRID.position(nxt)
            r = bridge.fly_to(*b)
            if not r.reached:
                raise SystemExit(f'bench: goal {nxt} not reached: {r.reason}')
            horiz = math.hypot(b[0] - a[0], b[1] - a[1])
            ideal.append(max(horiz / SPEED, abs(b[2] - a[2]) / CLIMB) / speed_up)
            lat.append(r.seconds)
            cell = nxt
        over = [x - y for x, y in zip(lat, ideal)]
        print(
            f'{autopilot:>9} {fly_mode:>8} {speed_up:>8g} {len(lat):>6} '
            f'{statistics.median(lat):>10.3f} '
            f'{max(lat):>8.3f} {statistics.median(ideal):>10.3f} '
            f'{statistics.median(over):>11.3f} {max(over):>9.3f}'
        )
    finally:
        bridge.close()
        stop(proc)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        '--repeats', type=int, default=5, help='uploads per mission size (median printed)'
    )
    parser.add_argument('--goals', type=int, default=4, help='one-step goals per latency row')
    parser.add_argument('--speed-ups', type=float, nargs='+', default=[1.0, 10.0])
    parser.add_argument(
        '--autopilots', nargs='+', choices=('ardupilot', 'px4'), default=['ardupilot', 'px4']
    )
    args = parser.parse_args()
    t0 = time.monotonic()
    bench_upload(args.repeats)
    print('\ngoal -> waypoint reached (one grid step per goal; hover 2 s simulated)')
    print(
        f'{"autopilot":>9} {"mode":>8} {"speed-up":>8} {"goals":>6} {"median s":>10} {"max s":>8} '
        f'{"flight s":>10} '
        f'{"overhead s":>11} {"max ovh":>9}'
    )
    for speed_up in args.speed_ups:
        for autopilot in args.autopilots:
            for mode in ('mission', 'guided'):
                bench_latency(speed_up, mode, args.goals, autopilot)
    print(f'\n(total {time.monotonic() - t0:.0f} s)')


if __name__ == '__main__':
    main()
