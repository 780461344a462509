"""What a person's first tools see, and what a recording gets (issue 13, item 9).

The publishers are volatile, so a reader that joins mid-run, with the QoS ``ros2 topic echo``
chooses (transient local only when every publisher offers it), gets the present, not a
replay of stored samples; a recording is complete because the plant starts only once each
recording reader is subscribed to every topic of the run. Nodes in one process (the harness),
own domain; every wait is bounded.
"""
from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
import pytest
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from friction_control.interface import (CLOCK_TOPIC, COMMAND_TOPIC, CONTROLLER_STATE_TOPIC,
                                        DIAGNOSTICS_TOPIC, ENCODER_TOPIC, GROUND_TRUTH_TOPIC,
                                        REFERENCE_TOPIC)
from friction_control.nodes.messages import stamp_to_ns
from friction_control.sim.parameters import defaults
from friction_control.nodes.qos import COLLECTOR_QOS
from friction_control.testing.harness import Harness

from conftest import scenario_path

pytestmark = pytest.mark.nodes

WAIT_S = 60.0  # bound on discovery and delivery, never a timing assertion
FIG3 = 'paper_fig3_full_state'


def echo_qos(node: Node, topic: str) -> QoSProfile:
    """The reliability and durability ``ros2 topic echo`` (ros2topic 0.32) subscribes with:
    reliable when every publisher is, transient local when every publisher is; as deep as the
    publishers' history, so that a replay of stored samples would show whole."""
    infos = node.get_publishers_info_by_topic(topic)
    profile = QoSProfile(depth=1000)
    if infos and all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos):
        profile.reliability = ReliabilityPolicy.RELIABLE
    else:
        profile.reliability = ReliabilityPolicy.BEST_EFFORT
    if infos and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                     for i in infos):
        profile.durability = DurabilityPolicy.TRANSIENT_LOCAL
    else:
        profile.durability = DurabilityPolicy.VOLATILE
    return profile


def test_a_reader_joining_mid_run_gets_the_present_only(domain_id: int) -> None:
    """Well past the publishers' depth (1000 samples) into a lockstep run, an ``echo``-like
    reader of ``/encoder`` and ``/clock`` first gets a sample newer than any the run's
    collector already had: nothing stored is replayed."""
    with Harness(scenario_path(FIG3), domain_id=domain_id, duration=60.0) as harness:
        assert harness.spin_until(lambda: len(harness.recording.truth) > 1500, WAIT_S)
        late = Node('late_echo', context=harness.context)
        first: dict[str, int] = {}
        qos = {topic: echo_qos(late, topic) for topic in (ENCODER_TOPIC, CLOCK_TOPIC)}
        newest = max(harness.recording.truth)
        late.create_subscription(
            JointState, ENCODER_TOPIC,
            lambda m: first.setdefault(ENCODER_TOPIC, stamp_to_ns(m.header.stamp)),
            qos[ENCODER_TOPIC])
        late.create_subscription(
            ClockMsg, CLOCK_TOPIC, lambda m: first.setdefault(CLOCK_TOPIC, stamp_to_ns(m.clock)),
            qos[CLOCK_TOPIC])
        harness.executor.add_node(late)
        try:
            assert harness.spin_until(lambda: len(first) == 2, WAIT_S), first
        finally:
            harness.executor.remove_node(late)
            late.destroy_node()
    period = 10_000_000
    assert first[ENCODER_TOPIC] > newest and first[CLOCK_TOPIC] > newest, (
        f'first samples {first[ENCODER_TOPIC] // period}, {first[CLOCK_TOPIC] // period} '
        f'of a reader joining after sample {newest // period}: stored ones replayed')
    assert all(q.durability == DurabilityPolicy.VOLATILE for q in qos.values()), {
        topic: q.durability for topic, q in qos.items()}


class PartialRecorder(Node):
    """A recording reader that subscribes to ground truth first and to the rest of the run's
    topics later (as a recorder that subscribes once it sees each publisher may); notes the
    stamps it receives per topic."""

    TYPES = {ENCODER_TOPIC: JointState, GROUND_TRUTH_TOPIC: JointState,
             COMMAND_TOPIC: JointState, CONTROLLER_STATE_TOPIC: JointState,
             REFERENCE_TOPIC: JointTrajectory, CLOCK_TOPIC: ClockMsg,
             DIAGNOSTICS_TOPIC: DiagnosticArray}

    def __init__(self, context: Any) -> None:
        super().__init__('partial_recorder', context=context)
        self.stamps: dict[str, list[int]] = {topic: [] for topic in self.TYPES}
        self._subscribe(GROUND_TRUTH_TOPIC)

    def _subscribe(self, topic: str) -> None:
        def note(msg: Any) -> None:
            if topic == CLOCK_TOPIC:
                self.stamps[topic].append(stamp_to_ns(msg.clock))
            else:
                self.stamps[topic].append(stamp_to_ns(msg.header.stamp))
        self.create_subscription(self.TYPES[topic], topic, note, COLLECTOR_QOS)

    def subscribe_the_rest(self) -> None:
        for topic in self.TYPES:
            if topic != GROUND_TRUTH_TOPIC:
                self._subscribe(topic)


def test_plant_waits_until_each_recording_reader_reads_every_topic(domain_id: int) -> None:
    """A recording reader subscribed to ground truth but not yet to the other topics of the
    run does not count: the plant waits (past its grace) until it reads all of them, and then
    that reader gets the first message of every topic."""
    overrides = {'plant': {'wait_for_recorders': 2, 'startup_timeout_s': 120.0}}
    with Harness(scenario_path(FIG3), domain_id=domain_id, duration=0.5,
                 overrides=overrides) as harness:  # its collector is the other reader
        plant = harness.nodes['plant']
        reader = PartialRecorder(harness.context)
        harness.executor.add_node(reader)
        try:
            def all_seen() -> bool:  # controller, reference and both readers of truth
                return plant.started or not any(
                    what in m for m in plant._peers()
                    for what in ('a controller', 'a reference', 'recording readers of'))
            assert harness.spin_until(all_seen, WAIT_S), plant._peers()
            harness.spin_until(lambda: plant.started,
                               defaults('plant')['startup_grace_s'] + 3.0)
            assert not plant.started, 'stepped with a recording reader of ground truth only'
            waiting = ' '.join(plant._peers())
            assert f'partial_recorder not to {ENCODER_TOPIC}' in waiting, waiting
            assert CLOCK_TOPIC in waiting and 'run_collector' not in waiting, waiting
            reader.subscribe_the_rest()
            assert harness.spin_until(lambda: plant.done and harness.finished(), WAIT_S)
            harness.spin_until(lambda: False, 0.3)  # the last messages in flight
        finally:
            harness.executor.remove_node(reader)
            reader.destroy_node()
    n = harness.samples
    for topic in (ENCODER_TOPIC, GROUND_TRUTH_TOPIC, COMMAND_TOPIC, CONTROLLER_STATE_TOPIC,
                  REFERENCE_TOPIC, CLOCK_TOPIC):
        assert sorted(reader.stamps[topic]) == [k * 10_000_000 for k in range(n + 1)], topic
    assert reader.stamps[DIAGNOSTICS_TOPIC], 'no diagnostics'


def test_recording_readers_are_counted_on_every_topic_of_the_run() -> None:
    """The topics a recording reader must read are those of the recorder's default list, the
    data the run publishes (``/clock`` in lockstep only)."""
    from friction_control.nodes.plant_node import RUN_TOPICS
    from friction_control.nodes.recorder_node import DEFAULT_TOPICS
    assert set(RUN_TOPICS) == set(DEFAULT_TOPICS) == {
        ENCODER_TOPIC, GROUND_TRUTH_TOPIC, CLOCK_TOPIC, COMMAND_TOPIC, REFERENCE_TOPIC,
        CONTROLLER_STATE_TOPIC, DIAGNOSTICS_TOPIC}
