"""The pipeline as OS processes, one at a time: what the fault tests and ``bench`` start.

:class:`Rig` starts plant, controller, reference (and recorder, relay...) through the
supervisor's process handling (:mod:`friction_control.supervisor.processes`: the command lines,
environment, parent-death signal and bounded stop of ``run``), so a node behaves as under
``run``; unlike ``run``, each one can be killed, paused, restarted or given extra
``--ros-args`` on its own, with an optional in-process collector (the supervisor's).
:func:`recorded` and :func:`proc_stats` read back what a rig produced.
"""
from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from friction_control.supervisor.processes import (NodeProcess, NodeSpec, child_environment,
                                                   node_spec, start_process, stop_processes)

HEAR_PEERS_S = 60.0
"""Wall time the collector may take to hear the controller and reference before the plant
starts all the same (2 loaded cores; their own logs then say why)."""


class Rig:
    """Plant, controller, reference (and recorder, relay...) as OS processes, one at a time.

    Command lines and environment are the runner's
    (:class:`~friction_control.supervisor.processes.NodeSpec`
    and :func:`~friction_control.supervisor.processes.child_environment`), so a node behaves
    as under ``run``, except that by default the nodes stay up after the run until :meth:`stop`
    (``exit_at_end`` false), so that ``bench`` measures them then and a test decides the end;
    unlike ``run``, a test may kill, pause, restart a node or add remappings. With
    ``collect=True`` the runner's collector runs in this process on the rig's domain (it cannot
    reach other network namespaces) and also notes the wall time each ground-truth sample
    arrived, for throughput.

    :param scenario_path: scenario file given to every node.
    :param mode: ``lockstep`` or ``realtime``.
    :param duration: simulated time (s).
    :param domain_id: ROS domain of this rig.
    :param log_dir: node logs go to ``<log_dir>/<name>.log`` (``<name>.<n>.log`` on restart).
    :param exit_at_end: whether the nodes exit by themselves at the end, as under ``run``
        (``exit_at_end``, the recorder's ``exit_when_publishers_leave``), given as ``-p``;
        None gives neither, so the scenario's values (true by default) hold. :meth:`exited`
        waits for the nodes to exit.
    """

    def __init__(self, scenario_path: str | Path, *, mode: str, duration: float,
                 domain_id: int, log_dir: str | Path, collect: bool = True,
                 exit_at_end: bool | None = False) -> None:
        from friction_control.sim.scenario import Scenario
        from friction_control.supervisor.launcher import sample_count
        self.scenario_path = str(scenario_path)
        self.scenario = Scenario.from_file(scenario_path)
        self.mode = mode
        self.duration = duration
        self.samples = sample_count(self.scenario, duration)
        self.domain_id = domain_id
        self.exit_at_end = exit_at_end
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.specs: dict[str, NodeSpec] = {}
        self.procs: dict[str, NodeProcess] = {}
        self.finished: dict[str, list[tuple[NodeProcess, int]]] = {}
        self.arrivals: list[tuple[float, int]] = []
        self._collect = collect
        self._context: Any = None
        self._executor: Any = None
        self.collector: Any = None

    # -- set-up ------------------------------------------------------------------------------
    def node(self, name: str, *, recorders: int = 0, **kwargs: Any) -> NodeSpec:
        """Declare node ``name`` (plant, controller, reference, recorder) with the run's
        overrides (timing mode, duration, sim time, the ``recorders`` the plant waits for)
        plus ``kwargs`` for :class:`~friction_control.supervisor.processes.NodeSpec`."""
        spec = node_spec(name, self.mode, self.duration, recorders=recorders,
                         exit_at_end=self.exit_at_end, overrides=kwargs.pop('overrides', {}))
        if 'module' in kwargs:  # another program in the node's place: its own arguments
            spec.module, spec.args = kwargs.pop('module'), []
        for key, value in kwargs.items():
            setattr(spec, key, value)
        self.specs[name] = spec
        return spec

    def standard(self, *, record: str | None = None) -> 'Rig':
        """Declare the run's usual nodes: reference, controller, plant (and the recorder)."""
        if record:
            self.node('recorder', overrides={'output': str(record)})
        self.node('reference')
        self.node('controller')
        self.node('plant', recorders=int(self._collect) + bool(record))  # as under ``run``
        return self

    def env(self) -> dict[str, str]:
        """The nodes' environment, as under ``run``, on the rig's domain."""
        return child_environment(self.domain_id, self.log_dir)

    def command(self, name: str) -> list[str]:
        """The command line of process ``name``."""
        return self.specs[name].command(self.scenario_path)

    def __enter__(self) -> 'Rig':
        if self._collect:
            import rclpy
            from rclpy.executors import SingleThreadedExecutor
            from rclpy.signals import SignalHandlerOptions
            from sensor_msgs.msg import JointState

            from friction_control.interface import GROUND_TRUTH_TOPIC
            from friction_control.nodes.messages import stamp_to_ns
            from friction_control.nodes.qos import COLLECTOR_QOS, use_package_middleware_profiles
            from friction_control.supervisor.collector import make_collector
            use_package_middleware_profiles()  # as the nodes: the collector's deep queues
            self._context = rclpy.Context()
            rclpy.init(context=self._context, domain_id=self.domain_id,
                       signal_handler_options=SignalHandlerOptions.NO)
            self.collector = make_collector(self._context)

            def arrived(msg: JointState) -> None:
                self.arrivals.append((time.perf_counter(), stamp_to_ns(msg.header.stamp)))
            self.collector.create_subscription(JointState, GROUND_TRUTH_TOPIC, arrived,
                                               COLLECTOR_QOS)
            self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self.collector)
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()
        if self._executor is not None:
            import rclpy
            self._executor.shutdown()
            self.collector.destroy_node()
            rclpy.try_shutdown(context=self._context)
            self._executor = None

    # -- processes ---------------------------------------------------------------------------
    def start(self, *names: str) -> None:
        """Start the named processes (all declared ones, in declaration order, by default).

        With a collector, the plant starts only once the collector hears the controller and
        reference started with it, as under ``run`` (:meth:`ProcessLauncher.start
        <friction_control.supervisor.launcher.ProcessLauncher.start>`): the plant steps as soon as
        it sees its peers and a recording reader, and a controller whose publishers had not
        yet matched this collector then went unrecorded for its first 1.6 s (seen once in
        five flood tests)."""
        names = names or tuple(self.specs)
        heard = self._heard_topics(names)
        if heard:
            for name in names:
                if name != 'plant':
                    self._start_one(name)
            self.spin_until(lambda: self.collector.hears(heard), HEAR_PEERS_S)
            names = ('plant',)
        for name in names:
            self._start_one(name)

    def _heard_topics(self, names: Sequence[str]) -> list[str]:
        """The topics the collector must hear a publisher on before the plant of ``names``
        starts: those of the controller and reference started with it on their own topic
        names and in this network namespace (none without a collector or a plant)."""
        if self.collector is None or 'plant' not in names:
            return []
        from friction_control.supervisor.collector import PEER_TOPICS
        return [topic for name in names if name in PEER_TOPICS
                and not self.specs[name].ros_args and not self.specs[name].prefix
                for topic in PEER_TOPICS[name]]

    def _start_one(self, name: str) -> None:
        if name in self.procs and self.procs[name].alive():
            raise RuntimeError(f'{name} is already running')
        runs = len(self.finished.get(name, []))
        log_path = self.log_dir / (f'{name}.log' if runs == 0 else f'{name}.{runs}.log')
        spec = self.specs[name]
        self.procs[name] = start_process(name, self.command(name), spec.env or self.env(),
                                         log_path)

    def pid(self, name: str) -> int:
        return self.procs[name].pid

    def alive(self, name: str) -> bool:
        return name in self.procs and self.procs[name].alive()

    def signal(self, name: str, sig: int) -> None:
        """Send ``sig`` (SIGKILL, SIGSTOP, SIGCONT...) to one process."""
        self.procs[name].popen.send_signal(sig)

    def kill(self, name: str) -> int:
        """SIGKILL one process and reap it; its exit code."""
        proc = self.procs.pop(name)
        proc.popen.kill()
        code = proc.popen.wait(timeout=30)
        proc.log.close()
        self.finished.setdefault(name, []).append((proc, code))
        return code

    def stop(self, names: Sequence[str] | None = None) -> dict[str, int]:
        """SIGINT, then SIGTERM, then SIGKILL (10 s apart); exit codes by name (recorder
        last, so it sees everything the others published)."""
        names = [n for n in (names or list(self.procs)) if n in self.procs]
        codes: dict[str, int] = {}
        loop = [n for n in names if n != 'recorder']
        for group in (loop, [n for n in names if n == 'recorder']):
            procs = [self.procs[n] for n in group]
            codes.update(stop_processes(procs, spin=self.spin))
            for p in procs:
                self.finished.setdefault(p.name, []).append((p, codes[p.name]))
                del self.procs[p.name]
        return codes

    def log(self, name: str) -> str:
        """Everything process ``name`` printed, over all its runs."""
        parts = [p.log_path.read_text(errors='replace') for p, _ in self.finished.get(name, [])]
        if name in self.procs:
            parts.append(self.procs[name].text())
        return '\n'.join(parts)

    def exit_codes(self, name: str) -> list[int]:
        return [code for _, code in self.finished.get(name, [])]

    # -- driving -----------------------------------------------------------------------------
    def spin(self, seconds: float) -> None:
        """Let ``seconds`` of wall time pass, serving the collector."""
        deadline = time.monotonic() + seconds
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            if self._executor is not None:
                self._executor.spin_once(timeout_sec=min(left, 0.02))
            else:
                time.sleep(min(left, 0.05))

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Serve the collector until ``predicate()`` or ``timeout`` wall seconds; whether it
        held. Raises if a process that should be running died: one that exited with a code
        other than 0, or with 0 before the plant was done (after it, that is the end)."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            for name, proc in self.procs.items():
                code = proc.poll()
                if code is not None and (code != 0 or not self.plant_done()):
                    tail = '\n'.join(proc.text().splitlines()[-15:])
                    raise RuntimeError(f'{name} exited with {code}:\n{tail}')
            self.spin(0.02)
        return True

    def exited(self, timeout: float, names: Sequence[str] | None = None) -> dict[str, int]:
        """Serve the collector until the named processes (default all) have exited by
        themselves, at most ``timeout`` wall seconds; the exit codes of those that did
        (the others keep running, for :meth:`stop`)."""
        names = [n for n in (names or list(self.procs)) if n in self.procs]
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and any(self.procs[n].alive() for n in names):
            self.spin(0.05)
        return {n: self.procs[n].popen.returncode for n in names if not self.procs[n].alive()}

    @property
    def context(self) -> Any:
        """The rclpy context of the collector (None without one), for a test's own nodes."""
        return self._context

    @property
    def recording(self) -> Any:
        return self.collector.decode()

    def sim_time(self) -> float:
        """Plant time (s) of the newest collected sample, from the first one."""
        truth = self.recording.truth
        return (max(truth) - min(truth)) / 1e9 if truth else -1.0

    def plant_done(self) -> bool:
        """Whether the plant logged ``done``."""
        return 'plant' in self.procs and ' done: ' in self.procs['plant'].text()

    def wait_stepping(self, timeout: float) -> bool:
        """Spin until the plant logs that it started stepping (its peers matched)."""
        return self.spin_until(lambda: ' stepping' in self.log('plant'), timeout)

    def wait_done(self, timeout: float) -> bool:
        """Wait for the plant's ``done`` and (with a collector) the answer to its last
        sample."""
        def done() -> bool:
            if not self.plant_done():
                return False
            if self.collector is None:
                return True
            rec = self.recording
            return bool(rec.truth) and max(rec.truth) in rec.command
        ok = self.spin_until(done, timeout)
        if ok or self.plant_done():
            self.spin(0.3)  # the last messages in flight
        return ok or self.plant_done()


def recorded(path: str | Path) -> dict[str, dict[int, Any]]:
    """Messages of an MCAP recording by topic and header stamp (ns), decoded.

    ``/clock`` is keyed by its time. A stamp seen twice keeps the first message; how many
    messages each topic really held is in ``['#count']``.
    """
    from friction_control.recording.reader import TOPICS, read_messages
    out: dict[str, dict[int, Any]] = {'#count': {}}
    for topic, items in read_messages(path, TOPICS).items():
        by_stamp: dict[int, Any] = {}
        for item in items:
            msg = item.msg
            stamp = msg.clock if topic == '/clock' else msg.header.stamp
            by_stamp.setdefault(int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec), msg)
        out[topic] = by_stamp
        out['#count'][topic] = len(items)
    return out


def named(msg: Any) -> dict[str, float]:
    """A named-values JointState (ground truth, controller state) as a dict."""
    return dict(zip(msg.name, (float(v) for v in msg.position)))


def log_lines(text: str, pattern: str) -> list[str]:
    """Lines of a log matching a regular expression."""
    return [line for line in text.splitlines() if re.search(pattern, line)]
