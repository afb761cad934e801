"""``ludo doctor``: check an installation the way ``ros2 doctor`` does.

Every check is a plain function returning :class:`CheckResult` (or a list of them), so tests and
other tools call them without the CLI. Checks read the environment the *user* gave (the ``ludo``
CLI fills in LUDO's ROS defaults for its own process, which must not hide a shell that would let
other ROS processes multicast).

Anything that imports rclpy runs in a child process: a wrong ``RMW_IMPLEMENTATION`` makes rcl
abort the importing process (exit 102), and the doctor must survive to say so. The child that
starts rclpy (init, node, publisher, shutdown) runs only when discovery is LOCALHOST, so the
doctor itself never multicasts.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import json
import os
import re
import subprocess
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from ludo_msgs_py.cli_types import add_json_or_stdout
from ludo_msgs_py.packages import PACKAGES
from ludo_msgs_py.rosenv import DOMAIN_ID_MAX, installed_rmw_implementations

OK, WARN, FAIL, SKIP = 'OK', 'WARN', 'FAIL', 'SKIP'

ROS_MODULES = ('rclpy', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'ament_index_python')
# import name -> distribution name (for the version and the requirements.txt pin)
LIBRARIES = {
    'torch': 'torch',
    'torchvision': 'torchvision',
    'cv2': 'opencv-python-headless',
    'pymavlink': 'pymavlink',
    'mcap': 'mcap',
    'mcap_ros2': 'mcap-ros2-support',
    'rosbags': 'rosbags',
    'foxglove': 'foxglove-sdk',
    'gymnasium': 'gymnasium',
    'numpy': 'numpy',
}
LUDO_PACKAGES = PACKAGES  # ludo_msgs_py.packages: the one list, lowest layer first
REQUIRED_PYTHON = (3, 11)
# Linux: domain ids above 101 collide with the ephemeral port range; above 232 do not map to ports.
DOMAIN_ID_SAFE_MAX = 101
PROBE_TIMEOUT_S = 60.0
ROS_ENV_FIX = (
    'export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (or run the command through scripts/ros-env)'
)


@dataclass(frozen=True)
class CheckResult:
    check: str
    status: str  # OK | WARN | FAIL | SKIP
    detail: str
    fix: str = ''


# --------------------------------------------------------------------------- child-process probes

# Imports every ROS module and loads one message's C type support (what a publisher needs).
_IMPORT_PROBE = r'''
import importlib, json, sys
out = {}
for name in sys.argv[1:]:
    try:
        m = importlib.import_module(name)
        out[name] = {'ok': True, 'where': getattr(m, '__file__', '') or ''}
    except Exception as exc:
        out[name] = {'ok': False, 'error': f'{type(exc).__name__}: {exc}'}
try:
    import rclpy
    from rclpy.type_support import check_for_type_support
    from std_msgs.msg import String
    from sensor_msgs.msg import Image
    from geometry_msgs.msg import PoseStamped
    for t in (String, Image, PoseStamped):
        check_for_type_support(t)
    out['_typesupport'] = {'ok': True}
    out['_rmw'] = rclpy.get_rmw_implementation_identifier()
except Exception as exc:
    out['_typesupport'] = {'ok': False, 'error': f'{type(exc).__name__}: {exc}'}
print('LUDO_PROBE ' + json.dumps(out))
'''

# Starts rclpy for real: init, node, publisher, one publish, clean shutdown.
_NODE_PROBE = r'''
import json
import rclpy
from std_msgs.msg import String
rclpy.init()
try:
    node = rclpy.create_node('ludo_doctor_probe')
    pub = node.create_publisher(String, 'ludo_doctor_probe', 10)
    pub.publish(String(data='ok'))
    out = {'node': node.get_fully_qualified_name(), 'domain_id': node.context.get_domain_id(),
           'rmw': rclpy.get_rmw_implementation_identifier()}
    node.destroy_node()
finally:
    rclpy.try_shutdown()
print('LUDO_PROBE ' + json.dumps(out))
'''


def _probe_env(environ: Mapping[str, str]) -> dict[str, str]:
    """The child's environment: the user's, but never without LOCALHOST discovery."""
    env = dict(environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def run_probe(
    code: str,
    environ: Mapping[str, str],
    args: Sequence[str] = (),
    timeout: float = PROBE_TIMEOUT_S,
) -> tuple[dict | None, str]:
    """Run ``code`` in a child Python; returns (its JSON result or None, error text)."""
    try:
        proc = subprocess.run(
            [sys.executable, '-c', code, *args],
            env=_probe_env(environ),
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return None, f'timed out after {timeout:.0f} s'
    for line in proc.stdout.splitlines():
        if line.startswith('LUDO_PROBE '):
            return json.loads(line[len('LUDO_PROBE ') :]), ''
    tail = ' | '.join(proc.stderr.strip().splitlines()[-3:]) or '(no output)'
    return None, f'child exited {proc.returncode}: {tail}'


# --------------------------------------------------------------------------------------- checks


def check_python(version: tuple[int, ...] | None = None) -> CheckResult:
    v = tuple(sys.version_info[:3]) if version is None else tuple(version)
    text = '.'.join(map(str, v))
    if tuple(v[:2]) == REQUIRED_PYTHON:
        return CheckResult('python', OK, f'{text} ({sys.executable})')
    return CheckResult(
        'python',
        FAIL,
        f'{text}; the ROS 2 Jazzy wheels are built for 3.11',
        'recreate the venv with Python 3.11: make clean && make setup',
    )


def check_discovery_range(environ: Mapping[str, str]) -> CheckResult:
    value = environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    name = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
    if value == 'LOCALHOST':
        return CheckResult(name, OK, 'LOCALHOST (discovery stays on this machine)')
    if value is None:
        detail = 'unset: Fast DDS would multicast discovery onto the network'
    else:
        detail = f'{value!r}: must be LOCALHOST here (other values multicast or disable discovery)'
    return CheckResult(name, FAIL, detail, ROS_ENV_FIX)


def check_domain_id(environ: Mapping[str, str]) -> CheckResult:
    raw = environ.get('ROS_DOMAIN_ID')
    if raw is None or raw == '':
        return CheckResult('ROS_DOMAIN_ID', OK, 'unset (domain 0)')
    fix = f'export ROS_DOMAIN_ID=<0..{DOMAIN_ID_SAFE_MAX}>'
    try:
        value = int(raw)
    except ValueError:
        return CheckResult('ROS_DOMAIN_ID', FAIL, f'{raw!r} is not an integer', fix)
    if 0 <= value <= DOMAIN_ID_SAFE_MAX:
        return CheckResult('ROS_DOMAIN_ID', OK, str(value))
    if DOMAIN_ID_SAFE_MAX < value <= DOMAIN_ID_MAX:
        return CheckResult(
            'ROS_DOMAIN_ID',
            WARN,
            f'{value}: above {DOMAIN_ID_SAFE_MAX} may clash with Linux ephemeral ports',
            fix,
        )
    return CheckResult('ROS_DOMAIN_ID', FAIL, f'{value} is outside 0..{DOMAIN_ID_MAX}', fix)


def check_ros_wheels(environ: Mapping[str, str]) -> list[CheckResult]:
    """ROS modules importable, message type support loadable, and the RMW rclpy loads."""
    result, error = run_probe(_IMPORT_PROBE, environ, ROS_MODULES)
    wanted_rmw = environ.get('RMW_IMPLEMENTATION')
    if result is None:
        installed = ', '.join(installed_rmw_implementations(environ)) or 'none found'
        fix = (
            f'unset RMW_IMPLEMENTATION or set it to an installed RMW ({installed})'
            if wanted_rmw
            else 'reinstall the ROS wheels: bash scripts/setup.sh'
        )
        return [CheckResult('ros: import rclpy', FAIL, error, fix)]
    out: list[CheckResult] = []
    for name in ROS_MODULES:
        r = result[name]
        if r['ok']:
            out.append(CheckResult(f'ros: {name}', OK, _short_path(r['where'])))
        else:
            out.append(
                CheckResult(
                    f'ros: {name}',
                    FAIL,
                    r['error'],
                    'reinstall the ROS wheels: bash scripts/setup.sh',
                )
            )
    ts = result['_typesupport']
    out.append(
        CheckResult(
            'ros: message type support',
            OK,
            'std_msgs, sensor_msgs, geometry_msgs C type support loads',
        )
        if ts['ok']
        else CheckResult(
            'ros: message type support', FAIL, ts['error'], 'reinstall ros-jazzy-common-interfaces'
        )
    )
    if ts['ok']:
        out.append(check_rmw(environ, result['_rmw']))
    return out


def check_rmw(environ: Mapping[str, str], loaded: str) -> CheckResult:
    wanted = environ.get('RMW_IMPLEMENTATION')
    if wanted is None:
        return CheckResult(
            'RMW implementation', OK, f'RMW_IMPLEMENTATION unset; rclpy loads {loaded}'
        )
    if wanted == loaded:
        return CheckResult(
            'RMW implementation', OK, f'RMW_IMPLEMENTATION={wanted}; rclpy loads {loaded}'
        )
    return CheckResult(
        'RMW implementation',
        FAIL,
        f'RMW_IMPLEMENTATION={wanted} but rclpy loads {loaded}',
        f'export RMW_IMPLEMENTATION={loaded}',
    )


def check_rclpy_node(environ: Mapping[str, str]) -> CheckResult:
    """Start rclpy in a child (init, node, publish, shutdown) — only with LOCALHOST discovery."""
    name = 'rclpy init/node/shutdown'
    if environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        return CheckResult(
            name, SKIP, 'not started: discovery is not LOCALHOST (it would multicast)', ROS_ENV_FIX
        )
    result, error = run_probe(_NODE_PROBE, environ)
    if result is None:
        return CheckResult(
            name, FAIL, error, 'run `ludo doctor` again after fixing the failures above'
        )
    return CheckResult(
        name, OK, f"{result['node']} on domain {result['domain_id']} via {result['rmw']}"
    )


def _pins(requirements: Path | None) -> dict[str, str]:
    if requirements is None or not requirements.is_file():
        return {}
    pins: dict[str, str] = {}
    for line in requirements.read_text().splitlines():
        m = re.match(r'^\s*([A-Za-z0-9_.\-]+)(\[[^\]]*\])?\s*==\s*([^\s;#]+)', line)
        if m:
            pins[m.group(1).lower().replace('_', '-')] = m.group(3)
    return pins


def find_requirements(start: Path | None = None) -> Path | None:
    """The repository's requirements.txt,
    when running from a source checkout (editable install)."""
    here = (start or Path(__file__)).resolve()
    for parent in here.parents:
        candidate = parent / 'requirements.txt'
        if candidate.is_file() and (parent / 'ros2_ws').is_dir():
            return candidate
    return None


def check_library(module: str, dist: str, pins: Mapping[str, str] | None = None) -> CheckResult:
    name = f'lib: {module}'
    try:
        importlib.import_module(module)
    except Exception as exc:  # any import failure is the finding
        return CheckResult(
            name, FAIL, f'import failed: {type(exc).__name__}: {exc}', 'bash scripts/setup.sh'
        )
    try:
        version = importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return CheckResult(
            name, WARN, f'imports, but distribution {dist!r} is not installed (vendored copy?)'
        )
    pin = (pins or {}).get(dist.lower())
    if pin is not None and version.split('+')[0] != pin.split('+')[0]:
        return CheckResult(
            name, WARN, f'{dist} {version}, requirements.txt pins {pin}', 'bash scripts/setup.sh'
        )
    return CheckResult(name, OK, f'{dist} {version}')


def check_cpu_threads() -> CheckResult:
    cores = os.cpu_count() or 1
    usable = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else cores
    try:
        import torch

        threads = torch.get_num_threads()
    except Exception as exc:
        return CheckResult(
            'cpu / torch threads', FAIL, f'cannot import torch: {exc}', 'bash scripts/setup.sh'
        )
    detail = f'{cores} cores ({usable} usable), torch uses {threads} threads'
    if threads > usable:
        return CheckResult(
            'cpu / torch threads',
            WARN,
            detail + ': oversubscribed',
            f'export OMP_NUM_THREADS={usable} (or torch.set_num_threads)',
        )
    return CheckResult('cpu / torch threads', OK, detail)


def check_ludo_package(package: str) -> CheckResult:
    name = f'ludo: {package}'
    try:
        module = importlib.import_module(package)
    except Exception as exc:
        return CheckResult(
            name, FAIL, f'import failed: {type(exc).__name__}: {exc}', 'bash scripts/setup.sh'
        )
    try:
        version = importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        version = '?'
    return CheckResult(name, OK, f'{version} {_short_path(getattr(module, "__file__", "") or "")}')


def check_ludo_commands() -> list[CheckResult]:
    """Every `ludo` subcommand's module loads (a missing part is a WARN:
    it may not be built yet)."""
    from ludo_bringup import cli

    out = []
    for name, target in cli._command_table().items():
        try:
            cli._load(target)(argparse.ArgumentParser().add_subparsers())
        except Exception as exc:
            out.append(
                CheckResult(
                    f'command: ludo {name}',
                    WARN,
                    f'{target} does not load: {type(exc).__name__}: {exc}',
                    'a broken install: reinstall (bash scripts/setup.sh)',
                )
            )
        else:
            out.append(CheckResult(f'command: ludo {name}', OK, target))
    return out


def check_ament_prefix(environ: Mapping[str, str]) -> CheckResult:
    """`ros2 run`-style resolution needs rclpy's prefix (the venv) on AMENT_PREFIX_PATH."""
    value = environ.get('AMENT_PREFIX_PATH', '')
    prefixes = [p for p in value.split(os.pathsep) if p]
    indexed = [
        p
        for p in prefixes
        if (Path(p) / 'share/ament_index/resource_index/packages/rclpy').exists()
    ]
    if indexed:
        return CheckResult(
            'AMENT_PREFIX_PATH', OK, f'{len(prefixes)} prefixes; rclpy indexed in {indexed[0]}'
        )
    return CheckResult(
        'AMENT_PREFIX_PATH',
        WARN,
        'no prefix indexes rclpy (ament_index lookups will fail)',
        f'export AMENT_PREFIX_PATH={sys.prefix} for other ROS tools (ludo and its nodes set it)',
    )


def _short_path(path: str) -> str:
    home = str(Path(sys.prefix).parent)
    return path.replace(home + os.sep, '') if path else path


def run_checks(environ: Mapping[str, str] | None = None) -> list[CheckResult]:
    """All checks in report order, for the given (user) environment."""
    env = dict(os.environ if environ is None else environ)
    pins = _pins(find_requirements())
    steps: list[Callable[[], CheckResult | Iterable[CheckResult]]] = [
        check_python,
        lambda: check_discovery_range(env),
        lambda: check_domain_id(env),
        lambda: check_ros_wheels(env),
        lambda: check_rclpy_node(env),
        lambda: check_ament_prefix(env),
        *[(lambda m=m, d=d: check_library(m, d, pins)) for m, d in LIBRARIES.items()],
        check_cpu_threads,
        *[(lambda p=p: check_ludo_package(p)) for p in LUDO_PACKAGES],
        check_ludo_commands,
    ]
    results: list[CheckResult] = []
    for step in steps:
        r = step()
        results.extend([r] if isinstance(r, CheckResult) else r)
    return results


# ------------------------------------------------------------------------------------------- CLI


def format_table(results: Sequence[CheckResult]) -> str:
    rows = [('check', 'status', 'detail', 'fix')] + [
        (r.check, r.status, r.detail, r.fix if r.status != OK else '') for r in results
    ]
    widths = [min(max(len(row[i]) for row in rows), cap) for i, cap in enumerate((30, 6, 70, 200))]
    lines = []
    for n, row in enumerate(rows):
        cells = [row[i].ljust(widths[i]) if i < 3 else row[i] for i in range(4)]
        lines.append(' | '.join(cells).rstrip())
        if n == 0:
            lines.append('-+-'.join('-' * w for w in widths))
    return '\n'.join(lines)


def user_environment(environ: Mapping[str, str], defaulted: Iterable[str]) -> dict[str, str]:
    """The environment as the user gave it: without the defaults the ludo CLI filled in."""
    drop = set(defaulted)
    return {k: v for k, v in environ.items() if k not in drop}


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        'doctor',
        help='check the installation (ROS wheels, RMW, discovery, versions)',
        description='Check the installation the way `ros2 doctor` does: ROS wheels, rclpy '
        'start-up, RMW, discovery range, domain id, library versions, CPU threads, the LUDO '
        'packages. Exits 1 when any check FAILs.',
    )
    add_json_or_stdout(p, 'the results')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    env = user_environment(os.environ, getattr(args, 'ros_env_defaulted', ()))
    results = run_checks(env)
    failed = [r for r in results if r.status == FAIL]
    warned = [r for r in results if r.status == WARN]
    summary = {
        'ok': not failed,
        'fail': len(failed),
        'warn': len(warned),
        'checks': [asdict(r) for r in results],
    }
    if args.json == '-':
        print(json.dumps(summary, indent=2))
    else:
        print(format_table(results))
        print(f'\n{len(results)} checks: {len(failed)} FAIL, {len(warned)} WARN')
        if args.json:
            try:
                Path(args.json).write_text(json.dumps(summary, indent=2) + '\n')
            except OSError as exc:
                print(f'ludo doctor: cannot write {args.json}: {exc}', file=sys.stderr)
                return 1
    for r in failed:
        print(f'FAIL {r.check}: {r.detail}\n  fix: {r.fix}', file=sys.stderr)
    return 1 if failed else 0
