"""Shared fixtures: ROS domain ids, localhost-only discovery, node env, the colcon build.

Every test that uses DDS takes its domain id from the ``domain_id`` (or ``module_domain_id``)
fixture: ids of 30..99 (``friction_control.commands.domains.TEST_DOMAINS``; ``run`` claims
its own from 100..200 unless ``ROS_DOMAIN_ID`` is set, and the tests that go through ``run``
set it to theirs), starting at an offset derived from the process id and going round the range
test by test (so a domain comes back only after all others, long after the nodes of its last
test are gone). Each is claimed with :func:`~friction_control.commands.domains.claim_domain`,
an exclusive lock file held while its test runs, the same lock ``run`` takes: concurrent pytest
sessions and ``run`` commands on this machine never share a domain.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Iterator

import pytest

from friction_control.commands.domains import claim_domain, DomainClaim, TEST_DOMAINS

_VENV_SHARE = Path(sys.prefix, 'share', 'ament_index')
if 'AMENT_PREFIX_PATH' not in os.environ and _VENV_SHARE.is_dir():
    os.environ['AMENT_PREFIX_PATH'] = sys.prefix  # pip wheels leave it unset
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config'
_next = [os.getpid() * 7]
"""Where the next claim starts looking, as an offset into the range."""


def _claim_domain() -> DomainClaim:
    """Lock a domain id no other test session or ``run`` on this machine holds."""
    claim = claim_domain(TEST_DOMAINS, start=_next[0])
    _next[0] = TEST_DOMAINS.index(claim.domain_id) + 1
    return claim


@pytest.fixture
def domain_id() -> Iterator[int]:
    """A ROS domain id of this test alone (locked until the test ends)."""
    with _claim_domain() as claim:
        yield claim.domain_id


@pytest.fixture(scope='module')
def module_domain_id() -> Iterator[int]:
    """A ROS domain id of this test module alone, for nodes its tests share (locked)."""
    with _claim_domain() as claim:
        yield claim.domain_id


@pytest.fixture
def node_env(domain_id: int, tmp_path: Path) -> dict[str, str]:
    """Environment for node subprocesses: this test's domain, localhost, logs in tmp_path."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_LOG_DIR'] = str(tmp_path / 'ros_log')
    env['PYTHONUNBUFFERED'] = '1'
    env['PYTHONPATH'] = os.pathsep.join(p for p in (str(REPO), env.get('PYTHONPATH')) if p)
    return env


@pytest.fixture
def ros_context(domain_id: int) -> Iterator[object]:
    """An initialised rclpy Context on this test's domain, shut down afterwards."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


COLCON = Path(sys.executable).with_name('colcon')
PACKAGE_FILES = ('setup.py', 'setup.cfg', 'package.xml')
PACKAGE_DIRS = ('resource', 'config', 'launch', 'friction_control')
"""What ``colcon build`` gets of the repository: the package without tests and run output."""


@pytest.fixture(scope='session')
def install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``colcon build`` of a copy of the package in a temporary workspace; its install base.

    Built once per session for every test of the installed layout and the ``ros2`` command
    line; skips when colcon is not installed beside this Python.
    """
    if not COLCON.exists():
        pytest.skip(f'colcon not installed next to {sys.executable}')
    base = tmp_path_factory.mktemp('colcon')
    src = base / 'src' / 'friction_control'
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '.git', 'runs', 'build', 'install',
                                    'log', '.pytest_cache', 'test')
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:
        shutil.copy2(REPO / name, src / name)
    for name in PACKAGE_DIRS:
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    proc = subprocess.run(
        [str(COLCON), '--log-base', str(base / 'log'), 'build', '--base-paths', str(base / 'src'),
         '--build-base', str(base / 'build'), '--install-base', str(base / 'install')],
        cwd=base, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return base / 'install'


def scenario_path(name: str) -> Path:
    """A scenario of config/; a missing one fails the test (a renamed config must not turn the
    lockstep, runner and node tests into skips)."""
    path = CONFIG / f'{name}.yaml'
    if not path.is_file():
        pytest.fail(f'scenario {name!r}: {path} does not exist (renamed or removed?)',
                    pytrace=False)
    return path


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Leave no shared-memory segments of the nodes the tests killed in /dev/shm."""
    from friction_control.testing.harness import remove_stale_shm_segments
    remove_stale_shm_segments()
