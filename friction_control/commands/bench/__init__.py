"""``bench``: lockstep throughput against the DDS ceiling, realtime timing, offline speed.

Every machine-dependent figure is reported next to a baseline measured in the same run, as a
ratio, because absolute numbers on a shared 2-core machine mean little:

* **lockstep**: samples/s of the full pipeline (plant, controller, reference and recorder as
  separate processes, the runner's command lines, no other reader) on the paper scenario,
  against a bare rclpy ping-pong between two processes with the same message type and QoS
  (:mod:`friction_control.commands.rigs.pingpong`), under rclpy's default
  ``SingleThreadedExecutor`` and under the ``EventsExecutor`` the nodes use. The rate is the
  plant's own (its ``done`` line: steps over steady time). The lockstep critical path plant ->
  /encoder -> controller -> /force_command -> plant is the ping-pong's (the reference publishes one
  tick ahead), but a sample also carries ``/clock``, ``/reference``, ground truth and controller
  state, and the recorder takes all six: so the CPU time every process spends per sample (from
  /proc, while stepping) is set against the ping-pong's CPU per round trip, and ``nproc`` over the
  pipeline's CPU per sample is the rate the machine's cores allow at all.
* **realtime**: the plant's sampler wake-ups against the absolute schedule t0 + k Delta (as
  rttest measures them; from the plant's ``done`` line), the samples' departure against the
  same schedule (the DDS source timestamps the recorder stores), command latency (encoder
  stamp to the command's arrival, which is when the plant applies it), samples lost, CPU and
  RSS per node from /proc. Jitter is given as a fraction of the period, like ros2/demos
  pendulum_control (bar: mean < 3 %).
* **realtime setups**: that realtime run under each real-time setup of
  :data:`REALTIME_SETUPS`, one after the other: default, SCHED_FIFO (the plant's sampler and
  executor threads, the controller's executor thread), SCHED_FIFO with both processes' memory
  locked; per setup wake-up lateness mean/p99/max, misses and command latency p50/p99 against
  the goal :data:`REALTIME_GOAL`. Where the OS refuses a setup, its row says so, with the
  node's reason.
* **offline**: simulation steps/s at 1x and 10x the scenario's duration (cost growth), and the
  plant's general and fast slip methods side by side (:func:`offline_methods`).
* **sweep**: points/s of a small study (:mod:`friction_control.commands.sweep`) on a local
  Dask cluster of 1 and of 2 workers against a plain serial loop of the same points in the
  same run: parallel efficiency and the per-point overhead against the point's own
  ``simulate`` time.
* **engines**: ``compare config/suite --suite`` and the shipped estimators study on the
  compiled engine against the Python path, end to end, alternately in fresh processes
  (:mod:`~friction_control.commands.bench.engines`).

``--profile DIR`` also runs the lockstep pipeline with cProfile in every node and prints where
their time goes. Prints a table (:mod:`~friction_control.commands.bench.table`), or JSON with
``--json``. Each part is a module of this package: ``offline``, ``lockstep``, ``realtime``,
``sweep``, ``main_job``, ``engines``; ``common`` holds what they share.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from friction_control.commands.bench.common import DEFAULT_SCENARIO, machine
from friction_control.commands.bench.engines import bench_engines
from friction_control.commands.bench.lockstep import (bench_lockstep, bench_lockstep_rounds,
                                                      profile_summary)
from friction_control.commands.bench.main_job import bench_main_job
from friction_control.commands.bench.offline import bench_offline
from friction_control.commands.bench.realtime import bench_realtime_setups, setup_summary
from friction_control.commands.bench.sweep import bench_sweep
from friction_control.commands.bench.table import table as markdown_table

PARTS = ('offline', 'lockstep', 'realtime', 'sweep', 'main_job', 'engines')
"""The parts of the bench, in the order they run (``--only`` picks some)."""


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """The options of ``bench``."""
    parser.add_argument('--quick', action='store_true',
                        help='short runs (lockstep 10 s, realtime 10 s per setup, ceilings '
                        '1000 round trips) instead of 60 s each')
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')
    parser.add_argument('--scenario', default=DEFAULT_SCENARIO)
    parser.add_argument('--only', choices=PARTS, action='append',
                        help='run only these parts (repeatable)')
    parser.add_argument('--profile', metavar='DIR', default=None,
                        help='cProfile the lockstep plant, controller and reference into DIR')
    parser.add_argument('--log-dir', default=None, help='node logs and recordings')


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Every part asked for, in one domain of its own; the figures by part."""
    parts = set(args.only or PARTS)
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix='friction_control_bench_'))
    # Held until this returns, so no run or test session on this host shares it.
    from friction_control.supervisor.domains import BENCH_DOMAINS, domain_for_run
    claim = domain_for_run(BENCH_DOMAINS, pipeline=False)  # the main job is a run's own
    domain = claim.domain_id
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    duration = 10.0 if args.quick else 60.0
    result: dict[str, Any] = {'machine': machine(), 'scenario': args.scenario,
                              'quick': bool(args.quick), 'log_dir': str(log_dir)}
    if 'offline' in parts:
        result['offline'] = bench_offline(args.scenario, quick=args.quick)
    if 'lockstep' in parts:
        result['lockstep'] = bench_lockstep_rounds(args.scenario, quick=args.quick,
                                                   duration=duration, domain_id=domain,
                                                   log_dir=log_dir)
        if args.profile:
            profile_dir = Path(args.profile)
            bench_lockstep(args.scenario, duration=duration, domain_id=domain,
                           log_dir=log_dir / 'profiled', profile_dir=profile_dir)
            result['profile'] = profile_summary(profile_dir)
    if 'realtime' in parts:
        rows = bench_realtime_setups(args.scenario, duration=duration, domain_id=domain,
                                     log_dir=log_dir / 'realtime')
        result['realtime'] = {k: v for k, v in rows[0].items() if k != 'setup'}
        result['realtime_setups'] = [setup_summary(r) for r in rows]
    if 'sweep' in parts:
        result['sweep'] = bench_sweep(args.scenario, quick=args.quick, log_dir=log_dir / 'sweep')
    if 'main_job' in parts:
        result['main_job'] = bench_main_job(log_dir / 'main_job',
                                            duration=10.0 if args.quick else None)
    if 'engines' in parts:
        result['engines'] = bench_engines(quick=args.quick, log_dir=log_dir / 'engines')
    return result


def execute(args: argparse.Namespace) -> int:
    """Run the bench; print the table (or JSON); 1 with the reason when a part fails."""
    try:
        result = run(args)
    except (RuntimeError, OSError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result, indent=2, default=str))
    else:
        print(markdown_table(result))
    return 0
