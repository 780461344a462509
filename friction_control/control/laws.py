"""Control laws and the force-balance friction estimator (paper eqs. 6, 9, 10, 11).

Conventions (derived, not copied; the paper sets m = 1):

* plant ``m a = -alpha x + psi + tau2`` with ``psi = tau1 - F`` (eq. 7b times m);
* tracking law ``v = y'' - g1 (x2 - y') - g2 (x1 - y)`` and command
  ``tau2 = m v + alpha x1 - psi_hat``. With ``psi_hat = psi`` the error ``z = (x1 - y, x2 - y')``
  obeys ``z' = M z`` with ``M = [[0, 1], [-g2, -g1]]``, stable for g1, g2 > 0. The law as
  printed in the paper, ``v = y'' + g1 (x2 - y') + g2 (x1 - y)``, gives ``M = [[0, 1], [g2, g1]]``,
  which has an eigenvalue with positive real part for every g1, g2 > 0 (trace g1 > 0): its
  own matrix M and its eigenvalues {-1, -1} for g1 = 2, g2 = 1 only match the minus signs.
* force balance (eq. 10): over a differencing window, ``m a_bar + alpha x_bar - tau2_bar``
  equals the window mean of ``psi`` exactly, when ``a_bar`` is the finite-difference
  acceleration, ``tau2_bar`` the force actually applied over that window (weighted as the
  difference weights it), and ``x_bar`` the window mean of the position. That is the default
  balance (``'applied'``): a dead-beat estimate of psi, one sample late.
* the paper's reading (``'paper'``): eq. (10) with ``a_k`` read as the acceleration just
  *after* the new estimate takes effect, ``a(t_k+) = a(t_k-) - (psi_hat_k - psi_hat_{k-1})/m``.
  Solving eq. (10) for ``psi_hat_k`` then gives eq. (11) with its sign corrected,
  ``psi_hat_k = (psi_k + psi_hat_{k-1}) / 2`` (the printed ``0.5 psi_hat_{k-1} - 0.5 psi_k``
  would estimate ``-psi`` in steady state), a first-order filter with pole 0.5 on top of the
  dead-beat estimate.
* the command is held over ``[t_k, t_k + Delta]`` (zero-order hold), so a command computed for
  ``t_k`` lags the continuous law by half a sample. ``hold_prediction`` evaluates the law at
  the interval's centre instead: state and reference predicted by ``Delta / 2``, ``psi`` as
  its mean over the interval (:class:`HoldPredictor`), which removes that lag from every term
  (the spring, the reference feed-forward and the feedback, not only ``psi``).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple, Protocol

from friction_control.physics.encoder import Measurement
from friction_control.physics.forces import ExternalForce
from friction_control.physics.friction import FrictionModel
from friction_control.physics.reference import ReferenceSample

BALANCES = ('applied', 'paper')
VARIANTS = ('full_state', 'position_only')


@dataclass(frozen=True)
class TrackingGains:
    """Gains of the linear tracking law; the error dynamics have poles of s^2 + g1 s + g2."""

    g1: float = 2.0
    g2: float = 1.0

    def __post_init__(self) -> None:
        for name, value in (('g1', self.g1), ('g2', self.g2)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(
                    f'{name} must be finite and > 0 (the error matrix M = [[0, 1], '
                    f'[-g2, -g1]] is Hurwitz only for g1 > 0 and g2 > 0), got {value}')


def tracking_law(ref: ReferenceSample, x1: float, x2: float, gains: TrackingGains) -> float:
    """Desired acceleration ``v = y'' - g1 (x2 - y') - g2 (x1 - y)`` (stable sign convention)."""
    return desired_acceleration(ref.y, ref.yd, ref.ydd, x1, x2, gains.g1, gains.g2)


# The numeric steps of the paper's controller as plain functions of floats: the classes below
# run them as Python, the compiled offline loop (friction_control.sim.compiled) compiled.
def desired_acceleration(y: float, yd: float, ydd: float, x1: float, x2: float, g1: float,
                         g2: float) -> float:
    """:func:`tracking_law` on floats."""
    return ydd - g1 * (x2 - yd) - g2 * (x1 - y)


def command_force(mass: float, stiffness: float, v: float, x1: float, compensation: float,
                  limit: float) -> float:
    """``tau2 = m v + alpha x1 + compensation``, saturated at ``limit`` (N)."""
    return _saturate(mass * v + stiffness * x1 + compensation, limit)


def balance_full_state(t0: float, x0: float, v0: float, t1: float, x1: float, v1: float,
                       force: float, mass: float, stiffness: float) -> float:
    """Window-mean ``psi`` over ``[t0, t1]`` from measured velocities (eq. 10, applied
    balance): ``m a + alpha x_mean - force``."""
    dt = t1 - t0
    accel = (v1 - v0) / dt
    # Hermite mean of x over the window (exact for cubic motion).
    x_mean = 0.5 * (x0 + x1) + dt * (v0 - v1) / 12.0
    return mass * accel + stiffness * x_mean - force


def balance_position_only(t0: float, x0: float, t1: float, x1: float, t2: float, x2: float,
                          f1: float, f2: float, mass: float, stiffness: float) -> float:
    """Window-mean ``psi`` over ``[t0, t2]`` from positions only (second difference); ``f1``
    and ``f2`` the forces applied over ``[t0, t1]`` and ``[t1, t2]``."""
    d0, d1 = t1 - t0, t2 - t1
    accel = 2.0 * ((x2 - x1) / d1 - (x1 - x0) / d0) / (d0 + d1)
    # The second difference weights acceleration by a hat over [t0, t2], each
    # interval in proportion to its length: weight force and position alike.
    force = (d0 * f1 + d1 * f2) / (d0 + d1)
    # Hat-weighted mean of x from the hat's moments (exact for quadratics on any
    # spacing; (x0 + 10 x1 + x2) / 12, exact for cubics, when d0 = d1).
    m1, m2 = (d1 - d0) / 3.0, (d0 * d0 - d0 * d1 + d1 * d1) / 6.0
    w0, w2 = (m2 - d1 * m1) / (d0 * (d0 + d1)), (m2 + d0 * m1) / (d1 * (d0 + d1))
    x_mean = (1.0 - w0 - w2) * x1 + w0 * x0 + w2 * x2
    return mass * accel + stiffness * x_mean - force


def filtered_estimate(raw: float, psi_hat: float, paper: bool) -> float:
    """The estimate after a new balance ``raw``: ``raw`` itself, or with the paper's eq. (11)
    (sign corrected) the mean of ``raw`` and the last estimate; NaN ``raw`` keeps the last."""
    if math.isfinite(raw):
        if paper and math.isfinite(psi_hat):
            return 0.5 * (raw + psi_hat)
        return raw
    return psi_hat


class Estimate(NamedTuple):
    """Output of a disturbance estimator at one sample (a named tuple: one per sample).

    :param psi_hat: estimate of ``psi = tau1 - F`` (N), or NaN while not yet available.
    :param velocity: velocity used by the tracking law (m/s): measured or estimated.
    :param position: position used by the tracking law (m) when the estimator filters it;
        None: the measured one.
    """

    psi_hat: float
    velocity: float
    position: float | None = None


class DisturbanceEstimator(Protocol):
    """What a controller needs from an estimator of ``psi``."""

    def update(self, meas: Measurement, applied_force: float) -> Estimate:
        """Take sample ``meas``; ``applied_force`` is the mean force over the interval ending
        at ``meas.t``."""
        ...

    def reset(self) -> None:
        """Forget all history (after a gap or a restart)."""
        ...


class HoldPredictor(Protocol):
    """An estimator that can predict ``psi`` over the coming hold interval from the plan."""

    def predict_hold(self, interval: float, acceleration: float, reversal: bool) -> float:
        """Mean of ``psi`` over the next ``interval`` seconds (N), given the acceleration the
        controller commands and whether its reference reverses now; call after ``update``."""
        ...


class _Sample(NamedTuple):
    t: float
    x: float
    v: float | None
    force: float


class ForceBalanceEstimator:
    """The paper's estimator (eq. 10): ``psi_hat_k = m a_k + alpha x_k - tau2_k``.

    :param mass: m (kg).
    :param stiffness: alpha (N/m).
    :param variant: ``'full_state'`` (``a_k`` from velocity differences) or
        ``'position_only'`` (second difference of position; velocity by first difference).
    :param balance: ``'applied'`` (exact balance with the force actually applied over the
        differencing window, the default) or ``'paper'`` (eq. 11's averaging); see the module
        docstring for the derivation of both.
    """

    def __init__(self, mass: float, stiffness: float, *, variant: str = 'full_state',
                 balance: str = 'applied') -> None:
        if variant not in VARIANTS:
            raise ValueError(f'estimator variant must be one of {VARIANTS}, got {variant!r}')
        if balance not in BALANCES:
            raise ValueError(f'force balance must be one of {BALANCES}, got {balance!r}')
        self.mass = float(mass)
        self.stiffness = float(stiffness)
        self.variant = variant
        self.balance = balance
        self._history: deque[_Sample] = deque(maxlen=3)
        self._psi_hat = math.nan

    @property
    def psi_hat(self) -> float:
        return self._psi_hat

    def reset(self) -> None:
        self._history.clear()
        self._psi_hat = math.nan

    def update(self, meas: Measurement, applied_force: float) -> Estimate:
        if self.variant == 'full_state' and meas.v is None:
            raise ValueError('full-state estimator needs a measured velocity')
        self._history.append(_Sample(meas.t, meas.x, meas.v, applied_force))
        self._psi_hat = filtered_estimate(self._balance(), self._psi_hat,
                                          self.balance == 'paper')
        return Estimate(self._psi_hat, self._velocity())

    def _velocity(self) -> float:
        h = self._history
        if self.variant == 'full_state':
            return h[-1].v  # type: ignore[return-value]
        if len(h) < 2:
            return 0.0  # nothing to difference yet: the stage starts at rest
        return (h[-1].x - h[-2].x) / (h[-1].t - h[-2].t)

    def _balance(self) -> float:
        """Window-mean ``psi`` from the force balance, NaN until there is enough history."""
        h = self._history
        if self.variant == 'full_state':
            if len(h) < 2:
                return math.nan
            s0, s1 = h[-2], h[-1]
            return balance_full_state(s0.t, s0.x, s0.v, s1.t, s1.x, s1.v,  # type: ignore[arg-type]
                                      s1.force, self.mass, self.stiffness)
        if len(h) < 3:
            return math.nan
        s0, s1, s2 = h[-3], h[-2], h[-1]
        return balance_position_only(s0.t, s0.x, s1.t, s1.x, s2.t, s2.x, s1.force, s2.force,
                                     self.mass, self.stiffness)


KERNELS = (desired_acceleration, command_force, balance_full_state, balance_position_only,
           filtered_estimate)
"""The controller's numeric steps as plain functions (with :func:`_saturate`), for the
compiled loop to compile."""


class ControlOutput(NamedTuple):
    """One control step's result: command and the quantities worth publishing.

    A named tuple, like the other records of a sample: one is built every sample.
    """

    tau2: float
    psi_hat: float
    tracking_error: float
    velocity: float
    desired_acceleration: float


class Oracle(NamedTuple):
    """Ground truth at the sample, given only to the ideal (oracle) control."""

    x: float
    v: float
    tau1: float


def _saturate(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


class _TrackingController:
    """Shared parts: gains, actuator limit, and the command actually sent last."""

    requires_oracle = False

    def __init__(self, mass: float, stiffness: float, gains: TrackingGains,
                 force_limit: float = math.inf) -> None:
        if not (math.isfinite(mass) and mass > 0.0):
            raise ValueError(f'mass must be finite and > 0 kg, got {mass}')
        if not (math.isfinite(stiffness) and stiffness >= 0.0):
            raise ValueError(f'stiffness alpha must be finite and >= 0 N/m, got {stiffness}')
        self.mass = float(mass)
        self.stiffness = float(stiffness)
        self.gains = gains
        self.force_limit = force_limit
        self.last_command = 0.0
        self.max_sample_gap = math.inf
        """Samples further apart than this (s) restart the differences from fresh data."""
        self.last_time = -math.inf

    def accept(self, meas: Measurement) -> bool:
        """Gate a sample by its stamp: False for a duplicate or out-of-order one (ignore it).

        A gap longer than :attr:`max_sample_gap` resets the differencing history, so no
        difference is ever taken across stale data (after a dropout or a restart).
        """
        if not meas.t > self.last_time:
            return False
        if meas.t - self.last_time > self.max_sample_gap:
            self._forget()
        self.last_time = meas.t
        return True

    def _forget(self) -> None:
        """Drop differencing history (subclasses); the last command is kept."""

    @property
    def force_limit(self) -> float:
        return self._force_limit

    @force_limit.setter
    def force_limit(self, value: float) -> None:
        if not value > 0.0:
            raise ValueError(f'force limit must be > 0 N (inf for none), got {value}')
        self._force_limit = float(value)

    def _command(self, x1: float, x2: float, ref: ReferenceSample, compensation: float,
                 psi_hat: float) -> ControlOutput:
        v = tracking_law(ref, x1, x2, self.gains)
        tau2 = command_force(self.mass, self.stiffness, v, x1, compensation, self._force_limit)
        self.last_command = tau2
        return ControlOutput(tau2, psi_hat, x1 - ref.y, x2, v)

    def reset(self) -> None:
        self.last_command = 0.0
        self.last_time = -math.inf


class ForceBalanceController(_TrackingController):
    """Eqs. (9)-(10): cancel the estimated ``psi`` and track with the linear law.

    ``tau2 = m v + alpha x1 - psi_hat``. Until the estimator has enough samples to difference,
    ``psi_hat`` counts as 0 (no compensation). The position in the law is the estimator's
    (:attr:`Estimate.position`) when it filters one, else the measured one.

    With ``hold_prediction`` the law is evaluated at the centre of the hold interval
    ``[t_k, t_k + Delta]`` (``Delta`` the last sample interval): position and velocity
    predicted with the commanded acceleration, the reference with its jerk (from the
    difference of the last two references' accelerations), and ``psi`` as the estimator's
    mean over the interval (:meth:`HoldPredictor.predict_hold`; ``psi_hat`` for one that
    cannot predict). The reference is said to reverse when its velocity changes sign within
    ``[t_k - Delta, t_k + 2 Delta]``.

    :param estimator: any :class:`DisturbanceEstimator`; default the paper's.
    :param hold_prediction: command for the centre of the hold interval (see above).
    """

    def __init__(self, mass: float, stiffness: float, gains: TrackingGains, *,
                 variant: str = 'full_state', balance: str = 'applied',
                 force_limit: float = math.inf,
                 estimator: DisturbanceEstimator | None = None,
                 hold_prediction: bool = False) -> None:
        super().__init__(mass, stiffness, gains, force_limit)
        self.estimator = estimator if estimator is not None else ForceBalanceEstimator(
            mass, stiffness, variant=variant, balance=balance)
        self.hold_prediction = bool(hold_prediction)
        self._previous: tuple[float, ReferenceSample] | None = None

    def update(self, meas: Measurement, ref: ReferenceSample,
               oracle: Oracle | None = None) -> ControlOutput:
        """One sample: estimate psi from the balance, then command.

        Call :meth:`accept` first when samples may arrive late, twice or out of order.
        """
        applied = meas.applied_force if math.isfinite(meas.applied_force) else self.last_command
        est = self.estimator.update(meas, applied)
        x1 = meas.x if est.position is None else est.position
        previous, self._previous = self._previous, (meas.t, ref)
        if not (self.hold_prediction and previous is not None and meas.t > previous[0]):
            psi_hat = est.psi_hat if math.isfinite(est.psi_hat) else 0.0
            return self._command(x1, est.velocity, ref, -psi_hat, psi_hat)
        interval = meas.t - previous[0]
        jerk = (ref.ydd - previous[1].ydd) / interval
        x2 = est.velocity
        planned = tracking_law(ref, x1, x2, self.gains)
        predict = getattr(self.estimator, 'predict_hold', None)
        psi_hat = (predict(interval, planned, _reverses(ref, jerk, interval))
                   if predict is not None else est.psi_hat)
        psi_hat = psi_hat if math.isfinite(psi_hat) else 0.0
        h = 0.5 * interval
        x_mid = x1 + h * (x2 + 0.5 * h * planned)
        v_mid = x2 + h * planned
        ref_mid = ReferenceSample(ref.y + h * (ref.yd + h * (ref.ydd / 2.0 + h * jerk / 6.0)),
                                  ref.yd + h * (ref.ydd + h * jerk / 2.0), ref.ydd + h * jerk)
        v = tracking_law(ref_mid, x_mid, v_mid, self.gains)
        tau2 = _saturate(self.mass * v + self.stiffness * x_mid - psi_hat, self._force_limit)
        self.last_command = tau2
        return ControlOutput(tau2, psi_hat, x1 - ref.y, x2, v)

    def reset(self) -> None:
        super().reset()
        self.estimator.reset()
        self._previous = None

    def _forget(self) -> None:
        self.estimator.reset()
        self._previous = None


def _reverses(ref: ReferenceSample, jerk: float, interval: float) -> bool:
    """Whether the reference velocity changes sign within ``[-1, 2]`` intervals of now."""
    taus = (-interval, 0.0, interval, 2.0 * interval)
    speeds = [ref.yd + tau * (ref.ydd + 0.5 * tau * jerk) for tau in taus]
    return any(a * b < 0.0 for a, b in zip(speeds, speeds[1:]))


class PDController(_TrackingController):
    """Baseline: the same tracking law and spring cancellation, no friction compensation."""

    def __init__(self, mass: float, stiffness: float, gains: TrackingGains, *,
                 variant: str = 'full_state', force_limit: float = math.inf) -> None:
        super().__init__(mass, stiffness, gains, force_limit)
        if variant not in VARIANTS:
            raise ValueError(f'variant must be one of {VARIANTS}, got {variant!r}')
        self.variant = variant
        self._previous: Measurement | None = None

    def update(self, meas: Measurement, ref: ReferenceSample,
               oracle: Oracle | None = None) -> ControlOutput:
        if self.variant == 'full_state':
            if meas.v is None:
                raise ValueError('full-state PD needs a measured velocity')
            x2 = meas.v
        elif self._previous is None:
            x2 = 0.0
        else:
            x2 = (meas.x - self._previous.x) / (meas.t - self._previous.t)
        self._previous = meas
        return self._command(meas.x, x2, ref, 0.0, 0.0)

    def reset(self) -> None:
        super().reset()
        self._previous = None

    def _forget(self) -> None:
        self._previous = None


class IdealController(_TrackingController):
    """Eq. (6), sampled: knows ``tau1`` and the friction law (an oracle baseline).

    ``tau2 = -tau1 + alpha x1 + F(x1, x2) + m v``. At ``x2 = 0`` the naive ``sgn(0) = 0`` would
    leave the stage stuck at every reversal (a commanded net force ``m v`` below the static
    limit cannot break it loose). At rest the friction that will act is the one opposing the
    motion being commanded, so the law uses the static limit in the direction of ``v``:
    the net force ``phi (beta1 + beta2) sgn(v) + m v`` then exceeds the limit and the stage
    moves as commanded.
    """

    requires_oracle = True

    def __init__(self, mass: float, stiffness: float, gains: TrackingGains,
                 friction: FrictionModel, *, force_limit: float = math.inf) -> None:
        super().__init__(mass, stiffness, gains, force_limit)
        self.friction = friction

    def _tracking(self, ref: ReferenceSample,
                  oracle: Oracle | None) -> tuple[float, float, float]:
        """The true state and the tracking law's desired acceleration on it."""
        if oracle is None:
            raise ValueError('the ideal control needs the ground truth (tau1, x, v)')
        return oracle.x, oracle.v, tracking_law(ref, oracle.x, oracle.v, self.gains)

    def update(self, meas: Measurement, ref: ReferenceSample,
               oracle: Oracle | None = None) -> ControlOutput:
        x1, x2, v = self._tracking(ref, oracle)
        if x2 != 0.0:
            friction = self.friction(x1, x2)
        elif v != 0.0:
            friction = self.friction.sliding_force(x1, 0.0, 1.0 if v > 0.0 else -1.0)
        else:
            friction = 0.0
        psi = oracle.tau1 - friction
        return self._command(x1, x2, ref, -psi, psi)


class HoldIntervalIdealController(IdealController):
    """The sampled ideal control with the hold lag of ``psi`` removed: a stronger oracle.

    It applies ``psi(t_k) + psi'(t_k) Delta / 2``, the mean of ``psi`` over the coming hold
    interval to first order. ``psi' = tau1' - dF/dt``: ``tau1'`` from the known load by a
    forward difference (the right derivative, which a step at ``t_k`` does not disturb), ``dF/dt``
    along the motion commanded (position moving with ``x2``, velocity with the desired
    acceleration; from rest, in the direction of that acceleration). A jump of the friction
    inside the interval is not predicted, as the sampled ideal control does not predict it.

    :param external_force: the external force ``tau1(t)`` (the oracle knows it).
    :param sample_period: Delta (s), the length of the hold interval.
    """

    def __init__(self, mass: float, stiffness: float, gains: TrackingGains,
                 friction: FrictionModel, external_force: ExternalForce, sample_period: float,
                 *, force_limit: float = math.inf) -> None:
        super().__init__(mass, stiffness, gains, friction, force_limit=force_limit)
        if not (math.isfinite(sample_period) and sample_period > 0.0):
            raise ValueError(f'sample period must be finite and > 0 s, got {sample_period}')
        self.external_force = external_force
        self.sample_period = float(sample_period)

    def update(self, meas: Measurement, ref: ReferenceSample,
               oracle: Oracle | None = None) -> ControlOutput:
        x1, x2, v = self._tracking(ref, oracle)
        h = 1e-6
        load_rate = (self.external_force(meas.t + h) - self.external_force(meas.t)) / h
        if x2 != 0.0 or v != 0.0:
            direction = 1.0 if (x2 > 0.0 or (x2 == 0.0 and v > 0.0)) else -1.0
            friction = self.friction.sliding_force(x1, x2, direction)
            friction_rate = (self.friction.sliding_force(x1 + h * x2, x2 + h * v, direction)
                             - friction) / h
        else:
            friction = friction_rate = 0.0
        psi = oracle.tau1 - friction + (load_rate - friction_rate) * self.sample_period / 2.0
        return self._command(x1, x2, ref, -psi, psi)


Controller = (ForceBalanceController | PDController | IdealController
              | HoldIntervalIdealController)
