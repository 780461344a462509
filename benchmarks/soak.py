#!/usr/bin/env python3
"""Soak: a long realtime run with recording; RSS of every node stays flat, nothing is lost.

Runs plant, controller, reference and recorder in realtime for ``--minutes`` (default 10)
through the supervisor ``run`` uses (:class:`friction_control.supervisor.launcher.
ProcessLauncher`: the same phases, command lines and watch), samples each node's RSS and CPU
from /proc every few seconds, then checks the MCAP file:
finished (has a summary), every encoder sample from the first recorded one on present once,
every sample answered. Pass: RSS growth after warm-up (the first 20 %) < 5 MB per node, no
sample lost, the file complete. Each node's RSS slope after warm-up (least squares, MB per
hour) is reported beside the growth: what the growth would reach over a longer run.
Not part of CI.

Usage (from the package root)::

    python benchmarks/soak.py [--minutes 10] [--scenario FILE] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from friction_control.recording.timing import realtime_figures  # noqa: E402
from friction_control.sim.scenario import Scenario  # noqa: E402
from friction_control.supervisor.domains import BENCH_DOMAINS, domain_for_run  # noqa: E402
from friction_control.supervisor.launcher import ProcessLauncher  # noqa: E402
from friction_control.supervisor.node_logs import plant_wakeups  # noqa: E402
from friction_control.supervisor.processes import proc_stats  # noqa: E402
from friction_control.supervisor.watch import RunError  # noqa: E402

NODES = ('plant', 'controller', 'reference', 'recorder')
RSS_GROWTH_LIMIT_MB = 5.0


def slope_per_hour(rows: list[tuple[float, float, float]]) -> float:
    """Least-squares slope of RSS (MB) over time, in MB per hour; 0 for fewer than 2 rows."""
    if len(rows) < 2:
        return 0.0
    mean_t = sum(r[0] for r in rows) / len(rows)
    mean_rss = sum(r[1] for r in rows) / len(rows)
    spread = sum((r[0] - mean_t) ** 2 for r in rows)
    if spread <= 0.0:
        return 0.0
    return 3600.0 * sum((r[0] - mean_t) * (r[1] - mean_rss) for r in rows) / spread


def mcap_complete(path: Path) -> bool:
    """Whether the file ends with a summary (the recorder closed it properly)."""
    from mcap.reader import SeekingReader
    with open(path, 'rb') as stream:
        try:
            return SeekingReader(stream).get_summary() is not None
        except Exception:  # noqa: BLE001 - any failure to read the summary is "incomplete"
            return False


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--minutes', type=float, default=10.0)
    parser.add_argument('--scenario', default=str(ROOT / 'config' /
                                                  'paper_fig3_full_state.yaml'))
    parser.add_argument('--sample-every', type=float, default=5.0, help='RSS sampling (s)')
    parser.add_argument('--log-dir', default=None)
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    duration = 60.0 * args.minutes
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix='friction_control_soak_'))
    # Held until this returns, so no run or test session on this host shares it.
    claim = domain_for_run(BENCH_DOMAINS)
    domain = claim.domain_id
    out = log_dir / 'soak.mcap'
    series: dict[str, list[tuple[float, float, float]]] = {n: [] for n in NODES}
    taken = {'next': 0.0, 'start': 0.0}

    def sample(launcher: ProcessLauncher) -> None:
        """Each node's RSS and CPU every ``--sample-every`` s while the plant steps."""
        now = time.monotonic()
        if not launcher.recording.truth or now < taken['next']:
            return
        taken['start'] = taken['start'] or now
        taken['next'] = now + args.sample_every
        for n in NODES:
            s = proc_stats(launcher.processes[n].pid)
            series[n].append((now - taken['start'], s['rss_mb'], s['cpu_s']))

    scenario = Scenario.from_file(args.scenario)
    launcher = ProcessLauncher(scenario, args.scenario, mode='realtime', duration=duration,
                               domain_id=domain, log_dir=log_dir, out=str(out), on_tick=sample)
    try:
        launched = launcher.run()
    except RunError as exc:
        print(f'error: {exc}; logs in {log_dir}', file=sys.stderr)
        return 1
    codes = launched.exits.codes
    period = int(round(scenario.sample_period * 1e9))
    timing = realtime_figures(out, period, launched.samples_expected)
    gaps = timing['samples_missing_in_recording']
    unanswered = timing['unanswered_samples']
    figures: dict[str, object] = {
        'minutes': args.minutes, 'samples_expected': launched.samples_expected,
        'samples_recorded': timing['samples_recorded'], 'gaps_in_recording': gaps,
        'duplicates_recorded': timing['duplicates_in_recording'],
        'unanswered_samples': unanswered, 'mcap_complete': mcap_complete(out),
        'exit_codes': codes, 'log_dir': str(log_dir), 'nodes': {},
        'health': launched.health.as_dict()}
    ok = gaps == 0 and unanswered == 0 and bool(figures['mcap_complete'])
    figures['timing'] = {
        'wakeup_lateness_frac': plant_wakeups(launcher.processes['plant'].text()),
        'departure_lateness_frac': timing['departure_lateness_frac'],
        'command_latency_ms': timing['command_latency_ms'],
        'misses_over_half_period': timing['misses_over_half_period']}
    for n, rows in series.items():
        warm = [r for r in rows if r[0] >= 0.2 * rows[-1][0]] or rows
        growth = max(r[1] for r in warm) - warm[0][1]
        cpu = (rows[-1][2] - rows[0][2]) / max(rows[-1][0] - rows[0][0], 1e-9)
        figures['nodes'][n] = {'rss_start_mb': rows[0][1], 'rss_after_warmup_mb': warm[0][1],
                               'rss_end_mb': rows[-1][1], 'rss_growth_after_warmup_mb': growth,
                               'rss_slope_after_warmup_mb_per_h': slope_per_hour(warm),
                               'cpu_percent_of_one_core': 100.0 * cpu}
        ok = ok and growth < RSS_GROWTH_LIMIT_MB
    figures['pass'] = ok
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        print(f'soak {args.minutes:g} min: {timing["samples_recorded"]} of '
              f'{launched.samples_expected} samples recorded, {gaps} gaps, {unanswered} '
              f'unanswered, MCAP complete: {figures["mcap_complete"]}')
        print('| node | RSS start (MB) | after warm-up | end | growth | slope (MB/h) | CPU % |')
        print('|---|---|---|---|---|---|---|')
        for n, f in figures['nodes'].items():  # type: ignore[union-attr]
            print(f'| {n} | {f["rss_start_mb"]:.1f} | {f["rss_after_warmup_mb"]:.1f} | '
                  f'{f["rss_end_mb"]:.1f} | {f["rss_growth_after_warmup_mb"]:.2f} | '
                  f'{f["rss_slope_after_warmup_mb_per_h"]:.2f} | '
                  f'{f["cpu_percent_of_one_core"]:.0f} |')
        t = figures['timing']
        w, d, lat = (t['wakeup_lateness_frac'], t['departure_lateness_frac'],  # type: ignore
                     t['command_latency_ms'])  # type: ignore[index]
        if w:
            print(f'sampler wake-up lateness (fraction of Delta): mean {w["mean"]:.4f}, p99 '
                  f'{w["p99"]:.4f}, max {w["max"]:.3f}, {w["misses"]} misses')
        print(f'sample departure lateness: mean {d["mean"]:.4f}, p99 {d["p99"]:.4f}, max '
              f'{d["max"]:.3f}; command latency p50 {lat["p50"]:.2f} ms, p99 {lat["p99"]:.2f} '
              f'ms, max {lat["max"]:.1f} ms')
        print('PASS' if ok else 'FAIL')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
