"""House rules every package must keep, checked fast (no colcon, no DDS).

- setup.cfg puts scripts in lib/<pkg> (what `ros2 run` looks up), the ament marker exists, the
  maintainer e-mail is one colcon accepts (it silently drops a manifest with an invalid one),
  setup.py and package.xml agree on name and version;
- the entry points declared in setup.py are the ones installed in the venv (else: run
  `bash scripts/setup.sh`) and each one loads to a callable;
- core logic imports without rclpy: only ROS node modules (`*_node.py`) may import it at import
  time.
"""

from __future__ import annotations

import ast
import configparser
import importlib.metadata
import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'src'
PACKAGES = sorted(p.parent.name for p in SRC.glob('*/package.xml'))
EMAIL = re.compile(r'^[A-Za-z0-9._%+-]+@[A-Za-z0-9.-]+\.[A-Za-z]{2,}$')


def setup_keywords(pkg: str) -> dict:
    """Literal keyword arguments of the setup() call in setup.py (package_name resolved)."""
    tree = ast.parse((SRC / pkg / 'setup.py').read_text())
    names = {
        t.id: ast.literal_eval(n.value)
        for n in tree.body
        if isinstance(n, ast.Assign)
        for t in n.targets
        if isinstance(t, ast.Name) and isinstance(n.value, ast.Constant)
    }
    call = next(
        n
        for n in ast.walk(tree)
        if isinstance(n, ast.Call) and getattr(n.func, 'id', '') == 'setup'
    )
    out = {}
    for kw in call.keywords:
        if isinstance(kw.value, ast.Name) and kw.value.id in names:
            out[kw.arg] = names[kw.value.id]
        else:
            try:
                out[kw.arg] = ast.literal_eval(kw.value)
            except ValueError:
                pass  # computed values (glob(...), find_packages()) are not compared here
    return out


def test_six_packages() -> None:
    assert PACKAGES == sorted(
        [
            'ludo_msgs_py',
            'ludo_sim',
            'ludo_perception',
            'ludo_policy',
            'ludo_bridge',
            'ludo_bringup',
        ]
    )


@pytest.mark.parametrize('pkg', PACKAGES)
def test_ament_python_layout(pkg: str) -> None:
    cfg = configparser.ConfigParser()
    cfg.read(SRC / pkg / 'setup.cfg')
    assert cfg.get('develop', 'script_dir', fallback=None) == f'$base/lib/{pkg}', (
        f'{pkg}/setup.cfg [develop]'
    )
    assert cfg.get('install', 'install_scripts', fallback=None) == f'$base/lib/{pkg}', (
        f'{pkg}/setup.cfg [install]'
    )
    assert (SRC / pkg / 'resource' / pkg).is_file(), (
        f'{pkg}/resource/{pkg} (ament index marker) missing'
    )
    assert (SRC / pkg / pkg / '__init__.py').is_file()


@pytest.mark.parametrize('pkg', PACKAGES)
def test_manifest_agrees_with_setup_py(pkg: str) -> None:
    root = ET.parse(SRC / pkg / 'package.xml').getroot()
    kw = setup_keywords(pkg)
    assert kw['name'] == pkg == root.findtext('name')
    assert kw['version'] == root.findtext('version'), (
        f'{pkg}: setup.py and package.xml versions differ'
    )
    for m in root.findall('maintainer'):
        assert EMAIL.match(m.get('email', '')), (
            f'{pkg}/package.xml: maintainer e-mail {m.get("email")!r} is invalid'
        )


@pytest.mark.parametrize('pkg', PACKAGES)
def test_declared_entry_points_are_installed_and_load(pkg: str) -> None:
    declared = {
        group: sorted(entries)
        for group, entries in setup_keywords(pkg).get('entry_points', {}).items()
        if entries
    }
    dist = importlib.metadata.distribution(pkg)
    installed: dict[str, list[str]] = {}
    for ep in dist.entry_points:
        installed.setdefault(ep.group, []).append(f'{ep.name} = {ep.value}')
    installed = {g: sorted(v) for g, v in installed.items()}
    normalise = {g: sorted(re.sub(r'\s*=\s*', ' = ', e) for e in v) for g, v in declared.items()}
    assert installed == normalise, (
        f'{pkg}: setup.py entry points differ from the venv: run `bash scripts/setup.sh`'
    )
    for ep in dist.entry_points:
        target = ep.load()
        assert callable(target), f'{pkg}: entry point {ep.name} = {ep.value} is not callable'


def _modules(pkg: str) -> list[str]:
    base = SRC / pkg
    mods = []
    for path in sorted((base / pkg).rglob('*.py')):
        rel = path.relative_to(base).with_suffix('')
        if rel.name == '__init__':
            rel = rel.parent
        mods.append('.'.join(rel.parts))
    return mods


_RCLPY_PROBE = r'''
import importlib, json, sys
offenders, errors = [], {}
for name in sys.argv[1:]:
    before = 'rclpy' in sys.modules
    try:
        importlib.import_module(name)
    except Exception as exc:
        errors[name] = f'{type(exc).__name__}: {exc}'
        continue
    if not before and 'rclpy' in sys.modules:
        offenders.append(name)
        for m in [m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.')]:
            del sys.modules[m]
print(json.dumps({'offenders': offenders, 'errors': errors}))
'''


@pytest.mark.slow  # imports every module of the workspace (torch included) in a child process
def test_core_modules_import_without_rclpy() -> None:
    core = [
        m for pkg in PACKAGES for m in _modules(pkg) if not m.rsplit('.', 1)[-1].endswith('_node')
    ]
    proc = subprocess.run(
        [sys.executable, '-c', _RCLPY_PROBE, *core], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not result['errors'], f'modules that do not import: {result["errors"]}'
    assert not result['offenders'], (
        f'these modules import rclpy at import time (only *_node.py may): {result["offenders"]}'
    )
