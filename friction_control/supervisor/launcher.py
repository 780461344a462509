"""The launcher: a pipeline started and watched through named phases.

:class:`Launcher` runs the phases of every pipeline, whatever starts its nodes:

``settle``
    the collector listens before any node starts, to hear whoever already publishes the
    run's topics on the domain (another pipeline, a stranger);
``start``
    the nodes start, the plant last, once this collector hears the others;
``collect``
    the collector takes every sample until the plant's last one is answered; the watch hears
    every other channel (:mod:`~friction_control.supervisor.watch`) meanwhile;
``drain``
    what is still in flight is taken, until nothing came for a moment;
``exit``
    the nodes end (by themselves with ``exit_at_end``, else stopped), the collector last.

A bookkeeping step between spins (:meth:`Launcher.bookkeeping`) decodes what arrived, gives
the watch its news and the graph, and checks the nodes; an interruption (:meth:`interrupt`,
from a signal handler) ends the current phase there and goes to ``exit``. Subclasses say how
nodes start, whether they live and how they stop: :class:`ProcessLauncher` (every node its
own process: ``run``), the harness's in-process one (:mod:`friction_control.testing.harness`).
"""
from __future__ import annotations

import abc
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from friction_control.interface import (CLOCK_TOPIC, COMMAND_TOPIC, CONTROLLER_STATE_TOPIC,
                                        DIAGNOSTICS_TOPIC, ENCODER_TOPIC, GROUND_TRUTH_TOPIC,
                                        REFERENCE_TOPIC)
from friction_control.sim.scenario import Scenario
from friction_control.supervisor import node_logs
from friction_control.supervisor.collector import PEER_TOPICS, Recording, make_collector
from friction_control.supervisor.processes import (LOOP_NODES, NodeProcess, child_environment,
                                                   node_spec, start_process, stop_processes)
from friction_control.supervisor.watch import (REALTIME_BOUND, Deadlines, Event, Health,
                                               MissedStart, RunError, Watch)

PHASES = ('settle', 'start', 'collect', 'drain', 'exit')
"""The phases every launch goes through, in this order."""
BOOKKEEPING_PERIOD_S = 0.02
"""How often the launcher decodes what its collector took and checks the nodes (s)."""
NEWS_PERIOD_S = 1.0
"""How often the slower checks run (late answers), as often as the nodes report (s)."""
SOURCE_TOPICS = (ENCODER_TOPIC, GROUND_TRUTH_TOPIC, CLOCK_TOPIC, REFERENCE_TOPIC, COMMAND_TOPIC,
                 CONTROLLER_STATE_TOPIC)
"""The loop's topics, each published by one of its nodes alone."""
PLANT_TOPICS = (ENCODER_TOPIC, GROUND_TRUTH_TOPIC, CLOCK_TOPIC)
"""The plant's topics: nobody may publish them until the plant, the last node, starts."""
DIAGNOSTICS_PUBLISHERS = ('plant', 'controller')
"""The pipeline's nodes that publish ``/diagnostics``."""
FOREIGN_SETTLE_S = 1.0
"""How long the collector listens before it starts the nodes, to hear whoever already
publishes the run's topics on the domain (s): SPDP's first announcements come within it."""
FOREIGN_ENDPOINTS_S = 5.0
"""Longest further wait when other nodes are already on the domain, for their publishers to
show (s): the graph learns a participant's node before its endpoints, and under load a
running pipeline's publishers came after the first second."""
DRAIN_QUIET_S = 0.2
"""After the run, the collector takes messages until none came for this long (wall s)."""
DRAIN_MAX_S = 5.0
"""Longest time the collector takes messages after the run (wall s)."""
FIRST_SAMPLE_MARGIN_S = 60.0
"""Wall time, beyond the plant's startup_timeout_s, for processes to start and match."""
STALL_S = 10.0
"""Wall time without a new plant sample (beyond the lockstep timeout) that fails the run."""
ANSWER_GRACE_S = 3.0
"""Wall time to wait for the controller's answer to the last sample."""
UNSEEN_START_S = 5.0
"""Wall time after the plant's start without any of its samples that aborts an attempt."""
EXIT_WAIT_S = 30.0
"""Wall time, beyond the plant's ``lockstep_timeout_s``, the nodes get to exit by themselves
after the run (``exit_at_end``) before they are stopped with SIGINT: the plant's wait for its
last answer and every node's for its readers' acknowledgements (5 s), the controller's and
reference's fallback (5 s without the plant), the recorder's 1 s of quiet, the teardowns."""
CLEAN_EXITS = (0, -2, 130)
"""Exit codes of a node that stopped as asked: 0, or Python's own death by SIGINT."""
RECORDERS = ('node', 'rosbag2')
"""What records a run with an output: the package's recorder node (the default, it needs
nothing beyond pip), or the real ``ros2 bag record -s mcap`` where rosbag2 is installed."""


class Interrupted(Exception):
    """The launch was interrupted by a signal (:meth:`Launcher.interrupt`)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def sample_count(scenario: Scenario, duration: float) -> int:
    """Index n of the last sample of a run of ``duration`` seconds (as ``simulate``)."""
    return scenario.clock(duration).last_index


def foreign_nodes(collector: Any) -> list[str]:
    """The nodes on the domain other than ``collector`` and hidden ones (``_``-prefixed, as the
    ros2 daemon's)."""
    own = collector.get_name()
    return [name for name, _ in collector.get_node_names_and_namespaces()
            if name != own and not name.startswith('_')]


def publishes_run_topics(collector: Any) -> bool:
    """Whether anybody publishes one of the run's topics (:data:`SOURCE_TOPICS`)."""
    return any(collector.get_publishers_info_by_topic(t) for t in SOURCE_TOPICS)


def foreign_publishers(names: Sequence[str], own: Sequence[str]) -> list[str]:
    """The publishers among ``names`` (:func:`~friction_control.nodes.configured_node.
    publisher_names`) that are not the pipeline's ``own`` nodes, each of which may publish
    once: a second publisher under an own name is foreign too (``a second /plant``). An
    endpoint whose node the graph has not named yet is left for the next look."""
    from friction_control.nodes.configured_node import UNKNOWN_NODE
    left = list(own)
    foreign = []
    for name in names:
        if name == UNKNOWN_NODE:
            continue
        if name in left:
            left.remove(name)
        else:
            foreign.append(name if name not in own else f'a second {name}')
    return foreign


@dataclass
class NodeExits:
    """How the nodes of a run ended: each one's exit code, and which had to be signalled."""

    codes: dict[str, int] = field(default_factory=dict)
    signalled: list[str] = field(default_factory=list)
    """Nodes that had not exited by themselves and were stopped with SIGINT (or harder)."""
    lockstep_timeouts: int | None = None
    """The plant's lockstep timeouts (its done line; None: not found)."""
    recording_failure: str | None = None
    """Why the recorder stopped early (a full disk), from its log; None: it did not."""
    recording_missing: dict[str, int] | None = None
    """Per topic, how many messages the pipeline published that the finished bag lacks (only
    topics that lack some); None: not checked (no bag, a failed recorder, an interruption)."""
    exit_wait_s: float = 0.0
    """Wall time the nodes were given to exit by themselves after the run (measured)."""
    failed: str | None = None
    """The node whose failure ended that wait early (``name (code)``); None: none did."""


@dataclass
class Launched:
    """What a launch gave: the recording, the watch's findings, how the nodes ended, and
    whether (by which signal) it was interrupted."""

    recording: Recording
    health: Health
    exits: NodeExits
    samples_expected: int
    interrupted: int | None = None
    phase: str = 'exit'
    """The phase the launch was in when it ended (``exit`` unless interrupted before)."""
    sim_time_s: float | None = None
    """The run's time of the newest sample received (s); None before sample 0."""


class Launcher(abc.ABC):
    """The phases of a pipeline's launch, with the collector and the watch.

    :param scenario: the scenario the nodes run.
    :param mode: ``lockstep`` or ``realtime``.
    :param duration: simulated time (s).
    :param domain_id: the ROS domain of the run.
    :param names: the pipeline's nodes, in start order (the plant last).
    :param report: called with each event the watch finds (besides aborts, which raise).
    :param settle_s: how long the settle phase listens (:data:`FOREIGN_SETTLE_S`).
    :param executor: ``events`` (rclpy's EventsExecutor: a fraction of the per-message cost)
        or ``single`` (the SingleThreadedExecutor, for nodes that need timers on it).
    """

    def __init__(self, scenario: Scenario, *, mode: str, duration: float, domain_id: int,
                 names: Sequence[str] = LOOP_NODES,
                 report: Callable[[Event], None] = lambda event: None,
                 settle_s: float = FOREIGN_SETTLE_S, executor: str = 'events') -> None:
        self.scenario = scenario
        self.mode = mode
        self.duration = duration
        self.domain_id = domain_id
        self.names = list(names)
        clock = scenario.clock(duration)
        self.n, self.period_ns = clock.last_index, clock.period_ns
        self.settle_s = settle_s
        self.phase = 'settle'
        self.interrupted: int | None = None
        self.exits = NodeExits()
        self.context: Any = None
        self.executor: Any = None
        self.collector: Any = None
        self._executor_kind = executor
        self.watch = Watch(self.names, self.sim_time, report)
        self._last_news = 0.0

    # -- the phases ------------------------------------------------------------------------
    def run(self) -> Launched:
        """Every phase in order; the launch's result. An interruption ends the phase it came
        in, then ``exit`` stops the nodes.

        :raises RunError: for an ``abort`` event (the nodes are stopped first).
        """
        self.open()
        try:
            try:
                for phase in PHASES[:-1]:
                    self.phase = phase
                    getattr(self, phase)()
            except Interrupted:
                pass
            except BaseException:
                self.phase = 'exit'
                self.stop_nodes()
                raise
            ended_in = self.phase
            self.phase = 'exit'
            self.exit()
        finally:
            self.close()
        self.finish()
        return Launched(self.recording, self.watch.health, self.exits, self.n + 1,
                        self.interrupted, ended_in, self.sim_time())

    def settle(self) -> None:
        """Listen before starting anything: nobody may publish the run's topics yet."""
        self.spin(self.settle_s)
        self.check_graph(0)

    @abc.abstractmethod
    def start(self) -> None:
        """Start the nodes."""

    @abc.abstractmethod
    def collect(self) -> None:
        """Take the samples until the plant is done."""

    def drain(self) -> None:
        """Take what is still in flight until nothing came for :data:`DRAIN_QUIET_S`."""
        drained, received, quiet_from = time.monotonic() + DRAIN_MAX_S, -1, 0.0
        while time.monotonic() < drained:
            self.spin(BOOKKEEPING_PERIOD_S)
            self.bookkeeping(check_nodes=False)
            if self.collector.received != received:
                received, quiet_from = self.collector.received, time.monotonic()
            elif time.monotonic() - quiet_from >= DRAIN_QUIET_S:
                break

    @abc.abstractmethod
    def exit(self) -> None:
        """End the nodes."""

    @abc.abstractmethod
    def stop_nodes(self) -> None:
        """Stop whatever nodes still run, at once (after a failure)."""

    def finish(self) -> None:
        """After the exit: reconcile the watch with the nodes' final figures, and in realtime
        hold the deadlines against :data:`REALTIME_BOUND`."""
        if self.interrupted is not None or not self.recording.truth:
            return
        if self.exits.lockstep_timeouts is not None:
            self.watch.settle_counts('plant', {'lockstep_timeouts':
                                               self.exits.lockstep_timeouts})
        if self.mode == 'realtime':
            health = self.watch.health
            wakeups = self.plant_wakeups()
            if wakeups.get('count'):
                self.watch.settle_counts('plant', {'wakeup_misses': int(wakeups['misses'])})
            health.deadlines = Deadlines.of(self.recording, self.period_ns, wakeups)
            health.bound = REALTIME_BOUND
            broken = health.deadlines.beyond(REALTIME_BOUND)
            if broken:
                self.watch.add('realtime_bound', 'run', '; '.join(broken))
        missed = self.n + 1 - len(self.recording.truth)
        if missed > 0:
            self.watch.add('missed_samples', 'run', f'received {len(self.recording.truth)} of '
                           f'{self.n + 1} plant samples')

    # -- shared machinery --------------------------------------------------------------------
    def open(self) -> None:
        """The collector in a context of its own on the run's domain, and its executor."""
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        from friction_control.nodes.qos import use_package_middleware_profiles
        # The nodes' Fast DDS profiles for the collector too (its deep recording queues need
        # their unlimited reader resource limits), and for a rosbag2 recorder started later.
        use_package_middleware_profiles()
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.collector = make_collector(
            self.context,
            command_interface=self.scenario.values['shared']['command_interface'],
            timed=self.mode == 'realtime',
            managed_nodes=[n for n in self.names if n == 'controller'])
        if self._executor_kind == 'events':
            from rclpy.experimental import EventsExecutor
            self.executor = EventsExecutor(context=self.context)
        else:
            from rclpy.executors import SingleThreadedExecutor
            self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.collector)

    def close(self) -> None:
        """Tear the collector and its context down."""
        import rclpy
        if self.executor is not None:
            self.executor.shutdown()
        if self.collector is not None:
            self.collector.destroy_node()
        if self.context is not None:
            rclpy.try_shutdown(context=self.context)

    @property
    def recording(self) -> Recording:
        """What the collector took so far (decoded at each bookkeeping step)."""
        return self.collector.recording

    def sim_time(self) -> float | None:
        """The run's time (s) of the newest sample received; None before sample 0."""
        truth = self.collector.recording.truth if self.collector is not None else {}
        if not truth:
            return None
        origin = 0 if self.mode == 'lockstep' else min(truth)
        return (max(truth) - origin) / 1e9

    def interrupt(self, signum: int) -> None:
        """Note a signal (call it from a handler): the phase under way ends at its next
        bookkeeping step and the nodes are stopped."""
        if self.interrupted is None:
            self.interrupted = signum

    def spin(self, seconds: float) -> None:
        """Serve the collector for ``seconds`` of wall time."""
        until = time.monotonic() + seconds
        while True:
            left = until - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(timeout_sec=min(BOOKKEEPING_PERIOD_S, left))

    def bookkeeping(self, check_nodes: bool = True) -> None:
        """Decode what arrived, give the watch its news, check the graph and (with
        ``check_nodes``) the nodes; :class:`Interrupted` once a signal came."""
        if self.interrupted is not None and self.phase != 'exit':
            raise Interrupted(self.interrupted)
        self.collector.decode()
        if self.collector.recording.truth:
            self.watch.stepping = True
        self.watch.hear(self.collector.take_news())
        now = time.monotonic()
        if self.mode == 'realtime' and now - self._last_news >= NEWS_PERIOD_S:
            self._last_news = now
            self.watch.late_answers(self.collector.recording, self.period_ns)
        if self.phase in ('collect', 'drain'):
            self.check_graph(1)
        if check_nodes:
            self.check_nodes()

    def check_graph(self, allowed: int, topics: Sequence[str] = SOURCE_TOPICS) -> None:
        """An ``abort`` if one of ``topics`` has more than ``allowed`` publishers (0 before the
        nodes start, then 1): another pipeline or a stranger on the domain, named from the
        graph; a ``foreign_diagnostics`` event for each publisher of ``/diagnostics`` that is
        not the pipeline's."""
        from friction_control.nodes.configured_node import brief_names, publisher_names
        for topic in topics:
            infos = self.collector.get_publishers_info_by_topic(topic)
            arrived = self.collector.arrived.get(topic, 0) if allowed == 0 else 0
            if len(infos) > allowed:
                names = publisher_names(infos)
                self.watch.add(
                    'foreign_publisher', f'ROS domain {self.domain_id}',
                    f'{len(infos)} publishers on {topic} ({brief_names(names)}), '
                    f'{"none" if allowed == 0 else "one"} expected: another pipeline or a '
                    f'stranger shares this domain and would mix its samples and commands '
                    f'with those of this run; stop it or unset/change ROS_DOMAIN_ID')
            elif arrived:
                # The data came before the graph listed its publisher (seen once in CI: a
                # second run missed the first's within the settle, then took its samples).
                self.watch.add(
                    'foreign_publisher', f'ROS domain {self.domain_id}',
                    f'{arrived} messages on {topic} before this run published it: another '
                    f'pipeline or a stranger shares this domain and would mix its samples '
                    f'and commands with those of this run; stop it or unset/change '
                    f'ROS_DOMAIN_ID')
        names = publisher_names(self.collector.get_publishers_info_by_topic(DIAGNOSTICS_TOPIC))
        started = self.started()
        foreign = foreign_publishers(names, [f'/{n}' for n in DIAGNOSTICS_PUBLISHERS
                                             if n in started])
        if foreign:
            self.watch.foreign_diagnostics(foreign)

    def check_nodes(self) -> None:
        """Check the nodes (a failed one is an ``abort``); the subclass's."""

    def started(self) -> list[str]:
        """The names of the nodes started so far; the subclass's."""
        return []

    def plant_wakeups(self) -> dict[str, float]:
        """The plant's final wake-up figures (empty when not known)."""
        return {}


class ProcessLauncher(Launcher):
    """Every node its own OS process, started as ``ros2 run`` starts it: what ``run`` does.

    :param scenario_path: the scenario file given to every node.
    :param log_dir: node logs go to ``<log_dir>/<name>.log``.
    :param out: the recorder writes the run into this file (None: no recorder).
    :param recorder: which (:data:`RECORDERS`): ``node``, or ``rosbag2``, whose ``ros2 bag
        record`` writes the bag directory ``out``; it never ends by itself, so the run does
        not wait for it and ends it, last, with SIGINT (Ctrl-C), on which it finishes the bag.
    :param placement: CPUs per node name (``cpu_affinity``), e.g.
        :func:`~friction_control.nodes.timing.loop_placement`; default none.
    :param overrides: more parameters per node name (given as ``-p``).
    :param on_tick: called after each bookkeeping step of the collect phase (a soak samples
        the nodes' memory there).
    """

    def __init__(self, scenario: Scenario, scenario_path: str, *, mode: str,
                 duration: float, domain_id: int, log_dir: Path, out: str | None = None,
                 recorder: str = 'node', placement: Mapping[str, Sequence[int]] | None = None,
                 overrides: Mapping[str, Mapping[str, Any]] | None = None,
                 on_tick: Callable[['ProcessLauncher'], None] | None = None,
                 **kwargs: Any) -> None:
        if recorder not in RECORDERS:
            raise ValueError(f'recorder must be one of {RECORDERS}, got {recorder!r}')
        names = (['recorder'] if out else []) + list(LOOP_NODES)
        super().__init__(scenario, mode=mode, duration=duration, domain_id=domain_id,
                         names=names, **kwargs)
        self.scenario_path = scenario_path
        self.log_dir = log_dir
        self.out = out
        self.recorder = recorder
        self.placement = placement or {}
        self.overrides = {k: dict(v) for k, v in (overrides or {}).items()}
        self.on_tick = on_tick
        self.processes: dict[str, NodeProcess] = {}
        plant = scenario.values['plant']
        self.first_sample_s = plant['startup_timeout_s'] + FIRST_SAMPLE_MARGIN_S
        self.stall_s = plant['lockstep_timeout_s'] + STALL_S
        self.exit_wait_s = plant['lockstep_timeout_s'] + EXIT_WAIT_S
        self.exit_at_end = scenario.values['shared']['exit_at_end']
        self._original_cpus: list[int] = []
        self._began = 0.0
        self._stepping_since: float | None = None
        self._teardown_faults: set[str] = set()

    def started(self) -> list[str]:
        """The nodes whose processes were started."""
        return list(self.processes)

    def ends_by_itself(self, name: str) -> bool:
        """Whether node ``name`` exits by itself at the end (``exit_at_end``): all but
        rosbag2's recorder, which records until it is stopped."""
        return not (name == 'recorder' and self.recorder == 'rosbag2')

    def start_node(self, name: str) -> None:
        """Start node ``name`` with the run's overrides, placement and environment."""
        env = child_environment(self.domain_id, self.log_dir)
        if name == 'recorder' and self.recorder == 'rosbag2':
            self.processes[name] = self._start_rosbag2(env)
            return
        spec = node_spec(name, self.mode, self.duration, recorders=1 + bool(self.out),
                         overrides=self.overrides.get(name))
        if self.placement.get(name):
            spec.overrides['cpu_affinity'] = list(self.placement[name])
        if name == 'recorder':
            spec.overrides['output'] = self.out
        self.processes[name] = start_process(
            name, spec.command(self.scenario_path), env, self.log_dir / f'{name}.log')

    def _start_rosbag2(self, env: dict[str, str]) -> NodeProcess:
        """``ros2 bag record -s mcap`` of every topic of the run (the recorder node's) into
        ``out``, as a user would start it (:class:`~friction_control.recording.rosbag2_record.
        Rosbag2Record`): its node subscribes to every topic once the topic's publisher shows,
        and the plant counts it among the ``wait_for_recorders`` readers it waits for, so it
        misses no sample; pinned as the recorder node would be."""
        from friction_control.nodes.plant_node import RUN_TOPICS
        from friction_control.recording.rosbag2_record import Rosbag2Record, rosbag2_environment
        log = self.log_dir / 'recorder.log'
        record = Rosbag2Record(self.out, list(RUN_TOPICS), log, env=rosbag2_environment(env))
        process = start_process('recorder', record.prepare(), record.env, log)
        if self.placement.get('recorder'):
            # Just exec'd: one thread, whose mask the threads rosbag2 starts later inherit.
            os.sched_setaffinity(process.pid, self.placement['recorder'])
        return process

    def settle(self) -> None:
        """Listen before starting anything; when other nodes are on the domain already, give
        their publishers :data:`FOREIGN_ENDPOINTS_S` more to show."""
        self.spin(self.settle_s)
        settled = time.monotonic() + FOREIGN_ENDPOINTS_S
        while (foreign_nodes(self.collector) and not publishes_run_topics(self.collector)
               and time.monotonic() < settled):
            self.spin(BOOKKEEPING_PERIOD_S)
            self.bookkeeping(check_nodes=False)
        self.check_graph(0)

    def start(self) -> None:
        """Start every node but the plant; once this collector hears controller and reference
        (the plant steps as soon as it sees its peers, so nothing they publish is missed),
        the plant."""
        self._began = time.monotonic()
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for name in self.names[:-1]:
            self.start_node(name)
        peers = [topic for topics in PEER_TOPICS.values() for topic in topics]
        while not self.collector.hears(peers):
            # Discovery goes on meanwhile: a running pipeline whose participants this
            # collector had not heard within the settle (a loaded machine) shows now, by its
            # plant, before this run's own plant starts.
            self.check_graph(0, PLANT_TOPICS)
            self.bookkeeping()
            if time.monotonic() - self._began > self.first_sample_s:
                raise RunError(f'controller and reference not discovered within '
                               f'{self.first_sample_s:g} s; see the logs in {self.log_dir}')
            self.spin(BOOKKEEPING_PERIOD_S)
        self.start_node('plant')
        if self.placement.get('recorder'):
            # This process's collector runs beside the recorder. Pinned only now, as children
            # inherit the mask (restored at the exit, so a retry starts its nodes unpinned).
            from friction_control.nodes.timing import pin_process
            self._original_cpus = sorted(os.sched_getaffinity(0))
            pin_process(self.placement['recorder'])

    def collect(self) -> None:
        """Take the samples until the plant's last one is answered (or the plant is done and
        nothing more comes), failing on a stall, a start nobody heard, a dead node."""
        rec = self.recording
        plant = self.processes['plant']
        loop = [p for name, p in self.processes.items() if name != 'recorder']
        last_progress, seen, final_at = self._began, 0, None
        while True:
            # Take every message that arrives for BOOKKEEPING_PERIOD_S, then do the checks
            # once: checking after each message (a log read, four polls) made this collector
            # the slowest reader, which lost samples once the loop ran fast (--pin).
            self.spin(BOOKKEEPING_PERIOD_S)
            self.bookkeeping()
            if self.on_tick is not None:
                self.on_tick(self)
            now = time.monotonic()
            if len(rec.truth) != seen:
                seen, last_progress = len(rec.truth), now
            if seen == 0 and self._stepping(plant, now) > UNSEEN_START_S:
                raise MissedStart(f'the plant started stepping but none of its samples '
                                  f'arrived within {UNSEEN_START_S:g} s (discovery between '
                                  f'it and this collector incomplete)')
            if seen == 0 and now - self._began > self.first_sample_s:
                raise RunError(f'the plant published no sample within '
                               f'{self.first_sample_s:g} s; see the logs in {self.log_dir}')
            if seen and all(not p.alive() for p in loop):
                return  # the loop's nodes exited by themselves: nothing more will come
            if seen and node_logs.plant_done(plant.text()) and \
                    now - last_progress > ANSWER_GRACE_S:
                return  # the plant is done; what this collector missed is reported
            if 0 < seen <= self.n and now - last_progress > self.stall_s:
                self.watch.add('stall', '/plant', f'no new sample for '
                               f'{now - last_progress:.1f} s after {seen} samples; see the '
                               f'logs in {self.log_dir}')
            origin = 0 if self.mode == 'lockstep' else min(rec.truth) if seen else 0
            if seen and max(rec.truth) - origin >= self.n * self.period_ns:
                final_at = final_at or now
                if max(rec.truth) in rec.command or now - final_at > ANSWER_GRACE_S:
                    return

    def _stepping(self, plant: NodeProcess, now: float) -> float:
        """Seconds since the plant's log said it started stepping (0 before)."""
        if self._stepping_since is None and node_logs.plant_stepping(plant.text()):
            self._stepping_since = now
        return 0.0 if self._stepping_since is None else now - self._stepping_since

    def check_nodes(self) -> None:
        """A node that failed, or ended (even with 0) before the plant's run was done, is an
        ``abort``; a recorder that stopped on a failed write (a full disk) only spoils the
        recording: a ``failure`` event, the run goes on."""
        if self.interrupted is not None and self.phase != 'exit':
            raise Interrupted(self.interrupted)  # the nodes got the signal too: the stop
        plant = self.processes.get('plant')
        for name, p in self.processes.items():
            code = p.poll()
            if code is None:
                continue
            if name == 'recorder' and code and self.exits.recording_failure is None:
                self.exits.recording_failure = node_logs.recording_failure(p.text())
                if self.exits.recording_failure is not None:
                    self.watch.add('recording_failure', '/recorder',
                                   f'{self.exits.recording_failure}; the run goes on without '
                                   f'it')
            if name == 'recorder' and self.exits.recording_failure is not None:
                continue
            done = plant is not None and node_logs.plant_done(plant.text())
            if node_logs.teardown_hang(code, p.text()):
                if name not in self._teardown_faults:
                    self._teardown_faults.add(name)
                    self.watch.add('teardown_fault', f'/{name}', f'exit {code} after its run '
                                   f'was over; see {p.log_path}')
                continue
            if code != 0 or not done:
                self.watch.add('node_exit', f'/{name}', f'node {name} exited with code {code} '
                               f'before the run finished; last lines of {p.log_path}:\n'
                               f'{p.tail()}')

    def exit(self) -> None:
        """With ``exit_at_end`` (and no interruption) let the nodes exit by themselves, at
        most :data:`EXIT_WAIT_S` beyond the lockstep timeout; stop the rest (the loop's nodes
        first, the recorder last, so it sees everything); the exit codes."""
        procs = self.processes
        if self.exit_at_end and self.interrupted is None and procs:
            waited_from = time.monotonic()
            deadline = waited_from + self.exit_wait_s
            while (time.monotonic() < deadline and self.interrupted is None
                   and any(p.alive() for n, p in procs.items() if self.ends_by_itself(n))):
                self.spin(0.05)
                self.bookkeeping(check_nodes=False)
                self.exits.failed = self.failed_node()
                if self.exits.failed is not None:
                    break  # one failed: the others are stopped below
            self.exits.exit_wait_s = time.monotonic() - waited_from
        self.collector.decode()
        self.watch.hear(self.collector.take_news())
        self.stop_nodes()
        if 'recorder' in procs and not self.ends_by_itself('recorder'):
            # rosbag2 has no --disable-external-lib-logs: its rcl log file in ROS_LOG_DIR
            # (<exe>_<pid>_<ms>.log) holds the lines recorder.log has; one copy is enough.
            for copy in self.log_dir.glob(f'*_{procs["recorder"].pid}_*.log'):
                copy.unlink(missing_ok=True)
        if 'recorder' in procs and self.exits.recording_failure is None:
            self.exits.recording_failure = node_logs.recording_failure(procs['recorder'].text())
        if 'plant' in procs:
            self.exits.lockstep_timeouts = node_logs.lockstep_timeouts(procs['plant'].text())

    def stop_nodes(self) -> None:
        """Stop the nodes still running, the loop's first and the recorder last (it sees
        everything); note which had to be stopped and every exit code; unpin this process."""
        procs = self.processes
        self.exits.signalled = [name for name, p in procs.items()
                                if p.alive() and self.ends_by_itself(name)]
        spin = self._spin_quietly
        self.exits.codes = stop_processes([p for n, p in procs.items() if n != 'recorder'],
                                          spin=spin)
        self.exits.codes.update(stop_processes([p for n, p in procs.items()
                                                if n == 'recorder'], spin=spin))
        if self._original_cpus:
            from friction_control.nodes.timing import pin_process
            pin_process(self._original_cpus, allowed=self._original_cpus)
            self._original_cpus = []

    def failed_node(self) -> str | None:
        """A node that exited with a code other than 0 (``name (code)``), or None; a recorder
        that stopped on a failed write is known already and lets the others end by
        themselves."""
        for name, p in self.processes.items():
            code = p.poll()
            if code in (None, 0) or node_logs.teardown_hang(code, p.text()):
                continue
            if name == 'recorder' and node_logs.recording_failure(p.text()) is not None:
                continue
            return f'{name} ({code})'
        return None

    def _spin_quietly(self, seconds: float) -> None:
        """Serve the collector while the nodes stop (what they still publish is taken)."""
        try:
            self.spin(seconds)
        except Exception:  # noqa: BLE001 - the context may be going: then just wait
            time.sleep(seconds)

    def finish(self) -> None:
        """The base's reconciliation, then what the stop says: nodes that did not end
        cleanly, and those that had to be stopped, with the wait measured."""
        super().finish()
        if self.out and self.interrupted is None and self.exits.recording_failure is None:
            self.check_recording()
        unclean = {name: code for name, code in self.exits.codes.items()
                   if code not in CLEAN_EXITS
                   and not node_logs.teardown_hang(code, self.processes[name].text())}
        for name, code in self.exits.codes.items():
            if name not in self._teardown_faults and node_logs.teardown_hang(
                    code, self.processes[name].text()):
                self._teardown_faults.add(name)
                self.watch.add('teardown_fault', f'/{name}', f'exit {code} after its run was '
                               f'over; see {self.processes[name].log_path}')
        if unclean and self.interrupted is None:
            print(f'warning: nodes did not exit cleanly: {unclean}; see {self.log_dir}',
                  file=sys.stderr)
        if self.exit_at_end and self.exits.signalled and self.interrupted is None:
            names, waited = ', '.join(self.exits.signalled), self.exits.exit_wait_s
            why = (f'once {self.exits.failed} had failed' if self.exits.failed else
                   'as they had not exited by themselves')
            print(f'warning: {names} stopped with SIGINT {waited:.1f} s after the run, {why}; '
                  f'see {self.log_dir}', file=sys.stderr)

    def check_recording(self) -> None:
        """Hold the finished bag against what the pipeline published: every message of the
        loop's topics this collector took from sample 0 on (the plant's wait for its
        recorders covers no earlier one), and every sample of the plant's done line. What it
        lacks is a ``recording_gaps`` failure: a recorder that fell behind and overwrote what
        it had not written, or one that matched a publisher late, loses data silently, and a
        run whose recording is short must not say ok."""
        from friction_control.interface import (CLOCK_TOPIC, ENCODER_TOPIC, GROUND_TRUTH_TOPIC,
                                                RECORDED_TOPICS)
        from friction_control.recording.reader import RecordingError, topic_counts
        try:
            counts = topic_counts(self.out)
        except (RecordingError, OSError) as exc:
            self.watch.add('recording_gaps', '/recorder', f'the bag cannot be counted: {exc}')
            return
        taken = self.collector.arrived_since_sample0
        expected = {topic: taken.get(topic, 0) for topic in RECORDED_TOPICS}
        plant = self.processes.get('plant')
        if plant is not None and node_logs.plant_done(plant.text()):
            samples = node_logs.plant_rate(plant.text())[0]
            for topic in (ENCODER_TOPIC, GROUND_TRUTH_TOPIC) + (
                    (CLOCK_TOPIC,) if self.mode == 'lockstep' else ()):
                expected[topic] = max(expected[topic], samples)
        missing = {topic: n - counts.get(topic, 0) for topic, n in expected.items()
                   if counts.get(topic, 0) < n}
        self.exits.recording_missing = missing
        if missing:
            self.watch.add('recording_gaps', '/recorder', 'the bag lacks ' + ', '.join(
                f'{n} of {expected[t]} {t} messages' for t, n in missing.items())
                + f' the pipeline published; see {self.log_dir}/recorder.log')

    def plant_wakeups(self) -> dict[str, float]:
        """The wake-up figures of the plant's done line (empty when it has none)."""
        plant = self.processes.get('plant')
        return node_logs.plant_wakeups(plant.text()) if plant is not None else {}
