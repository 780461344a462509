"""The real ``ros2`` command line and ``ros2 launch`` on the installed package, typed as a user.

conftest's ``install`` builds the package with colcon into a temporary workspace; every command
runs in the environment a user has after ``. install/setup.bash`` (bash sources the real
script on top of the venv's ``AMENT_PREFIX_PATH``, as ros2-tools/ros2-env.sh sets it), with
localhost discovery and a ROS domain of its own: this module's for the realtime pipeline its
tests share (``ros2 run`` of each node with the Fig. 3 scenario as ``--params-file``), the
test's for nodes a test starts itself. ``ros2`` is the venv's (requirements-ros2cli.txt), else
one on PATH; with neither the module skips, and under CI=true fails.

Verbs that have it run with ``--no-daemon``, so no daemon outlives a test (``ros2 daemon
stop`` runs anyway when a domain is done); a fresh ``ros2`` process sees the graph fill in
over a second or so, so graph queries are repeated within a bound. Each process runs in a
session of its own, is stopped with Ctrl-C as a terminal sends it (SIGINT to the group) and
killed with its children in ``finally``; every wait is bounded and no assertion is on wall
time (the rate is asserted loosely). Read-only verbs run side by side to keep the module short.

Issue-13 items these tests hold the nodes to (the fixes are in friction_control/nodes/):
item 4 ``test_param_dump_lists_the_parameters`` and ``test_param_get_cpu_affinity_answers``;
item 5 ``test_each_executable_prints_help``; item 8 ``test_controller_takes_integer_gains``;
item 9 ``test_echo_once_encoder_is_recent`` (realtime) and
``test_echo_once_clock_is_recent_in_lockstep``. Item 9's stale sample depends on timing
(whether ``--once`` takes its first sample before the publishers' stored history has all
arrived), so against transient-local publishers those two fail in some runs, not in all.
"""
from __future__ import annotations

import os
import pty
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Callable, Iterator, Sequence

import pytest
import yaml

from conftest import REPO
from friction_control.supervisor.processes import parameter_args, run_overrides
from friction_control.interface import (CLOCK_TOPIC, COMMAND_TOPIC, CONTROLLER_STATE_TOPIC,
                                        DIAGNOSTICS_TOPIC, ENCODER_TOPIC, GROUND_TRUTH_TOPIC,
                                        JOINT, REFERENCE_TOPIC)
from friction_control.nodes.qos import QOS, SUBSCRIPTION_QOS

pytestmark = pytest.mark.install

PACKAGE = 'friction_control'
EXECUTABLES = ('plant', 'controller', 'reference', 'recorder')
LOOP = ('reference', 'controller', 'plant')
"""Started in this order, as ``run`` starts them."""
NODES = {'/plant', '/controller', '/reference', '/recorder'}
LAUNCH_FILES = sorted(p.name for p in (REPO / 'launch').glob('*.launch.py'))
VENV_ROS2 = Path(sys.executable).with_name('ros2')
SCENARIO = 'paper_fig3_full_state.yaml'
RUN_S = 600.0
"""duration_s of the runs the tests start: longer than the module, so the plant never stops."""
COMMAND_S = 60.0
"""Bound on one ros2 command (never a timing assertion)."""
GRAPH_S = 60.0
"""Bound on nodes or topics showing in the graph of a fresh ros2 process."""
STOP_S = 20.0
"""Bound on a process stopping after Ctrl-C."""
HELP_S = 20.0
"""Bound on ``--help``: a node that starts instead never exits by itself."""
INTO_RUN_S = 12.0
"""How far into a run (s of the run's time) ``echo --once`` starts: past 10 s of history."""
RECENT_S = 1.0
"""Realtime: how much older than the newest sample the one ``echo --once`` prints may be."""
RECENT_LOCKSTEP_S = 2.0
"""Lockstep: the same in sim time, which runs several times faster than wall time there; a
stored sample from the publishers' history (1000 samples) is up to 10 s old."""
LOST = re.compile(r'A message was lost!!!\n\ttotal count change:\d+\n\ttotal count: \d+')
"""What ``ros2 topic echo`` prints when the reader saw a gap, amid the messages."""
ROS_LOG_LINE = re.compile(r'\[(?:DEBUG|INFO|WARN|ERROR|FATAL)\] \[\d+\.\d+\] \[')
REFUSED = re.compile(r'Setting parameter failed: (.+)')
PARAM_COMMAND = 'param'
SPIN = ('--spin-time', '3')
"""How long a ``list`` verb without the daemon waits for discovery: its default, 0.5 s, saw
one node of four for a minute of retries on a loaded CI machine."""
"""The ros2 verb whose commands are run again when they hang (see :func:`run_all`)."""


# -- the tools and the user's environment ----------------------------------------------------
@pytest.fixture(scope='module')
def ros2() -> str:
    """The ``ros2`` executable: the venv's, else one on PATH; skip (CI: fail) without one."""
    if VENV_ROS2.exists():
        return str(VENV_ROS2)
    found = shutil.which('ros2')
    if found:
        return found
    reason = (f'no ros2 command line: neither {VENV_ROS2} (pip install -r '
              f'requirements-ros2cli.txt) nor a ros2 on PATH')
    if os.environ.get('CI') == 'true':
        pytest.fail(f'{reason}; CI must run these tests')
    pytest.skip(reason)


@pytest.fixture(scope='module')
def user_env(ros2: str, install: Path) -> dict[str, str]:
    """The environment after ``. install/setup.bash`` in a shell with the venv activated."""
    env = dict(os.environ)
    if ros2 == str(VENV_ROS2):  # a fresh shell: the venv activated, its prefix in the index
        env.pop('PYTHONPATH', None)
        env['AMENT_PREFIX_PATH'] = sys.prefix
        env['VIRTUAL_ENV'] = sys.prefix
        env['PATH'] = os.pathsep.join([str(VENV_ROS2.parent), env.get('PATH', '')])
    proc = subprocess.run(['bash', '-c', '. "$0" && env -0', str(install / 'setup.bash')],
                          env=env, capture_output=True, timeout=COMMAND_S)
    assert proc.returncode == 0, proc.stderr.decode(errors='replace')
    sourced = dict(item.split('=', 1) for item in proc.stdout.decode().split('\0') if item)
    sourced.pop('_', None)
    return sourced


def domain_env(user_env: dict[str, str], domain: int, log_dir: Path) -> dict[str, str]:
    """The user's environment on one ROS domain, localhost only, ROS logs in ``log_dir``."""
    env = dict(user_env)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_LOG_DIR'] = str(log_dir)
    env['PYTHONUNBUFFERED'] = '1'
    return env


def share(install: Path) -> Path:
    """The installed share directory of the package."""
    return install / PACKAGE / 'share' / PACKAGE


# -- processes ---------------------------------------------------------------------------------
def kill_group(process: subprocess.Popen) -> None:
    """SIGKILL the process's session (it and every child), then reap it."""
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    try:
        process.wait(timeout=STOP_S)
    except subprocess.TimeoutExpired:
        pass


class Background:
    """A command in a session of its own, its output in a log file, stopped as Ctrl-C would.

    With ``terminal``, its input is a pseudo-terminal, as in a user's shell: ``ros2 launch``
    then leaves Ctrl-C to reach its nodes from the terminal, as it does there (with no
    terminal it sends them SIGINT itself).
    """

    def __init__(self, args: Sequence[str], env: dict[str, str], cwd: Path, log: Path, *,
                 terminal: bool = False) -> None:
        self.args = list(args)
        self.log = log
        self._out: IO[bytes] = open(log, 'wb')
        self._terminal = pty.openpty() if terminal else None
        stdin = self._terminal[1] if self._terminal else subprocess.DEVNULL
        self.process = subprocess.Popen(self.args, env=env, cwd=cwd, stdout=self._out,
                                        stderr=subprocess.STDOUT, stdin=stdin,
                                        start_new_session=True)

    def text(self) -> str:
        """Everything the command printed so far."""
        return self.log.read_text(errors='replace')

    def alive(self) -> bool:
        """Whether the command is still running."""
        return self.process.poll() is None

    def interrupt(self, wait: bool = True) -> int | None:
        """Ctrl-C (SIGINT to the whole session, as a terminal sends it); with ``wait``, the
        exit code, or None if it still runs after ``STOP_S``."""
        if self.alive():
            try:
                os.killpg(self.process.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        if not wait:
            return None
        try:
            return self.process.wait(timeout=STOP_S)
        except subprocess.TimeoutExpired:
            return None

    def close(self) -> None:
        """Kill whatever of the session is left and close the log (and the terminal)."""
        kill_group(self.process)
        self._out.close()
        for fd in self._terminal or ():
            os.close(fd)


class Lines:
    """A command whose output lines are read as they come, each with its arrival time."""

    def __init__(self, args: Sequence[str], env: dict[str, str], cwd: Path) -> None:
        self.lines: list[tuple[float, str]] = []
        self.process = subprocess.Popen(list(args), env=env, cwd=cwd, stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        start_new_session=True, text=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append((time.monotonic(), line.rstrip('\n')))

    def stamps(self) -> list[tuple[float, float]]:
        """(arrival, stamp in s) of each ``sec:``/``nanosec:`` pair printed so far."""
        found, sec = [], None
        for arrived, line in list(self.lines):
            key, _, value = line.strip().partition(': ')
            if key == 'sec':
                sec = int(value)
            elif key == 'nanosec' and sec is not None:
                found.append((arrived, sec + int(value) / 1e9))
                sec = None
        return found

    def text(self) -> str:
        """Everything printed so far."""
        return '\n'.join(line for _, line in list(self.lines))

    def finish(self, timeout: float) -> bool:
        """Wait (bounded) for the command to end and its output to be read; whether it did."""
        try:
            self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return False
        self._reader.join(timeout=STOP_S)
        return True

    def close(self) -> None:
        """Kill the command with its children."""
        kill_group(self.process)
        self._reader.join(timeout=STOP_S)


@dataclass
class Result:
    """A finished ros2 command: the exit code and what it printed (stdout and stderr)."""

    args: list[str]
    code: int
    out: str

    def __str__(self) -> str:
        return f'$ {" ".join(self.args)}  (exit {self.code})\n{self.out}'


def run_all(commands: Sequence[Sequence[str]], env: dict[str, str], cwd: Path,
            timeout: float = COMMAND_S) -> list[Result]:
    """Run the commands side by side; each must finish within ``timeout``.

    A ``ros2 param`` command still running at the bound is run once more, with a warning:
    ros2param waits for a service's answer without a bound (``spin_until_future_complete``
    in ros2param/api), so one request or answer lost in discovery hangs it for good (seen
    once in CI: a ``param describe`` hung while the five beside it were answered). A second
    hang fails the test."""
    results = side_by_side(commands, env, cwd, timeout)
    late = [i for i, result in enumerate(results) if result is None]
    hung = [' '.join(commands[i]) for i in late]
    assert all(PARAM_COMMAND in commands[i] for i in late), \
        f'still running after {timeout:g} s: {hung}'
    if late:
        warnings.warn(f'ros2param hung past {timeout:g} s, run once more: {hung}')
        for i, result in zip(late, side_by_side([commands[i] for i in late], env, cwd,
                                                timeout)):
            assert result is not None, f'still running after {timeout:g} s, twice: {hung}'
            results[i] = result
    return results  # type: ignore[return-value]  # no None is left


def side_by_side(commands: Sequence[Sequence[str]], env: dict[str, str], cwd: Path,
                 timeout: float) -> list[Result | None]:
    """Start the commands at once; each one's result, or None if it ran past ``timeout``
    (then it is killed, with its process group)."""
    started = [(list(args), subprocess.Popen(
        list(args), env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL, start_new_session=True, text=True)) for args in commands]
    deadline = time.monotonic() + timeout
    results: list[Result | None] = []
    try:
        for args, process in started:
            try:
                out, _ = process.communicate(timeout=max(0.1, deadline - time.monotonic()))
                results.append(Result(args, process.returncode, out))
            except subprocess.TimeoutExpired:
                results.append(None)
    finally:
        for _, process in started:
            kill_group(process)
            if process.stdout is not None:
                process.stdout.close()
    return results


def run(*args: str, env: dict[str, str], cwd: Path, timeout: float = COMMAND_S) -> Result:
    """Run one command to its end (bounded)."""
    return run_all([args], env, cwd, timeout)[0]


def until(attempt: Callable[[], Result], done: Callable[[Result], bool], what: str,
          bound_s: float = GRAPH_S, alive: Sequence[Background] = ()) -> Result:
    """Repeat ``attempt`` until ``done`` holds, failing after ``bound_s`` or if a node died."""
    deadline = time.monotonic() + bound_s
    while True:
        result = attempt()
        if done(result):
            return result
        for node in alive:
            assert node.alive(), f'{node.args} exited:\n{node.text()[-3000:]}'
        assert time.monotonic() < deadline, f'{what} not within {bound_s:g} s; last:\n{result}'
        time.sleep(0.5)


def node_names(result: Result) -> set[str]:
    """The node names ``ros2 node list`` printed."""
    return {line.strip() for line in result.out.splitlines() if line.startswith('/')}


def wait_for_nodes(ros2: str, env: dict[str, str], cwd: Path, names: set[str],
                   alive: Sequence[Background]) -> None:
    """Until ``ros2 node list`` shows every one of ``names`` (its first answers may be partial)."""
    until(lambda: run(ros2, 'node', 'list', *SPIN, '--no-daemon', env=env, cwd=cwd),
          lambda r: names <= node_names(r), f'nodes {sorted(names)} in ros2 node list',
          alive=alive)


def stop_daemon(ros2: str, env: dict[str, str], cwd: Path) -> None:
    """Stop this domain's ros2 daemon, should any verb have started one."""
    try:
        run(ros2, 'daemon', 'stop', env=env, cwd=cwd)
    except AssertionError:
        pass


def start_nodes(nodes: dict[str, Background], ros2: str, env: dict[str, str], cwd: Path,
                scenario: Path, mode: str, names: Sequence[str], *, recorders: int = 0) -> None:
    """``ros2 run friction_control <node> --ros-args --params-file <scenario>`` for each name,
    with the overrides ``python -m friction_control run`` gives the node in ``mode``; into
    ``nodes`` as each starts (so a failure midway still stops the ones started)."""
    for name in names:
        overrides = run_overrides(name, mode, RUN_S, recorders=recorders)
        if name == 'recorder':
            overrides['output'] = str(cwd / 'cli.mcap')
        args = [ros2, 'run', PACKAGE, name, '--ros-args', '--params-file', str(scenario),
                *parameter_args(overrides)]
        nodes[name] = Background(args, env, cwd, cwd / f'{name}.log')


def stop_nodes(nodes: dict[str, Background]) -> None:
    """Ctrl-C to every node at once, a bounded wait, then kill what is left."""
    for node in nodes.values():
        node.interrupt(wait=False)
    for node in nodes.values():
        node.interrupt()
        node.close()


# -- echoed messages ---------------------------------------------------------------------------
def echoed(out: str) -> list[dict]:
    """The messages ``ros2 topic echo`` printed, as YAML documents."""
    docs = LOST.sub('', out).split('\n---')
    return [yaml.safe_load(doc) for doc in docs if doc.strip() and ':' in doc]


def echo_once_lag(ros2: str, env: dict[str, str], cwd: Path, topic: str, msg_type: str,
                  field: str, into_run: Callable[[float], bool]) -> tuple[float, float]:
    """``ros2 topic echo --once topic`` once ``into_run(newest stamp)`` holds: the stamp it
    printed, and the newest a live (volatile) reader of the topic had printed by then (s).

    The live reader's lines are timed as they arrive, so "by then" is the moment the stamp
    of ``--once`` arrived, not when the command ended. The live reader is given the type;
    ``--once`` is typed as a user types it, so it chooses its QoS from the publishers it
    finds, and is repeated while it finds none yet (it then exits 1 at once)."""
    live = Lines([ros2, 'topic', 'echo', topic, msg_type, '--no-daemon', '--qos-durability',
                  'volatile', '--field', field], env, cwd)
    try:
        deadline = time.monotonic() + GRAPH_S
        while not (live.stamps() and into_run(live.stamps()[-1][1])):
            assert live.process.poll() is None, live.text()[-3000:]
            assert time.monotonic() < deadline, f'no {topic} far enough in:\n{live.text()[-3000:]}'
            time.sleep(0.1)
        deadline = time.monotonic() + GRAPH_S
        while True:
            once = Lines([ros2, 'topic', 'echo', '--once', topic, '--no-daemon'], env, cwd)
            try:
                assert once.finish(COMMAND_S), f'echo --once {topic} still running:\n{once.text()}'
            finally:
                once.close()
            if once.process.returncode == 0 and once.stamps():
                break
            assert time.monotonic() < deadline and 'not appear to be published' in once.text(), \
                once.text()
        arrived, printed = once.stamps()[0]
        newest = max(stamp for at, stamp in live.stamps() if at <= arrived)
        return printed, newest
    finally:
        live.close()


# -- the shared realtime pipeline --------------------------------------------------------------
@dataclass
class Pipeline:
    """The four nodes started with ``ros2 run`` in this module's domain, realtime."""

    ros2: str
    env: dict[str, str]
    cwd: Path
    scenario: Path
    nodes: dict[str, Background]
    ready: float
    """When all four were in the graph (monotonic s): the plant steps right after."""

    def ros2_all(self, *commands: Sequence[str]) -> list[Result]:
        """``ros2 <command>`` for each command, side by side."""
        return run_all([[self.ros2, *c] for c in commands], self.env, self.cwd)

    def ros2_until(self, command: Sequence[str], done: Callable[[Result], bool],
                   what: str) -> Result:
        """``ros2 <command>`` until ``done`` holds (the graph fills in), bounded."""
        return until(lambda: self.ros2_all(command)[0], done, what,
                     alive=list(self.nodes.values()))


@pytest.fixture(scope='module')
def realtime(ros2: str, user_env: dict[str, str], install: Path, module_domain_id: int,
             tmp_path_factory: pytest.TempPathFactory) -> Iterator[Pipeline]:
    """Recorder, reference, controller and plant, each ``ros2 run`` in realtime."""
    cwd = tmp_path_factory.mktemp('ros2_cli')
    env = domain_env(user_env, module_domain_id, cwd / 'ros_log')
    scenario = share(install) / 'config' / SCENARIO
    nodes: dict[str, Background] = {}
    try:
        start_nodes(nodes, ros2, env, cwd, scenario, 'realtime', ('recorder',) + LOOP,
                    recorders=1)
        wait_for_nodes(ros2, env, cwd, NODES, list(nodes.values()))
        yield Pipeline(ros2, env, cwd, scenario, nodes, time.monotonic())
    finally:
        stop_nodes(nodes)
        stop_daemon(ros2, env, cwd)


# -- ros2 pkg, ros2 run ------------------------------------------------------------------------
def test_pkg_finds_the_installed_executables(ros2: str, user_env: dict[str, str],
                                             install: Path, tmp_path: Path) -> None:
    prefix = install / PACKAGE
    index = user_env['AMENT_PREFIX_PATH'].split(os.pathsep)
    assert str(prefix) in index, index
    if ros2 == str(VENV_ROS2):
        assert sys.prefix in index, index
    site = prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' / \
        'site-packages'
    assert str(site) in user_env['PYTHONPATH'].split(os.pathsep)
    env = dict(user_env, ROS_LOG_DIR=str(tmp_path))
    executables, where = run_all([[ros2, 'pkg', 'executables', PACKAGE],
                                  [ros2, 'pkg', 'prefix', PACKAGE]], env, tmp_path)
    assert executables.code == 0, executables
    assert set(executables.out.split('\n')) - {''} == {f'{PACKAGE} {x}' for x in EXECUTABLES}
    assert where.code == 0 and where.out.strip() == str(prefix), where


def test_ros2_run_starts_each_node(realtime: Pipeline) -> None:
    for name, node in realtime.nodes.items():
        assert node.alive(), f'{name}:\n{node.text()}'
        assert 'Traceback' not in node.text(), node.text()
    result = realtime.ros2_until(['node', 'list', *SPIN, '--no-daemon'],
                                 lambda r: NODES <= node_names(r), 'all four nodes')
    assert node_names(result) == NODES, result


# -- ros2 topic --------------------------------------------------------------------------------
def test_topic_list_shows_the_topics_with_types(realtime: Pipeline) -> None:
    expected = {ENCODER_TOPIC: 'sensor_msgs/msg/JointState',
                COMMAND_TOPIC: 'sensor_msgs/msg/JointState',
                REFERENCE_TOPIC: 'trajectory_msgs/msg/JointTrajectory',
                GROUND_TRUTH_TOPIC: 'sensor_msgs/msg/JointState',
                CONTROLLER_STATE_TOPIC: 'sensor_msgs/msg/JointState',
                DIAGNOSTICS_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray'}

    def listed(r: Result) -> dict[str, str]:
        return dict(re.findall(r'^(/\S+) \[(\S+)\]$', r.out, re.MULTILINE))

    result = realtime.ros2_until(['topic', 'list', '-t', *SPIN, '--no-daemon'],
                                 lambda r: expected.keys() <= listed(r).keys(),
                                 'the package topics in ros2 topic list')
    assert {t: listed(result)[t] for t in expected} == expected, result
    assert CLOCK_TOPIC not in listed(result), 'no /clock in realtime'


def test_topic_hz_encoder_near_the_sample_rate(realtime: Pipeline) -> None:
    hz = Lines([realtime.ros2, 'topic', 'hz', ENCODER_TOPIC, '--window', '100'],
               realtime.env, realtime.cwd)
    try:
        deadline = time.monotonic() + GRAPH_S
        while len(re.findall(r'average rate: ([\d.]+)', hz.text())) < 3:
            assert hz.process.poll() is None, hz.text()
            assert time.monotonic() < deadline, f'no three rates from ros2 topic hz:\n{hz.text()}'
            time.sleep(0.2)
    finally:
        hz.close()
    rate = float(re.findall(r'average rate: ([\d.]+)', hz.text())[-1])
    assert 50.0 <= rate <= 150.0, hz.text()  # 100 Hz, loosely: a shared machine's rate drifts


def test_topic_echo_once_prints_an_encoder_sample(realtime: Pipeline) -> None:
    result = realtime.ros2_until(['topic', 'echo', '--once', ENCODER_TOPIC, '--no-daemon'],
                                 lambda r: r.code == 0 and 'header:' in r.out,
                                 'a sample from ros2 topic echo --once')
    message = echoed(result.out)[0]
    assert set(message['header']['stamp']) == {'sec', 'nanosec'}, result
    assert message['name'] == [JOINT], result
    assert len(message['position']) == 1 and len(message['velocity']) == 1, result


def endpoint_qos(result: Result) -> dict[tuple[str, str], tuple[str, str]]:
    """``ros2 topic info -v`` as {(node, endpoint type): (reliability, durability)}."""
    endpoints = {}
    for block in result.out.split('Node name: ')[1:]:
        fields = dict(re.findall(r'^\s*(Endpoint type|Reliability|Durability): (\w+)$', block,
                                 re.MULTILINE))
        if len(fields) == 3:
            endpoints[(block.split('\n', 1)[0].strip(), fields['Endpoint type'])] = (
                fields['Reliability'], fields['Durability'])
    return endpoints


def test_topic_info_verbose_shows_the_qos(realtime: Pipeline) -> None:
    """The QoS shown is the nodes' own: the publishers' profile, the loop's subscription
    profile, and the recorder's subscription matching what the plant offers (as rosbag2's)."""
    offered = (QOS.reliability.name, QOS.durability.name)
    expected = {('plant', 'PUBLISHER'): offered,
                ('controller', 'SUBSCRIPTION'): (SUBSCRIPTION_QOS.reliability.name,
                                                 SUBSCRIPTION_QOS.durability.name),
                ('recorder', 'SUBSCRIPTION'): offered}
    result = realtime.ros2_until(['topic', 'info', '-v', ENCODER_TOPIC, '--no-daemon'],
                                 lambda r: expected.keys() <= endpoint_qos(r).keys(),
                                 'plant, controller and recorder in ros2 topic info -v')
    assert 'Publisher count: 1' in result.out, result
    assert {k: endpoint_qos(result)[k] for k in expected} == expected, result


# -- ros2 node ---------------------------------------------------------------------------------
def info_sections(out: str) -> dict[str, set[str]]:
    """``ros2 node info`` as {section: names listed under it}."""
    sections: dict[str, set[str]] = {}
    current = None
    for line in out.splitlines():
        if line.startswith('  ') and not line.startswith('    '):
            current = line.strip().rstrip(':')
            sections[current] = set()
        elif line.startswith('    ') and current is not None:
            sections[current].add(line.strip().split(':')[0])
    return sections


def test_node_info_shows_topics_and_services(realtime: Pipeline) -> None:
    expected = {
        '/plant': {'Subscribers': {COMMAND_TOPIC},
                   'Publishers': {ENCODER_TOPIC, GROUND_TRUTH_TOPIC, DIAGNOSTICS_TOPIC},
                   'Service Servers': {'/plant/get_parameters', '/plant/set_parameters'}},
        '/controller': {'Subscribers': {ENCODER_TOPIC, REFERENCE_TOPIC},
                        'Publishers': {COMMAND_TOPIC, CONTROLLER_STATE_TOPIC, DIAGNOSTICS_TOPIC},
                        'Service Servers': {'/controller/set_parameters'}}}

    def shows(node: str) -> Callable[[Result], bool]:
        def check(result: Result) -> bool:
            sections = info_sections(result.out)
            return all(names <= sections.get(section, set())
                       for section, names in expected[node].items())
        return check

    for node in expected:  # a fresh process may see the node before all of its endpoints
        realtime.ros2_until(['node', 'info', node, '--no-daemon'], shows(node),
                            f'the topics and services of {node} in ros2 node info')


# -- ros2 param --------------------------------------------------------------------------------
def listed_parameters(result: Result) -> set[str]:
    """The names ``ros2 param list <node>`` printed."""
    return {line.strip() for line in result.out.splitlines() if line.startswith('  ')}


def param_list(realtime: Pipeline, node: str) -> set[str]:
    """``ros2 param list <node>`` (repeated while the node is not discovered yet)."""
    return listed_parameters(realtime.ros2_until(
        ['param', 'list', node, '--no-daemon'], lambda r: bool(listed_parameters(r)),
        f'ros2 param list {node}'))


def param(*words: str) -> list[str]:
    """``param <words> --no-daemon`` waiting up to the graph bound for the node."""
    return ['param', *words, '--no-daemon', '--timeout', str(int(GRAPH_S))]


def test_param_list_get_describe(realtime: Pipeline) -> None:
    plant, controller = param_list(realtime, '/plant'), param_list(realtime, '/controller')
    assert {'sample_period_s', 'timing_mode', 'command_timeout_s', 'cpu_affinity',
            'use_sim_time'} <= plant, plant
    assert {'g1', 'g2', 'law', 'variant', 'balance'} <= controller, controller
    period, mode, g2, law, timeout, gain = realtime.ros2_all(
        param('get', '/plant', 'sample_period_s'), param('get', '/plant', 'timing_mode'),
        param('get', '/controller', 'g2'), param('get', '/controller', 'law'),
        param('describe', '/plant', 'command_timeout_s'), param('describe', '/controller', 'g1'))
    assert period.out.strip() == 'Double value is: 0.01', period
    assert mode.out.strip() == 'String value is: realtime', mode
    assert g2.out.strip() == 'Double value is: 1.0', g2
    assert law.out.strip() == 'String value is: force_balance', law
    for result, name in ((timeout, 'command_timeout_s'), (gain, 'g1')):
        assert f'Parameter name: {name}' in result.out, result
        assert 'Type: double' in result.out, result
        assert re.search(r'Description: \S', result.out), result
        assert 'Max value:' in result.out, result
    assert 'Max value: 1000.0' in timeout.out, timeout


def test_param_set_takes_valid_values_and_refuses_out_of_range(realtime: Pipeline) -> None:
    try:
        for result in realtime.ros2_all(param('set', '/controller', 'g1', '3.0'),
                                        param('set', '/plant', 'command_timeout_s', '0.6')):
            assert result.out.strip() == 'Set parameter successful', result
        unstable, too_long = realtime.ros2_all(
            param('set', '/controller', 'g1', '-1.0'),
            param('set', '/plant', 'command_timeout_s', '5000.0'))
        reason = REFUSED.search(unstable.out)
        assert reason and 'g1' in reason.group(1), unstable  # the stability condition
        reason = REFUSED.search(too_long.out)
        assert reason and '1000' in reason.group(1), too_long  # the range's bound
        gain, timeout = realtime.ros2_all(param('get', '/controller', 'g1'),
                                          param('get', '/plant', 'command_timeout_s'))
        assert gain.out.strip() == 'Double value is: 3.0', gain
        assert timeout.out.strip() == 'Double value is: 0.6', timeout
    finally:  # the scenario's values again, for the tests after this one
        realtime.ros2_all(param('set', '/controller', 'g1', '2.0'),
                          param('set', '/plant', 'command_timeout_s', '0.5'))


def test_param_set_refuses_values_a_node_cannot_work_with(realtime: Pipeline) -> None:
    """In range but absurd (docs/parameters.md): ``ros2 param set`` is refused with the
    reason, and the value stays."""
    tiny_limit, short_timeout, no_amplitude = realtime.ros2_all(
        param('set', '/controller', 'force_limit_n', '5e-324'),
        param('set', '/plant', 'command_timeout_s', '0.001'),
        param('set', '/reference', 'amplitude_m', '0.0'))
    for result, words in ((tiny_limit, ('force_limit_n', 'subnormal')),
                          (short_timeout, ('command_timeout_s', '2 sample_period_s')),
                          (no_amplitude, ('amplitude_m', 'constant shape'))):
        reason = REFUSED.search(result.out)
        assert reason and all(w in reason.group(1) for w in words), result
    limit, timeout = realtime.ros2_all(param('get', '/controller', 'force_limit_n'),
                                       param('get', '/plant', 'command_timeout_s'))
    assert limit.out.strip() == 'Double value is: 0.0', limit
    assert timeout.out.strip() == 'Double value is: 0.5', timeout


def flatten(values: dict, prefix: str = '') -> dict[str, object]:
    """Nested parameter YAML as {dotted name: value}."""
    flat: dict[str, object] = {}
    for key, value in values.items():
        if isinstance(value, dict):
            flat.update(flatten(value, f'{prefix}{key}.'))
        else:
            flat[f'{prefix}{key}'] = value
    return flat


def test_param_dump_lists_the_parameters(realtime: Pipeline) -> None:
    """Issue 13, item 4: the dump holds the node's parameters, not ``ros__parameters: {}``."""
    nodes = ('/plant', '/controller')
    names = {node: param_list(realtime, node) for node in nodes}
    dumps = dict(zip(nodes, realtime.ros2_all(*(param('dump', node) for node in nodes))))
    values = {}
    for node, dump in dumps.items():
        assert dump.code == 0, dump
        values[node] = flatten(yaml.safe_load(dump.out)[node]['ros__parameters'] or {})
        missing = sorted(names[node] - values[node].keys())
        assert not missing, f'missing from the dump of {node}: {missing}\n{dump}'
    assert values['/plant']['sample_period_s'] == 0.01, dumps['/plant']
    assert values['/plant']['timing_mode'] == 'realtime', dumps['/plant']
    assert values['/controller']['g1'] == 2.0, dumps['/controller']


def test_param_get_cpu_affinity_answers(realtime: Pipeline) -> None:
    """Issue 13, item 4: ``cpu_affinity`` has a value (no CPUs: an empty integer array)."""
    result, = realtime.ros2_all(param('get', '/plant', 'cpu_affinity'))
    assert result.code == 0 and 'not set' not in result.out, result
    assert result.out.startswith('Integer values are:'), result


def test_echo_once_encoder_is_recent(realtime: Pipeline) -> None:
    """Issue 13, item 9: started 10+ s into the run, ``echo --once`` prints a sample of now."""
    printed, newest = echo_once_lag(  # realtime: the run's time is wall time
        realtime.ros2, realtime.env, realtime.cwd, ENCODER_TOPIC, 'sensor_msgs/msg/JointState',
        'header.stamp', lambda stamp: time.monotonic() - realtime.ready >= INTO_RUN_S)
    assert newest - printed <= RECENT_S, (
        f'echo --once printed stamp {printed:.3f}, {newest - printed:.2f} s before the newest '
        f'({newest:.3f}): a stored sample, not a recent one')


# -- nodes a test starts itself ----------------------------------------------------------------
def test_each_executable_prints_help(ros2: str, user_env: dict[str, str], domain_id: int,
                                     tmp_path: Path) -> None:
    """Issue 13, item 5: ``ros2 run friction_control <x> --help`` prints usage, exits 0 and
    starts no node."""
    env = domain_env(user_env, domain_id, tmp_path / 'ros_log')
    started: dict[str, Background] = {}
    try:
        started = {name: Background([ros2, 'run', PACKAGE, name, '--help'], env, tmp_path,
                                    tmp_path / f'{name}.log') for name in EXECUTABLES}
        deadline = time.monotonic() + HELP_S
        while any(p.alive() for p in started.values()) and time.monotonic() < deadline:
            time.sleep(0.1)
        problems = []
        for name, p in started.items():
            text = p.text()
            if p.alive():
                problems.append(f'{name}: still running after {HELP_S:g} s:\n{text[-1500:]}')
            elif p.process.returncode != 0 or 'usage' not in text.lower():
                problems.append(f'{name}: exit {p.process.returncode}:\n{text[-1500:]}')
            elif ROS_LOG_LINE.search(text):
                problems.append(f'{name}: started a node:\n{text[-1500:]}')
        assert not problems, '\n'.join(problems)
    finally:
        for p in started.values():
            p.close()
        stop_daemon(ros2, env, tmp_path)


def test_controller_takes_integer_gains(ros2: str, user_env: dict[str, str], install: Path,
                                        domain_id: int, tmp_path: Path) -> None:
    """Issue 13, item 8: ``-p g1:=2`` and ``ros2 param set /controller g1 3`` are accepted
    (integers for a double); a string or a bool is still refused, with the reason."""
    env = domain_env(user_env, domain_id, tmp_path / 'ros_log')
    scenario = share(install) / 'config' / SCENARIO
    controller = Background([ros2, 'run', PACKAGE, 'controller', '--ros-args', '--params-file',
                             str(scenario), '-p', 'g1:=2'], env, tmp_path,
                            tmp_path / 'controller.log')
    try:
        def ros2_param(*words: str) -> Result:
            return run(ros2, *param(*words), env=env, cwd=tmp_path)

        given = until(lambda: ros2_param('get', '/controller', 'g1'),
                      lambda r: r.code == 0 and 'value is' in r.out, 'g1 of the controller',
                      alive=[controller])
        assert given.out.strip() == 'Double value is: 2.0', given
        assert ros2_param('set', '/controller', 'g1', '3').out.strip() == \
            'Set parameter successful'
        for refused in run_all([[ros2, *param('set', '/controller', 'g1', 'abc')],
                                [ros2, *param('set', '/controller', 'g1', 'true')]],
                               env, tmp_path):
            reason = REFUSED.search(refused.out)
            assert reason and reason.group(1).strip(), refused
        assert ros2_param('get', '/controller', 'g1').out.strip() == 'Double value is: 3.0'
        assert controller.alive(), controller.text()
    finally:
        controller.interrupt()
        controller.close()
        stop_daemon(ros2, env, tmp_path)


def test_echo_once_clock_is_recent_in_lockstep(ros2: str, user_env: dict[str, str],
                                               install: Path, domain_id: int,
                                               tmp_path: Path) -> None:
    """Issue 13, item 9, on ``/clock``: a lockstep run's clock 10+ s in, ``echo --once``
    prints a tick of now, not one stored from the publishers' history."""
    env = domain_env(user_env, domain_id, tmp_path / 'ros_log')
    nodes: dict[str, Background] = {}
    try:
        start_nodes(nodes, ros2, env, tmp_path, share(install) / 'config' / SCENARIO,
                    'lockstep', LOOP)
        wait_for_nodes(ros2, env, tmp_path, {'/plant', '/controller', '/reference'},
                       list(nodes.values()))
        printed, newest = echo_once_lag(ros2, env, tmp_path, CLOCK_TOPIC,
                                        'rosgraph_msgs/msg/Clock', 'clock',
                                        lambda stamp: stamp >= INTO_RUN_S)
        assert newest - printed <= RECENT_LOCKSTEP_S, (
            f'echo --once printed /clock {printed:.3f}, {newest - printed:.2f} s before the '
            f'newest ({newest:.3f}): a stored tick, not a recent one')
    finally:
        stop_nodes(nodes)
        stop_daemon(ros2, env, tmp_path)


# -- ros2 launch -------------------------------------------------------------------------------
@pytest.mark.parametrize('launch_file', LAUNCH_FILES)
def test_launch_starts_its_nodes_and_stops_on_ctrl_c(
        ros2: str, user_env: dict[str, str], domain_id: int, tmp_path: Path,
        launch_file: str) -> None:
    """``ros2 launch friction_control <file>`` with its defaults: the four nodes appear, in
    realtime; Ctrl-C stops every one cleanly and the recorder finishes its bag."""
    env = domain_env(user_env, domain_id, tmp_path / 'ros_log')
    launch = Background([ros2, 'launch', PACKAGE, launch_file], env, tmp_path,
                        tmp_path / 'launch.log', terminal=True)
    try:
        wait_for_nodes(ros2, env, tmp_path, NODES, [launch])
        mode = run(ros2, *param('get', '/plant', 'timing_mode'), env=env, cwd=tmp_path)
        assert mode.out.strip() == 'String value is: realtime', mode
        code = launch.interrupt()
        text = launch.text()
        assert code == 0, f'exit {code}:\n{text}'
        for name in EXECUTABLES:
            assert re.search(rf'\[{name}-\d+\]: process has finished cleanly', text), text
        assert 'Traceback' not in text, text
        assert list(tmp_path.glob('friction_control_*')), f'no bag in {tmp_path}:\n{text}'
    finally:
        launch.close()
        stop_daemon(ros2, env, tmp_path)


def test_paper_fig3_launch_passes_its_arguments_through(
        ros2: str, user_env: dict[str, str], domain_id: int, tmp_path: Path) -> None:
    """``paper_fig3.launch.py record:=false``: ``pipeline.launch.py`` gets the argument (the
    file sets only the scenario), so the loop's three nodes start and the recorder never does;
    Ctrl-C stops them cleanly and no bag is written."""
    env = domain_env(user_env, domain_id, tmp_path / 'ros_log')
    launch = Background([ros2, 'launch', PACKAGE, 'paper_fig3.launch.py', 'record:=false'],
                        env, tmp_path, tmp_path / 'launch.log', terminal=True)
    try:
        wait_for_nodes(ros2, env, tmp_path, NODES - {'/recorder'}, [launch])
        code = launch.interrupt()
        text = launch.text()
        assert code == 0, f'exit {code}:\n{text}'
        for name in LOOP:
            assert re.search(rf'\[{name}-\d+\]: process has finished cleanly', text), text
        assert '[recorder-' not in text, text
        assert not list(tmp_path.glob('friction_control_*')), text
    finally:
        launch.close()
        stop_daemon(ros2, env, tmp_path)
