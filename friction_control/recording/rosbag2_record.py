"""The real ``ros2 bag record -s mcap`` as a recorder of the package's topics: a subprocess.

Imports no rclpy: rosbag2 is a C++ program behind ``ros2 bag``, started here as a user starts
it, stopped with SIGINT (Ctrl-C), on which it finishes the MCAP file and writes
``metadata.yaml``. What it guarantees, and what it does not, beside the package's own recorder
(``docs/recording.md``):

* **Nothing lost before sample 0**: rosbag2 subscribes to a topic once a publisher of it shows
  in the graph (polling every ``polling_interval_ms``), with QoS adapted to the publishers
  (here overridden: reliable, volatile, as deep as the recorder node's, and given the nodes'
  Fast DDS profiles by ``run``, whose environment it inherits); the plant starts only once
  ``wait_for_recorders`` readers are subscribed to every topic of the run, and rosbag2's node
  is such a reader (it reads ``/plant/ground_truth`` and publishes no command), so it misses
  no first message.
* **Log time**: the DDS reception time. Not sim time in lockstep: ``--use-sim-time`` makes
  rosbag2 subscribe to nothing before the first ``/clock``, which the plant publishes only
  with sample 0, after it waited for the recorders.
* **After a crash** (SIGKILL): rosbag2 writes ``metadata.yaml`` only when it finishes, so a
  killed rosbag2 leaves none (``ros2 bag reindex`` rebuilds it) and its unfinished MCAP file,
  which rosbag2's reader scans and :func:`~friction_control.recording.salvage.salvage`
  finishes, holds what its cache had written.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Mapping, Sequence

import yaml

from friction_control.interface import RECORDED_TOPICS, RECORDING_DEPTH

__all__ = [
    'ROSBAG2_NODE',
    'Rosbag2Record',
    'SUBSCRIBED',
    'SUBSCRIPTION_DEPTH',
    'qos_overrides',
    'ros2_command',
    'rosbag2_environment',
    'rosbag2_missing',
]

ROSBAG2_NODE = 'rosbag2_recorder'
"""rosbag2's recorder node name (``ros2 bag record --node-name``'s default)."""
SUBSCRIPTION_DEPTH = 1000
"""Depth of rosbag2's subscriptions of topics outside the loop's, as the recorder node's."""
SUBSCRIBED = re.compile(r"Subscribed to topic '([^']+)'")
"""What rosbag2 logs once it subscribed to a topic (rosbag2_transport's recorder.cpp)."""
STOP_S = 20.0
"""Bound on rosbag2 finishing its bag after SIGINT."""


def ros2_command() -> str | None:
    """The ``ros2`` beside this Python (a venv's), else one on PATH; None without one."""
    beside = Path(sys.executable).with_name('ros2')
    if beside.exists():
        return str(beside)
    return shutil.which('ros2')


def rosbag2_environment(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """``env`` (default this process's) with this Python's prefix in ``AMENT_PREFIX_PATH``
    (appended when missing): the pip wheels leave it unset, and pluginlib finds rosbag2's
    storage plugins only through the ament index of the prefix they are installed in."""
    out = dict(os.environ if env is None else env)
    prefixes = [p for p in out.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        prefixes.append(sys.prefix)
    out['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes)
    return out


def rosbag2_missing(ros2: str | None = None,
                    env: Mapping[str, str] | None = None) -> str | None:
    """Why ``ros2 bag record`` cannot run here (no ``ros2``, no ``bag`` verb, no MCAP storage
    plugin: ``AMENT_PREFIX_PATH`` must name the prefix that holds rosbag2), or None.

    :param env: the environment it would run in (default :func:`rosbag2_environment`'s).
    """
    ros2 = ros2 or ros2_command()
    if ros2 is None:
        return 'no ros2 command (ROS 2 with rosbag2, or pip install -r requirements-rosbag2.txt)'
    try:
        proc = subprocess.run([ros2, 'bag', 'list', 'storage'], capture_output=True, text=True,
                              timeout=60, stdin=subprocess.DEVNULL,
                              env=rosbag2_environment() if env is None else dict(env))
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f'{ros2} bag list storage failed: {exc}'
    if proc.returncode != 0:
        return (f'{ros2} has no working bag verb (rosbag2 not installed?): '
                f'{(proc.stderr or proc.stdout).strip()[-300:]}')
    if 'mcap' not in proc.stdout.split():
        return (f'rosbag2 has no mcap storage plugin (storages: {proc.stdout.split()}); is '
                f'AMENT_PREFIX_PATH the prefix that holds rosbag2?')
    return None


def qos_overrides(topics: Sequence[str], depth: int = SUBSCRIPTION_DEPTH,
                  loop_depth: int | None = None) -> str:
    """``--qos-profile-overrides-path`` YAML: every topic reliable, volatile, ``depth`` deep,
    the loop's (:data:`~friction_control.interface.RECORDED_TOPICS`) ``loop_depth`` deep when
    given (the package's publishers are reliable and volatile; rosbag2's own default is 10
    deep). A recording gives :data:`~friction_control.interface.RECORDING_DEPTH`, as the
    recorder node's readers; a playback's publishers keep the nodes' 1000."""
    return yaml.safe_dump({topic: {'history': 'keep_last',
                                   'depth': loop_depth if loop_depth is not None
                                   and topic in RECORDED_TOPICS else depth,
                                   'reliability': 'reliable', 'durability': 'volatile'}
                           for topic in topics}, sort_keys=False)


class Rosbag2Record:
    """One ``ros2 bag record -s mcap -o OUTPUT --topics ...`` process.

    :param output: the bag directory to create (rosbag2 refuses an existing one).
    :param topics: the topics to record.
    :param log: where its output goes (its "Subscribed to topic" lines are read from it).
    :param env: its environment (the run's ROS domain; ``AMENT_PREFIX_PATH`` naming rosbag2).
    :param polling_interval_ms: how often it looks for the topics' publishers.
    """

    def __init__(self, output: str | os.PathLike[str], topics: Sequence[str], log: Path, *,
                 env: Mapping[str, str] | None = None, ros2: str | None = None,
                 polling_interval_ms: int = 20, node_name: str = ROSBAG2_NODE,
                 extra_args: Sequence[str] = ()) -> None:
        self.output = Path(output)
        self.topics = list(topics)
        self.log = Path(log)
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault('ROS_DISTRO', 'jazzy')  # what ros2-env.sh sets: the bag says so
        self.ros2 = ros2 or ros2_command() or 'ros2'
        self.node_name = node_name
        self.qos_path = self.log.with_name(self.log.stem + '_qos.yaml')
        self.polling_interval_ms = int(polling_interval_ms)
        self.extra_args = list(extra_args)
        self.process: subprocess.Popen | None = None
        self._out: IO[bytes] | None = None

    def command(self) -> list[str]:
        """The command line, as a user would type it."""
        return [self.ros2, 'bag', 'record', '-s', 'mcap', '-o', str(self.output),
                '--node-name', self.node_name, '-p', str(self.polling_interval_ms),
                '--qos-profile-overrides-path', str(self.qos_path),
                '--disable-keyboard-controls', *self.extra_args, '--topics', *self.topics]

    def prepare(self) -> list[str]:
        """Write its QoS overrides file; the command line (:meth:`command`) to start. For a
        caller that starts and stops the process itself (``run``'s supervisor)."""
        if self.output.exists():
            raise FileExistsError(f'{self.output} exists: rosbag2 records into a new '
                                  f'directory')
        self.qos_path.write_text(qos_overrides(self.topics, loop_depth=RECORDING_DEPTH))
        return self.command()

    def start(self) -> 'Rosbag2Record':
        """Start it (in a session of its own, so that SIGINT reaches it alone)."""
        command = self.prepare()
        self._out = open(self.log, 'wb')
        self.process = subprocess.Popen(command, env=self.env, stdout=self._out,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        start_new_session=True)
        return self

    def text(self) -> str:
        """What it printed so far."""
        try:
            return self.log.read_text(errors='replace')
        except OSError:
            return ''

    def subscribed(self) -> list[str]:
        """The topics it says it subscribed to, in its order."""
        return SUBSCRIBED.findall(self.text())

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def wait_subscribed(self, topics: Sequence[str] | None = None,
                        timeout_s: float = 60.0) -> bool:
        """Wait (bounded) until it says it subscribed to each of ``topics`` (default all);
        False if it exited or the bound passed first."""
        wanted = set(self.topics if topics is None else topics)
        deadline = time.monotonic() + timeout_s
        while not wanted <= set(self.subscribed()):
            if not self.alive() or time.monotonic() > deadline:
                return wanted <= set(self.subscribed())
            time.sleep(0.05)
        return True

    def stop(self, timeout_s: float = STOP_S) -> int | None:
        """Ctrl-C (SIGINT): rosbag2 writes what its cache holds, finishes the file and writes
        ``metadata.yaml``. Its exit code; None if it had to be killed after ``timeout_s``."""
        if self.process is None:
            return None
        code: int | None
        if self.process.poll() is None:
            try:
                os.killpg(self.process.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        try:
            code = self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            code = None
        if self._out is not None:
            self._out.close()
            self._out = None
        return code

    def kill(self) -> None:
        """SIGKILL to its session (a crash, or a bag that would not finish)."""
        if self.process is None:
            return
        try:
            os.killpg(self.process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.process.wait(timeout=STOP_S)
