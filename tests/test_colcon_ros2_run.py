"""`colcon build` + `ros2 run` compatibility, without ros2cli.

Builds every package of ros2_ws/src with the venv's colcon into a temporary workspace, sources
install/setup.bash, and resolves each console script exactly as `ros2 run <pkg> <exe>` does:
``get_package_prefix(pkg) / 'lib' / pkg / exe`` through ament_index_python with
AMENT_PREFIX_PATH = the install prefixes + the venv. Each executable must exist, be executable,
and `--help` must exit 0. Console scripts are read from the installed metadata, not listed here.
"""

from __future__ import annotations

import configparser
import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / 'ros2_ws' / 'src'
VENV = REPO / '.venv'
COLCON = VENV / 'bin' / 'colcon'
PY_SITE = f'lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages'
HELP_TIMEOUT_S = 120

pytestmark = [pytest.mark.slow]


def source_packages() -> list[str]:
    return sorted(p.parent.name for p in SRC.glob('*/package.xml'))


def console_scripts(install: Path, pkg: str) -> list[str]:
    """Console scripts of `pkg` from its installed egg-info metadata."""
    infos = list((install / pkg / PY_SITE).glob(f'{pkg}-*.egg-info/entry_points.txt'))
    if not infos:
        return []
    parser = configparser.ConfigParser(delimiters=('=',))
    parser.optionxform = str  # script names are case-sensitive
    parser.read(infos[0])
    return sorted(parser['console_scripts']) if parser.has_section('console_scripts') else []


@pytest.fixture(scope='module')
def workspace(tmp_path_factory: pytest.TempPathFactory) -> dict:
    if not COLCON.exists():
        pytest.fail(
            f'{COLCON} is missing: run `bash scripts/setup.sh` (colcon-core/colcon-ros are pinned)'
        )
    ws = tmp_path_factory.mktemp('colcon')
    # The venv first on PATH: setuptools writes `#!<python>` of the interpreter running setup.py.
    env = dict(os.environ, PATH=f'{VENV / "bin"}{os.pathsep}{os.environ.get("PATH", "")}')
    t0 = time.monotonic()
    proc = subprocess.run(
        [
            str(COLCON),
            '--log-base',
            str(ws / 'log'),
            'build',
            '--base-paths',
            str(SRC),
            '--build-base',
            str(ws / 'build'),
            '--install-base',
            str(ws / 'install'),
            '--event-handlers',
            'console_direct-',
            'console_start_end-',
        ],
        cwd=ws,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    seconds = time.monotonic() - t0
    assert proc.returncode == 0, f'colcon build failed:\n{proc.stdout}\n{proc.stderr}'
    print(f'\ncolcon build of {len(source_packages())} packages: {seconds:.1f} s')
    install = ws / 'install'
    # What a user does before `ros2 run`: source the workspace on top of the ROS prefix (the venv).
    base = dict(env, AMENT_PREFIX_PATH=str(VENV))
    base.pop('PYTHONPATH', None)
    dump = subprocess.run(
        ['bash', '-c', f'source {install / "setup.bash"} && env -0'],
        env=base,
        capture_output=True,
        timeout=60,
        check=True,
    ).stdout
    sourced = dict(item.split('=', 1) for item in dump.decode().split('\0') if '=' in item)
    return {'install': install, 'env': sourced, 'seconds': seconds}


def test_colcon_built_every_package(workspace: dict) -> None:
    install = workspace['install']
    built = sorted(p.name for p in install.iterdir() if (p / 'share').is_dir())
    assert built == source_packages()


@pytest.mark.parametrize('pkg', source_packages())
def test_package_manifest_and_index(workspace: dict, pkg: str) -> None:
    root = ET.parse(SRC / pkg / 'package.xml').getroot()
    assert root.tag == 'package' and root.get('format') == '3', (
        f'{pkg}/package.xml must be format 3'
    )
    assert root.findtext('name') == pkg
    assert root.findtext('export/build_type') == 'ament_python', (
        f'{pkg}: build_type must be ament_python'
    )
    install = workspace['install']
    assert (install / pkg / 'share' / pkg / 'package.xml').is_file()
    assert (install / pkg / 'share/ament_index/resource_index/packages' / pkg).is_file()
    # The sourced environment puts the package prefix on AMENT_PREFIX_PATH (the `ros2 run` lookup).
    assert str(install / pkg) in workspace['env']['AMENT_PREFIX_PATH'].split(os.pathsep)


def _executables(workspace: dict) -> list[tuple[str, str]]:
    return [
        (pkg, exe)
        for pkg in source_packages()
        for exe in console_scripts(workspace['install'], pkg)
    ]


def test_console_scripts_resolve_and_start_like_ros2_run(
    workspace: dict, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ament_index_python.packages import get_package_prefix

    env = workspace['env']
    monkeypatch.setenv('AMENT_PREFIX_PATH', env['AMENT_PREFIX_PATH'])
    assert str(VENV) in env['AMENT_PREFIX_PATH'].split(os.pathsep), (
        'rclpy is indexed in the venv prefix'
    )
    found = _executables(workspace)
    assert ('ludo_bringup', 'ludo') in found, f'console scripts found: {found}'
    print('\nros2 run targets:', ', '.join(f'{pkg} {exe}' for pkg, exe in found))
    for pkg, exe in found:
        prefix = Path(get_package_prefix(pkg))
        assert prefix == workspace['install'] / pkg
        path = prefix / 'lib' / pkg / exe
        assert path.is_file(), f'ros2 run {pkg} {exe}: {path} missing (setup.cfg install_scripts?)'
        assert os.access(path, os.X_OK), f'{path} is not executable'
        shebang = path.read_text().splitlines()[0]
        assert shebang.startswith('#!') and Path(shebang[2:].split()[0]).parent == VENV / 'bin', (
            f'{path}: {shebang} does not run the venv interpreter'
        )
        proc = subprocess.run(
            [str(path), '--help'], env=env, capture_output=True, text=True, timeout=HELP_TIMEOUT_S
        )
        assert proc.returncode == 0, (
            f'ros2 run {pkg} {exe} --help exited {proc.returncode}:\n{proc.stderr[-2000:]}'
        )
        assert 'usage' in proc.stdout.lower(), (
            f'{exe} --help printed no usage:\n{proc.stdout[:500]}'
        )


def test_sourced_workspace_imports_the_installed_copy(workspace: dict) -> None:
    """After sourcing, Python finds the colcon-installed packages, not the editable source tree."""
    proc = subprocess.run(
        [str(VENV / 'bin' / 'python'), '-c', 'import ludo_bringup; print(ludo_bringup.__file__)'],
        env=workspace['env'],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert Path(proc.stdout.strip()).is_relative_to(workspace['install'] / 'ludo_bringup')
