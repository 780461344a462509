"""Node ``plant``: the stage with exact stick-slip, its encoder, and (lockstep) the clock.

It runs :class:`~friction_control.sim.sampled_plant.SampledPlant` and only wires it to ROS:

* publishes ``/encoder`` every sample period, first (it is on the lockstep critical path),
  then in lockstep ``/clock``, then ``/plant/ground_truth``, all stamped t_k. No reader
  depends on that order: the controller matches encoder and reference by stamp, the
  reference uses ``/clock`` only to publish the next sample's reference ahead;
* takes ``/force_command`` (zero-order hold from the moment it is applied); a command that is
  not finite or not shaped ``name: [stage], effort: [tau2]`` (``joint_name``; with
  ``command_interface: float64_multi_array`` a ``Float64MultiArray`` with one entry per
  ``command_joints``, unstamped: it answers the newest sample) is dropped and counted, never
  integrated; no valid command for ``command_timeout_s`` (sim seconds) drops the force to zero;
  ``extra_joints`` are published on ``/encoder`` beside the stage's, as a
  joint_state_broadcaster publishes a machine's joints;
* **lockstep**: the plant owns time (it never uses sim time itself) and publishes sample k,
  then waits for the command stamped t_k before integrating to t_{k+1}; a steady-clock
  ``lockstep_timeout_s`` continues with the last command, so a dead controller cannot hang it.
  The sequence is :func:`~friction_control.sim.simulation.simulate`'s, sample for sample;
* **realtime**: a sampling thread sleeps to each t_k = t0 + k Delta on the absolute schedule
  (as rttest and pendulum_control's loop do, rather than on an executor timer, whose wake-up
  passes through two more threads) and samples; a command is applied when it arrives (the
  plant integrates to the arrival time with the old one first, under the same lock), and the
  encoder's effort reports the mean force actually applied, so the balance stays exact. The
  wake-up lateness against the schedule is kept
  (:class:`~friction_control.nodes.timing.LatenessStats`)
  and logged in the ``done`` line.

Before stepping, in both modes, the plant waits (at most ``startup_timeout_s``) until a
controller (a node publishing ``/force_command`` and subscribed to ``/encoder``) and a
reference (publishing ``/reference``, in lockstep subscribed to ``/clock``) are matched, and
``wait_for_recorders`` recording readers are subscribed to every topic of the run
(:data:`RUN_TOPICS`; ``run`` sets it for its collector and recorder), then
``startup_grace_s`` more with all of this holding (the controller's and reference's
participants learn of a recording reader from the same discovery announcement the plant's
does, and each reader matches the publishers on its side within it; the plant sees only its
own side of each match). The publishers are volatile (see
:mod:`~friction_control.nodes.qos`), so this wait, not a stored history, is what makes a
recording complete.

The real-time setup, both off by default and read-only: ``lock_memory`` locks the process's
memory at configure time (:func:`~friction_control.nodes.timing.lock_memory`: ``mlockall`` of
current and future pages after a heap pre-fault); ``realtime_priority`` puts the thread that
runs the loop under SCHED_FIFO at that priority: in realtime the sampler thread (started at
configure time for it, waiting for sample 0), and the executor thread one below it (they share
the GIL and a lock: see :meth:`PlantNode._real_time_setup`); in lockstep the thread that
builds the node, which spins its executor and so runs the loop. DDS's threads keep normal
priority. A refusal by the OS is a
:class:`~friction_control.nodes.node_parameters.ConfigurationError` naming the cause: the node
does not start. What was applied is logged in one line (:data:`SETUP_MESSAGE`).

After ``duration_s`` it stops, logs ``done`` and publishes nothing more. With ``exit_at_end``
it then waits for the answer to its last sample (at most ``lockstep_timeout_s``, in both
modes) and for every reader to acknowledge what it published, and exits with 0.
"""
from __future__ import annotations

import math
import sys
import threading
import time
from typing import Any, Mapping

from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy
from rclpy.topic_endpoint_info import TopicEndpointInfo
from diagnostic_msgs.msg import DiagnosticStatus
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from friction_control.sim.scenario import ScenarioError
from friction_control.sim.clock import SampleClock, s_to_ns
from friction_control.sim.sampled_plant import SampledPlant
from friction_control.nodes.timing import (SETUP_MESSAGE, LatenessStats, Scheduling,
                                           realtime_setup, set_realtime_priority,
                                           set_thread_name, thread_scheduling,
                                           tighten_timer_slack)
from friction_control.interface import (CLOCK_TOPIC, COMMAND_TOPIC, CONTROLLER_STATE_TOPIC,
                                        DIAGNOSTICS_TOPIC, ENCODER_TOPIC, FIRST_SAMPLE_KEY,
                                        GROUND_TRUTH_NAMES, GROUND_TRUTH_TOPIC, MEMORY_NAMES,
                                        REFERENCE_TOPIC)
from friction_control.nodes.configured_node import ConfiguredNode, grown_counts
from friction_control.nodes.messages import (checked_joint, command_layout, encoder_cdr,
                                             ground_truth_cdr, parse_command,
                                             parse_command_array)
from friction_control.nodes.node_parameters import ConfigurationError, build_or_raise
from friction_control.nodes.process import main_for
from friction_control.nodes.qos import QOS, SUBSCRIPTION_QOS
from friction_control.nodes.wire import JointStateCdr, clock_cdr

STARTUP_POLL_S = 0.05
"""How often the graph is checked for peers before the start (steady time, s)."""
SAMPLER_POLL_S = 0.1
"""Longest single sleep of the realtime sampler (s): how soon it sees a stop request."""
SAMPLER_THREAD = 'plant_sampler'
"""Name of the realtime sampler thread, in Python and for the OS (``ps -L``, ``top -H``)."""
SAMPLER_SETUP_TIMEOUT_S = 5.0
"""Longest wait at configure time for the sampler thread to report its own setup (steady s)."""
LOCKSTEP_CHECKS = 4
"""Lockstep: how often per ``lockstep_timeout_s`` the wait for a command is checked, so a
timeout is noticed between 1 and 1.25 timeouts after the sample went out."""
CONFLICT_HOLD_S = 1.0
"""How long after the last conflicting command the force stays held at zero (steady, s)."""
RUN_TOPICS = (ENCODER_TOPIC, GROUND_TRUTH_TOPIC, CLOCK_TOPIC, COMMAND_TOPIC, REFERENCE_TOPIC,
              CONTROLLER_STATE_TOPIC, DIAGNOSTICS_TOPIC)
"""Every topic of the run (``/clock`` in lockstep only): a recording reader counts for
``wait_for_recorders`` once it is subscribed to all of them, so that it misses no first
message (a reader subscribing to a topic only once it sees its publisher, as rosbag2 and the
recorder do, may still lack some when it already reads ground truth)."""

STEPPING_MESSAGE = 'peers matched: stepping'
"""Logged once at the first sample (the run command watches for it)."""
SPIN_APPLIED = 'the sampler polls the clock from '
"""Starts the part of the set-up line that says ``wakeup_spin_s`` is applied."""
DONE_MESSAGE = 'done: '
"""Starts the line logged once after the last sample."""
STOPPED_MESSAGE = 'stopped before the end: '
"""Starts the summary of a run stopped early (Ctrl-C, SIGTERM): what it did so far."""
RATE_UNIT = 'samples/s'
"""Unit of the stepping rate in the ``done`` line (steps after sample 0 over the steady time
from sample 0 to the last): the lockstep throughput, read by ``bench``."""
WARMED_UP_AFTER = 200
"""The ``done`` line's second rate counts from this sample on: the warm-up that the bench's
baselines (ping-pong, bare loop) leave out of theirs, so that bench compares like with like."""
WAKEUP_MESSAGE = 'wake-up lateness against t0 + k Delta (fraction of Delta): '
"""Precedes the realtime sampler's :meth:`~friction_control.nodes.timing.LatenessStats.format`."""


class PlantNode(ConfiguredNode):
    """The simulated stage as a ROS 2 node.

    Constructor arguments as :class:`~friction_control.nodes.configured_node.ConfiguredNode`; the
    scenario file's section for it is ``plant``.
    """

    default_name = 'plant'

    def _configure(self) -> None:
        values = self.params.values
        self.sim = build_or_raise(self._build)
        clock = SampleClock.of(values['sample_period_s'], values['duration_s'])
        self.period_ns = clock.period_ns
        self._spin_ns = s_to_ns(values['wakeup_spin_s'])
        """Realtime: how long before each sample time the sampler stops sleeping and polls."""
        if 2 * self._spin_ns > self.period_ns:
            raise ConfigurationError(
                f'wakeup_spin_s = {values["wakeup_spin_s"]} s is more than half of '
                f'sample_period_s = {values["sample_period_s"]} s: the sampler would poll '
                f'most of each period; use at most {values["sample_period_s"] / 2:g} s')
        self.samples = clock.last_index
        """Index n of the last sample: samples 0..n are published, as in ``simulate``."""
        self.lockstep = values['timing_mode'] == 'lockstep'
        if self.lockstep and self.get_parameter('use_sim_time').value:
            self.get_logger().warning('use_sim_time is true, but in lockstep the plant owns '
                                      'time and publishes /clock itself; its steps do not '
                                      'depend on it')
        self.k = 0
        self.command = 0.0
        self.last_command_ns = 0
        self.dropped_commands = 0
        self.stale_commands = 0
        self.future_commands = 0
        self.conflicting_commands = 0
        """Valid commands for an already answered sample with another force (two sources)."""
        self._taken: tuple[int, float] | None = None
        """(stamp, force) of the last command taken."""
        self._conflict_until = 0.0
        """Until when (steady, s) the force is held at zero for conflicting commands."""
        """Realtime commands stamped after the newest sample published: they answer none."""
        self.lockstep_timeouts = 0
        self.started = False
        self.done = False
        self.last_answered = False
        """Whether the command answering the last sample arrived (after :attr:`done`)."""
        self._done_at = 0.0
        self._last_stamp = 0
        self._incompatible_seen: set[tuple[str, str]] = set()
        self._command_timed_out = False
        self.command_timeouts = 0
        """Times the force was set to zero for want of a valid command (command_timeout_s)."""
        self._start_ns = 0
        self._stepping_began: Any = None
        self._warmed_up_at: Any = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.joint = values['joint_name']
        self.extra_joints = tuple(build_or_raise(lambda: self._extra_joints(values)))
        """Other joints published with zeros on /encoder, as a joint_state_broadcaster would."""
        self._command_array = values['command_interface'] == 'float64_multi_array'
        """Whether commands are unstamped Float64MultiArrays (ros2_control's effort input)."""
        self._command_layout = build_or_raise(
            lambda: command_layout(self.joint, values['command_joints']))
        self._encoder_cdr = JointStateCdr([self.joint, *self.extra_joints])
        self._memory = self.sim.has_memory
        """Whether ground truth carries the friction's state (LuGre: z, MEMORY_NAMES)."""
        self._truth_cdr = JointStateCdr(
            GROUND_TRUTH_NAMES + (MEMORY_NAMES if self._memory else ()))
        self._encoder_pub = self.create_publisher(JointState, ENCODER_TOPIC, QOS)
        self._truth_pub = self.create_publisher(JointState, GROUND_TRUTH_TOPIC, QOS)
        self._clock_pub = (self.create_publisher(ClockMsg, CLOCK_TOPIC, QOS)
                           if self.lockstep else None)
        self._command_sub = self.create_bounded_subscription(
            Float64MultiArray if self._command_array else JointState, COMMAND_TOPIC,
            self._on_command, SUBSCRIPTION_QOS, self._rejected)
        self._lockstep_timer = None
        self._published_at_ns = 0
        """Steady time the current sample went out (the lockstep timeout counts from it)."""
        self._lock = threading.Lock()
        """Serialises stepping between the executor (commands, lockstep) and the sampler."""
        self._stop = threading.Event()
        self._sampler: threading.Thread | None = None
        self._go = threading.Event()
        """Set at sample 0: the realtime sampler, waiting since configure time, starts."""
        self._sampler_ready = threading.Event()
        self._sampler_error: str | None = None
        self.sampler_scheduling: Scheduling | None = None
        """The realtime sampler thread's scheduling, once it set itself up (None: lockstep)."""
        self.sampler_tid = 0
        """The realtime sampler's thread id (/proc/<pid>/task/<tid>; 0: lockstep)."""
        self.failure: str | None = None
        """Why the realtime sampler stopped, if it failed (the process then exits 1)."""
        self.wakeups = LatenessStats(self.period_ns)
        """Realtime: how late the sampler woke against t0 + k Delta."""
        self.report_health('stage simulator')
        self._run_topic_of = {self.resolve_topic_name(t): t for t in RUN_TOPICS}
        """The run's topic of each name as remapped (``-r /encoder:=/joint_states``), which
        is the name a publisher reports; the graph queries take the run's names and remap
        them themselves."""
        self.watch_sources([COMMAND_TOPIC])
        self._startup_began = self._steady.now()
        self._ready_since = None
        self._startup_timer = self.create_timer(STARTUP_POLL_S, self._on_startup_poll,
                                                clock=self._steady)
        self._real_time_setup()
        self.get_logger().info(
            f'{values["timing_mode"]} plant: Delta = {values["sample_period_s"]} s, '
            f'{self.samples + 1} samples to t = {self.samples * self.period_ns / 1e9:g} s; '
            f'waiting for controller and reference')

    def _real_time_setup(self) -> None:
        """Apply ``lock_memory`` (the process) and ``realtime_priority`` (the loop's threads)
        and log what holds.

        In realtime the sampler thread is started here, to set itself up (SCHED_FIFO acts on
        the calling thread), and the executor thread (this one: it spins the executor) takes
        one priority below it. Both hold the GIL and :attr:`_lock` in turn; an executor at
        normal priority, preempted by other load while holding either, held the sampler back
        for up to 0.8 Delta (measured with two CPUs kept busy; none beyond 0.17 Delta with
        it). In lockstep the executor thread runs the loop and takes ``realtime_priority``.
        DDS's threads keep normal priority in both modes.

        :raises ConfigurationError: if the OS refuses either (the message names the cause).
        """
        values = self.params.values
        priority, lock = values['realtime_priority'], values['lock_memory']
        parts = [build_or_raise(lambda: realtime_setup(0, lock)).text]
        if not self.lockstep:
            self._sampler = threading.Thread(target=self._sampler_main, name=SAMPLER_THREAD,
                                             daemon=True)
            self._sampler.start()
            if not self._sampler_ready.wait(SAMPLER_SETUP_TIMEOUT_S):
                raise ConfigurationError(f'the realtime sampler thread did not set itself up '
                                         f'within {SAMPLER_SETUP_TIMEOUT_S:g} s')
            if self._sampler_error is not None:
                raise ConfigurationError(self._sampler_error)
            if priority:
                parts.append(f'{self.sampler_scheduling} for the sampler thread '
                             f'{self.sampler_tid}')
            if self._spin_ns:
                parts.append(f'{SPIN_APPLIED}{self._spin_ns / 1e6:g} ms before each sample')
        if priority:
            executor = priority if self.lockstep else max(1, priority - 1)
            parts.append(build_or_raise(lambda: realtime_setup(executor, False)).text
                         + (' (the executor thread, which runs the lockstep loop)'
                            if self.lockstep else ' (the executor thread)')
                         + '; DDS threads keep normal priority')
        applied = '; '.join(p for p in parts if p)
        if applied:
            self.get_logger().info(f'{SETUP_MESSAGE}{applied}')

    @staticmethod
    def _extra_joints(values: Mapping[str, Any]) -> list[str]:
        """``extra_joints``, checked: distinct non-empty names other than ``joint_name``."""
        joint, extra = checked_joint(values['joint_name']), list(values['extra_joints'])
        if any(not n for n in extra) or len(set(extra)) != len(extra) or joint in extra:
            raise ValueError(f'extra_joints must be distinct non-empty names other than '
                             f'joint_name {joint!r}, got {extra}')
        return extra

    def _build(self) -> SampledPlant:
        try:
            return SampledPlant.from_scenario(self.params.scenario())
        except ScenarioError as exc:
            raise ConfigurationError(str(exc)) from None

    # -- parameters ------------------------------------------------------------------------
    def _apply(self, changed: set[str]) -> None:
        if 'lockstep_timeout_s' in changed and self._lockstep_timer is not None:
            self._lockstep_timer.cancel()
            self.destroy_timer(self._lockstep_timer)
            self._lockstep_timer = self._create_lockstep_timer()
        for name in changed:
            self.get_logger().info(f'{name} set to {self.params.values[name]}')

    # -- start-up --------------------------------------------------------------------------
    def _peers(self) -> list[str]:
        """What is still missing before the first sample (empty when ready)."""
        def nodes(infos: Any) -> set[tuple[str, str]]:
            return {(i.node_namespace, i.node_name) for i in infos}

        missing = []
        controllers = (nodes(self.get_publishers_info_by_topic(COMMAND_TOPIC))
                       & nodes(self.get_subscriptions_info_by_topic(ENCODER_TOPIC)))
        if (not controllers or self._command_sub.get_publisher_count() < 1
                or self._encoder_pub.get_subscription_count() < 1):
            missing.append('a controller (publishing /force_command, subscribed to /encoder)')
        references = nodes(self.get_publishers_info_by_topic(REFERENCE_TOPIC))
        if self.lockstep:
            references &= nodes(self.get_subscriptions_info_by_topic(CLOCK_TOPIC))
            if self._clock_pub.get_subscription_count() < 1:
                references = set()
        if not references:
            missing.append('a reference (publishing /reference'
                           + (', subscribed to /clock)' if self.lockstep else ')'))
        wanted = self.params.values['wait_for_recorders']
        if wanted:
            recorders = (nodes(self.get_subscriptions_info_by_topic(GROUND_TRUTH_TOPIC))
                         - nodes(self.get_publishers_info_by_topic(COMMAND_TOPIC)))
            if len(recorders) < wanted:
                missing.append(f'{wanted} recording readers of {GROUND_TRUTH_TOPIC} '
                               f'({len(recorders)} seen)')
            else:
                topics = [t for t in RUN_TOPICS if self.lockstep or t != CLOCK_TOPIC]
                readers = {t: nodes(self._readers(t)) for t in topics}
                lacking = {r: [t for t in topics if r not in readers[t]] for r in recorders}
                if sum(not t for t in lacking.values()) < wanted:
                    missing.append(
                        f'{wanted} recording readers subscribed to every topic of the run ('
                        + '; '.join(f'{name} not to {", ".join(t)}'
                                    for (_, name), t in sorted(lacking.items()) if t) + ')')
        # Every reader the graph knows of (controller, recorder, run collector) matched, so
        # none misses sample 0.
        for pub in self.publishers:
            topic = self._run_topic_of.get(pub.topic_name)  # the name remapped back
            if topic is not None and pub.get_subscription_count() < len(self._readers(topic)):
                missing.append(f'matching every subscriber of {topic}')
        return missing

    def _readers(self, topic: str) -> list[TopicEndpointInfo]:
        """The subscriptions of ``topic`` the graph shows that the plant's volatile publishers
        can match; a transient-local one never can, and is named in a warning once."""
        readers = []
        for info in self.get_subscriptions_info_by_topic(topic):
            if info.qos_profile.durability != DurabilityPolicy.TRANSIENT_LOCAL:
                readers.append(info)
            elif (topic, info.node_name) not in self._incompatible_seen:
                self._incompatible_seen.add((topic, info.node_name))
                self.get_logger().warning(
                    f'{info.node_name} subscribes to {topic} transient local, which the '
                    f'volatile publishers of the package do not offer: it receives nothing '
                    f'(subscribe volatile, or adapt to the publishers as ros2 topic echo does)')
        return readers

    def _on_startup_poll(self) -> None:
        now = self._steady.now()
        waited = (now - self._startup_began).nanoseconds / 1e9
        missing = self._peers()
        if not missing:
            if self._ready_since is None:
                self._ready_since = now
            if (now - self._ready_since).nanoseconds / 1e9 < self.params.values[
                    'startup_grace_s']:
                return
        elif waited < self.params.values['startup_timeout_s']:
            self._ready_since = None
            return
        else:
            self.get_logger().warning(f'started after {waited:.1f} s without '
                                      f'{" and ".join(missing)}')
        self._startup_timer.cancel()
        self.destroy_timer(self._startup_timer)
        self._start()

    def _start(self) -> None:
        self.started = True
        self._stepping_began = self._steady.now()
        if self.lockstep:
            self._lockstep_timer = self._create_lockstep_timer()
        else:
            self._start_ns = self.get_clock().now().nanoseconds
        self.get_logger().info(STEPPING_MESSAGE)
        with self._lock:
            self._publish_sample()
            if self.k >= self.samples:
                self._finish()
        if not self.lockstep:
            self._go.set()  # the sampler, waiting since configure time (it returns if done)

    def _create_lockstep_timer(self) -> Any:
        """A steady timer checking, LOCKSTEP_CHECKS times per ``lockstep_timeout_s``, whether
        the current sample has waited that long; resetting a timeout timer at every sample
        instead wakes the executor's timer thread once per sample (measured: about a tenth of
        the plant's CPU per lockstep sample)."""
        return self.create_timer(self.params.values['lockstep_timeout_s'] / LOCKSTEP_CHECKS,
                                 self._on_lockstep_check, clock=self._steady)

    # -- stepping --------------------------------------------------------------------------
    def _stamp(self, t_ns: int) -> int:
        """Message stamp of plant time ``t_ns``: itself in lockstep, wall time in realtime."""
        return t_ns if self.lockstep else self._start_ns + t_ns

    def _publish_sample(self) -> None:
        """Sample k: encoder (critical), then clock (lockstep), then ground truth, stamped t_k."""
        meas, truth = self.sim.sample()
        stamp = self._stamp(self.sim.t_ns)
        self._encoder_pub.publish(encoder_cdr(self._encoder_cdr, stamp, meas))
        if self._clock_pub is not None:
            self._clock_pub.publish(clock_cdr(stamp))
        self._truth_pub.publish(ground_truth_cdr(
            self._truth_cdr, stamp, truth,
            (self.sim.bristle_deflection,) if self._memory else ()))
        self._published_at_ns = time.monotonic_ns()
        self._last_stamp = stamp

    def _advance(self, t_ns: int) -> None:
        """Integrate to ``t_ns`` with the held command, or zero force once it is too old or
        while commands conflict (:meth:`_conflicting`)."""
        tau2 = 0.0 if time.monotonic() < self._conflict_until else self.command
        timeout_ns = s_to_ns(self.params.values['command_timeout_s'])
        if timeout_ns > 0 and self.sim.t_ns - self.last_command_ns > timeout_ns:
            if not self._command_timed_out:
                self._command_timed_out = True
                self.command_timeouts += 1
                self.get_logger().warning(
                    f'no valid command for more than {timeout_ns / 1e9:g} s (sim time) at '
                    f't = {self.sim.t_ns / 1e9:.3f} s: force set to zero until one arrives')
            tau2 = 0.0
        self.sim.advance_to(t_ns, tau2)

    def _next_sample(self) -> None:
        """Integrate to t_{k+1} and publish it; finish after the last."""
        self._advance((self.k + 1) * self.period_ns)
        self.k += 1
        if self.k == WARMED_UP_AFTER:
            self._warmed_up_at = self._steady.now()
        self._publish_sample()
        if self.k >= self.samples:
            self._finish()

    def _finish(self) -> None:
        self.done = True
        self._done_at = time.monotonic()
        if self._lockstep_timer is not None:
            self._lockstep_timer.cancel()
        self.get_logger().info(self._summary(DONE_MESSAGE))

    def _summary(self, head: str) -> str:
        """Samples, wall time and rate, dropped commands, timeouts and (realtime) the
        wake-up lateness so far, after ``head``."""
        now = self._steady.now()
        wall = (now - self._stepping_began).nanoseconds / 1e9
        rate = self.k / wall if wall > 0.0 else math.inf
        warm = ''
        if self._warmed_up_at is not None and self.k > WARMED_UP_AFTER:
            warm_wall = (now - self._warmed_up_at).nanoseconds / 1e9
            warm = (f', {(self.k - WARMED_UP_AFTER) / warm_wall:.1f} {RATE_UNIT} after sample '
                    f'{WARMED_UP_AFTER}' if warm_wall > 0.0 else '')
        return (f'{head}{self.k + 1} samples to t = {self.sim.t_ns / 1e9:g} s in '
                f'{wall:.3f} s wall ({rate:.1f} {RATE_UNIT}{warm}); {self.dropped_commands} '
                f'malformed commands dropped, {self.lockstep_timeouts} lockstep timeouts'
                + ('' if self.lockstep else f'; {WAKEUP_MESSAGE}{self.wakeups.format()}'))

    def _conflicting(self, stamp: int, tau2: float) -> bool:
        """Whether a valid command for the sample last answered brings another nonzero force:
        two sources command this plant (a stranger, a second controller). Then the force is
        held at zero for :data:`CONFLICT_HOLD_S` after the last such command, never mixed:
        whose command came first is a race, not an authority. A zero after the answer is a
        stop, not a conflict: it is what a controller sends when it is deactivated (realtime:
        applied at once; lockstep: the sample is stepped past already, so it is stale)."""
        if (self._taken is None or stamp != self._taken[0] or tau2 == self._taken[1]
                or tau2 == 0.0):
            return False
        self.conflicting_commands += 1
        if time.monotonic() >= self._conflict_until:
            self.get_logger().error(
                f'conflicting commands for the sample at {stamp / 1e9:.3f} s ('
                f'{self._taken[1]:.6g} N and {tau2:.6g} N): two sources command this plant; '
                f'force held at zero until they stop for {CONFLICT_HOLD_S:g} s')
        self._conflict_until = time.monotonic() + CONFLICT_HOLD_S
        return True

    def _take(self, tau2: float, t_ns: int, stamp: int) -> None:
        self._taken = (stamp, tau2)
        self.command = tau2
        self.last_command_ns = t_ns
        if self._command_timed_out:
            self._command_timed_out = False
            self.get_logger().info(f'commands resumed at t = {t_ns / 1e9:.3f} s')

    def _on_command(self, msg: JointState | Float64MultiArray) -> None:
        with self._lock:
            self._command(msg)

    def _rejected(self, reason: str) -> None:
        with self._lock:
            self.dropped_commands += 1
        self.get_logger().warning(f'dropped command ({self.dropped_commands} so far): '
                                  f'{reason}', throttle_duration_sec=1.0)

    def _command(self, msg: JointState | Float64MultiArray) -> None:
        """Apply a command. An unstamped (Float64MultiArray) one answers the newest sample
        published, in lockstep the current one; stamps cannot tell its sources apart, so
        it is not checked for conflicts (:meth:`watch_sources` still counts publishers)."""
        limit = self.params.values['max_command_n']
        try:
            if self._command_array:
                stamp = self._last_stamp
                tau2 = parse_command_array(msg, limit, *self._command_layout)
            else:
                stamp, tau2 = parse_command(msg, limit, self.joint)
        except ValueError as exc:
            self.dropped_commands += 1
            self.get_logger().warning(f'dropped command ({self.dropped_commands} so far): '
                                      f'{exc}', throttle_duration_sec=1.0)
            return
        if self.done and stamp == self._last_stamp:
            self.last_answered = True  # not applied: nothing is integrated after the last
            return
        if not self.started or self.done:
            return
        if not self._command_array and self._conflicting(stamp, tau2):
            return
        if self.lockstep:
            if stamp != self.sim.t_ns:
                self.stale_commands += 1  # answers an earlier sample, already stepped past
                return
            self._take(tau2, self.sim.t_ns, stamp)
            self._next_sample()
        else:
            if stamp > self._last_stamp:
                self.future_commands += 1
                self.get_logger().warning(
                    f'rejected command stamped {(stamp - self._last_stamp) / 1e9:.3f} s after '
                    f'the newest sample published: it answers none ({self.future_commands} so '
                    f'far)', throttle_duration_sec=1.0)
                return
            now = self._now()
            self._catch_up(now)
            if self.done:
                return
            self._advance(max(now, self.sim.t_ns))
            self._take(tau2, self.sim.t_ns, stamp)

    def _on_lockstep_check(self) -> None:
        timeout_ns = s_to_ns(self.params.values['lockstep_timeout_s'])
        with self._lock:
            if time.monotonic_ns() - self._published_at_ns >= timeout_ns:
                self._lockstep_timeout()

    def _lockstep_timeout(self) -> None:
        if not self.started or self.done:
            return
        self.lockstep_timeouts += 1
        self.get_logger().warning(
            f'no command for t = {self.sim.t_ns / 1e9:.3f} s within '
            f'{self.params.values["lockstep_timeout_s"]} s (wall): continuing with the last '
            f'({self.lockstep_timeouts} timeouts so far)', throttle_duration_sec=1.0)
        self._next_sample()

    # -- the end ---------------------------------------------------------------------------
    def _run_over(self) -> str | None:
        """After the last sample: once its answer came, or ``lockstep_timeout_s`` (wall) after
        it without one (a dead controller cannot keep the plant up)."""
        with self._lock:
            if not self.done:
                return None
            t = f't = {self.sim.t_ns / 1e9:g} s'
            if self.last_answered:
                return f'the last sample ({t}) answered'
            waited = time.monotonic() - self._done_at
        if waited < self.params.values['lockstep_timeout_s']:
            return None
        return f'no answer to the last sample ({t}) within lockstep_timeout_s'

    # -- health ----------------------------------------------------------------------------
    def health(self, since: Mapping[str, Any] | None = None
               ) -> tuple[bytes, str, dict[str, Any]]:
        """(level, message, figures) for ``/diagnostics``.

        ERROR while the force is held at zero for conflicting commands; WARN while it is
        zeroed for want of commands, or when commands were dropped (malformed, or stamped
        after the newest sample), lockstep waits timed out or realtime wake-ups missed
        (> Delta/2) since ``since`` (the last report's figures; None: since the start); else
        OK with the state.
        """
        with self._lock:
            counts = {'dropped_commands': self.dropped_commands,
                      'stale_commands': self.stale_commands,
                      'future_commands': self.future_commands,
                      'conflicting_commands': self.conflicting_commands,
                      'lockstep_timeouts': self.lockstep_timeouts,
                      'wakeup_misses': self.wakeups.misses,
                      'command_timeouts': self.command_timeouts}
            values: dict[str, Any] = {
                'timing_mode': 'lockstep' if self.lockstep else 'realtime',
                'samples_published': self.k + 1 if self.started else 0,
                'sim_time_s': self.sim.t_ns / 1e9, **counts,
                'command_timed_out': self._command_timed_out}
            if self.started:  # a reference started mid-run takes its time 0 from this
                values[FIRST_SAMPLE_KEY] = self._stamp(0)
            wake = self.wakeups.summary()
        if wake['count']:
            values.update({f'wakeup_lateness_{k}_of_period': wake[k]
                           for k in ('mean', 'p99', 'max')})
        problems = grown_counts({k: counts[k] for k in ('dropped_commands', 'future_commands',
                                                        'lockstep_timeouts', 'wakeup_misses',
                                                        'command_timeouts')}, since)
        if values['command_timed_out']:
            problems.insert(0, 'no valid command: force set to zero')
        conflicts = grown_counts({'conflicting_commands': counts['conflicting_commands']},
                                 since)
        holding = bool(conflicts) or time.monotonic() < self._conflict_until
        if holding:
            problems[:0] = ['conflicting commands (two sources): force held at zero'] + conflicts
        state = ('done' if self.done else 'stepping' if self.started
                 else 'waiting for controller and reference')
        level = (DiagnosticStatus.ERROR if holding else
                 DiagnosticStatus.WARN if problems else DiagnosticStatus.OK)
        return level, '; '.join([state] + problems), values

    # -- realtime --------------------------------------------------------------------------
    def _now(self) -> int:
        return self.get_clock().now().nanoseconds - self._start_ns

    def _catch_up(self, now_ns: int) -> None:
        while not self.done and (self.k + 1) * self.period_ns <= now_ns:
            self._next_sample()

    def _sampler_main(self) -> None:
        """The realtime sampler thread: its own setup first (timer slack, OS name, SCHED_FIFO
        at ``realtime_priority``: each acts on the calling thread only), reported to
        :meth:`_real_time_setup`; then, from sample 0 on, :meth:`_sample_loop`."""
        try:
            tighten_timer_slack()
            set_thread_name(SAMPLER_THREAD)
            self.sampler_tid = threading.get_native_id()
            priority = self.params.values['realtime_priority']
            if priority:
                set_realtime_priority(priority)
                self.sampler_scheduling = thread_scheduling()
        except ValueError as exc:
            self._sampler_error = str(exc)
            return
        except Exception as exc:  # noqa: B902 - reported by _real_time_setup, node not started
            self._sampler_error = f'the realtime sampler thread failed to set itself up: {exc!r}'
            return
        finally:
            self._sampler_ready.set()
        while not self._go.wait(SAMPLER_POLL_S):
            if self._stop.is_set():
                return
        self._sample_loop()

    def _sample_loop(self) -> None:
        """Sleep to each t0 + k Delta, note how late the wake-up was, take the sample.

        A plain sleep with 1 ns timer slack wakes closest to the deadline on Linux (an
        ``Event.wait`` adds a lock hand-over); sleeps last at most ``SAMPLER_POLL_S``, so a
        stop request is seen within that. With ``wakeup_spin_s`` the sleep ends that long
        before the sample time and the clock is polled until it: the OS timer's lateness and
        the wait for the GIL (the executor thread may hold it, publishing) then fall inside
        the margin instead of after the sample time (the hybrid sleep of real-time loops).
        """
        while not self._stop.is_set():
            with self._lock:
                if self.done:
                    return
                due = (self.k + 1) * self.period_ns
            remaining = due - self._spin_ns - self._now()
            if remaining > 0:
                time.sleep(min(remaining / 1e9, SAMPLER_POLL_S))
                if self._now() < due - self._spin_ns:
                    continue
            now = self._now()
            while now < due:  # wakeup_spin_s: poll the last stretch (never entered without)
                now = self._now()
            with self._lock:
                if self.done:
                    return
                self.wakeups.add(now - due)
                try:
                    self._catch_up(now)
                except Exception as exc:  # noqa: B902 - reported, then the process ends
                    if not self.context.ok():
                        return  # Ctrl-C or SIGTERM shut the context down mid-publish
                    self.failure = f'sampler stopped at t = {self.sim.t_ns / 1e9:.3f} s: {exc!r}'
                    self.get_logger().error(self.failure)
                    self.context.try_shutdown()
                    return

    def destroy_node(self) -> None:
        """Stop the sampler thread, then destroy the node; a run stopped before its end
        (Ctrl-C, SIGTERM) still logs its summary, the realtime wake-up lateness with it."""
        stop = getattr(self, '_stop', None)
        if stop is not None:
            stop.set()
            if self._sampler is not None and self._sampler is not threading.current_thread():
                self._sampler.join(timeout=5.0)
        if getattr(self, '_stepping_began', None) is not None and not self.done:
            self.get_logger().info(self._summary(STOPPED_MESSAGE))
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """``ros2 run friction_control plant --ros-args --params-file <scenario>``."""
    return main_for(PlantNode, args)


if __name__ == '__main__':
    sys.exit(main())
