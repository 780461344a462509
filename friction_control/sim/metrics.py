"""Figures of merit of a run, computed the same way from a simulation, a live run or a bag."""
from __future__ import annotations

from typing import Mapping

import numpy as np

DEFAULT_WINDOW_START_S = 20.0

COLUMNS = ('t', 'x', 'v', 'x_meas', 'v_meas', 'y', 'yd', 'ydd', 'tau1', 'tau2', 'applied',
           'friction', 'psi', 'psi_mean', 'psi_hat', 'stuck_time')
"""Trajectory columns, one row per sample k at t_k: true state, measurement, reference, true
external force, command issued at t_k, mean force applied over [t_{k-1}, t_k], friction and
psi = tau1 - F at t_k, psi's mean over [t_{k-1}, t_k], the estimate, time stuck in that
interval."""


def window_bounds(t: np.ndarray, window_start: float | None) -> tuple[float, float, str]:
    """Metric window: from ``window_start`` (default 20 s) to the end of the run.

    A run shorter than the default start is measured over its second half, and the note says
    so; an explicit start beyond the end is an error.
    """
    end = float(t[-1]) if len(t) else 0.0
    note = ''
    if window_start is None:
        window_start = DEFAULT_WINDOW_START_S
        if window_start >= end:
            window_start = 0.5 * end
            note = f'run shorter than {DEFAULT_WINDOW_START_S} s: window is its second half'
    elif window_start >= end:
        raise ValueError(f'metric window starts at {window_start} s but the run ends at '
                         f'{end} s')
    return float(window_start), end, note


def compute_metrics(columns: Mapping[str, np.ndarray],
                    window_start: float | None = None) -> dict[str, float | int | str | None]:
    """RMS/max tracking and estimation errors, force statistics, fraction of time stuck."""
    t = np.asarray(columns['t'], dtype=float)
    start, end, note = window_bounds(t, window_start)
    sel = t >= start
    err = np.asarray(columns['x'], dtype=float)[sel] - np.asarray(columns['y'], dtype=float)[sel]
    est = (np.asarray(columns['psi'], dtype=float)[sel]
           - np.asarray(columns['psi_hat'], dtype=float)[sel])
    tau2 = np.asarray(columns['tau2'], dtype=float)[sel]
    stuck = np.asarray(columns['stuck_time'], dtype=float)
    t_all = t
    span_sel = (t_all > start)
    stuck_time = float(np.sum(stuck[span_sel]))
    span = end - start
    result: dict[str, float | int | str | None] = {
        'window_start_s': start,
        'window_end_s': end,
        'samples': int(np.count_nonzero(sel)),
        'rms_tracking_error_m': float(np.sqrt(np.mean(err ** 2))) if err.size else float('nan'),
        'max_tracking_error_m': float(np.max(np.abs(err))) if err.size else float('nan'),
        # Open loop has no estimate (psi_hat NaN): the estimation figures are then None.
        'rms_estimation_error_n': (float(np.sqrt(np.mean(est ** 2)))
                                   if est.size and np.all(np.isfinite(est)) else None),
        'max_estimation_error_n': (float(np.max(np.abs(est)))
                                   if est.size and np.all(np.isfinite(est)) else None),
        'rms_control_force_n': float(np.sqrt(np.mean(tau2 ** 2))) if tau2.size else float('nan'),
        'control_total_variation_n': float(np.sum(np.abs(np.diff(tau2)))),
        'stuck_fraction': stuck_time / span if span > 0 else 0.0,
    }
    if note:
        result['note'] = note
    return result


def format_metrics(metrics: Mapping[str, object]) -> str:
    """A short human-readable table."""
    lines = []
    for key, value in metrics.items():
        if isinstance(value, float):
            lines.append(f'{key:28s} {value:.6g}')
        else:
            lines.append(f'{key:28s} {value}')
    return '\n'.join(lines)
