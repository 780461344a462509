"""Node ``recorder``: records the package's topics into a rosbag2-compatible MCAP bag.

It does what ``ros2 bag record -s mcap`` does for these topics, without rosbag2: raw (CDR)
subscriptions, log time = the DDS reception time of the message info (the node's sim time under
``use_sim_time``), publish time = the publisher's source timestamp, offered QoS and type hash
per channel, a flush at least every ``flush_period_s`` so a killed recorder loses at most that
much, and a finished file with a summary on SIGINT or SIGTERM. The file format lives in
:mod:`friction_control.recording.writer`.
"""

from __future__ import annotations

import errno
import functools
import importlib
import sys
import time
from typing import Any, Mapping, Sequence

import rclpy
import rclpy.logging
from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.topic_endpoint_info import TopicEndpointInfo

from friction_control.recording.offered_qos import OfferedQos
from friction_control.recording.writer import BagWriter, COMPRESSIONS, TopicStats
from friction_control.nodes.configured_node import (apply_cpu_affinity,
                                                    audit_parameter_sources)
from friction_control.nodes.node_parameters import (ConfigurationError, declare_from_table,
                                                    warn_unknown_overrides)
from friction_control.nodes.process import QuietStopNode, WithMessageInfo, main_for
from friction_control.interface import RECORDED_TOPICS, RECORDING_DEPTH
from friction_control.sim.parameters import SPECS, spec

#: Topics recorded by default and their types (``/rosout`` is left out on purpose).
DEFAULT_TOPIC_TYPES: dict[str, str] = {
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/encoder': 'sensor_msgs/msg/JointState',
    '/force_command': 'sensor_msgs/msg/JointState',
    '/reference': 'trajectory_msgs/msg/JointTrajectory',
    '/plant/ground_truth': 'sensor_msgs/msg/JointState',
    '/controller/state': 'sensor_msgs/msg/JointState',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
DEFAULT_TOPICS: list[str] = list(DEFAULT_TOPIC_TYPES)

#: Subscription queue depth of a topic outside the loop's (``/diagnostics``, a user's): as deep as
#: the publishers' history; the loop's topics get :data:`~friction_control.interface.
#: RECORDING_DEPTH`, so that a recorder slower than a lockstep loop falls behind losing nothing.
SUBSCRIPTION_DEPTH = 1000
#: Starts the line logged when a topic is subscribed (rosbag2 logs "Subscribed to topic").
SUBSCRIBED_MESSAGE = 'subscribed to '
#: How often topics whose type is not known yet are looked up in the graph (steady time, s).
DISCOVERY_PERIOD_S = 0.25
#: Longest time a topic's first messages wait for its publishers to show in the graph (s).
CHANNEL_QOS_WAIT_S = 0.5
#: With ``exit_when_publishers_leave``: how long the graph must show no publisher of a
#: recorded topic, and nothing new arrive, before the recorder finishes (s).
END_QUIET_S = 1.0
#: Starts the line logged when the recorder finishes because every publisher left.
PUBLISHERS_LEFT_MESSAGE = 'every publisher of the recorded topics has left: '


RECORDING_STOPPED = 'recording stopped; '
"""In the line a recorder logs and prints when a write failed and it gave up (``run`` reads
it)."""


def stamp_summary(stats: TopicStats) -> str:
    """``'; by stamp: 1 hole (longest 5.02 s), 1 restart'`` when the stamps show holes or
    restarts that sequence numbers cannot (a restarted publisher numbers from 1 again)."""
    parts = []
    if stats.stamp_holes:
        parts.append(f'{stats.stamp_holes} hole{"s" * (stats.stamp_holes > 1)} (longest '
                     f'{stats.longest_stamp_hole_s:.3g} s)')
    if stats.stamp_restarts:
        parts.append(f'{stats.stamp_restarts} restart{"s" * (stats.stamp_restarts > 1)}')
    return f'; by stamp: {", ".join(parts)}' if parts else ''


def _rmw_name(policy: Any) -> str:
    """Return rmw's string for a QoS policy enum (``KEEP_LAST`` -> ``keep_last``)."""
    return policy.name.lower()


def _sec_nsec(duration: Any) -> tuple[int, int]:
    """Split an rclpy Duration into rosbag2's (sec, nsec); infinite stays 9223372036.854775807."""
    return divmod(int(duration.nanoseconds), 10 ** 9)


def reception_time_ns(info: Mapping[str, Any]) -> int | None:
    """Return when DDS received a message (``received_timestamp`` of its info), in ns.

    rosbag2 logs a message at this time, not at the clock read in the callback, which comes
    later by however long the message waited for the executor. ``None`` when the middleware
    gives no reception time (0 or absent).

    :param info: The message info of a two-argument subscription callback.
    """
    received = info.get('received_timestamp')
    return int(received) if received and int(received) > 0 else None


def offered_qos_from_endpoint(info: TopicEndpointInfo) -> OfferedQos:
    """Convert one publisher's discovered QoS into what rosbag2 records.

    :param info: An entry of ``Node.get_publishers_info_by_topic``.
    """
    qos = info.qos_profile
    return OfferedQos(
        history=_rmw_name(qos.history),
        depth=int(qos.depth),
        reliability=_rmw_name(qos.reliability),
        durability=_rmw_name(qos.durability),
        deadline=_sec_nsec(qos.deadline),
        lifespan=_sec_nsec(qos.lifespan),
        liveliness=_rmw_name(qos.liveliness),
        liveliness_lease_duration=_sec_nsec(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
    )


def subscription_qos(publishers: Sequence[TopicEndpointInfo] = (),
                     depth: int = SUBSCRIPTION_DEPTH) -> QoSProfile:
    """Choose the recording QoS: reliable and volatile unless every publisher says otherwise.

    Reliable loses nothing from reliable publishers but never matches a best-effort one, so a
    topic whose known publishers are all best-effort is recorded best-effort; a topic whose
    publishers are all transient-local is recorded transient-local to get their stored samples
    (the adaptation rosbag2 makes).

    :param publishers: The publishers known when subscribing. The package's own are reliable
        and volatile (``nodes.qos.QOS``), so their topics are recorded reliable and volatile
        (a transient-local reader would match none of them); the plant's start-up wait
        (``wait_for_recorders``), not a stored history, makes the recording complete.
    :param depth: The queue depth (KEEP_LAST).
    """
    reliability = ReliabilityPolicy.RELIABLE
    durability = DurabilityPolicy.VOLATILE
    if publishers:
        profiles = [info.qos_profile for info in publishers]
        if all(p.reliability == ReliabilityPolicy.BEST_EFFORT for p in profiles):
            reliability = ReliabilityPolicy.BEST_EFFORT
        if all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles):
            durability = DurabilityPolicy.TRANSIENT_LOCAL
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=reliability, durability=durability)


def message_class(type_name: str) -> type:
    """Import the Python class of ``pkg/msg/Type``.

    :raises ValueError: If the name is not of that form.
    :raises ImportError: If the interface package is not installed.
    """
    parts = type_name.split('/')
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'not a message type name: {type_name!r}')
    package, namespace, name = parts
    module = importlib.import_module(f'{package}.{namespace}')
    try:
        return getattr(module, name)
    except AttributeError:
        raise ImportError(f'{type_name} is not in {package}.{namespace}') from None


def default_output() -> str:
    """Return a fresh bag directory name in the working directory, like rosbag2's default."""
    return time.strftime('friction_control_%Y_%m_%d-%H_%M_%S')


class RecorderNode(QuietStopNode):
    """Subscribes raw to the configured topics and writes every message to one bag.

    As rosbag2 does, a configured topic is subscribed once a publisher of it shows in the
    graph (looked up every 0.25 s), with QoS matching the publishers (reliable and volatile for
    the package's topics). A topic's channel is created at its first message, with the offered
    QoS of the publishers present then.

    With ``exit_when_publishers_leave``, once something was recorded and then no publisher of
    any recorded topic has been in the graph for :data:`END_QUIET_S` with nothing new
    arriving, the recorder sets :attr:`finished`: run by
    :func:`~friction_control.nodes.process.main_for`, it then finishes the bag and exits 0.
    The nodes leave the graph only after their readers acknowledged everything, so by then
    all of it is in the bag.
    """

    def __init__(self, *, node_name: str = 'recorder', **kwargs: Any) -> None:
        """Declare the parameters, open the bag and subscribe.

        :param node_name: Node name.
        :param kwargs: Passed to :class:`rclpy.node.Node` (``context``,
            ``parameter_overrides``, ``namespace``, ...).
        """
        super().__init__(node_name, **kwargs)
        refusal = audit_parameter_sources(self, {s.name: s for s in SPECS['recorder']},
                                          kwargs.get('cli_args'))
        if refusal is not None:
            raise ValueError(refusal)
        # Declared from the package's one parameter table, like every node's.
        values = {}
        for name in ('cpu_affinity', 'output', 'topics', 'compression', 'flush_period_s',
                     'exit_when_publishers_leave'):
            try:
                values[name] = declare_from_table(self, spec('recorder', name))
            except ConfigurationError as exc:  # refused as the recorder's other checks are
                raise ValueError(str(exc)) from None
        warn_unknown_overrides(self)
        output, topics = values['output'], list(values['topics'])
        compression, flush_period_s = values['compression'], values['flush_period_s']
        if compression not in COMPRESSIONS:
            raise ValueError(f"parameter 'compression' must be one of {COMPRESSIONS}, "
                             f'got {compression!r}')
        try:
            cpus = spec('recorder', 'cpu_affinity').check(list(values['cpu_affinity'] or []))
        except ValueError as exc:
            raise ValueError(f'parameter {exc}') from None
        apply_cpu_affinity(self, cpus)
        self._topics: list[str] = []
        for topic in topics:
            resolved = self.resolve_topic_name(topic)
            if resolved not in self._topics:
                self._topics.append(resolved)
        self._writer = BagWriter(output or default_output(), compression=compression,
                                 flush_period_s=flush_period_s)
        self._closed = False
        self.failure: str | None = None
        """Why recording stopped early (a write failed: a full disk); the process exits 1."""
        self.lost = 0
        """Messages that arrived after a write failed, not recorded."""
        self._warned_no_reception_time = False
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # Messages of topics whose publishers the graph does not show yet: (first arrival in
        # steady ns, [(data, log time, publish time, sequence number)]).
        self._pending: dict[str, tuple[int, list[tuple[bytes, int, int, Any]]]] = {}
        self._types: dict[str, str] = {}
        self._subscriptions_by_topic: dict[str, Any] = {}
        self._unrecordable: set[str] = set()
        # Steady timers: flushing and discovery must go on when sim time is paused or absent.
        # The timer flushes every period; the writer also flushes on a write once a period has
        # passed, which covers an executor too busy to serve the timer.
        self._flush_timer = self.create_timer(flush_period_s, self._flush, clock=self._steady)
        self._discovery_timer = self.create_timer(DISCOVERY_PERIOD_S, self._discover,
                                                  clock=self._steady)
        self.finished = False
        """Set once every publisher left (``exit_when_publishers_leave``): the process then
        finishes the bag and ends."""
        self._quiet_since: tuple[int, float] | None = None
        if values['exit_when_publishers_leave']:
            self._end_timer = self.create_timer(DISCOVERY_PERIOD_S, self._check_end,
                                                clock=self._steady)
        self._discover()
        where = self._writer.bag_directory or self._writer.mcap_path
        self.get_logger().info(
            f'recording {len(self._topics)} topics to {where} (compression {compression}, '
            f'flush every {flush_period_s:g} s)')

    @property
    def writer(self) -> BagWriter:
        """The bag being written."""
        return self._writer

    @property
    def subscribed_topics(self) -> list[str]:
        """Configured topics that have a subscription (type known)."""
        return list(self._subscriptions_by_topic)

    def stats(self) -> dict[str, TopicStats]:
        """Per-topic message counts and detected gaps (topics with a channel)."""
        return self._writer.stats()

    def _discover(self) -> None:
        """Subscribe to every configured topic whose type is known; stop once all are."""
        pending = [t for t in self._topics
                   if t not in self._subscriptions_by_topic and t not in self._unrecordable]
        graph: dict[str, list[str]] = {}
        if pending:
            graph = dict(self.get_topic_names_and_types())
        for topic in pending:
            # As rosbag2 does: subscribe once a publisher shows, with QoS that matches it
            # (volatile for the package's topics: the plant starts only once this recorder
            # is subscribed to every topic of the run, see wait_for_recorders).
            if not self.get_publishers_info_by_topic(topic):
                continue
            types = graph.get(topic) or ([DEFAULT_TOPIC_TYPES[topic]]
                                         if topic in DEFAULT_TOPIC_TYPES else [])
            if not types:
                continue
            if len(types) > 1:
                self.get_logger().warning(
                    f'{topic} has several types {types}; recording {types[0]}')
            self._subscribe(topic, types[0])
        if all(t in self._subscriptions_by_topic or t in self._unrecordable
               for t in self._topics):
            self._discovery_timer.cancel()

    def _subscribe(self, topic: str, type_name: str) -> None:
        """Create the raw subscription of one topic."""
        try:
            msg_type = message_class(type_name)
        except (ImportError, ValueError) as error:
            self.get_logger().error(f'cannot record {topic}: {error}')
            self._unrecordable.add(topic)
            return
        publishers = [info for info in self.get_publishers_info_by_topic(topic)
                      if info.topic_type == type_name]
        self._types[topic] = type_name
        qos = subscription_qos(publishers, RECORDING_DEPTH if topic in RECORDED_TOPICS
                               else SUBSCRIPTION_DEPTH)
        self._subscriptions_by_topic[topic] = self.create_subscription(
            msg_type, topic, WithMessageInfo(functools.partial(self._on_message, topic)),
            qos, raw=True)
        self.get_logger().info(f'{SUBSCRIBED_MESSAGE}{topic} ({type_name}, '
                               f'{_rmw_name(qos.reliability)}, {_rmw_name(qos.durability)})')

    def _on_message(self, topic: str, data: bytes, info: dict[str, Any]) -> None:
        """Write one raw message; the first ones on a topic wait for its channel."""
        if self.failure is not None:
            self.lost += 1
            return
        if self._closed:
            return
        message = (data, self._log_time_ns(info), int(info.get('source_timestamp') or 0),
                   info.get('publication_sequence_number'))
        try:
            if self._writer.has_topic(topic):
                self._write(topic, message)
                return
            self._pending.setdefault(topic, (self._steady.now().nanoseconds, []))[1].append(
                message)
            self._open_channel_when_ready(topic)
        except OSError as exc:
            self._storage_failed(exc)

    def _storage_failed(self, exc: OSError) -> None:
        """A write failed (ENOSPC, EIO, a quota): stop recording, keep what the last flush
        holds as a readable bag (:meth:`BagWriter.abandon`), say what is kept and from when
        data is lost, and end the process with 1 (no traceback). Every later message is
        counted as lost."""
        if self.failure is not None:
            return
        finished = self._writer.abandon()
        for timer in (self._flush_timer, self._discovery_timer):
            timer.cancel()
        kept, until_ns = self._writer.flushed
        where = self._writer.bag_directory or self._writer.mcap_path
        cause = exc.strerror or str(exc)
        code = errno.errorcode.get(exc.errno or 0, '')
        until = 'its start' if until_ns is None else f'log time {until_ns / 1e9:.3f} s'
        self.failure = (
            f'cannot write {where}: {cause}{f" ({code})" if code else ""}: {RECORDING_STOPPED}'
            f'the bag keeps the {kept} messages flushed up to {until}, everything after is '
            f'lost ' + ('(finished without an index: ros2 bag and mcap read it)' if finished
                        else '(a torn tail after them: salvage() reads the prefix)'))
        self.get_logger().error(self.failure)
        self._pending.clear()
        self.context.try_shutdown()

    def _log_time_ns(self, info: Mapping[str, Any]) -> int:
        """Return a received message's log time as rosbag2's recorder takes it.

        Under sim time (``use_sim_time``) the node clock now; otherwise the DDS reception time
        (:func:`reception_time_ns`), or the node clock, with a warning once, when the
        middleware gives none.
        """
        clock = self.get_clock()
        if not clock.ros_time_is_active:
            received = reception_time_ns(info)
            if received is not None:
                return received
            if not self._warned_no_reception_time:
                self._warned_no_reception_time = True
                self.get_logger().warning(
                    'the middleware gives no reception time (received_timestamp); log times '
                    'are the node clock in the callback instead')
        return clock.now().nanoseconds

    def _write(self, topic: str, message: tuple[bytes, int, int, Any]) -> None:
        """Append one (data, log time, publish time, sequence number) to the bag."""
        data, log_time_ns, publish_time_ns, sequence_number = message
        self._writer.write(topic, data, log_time_ns=log_time_ns,
                           publish_time_ns=publish_time_ns,
                           publication_sequence_number=sequence_number)

    def _open_channel_when_ready(self, topic: str, *, force: bool = False) -> None:
        """Create the channel of a pending topic and write its held messages.

        A message can arrive before the graph lists its publisher (DDS matching runs ahead of
        ROS discovery information); the channel's offered QoS would then be empty, so the first
        messages are held until the publisher shows or ``CHANNEL_QOS_WAIT_S`` passes.
        """
        first_ns, messages = self._pending[topic]
        type_name = self._types[topic]
        try:
            publishers = [info for info in self.get_publishers_info_by_topic(topic)
                          if info.topic_type == type_name]
        except Exception:  # noqa: B902 - no graph after shutdown: keep the data, without QoS
            publishers = []
        waited_s = (self._steady.now().nanoseconds - first_ns) * 1e-9
        if not publishers and not force and waited_s < CHANNEL_QOS_WAIT_S:
            return
        hashes = [str(info.topic_type_hash) for info in publishers]
        self._writer.add_topic(
            topic, type_name,
            offered_qos_profiles=[offered_qos_from_endpoint(info) for info in publishers],
            type_hash=next((h for h in hashes if h.startswith('RIHS')), None))
        del self._pending[topic]
        for message in messages:
            self._write(topic, message)

    def _check_end(self) -> None:
        """Timer (``exit_when_publishers_leave``): finished once something was recorded and no
        configured topic has had a publisher in the graph for :data:`END_QUIET_S`, with nothing
        new arriving meanwhile (so what was in flight is taken first)."""
        if self._closed or self.finished:
            return
        received = self._writer.message_count + sum(len(m) for _, m in self._pending.values())
        if not received or any(self.count_publishers(t) for t in self._topics):
            self._quiet_since = None
            return
        now = time.monotonic()
        if self._quiet_since is None or self._quiet_since[0] != received:
            self._quiet_since = (received, now)
            return
        if now - self._quiet_since[1] >= END_QUIET_S:
            self._end_timer.cancel()
            self.get_logger().info(f'{PUBLISHERS_LEFT_MESSAGE}finishing the bag')
            self.finished = True

    def _flush(self) -> None:
        """Timer: open channels that waited long enough, then flush the bag."""
        try:
            for topic in list(self._pending):
                self._open_channel_when_ready(topic)
            self._writer.flush()
        except OSError as exc:
            self._storage_failed(exc)

    def close(self) -> None:
        """Stop recording and finish the bag (summary, metadata); idempotent."""
        summary = self._finish()
        if summary:
            self.get_logger().info(summary)

    def destroy_node(self) -> None:
        """Finish the bag, then destroy the node.

        The summary is logged after the node is gone: after SIGINT the context is already shut
        down and the node's ``/rosout`` publisher could not send it.
        """
        summary = self._finish()
        logger_name = self.get_logger().name
        super().destroy_node()
        if summary:
            rclpy.logging.get_logger(logger_name).info(summary)

    def _finish(self) -> str:
        """Close the bag once; return the summary to log ('' if it was closed before)."""
        if self._closed:
            return ''
        self._closed = True
        if self.failure is not None:
            return f'{self.failure}; {self.lost} messages arrived after it'
        for timer in (self._flush_timer, self._discovery_timer):
            timer.cancel()
        try:
            for topic in list(self._pending):
                self._open_channel_when_ready(topic, force=True)
            self._writer.close()
        except OSError as exc:
            self._storage_failed(exc)
            return f'{self.failure}; {self.lost} messages arrived after it'
        where = self._writer.bag_directory or self._writer.mcap_path
        lines = [f'{topic}: {s.message_count} messages, {s.missing} missing in '
                 f'{s.gap_events} gaps' + stamp_summary(s)
                 for topic, s in self._writer.stats().items()]
        return f'wrote {self._writer.message_count} messages to {where}' + ''.join(
            f'\n  {line}' for line in lines)


def main(args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT or SIGTERM, then finish the bag (as every node's main,
    :func:`~friction_control.nodes.process.main_for`).

    Both signals shut the context down (rclpy's handlers and the ``EventsExecutor``'s own),
    which ends the spin between callbacks, so that the node's destruction closes the file
    properly instead of the process dying mid-chunk; Python's own SIGINT handler is replaced
    (``defer_interrupt``), whose ``KeyboardInterrupt`` once cut a chunk's flush short. The
    ``EventsExecutor`` costs a fraction of the ``SingleThreadedExecutor``'s Python work per
    message; the recorder takes six messages per lockstep sample, so this bounds the whole
    pipeline's rate.

    A parameter that cannot work (a wrong compression, CPUs the process may not use, an output
    that exists already) is printed and exits 2, as the other nodes do.

    :param args: Command-line arguments (``--ros-args ...``); ``None`` uses ``sys.argv``.
    """
    return main_for(_configured_recorder, args, defer_interrupt=True,
                    sections=('recorder',))


def _configured_recorder() -> RecorderNode:
    """A :class:`RecorderNode`, its refusals as :class:`ConfigurationError` for ``main_for``."""
    try:
        return RecorderNode()
    except (ValueError, ImportError, OSError) as exc:
        raise ConfigurationError(str(exc)) from None


if __name__ == '__main__':
    sys.exit(main())
