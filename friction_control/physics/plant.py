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

**Closed form** (``method='auto'``, the default, wherever it applies): where a slip phase's
ODE is linear (no Stribeck term, viscous friction only on a constant load, a load piecewise
linear in ``x``, ``tau1`` sinusoids and piecewise-linear profiles) the plant evaluates its exact
solution, :mod:`~friction_control.physics.closed_form`. Sticking and break-away are the same
code either way. Everything else (the Stribeck term, viscous friction on a varying load) runs
the Dormand-Prince integrator on the force and friction objects; ``method='general'`` runs it
everywhere, the reference path. The compiled engine runs the same integrator on the plant's
standard form in numbers (:func:`standard_model`: the objects' own functions, bit for bit).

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
from friction_control.physics.closed_form import ClosedForm, whole_interval
from friction_control.physics.forces import ExternalForce, ZeroForce
from friction_control.physics.friction import FrictionModel
from friction_control.physics.stickslip import (EVENT_TIME_TOLERANCE, MAX_STEP, SlipModel,
                                                SlipState, StandardPlant)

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
    :param friction: the friction law F(x, x'); a
        :class:`~friction_control.physics.lugre.LuGreFriction` (friction with memory) makes
        the plant a :class:`~friction_control.physics.lugre.LuGreStage` instead of a
        :class:`StickSlipPlant` (:class:`~friction_control.sim.sampled_plant.SampledPlant`).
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
        if not isinstance(params.friction, FrictionModel):
            raise TypeError(f'StickSlipPlant takes a static FrictionModel, got a '
                            f'{type(params.friction).__name__} (LuGre friction: LuGreStage)')
        self.params = params
        self.external_force = external_force if external_force is not None else ZeroForce()
        self.rtol = rtol
        self.atol = atol
        self.method = method
        self._closed = ClosedForm.build(params, self.external_force) if method == 'auto' else None
        self.integrator = 'closed_form' if self._closed is not None else 'dormand_prince'
        """What integrates the slip phases: ``'closed_form'`` or ``'dormand_prince'``."""
        terms = self.external_force.closed_form()
        self._kinked = terms is None or bool(terms.profiles)
        """Whether tau1 may have breakpoints (a force without profiles has none)."""
        if self._closed is not None:
            self.model = _object_model(params, self.external_force, rtol, atol,
                                       self._closed.tau1_integral)
        else:
            self.model = _object_model(params, self.external_force, rtol, atol)
        """The plant as :mod:`~friction_control.physics.stickslip`'s functions take it: its
        force and friction objects (the standard form, :func:`standard_model`, is the
        compiled loop's; as Python its packed arithmetic is the slower)."""
        direction = 1.0 if v0 >= 0.0 else -1.0
        stuck = False
        if v0 == 0.0:
            stuck, direction = ss.settle(self.model, float(t0), float(x0), 0.0, 0.0, direction)
        self._state = SlipState(float(t0), float(x0), float(v0), stuck, direction, 1e-3,
                                -math.inf, 0, 0)

    # -- public API ------------------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        s = self._state
        return PlantState(s.t, s.x, s.v, s.stuck)

    @property
    def zero_crossings(self) -> int:
        """Number of zero-velocity events so far (stops and reversals)."""
        return self._state.zero_crossings

    def slip_state(self) -> SlipState:
        """The state as :mod:`~friction_control.physics.stickslip`'s functions take it."""
        return self._state

    def position_velocity(self) -> tuple[float, float]:
        """``(x, v)`` now: what a sample reads, without building a :class:`PlantState`."""
        return self._state.x, self._state.v

    def friction_now(self, tau2: float) -> float:
        """Friction (N) acting at the current state while the actuator delivers ``tau2``.

        Sticking friction is whatever balances the applied force (within the static limit).
        """
        s = self._state
        return ss.friction_now(self.model, s.t, s.x, s.v, s.stuck, s.direction, tau2)

    def saturate(self, tau2: float) -> float:
        """The force the actuator actually delivers for command ``tau2``."""
        return ss.saturate(tau2, self.params.force_limit)

    def advance(self, t_end: float, tau2: float) -> IntervalReport:
        """Integrate from the current time to ``t_end`` holding the command ``tau2`` (N).

        :raises ValueError: for a non-finite command or a ``t_end`` in the past.
        :raises PlantDivergedError: when the state would leave the float range (it is kept as
            it was before the call).
        """
        before = self._state
        if not math.isfinite(tau2):
            raise ValueError(f'command force must be finite, got {tau2}')
        if not (t_end >= before.t):
            raise ValueError(f'cannot integrate backwards from t={before.t} to t={t_end}')
        u = self.saturate(float(tau2))
        if self._closed is not None and not before.stuck and not self._kinked:
            report = self._closed_interval(t_end, u)
            if report is not None:
                return report
        stops = self.external_force.breakpoints(before.t, t_end) if self._kinked else []
        stops.append(t_end)
        if self._closed is not None:  # its series may overflow: a divergence, reported below
            with np.errstate(over='ignore', invalid='ignore'):
                ok, after, means = ss.close_interval(self.model, self._closed, before, stops,
                                                     len(stops), u)
        else:
            ok, after, means = ss.close_interval(self.model, None, before, stops, len(stops),
                                                 u)
        if not ok:
            raise PlantDivergedError(ss.diverged_message(after.x, after.v, t_end, before.x,
                                                         before.v, before.t, u))
        self._state = after
        # Positional: a named tuple's keyword construction costs three times as much.
        return IntervalReport(before.t, t_end, u, *means)

    # -- the closed form's shortcut -----------------------------------------------------------
    def _closed_interval(self, t_end: float, u: float) -> IntervalReport | None:
        """The whole interval as one closed-form step, when it is one
        (:func:`~friction_control.physics.closed_form.whole_interval`); ``None`` (nothing done)
        otherwise, and :meth:`advance` takes the general loop."""
        s = self._state
        step = whole_interval(self._closed, s.t, s.x, s.v, t_end, u)
        if step is None:
            return None
        x1, v1, direction, friction_int, tau1_int = step
        self._state = SlipState(t_end, x1, v1, s.stuck, direction, s.h_step, s.hold_until, 0,
                                s.zero_crossings)
        means = ss.interval_means(self.model, s.t, t_end, t_end, x1, v1, False, direction, u,
                                  friction_int, tau1_int, 0.0)
        return IntervalReport(s.t, t_end, u, *means)


# -- the plant as the stick-slip functions take it ----------------------------------------
def standard_parameters(params: PlantParameters, force: ExternalForce) -> StandardPlant | None:
    """The plant in :mod:`~friction_control.physics.stickslip`'s standard form (numbers: what
    the compiled loop runs), or ``None`` where a load or force is of a kind of its own (one
    the Python engine alone runs)."""
    law, forcing = params.friction.law(), force.forcing()
    if law is None or forcing is None:
        return None
    return StandardPlant(float(params.mass), float(params.stiffness), law, forcing)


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


__all__ = ['PlantDivergedError', 'PlantParameters', 'PlantState', 'IntervalReport',
           'StickSlipPlant', 'merge_reports', 'EVENT_TIME_TOLERANCE', 'MAX_STEP', 'METHODS']
