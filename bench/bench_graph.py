"""ROS graph latency under load: per-stage latency, drops and CPU per node, episodes/s, start-up.

Runs `ludo run` (replay_sim + perception + policy, one process each, real DDS on localhost) for
N episodes per slice size, while a probe node in this process receives every observation image,
perception result, policy decision and goal. Each stage's latency is its message's arrival at the
probe (this process's system clock) minus the observation's header stamp (the replay's system
clock at publication, same machine):

    image     replay -> DDS -> a subscriber (the observation itself, 270 kB at 300 px)
    result    replay -> perception (sync, decode, classify) -> the ClassificationResult
    decision  replay -> policy (sync, decode, features, decide) -> the PolicyDecision
    goal      replay -> policy -> the goal pose a bridge flies
    next obs  decision at the probe -> the replay's next observation stamp (its turnaround)

Drops: observations seen without a perception result, decisions missing from those the
episodes took (their ``steps``), and what each node counted itself (its exit summary:
``dropped N messages``, synchroniser orphans/late). CPU per node: psutil's user+system seconds
of each process over the run (first observation to last decision), also as % of one core.

``--load N`` starts N busy-loop processes first (the "both cores busy" condition, reproducible)
and kills them at the end. ``--variant NAME='ludo run args'`` (repeatable) compares levers side
by side: ``--repeat R`` runs every variant R times interleaved (A B A B ...) in one session and
the closing table gives each variant's medians.

    scripts/ros-env .venv/bin/python bench/bench_graph.py --data /work/data/mini-a \\
        --artifacts /work/art/a --split 2 --policy /work/runs/a-2/wmpl+fb-s0 --episodes 30 \\
        --sizes 300 --rate 30 --load 2 --repeat 3 --variant base= --variant rt='--priority rt'

Never a timed assert: this prints figures for the README.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

STAGES = ('image', 'result', 'decision', 'goal', 'next_obs')
TARGET = 'target: p99 <= 30 ms, max <= 100 ms incl. the first observation, 0 drops, ready <= 5 s'


class Probe:
    """Subscribers of the observation image, perception result, decision and goal: arrival time
    (ns, system clock) per stamp and topic."""

    def __init__(self, image: bool = True):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import String

        from ludo_msgs_py.records import ClassificationResult, PolicyDecision
        from ludo_msgs_py.topics import (
            CAMERA_IMAGE,
            PERCEPTION_RESULT,
            POLICY_DECISION,
            POLICY_GOAL,
        )

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('bench_graph_probe', context=self.context)
        self.clock = self.node.get_clock()
        self.arrivals: dict[str, dict[int, int]] = {s: {} for s in STAGES[:4]}
        self.order: list[int] = []  # decision stamps in arrival order

        def header_stamp(msg) -> int:
            return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

        def keep(stage, stamp_of):
            def on(msg):
                now = self.clock.now().nanoseconds
                try:
                    stamp = stamp_of(msg)
                except ValueError:
                    return
                self.arrivals[stage].setdefault(stamp, now)
                if stage == 'decision':
                    self.order.append(stamp)

            return on

        subs = [
            (
                String,
                POLICY_DECISION,
                'decision',
                lambda m: PolicyDecision.from_json(m.data).stamp_ns,
            ),
            (
                String,
                PERCEPTION_RESULT,
                'result',
                lambda m: ClassificationResult.from_json(m.data).stamp_ns,
            ),
            (POLICY_GOAL.message_class(), POLICY_GOAL, 'goal', header_stamp),
        ]
        if image:
            subs.append((CAMERA_IMAGE.message_class(), CAMERA_IMAGE, 'image', header_stamp))
        for cls, row, stage, stamp_of in subs:
            self.node.create_subscription(cls, row.name, keep(stage, stamp_of), row.qos_profile())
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


class CpuSampler:
    """psutil samples of the user+system CPU seconds of `ludo run` and each of its children."""

    def __init__(self, pid: int, period: float = 0.2):
        import psutil

        self.psutil, self.root = psutil, psutil.Process(pid)
        self.samples: list[tuple[int, dict[str, float]]] = []  # (time ns, {name: cpu s})
        self.period = period
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @staticmethod
    def _name(proc) -> str:
        try:
            cmd = proc.cmdline()
        except Exception:  # noqa: BLE001 - the process is gone
            return '?'
        if not cmd:  # a zombie, or not exec'd yet
            return '?'
        return Path(cmd[1] if len(cmd) > 1 and cmd[0].endswith('python') else cmd[0]).name

    def _run(self) -> None:
        while not self.stop.is_set():
            now = time.time_ns()
            row: dict[str, float] = {}
            try:
                procs = [self.root, *self.root.children(recursive=True)]
            except self.psutil.Error:
                break
            for proc in procs:
                try:
                    t = proc.cpu_times()
                    # read every time: a child forked by ludo run shows ludo's command line
                    # until it has exec'd its node
                    name = 'ludo_run' if proc.pid == self.root.pid else self._name(proc)
                    row[name] = row.get(name, 0.0) + t.user + t.system
                except (self.psutil.Error, IndexError, OSError):
                    continue
            self.samples.append((now, row))
            self.stop.wait(self.period)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)

    def between(self, t0: int, t1: int) -> dict[str, float]:
        """CPU seconds per process from the last sample at or before t0 to the first at or
        after t1 (nearest available samples at the edges)."""
        if not self.samples:
            return {}
        before = [s for s in self.samples if s[0] <= t0] or self.samples[:1]
        after = [s for s in self.samples if s[0] >= t1] or self.samples[-1:]
        a, b = before[-1][1], after[0][1]
        return {k: round(b[k] - a.get(k, 0.0), 2) for k in b}


def normal_child() -> None:
    """In a child before exec: normal priority (not the probe's), killed when we die."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, 0, 0)
    except OSError:
        pass
    try:
        import ctypes

        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def start_load(n: int) -> list[subprocess.Popen]:
    """N busy-loop processes (pure CPU, normal priority), killed by stop_load or with us."""
    return [
        subprocess.Popen(
            [sys.executable, '-c', 'while True: pass'],
            stdin=subprocess.DEVNULL,
            preexec_fn=normal_child,
        )
        for _ in range(n)
    ]


def stop_load(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.kill()
    for p in procs:
        p.wait(timeout=10)


def _stats(values_ms: list[float]) -> dict[str, float | None]:
    a = np.asarray(values_ms, np.float64)
    if not a.size:
        return {'n': 0, 'p50': None, 'p99': None, 'max': None}
    return {
        'n': int(a.size),
        'p50': round(float(np.percentile(a, 50)), 1),
        'p99': round(float(np.percentile(a, 99)), 1),
        'max': round(float(a.max()), 1),
    }


NODE_DROPS = re.compile(r'^\[(\w+)\] .*?dropped (\d+) messages')
RESENT = re.compile(r'(\d+) observations published again')
SYNC_DROPS = re.compile(r'orphan_messages=(\d+).*?late=(\d+).*?duplicates=(\d+)')


def node_drops(log_dir: Path) -> dict[str, dict[str, int]]:
    """What each node counted itself, from its exit summary in DIR/<node>.log."""
    out: dict[str, dict[str, int]] = {}
    for log in sorted(log_dir.glob('*.log')):
        for line in log.read_text(errors='replace').splitlines():
            m = NODE_DROPS.match(line)
            if not m:
                continue
            row = out.setdefault(m[1], {})
            row['dropped'] = int(m[2])
            r = RESENT.search(line)
            if r:  # the replay's resends of unanswered observations
                row['resent'] = int(r[1])
            s = SYNC_DROPS.search(line)
            if s:
                orphans, late, duplicates = map(int, s.groups())
                row.update(sync_orphans=orphans, sync_late=late, sync_duplicates=duplicates)
    return out


def run_once(args: argparse.Namespace, size: int, variant: str, extra: list[str]) -> dict:
    ludo = Path(sys.executable).with_name('ludo')
    with tempfile.TemporaryDirectory(prefix='bench-graph-') as tmp:
        out, logs = Path(tmp) / 'run.json', Path(tmp) / 'logs'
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
            '--log-dir',
            str(logs),
            '--no-progress',
            '--rate',
            str(args.rate),
            '-p',
            f'replay_sim.slice_size={size}',
            # the probe is one more image reader: the replay waits for perception, policy, the
            # listeners a variant adds (recorder, live view) and it
            *(
                []
                if args.no_image_probe
                else [
                    '-p',
                    'replay_sim.min_observation_subscribers='
                    f'{3 + sum(a in extra for a in ("--record", "--foxglove"))}',
                ]
            ),
            *extra,
        ]
        probe = Probe(image=not args.no_image_probe)
        try:
            t0 = time.monotonic()
            proc = subprocess.Popen(
                cmd,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                preexec_fn=normal_child,  # `ludo run` itself at normal priority, as a user's
            )
            cpu = CpuSampler(proc.pid)
            try:
                stdout, stderr = proc.communicate(timeout=args.timeout)
            finally:
                cpu.close()
            wall = time.monotonic() - t0
        finally:
            probe.close()
        if proc.returncode != 0:
            raise SystemExit(f'ludo run failed ({proc.returncode}):\n{stderr[-3000:]}')
        summary = json.loads(out.read_text())[args.part]
        drops_by_node = node_drops(logs)
        priority_lines = [line for line in stderr.splitlines() if 'priority' in line]
    arr = probe.arrivals
    ms = 1e-6
    lat = {s: [(t - st) * ms for st, t in arr[s].items()] for s in STAGES[:4]}
    decided = sorted(arr['decision'])
    observed = sorted(set(arr['image']) | set(arr['result']) | set(decided))
    nxt = []
    for st in decided:
        later = np.searchsorted(observed, st, side='right')
        if later < len(observed):
            nxt.append((observed[later] - arr['decision'][st]) * ms)
    lat['next_obs'] = nxt
    first = probe.order[0] if probe.order else None
    expected = sum(int(r.get('steps', len(r.get('actions', [])))) for r in summary['records'])
    t_start = min(observed) if observed else 0
    t_end = max(arr['decision'].values()) if decided else 0
    run_cpu = cpu.between(t_start, t_end)
    window = max((t_end - t_start) / 1e9, 1e-9)
    images = set(arr['image'])
    startup = summary.get('startup', {})
    return {
        'variant': variant,
        'ludo_run_args': extra,
        'slice_size': size or 'as stored',
        'episodes': summary['episodes'],
        'stages_ms': {s: _stats(v) for s, v in lat.items()},
        'decision_ms_first': round((arr['decision'][first] - first) * ms, 1) if first else None,
        'drops': {
            'observations_without_result': len(images - set(arr['result'])) if images else None,
            'decisions_missing': max(0, expected - len(decided)),
            'decisions_expected': expected,
            'by_node': drops_by_node,
        },
        'cpu_s': run_cpu,
        'cpu_pct_of_core': {k: round(100 * v / window, 1) for k, v in run_cpu.items()},
        'run_window_s': round(window, 2),
        'graph_ready_s': startup.get('graph_ready_seconds'),
        'startup_s': startup.get('since_command_seconds'),
        'node_wired_s': startup.get('node_wired_seconds'),
        'episodes_per_s': summary['episodes_per_second'],
        'wall_s_incl_startup': round(wall, 1),
        'recognition': summary['recognition_rate'],
        'load_1min': round(os.getloadavg()[0], 1),
        'priority': priority_lines,
    }


def _fmt(v, width=7, digits=1) -> str:
    return f'{v:>{width}.{digits}f}' if isinstance(v, (int, float)) else f'{"-":>{width}}'


def print_rows(rows: list[dict]) -> None:
    print(
        f'\n{"variant":>10} {"slice":>6} {"ready":>6} {"1st":>7} '
        + ' '.join(f'{s + " p50/p99/max":>22}' for s in ('decision', 'result', 'image'))
        + f' {"drops":>5} {"ep/s":>5}  cpu s (replay/perc/policy)'
    )
    for r in rows:
        st = r['stages_ms']
        d = r['drops']
        drops = d['decisions_missing'] + (d['observations_without_result'] or 0)
        drops += sum(n.get('dropped', 0) for n in d['by_node'].values())
        cpu = r['cpu_s']
        print(
            f'{r["variant"]:>10} {str(r["slice_size"]):>6} {_fmt(r["graph_ready_s"], 6)} '
            f'{_fmt(r["decision_ms_first"])} '
            + ' '.join(
                f'{_fmt(st[s]["p50"], 6)}/{_fmt(st[s]["p99"], 6)}/{_fmt(st[s]["max"], 7)}'
                for s in ('decision', 'result', 'image')
            )
            + f' {drops:>5} {_fmt(r["episodes_per_s"], 5)}  '
            + '/'.join(_fmt(cpu.get(k), 1) for k in ('replay_sim', 'perception', 'policy'))
        )


def print_medians(rows: list[dict]) -> None:
    """Each variant's medians over its repeats (one row per variant and slice size)."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r['variant'], str(r['slice_size'])), []).append(r)

    def med(values):
        v = [x for x in values if isinstance(x, (int, float))]
        return float(np.median(v)) if v else None

    print(
        f'\nmedians over repeats\n{"variant":>10} {"slice":>6} {"runs":>4} {"ready s":>7} '
        f'{"1st ms":>7} {"p50":>6} {"p99":>6} {"max":>7} {"res p99":>7} {"drops":>5} '
        f'{"ep/s":>5}'
    )
    for (variant, size), rs in groups.items():
        drops = [
            r['drops']['decisions_missing']
            + (r['drops']['observations_without_result'] or 0)
            + sum(n.get('dropped', 0) for n in r['drops']['by_node'].values())
            for r in rs
        ]
        d = [r['stages_ms']['decision'] for r in rs]
        print(
            f'{variant:>10} {size:>6} {len(rs):>4} {_fmt(med(r["graph_ready_s"] for r in rs))} '
            f'{_fmt(med(r["decision_ms_first"] for r in rs))} '
            f'{_fmt(med(x["p50"] for x in d), 6)} {_fmt(med(x["p99"] for x in d), 6)} '
            f'{_fmt(med(x["max"] for x in d))} '
            f'{_fmt(med(r["stages_ms"]["result"]["p99"] for r in rs))} '
            f'{max(drops):>5} {_fmt(med(r["episodes_per_s"] for r in rs), 5)}'
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--data', required=True)
    parser.add_argument('--artifacts', required=True)
    parser.add_argument('--split', type=int, default=1)
    parser.add_argument('--part', default='test')
    parser.add_argument('--method', default='forward')
    parser.add_argument('--policy', metavar='RUN/', help='a learned policy instead of --method')
    parser.add_argument('--episodes', type=int, default=100)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--sizes', default='300', help='slice sizes; 0 = as stored')
    parser.add_argument(
        '--rate', type=float, default=30.0, help='most observations per second (0: lock-step)'
    )
    parser.add_argument(
        '--load', type=int, default=0, metavar='N', help='start N busy-loop processes first'
    )
    parser.add_argument(
        '--variant',
        action='append',
        metavar="NAME='ARGS'",
        help="extra `ludo run` arguments of one variant (repeatable; default: base=)",
    )
    parser.add_argument('--repeat', type=int, default=1, help='runs of every variant')
    parser.add_argument(
        '--no-image-probe',
        action='store_true',
        help='do not subscribe to the image (one reader fewer; no image stage)',
    )
    parser.add_argument(
        '--probe-priority',
        choices=('auto', 'rt', 'nice', 'normal'),
        default='auto',
        help='this process\'s (the probe\'s) priority, the same for every variant: a probe '
        'starved by the load would add its own delay to every figure',
    )
    parser.add_argument('--timeout', type=float, default=1800)
    parser.add_argument('--json', help='write every run\'s figures here')
    args = parser.parse_args()
    from ludo_msgs_py.rosenv import ensure_ros_env

    ensure_ros_env()
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    variants = []
    for text in args.variant or ['base=']:
        name, _, rest = text.partition('=')
        variants.append((name or 'base', shlex.split(rest)))
    sizes = [int(s) for s in args.sizes.split(',') if s.strip()]
    rows: list[dict] = []
    if args.probe_priority != 'normal':
        from ludo_bringup.priority import apply_to_self

        prio = apply_to_self(args.probe_priority)
        print(f'probe at {prio.describe()} priority{"; " + prio.note if prio.note else ""}')
    load = start_load(args.load)
    try:
        time.sleep(1.0 if load else 0.0)  # let the load processes get going
        for _ in range(args.repeat):
            for name, extra in variants:
                for size in sizes:
                    rows.append(run_once(args, size, name, extra))
                    print(json.dumps(rows[-1]), flush=True)
    finally:
        stop_load(load)
    print_rows(rows)
    if args.repeat > 1 or len(variants) > 1:
        print_medians(rows)
    print(
        f'({"policy " + args.policy if args.policy else "method " + args.method}, '
        f'{args.rate:g} Hz, {os.cpu_count()} CPUs, {args.load} busy-loop processes, probe '
        f'priority {args.probe_priority}, '
        f'load {os.getloadavg()[0]:.1f}; {TARGET})'
    )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
