"""The nodes one at a time and together: parameters, malformed input, timeouts, realtime.

Each test has its own Context and domain id; a test node plays the missing peer.
"""
from __future__ import annotations

import contextlib
import math
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import pytest
import yaml
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from friction_control.control.laws import TrackingGains
from friction_control.physics.encoder import Measurement
from friction_control.sim.metrics import compute_metrics
from friction_control.interface import (CLOCK_TOPIC, COMMAND_TOPIC, CONTROLLER_STATE_TOPIC,
                                        DIAGNOSTICS_TOPIC, ENCODER_TOPIC, GROUND_TRUTH_TOPIC,
                                        REFERENCE_TOPIC)
from friction_control.nodes.configured_node import DIAGNOSTICS_PERIOD_S
from friction_control.nodes.messages import (encoder_msg, ns_to_stamp, parse_command,
                                             parse_named_values, parse_reference, reference_msg,
                                             stamp_to_ns)
from friction_control.nodes.node_parameters import ConfigurationError, unknown_overrides
from friction_control.nodes.process import WATCHDOG_MARKER, spin_until_shutdown
from friction_control.nodes.qos import COLLECTOR_QOS, QOS, SUBSCRIPTION_QOS
from friction_control.nodes.controller_node import ControllerNode
from friction_control.nodes.plant_node import PlantNode
from friction_control.nodes.reference_node import ReferenceNode
from friction_control.sim.parameters import SPECS
from friction_control.physics.reference import ReferenceSample
from friction_control.sim.scenario import Scenario, ScenarioError
from friction_control.sim.clock import s_to_ns
from friction_control.sim.sampled_plant import SampledPlant
from friction_control.sim.simulation import simulate
from friction_control.testing.harness import Harness, scenario_overrides

from conftest import node_process, REPO, scenario_path, spin_until, wait_for_log, WAIT_S

pytestmark = pytest.mark.processes

FIG3 = 'paper_fig3_full_state'


class FakeController(Node):
    """Answers the plant's encoder samples with whatever ``answer(k)`` returns.

    ``answer`` gives a list of JointState commands for sample k (stamped by this class unless
    they carry a stamp already), or None to stay silent. Also records ground truth.
    """

    def __init__(self, context: Any, answer: Callable[[int], list[JointState] | None],
                 period_ns: int) -> None:
        super().__init__('fake_controller', context=context)
        self.answer = answer
        self.period_ns = period_ns
        self.truth: dict[int, dict[str, float]] = {}
        self.pub = self.create_publisher(JointState, COMMAND_TOPIC, QOS)
        self.create_subscription(JointState, ENCODER_TOPIC, self._on_encoder,
                                 QOS)
        self.create_subscription(JointState, GROUND_TRUTH_TOPIC, self._on_truth,
                                 QOS)
        # The plant waits for a reference too: pretend to be one.
        self.create_publisher(JointTrajectory, REFERENCE_TOPIC, QOS)
        self.create_subscription(ClockMsg, CLOCK_TOPIC, lambda _: None, QOS)

    def _on_encoder(self, msg: JointState) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        for command in self.answer(stamp // self.period_ns) or []:
            if stamp_to_ns(command.header.stamp) == 0:
                command.header.stamp = msg.header.stamp
            self.pub.publish(command)

    def _on_truth(self, msg: JointState) -> None:
        stamp, values = parse_named_values(msg)
        self.truth[stamp // self.period_ns] = values


def command(effort: list[float], name: tuple[str, ...] = ('stage',)) -> JointState:
    msg = JointState()
    msg.name = list(name)
    msg.effort = effort
    return msg


def plant_with_fake(context: Any, answer: Callable[[int], list[JointState] | None],
                    duration: float, **plant_params: Any) -> tuple[PlantNode, FakeController,
                                                                   SingleThreadedExecutor]:
    path = scenario_path(FIG3)
    extra = {'duration_s': duration, 'timing_mode': 'lockstep', 'startup_timeout_s': 10.0}
    extra.update(plant_params)
    plant = PlantNode(context=context,
                      parameter_overrides=scenario_overrides(path, 'plant', extra))
    fake = FakeController(context, answer, plant.period_ns)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(plant)
    executor.add_node(fake)
    return plant, fake, executor


# -- parameters --------------------------------------------------------------------------------
@pytest.mark.parametrize('node_class, section', [
    (PlantNode, 'plant'), (ControllerNode, 'controller'), (ReferenceNode, 'reference')])
def test_parameters_are_declared_from_the_table(ros_context: Any, node_class: type,
                                                section: str) -> None:
    node = node_class(context=ros_context)
    try:
        for spec in SPECS['shared'] + SPECS[section]:
            d = node.describe_parameter(spec.name)
            assert d.description == spec.description
            assert d.read_only == spec.read_only
            if spec.kind is float and spec.low is not None:
                assert d.floating_point_range[0].from_value == spec.low
                assert d.floating_point_range[0].to_value == spec.high
            if spec.kind is int and spec.low is not None:
                assert d.integer_range[0].from_value == spec.low
            if spec.kind is str and spec.choices:
                assert all(c in d.additional_constraints for c in spec.choices)
        builtin = {'use_sim_time', 'start_type_description_service'}
        own = {s.name for s in SPECS['shared'] + SPECS[section]} | builtin
        assert set(node._parameters) == own, 'a node declares only shared and its section'
    finally:
        node.destroy_node()


def test_invalid_parameter_changes_are_rejected_with_a_reason(ros_context: Any) -> None:
    node = ControllerNode(context=ros_context)
    try:
        for name, value, words in (('g1', 0.0, ('g1', 'out of range', '0.001')),
                                   ('g2', -1.0, ('g2', 'out of range')),
                                   ('g2', 5e-324, ('g2', 'out of range', '1e-06')),
                                   ('g1', 'fast', ('type',)),
                                   ('mass_kg', 2.0, ('read-only',)),
                                   ('law', 'pd', ('read-only',)),
                                   ('force_limit_n', -3.0, ('force_limit_n',))):
            result = node.set_parameters([Parameter(name, value=value)])[0]
            assert not result.successful, (name, value)
            assert all(w in result.reason for w in words), result.reason
        assert node.controller.gains == TrackingGains(2.0, 1.0), 'nothing was applied'
        ok = node.set_parameters([Parameter('g1', value=3.0), Parameter('force_limit_n',
                                                                        value=4.0)])
        assert all(r.successful for r in ok)
        assert node.controller.gains.g1 == 3.0 and node.controller.force_limit == 4.0
    finally:
        node.destroy_node()


ABSURD = [
    # (node, parameter, value, words the refusal holds); paper scenario: Delta = 0.01 s,
    # breakaway force phi(0) beta1 = 1 N
    ('plant', 'command_timeout_s', 5e-324, ('command_timeout_s', 'subnormal')),
    ('plant', 'command_timeout_s', 0.015, ('command_timeout_s', '2 sample_period_s', '0.02')),
    ('controller', 'reference_timeout_s', 5e-324, ('reference_timeout_s', 'subnormal')),
    ('controller', 'reference_timeout_s', 0.01, ('reference_timeout_s', '2 sample_period_s')),
    ('controller', 'future_stamp_tolerance_s', 0.0, ('future_stamp_tolerance_s',
                                                     'sample_period_s', 'costs at most')),
    ('controller', 'future_stamp_tolerance_s', 5e-324, ('future_stamp_tolerance_s',
                                                        'subnormal')),
    ('controller', 'force_limit_n', 5e-324, ('force_limit_n', 'subnormal')),
    ('controller', 'force_limit_n', 1.0, ('force_limit_n', 'phi(0)', 'break the stage away')),
    ('reference', 'amplitude_m', -1.0, ('amplitude_m', '0')),
    ('reference', 'amplitude_m', 0.0, ('amplitude_m', 'constant shape')),
    ('reference', 'frequency_rad_s', 0.0, ('frequency_rad_s', 'constant')),
    ('reference', 'frequency_rad_s', 320.0, ('frequency_rad_s', 'Nyquist')),
]
"""Values in range but at which a node cannot do its job (docs/parameters.md), each refused."""
NODE_CLASSES = {'plant': PlantNode, 'controller': ControllerNode, 'reference': ReferenceNode}


def _absurd_id(case: tuple[str, str, float, tuple[str, ...]]) -> str:
    return f'{case[1]}={case[2]:g}'


@pytest.mark.parametrize('case', ABSURD, ids=_absurd_id)
def test_absurd_values_are_refused_in_a_scenario_file(tmp_path: Path, case: tuple) -> None:
    """``simulate`` and ``run`` load the scenario this way: the file is refused, naming the
    key and the reason."""
    node, name, value, words = case
    tree = yaml.safe_load(scenario_path(FIG3).read_text())
    tree.setdefault(node, {'ros__parameters': {}})['ros__parameters'][name] = value
    path = tmp_path / 'absurd.yaml'
    path.write_text(yaml.safe_dump(tree))
    with pytest.raises(ScenarioError) as info:
        Scenario.from_file(path)
    assert all(w in str(info.value) for w in words), str(info.value)


@pytest.mark.parametrize('case', ABSURD, ids=_absurd_id)
def test_absurd_values_are_refused_at_start_and_live(ros_context: Any, case: tuple) -> None:
    """Given at start (what ``-p`` and ``--params-file`` give a node), the node does not
    start: ConfigurationError with the reason (``main_for`` prints it and exits 2); set live
    (``ros2 param set``, the ``set_parameters`` service), the change is refused with the
    reason and nothing is applied."""
    node, name, value, words = case
    node_class = NODE_CLASSES[node]
    base = scenario_overrides(scenario_path(FIG3), node)
    with pytest.raises(ConfigurationError) as info:
        node_class(context=ros_context, parameter_overrides=base + [Parameter(name,
                                                                              value=value)])
    assert all(w in str(info.value) for w in words), str(info.value)
    started = node_class(context=ros_context, parameter_overrides=base)
    try:
        before = started.get_parameter(name).value
        result = started.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful, (name, value)
        # rclpy's own range check words a value below the range ('out of range')
        assert name in result.reason and (all(w in result.reason for w in words)
                                          or 'out of range' in result.reason), result.reason
        assert started.get_parameter(name).value == before
        assert started.params.values[name] == before
    finally:
        started.destroy_node()


def test_zero_disables_a_timeout_and_the_force_limit_and_normal_values_pass(
        ros_context: Any) -> None:
    """0 keeps its ROS meaning (disabled, no limit), live too; values at the bounds pass; a
    subnormal given as text, as ``ros2 param set`` sends 5e-324, is refused as such."""
    base = scenario_overrides(scenario_path(FIG3), 'controller')
    node = ControllerNode(context=ros_context, parameter_overrides=base + [
        Parameter('reference_timeout_s', value=0.0), Parameter('force_limit_n', value=0.0)])
    try:
        assert node.controller.force_limit == math.inf
        for name, value in (('force_limit_n', 1.01), ('reference_timeout_s', 0.02),
                            ('future_stamp_tolerance_s', 0.01), ('force_limit_n', 0.0),
                            ('reference_timeout_s', 0.0)):
            result = node.set_parameters([Parameter(name, value=value)])[0]
            assert result.successful, (name, value, result.reason)
        result = node.set_parameters([Parameter('force_limit_n', value='5e-324')])[0]
        assert not result.successful and 'subnormal' in result.reason, result.reason
    finally:
        node.destroy_node()
    plant = PlantNode(context=ros_context, parameter_overrides=scenario_overrides(
        scenario_path(FIG3), 'plant', {'command_timeout_s': 0.0, 'actuator_limit_n': 0.0}))
    plant.destroy_node()
    with pytest.raises(ConfigurationError, match='actuator_limit_n: must be 0 .* > phi'):
        PlantNode(context=ros_context, parameter_overrides=scenario_overrides(
            scenario_path(FIG3), 'plant', {'actuator_limit_n': 0.5}))


def test_a_wakeup_spin_over_half_the_period_is_refused(ros_context: Any) -> None:
    """``wakeup_spin_s`` polls the clock for the end of each period: more than half of it is
    refused, naming the bound; half is taken."""
    period = [Parameter('timing_mode', value='realtime'),
              Parameter('sample_period_s', value=0.01)]
    with pytest.raises(ConfigurationError, match=r'wakeup_spin_s = 0.0051 s is more than half '
                       r'of sample_period_s = 0.01 s.*at most 0.005 s'):
        PlantNode(context=ros_context,
                  parameter_overrides=period + [Parameter('wakeup_spin_s', value=0.0051)])
    PlantNode(context=ros_context,
              parameter_overrides=period + [Parameter('wakeup_spin_s', value=0.005)]
              ).destroy_node()


@pytest.mark.parametrize('node_class', [PlantNode, ControllerNode, ReferenceNode])
def test_use_sim_time_is_refused_where_it_would_stop_a_realtime_node(
        ros_context: Any, node_class: type) -> None:
    """A realtime node runs on the wall clock: ``use_sim_time`` true, at start or set live, is
    refused with the reason (it would wait for a /clock nobody publishes); lockstep takes it."""
    realtime = [Parameter('timing_mode', value='realtime')]
    with pytest.raises(ConfigurationError, match='realtime node runs on the wall clock'):
        node_class(context=ros_context,
                   parameter_overrides=realtime + [Parameter('use_sim_time', value=True)])
    node = node_class(context=ros_context, parameter_overrides=realtime)
    try:
        result = node.set_parameters([Parameter('use_sim_time', value=True)])[0]
        assert not result.successful and 'wall clock' in result.reason, result.reason
        assert node.get_parameter('use_sim_time').value is False
    finally:
        node.destroy_node()
    node = node_class(context=ros_context)  # lockstep
    try:
        assert node.set_parameters([Parameter('use_sim_time', value=True)])[0].successful
    finally:
        node.destroy_node()


def test_stability_is_checked_by_the_core(ros_context: Any) -> None:
    """The on-set check builds the gains, whose error explains the stability condition."""
    node = ControllerNode(context=ros_context)
    try:
        assert 'Hurwitz' in node._check({'g1': 0.0, 'g2': 1.0})
        assert node._check({'g1': 1.0, 'g2': 1.0}) is None
    finally:
        node.destroy_node()


@pytest.mark.parametrize('overrides, words', [
    ({'g1': True}, ('g1', 'number')),          # a bool for a float
    ({'g1': -1.0}, ('g1',)),                   # out of range
    ({'law': 'bogus'}, ('law', 'one of')),     # not a choice
    ({'measure_velocity': False}, ('position_only',)),  # full_state needs a velocity sensor
    ({'cpu_affinity': [100_000]}, ('cpu_affinity', 'not available')),  # no such CPU
    ({'cpu_affinity': [-1]}, ('cpu_affinity', '>= 0')),
])
def test_bad_node_parameters_raise_configuration_error(ros_context: Any,
                                                       overrides: dict[str, Any],
                                                       words: tuple[str, ...]) -> None:
    with pytest.raises(ConfigurationError) as info:
        ControllerNode(context=ros_context,
                       parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
    assert all(w in str(info.value) for w in words), str(info.value)


@pytest.mark.parametrize('node_class', [PlantNode, ControllerNode, ReferenceNode])
def test_unknown_overrides_are_named_and_known_ones_are_not(
        ros_context: Any, node_class: type) -> None:
    """A typo is reported; a name another node declares (a shared file), ROS's own and QoS
    overrides are not; the node still starts (ROS ignores undeclared overrides)."""
    node = node_class(context=ros_context, parameter_overrides=[
        Parameter('gain_g1', value=2.0), Parameter('mass_kgs', value=1.0),
        Parameter('g1', value=2.0), Parameter('amplitude_m', value=1.0),
        Parameter('output', value='x.mcap'), Parameter('use_sim_time', value=False),
        Parameter('qos_overrides./encoder.publisher.depth', value=10)])
    try:
        assert unknown_overrides(node) == ['gain_g1', 'mass_kgs']
    finally:
        node.destroy_node()


@pytest.mark.parametrize('text, words', [
    ('/**:\n  ros__parameters:\n    mass_kg: [1.0\n', ('params',)),        # not YAML
    ('controller:\n  ros__parameters:\n    g1: fast\n', ('g1', 'number')),  # not a number
    ('/**:\n  ros__parameters:\n    mass_kg: -1.0\n', ('mass_kg',)),       # out of range
    ('controller:\n  ros__parameters:\n    law: bogus\n', ('law', 'one of')),
])
def test_malformed_parameter_files_are_rejected(tmp_path: Path, node_env: dict[str, str],
                                                text: str, words: tuple[str, ...]) -> None:
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    proc = subprocess.run(
        [sys.executable, '-m', 'friction_control.nodes.controller_node', '--ros-args',
         '--params-file', str(path)], env=node_env, cwd=REPO, capture_output=True, text=True,
        timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert 'Traceback' not in proc.stderr, proc.stderr
    assert all(w in proc.stderr for w in words), proc.stderr


@pytest.mark.parametrize('module, args, words', [
    ('reference_node', ['-p', 'amplitude_m:=0.0'], ('amplitude_m', 'constant shape')),
    ('controller_node', ['-p', 'force_limit_n:=5e-324'], ('force_limit_n', 'subnormal')),
])
def test_absurd_values_given_with_p_stop_the_node_with_the_reason(
        node_env: dict[str, str], module: str, args: list[str], words: tuple[str, ...]) -> None:
    """``ros2 run ... --ros-args -p NAME:=VALUE`` with a value the node cannot work with:
    exit 2 and the reason, no traceback (rcl reads 5e-324 as a string: still named a
    subnormal)."""
    proc = subprocess.run([sys.executable, '-m', f'friction_control.nodes.{module}',
                           '--ros-args', *args], env=node_env, cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert 'Traceback' not in proc.stderr and all(w in proc.stderr for w in words), proc.stderr


@pytest.mark.skipif(not hasattr(__import__('os'), 'sched_setaffinity'), reason='Linux only')
@pytest.mark.parametrize('module', ['controller_node', 'recorder_node'])
def test_cpu_affinity_pins_every_thread_of_the_node(tmp_path: Path, node_env: dict[str, str],
                                                    module: str) -> None:
    """A node process started with cpu_affinity runs all its threads (DDS ones too) there."""
    import os
    cpu = sorted(os.sched_getaffinity(0))[-1]
    args = ['--params-file', str(scenario_path(FIG3))] if module == 'controller_node' else [
        '-p', f'output:={tmp_path / "pinned.mcap"}']
    log = tmp_path / 'node.log'
    with node_process(module, [*args, '-p', f'cpu_affinity:=[{cpu}]'], node_env, log) as proc:
        wait_for_log(proc, log, 'process pinned to CPU')
        assert f'process pinned to CPU [{cpu}]' in log.read_text()
        masks = {tid: os.sched_getaffinity(int(tid))
                 for tid in os.listdir(f'/proc/{proc.pid}/task')}
        assert len(masks) > 3 and all(m == {cpu} for m in masks.values()), masks


@pytest.mark.parametrize('args, words', [
    (['-p', 'cpu_affinity:=[100000]'], ('cpu_affinity', 'not available')),
    (['-p', 'compression:=lz4'], ('compression',)),
])
def test_recorder_refuses_bad_parameters_with_a_message(tmp_path: Path, node_env: dict[str, str],
                                                        args: list[str],
                                                        words: tuple[str, ...]) -> None:
    proc = subprocess.run(
        [sys.executable, '-m', 'friction_control.nodes.recorder_node', '--ros-args',
         '-p', f'output:={tmp_path / "x.mcap"}', *args], env=node_env, cwd=REPO,
        capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert 'Traceback' not in proc.stderr and proc.stderr.startswith('error: '), proc.stderr
    assert all(w in proc.stderr for w in words), proc.stderr
    assert not (tmp_path / 'x.mcap').exists()


def test_recorder_never_overwrites_a_bag(tmp_path: Path, node_env: dict[str, str]) -> None:
    existing = tmp_path / 'x.mcap'
    existing.write_bytes(b'keep me')
    proc = subprocess.run(
        [sys.executable, '-m', 'friction_control.nodes.recorder_node', '--ros-args',
         '-p', f'output:={existing}'], env=node_env, cwd=REPO, capture_output=True, text=True,
        timeout=60)
    assert proc.returncode == 2 and 'exists' in proc.stderr, proc.stderr
    assert 'Traceback' not in proc.stderr
    assert existing.read_bytes() == b'keep me'


# -- plant: start-up ---------------------------------------------------------------------------
def test_plant_waits_for_its_recording_readers(ros_context: Any) -> None:
    """wait_for_recorders: with controller and reference there, sample 0 waits for a
    recording reader that appears only after the plant was created (a controller's own
    ground-truth subscription does not count); that reader, volatile, then gets every sample
    from 0 on. startup_timeout_s is longer than this test waits, so only the reader can have
    started the plant."""
    from friction_control.supervisor.collector import make_collector
    plant, fake, executor = plant_with_fake(ros_context, lambda k: [command([0.0])],
                                            duration=0.05, wait_for_recorders=1,
                                            startup_timeout_s=4 * WAIT_S)
    recorder = None
    try:
        spin_until(executor, lambda: plant.started, timeout=3.0)  # > STARTUP_GRACE_S
        assert not plant.started
        assert any('1 recording readers of /plant/ground_truth (0 seen)' in m
                   for m in plant._peers())
        # run's own recording reader: subscribed to every topic of the run, volatile (no
        # history to fall back on: only the plant's wait can give it sample 0).
        assert COLLECTOR_QOS.durability == DurabilityPolicy.VOLATILE
        recorder = make_collector(ros_context)
        executor.add_node(recorder)
        assert spin_until(executor, lambda: plant.done and len(
            recorder.raw[GROUND_TRUTH_TOPIC]) == plant.samples + 1), (
            plant.started, plant._peers(), len(recorder.raw[GROUND_TRUTH_TOPIC]))
        truth = recorder.decode().truth
        assert sorted(truth) == [k * plant.period_ns for k in range(plant.samples + 1)]
        assert recorder.malformed == 0
    finally:
        executor.shutdown()
        for node in (recorder, fake, plant):
            if node is not None:
                node.destroy_node()


# -- plant: commands ---------------------------------------------------------------------------
def test_malformed_commands_never_reach_the_physics(ros_context: Any) -> None:
    garbage = [command([math.nan]), command([math.inf]), command([-math.inf]),
               command([1.0, 2.0]), command([]), command([5.0], name=('other',)),
               command([5.0], name=())]

    def answer(k: int) -> list[JointState]:
        return [command(list(g.effort), tuple(g.name)) for g in garbage] + [command([0.3])]

    plant, fake, executor = plant_with_fake(ros_context, answer, duration=0.3)
    try:
        assert spin_until(executor, lambda: plant.done and len(fake.truth) == 31)
        assert plant.dropped_commands == len(garbage) * 30  # sample 30 is never answered
        assert plant.lockstep_timeouts == 0
        applied = [fake.truth[k]['applied_force'] for k in range(1, 31)]
        assert applied == [0.3] * 30, 'only the valid command was applied'
        assert all(math.isfinite(v) for t in fake.truth.values() for v in t.values())
        level, message, values = plant.health()
        assert level == DiagnosticStatus.WARN and '210 dropped commands so far' in message
        assert values['dropped_commands'] == 210
        level, message, _ = plant.health(values)  # nothing new since that report
        assert level == DiagnosticStatus.OK and message == 'done'
    finally:
        executor.shutdown()
        fake.destroy_node()
        plant.destroy_node()


def test_command_timeout_zeroes_the_force(ros_context: Any) -> None:
    """The controller dies after sample 19: the plant holds its last command for
    command_timeout_s (sim time), then applies zero, and each of the five unanswered samples
    before the last waits lockstep_timeout_s (wall) and steps on. /diagnostics says so: WARN
    with the reason, and the timeouts counted report by report.

    While the controller answers, lockstep_timeout_s is 30 s, two orders of magnitude beyond
    the longest stall seen on this machine (240 ms), so no answered sample can time out; when
    it dies, the test sets the parameter live to 0.05 s, so that the five waits are short. The
    outcome is then certain: exactly five timeouts, no late answer, every force known."""
    plant_holder: list[PlantNode] = []

    def answer(k: int) -> list[JointState] | None:
        if k == 20:  # the controller dies: the next waits may be short
            result = plant_holder[0].set_parameters([Parameter('lockstep_timeout_s',
                                                               value=0.05)])[0]
            assert result.successful, result.reason
        return [command([1.5])] if k <= 19 else None

    command_timeout_s, period = 0.02, 10_000_000
    plant, fake, executor = plant_with_fake(ros_context, answer, duration=0.25,
                                            command_timeout_s=command_timeout_s,
                                            lockstep_timeout_s=30.0)
    plant_holder.append(plant)
    probe = DiagnosticsProbe(ros_context)
    executor.add_node(probe)
    try:
        assert spin_until(executor, lambda: plant.done and len(fake.truth) == 26)
        assert spin_until(executor, lambda: any(
            s.message.startswith('done') for s in probe.of('plant: stage simulator')))
        applied = [fake.truth[k]['applied_force'] for k in range(26)]
        assert plant.stale_commands == 0 and plant.lockstep_timeouts == 5
        assert plant.last_command_ns == 19 * period  # the last command taken: t19's answer
        # Held while the interval starts within command_timeout_s of it (to t21), then zero.
        held = [(k - 1) * period - 19 * period <= s_to_ns(command_timeout_s)
                for k in range(2, 26)]
        assert held.count(False) == 3
        assert applied[1:] == [1.5] + [1.5 if h else 0.0 for h in held], applied
        assert plant._command_timed_out
        reports = probe.of('plant: stage simulator')
        final = reports[-1]
        values = diagnostic_values(final)
        assert final.level == DiagnosticStatus.WARN, final.message
        assert final.message.startswith('done; no valid command: force set to zero'), \
            final.message
        assert values['samples_published'] == '26' and values['command_timed_out'] == 'true'
        assert values['lockstep_timeouts'] == str(plant.lockstep_timeouts)
        # Each report names the timeouts since the one before: they add up to the total.
        counted = [int(m.group(1)) for m in (
            re.search(r'\b(\d+) lockstep timeouts since the last report', r.message)
            for r in reports) if m]
        assert sum(counted) == plant.lockstep_timeouts, [r.message for r in reports]
        assert all(r.level == DiagnosticStatus.WARN for r in reports
                   if 'lockstep timeouts' in r.message or 'force set to zero' in r.message)
    finally:
        executor.shutdown()
        probe.destroy_node()
        fake.destroy_node()
        plant.destroy_node()


def test_realtime_plant_rejects_commands_stamped_after_its_newest_sample(
        ros_context: Any) -> None:
    """A stranger answers every sample with 5 N stamped 1e5 s ahead, and the real controller
    with 1 N stamped with the sample: the plant applies only the 1 N (a command stamped after
    its newest sample answers none) and counts and reports the others."""
    far = 100_000 * 1_000_000_000

    def answer(k: int) -> list[JointState] | None:
        rogue = command([5.0])
        rogue.header.stamp = ns_to_stamp(time.time_ns() + far)
        return [rogue, command([1.0])]

    plant, fake, executor = plant_with_fake(ros_context, answer, duration=0.5,
                                            timing_mode='realtime')
    try:
        assert spin_until(executor, lambda: plant.done and len(fake.truth) == 51)
        truth = [fake.truth[k] for k in sorted(fake.truth)]  # keyed by wall stamp here
        applied = {row['applied_force'] for row in truth[2:]}
        assert applied == {1.0}  # the mean force over each interval: 1 N throughout
        assert plant.future_commands >= 49
        level, message, values = plant.health()
        assert level == DiagnosticStatus.WARN and 'future commands so far' in message
        assert values['future_commands'] == plant.future_commands
    finally:
        executor.shutdown()
        fake.destroy_node()
        plant.destroy_node()


@pytest.mark.parametrize('second', [2.0, 1.0, 0.0])
def test_conflicting_commands_hold_the_force_at_zero(ros_context: Any, second: float) -> None:
    """Every sample answered twice, 1 N and then ``second``: two sources with different forces
    are a conflict (the force is held at zero, counted, ERROR), a repeated identical command
    is not (1 N applied throughout), nor is a zero after the answer (a deactivated
    controller's stop: here, in lockstep, stale, the sample stepped past already)."""
    def answer(k: int) -> list[JointState] | None:
        return [command([1.0]), command([second])]

    plant, fake, executor = plant_with_fake(ros_context, answer, duration=0.3)
    try:
        assert spin_until(executor, lambda: plant.done and len(fake.truth) == 31)
        applied = [fake.truth[k]['applied_force'] for k in range(31)]
        level, message, values = plant.health()
        if second == 1.0:
            assert applied[1:] == [1.0] * 30 and plant.conflicting_commands == 0
            assert level == DiagnosticStatus.OK, message
        elif second == 0.0:
            assert applied[1:] == [1.0] * 30 and plant.conflicting_commands == 0
            assert plant.stale_commands >= 29, plant.stale_commands
        else:
            # Sample 0's 1 N is taken before its 2 N arrives; from then on the force is held.
            assert applied[2:] == [0.0] * 29, applied
            assert plant.conflicting_commands >= 29
            assert level == DiagnosticStatus.ERROR and 'conflicting commands' in message
            assert values['conflicting_commands'] == plant.conflicting_commands
    finally:
        executor.shutdown()
        fake.destroy_node()
        plant.destroy_node()


def test_a_second_publisher_on_the_command_topic_is_named(ros_context: Any) -> None:
    """Two publishers on /force_command: the plant names both (from the graph) within about a
    second, in :attr:`source_conflicts` (ERROR in its diagnostics), and forgets it once one
    is left."""
    plant, fake, executor = plant_with_fake(ros_context, lambda k: None, duration=100.0)
    stranger = Node('stranger', context=ros_context)
    rogue = stranger.create_publisher(JointState, COMMAND_TOPIC, QOS)
    executor.add_node(stranger)
    try:
        assert spin_until(executor, lambda: COMMAND_TOPIC in plant.source_conflicts)
        assert plant.source_conflicts[COMMAND_TOPIC] == ['/fake_controller', '/stranger']
        stranger.destroy_publisher(rogue)
        assert spin_until(executor, lambda: not plant.source_conflicts)
    finally:
        executor.shutdown()
        stranger.destroy_node()
        fake.destroy_node()
        plant.destroy_node()


# -- controller: buffering by stamp ------------------------------------------------------------
class Feeder(Node):
    """Publishes encoder samples and references to a controller and records its answers."""

    def __init__(self, context: Any) -> None:
        super().__init__('feeder', context=context)
        self.encoder = self.create_publisher(JointState, ENCODER_TOPIC, QOS)
        self.reference = self.create_publisher(JointTrajectory, REFERENCE_TOPIC,
                                               QOS)
        self.commands: list[tuple[int, float]] = []
        self.states: list[tuple[int, dict[str, float]]] = []
        self.create_subscription(JointState, COMMAND_TOPIC,
                                 lambda m: self.commands.append(parse_command(m)),
                                 QOS)
        self.create_subscription(JointState, CONTROLLER_STATE_TOPIC,
                                 lambda m: self.states.append(parse_named_values(m)),
                                 QOS)

    def sample(self, stamp_ns: int, x: float, v: float) -> None:
        self.encoder.publish(encoder_msg(stamp_ns, Measurement(0.0, x, v)))

    def ref(self, stamp_ns: int, y: float, yd: float = 0.0, ydd: float = 0.0) -> None:
        self.reference.publish(reference_msg(stamp_ns, ReferenceSample(y, yd, ydd)))


def controller_and_feeder(
        context: Any, mode: str) -> tuple[ControllerNode, Feeder, SingleThreadedExecutor]:
    controller = ControllerNode(context=context, parameter_overrides=[
        Parameter('timing_mode', value=mode), Parameter('law', value='pd')])
    feeder = Feeder(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(controller)
    executor.add_node(feeder)
    assert spin_until(executor, lambda: feeder.encoder.get_subscription_count() > 0
                      and feeder.reference.get_subscription_count() > 0
                      and len(feeder.get_publishers_info_by_topic(COMMAND_TOPIC)) > 0)
    spin_until(executor, lambda: False, 0.3)  # let the reverse matches complete
    return controller, feeder, executor


def test_lockstep_controller_waits_for_the_reference_and_ignores_old_stamps(
        ros_context: Any) -> None:
    controller, feeder, executor = controller_and_feeder(ros_context, 'lockstep')
    ms = 1_000_000
    try:
        feeder.sample(10 * ms, 0.1, 0.0)
        feeder.ref(20 * ms, 1.0)  # a reference for another sample does not answer it
        spin_until(executor, lambda: False, 0.3)
        assert feeder.commands == []
        feeder.ref(10 * ms, 0.5)
        assert spin_until(executor, lambda: len(feeder.commands) == 1)
        assert feeder.commands[0][0] == 10 * ms
        # PD: tau2 = m (-g1 v - g2 (x - y)) + alpha x = -(0.1 - 0.5) + 0.1 = 0.5
        assert feeder.commands[0][1] == pytest.approx(0.5, abs=1e-12)
        feeder.sample(10 * ms, 0.1, 0.0)  # a duplicate (another x: a conflict, tested below)
        feeder.sample(5 * ms, 0.2, 0.0)   # older than the last answered
        feeder.sample(20 * ms, 0.2, 0.0)  # its reference is already buffered
        assert spin_until(executor, lambda: len(feeder.commands) == 2)
        spin_until(executor, lambda: False, 0.3)
        assert [s for s, _ in feeder.commands] == [10 * ms, 20 * ms]
        assert controller.ignored == 2
        assert feeder.states[-1][1]['y'] == 1.0
    finally:
        executor.shutdown()
        feeder.destroy_node()
        controller.destroy_node()


def test_a_sample_larger_than_any_stage_sends_is_dropped_unread(ros_context: Any) -> None:
    """A JointState of 64 KiB (its frame_id; the largest a stage sends is about 7 KB, a flood's
    24 MB) is dropped before it is read and counted, never answered; the next sample is."""
    controller, feeder, executor = controller_and_feeder(ros_context, 'lockstep')
    ms = 1_000_000
    try:
        big = encoder_msg(10 * ms, Measurement(0.0, 0.1, 0.0))
        big.header.frame_id = 'f' * 64 * 1024
        feeder.ref(10 * ms, 0.5)
        feeder.ref(20 * ms, 0.5)
        feeder.encoder.publish(big)
        assert spin_until(executor, lambda: controller.dropped == 1)
        feeder.sample(20 * ms, 0.1, 0.0)
        assert spin_until(executor, lambda: len(feeder.commands) == 1)
        assert [s for s, _ in feeder.commands] == [20 * ms] and controller.dropped == 1
    finally:
        executor.shutdown()
        feeder.destroy_node()
        controller.destroy_node()


def test_realtime_controller_extrapolates_then_holds_the_reference(ros_context: Any) -> None:
    controller, feeder, executor = controller_and_feeder(ros_context, 'realtime')
    s = 1_000_000_000
    try:
        feeder.ref(100 * s, 1.0, 2.0, 4.0)
        spin_until(executor, lambda: False, 0.2)
        feeder.sample(100 * s + s // 10, 0.0, 0.0)  # 0.1 s later: extrapolated
        assert spin_until(executor, lambda: len(feeder.states) == 1)
        assert feeder.states[0][1]['y'] == pytest.approx(1.0 + 0.2 + 0.02, abs=1e-12)
        feeder.sample(101 * s, 0.0, 0.0)  # 1 s > reference_timeout_s: held, zero y', y''
        assert spin_until(executor, lambda: len(feeder.states) == 2)
        state = feeder.states[1][1]
        assert state['y'] == 1.0
        # PD at x = v = 0 with y' = y'' = 0: v_des = g2 y = 1.
        assert state['desired_acceleration'] == pytest.approx(1.0, abs=1e-12)
        level, message, values = controller.health()
        assert level == DiagnosticStatus.WARN and 'holding the last one' in message
        assert values['holding_reference'] and values['answered_samples'] == 2
    finally:
        executor.shutdown()
        feeder.destroy_node()
        controller.destroy_node()


def test_realtime_controller_drops_samples_that_come_before_any_reference(
        ros_context: Any) -> None:
    """A realtime controller (re)started while the plant runs gets samples before it gets a
    reference: it drops each at once (counted), so that the first reference is answered at
    the next sample, not with a backlog of stale answers (which, kept, made every callback walk
    all of them and starved the reference's own callback)."""
    controller, feeder, executor = controller_and_feeder(ros_context, 'realtime')
    ms = 1_000_000
    try:
        for k in range(1, 51):
            feeder.sample(k * 10 * ms, 0.0, 0.0)
        assert spin_until(executor, lambda: controller.unanswered == 50)
        assert feeder.commands == [] and not controller._samples
        feeder.ref(505 * ms, 1.0)
        spin_until(executor, lambda: False, 0.2)
        assert feeder.commands == []  # nothing of the 50 is answered late
        feeder.sample(510 * ms, 0.0, 0.0)
        assert spin_until(executor, lambda: len(feeder.commands) == 1)
        spin_until(executor, lambda: False, 0.2)
        assert [s for s, _ in feeder.commands] == [510 * ms]
        _, _, values = controller.health()
        assert values['unanswered_samples'] == 50 and values['answered_samples'] == 1
    finally:
        executor.shutdown()
        feeder.destroy_node()
        controller.destroy_node()


def test_realtime_controller_rejects_stamps_from_the_future(ros_context: Any) -> None:
    """One reference and one sample stamped 1e5 s ahead (a stranger on the domain): both
    rejected and counted, WARN naming them; the real ones go on being answered, with the real
    reference, not the stranger's y = 3 m."""
    controller, feeder, executor = controller_and_feeder(ros_context, 'realtime')
    s = 1_000_000_000
    try:
        now = controller.get_clock().now().nanoseconds
        feeder.ref(now + 100_000 * s, 3.0)
        feeder.sample(now + 100_000 * s, 0.0, 0.0)
        assert spin_until(executor, lambda: controller.health()[2]['future_stamped_samples']
                          == 1 and controller.health()[2]['future_stamped_references'] == 1)
        feeder.ref(now, 1.0)
        spin_until(executor, lambda: False, 0.2)
        feeder.sample(now + s // 100, 0.0, 0.0)  # 10 ms later: within the tolerance
        assert spin_until(executor, lambda: len(feeder.states) == 1)
        assert feeder.states[0][1]['y'] == pytest.approx(1.0, abs=1e-12)
        assert [stamp for stamp, _ in feeder.commands] == [now + s // 100]
        level, message, _ = controller.health()
        assert level == DiagnosticStatus.WARN
        assert '1 future stamped samples' in message and '1 future stamped references' in message
        assert controller.health(controller.health()[2])[0] == DiagnosticStatus.OK  # news only
    finally:
        executor.shutdown()
        feeder.destroy_node()
        controller.destroy_node()


def test_two_different_samples_of_one_stamp_stop_the_answers(ros_context: Any) -> None:
    """Two plants on /encoder: a second, different sample with an answered stamp is counted,
    and no sample is answered for CONFLICT_HOLD_S (ERROR); a plain duplicate, as a lossy
    relay makes, is only ignored."""
    controller, feeder, executor = controller_and_feeder(ros_context, 'lockstep')
    ms = 1_000_000
    try:
        feeder.ref(0, 0.0)
        feeder.ref(10 * ms, 0.0)
        feeder.sample(0, 0.0, 0.0)
        assert spin_until(executor, lambda: len(feeder.commands) == 1)
        feeder.sample(0, 0.0, 0.0)  # duplicate
        assert spin_until(executor, lambda: controller.ignored == 1)
        assert controller.conflicting == 0
        feeder.sample(0, 0.5, 0.0)  # another stage's sample 0
        assert spin_until(executor, lambda: controller.conflicting == 1)
        feeder.sample(10 * ms, 0.0, 0.0)
        spin_until(executor, lambda: False, 0.3)
        assert len(feeder.commands) == 1, 'answered during the conflict'
        level, message, _ = controller.health()
        assert level == DiagnosticStatus.ERROR and 'conflicting samples' in message
    finally:
        executor.shutdown()
        feeder.destroy_node()
        controller.destroy_node()


def test_lockstep_controller_rejects_a_sample_beyond_the_next(ros_context: Any) -> None:
    """Lockstep: the plant publishes sample k + 1 only after k is answered, so a sample more
    than two periods past the newest is a stranger's; rejected, it does not make sample 1 look
    old."""
    controller, feeder, executor = controller_and_feeder(ros_context, 'lockstep')
    ms = 1_000_000
    try:
        feeder.sample(0, 0.0, 0.0)
        feeder.ref(0, 0.5)
        assert spin_until(executor, lambda: len(feeder.commands) == 1)
        feeder.sample(100_000_000 * ms, 0.0, 0.0)
        assert spin_until(executor, lambda: controller.future[ENCODER_TOPIC] == 1)
        feeder.sample(10 * ms, 0.0, 0.0)
        feeder.ref(10 * ms, 0.5)
        assert spin_until(executor, lambda: len(feeder.commands) == 2)
        assert [stamp for stamp, _ in feeder.commands] == [0, 10 * ms]
    finally:
        executor.shutdown()
        feeder.destroy_node()
        controller.destroy_node()


SHORT_LOSS = range(61, 66)
"""Samples lost in a first burst: 60 ms from the last one taken to the next, under the
controller's max_sample_gap_s (0.1 s): the differences go on, with the real stamps."""
LONG_LOSS = range(121, 146)
"""Samples lost in a second burst: 260 ms between the samples either side, over it."""
EXACT_N = 1e-9
"""Bound on |psi_hat - psi_mean| where the estimate is the force balance of two fresh samples:
exact but for the Hermite mean of x and rounding (6e-11 N offline on this scenario)."""


def test_a_gap_in_the_samples_re_initialises_the_estimator(ros_context: Any) -> None:
    """A burst of encoder samples lost for longer than max_sample_gap_s: the realtime
    controller re-initialises its estimator once and says so (one warning on /rosout, one
    estimator reset on /diagnostics, WARN), and takes no difference across the gap: no
    compensation at the first sample after it (psi_hat 0, not a balance over 260 ms), the
    exact window-mean psi again from the second. A shorter burst resets nothing.

    The test plays the plant (the scenario's SampledPlant, holding the last command while
    samples are lost, as the plant does until command_timeout_s) and a constant-velocity
    reference, published once: with reference_timeout_s 0 the controller extrapolates it to
    every sample exactly, so its answers are those of the core's controller, reset at the
    gap, on the same samples."""
    from rcl_interfaces.msg import Log

    path = scenario_path(FIG3)
    scenario = Scenario.from_file(path)
    # A name of its own: rcl keeps one /rosout publisher per logger name for the whole
    # process, and the finalisation of any other node of that name (an earlier test's
    # 'controller', collected late) unregisters it, after which this node's lines never
    # reach /rosout (seen twice in full runs: the 'g1 set to' line below never came).
    name = 'gap_controller'
    controller = ControllerNode(context=ros_context, node_name=name,
                                parameter_overrides=scenario_overrides(
                                    path, 'controller',
                                    {'timing_mode': 'realtime', 'reference_timeout_s': 0.0}))
    feeder = Feeder(ros_context)
    probe = DiagnosticsProbe(ros_context)
    logged: list[tuple[int, str]] = []  # the controller's /rosout lines, in order
    rosout = feeder.create_subscription(
        Log, '/rosout', lambda m: logged.append((m.level, m.msg)) if m.name == name
        else None, QOS)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (controller, feeder, probe):
        executor.add_node(node)
    period = controller.period_ns
    max_gap_ns = s_to_ns(scenario.values['controller']['max_sample_gap_s'])  # 0.1 s
    n = 200
    # Stamps in the past (a realtime controller refuses stamps from the future); the
    # controller's times are stamps less the first sample's, as the plant's are.
    base = controller.get_clock().now().nanoseconds - (n + 100) * period
    ramp = ReferenceSample(0.0, 0.2, 0.0)  # y = 0.2 t from x(0) = 0
    try:
        assert spin_until(executor, lambda: feeder.encoder.get_subscription_count() > 0
                          and feeder.reference.get_subscription_count() > 0
                          and len(feeder.get_publishers_info_by_topic(COMMAND_TOPIC)) > 0
                          and rosout.get_publisher_count() >= 3)
        feeder.reference.publish(reference_msg(base, ramp))
        assert spin_until(executor, lambda: controller._latest_reference is not None)
        plant = SampledPlant.from_scenario(scenario)
        core = scenario.controller()
        taken: list[int] = []
        truth_at: dict[int, Any] = {}
        expected: list[float] = []
        tau2 = 0.0
        for k in range(n + 1):
            meas, truth = plant.sample()
            if k not in SHORT_LOSS and k not in LONG_LOSS:
                if taken and (k - taken[-1]) * period > max_gap_ns:
                    core.reset()  # what the controller must do, here on the core directly
                expected.append(core.update(meas, ramp.extrapolate(meas.t)).tau2)
                feeder.encoder.publish(encoder_msg(base + k * period, meas))
                assert spin_until(executor, lambda: len(feeder.commands) == len(taken) + 1), k
                stamp, tau2 = feeder.commands[-1]
                assert stamp == base + k * period
                taken.append(k)
                truth_at[k] = truth
            plant.advance_to((k + 1) * period, tau2)  # the command held while samples are lost
        assert spin_until(executor, lambda: len(feeder.states) == len(taken))
        assert controller.resets == 1
        # Said so: a warning, and the next report counts the reset.

        def reported() -> list[DiagnosticStatus]:
            return [s for s in probe.of(f'{name}: friction compensation')
                    if diagnostic_values(s)['estimator_resets'] != '0']

        assert spin_until(executor, reported), probe.statuses
        status = reported()[0]
        assert diagnostic_values(status)['estimator_resets'] == '1'
        assert status.level == DiagnosticStatus.WARN and '1 estimator resets' in status.message
        # A line logged now comes after every earlier one (one publisher, reliable).
        assert controller.set_parameters([Parameter('g1', value=2.0)])[0].successful
        assert spin_until(executor, lambda: any('g1 set to' in m for _, m in logged))
        resets = [(level, m) for level, m in logged if 'estimator re-initialised' in m]
        assert resets == [(Log.WARN, '0.260 s since the last sample: estimator re-initialised')]
    finally:
        executor.shutdown()
        for node in (probe, feeder, controller):
            node.destroy_node()
    np.testing.assert_array_equal([t for _, t in feeder.commands], expected)
    states = {stamp: values for stamp, values in feeder.states}
    error = {k: states[base + k * period]['psi_hat'] - truth_at[k].psi_mean for k in taken}
    first, second = LONG_LOSS.stop, LONG_LOSS.stop + 1
    assert states[base + first * period]['psi_hat'] == 0.0  # no estimate from one sample
    assert max(abs(error[k]) for k in taken if k >= second) <= EXACT_N
    assert max(abs(error[k]) for k in taken if 1 <= k < SHORT_LOSS.start) <= EXACT_N


# -- reference ---------------------------------------------------------------------------------
@contextlib.contextmanager
def ticked_reference(context: Any, *parameters: Parameter) -> Iterator[
        tuple[ReferenceNode, Publisher, dict[int, ReferenceSample], SingleThreadedExecutor]]:
    """A lockstep reference node with ``parameters`` and a ticker node playing the plant,
    matched: the node, the ticker's /clock publisher, the samples it got by stamp, and the
    executor of both; the nodes are destroyed on leaving."""
    node = ReferenceNode(context=context, parameter_overrides=[
        Parameter('timing_mode', value='lockstep'), *parameters])
    ticker = Node('ticker', context=context)
    clock = ticker.create_publisher(ClockMsg, CLOCK_TOPIC, QOS)
    got: dict[int, ReferenceSample] = {}
    ticker.create_subscription(JointTrajectory, REFERENCE_TOPIC,
                               lambda m: got.__setitem__(*parse_reference(m)), QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(ticker)
    try:
        assert spin_until(executor, lambda: clock.get_subscription_count() > 0 and len(
            ticker.get_publishers_info_by_topic(REFERENCE_TOPIC)) > 0)
        spin_until(executor, lambda: False, 0.3)
        yield node, clock, got, executor
    finally:
        executor.shutdown()
        ticker.destroy_node()
        node.destroy_node()


def test_reference_frequency_change_keeps_the_sine_continuous(ros_context: Any) -> None:
    ms = 1_000_000
    with ticked_reference(ros_context, Parameter('amplitude_m', value=2.0)) as (
            node, clock, got, executor):
        clock.publish(ClockMsg(clock=ns_to_stamp(500 * ms)))
        # First tick: y(t_k) and, one sample ahead, y(t_k + Delta).
        assert spin_until(executor, lambda: 510 * ms in got)
        assert got[500 * ms].y == pytest.approx(2.0 * math.sin(0.5), abs=1e-15)
        assert got[510 * ms].y == pytest.approx(2.0 * math.sin(0.51), abs=1e-15)
        assert node.set_parameters([Parameter('frequency_rad_s', value=3.0)])[0].successful
        clock.publish(ClockMsg(clock=ns_to_stamp(500 * ms)))  # repeated tick: ignored
        clock.publish(ClockMsg(clock=ns_to_stamp(510 * ms)))  # the look-ahead: 520 ms
        assert spin_until(executor, lambda: 520 * ms in got)
        # Argument continuous at the last published t = 0.51: 0.51 + 3 (t - 0.51).
        arg = 0.51 + 3.0 * 0.01
        assert got[520 * ms].y == pytest.approx(2.0 * math.sin(arg), abs=1e-12)
        assert got[520 * ms].yd == pytest.approx(6.0 * math.cos(arg), abs=1e-12)
        clock.publish(ClockMsg(clock=ns_to_stamp(600 * ms)))  # ticks missed: both
        assert spin_until(executor, lambda: 610 * ms in got)
        arg = 0.51 + 3.0 * 0.09
        assert got[600 * ms].y == pytest.approx(2.0 * math.sin(arg), abs=1e-12)
        assert got[600 * ms].yd == pytest.approx(6.0 * math.cos(arg), abs=1e-12)
        assert node.published == 5
        bad = node.set_parameters([Parameter('frequency_rad_s', value=-1.0)])[0]
        assert not bad.successful and 'frequency_rad_s' in bad.reason


def test_a_clock_tick_after_the_runs_end_is_ignored(ros_context: Any) -> None:
    """Lockstep: one /clock tick at 1e5 s (a stranger, another run's plant) is beyond the
    run's last sample; it is ignored and counted, and the reference goes on answering the
    real ticks (taken, it ended the reference for good)."""
    ms = 1_000_000
    with ticked_reference(ros_context, Parameter('duration_s', value=10.0)) as (
            node, clock, got, executor):
        clock.publish(ClockMsg(clock=ns_to_stamp(0)))
        assert spin_until(executor, lambda: 10 * ms in got)
        clock.publish(ClockMsg(clock=ns_to_stamp(100_000_000 * ms)))
        assert spin_until(executor, lambda: node.future_ticks == 1)
        assert not node.last_needed and max(got) == 10 * ms
        clock.publish(ClockMsg(clock=ns_to_stamp(10 * ms)))
        assert spin_until(executor, lambda: 20 * ms in got)


def test_a_reference_started_mid_run_continues_the_plants_time(ros_context: Any) -> None:
    """Realtime: a reference (re)started while the plant runs never sees its sample 0. It
    publishes nothing until the plant's diagnostics give that stamp, then y(t) from the
    plant's time 0, not from 0 (which was a jump of y by up to twice the amplitude); a new
    plant's sample 0 (a restarted plant runs its scenario again) resets time 0."""
    from diagnostic_msgs.msg import KeyValue
    from friction_control.interface import FIRST_SAMPLE_KEY
    node = ReferenceNode(context=ros_context, parameter_overrides=[
        Parameter('timing_mode', value='realtime')])
    plant = Node('fake_plant', context=ros_context)
    encoder = plant.create_publisher(JointState, ENCODER_TOPIC, QOS)
    diagnostics = plant.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, QOS)
    got: list[tuple[int, ReferenceSample]] = []
    plant.create_subscription(JointTrajectory, REFERENCE_TOPIC,
                              lambda m: got.append(parse_reference(m)), QOS)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(plant)
    s = 1_000_000_000
    try:
        assert spin_until(executor, lambda: encoder.get_subscription_count() > 0
                          and len(got) > 0)  # before any plant: y(0)
        origin = node.get_clock().now().nanoseconds - 10 * s  # the plant runs since 10 s
        encoder.publish(encoder_msg(origin + 10 * s, Measurement(10.0, 0.5, 0.0, 0.3)))
        assert spin_until(executor, lambda: node._origin_pending)
        assert spin_until(executor, lambda: diagnostics.get_subscription_count() > 0)
        spin_until(executor, lambda: False, 0.1)
        got.clear()
        spin_until(executor, lambda: False, 0.3)
        assert got == [], 'published before it knew the time of the plant'
        status = DiagnosticStatus(name='plant: stage simulator', values=[
            KeyValue(key=FIRST_SAMPLE_KEY, value=str(origin))])
        diagnostics.publish(DiagnosticArray(status=[status]))
        assert spin_until(executor, lambda: len(got) > 3)
        for stamp, ref in got:
            t = (stamp - origin) / 1e9
            assert t > 10.0 and ref.y == pytest.approx(math.sin(t), abs=1e-9), (t, ref.y)
        restart = node.get_clock().now().nanoseconds
        encoder.publish(encoder_msg(restart, Measurement(0.0, 0.0, 0.0)))  # a new sample 0
        assert spin_until(executor, lambda: node._origin_ns == restart)
        got.clear()
        assert spin_until(executor, lambda: len(got) > 3)
        assert all((stamp - restart) / 1e9 < 5.0 for stamp, _ in got)
    finally:
        executor.shutdown()
        plant.destroy_node()
        node.destroy_node()


# -- closed loop -------------------------------------------------------------------------------
def test_runtime_gain_change_takes_effect_at_the_next_sample(domain_id: int) -> None:
    path = scenario_path(FIG3)
    duration = 4.0
    with Harness(path, domain_id=domain_id, duration=duration) as harness:
        controller = harness.nodes['controller']
        assert harness.spin_until(lambda: controller.answered >= 150, 120.0)
        result = controller.set_parameters([Parameter('g1', value=6.0),
                                            Parameter('g2', value=9.0)])
        assert all(r.successful for r in result)
        k_change = controller.last_ns // harness.nodes['plant'].period_ns + 1
        got = harness.run(timeout=120.0)
    # The same loop offline, the gains switched before sample k_change.
    scenario = Scenario.from_file(path)
    plant = SampledPlant.from_scenario(scenario)
    ref, ctrl = scenario.reference(), scenario.controller()
    period = s_to_ns(scenario.sample_period)
    tau2 = []
    for k in range(len(got['t'])):
        meas, _ = plant.sample()
        if k == k_change:
            ctrl.gains = TrackingGains(6.0, 9.0)
        tau2.append(ctrl.update(meas, ref.evaluate(meas.t)).tau2)
        plant.advance_to((k + 1) * period, tau2[-1])
    np.testing.assert_array_equal(got['tau2'], np.array(tau2))
    unchanged = simulate(scenario, duration=duration)
    assert np.array_equal(got['tau2'][:k_change], unchanged['tau2'][:k_change])
    assert not np.allclose(got['tau2'][k_change:], unchanged['tau2'][k_change:])


def test_realtime_converges_close_to_lockstep(domain_id: int) -> None:
    path = scenario_path(FIG3)
    offline = compute_metrics(simulate(Scenario.from_file(path), duration=10.0), 5.0)
    with Harness(path, domain_id=domain_id, duration=10.0, mode='realtime') as harness:
        got = harness.run(timeout=120.0)
        assert harness.nodes['plant'].dropped_commands == 0
    assert len(got['t']) == 1001
    assert np.all(np.isfinite(got['tau2'][:-1]))
    live = compute_metrics(got, 5.0)
    assert live['rms_tracking_error_m'] <= 3.0 * offline['rms_tracking_error_m'], live
    assert live['rms_estimation_error_n'] <= 3.0 * offline['rms_estimation_error_n'], live


@pytest.mark.parametrize('executor_kind', ['events', 'single'])
def test_message_info_callbacks_work_under_both_executors(ros_context: Any,
                                                          executor_kind: str) -> None:
    """rclpy 7.1.6's EventsExecutor hands a two-parameter callback one (msg, info) tuple; the
    recorder's adapter takes both forms and gets the raw bytes and the publisher's stamp."""
    from rclpy.experimental import EventsExecutor
    from rclpy.serialization import deserialize_message

    from friction_control.nodes.process import WithMessageInfo
    from friction_control.nodes.qos import QOS, SUBSCRIPTION_QOS

    node = Node('info_probe', context=ros_context)
    got: list[tuple[bytes, dict]] = []
    node.create_subscription(JointState, '/probe', WithMessageInfo(
        lambda data, info: got.append((data, info))), SUBSCRIPTION_QOS, raw=True)
    pub = node.create_publisher(JointState, '/probe', QOS)
    executor = (EventsExecutor(context=ros_context) if executor_kind == 'events'
                else SingleThreadedExecutor(context=ros_context))
    executor.add_node(node)
    try:
        for k in range(3):
            pub.publish(command([float(k)]))
        deadline = time.monotonic() + 10.0
        while len(got) < 3 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown()
        node.destroy_node()
    assert len(got) == 3
    for k, (data, info) in enumerate(got):
        assert isinstance(data, bytes)
        assert list(deserialize_message(data, JointState).effort) == [float(k)]
        assert info['source_timestamp'] > 0 and info['publication_sequence_number'] == k + 1


def test_an_executor_error_is_logged_and_spinning_goes_on(ros_context: Any) -> None:
    """One failing event (here a timer callback raising RuntimeError, as rclpy 7.1.6's events
    executor does on a failed dispatch) does not end the node's spin; the next event runs."""
    from rclpy.clock import Clock, ClockType

    node = Node('flaky', context=ros_context)
    calls: list[int] = []

    def tick() -> None:
        calls.append(len(calls))
        if len(calls) == 1:
            raise RuntimeError('Unable to convert call argument (test)')
        ros_context.try_shutdown()  # the second call ends the spin

    node.create_timer(0.05, tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
    try:
        spin_until_shutdown(node)
    except ExternalShutdownException:
        pass  # how a spin ends on shutdown; main_for catches it the same way
    finally:
        node.destroy_node()
    assert calls == [0, 1]


class DiagnosticsProbe(Node):
    """Every status received on /diagnostics, in order of arrival."""

    def __init__(self, context: Any) -> None:
        super().__init__('diagnostics_probe', context=context)
        self.statuses: list[tuple[int, DiagnosticStatus]] = []
        self.create_subscription(
            DiagnosticArray, DIAGNOSTICS_TOPIC, lambda m: self.statuses.extend(
                (stamp_to_ns(m.header.stamp), s) for s in m.status), SUBSCRIPTION_QOS)

    def of(self, name: str) -> list[DiagnosticStatus]:
        return [s for _, s in self.statuses if s.name == name]

    def stamps(self, name: str) -> list[int]:
        return [t for t, s in self.statuses if s.name == name]


def diagnostic_values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


DIAGNOSTICS = {
    'plant: stage simulator': (
        'waiting for controller and reference',
        {'timing_mode': 'lockstep', 'samples_published': '0', 'command_timed_out': 'false',
         **{k: '0' for k in ('dropped_commands', 'stale_commands', 'lockstep_timeouts',
                             'wakeup_misses')}}),
    'controller: friction compensation': (
        'waiting for samples',
        {'law': 'force_balance', 'answered_samples': '0', 'ignored_samples': '0',
         'dropped_samples': '0', 'estimator_resets': '0', 'holding_reference': 'false'})}
"""What an idle plant (no reference yet) and controller (no samples yet) report: message and
the values among theirs."""


def test_plant_and_controller_publish_diagnostics(ros_context: Any, tmp_path: Path) -> None:
    """Every report of both nodes, idle, is OK with their state and figures, stamped by the
    node; between the stamps of a node's first and fifth report lie four periods of 1 s (the
    median step: a stall of the machine delays a report, and so lengthens one step and
    shortens the next, not the median). The reference and the recorder publish none."""
    from friction_control.nodes.recorder_node import RecorderNode
    plant = PlantNode(context=ros_context, parameter_overrides=[
        Parameter('timing_mode', value='lockstep')])
    controller = ControllerNode(context=ros_context, parameter_overrides=[
        Parameter('timing_mode', value='lockstep')])
    reference = ReferenceNode(context=ros_context, parameter_overrides=[
        Parameter('timing_mode', value='realtime')])
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'diagnostics.mcap'))])
    probe = DiagnosticsProbe(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    nodes = (plant, controller, reference, recorder, probe)
    for node in nodes:
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: all(len(probe.of(n)) >= 5 for n in DIAGNOSTICS),
                          WAIT_S), probe.statuses
        assert {s.name for _, s in probe.statuses} == set(DIAGNOSTICS)
        for name, (message, expected) in DIAGNOSTICS.items():
            for status in probe.of(name):
                values = diagnostic_values(status)
                assert (status.level, status.message) == (DiagnosticStatus.OK, message), name
                assert status.hardware_id == 'friction_control simulated stage'
                assert {k: values.get(k) for k in expected} == expected, (name, values)
            stamps = probe.stamps(name)[:5]
            steps = sorted(b - a for a, b in zip(stamps, stamps[1:]))
            assert steps[len(steps) // 2] / 1e9 == pytest.approx(DIAGNOSTICS_PERIOD_S,
                                                                 rel=0.1), (name, steps)
            span = (stamps[-1] - stamps[0]) / 1e9  # never more often than the period:
            assert len(stamps) - 1 <= span / DIAGNOSTICS_PERIOD_S * 1.05 + 1, (name, stamps)
        values = diagnostic_values(probe.of('plant: stage simulator')[0])
        assert float(values['sim_time_s']) == 0.0
    finally:
        executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()


def test_a_failing_realtime_sampler_reports_and_ends_the_node(ros_context: Any) -> None:
    """An error inside the realtime sampler thread is logged, kept in ``failure`` (main then
    exits 1) and shuts the context down: the plant never runs on headless, silently."""
    plant = PlantNode(context=ros_context, parameter_overrides=[
        Parameter('timing_mode', value='realtime'), Parameter('startup_timeout_s', value=0.0)])
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(plant)

    def broken() -> None:
        raise ValueError('injected')

    try:
        assert spin_until(executor, lambda: plant.started, 10.0)
        plant._next_sample = broken  # type: ignore[method-assign]
        try:
            spin_until(executor, lambda: not ros_context.ok(), 10.0)
        except ExternalShutdownException:
            pass  # the executor's way of saying the context was shut down
        assert not ros_context.ok()
        assert plant.failure is not None and 'injected' in plant.failure
    finally:
        executor.shutdown()
        plant.destroy_node()


CTRL_C_WHILE_ADDED = '''
import os, signal, sys, time
from friction_control.nodes.process import main_for
from friction_control.nodes.reference_node import ReferenceNode


class CtrlCWhileAdded(ReferenceNode):
    """A Ctrl-C lands while the executor adds this node's waitables (after the first)."""

    def __init__(self):
        super().__init__()
        calls = []
        for waitable in self.waitables:
            def counted(count=waitable.get_num_entities):
                calls.append(1)
                if len(calls) == 2:
                    os.kill(os.getpid(), signal.SIGINT)
                    time.sleep(0.3)  # time for a signal thread to shut the context down
                return count()
            waitable.get_num_entities = counted


sys.exit(main_for(CtrlCWhileAdded, sys.argv))
'''


def test_ctrl_c_while_the_executor_adds_entities_stops_cleanly(
        tmp_path: Path, node_env: dict[str, str]) -> None:
    """Ctrl-C while the executor registers the node's entities (as when it comes right after
    the start): the node stops with 0. With rclpy's signal handlers the context was shut down
    from their thread in the middle of that registration; rcl_wait_set_init failed for the
    next waitable, the callbacks registered before it were never removed, and the executor's
    destructor aborted the process ("Destroying callback manager with callbacks remaining")."""
    script = tmp_path / 'ctrl_c_while_added.py'
    script.write_text(CTRL_C_WHILE_ADDED)
    proc = subprocess.run([sys.executable, str(script), '--ros-args', '-p',
                           'timing_mode:=realtime'], env=node_env, cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    assert 'callbacks remaining' not in proc.stdout + proc.stderr


def test_the_shutdown_watchdog_ends_a_hung_teardown() -> None:
    """A teardown stuck past SHUTDOWN_WATCHDOG_S dumps every stack and exits 1."""
    code = ('import time; from friction_control.nodes import process; '
            'process.SHUTDOWN_WATCHDOG_S = 0.3\nwith process.shutdown_watchdog(): time.sleep(30)')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60, cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 1
    assert WATCHDOG_MARKER in proc.stderr and 'most recent call first' in proc.stderr


# -- real-time setup ---------------------------------------------------------------------------
def threads_of(pid: int) -> dict[int, tuple[str, str]]:
    """(OS name, scheduling) of every thread of process ``pid``, by thread id."""
    import os
    from friction_control.nodes.timing import thread_scheduling
    out = {}
    for tid in map(int, os.listdir(f'/proc/{pid}/task')):
        try:
            name = Path(f'/proc/{pid}/task/{tid}/comm').read_text().strip()
            out[tid] = (name, str(thread_scheduling(tid)))
        except (OSError, ProcessLookupError):
            pass  # the thread ended meanwhile
    return out


@pytest.mark.parametrize('module, mode, loop_thread', [
    ('plant_node', 'realtime', 'sampler'),  # the sampler, not the DDS threads
    ('plant_node', 'lockstep', 'main'),  # the executor's thread runs the lockstep loop
    ('controller_node', 'realtime', 'main')])  # the executor's thread: the one that built it
def test_realtime_priority_puts_only_the_loop_threads_under_fifo(
        tmp_path: Path, node_env: dict[str, str], module: str, mode: str,
        loop_thread: str) -> None:
    from test_timing import require_root
    require_root('SCHED_FIFO and mlockall')
    from friction_control.nodes.plant_node import SAMPLER_THREAD
    from friction_control.nodes.timing import SETUP_MESSAGE, memory_locked_kb
    realtime_plant = module == 'plant_node' and mode == 'realtime'
    extra = (['-p', 'startup_timeout_s:=0.0', '-p', 'duration_s:=1.0', '-p',
              'lockstep_timeout_s:=0.5', '-p', 'lock_memory:=true'] if realtime_plant else [])
    log = tmp_path / 'node.log'
    with node_process(module, ['--params-file', str(scenario_path(FIG3)),
                               '-p', f'timing_mode:={mode}', '-p', 'realtime_priority:=10',
                               *extra], node_env, log) as proc:
        wait_for_log(proc, log, SETUP_MESSAGE)
        assert 'SCHED_FIFO priority 10 for ' in log.read_text(), log.read_text()
        threads = threads_of(proc.pid)
        fifo = {tid: s for tid, (_, s) in threads.items() if s != 'SCHED_OTHER'}
        if loop_thread == 'sampler':  # and the executor one below: they share the GIL
            sampler = [tid for tid, (name, _) in threads.items() if name == SAMPLER_THREAD]
            assert fifo == {sampler[0]: 'SCHED_FIFO priority 10',
                            proc.pid: 'SCHED_FIFO priority 9'}, threads
        else:  # the main thread: it builds the node and spins it
            assert fifo == {proc.pid: 'SCHED_FIFO priority 10'}, threads
        assert len(threads) > len(fifo) + 3, threads  # DDS's threads: normal priority
        assert (memory_locked_kb(proc.pid) > 0) == realtime_plant
        if realtime_plant:  # it samples under FIFO and ends by itself (no controller: 0.5 s)
            assert proc.wait(timeout=WAIT_S) == 0, log.read_text()
            text = log.read_text()
            assert 'done: 101 samples' in text and ' misses in ' in text, text


@pytest.mark.parametrize('module, option, words', [
    ('plant_node', 'realtime_priority:=10', ('realtime_priority 10: SCHED_FIFO refused (EPERM)',
                                             'lacks CAP_SYS_NICE', 'RLIMIT_RTPRIO is 0')),
    ('controller_node', 'realtime_priority:=10', ('realtime_priority 10: SCHED_FIFO refused',
                                                  'lacks CAP_SYS_NICE')),
    ('plant_node', 'lock_memory:=true', ('lock_memory: mlockall refused (ENOMEM)',
                                         'lacks CAP_IPC_LOCK', 'RLIMIT_MEMLOCK'))])
def test_a_node_the_os_refuses_realtime_does_not_start_and_says_why(
        node_env: dict[str, str], module: str, option: str, words: tuple[str, ...]) -> None:
    from test_timing import WITHOUT_PRIVILEGES, require_root
    require_root('dropping capabilities')
    proc = subprocess.run(
        [sys.executable, '-c', WITHOUT_PRIVILEGES, '-m', f'friction_control.nodes.{module}',
         '--ros-args', '--params-file', str(scenario_path(FIG3)), '-p', 'timing_mode:=realtime',
         '-p', option], env=node_env, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    reason = proc.stderr.splitlines()[-1]
    assert 'Traceback' not in proc.stderr and reason.startswith('error: '), proc.stderr
    assert all(w in reason for w in words), proc.stderr
    assert 'stepping' not in proc.stderr


def test_a_ctrl_c_while_a_node_imports_ends_it_quietly(node_env: dict[str, str]) -> None:
    """The node executables (``ros2 run friction_control plant``, a pip install's launchers:
    friction_control/nodes/entry.py) import the node inside: a Ctrl-C in the second the
    imports take ends the process with 0 and no traceback, as one while it spins does.
    Interrupted at several moments of its start-up; at least one lands in the imports (the
    node has logged nothing yet)."""
    import os
    import signal
    in_imports = 0
    for delay in (0.2, 0.35, 0.5, 0.7, 1.0):
        proc = subprocess.Popen(
            [sys.executable, '-m', 'friction_control.nodes.entry', 'plant', '--ros-args',
             '--params-file', str(scenario_path(FIG3))], env=node_env, cwd=REPO,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        time.sleep(delay)
        os.kill(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
        assert 'Traceback' not in out, (delay, out)
        assert proc.returncode in (0, -signal.SIGINT), (delay, proc.returncode, out)
        in_imports += proc.returncode == 0 and out.strip() == ''
    assert in_imports >= 1


def test_the_node_entry_names_the_nodes() -> None:
    from friction_control.nodes.entry import NODE_MODULES, main
    proc = subprocess.run([sys.executable, '-m', 'friction_control.nodes.entry', 'nope'],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and 'plant,controller,reference,recorder' in proc.stderr
    assert 'Traceback' not in proc.stderr
    assert main([]) == 2 and set(NODE_MODULES) == {'plant', 'controller', 'reference',
                                                   'recorder'}
