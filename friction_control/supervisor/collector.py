"""The supervisor's own node: it records what the loop publishes and hears every other channel
a run can be changed or spoiled through.

:func:`make_collector` builds it: reliable subscriptions to the run's topics (their raw CDR
bytes kept, decoded into a :class:`Recording` once a bookkeeping period), to ``/diagnostics``
(the nodes' health, decoded up to :data:`MAX_DIAGNOSTICS_BYTES`; anything bigger is only
counted), to ``/parameter_events`` (every parameter change of every node on the domain) and to
the pipeline's lifecycle transition events. What it heard besides the recording is handed to
the watch (:mod:`~friction_control.supervisor.watch`) by :meth:`Collector.take_news`.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Sequence

import numpy as np

from friction_control.interface import (CLOCK_TOPIC, COMMAND_TOPIC, CONTROLLER_STATE_TOPIC,
                                        ENCODER_TOPIC, GROUND_TRUTH_TOPIC, MEMORY_NAMES,
                                        REFERENCE_TOPIC)
from friction_control.physics.reference import ReferenceSample
from friction_control.sim.metrics import COLUMNS

MAX_DIAGNOSTICS_BYTES = 64 * 1024
"""Largest ``/diagnostics`` message the collector decodes (bytes): a node's status is about
1 KB; a bigger one is a stranger's (or a flood), only counted."""
TRANSITION_EVENT_TOPIC = '/{node}/transition_event'
"""Where a managed node publishes its lifecycle transitions (rcl_lifecycle)."""
PARAMETER_EVENTS_TOPIC = '/parameter_events'
PEER_TOPICS = {'controller': (COMMAND_TOPIC, CONTROLLER_STATE_TOPIC),
               'reference': (REFERENCE_TOPIC,)}
"""Per peer of the plant, the topics on which the collector hears it: the plant steps as soon
as it sees its peers, so it starts only once the collector hears a publisher on each (what
they publish before that would go unrecorded)."""
PLANT_SAMPLE_TOPICS = frozenset((ENCODER_TOPIC, GROUND_TRUTH_TOPIC, CLOCK_TOPIC))
"""The topics of the plant's samples: the first message on one marks sample 0."""
PRIMARY_STATES_BELOW = 10
"""lifecycle_msgs/State: the primary states have ids 1 to 4, the transition states 10 to 15."""


@dataclass
class Recording:
    """Everything published on the package's topics, keyed by stamp (ns)."""

    truth: dict[int, dict[str, float]] = field(default_factory=dict)
    encoder: dict[int, tuple[float, float | None, float]] = field(default_factory=dict)
    reference: dict[int, ReferenceSample] = field(default_factory=dict)
    command: dict[int, float] = field(default_factory=dict)
    state: dict[int, dict[str, float]] = field(default_factory=dict)
    sample_sent_ns: dict[int, int] = field(default_factory=dict)
    """When the plant sent each sample (DDS source timestamp, ns; realtime runs only)."""
    answer_sent_ns: dict[int, int] = field(default_factory=dict)
    """When the controller sent its answer to each sample (DDS source timestamp, ns; realtime
    runs only)."""

    def columns(self, origin_ns: int | None = None) -> dict[str, np.ndarray]:
        """One row per plant sample, in :data:`friction_control.sim.metrics.COLUMNS` (and
        ``z`` when the plant's friction has a state: LuGre's, as ``simulate`` adds it).

        ``t`` counts from ``origin_ns`` (default: the first sample). ``y`` is the reference
        the controller used (its state), ``yd``, ``ydd`` the published reference at the stamp
        (extrapolated from the newest earlier one when none has that stamp); ``tau2`` the
        command answering the sample. What was not received is NaN.
        """
        stamps = sorted(self.truth)
        if origin_ns is None:
            origin_ns = stamps[0] if stamps else 0
        ref_stamps = sorted(self.reference)
        rows = np.full((len(stamps), len(COLUMNS)), math.nan)
        index = {c: i for i, c in enumerate(COLUMNS)}
        for r, stamp in enumerate(stamps):
            row = rows[r]
            truth = self.truth[stamp]
            row[index['t']] = (stamp - origin_ns) / 1e9
            for col, key in (('x', 'x'), ('v', 'v'), ('tau1', 'tau1'),
                             ('applied', 'applied_force'), ('friction', 'friction'),
                             ('psi', 'psi'), ('psi_mean', 'psi_mean'),
                             ('stuck_time', 'stuck_time')):
                row[index[col]] = truth.get(key, math.nan)
            if stamp in self.encoder:
                x, v, _ = self.encoder[stamp]
                row[index['x_meas']] = x
                row[index['v_meas']] = math.nan if v is None else v
            ref = self.reference.get(stamp)
            if ref is None:
                i = bisect.bisect_right(ref_stamps, stamp) - 1
                if i >= 0:
                    ref = self.reference[ref_stamps[i]].extrapolate(
                        (stamp - ref_stamps[i]) / 1e9)
            if ref is not None:
                row[index['y']], row[index['yd']], row[index['ydd']] = ref.y, ref.yd, ref.ydd
            state = self.state.get(stamp)
            if state is not None:
                row[index['y']] = state.get('y', row[index['y']])
                row[index['psi_hat']] = state.get('psi_hat', math.nan)
                row[index['tau2']] = state.get('tau2', math.nan)
            if stamp in self.command:
                row[index['tau2']] = self.command[stamp]
        out = {c: rows[:, i].copy() for i, c in enumerate(COLUMNS)}
        if stamps and all(name in self.truth[stamps[0]] for name in MEMORY_NAMES):
            # A plant with friction state (LuGre): its z, as simulate gives it.
            for name in MEMORY_NAMES:
                out[name] = np.array([self.truth[s].get(name, math.nan) for s in stamps])
        return out

    def unanswered(self) -> int:
        """Samples received without the command answering them."""
        return sum(1 for s in self.truth if s not in self.command)


class Status(NamedTuple):
    """One node's status out of a ``/diagnostics`` message."""

    node: str
    """The node's name: the status name before its colon (``plant: stage simulator``)."""
    level: int
    message: str
    values: dict[str, str]


class ParameterChange(NamedTuple):
    """One parameter of one node changed, added or deleted (from ``/parameter_events``)."""

    node: str
    """Fully qualified node name, as the event gives it."""
    what: str
    """``changed``, ``new`` or ``deleted``."""
    name: str
    value: str


class Transition(NamedTuple):
    """A step of a lifecycle transition of a managed node (from its ``transition_event``
    topic): rcl_lifecycle publishes two per transition, into the transition state
    (``deactivating``) and out of it into the next primary state (``inactive``)."""

    node: str
    start: str
    goal: str
    goal_is_primary: bool
    """Whether ``goal`` is a primary state (unconfigured, inactive, active, finalized)."""


@dataclass
class News:
    """What the collector heard since the last :meth:`Collector.take_news`, besides the
    recording."""

    statuses: list[Status] = field(default_factory=list)
    parameter_changes: list[ParameterChange] = field(default_factory=list)
    transitions: list[Transition] = field(default_factory=list)
    diagnostics_messages: int = 0
    diagnostics_bytes: int = 0
    oversized_diagnostics: int = 0
    """``/diagnostics`` messages larger than :data:`MAX_DIAGNOSTICS_BYTES` (not decoded)."""


def parameter_text(value: Any) -> str:
    """An ``rcl_interfaces/ParameterValue`` as text (``5e-324``, ``true``, ``[1, 2]``)."""
    from rclpy.parameter import parameter_value_to_python
    try:
        return repr(parameter_value_to_python(value))
    except Exception:  # noqa: BLE001 - a value of a type rclpy does not know: say so
        return f'(a value of type {value.type})'


def make_collector(context: Any, recording: Recording | None = None,
                   command_interface: str = 'joint_state', *, timed: bool = False,
                   managed_nodes: Sequence[str] = ('controller',)) -> Any:
    """A node that subscribes (reliably) to every topic, fills a :class:`Recording` and
    keeps what else it heard (:class:`News`) for the watch.

    With ``command_interface`` ``float64_multi_array`` (the scenario's) commands carry no
    stamp: the collector counts them and takes the command answering sample k from the
    controller's ``/controller/state`` stamped t_k (its ``tau2``, the force it sent).

    Its callbacks only store the raw CDR bytes (as the recorder does); messages are decoded
    in :meth:`decode` once a bookkeeping period. A Python callback that decoded and parsed
    five topics at lockstep speed fell behind the plant on two loaded cores until the
    reader's history overflowed; storing bytes keeps up. With ``timed`` (realtime runs) the
    encoder's and the answers' DDS source timestamps are kept too, for the deadline figures.
    The plant counts a recording reader (``wait_for_recorders``) only once it is subscribed
    to every topic of the run, ``/clock`` and ``/diagnostics`` included. Built lazily so that
    importing this module (for ``--help``) does not import rclpy.

    :param managed_nodes: the lifecycle nodes whose transitions it hears.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from lifecycle_msgs.msg import TransitionEvent
    from rcl_interfaces.msg import ParameterEvent
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock as ClockMsg
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from friction_control.interface import (CLOCK_TOPIC, COMMAND_TOPIC, CONTROLLER_STATE_TOPIC,
                                            DIAGNOSTICS_TOPIC, ENCODER_TOPIC,
                                            GROUND_TRUTH_TOPIC, REFERENCE_TOPIC)
    from friction_control.nodes.messages import (parse_command, parse_encoder,
                                                 parse_named_values, parse_reference)
    from friction_control.nodes.process import WithMessageInfo
    from friction_control.nodes.qos import COLLECTOR_QOS, QOS

    topics = {
        GROUND_TRUTH_TOPIC: (JointState, parse_named_values, 'truth'),
        ENCODER_TOPIC: (JointState, parse_encoder, 'encoder'),
        REFERENCE_TOPIC: (JointTrajectory, parse_reference, 'reference'),
        COMMAND_TOPIC: (JointState, parse_command, 'command'),
        CONTROLLER_STATE_TOPIC: (JointState, parse_named_values, 'state'),
    }
    dropped = {CLOCK_TOPIC: ClockMsg}
    unstamped_commands = command_interface == 'float64_multi_array'
    if unstamped_commands:
        del topics[COMMAND_TOPIC]
        dropped[COMMAND_TOPIC] = Float64MultiArray
    answer_topic = CONTROLLER_STATE_TOPIC if unstamped_commands else COMMAND_TOPIC
    timed_topics = {ENCODER_TOPIC: 'sample_sent_ns', answer_topic: 'answer_sent_ns'}
    events_qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

    class Collector(Node):
        """Records the run and hears its other channels; the supervisor's own node."""

        def __init__(self) -> None:
            super().__init__('run_collector', context=context,
                             start_parameter_services=False)
            self.recording = recording if recording is not None else Recording()
            self.malformed = 0
            self.received = 0
            """Messages taken so far, of every topic."""
            self.arrived: dict[str, int] = {}
            """Messages taken so far per loop topic: data on a topic before this run's own
            publisher of it started comes from another pipeline, whether or not the graph
            lists that publisher yet."""
            self.arrived_since_sample0: dict[str, int] = {}
            """Messages taken per loop topic from the plant's first sample on: what a
            recording must hold (a realtime reference publishes y(0) before the plant
            starts, which a recorder matched later never gets, and need not)."""
            self.raw: dict[str, list[Any]] = {topic: [] for topic in topics}
            self.news = News()
            self._diagnostics: list[bytes] = []
            self.subscriptions_by_topic = {}
            for topic, (kind, _, _) in topics.items():
                callback = (WithMessageInfo(self._timed(topic)) if timed and topic in
                            timed_topics else self._store(topic))
                self.subscriptions_by_topic[topic] = self.create_subscription(
                    kind, topic, callback, COLLECTOR_QOS, raw=True)
            for topic, kind in dropped.items():
                self.subscriptions_by_topic[topic] = self.create_subscription(
                    kind, topic, self._counter(topic), COLLECTOR_QOS, raw=True)
            self.subscriptions_by_topic[DIAGNOSTICS_TOPIC] = self.create_subscription(
                DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, QOS,
                raw=True)
            self.create_subscription(ParameterEvent, PARAMETER_EVENTS_TOPIC,
                                     self._on_parameter_event, events_qos)
            for node in managed_nodes:
                self.create_subscription(
                    TransitionEvent, TRANSITION_EVENT_TOPIC.format(node=node),
                    lambda msg, node=node: self._on_transition(node, msg), events_qos)

        def hears(self, topics: Sequence[str]) -> bool:
            """Whether this collector has a publisher matched on every one of ``topics``."""
            return all(self.subscriptions_by_topic[t].get_publisher_count() > 0
                       for t in topics)

        def _arrived(self, topic: str) -> None:
            """Count a message of ``topic``, whatever is kept of it."""
            self.received += 1
            self.arrived[topic] = self.arrived.get(topic, 0) + 1
            if self.arrived_since_sample0 or topic in PLANT_SAMPLE_TOPICS:
                self.arrived_since_sample0[topic] = self.arrived_since_sample0.get(topic, 0) + 1

        def _store(self, topic: str) -> Any:
            def on_message(data: bytes) -> None:
                self.raw[topic].append(data)
                self._arrived(topic)
            return on_message

        def _timed(self, topic: str) -> Any:
            def on_message(data: bytes, info: dict[str, Any]) -> None:
                self.raw[topic].append((data, info['source_timestamp']))
                self._arrived(topic)
            return on_message

        def _counter(self, topic: str) -> Any:
            return lambda data: self._arrived(topic)

        def _on_diagnostics(self, data: bytes) -> None:
            self.received += 1
            self.news.diagnostics_messages += 1
            self.news.diagnostics_bytes += len(data)
            if len(data) > MAX_DIAGNOSTICS_BYTES:
                self.news.oversized_diagnostics += 1
            else:
                self._diagnostics.append(data)

        def _on_parameter_event(self, msg: ParameterEvent) -> None:
            for what, params in (('changed', msg.changed_parameters),
                                 ('new', msg.new_parameters),
                                 ('deleted', msg.deleted_parameters)):
                for p in params:
                    self.news.parameter_changes.append(ParameterChange(
                        msg.node, what, p.name, parameter_text(p.value)))

        def _on_transition(self, node: str, msg: TransitionEvent) -> None:
            self.news.transitions.append(Transition(
                node, msg.start_state.label, msg.goal_state.label,
                msg.goal_state.id < PRIMARY_STATES_BELOW))

        def decode(self) -> Recording:
            """Decode what arrived since the last call into :attr:`recording`."""
            rec = self.recording
            for topic, (kind, parse, field_name) in topics.items():
                target = getattr(rec, field_name)
                sent = getattr(rec, timed_topics[topic]) if timed and topic in timed_topics \
                    else None
                buffer, self.raw[topic] = self.raw[topic], []
                for item in buffer:
                    data, source_ns = item if sent is not None else (item, None)
                    try:
                        got = parse(deserialize_message(data, kind))
                    except ValueError:
                        self.malformed += 1
                        continue
                    target[got[0]] = got[1] if field_name != 'encoder' else got[1:]
                    if sent is not None:
                        sent.setdefault(got[0], source_ns)
                    if unstamped_commands and field_name == 'state' and 'tau2' in got[1]:
                        rec.command[got[0]] = got[1]['tau2']
            return rec

        def take_news(self) -> News:
            """What was heard besides the recording since the last call, the diagnostics
            decoded into statuses."""
            news, self.news = self.news, News()
            buffer, self._diagnostics = self._diagnostics, []
            for data in buffer:
                try:
                    msg = deserialize_message(data, DiagnosticArray)
                except Exception:  # noqa: BLE001 - not a DiagnosticArray: a stranger's bytes
                    continue
                for status in msg.status:
                    news.statuses.append(Status(
                        status.name.split(':', 1)[0].strip(), ord(status.level),
                        status.message, {kv.key: kv.value for kv in status.values}))
            return news

    return Collector()
