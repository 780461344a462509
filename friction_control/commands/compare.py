"""``compare``: every estimator, the sampled ideal control and the PD baseline on one scenario.

All runs are offline (:func:`friction_control.sim.simulation.simulate`) on the same plant, load,
encoder noise seed and reference; only the controller differs. Estimator tuning comes from the
scenario's ``controller`` section (defaults from :mod:`friction_control.sim.parameters`), so a
scenario file can tune what it compares. The model-plus-residual compensator needs a friction
model: by default it is identified (:func:`friction_control.control.identification.identify`) from
a calibration run of the paper's estimator on the same scenario, the way one would commission a
real stage; ``--model scenario`` uses the ``model.*`` parameters instead.

Figures of merit are :func:`friction_control.sim.metrics.compute_metrics`, plus
``rms_hold_error_n``: the RMS of ``psi_mean(k+1) - psi_hat(k)``, the estimate against the mean
disturbance over the interval it is actually applied in. (``rms_estimation_error_n`` compares
with ``psi`` at the sample instant, which penalises an estimator for predicting.)
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from friction_control.control.laws import (Controller, ForceBalanceController, IdealController,
                                           PDController)
from friction_control.control.estimators import ESTIMATORS, build_estimator, model_from_values
from friction_control.physics.friction import FrictionModel
from friction_control.control.identification import IdentificationResult, identify, true_parameters
from friction_control.sim.metrics import compute_metrics
from friction_control.commands.cli import add_scenario_arguments, load_scenario
from friction_control.sim.scenario import Scenario
from friction_control.sim.simulation import simulate

BASELINES = ('ideal', 'pd')
RUNS = ESTIMATORS + BASELINES
"""Everything ``compare`` can run, by name."""

TABLE_COLUMNS = (
    ('rms_tracking_error_m', 'RMS e (m)'), ('max_tracking_error_m', 'max |e| (m)'),
    ('rms_estimation_error_n', 'RMS psi err (N)'), ('max_estimation_error_n', 'max psi err (N)'),
    ('rms_hold_error_n', 'RMS hold err (N)'), ('rms_control_force_n', 'RMS tau2 (N)'),
    ('control_total_variation_n', 'TV tau2 (N)'), ('stuck_fraction', 'stuck'))


@dataclass
class Comparison:
    """Results of one comparison: per run, its metrics and trajectory."""

    scenario: str
    metrics: dict[str, dict[str, Any]]
    trajectories: dict[str, dict[str, np.ndarray]]
    identification: IdentificationResult | None = None


def hold_error(columns: Mapping[str, np.ndarray], window_start: float) -> float:
    """RMS of ``psi_mean(k+1) - psi_hat(k)`` over samples at or after ``window_start`` (N)."""
    t = np.asarray(columns['t'])
    err = np.asarray(columns['psi_mean'])[1:] - np.asarray(columns['psi_hat'])[:-1]
    sel = t[:-1] >= window_start
    return float(np.sqrt(np.mean(err[sel] ** 2))) if np.any(sel) else math.nan


def identify_from_run(scenario: Scenario, columns: Mapping[str, np.ndarray]
                      ) -> IdentificationResult:
    """Identify the friction law from a run of ``scenario``.

    The load shape fitted is the scenario's (constant, or linear for anything else); the
    Stribeck and viscous terms are fitted whenever the run can show them; the frequency of a
    sinusoidal external load, if any, is taken as known (its amplitude and phase are fitted).
    """
    sh, pl = scenario.values['shared'], scenario.values['plant']
    shape = 'constant' if sh['normal_load.shape'] == 'constant' else 'linear'
    freq = pl['external_force.sine_frequency_rad_s']
    freqs = [freq] if pl['external_force.sine_amplitude_n'] != 0.0 and freq > 0.0 else []
    return identify(columns, sh['mass_kg'], sh['alpha_n_per_m'], shape=shape,
                    load_frequencies=freqs, min_speed=_noise_speed(scenario))


def _noise_speed(scenario: Scenario) -> float:
    """A speed (m/s) comfortably above the velocity noise of the scenario's sensors."""
    pl, sh = scenario.values['plant'], scenario.values['shared']
    dt = scenario.sample_period
    if sh['measure_velocity']:
        noise = pl['encoder.velocity_noise_m_s']
    else:
        counts = pl['encoder.counts_per_m']
        noise = (pl['encoder.position_noise_m'] * math.sqrt(2.0)
                 + (1.0 / counts if counts > 0.0 else 0.0)) / dt
    return max(0.005, 5.0 * noise)


def build_run(name: str, scenario: Scenario, model: FrictionModel | None = None
              ) -> Controller:
    """The controller of run ``name`` on ``scenario`` (tuning from its controller section)."""
    sh, c = scenario.values['shared'], dict(scenario.values['controller'])
    m, alpha, gains = sh['mass_kg'], sh['alpha_n_per_m'], scenario.gains()
    limit = c['force_limit_n'] or math.inf
    variant = c['variant']
    if name == 'ideal':
        return IdealController(m, alpha, gains, scenario.friction(), force_limit=limit)
    if name == 'pd':
        return PDController(m, alpha, gains, variant=variant, force_limit=limit)
    if name not in ESTIMATORS:
        raise ValueError(f'unknown run {name!r}; choose from {list(RUNS)}')
    c['estimator'] = name
    speed = _noise_speed(scenario)
    if name == 'predictive' and c['predictive.guard_speed_m_s'] == 0.0:
        c['predictive.guard_speed_m_s'] = speed if _noisy(scenario) else 0.0
    if name == 'model_residual' and c['model.rest_speed_m_s'] == 0.0:
        c['model.rest_speed_m_s'] = speed if _noisy(scenario) else 0.0
    estimator = build_estimator(m, alpha, scenario.sample_period, c)
    if name == 'model_residual' and model is not None:
        estimator.model = model  # type: ignore[union-attr]
    return ForceBalanceController(m, alpha, gains, variant=variant, balance=c['balance'],
                                  force_limit=limit, estimator=estimator)


def _noisy(scenario: Scenario) -> bool:
    pl = scenario.values['plant']
    return (pl['encoder.counts_per_m'] > 0.0 or pl['encoder.position_noise_m'] > 0.0
            or pl['encoder.velocity_noise_m_s'] > 0.0)


def compare(scenario: Scenario, runs: Sequence[str] = RUNS, *, duration: float | None = None,
            window_start: float | None = None, model_source: str = 'identified'
            ) -> Comparison:
    """Run each of ``runs`` on ``scenario`` and compute its metrics.

    :param scenario: the scenario (plant, load, encoder, reference, controller tuning).
    :param runs: names from :data:`RUNS`.
    :param duration: simulated time (s); default the scenario's.
    :param window_start: start of the metric window (s); default 20 s.
    :param model_source: ``'identified'`` (from a calibration run of the paper's estimator)
        or ``'scenario'`` (the ``model.*`` parameters) for ``model_residual``.
    """
    unknown = [r for r in runs if r not in RUNS]
    if unknown:
        raise ValueError(f'unknown runs {unknown}; choose from {list(RUNS)}')
    if model_source not in ('identified', 'scenario'):
        raise ValueError(f'model source must be identified or scenario, got {model_source!r}')
    trajectories: dict[str, dict[str, np.ndarray]] = {}
    metrics: dict[str, dict[str, Any]] = {}
    ident = None
    model = None
    if 'model_residual' in runs:
        if model_source == 'identified':
            calibration = (trajectories.get('force_balance') if 'force_balance' in trajectories
                           else simulate(scenario, duration,
                                         controller=build_run('force_balance', scenario)))
            ident = identify_from_run(scenario, calibration)
            model = ident.model()
        else:
            model = model_from_values(scenario.values['controller'])
    for name in runs:
        cols = simulate(scenario, duration, controller=build_run(name, scenario, model))
        result = compute_metrics(cols, window_start)
        result['rms_hold_error_n'] = hold_error(cols, float(result['window_start_s']))
        trajectories[name] = cols
        metrics[name] = result
    return Comparison(scenario.source, metrics, trajectories, ident)


def format_table(comparison: Comparison, reference: str = 'ideal') -> str:
    """Markdown table, one row per run; ratios to ``reference`` if it was run."""
    ref = comparison.metrics.get(reference)
    head = '| run | ' + ' | '.join(label for _, label in TABLE_COLUMNS)
    rule = '|---|' + '---|' * len(TABLE_COLUMNS)
    if ref is not None:
        head += f' | e / {reference} | tau2 / {reference}'
        rule += '---|---|'
    lines = [head + ' |', rule]
    for name, m in comparison.metrics.items():
        cells = [f'{m[key]:.4g}' for key, _ in TABLE_COLUMNS]
        if ref is not None:
            cells.append(f'{m["rms_tracking_error_m"] / ref["rms_tracking_error_m"]:.3g}')
            cells.append(f'{m["rms_control_force_n"] / ref["rms_control_force_n"]:.3g}')
        lines.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def write_figure(comparison: Comparison, path: str) -> None:
    """Tracking-error traces, one panel per run side by side, with the metric window shaded."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    names = list(comparison.trajectories)
    ncols = min(4, len(names))
    nrows = int(math.ceil(len(names) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols, 2.8 * nrows), sharex=True,
                             squeeze=False)
    for ax, name in zip(axes.flat, names):
        cols = comparison.trajectories[name]
        m = comparison.metrics[name]
        err_mm = 1e3 * (cols['x'] - cols['y'])
        ax.plot(cols['t'], err_mm, lw=0.8, color='tab:blue',
                label=f'x - y, RMS {1e3 * m["rms_tracking_error_m"]:.3g} mm')
        ax.axvspan(m['window_start_s'], m['window_end_s'], color='0.92', zorder=0,
                   label='metric window')
        lo, hi = np.percentile(err_mm[cols['t'] >= m['window_start_s']], [0.5, 99.5])
        pad = 0.15 * (hi - lo) + 1e-6
        ax.set_ylim(lo - pad, hi + pad)
        ax.set_title(name)
        ax.set_xlabel('time t (s)')
        ax.set_ylabel('tracking error (mm)')
        ax.grid(True, lw=0.3)
        ax.legend(loc='upper right', fontsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    fig.suptitle(f'Tracking error by estimator: {comparison.scenario}')
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def configure_parser(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    parser.add_argument('--estimators', nargs='+', default=list(RUNS), metavar='RUN',
                        help=f'what to run, from {", ".join(RUNS)} (default: all)')
    parser.add_argument('--model', choices=('identified', 'scenario'), default='identified',
                        help='friction model of model_residual: identified from a calibration '
                        "run (default) or the scenario's model.* parameters")
    parser.add_argument('--figure', metavar='FILE.png', help='write the error traces here')


def execute(args: argparse.Namespace) -> int:
    scenario = load_scenario(args)
    if scenario is None:
        return 2
    try:
        result = compare(scenario, args.estimators, duration=args.duration,
                         window_start=args.window_start, model_source=args.model)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    if args.json:
        out: dict[str, Any] = {'scenario': args.scenario, 'runs': result.metrics}
        if result.identification is not None:
            out['identification'] = {
                n: {'value': p.value, 'ci95': list(p.interval), 'unit': p.unit}
                for n, p in result.identification.parameters.items()}
        print(json.dumps(out, indent=2))
    else:
        print(f'scenario: {args.scenario}')
        print(format_table(result))
        if result.identification is not None:
            print('\nmodel_residual: friction identified from a calibration run of '
                  'force_balance')
            print(result.identification.table(true_parameters(scenario.friction())))
    if args.figure:
        write_figure(result, args.figure)
    return 0
