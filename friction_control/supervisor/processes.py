"""The nodes as OS processes: their command lines (what ``ros2 run`` executes), environment,
start with a parent-death signal, and the bounded stop.

A node the supervisor starts is started exactly as ``ros2 run`` would start it (``python -m
friction_control.nodes.<x>_node --ros-args --params-file <scenario> -p name:=value ...``), in
the run's domain with localhost-only discovery, its output in ``<log dir>/<name>.log``. On
Linux it is told to receive SIGTERM should the supervisor die (``PR_SET_PDEATHSIG``), so a
SIGKILLed ``run`` never leaves its nodes running unsupervised: each ends as on SIGTERM, the
recorder finishing its bag. Each node runs in a process group of its own, so a Ctrl-C meant
for the supervisor reaches the nodes only through it, once, in order.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Mapping, Sequence

LOOP_NODES = ('reference', 'controller', 'plant')
"""The loop's nodes, in the order a run starts them: the plant waits for the others anyway."""
STOP_WAIT_S = 10.0
"""Wall time a node gets to stop after SIGINT before SIGTERM, then as long before SIGKILL."""
PR_SET_PDEATHSIG = 1
"""``prctl`` option (linux/prctl.h): the signal a process gets when its parent thread dies."""
PARENT_DEATH_SIGNAL = signal.SIGTERM
"""What a started node gets when the supervisor dies: it stops as on ``kill``, exit 0."""


REALTIME_PRIORITIES = {'plant': 80, 'controller': 70}
"""SCHED_FIFO priorities of a realtime run's loop threads (``realtime_priority``): the plant's
sampler (its executor one below) and the controller's executor thread, below the sampler so
that on a shared CPU the sample goes out first (docs/benchmarks.md, real-time setup)."""


def fifo_refusal() -> str | None:
    """Why this process may not put a thread under SCHED_FIFO (the OS's reason, as a node
    would give it), or None when it may: tried on a short-lived thread of its own, whose
    scheduling is given back."""
    from friction_control.nodes.timing import restore_scheduling, set_realtime_priority
    refusal: list[str] = []

    def probe() -> None:
        try:
            restore_scheduling(set_realtime_priority(1))
        except ValueError as exc:
            refusal.append(str(exc))

    thread = threading.Thread(target=probe, name='fifo_probe')
    thread.start()
    thread.join()
    return refusal[0] if refusal else None


def realtime_priorities(scenario_values: Mapping[str, Mapping[str, Any]]
                        ) -> dict[str, dict[str, int]]:
    """``realtime_priority`` of :data:`REALTIME_PRIORITIES` for each loop node whose section
    of the scenario sets none (a scenario's own setup is kept)."""
    return {name: {'realtime_priority': priority}
            for name, priority in REALTIME_PRIORITIES.items()
            if not scenario_values.get(name, {}).get('realtime_priority')}


def run_overrides(name: str, mode: str, duration: float, *, recorders: int = 0,
                  exit_at_end: bool | None = None) -> dict[str, Any]:
    """The parameters a run sets on node ``name`` besides its scenario file.

    Timing mode and duration for the loop's nodes; ``use_sim_time`` only for the recorder in
    lockstep, so the bag's log times are simulation time. The plant owns time in lockstep,
    and the controller and reference act on message stamps, never on their clocks: on wall
    time they save a ``/clock`` subscription each (two deliveries per sample).

    :param recorders: recording readers of the run (recorder, collector) the plant waits for
        before sample 0 (``wait_for_recorders``).
    :param exit_at_end: whether the nodes exit by themselves at the end (``exit_at_end``, the
        recorder's ``exit_when_publishers_leave``); None leaves it to the scenario file.
    """
    sim_time = mode == 'lockstep'
    if name == 'recorder':
        overrides: dict[str, Any] = {'use_sim_time': sim_time}
        if exit_at_end is not None:
            overrides['exit_when_publishers_leave'] = exit_at_end
        return overrides
    overrides = {'timing_mode': mode, 'duration_s': float(duration), 'use_sim_time': False}
    if name == 'plant' and recorders:
        overrides['wait_for_recorders'] = recorders
    if exit_at_end is not None:
        overrides['exit_at_end'] = exit_at_end
    return overrides


def cli_value(value: Any) -> str:
    """A parameter value as ``-p name:=value`` spells it (YAML: ``true``, ``0.5``)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    return str(value)


def parameter_args(overrides: Mapping[str, Any], node: str | None = None) -> list[str]:
    """``-p name:=value`` for each override (values as :func:`cli_value` spells them); with
    ``node``, rcl's node-qualified ``-p node:name:=value``, which wins over the node's own
    section of a parameter file as a plain ``-p`` does not (ROS's rule)."""
    prefix = f'{node}:' if node else ''
    args: list[str] = []
    for name, value in overrides.items():
        args += ['-p', f'{prefix}{name}:={cli_value(value)}']
    return args


@dataclass
class NodeSpec:
    """How to start one process of a pipeline.

    :param module: Python module run with ``-m`` (a node, or a test's relay).
    :param overrides: ``-p name:=value`` after the scenario's ``--params-file``.
    :param ros_args: more ``--ros-args`` (e.g. ``['-r', '/encoder:=/encoder_raw']``).
    :param args: arguments before ``--ros-args`` (the relay's options).
    :param prefix: command prefix (``ip netns exec NS``); empty for none.
    :param env: environment; default the run's (:func:`child_environment`).
    :param profile: write a cProfile of the process to this file.
    :param params_file: give the scenario as ``--params-file`` (False for the relay).
    :param node: the node's name: its overrides are given node-qualified (``-p
        plant:name:=value``) so that they win over its section of the scenario file.
    """

    module: str
    overrides: dict[str, Any] = field(default_factory=dict)
    ros_args: list[str] = field(default_factory=list)
    args: list[str] = field(default_factory=list)
    prefix: list[str] = field(default_factory=list)
    env: dict[str, str] | None = None
    profile: str | None = None
    params_file: bool = True
    node: str | None = None

    def command(self, scenario_path: str) -> list[str]:
        """The command line: what ``ros2 run`` executes for the node (``python -m <module>
        <args> --ros-args --params-file <scenario> -p ...``), behind ``prefix``."""
        if self.profile:
            cmd = [sys.executable, '-m', 'cProfile', '-o', self.profile, '-m', self.module]
        else:
            cmd = [sys.executable, '-m', self.module]
        # rcl's own log file (``python3_<pid>_*.log`` in ROS_LOG_DIR) would hold the same
        # lines as ``<name>.log``, which captures the node's output: one copy is enough.
        cmd += self.args + ['--ros-args', '--disable-external-lib-logs']
        if self.params_file:
            cmd += ['--params-file', scenario_path]
        return self.prefix + cmd + parameter_args(self.overrides, self.node) + self.ros_args


def node_spec(name: str, mode: str, duration: float, *, recorders: int = 0,
              exit_at_end: bool | None = None,
              overrides: Mapping[str, Any] | None = None) -> NodeSpec:
    """The spec of node ``name`` (plant, controller, reference, recorder) with the run's
    overrides (:func:`run_overrides`) and then ``overrides``."""
    values = run_overrides(name, mode, duration, recorders=recorders, exit_at_end=exit_at_end)
    values.update(overrides or {})
    # through the executables' entry, as ros2 run starts a node: a Ctrl-C while the node still
    # imports (a run stopped at once) ends it quietly instead of with a traceback in its log
    return NodeSpec(module='friction_control.nodes.entry', args=[name], overrides=values,
                    node=name)


def child_environment(domain_id: int, log_dir: Path) -> dict[str, str]:
    """The nodes' environment: the run's domain, localhost discovery, logs in the run dir."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_LOG_DIR'] = str(log_dir)
    env['PYTHONUNBUFFERED'] = '1'
    package_root = str(Path(__file__).resolve().parents[2])  # holds friction_control/
    env['PYTHONPATH'] = os.pathsep.join(p for p in (package_root, env.get('PYTHONPATH'))
                                        if p)
    return env


def parent_death_signal(sig: int = PARENT_DEATH_SIGNAL) -> Callable[[], None] | None:
    """A ``preexec_fn`` that has the child receive ``sig`` when this process's thread that
    starts it dies (``prctl(PR_SET_PDEATHSIG)``, Linux; None elsewhere).

    The C function is looked up here, in the parent, so that the child between ``fork`` and
    ``exec`` only makes the one system call (no import, no library loading under another
    thread's lock). A parent that died before the call leaves the child orphaned: it then
    signals itself.
    """
    if not sys.platform.startswith('linux'):
        return None
    try:
        prctl = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6').prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def arm() -> None:
        prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:
            os.kill(os.getpid(), sig)

    return arm


@dataclass
class NodeProcess:
    """One started process and its log file."""

    name: str
    popen: subprocess.Popen
    log_path: Path
    log: IO[bytes]
    started_at: float = field(default_factory=time.monotonic)
    """When it was started (monotonic s)."""

    @property
    def pid(self) -> int:
        """The process id."""
        return self.popen.pid

    def poll(self) -> int | None:
        """Its exit code, or None while it runs."""
        return self.popen.poll()

    def alive(self) -> bool:
        """Whether it still runs."""
        return self.popen.poll() is None

    def text(self) -> str:
        """Everything it printed so far ('' when the log cannot be read)."""
        try:
            self.log.flush()
        except ValueError:
            pass  # closed: the process is reaped, its log complete
        try:
            return self.log_path.read_text(errors='replace')
        except OSError:
            return ''

    def tail(self, lines: int = 20) -> str:
        """The last ``lines`` lines of its log."""
        text = self.text()
        return '\n'.join(text.splitlines()[-lines:]) if text else '(no log)'


CLOCK_TICKS = os.sysconf('SC_CLK_TCK')


def proc_stats(pid: int) -> dict[str, float]:
    """CPU time (s, user + system) and resident set (MB) of a live process, from /proc."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime (fields 14, 15)
    rss_kb = 0
    with open(f'/proc/{pid}/status') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                rss_kb = int(line.split()[1])
                break
    return {'cpu_s': cpu, 'rss_mb': rss_kb / 1024.0}


def start_process(name: str, command: Sequence[str], env: Mapping[str, str],
                  log_path: Path) -> NodeProcess:
    """Start ``command`` with its output in ``log_path``, the parent-death signal armed
    (:func:`parent_death_signal`), stdin closed, in a process group of its own: Ctrl-C in the
    supervisor's terminal (SIGINT to its group) reaches the supervisor alone, which then stops
    each node once, the recorder last; a node that got the signal twice would be cut short in
    its teardown."""
    log = open(log_path, 'wb')
    try:
        popen = subprocess.Popen(list(command), env=dict(env), stdout=log,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 preexec_fn=parent_death_signal(), process_group=0)
    except BaseException:
        log.close()
        raise
    return NodeProcess(name, popen, log_path, log)


def stop_processes(processes: Sequence[NodeProcess], *, wait_s: float = STOP_WAIT_S,
                   spin: Callable[[float], None] = time.sleep) -> dict[str, int]:
    """SIGCONT and SIGINT, a bounded wait, then SIGTERM and SIGKILL to the ones still running
    (those that exited by themselves are only reaped); the exit codes by name.

    :param wait_s: wall time between the signals.
    :param spin: how to pass the time meanwhile (a collector's spin, so it takes what the
        stopping nodes still publish).
    """
    for p in processes:
        if p.alive():
            p.popen.send_signal(signal.SIGCONT)  # a stopped (SIGSTOP) one could not act
            p.popen.send_signal(signal.SIGINT)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and any(p.alive() for p in processes):
            spin(0.05)
        for p in processes:
            if p.alive():
                p.popen.send_signal(sig)
    codes = {}
    for p in processes:
        codes[p.name] = p.popen.wait()
        p.log.close()
    return codes
