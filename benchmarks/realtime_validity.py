#!/usr/bin/env python3
"""What late wake-ups and late answers cost in tracking: realtime runs side by side in one run.

Every run is the same realtime scenario through the supervisor ``run`` uses
(:class:`friction_control.supervisor.launcher.ProcessLauncher`), with the SCHED_FIFO setup a
realtime ``run`` applies (plant 80, controller 70) unless a row says otherwise, each under one
disturbance and each right after a quiet run of its own, so that every ratio is taken on the
machine as it is at that moment (a shared machine's load changes by the minute):

* ``quiet``: nothing (the baseline before each disturbed run);
* ``quiet, normal scheduling``: no SCHED_FIFO;
* ``load``: ``--hogs`` busy processes (one per core by default) for the whole run;
* ``load, normal scheduling``: the same load without SCHED_FIFO;
* ``plant stopped X ms``: the plant process stopped (SIGSTOP, then SIGCONT) for X ms every
  ``--every`` ms: wake-ups late by up to X, in a known pattern;
* ``controller stopped X ms``: the controller likewise: answers late by up to X.

Per run: the plant's wake-up lateness (p99, max, misses over Delta/2), the answer latency
(when the controller sent its answer after the sample's scheduled time; p50, p99, max, answers
later than Delta), the times the plant zeroed the force, and the RMS tracking error in the
metric window against that of the quiet run just before it. The bound ``run`` holds every
realtime run against (:data:`friction_control.supervisor.watch.REALTIME_BOUND`) is chosen
from these figures (docs/reliability.md).

Usage (from the package root; needs root or an rtprio limit for the FIFO rows)::

    python benchmarks/realtime_validity.py [--duration 20] [--window-start 5] [--rounds 1]
        [--stops 5,10,20,40,80] [--json]

Prints a table, then one JSON object (last line).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from friction_control.sim.metrics import compute_metrics  # noqa: E402
from friction_control.sim.scenario import Scenario  # noqa: E402
from friction_control.supervisor.domains import BENCH_DOMAINS, domain_for_run  # noqa: E402
from friction_control.supervisor.launcher import ProcessLauncher  # noqa: E402
from friction_control.supervisor.watch import REALTIME_BOUND, RunError  # noqa: E402

FIFO = {'plant': {'realtime_priority': 80}, 'controller': {'realtime_priority': 70}}
"""The SCHED_FIFO setup of the FIFO rows (as ``bench``'s FIFO setup)."""
HOG = 'while True: pass'
"""What each load process runs: one core's worth of busy Python."""


class Stopper:
    """Stops one process for ``stop_ms`` every ``every_ms`` (SIGSTOP, then SIGCONT) from a
    thread of its own, until :meth:`close`; each stop's length as measured."""

    def __init__(self, pid: int, stop_ms: float, every_ms: float) -> None:
        self.pid, self.stop_s, self.every_s = pid, stop_ms / 1e3, every_ms / 1e3
        self.stops: list[float] = []
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._done.wait(self.every_s - self.stop_s):
            try:
                began = time.monotonic()
                os.kill(self.pid, signal.SIGSTOP)
                time.sleep(self.stop_s)
                os.kill(self.pid, signal.SIGCONT)
                self.stops.append(time.monotonic() - began)
            except ProcessLookupError:
                return

    def close(self) -> None:
        self._done.set()
        self._thread.join()
        try:
            os.kill(self.pid, signal.SIGCONT)
        except ProcessLookupError:
            pass


def run_one(scenario_path: str, *, duration: float, window_start: float, domain: int,
            log_dir: Path, overrides: dict[str, dict[str, Any]] | None = None,
            disturb: Callable[[ProcessLauncher], Callable[[], None] | None] | None = None
            ) -> dict[str, Any]:
    """One realtime run; ``disturb`` is called once the plant steps and returns what ends the
    disturbance. Its figures (see the module docstring)."""
    scenario = Scenario.from_file(scenario_path)
    state: dict[str, Any] = {'end': None}

    def tick(launcher: ProcessLauncher) -> None:
        if disturb is not None and state['end'] is None and launcher.recording.truth:
            state['end'] = disturb(launcher) or (lambda: None)

    launcher = ProcessLauncher(scenario, scenario_path, mode='realtime', duration=duration,
                               domain_id=domain, log_dir=log_dir, overrides=overrides,
                               on_tick=tick)
    try:
        launched = launcher.run()
    finally:
        if state['end'] is not None:
            state['end']()
    deadlines = launched.health.deadlines
    metrics = compute_metrics(launched.recording.columns(None), window_start)
    wake = deadlines.wakeups if deadlines else {}
    answers = deadlines.answer_latency if deadlines else {}
    counts = launched.health.node_counts.get('plant', {})
    return {'rms_tracking_error_m': metrics['rms_tracking_error_m'],
            'wakeup_p99': wake.get('p99'), 'wakeup_max': wake.get('max'),
            'wakeup_misses': wake.get('misses'),
            'answer_p50': answers.get('p50'), 'answer_p99': answers.get('p99'),
            'answer_max': answers.get('max'),
            'late_answers': deadlines.late if deadlines else None,
            'late_fraction': deadlines.late / deadlines.samples if deadlines else None,
            'unanswered': deadlines.unanswered() if deadlines else None,
            'force_zeroed': counts.get('command_timeouts', 0),
            'bound_held': launched.health.bound_held(),
            'events': launched.health.counts()}


def hogs(count: int) -> Callable[[], None]:
    """``count`` busy processes started now; what stops them."""
    procs = [subprocess.Popen([sys.executable, '-c', HOG]) for _ in range(count)]

    def stop() -> None:
        for p in procs:
            p.kill()
            p.wait()
    return stop


def stopping(node: str, stop_ms: float, every_ms: float
             ) -> Callable[[ProcessLauncher], Callable[[], None]]:
    """A disturbance: node ``node`` stopped for ``stop_ms`` every ``every_ms``."""
    def start(launcher: ProcessLauncher) -> Callable[[], None]:
        return Stopper(launcher.processes[node].pid, stop_ms, every_ms).close
    return start


def conditions(args: argparse.Namespace) -> list[tuple[str, dict[str, Any]]]:
    """The disturbed runs of a round, by name: the run's keyword arguments."""
    out: list[tuple[str, dict[str, Any]]] = [('quiet, normal scheduling', {'overrides': {}})]
    out += [('load', {'load': args.hogs}),
            ('load, normal scheduling', {'load': args.hogs, 'overrides': {}})]
    for node in ('plant', 'controller'):
        for ms in args.stops:
            out.append((f'{node} stopped {ms:g} ms every {args.every:g} ms',
                        {'disturb': stopping(node, ms, args.every)}))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--scenario', default=str(ROOT / 'config' /
                                                  'paper_fig3_full_state.yaml'))
    parser.add_argument('--duration', type=float, default=20.0, help='per run (s)')
    parser.add_argument('--window-start', type=float, default=5.0, help='metric window (s)')
    parser.add_argument('--rounds', type=int, default=1)
    parser.add_argument('--hogs', type=int, default=os.cpu_count() or 1,
                        help='busy processes of the load rows')
    parser.add_argument('--stops', default='5,10,20,40,80',
                        help='stop lengths (ms), comma-separated')
    parser.add_argument('--every', type=float, default=500.0, help='stop period (ms)')
    parser.add_argument('--log-dir', default=None)
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    args.stops = [float(s) for s in args.stops.split(',') if s.strip()]
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    log_root = Path(args.log_dir or tempfile.mkdtemp(prefix='friction_control_validity_'))
    claim = domain_for_run(BENCH_DOMAINS)
    domain = claim.domain_id
    rows: list[dict[str, Any]] = []
    for r in range(args.rounds):
        for i, (name, kwargs) in enumerate(conditions(args)):
            pair = []
            for which, condition in (('quiet', {}), (name, kwargs)):
                figures = measured(args, domain, log_root / f'round_{r}' / f'{i:02d}_{which}',
                                   dict(condition))
                figures.update(condition=which if which == 'quiet' else name, round=r)
                print(f'{figures["condition"]}: {figures}', file=sys.stderr, flush=True)
                pair.append(figures)
            quiet, disturbed = pair
            if 'error' not in quiet and 'error' not in disturbed:
                quiet['rms_ratio_to_quiet'] = 1.0
                disturbed['rms_ratio_to_quiet'] = (disturbed['rms_tracking_error_m']
                                                   / quiet['rms_tracking_error_m'])
            rows += pair
    print(table(rows))
    print(json.dumps({'bound': REALTIME_BOUND.as_dict(), 'rows': rows,
                      'duration_s': args.duration, 'window_start_s': args.window_start,
                      'load_average': os.getloadavg()}))
    return 0


def measured(args: argparse.Namespace, domain: int, log_dir: Path,
             condition: dict[str, Any]) -> dict[str, Any]:
    """One run under ``condition`` (``load``: busy processes; ``overrides``: the scheduling,
    SCHED_FIFO by default; ``disturb``), its figures or the error that ended it."""
    load = condition.pop('load', 0)
    condition.setdefault('overrides', FIFO)
    stop_load = hogs(load) if load else None
    try:
        return run_one(args.scenario, duration=args.duration, window_start=args.window_start,
                       domain=domain, log_dir=log_dir, **condition)
    except RunError as exc:
        return {'error': str(exc)}
    finally:
        if stop_load is not None:
            stop_load()


def table(rows: list[dict[str, Any]]) -> str:
    """The runs as a Markdown table."""
    def f(value: Any, fmt: str = '.3g') -> str:
        return format(value, fmt) if isinstance(value, (int, float)) else str(value)

    lines = ['| run | wake-up p99 / max (Delta) | misses | answers p50 / p99 / max (Delta) | '
             'late answers | force zeroed | RMS error (mm) | ratio to quiet | bound held |',
             '|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        if 'error' in r:
            lines.append(f'| {r["condition"]} | failed: {r["error"][:80]} | | | | | | | |')
            continue
        lines.append(
            f'| {r["condition"]} | {f(r["wakeup_p99"])} / {f(r["wakeup_max"])} | '
            f'{f(r["wakeup_misses"])} | {f(r["answer_p50"])} / {f(r["answer_p99"])} / '
            f'{f(r["answer_max"])} | {r["late_answers"]} ({f(100 * r["late_fraction"])} %) | '
            f'{r["force_zeroed"]} | {f(1e3 * r["rms_tracking_error_m"])} | '
            f'{f(r["rms_ratio_to_quiet"], ".2f")} | {r["bound_held"]} |')
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
