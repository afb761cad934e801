"""Episodes flown: `ludo run` with the replay sim in
``vehicle`` mode, mavlink_bridge and the built-in vehicle.

The generator's tiny world (5 x 5 x 2 grid) is rendered, a classifier trained and the cache built
(as tests/test_graph_run.py does). Then `vehicle_emulator` and `mavlink_bridge` run as their own
processes over real MAVLink (UDP loopback), and `ludo run -p replay_sim.motion=vehicle` runs the
replay, perception and policy nodes: every move is flown to the decided cell, the replay snaps to
the cell the vehicle reached, and the per-episode results equal `ludo policy eval --records`
(which tests/test_graph_run.py proves equal to teleport mode), in mission and in guided mode.
`ludo run --vehicle emulator --autopilot px4` flies the same episodes as OFFBOARD setpoints and
records the run (`--record FILE.mcap`).
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ludo_bridge.emulator import free_port

pytestmark = [pytest.mark.slow, pytest.mark.ros]

BIN = Path(sys.executable).parent
CONFIG = Path(__file__).resolve().parents[1] / 'ros2_ws/src/ludo_bridge/config/mavlink_bridge.yaml'
RECORD_KEYS = (
    'env',
    'env_index',
    'start_view',
    'final_view',
    'actions',
    'recognised',
    'out_of_bounds',
    'distance',
)
EPISODES, SEED, METHOD = 3, 4, 'oracle'


@pytest.fixture(scope='module')
def world(trained_tiny_world, ludo_index_cache, tmp_path_factory):
    from ludo_bringup.cli import main

    base, art = tmp_path_factory.mktemp('bridge_replay'), trained_tiny_world['art']
    out = base / 'eval.json'
    with ludo_index_cache(trained_tiny_world['index']):
        assert (
            main(
                [
                    'policy',
                    'eval',
                    '--method',
                    METHOD,
                    '--artifacts',
                    str(art),
                    '--split',
                    '1',
                    '--parts',
                    'test',
                    '--episodes',
                    str(EPISODES),
                    '--seed',
                    str(SEED),
                    '--records',
                    '--json',
                    str(out),
                    '--no-progress',
                ]
            )
            == 0
        )
        yield {**trained_tiny_world, 'base': base, 'eval': json.loads(out.read_text())['test']}


class Proc:
    """A child whose stderr is collected as it comes."""

    def __init__(self, args: list[str]):
        self.proc = subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.err: list[str] = []
        self.out: list[str] = []
        for stream, sink in ((self.proc.stderr, self.err), (self.proc.stdout, self.out)):
            threading.Thread(
                target=lambda s=stream, k=sink: [k.append(line) for line in s], daemon=True
            ).start()

    def wait_for(self, text: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.proc.poll() is None:
            if any(text in line for line in list(self.err)):
                return True
            time.sleep(0.05)
        return any(text in line for line in list(self.err))

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        time.sleep(0.1)
        return self.proc.returncode


@pytest.mark.parametrize('fly_mode', ['mission', 'guided'])
def test_episodes_flown_by_the_vehicle_equal_the_evaluator(
    world, ludo_run_args, fly_mode: str, tmp_path: Path
) -> None:
    port = free_port()
    emu = Proc(
        [
            str(BIN / 'vehicle_emulator'),
            '--port',
            str(port),
            '--speed-up',
            '50',
            '--ekf-delay',
            '0.5',
        ]
    )
    bridge = Proc(
        [
            str(BIN / 'mavlink_bridge'),
            '--ros-args',
            '--params-file',
            str(CONFIG),
            '-p',
            f'connection_url:=udpout:127.0.0.1:{port}',
            '-p',
            f'fly_mode:={fly_mode}',
            '-p',
            f'data_root:={world["root"]}',
            '-p',
            'hover_s:=0.5',
        ]
    )
    run = None
    try:
        assert bridge.wait_for('connected to system', 30.0), ''.join(bridge.err)[-2000:]
        out = tmp_path / 'run.json'
        run = subprocess.run(
            ludo_run_args(
                world,
                METHOD,
                EPISODES,
                SEED,
                '--no-progress',
                '-p',
                'replay_sim.motion=vehicle',
                '-p',
                'replay_sim.vehicle_timeout_s=30.0',
                '--json',
                str(out),
            ),
            capture_output=True,
            text=True,
            timeout=150,
        )
    finally:
        b_rc = bridge.stop()
        e_rc = emu.stop()
    assert run is not None and run.returncode == 0, (
        run.stderr[-3000:] if run else 'ludo run did not start'
    )
    got = json.loads(out.read_text())['test']['records']
    want = world['eval']['records']
    assert len(got) == len(want) == EPISODES
    for g, w in zip(got, want):
        assert {k: g[k] for k in RECORD_KEYS} == {k: w[k] for k in RECORD_KEYS}
        assert g['return'] == pytest.approx(w['return'])
    moves = sum(1 for w in want for a in w['actions'] if a // 4 != 6 and not w['out_of_bounds'])
    err = ''.join(bridge.err)
    summary = [line for line in bridge.err if 'goals ' in line and 'reached' in line]
    assert summary, err[-2000:]
    flown = int(summary[-1].split('goals ')[1].split(':')[0])
    reached = int(summary[-1].split('reached ')[1].split(',')[0])
    assert flown >= moves > 0 and reached == flown, summary[-1]
    assert 'geofence refused 0' in summary[-1]
    assert b_rc == 0 and e_rc == 0, (err[-2000:], ''.join(emu.err)[-1000:])


def test_ludo_run_vehicle_emulator_flies_px4_offboard_and_records(
    world, ludo_run_args, node_pids, wait_dead, tmp_path
) -> None:
    """`ludo run --vehicle emulator --autopilot px4` with `fly_mode=guided`: the bridge reads PX4
    from the HEARTBEAT and flies every move as OFFBOARD setpoints; results equal the evaluator's.
    `--record FILE.mcap`: the run is recorded to one MCAP file (the recorder stopped last), which
    `ludo bag info` finds closed cleanly, with the vehicle's state in it; no node outlives the run.
    """
    out, bag = tmp_path / 'run.json', tmp_path / 'run.mcap'
    logs = tmp_path / 'logs'
    run = subprocess.run(
        ludo_run_args(
            world,
            METHOD,
            EPISODES,
            SEED,
            '--no-progress',
            '--vehicle',
            'emulator',
            '--autopilot',
            'px4',
            '-p',
            'mavlink_bridge.fly_mode=guided',
            '-p',
            'mavlink_bridge.hover_s=0.5',
            '-p',
            'replay_sim.vehicle_timeout_s=30.0',
            '--log-dir',
            str(logs),
            '--json',
            str(out),
            '--record',
            str(bag),
        ),
        capture_output=True,
        text=True,
        timeout=150,
    )
    logged = {f.name: f.read_text()[-1500:] for f in sorted(logs.glob('*.log'))}
    assert run.returncode == 0, (run.stderr[-2000:], logged)
    pids = node_pids(run.stderr)
    assert {'mavlink_bridge', 'vehicle_emulator', 'mcap_recorder'} <= set(pids)
    assert wait_dead(list(pids.values())) == []
    assert f'recorded the run to {bag}' in run.stdout
    got = json.loads(out.read_text())['test']['records']
    want = world['eval']['records']
    for g, w in zip(got, want, strict=True):
        assert {k: g[k] for k in RECORD_KEYS} == {k: w[k] for k in RECORD_KEYS}
    bridge_log = (logs / 'mavlink_bridge.log').read_text()
    assert 'autopilot MAV_AUTOPILOT_PX4' in bridge_log and 'as OFFBOARD' in bridge_log
    summary = [line for line in bridge_log.splitlines() if 'goals ' in line and 'reached' in line]
    assert summary and 'failed 0' in summary[-1], bridge_log[-2000:]
    assert 'autopilot px4' in (logs / 'vehicle_emulator.log').read_text()
    info = subprocess.run(
        [str(BIN / 'ludo'), 'bag', 'info', str(bag)], capture_output=True, text=True, timeout=60
    )
    assert info.returncode == 0 and 'Closed cleanly:    yes' in info.stdout, (
        info.stdout + info.stderr
    )
    assert re.search(r'/ludo/vehicle/state .*Count: +[1-9]', info.stdout)
