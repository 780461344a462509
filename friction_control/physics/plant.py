"""The stage ``m x'' + F(x, x') + alpha x = tau1(t) + tau2``, integrated with exact stick-slip.

The friction ``F`` is discontinuous at ``x' = 0`` (see :mod:`friction_control.physics.friction`),
so the motion is a sequence of smooth phases and the integrator treats it as such (event-driven, as
in Filippov's construction the paper refers to):

* **slip**: the direction of motion ``s = sgn(v)`` is fixed and the ODE is smooth; it is
  integrated by an adaptive Dormand-Prince 5(4) method until the velocity reaches zero, an
  instant that is located to well below 1e-9 s by regula falsi on fresh Runge-Kutta steps
  from the start of the step (not on an interpolant). Zero is reached where ``s v`` is <= 0 at
  a step's end or at an inner minimum of ``s v`` (a dip through zero and back inside one
  step); from rest the search runs on ``v / t``, so a slip shorter than a step still counts;
* at ``v = 0`` the applied force ``f = tau1 + tau2 - alpha x`` is compared with the static
  limit ``phi(x)(beta1 + beta2)``: within it the stage **sticks** (``v = 0``, ``x`` frozen,
  friction equal to ``f``), beyond it the stage slips in the direction of ``f``;
* while stuck, ``|f(t)|`` is scanned at a step fitted to the bandwidth of ``tau1`` and the
  instant it exceeds the limit is found by bracketing, so break-away happens when the physics
  says, not at the next sample.

``tau2`` is held constant over each :meth:`StickSlipPlant.advance` call (zero-order hold);
``tau1`` is evaluated continuously. No smoothing of ``sgn`` and no fixed-step chattering.

**Closed form** (``method='auto'``, the default, wherever it applies). Without the Stribeck
term, with viscous friction only on a constant load, a load that is piecewise linear in ``x``
and ``tau1`` a sum of sinusoids and piecewise-linear profiles (every force and load of
:mod:`~friction_control.physics.forces` and :mod:`~friction_control.physics.friction`), a slip
phase on a piece ``phi = p0 + p1 x`` of the load obeys
``m x'' + c x' + k x = tau1(t) + tau2 - s beta p0`` with ``c = beta3 p0``,
``k = alpha + s beta p1`` (``beta`` the constant dry force): linear, constant coefficients. Its
solution is entire in time, and the plant evaluates it, not an approximation of it: over a step
no longer than ``1/rho`` (``rho`` bounds the roots of ``m l^2 + c l + k`` and the sinusoids'
frequencies) the Taylor series of ``x`` about the step's start, whose coefficients follow
exactly from the ODE, to 28 terms; what they leave out is below ``1/26!`` (2.5e-27) of the
state's scale, far under rounding. Resonance, critical damping and ``k = 0`` need no special
case. The series is linear in the step's inputs (``x``, ``v``, the constant force, the profiles'
value and slope, each sinusoid's phase), so the map over one sample period is a small matrix,
computed once per direction, load piece and step length, then one product per sample. The
phase ends where ``v`` reaches zero (as above) or ``x`` leaves the load piece (the contact
cut-off of eq. 4; the next piece's ODE continues the phase): roots of that series, found by the
same regula falsi to :data:`EVENT_TIME_TOLERANCE`. Sticking and break-away are the same code as
below. Everything else (the Stribeck term, viscous friction on a varying load, a force or load
of another kind) runs the Dormand-Prince integrator, on the plant's standard form in floats
where it has one (:func:`standard_model`: the same arithmetic as the objects', bit for bit);
``method='general'`` runs it on the force and friction objects everywhere, the reference path.

The algorithm itself (the phases, the integrator, the event searches) is plain functions of
scalars in :mod:`~friction_control.physics.stickslip`; :class:`StickSlipPlant` holds the state
and runs them, and the compiled offline loop runs the same functions compiled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from friction_control.physics import stickslip as ss
from friction_control.physics.forces import ExternalForce, ForceTerms, SineForce, ZeroForce
from friction_control.physics.friction import ConstantLoad, FrictionModel, LinearLoad, LoadPiece
from friction_control.physics.stickslip import EVENT_TIME_TOLERANCE, MAX_STEP, SlipModel

METHODS = ('auto', 'general')
"""``auto``: the closed form wherever it is exact, else Dormand-Prince; ``general``: always
Dormand-Prince (the reference path)."""


class PlantDivergedError(ValueError):
    """The stage's state left the floating-point range over an interval: the closed loop (or
    the forces) drove it to infinity. The plant keeps the state it had before the interval."""


@dataclass(frozen=True)
class PlantParameters:
    """Physical constants of the stage.

    :param mass: moving mass m (kg), > 0.
    :param stiffness: spring constant alpha (N/m), >= 0.
    :param friction: the friction law F(x, x').
    :param force_limit: actuator saturation (N); ``inf`` for none.
    """

    mass: float = 1.0
    stiffness: float = 1.0
    friction: FrictionModel = field(default_factory=FrictionModel)
    force_limit: float = math.inf

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mass) and self.mass > 0.0):
            raise ValueError(f'mass must be finite and > 0 kg, got {self.mass}')
        if not (math.isfinite(self.stiffness) and self.stiffness >= 0.0):
            raise ValueError(f'stiffness alpha must be finite and >= 0 N/m, '
                             f'got {self.stiffness}')
        if not self.force_limit > 0.0:
            raise ValueError(f'force limit must be > 0 N (inf for none), got {self.force_limit}')


class PlantState(NamedTuple):
    """Where the stage is: time (s), position (m), velocity (m/s), and whether it sticks.

    Records of the sampled loop are named tuples: immutable, and a fifth of a frozen
    dataclass's cost to build (a sample builds several).
    """

    t: float
    x: float
    v: float
    stuck: bool


class IntervalReport(NamedTuple):
    """What happened over one hold interval ``[t_start, t_end]``.

    Means are time averages over the interval; ``*_end`` values hold at ``t_end``. ``psi`` is
    the paper's lumped disturbance ``tau1 - F``, the quantity the estimator reconstructs.
    """

    t_start: float
    t_end: float
    applied_force: float
    friction_mean: float
    tau1_mean: float
    friction_end: float
    tau1_end: float
    stuck_time: float

    @property
    def psi_mean(self) -> float:
        return self.tau1_mean - self.friction_mean

    @property
    def psi_end(self) -> float:
        return self.tau1_end - self.friction_end


def merge_reports(reports: list[IntervalReport]) -> IntervalReport:
    """Combine consecutive reports into one over their union (time-weighted means).

    Used when the command changes inside a sample interval (real-time mode): the plant then
    reports the mean force actually applied.
    """
    if not reports:
        raise ValueError('no reports to merge')
    if len(reports) == 1:
        return reports[0]
    span = reports[-1].t_end - reports[0].t_start
    if span <= 0.0:
        return reports[-1]

    def mean(attr: str) -> float:
        return sum(getattr(r, attr) * (r.t_end - r.t_start) for r in reports) / span

    last = reports[-1]
    return IntervalReport(
        t_start=reports[0].t_start, t_end=last.t_end, applied_force=mean('applied_force'),
        friction_mean=mean('friction_mean'), tau1_mean=mean('tau1_mean'),
        friction_end=last.friction_end, tau1_end=last.tau1_end,
        stuck_time=sum(r.stuck_time for r in reports))


class StickSlipPlant:
    """Event-driven simulator of the stage with exact stick-slip.

    :param params: physical constants.
    :param external_force: ``tau1(t)``.
    :param x0: initial position (m).
    :param v0: initial velocity (m/s).
    :param t0: initial time (s).
    :param rtol: relative error tolerance of the slip integrator.
    :param atol: absolute error tolerance of the slip integrator.
    :param method: one of :data:`METHODS`: ``'auto'`` solves slip phases in closed form
        wherever that is exact (see the module docstring) and integrates the rest;
        ``'general'`` integrates every slip phase (the reference path).

    >>> from friction_control.physics.friction import FrictionModel, CoulombFriction
    >>> plant = StickSlipPlant(PlantParameters(friction=FrictionModel(CoulombFriction(1.0))))
    >>> report = plant.advance(0.01, tau2=0.5)   # below break-away: stays stuck
    >>> plant.state.stuck, plant.state.x
    (True, 0.0)
    """

    def __init__(self, params: PlantParameters, external_force: ExternalForce | None = None,
                 *, x0: float = 0.0, v0: float = 0.0, t0: float = 0.0,
                 rtol: float = 1e-11, atol: float = 1e-13, method: str = 'auto') -> None:
        for name, value in (('x0', x0), ('v0', v0), ('t0', t0)):
            if not math.isfinite(value):
                raise ValueError(f'initial {name} must be finite, got {value}')
        if method not in METHODS:
            raise ValueError(f'plant method must be one of {METHODS}, got {method!r}')
        self.params = params
        self.external_force = external_force if external_force is not None else ZeroForce()
        self.rtol = rtol
        self.atol = atol
        self.method = method
        self._closed = _ClosedForm.build(params, self.external_force) if method == 'auto' else None
        self.integrator = 'closed_form' if self._closed is not None else 'dormand_prince'
        """What integrates the slip phases: ``'closed_form'`` or ``'dormand_prince'``."""
        terms = self.external_force.closed_form()
        self._kinked = terms is None or bool(terms.profiles)
        """Whether tau1 may have breakpoints (a force without profiles has none)."""
        if self._closed is not None:
            self._slip = self._slip_closed
            self.model = _object_model(params, self.external_force, rtol, atol,
                                       self._closed.tau1_integral)
        else:
            self._slip = None
            self.model = (standard_model(params, self.external_force, rtol, atol)
                          if method == 'auto' else None) or _object_model(
                params, self.external_force, rtol, atol)
        """The plant as :mod:`~friction_control.physics.stickslip`'s functions take it."""
        self._t = float(t0)
        self._x = float(x0)
        self._v = float(v0)
        self._stuck = False
        self._direction = 1.0 if v0 >= 0.0 else -1.0
        self._h = 1e-3
        self._hold_until = -math.inf
        self._grazes = 0
        """Grazing break-aways in a row, with no motion between them."""
        self.zero_crossings = 0
        """Number of zero-velocity events so far (stops and reversals)."""
        if self._v == 0.0:
            self._stuck, self._direction = ss.settle(self.model, self._t, self._x, self._v, 0.0,
                                                     self._direction)

    # -- public API ------------------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        return PlantState(self._t, self._x, self._v, self._stuck)

    def slip_state(self) -> tuple[float, float, float, bool, float, float, float, int, int]:
        """The state as :mod:`~friction_control.physics.stickslip`'s functions take it: ``t, x,
        v``, stuck, the direction of motion, the integrator's next step, the end of a grazing
        hold, grazes in a row, zero crossings so far."""
        return (self._t, self._x, self._v, self._stuck, self._direction, self._h,
                self._hold_until, self._grazes, self.zero_crossings)

    def position_velocity(self) -> tuple[float, float]:
        """``(x, v)`` now: what a sample reads, without building a :class:`PlantState`."""
        return self._x, self._v

    def friction_now(self, tau2: float) -> float:
        """Friction (N) acting at the current state while the actuator delivers ``tau2``.

        Sticking friction is whatever balances the applied force (within the static limit).
        """
        return ss.friction_now(self.model, self._t, self._x, self._v, self._stuck,
                               self._direction, tau2)

    def saturate(self, tau2: float) -> float:
        """The force the actuator actually delivers for command ``tau2``."""
        limit = self.params.force_limit
        return max(-limit, min(limit, tau2))

    def advance(self, t_end: float, tau2: float) -> IntervalReport:
        """Integrate from the current time to ``t_end`` holding the command ``tau2`` (N).

        :raises ValueError: for a non-finite command or a ``t_end`` in the past.
        :raises PlantDivergedError: when the state would leave the float range (it is kept as
            it was before the call).
        """
        if not math.isfinite(tau2):
            raise ValueError(f'command force must be finite, got {tau2}')
        if not (t_end >= self._t):
            raise ValueError(f'cannot integrate backwards from t={self._t} to t={t_end}')
        u = self.saturate(float(tau2))
        if self._closed is not None and not self._stuck and not self._kinked:
            report = self._closed_interval(t_end, u)
            if report is not None:
                return report
        t_start = self._t
        before = (self._x, self._v, self._stuck, self._direction, self._h, self._hold_until,
                  self._grazes, self.zero_crossings)
        acc = [0.0, 0.0, 0.0]  # integrals of friction and tau1, time stuck
        force = self.external_force
        stops = force.breakpoints(t_start, t_end) if self._kinked else []
        stops.append(t_end)
        if self._closed is not None:  # its series may overflow: a divergence, reported below
            with np.errstate(over='ignore', invalid='ignore'):
                self._phases(stops, u, acc)
        else:
            self._phases(stops, u, acc)
        if not (math.isfinite(self._x) and math.isfinite(self._v)):
            x, v = self._x, self._v
            self._t = t_start
            (self._x, self._v, self._stuck, self._direction, self._h, self._hold_until,
             self._grazes, self.zero_crossings) = before
            raise PlantDivergedError(
                f'the stage diverged: x = {x} m, v = {v} m/s at t = {t_end:.6g} s, from '
                f'x = {self._x:.6g} m, v = {self._v:.6g} m/s at t = {t_start:.6g} s under '
                f'tau2 = {u:.6g} N (an unstable loop: gains, sample period, force limit); '
                f'the plant keeps its state at t = {t_start:.6g} s')
        span = t_end - t_start
        tau1_end = force(t_end)
        friction_end = self.friction_now(u)
        if span > 0.0:
            friction_mean, tau1_mean = acc[0] / span, acc[1] / span
        else:
            friction_mean, tau1_mean = friction_end, tau1_end
        # Positional: a named tuple's keyword construction costs three times as much.
        return IntervalReport(t_start, t_end, u, friction_mean, tau1_mean, friction_end,
                              tau1_end, acc[2])

    # -- modes -----------------------------------------------------------------------------
    def _phases(self, stops: list[float], u: float, acc: list[float]) -> None:
        """Stick and slip phases up to each of ``stops`` (the force's breakpoints, the end);
        ``acc`` the integrals of friction, tau1 and the time stuck, summed on."""
        model = self.model
        if self._slip is None:  # all of it in the shared functions
            for t_stop in stops:
                (self._t, self._x, self._v, self._stuck, self._direction, self._h,
                 self._hold_until, self._grazes, self.zero_crossings, acc[0], acc[1],
                 acc[2]) = ss.phases_until(
                    model, self._t, self._x, self._v, self._stuck, self._direction, self._h,
                    self._hold_until, self._grazes, self.zero_crossings, t_stop, u, acc[0],
                    acc[1], acc[2])
            return
        for t_stop in stops:  # as phases_until, with the closed form's slip
            self._stuck, self._direction = ss.settle(model, self._t, self._x, self._v, u,
                                                     self._direction)
            while self._t < t_stop:
                if self._stuck:
                    self._t, self._stuck, self._direction, acc[0], acc[1], acc[2] = (
                        ss.stick_until(model, self._t, self._x, t_stop, u, self._direction,
                                       self._hold_until, acc[0], acc[1], acc[2]))
                else:
                    self._slip(t_stop, u, acc)

    def _closed_interval(self, t_end: float, u: float) -> IntervalReport | None:
        """The whole interval as one closed-form step, when it is one: sliding throughout,
        within one load piece, no breakpoint, a step length seen before. ``None`` (nothing
        done) otherwise, and :meth:`advance` takes the general loop. The common case of a
        sampled run, kept lean: it is most of the plant's cost per sample."""
        t, x, v = self._t, self._x, self._v
        h = t_end - t
        if v == 0.0 or not h > 0.0:
            return None
        cf = self._closed
        s = 1.0 if v > 0.0 else -1.0
        regime = cf.regime(s, x)
        rows = regime.propagators.get(h)
        if rows is None or h > regime.max_step:
            return None
        constant = u + regime.offset
        phases = cf.phase_inputs(t)
        x1, v1, a1, ix, q1, iq = rows.dot([x, v, constant, 0.0, 0.0, *phases]).tolist()
        if not s * v1 > 0.0 or not s * (x1 - (regime.hi if s > 0.0 else regime.lo)) <= 0.0:
            return None  # stops, leaves the piece, or diverges (inf, NaN): the general loop
        n = cf.n_sines
        tau1 = (phases[0] if n == 1 else sum(phases[:n])) if n else 0.0
        if s * (constant + tau1 - regime.c * v - regime.k * x) < 0.0 < s * a1:
            return None  # |v| has a minimum inside: the general loop checks it
        self._t, self._x, self._v, self._direction = t_end, x1, v1, s
        self._grazes = 0
        # sliding_force's own expression, with the dry force constant.
        friction_end = cf.load(x1) * (s * cf.dry + cf.beta3 * v1)
        friction_int = regime.dry_s * (regime.p0 * h + regime.p1 * ix) + regime.beta3_p0 * (
            x1 - x)
        return IntervalReport(t, t_end, u, friction_int / h, iq / h, friction_end,
                              self.external_force(t_end), 0.0)

    def _slip_closed(self, t_stop: float, u: float, acc: list[float]) -> None:
        """One slip phase in closed form, until ``t_stop``, ``v = 0`` or a new load piece.

        Steps end at ``t_stop`` (or after ``1/rho``); in each, the first instant ``s v``
        reaches zero (it turns non-positive at the step's end, or through an inner minimum of
        ``s v``) and the instant ``x`` leaves the load piece (``x`` is monotonic while
        sliding) are roots of the step's series. A new piece continues the phase.
        """
        cf = self._closed
        s = self._direction
        t, x, v = self._t, self._x, self._v
        from_rest = v == 0.0
        t_phase = t
        line_value, line_slope = cf.terms.piece(t, t_stop) if cf.profiles else (0.0, 0.0)
        t_line = t
        regime = cf.regime(s, x)
        mass, n = cf.mass, cf.n_sines
        while t < t_stop:
            h = t_stop - t
            if h > regime.max_step:
                h = regime.max_step
            if h < 1e-15 * max(1.0, abs(t)):
                t = t_stop  # remainder below time resolution: nothing to integrate
                break
            line = line_value + line_slope * (t - t_line)
            constant = u + regime.offset
            phases = cf.phase_inputs(t)
            inputs = [x, v, constant, line, line_slope, *phases]
            rows = regime.propagators.get(h)
            if rows is None:
                rows = regime.propagator(h)
            x1, v1, a1, ix, q1, iq = rows.dot(inputs).tolist()
            series = None
            tau_stop = None
            # From rest the sign of s a(0) decides between a slip and a grazing touch: taken
            # from the very expression the general path uses, so that both decide alike.
            start = (s * self.model.rhs(t, x, v, s, u, self.model.p)[0] if v == 0.0
                     else None)
            if s * v1 <= 0.0:
                series = regime.series(inputs)
                tau_stop = series.first_stop(s, h, start)
            elif v != 0.0:  # from rest, s a(0) <= 0 is a grazing touch: the case above
                tau1 = line + sum(phases[:n]) if n else line
                start = s * (constant + tau1 - regime.c * v - regime.k * x) / mass
                if start < 0.0 < s * a1:
                    # |v| has a minimum inside the step: the phase ends there if it reaches 0.
                    series = regime.series(inputs)
                    tau_min = series.acceleration_root(s, h)
                    if s * series.velocity(tau_min) <= 0.0:
                        tau_stop = series.first_stop(s, tau_min, None)
            tau_end = h
            if tau_stop is not None:
                tau_end = tau_stop
                x1, v1, a1, ix, q1, iq = regime.propagator(tau_end).dot(inputs).tolist()
            bound = regime.hi if s > 0.0 else regime.lo
            if s * (x1 - bound) > 0.0:
                # Leaves the load piece first: continue from the boundary on the next one.
                if series is None:
                    series = regime.series(inputs)
                tau_end = series.crossing(bound, s, tau_end)
                x1, v1, a1, ix, q1, iq = regime.propagator(tau_end).dot(inputs).tolist()
                acc[0] += regime.friction_integral(tau_end, x1 - x, ix)
                acc[1] += iq
                t, x, v = t + tau_end, x1, v1
                regime = cf.regime(s, x, after=regime)
                continue
            acc[0] += regime.friction_integral(tau_end, x1 - x, ix)
            acc[1] += iq
            if tau_stop is not None:
                self._t, self._x, self._v = t + tau_end, x1, 0.0
                (self._stuck, self._direction, self._hold_until, self._grazes,
                 self.zero_crossings) = ss.end_phase_at_rest(
                    self.model, from_rest, t_phase, self._t, x1, u, self._direction,
                    self._hold_until, self._grazes, self.zero_crossings)
                return
            t, x, v = t + h, x1, v1
        self._t, self._x, self._v = t_stop, x, v
        if v != 0.0:
            self._grazes = 0  # it moved


# -- the plant as the stick-slip functions take it ----------------------------------------
def standard_parameters(params: PlantParameters, force: ExternalForce) -> tuple | None:
    """The plant in :mod:`~friction_control.physics.stickslip`'s standard form (plain floats:
    what the compiled loop runs), or ``None`` where it has another load or force: a constant
    or the paper's linear load, no force or one sinusoid."""
    friction, load = params.friction, params.friction.load
    if isinstance(load, ConstantLoad):
        linear, k, phi = 0, 0.0, load.value
    elif isinstance(load, LinearLoad):
        linear, k, phi = 1, load.k, 1.0
    else:
        return None
    if isinstance(force, SineForce):
        amplitude, omega, phase = force.amplitude, force.omega, force.phase
    elif isinstance(force, ZeroForce):
        amplitude, omega, phase = 0.0, 0.0, 0.0
    else:
        return None
    return (params.mass, params.stiffness, friction.coulomb.beta1, friction.stribeck.beta2,
            friction.stribeck.mu, friction.viscous.beta3, linear, k, phi, amplitude, omega,
            phase)


def standard_model(params: PlantParameters, force: ExternalForce, rtol: float,
                   atol: float) -> SlipModel | None:
    """The plant on the standard form's functions, ``None`` where it has no standard form."""
    p = standard_parameters(params, force)
    if p is None:
        return None
    return SlipModel(ss.standard_tau1, ss.standard_static_limit, ss.standard_sliding_force,
                     ss.standard_rhs, ss.standard_tau1_integral, p, params.stiffness,
                     force.bandwidth, rtol, atol)


def _object_tau1(t: float, p: tuple) -> float:
    return p[0](t)


def _object_static_limit(x: float, p: tuple) -> float:
    return p[1].static_limit(x)


def _object_sliding_force(x: float, v: float, s: float, p: tuple) -> float:
    return p[1].sliding_force(x, v, s)


def _object_rhs(t: float, x: float, v: float, s: float, u: float,
                p: tuple) -> tuple[float, float, float]:
    """Acceleration, friction and ``tau1`` from the force and friction objects themselves:
    the general path's right-hand side, the reference."""
    force, friction, stiffness, mass = p
    tau1 = force(t)
    f = friction.sliding_force(x, v, s)
    return (tau1 + u - stiffness * x - f) / mass, f, tau1


def _object_tau1_quadrature(t0: float, t1: float, panel: float, p: tuple) -> float:
    return ss.integrate(_object_tau1, p, t0, t1, panel)


def _object_model(params: PlantParameters, force: ExternalForce, rtol: float, atol: float,
                  tau1_integral=None) -> SlipModel:
    """The plant on its force and friction objects (any force, any load)."""
    if tau1_integral is None:
        integral = _object_tau1_quadrature
    else:
        def integral(t0: float, t1: float, panel: float, p: tuple) -> float:
            return tau1_integral(t0, t1, panel)
    return SlipModel(_object_tau1, _object_static_limit, _object_sliding_force, _object_rhs,
                     integral, (force, params.friction, params.stiffness, params.mass),
                     params.stiffness, force.bandwidth, rtol, atol)


# -- closed form --------------------------------------------------------------------------
_TERMS = 28
"""Taylor terms of a closed-form step; with ``rho tau <= 1`` the first one left out is at most
``1/26!`` (about 2.5e-27) of the state's scale, in every output including the acceleration."""
_INV_FACTORIAL = np.array([1.0 / math.factorial(n) for n in range(_TERMS + 1)])
_EXPONENTS = np.arange(_TERMS + 1, dtype=float)
_SHIFTS = np.array([[1 + n - shift if n >= shift else 0 for n in range(_TERMS)]
                    for shift in (0, 1, 2, -1)])
"""Where each output's weight of ``d_n`` sits in ``[0, tau^0/0!, tau^1/1!, ...]``."""
_PROPAGATORS_KEPT = 256
"""Step lengths remembered per regime (lockstep has a handful; realtime any)."""


_MAX_RATE = 1e10
"""Largest rate (1/s) the closed form takes: its coefficients grow like ``rho^n`` (n < 28)."""


def _rate(m: float, c: float, k: float) -> float:
    """A bound on the roots of ``m l^2 + c l + k`` (``c >= 0``): ``sigma + sqrt|sigma^2 - k/m|``
    with ``sigma = c / 2m``."""
    sigma = 0.5 * c / m
    return sigma + math.sqrt(abs(sigma * sigma - k / m))


class _Series:
    """One step's solution as polynomials in ``tau`` (Horner, highest power first)."""

    __slots__ = ('_x', '_v', '_a', '_v_shifted')

    def __init__(self, d: np.ndarray) -> None:
        inv = _INV_FACTORIAL
        self._x = (d * inv[:_TERMS])[::-1].tolist()
        v = d[1:] * inv[:_TERMS - 1]
        self._v = v[::-1].tolist()
        self._a = (d[2:] * inv[:_TERMS - 2])[::-1].tolist()
        # v / tau, for a phase that starts at rest (v(0) = 0): the series of v shifted by one.
        self._v_shifted = v[:0:-1].tolist()

    @staticmethod
    def _horner(coefficients: list[float], tau: float) -> float:
        value = 0.0
        for c in coefficients:
            value = value * tau + c
        return value

    def position(self, tau: float) -> float:
        return self._horner(self._x, tau)

    def velocity(self, tau: float) -> float:
        return self._horner(self._v, tau)

    def first_stop(self, s: float, tau_hi: float, start: float | None) -> float:
        """First ``tau`` in ``(0, tau_hi]`` with ``s v <= 0``, given ``s v(tau_hi) <= 0``.

        From rest (``start`` is then ``s a(0)``) ``v(0) = 0``, so the root is searched on
        ``v / tau``, which starts at ``s a(0)`` (positive: the force beyond the limit
        accelerates the stage) and has the sign of ``v`` after it.
        """
        if start is None:
            return ss.bracketed_root(_signed_polynomial, (s, self._v), 0.0, tau_hi, math.nan,
                                     math.nan, 1.0)
        return ss.bracketed_root(_signed_polynomial, (s, self._v_shifted), 0.0, tau_hi, start,
                                 math.nan, 1.0)

    def acceleration_root(self, s: float, tau_hi: float) -> float:
        """``tau`` in ``(0, tau_hi)`` where ``s a`` turns from negative to positive."""
        return ss.bracketed_root(_signed_polynomial, (-s, self._a), 0.0, tau_hi, math.nan,
                                 math.nan, 1.0)

    def crossing(self, bound: float, s: float, tau_hi: float) -> float:
        """First ``tau`` in ``(0, tau_hi]`` where ``x`` passes ``bound`` in direction ``s``."""
        return ss.bracketed_root(_signed_distance, (s, bound, self._x), 0.0, tau_hi,
                                 math.nan, math.nan, 1.0)


def _signed_polynomial(tau: float, args: tuple[float, list[float]]) -> float:
    """``sign p(tau)``, ``p`` by its coefficients (highest power first)."""
    sign, coefficients = args
    return sign * _Series._horner(coefficients, tau)


def _signed_distance(tau: float, args: tuple[float, float, list[float]]) -> float:
    """``s (bound - x(tau))``: positive until ``x`` passes ``bound`` in direction ``s``."""
    s, bound, coefficients = args
    return s * (bound - _Series._horner(coefficients, tau))


class _Regime:
    """A slip phase's linear ODE: direction ``s`` on one load piece ``phi = p0 + p1 x``.

    ``m x'' + c x' + k x = tau1(t) + tau2 + offset``, with ``c = beta3 p0``,
    ``k = alpha + s beta p1`` and ``offset = -s beta p0`` (``beta`` the constant dry force).
    Inputs of a step: ``[x0, v0, tau2 + offset, line value, line slope, A_j sin th_j,
    A_j cos th_j]``; the Taylor coefficients of ``x`` are linear in them (matrix ``_d``).
    """

    def __init__(self, cf: '_ClosedForm', s: float, piece: LoadPiece, index: int) -> None:
        self.s = s
        self.index = index
        self.lo, self.hi, self.p0, self.p1 = piece.lo, piece.hi, piece.p0, piece.p1
        m = cf.mass
        self.c = cf.beta3 * piece.p0
        self.k = cf.stiffness + s * cf.dry * piece.p1
        self.offset = -s * cf.dry * piece.p0
        self.dry_s = s * cf.dry
        self.beta3_p0 = cf.beta3 * piece.p0
        omegas = cf.omegas
        n = len(omegas)
        self._omegas = np.asarray(omegas, dtype=float)
        rho = max([_rate(m, self.c, self.k)] + [abs(w) for w in omegas])
        self.max_step = 1.0 / rho if rho > 0.0 else math.inf
        """Longest step (s) over which the series converges as fast as ``1/n!``."""
        width = 5 + 2 * n
        d = np.zeros((_TERMS, width))
        d[0, 0] = 1.0
        d[1, 1] = 1.0
        for j in range(_TERMS - 2):
            gamma = np.zeros(width)  # the j-th derivative of the forcing at the step's start
            if j == 0:
                gamma[2] = gamma[3] = 1.0
            elif j == 1:
                gamma[4] = 1.0
            power = self._omegas ** j
            cos_part, sin_part = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[j % 4]
            gamma[5:5 + n] = cos_part * power
            gamma[5 + n:] = sin_part * power
            d[j + 2] = (gamma - self.c * d[j + 1] - self.k * d[j]) / m
        self._d = d
        self.propagators: dict[float, np.ndarray] = {}
        """Propagators by step length, for the step lengths seen."""

    def propagator(self, tau: float) -> np.ndarray:
        """Rows ``x, v, a, int x, tau1, int tau1`` at ``tau`` as linear maps of the inputs."""
        cached = self.propagators.get(tau)
        if cached is not None:
            return cached
        w = np.zeros(_TERMS + 2)
        w[1:] = tau ** _EXPONENTS * _INV_FACTORIAL  # w[1 + n] = tau^n / n!, w[0] = 0
        rows = np.zeros((6, self._d.shape[1]))
        # x = sum w_n d_n, v = sum w_n d_(n+1), a = sum w_n d_(n+2), int x = sum w_(n+1) d_n.
        rows[:4] = w[_SHIFTS] @ self._d
        rows[4, 3], rows[4, 4] = 1.0, tau
        rows[5, 3], rows[5, 4] = tau, 0.5 * tau * tau
        n = len(self._omegas)
        for j, omega in enumerate(self._omegas.tolist()):
            z = omega * tau
            half = 0.5 * z
            sinc_half = math.sin(half) / half if half != 0.0 else 1.0
            rows[4, 5 + j], rows[4, 5 + n + j] = math.cos(z), math.sin(z)
            # sin(z) / omega and (1 - cos z) / omega, written to stay exact as omega -> 0.
            rows[5, 5 + j] = tau * sinc_half * math.cos(half)
            rows[5, 5 + n + j] = tau * math.sin(half) * sinc_half
        if len(self.propagators) >= _PROPAGATORS_KEPT:
            self.propagators.clear()
        self.propagators[tau] = rows
        return rows

    def series(self, inputs: list[float]) -> _Series:
        return _Series(self._d.dot(inputs))

    def friction_integral(self, tau: float, dx: float, ix: float) -> float:
        """``int F dt`` over a step: ``s beta (p0 tau + p1 int x) + beta3 p0 dx``."""
        return self.dry_s * (self.p0 * tau + self.p1 * ix) + self.beta3_p0 * dx


class _ClosedForm:
    """What the closed form needs of a plant, and its regimes (built on first use)."""

    def __init__(self, params: PlantParameters, terms: ForceTerms, dry: float,
                 pieces: tuple[LoadPiece, ...]) -> None:
        self.mass = params.mass
        self.stiffness = params.stiffness
        self.dry = dry
        self.beta3 = params.friction.viscous.beta3
        self.load = params.friction.load
        self.terms = terms
        self.pieces = pieces
        self.omegas = tuple(w for _, w, _ in terms.sines)
        self._amplitudes = np.array([a for a, _, _ in terms.sines])
        self._omega_array = np.array(self.omegas)
        self._phases = np.array([p for _, _, p in terms.sines])
        self._sines = terms.sines
        self.n_sines = len(terms.sines)
        self.profiles = bool(terms.profiles)
        self._regimes: dict[tuple[float, int], _Regime] = {}
        self._last: dict[float, _Regime] = {}

    @classmethod
    def build(cls, params: PlantParameters, force: ExternalForce) -> '_ClosedForm | None':
        """The closed form of this plant, or ``None`` where a slip phase is not linear."""
        friction = params.friction
        terms = force.closed_form()
        dry = friction.constant_dry_force()
        pieces_of = getattr(friction.load, 'pieces', None)
        if terms is None or dry is None or pieces_of is None:
            return None
        pieces = tuple(pieces_of())
        if friction.viscous.beta3 != 0.0 and any(p.p1 != 0.0 for p in pieces):
            return None  # phi(x) beta3 v: the product of two states
        closed = cls(params, terms, dry, pieces)
        rates = [abs(w) for w in closed.omegas] + [
            _rate(params.mass, friction.viscous.beta3 * p.p0,
                  params.stiffness + s * dry * p.p1) for p in pieces for s in (-1.0, 1.0)]
        if max(rates, default=0.0) > _MAX_RATE:
            return None  # the series' coefficients (rho^n) would overflow
        return closed

    def regime(self, s: float, x: float, after: _Regime | None = None) -> _Regime:
        """The regime sliding in direction ``s`` from ``x`` (at a piece's end: the next one)."""
        pieces = self.pieces
        if after is not None:
            index = after.index + (1 if s > 0.0 else -1)
        else:
            last = self._last.get(s)
            if last is not None and (last.lo <= x < last.hi if s > 0.0
                                     else last.lo < x <= last.hi):
                return last
            index = next((i for i, p in enumerate(pieces)
                          if (p.lo <= x < p.hi if s > 0.0 else p.lo < x <= p.hi)), 0)
        key = (s, index)
        regime = self._regimes.get(key)
        if regime is None:
            regime = self._regimes[key] = _Regime(self, s, pieces[index], index)
        self._last[s] = regime
        return regime

    def phase_inputs(self, t: float) -> list[float]:
        """``A_j sin th_j`` then ``A_j cos th_j``, ``th_j = Omega_j t + phi_j``."""
        n = self.n_sines
        if n == 0:
            return []
        if n == 1:
            ((a, w, p),) = self._sines
            theta = w * t + p
            return [a * math.sin(theta), a * math.cos(theta)]
        if n <= 4:
            sines = [a * math.sin(w * t + p) for a, w, p in self._sines]
            return sines + [a * math.cos(w * t + p) for a, w, p in self._sines]
        theta = self._omega_array * t + self._phases
        return (self._amplitudes * np.sin(theta)).tolist() + (
            self._amplitudes * np.cos(theta)).tolist()

    def tau1_integral(self, t0: float, t1: float, panel: float) -> float:
        return self.terms.integral(t0, t1)


__all__ = ['PlantDivergedError', 'PlantParameters', 'PlantState', 'IntervalReport',
           'StickSlipPlant', 'merge_reports', 'EVENT_TIME_TOLERANCE', 'MAX_STEP', 'METHODS']
