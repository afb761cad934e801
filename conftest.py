"""Test-suite guards shared by every test under tests/ and ros2_ws/src/*/test.

The suite refuses to start without LOCALHOST discovery (DDS would multicast onto the network),
and gives each test run its own ROS_DOMAIN_ID so concurrent runs on one machine do not see each
other. Subprocesses inherit both. Under pytest-xdist (``scripts/run-tests.sh`` runs ``-n 3``) each
worker process has a domain of its own (the run's, shifted by the worker's number), so the ROS
tests of two workers never discover each other's nodes, and the tests of a module that share a
module-scoped fixture (a built cache, a recorded bag, a browser) run on one worker, which builds
the fixture once (``--dist loadgroup``); every other test goes to whichever worker is free.

``build_once(name, build)``: an artifact built once per test run and shared by every worker
(under a run-wide lock: the first worker to ask builds it, the others wait and then read it).
``tiny_world``: the generator's ``tiny`` world on the paper's grid (seed 0), built that way for
the tests that read it (the round trip under tests/ and the synth test under ludo_sim).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import pickle
import shutil
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import pytest

# pytest rewrites the asserts of every test file it collects and keeps the result as bytecode
# beside it (__pycache__, ignored by git), unless bytecode is not to be written: with
# PYTHONDONTWRITEBYTECODE=1 in the environment (some shells and sandboxes set it) every test
# process (each xdist worker, the serial phase) rewrote all the test files again, ~3 s of CPU
# each. This process writes it; its children (nodes, CLI subprocesses) keep the variable.
sys.dont_write_bytecode = False


def pytest_configure(config: pytest.Config) -> None:
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        raise pytest.UsageError(
            'ROS_AUTOMATIC_DISCOVERY_RANGE must be LOCALHOST for the LUDO tests (DDS must not '
            'multicast onto the network). Run `make test`, '
            'or prefix the command with scripts/ros-env.'
        )
    if 'LUDO_TEST_DOMAIN_ID' not in os.environ:
        # 1..100: valid Fast DDS domains on Linux with room for many participants each. The
        # xdist workers inherit it from the controller, which configures first.
        os.environ['LUDO_TEST_DOMAIN_ID'] = str(1 + os.getpid() % 100)
    os.environ['ROS_DOMAIN_ID'] = str(worker_domain_id(int(os.environ['LUDO_TEST_DOMAIN_ID'])))
    if os.environ.get('PYTEST_XDIST_WORKER'):
        # one core per worker: torch's default of every core in two workers oversubscribes the
        # machine and starves the other worker's real-time tests (the vehicle emulator's
        # setpoint-stream and failsafe timings); a test or command asking for N threads gets N
        os.environ.setdefault('OMP_NUM_THREADS', '1')
    # the serial-test list of scripts/run-tests.sh is this run's alone: a pytest that a test
    # starts (tests/test_xdist_workers.py) must neither write nor read it
    _SERIAL_MODULES[0] = os.environ.get('LUDO_SERIAL_MODULES') or None
    if os.environ.get('PYTEST_XDIST_WORKER') or os.environ.get('LUDO_TEST_PHASE') == 'serial':
        os.environ.pop('LUDO_SERIAL_MODULES', None)
    # pytest-xdist declares it; without xdist (-p no:xdist) the groups below are inert
    config.addinivalue_line('markers', 'xdist_group(name): run on the same xdist worker')


# The integration tier (`make test-fast` leaves it out, `make test` runs it): what a test does,
# not how long it took once. Every test marked ``ros`` (rclpy/DDS) or ``serial`` (real-time
# timings) is in it, and the tests below, by module or by test (a parametrized test with every
# parameter), each with what puts it there. A test is in exactly one tier: ``slow`` (end to end),
# else ``integration``, else the fast tier (unit and in-process tests). A test marked
# ``@pytest.mark.integration`` in its file is in it too.
INTEGRATION = {
    # the vehicle emulator flown over MAVLink sockets in real time
    'tests/test_bridge_mavlink.py': 'real-time flights',
    'tests/test_autopilot_manners.py': 'real-time flights',
    # training loops (policy learners, classifiers, detectors) and what trains before it reads
    'ros2_ws/src/ludo_policy/test/test_learners.py': 'trains learners',
    'ros2_ws/src/ludo_policy/test/test_references.py': 'trains through the CLI',
    'ros2_ws/src/ludo_policy/test/test_train_cli.py': 'trains through the CLI',
    'ros2_ws/src/ludo_policy/test/test_probe.py': 'trains probes and a world model',
    'ros2_ws/src/ludo_policy/test/test_fitted_q.py': 'fits Q networks',
    'ros2_ws/src/ludo_policy/test/test_compare.py::test_curves_plot_from_real_runs': 'trains',
    'ros2_ws/src/ludo_perception/test/test_train.py': 'trains classifiers',
    'ros2_ws/src/ludo_perception/test/test_detector.py::'
    'test_training_at_smoke_budget_learns_and_round_trips': 'trains a detector',
    'ros2_ws/src/ludo_perception/test/test_detector.py::test_a_time_limit_ends_training_early': (
        'trains a detector'
    ),
    # worlds, caches and full-size backbones built
    'ros2_ws/src/ludo_sim/test/test_synth_occluders.py': 'generates worlds',
    'ros2_ws/src/ludo_sim/test/test_synth_world.py::'
    'test_same_seed_same_bytes_whatever_the_worker_count': 'generates three worlds',
    'ros2_ws/src/ludo_perception/test/test_cache.py': 'builds per-view caches',
    'ros2_ws/src/ludo_perception/test/test_inference.py::'
    'test_the_cache_records_its_inference_path_and_rebuilds_on_a_change': 'builds caches',
    'ros2_ws/src/ludo_perception/test/test_inference.py::'
    'test_every_path_agrees_with_fp32_on_a_fixed_batch': 'converts a backbone per engine',
    'ros2_ws/src/ludo_perception/test/test_models.py::test_forward_shape_on_small_inputs': (
        'every backbone at full size'
    ),
    'ros2_ws/src/ludo_perception/test/test_models.py::test_backbones_give_pooled_features': (
        'every backbone at full size'
    ),
    'ros2_ws/src/ludo_perception/test/test_perception_core.py::'
    'test_features_need_the_training_caches_backbone': 'builds a cache',
    'ros2_ws/src/ludo_policy/test/test_benchmark_report.py': 'generates a world, renders pages',
    'ros2_ws/src/ludo_sim/test/test_stats.py::test_stats_cli_writes_json_and_plots': 'plots',
    # the real CLI or pytest in subprocesses, one per case
    'tests/test_bad_input.py': 'the CLI in subprocesses',
    'tests/test_xdist_workers.py': 'pytest -n 2 in a subprocess',
    'tests/test_resnet_copy.py::test_a_checkpoint_loads_without_torchvision': 'a subprocess',
    'tests/test_openvino_cache.py': 'converts a model',
}


def _integration(item: pytest.Item, root: Path) -> bool:
    if any(item.get_closest_marker(m) is not None for m in ('ros', 'serial', 'integration')):
        return True
    nodeid = item.nodeid
    if nodeid.startswith('..') or os.path.isabs(nodeid.split('::')[0]):
        with contextlib.suppress(ValueError):  # collected from another rootdir: its real path
            nodeid = '::'.join([item.path.relative_to(root).as_posix(), *nodeid.split('::')[1:]])
    name = nodeid.split('[')[0]
    module = name.split('::')[0]
    return module in INTEGRATION or name in INTEGRATION


_SERIAL_MODULES: list[str | None] = [None]  # LUDO_SERIAL_MODULES as this process started


def _serial_modules_file() -> Path | None:
    return Path(_SERIAL_MODULES[0]) if _SERIAL_MODULES[0] else None


def _write_serial_modules(serial: Iterable[pytest.Item]) -> None:
    """The parallel phase writes which test files hold the serial tests (every worker the same
    list: write, then rename), so the serial phase collects those files only, not the suite."""
    out = _serial_modules_file()
    if out is None:
        return
    paths = sorted({str(item.path) for item in serial})
    part = out.with_name(f'{out.name}.{os.getpid()}')
    part.write_text(json.dumps(paths))
    part.replace(out)


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    # the serial phase: skip the test files the parallel phase found no serial test in (no list
    # written, e.g. that phase stopped before collecting: collect everything, as before)
    if os.environ.get('LUDO_TEST_PHASE') != 'serial':
        return None
    listed = _serial_modules_file()
    if listed is None or not listed.is_file():
        return None
    name = collection_path.name
    if collection_path.is_dir() or not (name.startswith('test_') and name.endswith('.py')):
        return None
    return str(collection_path) not in json.loads(listed.read_text()) or None


def worker_domain_id(run_domain: int, worker: str | None = None) -> int:
    """The ROS domain of this test process: the run's own, or under xdist worker ``gwN`` the
    run's shifted by N + 1 (wrapping within 1..100), so no two workers of a run share one."""
    worker = os.environ.get('PYTEST_XDIST_WORKER') if worker is None else worker
    if not worker:
        return run_domain
    return 1 + (run_domain + int(worker.removeprefix('gw'))) % 100


@pytest.hookimpl(tryfirst=True)  # before -m deselects and xdist's own hook reads the groups
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    root = Path(__file__).resolve().parent
    for item in items:
        if item.get_closest_marker('slow') is None and _integration(item, root):
            item.add_marker(pytest.mark.integration)
        info = getattr(item, '_fixtureinfo', None)
        defs = info.name2fixturedefs.values() if info is not None else ()
        if any(d[-1].scope in ('module', 'class') for d in defs if d):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split('::')[0]))
    _long_modules_first(items)


def _long_modules_first(items: list[pytest.Item]) -> None:
    """The test files holding a slow or integration test first, then the fast tier's, each
    file's tests together and in their order (a stable sort). xdist hands out tests in this
    order: the long ones start early and the many short ones fill the end, instead of a long
    test handed out last running alone while the other workers have nothing left (the `map`
    learner test, ~20 s, was the last one of a run)."""
    rank: dict[str, int] = {}
    for item in items:
        module = item.nodeid.split('::')[0]
        long = any(item.get_closest_marker(m) is not None for m in ('slow', 'integration'))
        rank[module] = min(rank.get(module, 1), 0 if long else 1)
    items.sort(key=lambda item: rank[item.nodeid.split('::')[0]])


# after -m and -k chose: the serial tests that will run
@pytest.hookimpl(trylast=True, specname='pytest_collection_modifyitems')
def pytest_collection_modifyitems_phases(config: pytest.Config, items: list[pytest.Item]) -> None:
    # scripts/run-tests.sh runs the suite in two phases: the parallel one without the tests
    # marked serial, then those alone in one process (LUDO_TEST_PHASE unset: everything)
    phase = os.environ.get('LUDO_TEST_PHASE')
    if phase not in ('parallel', 'serial'):
        return
    wanted = phase == 'serial'
    keep = [i for i in items if (i.get_closest_marker('serial') is not None) == wanted]
    dropped = [i for i in items if (i.get_closest_marker('serial') is not None) != wanted]
    if phase == 'parallel':
        _write_serial_modules(dropped)
    if dropped:
        config.hook.pytest_deselected(items=dropped)
        items[:] = keep


@contextlib.contextmanager
def _run_wide_lock(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` for the block (every xdist worker of a run sees the file)."""
    with open(path, 'a') as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _run_temp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The temporary folder of this whole test run: under xdist the parent of the worker's own
    (pytest-N/popen-gwK -> pytest-N); without xdist the session's own (whose parent is shared
    by every run)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get('PYTEST_XDIST_WORKER') else base


@pytest.fixture(scope='session')
def build_once(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., Path]:
    """``build_once(name, build) -> folder``: ``build(folder)`` runs once per test run, in the
    first worker to ask; the others wait on the lock, then get the same (read-only) folder. A
    build cut short (its worker failed) is started again from an empty folder."""

    def build_once_(name: str, build: Callable[[Path], None]) -> Path:
        run_temp = _run_temp(tmp_path_factory)
        base, done = run_temp / name, run_temp / f'{name}.done'
        with _run_wide_lock(run_temp / f'{name}.lock'):
            if not done.exists():
                if base.exists():
                    shutil.rmtree(base)
                base.mkdir(parents=True)
                build(base)
                done.write_text(
                    json.dumps({'built_by': os.environ.get('PYTEST_XDIST_WORKER', '')})
                )
        return base

    return build_once_


def _build_tiny_world(base: Path) -> None:
    from ludo_sim.synth.presets import get_preset
    from ludo_sim.synth.world import generate_world

    summary = generate_world(
        base / 'ludo-tiny', get_preset('tiny'), seed=0, workers=2, progress=False
    )
    (base / 'summary.pkl').write_bytes(pickle.dumps(summary))


@pytest.fixture(scope='session')
def tiny_world(build_once) -> tuple[Path, Any]:
    """(root, WorldSummary) of ``generate_world(root, get_preset('tiny'), seed=0)``: the paper's
    11 x 11 x 5 grid, every class and occlusion level (~35 s of CPU: built once per run). The
    tests only read it."""
    base = build_once('tiny_world', _build_tiny_world)
    return base / 'ludo-tiny', pickle.loads((base / 'summary.pkl').read_bytes())
