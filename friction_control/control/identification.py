"""Friction identification: least squares on the force balance of a recorded or simulated run.

The exact force balance of each sample window (the paper's eq. 10 with the force actually
applied) measures the window mean of ``psi = tau1 - F``. Over windows in which the stage slides
one way (no reversal, no rest) the friction law of eqs. (2)-(4) is smooth, and

``psi_bar = -phi(x) [beta1 s + beta2 exp(-mu |v|) s + beta3 v] + c0 + sum_i (a_i sin w_i t
+ b_i cos w_i t)``

is linear in ``beta1, beta2, beta3`` and in the external-load terms, nonlinear only in ``mu``
and in the load slope ``k`` of ``phi(x) = 1 + k x`` (clipped at 0 as
:class:`friction_control.physics.friction.LinearLoad` is). The external load ``tau1`` is unknown;
it is modelled as a constant ``c0`` plus, optionally, sinusoids of *given* frequencies whose
amplitudes and phases are fitted (the frequencies of a known vibration source, say). The fit is
separable least squares: a grid over the nonlinear parameters with the linear ones solved exactly,
then Gauss-Newton (Levenberg-Marquardt) on all of them jointly. Confidence intervals come from the
Jacobian at the optimum, ``cov = s^2 (J^T J)^-1``, with the residual variance inflated by ``(1 +
rho) / (1 - rho)`` for the lag-one autocorrelation ``rho`` of the residuals (consecutive windows
are not independent); they are asymptotic, normal-theory intervals.

With a constant normal load, ``phi`` and the betas are not separately identifiable: the fit
reports ``phi = 1`` and betas that are ``phi * beta`` (compare to the true products).

Input columns are those :func:`friction_control.sim.simulation.simulate` returns (or a recording's
columns with the same names): ``t``, ``x_meas``, ``v_meas`` (NaN without a velocity sensor),
``applied`` (mean force over the interval ending at ``t``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from friction_control.physics.friction import (ConstantLoad, CoulombFriction, FrictionModel,
                                               LinearLoad, StribeckFriction, ViscousFriction)

SHAPES = ('constant', 'linear')
Z95 = 1.959963984540054
"""Two-sided 95 % normal quantile."""


@dataclass(frozen=True)
class BalanceData:
    """Force-balance windows ready for regression.

    :param psi: window-mean ``psi`` from the balance (N).
    :param t: window centre times (s).
    :param parts: per window, the (weight, x, v) points over which the friction regressors
        are averaged (the window's endpoints, or its sub-interval midpoints for position only).
    """

    psi: np.ndarray
    t: np.ndarray
    weights: np.ndarray
    x: np.ndarray
    v: np.ndarray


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
    keep = (np.isfinite(psi) & (vs[:, 0] * vs[:, 1] > 0.0)
            & (np.min(np.abs(vs), axis=1) > min_speed) & (end >= t_start))
    return BalanceData(psi=psi[keep], t=centre[keep], weights=ws[keep], x=xs[keep],
                       v=vs[keep])


@dataclass(frozen=True)
class Parameter:
    """One identified parameter: estimate and 95 % confidence half-width (same unit)."""

    name: str
    value: float
    half_width: float
    unit: str

    @property
    def interval(self) -> tuple[float, float]:
        return self.value - self.half_width, self.value + self.half_width


@dataclass(frozen=True)
class IdentificationResult:
    """Identified friction law (and external-load terms), with 95 % confidence intervals.

    :param parameters: by name: ``beta1``, ``beta2``, ``mu``, ``beta3``, ``k`` (linear load
        only), ``c0`` and ``a_<w>``, ``b_<w>`` for each load frequency ``w``.
    :param shape: the load shape fitted.
    :param windows: number of balance windows used.
    :param residual_rms: RMS of the fit residual (N).
    :param residual_autocorrelation: lag-one autocorrelation of the residual.
    """

    parameters: dict[str, Parameter]
    shape: str
    windows: int
    residual_rms: float
    residual_autocorrelation: float
    extras: dict[str, float] = field(default_factory=dict)

    def __getitem__(self, name: str) -> float:
        return self.parameters[name].value

    def model(self) -> FrictionModel:
        """The identified friction law as a :class:`FrictionModel` (negative fits clipped)."""
        p = self.parameters

        def nonneg(name: str, default: float = 0.0) -> float:
            return max(0.0, p[name].value) if name in p else default

        load = LinearLoad(p['k'].value) if self.shape == 'linear' else ConstantLoad(1.0)
        return FrictionModel(coulomb=CoulombFriction(nonneg('beta1')),
                             stribeck=StribeckFriction(nonneg('beta2'), nonneg('mu', 1.0)),
                             viscous=ViscousFriction(nonneg('beta3')), load=load)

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
            row = (f'| `{name}` | {par.value:.5g} | [{lo:.5g}, {hi:.5g}] | {par.unit} |')
            if truth is not None:
                if name in truth:
                    true = truth[name]
                    rel = (f'{100.0 * (par.value - true) / true:+.2f} %' if true != 0.0
                           else f'{par.value - true:+.3g}')
                    row += f' {true:.5g} | {rel} |'
                else:
                    row += ' | |'
            lines.append(row)
        return '\n'.join(lines)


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
    """Design of the separable problem: linear columns given the nonlinear (mu, k)."""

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

    def columns(self, nonlinear: np.ndarray) -> np.ndarray:
        d = self.data
        values = dict(zip(self.nonlinear_names, nonlinear))
        if self.shape == 'linear':
            phi = np.maximum(0.0, 1.0 + values['k'] * d.x)
        else:
            phi = np.ones_like(d.x)
        s = np.sign(d.v)
        cols = [-np.sum(d.weights * phi * s, axis=1)]
        if self.stribeck:
            cols.append(-np.sum(d.weights * phi * s * np.exp(-values['mu'] * np.abs(d.v)),
                                axis=1))
        if self.viscous:
            cols.append(-np.sum(d.weights * phi * d.v, axis=1))
        cols.append(np.ones(len(d.psi)))
        for w in self.frequencies:
            cols += [np.sin(w * d.t), np.cos(w * d.t)]
        return np.column_stack(cols)

    def solve_linear(self, nonlinear: np.ndarray) -> tuple[np.ndarray, float]:
        a = self.columns(nonlinear)
        theta, *_ = np.linalg.lstsq(a, self.data.psi, rcond=None)
        r = self.data.psi - a @ theta
        return theta, float(r @ r)

    def residual(self, params: np.ndarray) -> np.ndarray:
        n_lin = len(self.linear_names)
        return self.data.psi - self.columns(params[n_lin:]) @ params[:n_lin]


def identify(columns: Mapping[str, np.ndarray], mass: float, stiffness: float, *,
             shape: str = 'constant', stribeck: bool = True, viscous: bool = True,
             load_frequencies: Sequence[float] = (), min_speed: float = 0.005,
             t_start: float = 5.0, mu_range: tuple[float, float] = (0.05, 100.0),
             k_range: tuple[float, float] = (-5.0, 5.0)) -> IdentificationResult:
    """Fit the friction law of eqs. (2)-(4) to a run's force balance.

    :param columns: trajectory columns (``t``, ``x_meas``, ``v_meas``, ``applied``).
    :param mass: m (kg), known (assumption ii).
    :param stiffness: alpha (N/m), known.
    :param shape: normal-load shape: ``'constant'`` or ``'linear'`` (``1 + k x``).
    :param stribeck: fit the Stribeck term (``beta2``, ``mu``).
    :param viscous: fit the viscous term (``beta3``).
    :param load_frequencies: known frequencies (rad/s) of a periodic external load whose
        amplitudes and phases are fitted along; a constant load is always fitted.
    :param min_speed: windows with a speed at or below this (m/s) are not used.
    :param t_start: windows before this time (s) are not used.
    :param mu_range: search range of ``mu`` (s/m).
    :param k_range: search range of ``k`` (1/m).
    """
    if shape not in SHAPES:
        raise ValueError(f'load shape must be one of {SHAPES}, got {shape!r}')
    data = balance_windows(columns, mass, stiffness, min_speed=min_speed, t_start=t_start)
    reg = _Regression(data, shape, stribeck, viscous, load_frequencies)
    n_lin, n_nl = len(reg.linear_names), len(reg.nonlinear_names)
    if len(data.psi) < 3 * (n_lin + n_nl):
        raise ValueError(f'only {len(data.psi)} sliding windows: too few to identify '
                         f'{n_lin + n_nl} parameters')
    # Grid over the nonlinear parameters, linear ones solved exactly.
    grids = []
    if stribeck:
        grids.append(np.geomspace(mu_range[0], mu_range[1], 41))
    if shape == 'linear':
        grids.append(np.linspace(k_range[0], k_range[1], 41))
    best = (math.inf, np.zeros(0))
    for point in (np.array(p) for p in np.array(np.meshgrid(*grids)).reshape(n_nl, -1).T) \
            if n_nl else [np.zeros(0)]:
        _, rss = reg.solve_linear(point)
        if rss < best[0]:
            best = (rss, point)
    theta, _ = reg.solve_linear(best[1])
    params = _levenberg_marquardt(reg.residual, np.concatenate([theta, best[1]]))
    r = reg.residual(params)
    jac = _jacobian(reg.residual, params)
    dof = max(1, len(r) - len(params))
    s2 = float(r @ r) / dof
    rho = float(np.corrcoef(r[:-1], r[1:])[0, 1]) if len(r) > 2 else 0.0
    rho = min(max(rho, 0.0), 0.99)
    inflation = (1.0 + rho) / (1.0 - rho)
    cov = s2 * inflation * np.linalg.pinv(jac.T @ jac)
    units = {'beta1': 'N', 'beta2': 'N', 'beta3': 'N s/m', 'c0': 'N', 'mu': 's/m', 'k': '1/m'}
    names = reg.linear_names + reg.nonlinear_names
    order = [n for n in ('beta1', 'beta2', 'mu', 'beta3', 'k') if n in names] + [
        n for n in names if n not in ('beta1', 'beta2', 'mu', 'beta3', 'k')]
    out = {}
    for name in order:
        i = names.index(name)
        out[name] = Parameter(name, float(params[i]), Z95 * math.sqrt(max(cov[i, i], 0.0)),
                              units.get(name, 'N'))
    return IdentificationResult(parameters=out, shape=shape, windows=len(r),
                                residual_rms=math.sqrt(float(r @ r) / len(r)),
                                residual_autocorrelation=rho)


def _jacobian(fun, p: np.ndarray) -> np.ndarray:
    """Forward-difference Jacobian of ``fun`` at ``p`` (steps scaled to each entry)."""
    f0 = fun(p)
    jac = np.empty((len(f0), len(p)))
    for i in range(len(p)):
        h = 1e-7 * max(1.0, abs(p[i]))
        q = p.copy()
        q[i] += h
        jac[:, i] = (fun(q) - f0) / h
    return jac


def _levenberg_marquardt(fun, p0: np.ndarray, iterations: int = 100) -> np.ndarray:
    """Minimise ``|fun(p)|^2`` from ``p0`` (small problems; numeric Jacobian)."""
    p = p0.astype(float).copy()
    r = fun(p)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(iterations):
        jac = _jacobian(fun, p)
        jtj = jac.T @ jac
        g = jac.T @ r
        improved = False
        for _ in range(20):
            step = np.linalg.solve(jtj + lam * np.diag(np.diag(jtj) + 1e-12), -g)
            q = p + step
            rq = fun(q)
            cq = float(rq @ rq)
            if math.isfinite(cq) and cq < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            break
        rel = (cost - cq) / max(cost, 1e-300)
        p, r, cost = q, rq, cq
        lam = max(lam / 10.0, 1e-12)
        if rel < 1e-12:
            break
    return p
