"""The package as ``colcon build`` installs it: ament index, share/, lib/<pkg>/ executables.

Builds a copy of the package with the venv's colcon, then starts each installed executable
the way ``ros2 run friction_control <x> --ros-args --params-file <scenario>`` does, from the
install prefix only (not the source tree), and stops it with SIGINT.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO

COLCON = Path(sys.executable).with_name('colcon')
EXECUTABLES = ('plant', 'controller', 'reference')
STARTED = {'plant': 'waiting for controller and reference', 'controller': 'controller: law',
           'reference': 'reference: sine', 'recorder': ''}
WAIT_S = 60.0  # bound on start-up, never a timing assertion


@pytest.fixture(scope='module')
def install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if not COLCON.exists():
        pytest.skip(f'colcon not installed next to {sys.executable}')
    base = tmp_path_factory.mktemp('colcon')
    src = base / 'src' / 'friction_control'
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '.git', 'runs', 'build', 'install',
                                    'log', '.pytest_cache', 'test')
    src.mkdir(parents=True)
    for name in ('setup.py', 'setup.cfg', 'package.xml'):
        shutil.copy2(REPO / name, src / name)
    for name in ('resource', 'config', 'friction_control'):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    proc = subprocess.run(
        [str(COLCON), '--log-base', str(base / 'log'), 'build', '--base-paths', str(base / 'src'),
         '--build-base', str(base / 'build'), '--install-base', str(base / 'install')],
        cwd=base, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return base / 'install'


def installed_env(install: Path, node_env: dict[str, str]) -> dict[str, str]:
    env = dict(node_env)
    prefix = install / 'friction_control'
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(prefix), sys.prefix])
    site = prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' / \
        'site-packages'
    env['PYTHONPATH'] = str(site)  # the installed package, not the source tree
    return env


def test_share_and_index(install: Path, node_env: dict[str, str]) -> None:
    env = installed_env(install, node_env)
    code = ('from ament_index_python.packages import get_package_share_directory as g; '
            'print(g("friction_control"))')
    proc = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                          text=True, cwd='/', timeout=60)
    assert proc.returncode == 0, proc.stderr
    share = Path(proc.stdout.strip())
    assert share == install / 'friction_control' / 'share' / 'friction_control'
    assert (share / 'package.xml').is_file()
    configs = {p.name for p in (share / 'config').glob('*.yaml')}
    assert configs == {p.name for p in (REPO / 'config').glob('*.yaml')}
    assert 'paper_fig3_full_state.yaml' in configs
    lib = install / 'friction_control' / 'lib' / 'friction_control'
    for name in EXECUTABLES:
        assert os.access(lib / name, os.X_OK), name


@pytest.mark.parametrize('name', EXECUTABLES + ('recorder',))
def test_executable_starts_and_stops_on_sigint(install: Path, node_env: dict[str, str],
                                               tmp_path: Path, name: str) -> None:
    exe = install / 'friction_control' / 'lib' / 'friction_control' / name
    if name == 'recorder' and not exe.exists():
        pytest.skip('recorder not part of this build')
    env = installed_env(install, node_env)
    scenario = (install / 'friction_control' / 'share' / 'friction_control' / 'config' /
                'paper_fig3_full_state.yaml')
    args = [str(exe), '--ros-args', '--params-file', str(scenario)]
    if name == 'recorder':
        args += ['-p', f'output:={tmp_path / "rec.mcap"}']
    log = tmp_path / f'{name}.log'
    with open(log, 'wb') as out:
        proc = subprocess.Popen(args, env=env, cwd=tmp_path, stdout=out,
                                stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + WAIT_S
            while STARTED[name] not in log.read_text() or not log.read_text():
                assert proc.poll() is None, log.read_text()
                assert time.monotonic() < deadline, log.read_text()
                time.sleep(0.1)
            time.sleep(0.5)
            proc.send_signal(signal.SIGINT)
            code = proc.wait(timeout=WAIT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    text = log.read_text()
    assert code in (0, -signal.SIGINT, 130), text
    assert 'Traceback' not in text, text
