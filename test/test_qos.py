"""The package's QoS does what docs/nodes.md says of it, over real DDS in one process.

Volatile: a reader that joins late receives nothing published before it matched (no stored
samples replayed: a restarted node never acts on old samples or commands, ``ros2 topic echo``
shows the present). KEEP_LAST 1000, reliable: a reader that stalls for 1000 samples (10 s at
100 Hz) catches up with every one of them, in order.
"""
from __future__ import annotations

import time
from typing import Any, Callable

import pytest
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from friction_control.nodes.messages import ns_to_stamp, stamp_to_ns
from friction_control.nodes.qos import COLLECTOR_QOS, QOS, SUBSCRIPTION_QOS

pytestmark = pytest.mark.nodes

WAIT_S = 30.0  # bound on discovery and delivery, never a timing assertion
TOPIC = '/qos_probe'
STALLED_SAMPLES = 1000
"""What docs/nodes.md says a stalled reader catches up with: 10 s at 100 Hz."""


def sample(k: int) -> JointState:
    msg = JointState(name=['stage'], position=[float(k)])
    msg.header.stamp = ns_to_stamp(k)
    return msg


def spin_until(executor: SingleThreadedExecutor, done: Callable[[], bool]) -> bool:
    deadline = time.monotonic() + WAIT_S
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    return done()


def test_a_late_reader_gets_no_stored_samples(ros_context: Any) -> None:
    """50 samples go out with nobody listening; a reader of each role joins, then 5 more and
    a last one: each reader gets exactly the 6 (reliable delivery keeps one writer's order, so
    stored samples, had there been any, would have come before the last)."""
    node = Node('qos_late', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    publisher = node.create_publisher(JointState, TOPIC, QOS)
    try:
        for k in range(50):
            publisher.publish(sample(k))
        got: dict[str, list[int]] = {'control': [], 'recording': []}
        for role, qos in (('control', SUBSCRIPTION_QOS), ('recording', COLLECTOR_QOS)):
            node.create_subscription(JointState, TOPIC,
                                     lambda m, r=role: got[r].append(stamp_to_ns(m.header.stamp)),
                                     qos)
        assert spin_until(executor, lambda: publisher.get_subscription_count() == 2)
        for k in range(50, 56):
            publisher.publish(sample(k))
        assert spin_until(executor, lambda: all(55 in g for g in got.values())), got
        assert got == {'control': list(range(50, 56)), 'recording': list(range(50, 56))}
    finally:
        executor.shutdown()
        node.destroy_node()


def test_a_stalled_reader_catches_up_with_1000_samples(ros_context: Any) -> None:
    """The reader's process does not take a single sample while 1000 go out (its executor is
    not spun): afterwards it takes all of them, in order, none overwritten."""
    writer = Node('qos_writer', context=ros_context)
    reader = Node('qos_reader', context=ros_context)
    writer_executor = SingleThreadedExecutor(context=ros_context)
    reader_executor = SingleThreadedExecutor(context=ros_context)
    writer_executor.add_node(writer)
    reader_executor.add_node(reader)
    got: list[int] = []
    reader.create_subscription(JointState, TOPIC,
                               lambda m: got.append(stamp_to_ns(m.header.stamp)),
                               SUBSCRIPTION_QOS)
    publisher = writer.create_publisher(JointState, TOPIC, QOS)
    try:
        assert spin_until(writer_executor, lambda: publisher.get_subscription_count() == 1)
        for k in range(STALLED_SAMPLES):
            publisher.publish(sample(k))
        assert publisher.wait_for_all_acked(Duration(seconds=WAIT_S)), 'never all held'
        assert got == []  # stalled: nothing taken yet
        assert spin_until(reader_executor, lambda: len(got) >= STALLED_SAMPLES), len(got)
        assert got == list(range(STALLED_SAMPLES))
    finally:
        writer_executor.shutdown()
        reader_executor.shutdown()
        reader.destroy_node()
        writer.destroy_node()


RECORDING_SAMPLES = 12_000
"""More than Fast DDS's default reader limit (5000 samples), which capped a KEEP_LAST reader
of any depth at about 6000 (measured), and than the control readers' 1000."""
STALLED_RECORDER = """
import sys, rclpy
from sensor_msgs.msg import JointState
from friction_control.nodes.messages import stamp_to_ns
from friction_control.nodes.qos import COLLECTOR_QOS, use_package_middleware_profiles
use_package_middleware_profiles()
rclpy.init()
node = rclpy.create_node('stalled_recorder')
got = []
node.create_subscription(JointState, sys.argv[1],
                         lambda m: got.append(stamp_to_ns(m.header.stamp)), COLLECTOR_QOS)
while node.count_publishers(sys.argv[1]) < 1:
    rclpy.spin_once(node, timeout_sec=0.05)
print('ready', flush=True)
sys.stdin.readline()  # stalled: nothing is taken until the writer says go
while len(got) < int(sys.argv[2]):
    rclpy.spin_once(node, timeout_sec=5.0)
    if not node.count_publishers(sys.argv[1]):
        break
print(len(got), got == list(range(len(got))), flush=True)
"""


def test_a_recording_reader_that_takes_nothing_for_12000_samples_loses_none(
        ros_context: Any, node_env: dict[str, str]) -> None:
    """A recording reader (:data:`COLLECTOR_QOS`, the nodes' Fast DDS profiles, its own
    process) whose executor takes nothing while 12 000 samples go out, at about the rate of a
    lockstep loop: then it takes every one, in order. Before, 1000 deep, it kept the last
    1000; 100 000 deep under Fast DDS's default limits, about 6000."""
    import subprocess
    import sys
    reader = subprocess.Popen(
        [sys.executable, '-c', STALLED_RECORDER, TOPIC, str(RECORDING_SAMPLES)], env=node_env,
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    writer = Node('qos_burst', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(writer)
    publisher = writer.create_publisher(JointState, TOPIC, QOS)
    try:
        assert reader.stdout is not None and reader.stdin is not None
        assert spin_until(executor, lambda: publisher.get_subscription_count() == 1)
        assert reader.stdout.readline().strip() == 'ready', reader.stderr.read()
        for k in range(RECORDING_SAMPLES):
            publisher.publish(sample(k))
            if k % 100 == 99:
                time.sleep(0.05)  # about 2000 samples a second, as a lockstep loop
        assert publisher.wait_for_all_acked(Duration(seconds=WAIT_S)), 'never all held'
        reader.stdin.write('go\n')
        reader.stdin.flush()
        out, err = reader.communicate(timeout=WAIT_S + 30)
        assert out.split() == [str(RECORDING_SAMPLES), 'True'], (out, err[-2000:])
    finally:
        if reader.poll() is None:
            reader.kill()
            reader.communicate()
        executor.shutdown()
        writer.destroy_node()
