#!/usr/bin/env python3
"""How often the identification's 95 % intervals cover the true friction parameters.

A seeded Monte Carlo: one noise-free run of a scenario (default
``config/stribeck_viscous.yaml``, 40 s), then ``--runs`` realisations of encoder noise added to
it (position and, with a velocity sensor, velocity), each fitted by
:func:`friction_control.control.identification.identify` as ``compare`` fits a calibration run.
Prints per parameter the share of intervals that contain the truth, with its binomial standard
error, and the spread of the standardised errors (value - truth) / (half-width / 1.96), which
is 1 for intervals of the right width. ``test/test_identification.py`` runs the default case
with 50 realisations; this is the long version behind the table in docs/suite.md.

Usage (from the package root)::

    python benchmarks/identification_coverage.py [--scenario FILE] [--runs N] [--seed S]
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from friction_control.control.identification import (ESTIMATED, identify,  # noqa: E402
                                                     true_parameters)
from friction_control.sim.scenario import Scenario  # noqa: E402
from friction_control.sim.simulation import simulate  # noqa: E402

NAMES = ('beta1', 'beta2', 'mu', 'beta3')


def coverage(scenario_path: str, runs: int, seed: int, *, duration: float = 40.0,
             position_noise_m: float = 1e-5, velocity_noise_m_per_s: float = 2e-3
             ) -> dict[str, dict[str, float]]:
    """Per identifiable parameter: coverage rate, its standard error, and the standardised
    errors' mean and standard deviation over ``runs`` noisy realisations of one run."""
    scenario = Scenario.from_file(scenario_path)
    cols = simulate(scenario, duration)
    truth = true_parameters(scenario.friction())
    rng = np.random.default_rng(seed)
    hits = {name: 0 for name in NAMES}
    errors: dict[str, list[float]] = {name: [] for name in NAMES}
    fitted = dict.fromkeys(NAMES, 0)
    for _ in range(runs):
        noisy = dict(cols)
        noisy['x_meas'] = cols['x'] + position_noise_m * rng.standard_normal(len(cols['x']))
        noisy['v_meas'] = cols['v'] + velocity_noise_m_per_s * rng.standard_normal(
            len(cols['v']))
        result = identify(noisy, 2.0, 0.5, shape='constant', load_frequencies=[0.5],
                          min_speed=0.02)
        for name in NAMES:
            par = result.parameters[name]
            if not par.identified:
                continue  # reported not identifiable in this realisation
            fitted[name] += 1
            hits[name] += par.covers(truth[name])
            half = par.half_width
            if par.status == ESTIMATED and half > 0.0:
                errors[name].append((par.value - truth[name]) / (half / 1.96))
    out = {}
    for name in NAMES:
        n = fitted[name]
        if not n:
            out[name] = {'fitted': 0}
            continue
        rate = hits[name] / n
        z = np.asarray(errors[name])
        out[name] = {'fitted': n, 'coverage': rate,
                     'standard_error': math.sqrt(rate * (1.0 - rate) / n),
                     'z_mean': float(z.mean()) if z.size else math.nan,
                     'z_std': float(z.std()) if z.size else math.nan}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default=str(ROOT / 'config' / 'stribeck_viscous.yaml'))
    parser.add_argument('--runs', type=int, default=1000, help='noisy realisations')
    parser.add_argument('--seed', type=int, default=7)
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error('--runs must be at least 1')
    started = time.perf_counter()
    result = coverage(args.scenario, args.runs, args.seed)
    print(f'{args.runs} realisations of {args.scenario} (seed {args.seed}), '
          f'{time.perf_counter() - started:.0f} s')
    print('| parameter | fitted | coverage of the 95 % intervals | z mean | z std |')
    print('|---|---|---|---|---|')
    for name, row in result.items():
        if not row['fitted']:
            print(f'| {name} | 0 | not identifiable | | |')
            continue
        print(f'| {name} | {row["fitted"]} | {100 * row["coverage"]:.1f} % '
              f'(± {100 * row["standard_error"]:.1f}) | {row["z_mean"]:.3f} | '
              f'{row["z_std"]:.3f} |')
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())
