"""MCAP recorder throughput: messages/s, MB/s, dropped messages and peak RSS, 300 px images.

    scripts/ros-env .venv/bin/python bench/bench_recorder.py [--px 300] [--rate 30] [--seconds 60]
        [--all-topics] [--compression zstd] [--core-messages 2000]

Two measurements:

1. core: ``McapRecorder.write`` of pre-serialised 300x300 rgb8 ``sensor_msgs/Image`` CDR
   (270 kB each) as fast as it goes, in this process: the writer's ceiling (messages/s, MB/s of
   CDR in, MB/s of file out) without DDS.
2. graph: the installed ``mcap_recorder`` process records a publisher process
   (``ludo_bridge.recorder_load``) sending ``--px`` images at ``--rate`` Hz for ``--seconds``
   (only /ludo/camera/image, or every topic of the table with ``--all-topics``). Reported: sent
   and recorded counts per topic (dropped = sent - recorded), sustained recorded messages/s and
   MB/s of CDR over the publishing time, the file size, and the recorder's peak RSS (VmHWM from
   /proc). ``--rate 0`` publishes as fast as the reliable writers accept.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def vm_hwm_kb(pid: int) -> int | None:
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmHWM:'):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def bench_core(px: int, messages: int, compression: str, tmp: Path) -> dict:
    import numpy as np
    from rclpy.serialization import serialize_message

    from ludo_bridge.recorder import McapRecorder
    from ludo_msgs_py.codecs import image_to_msg
    from ludo_msgs_py.topics import CAMERA_IMAGE

    rng = np.random.default_rng(0)
    # camera-like content (smooth gradients + noise) so compression is neither trivial nor useless
    base = np.linspace(0, 255, px, dtype=np.float32)
    frames = []
    for k in range(8):
        img = (
            (
                base[None, :, None] * 0.5
                + base[:, None, None] * 0.3
                + k * 7
                + rng.normal(0, 6, size=(px, px, 3))
            )
            .clip(0, 255)
            .astype(np.uint8)
        )
        frames.append(serialize_message(image_to_msg(img, stamp_ns=k)))
    path = tmp / 'core.mcap'
    rec = McapRecorder(path, compression=compression)
    rec.add_topic(
        CAMERA_IMAGE.name, CAMERA_IMAGE.msg_type, {'reliability': 'reliable', 'depth': 10}
    )
    started = time.perf_counter()
    for i in range(messages):
        rec.write(CAMERA_IMAGE.name, frames[i % len(frames)])
    rec.close(fsync=False)
    elapsed = time.perf_counter() - started
    cdr = messages * len(frames[0])
    return {
        'messages': messages,
        'seconds': round(elapsed, 3),
        'messages_per_s': round(messages / elapsed, 1),
        'cdr_MB_per_s': round(cdr / elapsed / 1e6, 1),
        'file_MB_per_s': round(path.stat().st_size / elapsed / 1e6, 1),
        'compression_ratio': round(cdr / path.stat().st_size, 2),
        'bytes_per_message': len(frames[0]),
    }


def bench_graph(
    px: int, rate: float, seconds: float, all_topics: bool, compression: str, tmp: Path
) -> dict:
    from ludo_bridge.bag import bag_info
    from ludo_bridge.recorder_load import synthetic_run
    from ludo_msgs_py.topics import CAMERA_IMAGE

    episodes = 20
    per_run = synthetic_run(0, episodes, image_px=px).counts()[CAMERA_IMAGE.name]
    target = int(rate * seconds) if rate > 0 else int(30 * seconds)
    repeat = max(1, -(-target // per_run))
    out = tmp / 'graph.mcap'
    recorder = Path(sys.executable).with_name('mcap_recorder')
    rec = subprocess.Popen(
        [
            str(recorder),
            '--ros-args',
            '-p',
            f'output:={out}',
            '-p',
            'discover:=false',
            '-p',
            f'compression:={compression}',
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    pub_args = [
        sys.executable,
        '-m',
        'ludo_bridge.recorder_load',
        '--seed',
        '0',
        '--episodes',
        str(episodes),
        '--image-px',
        str(px),
        '--rate',
        str(rate),
        '--repeat',
        str(repeat),
        '--linger',
        '4.0',
    ]
    if not all_topics:
        pub_args += ['--only', CAMERA_IMAGE.name]
    peak = 0
    try:
        pub = subprocess.Popen(pub_args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        while pub.poll() is None:
            peak = max(peak, vm_hwm_kb(rec.pid) or 0)
            time.sleep(0.5)
        pub_out, pub_err = pub.communicate()
        if pub.returncode != 0:
            raise SystemExit(f'publisher failed: {pub_err[-2000:]}')
        peak = max(peak, vm_hwm_kb(rec.pid) or 0)
    finally:
        if rec.poll() is None:
            rec.send_signal(signal.SIGINT)
        _, rec_err = rec.communicate(timeout=30)
    report = json.loads(pub_out.strip().splitlines()[-1])
    sent, pub_seconds = report['sent'], report['seconds']
    info = bag_info(out, with_episodes=False)
    recorded = {t.topic: t.count for t in info.topics if t.count}
    cdr_bytes = sum(len(m) for m in _cdr_sizes(out))
    return {
        'px': px,
        'rate_hz': rate,
        'publish_seconds': pub_seconds,
        'sent': sent,
        'recorded': recorded,
        'dropped': {t: sent[t] - recorded.get(t, 0) for t in sent},
        'recorded_messages_per_s': round(sum(recorded.values()) / pub_seconds, 1),
        'recorded_cdr_MB_per_s': round(cdr_bytes / pub_seconds / 1e6, 2),
        'file_MB': round(out.stat().st_size / 1e6, 1),
        'chunks': info.chunks,
        'recorder_peak_rss_MB': round(peak / 1024, 1),
        'recorder_log': rec_err.strip().splitlines()[-2:],
    }


def _cdr_sizes(path: Path):
    from mcap.reader import make_reader

    with open(path, 'rb') as f:
        for _s, _c, message in make_reader(f).iter_messages(log_time_order=False):
            yield message.data


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument('--px', type=int, default=300)
    ap.add_argument('--rate', type=float, default=30.0, help='images/s (0 = as fast as possible)')
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument(
        '--all-topics', action='store_true', help='publish every topic, not only the image'
    )
    ap.add_argument('--compression', default='zstd', choices=('zstd', 'lz4', 'none'))
    ap.add_argument('--core-messages', type=int, default=2000, help='0 skips the core measurement')
    ap.add_argument('--no-graph', action='store_true', help='only the in-process core measurement')
    args = ap.parse_args()
    from ludo_msgs_py.rosenv import ensure_ros_env

    ensure_ros_env()
    os.environ.setdefault('ROS_DOMAIN_ID', str(50 + os.getpid() % 50))
    results = {'cpu_count': os.cpu_count(), 'load_avg_1min': round(os.getloadavg()[0], 2)}
    with tempfile.TemporaryDirectory(prefix='ludo-bench-recorder-') as tmp:
        if args.core_messages:
            results['core'] = bench_core(args.px, args.core_messages, args.compression, Path(tmp))
            print('core:', json.dumps(results['core']), flush=True)
        if not args.no_graph:
            results['graph'] = bench_graph(
                args.px, args.rate, args.seconds, args.all_topics, args.compression, Path(tmp)
            )
            print('graph:', json.dumps(results['graph']), flush=True)
    print(json.dumps(results, indent=2))


if __name__ == '__main__':
    main()
