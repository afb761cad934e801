"""``ludo run``: start the LUDO graph (one process per node), watch it, stop it, report it.

There is no ``launch`` on this machine, so this is the stack's launcher. The graph is data:
``NODES`` is one table of ``NodeSpec`` rows (package, executable, parameter YAML), and
``graph_for(args)`` picks the rows and the parameters a run needs. Each node runs as its own
process, ``<exe> --ros-args --params-file <pkg>/config/<node>.yaml -p k:=v ...``, resolved the
way ``ros2 run`` does (``<prefix>/lib/<pkg>/<exe>`` from the ament index, else the venv's
``bin/``).

Lifecycle (``Orchestrator``):
- the LOCALHOST discovery default and a private ``ROS_DOMAIN_ID`` (unless set) for every child;
- children in their own sessions with ``PR_SET_PDEATHSIG`` = SIGKILL, so even a ``kill -9`` of
  this process leaves no orphan; their output is kept (last lines) and, with ``--log-dir``,
  written to one file per node;
- readiness from the ROS graph (node names, topic endpoints), never from sleeps;
- a live progress bar fed by ``/ludo/episode/result``, running recognition and return;
- stop on completion, SIGINT, SIGTERM or a child's death (SIGINT to each child, SIGKILL after a
  grace period); a dead child is named with its exit code and last log lines, exit status 1.

Results: the metrics table and ``--json`` in the format of ``ludo policy eval --records`` (the
same summary code, ``ludo_policy.evaluate.EvalResult``), each record rebuilt from the graph's
own messages (``ludo_sim.replay.rebuild_row``).
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ludo_msgs_py.cli_types import EXIT_FAILURE as EXIT_FAIL
from ludo_msgs_py.cli_types import EXIT_OK, EXIT_USAGE
from ludo_msgs_py.cli_types import fail as cli_fail

LOG_TAIL = 40


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: which package/executable runs it and its default parameter file."""

    name: str  # ROS node name (the YAML's top-level key)
    package: str
    executable: str
    config: str  # file in <package>/config/ ('' for a process that is not a ROS node)
    role: str
    ros: bool = True  # a ROS node: --ros-args, and readiness is its name on the graph
    stop_stage: int = 0  # shutdown order: stage 0 first (publishers), the recorder last
    declaration: str = ''  # 'module:NAME' of its NodeParams (ludo_msgs_py.params)

    def parameters(self) -> Any:
        """The node's one parameter declaration (``NodeParams``; None for a non-ROS process)."""
        if not self.declaration:
            return None
        import importlib

        module, _, name = self.declaration.partition(':')
        return getattr(importlib.import_module(module), name)

    def executable_path(self) -> Path:
        """``ros2 run`` resolution (ament index prefix/lib/pkg/exe), else the venv's bin/."""
        try:
            from ament_index_python.packages import PackageNotFoundError, get_package_prefix

            try:
                path = (
                    Path(get_package_prefix(self.package)) / 'lib' / self.package / self.executable
                )
                if path.is_file():
                    return path
            except PackageNotFoundError:
                pass
        except ImportError:
            pass
        return Path(sys.executable).with_name(self.executable)

    def config_path(self) -> Path:
        """The package's installed share/<pkg>/config/<file>, else the source tree's config/."""
        try:
            from ament_index_python.packages import (
                PackageNotFoundError,
                get_package_share_directory,
            )

            try:
                path = Path(get_package_share_directory(self.package)) / 'config' / self.config
                if path.is_file():
                    return path
            except PackageNotFoundError:
                pass
        except ImportError:
            pass
        import importlib.util

        spec = importlib.util.find_spec(self.package)
        if spec is None or spec.origin is None:
            raise FileNotFoundError(f'package {self.package} is not installed')
        return Path(spec.origin).resolve().parents[1] / 'config' / self.config


NODES: tuple[NodeSpec, ...] = (
    NodeSpec(
        'replay_sim',
        'ludo_sim',
        'replay_sim',
        'replay_sim.yaml',
        'replay simulator',
        declaration='ludo_sim.replay:REPLAY_PARAMS',
    ),
    NodeSpec(
        'perception',
        'ludo_perception',
        'perception',
        'perception.yaml',
        'classifier',
        declaration='ludo_perception.perception_params:PERCEPTION_PARAMS',
    ),
    NodeSpec(
        'policy',
        'ludo_policy',
        'policy',
        'policy.yaml',
        'policy',
        declaration='ludo_policy.policy_core:POLICY_PARAMS',
    ),
)
"""The graph of every run."""
VEHICLE_NODES: tuple[NodeSpec, ...] = (
    NodeSpec(
        'mavlink_bridge',
        'ludo_bridge',
        'mavlink_bridge',
        'mavlink_bridge.yaml',
        'MAVLink bridge',
        declaration='ludo_bridge.bridge:BRIDGE_PARAMS',
    ),
    NodeSpec(
        'vehicle_emulator',
        'ludo_bridge',
        'vehicle_emulator',
        '',
        'built-in vehicle',
        ros=False,
        stop_stage=1,
    ),
)
"""``--vehicle``: the bridge (with ``emulator``, also the built-in MAVLink vehicle it flies)."""
RECORDER = NodeSpec(
    'mcap_recorder',
    'ludo_bridge',
    'mcap_recorder',
    'recorder.yaml',
    'MCAP recorder',
    stop_stage=2,
    declaration='ludo_bridge.recorder:RECORDER_PARAMS',
)
"""``--record FILE``: stopped last, after every publisher, so the file is complete."""
LIVE_VIEW = NodeSpec(
    'foxglove_view',
    'ludo_bridge',
    'foxglove_view',
    'foxglove_view.yaml',
    'Foxglove live view',
    stop_stage=2,
    declaration='ludo_bridge.live_view:VIEW_PARAMS',
)
"""``--foxglove [HOST:]PORT``: serves every topic over the Foxglove WebSocket protocol."""
DETECTION = NodeSpec(
    'detection',
    'ludo_perception',
    'detection',
    'detection.yaml',
    'full-frame detector',
    declaration='ludo_perception.detection_core:DETECTION_PARAMS',
)
"""``--boxes detector``: finds the target in each full frame and publishes its box in the
patch (``/ludo/target/box``) instead of the replay's annotation."""
LISTENERS = (RECORDER, LIVE_VIEW)
"""Nodes that subscribe to every topic: the replay waits for them, so they miss nothing."""
NODES_BY_NAME = {n.name: n for n in (*NODES, DETECTION, *VEHICLE_NODES, *LISTENERS)}
EMULATOR_SPEED_UP = 20.0


@dataclass
class GraphPlan:
    """The nodes of one run and the parameters each gets on top of its YAML."""

    nodes: list[NodeSpec]
    params: dict[str, dict[str, Any]] = field(default_factory=dict)
    # extra params files, written per run
    files: dict[str, dict[str, Any]] = field(default_factory=dict)
    args: dict[str, list[str]] = field(default_factory=dict)  # arguments of non-ROS processes

    def command(self, spec: NodeSpec, run_dir: Path | None = None) -> list[str]:
        if not spec.ros:
            return [str(spec.executable_path()), *self.args.get(spec.name, [])]
        cmd = [str(spec.executable_path()), '--ros-args', '--params-file', str(spec.config_path())]
        if spec.name in self.files:
            if run_dir is None:
                raise ValueError(
                    f'node {spec.name}: a generated params file needs a run directory'
                )
            import yaml  # PyYAML (pinned): quotes what would otherwise read as another type

            path = run_dir / f'{spec.name}.params.yaml'
            params = {spec.name: {'ros__parameters': self.files[spec.name]}}
            path.write_text(yaml.safe_dump(params, sort_keys=False, allow_unicode=True))
            cmd += ['--params-file', str(path)]
        for key, value in self.params.get(spec.name, {}).items():
            cmd += ['-p', f'{key}:={_ros_value(value)}']
        return cmd


def _ros_value(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return value if value else "''"
    return str(value)


def _parse_override(text: str) -> tuple[str, str, str]:
    """``node.param=value`` -> (node, param, value)."""
    key, sep, value = text.partition('=')
    node, dot, param = key.partition('.')
    if not sep or not dot or not node or not param:
        raise ValueError(
            f'-p {text!r}: expected NODE.PARAM=VALUE (nodes: {", ".join(NODES_BY_NAME)})'
        )
    if node not in NODES_BY_NAME:
        raise ValueError(f'-p {text!r}: unknown node {node!r} (nodes: {", ".join(NODES_BY_NAME)})')
    return node, param, value


def _learned_method_name(run: Any) -> str:
    """The method a run directory was trained as (its
    config.json), the name its decisions carry."""
    from ludo_policy.run_manifest import run_method

    return run_method(run) or 'learned'


def _served(args: argparse.Namespace) -> str:
    """What the policy node serves, as the start line of ``ludo run`` names it."""
    if not args.policy:
        return f'method {args.method}'
    method = _learned_method_name(args.policy)
    if method == 'learned':  # no config.json beside it (a bare policy.pt)
        return f'learned policy from {args.policy} (no config.json naming its method)'
    return f'learned policy {method} from {args.policy}'


def _default_classifier(args: argparse.Namespace) -> Path:
    from ludo_sim.artifacts import classifier_path

    return classifier_path(args.artifacts, args.split)


def detector_file(args: argparse.Namespace) -> Path:
    """``--detector``, else ART/detector/split<k>/detector.pt."""
    from ludo_sim.artifacts import detector_path

    detector = getattr(args, 'detector', None)
    return Path(detector) if detector else detector_path(args.artifacts, args.split)


def _policy_file(run: Any) -> Path:
    path = Path(str(run))
    return path / 'policy.pt' if path.is_dir() else path


def graph_for(args: argparse.Namespace) -> GraphPlan:
    """The node table and parameters of a ``ludo run`` invocation."""
    episode = {
        'artifacts': str(args.artifacts),
        'split': args.split,
        'part': args.part,
        'episodes': args.episodes,
        'seed': args.seed,
        't_max': args.t_max,
        'max_range': args.max_range,
        'oob': args.oob,
        'gamma': args.gamma,
    }
    classifier = str(args.classifier) if args.classifier else ''
    replay = dict(
        episode,
        data=str(args.data) if args.data else '',
        rate_hz=float(args.rate),
        min_observation_subscribers=2,
        min_result_subscribers=1,
        exit_when_done=False,
        policy_name=args.method or _learned_method_name(args.policy),
    )
    policy = dict(
        episode,
        method=args.method or 'passive',
        policy=str(args.policy or ''),
        classifier=classifier,
        epsilon=float(args.epsilon),
    )
    perception = {
        'artifacts': str(args.artifacts),
        'split': args.split,
        'classifier': classifier,
        'threads': 1,
    }
    for params in (replay, perception, policy):
        # rclpy's C++ EventsExecutor: p99 19.5 vs 23.5 ms, the replay's publish 4 vs 11 ms p50
        # (bench_graph, under load, README); `-p NODE.executor=single` for rclpy's own
        params['executor'] = 'events'
    plan = GraphPlan(
        list(NODES), {'replay_sim': replay, 'perception': perception, 'policy': policy}
    )
    vehicle = getattr(args, 'vehicle', 'none') or 'none'
    if vehicle != 'none':
        replay['motion'] = 'vehicle'
        _add_vehicle(plan, args, vehicle)
    foxglove = getattr(args, 'foxglove', None)
    if foxglove:
        from ludo_bridge.live_view import parse_address

        try:
            host, port = parse_address(foxglove)
        except ValueError as exc:
            raise ValueError(f'--foxglove {exc}') from None
        plan.nodes.append(LIVE_VIEW)
        plan.params[LIVE_VIEW.name] = {'host': host, 'port': port}
    boxes = args.boxes  # 'annotations' (the default) or 'detector' (_add_box_options)
    if getattr(args, 'record', None):
        plan.nodes.append(RECORDER)
        plan.files[RECORDER.name] = {
            'output': str(args.record),
            'metadata': json.dumps(_run_metadata(args, classifier, boxes), sort_keys=True),
        }
    listeners = sum(1 for n in plan.nodes if n in LISTENERS)
    replay['min_observation_subscribers'] = 2 + listeners  # perception, policy + listeners
    if boxes == 'detector':
        _add_detection(plan, args, listeners)
    replay['min_result_subscribers'] = 1 + listeners  # ludo run + listeners
    for text in args.param or []:
        node, key, value = _parse_override(text)
        plan.params.setdefault(node, {})[key] = value
    return plan


def _add_detection(plan: GraphPlan, args: argparse.Namespace, listeners: int) -> None:
    """``--boxes detector``: the replay publishes full frames, the detection node the box."""
    plan.params['replay_sim']['boxes'] = 'detector'
    plan.nodes.insert(len(NODES), DETECTION)  # before the vehicle and the listeners
    plan.params[DETECTION.name] = {
        'detector': str(detector_file(args)),
        'slice_boxes': True,
        'min_box_subscribers': 2 + listeners,  # perception, policy + listeners
        'threads': 1,
        'executor': 'events',
    }


def check_overrides(args: argparse.Namespace) -> None:
    """ValueError for a ``-p NODE.PARAM=VALUE`` naming a parameter the node does not declare
    (ROS would ignore it without a word)."""
    from ludo_msgs_py.params import EXECUTOR

    for text in args.param or []:
        node, key, _value = _parse_override(text)
        params = NODES_BY_NAME[node].parameters()
        if params is not None and key not in params and key != EXECUTOR.name:
            names = ', '.join([*(p.name for p in params), EXECUTOR.name])
            raise ValueError(f'-p {text!r}: {node} has no parameter {key!r} (it has {names})')


def _add_vehicle(plan: GraphPlan, args: argparse.Namespace, vehicle: str) -> None:
    """``--vehicle``: the bridge (and with ``emulator`` the built-in vehicle it flies)."""
    bridge, emulator = VEHICLE_NODES
    url = vehicle
    if vehicle == 'emulator':
        from ludo_bridge.emulator import free_port

        port = free_port()
        url = f'udpout:127.0.0.1:{port}'
        plan.nodes.append(emulator)
        plan.args[emulator.name] = ['--port', str(port), '--speed-up', str(EMULATOR_SPEED_UP)]
        plan.args[emulator.name] += ['--autopilot', getattr(args, 'autopilot', 'ardupilot')]
    plan.nodes.append(bridge)
    plan.params[bridge.name] = {
        'connection_url': url,
        'data_root': str(args.data) if args.data else '',
    }


def _run_metadata(args: argparse.Namespace, classifier: str, boxes: str) -> dict[str, Any]:
    """``--record``: the run metadata the recorder stores (config, checkpoints, artifacts)."""
    env = {
        't_max': args.t_max,
        'max_range': args.max_range,
        'oob': args.oob,
        'reward': {'d1': 0.5, 'd2': 0.01, 'c': 0.01, 'gamma': args.gamma},
    }
    meta = {
        'config': {
            **env,
            'part': args.part,
            'split': args.split,
            'seed': args.seed,
            'episodes': args.episodes,
            'method': args.method or str(args.policy),
            'runner': 'ludo run',
            'boxes': boxes,
        },
        # files, so the recorder can hash them (a run directory acts through its policy.pt)
        'checkpoints': {
            'classifier': classifier or str(_default_classifier(args)),
            **({'policy': str(_policy_file(args.policy))} if args.policy else {}),
            **({'detector': str(detector_file(args))} if boxes == 'detector' else {}),
        },
        'artifacts': {'path': str(args.artifacts)},
    }
    if args.data:
        meta['dataset_root'] = str(args.data)
    return meta


# --------------------------------------------------------------------------- children
class Child:
    """One node process, its output kept (last lines) and optionally logged to a file."""

    def __init__(self, spec: NodeSpec, cmd: list[str], env: dict[str, str], log_dir: Path | None):
        self.spec, self.cmd = spec, cmd
        self.interrupted = False
        self.tail: collections.deque[str] = collections.deque(maxlen=LOG_TAIL)
        self.log = open(log_dir / f'{spec.name}.log', 'w', encoding='utf-8') if log_dir else None
        self.proc = subprocess.Popen(
            cmd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        self.reader = threading.Thread(target=self._read, name=f'log-{spec.name}', daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.tail.append(line.rstrip('\n'))
            if self.log is not None:
                self.log.write(line)
                self.log.flush()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def interrupt(self) -> None:
        """SIGINT, once: a second one would cut the child's own clean-up (its summary) short."""
        if not self.interrupted and self.proc.poll() is None:
            self.interrupted = True
            self._signal(signal.SIGINT)

    def stop(self, grace: float) -> int | None:
        """SIGINT (unless already sent), wait ``grace`` seconds,
        then SIGKILL (the whole session: nothing survives)."""
        if self.proc.poll() is None:
            self.interrupt()
            try:
                self.proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                self._signal(signal.SIGKILL)
                self.proc.wait(timeout=10)
        else:
            self._signal(signal.SIGKILL)  # leftovers of its session, if any
        self.reader.join(timeout=2)
        if self.log is not None:
            self.log.close()
        return self.proc.returncode

    def _signal(self, sig: int) -> None:
        try:
            os.killpg(self.proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass


def _process_age() -> float | None:
    """Seconds since this process was created (the whole start-up a user waits), if known."""
    try:
        import psutil

        return time.time() - psutil.Process().create_time()
    except (ImportError, OSError):
        return None


def _die_with_parent() -> None:
    """In the child before exec: SIGKILL when the parent dies, so no child outlives a kill -9."""
    try:
        import ctypes

        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def child_env(environ: dict[str, str] | None = None) -> dict[str, str]:
    """LOCALHOST discovery and a private ROS_DOMAIN_ID unless the caller set them."""
    from ludo_msgs_py.rosenv import ensure_ros_env

    env = dict(os.environ if environ is None else environ)
    ensure_ros_env(env)
    env.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    env.setdefault('PYTHONUNBUFFERED', '1')
    env.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '0')
    return env


# --------------------------------------------------------------------------- the run
class Stop(Exception):
    def __init__(self, code: int, message: str = ''):
        super().__init__(message)
        self.code, self.message = code, message


class Orchestrator:
    """Starts the plan's nodes, waits for the graph, follows the episodes, stops everything."""

    def __init__(
        self,
        plan: GraphPlan,
        episodes: int,
        progress: bool = True,
        log_dir: Path | None = None,
        start_timeout: float = 180.0,
        stall_timeout: float = 120.0,
        grace: float = 10.0,
        out: Any = sys.stderr,
        priority: Any = None,
    ):
        self.plan, self.episodes, self.progress = plan, int(episodes), progress
        self.log_dir, self.start_timeout, self.stall_timeout, self.grace = (
            log_dir,
            start_timeout,
            stall_timeout,
            grace,
        )
        self.out = out
        self.priority = priority  # ludo_bringup.priority.Priority, or None: as started
        self.children: list[Child] = []
        self.results: dict[int, Any] = {}
        self.decisions: list[Any] = []
        self.signalled: int | None = None
        self.node = None
        self.context = None
        self.ready_seconds: float | None = None  # children started -> graph ready
        self.startup_seconds: float | None = None  # the process started -> graph ready
        self.node_up_seconds: dict[str, float] = {}  # children started -> node wired
        self.run_seconds: float | None = None

    # ------------------------------------------------------------------ signals
    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.signalled = signum

    def run(self) -> int:
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return self._run()
        except Stop as stop:
            if stop.message:
                print(f'ludo run: {stop.message}', file=self.out)
            return stop.code
        finally:
            self.shutdown()
            for s, handler in old.items():
                signal.signal(s, handler)

    def _run(self) -> int:
        if self.priority is not None:  # the launcher too: starting the children is its part
            self.priority.apply(os.getpid())
        env = child_env()
        os.environ.update(
            {
                k: env[k]
                for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'RMW_IMPLEMENTATION')
            }
        )
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        import tempfile

        self._tmp = tempfile.TemporaryDirectory(prefix='ludo-run-')
        t0 = time.monotonic()  # before the first child: a loaded machine may delay the last
        for spec in self.plan.nodes:
            cmd = self.plan.command(spec, self.log_dir or Path(self._tmp.name))
            if not Path(cmd[0]).is_file():
                raise Stop(
                    EXIT_FAIL,
                    f'node {spec.name}: executable {cmd[0]} not found (run `make setup`)',
                )
            self.children.append(Child(spec, cmd, env, self.log_dir))
            if self.priority is not None:  # before the node starts its threads: they inherit it
                self.priority.apply(self.children[-1].pid)
        # our own node after the children (they take seconds to build; the replay waits for
        # our result subscription before its first observation), so its ~0.5 s overlap theirs
        self._start_ros()
        at = (
            f' at {self.priority.describe()} priority'
            + (' for the start-up (a lock-step run)' if self.priority.startup_only else '')
            if self.priority is not None
            else ''
        )
        print(
            'ludo run: started '
            f'{", ".join(f"{c.spec.name} (pid {c.pid})" for c in self.children)} '
            f'on ROS_DOMAIN_ID {env["ROS_DOMAIN_ID"]}{at}',
            file=self.out,
        )
        if self.priority is not None and self.priority.note:
            print(f'ludo run: {self.priority.note}', file=self.out)
        self._wait_ready(t0)
        self.ready_seconds = time.monotonic() - t0
        if self.priority is not None and self.priority.startup_only:
            for pid in (*(c.pid for c in self.children), os.getpid()):
                self.priority.restore(pid)
        self.startup_seconds = _process_age()
        nodes = ', '.join(f'{name} {t:.1f} s' for name, t in self.node_up_seconds.items())
        since = (
            f'; {self.startup_seconds:.1f} s after the command started'
            if self.startup_seconds is not None
            else ''
        )
        print(
            f"ludo run: graph ready in {self.ready_seconds:.1f} s{since} "
            f"(nodes wired at: {nodes})",
            file=self.out,
        )
        t1 = time.monotonic()
        self._follow()
        self.run_seconds = time.monotonic() - t1
        return EXIT_OK

    def _start_ros(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import String

        from ludo_msgs_py.codecs import RecordDecoder
        from ludo_msgs_py.topics import EPISODE_RESULT, POLICY_DECISION

        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('ludo_run', context=self.context)
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.decode_result = RecordDecoder(EPISODE_RESULT)
        self.decode_decision = RecordDecoder(POLICY_DECISION)
        self.result_sub = self.node.create_subscription(
            String, EPISODE_RESULT.name, self._on_result, EPISODE_RESULT.qos_profile()
        )
        self.node.create_subscription(
            String, POLICY_DECISION.name, self._on_decision, POLICY_DECISION.qos_profile()
        )

    def _on_result(self, msg: Any) -> None:
        record = self.decode_result(msg)
        if (
            record is not None
            and record.episode < self.episodes
            and record.episode not in self.results
        ):
            self.results[record.episode] = record

    def _on_decision(self, msg: Any) -> None:
        record = self.decode_decision(msg)
        if record is not None:
            self.decisions.append(record)

    def _check(self) -> None:
        if self.signalled is not None:
            name = signal.Signals(self.signalled).name
            raise Stop(128 + self.signalled, f'{name}: stopping the graph')
        for child in self.children:
            code = child.poll()
            if code is not None:
                lines = (
                    '\n'.join(f'  {child.spec.name}| {line}' for line in child.tail)
                    or '  (no output)'
                )
                raise Stop(
                    EXIT_FAIL,
                    f'node {child.spec.name} ({child.spec.executable}, pid {child.pid}) died with '
                    f'exit code {code}; its last log lines:\n{lines}',
                )

    def graph_ready(self) -> tuple[bool, str]:
        """(ready, what is missing): every node on the graph and the topics wired."""
        from ludo_msgs_py.topics import CAMERA_IMAGE, PERCEPTION_RESULT, POLICY_DECISION

        names = set(self.node.get_node_names())
        missing = [c.spec.name for c in self.children if c.spec.ros and c.spec.name not in names]
        if missing:
            return False, f'waiting for node(s) {", ".join(missing)}'
        from ludo_msgs_py.topics import VEHICLE_STATE

        listeners = sum(1 for c in self.children if c.spec in LISTENERS)
        wiring = {
            CAMERA_IMAGE.name: (self.node.count_subscribers(CAMERA_IMAGE.name), 2 + listeners),
            POLICY_DECISION.name: (self.node.count_publishers(POLICY_DECISION.name), 1),
            PERCEPTION_RESULT.name: (self.node.count_publishers(PERCEPTION_RESULT.name), 1),
        }
        if any(c.spec.name == 'mavlink_bridge' for c in self.children):
            wiring[VEHICLE_STATE.name] = (self.node.count_publishers(VEHICLE_STATE.name), 1)
        if any(c.spec is DETECTION for c in self.children):
            from ludo_msgs_py.topics import CAMERA_PANORAMA, TARGET_BOX

            wiring[CAMERA_PANORAMA.name] = (
                self.node.count_subscribers(CAMERA_PANORAMA.name),
                1 + listeners,
            )
            wiring[TARGET_BOX.name] = (self.node.count_publishers(TARGET_BOX.name), 1)
        for topic, (have, want) in wiring.items():
            if have < want:
                return False, f'waiting for {topic} ({have}/{want} endpoints)'
        if self.result_sub.get_publisher_count() < 1:
            return False, 'waiting for the replay\'s /ludo/episode/result'
        return True, ''

    def _note_wired_nodes(self, t0: float) -> None:
        """When each node first shows an endpoint on a graph topic: it has built itself (loaded
        its tables, models, dataset index) and created its publishers and subscriptions."""
        from ludo_msgs_py.topics import TOPICS

        waiting = {c.spec.name for c in self.children if c.spec.ros} - set(self.node_up_seconds)
        if not waiting:
            return
        seen = set()
        for row in TOPICS:
            for info in (
                *self.node.get_publishers_info_by_topic(row.name),
                *self.node.get_subscriptions_info_by_topic(row.name),
            ):
                seen.add(info.node_name)
        for name in sorted(waiting & seen):
            self.node_up_seconds[name] = time.monotonic() - t0

    def _wait_ready(self, t0: float) -> None:
        why = ''
        self.node_up_seconds: dict[str, float] = {}
        while True:
            self._check()
            self._note_wired_nodes(t0)
            ok, why = self.graph_ready()
            if ok:
                self._note_wired_nodes(t0)
                return
            if time.monotonic() - t0 > self.start_timeout:
                last = '\n'.join(
                    f'  {c.spec.name}| {c.tail[-1] if c.tail else "(no output yet)"}'
                    for c in self.children
                )
                raise Stop(
                    EXIT_FAIL,
                    f'the graph was not ready after {self.start_timeout:.0f} s ({why}; a large '
                    'dataset\'s first index takes long: '
                    f'raise --start-timeout). Last lines:\n{last}',
                )
            self.executor.spin_once(timeout_sec=0.1)

    def _follow(self) -> None:
        from tqdm import tqdm

        bar = tqdm(
            total=self.episodes,
            desc='ludo run',
            unit='ep',
            disable=not self.progress,
            file=self.out,
            dynamic_ncols=True,
        )
        last_change, seen = time.monotonic(), 0
        try:
            while len(self.results) < self.episodes:
                self._check()
                self.executor.spin_once(timeout_sec=0.05)
                if len(self.results) != seen:
                    seen = len(self.results)
                    last_change = time.monotonic()
                    bar.n = seen
                    counted = [r for r in self.results.values() if not r.out_of_bounds]
                    reco = (
                        sum(r.recognised for r in counted) / len(counted)
                        if counted
                        else float('nan')
                    )
                    ret = (
                        sum(r.episode_return for r in counted) / len(counted)
                        if counted
                        else float('nan')
                    )
                    bar.set_postfix(
                        reco=f'{reco:.3f}',
                        ret=f'{ret:+.3f}',
                        oob=seen - len(counted),
                        refresh=False,
                    )
                    bar.refresh()
                elif time.monotonic() - last_change > self.stall_timeout:
                    raise Stop(
                        EXIT_FAIL,
                        f'no episode finished for {self.stall_timeout:.0f} s '
                        f'({seen}/{self.episodes} done); the graph is stalled',
                    )
            # the decisions of the last episode travel on another topic: let them all arrive
            deadline = time.monotonic() + 5.0
            while not self.decisions_complete() and time.monotonic() < deadline:
                self._check()
                self.executor.spin_once(timeout_sec=0.05)
        finally:
            bar.close()

    def shutdown(self) -> None:
        """Stop the children stage by stage (publishers, then the vehicle, the recorder last)."""
        self.exit_codes: dict[str, int | None] = getattr(self, 'exit_codes', {})
        for stage in sorted({c.spec.stop_stage for c in self.children}):
            group = [c for c in self.children if c.spec.stop_stage == stage]
            for child in group:
                child.interrupt()
            for child in group:
                self.exit_codes[child.spec.name] = child.stop(self.grace)
        self.children_stopped = True
        if self.node is not None:
            self.node.destroy_node()
            self.node = None
        if self.context is not None:
            import rclpy

            rclpy.try_shutdown(context=self.context)
            self.context = None
        if getattr(self, '_tmp', None) is not None:
            self._tmp.cleanup()
            self._tmp = None

    # ------------------------------------------------------------------ results
    def episode_runs(self) -> list[list[Any]]:
        """The decisions of each episode: the last ``steps`` of those stamped after the previous
        episode's final observation and up to this one's (replay stamps increase strictly), one
        per stamp. Stray decisions (for no observation) fall outside or before them; a stray one
        that did not would make ``rebuild_row`` report the episode as inconsistent.
        """
        by_stamp: dict[int, Any] = {}
        for d in self.decisions:
            by_stamp.setdefault(d.stamp_ns, d)
        stamps = sorted(by_stamp)
        runs: list[list[Any]] = []
        lo = -1
        import bisect

        for k in range(self.episodes):
            if k not in self.results:
                break
            hi = self.results[k].stamp_ns
            a, b = bisect.bisect_right(stamps, lo), bisect.bisect_right(stamps, hi)
            steps = self.results[k].steps
            runs.append([by_stamp[s] for s in stamps[a:b]][-steps:] if steps else [])
            lo = hi
        return runs

    def decisions_complete(self) -> bool:
        runs = self.episode_runs()
        return all(len(runs[k]) >= self.results[k].steps for k in range(len(runs)))


def build_results(
    orch: Orchestrator, args: argparse.Namespace, tables: Any, config: Any
) -> tuple[dict, list[str]]:
    """(results JSON as ``ludo policy eval --records`` writes it, problems)."""
    from ludo_sim.aod.core import Dynamics
    from ludo_sim.replay import rebuild_row, schedule

    dynamics = Dynamics(tables, config)
    envs, starts = schedule(tables, config, args.episodes, args.seed, dynamics=dynamics)
    runs = orch.episode_runs()
    rows, problems = [], []
    for k in range(args.episodes):
        result = orch.results[k]
        actions = [d.flat_action for d in runs[k]] if k < len(runs) else []
        row, issues = rebuild_row(dynamics, k, int(envs[k]), int(starts[k]), actions, result)
        problems += [f'episode {k}: {m}' for m in issues]
        rows.append(row)
    result = _rows_result(rows, config.t_max)
    summary = result.summary()
    if args.method:
        from ludo_policy.methods import build_policy, train_tables_for

        extra_tables = train_tables_for(args.method, args.artifacts, args.split, args.part)
        summary.update(
            build_policy(args.method, tables, config, **extra_tables, seed=args.seed)[1]
        )
    summary['records'] = rows
    summary['environments'] = tables.num_envs
    summary['seconds'] = round(orch.run_seconds or 0.0, 3)
    summary['episodes_per_second'] = (
        round(len(rows) / orch.run_seconds, 3) if orch.run_seconds else None
    )
    summary['startup'] = {  # what the start-up line prints
        'graph_ready_seconds': round(orch.ready_seconds or 0.0, 3),
        'since_command_seconds': (
            round(orch.startup_seconds, 3) if orch.startup_seconds is not None else None
        ),
        'node_wired_seconds': {k: round(v, 3) for k, v in orch.node_up_seconds.items()},
    }
    # as `ludo policy eval --policy RUN/` names it
    method = args.method or Path(args.policy).resolve().name
    payload = {
        args.part: summary,
        'config': {
            'method': method,
            'split': args.split,
            'artifacts': str(args.artifacts),
            'data': str(args.data) if args.data else None,
            'episodes': args.episodes,
            'seed': args.seed,
            'return': 'discounted (paper eq. 5)',
            'runner': 'ros graph (ludo run)',
            'nodes': [n.name for n in orch.plan.nodes],
            **config.to_dict(),
        },
    }
    return payload, problems


def _rows_result(rows: list[dict[str, Any]], t_max: int) -> Any:
    """The ``EvalResult`` (with its records) of the graph's rebuilt episode rows."""
    import numpy as np

    from ludo_policy.evaluate import EpisodeRecords, EvalResult

    acts = np.full((len(rows), t_max), -1, np.int64)
    for k, r in enumerate(rows):
        acts[k, : min(t_max, len(r['actions']))] = r['actions'][:t_max]
    rec = EpisodeRecords(
        env_index=np.array([r['env_index'] for r in rows], np.int64),
        start_view=np.array([r['start_view'] for r in rows], np.int64),
        final_view=np.array([r['final_view'] for r in rows], np.int64),
        actions=acts,
        recognised=np.array([r['recognised'] for r in rows], bool),
        out_of_bounds=np.array([r['out_of_bounds'] for r in rows], bool),
        returns=np.array([r['return'] for r in rows], np.float64),
        undiscounted=np.array([r['undiscounted_return'] for r in rows], np.float64),
        distance=np.array([r['distance'] for r in rows], np.int64),
    )
    counted = ~rec.out_of_bounds
    result = EvalResult(
        episodes=len(rows),
        counted=int(counted.sum()),
        out_of_bounds=int(rec.out_of_bounds.sum()),
        returns=rec.returns[counted],
        undiscounted=rec.undiscounted[counted],
        recognised=rec.recognised[counted],
        distance=rec.distance[counted],
        records=rec,
    )
    return result


# --------------------------------------------------------------------------- CLI
def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        'run',
        help='run the ROS 2 graph (replay sim, perception, policy) for N episodes',
        description='Start the replay simulator, perception and policy nodes, each as its own '
        'process, run N evaluation episodes through the ROS graph (the same episodes as '
        '`ludo policy eval` with the same seed) and report the metrics.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    _add_episode_options(p)
    _add_graph_options(p)
    p.set_defaults(func=run)


def _add_episode_options(p: argparse.ArgumentParser) -> None:
    """What runs: the data, the policy, the episodes and their environment. Each default is
    the replay or policy node's own declaration (its NodeParams), not a second copy of it."""
    from ludo_msgs_py.cli_types import (
        dataset_root,
        episodes_int,
        non_negative_float,
        policy_run,
        probability,
    )
    from ludo_policy.policy_core import POLICY_PARAMS
    from ludo_sim.aod.options import add_episode_options
    from ludo_sim.replay import REPLAY_PARAMS as REPLAY

    p.add_argument(
        '--data',
        type=dataset_root,
        metavar='ROOT',
        help='dataset root the replay reads images from',
    )
    p.add_argument(
        '--artifacts',
        metavar='ART',
        default=REPLAY['artifacts'].default,
        help='holds perception/ and cache/',
    )
    p.add_argument(
        '--classifier',
        metavar='C',
        help='classifier checkpoint (default ART/perception/split<k>/classifier.pt)',
    )
    group = p.add_mutually_exclusive_group(required=True)
    group.add_argument(
        '--method', metavar='M', help='a heuristic/reference policy by name (ludo_policy.methods)'
    )
    group.add_argument(
        '--policy', type=policy_run, metavar='RUN/', help='a learned policy run directory'
    )
    p.add_argument('--episodes', type=episodes_int, default=REPLAY['episodes'].default)
    for name in ('split', 'part'):
        kind = int if name == 'split' else str
        param = REPLAY[name]
        p.add_argument(f'--{name}', type=kind, choices=param.choices, default=param.default)
    p.add_argument(
        '--seed',
        type=int,
        default=REPLAY['seed'].default,
        help='evaluation seed (start views), as `ludo policy eval`',
    )
    # policy eval's flags; their defaults and the nodes' are both ludo_sim.aod.rules
    add_episode_options(p)
    p.add_argument(
        '--epsilon',
        type=probability,
        default=POLICY_PARAMS['epsilon'].default,
        help='epsilon-greedy exploration of the policy node',
    )
    p.add_argument(
        '--rate',
        type=non_negative_float,
        default=REPLAY['rate_hz'].default,
        help='most observations per second (0: as fast as possible)',
    )


def _add_graph_options(p: argparse.ArgumentParser) -> None:
    """How the graph runs: node overrides, outputs, the boxes, the vehicle, time-outs, priority."""
    from ludo_msgs_py.cli_types import json_file

    p.add_argument(
        '-p',
        '--param',
        action='append',
        metavar='NODE.PARAM=VALUE',
        help='override a node parameter (repeatable), e.g. -p replay_sim.rate_hz=5',
    )
    p.add_argument(
        '--json',
        metavar='FILE',
        type=json_file,
        help='write `ludo policy eval --records` JSON + per-episode records',
    )
    _add_box_options(p)
    p.add_argument(
        '--vehicle',
        default='none',
        metavar='none|emulator|URL',
        help='fly every move: `emulator` = the built-in MAVLink vehicle + mavlink_bridge; a '
        'MAVLink URL (udpout:HOST:PORT, tcp:HOST:PORT) = mavlink_bridge to that vehicle',
    )
    p.add_argument(
        '--autopilot',
        choices=('ardupilot', 'px4'),
        default='ardupilot',
        help='with --vehicle emulator: the built-in vehicle behaves as ArduCopter or PX4 (the '
        'bridge reads which from its HEARTBEAT, as from a URL\'s vehicle)',
    )
    p.add_argument(
        '--record',
        metavar='DIR|FILE.mcap',
        type=Path,
        help='record every /ludo topic: a rosbag2 bag directory (DIR/DIR_0.mcap + metadata.yaml), '
        'or a bare MCAP file when the path ends in .mcap',
    )
    try:
        from ludo_bridge.live_view import add_foxglove_argument

        add_foxglove_argument(p, '; the run, live')
    except ImportError:  # an installation without ludo_bridge: no live view
        p.set_defaults(foxglove=None)
    p.add_argument(
        '--log-dir', metavar='DIR', type=Path, help='write each node\'s output to DIR/<node>.log'
    )
    p.add_argument(
        '--start-timeout', type=float, default=180.0, help='seconds for the graph to come up'
    )
    p.add_argument(
        '--stall-timeout',
        type=float,
        default=120.0,
        help='seconds without a finished episode = failure',
    )
    from ludo_bringup.priority import PRIORITIES

    p.add_argument(
        '--priority',
        choices=PRIORITIES,
        default='auto',
        help='scheduling priority of the graph\'s processes: rt = SCHED_RR, nice = nice -10 '
        '(where permitted, else the next; one line says so); auto = rt for a paced (--rate) or '
        'vehicle run, normal for a lock-step batch run',
    )
    p.add_argument('--no-progress', action='store_true')


def _add_box_options(p: argparse.ArgumentParser) -> None:
    """Where the box the patch is classified at comes from."""
    from ludo_sim.replay import BOX_SOURCES

    p.add_argument(
        '--boxes',
        choices=BOX_SOURCES,
        default='annotations',
        help="where the box the patch is classified at comes from: the dataset's annotations, "
        'or the detector (the replay publishes full frames, the detection node finds and '
        'tracks the target)',
    )
    p.add_argument(
        '--detector',
        metavar='PATH',
        help='with --boxes detector: the detector checkpoint (default '
        'ART/detector/split<k>/detector.pt)',
    )


def graph_priority(args: argparse.Namespace) -> Any:
    """The ``Priority`` the run's processes get (None: as started). ``auto`` is real time for a
    run that is, paced (``--rate``) or flying a vehicle; a lock-step batch run (the default
    ``--rate 0``), which keeps ~1.7 cores busy while it lasts, gets it for its start-up only
    unless ``--priority`` asks for more."""
    from ludo_bringup.priority import Priority

    if args.priority == 'normal':
        return None
    lock_step = not args.rate and getattr(args, 'vehicle', 'none') == 'none'
    return Priority(args.priority, startup_only=args.priority == 'auto' and lock_step)


def run(args: argparse.Namespace) -> int:
    from ludo_policy.methods import HEURISTIC_NAMES
    from ludo_sim.aod.options import env_config_from_args

    fail = functools.partial(cli_fail, 'run')  # fail(message, code): one `ludo run: ...` line

    if args.method and args.method not in HEURISTIC_NAMES:
        return fail(
            f'--method {args.method!r}: '
            f'known methods are {", ".join(HEURISTIC_NAMES)} (or --policy RUN/)',
            EXIT_USAGE,
        )
    # this process first: its checks and imports come before the graph's start-up
    priority = graph_priority(args)
    if priority is not None:
        priority.apply(os.getpid())
    code = _refuse_flags(args, fail)
    if code is not None:
        return code
    try:
        config = env_config_from_args(args)
        plan = graph_for(args)
        check_overrides(args)
    except ValueError as exc:
        return fail(str(exc), EXIT_USAGE)
    tables = _checked_inputs(args, fail)
    if isinstance(tables, int):
        return tables
    print(f'ludo run: serving {_served(args)}', file=sys.stderr, flush=True)
    if args.foxglove:
        view = plan.params[LIVE_VIEW.name]
        print(
            f'ludo run: live view on ws://{view["host"]}:{view["port"]} (Foxglove: Open '
            'connection -> Foxglove WebSocket)',
            file=sys.stderr,
            flush=True,
        )
    orch = Orchestrator(
        plan,
        args.episodes,
        progress=not args.no_progress,
        log_dir=args.log_dir,
        start_timeout=args.start_timeout,
        stall_timeout=args.stall_timeout,
        priority=priority,
    )
    code = orch.run()
    if code != EXIT_OK:
        return code
    return _report(orch, args, tables, config, fail)


def _refuse_flags(args: argparse.Namespace, fail: Any) -> int | None:
    """The exit code of a flag combination ``ludo run`` cannot start (None: it can)."""
    needs = (
        [n for n in VEHICLE_NODES if args.vehicle == 'emulator' or n.ros]
        if args.vehicle != 'none'
        else []
    )
    needs += [RECORDER] if args.record else []
    needs += [LIVE_VIEW] if args.foxglove else []
    missing = [n.executable for n in needs if not n.executable_path().is_file()]
    if missing:
        return fail(
            f'--vehicle/--record/--foxglove need {", ".join(missing)} '
            '(ludo_bridge), which this installation lacks',
            EXIT_USAGE,
        )
    if args.vehicle not in ('none', 'emulator') and ':' not in args.vehicle:
        return fail(
            f'--vehicle {args.vehicle!r}: '
            'use none, emulator or a MAVLink URL such as udpout:127.0.0.1:14550',
            EXIT_USAGE,
        )
    from ludo_msgs_py.rosenv import ros_env_problem

    problem = ros_env_problem(child_env())
    if problem:
        return fail(f'the ROS environment is broken: {problem}', EXIT_USAGE)
    if args.autopilot != 'ardupilot' and args.vehicle != 'emulator':
        return fail(
            f'--autopilot {args.autopilot}: only with --vehicle emulator (a URL\'s autopilot is '
            'read from its HEARTBEAT)',
            EXIT_USAGE,
        )
    if args.record and args.record.exists():
        return fail(
            f'--record {args.record}: exists (the recorder never overwrites a run)', EXIT_FAIL
        )
    return None


def _checked_inputs(args: argparse.Namespace, fail: Any) -> Any:
    """The run's tables, checked with the classifier and the dataset before any process
    starts; the exit code (an int) of the first problem instead."""
    from ludo_perception.cache import cache_dir
    from ludo_perception.sources import tables_data_problem
    from ludo_sim.aod.tables import load_tables

    try:
        tables = load_tables(args.artifacts, args.split, args.part)
    except FileNotFoundError as exc:
        return fail(str(exc), EXIT_FAIL)
    from ludo_sim.artifacts import classifier_path

    clf = Path(args.classifier) if args.classifier else classifier_path(args.artifacts, args.split)
    if not clf.is_file():
        return fail(
            f'no classifier at {clf}: run `ludo perception train --data ROOT --split {args.split} '
            f'--artifacts {args.artifacts}` first (or give --classifier)',
            EXIT_FAIL,
        )
    # the nodes would find these out only after the graph is up (or, for tables of another
    # world whose environment names match, never): checked here, before any process starts
    from ludo_perception.checkpoint import checkpoint_problem  # torch-free, as this process

    try:
        where = cache_dir(args.artifacts, args.split, args.part)
        problem = checkpoint_problem(clf) or (
            tables_data_problem(tables, args.data, where) if args.data else None
        )
    except (OSError, ValueError) as exc:
        return fail(str(exc), EXIT_USAGE)
    if problem:
        return fail(problem, EXIT_USAGE)
    problem = _boxes_problem(args)
    if problem:
        return fail(problem, EXIT_USAGE)
    return tables


def _boxes_problem(args: argparse.Namespace) -> str | None:
    """Why ``--boxes`` / ``--detector`` cannot run (None: they can)."""
    from ludo_perception.checkpoint import DETECTOR_FORMAT, checkpoint_problem

    if args.boxes != 'detector':
        return '--detector: only with --boxes detector' if args.detector else None
    if not args.data:
        return '--boxes detector: needs --data (the replay reads the full frames there)'
    problem = checkpoint_problem(detector_file(args), DETECTOR_FORMAT)
    if problem and not args.detector:
        problem += f' (`ludo detector train --split {args.split} --artifacts ...` or --detector)'
    return problem


def _report(orch: Any, args: argparse.Namespace, tables: Any, config: Any, fail: Any) -> int:
    """After a finished graph: the recording's check, the metrics table, the JSON."""
    from ludo_policy.cli import format_table, write_json

    if args.record:
        rc = orch.exit_codes.get(RECORDER.name)
        if rc != 0:
            return fail(
                f'mcap_recorder exited with {rc}: {args.record} may be incomplete '
                f'(`ludo bag recover` can restore it)',
                EXIT_FAIL,
            )
        print(f'recorded the run to {args.record}')
    payload, problems = build_results(orch, args, tables, config)
    for message in problems[:10]:
        print(f'ludo run: warning: {message}', file=sys.stderr)
    summary = payload[args.part]
    print(format_table(payload['config']['method'], {args.part: summary}))
    print(
        f'{len(summary["records"])} episodes through the graph in {summary["seconds"]:.1f} s '
        f'({summary["episodes_per_second"]} episodes/s; graph up in {orch.ready_seconds:.1f} s)'
    )
    if args.json:
        try:
            write_json(Path(args.json), payload)
        except OSError as exc:
            return fail(f'cannot write {args.json}: {exc}', EXIT_FAIL)
        print(f'wrote {args.json}')
    return EXIT_FAIL if problems else EXIT_OK
