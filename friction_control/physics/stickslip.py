"""The event-driven stick-slip algorithm of :mod:`~friction_control.physics.plant`, as plain
functions of scalars.

:class:`~friction_control.physics.plant.StickSlipPlant` keeps the state and runs these
functions as ordinary Python (in the plant node and in ``simulate``); the compiled offline loop
(:mod:`friction_control.sim.compiled`) runs the very same functions compiled, so the two give
the same numbers bit for bit. Hence the style: no objects, closures or optional arguments,
only floats, ints, bools, tuples and the model's functions; a state goes in and comes out as
scalars.

A plant enters as a :class:`SlipModel`: its forces as functions of an opaque parameter
tuple ``p`` (Python objects for a general plant, plain floats for the compiled one), the
stiffness the algorithm reads itself, the bandwidth of ``tau1`` and the integrator's
tolerances.
"""
from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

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


class SlipModel(NamedTuple):
    """What the algorithm needs of a plant.

    ``tau1(t, p)``, ``static_limit(x, p)`` (``phi(x)(beta1 + beta2)``),
    ``sliding_force(x, v, s, p)``, ``rhs(t, x, v, s, u, p)`` (acceleration, friction and
    ``tau1`` while sliding in direction ``s`` under the command ``u``) and
    ``tau1_integral(t0, t1, panel, p)`` (``int tau1 dt``); ``p`` is passed through untouched.
    """

    tau1: Callable[[float, Any], float]
    static_limit: Callable[[float, Any], float]
    sliding_force: Callable[[float, float, float, Any], float]
    rhs: Callable[[float, float, float, float, float, Any], tuple[float, float, float]]
    tau1_integral: Callable[[float, float, float, Any], float]
    p: Any
    stiffness: float
    """alpha (N/m)."""
    bandwidth: float
    """How fast ``tau1`` can change (rad/s); 0 for a constant."""
    rtol: float
    atol: float


# -- the plant's standard form, in floats -------------------------------------------------
# p = (mass, alpha, beta1, beta2, mu, beta3, linear_load, k, phi, amplitude, omega, phase):
# a constant load phi (linear_load 0) or the paper's 1 + k x cut off at 0 (linear_load 1),
# tau1 = amplitude sin(omega t + phase) (amplitude 0: none). Each expression is the one of
# friction.py and forces.py, in the same order, so the bits are those of the objects.
def standard_tau1(t: float, p: tuple) -> float:
    """``tau1(t)`` of the standard form."""
    amplitude = p[9]
    return amplitude * math.sin(p[10] * t + p[11]) if amplitude else 0.0


def standard_load(x: float, p: tuple) -> float:
    """``phi(x)`` of the standard form."""
    if p[6]:
        value = 1.0 + p[7] * x
        return value if value > 0.0 else 0.0
    return p[8]


def standard_static_limit(x: float, p: tuple) -> float:
    return standard_load(x, p) * (p[2] + p[3])


def standard_sliding_force(x: float, v: float, s: float, p: tuple) -> float:
    return standard_load(x, p) * (s * (p[2] + p[3] * math.exp(-p[4] * abs(v))) + p[5] * v)


def standard_rhs(t: float, x: float, v: float, s: float, u: float,
                 p: tuple) -> tuple[float, float, float]:
    """Acceleration, friction and ``tau1``: :func:`standard_tau1`, :func:`standard_load` and
    :func:`standard_sliding_force` written out in one body (seven calls a Dormand-Prince
    step; as Python the calls would cost more than the arithmetic)."""
    mass, alpha, beta1, beta2, mu, beta3, linear, k, phi, amplitude, omega, phase = p
    tau1 = amplitude * math.sin(omega * t + phase) if amplitude else 0.0
    if linear:
        load = 1.0 + k * x
        if not load > 0.0:
            load = 0.0
    else:
        load = phi
    f = load * (s * (beta1 + beta2 * math.exp(-mu * abs(v))) + beta3 * v)
    return (tau1 + u - alpha * x - f) / mass, f, tau1


def standard_tau1_integral(t0: float, t1: float, panel: float, p: tuple) -> float:
    return integrate(standard_tau1, p, t0, t1, panel)


# -- root finding and quadrature ----------------------------------------------------------
def first_root(g: Callable, args: Any, t_a: float, t_b: float) -> float:
    """Instant in ``(t_a, t_b]`` where ``g(t, args)`` turns positive (``g(t_a) <= 0 <
    g(t_b)``), by the Illinois method to :data:`EVENT_TIME_TOLERANCE`."""
    g_a, g_b = g(t_a, args), g(t_b, args)
    side = 0
    while t_b - t_a > EVENT_TIME_TOLERANCE:
        mid = t_b - g_b * (t_b - t_a) / (g_b - g_a) if g_b != g_a else 0.5 * (t_a + t_b)
        if not (t_a < mid < t_b):
            mid = 0.5 * (t_a + t_b)
        if mid == t_a or mid == t_b:
            break
        g_m = g(mid, args)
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


def bracketed_root(g: Callable, args: Any, lo: float, hi: float, g_lo: float, g_hi: float,
                   scale: float) -> float:
    """Where ``g(., args)`` turns non-positive in ``(lo, hi]`` (``g(lo) >= 0 >= g(hi)``),
    located to :data:`EVENT_TIME_TOLERANCE` by the Illinois method; the end at which
    ``g <= 0``.

    :param g_lo: ``g(lo)`` when it is known better than ``g`` computes it (or already known),
        NaN to compute it; ``g_hi`` likewise.
    :param scale: seconds per unit of the variable (a fraction of a step of ``scale`` s), so
        that the tolerance stays one of time.
    """
    if math.isnan(g_lo):
        g_lo = g(lo, args)
    if math.isnan(g_hi):
        g_hi = g(hi, args)
    if g_lo <= 0.0:
        return lo
    side = 0
    for _ in range(200):
        if (hi - lo) * scale <= EVENT_TIME_TOLERANCE:
            break
        mid = hi - g_hi * (hi - lo) / (g_hi - g_lo) if g_hi != g_lo else 0.5 * (lo + hi)
        if not (lo < mid < hi):
            mid = 0.5 * (lo + hi)
        if mid == lo or mid == hi:
            break
        g_mid = g(mid, args)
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


def integrate(f: Callable, p: Any, t0: float, t1: float, panel: float) -> float:
    """Composite five-point Gauss-Legendre integral of ``f(t, p)`` over ``[t0, t1]``."""
    n = max(1, math.ceil((t1 - t0) / panel - 1e-12)) if panel > 0.0 else 1
    width = (t1 - t0) / n
    total = 0.0
    for i in range(n):
        a = t0 + i * width
        panel_sum = 0.0
        for j in range(5):
            panel_sum += _GL_WEIGHTS[j] * f(a + _GL_NODES[j] * width, p)
        total += width * panel_sum
    return total


# -- the phases ---------------------------------------------------------------------------
def applied_force(model: SlipModel, t: float, x: float, u: float) -> float:
    """Force other than friction on the stage: ``tau1 + tau2 - alpha x``."""
    return model.tau1(t, model.p) + u - model.stiffness * x


def friction_now(model: SlipModel, t: float, x: float, v: float, stuck: bool,
                 direction: float, u: float) -> float:
    """Friction (N) at the state while the actuator delivers ``u``: while stuck, whatever
    balances the applied force."""
    if stuck:
        return applied_force(model, t, x, u)
    return model.sliding_force(x, v, direction, model.p)


def settle(model: SlipModel, t: float, x: float, v: float, u: float,
           direction: float) -> tuple[bool, float]:
    """``(stuck, direction)``: at ``v = 0`` stick if the applied force is within the static
    limit, else slip the way it pushes; moving, keep moving."""
    if v != 0.0:
        return False, 1.0 if v > 0.0 else -1.0
    f = applied_force(model, t, x, u)
    if abs(f) <= model.static_limit(x, model.p):
        return True, direction
    return False, 1.0 if f > 0.0 else -1.0


def end_phase_at_rest(model: SlipModel, from_rest: bool, t_phase: float, t: float, x: float,
                      u: float, direction: float, hold_until: float, grazes: int,
                      zero_crossings: int) -> tuple[bool, float, float, int, int]:
    """After ``v`` reached zero at ``t``: stick or go on, as the force decides;
    ``(stuck, direction, hold_until, grazes, zero_crossings)``.

    A grazing break-away (the force touched the limit and fell back before any motion)
    sticks and holds for a moment, to guarantee progress past this instant. The hold
    doubles with each graze in a row: a force whose excess over the limit moves nothing
    (it rounds to no acceleration: a constant force one ulp above the limit, a subnormal
    command on a frictionless stage) would otherwise re-break every 1e-12 s forever.
    """
    zero_crossings += 1
    if from_rest and t - t_phase <= EVENT_TIME_TOLERANCE:
        hold_until = t + 10 * EVENT_TIME_TOLERANCE * 2.0 ** min(grazes, 64)
        return True, direction, hold_until, grazes + 1, zero_crossings
    stuck, direction = settle(model, t, x, 0.0, u, direction)
    return stuck, direction, hold_until, 0, zero_crossings


def _excess(t: float, args: tuple) -> float:
    model, offset, limit = args
    return abs(model.tau1(t, model.p) + offset) - limit


def stick_until(model: SlipModel, t: float, x: float, t_stop: float, u: float,
                direction: float, hold_until: float, friction_int: float, tau1_int: float,
                stuck_time: float) -> tuple[float, bool, float, float, float, float]:
    """Hold ``x`` until ``t_stop`` or the first instant ``|f(t)|`` exceeds the limit;
    ``(t, stuck, direction, friction_int, tau1_int, stuck_time)``, the integrals summed on."""
    limit = model.static_limit(x, model.p)
    offset = u - model.stiffness * x
    args = (model, offset, limit)
    bandwidth = model.bandwidth
    scan = t_stop - t
    if bandwidth > 0.0:
        scan = min(scan, 0.05 / bandwidth)
    t_a = t
    broke = False
    t_break = t_stop
    while t_a < t_stop:
        t_b = min(t_a + scan, t_stop)
        if _excess(t_b, args) > 0.0:
            t_break = first_root(_excess, args, t_a, t_b)
            broke = True
            break
        t_a = t_b
    if broke and t_break < hold_until:
        t_break = min(hold_until, t_stop)
    t_end = t_break if broke else t_stop
    span = t_end - t
    if span > 0.0:
        tau1_span = model.tau1_integral(t, t_end, scan, model.p)
        tau1_int += tau1_span
        friction_int += tau1_span + offset * span
        stuck_time += span
    if broke:
        f = model.tau1(t_break, model.p) + offset
        return t_end, False, 1.0 if f > 0.0 else -1.0, friction_int, tau1_int, stuck_time
    return t_end, True, direction, friction_int, tau1_int, stuck_time


def rk_step(model: SlipModel, t: float, x: float, v: float, h: float, s: float, u: float,
            a1: float, f1: float, q1: float) -> tuple[float, float, float, float, float,
                                                      float, float, float, float]:
    """One Dormand-Prince step from ``(x, v)`` with first stage ``(a1, f1, q1)``; returns new
    ``x, v``, the integrals of F and tau1, the error of ``x`` and ``v`` and the last stage
    (the next step's first)."""
    rhs, p = model.rhs, model.p
    v1 = v
    x2, v2 = x + h * _A21 * v1, v + h * _A21 * a1
    a2, f2, q2 = rhs(t + _C2 * h, x2, v2, s, u, p)
    x3 = x + h * (_A31 * v1 + _A32 * v2)
    v3 = v + h * (_A31 * a1 + _A32 * a2)
    a3, f3, q3 = rhs(t + _C3 * h, x3, v3, s, u, p)
    x4 = x + h * (_A41 * v1 + _A42 * v2 + _A43 * v3)
    v4 = v + h * (_A41 * a1 + _A42 * a2 + _A43 * a3)
    a4, f4, q4 = rhs(t + _C4 * h, x4, v4, s, u, p)
    x5 = x + h * (_A51 * v1 + _A52 * v2 + _A53 * v3 + _A54 * v4)
    v5 = v + h * (_A51 * a1 + _A52 * a2 + _A53 * a3 + _A54 * a4)
    a5, f5, q5 = rhs(t + _C5 * h, x5, v5, s, u, p)
    x6 = x + h * (_A61 * v1 + _A62 * v2 + _A63 * v3 + _A64 * v4 + _A65 * v5)
    v6 = v + h * (_A61 * a1 + _A62 * a2 + _A63 * a3 + _A64 * a4 + _A65 * a5)
    a6, f6, q6 = rhs(t + h, x6, v6, s, u, p)
    x_new = x + h * (_B1 * v1 + _B3 * v3 + _B4 * v4 + _B5 * v5 + _B6 * v6)
    v_new = v + h * (_B1 * a1 + _B3 * a3 + _B4 * a4 + _B5 * a5 + _B6 * a6)
    a7, f7, q7 = rhs(t + h, x_new, v_new, s, u, p)
    err_x = h * (_E1 * v1 + _E3 * v3 + _E4 * v4 + _E5 * v5 + _E6 * v6 + _E7 * v_new)
    err_v = h * (_E1 * a1 + _E3 * a3 + _E4 * a4 + _E5 * a5 + _E6 * a6 + _E7 * a7)
    f_int = h * (_B1 * f1 + _B3 * f3 + _B4 * f4 + _B5 * f5 + _B6 * f6)
    q_int = h * (_B1 * q1 + _B3 * q3 + _B4 * q4 + _B5 * q5 + _B6 * q6)
    return x_new, v_new, f_int, q_int, err_x, err_v, a7, f7, q7


def _speed_rate(tau: float, args: tuple) -> float:
    """``-s a`` at ``tau`` into a step: where it turns non-positive, ``|v|`` is least."""
    model, t, x, v, s, u, a1, f1, q1 = args
    return -s * rk_step(model, t, x, v, tau, s, u, a1, f1, q1)[6]


def _speed(theta: float, args: tuple) -> float:
    """``s v`` a fraction ``theta`` into a step of ``h``."""
    model, t, x, v, h, s, u, a1, f1, q1 = args
    return s * rk_step(model, t, x, v, theta * h, s, u, a1, f1, q1)[1]


def _speed_from_rest(theta: float, args: tuple) -> float:
    """``s v / theta``: from rest, positive while the stage slips away."""
    model, t, x, v, h, s, u, a1, f1, q1 = args
    return s * rk_step(model, t, x, v, theta * h, s, u, a1, f1, q1)[1] / theta


def locate_stop(model: SlipModel, t: float, x: float, v: float, h: float, s: float, u: float,
                a1: float, f1: float, q1: float) -> float:
    """Fraction of the step ``h`` at which ``s v`` first reaches 0 (Illinois method).

    From rest (``v = 0`` at the step's start, after a break-away) the search runs on
    ``s v / theta``, which starts at ``s a > 0``: on ``s v`` itself, zero at both ends, a
    short slip that ends inside the step would count as no motion at all.
    """
    args = (model, t, x, v, h, s, u, a1, f1, q1)
    g_hi = s * rk_step(model, t, x, v, h, s, u, a1, f1, q1)[1]
    if v == 0.0:
        return bracketed_root(_speed_from_rest, args, 0.0, 1.0, s * a1, g_hi, h)
    return bracketed_root(_speed, args, 0.0, 1.0, s * v, g_hi, h)


def slip_until(model: SlipModel, t: float, x: float, v: float, direction: float, h_step: float,
               t_stop: float, u: float, hold_until: float, grazes: int, zero_crossings: int,
               friction_int: float, tau1_int: float):
    """Integrate one slip phase until ``t_stop`` or until the velocity reaches zero.

    Returns ``(t, x, v, stuck, direction, h_step, hold_until, grazes, zero_crossings,
    friction_int, tau1_int)``; ``h_step`` is the integrator's next step length.
    """
    s = direction
    from_rest = v == 0.0
    t_phase = t
    rtol, atol = model.rtol, model.atol
    a1, f1, q1 = model.rhs(t, x, v, s, u, model.p)
    while t < t_stop:
        h = min(h_step, t_stop - t)
        if h < 1e-15 * max(1.0, abs(t)):
            t = t_stop  # remainder below time resolution: nothing to integrate
            break
        x1, v1, fi, ti, err_x, err_v, a7, f7, q7 = rk_step(model, t, x, v, h, s, u, a1, f1, q1)
        scale_x = atol + rtol * max(abs(x), abs(x1))
        scale_v = atol + rtol * max(abs(v), abs(v1))
        ratio = max(abs(err_x) / scale_x, abs(err_v) / scale_v)
        if ratio > 1.0:
            h_step = h * max(0.2, 0.9 * ratio ** -0.2)
            continue
        span = h
        if s * v1 > 0.0 and v != 0.0 and s * a1 < 0.0 < s * a7:
            # |v| has a minimum inside the step; if it reaches zero there, the phase ends
            # before it (the sign of v at the step's end alone would step over it). Not
            # from rest: a start with s a <= 0 there is a grazing touch, the case below.
            h_min = bracketed_root(_speed_rate, (model, t, x, v, s, u, a1, f1, q1), 0.0, h,
                                   math.nan, math.nan, 1.0)
            if s * rk_step(model, t, x, v, h_min, s, u, a1, f1, q1)[1] <= 0.0:
                span = h_min
        if span < h or s * v1 <= 0.0:
            # The velocity reached zero inside this step: find the instant.
            theta = locate_stop(model, t, x, v, span, s, u, a1, f1, q1)
            hs = theta * span
            if hs > 0.0:
                x1, v1, fi, ti = rk_step(model, t, x, v, hs, s, u, a1, f1, q1)[:4]
            else:
                x1, fi, ti = x, 0.0, 0.0
            friction_int += fi
            tau1_int += ti
            t = t + hs
            stuck, direction, hold_until, grazes, zero_crossings = end_phase_at_rest(
                model, from_rest, t_phase, t, x1, u, direction, hold_until, grazes,
                zero_crossings)
            return (t, x1, 0.0, stuck, direction, h_step, hold_until, grazes, zero_crossings,
                    friction_int, tau1_int)
        friction_int += fi
        tau1_int += ti
        t, x, v, a1, f1, q1 = t + h, x1, v1, a7, f7, q7
        if h == h_step:
            h_step = min(MAX_STEP, h * min(5.0, 0.9 * max(ratio, 1e-10) ** -0.2))
    if v != 0.0:
        grazes = 0  # it moved
    return (t_stop, x, v, False, direction, h_step, hold_until, grazes, zero_crossings,
            friction_int, tau1_int)


def phases_until(model: SlipModel, t: float, x: float, v: float, stuck: bool, direction: float,
                 h_step: float, hold_until: float, grazes: int, zero_crossings: int,
                 t_stop: float, u: float, friction_int: float, tau1_int: float,
                 stuck_time: float):
    """Stick and slip phases from ``t`` up to ``t_stop`` under the command ``u``.

    Returns ``(t, x, v, stuck, direction, h_step, hold_until, grazes, zero_crossings,
    friction_int, tau1_int, stuck_time)``, the integrals summed on from the ones given.
    """
    stuck, direction = settle(model, t, x, v, u, direction)
    while t < t_stop:
        if stuck:
            t, stuck, direction, friction_int, tau1_int, stuck_time = stick_until(
                model, t, x, t_stop, u, direction, hold_until, friction_int, tau1_int,
                stuck_time)
        else:
            (t, x, v, stuck, direction, h_step, hold_until, grazes, zero_crossings,
             friction_int, tau1_int) = slip_until(
                model, t, x, v, direction, h_step, t_stop, u, hold_until, grazes,
                zero_crossings, friction_int, tau1_int)
    return (t, x, v, stuck, direction, h_step, hold_until, grazes, zero_crossings,
            friction_int, tau1_int, stuck_time)


KERNELS = (standard_tau1, standard_load, standard_static_limit, standard_sliding_force,
           standard_rhs, standard_tau1_integral, first_root, bracketed_root, integrate,
           applied_force, friction_now, settle, end_phase_at_rest, _excess, stick_until,
           rk_step, _speed_rate, _speed, _speed_from_rest, locate_stop, slip_until,
           phases_until)
"""Every function above, for the compiled loop to compile."""
