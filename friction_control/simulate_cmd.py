"""``simulate``: run a scenario file offline (no ROS) and print its metrics."""
from __future__ import annotations

import argparse
import json
import sys
import time

from .metrics import compute_metrics, format_metrics
from .scenario import Scenario, ScenarioError
from .simulation import simulate, write_trajectory_csv


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('scenario', help='scenario file (ROS 2 parameter YAML), e.g. '
                        'config/paper_fig3_full_state.yaml')
    parser.add_argument('--duration', type=float, default=None,
                        help="simulated time (s); default the scenario's duration_s")
    parser.add_argument('--window-start', type=float, default=None,
                        help='start of the metric window (s); default 20 s')
    parser.add_argument('--json', action='store_true', help='print metrics as JSON')
    parser.add_argument('--trajectory', metavar='FILE.csv',
                        help='write one row per sample (t,x,v,y,tau1,tau2,psi,psi_hat,...)')


def execute(args: argparse.Namespace) -> int:
    try:
        scenario = Scenario.from_file(args.scenario)
    except ScenarioError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    if args.duration is not None and not args.duration > 0.0:
        print(f'error: --duration must be > 0 s, got {args.duration}', file=sys.stderr)
        return 2
    started = time.perf_counter()
    columns = simulate(scenario, duration=args.duration)
    elapsed = time.perf_counter() - started
    try:
        metrics = compute_metrics(columns, args.window_start)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    metrics['scenario'] = args.scenario
    metrics['wall_time_s'] = elapsed
    if args.trajectory:
        write_trajectory_csv(columns, args.trajectory)
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(format_metrics(metrics))
    return 0
