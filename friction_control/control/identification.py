"""Friction identification: constrained least squares on the force balance of a run.

The exact force balance of each sample window (the paper's eq. 10 with the force actually
applied) measures the window mean of ``psi = tau1 - F``. Over windows in which the stage slides
one way (no reversal, no rest) the friction law of eqs. (2)-(4) is smooth, and

``psi_bar = -phi(x) [beta1 s + beta2 exp(-mu |v|) s + beta3 v] + c0 + sum_i (a_i sin w_i t
+ b_i cos w_i t)``

is linear in ``beta1, beta2, beta3`` and in the external-load terms, nonlinear only in ``mu``
and in the load slope ``k`` of ``phi(x) = 1 + k x`` (clipped at 0 as
:class:`friction_control.physics.friction.LinearLoad` is). The external load ``tau1`` is unknown;
it is modelled as a constant ``c0`` plus, optionally, sinusoids of *given* frequencies whose
amplitudes and phases are fitted (the frequencies of a known vibration source, say).

What the fit does, and why:

* **constrained**: ``beta1, beta2, beta3 >= 0`` (friction opposes motion; a negative Stribeck
  or viscous term is not a friction law). The fit is separable (variable projection): for
  given ``mu`` and ``k`` the linear parameters are the exact nonnegative least-squares
  solution (every active set of the betas tried, the best feasible kept), and ``mu``, ``k``
  are found by a grid and a bounded simplex search on that profile;
* **honest about identifiability**: without a Stribeck term in the data, ``beta2 exp(-mu|v|)``
  is collinear with ``beta1`` (``mu -> 0``) or with nothing at all (``mu -> inf``); a fit then
  returns nonsense with a narrow interval. The Stribeck pair is therefore kept only if ``beta2``
  is positive with an interval that excludes 0 and above :data:`STRIBECK_NEGLIGIBLE` of the
  static friction, and ``mu`` is well inside its search range with an interval that excludes
  0, or if the fit without it leaves residuals the noise cannot explain (the term is there,
  only imprecise); otherwise it is refitted without, and ``beta2``, ``mu`` are reported as
  *not identifiable* (no value, no interval), with the reason;
* **fitted where the noise is white**: a window's balance error is a difference of white
  encoder noise, so the balance is summed within each run of consecutive windows
  (:class:`_Integrator`) before least squares, which is then close to generalised least
  squares (the plain windows weigh the noise's high frequencies, which say nothing about a
  smooth law, and leave the Stribeck decay against viscous friction poorly determined);
* **intervals from the noise that produced the data**: each window's balance is a fixed
  linear combination of a few encoder samples, and neighbouring windows share samples, so
  their errors are correlated in a known way (the second difference of white position noise
  is MA(2), its long-run sum telescopes). The covariance is the exact sandwich
  ``A^-1 Jt^T T (sum_s sigma_s^2 C_s C_s^T) T^T Jt A^-1`` (``T`` the summation, ``Jt = T J``,
  ``A = Jt^T Jt``, ``C_s`` the windows' coefficients on noise source ``s``: position, and
  velocity when measured), with the noise variances estimated from the residuals by the
  method of moments; on a linear load the Coulomb regressor ``phi(xbar)`` is built from the
  same noisy positions, and that path is included. If the integrated residuals are
  correlated (a Ljung-Box test), the data contain something the model does not (no noise, or
  a misspecified law); the intervals then fall back to a
  heteroskedasticity-and-autocorrelation-consistent (Newey-West, Bartlett kernel, Andrews'
  bandwidth) estimate and :attr:`IdentificationResult.interval_method` says so. A parameter
  held at its bound 0 is reported with the one-sided interval ``[0, z sigma]``.

With a constant normal load, ``phi`` and the betas are not separately identifiable: the fit
reports ``phi = 1`` and betas that are ``phi * beta`` (compare to the true products).

Input columns are those :func:`friction_control.sim.simulation.simulate` returns (or a recording's
columns with the same names): ``t``, ``x_meas``, ``v_meas`` (NaN without a velocity sensor),
``applied`` (mean force over the interval ending at ``t``).
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from friction_control.physics.friction import (ConstantLoad, CoulombFriction, FrictionModel,
                                               LinearLoad, StribeckFriction, ViscousFriction)

SHAPES = ('constant', 'linear')
Z95 = 1.959963984540054
"""Two-sided 95 % normal quantile."""
LJUNG_BOX_LAGS = 10
LJUNG_BOX_LIMIT = 29.588
"""99.9 % quantile of chi-square with 10 degrees of freedom: residual correlation beyond the
windows' overlap above this means the noise model does not explain the residuals."""
STRIBECK_NEGLIGIBLE = 0.01
"""A Stribeck term below this fraction of the static friction ``beta1 + beta2`` is dropped:
its ``mu`` would be fitted to the model's quadrature error, not to friction."""
ESTIMATED, AT_BOUND, UNIDENTIFIABLE = 'estimated', 'at_bound', 'unidentifiable'
UNITS = {'beta1': 'N', 'beta2': 'N', 'beta3': 'N s/m', 'c0': 'N', 'mu': 's/m', 'k': '1/m'}
NONNEGATIVE = ('beta1', 'beta2', 'beta3')
STRIBECK_IMPLAUSIBLE = 10.0
"""A Stribeck beta2 over this many times the largest balance force is a fit of noise: the term
is then dropped (a large beta2 with a large mu is felt only below speeds the run had none of)."""


@dataclass(frozen=True)
class BalanceData:
    """Force-balance windows ready for regression.

    :param psi: window-mean ``psi`` from the balance (N).
    :param t: window centre times (s).
    :param weights: per window, the weights of the (x, v) points over which the friction
        regressors are averaged (the window's endpoints, or its sub-interval midpoints for
        position only).
    :param x: those points' positions (m).
    :param v: those points' velocities (m/s).
    :param xbar: the window-mean position the balance uses (m): the Coulomb regressor
        ``phi(xbar) sgn(v)`` is then the exact window mean for a linear load.
    :param ends: the positions at the window's samples (m), two (full state) or three: where
        a linear load's cut-off ``phi = 0`` falls inside a window, its mean there is the
        kernel mean of the clipped load along the line through them.
    :param span: per window the length (s) of the balance's averaging kernel, a box of that
        width (full state) or a hat, a box convolved with itself (position only; its order
        is the width of the noise coefficients minus one): the load sinusoids' regressors are
        their exact kernel means, ``sinc(w span / 2)^order`` times the value at the centre.
    :param noise: per noise source (``'position'``, ``'velocity'``), the windows'
        coefficients on consecutive samples, shape ``(windows, width)``.
    :param first: index of the first sample each window's coefficients apply to.
    :param samples: number of samples of the run.
    """

    psi: np.ndarray
    t: np.ndarray
    weights: np.ndarray
    x: np.ndarray
    v: np.ndarray
    xbar: np.ndarray = field(default_factory=lambda: np.zeros(0))
    span: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ends: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    noise: dict[str, np.ndarray] = field(default_factory=dict)
    first: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    samples: int = 0


def balance_windows(columns: Mapping[str, np.ndarray], mass: float, stiffness: float, *,
                    min_speed: float = 0.005, t_start: float = 0.0) -> BalanceData:
    """Exact force-balance window means and the motion in each window, sliding windows only.

    With a measured velocity the window is one sample interval and its friction regressors
    are averaged over its two endpoints (trapezoid); without one it is the two intervals of
    the second difference, averaged over the interval midpoints with the balance's weights.
    Windows with a sign change of the velocity, or a speed at or below ``min_speed`` (m/s),
    are dropped: there the friction is the sticking force or jumps.

    :param columns: trajectory columns (see the module docstring).
    :param mass: m (kg).
    :param stiffness: alpha (N/m).
    :param min_speed: smallest speed (m/s) a window may contain; set it above the noise.
    :param t_start: ignore windows ending before this time (s), e.g. the initial transient.
    """
    t = np.asarray(columns['t'], dtype=float)
    x = np.asarray(columns['x_meas'], dtype=float)
    f = np.asarray(columns['applied'], dtype=float)
    v = np.asarray(columns.get('v_meas', np.full_like(t, np.nan)), dtype=float)
    if len(t) < 4:
        raise ValueError('identification needs at least 4 samples')
    m, alpha = float(mass), float(stiffness)
    noise: dict[str, np.ndarray] = {}
    if np.all(np.isfinite(v)):
        dt = np.diff(t)
        accel = np.diff(v) / dt
        x_mean = 0.5 * (x[:-1] + x[1:]) + dt * (v[:-1] - v[1:]) / 12.0
        psi = m * accel + alpha * x_mean - f[1:]
        centre = 0.5 * (t[:-1] + t[1:])
        xs = np.column_stack([x[:-1], x[1:]])
        vs = np.column_stack([v[:-1], v[1:]])
        ws = np.full_like(xs, 0.5)
        end = t[1:]
        dv = m / dt - alpha * dt / 12.0
        noise['velocity'] = np.column_stack([-dv, dv])
        noise['position'] = np.column_stack([np.full_like(dt, 0.5 * alpha),
                                             np.full_like(dt, 0.5 * alpha)])
        first = np.arange(len(dt))
        span = dt
        ends = np.column_stack([x[:-1], x[1:]])
    else:
        d = np.diff(t)
        d0, d1 = d[:-1], d[1:]
        vel = np.diff(x) / d
        accel = 2.0 * (vel[1:] - vel[:-1]) / (d0 + d1)
        force = (d0 * f[1:-1] + d1 * f[2:]) / (d0 + d1)
        x_mean = (x[:-2] + 10.0 * x[1:-1] + x[2:]) / 12.0
        psi = m * accel + alpha * x_mean - force
        centre = (t[:-2] + t[1:-1] + t[2:]) / 3.0
        xs = np.column_stack([0.5 * (x[:-2] + x[1:-1]), 0.5 * (x[1:-1] + x[2:])])
        vs = np.column_stack([vel[:-1], vel[1:]])
        ws = np.column_stack([d0, d1]) / (d0 + d1)[:, None]
        end = t[2:]
        a0, a2 = 2.0 / (d0 * (d0 + d1)), 2.0 / (d1 * (d0 + d1))
        noise['position'] = np.column_stack([m * a0 + alpha / 12.0,
                                             -m * (a0 + a2) + 10.0 * alpha / 12.0,
                                             m * a2 + alpha / 12.0])
        first = np.arange(len(d0))
        span = 0.5 * (d0 + d1)
        ends = np.column_stack([x[:-2], x[1:-1], x[2:]])
    keep = (np.isfinite(psi) & (vs[:, 0] * vs[:, 1] > 0.0)
            & (np.min(np.abs(vs), axis=1) > min_speed) & (end >= t_start))
    return BalanceData(psi=psi[keep], t=centre[keep], weights=ws[keep], x=xs[keep],
                       v=vs[keep], xbar=x_mean[keep], span=span[keep], ends=ends[keep],
                       noise={s: c[keep] for s, c in noise.items()},
                       first=first[keep], samples=len(t))


@dataclass(frozen=True)
class Parameter:
    """One identified parameter: estimate and 95 % confidence interval (same unit).

    :param status: ``'estimated'`` (interval ``value +- half_width``), ``'at_bound'`` (held at
        its bound 0 by the constraint; interval ``[0, half_width]``) or ``'unidentifiable'``
        (the data cannot determine it: value and interval NaN, see ``note``).
    """

    name: str
    value: float
    half_width: float
    unit: str
    status: str = ESTIMATED
    note: str = ''

    @property
    def interval(self) -> tuple[float, float]:
        if self.status == AT_BOUND:
            return 0.0, self.half_width
        return self.value - self.half_width, self.value + self.half_width

    @property
    def identified(self) -> bool:
        return self.status != UNIDENTIFIABLE

    def covers(self, true: float) -> bool:
        """Whether the 95 % interval contains ``true`` (False when not identifiable)."""
        lo, hi = self.interval
        return self.identified and lo <= true <= hi


@dataclass(frozen=True)
class IdentificationResult:
    """Identified friction law (and external-load terms), with 95 % confidence intervals.

    :param parameters: by name: ``beta1``, ``beta2``, ``mu``, ``beta3``, ``k`` (linear load
        only), ``c0`` and ``a_<w>``, ``b_<w>`` for each load frequency ``w``.
    :param shape: the load shape fitted.
    :param windows: number of balance windows used.
    :param residual_rms: RMS of the fit residual (N).
    :param residual_autocorrelation: lag-one autocorrelation of the residual.
    :param interval_method: ``'noise model'`` (exact sandwich for the encoder's noise) or
        ``'HAC'`` (the residuals are correlated beyond what the noise explains).
    :param noise_std: the noise standard deviations estimated from the residuals (m for
        position, m/s for velocity).
    :param notes: what the fit had to decide (terms dropped, fallbacks), for the reader.
    """

    parameters: dict[str, Parameter]
    shape: str
    windows: int
    residual_rms: float
    residual_autocorrelation: float
    interval_method: str = 'noise model'
    noise_std: dict[str, float] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    def __getitem__(self, name: str) -> float:
        return self.parameters[name].value

    def model(self) -> FrictionModel:
        """The identified friction law as a :class:`FrictionModel` (unidentified terms 0)."""
        p = self.parameters

        def value(name: str, default: float = 0.0) -> float:
            par = p.get(name)
            return par.value if par is not None and par.identified else default

        beta2 = value('beta2')
        load = LinearLoad(value('k')) if self.shape == 'linear' else ConstantLoad(1.0)
        return FrictionModel(coulomb=CoulombFriction(value('beta1')),
                             stribeck=StribeckFriction(beta2, value('mu', 1.0) if beta2 else 1.0),
                             viscous=ViscousFriction(value('beta3')), load=load)

    def table(self, truth: Mapping[str, float] | None = None) -> str:
        """Markdown table of estimate, 95 % interval and (if given) the true value."""
        head = '| parameter | estimate | 95 % interval | unit |'
        rule = '|---|---|---|---|'
        if truth is not None:
            head += ' true | error |'
            rule += '---|---|'
        lines = [head, rule]
        for name, par in self.parameters.items():
            lo, hi = par.interval
            if par.status == UNIDENTIFIABLE:
                row = f'| `{name}` | not identifiable | | {par.unit} |'
            elif par.status == AT_BOUND:
                row = f'| `{name}` | 0 (at bound) | [0, {hi:.5g}] | {par.unit} |'
            else:
                row = f'| `{name}` | {par.value:.5g} | [{lo:.5g}, {hi:.5g}] | {par.unit} |'
            if truth is not None:
                if name in truth and par.identified:
                    true = truth[name]
                    rel = (f'{100.0 * (par.value - true) / true:+.2f} %' if true != 0.0
                           else f'{par.value - true:+.3g}')
                    row += f' {true:.5g} | {rel} |'
                elif name in truth:
                    row += f' {truth[name]:.5g} | |'
                else:
                    row += ' | |'
            lines.append(row)
        out = '\n'.join(lines)
        extra = [f'intervals: {self.interval_method}'] + list(self.notes)
        return out + '\n\n' + '\n'.join(f'- {n}' for n in extra)


def true_parameters(model: FrictionModel) -> dict[str, float]:
    """A friction model's parameters under the names :func:`identify` reports.

    For a constant load the betas are multiplied by its value (what is identifiable).
    """
    load = model.load
    scale = getattr(load, 'value', 1.0) if isinstance(load, ConstantLoad) else 1.0
    out = {'beta1': scale * model.coulomb.beta1, 'beta2': scale * model.stribeck.beta2,
           'mu': model.stribeck.mu, 'beta3': scale * model.viscous.beta3}
    if isinstance(load, LinearLoad):
        out['k'] = load.k
    return out


class _Regression:
    """Design of the separable problem: linear columns given the nonlinear (mu, k).

    The profile search solves the linear least squares for some hundreds of (mu, k); most
    columns (the constant and the load sinusoids, and for a constant load also Coulomb and
    viscous) do not depend on them. Those are integrated and factored (``A0 = Q0 R0``) once,
    and the part of the target orthogonal to them kept; each solve integrates only the
    varying columns, orthogonalises them against ``Q0`` and factors them beside that target
    part, which gives the small triangular factor of the whole design and, exactly, the
    residual norm the factor cannot reach. Every active set of the nonnegativity constraint
    is then solved on that small factor: the same least squares as on the whole design,
    without re-factoring it or forming an N-long residual. Many (mu, k) at once (the grid)
    are solved side by side, so that each pass over the windows serves all of them.
    """

    BATCH_ELEMENTS = 200_000
    """Largest number of integrated window values held at once in a batched solve (1.6 MB):
    the grid is solved in chunks of points of this size, which stay in the cache (larger
    ones are slower)."""

    def __init__(self, data: BalanceData, shape: str, stribeck: bool, viscous: bool,
                 frequencies: Sequence[float]) -> None:
        self.data = data
        self.shape = shape
        self.stribeck = stribeck
        self.viscous = viscous
        self.frequencies = tuple(float(w) for w in frequencies)
        self.linear_names = ['beta1'] + (['beta2'] if stribeck else []) + (
            ['beta3'] if viscous else []) + ['c0']
        for w in self.frequencies:
            self.linear_names += [f'a_{w:g}', f'b_{w:g}']
        self.nonlinear_names = (['mu'] if stribeck else []) + (
            ['k'] if shape == 'linear' else [])
        self.nonneg = [i for i, n in enumerate(self.linear_names) if n in NONNEGATIVE]
        self.transform = _Integrator(data.first, max(c.shape[1] for c in data.noise.values())
                                     - 1 if data.noise else 0)
        self.target = self.transform.apply(data.psi)
        self.sign, self.speed = np.sign(data.v), np.abs(data.v)
        varying = ({'beta1', 'beta2', 'beta3'} if shape == 'linear' else set()) | (
            {'beta2'} if stribeck else set())
        self.varying = [i for i, n in enumerate(self.linear_names) if n in varying]
        self.fixed = [i for i in range(len(self.linear_names)) if i not in self.varying]
        anywhere = np.ones(len(self.nonlinear_names))  # the fixed columns do not depend on it
        # per point of the windows an array over the windows, shaped to broadcast against
        # the nonlinear values along the middle axis: (point, 1, window)
        self._by_point = {name: np.ascontiguousarray(a.T)[:, None, :] for name, a in (
            ('x', data.x), ('ends', data.ends), ('weights', data.weights), ('-v', -data.v),
            ('-sign', -self.sign), ('speed', self.speed))}
        self._ends_are_x = np.array_equal(data.x, data.ends)
        self.fixed_columns = self.transform.apply(
            self.columns(anywhere, [self.linear_names[i] for i in self.fixed]))
        self.q0, self.r0 = np.linalg.qr(self.fixed_columns)
        self.q0_target = self.q0.T @ self.target
        # the target's part the fixed columns cannot reach, by Gram-Schmidt twice
        perp = self.target - self.q0 @ self.q0_target
        self.target_perp = perp - self.q0 @ (self.q0.T @ perp)
        # the factor's columns, as linear_names indices, and back
        self.unpermute = np.argsort(self.fixed + self.varying)

    def columns(self, nonlinear: np.ndarray, names: Sequence[str] | None = None
                ) -> np.ndarray:
        """The design's columns (window means of the regressors) for ``nonlinear``: all of
        ``linear_names``, or only ``names`` in that order."""
        return self._columns(np.asarray(nonlinear, dtype=float).reshape(1, -1), names)[0].T

    def _columns(self, points: np.ndarray, names: Sequence[str] | None = None) -> np.ndarray:
        """:meth:`columns` at each row of ``points`` (nonlinear values), shape
        ``(points, names, windows)``: the windows along the last axis, so that every
        elementwise operation runs along them (a short axis there is several times slower)."""
        d = self.data
        names = self.linear_names if names is None else list(names)
        values = dict(zip(self.nonlinear_names, points.T))
        n = len(d.psi)
        out = np.empty((len(points), len(names), n))
        at = {name: j for j, name in enumerate(names)}
        by = self._by_point
        if set(names) & {'beta1', 'beta2', 'beta3'}:
            if self.shape == 'linear':
                k = values['k'][:, None]
                u = 1.0 + k * by['ends']
                lo = _row_reduce(np.minimum, u)
                cut = not np.all(lo >= 0.0)  # the load reaches 0 somewhere
                # full state: the load's points are the window's samples themselves, where
                # max(0, u) is u unless the load is cut off
                phi = u if self._ends_are_x else 1.0 + k * by['x']
                if cut or not self._ends_are_x:
                    phi = np.maximum(0.0, phi)
                weighted = by['weights'] * phi
                if 'beta1' in names and not cut:
                    phi_bar = 1.0 + k * d.xbar
                elif 'beta1' in names:
                    phi_bar = np.where(lo >= 0.0, 1.0 + k * d.xbar, 0.0)
                    straddle = (lo < 0.0) & (_row_reduce(np.maximum, u) > 0.0)
                    if np.any(straddle):
                        phi_bar[straddle] = _clipped_kernel_mean(u[:, straddle].T)
            else:
                phi_bar, weighted = np.ones(n), by['weights']
        # the columns are minus the friction regressors: the signs are negated beforehand
        if 'beta1' in names:
            np.multiply(phi_bar, by['-sign'][0, 0], out=out[:, at['beta1']])
        if 'beta2' in names:
            decay = np.exp(-np.minimum(values['mu'], 1e6)[:, None] * by['speed'])
            _row_reduce(np.add, weighted * by['-sign'] * decay, out=out[:, at['beta2']])
        if 'beta3' in names:
            _row_reduce(np.add, weighted * by['-v'], out=out[:, at['beta3']])
        if 'c0' in names:
            out[:, at['c0']] = 1.0
        order = max((c.shape[1] - 1 for c in d.noise.values()), default=1)
        for w in self.frequencies:
            if f'a_{w:g}' not in names:
                continue
            half = 0.5 * w * d.span
            mean = np.where(half != 0.0, np.sin(half) / np.where(half != 0.0, half, 1.0),
                            1.0) ** order
            out[:, at[f'a_{w:g}']] = mean * np.sin(w * d.t)
            out[:, at[f'b_{w:g}']] = mean * np.cos(w * d.t)
        return out

    def solve_linear(self, nonlinear: np.ndarray) -> tuple[np.ndarray, float]:
        """Nonnegative least squares in the betas on the integrated balance (exact: the
        best feasible active set): the linear parameters and the residual sum of squares."""
        theta, rss = self.solve_linear_at(np.asarray(nonlinear, dtype=float).reshape(1, -1))
        return theta[0], float(rss[0])

    def solve_linear_at(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`solve_linear` at each row of ``points``: the linear parameters ``(points,
        linear)`` and the residual sums of squares ``(points,)``.

        With a Stribeck term on a linear load the Coulomb and viscous columns depend on ``k``
        alone: they are built, integrated and orthogonalised once per distinct ``k`` (the
        grid has 11 for 187 points). The points are then solved in chunks of
        :attr:`BATCH_ELEMENTS`."""
        names = [self.linear_names[i] for i in self.varying]
        by_k = ([n for n in names if n != 'beta2']
                if self.stribeck and 'k' in self.nonlinear_names else [])
        shared, which = None, np.zeros(len(points), dtype=int)
        if by_k:
            _, first, which = np.unique(points[:, -1], return_index=True, return_inverse=True)
            shared = self._orthogonal(points[first], by_k)
        n, m = len(self.target), len(self.varying)
        chunk = max(1, self.BATCH_ELEMENTS // max(1, n * (m + 1)))
        parts = [self._solve_chunk(points[i:i + chunk], by_k, shared, which[i:i + chunk])
                 for i in range(0, len(points), chunk)]
        return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))

    def _orthogonal(self, points: np.ndarray, names: Sequence[str]
                    ) -> tuple[np.ndarray, np.ndarray]:
        """The columns ``names`` at each point, integrated, as ``Q0^T v`` ``(points, names,
        fixed)`` and the rest orthogonal to ``Q0`` ``(points, names, integrated windows)``,
        by Gram-Schmidt against ``Q0`` twice (to rounding)."""
        g, m, f = len(points), len(names), len(self.fixed)
        cols = self._columns(points, names).reshape(g * m, len(self.data.psi))
        varying = self.transform.apply(cols.T).T
        c = varying @ self.q0
        rest = varying - c @ self.q0.T
        again = rest @ self.q0
        rest -= again @ self.q0.T
        c += again
        return c.reshape(g, m, f), rest.reshape(g, m, len(self.target_perp))

    def _solve_chunk(self, points: np.ndarray, by_k: Sequence[str],
                     shared: tuple[np.ndarray, np.ndarray] | None, which: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The points' solves; the columns ``by_k`` taken from ``shared`` (of
        :meth:`_orthogonal`, at the points' distinct ``k``, row ``which``)."""
        g, f, m = len(points), len(self.fixed), len(self.varying)
        names = [self.linear_names[i] for i in self.varying]
        own = [n for n in names if n not in by_k]
        c_own, rest_own = self._orthogonal(points, own)
        n = len(self.target_perp)
        # [A0 V] = [Q0 Q1] [[R0 C], [0 R1]]: QR of [V_perp t_perp] per point gives R1,
        # Q1^T t and, last, the norm of what is left
        stack, c = np.empty((g, m + 1, n)), np.empty((g, m, f))
        for j, name in enumerate(names):
            if name in by_k:
                c[:, j], stack[:, j] = shared[0][which, by_k.index(name)], \
                    shared[1][which, by_k.index(name)]
            else:
                c[:, j], stack[:, j] = c_own[:, own.index(name)], rest_own[:, own.index(name)]
        stack[:, m] = self.target_perp
        factors = np.linalg.qr(stack.transpose(0, 2, 1), mode='r')
        r = np.zeros((g, f + m, f + m))
        r[:, :f, :f] = self.r0
        r[:, :f, f:] = c.transpose(0, 2, 1)
        r[:, f:, f:] = factors[:, :m, :m]
        rhs = np.concatenate([np.broadcast_to(self.q0_target, (g, f)), factors[:, :m, m]],
                             axis=1)
        rcond = np.finfo(float).eps * max(n, f + m)
        thetas, small = _nonnegative_lstsq(r[:, :, self.unpermute], rhs, self.nonneg,
                                           rcond=rcond)
        return thetas, small + factors[:, m, m] ** 2

    def model(self, params: np.ndarray) -> np.ndarray:
        n_lin = len(self.linear_names)
        return self.columns(params[n_lin:]) @ params[:n_lin]


class _Integrator:
    """The balance integrated within each run of consecutive windows, start values removed.

    A window's balance error is a difference (full state: first, of the velocity noise;
    position only: second, of the position noise) of white encoder noise, so least squares on
    the windows themselves weighs the noise's high frequencies, which carry nothing about a
    smooth friction law, and determines the law's shape (the Stribeck decay against viscous
    friction) poorly. Summing ``order`` times within each run of windows that share samples
    turns the error back into about white noise (least squares is then close to generalised
    least squares: the impulse, or for position only the displacement, balance); each run's
    unknown start values (a polynomial of degree ``order - 1`` in the window index) are
    projected out. ``order = 0`` leaves the windows as they are.
    """

    def __init__(self, first: np.ndarray, order: int) -> None:
        self.order = order
        self.size = len(first)
        breaks = np.flatnonzero(np.diff(first) != 1) + 1
        starts, ends = np.r_[0, breaks], np.r_[breaks, len(first)]
        self.runs: list[tuple[int, int, np.ndarray]] = []
        for a, b in zip(starts, ends):
            if b - a > order + 1:
                basis = np.vander(np.linspace(-1.0, 1.0, b - a), order, increasing=True)
                q, _ = np.linalg.qr(basis) if order else (np.zeros((b - a, 0)), None)
                self.runs.append((int(a), int(b), q))
        # the runs side by side, for apply: the rows kept (one block or not), where each run
        # starts among them, their lengths, and the runs' bases end to end (order, rows)
        self.lengths = np.array([b - a for a, b, _ in self.runs], dtype=int)
        self.kept = np.concatenate([np.arange(a, b) for a, b, _ in self.runs]
                                   or [np.zeros(0, dtype=int)])
        self.starts = np.r_[0, np.cumsum(self.lengths)[:-1]].astype(int)
        self.block = bool(self.runs) and self.kept[-1] - self.kept[0] + 1 == len(self.kept)
        self.basis = (np.concatenate([q for _, _, q in self.runs]).T if self.runs
                      else np.zeros((order, 0)))

    def apply(self, m: np.ndarray) -> np.ndarray:
        """Rows of ``m`` (one per window) to the integrated, start-free rows of every run.

        All runs at once, along the last axis of ``m``'s transpose: each run's total is taken
        off at the next run's start before one cumulative sum over all kept rows, and each
        run's basis coefficients are summed segment by segment."""
        y = np.array(m.T[..., self.kept[0]:self.kept[-1] + 1] if self.block
                     else m.T[..., self.kept])
        if not self.runs:
            return y.T
        for _ in range(self.order):
            totals = np.add.reduceat(y, self.starts, axis=-1)
            y[..., self.starts[1:]] -= totals[..., :-1]
            np.cumsum(y, axis=-1, out=y)
        coefs = [np.add.reduceat(y * q, self.starts, axis=-1) for q in self.basis]
        for q, coef in zip(self.basis, coefs):
            y -= q * np.repeat(coef, self.lengths, axis=-1)
        return y.T

    def adjoint(self, m: np.ndarray) -> np.ndarray:
        """The transpose of :meth:`apply`: integrated rows back onto the windows."""
        out = np.zeros((self.size,) + m.shape[1:])
        offset = 0
        for a, b, q in self.runs:
            y = m[offset:offset + b - a]
            offset += b - a
            y = y - q @ (q.T @ y)
            for _ in range(self.order):
                y = np.cumsum(y[::-1], axis=0)[::-1]
            out[a:b] = y
        return out


_NODES = (np.arange(64) + 0.5) / 64.0


def _row_reduce(op: np.ufunc, a: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``op`` over the first axis of ``a`` (a window's two or three points), from the left,
    point by point (into ``out`` if given): numpy's reduction along so short an axis is
    several times slower."""
    out = op(a[0], a[1], out=out)
    for j in range(2, a.shape[0]):
        out = op(out, a[j], out=out)
    return out


def _clipped_kernel_mean(u: np.ndarray) -> np.ndarray:
    """Kernel mean of ``max(0, u(t))`` for ``u`` linear between a window's samples: a box
    over two samples, a hat (rising, then falling) over three; by a 64-point midpoint rule
    per interval, for the few windows the load's cut-off falls in."""
    if u.shape[1] == 2:
        line = u[:, :1] + (u[:, 1:] - u[:, :1]) * _NODES
        return np.mean(np.maximum(0.0, line), axis=1)
    rise = u[:, :1] + (u[:, 1:2] - u[:, :1]) * _NODES
    fall = u[:, 1:2] + (u[:, 2:] - u[:, 1:2]) * _NODES
    return (np.mean(np.maximum(0.0, rise) * _NODES, axis=1)
            + np.mean(np.maximum(0.0, fall) * (1.0 - _NODES), axis=1))


def _nonnegative_lstsq(a: np.ndarray, b: np.ndarray, nonneg: Sequence[int],
                       rcond: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``min |a x - b|^2`` with ``x_i >= 0`` for ``i`` in ``nonneg`` (a few indices), for a
    stack of problems (``a`` ``(problems, rows, cols)``, ``b`` ``(problems, rows)``).

    The optimum of this convex problem is the unconstrained solution on some set of free
    variables with the others at 0; every such set is tried, every set of every problem in
    one batched SVD, and the best feasible one kept. ``rcond`` is numpy's ``lstsq`` cut-off
    for small singular values (its default where None).

    Each set's least squares is that of ``a`` with its held columns zeroed: their singular
    values are 0, below any cut-off, so the minimum-norm solution (numpy's ``lstsq``) is the
    set's own with 0 for them. Per problem the unconstrained solution is kept when feasible
    (it is the optimum), else the feasible set of the least residual, the first on a tie.
    Solved one set at a time with ``lstsq``, these tiny problems cost a call each, a quarter
    of an identification."""
    cols = a.shape[-1]
    free, signed = _active_set_masks(cols, tuple(nonneg))
    if rcond is None:
        rcond = np.finfo(float).eps * max(a.shape[-2:])
    held = a[:, None, :, :] * free[None, :, None, :]  # (problems, sets, rows, cols)
    u, sv, vt = np.linalg.svd(held, full_matrices=False)
    keep = sv > rcond * sv[..., :1]
    inverse = np.divide(1.0, sv, out=np.zeros_like(sv), where=keep)
    coef = np.einsum('psri,pr->psi', u, b) * inverse
    # held columns and columns of zeros take no part: exactly 0 (the fit's at-bound test)
    x = np.einsum('psij,psi->psj', vt, coef) * np.any(held != 0.0, axis=-2)
    residual = b[:, None, :] - np.einsum('psrc,psc->psr', held, x)
    rss = np.einsum('psr,psr->ps', residual, residual)
    feasible = ~np.any((x < 0.0) & signed[None], axis=-1)
    rss_feasible = np.where(feasible, rss, np.inf)
    best = np.where(feasible[:, 0], 0, np.argmin(rss_feasible, axis=1))
    rows = np.arange(len(a))
    return x[rows, best], rss_feasible[rows, best]


@functools.lru_cache(maxsize=None)
def _active_set_masks(n: int, nonneg: tuple[int, ...]
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The active sets of :func:`_nonnegative_lstsq` as masks ``(sets, n)``: the variables
    each set leaves free, by number held at 0 (the unconstrained set first), and those of
    them constrained (prepared once)."""
    sets = [[i for i in range(n) if i not in held] for k in range(len(nonneg) + 1)
            for held in itertools.combinations(nonneg, k)]
    free = np.zeros((len(sets), n))
    for i, chosen in enumerate(sets):
        free[i, chosen] = 1.0
    constrained = np.zeros(n, dtype=bool)
    constrained[list(nonneg)] = True
    return free, (free > 0.0) & constrained[None]


def _bounded_simplex(fun: Callable[[np.ndarray], float], x0: np.ndarray, lo: np.ndarray,
                     hi: np.ndarray, scale: np.ndarray, iterations: int = 80) -> np.ndarray:
    """Nelder-Mead on a box (points clipped into it); for the one or two nonlinear
    parameters of the profile, started from the best grid point."""
    n = len(x0)
    clip = lambda p: np.minimum(hi, np.maximum(lo, p))  # noqa: E731
    simplex = [clip(x0)] + [clip(x0 + scale * np.eye(n)[i]) for i in range(n)]
    values = [fun(p) for p in simplex]
    for _ in range(iterations):
        order = np.argsort(values)
        simplex = [simplex[i] for i in order]
        values = [values[i] for i in order]
        if abs(values[-1] - values[0]) <= 1e-12 * max(1.0, abs(values[0])):
            break
        centroid = np.mean(simplex[:-1], axis=0)
        reflected = clip(centroid + (centroid - simplex[-1]))
        fr = fun(reflected)
        if fr < values[0]:
            expanded = clip(centroid + 2.0 * (centroid - simplex[-1]))
            fe = fun(expanded)
            simplex[-1], values[-1] = (expanded, fe) if fe < fr else (reflected, fr)
        elif fr < values[-2]:
            simplex[-1], values[-1] = reflected, fr
        else:
            contracted = clip(centroid + 0.5 * (simplex[-1] - centroid))
            fc = fun(contracted)
            if fc < values[-1]:
                simplex[-1], values[-1] = contracted, fc
            else:
                simplex = [simplex[0] + 0.5 * (p - simplex[0]) for p in simplex]
                values = [values[0]] + [fun(p) for p in simplex[1:]]
    return simplex[int(np.argmin(values))]


@dataclass
class _Fit:
    reg: _Regression
    params: np.ndarray
    residual: np.ndarray
    cov: np.ndarray
    at_bound: list[int]
    method: str
    noise_std: dict[str, float]


def _fit(data: BalanceData, shape: str, stribeck: bool, viscous: bool,
         frequencies: Sequence[float], mu_range: tuple[float, float],
         k_range: tuple[float, float]) -> _Fit:
    reg = _Regression(data, shape, stribeck, viscous, frequencies)
    n_lin, n_nl = len(reg.linear_names), len(reg.nonlinear_names)
    if len(data.psi) < 3 * (n_lin + n_nl):
        raise ValueError(f'only {len(data.psi)} sliding windows: too few to identify '
                         f'{n_lin + n_nl} parameters')
    # the nonlinear parameters in search coordinates: log mu, k
    lo, hi, grids = [], [], []
    if stribeck:
        lo.append(math.log(mu_range[0]))
        hi.append(math.log(mu_range[1]))
        grids.append(np.linspace(lo[-1], hi[-1], 17))
    if shape == 'linear':
        lo.append(k_range[0])
        hi.append(k_range[1])
        grids.append(np.linspace(k_range[0], k_range[1], 11))

    def natural(p: np.ndarray) -> np.ndarray:
        q = np.array(p, dtype=float)
        if stribeck:
            q[0] = math.exp(q[0])
        return q

    known: dict[tuple[float, ...], float] = {}

    def profile(p: np.ndarray) -> float:
        # the simplex comes back to points (clipped to the box, shrunk onto), solved once
        key = tuple(p.tolist())
        if key not in known:
            known[key] = reg.solve_linear(natural(p))[1]
        return known[key]

    if n_nl:
        points = np.array(np.meshgrid(*grids)).reshape(n_nl, -1).T
        # the whole grid in one batched solve; its first best point starts the simplex
        rss = reg.solve_linear_at(np.array([natural(p) for p in points]))[1]
        best = points[int(np.argmin(rss))]
        lo_a, hi_a = np.array(lo), np.array(hi)
        start = _bounded_simplex(profile, best, lo_a, hi_a, (hi_a - lo_a) / 40.0)
        nonlinear = natural(start)
    else:
        nonlinear = np.zeros(0)
    theta, _ = reg.solve_linear(nonlinear)
    params = np.concatenate([theta, nonlinear])
    residual = data.psi - reg.model(params)
    at_bound = [i for i in reg.nonneg if theta[i] == 0.0]
    jac = _model_jacobian(reg, params)
    cov, method, noise = _covariance(_with_regressor_noise(data, reg, params), reg.transform,
                                     jac, residual)
    return _Fit(reg, params, residual, cov, at_bound, method, noise)


def _with_regressor_noise(data: BalanceData, reg: _Regression, params: np.ndarray
                          ) -> BalanceData:
    """The windows' noise coefficients including the path through the regressors.

    On a linear load the Coulomb regressor ``phi(xbar) sgn(v)`` is built from the same noisy
    positions as the balance (errors in variables), so a window's residual responds to a
    sample's position noise by the balance's coefficient minus the model's: ``beta1 k sgn(v)``
    times the sample's weight in ``xbar``. (The Stribeck and viscous regressors' share, through
    the velocities, is left out: it is far smaller.)
    """
    if reg.shape != 'linear' or 'position' not in data.noise:
        return data
    values = dict(zip(reg.linear_names + reg.nonlinear_names, params))
    k, beta1 = values['k'], values['beta1']
    width = data.noise['position'].shape[1]
    weights = np.array([0.5, 0.5]) if width == 2 else np.array([1.0, 10.0, 1.0]) / 12.0
    sliding = np.min(1.0 + k * data.ends, axis=1) >= 0.0
    gain = np.where(sliding, beta1 * k * np.sign(data.v[:, 0]), 0.0)
    noise = dict(data.noise)
    noise['position'] = data.noise['position'] + gain[:, None] * weights[None, :]
    return dataclasses.replace(data, noise=noise)


def _model_jacobian(reg: _Regression, params: np.ndarray) -> np.ndarray:
    """d model / d params: the linear columns exactly, the nonlinear ones by central
    differences (steps scaled to each parameter)."""
    n_lin = len(reg.linear_names)
    cols = reg.columns(params[n_lin:])
    jac = [cols]
    for i in range(n_lin, len(params)):
        h = 1e-6 * max(1.0, abs(params[i]))
        up, down = params.copy(), params.copy()
        up[i] += h
        down[i] -= h
        jac.append(((reg.model(up) - reg.model(down)) / (2.0 * h))[:, None])
    return np.hstack(jac)


def _noise_products(data: BalanceData, jac: np.ndarray) -> dict[str, np.ndarray]:
    """``J^T C_s`` per noise source: each column of J spread back onto the samples."""
    out = {}
    for source, coef in data.noise.items():
        width = coef.shape[1]
        jt_c = np.zeros((jac.shape[1], data.samples + width))
        for j in range(width):
            np.add.at(jt_c.T, data.first + j, jac * coef[:, j:j + 1])
        out[source] = jt_c
    return out


def _covariance(data: BalanceData, transform: _Integrator, jac: np.ndarray,
                residual: np.ndarray) -> tuple[np.ndarray, str, dict[str, float]]:
    """Covariance of the estimate: the noise model's exact sandwich, or HAC if it fails.

    The estimate is least squares on the integrated balance, ``(Jt^T Jt)^-1 Jt^T T e``
    (``Jt = T J``), and the balance error ``e`` is a known linear map of the encoder's noise,
    so its covariance follows exactly from the noise variances. Every parameter's column
    stays in, also for one held at its bound 0: the others' intervals then allow for it
    being positive (fixing it would narrow them around the value the bound forces).
    """
    jt = transform.apply(jac)
    rt = transform.apply(residual)
    n, p = jt.shape
    a_inv = np.linalg.pinv(jt.T @ jt)
    noise_std = _noise_variances(data, residual)
    if _ljung_box(rt, 1) <= LJUNG_BOX_LIMIT:
        products = _noise_products(data, transform.adjoint(jt))
        meat = sum(v * v * (products[s] @ products[s].T) for s, v in noise_std.items())
        return a_inv @ meat @ a_inv, 'noise model', noise_std
    scores = jt * rt[:, None]
    rho = min(max(_autocorrelation(rt, 1), -0.97), 0.97)
    alpha = 4.0 * rho * rho / ((1.0 - rho) ** 2 * (1.0 + rho) ** 2)
    lags = int(min(max(math.ceil(1.1447 * (alpha * n) ** (1.0 / 3.0)), 1), n // 4))
    meat = scores.T @ scores
    for lag in range(1, lags + 1):
        gamma = scores[lag:].T @ scores[:-lag]
        meat = meat + (1.0 - lag / (lags + 1.0)) * (gamma + gamma.T)
    return a_inv @ meat @ a_inv, 'HAC', noise_std


def _noise_variances(data: BalanceData, residual: np.ndarray) -> dict[str, float]:
    """Noise standard deviation per source, by the method of moments on the residuals.

    The residual power and the product of neighbouring windows, which share samples, are
    linear in the sources' variances (the few degrees of freedom the fit absorbs are
    neglected against thousands of windows); a source whose
    share of that product is not significant (below 3 standard errors) is taken as 0 and
    the others refitted from the power alone.
    """
    sources = list(data.noise)
    adjacent = np.flatnonzero(np.diff(data.first) == 1)
    power = np.zeros(len(sources))
    overlap = np.zeros(len(sources))
    for k, s in enumerate(sources):
        coef = data.noise[s]
        power[k] = float(np.sum(coef * coef))
        overlap[k] = float(np.sum(coef[adjacent, 1:] * coef[adjacent + 1, :-1]))
    e0 = float(residual @ residual)
    e1 = float(residual[adjacent] @ residual[adjacent + 1])
    active = list(range(len(sources)))
    variances = np.zeros(len(sources))
    if len(active) > 1:
        try:
            sol = np.linalg.solve(np.array([power, overlap]), np.array([e0, e1]))
        except np.linalg.LinAlgError:
            sol = np.full(len(sources), -1.0)
        standard_error = e0 / math.sqrt(max(len(residual), 1))
        active = [k for k in active if sol[k] > 0.0
                  and abs(sol[k] * overlap[k]) > 3.0 * standard_error]
        if not active:
            active = [int(np.argmax(power))]
    if len(active) == 1:
        variances[active[0]] = max(e0 / power[active[0]], 0.0)
    else:
        variances[active] = np.linalg.solve(np.array([power[active], overlap[active]]),
                                            np.array([e0, e1]))
    return {s: math.sqrt(max(v, 0.0)) for s, v in zip(sources, variances)}


def _autocorrelation(r: np.ndarray, lag: int) -> float:
    if len(r) <= lag + 1:
        return 0.0
    r = r - np.mean(r)
    denominator = float(r @ r)
    return float(r[lag:] @ r[:-lag]) / denominator if denominator > 0.0 else 0.0


def _ljung_box(r: np.ndarray, first_lag: int) -> float:
    """Ljung-Box statistic of :data:`LJUNG_BOX_LAGS` lags from ``first_lag`` on."""
    n = len(r)
    lags = range(first_lag, first_lag + LJUNG_BOX_LAGS)
    return n * (n + 2) * sum(_autocorrelation(r, k) ** 2 / (n - k) for k in lags if n > k)


def _half_width(cov: np.ndarray, i: int) -> float:
    """The 95 % half-width of parameter ``i``; infinite where its variance is not a number
    or came out negative (a covariance too ill-conditioned to say: the noise swamps it)."""
    var = cov[i, i]
    return Z95 * math.sqrt(var) if np.isfinite(var) and var >= 0.0 else math.inf


def _stribeck_problem(fit: _Fit, mu_range: tuple[float, float]) -> str:
    """Why the fitted Stribeck pair cannot be trusted ('' if it can)."""
    names = fit.reg.linear_names + fit.reg.nonlinear_names
    i_b, i_mu = names.index('beta2'), names.index('mu')
    beta2, mu = fit.params[i_b], fit.params[i_mu]
    hw_b, hw_mu = _half_width(fit.cov, i_b), _half_width(fit.cov, i_mu)
    log_span = math.log(mu_range[1] / mu_range[0])
    if i_b in fit.at_bound or beta2 - hw_b <= 0.0:
        return 'beta2 is not distinguishable from 0'
    largest = float(np.max(np.abs(fit.reg.data.psi)))
    if beta2 > STRIBECK_IMPLAUSIBLE * largest:
        return (f'beta2 = {beta2:.3g} N is over {STRIBECK_IMPLAUSIBLE:g} times the largest '
                f'force in the balance ({largest:.3g} N): the decay mu hides it wherever the '
                f'stage moved')
    beta1 = fit.params[names.index('beta1')]
    if beta2 < STRIBECK_NEGLIGIBLE * (beta1 + beta2):
        return (f'beta2 is below {100 * STRIBECK_NEGLIGIBLE:g} % of the static friction: '
                f'its decay mu means nothing')
    if min(math.log(mu / mu_range[0]), math.log(mu_range[1] / mu)) < 0.02 * log_span:
        return f'mu ran to the end of its search range {mu_range}'
    if not hw_mu < mu:
        return 'the interval of mu includes 0'
    return ''


def identify(columns: Mapping[str, np.ndarray], mass: float, stiffness: float, *,
             shape: str = 'constant', stribeck: bool = True, viscous: bool = True,
             load_frequencies: Sequence[float] = (), min_speed: float = 0.005,
             t_start: float = 5.0, mu_range: tuple[float, float] = (0.05, 100.0),
             k_range: tuple[float, float] = (-5.0, 5.0)) -> IdentificationResult:
    """Fit the friction law of eqs. (2)-(4) to a run's force balance (see the module doc).

    :param columns: trajectory columns (``t``, ``x_meas``, ``v_meas``, ``applied``).
    :param mass: m (kg), as the controller knows it (assumption ii).
    :param stiffness: alpha (N/m), as the controller knows it.
    :param shape: normal-load shape: ``'constant'`` or ``'linear'`` (``1 + k x``).
    :param stribeck: try the Stribeck term (``beta2``, ``mu``); it is dropped and reported
        as not identifiable when the data cannot determine it.
    :param viscous: fit the viscous term (``beta3``).
    :param load_frequencies: known frequencies (rad/s) of a periodic external load whose
        amplitudes and phases are fitted along; a constant load is always fitted.
    :param min_speed: windows with a speed at or below this (m/s) are not used.
    :param t_start: windows before this time (s) are not used.
    :param mu_range: search range of ``mu`` (s/m), both ends > 0.
    :param k_range: search range of ``k`` (1/m).
    """
    if shape not in SHAPES:
        raise ValueError(f'load shape must be one of {SHAPES}, got {shape!r}')
    if not (0.0 < mu_range[0] < mu_range[1] and math.isfinite(mu_range[1])):
        raise ValueError(f'mu_range must be two finite values 0 < low < high, got {mu_range}')
    if not k_range[0] < k_range[1]:
        raise ValueError(f'k_range must be (low, high) with low < high, got {k_range}')
    data = balance_windows(columns, mass, stiffness, min_speed=min_speed, t_start=t_start)
    fit = _fit(data, shape, stribeck, viscous, load_frequencies, mu_range, k_range)
    notes: list[str] = []
    dropped = ''
    if stribeck:
        dropped = _stribeck_problem(fit, mu_range)
        if dropped:
            reduced = _fit(data, shape, False, viscous, load_frequencies, mu_range, k_range)
            if reduced.method == 'HAC' and fit.method == 'noise model':
                # the data reject the law without it: the term is there, only imprecise
                notes.append(f'Stribeck term imprecise ({dropped}) but needed: the fit '
                             f'without it leaves residuals the noise cannot explain')
                dropped = ''
            else:
                fit = reduced
                notes.append(f'Stribeck term not identifiable ({dropped}): refitted '
                             f'without it')
    if fit.method == 'HAC':
        notes.append('residuals correlated beyond the encoder noise (no noise, or a law the '
                     'data reject): intervals from HAC, not the noise model')
    names = fit.reg.linear_names + fit.reg.nonlinear_names
    found = {}
    for i, name in enumerate(names):
        hw = _half_width(fit.cov, i)
        status = AT_BOUND if i in fit.at_bound else ESTIMATED
        found[name] = Parameter(name, float(fit.params[i]), hw, UNITS.get(name, 'N'), status)
    if dropped:
        for name in ('beta2', 'mu'):
            found[name] = Parameter(name, math.nan, math.nan, UNITS[name], UNIDENTIFIABLE,
                                    dropped)
    if 'k' in found and all(found[n].value == 0.0 for n in ('beta1', 'beta2', 'beta3')
                            if n in found and found[n].identified):
        # every friction term at 0: nothing left for the load to scale, so k is not seen
        found['k'] = Parameter('k', math.nan, math.nan, UNITS['k'], UNIDENTIFIABLE,
                               'every friction term is 0: the load scales nothing')
        notes.append('no friction term distinguishable from 0 (the noise swamps it): the '
                     'load shape k is not identifiable')
    order = [n for n in ('beta1', 'beta2', 'mu', 'beta3', 'k') if n in found] + [
        n for n in found if n not in ('beta1', 'beta2', 'mu', 'beta3', 'k')]
    r = fit.residual
    return IdentificationResult(parameters={n: found[n] for n in order}, shape=shape,
                                windows=len(r), residual_rms=math.sqrt(float(r @ r) / len(r)),
                                residual_autocorrelation=_autocorrelation(r, 1),
                                interval_method=fit.method, noise_std=fit.noise_std,
                                notes=tuple(notes))
