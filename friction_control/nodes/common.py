"""What the three nodes share: topic names, QoS, messages, parameters from the table, ``main``.

The nodes hold no numerics: they convert messages to and from the core's types
(:class:`~friction_control.physics.encoder.Measurement`,
:class:`~friction_control.physics.reference.ReferenceSample`,
:class:`~friction_control.sim.simulation.GroundTruth`) and declare their parameters from
:mod:`friction_control.sim.parameters`, so a scenario file means the same to a node as to
``simulate``.
"""
from __future__ import annotations

import array
import contextlib
import faulthandler
import inspect
import math
import signal
import sys
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence, TypeVar

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from friction_control.physics.encoder import Measurement
from friction_control.sim.parameters import SPECS, ParameterSpec, defaults
from friction_control.physics.reference import ReferenceSample
from friction_control.sim.scenario import Scenario, ScenarioError
from friction_control.sim.simulation import GroundTruth
from friction_control.interface import (CLOCK_TOPIC, COMMAND_TOPIC,  # noqa: F401 (re-exported)
                                        CONTROLLER_STATE_NAMES, CONTROLLER_STATE_TOPIC,
                                        DIAGNOSTICS_TOPIC, ENCODER_TOPIC, GROUND_TRUTH_NAMES,
                                        GROUND_TRUTH_TOPIC, JOINT, REFERENCE_TOPIC)
from friction_control.nodes.timing import pin_process

T = TypeVar('T')

DIAGNOSTICS_PERIOD_S = 1.0
"""How often the plant and the controller publish their health on ``/diagnostics`` (steady
time, s): diagnostic_updater's default period, so ``rqt_robot_monitor`` and the diagnostic
aggregator show them like any driver's."""

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                 reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""QoS of every publisher of the package.

Reliable, because lockstep needs every sample answered, the estimator's finite differences
need every sample, and the recorder must lose nothing; a reliable publisher still serves
best-effort subscribers (``ros2 topic echo --qos-reliability best_effort``), while the reverse
does not match, so reliable is the choice that works with every reader. KEEP_LAST 1000 keeps
10 s of samples at 100 Hz (about 2 s at lockstep speed): a reliable writer can only resend
what its history still holds, so a reader that stalls catches up without loss. Transient
local, so that a recording reader that matches late (discovery under load can take seconds)
still receives the samples published before it matched; the control loop's own readers are
volatile (:data:`SUBSCRIPTION_QOS`) and never see such history.
"""

SUBSCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
"""QoS of the control loop's subscriptions (plant, controller, reference).

Volatile: a node that starts or restarts late must not act on the samples or commands stored
for late joiners (a restarted plant would otherwise apply a second of old commands).
"""

COLLECTOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""Recording readers (run collector, recorder): transient local, to receive what the
publishers stored for late joiners, so a reader matched after the first samples misses none."""


class ConfigurationError(RuntimeError):
    """A node cannot start with the parameters it was given; the message says which and why."""


ROS_PARAMETERS = ('use_sim_time', 'start_type_description_service')
"""Parameters rclpy itself declares on every node."""


def unknown_overrides(node: Node) -> list[str]:
    """Names the parameter file or ``-p`` set for ``node`` that no friction_control node and
    not ROS itself declares, sorted: most likely typos.

    ROS ignores an override nobody declares (a ``/**`` section may serve other packages' nodes
    too), so the value silently does nothing; a name the table knows for another node is
    expected in a shared file and not reported. ``simulate`` and ``run`` refuse these files.
    """
    known = {s.name for section in SPECS.values() for s in section}
    # rclpy keeps the overrides of this node (its own section and /**) in this attribute; no
    # public accessor exists.
    overrides = getattr(node, '_parameter_overrides', {})
    return sorted(n for n in overrides
                  if n not in known and n not in ROS_PARAMETERS
                  and not n.startswith('qos_overrides.'))


def warn_unknown_overrides(node: Node) -> None:
    """Log :func:`unknown_overrides` as one warning, if there are any."""
    names = unknown_overrides(node)
    if names:
        node.get_logger().warning(
            f'ignoring parameter(s) no friction_control node declares: {", ".join(names)} '
            f'(a typo? the README lists every parameter)')


class ConfiguredNode(Node):
    """A node that configures itself from the parameter table, or is destroyed cleanly.

    The parameters of the ``shared`` section and the node's own (its default name) are
    declared first, as :attr:`params`, validated by :meth:`_check` and applied by
    :meth:`_apply`; subclasses then implement :meth:`_configure` (build core objects, create
    topics) and raise :class:`ConfigurationError` for parameters that cannot work
    (:func:`build_or_raise`).

    :param context: rclpy context (None: the default one).
    :param cli_args: node arguments, e.g. ``['--ros-args', '--params-file', 'x.yaml']``.
    :param parameter_overrides: parameter values overriding the defaults.
    :param node_name: node name (default the class's); a scenario file's section for the
        node is its default name.
    :raises ConfigurationError: for parameters of a wrong type, out of range or inconsistent.
    """

    default_name = ''

    def __init__(self, *, context: Context | None = None, cli_args: list[str] | None = None,
                 parameter_overrides: list[Parameter] | None = None,
                 node_name: str | None = None) -> None:
        super().__init__(node_name or self.default_name, context=context, cli_args=cli_args,
                         parameter_overrides=parameter_overrides)
        try:
            self.params = NodeParameters(self, ('shared', self.default_name),
                                         check=self._check, apply=self._apply)
            warn_unknown_overrides(self)
            self.cpus = apply_cpu_affinity(self, self.params.values['cpu_affinity'])
            self._configure()
        except ConfigurationError:
            self.destroy_node()
            raise

    def _configure(self) -> None:
        raise NotImplementedError

    def _check(self, candidate: dict[str, Any]) -> str | None:
        """A reason to reject these candidate values (after a change), or None."""
        return None

    def _apply(self, changed: set[str]) -> None:
        """React to the parameters ``changed`` (already stored in :attr:`params`)."""

    def health(self, since: Mapping[str, Any] | None = None
               ) -> tuple[bytes, str, dict[str, Any]]:
        """(level, message, figures) of this node; counts that grew since ``since`` (the
        last report's figures; None: since the start) are news. For :meth:`report_health`."""
        raise NotImplementedError

    def report_health(self, title: str) -> None:
        """Publish :meth:`health` on ``/diagnostics`` as ``<node name>: <title>`` every
        :data:`DIAGNOSTICS_PERIOD_S` of steady time, each report relative to the last."""
        publisher = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, QOS)
        last: dict[str, Any] = {}

        def report() -> None:
            nonlocal last
            level, message, last = self.health(last)
            publisher.publish(diagnostics_msg(self.get_clock().now().nanoseconds,
                                              f'{self.get_name()}: {title}', level, message,
                                              last))

        self.create_timer(DIAGNOSTICS_PERIOD_S, report,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))


def apply_cpu_affinity(node: Node, cpus: Sequence[int]) -> list[int]:
    """Pin the node's process to ``cpus`` (parameter ``cpu_affinity``; empty: no change) and
    log it; the CPUs pinned to, sorted.

    :raises ConfigurationError: if the process may not run on them.
    """
    try:
        pinned = pin_process(cpus)
    except ValueError as exc:
        raise ConfigurationError(str(exc)) from None
    if pinned:
        node.get_logger().info(f'process pinned to CPU {pinned}')
    return pinned


# -- time --------------------------------------------------------------------------------------
def stamp_to_ns(stamp: TimeMsg) -> int:
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> TimeMsg:
    """Integer nanoseconds (>= 0) to ``builtin_interfaces/Time``."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return TimeMsg(sec=sec, nanosec=nanosec)


# -- messages ----------------------------------------------------------------------------------
def encoder_msg(stamp_ns: int, meas: Measurement) -> JointState:
    """``/encoder``: position, velocity (empty without a velocity sensor), effort = mean force
    applied over the interval ending at the stamp (empty while unknown, on the first sample)."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = [JOINT]
    msg.position = [float(meas.x)]
    msg.velocity = [] if meas.v is None else [float(meas.v)]
    msg.effort = [float(meas.applied_force)] if math.isfinite(meas.applied_force) else []
    return msg


def parse_encoder(msg: JointState) -> tuple[int, float, float | None, float]:
    """``(stamp_ns, x, v or None, applied force or NaN)``; ``ValueError`` for a malformed one."""
    if list(msg.name) != [JOINT]:
        raise ValueError(f'encoder sample for joints {list(msg.name)}, expected [{JOINT!r}]')
    if len(msg.position) != 1 or len(msg.velocity) > 1 or len(msg.effort) > 1:
        raise ValueError('encoder sample needs one position and at most one velocity and '
                         'effort')
    x = float(msg.position[0])
    v = float(msg.velocity[0]) if len(msg.velocity) else None
    applied = float(msg.effort[0]) if len(msg.effort) else math.nan
    if not math.isfinite(x) or (v is not None and not math.isfinite(v)):
        raise ValueError('encoder sample is not finite')
    return stamp_to_ns(msg.header.stamp), x, v, applied


def command_msg(stamp_ns: int, tau2: float) -> JointState:
    """``/force_command``: effort [tau2], stamped with the encoder sample it answers."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = [JOINT]
    msg.effort = [float(tau2)]
    return msg


def parse_command(msg: JointState, limit: float = math.inf) -> tuple[int, float]:
    """``(stamp_ns, tau2)``; ``ValueError`` saying why for a command that must be dropped.

    :param limit: largest plausible magnitude (N); a larger command is dropped, not clamped,
        since it signals a broken sender rather than a saturated loop.
    """
    if list(msg.name) != [JOINT]:
        raise ValueError(f'command for joints {list(msg.name)}, expected [{JOINT!r}]')
    if len(msg.effort) != 1:
        raise ValueError(f'command has {len(msg.effort)} efforts, expected 1')
    tau2 = float(msg.effort[0])
    if not math.isfinite(tau2):
        raise ValueError(f'command force is not finite ({tau2})')
    if abs(tau2) > limit:
        raise ValueError(f'command force {tau2:g} N exceeds the plausible {limit:g} N')
    return stamp_to_ns(msg.header.stamp), tau2


def named_values_msg(stamp_ns: int, names: Sequence[str],
                     values: Sequence[float]) -> JointState:
    """A JointState used as a stamped, named vector: quantity names, values in ``position``."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(names)
    msg.position = [float(v) for v in values]
    return msg


def parse_named_values(msg: JointState) -> tuple[int, dict[str, float]]:
    """Inverse of :func:`named_values_msg`."""
    if len(msg.name) != len(msg.position):
        raise ValueError('named values: as many names as positions expected')
    return stamp_to_ns(msg.header.stamp), dict(zip(msg.name, (float(v) for v in msg.position)))


def ground_truth_msg(stamp_ns: int, truth: GroundTruth) -> JointState:
    """``/plant/ground_truth`` in the order of :data:`GROUND_TRUTH_NAMES`."""
    return named_values_msg(stamp_ns, GROUND_TRUTH_NAMES,
                            (truth.x, truth.v, truth.friction, truth.tau1, truth.psi,
                             truth.applied_force, truth.psi_mean, truth.stuck_time))


def reference_msg(stamp_ns: int, ref: ReferenceSample) -> JointTrajectory:
    """``/reference``: one point with y, y', y'' at ``time_from_start`` 0."""
    msg = JointTrajectory()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.joint_names = [JOINT]
    msg.points = [JointTrajectoryPoint(positions=[float(ref.y)], velocities=[float(ref.yd)],
                                       accelerations=[float(ref.ydd)])]
    return msg


def parse_reference(msg: JointTrajectory) -> tuple[int, ReferenceSample]:
    """``(stamp_ns, ReferenceSample)``; ``ValueError`` for a malformed or non-finite one."""
    if list(msg.joint_names) != [JOINT] or len(msg.points) != 1:
        raise ValueError(f'reference must have joint_names [{JOINT!r}] and one point')
    p = msg.points[0]
    if len(p.positions) != 1 or len(p.velocities) != 1 or len(p.accelerations) != 1:
        raise ValueError('reference point needs one position, velocity and acceleration')
    ref = ReferenceSample(float(p.positions[0]), float(p.velocities[0]),
                          float(p.accelerations[0]))
    if not all(math.isfinite(v) for v in (ref.y, ref.yd, ref.ydd)):
        raise ValueError('reference is not finite')
    return stamp_to_ns(msg.header.stamp), ref


def grown_counts(counts: Mapping[str, int], since: Mapping[str, Any] | None) -> list[str]:
    """``'3 dropped commands since the last report'`` for each count above its value in
    ``since`` (the last report's figures; None: since the start, ``'... so far'``)."""
    when = 'so far' if since is None else 'since the last report'
    base = since or {}
    return [f'{n - base.get(k, 0)} {k.replace("_", " ")} {when}' for k, n in counts.items()
            if n > base.get(k, 0)]


def diagnostics_msg(stamp_ns: int, name: str, level: bytes, message: str,
                    values: Mapping[str, Any]) -> DiagnosticArray:
    """``/diagnostics``: one status of this node (``DiagnosticStatus.OK``, ``WARN`` or
    ``ERROR``), its key figures as strings (floats with 6 significant digits)."""
    def text(value: Any) -> str:
        if isinstance(value, bool):
            return 'true' if value else 'false'
        if isinstance(value, float):
            return f'{value:.6g}'
        return str(value)

    status = DiagnosticStatus(level=level, name=name, message=message,
                              hardware_id='friction_control simulated stage',
                              values=[KeyValue(key=k, value=text(v)) for k, v in values.items()])
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = ns_to_stamp(stamp_ns)
    return msg


# -- parameters --------------------------------------------------------------------------------
def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of one table entry: description, range, choices, read-only."""
    d = ParameterDescriptor(name=spec.name, description=spec.description,
                            read_only=spec.read_only)
    low = -math.inf if spec.low is None else spec.low
    high = math.inf if spec.high is None else spec.high
    if spec.kind is float and (spec.low is not None or spec.high is not None):
        d.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                     to_value=float(high), step=0.0)]
    elif spec.kind is int and (spec.low is not None or spec.high is not None):
        d.integer_range = [IntegerRange(
            from_value=int(spec.low) if spec.low is not None else -2 ** 63,
            to_value=int(spec.high) if spec.high is not None else 2 ** 63 - 1, step=0)]
    if spec.kind is str and spec.choices:
        d.additional_constraints = f'one of: {", ".join(spec.choices)}'
    elif spec.kind is list:
        d.additional_constraints = {str: 'list of strings', int: 'list of integers'}.get(
            spec.element, 'list of numbers')
        if spec.low is not None:
            d.additional_constraints += f', each >= {spec.low:g}'
    return d


def _python_value(value: Any) -> Any:
    """rclpy's parameter value as the table's Python value (arrays become lists)."""
    if isinstance(value, (array.array, tuple)):
        return list(value)
    return value


def declared_default(spec: ParameterSpec) -> Any:
    """The default to declare with; an empty list needs its element type spelled out."""
    if spec.kind is list and not spec.default:
        return {str: Parameter.Type.STRING_ARRAY, int: Parameter.Type.INTEGER_ARRAY}.get(
            spec.element, Parameter.Type.DOUBLE_ARRAY)
    return spec.default


class NodeParameters:
    """Declares a node's parameters from the table, validates every change, applies it after.

    Each node declares the ``shared`` section (the ``/**`` part of a scenario file) and its
    own, so ``--params-file`` gives it exactly what the scenario says about it and nothing
    else. Changes are checked with :meth:`ParameterSpec.check` and by ``check`` (which may
    build core objects to test combinations) before rclpy stores them; ``apply`` runs after.

    :param node: the node to declare on.
    :param sections: table sections to declare.
    :param check: given the candidate values after a change, return a reason to reject it or
        None.
    :param apply: called with the changed names after a successful change.
    :raises ConfigurationError: if a given value has the wrong type or is out of range.
    """

    def __init__(self, node: Node, sections: Iterable[str], *,
                 check: Callable[[dict[str, Any]], str | None] | None = None,
                 apply: Callable[[set[str]], None] | None = None) -> None:
        self._node = node
        self.specs: dict[str, ParameterSpec] = {}
        self.sections: dict[str, str] = {}
        for section in sections:
            for s in SPECS[section]:
                self.specs.setdefault(s.name, s)
                self.sections.setdefault(s.name, section)
        self.values: dict[str, Any] = {}
        for name, s in self.specs.items():
            try:
                param = node.declare_parameter(name, declared_default(s), descriptor(s))
            except (InvalidParameterTypeException, InvalidParameterValueException,
                    ParameterException) as exc:
                raise ConfigurationError(f'parameter {name}: {exc}') from None
            value = _python_value(param.value)
            if value is None:  # an empty list left unset
                value = list(s.default)
            try:
                self.values[name] = s.check(value)
            except ValueError as exc:
                raise ConfigurationError(str(exc)) from None
        self._check = check
        self._apply = apply
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._on_post_set)

    def section(self, section: str) -> dict[str, Any]:
        """The current values of one table section (defaults for what is not declared)."""
        values = defaults(section)
        values.update({n: v for n, v in self.values.items() if self.sections[n] == section})
        return values

    def scenario(self) -> Scenario:
        """A :class:`Scenario` holding these values, to build core objects from."""
        scenario = Scenario(source=f'node {self._node.get_name()}')
        for section in set(self.sections.values()):
            scenario.values[section] = self.section(section)
        return scenario

    def _candidate(self, parameters: Sequence[Parameter]) -> tuple[dict[str, Any], str | None]:
        candidate = dict(self.values)
        for p in parameters:
            s = self.specs.get(p.name)
            if s is None:
                continue  # use_sim_time and other names this table does not own
            try:
                candidate[p.name] = s.check(_python_value(p.value))
            except ValueError as exc:
                return candidate, str(exc)
        return candidate, None

    def _on_set(self, parameters: list[Parameter]) -> SetParametersResult:
        candidate, reason = self._candidate(parameters)
        if reason is None and self._check is not None:
            try:
                reason = self._check(candidate)
            except (ValueError, TypeError) as exc:
                reason = str(exc)
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _on_post_set(self, parameters: list[Parameter]) -> None:
        candidate, _ = self._candidate(parameters)
        changed = {p.name for p in parameters if p.name in self.specs}
        self.values.update({n: candidate[n] for n in changed})
        if changed and self._apply is not None:
            self._apply(changed)


def _reason(exc: Exception) -> str:
    """A builder's error as a reason (a scenario error without its ``node <name>:`` prefix)."""
    text = str(exc)
    if isinstance(exc, ScenarioError) and text.startswith('node ') and ': ' in text:
        return text.split(': ', 1)[1]
    return text


def check_combination(build: Callable[[], Any]) -> str | None:
    """Run a builder of core objects; its error message, or None when it succeeds."""
    try:
        build()
    except (ScenarioError, ConfigurationError, ValueError, TypeError) as exc:
        return _reason(exc)
    return None


def build_or_raise(build: Callable[[], T]) -> T:
    """Run a builder of core objects once: its result, or :class:`ConfigurationError` with
    the reason :func:`check_combination` would give."""
    try:
        return build()
    except (ScenarioError, ValueError, TypeError) as exc:
        raise ConfigurationError(_reason(exc)) from None


# -- main --------------------------------------------------------------------------------------
SPIN_TIMEOUT_S = 1.0
"""Longest single wait of a node's executor (timers and messages wake it earlier)."""


SHUTDOWN_WATCHDOG_S = 8.0
"""Longest teardown (executor shutdown, node destruction, rclpy shutdown) before the process
dumps every thread's stack to stderr and exits 1 (:mod:`faulthandler`, which needs no GIL)."""
WATCHDOG_MARKER = 'Timeout ('
"""How :mod:`faulthandler` starts its dump in the node's log."""

MAX_EXECUTOR_ERRORS_IN_A_ROW = 50
"""Executor errors tolerated back to back before :func:`spin_until_shutdown` gives up."""


def spin_until_shutdown(node: Node) -> None:
    """Spin ``node`` with an ``EventsExecutor`` until the context shuts down (Ctrl-C, SIGTERM).

    rclpy 7.1's ``EventsExecutor.spin()`` busy-loops and never fires timers, so it is spun
    with a finite timeout (:data:`SPIN_TIMEOUT_S`) instead. The executor handles SIGINT and
    SIGTERM itself: either stops the spin and shuts the context down.

    A ``RuntimeError`` out of one event (rclpy 7.1.6's executor has been seen to fail a
    dispatch with "Unable to convert call argument '0' to Python object", once in many runs)
    is logged and that event skipped, rather than killing the node: the loop's stamp logic
    already copes with a lost message. Only :data:`MAX_EXECUTOR_ERRORS_IN_A_ROW` failures back
    to back end the spin with the error.
    """
    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    failures = 0
    try:
        while node.context.ok():
            try:
                executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
                failures = 0
            except RuntimeError as exc:
                if not node.context.ok():
                    break
                failures += 1
                node.get_logger().error(f'executor error, event skipped ({failures} in a row): '
                                        f'{exc}')
                if failures >= MAX_EXECUTOR_ERRORS_IN_A_ROW:
                    raise
    finally:
        with shutdown_watchdog():
            executor.shutdown()


@contextlib.contextmanager
def shutdown_watchdog() -> Iterator[None]:
    """Bound a teardown: if the block takes :data:`SHUTDOWN_WATCHDOG_S`, dump all stacks and
    exit 1.

    A teardown that hangs in native code (seen once in many runs, a plant that ignored
    SIGINT and SIGTERM after its run on a lossy two-host link) then says where it hung and
    ends, instead of waiting for SIGKILL.
    """
    faulthandler.dump_traceback_later(SHUTDOWN_WATCHDOG_S, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


class WithMessageInfo:
    """A subscription callback receiving ``(message, message_info)`` under every executor.

    rclpy gives a callback of two parameters the message info too; its Python executors call
    it with two arguments, but rclpy 7.1.6's ``EventsExecutor`` passes the pair as one tuple
    (and a plain two-parameter function then fails with ``SystemError: null argument to
    internal routine``). This adapter declares two parameters and accepts both calls.
    """

    __signature__ = inspect.Signature([
        inspect.Parameter('msg', inspect.Parameter.POSITIONAL_ONLY),
        inspect.Parameter('info', inspect.Parameter.POSITIONAL_ONLY)])

    def __init__(self, callback: Callable[[Any, dict[str, Any]], None]) -> None:
        self._callback = callback

    def __call__(self, *args: Any) -> None:
        msg, info = args if len(args) == 2 else args[0]
        self._callback(msg, info)


def defer_sigint() -> list[int]:
    """Make SIGINT stop the node between callbacks instead of raising ``KeyboardInterrupt``
    inside one; the signals seen before rclpy's handler is installed (a list to test).

    ``rclpy.init`` installs a handler that shuts the context down (the spin then ends with
    ``ExternalShutdownException`` between callbacks) and chains to the Python handler found.
    Python's default one raises ``KeyboardInterrupt`` at whatever bytecode runs: once in the
    middle of the recorder flushing a chunk, which was lost from the bag (52 samples). This
    handler only notes the signal. Call it in the main thread, before ``rclpy.init``.
    """
    seen: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    return seen


def main_for(factory: Callable[[], Node], args: list[str] | None = None, *,
             defer_interrupt: bool = False) -> int:
    """Jazzy-style ``main``: init, spin until Ctrl-C or shutdown, destroy, try_shutdown.

    The node is spun by rclpy's ``EventsExecutor`` (C++, Jazzy's experimental one), which
    costs a fraction of the ``SingleThreadedExecutor``'s Python work per callback; that
    overhead, besides DDS, bounds the lockstep rate (``bench``). Two limits of it in rclpy 7.1
    shape this: its ``spin()`` (an infinite wait) busy-loops and never fires timers, so it is
    spun with a finite timeout (:data:`SPIN_TIMEOUT_S`); and timers on a sim-time clock fire
    late and irregularly under it. No node has one: the plant's timers are steady, the
    realtime reference's is on the node clock without sim time, and in lockstep the reference
    is driven by ``/clock`` messages and the controller by its inputs, not by timers.

    A node that cannot be configured (a parameter of the wrong type, out of range or
    inconsistent with the others) prints why and returns 2 instead of a traceback; a node
    whose own thread failed (its ``failure`` says why; it shut the context down) returns 1.

    ``defer_interrupt`` (the recorder's): Ctrl-C stops the node between callbacks, never
    inside one (:func:`defer_sigint`). The other nodes keep Python's handler: the full
    teardown that follows a deferred Ctrl-C met a hang in rcl's node destruction in one of
    four runs of a restarted controller (a peer had been SIGKILLed), which the
    ``KeyboardInterrupt`` path, cutting that teardown short, did not.
    """
    interrupted = defer_sigint() if defer_interrupt else []
    try:
        rclpy.init(args=args)
    except Exception as exc:  # rcl reports a malformed --params-file here
        print(f'error: cannot initialise ROS 2: {exc}', file=sys.stderr)
        return 2
    node = None
    code = 0
    try:
        if interrupted:  # before rclpy's handler was there to shut the context down
            return 0
        node = factory()
        spin_until_shutdown(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigurationError as exc:
        print(f'error: {exc}', file=sys.stderr)
        code = 2
    except Exception:
        if rclpy.ok():
            raise
        # Ctrl-C while the node was being built: rclpy shut the context down under it.
    finally:
        with shutdown_watchdog():
            if node is not None:
                if getattr(node, 'failure', None):  # a node thread failed, shut the context
                    print(f'error: {node.failure}', file=sys.stderr)
                    code = 1
                node.destroy_node()
            rclpy.try_shutdown()
    return code


def overrides_from_mapping(values: Mapping[str, Any]) -> list[Parameter]:
    """rclpy ``Parameter`` overrides from plain values (empty lists left to the defaults)."""
    return [Parameter(name, value=value) for name, value in values.items()
            if not (isinstance(value, (list, tuple)) and len(value) == 0)]
