"""``compare``: every estimator and the baselines on one scenario, or on a benchmark suite.

All runs are offline (:func:`friction_control.sim.simulation.run_offline`: the compiled engine
where numba is installed, else the Python engine, the same numbers either way) on the same
plant, load, encoder noise seed and reference; only the controller differs. Estimator tuning
comes from the scenario's ``controller`` section (defaults from
:mod:`friction_control.sim.parameters`), so a scenario file can tune what it compares; the
controller's nominal model is its own (``model_mass_kg``, ``model_alpha_n_per_m``), the
oracles' is the plant's. Per run:

* ``ideal``: the sampled ideal control (eq. 6), ``ideal_hold``: the hold-interval ideal control
  ``psi(t_k) + psi'(t_k) Delta / 2`` (a stronger oracle), ``pd``: no compensation;
* ``eq10`` is the paper's estimator to the letter, eqs. (9)-(10) as printed
  (``balance: literal``: the spring at the sampled position ``x_k``, no hold prediction);
  ``force_balance`` the same estimator with the scenario's balance, by default the package's
  window mean of the position (``balance: applied``, exact; docs/method.md derives both);
* ``kalman`` is the package's one configuration for every scenario: the Kalman estimator with
  ``hold_prediction`` on, told the plant's encoder (noise and resolution, as a user reads them
  off the data sheet) when the file leaves ``kalman.position_noise_m`` and
  ``kalman.counts_per_m`` at their defaults;
* ``model_residual`` and ``kalman`` need a friction model: by default it is identified
  (:func:`friction_control.control.identification.identify`) from a calibration run of the
  paper's estimator on the same scenario with another encoder noise seed, the way one would
  commission a real stage; ``--model scenario`` uses the ``model.*`` parameters instead.

Figures of merit are :func:`friction_control.sim.metrics.compute_metrics`, plus
``rms_hold_error_n``: the RMS of ``psi_mean(k+1) - psi_hat(k)``, the estimate against the mean
disturbance over the interval it is actually applied in. (``rms_estimation_error_n`` compares
with ``psi`` at the sample instant, which penalises an estimator for predicting.)

``--suite`` runs a directory of scenario files (``config/suite/``) and prints one table, every
figure as a ratio to the sampled ideal control, with the goals checked; ``--mass-ratios`` runs
the scenario with the controller's nominal mass at multiples of the plant's.

A run whose loop diverges (either engine stops it: :data:`DIVERGED`, or its RMS tracking error
is not finite or above :data:`DIVERGED_M`) does not end the comparison: it is marked
``unstable`` with the reason, the other runs' figures stand. A run that cannot be built (the
calibration run behind ``model_residual`` and ``kalman`` diverged, say) is ``failed``, with
the reason. Exit status: 0 when every run is ``ok``, 1 when the tables are printed but a run
is ``unstable`` or ``failed``, 2 for a bad scenario or option.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import sys
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from friction_control.control.laws import (Controller, ForceBalanceController,
                                           HoldIntervalIdealController, IdealController,
                                           PDController)
from friction_control.control.estimators import ESTIMATORS, estimator_names
from friction_control.control.plugins import EstimatorFault, registry
from friction_control.control.settings import ControllerSettings
from friction_control.physics.friction import CoulombFriction, FrictionModel
from friction_control.control.identification import IdentificationResult, true_parameters
from friction_control.sim.metrics import compute_metrics
from friction_control.commands.cli import (add_scenario_arguments, find_config, load_scenario,
                                           output_folder_error)
from friction_control.sim.parameters import (PLUGIN_PARAMETERS, SPECS, allowed_values,
                                             default_text, spec, type_name)
from friction_control.sim.scenario import Scenario, ScenarioError, nominal_model
from friction_control.sim.commissioning import (calibration, estimator_controller,  # noqa: F401
                                                identify_from_run, noise_speed, noisy)
from friction_control.sim.simulation import (DIVERGED, ENGINES, engine_for, fast_engine,
                                             run_offline)

BASELINES = ('ideal', 'ideal_hold', 'pd')
LITERAL = 'eq10'
"""The run of the paper's eqs. (9)-(10) as printed (``balance: literal``)."""
RUNS = (LITERAL, *estimator_names(), *BASELINES)
"""Everything ``compare`` can run, by name: the estimators registered, the built-ins and any
other package's (:mod:`friction_control.control.plugins`), beside the baselines."""
NEEDS_MODEL = ('model_residual', 'kalman')
"""Runs that use a friction model (identified, or the scenario's ``model.*``)."""
SUITE_RUNS = ('ideal', 'ideal_hold', 'pd', LITERAL, 'force_balance', 'eso', 'kalman',
              *registry().external)
"""What ``compare --suite`` runs on every scenario: the baselines, the paper's estimator as
printed and with the package's window-mean balance, the observer of the paper's comparison,
the package's configuration, and every estimator another package registers."""

TABLE_COLUMNS = (
    ('rms_tracking_error_m', 'RMS e (m)'), ('max_tracking_error_m', 'max |e| (m)'),
    ('rms_estimation_error_n', 'RMS psi err (N)'), ('max_estimation_error_n', 'max psi err (N)'),
    ('rms_hold_error_n', 'RMS hold err (N)'), ('rms_control_force_n', 'RMS tau2 (N)'),
    ('control_total_variation_n', 'TV tau2 (N)'), ('stuck_fraction', 'stuck'))

RATIOS = (('rms_tracking_error_m', 'RMS e'), ('max_tracking_error_m', 'max e'),
          ('rms_control_force_n', 'RMS force'), ('control_total_variation_n', 'force TV'))
"""The suite's figures, each as a ratio to the sampled ideal control's."""
GOALS = {'rms_tracking_error_m': 0.5, 'rms_control_force_n': 1.1,
         'control_total_variation_n': 3.0}
"""The suite's goal for one configuration on every row: ratio to the sampled ideal at most."""
STRETCH_ERROR = 0.25
"""The stretch goal for the RMS tracking error ratio."""
DIVERGED_M = 1.0
"""An RMS tracking error above this (m), or not finite, counts as an unstable loop."""
OK, UNSTABLE, FAILED = 'ok', 'unstable', 'failed'
"""A run's ``status``: its figures computed; its loop diverged; it could not be built."""
EXIT_UNSTABLE = 1
"""``compare``'s exit status when it printed its tables but some run is not ``ok``."""


@dataclass
class Comparison:
    """Results of one comparison: per run, its metrics and trajectory."""

    scenario: str
    metrics: dict[str, dict[str, Any]]
    trajectories: dict[str, dict[str, np.ndarray]]
    identification: IdentificationResult | None = None
    title: str = ''
    engine: str = 'compiled'
    """The engine that ran it (:data:`~friction_control.sim.simulation.ENGINES`)."""

    def ratios(self, run: str, reference: str = 'ideal') -> dict[str, float]:
        """The suite's figures of ``run`` as ratios to ``reference``'s (NaN where either is
        not ``ok``)."""
        m, ref = self.metrics[run], self.metrics.get(reference)
        if ref is None or not (self.ok(run) and self.ok(reference)):
            return {key: math.nan for key, _ in RATIOS}
        return {key: float(m[key]) / float(ref[key]) if float(ref[key]) > 0.0 else math.nan
                for key, _ in RATIOS}

    def ok(self, run: str) -> bool:
        """Whether ``run`` has its figures (its status is ``ok``)."""
        return self.metrics[run].get('status', OK) == OK

    def not_ok(self) -> dict[str, str]:
        """The runs that are not ``ok``: their status and reason, by name."""
        return {name: f'{m["status"]}: {m["reason"]}' for name, m in self.metrics.items()
                if m.get('status', OK) != OK}


def hold_error(columns: Mapping[str, np.ndarray], window_start: float) -> float:
    """RMS of ``psi_mean(k+1) - psi_hat(k)`` over samples at or after ``window_start`` (N)."""
    t = np.asarray(columns['t'])
    err = np.asarray(columns['psi_mean'])[1:] - np.asarray(columns['psi_hat'])[:-1]
    sel = t[:-1] >= window_start
    return float(np.sqrt(np.mean(err[sel] ** 2))) if np.any(sel) else math.nan


def build_run(name: str, scenario: Scenario, model: FrictionModel | None = None
              ) -> Controller:
    """The controller of run ``name`` on ``scenario`` (tuning from its controller section)."""
    sh, c = scenario.values['shared'], scenario.controller_settings()
    m, alpha = nominal_model(sh, c)
    gains = scenario.gains()
    limit = c.force_limit_n or math.inf
    variant = c.variant
    if name == 'ideal':
        return IdealController(sh['mass_kg'], sh['alpha_n_per_m'], gains, scenario.friction(),
                               force_limit=limit)
    if name == 'ideal_hold':
        return HoldIntervalIdealController(sh['mass_kg'], sh['alpha_n_per_m'], gains,
                                           scenario.friction(), scenario.external_force(),
                                           scenario.sample_period, force_limit=limit)
    if name == 'pd':
        return PDController(m, alpha, gains, variant=variant, force_limit=limit)
    if name == LITERAL:
        return ForceBalanceController(m, alpha, gains, variant=variant, balance='literal',
                                      force_limit=limit)
    if name not in estimator_names():
        raise ValueError(f'unknown run {name!r}; choose from {list(RUNS)}')
    c = dataclasses.replace(c, estimator=name)
    speed = noise_speed(scenario) if noisy(scenario) else 0.0
    if name == 'predictive' and c.predictive.guard_speed_m_s == 0.0:
        c = dataclasses.replace(c, predictive=dataclasses.replace(c.predictive,
                                                                  guard_speed_m_s=speed))
    if name == 'model_residual' and c.model.rest_speed_m_s == 0.0:
        c = dataclasses.replace(c, model=dataclasses.replace(c.model, rest_speed_m_s=speed))
    if name == 'kalman':
        c = _encoder_for_kalman(scenario, c)
    controller = estimator_controller(scenario, c)
    if name in NEEDS_MODEL and model is not None:
        setattr(controller.estimator, 'model' if name == 'model_residual' else 'friction',
                model)
    return controller


def _encoder_for_kalman(scenario: Scenario, settings: ControllerSettings) -> ControllerSettings:
    """Give the filter the plant's encoder where the file left the filter's at its default."""
    pl, k = scenario.values['plant'], settings.kalman
    noise, counts = k.position_noise_m, k.counts_per_m
    if noise == spec('controller', 'kalman.position_noise_m').default:
        noise = max(noise, pl['encoder.position_noise_m'])
    if counts == 0.0:
        counts = pl['encoder.counts_per_m']
    return dataclasses.replace(settings, kalman=dataclasses.replace(
        k, position_noise_m=noise, counts_per_m=counts))


def compare(scenario: Scenario, runs: Sequence[str] = RUNS, *, duration: float | None = None,
            window_start: float | None = None, model_source: str = 'identified',
            engine: str | None = None) -> Comparison:
    """Run each of ``runs`` on ``scenario`` and compute its metrics.

    :param scenario: the scenario (plant, load, encoder, reference, controller tuning).
    :param runs: names from :data:`RUNS`.
    :param duration: simulated time (s); default the scenario's.
    :param window_start: start of the metric window (s); default 20 s.
    :param model_source: ``'identified'`` (from a calibration run of the paper's estimator)
        or ``'scenario'`` (the ``model.*`` parameters) for ``model_residual`` and ``kalman``.
    :param engine: one of :data:`~friction_control.sim.simulation.ENGINES`; default the fast
        one installed (:func:`~friction_control.sim.simulation.fast_engine`).
    """
    engine = engine or fast_engine()
    unknown = [r for r in runs if r not in RUNS]
    if unknown:
        raise ValueError(f'unknown runs {unknown}; choose from {list(RUNS)}')
    if model_source not in ('identified', 'scenario'):
        raise ValueError(f'model source must be identified or scenario, got {model_source!r}')
    trajectories: dict[str, dict[str, np.ndarray]] = {}
    metrics: dict[str, dict[str, Any]] = {}
    ident = None
    model = None
    no_model = ''
    if any(r in NEEDS_MODEL for r in runs):
        if model_source == 'identified':
            try:
                ident, _ = calibration(scenario, duration, engine=engine)
                model = ident.model()
            except ValueError as exc:  # the calibration diverged, or identify refused it
                no_model = (f'no friction model: the calibration run of force_balance '
                            f'{"diverged" if isinstance(exc, DIVERGED) else "failed"} ({exc})')
        else:
            model = scenario.controller_settings().model.friction_model()
    for name in runs:
        if name in NEEDS_MODEL and no_model:
            metrics[name] = not_run(FAILED, no_model)
            continue
        try:
            controller = build_run(name, scenario, model)
        except ValueError as exc:  # a plugin that cannot be built: this run's failure
            if name in ESTIMATORS:
                raise
            metrics[name] = not_run(FAILED, str(exc))
            continue
        cols, metrics[name] = run_one(scenario, controller, duration, window_start, engine)
        if cols is not None:
            trajectories[name] = cols
    return Comparison(scenario.source, metrics, trajectories, ident,
                      title=_title(scenario.source), engine=engine)


def not_run(status: str, reason: str) -> dict[str, Any]:
    """The metrics of a run without figures: every figure None, the status and the reason."""
    return {**{key: None for key, _ in TABLE_COLUMNS}, 'status': status, 'reason': reason}


def run_one(scenario: Scenario, controller: Controller, duration: float | None,
            window_start: float | None, engine: str | None = None
            ) -> tuple[dict[str, np.ndarray] | None, dict[str, Any]]:
    """One run's trajectory and metrics (``status`` ``ok``), or None and :func:`not_run`'s
    ``unstable`` with the reason where the loop diverged (see the module docstring), on
    ``engine`` (default the fast one installed)."""
    engine, why = engine_for(controller, engine or fast_engine())
    with np.errstate(over='ignore', invalid='ignore'):
        try:
            cols = run_offline(scenario, duration, controller=controller, engine=engine)
        except DIVERGED as exc:
            return None, not_run(UNSTABLE, str(exc))
        except EstimatorFault as exc:  # a plugin broke the interface: refused, with why
            return None, {**not_run(FAILED, str(exc)), 'engine': engine}
        result = compute_metrics(cols, window_start)
    result['engine'] = engine
    if why:
        result['engine_note'] = why
    result['rms_hold_error_n'] = hold_error(cols, float(result['window_start_s']))
    error = float(result['rms_tracking_error_m'])
    if not (math.isfinite(error) and error <= DIVERGED_M):
        return cols, {**not_run(UNSTABLE, f'the loop diverged: an RMS tracking error of '
                                          f'{error:.3g} m over the metric window (above '
                                          f'{DIVERGED_M:g} m)'),
                      'rms_tracking_error_m': error if math.isfinite(error) else None}
    result['status'] = OK
    return cols, result


def _title(source: str) -> str:
    return Path(source).stem if source.endswith('.yaml') else source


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
        if not comparison.ok(name):
            width = len(TABLE_COLUMNS) + (2 if ref is not None else 0)
            lines.append(f'| {name} | ' + ' | '.join([m['status']] + [''] * (width - 1))
                         + ' |')
            continue
        cells = [f'{m[key]:.4g}' for key, _ in TABLE_COLUMNS]
        if ref is not None:
            r = comparison.ratios(name, reference)
            cells.append(_ratio_text(r['rms_tracking_error_m']))
            cells.append(_ratio_text(r['rms_control_force_n']))
        lines.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    reasons = comparison.not_ok()
    if reasons:
        lines += [''] + [f'- {name}: {why}' for name, why in reasons.items()]
    notes = engine_notes(comparison)
    if notes:
        lines += [''] + note_lines(notes, len(comparison.metrics))
    return '\n'.join(lines)


def note_lines(notes: dict[str, str], runs: int) -> list[str]:
    """One line per reason: the runs it concerns (``every run`` when all ``runs`` share it,
    as a reason of the plant's would be), then why."""
    by_reason: dict[str, list[str]] = {}
    for name, why in notes.items():
        by_reason.setdefault(why, []).append(name)
    return [f'- {"every run" if len(names) == runs > 1 else ", ".join(names)}: {why}'
            for why, names in by_reason.items()]


def engine_notes(comparison: Comparison) -> dict[str, str]:
    """The runs that did not run on the comparison's engine (a plugin estimator on the
    Python engine), and why."""
    return {name: m['engine_note'] for name, m in comparison.metrics.items()
            if m.get('engine_note')}


def format_estimators() -> str:
    """``compare --list``: every estimator registered, where from, and every entry point of
    the group that failed, with its error (ignored everywhere else)."""
    found = registry()
    lines = ['estimators (entry-point group friction_control.estimators):']
    for name, plugin in found.plugins.items():
        kind = 'built-in' if plugin.builtin else 'plugin, runs on the Python engine'
        own = [s for s in SPECS['controller'] if PLUGIN_PARAMETERS.get(s.name) == name]
        lines.append(f'  {name}: {plugin.description or "(no description)"} [{kind}; '
                     f'{found.origins[name]}]'
                     + (f'; parameters {", ".join(s.name for s in own)}' if own else ''))
        for s in own:  # as the table's reference gives a parameter
            bounds = (f'one of {" | ".join(s.choices)}' if s.choices and s.kind is not list
                      else f'in {allowed_values(s)}' if allowed_values(s) else '')
            lines.append(f'    {s.name}: {type_name(s)} = {default_text(s)}'
                         + (f', {bounds}' if bounds else '') + ('' if s.read_only else ', live')
                         + f': {s.description}')
    if found.broken:
        lines.append('not loaded (ignored everywhere else):')
        lines += [f'  {name}: {error}' for name, error in found.broken.items()]
    return '\n'.join(lines)


# -- the benchmark suite -------------------------------------------------------------------
@dataclass
class SuiteResult:
    """A suite's comparisons, one per scenario file, in file order."""

    comparisons: list[Comparison] = field(default_factory=list)

    def goals(self, run: str = 'kalman') -> dict[str, dict[str, bool]]:
        """Per scenario, whether ``run`` meets each goal (:data:`GOALS`) and the stretch."""
        out = {}
        for c in self.comparisons:
            r = c.ratios(run)
            met = {key: bool(r[key] <= limit) for key, limit in GOALS.items()}
            met['stretch'] = bool(r['rms_tracking_error_m'] <= STRETCH_ERROR)
            out[c.title] = met
        return out


def suite_files(directory: str | Path) -> list[Path]:
    """The suite's scenario files, sorted by name; a clear error if there are none."""
    path = Path(directory)
    if not path.is_dir():
        raise ValueError(f'{path}: not a directory of scenario files')
    files = sorted(path.glob('*.yaml'))
    if not files:
        raise ValueError(f'{path}: no scenario files (*.yaml)')
    return files


def run_suite(files: Sequence[str | Path], runs: Sequence[str] = SUITE_RUNS, *,
              duration: float | None = None, window_start: float | None = None,
              engine: str | None = None) -> SuiteResult:
    """:func:`compare` on every file (``ideal`` is always run: it is the reference)."""
    runs = list(runs) if 'ideal' in runs else ['ideal', *runs]
    result = SuiteResult()
    for path in files:
        scenario = Scenario.from_file(path)
        result.comparisons.append(compare(scenario, runs, duration=duration,
                                          window_start=window_start, engine=engine))
    return result


def format_suite_table(suite: SuiteResult, run: str = 'kalman') -> str:
    """One Markdown table: per scenario the sampled ideal's figures, then every run's ratios
    to them; ``run``'s cells in bold where they miss a goal."""
    lines = ['| scenario | run | ' + ' | '.join(label for _, label in RATIOS) + ' |',
             '|---|---|' + '---|' * len(RATIOS)]
    for c in suite.comparisons:
        ideal = c.metrics['ideal']
        cells = [f'{ideal[key]:.3g} {"m" if key.endswith("_m") else "N"}' if c.ok('ideal')
                 else ideal['status'] for key, _ in RATIOS]
        lines.append(f'| `{c.title}` | ideal (absolute) | ' + ' | '.join(cells) + ' |')
        for name in c.metrics:
            if name == 'ideal':
                continue
            r = c.ratios(name)
            cells = []
            for key, _ in RATIOS:
                text = _ratio_text(r[key]) if c.ok(name) else c.metrics[name]['status']
                missed = name == run and key in GOALS and not r[key] <= GOALS[key]
                cells.append(f'**{text}**' if missed else text)
            lines.append(f'| | {name} | ' + ' | '.join(cells) + ' |')
    reasons = [f'- {c.title}: {name}: {why}' for c in suite.comparisons
               for name, why in c.not_ok().items()]
    notes = {name: why for c in suite.comparisons for name, why in engine_notes(c).items()}
    reasons += note_lines(notes, 0)
    return '\n'.join(lines + ([''] + reasons if reasons else []))


def _ratio_text(value: float) -> str:
    """A ratio as printed: three digits, ``unstable`` for an infinite one (a diverged run of
    a sweep), ``n/a`` for none (its reference has no figures)."""
    if math.isnan(value):
        return 'n/a'
    if not math.isfinite(value) or value > 1e6:
        return 'unstable'
    return f'{value:.3g}'


def format_goals(suite: SuiteResult, run: str = 'kalman') -> str:
    """A line per goal: on how many rows ``run`` meets it, and where it does not."""
    goals = suite.goals(run)
    names = {'rms_tracking_error_m': f'RMS e <= {GOALS["rms_tracking_error_m"]} x ideal',
             'rms_control_force_n': f'RMS force <= {GOALS["rms_control_force_n"]} x ideal',
             'control_total_variation_n':
                 f'force TV <= {GOALS["control_total_variation_n"]} x ideal',
             'stretch': f'stretch: RMS e <= {STRETCH_ERROR} x ideal'}
    lines = []
    for key, label in names.items():
        missed = [row for row, met in goals.items() if not met[key]]
        lines.append(f'{run}: {label}: {len(goals) - len(missed)}/{len(goals)} rows'
                     + (f' (missed: {", ".join(missed)})' if missed else ''))
    return '\n'.join(lines)


def write_suite_figure(suite: SuiteResult, path: str) -> None:
    """Per figure of merit a panel: every run's ratio to the sampled ideal on every scenario
    (log scale), the goal drawn as a line."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    rows = [c.title for c in suite.comparisons]
    runs = [r for r in suite.comparisons[0].metrics if r != 'ideal']
    fig, axes = plt.subplots(1, len(RATIOS), figsize=(4.2 * len(RATIOS), 0.32 * len(rows) + 1.8),
                             sharey=True)
    y = np.arange(len(rows))
    height = 0.8 / len(runs)
    for ax, (key, label) in zip(axes, RATIOS):
        for i, name in enumerate(runs):
            values = [min(max(c.ratios(name)[key], 1e-4), 1e4) if name in c.metrics else np.nan
                      for c in suite.comparisons]
            ax.barh(y + (i - (len(runs) - 1) / 2) * height, values, height, label=name)
        if key in GOALS:
            ax.axvline(GOALS[key], color='k', lw=1.0, ls='--')
        ax.axvline(1.0, color='0.5', lw=0.6)
        ax.set_xscale('log')
        ax.set_title(f'{label} / sampled ideal')
        ax.grid(True, axis='x', lw=0.3)
    axes[0].set_yticks(y, rows, fontsize=8)
    axes[0].invert_yaxis()
    axes[-1].legend(loc='lower right', fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- model mismatch: the nominal mass ------------------------------------------------------
MASS_FIGURES = (('rms_tracking_error_m', 'RMS e'), ('control_total_variation_n', 'force TV'))
"""What ``--mass-ratios`` reports per run, each over the sampled ideal control's."""


def _with_mass(scenario: Scenario, ratio: float) -> Scenario:
    run = copy.deepcopy(scenario)
    run.set('controller', 'model_mass_kg', ratio * run.values['shared']['mass_kg'])
    return run


def mass_ratio_sweep(scenario: Scenario, ratios: Sequence[float],
                     runs: Sequence[str] = ('force_balance', 'eso', 'kalman'), *,
                     duration: float | None = None, window_start: float | None = None,
                     engine: str | None = None) -> dict[float, dict[str, dict[str, Any]]]:
    """Per nominal mass ``ratio x`` the plant's and run: its ``status`` and its RMS tracking
    error and force total variation over the sampled ideal's (:data:`MASS_FIGURES`).

    The friction model the Kalman filter needs is identified once, with the plant's mass, so
    the sweep shows what the mass alone does. A loop that diverges (:func:`run_one`) is
    ``unstable``, its figures ``inf``.
    """
    bad = [r for r in ratios if not (math.isfinite(r) and r > 0.0)]
    if bad or not ratios:
        raise ValueError(f'mass ratios must be finite and > 0, got {list(ratios)}')
    engine = engine or fast_engine()
    ideal = compare(scenario, ['ideal'], duration=duration, window_start=window_start,
                    engine=engine)
    reference = ideal.metrics['ideal']
    model = (calibration(scenario, duration, engine=engine)[0].model() if 'kalman' in runs
             else None)
    out: dict[float, dict[str, dict[str, Any]]] = {}
    for ratio in ratios:
        run = _with_mass(scenario, ratio)
        row = {}
        for name in runs:
            _, m = run_one(run, build_run(name, run, model), duration, window_start, engine)
            row[name] = {'status': m['status'], **{
                key: float(m[key]) / float(reference[key]) if m['status'] == OK else math.inf
                for key, _ in MASS_FIGURES}}
        out[float(ratio)] = row
    return out


def linearised_mass_bounds(scenario: Scenario, runs: Sequence[str],
                           model: FrictionModel | None = None
                           ) -> dict[str, tuple[float, float] | None]:
    """Per run, the interval of ``m_hat / m`` over which its linearised sampled loop is stable
    (:func:`friction_control.control.mismatch.stability_interval`), None for a run without a
    linear model (the oracles, pd, model_residual)."""
    from friction_control.control.mismatch import stability_interval

    sh = scenario.values['shared']
    model = model if model is not None else FrictionModel(coulomb=CoulombFriction(0.0))
    out: dict[str, tuple[float, float] | None] = {}
    for name in runs:
        try:
            out[name] = stability_interval(
                lambda ratio, name=name: build_run(name, _with_mass(scenario, ratio), model),
                sh['mass_kg'], sh['alpha_n_per_m'], sh['sample_period_s'],
                measure_velocity=sh['measure_velocity'])
        except TypeError:
            out[name] = None
    return out


def format_mass_sweep(sweep: Mapping[float, Mapping[str, Mapping[str, Any]]],
                      bounds: Mapping[str, tuple[float, float] | None] | None = None) -> str:
    runs = list(next(iter(sweep.values())))
    lines = ['| m_hat / m | ' + ' | '.join(f'{r}: {label} / ideal' for r in runs
                                           for _, label in MASS_FIGURES) + ' |',
             '|---|' + '---|' * (len(runs) * len(MASS_FIGURES))]
    for ratio, row in sweep.items():
        lines.append(f'| {ratio:g} | ' + ' | '.join(_ratio_text(row[r][key]) for r in runs
                                                    for key, _ in MASS_FIGURES) + ' |')
    if bounds:
        lines += ['', 'linearised sampled loop stable for (docs/method.md, The mismatch '
                      'bound):']
        for name, interval in bounds.items():
            lines.append(f'- {name}: ' + ('no linear model' if interval is None else
                                          f'{interval[0]:.4g} < m_hat / m < {interval[1]:.4g}'))
    return '\n'.join(lines)


# -- the noise trade-off -------------------------------------------------------------------
TRADEOFF_BANDWIDTHS = (20.0, 30.0, 50.0, 80.0, 120.0, 200.0, 300.0)
TRADEOFF_PROCESS_NOISE = (1e1, 1e2, 1e3, 1e4, 1e5)


def tradeoff(scenario: Scenario, bandwidths: Sequence[float] = TRADEOFF_BANDWIDTHS,
             process_noise: Sequence[float] = TRADEOFF_PROCESS_NOISE, *,
             duration: float | None = None, window_start: float | None = None,
             engine: str | None = None) -> list[dict[str, Any]]:
    """Error against force activity on one scenario: the ESO over its bandwidth (with and
    without the hold-interval command), the Kalman configuration over its process noise
    (with the identified friction jumps, and without any). Each row: the setting and the
    suite's ratios to the sampled ideal control."""
    engine = engine or fast_engine()
    ideal = compare(scenario, ['ideal'], duration=duration, window_start=window_start,
                    engine=engine)
    reference = ideal.metrics['ideal']
    model = calibration(scenario, duration, engine=engine)[0].model()
    rows: list[dict[str, Any]] = []

    def measure(label: str, setting: float, controller: Controller) -> None:
        _, m = run_one(scenario, controller, duration, window_start, engine)
        if m['status'] != OK:
            rows.append({'run': label, 'setting': setting, 'status': m['status'],
                         'reason': m['reason'], **{key: math.inf for key, _ in RATIOS}})
            return
        rows.append({'run': label, 'setting': setting, 'status': OK,
                     **{key: float(m[key]) / float(reference[key]) for key, _ in RATIOS}})

    for hold in (False, True):
        for w in bandwidths:
            run = copy.deepcopy(scenario)
            run.set('controller', 'eso.bandwidth_rad_s', w)
            run.set('controller', 'hold_prediction', hold)
            measure('eso + hold prediction' if hold else 'eso', w, build_run('eso', run))
    for jumps in (True, False):
        for q in process_noise:
            run = copy.deepcopy(scenario)
            run.set('controller', 'kalman.process_noise', q)
            measure('kalman' if jumps else 'kalman, no friction jumps', q,
                    build_run('kalman', run, model if jumps else FrictionModel(
                        coulomb=CoulombFriction(0.0))))
    return rows


def format_tradeoff(rows: Sequence[Mapping[str, Any]]) -> str:
    lines = ['| run | setting | ' + ' | '.join(f'{label} / ideal' for _, label in RATIOS) + ' |',
             '|---|---|' + '---|' * len(RATIOS)]
    for row in rows:
        unit = 'rad/s' if row['run'].startswith('eso') else 'N^2 s^-5'
        lines.append(f'| {row["run"]} | {row["setting"]:g} {unit} | '
                     + ' | '.join(_ratio_text(row[key]) for key, _ in RATIOS) + ' |')
    return '\n'.join(lines)


# -- command line --------------------------------------------------------------------------
COLUMNS_HELP = """\
the columns (metric window from --window-start to the end):
  RMS e, max |e|    tracking error x1 - y (m): what the controller is for
  RMS psi err,      psi(t_k) - psi_hat(k): the estimate against the disturbance AT the
  max psi err       sample instant (N). An estimator that predicts looks bad here: kalman
                    (hold prediction) estimates psi's mean over the coming interval, and at
                    a velocity reversal, where friction jumps by twice its static limit
                    inside the interval, that mean is far from psi(t_k); the ideal control
                    itself scores about as much (paper_fig3_full_state: kalman 0.155 N,
                    ideal 0.167 N, force_balance 0.024 N)
  RMS hold err      psi_mean(k+1) - psi_hat(k): the estimate against the mean disturbance
                    over the interval the command is actually held (N): the fair one for
                    every estimator (kalman 0.035 N, ideal 0.027 N, force_balance 0.093 N)
  RMS tau2, TV tau2 RMS of the command (N) and its total variation, the sum of its jumps
                    (N): what noise costs the actuator
  stuck             fraction of the window the stage was stuck
  e / ideal,        RMS tracking error and RMS force over the sampled ideal control's
  tau2 / ideal
the runs: eq10 is the paper's estimator as printed (spring at the sampled position),
force_balance the same with the scenario's balance (default: the window-mean position, the
package's; docs/method.md); ideal, ideal_hold the oracles; pd no compensation
a run whose loop diverges is "unstable" (a run that cannot be built, "failed"), with the
reason below the table; the other runs' figures stand
exit status: 0 every run ok; 1 the tables printed, some run unstable or failed (--mass-ratios
and --tradeoff: 0, a diverging setting is what they measure); 2 a bad scenario or option
which estimator to choose, with measurements: docs/choosing-an-estimator.md"""


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.epilog = COLUMNS_HELP
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    add_scenario_arguments(parser, optional=True)
    parser.add_argument('--list', action='store_true', help='list the estimators registered '
                        '(built-ins and plugins) and the entry points that failed to load, '
                        'then exit')
    parser.add_argument('--estimators', nargs='+', default=None, metavar='RUN',
                        help=f'what to run, from {", ".join(RUNS)} (default: all; with '
                        f'--suite: {", ".join(SUITE_RUNS)})')
    parser.add_argument('--model', choices=('identified', 'scenario'), default='identified',
                        help='friction model of model_residual and kalman: identified from a '
                        "calibration run (default) or the scenario's model.* parameters")
    parser.add_argument('--figure', metavar='FILE.png', help='write the error traces (with '
                        '--suite: the ratios of every scenario) here')
    parser.add_argument('--suite', action='store_true', help='SCENARIO is a directory of '
                        'scenario files (config/suite): one table of ratios to the sampled '
                        'ideal control, and the goals checked')
    parser.add_argument('--mass-ratios', nargs='+', type=float, metavar='R',
                        help="run with the controller's nominal mass at R times the plant's "
                        '(force_balance, eso, kalman)')
    parser.add_argument('--tradeoff', action='store_true', help='error against force '
                        'activity: eso over its bandwidth, kalman over its process noise, '
                        'with and without friction jumps')
    parser.add_argument('--engine', choices=ENGINES, default=None,
                        help='compiled (the default where numba is installed) or python: the '
                        'same numbers (see simulate --help)')


def execute(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0.0:
        print(f'error: --duration must be > 0 s, got {args.duration}', file=sys.stderr)
        return 2
    error = output_folder_error(args.figure)
    if error is not None:
        print(f'error: {error}', file=sys.stderr)
        return 2
    args.engine = args.engine or fast_engine()
    if args.list:
        print(format_estimators())
        return 0
    if args.scenario is None:
        print('error: a scenario file (or, with --suite, a directory of them) is needed',
              file=sys.stderr)
        return 2
    try:
        if args.suite:
            return _execute_suite(args)
        scenario = load_scenario(args)
        if scenario is None:
            return 2
        if args.tradeoff:
            rows = tradeoff(scenario, duration=args.duration, window_start=args.window_start,
                            engine=args.engine)
            print(json.dumps(json_ready(rows), indent=2) if args.json
                  else format_tradeoff(rows))
            return 0
        if args.mass_ratios:
            runs = ('force_balance', 'eso', 'kalman')
            sweep = mass_ratio_sweep(scenario, args.mass_ratios, runs, duration=args.duration,
                                     window_start=args.window_start, engine=args.engine)
            bounds = linearised_mass_bounds(scenario, runs)
            if args.json:
                print(json.dumps(json_ready({'engine': args.engine,
                                             'ratios': {str(k): v for k, v in sweep.items()},
                                             'linearised_bounds': bounds}), indent=2))
            else:
                print(format_mass_sweep(sweep, bounds))
            return 0  # a diverging ratio is what the sweep measures
        result = compare(scenario, args.estimators or list(RUNS), duration=args.duration,
                         window_start=args.window_start, model_source=args.model,
                         engine=args.engine)
    except (ValueError, ScenarioError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    if args.json:
        out: dict[str, Any] = {'scenario': args.scenario, 'engine': result.engine,
                               'runs': json_ready(result.metrics)}
        if result.identification is not None:
            out['identification'] = {
                n: {'value': p.value, 'ci95': list(p.interval), 'unit': p.unit,
                    'status': p.status}
                for n, p in result.identification.parameters.items()}
        print(json.dumps(out, indent=2))
    else:
        print(f'scenario: {args.scenario} (engine: {result.engine})')
        print(format_table(result))
        if result.identification is not None:
            print('\nfriction identified from a calibration run of force_balance '
                  '(model of model_residual and kalman):')
            print(result.identification.table(true_parameters(scenario.friction())))
    if args.figure:
        write_figure(result, args.figure)
    return _exit_status([result])


def _exit_status(comparisons: Sequence[Comparison]) -> int:
    """0 when every run is ``ok``; else, after saying which on stderr, :data:`EXIT_UNSTABLE`."""
    bad = [f'{c.title}: {name}' if len(comparisons) > 1 else name
           for c in comparisons for name in c.not_ok()]
    if not bad:
        return 0
    print(f'compare: {len(bad)} run(s) without figures (unstable or failed, the reasons in '
          f'the output): {", ".join(bad)}', file=sys.stderr)
    return EXIT_UNSTABLE


def json_ready(value: Any) -> Any:
    """``value`` with every NaN or infinite float as None (JSON has no such numbers)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    return value


def _execute_suite(args: argparse.Namespace) -> int:
    suite = run_suite(suite_files(find_config(args.scenario)), args.estimators or SUITE_RUNS,
                      duration=args.duration, window_start=args.window_start,
                      engine=args.engine)
    if args.json:
        print(json.dumps(json_ready({'engine': args.engine, **{
            c.title: {'ideal': c.metrics['ideal'],
                      'ratios': {r: c.ratios(r) for r in c.metrics},
                      'status': {r: m['status'] for r, m in c.metrics.items()},
                      'engines': {r: m.get('engine', args.engine) for r, m in c.metrics.items()},
                      'reasons': {r: m['reason'] for r, m in c.metrics.items()
                                  if m['status'] != OK}}
            for c in suite.comparisons}}), indent=2))
    else:
        print(f'engine: {args.engine}')
        print(format_suite_table(suite))
        if 'kalman' in suite.comparisons[0].metrics:
            print()
            print(format_goals(suite))
    if args.figure:
        write_suite_figure(suite, args.figure)
    return _exit_status(suite.comparisons)


def write_figure(comparison: Comparison, path: str) -> None:
    """Tracking-error traces, one panel per run side by side, with the metric window shaded."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    names = list(comparison.metrics)
    ncols = min(4, len(names))
    nrows = int(math.ceil(len(names) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols, 2.8 * nrows), sharex=True,
                             squeeze=False)
    for ax, name in zip(axes.flat, names):
        m = comparison.metrics[name]
        if not comparison.ok(name):
            ax.set_title(f'{name}: {m["status"]}')
            ax.text(0.5, 0.5, textwrap.fill(m['reason'], 40)[:400], ha='center', va='center',
                    fontsize=6, transform=ax.transAxes)
            ax.set_xticks([])
            ax.set_yticks([])
            continue
        cols = comparison.trajectories[name]
        err_mm = 1e3 * (cols['x'] - cols['y'])
        ax.plot(cols['t'], err_mm, lw=0.8, color='tab:blue',
                label=f'x - y, RMS {1e3 * m["rms_tracking_error_m"]:.3g} mm')
        ax.axvspan(m['window_start_s'], m['window_end_s'], color='0.92', zorder=0,
                   label='metric window')
        window = err_mm[cols['t'] >= m['window_start_s']]
        if np.all(np.isfinite(window)):
            lo, hi = np.percentile(window, [0.5, 99.5])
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
