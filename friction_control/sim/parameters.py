"""Every parameter of the package, declared once: name, type, default, unit, range, mutability.

The same table drives the offline scenario loader (:mod:`friction_control.sim.scenario`) and the
ROS 2 nodes' ``declare_parameter`` calls (with ``ParameterDescriptor``\\ s built from it), so a
scenario file means the same thing to ``simulate`` and to ``ros2 run``. No ROS import here.

Sections follow the ROS 2 parameter-file layout: ``shared`` is ``/**`` (physics every node may
need), the others are node names.
"""
from __future__ import annotations

import math
import sys
import textwrap
from dataclasses import dataclass, replace
from typing import Any, Callable, Iterable, Mapping, Sequence

from friction_control.control.registered import BUILTIN_ENTRY_POINTS
from friction_control.sim.friction_values import friction_of

SECTIONS = ('shared', 'plant', 'controller', 'reference', 'recorder')
NODE_NAMES = ('plant', 'controller', 'reference', 'recorder')
BUILTIN_ESTIMATORS = tuple(line.partition('=')[0].strip() for line in BUILTIN_ENTRY_POINTS)
"""The package's own estimators (the choices of ``estimator`` in the reference)."""


@dataclass(frozen=True)
class Bound:
    """A bound on a parameter that follows from other parameters: a timeout no shorter than
    two sample periods, a force limit above the force that breaks the stage away.

    A single value's range cannot say this, so the bound is checked once every value is known
    (:func:`bound_errors`): by the scenario loader for ``simulate`` and ``run``, and by the
    nodes at start and on every ``set_parameters``. The nodes hold the ``shared`` section, so
    every bound is on a node's own parameter and what it depends on is shared. A nonzero
    subnormal double (5e-324) breaks every bound.

    :param limit: the bound from the values (shared and the parameter's section, by name);
        None where it does not apply (an amplitude of a reference that is not a sine).
    :param text: the bound in words for the reference and ``--help``, e.g.
        ``2 sample_period_s``.
    :param why: why the bound is what it is, for the refusal and the reference.
    :param upper: an upper bound (default: a lower one).
    :param strict: the value must be beyond the bound, not on it.
    :param zero: what 0 means where it is allowed besides the bound (``'disabled'``, ``'no
        limit'``), as 0 disables ros2_controllers' ``cmd_timeout``: only the values between 0
        and the bound are refused. Empty: 0 is held to the bound like any value.
    """

    limit: Callable[[Mapping[str, Any]], float | None]
    text: str
    why: str
    upper: bool = False
    strict: bool = False
    zero: str = ''

    @property
    def operator(self) -> str:
        """The comparison the value must pass against the bound: ``>=``, ``>``, ``<``..."""
        return ('<' if self.upper else '>') + ('' if self.strict else '=')

    def describe(self) -> str:
        """The rule as the reference shows it: ``0 (disabled) or >= 2 sample_period_s``."""
        zero = f'0 ({self.zero}) or ' if self.zero else ''
        return f'{zero}{self.operator} {self.text}'

    def violation(self, name: str, value: float, values: Mapping[str, Any]) -> str | None:
        """Why ``value`` of parameter ``name`` breaks the bound given ``values``, or None."""
        if self.zero and value == 0.0:
            return None
        if value != 0.0 and abs(value) < sys.float_info.min:
            return (f'{name}: {value!r} is a subnormal double (below {sys.float_info.min:.3g}): '
                    f'no quantity of a working loop is that small, and every product with it '
                    f'underflows to 0')
        limit = self.limit(values)
        if limit is None:
            return None
        held = {'<': value < limit, '<=': value <= limit, '>': value > limit,
                '>=': value >= limit}[self.operator]
        if held:
            return None
        return (f'{name}: must be {self.describe()} = {limit:.6g}, got {value!r}: '
                f'{self.why}')


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter.

    :param name: ROS parameter name (dots for groups).
    :param default: typed default; its Python type is the parameter type.
    :param description: what it means, with its SI unit.
    :param low: inclusive lower bound for numbers (None: unbounded).
    :param high: inclusive upper bound for numbers (None: unbounded).
    :param choices: allowed values for strings; for a list, a marker of its element type
        (``_STRING_LIST``, ``_INT_LIST``; none: numbers).
    :param read_only: True when changing it on a running node makes no sense
        (physical constants, topology, timing).
    :param bounds: bounds that follow from other parameters (:class:`Bound`).
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = True
    bounds: tuple[Bound, ...] = ()

    @property
    def kind(self) -> type:
        return type(self.default)

    @property
    def element(self) -> type | None:
        """The element type of a list parameter (None for scalars)."""
        if self.kind is not list:
            return None
        return {_STRING_LIST: str, _INT_LIST: int}.get(self.choices, float)

    def check(self, value: Any) -> Any:
        """Return ``value`` converted to the parameter's type, or raise ``ValueError`` saying why.

        An integer is accepted for a float parameter (YAML ``1``, ``-p g1:=2``, ``ros2 param
        set /controller g1 3`` all mean the float; the nodes convert it before rclpy checks
        the type), then checked as any value; booleans are never numbers.
        """
        kind = self.kind
        if kind is float:
            if isinstance(value, str) and is_subnormal_text(value):
                # rcl's YAML and -p parser reads a subnormal as a string (strtod's ERANGE)
                raise ValueError(f'{self.name}: {value} is a subnormal double (below '
                                 f'{sys.float_info.min:.3g}), which ROS reads as a string; no '
                                 f'quantity here is that small: use 0 or a normal number')
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f'{self.name}: expected a number, got {value!r}')
            value = _as_float(self.name, value)
            if not math.isfinite(value):
                raise ValueError(f'{self.name}: must be finite, got {value}')
        elif kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f'{self.name}: expected an integer, got {value!r}')
        elif kind is bool:
            if not isinstance(value, bool):
                raise ValueError(f'{self.name}: expected true or false, got {value!r}')
        elif kind is str:
            if not isinstance(value, str):
                raise ValueError(f'{self.name}: expected a string, got {value!r}')
            if self.choices and value not in self.choices:
                raise ValueError(f'{self.name}: must be one of {list(self.choices)}, '
                                 f'got {value!r}')
        elif kind is list:
            if not isinstance(value, (list, tuple)):
                raise ValueError(f'{self.name}: expected a list, got {value!r}')
            element = self.element
            if element is int:
                if any(isinstance(v, bool) or not isinstance(v, int) for v in value):
                    raise ValueError(f'{self.name}: expected a list of integers, got {value!r}')
                value = [int(v) for v in value]
                for v in value:
                    if self.low is not None and v < self.low:
                        raise ValueError(f'{self.name}: entries must be >= {self.low:g}, '
                                         f'got {v}')
            elif element is float:
                if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
                    raise ValueError(f'{self.name}: expected a list of numbers, got {value!r}')
                value = [_as_float(self.name, v) for v in value]
                if any(not math.isfinite(v) for v in value):
                    raise ValueError(f'{self.name}: entries must be finite')
            else:
                if any(not isinstance(v, str) for v in value):
                    raise ValueError(f'{self.name}: expected a list of strings, got {value!r}')
                value = list(value)
            return value
        if kind in (int, float):
            if self.low is not None and value < self.low:
                raise ValueError(f'{self.name}: must be >= {self.low}, got {value}')
            if self.high is not None and value > self.high:
                raise ValueError(f'{self.name}: must be <= {self.high}, got {value}')
        return value

    def bound_error(self, value: Any, values: Mapping[str, Any]) -> str | None:
        """The first of :attr:`bounds` that ``value`` breaks, given the other values, or
        None."""
        for bound in self.bounds:
            reason = bound.violation(self.name, value, values)
            if reason is not None:
                return reason
        return None


def is_subnormal_text(text: str) -> bool:
    """Whether ``text`` spells a nonzero subnormal double (``5e-324``)."""
    try:
        value = float(text)
    except ValueError:
        return False
    return value != 0.0 and abs(value) < sys.float_info.min


def _as_float(name: str, value: int | float) -> float:
    """``value`` as a float; an integer too large for one is a ``ValueError``, not a crash."""
    try:
        return float(value)
    except OverflowError:
        raise ValueError(f'{name}: an integer of {len(str(abs(value)))} digits is too large '
                         f'for a double') from None


def _p(*args: Any, **kwargs: Any) -> ParameterSpec:
    return ParameterSpec(*args, **kwargs)


def _periods(n: int) -> Callable[[Mapping[str, Any]], float]:
    """The bound ``n sample_period_s``."""
    return lambda values: n * values['sample_period_s']


def _breakaway_force(values: Mapping[str, Any]) -> float | None:
    """phi(0) (beta1 + beta2): the largest force sticking holds at the spring's rest position,
    from the scenario's friction model (None where the shared values build none)."""
    shared = defaults('shared')
    shared.update({n: v for n, v in values.items() if n in shared})
    try:
        return friction_of(shared).static_limit(0.0)
    except ValueError:
        return None


def _if_sine(limit: Callable[[Mapping[str, Any]], float]
             ) -> Callable[[Mapping[str, Any]], float | None]:
    """``limit`` for a sine reference; None (no bound) for the other shapes."""
    return lambda values: limit(values) if values.get('shape', 'sine') == 'sine' else None


TWO_PERIODS_WHY = ('a timeout of one period or less fires between two samples that come on '
                   'time, one period apart, as soon as one is late at all; two periods '
                   'tolerate one late or lost message')
"""Why a timeout of the loop (commands, references) lasts at least two sample periods."""
BREAKAWAY_WHY = ('a limit at or below the force that sticking holds at rest can never break '
                 'the stage away from its rest position')
"""Why a force limit exceeds the breakaway force."""


def _force_limit_bound() -> Bound:
    return Bound(_breakaway_force, 'phi(0) (friction.beta1_n + friction.beta2_n)',
                 BREAKAWAY_WHY, strict=True, zero='no limit')


def _two_periods() -> Bound:
    return Bound(_periods(2), '2 sample_period_s', TWO_PERIODS_WHY, zero='disabled')


_STRING_LIST = ('str',)  # marker in ``choices`` for a string-array parameter
_INT_LIST = ('int',)  # marker in ``choices`` for an integer-array parameter


def _cpu_affinity() -> ParameterSpec:
    """Every node's own ``cpu_affinity`` (per node, not ``/**``: placement differs by node)."""
    return _p('cpu_affinity', [], "CPUs (Linux numbers) this node's process and all its "
              "threads, DDS ones included, may run on, like ros2_control's cpu_affinity; "
              'empty: any (run --pin sets it, see the README)', 0, None, choices=_INT_LIST)


def _realtime_setup(thread: str) -> tuple[ParameterSpec, ParameterSpec]:
    """The real-time setup of the plant and the controller; ``thread`` says which thread
    ``realtime_priority`` puts under SCHED_FIFO."""
    return (
        _p('realtime_priority', 0, 'SCHED_FIFO priority (as pendulum_control runs its loop) '
           f'of {thread}; 0: normal scheduling. Needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO '
           '(ulimit -r) at least this; else the node does not start and says why', 0, 98),
        _p('lock_memory', False, "Lock the process's memory in RAM (mlockall of current and "
           'future pages, after pre-faulting 8 MB of heap), so that the loop takes no page '
           'faults; every thread stack becomes resident (8 MB each). Needs root, CAP_IPC_LOCK '
           "or an RLIMIT_MEMLOCK (ulimit -l) above the process's size; else the node does not "
           'start and says why'))


SPECS: dict[str, tuple[ParameterSpec, ...]] = {
    'shared': (
        _p('sample_period_s', 0.01, 'Sampling period Delta of encoder and controller (s)',
           1e-4, 1.0),
        _p('duration_s', 60.0, 'Length of the scenario (s); the plant stops stepping after it',
           0.0, 1e6),
        _p('timing_mode', 'lockstep', 'lockstep: the plant owns time and waits for each '
           'command (deterministic); realtime: wall-clock sampling',
           choices=('lockstep', 'realtime')),
        _p('mass_kg', 1.0, 'Moving mass m (kg)', 1e-9, 1e9),
        _p('alpha_n_per_m', 1.0, 'Spring constant alpha (N/m)', 0.0, 1e9),
        _p('friction.beta1_n', 1.0, 'Coulomb friction beta1 (N), eq. 2a', 0.0, 1e9),
        _p('friction.beta2_n', 0.0, 'Stribeck friction beta2 (N), eq. 2b', 0.0, 1e9),
        _p('friction.mu_s_per_m', 1.0, 'Stribeck slip constant mu (s/m), eq. 2b', 0.0, 1e9),
        _p('friction.beta3_n_s_per_m', 0.0, 'Viscous friction beta3 (N s/m), eq. 2c',
           0.0, 1e9),
        _p('normal_load.shape', 'constant', 'Normal-load shape phi(x): constant, linear '
           '(eq. 4, 1 + k x cut at x <= -1/k) or table (piecewise linear)',
           choices=('constant', 'linear', 'table')),
        _p('normal_load.value', 1.0, 'phi for the constant shape (dimensionless)', 0.0, 1e9),
        _p('normal_load.k_per_m', 1.5, 'Slope k of the linear shape (1/m), eq. 4', -1e9, 1e9),
        _p('normal_load.table_x_m', [], 'Positions of the table shape (m), increasing'),
        _p('normal_load.table_values', [], 'phi at those positions (dimensionless, >= 0)'),
        _p('measure_velocity', True, 'Whether the stage has a velocity sensor '
           '(full-state variant) besides the position encoder'),
        _p('exit_at_end', True, 'Exit (code 0) once the scenario has ended and every reader '
           'acknowledged what the node published (at most 5 s): the plant when its last '
           'sample is answered (at most lockstep_timeout_s later), the controller when it '
           'answered it, the reference when no more reference is needed; the controller and '
           'reference also when the plant has been gone from the graph for 5 s. false: stay '
           'up until Ctrl-C (real hardware, where nothing ends)'),
        _p('joint_name', 'stage', 'Name of the stage joint in every JointState, '
           'JointTrajectory and command; the controller picks it out of a multi-joint '
           "JointState (a joint_state_broadcaster's /joint_states) and ignores the others"),
        _p('command_interface', 'joint_state', 'Type of /force_command: joint_state (the '
           'stamped JointState effort, by joint name) or float64_multi_array (std_msgs/'
           "Float64MultiArray, ros2_control's JointGroupEffortController input; no stamp: "
           'the plant takes it as the answer to its newest sample). The controller publishes '
           'it, the plant and run read it', choices=('joint_state', 'float64_multi_array')),
        _p('command_joints', [], 'float64_multi_array: the joints of the array, as the '
           "JointGroupEffortController's joints parameter lists them; the force goes to "
           "joint_name's entry, zeros elsewhere; empty: a one-entry array",
           choices=_STRING_LIST),
    ),
    'plant': (
        _cpu_affinity(),
        *_realtime_setup('the threads that run the loop: in realtime the sampler thread, '
                         'and the executor thread one below it (they share the GIL), in '
                         'lockstep the executor thread; DDS threads keep normal priority'),
        _p('initial_position_m', 0.0, 'Initial position x(0) (m)', -1e9, 1e9),
        _p('initial_velocity_m_s', 0.0, "Initial velocity x'(0) (m/s)", -1e9, 1e9),
        _p('friction_dynamics', 'static', "The plant's friction: static, the law of friction.* "
           'and normal_load.* (eqs. 2-4) with exact stick-slip; lugre, LuGre friction with '
           'bristle deflection z (Canudas de Wit et al. 1995, docs/lugre.md) whose steady '
           'sliding is that law (Fc = beta1 > 0, Fs = beta1 + beta2, vs = 1/mu, sigma2 = '
           "beta3), under the same phi(x). The controller's model stays the static law",
           choices=('static', 'lugre')),
        _p('lugre.sigma0_n_per_m', 1e5, 'LuGre bristle stiffness sigma0 (N/m): the pre-sliding '
           'spring, the slope of force against displacement before break-away', 1e-3, 1e12),
        _p('lugre.sigma1_n_s_per_m', 316.22776601683796, 'LuGre bristle damping sigma1 '
           '(N s/m); the default, sqrt(sigma0 m) at 1e5 N/m and 1 kg, damps the pre-sliding '
           'oscillation to a damping ratio of 0.5', 0.0, 1e9),
        _p('lugre.stribeck_exponent', 1.0, 'LuGre: delta of g(v) = Fc + (Fs - Fc) exp(-|v '
           'mu|^delta); 1, eq. 2b, makes its steady sliding the static law; 2 is the 1995 '
           "paper's Gaussian Stribeck curve, vs = 1/mu", 1.0, 10.0),
        _p('external_force.sine_amplitude_n', 0.0, 'Amplitude A of tau1 = A sin(Omega t) (N)',
           -1e9, 1e9),
        _p('external_force.sine_frequency_rad_s', 0.0, 'Frequency Omega of the sine (rad/s)',
           0.0, 1e9),
        _p('external_force.sine_phase_rad', 0.0, 'Phase of the sine (rad)', -1e3, 1e3),
        _p('external_force.noise_std_n', 0.0, 'Standard deviation of the band-limited random '
           'force (N); 0 for none', 0.0, 1e9),
        _p('external_force.noise_cutoff_rad_s', 10.0, 'Bandwidth of the random force (rad/s)',
           1e-6, 1e6),
        _p('external_force.noise_seed', 0, 'Seed of the random force', 0, 2 ** 31 - 1),
        _p('external_force.profile_times_s', [], 'Times of a load profile (s), increasing'),
        _p('external_force.profile_values_n', [], 'Load profile values (N) at those times'),
        _p('external_force.profile_hold', False, 'Hold each profile value until the next '
           'time (steps) instead of interpolating linearly'),
        _p('encoder.counts_per_m', 0.0, 'Encoder resolution (counts/m); 0 for ideal',
           0.0, 1e12),
        _p('encoder.position_noise_m', 0.0, 'Std of additive position noise (m)', 0.0, 1e3),
        _p('encoder.velocity_noise_m_s', 0.0, 'Std of additive velocity noise (m/s)',
           0.0, 1e3),
        _p('encoder.seed', 0, 'Seed of the encoder noise', 0, 2 ** 31 - 1),
        _p('extra_joints', [], 'Other joints published on /encoder after joint_name, with '
           'zero position, velocity and effort, as a joint_state_broadcaster publishes every '
           'joint of a machine (for tests of the controller)', choices=_STRING_LIST),
        _p('actuator_limit_n', 0.0, 'Force the actuator can deliver (N); 0 for unlimited; '
           'else more than the breakaway force phi(0) (beta1 + beta2), or the stage could '
           'never leave its rest position', 0.0, 1e9, bounds=(_force_limit_bound(),)),
        _p('max_command_n', 1e6, 'Commands larger than this in magnitude (N) are implausible: '
           'dropped and counted like malformed ones, never integrated (the actuator limit '
           'saturates plausible ones)', 1e-6, 1e12, read_only=False),
        _p('command_timeout_s', 0.5, 'Drop the force to zero when no command arrived for this '
           'long (s, sim time); 0 disables; else at least two sample periods (commands come '
           'one period apart)', 0.0, 1e3, read_only=False, bounds=(_two_periods(),)),
        _p('lockstep_timeout_s', 2.0, 'Lockstep: wall-clock wait for the command answering a '
           'sample before continuing with the last one (s)', 1e-3, 1e3, read_only=False),
        _p('startup_timeout_s', 30.0, 'Wall-clock wait, in both timing modes, for the '
           'controller, the reference and wait_for_recorders readers to be discovered before '
           'stepping anyway (s)', 0.0, 1e4),
        _p('startup_grace_s', 1.0, 'Wall-clock wait before sample 0 once everything '
           'startup_timeout_s waits for holds (it starts again whenever something is missing '
           'again): the readers match the publishers of the plant on their side within it. The '
           'plant sees only its own side of a match; raise it for a recorder that subscribed '
           'beside the pipeline (ros2 bag record started by hand) on a loaded machine (s)',
           0.0, 60.0),
        _p('wakeup_spin_s', 0.0, 'Realtime: the sampler sleeps until this long before each '
           'sample time, then polls the clock until it comes (holding the GIL), so that its '
           'wake-up waits neither for the OS timer nor for the executor thread; costs this '
           'much of one core per period. At most half of sample_period_s; 0: sleep the whole '
           'way (s)', 0.0, 0.05),
        _p('wait_for_recorders', 0, 'Before sample 0, also wait (up to startup_timeout_s) '
           'for this many recording readers (subscribers of /plant/ground_truth other than '
           "the controller: the recorder, ros2 bag record, run's collector) to be subscribed "
           'to every topic of the run and matched, so that none misses a first message (the '
           'publishers are volatile: they keep no history for late readers)',
           0, 100),
    ),
    'controller': (
        _cpu_affinity(),
        *_realtime_setup('the executor thread, which runs every callback (the thread that '
                         'builds the node: under ros2 run the main thread)'),
        _p('autostart', True, "Configure and activate at start, as Nav2's servers do; false: "
           'a managed node that waits unconfigured for a lifecycle manager (ros2 lifecycle '
           'set /controller configure, then activate)'),
        _p('law', 'force_balance', 'force_balance: eqs. 9-10; ideal: eq. 6 (oracle baseline, '
           'reads ground truth); pd: no friction compensation; none: open loop, tau2 = 0',
           choices=('force_balance', 'ideal', 'pd', 'none')),
        _p('variant', 'full_state', 'full_state: velocity measured, acceleration from its '
           'difference; position_only: second difference of position',
           choices=('full_state', 'position_only')),
        _p('balance', 'applied', "The force balance of eq. 10: applied (the package's: the "
           'force actually applied over the differencing window and the window mean of the '
           'position, exact for cubic motion); literal (eq. 10 as printed: alpha '
           'times the sampled position x_k and the force held up to t_k, off by about alpha v '
           'Delta / 2, alpha v Delta from positions only); paper (applied, then eq. 11 '
           'averaging)',
           choices=('applied', 'literal', 'paper')),
        _p('model_mass_kg', 0.0, 'Nominal mass m_hat (kg) the force_balance and pd laws and '
           "every estimator assume; 0: the plant's mass_kg (a perfect model). The ideal law, "
           "an oracle, always uses the plant's", 0.0, 1e9),
        _p('model_alpha_n_per_m', -1.0, 'Nominal spring constant alpha_hat (N/m) they assume; '
           "negative: the plant's alpha_n_per_m (0 is a model without a spring)", -1.0, 1e9),
        _p('shadow', False, 'Shadow mode: estimate and publish /controller/state from the '
           "samples and the forces actually applied (the sample's effort, else the newest "
           '/force_command of the controller in charge), commanding nothing: beside the '
           'controller in charge under a name and state topic of its own (-r __node:=shadow '
           '-r /controller/state:=/shadow/state), or under ros2 bag play --clock; the replay '
           'command computes the same offline'),
        _p('hold_prediction', False, 'Evaluate the tracking law at the centre of the hold '
           'interval [t_k, t_k + Delta]: state and reference predicted by Delta/2, psi as its '
           'mean over the interval (removes the half-sample lag of the zero-order hold)'),
        # No lower bound in the descriptor: g <= 0 is rejected by the core's stability check,
        # whose message says why (rclpy's range check would only say "out of range").
        _p('g1', 2.0, 'Tracking gain g1 (1/s), at least 1e-3: the error dynamics '
           's^2 + g1 s + g2 are stable only for g1, g2 > 0, and below 1e-3 the error would '
           'decay over hours, no feedback in practice', 1e-3, 1e6, read_only=False),
        _p('g2', 1.0, 'Tracking gain g2 (1/s^2), at least 1e-6 (see g1: g2 = 1e-6 pulls a '
           'position error back with a 1000 s natural period)', 1e-6, 1e9, read_only=False),
        _p('force_limit_n', 0.0, 'Saturation of the commanded force (N); 0 for none; else '
           'more than the breakaway force phi(0) (beta1 + beta2), or the controller could '
           'never move the stage from rest', 0.0, 1e9, read_only=False,
           bounds=(_force_limit_bound(),)),
        _p('reference_timeout_s', 0.5, 'Realtime: hold the last reference with zero velocity '
           'and acceleration when none arrived for this long (s); 0 disables (never held); '
           'else at least two sample periods (a reference is needed at every sample)',
           0.0, 1e3, read_only=False, bounds=(_two_periods(),)),
        _p('max_sample_gap_s', 0.1, 'Re-initialise the estimator when samples are further '
           'apart than this (s)', 1e-4, 1e3, read_only=False),
        _p('max_sample_delay_s', 0.5, 'Realtime: a sample reaching the controller this much '
           'later, for its stamp, than the last answered one did was held up in a backlog (the '
           'controller or its link stalled, and its reader then delivers seconds of queued '
           'samples at once): it is dropped unanswered and counted, since the plant would '
           'apply its answer, a force for a past state, at once; the estimator then restarts '
           'from the first sample in time, as a restarted controller does (s). 0 disables; '
           "else at least two sample periods. The default is the plant's default "
           'command_timeout_s: by then the plant has zeroed the force for want of commands',
           0.0, 1e3, read_only=False, bounds=(_two_periods(),)),
        _p('future_stamp_tolerance_s', 0.5, 'Realtime: samples and references stamped later '
           "than this node's clock plus this are rejected and counted (s): one stamp from the "
           'future would otherwise become the newest and make every real one look old '
           '(lockstep: later than two periods past the newest sample). At least one sample '
           'period, which bounds what an accepted stamp from the future can cost to one '
           'sample', 0.0, 1e3, read_only=False,
           bounds=(Bound(_periods(1), 'sample_period_s',
                         'a stamp from the future accepted within one period costs at most '
                         'the one sample stamped before it; a smaller tolerance saves nothing '
                         "and refuses every sample of a plant whose clock leads this node's "
                         'by that little'),)),
        _p('estimator', 'force_balance', 'Disturbance estimator of the force_balance law: '
           "force_balance (the paper's, eq. 10, with balance and variant); eso (extended "
           'state observer on position, poles at -eso.bandwidth_rad_s); dob (balance plus '
           'low-pass Q filter); predictive (balance extrapolated over the hold interval); '
           'model_residual (friction model model.* plus a predicted residual); kalman '
           "(Kalman filter on position, psi''' white, jumps of twice model.*'s static limit "
           'at planned reversals; use with hold_prediction); or an estimator another package '
           'registers (docs/estimators.md), by its name or its module',
           choices=BUILTIN_ESTIMATORS),
        _p('eso.bandwidth_rad_s', 300.0, 'ESO bandwidth omega_o (rad/s): every observer pole '
           'at -omega_o, discretised as exp(-omega_o Delta)', 1e-3, 1e6),
        _p('eso.disturbance_order', 2, 'ESO disturbance model: 1 constant psi, 2 ramp (also '
           'estimates dpsi/dt and outputs the hold-interval mean)', 1, 2),
        _p('dob.q_pole', 0.5, 'DOB: z-plane pole a of each Q stage (1 - a)/(1 - a z^-1) '
           "(dimensionless; cutoff -ln(a)/Delta rad/s); 0.5 with order 1 is the paper's "
           'eq. 11, 0 the dead-beat balance', 0.0, 0.999),
        _p('dob.q_order', 1, 'DOB: number of first-order Q stages', 1, 8),
        _p('predictive.pole', 0.5, 'Predictive: z-plane pole of the level-and-trend tracker '
           '(dimensionless; 0 dead-beat extrapolation, larger filters noise)', 0.0, 0.999),
        _p('predictive.guard', 'impulse', 'Predictive: at a window with a velocity reversal '
           'or rest, impulse (freeze the trend, repay the missed impulse), reset (drop the '
           'trend) or none (extrapolate through)', choices=('impulse', 'reset', 'none')),
        _p('predictive.guard_speed_m_s', 0.0, 'Predictive: speed at or below which the stage '
           'counts as reversing or at rest (m/s); above the velocity noise', 0.0, 1e3),
        _p('model.beta1_n', 0.0, 'Friction model of model_residual and of the kalman jumps: '
           'Coulomb friction (N), e.g. identified', 0.0, 1e9),
        _p('model.beta2_n', 0.0, 'Friction model: Stribeck friction (N)', 0.0, 1e9),
        _p('model.mu_s_per_m', 1.0, 'Friction model: Stribeck slip constant (s/m)',
           0.0, 1e9),
        _p('model.beta3_n_s_per_m', 0.0, 'Friction model: viscous friction (N s/m)',
           0.0, 1e9),
        _p('model.load_k_per_m', 0.0, 'Friction model: normal load, phi = 1 + k x cut at 0 '
           '(1/m); 0 for a constant phi = 1', -1e9, 1e9),
        _p('model.pole', 0.0, 'Model-residual: z-plane pole of the residual tracker '
           '(dimensionless)', 0.0, 0.999),
        _p('model.rest_speed_m_s', 0.0, 'Model-residual: speed at or below which the stage '
           'counts as at rest (m/s); above the velocity noise', 0.0, 1e3),
        _p('kalman.process_noise', 1e3, "Kalman: spectral density q of psi''' (N^2 s^-5), "
           'the one tuning of the filter; its bandwidth follows from q, the encoder and '
           'Delta', 1e-9, 1e15),
        _p('kalman.position_noise_m', 1e-7, "Kalman: standard deviation of the encoder's "
           'position noise the filter assumes (m); the default stands for an ideal encoder '
           '(compare takes the plant encoder when this is left at its default)', 1e-12, 1.0),
        _p('kalman.counts_per_m', 0.0, 'Kalman: encoder resolution the filter assumes '
           '(counts/m), quantisation counted as noise of variance 1/(12 counts^2); 0 for '
           'none (compare takes the plant encoder when this is 0)', 0.0, 1e12),
    ),
    'reference': (
        _cpu_affinity(),
        _p('shape', 'sine', 'Reference y(t): sine (offset + B sin(Omega_bar t + phase)), '
           'constant (offset) or point_to_point (quintic moves through waypoints)',
           choices=('sine', 'constant', 'point_to_point')),
        _p('amplitude_m', 1.0, 'Amplitude B of the sine reference (m), positive: a sine of '
           'zero amplitude is the constant shape, a negative one the sine of phase_rad + pi',
           0.0, 1e6, read_only=False,
           bounds=(Bound(_if_sine(lambda values: 0.0), '0',
                         'a sine of zero amplitude is the constant shape (shape: constant); '
                         'a negative amplitude is the sine of phase_rad + pi', strict=True),)),
        _p('frequency_rad_s', 1.0, 'Frequency Omega_bar of the sine reference (rad/s), '
           'positive and below the Nyquist frequency pi / sample_period_s', 0.0, 1e6,
           read_only=False,
           bounds=(Bound(_if_sine(lambda values: 0.0), '0',
                         'a sine of zero frequency is a constant (shape: constant)',
                         strict=True),
                   Bound(_if_sine(lambda values: math.pi / values['sample_period_s']),
                         'pi / sample_period_s',
                         'the Nyquist frequency of the sampling: a faster sine aliases, the '
                         'sampled controller cannot follow it', upper=True, strict=True))),
        _p('phase_rad', 0.0, 'Phase of the sine reference (rad)', -1e3, 1e3),
        _p('offset_m', 0.0, 'Offset of the sine, or the constant set point (m)', -1e6, 1e6,
           read_only=False),
        _p('waypoint_times_s', [], 'Point-to-point: times of the waypoints (s), increasing'),
        _p('waypoint_positions_m', [], 'Point-to-point: positions of the waypoints (m)'),
        _p('publish_rate_hz', 100.0, 'Realtime: rate of the reference topic (Hz)', 0.1, 1e4),
    ),
    'recorder': (
        _cpu_affinity(),
        _p('output', '', 'Bag to write: a path ending in .mcap is a bare MCAP file, any other '
           'path a bag directory with <name>_0.mcap and metadata.yaml; empty: '
           'friction_control_<date-time> in the working directory'),
        _p('topics', ['/clock', '/encoder', '/force_command', '/reference',
                      '/plant/ground_truth', '/controller/state', '/diagnostics'],
           'Topics to record; one whose type is not known yet is recorded once a publisher '
           'shows its type', choices=_STRING_LIST),
        _p('compression', 'none', 'MCAP chunk compression', choices=('none', 'zstd')),
        _p('flush_period_s', 1.0, 'Longest time (steady clock, s) recorded data stays in the '
           'process: a recorder killed with SIGKILL loses at most this much', 0.01, 60.0),
        _p('exit_when_publishers_leave', True, 'Finish the bag and exit (code 0) once every '
           'publisher of the recorded topics has left the graph, after at least one message '
           'and 1 s with nothing new (the nodes exit at the end of a scenario); false: record '
           'until Ctrl-C, as ros2 bag record does'),
    ),
}

BUILTIN_SPECS = dict(SPECS)
"""The package's own parameters: the reference (docs/parameters.md) shows these."""
PLUGIN_PARAMETERS: dict[str, str] = {}
"""The parameters registered estimators declare, by full name (``<estimator>.<name>``): the
estimator's name."""


def _plugin_spec(estimator: str, declared: Any, taken: set[str]) -> ParameterSpec:
    """A registered estimator's parameter as the table holds it: ``<estimator>.<name>``."""
    if not isinstance(declared, ParameterSpec):
        raise TypeError(f'a {type(declared).__name__}, not a '
                        f'friction_control.sim.parameters.ParameterSpec')
    if not declared.name or declared.name.startswith('.'):
        raise ValueError(f'a parameter without a name: {declared!r}')
    full = replace(declared, name=f'{estimator}.{declared.name}')
    if full.name in taken:
        raise ValueError(f'{full.name} is declared twice')
    if full.bounds:
        raise ValueError(f"{full.name}: bounds on other parameters are the package's own")
    full.check(full.default)
    return full


def _with_estimators(table: dict[str, tuple[ParameterSpec, ...]]
                     ) -> dict[str, tuple[ParameterSpec, ...]]:
    """``table`` with the registered estimators: ``estimator`` takes every registered name,
    and each estimator that is not a built-in adds its own parameters to ``controller``. An
    estimator whose declarations are not parameters of the table is set aside as broken."""
    from friction_control.control.plugins import registry
    found = registry()
    taken = {s.name for specs in table.values() for s in specs}
    controller = list(table['controller'])
    for name in found.external:
        try:
            own = [_plugin_spec(name, p, taken) for p in found.plugins[name].parameters]
        except (TypeError, ValueError) as exc:
            found.broken[name] = f'{found.origins.pop(name)}: its parameters: {exc}'
            del found.plugins[name]
            continue
        for s in own:
            taken.add(s.name)
            PLUGIN_PARAMETERS[s.name] = name
        controller += own
    choices = tuple(found.names) + tuple(
        origin.split(':')[0] for n, origin in found.origins.items() if n in found.external)
    controller = [replace(s, choices=choices) if s.name == 'estimator' else s
                  for s in controller]
    return {**table, 'controller': tuple(controller)}


SPECS = _with_estimators(SPECS)


def spec(section: str, name: str) -> ParameterSpec:
    """Look a parameter up by section and name."""
    for s in SPECS[section]:
        if s.name == name:
            return s
    raise KeyError(f'{section}: no parameter {name!r}')


def defaults(section: str) -> dict[str, Any]:
    """The section's parameters at their defaults."""
    return {s.name: (list(s.default) if isinstance(s.default, list) else s.default)
            for s in SPECS[section]}


SECTION_TITLES = {'shared': '`/**` (shared physics and timing; every node reads what it needs)',
                  'plant': '`plant`', 'controller': '`controller`', 'reference': '`reference`',
                  'recorder': '`recorder`'}
"""How the reference (Markdown) and a node's ``--help`` (without the backticks) title each
section."""


def type_name(s: ParameterSpec) -> str:
    """The ROS type of a parameter as ``ros2 param describe`` words it: double, integer[], ..."""
    names = {float: 'double', int: 'integer', bool: 'bool', str: 'string'}
    return f'{names[s.element]}[]' if s.kind is list else names[s.kind]


def allowed_values(s: ParameterSpec) -> str:
    """A parameter's range or choices as text ('' when anything of its type goes), with
    its :class:`Bound`\\ s (``[0, 1000]; 0 (disabled) or >= 2 sample_period_s``)."""
    if s.choices and s.kind is not list:
        return ', '.join(s.choices)
    if s.kind is list and s.low is not None:
        return f'entries >= {s.low:g}'
    if s.low is not None or s.high is not None:
        low = '-inf' if s.low is None else f'{s.low:g}'
        high = 'inf' if s.high is None else f'{s.high:g}'
        return '; '.join([f'[{low}, {high}]'] + [b.describe() for b in s.bounds])
    return ''


def bound_errors(specs: Iterable[ParameterSpec], values: Mapping[str, Any]) -> list[str]:
    """Every :class:`Bound` of ``specs`` that ``values`` (by name: the shared section and
    theirs, each value already checked alone) break, as refusals naming the parameter."""
    errors = []
    for s in specs:
        if s.bounds and s.name in values:
            reason = s.bound_error(values[s.name], values)
            if reason is not None:
                errors.append(reason)
    return errors


def default_text(s: ParameterSpec) -> str:
    """A parameter's default as the reference shows it (strings quoted)."""
    return repr(s.default) if not isinstance(s.default, str) else f"'{s.default}'"


def markdown_table() -> str:
    """Every parameter as a Markdown table per section (the reference in docs/parameters.md)."""
    out: list[str] = []
    for section in SECTIONS:
        out.append(f'## {SECTION_TITLES[section]}\n')
        out.append('| name | type | default | range / choices | live | description |')
        out.append('|---|---|---|---|---|---|')
        for s in BUILTIN_SPECS[section]:
            live = '' if s.read_only else 'yes'
            out.append(f'| `{s.name}` | {type_name(s)} | `{default_text(s)}` | '
                       f'{allowed_values(s)} | {live} | {s.description} |')
        out.append('')
    return '\n'.join(out)


def parameter_help(sections: Sequence[str], width: int = 79) -> str:
    """The parameters of ``sections`` as plain text for a node's ``--help``.

    Per parameter one line of name, type, default, range or choices and ``live`` (changeable
    while running), then its description, which holds the unit, wrapped to ``width``.
    """
    out: list[str] = []
    for section in sections:
        out.append(f'{SECTION_TITLES[section].replace("`", "")}:')
        for s in SPECS[section]:
            line = f'  {s.name}: {type_name(s)} = {default_text(s)}'
            if s.choices and s.kind is not list:
                line += f', one of {" | ".join(s.choices)}'
            elif allowed_values(s):
                line += f', {"in " if s.kind is not list else ""}{allowed_values(s)}'
            out.extend(textwrap.wrap(line + ('' if s.read_only else ', live'), width,
                                     subsequent_indent=' ' * 6, break_long_words=False))
            out.extend(textwrap.wrap(s.description, width, initial_indent=' ' * 6,
                                     subsequent_indent=' ' * 6))
        out.append('')
    return '\n'.join(out).rstrip('\n')


DOCS_PAGE = 'docs/parameters.md'
"""The page holding the generated reference, relative to the repository root."""
TABLE_BEGIN = '<!-- parameters:begin -->'
TABLE_END = '<!-- parameters:end -->'


def page_with_table(page: str) -> str:
    """``page`` with the text between the parameter markers replaced by the current table.

    The reference is generated, never edited by hand, so that the docs cannot drift from the
    table the code reads; test/test_docs.py checks that the page is current.
    """
    head, rest = page.split(TABLE_BEGIN, 1)
    _, tail = rest.split(TABLE_END, 1)
    return f'{head}{TABLE_BEGIN}\n{markdown_table()}{TABLE_END}{tail}'


if __name__ == '__main__':
    # From the repository root: --update-docs rewrites the table in DOCS_PAGE; no argument
    # prints the table.
    if sys.argv[1:] == ['--update-docs']:
        with open(DOCS_PAGE) as f:
            text = f.read()
        with open(DOCS_PAGE, 'w') as f:
            f.write(page_with_table(text))
    else:
        print(markdown_table())
