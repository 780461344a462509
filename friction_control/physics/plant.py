"""The stage ``m x'' + F(x, x') + alpha x = tau1(t) + tau2``, integrated with exact stick-slip.

The friction ``F`` is discontinuous at ``x' = 0`` (see :mod:`friction_control.physics.friction`),
so the
motion is a sequence of smooth phases and the integrator treats it as such (event-driven, as in
Filippov's construction the paper refers to):

* **slip**: the direction of motion ``s = sgn(v)`` is fixed and the ODE is smooth; it is
  integrated by an adaptive Dormand-Prince 5(4) method until the velocity reaches zero, an
  instant that is located to well below 1e-9 s by regula falsi on fresh Runge-Kutta steps
  from the start of the step (not on an interpolant);
* at ``v = 0`` the applied force ``f = tau1 + tau2 - alpha x`` is compared with the static
  limit ``phi(x)(beta1 + beta2)``: within it the stage **sticks** (``v = 0``, ``x`` frozen,
  friction equal to ``f``), beyond it the stage slips in the direction of ``f``;
* while stuck, ``|f(t)|`` is scanned at a step fitted to the bandwidth of ``tau1`` and the
  instant it exceeds the limit is found by bracketing, so break-away happens when the physics
  says, not at the next sample.

``tau2`` is held constant over each :meth:`StickSlipPlant.advance` call (zero-order hold);
``tau1`` is evaluated continuously. No smoothing of ``sgn`` and no fixed-step chattering.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from friction_control.physics.forces import ExternalForce, ZeroForce
from friction_control.physics.friction import FrictionModel

# Dormand-Prince 5(4) tableau.
_C2, _C3, _C4, _C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
_A21 = 1 / 5
_A31, _A32 = 3 / 40, 9 / 40
_A41, _A42, _A43 = 44 / 45, -56 / 15, 32 / 9
_A51, _A52, _A53, _A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
_A61, _A62, _A63, _A64, _A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
_B1, _B3, _B4, _B5, _B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
_E1, _E3, _E4, _E5, _E6, _E7 = (71 / 57600, -71 / 16695, 71 / 1920, -17253 / 339200,
                                22 / 525, -1 / 40)
# Five-point Gauss-Legendre rule on [0, 1], for time integrals while stuck.
_GL_NODES = (0.04691007703066800, 0.23076534494715845, 0.5, 0.76923465505284155,
             0.95308992296933200)
_GL_WEIGHTS = (0.11846344252809454, 0.23931433524968324, 0.28444444444444444,
               0.23931433524968324, 0.11846344252809454)

EVENT_TIME_TOLERANCE = 1e-13
"""Width (s) to which zero-velocity and break-away instants are located."""
MAX_STEP = 0.05
"""Longest slip step (s): keeps a step from spanning two velocity reversals."""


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


@dataclass(frozen=True)
class PlantState:
    """Where the stage is: time (s), position (m), velocity (m/s), and whether it sticks."""

    t: float
    x: float
    v: float
    stuck: bool


@dataclass(frozen=True)
class IntervalReport:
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

    >>> from friction_control.physics.friction import FrictionModel, CoulombFriction
    >>> plant = StickSlipPlant(PlantParameters(friction=FrictionModel(CoulombFriction(1.0))))
    >>> report = plant.advance(0.01, tau2=0.5)   # below break-away: stays stuck
    >>> plant.state.stuck, plant.state.x
    (True, 0.0)
    """

    def __init__(self, params: PlantParameters, external_force: ExternalForce | None = None,
                 *, x0: float = 0.0, v0: float = 0.0, t0: float = 0.0,
                 rtol: float = 1e-11, atol: float = 1e-13) -> None:
        for name, value in (('x0', x0), ('v0', v0), ('t0', t0)):
            if not math.isfinite(value):
                raise ValueError(f'initial {name} must be finite, got {value}')
        self.params = params
        self.external_force = external_force if external_force is not None else ZeroForce()
        self.rtol = rtol
        self.atol = atol
        self._t = float(t0)
        self._x = float(x0)
        self._v = float(v0)
        self._stuck = False
        self._direction = 1.0 if v0 >= 0.0 else -1.0
        self._h = 1e-3
        self._hold_until = -math.inf
        self.zero_crossings = 0
        """Number of zero-velocity events so far (stops and reversals)."""
        if self._v == 0.0:
            self._settle(self._t, 0.0)

    # -- public API ------------------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        return PlantState(self._t, self._x, self._v, self._stuck)

    def friction_now(self, tau2: float) -> float:
        """Friction (N) acting at the current state while the actuator delivers ``tau2``.

        Sticking friction is whatever balances the applied force (within the static limit).
        """
        if self._stuck:
            return self._applied(self._t, self._x, tau2)
        return self.params.friction.sliding_force(self._x, self._v, self._direction)

    def saturate(self, tau2: float) -> float:
        """The force the actuator actually delivers for command ``tau2``."""
        limit = self.params.force_limit
        return max(-limit, min(limit, tau2))

    def advance(self, t_end: float, tau2: float) -> IntervalReport:
        """Integrate from the current time to ``t_end`` holding the command ``tau2`` (N).

        :raises ValueError: for a non-finite command or a ``t_end`` in the past.
        """
        if not math.isfinite(tau2):
            raise ValueError(f'command force must be finite, got {tau2}')
        if not (t_end >= self._t):
            raise ValueError(f'cannot integrate backwards from t={self._t} to t={t_end}')
        u = self.saturate(float(tau2))
        t_start = self._t
        acc = _Accumulator()
        force = self.external_force
        stops = [b for b in force.breakpoints(t_start, t_end)] + [t_end]
        for t_stop in stops:
            self._settle(self._t, u)
            while self._t < t_stop:
                if self._stuck:
                    self._stick_until(t_stop, u, acc)
                else:
                    self._slip_until(t_stop, u, acc)
        span = t_end - t_start
        tau1_end = force(t_end)
        friction_end = self.friction_now(u)
        if span > 0.0:
            friction_mean, tau1_mean = acc.friction / span, acc.tau1 / span
        else:
            friction_mean, tau1_mean = friction_end, tau1_end
        return IntervalReport(t_start=t_start, t_end=t_end, applied_force=u,
                              friction_mean=friction_mean, tau1_mean=tau1_mean,
                              friction_end=friction_end, tau1_end=tau1_end,
                              stuck_time=acc.stuck_time)

    # -- modes -----------------------------------------------------------------------------
    def _applied(self, t: float, x: float, u: float) -> float:
        """Force other than friction on the stage: ``tau1 + tau2 - alpha x``."""
        return self.external_force(t) + u - self.params.stiffness * x

    def _settle(self, t: float, u: float) -> None:
        """At ``v = 0``: stick if the applied force is within the static limit, else slip."""
        if self._v != 0.0:
            self._stuck = False
            self._direction = 1.0 if self._v > 0.0 else -1.0
            return
        f = self._applied(t, self._x, u)
        if abs(f) <= self.params.friction.static_limit(self._x):
            self._stuck = True
        else:
            self._stuck = False
            self._direction = 1.0 if f > 0.0 else -1.0

    def _stick_until(self, t_stop: float, u: float, acc: '_Accumulator') -> None:
        """Hold ``x`` until ``t_stop`` or the first instant ``|f(t)|`` exceeds the limit."""
        x = self._x
        limit = self.params.friction.static_limit(x)
        offset = u - self.params.stiffness * x
        force = self.external_force

        def excess(t: float) -> float:
            return abs(force(t) + offset) - limit

        bandwidth = force.bandwidth
        scan = t_stop - self._t
        if bandwidth > 0.0:
            scan = min(scan, 0.05 / bandwidth)
        t_a = self._t
        t_break = None
        while t_a < t_stop:
            t_b = min(t_a + scan, t_stop)
            if excess(t_b) > 0.0:
                t_break = _first_root(excess, t_a, t_b)
                break
            t_a = t_b
        if t_break is not None and t_break < self._hold_until:
            t_break = min(self._hold_until, t_stop)
        t_end = t_stop if t_break is None else t_break
        span = t_end - self._t
        if span > 0.0:
            tau1_int = _integrate(force, self._t, t_end, scan)
            acc.tau1 += tau1_int
            acc.friction += tau1_int + offset * span
            acc.stuck_time += span
        self._t = t_end
        if t_break is not None:
            f = force(t_break) + offset
            self._stuck = False
            self._direction = 1.0 if f > 0.0 else -1.0

    def _slip_until(self, t_stop: float, u: float, acc: '_Accumulator') -> None:
        """Integrate one slip phase until ``t_stop`` or until the velocity reaches zero."""
        s = self._direction
        t, x, v = self._t, self._x, self._v
        from_rest = v == 0.0
        self._t_phase = t
        k1 = None
        while t < t_stop:
            h = min(self._h, t_stop - t)
            if h < 1e-15 * max(1.0, abs(t)):
                t = t_stop  # remainder below time resolution: nothing to integrate
                break
            x1, v1, fi, ti, err, k7 = self._rk_step(t, x, v, h, s, u, k1)
            scale_x = self.atol + self.rtol * max(abs(x), abs(x1))
            scale_v = self.atol + self.rtol * max(abs(v), abs(v1))
            ratio = max(abs(err[0]) / scale_x, abs(err[1]) / scale_v)
            if ratio > 1.0:
                self._h = h * max(0.2, 0.9 * ratio ** -0.2)
                continue
            if s * v1 <= 0.0:
                # The velocity reached zero inside this step: find the instant.
                theta = self._locate_stop(t, x, v, h, s, u, k1)
                hs = theta * h
                if hs > 0.0:
                    x1, v1, fi, ti, _, _ = self._rk_step(t, x, v, hs, s, u, k1)
                else:
                    x1, fi, ti = x, 0.0, 0.0
                acc.friction += fi
                acc.tau1 += ti
                self._t, self._x, self._v = t + hs, x1, 0.0
                self.zero_crossings += 1
                if from_rest and self._t - self._t_phase <= EVENT_TIME_TOLERANCE:
                    # Grazing break-away: the force touched the limit and fell back before
                    # any motion. Stick, and guarantee progress past this instant.
                    self._stuck = True
                    self._hold_until = self._t + 10 * EVENT_TIME_TOLERANCE
                else:
                    self._settle(self._t, u)
                return
            acc.friction += fi
            acc.tau1 += ti
            t, x, v, k1 = t + h, x1, v1, k7
            if h == self._h:
                self._h = min(MAX_STEP, h * min(5.0, 0.9 * max(ratio, 1e-10) ** -0.2))
        self._t, self._x, self._v = t_stop, x, v

    def _locate_stop(self, t: float, x: float, v: float, h: float, s: float, u: float,
                     k1: tuple[float, float, float] | None) -> float:
        """Fraction of the step ``h`` at which ``s v`` first reaches 0 (Illinois method)."""
        lo, hi = 0.0, 1.0
        g_lo, g_hi = s * v, s * self._rk_step(t, x, v, h, s, u, k1)[1]
        if g_lo <= 0.0:
            return 0.0
        side = 0
        for _ in range(200):
            if (hi - lo) * h <= EVENT_TIME_TOLERANCE:
                break
            mid = hi - g_hi * (hi - lo) / (g_hi - g_lo)
            if not (lo < mid < hi):
                mid = 0.5 * (lo + hi)
            g_mid = s * self._rk_step(t, x, v, mid * h, s, u, k1)[1]
            if g_mid > 0.0:
                lo, g_lo = mid, g_mid
                if side == -1:
                    g_hi *= 0.5
                side = -1
            else:
                hi, g_hi = mid, g_mid
                if side == 1:
                    g_lo *= 0.5
                side = 1
        return hi

    def _rhs(self, t: float, x: float, v: float, s: float,
             u: float) -> tuple[float, float, float]:
        """Acceleration, friction and ``tau1`` while sliding in direction ``s``."""
        tau1 = self.external_force(t)
        friction = self.params.friction.sliding_force(x, v, s)
        a = (tau1 + u - self.params.stiffness * x - friction) / self.params.mass
        return a, friction, tau1

    def _rk_step(self, t: float, x: float, v: float, h: float, s: float, u: float,
                 k1: tuple[float, float, float] | None):
        """One Dormand-Prince step; returns new x, v, integrals of F and tau1, error, last k."""
        rhs = self._rhs
        if k1 is None:
            k1 = rhs(t, x, v, s, u)
        a1, f1, q1 = k1
        v1 = v
        x2, v2 = x + h * _A21 * v1, v + h * _A21 * a1
        a2, f2, q2 = rhs(t + _C2 * h, x2, v2, s, u)
        x3 = x + h * (_A31 * v1 + _A32 * v2)
        v3 = v + h * (_A31 * a1 + _A32 * a2)
        a3, f3, q3 = rhs(t + _C3 * h, x3, v3, s, u)
        x4 = x + h * (_A41 * v1 + _A42 * v2 + _A43 * v3)
        v4 = v + h * (_A41 * a1 + _A42 * a2 + _A43 * a3)
        a4, f4, q4 = rhs(t + _C4 * h, x4, v4, s, u)
        x5 = x + h * (_A51 * v1 + _A52 * v2 + _A53 * v3 + _A54 * v4)
        v5 = v + h * (_A51 * a1 + _A52 * a2 + _A53 * a3 + _A54 * a4)
        a5, f5, q5 = rhs(t + _C5 * h, x5, v5, s, u)
        x6 = x + h * (_A61 * v1 + _A62 * v2 + _A63 * v3 + _A64 * v4 + _A65 * v5)
        v6 = v + h * (_A61 * a1 + _A62 * a2 + _A63 * a3 + _A64 * a4 + _A65 * a5)
        a6, f6, q6 = rhs(t + h, x6, v6, s, u)
        x_new = x + h * (_B1 * v1 + _B3 * v3 + _B4 * v4 + _B5 * v5 + _B6 * v6)
        v_new = v + h * (_B1 * a1 + _B3 * a3 + _B4 * a4 + _B5 * a5 + _B6 * a6)
        k7 = rhs(t + h, x_new, v_new, s, u)
        a7, f7, q7 = k7
        err_x = h * (_E1 * v1 + _E3 * v3 + _E4 * v4 + _E5 * v5 + _E6 * v6 + _E7 * v_new)
        err_v = h * (_E1 * a1 + _E3 * a3 + _E4 * a4 + _E5 * a5 + _E6 * a6 + _E7 * a7)
        f_int = h * (_B1 * f1 + _B3 * f3 + _B4 * f4 + _B5 * f5 + _B6 * f6)
        q_int = h * (_B1 * q1 + _B3 * q3 + _B4 * q4 + _B5 * q5 + _B6 * q6)
        return x_new, v_new, f_int, q_int, (err_x, err_v), k7


@dataclass
class _Accumulator:
    """Running time integrals over one hold interval."""

    friction: float = 0.0
    tau1: float = 0.0
    stuck_time: float = 0.0


def _first_root(g, t_a: float, t_b: float) -> float:
    """Instant in ``(t_a, t_b]`` where ``g`` turns positive (``g(t_a) <= 0 < g(t_b)``)."""
    g_a, g_b = g(t_a), g(t_b)
    side = 0
    while t_b - t_a > EVENT_TIME_TOLERANCE:
        mid = t_b - g_b * (t_b - t_a) / (g_b - g_a) if g_b != g_a else 0.5 * (t_a + t_b)
        if not (t_a < mid < t_b):
            mid = 0.5 * (t_a + t_b)
        if mid in (t_a, t_b):
            break
        g_m = g(mid)
        if g_m > 0.0:
            t_b, g_b = mid, g_m
            if side == 1:
                g_a *= 0.5
            side = 1
        else:
            t_a, g_a = mid, g_m
            if side == -1:
                g_b *= 0.5
            side = -1
    return t_b


def _integrate(f, t0: float, t1: float, panel: float) -> float:
    """Composite five-point Gauss-Legendre integral of ``f`` over ``[t0, t1]``."""
    n = max(1, math.ceil((t1 - t0) / panel - 1e-12)) if panel > 0.0 else 1
    width = (t1 - t0) / n
    total = 0.0
    for i in range(n):
        a = t0 + i * width
        total += width * sum(w * f(a + z * width) for z, w in zip(_GL_NODES, _GL_WEIGHTS))
    return total


__all__ = ['PlantParameters', 'PlantState', 'IntervalReport', 'StickSlipPlant',
           'merge_reports', 'EVENT_TIME_TOLERANCE']
