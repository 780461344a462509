"""LuGre friction on the stage, and the stiff integrator it needs, as plain functions of floats.

The model (Canudas de Wit, Olsson, Astrom, Lischinsky, IEEE TAC 40(3), 1995) with the normal
load ``phi(x)`` of the paper's eq. (3)::

    dz/dt = v - sigma0 |v| z / g(v),        g(v) = Fc + (Fs - Fc) exp(-|v / vs|^delta)
    F     = phi(x) [sigma0 z + sigma1 dz/dt + sigma2 v]
    m x'' = -alpha x + tau1(t) + tau2 - F

``z`` is the mean deflection of the contact's junctions (m). ``phi`` scales the force as a
whole: a load ``phi`` times larger makes ``phi`` times as many junctions of the same size, so
``sigma0``, ``sigma1`` and ``g`` all grow by ``phi`` and the junctions' steady deflection
``g / sigma0`` (their size) does not; the bristle equation is the same at every load
(``docs/lugre.md`` derives it). Steady sliding gives ``phi (g(v) sgn v + sigma2 v)``, the
paper's static law (3) when ``delta = 1``, ``vs = 1/mu``, ``Fc = beta1``, ``Fs = beta1 + beta2``
and ``sigma2 = beta3`` (:meth:`LuGreFriction.from_static`).

The system is stiff: while sliding, ``z`` relaxes at ``sigma0 |v| / g`` (1e5 1/s and more), and
the damping term feeds that rate into the acceleration. :func:`radau_step` is the three-stage
Radau IIA collocation method (order 5, L-stable, stiffly accurate; Hairer and Wanner, *Solving
Ordinary Differential Equations II*, IV.8) with simplified Newton on the analytic Jacobian and
the embedded error estimate of RADAU5; :func:`lugre_until` steps it adaptively over a hold
interval of a constant command (zero-order hold). ``|v|`` has a kink at ``v = 0``: each phase
of one direction of motion ``s`` integrates the smooth ``s v`` in its place, and the instant
``v`` reaches zero is located (to 1e-13 s, on fresh steps) and starts the next phase, so no
step straddles the kink.

The arithmetic is in the style of :mod:`~friction_control.physics.stickslip` (no objects,
closures or optional arguments, only floats, ints, bools, tuples and the model's functions,
called through :data:`HANDLES`), so that the compiled loop
(:mod:`friction_control.sim.compiled`) runs the very same functions: :class:`LuGreStage` runs
them as Python, the compiled engine compiles them on the stage's record, and the two give
the same numbers bit for bit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

from friction_control.physics.forces import ExternalForce, SineForce, ZeroForce
from friction_control.physics.friction import (ConstantLoad, FrictionModel, LinearLoad,
                                               NormalLoad)
from friction_control.physics.plant import (IntervalReport, PlantDivergedError,
                                            PlantParameters, PlantState)
from friction_control.physics.stickslip import EVENT_TIME_TOLERANCE, MAX_STEP

# -- Radau IIA, three stages (order 5); the constants of Hairer and Wanner's RADAU5 ---------
_S6 = 6.0 ** 0.5
_C1, _C2 = (4.0 - _S6) / 10.0, (4.0 + _S6) / 10.0
_B1, _B2, _B3 = (16.0 - _S6) / 36.0, (16.0 + _S6) / 36.0, 1.0 / 9.0
"""Quadrature weights (the last row of A: the method is stiffly accurate)."""
_E1, _E2, _E3 = (-13.0 - 7.0 * _S6) / 3.0, (-13.0 + 7.0 * _S6) / 3.0, -1.0 / 3.0
"""Embedded error estimate: ``(mu_r / h - J)^-1 (f(y0) + sum E_i Z_i / h)``."""
_MU_REAL = 3.0 + 3.0 ** (2.0 / 3.0) - 3.0 ** (1.0 / 3.0)
_MU_CR = 3.0 + 0.5 * (3.0 ** (1.0 / 3.0) - 3.0 ** (2.0 / 3.0))
_MU_CI = -0.5 * (3.0 ** (5.0 / 6.0) + 3.0 ** (7.0 / 6.0))
"""``A^-1`` has the real eigenvalue ``_MU_REAL`` and the pair ``_MU_CR +- i _MU_CI``."""
_T11, _T12, _T13 = 0.09443876248897524, -0.14125529502095421, 0.03002919410514742
_T21, _T22, _T23 = 0.25021312296533332, 0.20412935229379994, -0.38294211275726192
_T31, _T32, _T33 = 1.0, 1.0, 0.0
_TI11, _TI12, _TI13 = 4.17871859155190428, 0.32768282076106237, 0.52337644549944951
_TI21, _TI22, _TI23 = -4.17871859155190428, -0.32768282076106237, 0.47662355450055044
_TI31, _TI32, _TI33 = 0.50287263494578682, -2.57192694985560522, 0.59603920482822492
"""``A = T diag(...) T^-1``: the transformation that splits Newton's 9x9 system into one real
and one complex 3x3 system."""
NEWTON_MAXITER = 7
"""Newton iterations a step may take (RADAU5's default)."""
MIN_FACTOR, MAX_FACTOR = 0.2, 10.0

DEFAULT_RTOL = 1e-9
"""Relative tolerance of a step: of ``|x|``, ``|v|`` and of the bristle's range ``Fs/sigma0``
for ``z``."""
DEFAULT_ATOL = 1e-12
"""Absolute tolerance of a step for ``x`` (m) and ``v`` (m/s)."""


@dataclass(frozen=True)
class LuGreFriction:
    """The LuGre model's parameters and its force, for a normal-load shape ``phi(x)``.

    Defaults are the 1995 paper's example (its Table 1).

    :param coulomb_n: Coulomb level Fc (N), > 0.
    :param static_n: static (break-away) level Fs (N), >= Fc.
    :param stribeck_velocity_m_s: Stribeck velocity vs (m/s), > 0.
    :param sigma0_n_per_m: bristle stiffness sigma0 (N/m), > 0.
    :param sigma1_n_s_per_m: bristle damping sigma1 (N s/m), >= 0.
    :param sigma2_n_s_per_m: viscous friction sigma2 (N s/m), >= 0.
    :param stribeck_exponent: delta of ``exp(-|v/vs|^delta)``, >= 1 (2 in the paper; 1 makes
        the steady state the paper's eq. 2b).
    :param load: normal-load shape ``phi(x)`` (dimensionless).
    """

    coulomb_n: float = 1.0
    static_n: float = 1.5
    stribeck_velocity_m_s: float = 0.001
    sigma0_n_per_m: float = 1e5
    sigma1_n_s_per_m: float = math.sqrt(1e5)
    sigma2_n_s_per_m: float = 0.4
    stribeck_exponent: float = 2.0
    load: NormalLoad = field(default_factory=ConstantLoad)

    def __post_init__(self) -> None:
        checks = (('coulomb_n (Fc)', self.coulomb_n, self.coulomb_n > 0.0, '> 0 N'),
                  ('static_n (Fs)', self.static_n, self.static_n >= self.coulomb_n,
                   '>= coulomb_n'),
                  ('stribeck_velocity_m_s (vs)', self.stribeck_velocity_m_s,
                   self.stribeck_velocity_m_s > 0.0, '> 0 m/s'),
                  ('sigma0_n_per_m', self.sigma0_n_per_m, self.sigma0_n_per_m > 0.0,
                   '> 0 N/m'),
                  ('sigma1_n_s_per_m', self.sigma1_n_s_per_m, self.sigma1_n_s_per_m >= 0.0,
                   '>= 0 N s/m'),
                  ('sigma2_n_s_per_m', self.sigma2_n_s_per_m, self.sigma2_n_s_per_m >= 0.0,
                   '>= 0 N s/m'),
                  ('stribeck_exponent', self.stribeck_exponent, self.stribeck_exponent >= 1.0,
                   '>= 1'))
        for name, value, ok, bound in checks:
            if not (math.isfinite(value) and ok):
                raise ValueError(f'LuGre {name} must be finite and {bound}, got {value}')

    @classmethod
    def from_static(cls, friction: FrictionModel, sigma0_n_per_m: float,
                    sigma1_n_s_per_m: float, stribeck_exponent: float = 1.0) -> 'LuGreFriction':
        """The LuGre model whose steady sliding is ``friction`` (eq. 3) when the exponent is 1:
        ``Fc = beta1``, ``Fs = beta1 + beta2``, ``vs = 1/mu``, ``sigma2 = beta3``, the same
        load. ``mu = 0`` (a Stribeck term that never decays) has no LuGre counterpart."""
        beta1, beta2 = friction.coulomb.beta1, friction.stribeck.beta2
        mu = friction.stribeck.mu
        if beta2 > 0.0 and not mu > 0.0:
            raise ValueError('a Stribeck term with mu = 0 never decays: no Stribeck velocity')
        return cls(coulomb_n=beta1, static_n=beta1 + beta2,
                   stribeck_velocity_m_s=1.0 / mu if mu > 0.0 else 1.0,
                   sigma0_n_per_m=sigma0_n_per_m, sigma1_n_s_per_m=sigma1_n_s_per_m,
                   sigma2_n_s_per_m=friction.viscous.beta3,
                   stribeck_exponent=stribeck_exponent, load=friction.load)

    def parameters(self) -> tuple[float, float, float, float, float, float, float]:
        """``(Fc, Fs, vs, delta, sigma0, sigma1, sigma2)``: what the plain functions take."""
        return (self.coulomb_n, self.static_n, self.stribeck_velocity_m_s,
                self.stribeck_exponent, self.sigma0_n_per_m, self.sigma1_n_s_per_m,
                self.sigma2_n_s_per_m)

    @property
    def max_deflection(self) -> float:
        """``Fs / sigma0`` (m): ``|z|`` never leaves it once inside (the paper's property 1)."""
        return self.static_n / self.sigma0_n_per_m

    def stribeck_curve(self, v: float) -> float:
        """``g(v)`` (N): the dry friction of steady sliding at ``v``, at ``phi = 1``."""
        return stribeck(v, 1.0, self.coulomb_n, self.static_n, self.stribeck_velocity_m_s,
                        self.stribeck_exponent)[0]

    def steady_force(self, x: float, v: float) -> float:
        """Friction (N) of steady sliding at ``v``: ``phi(x) (g(v) sgn v + sigma2 v)``."""
        sgn = (v > 0.0) - (v < 0.0)
        return self.load(x) * (self.stribeck_curve(v) * sgn + self.sigma2_n_s_per_m * v)

    def steady_deflection(self, v: float) -> float:
        """``z`` (m) of steady sliding at ``v``: ``g(v) sgn(v) / sigma0``."""
        sgn = (v > 0.0) - (v < 0.0)
        return self.stribeck_curve(v) * sgn / self.sigma0_n_per_m

    def bristle_rate(self, v: float, z: float) -> float:
        """``dz/dt`` (m/s)."""
        s = 1.0 if v >= 0.0 else -1.0
        return bristle_rate(v, z, s, *self.parameters())

    def force(self, x: float, v: float, z: float) -> float:
        """Friction (N) at position ``x``, velocity ``v`` and deflection ``z``."""
        fc, fs, vs, delta, sigma0, sigma1, sigma2 = self.parameters()
        zdot = self.bristle_rate(v, z)
        return self.load(x) * (sigma0 * z + sigma1 * zdot + sigma2 * v)


# -- the model as plain functions -------------------------------------------------------------
class LuGreModel(NamedTuple):
    """What the integrator needs of a LuGre stage.

    ``tau1(t, force)`` the external force and ``load(x, load_p)`` the normal load as
    ``(phi, dphi/dx)``; ``p`` the stage and the model,
    ``(mass, alpha, Fc, Fs, vs, delta, sigma0, sigma1, sigma2)``; ``rtol`` and ``atol`` the
    step's tolerances (:data:`DEFAULT_RTOL`).
    """

    tau1: Callable[[float, Any], float]
    force: Any
    load: Callable[[float, Any], tuple[float, float]]
    load_p: Any
    p: tuple
    rtol: float
    atol: float


def stribeck(v: float, s: float, fc: float, fs: float, vs: float,
             delta: float) -> tuple[float, float]:
    """``g(v)`` and ``dg/dv``; at ``v = 0`` the slope on the side of the direction ``s``
    (nonzero only for ``delta = 1``, whose ``exp(-|v|/vs)`` has a corner there)."""
    if fs == fc:
        return fc, 0.0
    rho = abs(v) / vs
    side = s if v == 0.0 else (1.0 if v > 0.0 else -1.0)
    if delta == 2.0:
        e = math.exp(-(rho * rho))
        slope = -2.0 * rho
    elif delta == 1.0:
        e = math.exp(-rho)
        slope = -1.0
    else:
        e = math.exp(-(rho ** delta))
        slope = -delta * rho ** (delta - 1.0)
    return fc + (fs - fc) * e, (fs - fc) * e * slope * side / vs


def bristle_rate(v: float, z: float, s: float, fc: float, fs: float, vs: float, delta: float,
                 sigma0: float, sigma1: float, sigma2: float) -> float:
    """``dz/dt = v - sigma0 (s v) z / g(v)``: the bristle equation in a phase of direction
    ``s`` (``s v = |v|`` there)."""
    g = stribeck(v, s, fc, fs, vs, delta)[0]
    return v - (s * v) * sigma0 / g * z


def linear_load(x: float, load_p: tuple[float, float, float]) -> tuple[float, float]:
    """``(phi, dphi/dx)`` of a constant load or the paper's eq. (4); ``load_p`` is
    ``(linear, k, value)``: ``linear`` 0 for ``phi = value``, 1 for ``1 + k x`` cut off at 0."""
    if load_p[0]:
        value = 1.0 + load_p[1] * x
        return (value, load_p[1]) if value > 0.0 else (0.0, 0.0)
    return load_p[2], 0.0


def object_load(x: float, load: NormalLoad) -> tuple[float, float]:
    """``(phi, dphi/dx)`` of any load object (the slope by a central difference: it only
    steers Newton's iteration, the residual is exact)."""
    h = 1e-7 * max(1.0, abs(x))
    return (load_value(load, x),
            (load_value(load, x + h) - load_value(load, x - h)) / (2.0 * h))


def load_value(load: NormalLoad, x: float) -> float:
    """``phi(x)`` of a load object (its call; the compiled loop overloads it for the load in
    numbers)."""
    return load(x)


def sine_tau1(t: float, force: tuple[float, float, float, float, float]) -> float:
    """``A sin(Omega t + phase) + c0 + c1 t``; ``force`` is ``(A, Omega, phase, c0, c1)``: the
    paper's load and a steadily pulled spring (the stick-slip experiment)."""
    amplitude = force[0]
    ramp = force[3] + force[4] * t
    return amplitude * math.sin(force[1] * t + force[2]) + ramp if amplitude else ramp


def object_tau1(t: float, force: ExternalForce) -> float:
    """``tau1`` of any force object."""
    return force(t)


# -- the model's functions, as the algorithm calls them ------------------------------------
# One function per kind of call, as in friction_control.physics.stickslip: here the model's
# own function on its parameters; the compiled loop overloads each for the model's record.
def tau1_of(model: LuGreModel, t: float) -> float:
    """``tau1(t)`` of the model."""
    return model.tau1(t, model.force)


def load_of(model: LuGreModel, x: float) -> tuple[float, float]:
    """``(phi, dphi/dx)`` of the model's normal load at ``x``."""
    return model.load(x, model.load_p)


def lugre_rhs(model: LuGreModel, t: float, x: float, v: float, z: float, s: float,
              u: float) -> tuple[float, float, float, float]:
    """``(x'', z', F, tau1)`` at a state, in a phase of direction ``s``, under the command
    ``u``."""
    mass, alpha, fc, fs, vs, delta, sigma0, sigma1, sigma2 = model.p
    tau1 = tau1_of(model, t)
    g = stribeck(v, s, fc, fs, vs, delta)[0]
    zdot = v - (s * v) * sigma0 / g * z
    f = load_of(model, x)[0] * (sigma0 * z + sigma1 * zdot + sigma2 * v)
    return (tau1 + u - alpha * x - f) / mass, zdot, f, tau1


def lugre_friction(model: LuGreModel, x: float, v: float, z: float, s: float) -> float:
    """Friction (N) at a state."""
    fc, fs, vs, delta, sigma0, sigma1, sigma2 = model.p[2:]
    g = stribeck(v, s, fc, fs, vs, delta)[0]
    zdot = v - (s * v) * sigma0 / g * z
    return load_of(model, x)[0] * (sigma0 * z + sigma1 * zdot + sigma2 * v)


def lugre_jacobian(model: LuGreModel, x: float, v: float, z: float,
                   s: float) -> tuple[float, float, float, float, float]:
    """The Jacobian of ``(x', v', z')`` in ``(x, v, z)``: ``(J10, J11, J12, J21, J22)``, the
    others being ``J00 = J02 = J20 = 0``, ``J01 = 1``."""
    mass, alpha, fc, fs, vs, delta, sigma0, sigma1, sigma2 = model.p
    g, dg = stribeck(v, s, fc, fs, vs, delta)
    r = (s * v) * sigma0 / g
    zdot = v - r * z
    dzdot_dz = -r
    dzdot_dv = 1.0 - s * sigma0 * z * (g - v * dg) / (g * g)
    phi, dphi = load_of(model, x)
    df_dx = dphi * (sigma0 * z + sigma1 * zdot + sigma2 * v)
    df_dv = phi * (sigma1 * dzdot_dv + sigma2)
    df_dz = phi * (sigma0 + sigma1 * dzdot_dz)
    return (-(alpha + df_dx) / mass, -df_dv / mass, -df_dz / mass, dzdot_dv, dzdot_dz)


# -- linear algebra of (c I - J) d = b, for J's pattern -------------------------------------
def _solve_real(c: float, j10: float, j11: float, j12: float, j21: float, j22: float,
                b0: float, b1: float, b2: float) -> tuple[float, float, float]:
    """``(c I - J) d = b``, eliminating ``d0`` and ``d2`` (pivots ``c`` and ``c - J22``, both
    >= c > 0 while ``s v >= 0``) into the equation of ``d1``."""
    inv_c = 1.0 / c
    inv_q = 1.0 / (c - j22)
    d1 = (b1 + j10 * b0 * inv_c + j12 * b2 * inv_q) / (c - j11 - j10 * inv_c
                                                       - j12 * j21 * inv_q)
    return (b0 + d1) * inv_c, d1, (b2 + j21 * d1) * inv_q


def _cdiv(ar: float, ai: float, br: float, bi: float) -> tuple[float, float]:
    """``a / b`` for complex numbers as pairs of floats (written out, the same arithmetic
    compiled or not)."""
    if abs(br) >= abs(bi):
        ratio = bi / br
        den = br + bi * ratio
        return (ar + ai * ratio) / den, (ai - ar * ratio) / den
    ratio = br / bi
    den = br * ratio + bi
    return (ar * ratio + ai) / den, (ai * ratio - ar) / den


def _solve_complex(cr: float, ci: float, j10: float, j11: float, j12: float, j21: float,
                   j22: float, b0r: float, b0i: float, b1r: float, b1i: float, b2r: float,
                   b2i: float) -> tuple[float, float, float, float, float, float]:
    """:func:`_solve_real` for a complex ``c = cr + i ci`` and ``b``: ``(d0, d1, d2)`` as
    real and imaginary parts."""
    ic_r, ic_i = _cdiv(1.0, 0.0, cr, ci)
    iq_r, iq_i = _cdiv(1.0, 0.0, cr - j22, ci)
    # numerator b1 + J10 b0 / c + J12 b2 / q
    nr = b1r + j10 * (b0r * ic_r - b0i * ic_i) + j12 * (b2r * iq_r - b2i * iq_i)
    ni = b1i + j10 * (b0r * ic_i + b0i * ic_r) + j12 * (b2r * iq_i + b2i * iq_r)
    # denominator c - J11 - J10 / c - J12 J21 / q
    dr = cr - j11 - j10 * ic_r - j12 * j21 * iq_r
    di = ci - j10 * ic_i - j12 * j21 * iq_i
    d1r, d1i = _cdiv(nr, ni, dr, di)
    sr, si = b0r + d1r, b0i + d1i
    d0r, d0i = sr * ic_r - si * ic_i, sr * ic_i + si * ic_r
    sr, si = b2r + j21 * d1r, b2i + j21 * d1i
    d2r, d2i = sr * iq_r - si * iq_i, sr * iq_i + si * iq_r
    return d0r, d0i, d1r, d1i, d2r, d2i


# -- one step -------------------------------------------------------------------------------
NO_GUESS = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
"""A :func:`radau_step` guess of none: Newton starts from ``Z = 0``."""


def _rms(a: float, b: float, c: float) -> float:
    """The root mean square of three numbers (squares as products: ``a ** 2`` is libm's
    pow in Python and a product compiled, not always the same float)."""
    return math.sqrt((a * a + b * b + c * c) / 3.0)


def _collocation(theta: float, p1: float, p2: float, p3: float) -> float:
    """The collocation polynomial of a step at ``theta`` (a fraction of it), through 0 at the
    start and the stage increments ``p1, p2, p3`` at ``c1, c2, 1``."""
    l1 = theta * (theta - _C2) * (theta - 1.0) / (_C1 * (_C1 - _C2) * (_C1 - 1.0))
    l2 = theta * (theta - _C1) * (theta - 1.0) / (_C2 * (_C2 - _C1) * (_C2 - 1.0))
    l3 = theta * (theta - _C1) * (theta - _C2) / ((1.0 - _C1) * (1.0 - _C2))
    return p1 * l1 + p2 * l2 + p3 * l3


def radau_step(model: LuGreModel, t: float, x: float, v: float, z: float, h: float, s: float,
               u: float, retry: bool, guess: tuple):
    """One Radau IIA step of length ``h`` from ``(x, v, z)`` in a phase of direction ``s``.

    Returns ``(converged, x1, v1, z1, error, F_int, tau1_int, v_c1, v_c2, iterations,
    stages)``: the state at ``t + h``, the error estimate (a step is accepted at
    ``error <= 1``), the integrals of the friction and of ``tau1`` over the step (the method's
    own quadrature, of order 5), the velocity at the inner collocation points ``t + c_i h``
    (where ``s v`` may dip through zero inside the step), Newton's iterations, and the step's
    stages as a guess for another (``(h, 0.0, Z1, Z2, Z3)``).

    :param retry: refine the error estimate of a step rejected before once more through the
        Jacobian (as RADAU5 does).
    :param guess: ``(h_g, theta_0, Z1, Z2, Z3)``, the stages of a step of ``h_g`` (``Zi`` its
        ``x, v, z`` increments): Newton starts from its collocation polynomial, from
        ``theta_0 = 0`` (a step from the same start: a shorter one, in an event search) or 1
        (the step before, extrapolated); :data:`NO_GUESS` for ``Z = 0``.
    """
    mass, alpha, fc, fs, vs, delta, sigma0, sigma1, sigma2 = model.p
    rtol, atol = model.rtol, model.atol
    zmax = fs / sigma0
    a0, zd0 = lugre_rhs(model, t, x, v, z, s, u)[:2]
    j10, j11, j12, j21, j22 = lugre_jacobian(model, x, v, z, s)
    sx = atol + rtol * abs(x)
    sv = atol + rtol * abs(v)
    sz = rtol * max(zmax, abs(z))
    newton_tol = max(10.0 * 2.220446049250313e-16 / rtol, min(0.03, math.sqrt(rtol)))
    mr = _MU_REAL / h
    mcr, mci = _MU_CR / h, _MU_CI / h
    t1, t2, t3 = t + _C1 * h, t + _C2 * h, t + h
    # Z: the stages' increments over the step's start; W = T^-1 Z the same in the basis that
    # splits Newton's system (0: the real part; 1, 2: the complex one's real and imaginary).
    h_g, theta0 = guess[0], guess[1]
    if h_g > 0.0:
        gx1, gv1, gz1, gx2, gv2, gz2, gx3, gv3, gz3 = guess[2:]
        th1, th2, th3 = theta0 + _C1 * h / h_g, theta0 + _C2 * h / h_g, theta0 + h / h_g
        bx = _collocation(theta0, gx1, gx2, gx3)
        bv = _collocation(theta0, gv1, gv2, gv3)
        bz = _collocation(theta0, gz1, gz2, gz3)
        z1x = _collocation(th1, gx1, gx2, gx3) - bx
        z1v = _collocation(th1, gv1, gv2, gv3) - bv
        z1z = _collocation(th1, gz1, gz2, gz3) - bz
        z2x = _collocation(th2, gx1, gx2, gx3) - bx
        z2v = _collocation(th2, gv1, gv2, gv3) - bv
        z2z = _collocation(th2, gz1, gz2, gz3) - bz
        z3x = _collocation(th3, gx1, gx2, gx3) - bx
        z3v = _collocation(th3, gv1, gv2, gv3) - bv
        z3z = _collocation(th3, gz1, gz2, gz3) - bz
    else:
        z1x = z1v = z1z = z2x = z2v = z2z = z3x = z3v = z3z = 0.0
    w0x = _TI11 * z1x + _TI12 * z2x + _TI13 * z3x
    w0v = _TI11 * z1v + _TI12 * z2v + _TI13 * z3v
    w0z = _TI11 * z1z + _TI12 * z2z + _TI13 * z3z
    w1x = _TI21 * z1x + _TI22 * z2x + _TI23 * z3x
    w1v = _TI21 * z1v + _TI22 * z2v + _TI23 * z3v
    w1z = _TI21 * z1z + _TI22 * z2z + _TI23 * z3z
    w2x = _TI31 * z1x + _TI32 * z2x + _TI33 * z3x
    w2v = _TI31 * z1v + _TI32 * z2v + _TI33 * z3v
    w2z = _TI31 * z1z + _TI32 * z2z + _TI33 * z3z
    converged = False
    norm_old = -1.0
    iterations = 0
    for k in range(NEWTON_MAXITER):
        iterations = k + 1
        a1, zd1 = lugre_rhs(model, t1, x + z1x, v + z1v, z + z1z, s, u)[:2]
        a2, zd2 = lugre_rhs(model, t2, x + z2x, v + z2v, z + z2z, s, u)[:2]
        a3, zd3 = lugre_rhs(model, t3, x + z3x, v + z3v, z + z3z, s, u)[:2]
        f1x, f2x, f3x = v + z1v, v + z2v, v + z3v
        if not (math.isfinite(a1) and math.isfinite(a2) and math.isfinite(a3)
                and math.isfinite(zd1) and math.isfinite(zd2) and math.isfinite(zd3)):
            break
        # the real system
        d0x, d0v, d0z = _solve_real(
            mr, j10, j11, j12, j21, j22,
            _TI11 * f1x + _TI12 * f2x + _TI13 * f3x - mr * w0x,
            _TI11 * a1 + _TI12 * a2 + _TI13 * a3 - mr * w0v,
            _TI11 * zd1 + _TI12 * zd2 + _TI13 * zd3 - mr * w0z)
        # the complex one: TI2 F + i TI3 F - mu_c (W1 + i W2)
        d1x, d2x, d1v, d2v, d1z, d2z = _solve_complex(
            mcr, mci, j10, j11, j12, j21, j22,
            _TI21 * f1x + _TI22 * f2x + _TI23 * f3x - (mcr * w1x - mci * w2x),
            _TI31 * f1x + _TI32 * f2x + _TI33 * f3x - (mcr * w2x + mci * w1x),
            _TI21 * a1 + _TI22 * a2 + _TI23 * a3 - (mcr * w1v - mci * w2v),
            _TI31 * a1 + _TI32 * a2 + _TI33 * a3 - (mcr * w2v + mci * w1v),
            _TI21 * zd1 + _TI22 * zd2 + _TI23 * zd3 - (mcr * w1z - mci * w2z),
            _TI31 * zd1 + _TI32 * zd2 + _TI33 * zd3 - (mcr * w2z + mci * w1z))
        # squares as products: ``q ** 2`` is libm's pow in Python and a product compiled
        qx0, qx1, qx2 = d0x / sx, d1x / sx, d2x / sx
        qv0, qv1, qv2 = d0v / sv, d1v / sv, d2v / sv
        qz0, qz1, qz2 = d0z / sz, d1z / sz, d2z / sz
        norm = math.sqrt((qx0 * qx0 + qx1 * qx1 + qx2 * qx2 + qv0 * qv0 + qv1 * qv1
                          + qv2 * qv2 + qz0 * qz0 + qz1 * qz1 + qz2 * qz2) / 9.0)
        if not math.isfinite(norm):
            break
        rate = norm / norm_old if norm_old > 0.0 else -1.0
        if rate >= 1.0 or (rate > 0.0 and rate ** float(NEWTON_MAXITER - k) / (1.0 - rate) * norm
                           > newton_tol):
            break  # diverging, or too slow to converge in the iterations left
        w0x += d0x
        w0v += d0v
        w0z += d0z
        w1x += d1x
        w1v += d1v
        w1z += d1z
        w2x += d2x
        w2v += d2v
        w2z += d2z
        z1x = _T11 * w0x + _T12 * w1x + _T13 * w2x
        z1v = _T11 * w0v + _T12 * w1v + _T13 * w2v
        z1z = _T11 * w0z + _T12 * w1z + _T13 * w2z
        z2x = _T21 * w0x + _T22 * w1x + _T23 * w2x
        z2v = _T21 * w0v + _T22 * w1v + _T23 * w2v
        z2z = _T21 * w0z + _T22 * w1z + _T23 * w2z
        z3x = _T31 * w0x + _T32 * w1x + _T33 * w2x
        z3v = _T31 * w0v + _T32 * w1v + _T33 * w2v
        z3z = _T31 * w0z + _T32 * w1z + _T33 * w2z
        if norm == 0.0 or (rate > 0.0 and rate / (1.0 - rate) * norm < newton_tol):
            converged = True
            break
        norm_old = norm
    x1, v1, zz1 = x + z3x, v + z3v, z + z3z
    stages = (h, 0.0, z1x, z1v, z1z, z2x, z2v, z2z, z3x, z3v, z3z)
    if not converged:
        return (False, x1, v1, zz1, math.inf, 0.0, 0.0, v + z1v, v + z2v, iterations,
                stages)
    # error estimate: (mu_r / h - J)^-1 (f(y0) + sum E_i Z_i / h)
    ex = (_E1 * z1x + _E2 * z2x + _E3 * z3x) / h
    ev = (_E1 * z1v + _E2 * z2v + _E3 * z3v) / h
    ez = (_E1 * z1z + _E2 * z2z + _E3 * z3z) / h
    err_x, err_v, err_z = _solve_real(mr, j10, j11, j12, j21, j22, v + ex, a0 + ev, zd0 + ez)
    sx = atol + rtol * max(abs(x), abs(x1))
    sv = atol + rtol * max(abs(v), abs(v1))
    sz = rtol * max(zmax, abs(z), abs(zz1))
    error = _rms(err_x / sx, err_v / sv, err_z / sz)
    if retry and error > 1.0:
        ar, zdr = lugre_rhs(model, t, x + err_x, v + err_v, z + err_z, s, u)[:2]
        err_x, err_v, err_z = _solve_real(mr, j10, j11, j12, j21, j22, v + err_v + ex,
                                          ar + ev, zdr + ez)
        error = _rms(err_x / sx, err_v / sv, err_z / sz)
    # the integrals of F and tau1: the collocation quadrature at the converged stages
    q1 = tau1_of(model, t1)
    q2 = tau1_of(model, t2)
    q3 = tau1_of(model, t3)
    f1 = lugre_friction(model, x + z1x, v + z1v, z + z1z, s)
    f2 = lugre_friction(model, x + z2x, v + z2v, z + z2z, s)
    f3 = lugre_friction(model, x1, v1, zz1, s)
    f_int = h * (_B1 * f1 + _B2 * f2 + _B3 * f3)
    q_int = h * (_B1 * q1 + _B2 * q2 + _B3 * q3)
    return (True, x1, v1, zz1, error, f_int, q_int, v + z1v, v + z2v, iterations, stages)


def locate_stop(model: LuGreModel, t: float, x: float, v: float, z: float, h: float, s: float,
                u: float, theta_hi: float, guess: tuple) -> float:
    """The fraction of the step ``h`` at which ``s v`` first reaches zero, in ``(0,
    theta_hi]`` (``s v <= 0`` there), on fresh steps from its start, by the Illinois method to
    :data:`~friction_control.physics.stickslip.EVENT_TIME_TOLERANCE`; -1 where a fresh step
    does not converge (the caller then takes shorter steps towards the instant).

    From rest (``v = 0`` at the start) the search runs on ``s v / theta``, which starts at
    ``s a h > 0``: on ``s v``, zero at both ends, a short excursion would count as none.
    ``guess``: the step's own stages, Newton's start for the shorter ones.
    """
    from_rest = v == 0.0
    lo, hi = 0.0, theta_hi
    if from_rest:
        g_lo = s * lugre_rhs(model, t, x, v, z, s, u)[0] * h
    else:
        g_lo = s * v
    r = radau_step(model, t, x, v, z, hi * h, s, u, False, guess)
    if not r[0]:
        return -1.0
    g_hi = s * r[2] / hi if from_rest else s * r[2]
    if g_hi > 0.0:
        return -1.0  # the fresh step does not confirm it
    side = 0
    for _ in range(200):
        if (hi - lo) * h <= EVENT_TIME_TOLERANCE:
            break
        mid = hi - g_hi * (hi - lo) / (g_hi - g_lo) if g_hi != g_lo else 0.5 * (lo + hi)
        if not (lo < mid < hi):
            mid = 0.5 * (lo + hi)
        if mid == lo or mid == hi:
            break
        r = radau_step(model, t, x, v, z, mid * h, s, u, False, guess)
        if not r[0]:
            return -1.0
        g_mid = s * r[2] / mid if from_rest else s * r[2]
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


def phase_direction(model: LuGreModel, t: float, x: float, v: float, z: float, u: float,
                    s: float) -> float:
    """The direction of the phase that starts at the state: the sign of ``v``, or at rest
    that of the acceleration (at ``v = 0`` it does not depend on ``s``), else ``s``."""
    if v != 0.0:
        return 1.0 if v > 0.0 else -1.0
    a = lugre_rhs(model, t, x, v, z, s, u)[0]
    if a != 0.0:
        return 1.0 if a > 0.0 else -1.0
    return s


def lugre_until(model: LuGreModel, t: float, x: float, v: float, z: float, s: float, h: float,
                t_stop: float, u: float, friction_int: float, tau1_int: float,
                reversals: int, steps: int):
    """Integrate the stage from ``t`` to ``t_stop`` under the constant command ``u``.

    Returns ``(t, x, v, z, s, h, friction_int, tau1_int, reversals, steps)``: the state at
    ``t_stop``, the direction of the phase it is in, the next step's length, the integrals of
    the friction and of ``tau1`` summed on, the zero-velocity instants and the accepted steps
    so far. A state that leaves the float range comes back as NaN (the caller reports it).
    """
    s = phase_direction(model, t, x, v, z, u, s)
    retry = False
    flipped = False
    guess = NO_GUESS
    while t < t_stop:
        if t_stop - t < 1e-15 * max(1.0, abs(t)):
            break  # remainder below time resolution: nothing to integrate
        hh = min(h, MAX_STEP, t_stop - t)
        if hh < 1e-15 * max(1.0, abs(t)):
            return (t_stop, math.nan, math.nan, math.nan, s, h, friction_int, tau1_int,
                    reversals, steps)  # no step converges: the state is not finite
        (ok, x1, v1, z1, error, fi, qi, vc1, vc2, iterations,
         stages) = radau_step(model, t, x, v, z, hh, s, u, retry, guess)
        if not ok:
            h = 0.5 * hh
            retry = False
            continue
        safety = 0.9 * (2 * NEWTON_MAXITER + 1) / (2 * NEWTON_MAXITER + iterations)
        if error > 1.0:
            h = hh * max(MIN_FACTOR, safety * error ** -0.25)
            retry = True
            continue
        retry = False
        # Does s v reach zero inside the step: at its end, or at a collocation point?
        theta_hi = 0.0
        if s * v1 <= 0.0:
            theta_hi = 1.0
        elif s * vc1 <= 0.0:
            theta_hi = _C1
        elif s * vc2 <= 0.0:
            theta_hi = _C2
        if theta_hi > 0.0 and v == 0.0 and not s * lugre_rhs(model, t, x, v, z, s, u)[0] > 0.0:
            # From exact rest under an exact balance (a = 0) the direction is the jerk's:
            # the other one, once; if that goes back as well, the motion is below resolution
            # and the step stands.
            if not flipped:
                s = -s
                flipped = True
                guess = NO_GUESS
                continue
            theta_hi = 0.0
        if theta_hi > 0.0:
            theta = locate_stop(model, t, x, v, z, hh, s, u, theta_hi, stages)
            if theta < 0.0 and theta_hi < 1.0:
                theta_hi = 0.0  # a dip at a collocation point that a fresh step does not show
            elif theta < 0.0:
                # The shorter steps do not converge from this far: approach the instant.
                h = 0.5 * hh * _first_zero(s * v, s * vc1, s * vc2, s * v1)
                guess = NO_GUESS
                continue
        if theta_hi > 0.0:
            hs = theta * hh
            r = radau_step(model, t, x, v, z, hs, s, u, False, stages)
            friction_int += r[5]
            tau1_int += r[6]
            steps += 1
            t, x, v, z = t + hs, r[1], 0.0, r[3]
            reversals += 1
            flipped = False
            guess = NO_GUESS
            s = phase_direction(model, t, x, v, z, u, -s)
            continue
        friction_int += fi
        tau1_int += qi
        steps += 1
        flipped = False
        t, x, v, z = t + hh, x1, v1, z1
        guess = (stages[0], 1.0, stages[2], stages[3], stages[4], stages[5], stages[6],
                 stages[7], stages[8], stages[9], stages[10])  # written out: numba builds it
        if v == 0.0:
            s = phase_direction(model, t, x, v, z, u, s)
            guess = NO_GUESS
        if hh == min(h, MAX_STEP):
            h = hh * min(MAX_FACTOR, safety * max(error, 1e-10) ** -0.25)
    return t_stop, x, v, z, s, h, friction_int, tau1_int, reversals, steps


def lugre_interval(model: LuGreModel, t: float, x: float, v: float, z: float, s: float,
                   h: float, reversals: int, steps: int, stops: Any, n: int, u: float):
    """Hold the (saturated) command ``u`` from the state over the phases up to each of
    ``stops[:n]`` (the force's breakpoints in the interval, then its end).

    Returns ``(ok, t, x, v, z, s, h, reversals, steps, friction_int, tau1_int)``; not ok (the
    state left the float range), the state is the one that overflowed.
    """
    f_int = q_int = 0.0
    for i in range(n):
        (t, x, v, z, s, h, f_int, q_int, reversals, steps) = lugre_until(
            model, t, x, v, z, s, h, stops[i], u, f_int, q_int, reversals, steps)
        if not (math.isfinite(x) and math.isfinite(v) and math.isfinite(z)):
            return False, t, x, v, z, s, h, reversals, steps, f_int, q_int
    return True, t, x, v, z, s, h, reversals, steps, f_int, q_int


def lugre_means(model: LuGreModel, t_start: float, t_end: float, x: float, v: float,
                z: float, s: float, friction_int: float, tau1_int: float,
                tau1_end: float) -> tuple[float, float, float, float]:
    """``(friction_mean, tau1_mean, friction_end, tau1_end)`` of an interval from its
    integrals and the state at its end (an empty interval's means are the values at its
    end)."""
    span = t_end - t_start
    friction_end = lugre_friction(model, x, v, z, s)
    if span > 0.0:
        return friction_int / span, tau1_int / span, friction_end, tau1_end
    return friction_end, tau1_end, friction_end, tau1_end


def diverged_message(x: float, v: float, t_end: float, t_start: float, u: float) -> str:
    """Why an interval was refused: the state it reached."""
    return (f'the stage diverged: x = {x} m, v = {v} m/s at t = {t_end:.6g} s under '
            f'tau2 = {u:.6g} N; it keeps its state at t = {t_start:.6g} s')


def _first_zero(g0: float, g1: float, g2: float, g3: float) -> float:
    """Where the line between the last positive and the first non-positive of ``g`` at
    ``0, c1, c2, 1`` crosses zero (a fraction of the step): a first estimate."""
    if not g1 > 0.0:
        lo, hi, g_lo, g_hi = 0.0, _C1, g0, g1
    elif not g2 > 0.0:
        lo, hi, g_lo, g_hi = _C1, _C2, g1, g2
    else:
        lo, hi, g_lo, g_hi = _C2, 1.0, g2, g3
    if not g_lo > 0.0:
        return max(hi, 1e-3)
    return max(lo + (hi - lo) * g_lo / (g_lo - g_hi), 1e-3)


# -- the stage as an object ------------------------------------------------------------------
def lugre_model(mass: float, stiffness: float, friction: LuGreFriction,
                external_force: ExternalForce, rtol: float = DEFAULT_RTOL,
                atol: float = DEFAULT_ATOL) -> LuGreModel:
    """The stage as the plain functions take it: in floats for a constant or the paper's
    linear load and no force or one sinusoid (what a compiled loop runs), on the objects
    otherwise."""
    if not (math.isfinite(mass) and mass > 0.0):
        raise ValueError(f'mass must be finite and > 0 kg, got {mass}')
    if not (math.isfinite(stiffness) and stiffness >= 0.0):
        raise ValueError(f'stiffness alpha must be finite and >= 0 N/m, got {stiffness}')
    if not (0.0 < rtol < 1e-3 and atol > 0.0):
        raise ValueError(f'tolerances must be 0 < rtol < 1e-3 and atol > 0, got {rtol}, {atol}')
    p = (float(mass), float(stiffness), *(float(q) for q in friction.parameters()))
    load = friction.load
    if isinstance(load, ConstantLoad):
        load_fn, load_p = linear_load, (0, 0.0, float(load.value))
    elif isinstance(load, LinearLoad):
        load_fn, load_p = linear_load, (1, float(load.k), 1.0)
    else:
        load_fn, load_p = object_load, load
    if isinstance(external_force, SineForce):
        tau1_fn, force = sine_tau1, (float(external_force.amplitude),
                                     float(external_force.omega),
                                     float(external_force.phase), 0.0, 0.0)
    elif isinstance(external_force, ZeroForce):
        tau1_fn, force = sine_tau1, (0.0, 0.0, 0.0, 0.0, 0.0)
    else:
        tau1_fn, force = object_tau1, external_force
    return LuGreModel(tau1_fn, force, load_fn, load_p, p, float(rtol), float(atol))


class LuGreStage:
    """The stage ``m x'' = -alpha x + tau1 + tau2 - F`` with LuGre friction, advanced over hold
    intervals of a constant command: a plant as
    :class:`~friction_control.sim.sampled_plant.SampledPlant` takes one, like
    :class:`~friction_control.physics.plant.StickSlipPlant` (the same ``advance``, ``state``,
    ``friction_now``, ``saturate``), with the bristle deflection ``z`` besides.

    :param mass: m (kg).
    :param stiffness: alpha (N/m).
    :param friction: the LuGre model and its normal load.
    :param external_force: ``tau1(t)`` (none: zero). Its breakpoints end steps.
    :param x0, v0, z0: initial position (m), velocity (m/s) and bristle deflection (m).
    :param force_limit: actuator saturation (N); ``inf`` for none.
    :param rtol, atol: the integrator's tolerances (:data:`DEFAULT_RTOL`,
        :data:`DEFAULT_ATOL`).

    >>> stage = LuGreStage(1.0, 0.0, LuGreFriction())
    >>> report = stage.advance(0.5, 0.01)     # 1 % of Fc: the bristles take it as a spring
    >>> round(stage.z * stage.friction.sigma0_n_per_m, 9)   # at rest z = u / sigma0
    0.01
    >>> round(stage.x * stage.friction.sigma0_n_per_m, 4)   # x: the spring, and 0.6 % creep
    0.0101
    """

    integrator = 'radau_iia'
    """The integration method, as :class:`StickSlipPlant` names its own."""

    def __init__(self, mass: float, stiffness: float, friction: LuGreFriction,
                 external_force: ExternalForce | None = None, *, x0: float = 0.0,
                 v0: float = 0.0, z0: float = 0.0, t0: float = 0.0,
                 force_limit: float = math.inf, rtol: float = DEFAULT_RTOL,
                 atol: float = DEFAULT_ATOL) -> None:
        for name, value in (('x0', x0), ('v0', v0), ('z0', z0), ('t0', t0)):
            if not math.isfinite(value):
                raise ValueError(f'initial {name} must be finite, got {value}')
        if abs(z0) > friction.max_deflection:
            raise ValueError(f'initial bristle deflection z0 = {z0} m is beyond Fs/sigma0 = '
                             f'{friction.max_deflection} m, which no motion reaches')
        if not force_limit > 0.0:
            raise ValueError(f'force limit must be > 0 N (inf for none), got {force_limit}')
        self.friction = friction
        self.external_force = external_force if external_force is not None else ZeroForce()
        self.force_limit = float(force_limit)
        self.model = lugre_model(mass, stiffness, friction, self.external_force, rtol, atol)
        """The stage as :func:`lugre_until` takes it."""
        self.t, self.x, self.v, self.z = float(t0), float(x0), float(v0), float(z0)
        self.direction = 1.0 if v0 >= 0.0 else -1.0
        self.h = 1e-4
        self.reversals = 0
        """Instants of zero velocity so far."""
        self.steps = 0
        """Accepted integrator steps so far."""

    @classmethod
    def from_parameters(cls, params: PlantParameters, external_force: ExternalForce,
                        *, x0: float = 0.0, v0: float = 0.0, t0: float = 0.0) -> 'LuGreStage':
        """The stage of ``params`` (its ``friction`` a :class:`LuGreFriction`), bristles
        relaxed (``z = 0``)."""
        if not isinstance(params.friction, LuGreFriction):
            raise TypeError(f'a LuGre stage needs LuGreFriction, got '
                            f'{type(params.friction).__name__}')
        return cls(params.mass, params.stiffness, params.friction, external_force, x0=x0,
                   v0=v0, t0=t0, force_limit=params.force_limit)

    # -- the plant's API, as StickSlipPlant's -------------------------------------------------
    @property
    def state(self) -> PlantState:
        """Time, position, velocity; LuGre never sticks exactly (``stuck`` is False)."""
        return PlantState(self.t, self.x, self.v, False)

    @property
    def zero_crossings(self) -> int:
        """Number of zero-velocity instants so far (stops and reversals)."""
        return self.reversals

    def position_velocity(self) -> tuple[float, float]:
        """``(x, v)`` now."""
        return self.x, self.v

    def friction_now(self, tau2: float = 0.0) -> float:
        """Friction (N) at the current state (a function of the state alone: ``tau2`` is
        taken for the static plant's signature)."""
        return lugre_friction(self.model, self.x, self.v, self.z, self.direction)

    def saturate(self, tau2: float) -> float:
        """The force the actuator actually delivers for command ``tau2``."""
        limit = self.force_limit
        return max(-limit, min(limit, tau2))

    def advance(self, t_end: float, tau2: float) -> IntervalReport:
        """Integrate to ``t_end`` holding the command ``tau2`` (N, saturated at the force
        limit); the interval's report (means of the friction and of ``tau1`` by the method's
        own quadrature; ``stuck_time`` 0).

        :raises ValueError: for a non-finite command or a ``t_end`` in the past.
        :raises PlantDivergedError: when the state would leave the float range (the stage
            keeps the state it had).
        """
        if not math.isfinite(tau2):
            raise ValueError(f'command force must be finite, got {tau2}')
        if not (t_end >= self.t):
            raise ValueError(f'cannot integrate backwards from t={self.t} to t={t_end}')
        u = self.saturate(float(tau2))
        t_start = self.t
        stops = [*self.external_force.breakpoints(t_start, t_end), t_end]
        (ok, t, x, v, z, s, h, reversals, steps, f_int, q_int) = lugre_interval(
            self.model, self.t, self.x, self.v, self.z, self.direction, self.h,
            self.reversals, self.steps, stops, len(stops), u)
        if not ok:  # the stage keeps the state it had
            raise PlantDivergedError(diverged_message(x, v, t_end, t_start, u))
        (self.t, self.x, self.v, self.z, self.direction, self.h, self.reversals,
         self.steps) = t, x, v, z, s, h, reversals, steps
        friction_mean, tau1_mean, friction_end, tau1_end = lugre_means(
            self.model, t_start, t_end, x, v, z, s, f_int, q_int, self.external_force(t_end))
        return IntervalReport(t_start, t_end, u, friction_mean, tau1_mean, friction_end,
                              tau1_end, 0.0)


KERNELS = (stribeck, bristle_rate, linear_load, object_load, sine_tau1, lugre_rhs,
           lugre_friction, lugre_jacobian, _solve_real, _cdiv, _solve_complex, _rms, _collocation,
           radau_step, locate_stop, phase_direction, lugre_until, lugre_interval, lugre_means,
           _first_zero)
"""Every plain function above, for the compiled loop to compile, but the model's functions."""
HANDLES = (tau1_of, load_of, load_value)
"""The functions of the model's handles, which the compiled loop overloads for the model's
record (:mod:`friction_control.sim.compiled`)."""
