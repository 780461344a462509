"""``simulate``: run a scenario file offline (no ROS) and print its metrics."""
from __future__ import annotations

import argparse
import json
import sys
import time

from friction_control.commands.cli import (add_scenario_arguments, load_scenario,
                                           output_folder_error)
from friction_control.sim.metrics import compute_metrics, format_metrics
from friction_control.control.plugins import EstimatorFault
from friction_control.sim.simulation import (DIVERGED, ENGINES, engine_for, fast_engine,
                                             run_offline, write_trajectory_csv)


def configure_parser(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    parser.add_argument('--trajectory', metavar='FILE.csv',
                        help='write one row per sample (t,x,v,y,tau1,tau2,psi,psi_hat,...)')
    parser.add_argument('--engine', choices=ENGINES, default=None,
                        help='compiled (the default where numba is installed: the steps '
                             'compiled, 20-40x faster, the loop compiled once and kept on disk) '
                             "or python (the default without numba; the nodes' own objects): "
                             "the same numbers, both on the plant's Dormand-Prince path")


def execute(args: argparse.Namespace) -> int:
    scenario = load_scenario(args)
    if scenario is None:
        return 2
    error = output_folder_error(args.trajectory)
    if error is not None:
        print(f'error: {error}', file=sys.stderr)
        return 2
    engine = args.engine or fast_engine()
    if engine != args.engine and engine == 'python':
        print('note: numba is not installed: the Python engine runs (the same numbers, '
              'slower)', file=sys.stderr)
    try:
        controller = scenario.controller()
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    engine, why = engine_for(controller, engine)
    if why:
        print(f'note: {why}', file=sys.stderr)
    started = time.perf_counter()
    try:
        columns = run_offline(scenario, duration=args.duration, controller=controller,
                              engine=engine)
    except DIVERGED as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    except EstimatorFault as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    elapsed = time.perf_counter() - started
    try:
        metrics = compute_metrics(columns, args.window_start)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    metrics['scenario'] = args.scenario
    metrics['engine'] = engine
    metrics['wall_time_s'] = elapsed
    if args.trajectory:
        write_trajectory_csv(columns, args.trajectory)
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(format_metrics(metrics))
    return 0
