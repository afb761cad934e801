"""ROS graph latency and throughput: observation -> decision latency (p50/p99) and episodes/s.

Runs `ludo run` (replay_sim + perception + policy, one process each, real DDS on localhost) for
N episodes per slice size, while a probe node in this process receives every
``/ludo/policy/decision``: latency = decision arrival (this process's system clock) - the
observation's header stamp (the replay's system clock at publication, same machine), so it
covers publish -> DDS -> policy (sync, decode, decide) -> DDS -> a subscriber. Episodes/s is the
orchestrator's own figure (first result to last, after the graph is up). ``--sizes 0,300``:
the slices as stored, and resized to the dataset's 300 px (``replay_sim.slice_size``), so
perception works on full-size slices.

    scripts/ros-env .venv/bin/python bench/bench_graph.py --data /work/data/ludo-mini \\
        --artifacts /work/art --split 1 --part test --method forward --episodes 200

Never a timed assert: this prints figures for the README.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


class Probe:
    """A subscriber of /ludo/policy/decision recording arrival - stamp (ns) per decision."""

    def __init__(self):
        import rclpy
        from rclpy.context import Context
        from std_msgs.msg import String

        from ludo_msgs_py.records import PolicyDecision
        from ludo_msgs_py.topics import POLICY_DECISION

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('bench_graph_probe', context=self.context)
        self.latencies: list[int] = []
        self.clock = self.node.get_clock()

        def on(msg):
            now = self.clock.now().nanoseconds
            try:
                self.latencies.append(now - PolicyDecision.from_json(msg.data).stamp_ns)
            except ValueError:
                pass

        self.node.create_subscription(
            String, POLICY_DECISION.name, on, POLICY_DECISION.qos_profile()
        )
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self.stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        import rclpy

        self.stop.set()
        self.thread.join(timeout=5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def run_once(args: argparse.Namespace, size: int, out_dir: Path) -> dict:
    ludo = Path(sys.executable).with_name('ludo')
    out = out_dir / f'run_{size}.json'
    cmd = [
        str(ludo),
        'run',
        '--data',
        args.data,
        '--artifacts',
        args.artifacts,
        '--split',
        str(args.split),
        '--part',
        args.part,
        *(['--policy', args.policy] if args.policy else ['--method', args.method]),
        '--episodes',
        str(args.episodes),
        '--seed',
        str(args.seed),
        '--json',
        str(out),
        '--no-progress',
        '-p',
        f'replay_sim.slice_size={size}',
    ]
    probe = Probe()
    try:
        t0 = time.monotonic()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
        wall = time.monotonic() - t0
    finally:
        probe.close()
    if proc.returncode != 0:
        raise SystemExit(f'ludo run failed ({proc.returncode}):\n{proc.stderr[-3000:]}')
    summary = json.loads(out.read_text())[args.part]
    lat = np.array(probe.latencies, np.float64) / 1e6
    return {
        'slice_size': size or 'as stored',
        'episodes': summary['episodes'],
        'decisions': int(lat.size),
        'latency_ms_p50': float(np.percentile(lat, 50)) if lat.size else None,
        'latency_ms_p99': float(np.percentile(lat, 99)) if lat.size else None,
        'latency_ms_max': float(lat.max()) if lat.size else None,
        # the first observation of the run: cold models show here
        'latency_ms_first': float(lat[0]) if lat.size else None,
        'graph_ready_s': summary.get('startup', {}).get('graph_ready_seconds'),
        'startup_s': summary.get('startup', {}).get('since_command_seconds'),
        'node_wired_s': summary.get('startup', {}).get('node_wired_seconds'),
        'episodes_per_s': summary['episodes_per_second'],
        'run_s': summary['seconds'],
        'wall_s_incl_startup': round(wall, 1),
        'recognition': summary['recognition_rate'],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--data', required=True)
    parser.add_argument('--artifacts', required=True)
    parser.add_argument('--split', type=int, default=1)
    parser.add_argument('--part', default='test')
    parser.add_argument('--method', default='forward')
    parser.add_argument('--policy', metavar='RUN/', help='a learned policy instead of --method')
    parser.add_argument('--episodes', type=int, default=200)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--sizes', default='0,300', help='slice sizes; 0 = as stored')
    parser.add_argument('--timeout', type=float, default=1800)
    parser.add_argument('--json', help='write the figures here')
    args = parser.parse_args()
    from ludo_msgs_py.rosenv import ensure_ros_env

    ensure_ros_env()
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in [int(s) for s in args.sizes.split(',') if s.strip()]:
            rows.append(run_once(args, size, Path(tmp)))
            print(json.dumps(rows[-1]), flush=True)
    print(
        f'\n{"slice":>10} {"episodes":>8} {"decisions":>9} '
        f'{"p50 ms":>7} {"p99 ms":>7} {"max ms":>7} {"1st ms":>7} {"ep/s":>6} {"ready s":>7}'
    )
    for r in rows:
        print(
            f'{str(r["slice_size"]):>10} {r["episodes"]:>8} {r["decisions"]:>9} '
            f'{r["latency_ms_p50"]:>7.1f} {r["latency_ms_p99"]:>7.1f} '
            f'{r["latency_ms_max"]:>7.1f} {r["latency_ms_first"]:>7.1f} '
            f'{r["episodes_per_s"]:>6.1f} {r["graph_ready_s"] or float("nan"):>7.1f}'
        )
    print(
        f'({"policy " + args.policy if args.policy else "method " + args.method}, '
        f'{os.cpu_count()} CPUs, '
        f'load {os.getloadavg()[0]:.1f}; target p99 <= 50 ms)'
    )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
