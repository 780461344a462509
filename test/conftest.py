"""Shared fixtures: ROS domain ids, localhost-only discovery, node env, the colcon build.

Every test that uses DDS takes its domain id from the ``domain_id`` (or ``module_domain_id``)
fixture: ids of 30..99 (``friction_control.supervisor.domains.TEST_DOMAINS``; ``run`` claims
its own from 100..200 unless ``ROS_DOMAIN_ID`` is set, and the tests that go through ``run``
set it to theirs), starting at an offset derived from the process id and going round the range
test by test (so a domain comes back only after all others, long after the nodes of its last
test are gone). Each is claimed with :func:`~friction_control.supervisor.domains.claim_domain`,
an exclusive lock file held while its test runs, the same lock ``run`` takes: concurrent pytest
sessions and ``run`` commands on this machine never share a domain.
"""
from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterator, Sequence, TYPE_CHECKING

from hypothesis import strategies as st
import numpy as np
import pytest

from friction_control.supervisor.domains import claim_domain, DomainClaim, TEST_DOMAINS
from friction_control.physics.forces import (BandLimitedNoise, ExternalForce,
                                             PiecewiseLinearForce, SineForce, SumForce,
                                             ZeroForce)

if TYPE_CHECKING:
    from rclpy.executors import Executor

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


# -- waits, node processes and logs shared by the tests of the nodes ---------------------------
WAIT_S = 30.0
"""Bound on discovery and delivery in the nodes' tests, never a timing assertion."""


def spin_until(executor: Executor, predicate: Callable[[], bool],
               timeout: float = WAIT_S) -> bool:
    """Spin ``executor`` until ``predicate()`` holds (True) or ``timeout`` s have passed
    (False): the bounded wait of the in-process DDS tests."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.01)
    return True


@contextlib.contextmanager
def node_process(module: str, args: Sequence[str], env: dict[str, str], log: Path,
                 timeout: float = WAIT_S) -> Iterator[subprocess.Popen]:
    """``python -m friction_control.nodes.<module> --ros-args <args>`` from the repository,
    its output in ``log``; on leaving, Ctrl-C (SIGINT) if it still runs, and it must then
    exit 0 within ``timeout`` s."""
    with open(log, 'wb') as out:
        proc = subprocess.Popen(
            [sys.executable, '-m', f'friction_control.nodes.{module}', '--ros-args', *args],
            env=env, cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=timeout) == 0, log.read_text()


def wait_for_log(proc: subprocess.Popen, log: Path, text: str, timeout: float = WAIT_S) -> None:
    """Poll ``log`` until it holds ``text`` or ``timeout`` s have passed; fail at once should
    ``proc`` exit first (the test then asserts what the log says)."""
    deadline = time.monotonic() + timeout
    while text not in log.read_text() and time.monotonic() < deadline:
        assert proc.poll() is None, log.read_text()
        time.sleep(0.1)


def children(pid: int) -> dict[int, str]:
    """The child processes of ``pid`` and their command lines (Linux /proc)."""
    found: dict[int, str] = {}
    for task in Path(f'/proc/{pid}/task').iterdir():
        for child in (task / 'children').read_text().split():
            try:
                cmdline = Path(f'/proc/{child}/cmdline').read_bytes().replace(b'\0', b' ')
            except OSError:
                continue
            found[int(child)] = cmdline.decode(errors='replace')
    return found


def node_pid(run_pid: int, node: str) -> int:
    """The pid of the process of node ``node`` among the children of ``run_pid`` (a ``run``)."""
    pids = [p for p, cmd in children(run_pid).items()
            if f'nodes.entry {node} ' in cmd or f'nodes.{node}_node' in cmd]
    assert len(pids) == 1, children(run_pid)
    return pids[0]


def log_line_time(log: str, message: str) -> float:
    """The time (s since the epoch) rcutils stamped on the plant's first log line starting
    with ``message``."""
    match = re.search(r'^\[\w+\] \[(\d+\.\d+)\] \[plant\]: ' + re.escape(message), log,
                      re.MULTILINE)
    assert match, f'no plant log line {message!r}'
    return float(match.group(1))


def teardown_hang(code: int, log: str) -> bool:
    """Whether a node's exit ``code`` and ``log`` are the known teardown hang: rcl's node
    destruction hung after the run and the shutdown watchdog ended it with 1, its stacks in
    the log (docs/limitations.md). Tests of other behaviour take it; the SIGINT test does not."""
    from friction_control.nodes.process import WATCHDOG_MARKER
    return code == 1 and WATCHDOG_MARKER in log and 'destroy_node' in log


# -- hypothesis strategies shared by the plant's property tests --------------------------------
@st.composite
def external_forces(draw: st.DrawFn, max_gap: float) -> ExternalForce:
    """A random tau1(t): any of a sine, band-limited noise and a load profile whose times are
    at most ``max_gap`` s apart, summed (zero for none)."""
    terms = []
    if draw(st.booleans()):
        terms.append(SineForce(draw(st.floats(-3.0, 3.0)), draw(st.floats(0.0, 10.0)),
                               draw(st.floats(-3.0, 3.0))))
    if draw(st.booleans()):
        terms.append(BandLimitedNoise(draw(st.floats(0.0, 2.0)), draw(st.floats(0.1, 20.0)),
                                      seed=draw(st.integers(0, 1000)),
                                      components=draw(st.integers(1, 8))))
    if draw(st.booleans()):
        n = draw(st.integers(1, 4))
        gaps = draw(st.lists(st.floats(0.01, max_gap), min_size=n, max_size=n))
        values = draw(st.lists(st.floats(-3.0, 3.0), min_size=n, max_size=n))
        terms.append(PiecewiseLinearForce(np.cumsum(gaps), values, hold=draw(st.booleans())))
    if not terms:
        return ZeroForce()
    return terms[0] if len(terms) == 1 else SumForce(tuple(terms))


TIERS = ('core', 'nodes', 'processes', 'install')
"""The tiers of pytest.ini, one per test file (its ``pytestmark`` line)."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Refuse to run a test file that carries no tier, or more than one: ``pytest -m core``
    must mean every core test, and only those."""
    wrong: dict[str, list[str]] = {}
    for item in items:
        tiers = sorted({m.name for m in item.iter_markers() if m.name in TIERS})
        if len(tiers) != 1:
            wrong.setdefault(str(item.path.relative_to(REPO)), tiers)
    if wrong:
        raise pytest.UsageError(
            'every test file takes exactly one tier of ' + ', '.join(TIERS) + ' (a line '
            '"pytestmark = pytest.mark.<tier>" after its imports): '
            + '; '.join(f'{path} has {tiers or "none"}' for path, tiers in sorted(wrong.items())))


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Leave no shared-memory segments of the nodes the tests killed in /dev/shm."""
    from friction_control.testing.harness import remove_stale_shm_segments
    remove_stale_shm_segments()
