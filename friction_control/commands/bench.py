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

``--profile DIR`` also runs the lockstep pipeline with cProfile in every node and prints where
their time goes. Prints a table, or JSON with ``--json``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import pstats
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

DEFAULT_SCENARIO = 'config/paper_fig3_full_state.yaml'
NODES = ('plant', 'controller', 'reference', 'recorder')


def machine() -> dict[str, Any]:
    """nproc and CPU model, for the README's description of the figures."""
    model = platform.processor() or 'unknown'
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return {'nproc': os.cpu_count(), 'cpu_model': model, 'python': platform.python_version(),
            'kernel': platform.release()}


def _stats(values: np.ndarray, scale: float = 1.0) -> dict[str, float]:
    v = np.asarray(values, dtype=float) * scale
    if v.size == 0:
        return {}
    return {'min': float(v.min()), 'mean': float(v.mean()), 'p50': float(np.median(v)),
            'p99': float(np.percentile(v, 99)), 'max': float(v.max()), 'std': float(v.std())}


# -- offline -----------------------------------------------------------------------------------
OFFLINE_METHOD_SCENARIOS = ('config/paper_fig3_full_state.yaml', 'config/stribeck_viscous.yaml')
"""Where the plant's two slip methods are timed side by side: the paper's scenario (closed
form) and the full friction law (Stribeck: Dormand-Prince with the plant's own right-hand
side)."""
OFFLINE_LEVELS = ('plant', 'sampled_plant', 'simulate')
"""``plant``: StickSlipPlant.advance over one sample interval, replaying the scenario's own
commands; ``sampled_plant``: SampledPlant.advance_to and sample (what the plant node runs per
sample); ``simulate``: the whole offline loop with encoder, reference and controller."""


def offline_methods(scenario_path: str, *, duration: float | None = None,
                    rounds: int = 3) -> dict[str, Any]:
    """The general and the fast plant method timed side by side on one scenario: steps/s of
    each level of :data:`OFFLINE_LEVELS`, best of ``rounds`` interleaved rounds, and the
    ratio fast / general. Also checks that both gave the same trajectory (max |dx|)."""
    from friction_control.physics.plant import StickSlipPlant
    from friction_control.sim.scenario import Scenario
    from friction_control.sim.simulation import SampledPlant, s_to_ns, simulate
    scenario = Scenario.from_file(scenario_path)
    duration = scenario.duration if duration is None else duration
    columns = simulate(scenario, duration)
    commands = columns['tau2'][:-1].tolist()
    period_ns = s_to_ns(scenario.sample_period)
    times_ns = [(k + 1) * period_ns for k in range(len(commands))]
    times = [t / 1e9 for t in times_ns]
    pl = scenario.values['plant']

    def plant(method: str) -> float:
        core = StickSlipPlant(scenario.plant_parameters(), scenario.external_force(),
                              x0=pl['initial_position_m'], v0=pl['initial_velocity_m_s'],
                              method=method)
        started = time.perf_counter()
        for t_end, tau2 in zip(times, commands):
            core.advance(t_end, tau2)
        return time.perf_counter() - started

    def sampled_plant(method: str) -> float:
        sampled = SampledPlant.from_scenario(scenario, method)
        started = time.perf_counter()
        for t_ns, tau2 in zip(times_ns, commands):
            sampled.sample()
            sampled.advance_to(t_ns, tau2)
        sampled.sample()
        return time.perf_counter() - started

    def whole(method: str) -> float:
        started = time.perf_counter()
        simulate(scenario, duration, method=method)
        return time.perf_counter() - started

    def compiled() -> float:
        started = time.perf_counter()
        simulate(scenario, duration, engine='compiled')
        return time.perf_counter() - started

    started = time.perf_counter()
    compiled_columns = simulate(scenario, duration, engine='compiled')  # compiles, first time
    compile_s = time.perf_counter() - started
    runs = {'plant': plant, 'sampled_plant': sampled_plant, 'simulate': whole}
    best = {(level, m): float('inf') for level in OFFLINE_LEVELS for m in ('general', 'auto')}
    best_compiled = float('inf')
    for _ in range(rounds):
        for level, run in runs.items():
            for method in ('general', 'auto'):
                best[level, method] = min(best[level, method], run(method))
        best_compiled = min(best_compiled, compiled())
    steps = len(commands)
    general_columns = simulate(scenario, duration, method='general')
    out: dict[str, Any] = {
        'scenario': scenario_path, 'duration_s': duration, 'steps': steps, 'rounds': rounds,
        'integrator': SampledPlant.from_scenario(scenario).plant.integrator,
        'max_abs_dx_m': float(max(abs(a - b) for a, b in zip(
            general_columns['x'], columns['x'])))}
    for level in OFFLINE_LEVELS:
        general, fast = best[level, 'general'], best[level, 'auto']
        out[level] = {'general_steps_per_s': steps / general, 'fast_steps_per_s': steps / fast,
                      'general_us_per_step': 1e6 * general / steps,
                      'fast_us_per_step': 1e6 * fast / steps, 'speedup': general / fast}
    out['compiled'] = {
        'steps_per_s': steps / best_compiled, 'us_per_step': 1e6 * best_compiled / steps,
        'speedup_over_general': best['simulate', 'general'] / best_compiled,
        'speedup_over_fast': best['simulate', 'auto'] / best_compiled, 'compile_s': compile_s,
        'equal_to_general': all(np.array_equal(compiled_columns[k], general_columns[k],
                                               equal_nan=True) for k in general_columns)}
    return out


def bench_offline(scenario_path: str, *, quick: bool) -> dict[str, Any]:
    """Offline steps/s at 1x and 10x the scenario duration (quick: a tenth of each), and the
    plant's general and fast methods side by side (:func:`offline_methods`)."""
    from friction_control.sim.scenario import Scenario
    from friction_control.sim.simulation import simulate
    scenario = Scenario.from_file(scenario_path)
    base = scenario.duration / (10.0 if quick else 1.0)
    out: dict[str, Any] = {}
    for factor in (1, 10):
        duration = base * factor
        started = time.perf_counter()
        columns = simulate(scenario, duration=duration)
        elapsed = time.perf_counter() - started
        out[f'{factor}x'] = {'duration_s': duration, 'steps': int(len(columns['t'])),
                             'wall_s': elapsed, 'steps_per_s': len(columns['t']) / elapsed}
    out['cost_growth_10x'] = out['10x']['wall_s'] / out['1x']['wall_s']
    out['realtime_factor_1x'] = out['1x']['duration_s'] / out['1x']['wall_s']
    out['methods'] = [offline_methods(path, duration=6.0 if quick else None,
                                      rounds=1 if quick else 3)
                      for path in OFFLINE_METHOD_SCENARIOS]
    return out


# -- lockstep ----------------------------------------------------------------------------------
def bench_ceiling(*, quick: bool, domain_id: int,
                  placement: dict[str, list[int]] | None = None) -> dict[str, Any]:
    """The baselines of a lockstep round: round trips/s and CPU per round trip of the
    ping-pong under both executors and, given the pinned ``placement``, under the
    EventsExecutor pinned to the loop's CPU; samples/s and CPU per sample of the bare loop
    (:mod:`friction_control.commands.rigs.bare_loop`: the pipeline's traffic without its nodes), as
    the scheduler places it and, given ``placement``, pinned as the pipeline is."""
    from friction_control.commands.rigs.bare_loop import run_bare_loop
    from friction_control.commands.rigs.pingpong import run_ring
    count = 1000 if quick else 4000
    loop_cpus = (placement or {}).get('plant', [])
    runs: list[tuple[str, Callable[[], Any]]] = [
        ('pingpong', lambda: run_ring(hops=2, count=count, domain_id=domain_id,
                                      executor='single')),
        ('pingpong_events_executor', lambda: run_ring(hops=2, count=count,
                                                      domain_id=domain_id, executor='events')),
        ('bare_loop', lambda: run_bare_loop(count=count, domain_id=domain_id))]
    if loop_cpus:
        runs += [('pingpong_one_cpu', lambda: run_ring(hops=2, count=count,
                                                       domain_id=domain_id, executor='events',
                                                       cpus=loop_cpus)),
                 ('bare_loop_pinned', lambda: run_bare_loop(count=count, domain_id=domain_id,
                                                            placement=placement))]
    out: dict[str, Any] = {}
    for key, measure in runs:
        for attempt in range(2):  # a ring that hangs (seen once in rclpy 7.1.6) runs again
            result = measure()
            if result.ok:
                break
        if not result.ok:
            raise RuntimeError(f'{key}: {result.figures} exit codes {result.exit_codes}')
        out[key] = result.figures
    return out


def _done_rates(log: str) -> re.Match[str] | None:
    """The plant's ``done`` line: samples, steady wall s, samples/s from sample 0, and (None
    for a run too short to have it) samples/s after the warm-up."""
    from friction_control.nodes.plant_node import DONE_MESSAGE, RATE_UNIT
    unit = re.escape(RATE_UNIT)
    return re.search(re.escape(DONE_MESSAGE) + r'(\d+) samples .* in ([\d.]+) s wall '
                     r'\(([\d.]+) ' + unit + r'(?:, ([\d.]+) ' + unit + r' after sample \d+)?\)',
                     log)


def plant_rate(log: str) -> tuple[int, float, float]:
    """(samples, steady wall s, samples/s) from the plant's ``done`` line."""
    match = _done_rates(log)
    if match is None:
        raise RuntimeError('the plant logged no stepping rate')
    return int(match.group(1)), float(match.group(2)), float(match.group(3))


def plant_warmed_up_rate(log: str) -> float | None:
    """Samples/s after the plant's first :data:`~friction_control.nodes.plant_node.
    WARMED_UP_AFTER` samples, from its ``done`` line (None for a run too short to have it):
    what the ping-pong and the bare loop measure, after their warm-up."""
    match = _done_rates(log)
    return None if match is None or match.group(4) is None else float(match.group(4))


def plant_wakeups(log: str) -> dict[str, float]:
    """The realtime sampler's wake-up figures from the plant's ``done`` line (empty if none)."""
    from friction_control.nodes.plant_node import WAKEUP_MESSAGE
    from friction_control.nodes.timing import parse_summary
    start = log.find(WAKEUP_MESSAGE)
    return parse_summary(log[start:]) if start >= 0 else {}


def bench_lockstep(scenario_path: str, *, duration: float, domain_id: int, log_dir: Path,
                   profile_dir: Path | None = None,
                   placement: dict[str, list[int]] | None = None) -> dict[str, Any]:
    """Samples/s of the full lockstep pipeline (the plant's steady-clock rate after its first
    :data:`~friction_control.nodes.plant_node.WARMED_UP_AFTER` samples, as the baselines leave
    out their warm-up; from sample 0 as well) and every process's CPU time per sample while
    stepping.

    :param placement: ``cpu_affinity`` per node (``run --pin``'s); default none."""
    from friction_control.commands.rigs.pipeline import Rig, proc_stats, recorded
    bag = log_dir / 'lockstep.mcap'
    if bag.exists():
        bag.unlink()
    rig = Rig(scenario_path, mode='lockstep', duration=duration, domain_id=domain_id,
              log_dir=log_dir, collect=False)
    rig.standard(record=bag)
    for name, cpus in (placement or {}).items():
        rig.specs[name].overrides['cpu_affinity'] = cpus
    if profile_dir is not None:
        profile_dir.mkdir(parents=True, exist_ok=True)
        for name in NODES:
            rig.specs[name].profile = str(profile_dir / f'{name}.prof')
    with rig:
        rig.start()
        if not rig.wait_stepping(120.0):
            raise RuntimeError(f'lockstep plant never started; logs in {log_dir}')
        before = {n: proc_stats(rig.pid(n)) for n in NODES}
        if not rig.wait_done(120.0 + 10.0 * duration):
            raise RuntimeError(f'lockstep run did not finish; logs in {log_dir}')
        after = {n: proc_stats(rig.pid(n)) for n in NODES if rig.alive(n)}
        codes = rig.stop()
    samples, wall, rate = plant_rate(rig.log('plant'))
    warmed_up = plant_warmed_up_rate(rig.log('plant'))
    steps = max(1, samples - 1)
    cpu_us = {n: 1e6 * (after[n]['cpu_s'] - before[n]['cpu_s']) / steps for n in after}
    counts = recorded(bag)['#count']
    return {'duration_s': duration, 'samples': samples, 'stepping_wall_s': wall,
            # after the warm-up, as the ping-pong and the bare loop count theirs
            'samples_per_s': rate if warmed_up is None else warmed_up,
            'samples_per_s_from_sample_0': rate, 'exit_codes': codes,
            'recorded_per_topic': dict(sorted(counts.items())),
            'cpu_us_per_sample': cpu_us, 'cpu_us_per_sample_total': sum(cpu_us.values()),
            'rss_mb': {n: c['rss_mb'] for n, c in after.items()}}


LOCKSTEP_ROUNDS = 3
"""Full bench: ceiling and pipeline are measured this many times, interleaved; the round with
the median ratio is reported (the machine's speed drifts by a factor of two within minutes)."""


def lockstep_round(scenario_path: str, *, quick: bool, duration: float, domain_id: int,
                   log_dir: Path) -> dict[str, Any]:
    """One ceiling measurement and, right after it, the pipeline run as ``run`` starts it and
    pinned as ``run --pin`` does (:func:`~friction_control.nodes.timing.loop_placement`); their
    ratios. Pinned, the pipeline is set against the default ping-pong and against the
    ping-pong pinned to one CPU as its loop is."""
    from friction_control.nodes.timing import loop_placement
    placement = loop_placement()
    ceiling = bench_ceiling(quick=quick, domain_id=domain_id, placement=placement)
    pipeline = bench_lockstep(scenario_path, duration=duration, domain_id=domain_id,
                              log_dir=log_dir)
    pinned = (bench_lockstep(scenario_path, duration=duration, domain_id=domain_id,
                             log_dir=log_dir / 'pinned', placement=placement)
              if placement else None)
    rate = pipeline['samples_per_s']
    single = ceiling['pingpong']
    events = ceiling['pingpong_events_executor']
    cpu_total = pipeline['cpu_us_per_sample_total']
    cpu_bound = (os.cpu_count() or 1) * 1e6 / cpu_total
    bare = ceiling['bare_loop']
    return {
        'pipeline': pipeline, 'ceiling': ceiling,
        'ratio_to_pingpong': rate / single['round_trips_per_s'],
        'ratio_to_bare_loop': rate / bare['samples_per_s'],
        'bare_loop_ratio_to_pingpong': bare['samples_per_s'] / single['round_trips_per_s'],
        'ratio_to_pingpong_events_executor': rate / events['round_trips_per_s'],
        'cpu_per_sample_over_pingpong_cpu_per_round_trip': (
            cpu_total / events['cpu_us_per_round_trip']),
        'cpu_bound_samples_per_s': cpu_bound,
        'cpu_bound_ratio_to_pingpong': cpu_bound / single['round_trips_per_s'],
        'core_utilisation': rate / cpu_bound,
        **({} if pinned is None else {
            'pinned': pinned, 'placement': placement,
            'pinned_ratio_to_pingpong': pinned['samples_per_s'] / single['round_trips_per_s'],
            'pinned_ratio_to_pingpong_one_cpu': (
                pinned['samples_per_s'] / ceiling['pingpong_one_cpu']['round_trips_per_s']),
            'pinned_speed_up': pinned['samples_per_s'] / rate,
            'pinned_ratio_to_bare_loop_pinned': (
                pinned['samples_per_s'] / ceiling['bare_loop_pinned']['samples_per_s'])})}


def profile_summary(profile_dir: Path, top: int = 12) -> dict[str, list[dict[str, Any]]]:
    """The functions with most own time (and cumulative share) per profiled node."""
    out: dict[str, list[dict[str, Any]]] = {}
    for path in sorted(profile_dir.glob('*.prof')):
        stats = pstats.Stats(str(path))
        total = stats.total_tt  # type: ignore[attr-defined]
        rows = []
        entries = stats.stats  # type: ignore[attr-defined]
        for (file, line, func), (_, ncalls, tottime, cumtime, _) in sorted(
                entries.items(), key=lambda kv: -kv[1][2])[:top]:
            rows.append({'function': f'{Path(file).name}:{line}({func})', 'calls': ncalls,
                         'tottime_s': tottime, 'share': tottime / total if total else 0.0,
                         'cumtime_s': cumtime})
        out[path.stem] = rows
    return out


# -- realtime ----------------------------------------------------------------------------------
def realtime_figures(mcap: Path, period_ns: int, expected: int) -> dict[str, Any]:
    """Timing figures of a realtime recording (see the module docstring)."""
    from friction_control.recording.reader import read_messages
    msgs = read_messages(mcap, ('/encoder', '/force_command', '/plant/ground_truth'))

    def stamp(m: Any) -> int:
        return int(m.msg.header.stamp.sec) * 1_000_000_000 + int(m.msg.header.stamp.nanosec)

    enc = sorted(msgs['/encoder'], key=stamp)
    stamps = np.array([stamp(m) for m in enc], dtype=np.int64)
    published = np.array([m.publish_ns for m in enc], dtype=np.int64)
    received = np.array([m.log_ns for m in enc], dtype=np.int64)
    cmd = msgs['/force_command']
    cmd_stamp = np.array([stamp(m) for m in cmd], dtype=np.int64)
    cmd_pub = np.array([m.publish_ns for m in cmd], dtype=np.int64)
    cmd_recv = np.array([m.log_ns for m in cmd], dtype=np.int64)
    # Stamps are the schedule t0 + k Delta (the plant stamps t_k, not its wake-up); the DDS
    # source timestamp is when sample k really left the plant.
    lateness = published - stamps
    periods = np.diff(published)
    slots = (np.rint((stamps - stamps[0]) / period_ns).astype(np.int64) if stamps.size
             else np.zeros(1, dtype=np.int64))
    answered = set(cmd_stamp.tolist())
    sent_at = dict(zip(stamps.tolist(), published.tolist()))
    compute = np.array([p - sent_at[s] for s, p in zip(cmd_stamp.tolist(), cmd_pub.tolist())
                        if s in sent_at], dtype=np.int64)
    return {
        'samples_expected': expected,
        'samples_recorded': int(stamps.size),
        # A gap inside the recording is a lost sample; samples before the recorder matched
        # the plant are a start-up race, counted apart.
        'samples_missing_in_recording': int(slots[-1] + 1 - len(np.unique(slots))),
        'recording_started_late_by_samples': int(expected - (slots[-1] + 1)),
        'unanswered_samples': int(sum(1 for s in stamps.tolist() if s not in answered)),
        'departure_lateness_frac': _stats(lateness, 1.0 / period_ns),
        'period_frac': _stats(periods, 1.0 / period_ns),
        'period_error_frac': _stats(np.abs(periods - period_ns), 1.0 / period_ns),
        'misses_over_half_period': int(np.sum(lateness > period_ns // 2)),
        'encoder_transport_ms': _stats(received - published, 1e-6),
        'command_latency_ms': _stats(cmd_recv - cmd_stamp, 1e-6),
        'encoder_to_command_published_ms': _stats(compute, 1e-6),
    }


def setup_lines(log: str) -> list[str]:
    """What a node's real-time setup applied, from its log (:data:`SETUP_MESSAGE` lines)."""
    from friction_control.nodes.timing import SETUP_MESSAGE
    return [line.split(SETUP_MESSAGE, 1)[1] for line in log.splitlines()
            if SETUP_MESSAGE in line]


def bench_realtime(scenario_path: str, *, duration: float, domain_id: int, log_dir: Path,
                   overrides: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """A realtime run with recording; timing, losses, CPU and RSS per node.

    :param overrides: more parameters per node (the real-time setup of
        :data:`REALTIME_SETUPS`); what the plant and the controller then logged they applied
        is in ``applied``."""
    from friction_control.commands.rigs.pipeline import Rig, proc_stats
    from friction_control.sim.metrics import compute_metrics
    from friction_control.recording.reader import read_recording
    rig = Rig(scenario_path, mode='realtime', duration=duration, domain_id=domain_id,
              log_dir=log_dir, collect=False)
    out = log_dir / 'realtime.mcap'
    if out.exists():  # the bench's own output of an earlier run (--log-dir given again)
        out.unlink()
    rig.standard(record=out)
    for name, values in (overrides or {}).items():
        rig.specs[name].overrides.update(values)
    with rig:
        rig.start()
        if not rig.wait_stepping(120.0):
            raise RuntimeError(f'realtime plant never started; logs in {log_dir}')
        started = time.monotonic()
        before = {n: proc_stats(rig.pid(n)) for n in NODES}
        if not rig.wait_done(60.0 + 3.0 * duration):
            raise RuntimeError(f'realtime run did not finish; logs in {log_dir}')
        wall = time.monotonic() - started
        after = {n: proc_stats(rig.pid(n)) for n in NODES}
        codes = rig.stop()
    period_ns = int(round(rig.scenario.sample_period * 1e9))
    figures = realtime_figures(out, period_ns, rig.samples + 1)
    figures['wakeup_lateness_frac'] = plant_wakeups(rig.log('plant'))
    figures['duration_s'] = duration
    figures['sample_period_s'] = rig.scenario.sample_period
    figures['applied'] = {n: setup_lines(rig.log(n)) for n in ('plant', 'controller')}
    figures['cpu_percent_of_one_core'] = {
        n: 100.0 * (after[n]['cpu_s'] - before[n]['cpu_s']) / wall for n in NODES}
    figures['rss_mb'] = {n: after[n]['rss_mb'] for n in NODES}
    figures['exit_codes'] = codes
    try:
        recording = read_recording(out, rig.scenario.sample_period)
        metrics = compute_metrics(recording.columns)
        figures['rms_tracking_error_m'] = metrics['rms_tracking_error_m']
    except Exception as exc:  # the figures above stand without it
        figures['rms_tracking_error_m'] = None
        figures['tracking_note'] = str(exc)
    return figures


PLANT_PRIORITY = 80
"""SCHED_FIFO priority of the plant's sampler thread in the real-time rows."""
CONTROLLER_PRIORITY = 70
"""SCHED_FIFO priority of the controller's executor thread in the real-time rows: below the
sampler's, so that on a shared CPU the sample goes out first."""
SPIN_FRACTION = 0.05
"""``wakeup_spin_s`` of the FIFO + spin row, as a fraction of the sample period (0.5 ms at
100 Hz): the sampler polls for the last 5 % of each period, 5 % of a core."""
SPIN_OF_PERIOD = 'wakeup_spin_s as a fraction of sample_period_s'
"""Key of :data:`REALTIME_SETUPS` that :func:`setup_overrides` turns into ``wakeup_spin_s``."""
REALTIME_SETUPS: tuple[tuple[str, dict[str, dict[str, Any]]], ...] = (
    ('default', {}),
    ('FIFO', {'plant': {'realtime_priority': PLANT_PRIORITY},
              'controller': {'realtime_priority': CONTROLLER_PRIORITY}}),
    ('FIFO + mlock', {'plant': {'realtime_priority': PLANT_PRIORITY, 'lock_memory': True},
                      'controller': {'realtime_priority': CONTROLLER_PRIORITY,
                                     'lock_memory': True}}),
    ('FIFO + spin', {'plant': {'realtime_priority': PLANT_PRIORITY,
                               SPIN_OF_PERIOD: SPIN_FRACTION},
                     'controller': {'realtime_priority': CONTROLLER_PRIORITY}}))
"""The realtime runs ``bench`` puts side by side: normal scheduling; the plant's sampler (and
its executor thread one below) and the controller's executor thread under SCHED_FIFO; the same
with both processes' memory locked (``realtime_priority``, ``lock_memory``:
:mod:`friction_control.nodes.timing`); SCHED_FIFO with the sampler polling the last
:data:`SPIN_FRACTION` of each period (``wakeup_spin_s``, scaled to the scenario's period)."""
REFUSAL = re.compile(r'^error: ((?:realtime_priority|lock_memory)\b.*)$', re.MULTILINE)
"""A node's reason for refusing its real-time setup, in the error the rig reports."""


def bench_realtime_setups(scenario_path: str, *, duration: float, domain_id: int,
                          log_dir: Path, run: Callable[..., dict[str, Any]] | None = None
                          ) -> list[dict[str, Any]]:
    """The same realtime run under each of :data:`REALTIME_SETUPS`, one after the other: per
    setup its name and the :func:`bench_realtime` figures, or, where the OS refused the setup
    (the node did not start and said why), ``refused`` with the node's reason.

    :param run: the runner (default :func:`bench_realtime`; a test may stand in for it).
    :raises RuntimeError: for any other failure of a run.
    """
    run = run or bench_realtime
    rows: list[dict[str, Any]] = []
    for index, (name, overrides) in enumerate(REALTIME_SETUPS):
        try:
            figures = run(scenario_path, duration=duration, domain_id=domain_id,
                          log_dir=log_dir / f'setup_{index}',
                          overrides=setup_overrides(overrides, scenario_path))
        except RuntimeError as exc:
            refusal = REFUSAL.search(str(exc))
            if not overrides or refusal is None:
                raise
            rows.append({'setup': name, 'refused': refusal.group(1)})
            continue
        rows.append({'setup': name, **figures})
    return rows


def setup_overrides(overrides: dict[str, dict[str, Any]], scenario_path: str
                    ) -> dict[str, dict[str, Any]]:
    """A setup's node parameters, with :data:`SPIN_OF_PERIOD` made ``wakeup_spin_s`` at the
    scenario's sample period."""
    out = {node: dict(values) for node, values in overrides.items()}
    spinning = [values for values in out.values() if SPIN_OF_PERIOD in values]
    if spinning:
        from friction_control.sim.scenario import Scenario
        period = Scenario.from_file(scenario_path).sample_period
        for values in spinning:
            values['wakeup_spin_s'] = values.pop(SPIN_OF_PERIOD) * period
    return out


REALTIME_GOAL = {'p99': 0.03, 'misses': 0}
"""Issue 18's goal for the real-time setup: p99 wake-up lateness under 3 % of Delta, no miss."""


def setup_summary(row: dict[str, Any]) -> dict[str, Any]:
    """The figures of one :func:`bench_realtime_setups` row that its table line shows: what was
    applied, wake-up lateness (fractions of Delta), misses, command latency (ms), and whether
    :data:`REALTIME_GOAL` held; or the refusal."""
    if 'refused' in row:
        return {'setup': row['setup'], 'refused': row['refused']}
    w = row['wakeup_lateness_frac']
    latency = row['command_latency_ms']
    return {'setup': row['setup'], 'applied': row['applied'],
            'sample_period_s': row['sample_period_s'],
            'wakeup_lateness_frac': {k: w.get(k) for k in ('mean', 'p99', 'max')},
            'wakeups': w.get('count'), 'misses': w.get('misses'),
            'command_latency_ms': {k: latency.get(k) for k in ('p50', 'p99')},
            'samples_lost': row['samples_missing_in_recording'],
            'goal_met': bool(w) and w['p99'] < REALTIME_GOAL['p99']
            and w['misses'] <= REALTIME_GOAL['misses']}


# -- sweep -------------------------------------------------------------------------------------
SWEEP_WORKERS = (1, 2)
SWEEP_ROUNDS = 3
"""Full bench: serial loop, 1 and 2 workers, serial loop again, this many times; the round
with the median parallel efficiency is reported (as the lockstep rounds, for the drift)."""


MAIN_JOB_SCENARIO = 'config/paper_fig3_full_state.yaml'
"""The README's main job: ``run`` of this scenario with ``--out`` (60 s of the paper's Fig. 3)."""


def bench_main_job(log_dir: Path, *, scenario_path: str | None = None,
                   duration: float | None = None) -> dict[str, Any]:
    """What the user feels: the README's main job (``run ... --out``, every node its own
    process, recorded) timed from the command's start to its exit, against ``simulate`` of
    the same scenario in this process, and whether its metrics equal simulate's exactly
    (lockstep reproduces simulate bit for bit; any float that differs is listed)."""
    from friction_control.sim.metrics import compute_metrics
    from friction_control.sim.scenario import Scenario
    from friction_control.sim.simulation import simulate
    path = str(Path(__file__).resolve().parents[2] / MAIN_JOB_SCENARIO
               if scenario_path is None else scenario_path)
    log_dir.mkdir(parents=True, exist_ok=True)
    extra = [] if duration is None else ['--duration', str(duration)]
    started = time.perf_counter()
    proc = subprocess.run([sys.executable, '-m', 'friction_control', 'run', path, '--json',
                           '--out', str(log_dir / 'main_job.mcap'), '--log-dir',
                           str(log_dir / 'logs'), *extra], capture_output=True, text=True,
                          timeout=1800)
    run_wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise RuntimeError(f'the main job failed ({proc.returncode}): {proc.stderr[-2000:]}')
    metrics = json.loads(proc.stdout)
    scenario = Scenario.from_file(path)
    started = time.perf_counter()
    offline = compute_metrics(simulate(scenario, duration))
    simulate_wall = time.perf_counter() - started
    differ = sorted(k for k, v in offline.items()
                    if isinstance(v, float) and metrics.get(k) != v)
    span = scenario.duration if duration is None else duration
    return {'scenario': path, 'duration_s': span, 'run_wall_s': run_wall,
            'run_realtime_factor': span / run_wall, 'simulate_wall_s': simulate_wall,
            'run_over_simulate': run_wall / simulate_wall,
            'equal_to_simulate': not differ, 'differing_metrics': differ}


def run_points(tasks: list[Any]) -> tuple[float, float]:
    """Run points one after the other (a worker of the plain parallel baseline); its wall and
    CPU seconds."""
    from friction_control.sim.study import run_point
    started, cpu = time.perf_counter(), time.process_time()
    for task in tasks:
        run_point(task)
    return time.perf_counter() - started, time.process_time() - cpu


def plain_parallel(tasks: list[Any], processes: int) -> dict[str, Any]:
    """The points split over ``processes`` plain processes (multiprocessing, no Dask): what
    this machine's cores give in parallel at all, with nothing between the points."""
    import multiprocessing
    with multiprocessing.get_context('spawn').Pool(processes) as pool:
        pool.map(run_points, [tasks[:1]] * processes)  # imports and first point: not timed
        started = time.perf_counter()
        parts = pool.map(run_points, [tasks[i::processes] for i in range(processes)])
        wall = time.perf_counter() - started
    return {'wall_s': wall, 'points_per_s': len(tasks) / wall,
            'cpu_s_per_point': sum(cpu for _, cpu in parts) / len(tasks)}


def sweep_round(study: Any, log_dir: Path) -> dict[str, Any]:
    """One round of :func:`bench_sweep`: the serial loop, ``sweep`` on a local cluster of 1 and
    of 2 workers, the same points on 2 plain processes, the serial loop again; rates against
    the two loops' mean."""
    from friction_control.commands.sweep import run_sweep
    from friction_control.sim.study import code_version, run_point
    code = code_version()
    tasks = [study.task(p, code) for p in study.points()]
    count = len(tasks)

    def serial_loop() -> dict[str, Any]:
        started, cpu = time.perf_counter(), time.process_time()
        rows = [run_point(t) for t in tasks]
        wall, cpu = time.perf_counter() - started, time.process_time() - cpu
        if any(r['status'] != 'ok' for r in rows):
            raise RuntimeError(f'sweep bench: a point failed: {rows}')
        own = sum(r['wall_time_s'] for r in rows)
        return {'wall_s': wall, 'points_per_s': count / wall, 'cpu_s_per_point': cpu / count,
                'simulate_s_per_point': own / count, 'overhead_frac': (wall - own) / own}

    out: dict[str, Any] = {'load_average': os.getloadavg()[0], 'serial': [serial_loop()]}
    for workers in SWEEP_WORKERS:
        target = log_dir / f'workers_{workers}'
        if (target / 'points.jsonl').exists():  # the journal of the round before
            (target / 'points.jsonl').unlink()
        outcome = run_sweep(study, target, workers=workers, progress=False,
                            log=lambda _: None)
        if not outcome.complete or outcome.count('ok') != count:
            raise RuntimeError(f'sweep bench: {workers} workers computed '
                               f'{outcome.count("ok")} of {count} points')
        own = sum(r['wall_time_s'] for r in outcome.rows)
        out[f'workers_{workers}'] = {
            'points_per_s': count / outcome.compute_s, 'compute_s': outcome.compute_s,
            'startup_s': outcome.wall_s - outcome.compute_s,
            'simulate_s_per_point': own / count,
            # the workers' time per point beyond simulate, against simulate's own time
            'overhead_frac': (workers * outcome.compute_s - own) / own,
            'cpu_s_per_point': (outcome.cpu_s / count if outcome.cpu_s is not None
                                else float('nan'))}
    out['plain_2'] = plain_parallel(tasks, 2)
    out['serial'].append(serial_loop())
    serial = sum(s['points_per_s'] for s in out['serial']) / len(out['serial'])
    out['serial_points_per_s'] = serial
    serial_cpu = sum(s['cpu_s_per_point'] for s in out['serial']) / len(out['serial'])
    for workers in SWEEP_WORKERS:
        run = out[f'workers_{workers}']
        run['speed_up'] = run['points_per_s'] / serial
        run['parallel_efficiency'] = run['points_per_s'] / (workers * serial)
        # CPU (driver, scheduler, workers) per point beyond the serial loop's: what Dask costs,
        # whatever else the machine runs; on idle cores the efficiency is about 1 / (1 + it)
        run['cpu_overhead_frac'] = run['cpu_s_per_point'] / serial_cpu - 1.0
    plain = out['plain_2']
    plain['parallel_efficiency'] = plain['points_per_s'] / (2 * serial)
    plain['cpu_overhead_frac'] = plain['cpu_s_per_point'] / serial_cpu - 1.0
    out['workers_2']['ratio_to_plain_2'] = out['workers_2']['points_per_s'] / plain['points_per_s']
    return out


def bench_sweep(scenario_path: str, *, quick: bool, log_dir: Path) -> dict[str, Any]:
    """Points/s of one small study on a local Dask cluster of 1 and of 2 workers against a
    plain serial loop of :func:`~friction_control.sim.study.run_point` in the same run
    (:func:`sweep_round`, :data:`SWEEP_ROUNDS` times). The points are alike (the friction
    level varies a little): 256 of 30 s, about 9 s of simulate, so that the cluster's fixed
    latency (the first batch out and the last one back) weighs little against the per-point
    cost the goal is about (quick: 8 of 10 s, one round)."""
    from friction_control.sim.study import Study
    count, duration = (8, 10.0) if quick else (256, 30.0)
    study = Study.from_dict({
        'name': 'bench_sweep', 'scenario': str(Path(scenario_path).resolve()),
        'set': {'shared.duration_s': duration},
        'axes': [{'parameter': 'shared.friction.beta1_n',
                  'grid': {'start': 0.9, 'stop': 1.1, 'num': count}}],
        'metrics': ['rms_tracking_error_m', 'wall_time_s']}, source='bench')
    rounds = [sweep_round(study, log_dir) for _ in range(1 if quick else SWEEP_ROUNDS)]
    ranked = sorted(rounds, key=lambda r: r['workers_2']['parallel_efficiency'])
    out = dict(ranked[len(ranked) // 2], points=count, duration_s=duration)
    out['rounds'] = [{'load_average': r['load_average'],
                      'serial_points_per_s': r['serial_points_per_s'],
                      **{f'{k}_{w}': r[f'workers_{w}'][k] for w in SWEEP_WORKERS
                         for k in ('parallel_efficiency', 'overhead_frac',
                                   'cpu_overhead_frac')},
                      'plain_2_parallel_efficiency': r['plain_2']['parallel_efficiency'],
                      'ratio_to_plain_2': r['workers_2']['ratio_to_plain_2']}
                     for r in rounds]
    return out


# -- command -----------------------------------------------------------------------------------
def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--quick', action='store_true',
                        help='short runs (lockstep 10 s, realtime 10 s per setup, ceilings '
                        '1000 round trips) instead of 60 s each')
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')
    parser.add_argument('--scenario', default=DEFAULT_SCENARIO)
    parser.add_argument('--only', choices=('offline', 'lockstep', 'realtime', 'sweep',
                                           'main_job'),
                        action='append',
                        help='run only these parts (repeatable)')
    parser.add_argument('--profile', metavar='DIR', default=None,
                        help='cProfile the lockstep plant, controller and reference into DIR')
    parser.add_argument('--log-dir', default=None, help='node logs and recordings')


def run(args: argparse.Namespace) -> dict[str, Any]:
    parts = set(args.only or ('offline', 'lockstep', 'realtime', 'sweep', 'main_job'))
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix='friction_control_bench_'))
    # Held until this returns, so no run or test session on this host shares it.
    from friction_control.commands.domains import BENCH_DOMAINS, domain_for_run
    domain, _claim = domain_for_run(BENCH_DOMAINS)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    duration = 10.0 if args.quick else 60.0
    result: dict[str, Any] = {'machine': machine(), 'scenario': args.scenario,
                              'quick': bool(args.quick), 'log_dir': str(log_dir)}
    if 'offline' in parts:
        result['offline'] = bench_offline(args.scenario, quick=args.quick)
    if 'lockstep' in parts:
        rounds = [lockstep_round(args.scenario, quick=args.quick, duration=duration,
                                 domain_id=domain, log_dir=log_dir / f'lockstep_{i}')
                  for i in range(1 if args.quick else LOCKSTEP_ROUNDS)]
        by_ratio = sorted(rounds, key=lambda r: r['ratio_to_pingpong'])
        result['lockstep'] = dict(by_ratio[len(by_ratio) // 2])
        result['lockstep']['rounds'] = [
            {k: r[k] for k in ('ratio_to_pingpong', 'ratio_to_pingpong_events_executor',
                               'cpu_bound_ratio_to_pingpong', 'core_utilisation',
                               'pinned_ratio_to_pingpong', 'pinned_ratio_to_pingpong_one_cpu',
                               'pinned_speed_up', 'ratio_to_bare_loop',
                               'bare_loop_ratio_to_pingpong',
                               'pinned_ratio_to_bare_loop_pinned') if k in r}
            | {'samples_per_s': r['pipeline']['samples_per_s'],
               'pingpong_round_trips_per_s': r['ceiling']['pingpong']['round_trips_per_s'],
               'pingpong_events_round_trips_per_s': (
                   r['ceiling']['pingpong_events_executor']['round_trips_per_s'])}
            for r in rounds]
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
    return result


def _f(value: Any, fmt: str = '.3g') -> str:
    return format(value, fmt) if isinstance(value, (int, float)) else str(value)


def _per_node(pipeline: dict[str, Any]) -> str:
    """``plant 443, controller 445, ...``: a pipeline run's CPU us per sample by node."""
    return ', '.join(f'{n} {_f(v, ".0f")}' for n, v in pipeline['cpu_us_per_sample'].items())


FIFO_APPLIED = re.compile(r'SCHED_FIFO priority (\d+) for (?:the (sampler) thread|thread \d+'
                          r'(?: \(the (executor) thread)?)')
"""A thread put under SCHED_FIFO in a :func:`setup_lines` line: priority and which thread."""


def applied_short(lines: list[str]) -> str:
    """A node's :func:`setup_lines` in brief: ``sampler FIFO 80, executor FIFO 79, mlock
    911 MB`` ('' for none)."""
    text = ' '.join(lines)
    parts = [f'{m.group(2) or m.group(3) or "thread"} FIFO {m.group(1)}'
             for m in FIFO_APPLIED.finditer(text)]
    parts += [f'mlock {m.group(1)} MB' for m in re.finditer(r'VmLck (\d+) MB', text)]
    from friction_control.nodes.plant_node import SPIN_APPLIED
    parts += [f'spin {m.group(1)} ms'
              for m in re.finditer(re.escape(SPIN_APPLIED) + r'([\d.e-]+) ms', text)]
    return ', '.join(parts)


def setup_line(row: dict[str, Any]) -> str:
    """One table line of a :func:`setup_summary`: the refusal, or the figures and the goal."""
    name = row['setup']
    if 'refused' in row:
        return f'| realtime setup: {name} | refused by the OS: {row["refused"]} | | |'
    w, lat = row['wakeup_lateness_frac'], row['command_latency_ms']
    applied = '; '.join(f'{node} {short}' for node, lines in row['applied'].items()
                        if (short := applied_short(lines))) or 'no real-time setup'
    goal = (f'goal p99 < {REALTIME_GOAL["p99"]:g}, {REALTIME_GOAL["misses"]} misses: '
            + ('met' if row['goal_met'] else 'not met'))
    return (f'| realtime setup: {name} (Delta = {_f(1e3 * row["sample_period_s"])} ms; '
            f'{applied}) | wake-up lateness mean {_f(w["mean"])}, p99 {_f(w["p99"])}, max '
            f'{_f(w["max"])}; {row["misses"]} miss{"" if row["misses"] == 1 else "es"} in '
            f'{row["wakeups"]} | command latency '
            f'p50 {_f(lat["p50"])} ms, p99 {_f(lat["p99"])} ms; {row["samples_lost"]} samples '
            f'lost | {goal} |')


def table(result: dict[str, Any]) -> str:
    """The figures as a Markdown table (what goes into the README)."""
    m = result['machine']
    lines = [f'Machine: {m["nproc"]} x {m["cpu_model"]}, Python {m["python"]}, kernel '
             f'{m["kernel"]}; scenario {result["scenario"]}'
             f'{" (quick)" if result["quick"] else ""}.', '',
             '| figure | value | baseline (same run) | ratio |', '|---|---|---|---|']
    off = result.get('offline')
    if off:
        lines.append(f'| offline steps/s (1x = {off["1x"]["duration_s"]:g} s) | '
                     f'{_f(off["1x"]["steps_per_s"], ".0f")} | realtime needs 100 | '
                     f'{_f(off["realtime_factor_1x"], ".0f")}x realtime |')
        lines.append(f'| offline cost 10x duration | {_f(off["10x"]["wall_s"])} s | '
                     f'{_f(off["1x"]["wall_s"])} s | {_f(off["cost_growth_10x"])} |')
        for run in off.get('methods', []):
            for level in OFFLINE_LEVELS:
                fig = run[level]
                lines.append(
                    f'| offline {level.replace("_", " ")} steps/s, {Path(run["scenario"]).name}'
                    f' ({run["integrator"].replace("_", " ")}) | '
                    f'{_f(fig["fast_steps_per_s"], ".0f")} | general '
                    f'{_f(fig["general_steps_per_s"], ".0f")} | {_f(fig["speedup"], ".2f")}x |')
            comp = run.get('compiled')
            if comp:
                lines.append(
                    f'| offline simulate steps/s, {Path(run["scenario"]).name}, compiled '
                    f'(`--engine compiled`; first call {_f(comp["compile_s"], ".1f")} s'
                    f'{", compiling" if comp["compile_s"] > 0.5 else ", compiled already"}) | '
                    f'{_f(comp["steps_per_s"], ".0f")} | general '
                    f'{_f(run["simulate"]["general_steps_per_s"], ".0f")}, fast '
                    f'{_f(run["simulate"]["fast_steps_per_s"], ".0f")} | '
                    f'{_f(comp["speedup_over_general"], ".1f")}x, '
                    f'{_f(comp["speedup_over_fast"], ".1f")}x; columns '
                    + ('equal to general bit for bit |' if comp['equal_to_general']
                       else 'DIFFER from general |'))
    job = result.get('main_job')
    if job:
        lines.append(f'| main job (`run {MAIN_JOB_SCENARIO} --out ...`, '
                     f'{job["duration_s"]:g} s), command start to exit | '
                     f'{_f(job["run_wall_s"])} s wall, {_f(job["run_realtime_factor"], ".2f")}x '
                     f'faster than real time | simulate {_f(job["simulate_wall_s"])} s | '
                     f'{_f(job["run_over_simulate"], ".2f")}x; metrics '
                     + ('equal to those of simulate |' if job['equal_to_simulate'] else
                        f'differ: {", ".join(job["differing_metrics"])} |'))
    ls = result.get('lockstep')
    if ls:
        from friction_control.nodes.plant_node import WARMED_UP_AFTER
        c = ls['ceiling']
        pl = ls['pipeline']
        lines.append(f'| lockstep samples/s (4 processes incl. recorder; after sample '
                     f'{WARMED_UP_AFTER}, as the baselines; from sample 0: '
                     f'{_f(pl.get("samples_per_s_from_sample_0"), ".0f")}) | '
                     f'{_f(pl["samples_per_s"], ".0f")} | ping-pong '
                     f'{_f(c["pingpong"]["round_trips_per_s"], ".0f")} RT/s | '
                     f'{_f(ls["ratio_to_pingpong"], ".2f")} |')
        lines.append(f'| same, against the ping-pong under the EventsExecutor | '
                     f'{_f(pl["samples_per_s"], ".0f")} | '
                     f'{_f(c["pingpong_events_executor"]["round_trips_per_s"], ".0f")} RT/s | '
                     f'{_f(ls["ratio_to_pingpong_events_executor"], ".2f")} |')
        bare = c['bare_loop']
        lines.append(f'| bare loop: the same traffic without the nodes (4 processes, 6 '
                     f'messages and 11 deliveries per sample, no logic) | '
                     f'{_f(bare["samples_per_s"], ".0f")} samples/s | ping-pong '
                     f'{_f(c["pingpong"]["round_trips_per_s"], ".0f")} RT/s | '
                     f'{_f(ls["bare_loop_ratio_to_pingpong"], ".2f")} |')
        lines.append(f'| lockstep samples/s against the bare loop | '
                     f'{_f(pl["samples_per_s"], ".0f")} | bare loop '
                     f'{_f(bare["samples_per_s"], ".0f")} samples/s, '
                     f'{_f(bare.get("cpu_us_per_sample_total"), ".0f")} us CPU per sample | '
                     f'{_f(ls["ratio_to_bare_loop"], ".2f")} |')
        lines.append(f'| CPU per lockstep sample (us): {_per_node(pl)} | '
                     f'{_f(pl["cpu_us_per_sample_total"], ".0f")} | ping-pong '
                     f'{_f(c["pingpong_events_executor"]["cpu_us_per_round_trip"], ".0f")} '
                     f'us/RT (EventsExecutor), '
                     f'{_f(c["pingpong"]["cpu_us_per_round_trip"], ".0f")} (single) | '
                     f'{_f(ls["cpu_per_sample_over_pingpong_cpu_per_round_trip"], ".2f")} |')
        lines.append(f'| rate the cores allow (nproc / CPU per sample) | '
                     f'{_f(ls["cpu_bound_samples_per_s"], ".0f")} samples/s | ping-pong | '
                     f'{_f(ls["cpu_bound_ratio_to_pingpong"], ".2f")}; cores '
                     f'{_f(100 * ls["core_utilisation"], ".0f")} % busy |')
        pin = ls.get('pinned')
        if pin:
            cpus = ls['placement']
            lines.append(f'| lockstep samples/s pinned (`run --pin`: plant, controller, '
                         f'reference on CPU {cpus["plant"]}, recorder on {cpus["recorder"]}) | '
                         f'{_f(pin["samples_per_s"], ".0f")} | ping-pong '
                         f'{_f(c["pingpong"]["round_trips_per_s"], ".0f")} RT/s | '
                         f'{_f(ls["pinned_ratio_to_pingpong"], ".2f")} '
                         f'({_f(ls["pinned_speed_up"], ".2f")}x unpinned) |')
            lines.append(f'| same, against the ping-pong pinned to one CPU as the loop is | '
                         f'{_f(pin["samples_per_s"], ".0f")} | '
                         f'{_f(c["pingpong_one_cpu"]["round_trips_per_s"], ".0f")} RT/s, '
                         f'{_f(c["pingpong_one_cpu"]["cpu_us_per_round_trip"], ".0f")} us/RT '
                         f'| {_f(ls["pinned_ratio_to_pingpong_one_cpu"], ".2f")} |')
            bare_pin = c['bare_loop_pinned']
            lines.append(f'| same, against the bare loop pinned as the pipeline is | '
                         f'{_f(pin["samples_per_s"], ".0f")} | '
                         f'{_f(bare_pin["samples_per_s"], ".0f")} samples/s, '
                         f'{_f(bare_pin.get("cpu_us_per_sample_total"), ".0f")} us CPU per '
                         f'sample | {_f(ls["pinned_ratio_to_bare_loop_pinned"], ".2f")} |')
            total, unpinned = pin['cpu_us_per_sample_total'], pl['cpu_us_per_sample_total']
            lines.append(f'| CPU per lockstep sample pinned (us): {_per_node(pin)} | '
                         f'{_f(total, ".0f")} '
                         f'| unpinned {_f(unpinned, ".0f")} | {_f(total / unpinned, ".2f")} |')
        if len(ls.get('rounds', ())) > 1:
            lines.append('| ratio to ping-pong in each interleaved round (median shown above) | '
                         + ', '.join(_f(r['ratio_to_pingpong'], '.2f') for r in ls['rounds'])
                         + ' | EventsExecutor ping-pong: ' + ', '.join(
                             _f(r['ratio_to_pingpong_events_executor'], '.2f')
                             for r in ls['rounds']) + ' | |')
            if all('pinned_ratio_to_pingpong' in r for r in ls['rounds']):
                lines.append('| pinned: ratio to ping-pong in each round | ' + ', '.join(
                    _f(r['pinned_ratio_to_pingpong'], '.2f') for r in ls['rounds'])
                    + ' | one-CPU ping-pong: ' + ', '.join(
                        _f(r['pinned_ratio_to_pingpong_one_cpu'], '.2f') for r in ls['rounds'])
                    + ' | |')
            lines.append('| against the bare loop in each round (unpinned; pinned) | '
                         + ', '.join(_f(r['ratio_to_bare_loop'], '.2f') for r in ls['rounds'])
                         + '; ' + ', '.join(_f(r.get('pinned_ratio_to_bare_loop_pinned'), '.2f')
                                            for r in ls['rounds'])
                         + ' | bare loop / ping-pong: ' + ', '.join(
                             _f(r['bare_loop_ratio_to_pingpong'], '.2f') for r in ls['rounds'])
                         + ' | |')
    rt = result.get('realtime')
    if rt:
        w = rt['wakeup_lateness_frac']
        d = rt['departure_lateness_frac']
        p = rt['period_error_frac']
        lat = rt['command_latency_ms']
        if w:
            lines.append(f'| realtime sampler wake-up lateness vs t0 + k Delta (fraction of '
                         f'Delta, as rttest) | mean {_f(w["mean"])}, p99 {_f(w["p99"])}, max '
                         f'{_f(w["max"])}, std {_f(w["std"])} | pendulum_control bar: mean '
                         f'< 0.03 | min {_f(w["min"])}; {w["misses"]} misses (> Delta/2) |')
        lines.append(f'| sample departure lateness (DDS source timestamp vs t0 + k Delta) | '
                     f'mean {_f(d["mean"])}, p99 {_f(d["p99"])}, max {_f(d["max"])}, std '
                     f'{_f(d["std"])} | wake-up + integration + serialisation | min '
                     f'{_f(d["min"])}; {rt["misses_over_half_period"]} misses |')
        lines.append(f'| realtime period error (fraction of Delta) | mean {_f(p["mean"])}, '
                     f'p99 {_f(p["p99"])}, max {_f(p["max"])} | {rt["samples_expected"]} '
                     f'samples | |')
        delta_ms = 1e3 * rt.get('sample_period_s', 0.01)
        lines.append(f'| command latency, stamp to plant (ms) | p50 {_f(lat.get("p50"))}, '
                     f'p99 {_f(lat.get("p99"))}, max {_f(lat.get("max"))} | Delta = '
                     f'{_f(delta_ms)} ms | {_f(lat.get("p50", 0) / delta_ms, ".2f")} |')
        lines.append(f'| samples lost (recorded / expected; unanswered) | '
                     f'{rt["samples_recorded"]} / {rt["samples_expected"]}; '
                     f'{rt["unanswered_samples"]} | gaps inside the recording: '
                     f'{rt["samples_missing_in_recording"]} | |')
        cpu = ', '.join(f'{n} {_f(v, ".0f")}%' for n, v in rt['cpu_percent_of_one_core'].items())
        rss = ', '.join(f'{n} {_f(v, ".0f")}' for n, v in rt['rss_mb'].items())
        lines.append(f'| CPU per node (% of one core) | {cpu} | | |')
        lines.append(f'| RSS per node (MB) | {rss} | | |')
        lines.append(f'| realtime RMS tracking error (m) | {_f(rt.get("rms_tracking_error_m"))} '
                     f'| | |')
    for row in result.get('realtime_setups', ()):
        lines.append(setup_line(row))
    sw = result.get('sweep')
    if sw:
        runs = ', '.join(_f(s['points_per_s'], '.3g') for s in sw['serial'])
        one, two = sw['workers_1'], sw['workers_2']
        lines.append(f'| sweep points/s, plain serial loop ({sw["points"]} points of '
                     f'{sw["duration_s"]:g} s, simulate {_f(1e3 * one["simulate_s_per_point"])}'
                     f' ms each; load average {_f(sw["load_average"], ".2f")}) | '
                     f'{_f(sw["serial_points_per_s"])} | before and after: {runs} | |')
        lines.append(f'| sweep points/s, local Dask cluster, 1 worker | '
                     f'{_f(one["points_per_s"])} | serial loop | {_f(one["speed_up"], ".2f")}; '
                     f'overhead {_f(100 * one["overhead_frac"], ".1f")} % of simulate per '
                     f'point, CPU {_f(100 * one["cpu_overhead_frac"], ".1f")} % |')
        lines.append(f'| sweep points/s, local Dask cluster, 2 workers | '
                     f'{_f(two["points_per_s"])} | 2 x serial loop | efficiency '
                     f'{_f(two["parallel_efficiency"], ".2f")}; overhead '
                     f'{_f(100 * two["overhead_frac"], ".1f")} %, CPU '
                     f'{_f(100 * two["cpu_overhead_frac"], ".1f")} % |')
        plain = sw['plain_2']
        lines.append(f'| same points on 2 plain processes (multiprocessing, no Dask): what the '
                     f'cores give | {_f(plain["points_per_s"])} | 2 x serial loop | efficiency '
                     f'{_f(plain["parallel_efficiency"], ".2f")}; CPU '
                     f'{_f(100 * plain["cpu_overhead_frac"], ".1f")} %; Dask 2 workers / '
                     f'this: {_f(two["ratio_to_plain_2"], ".2f")} |')
        lines.append(f'| local cluster start-up (s), 1 and 2 workers | '
                     f'{_f(one["startup_s"])}, {_f(two["startup_s"])} | not in the rates | |')
        if len(sw.get('rounds', ())) > 1:
            rounds = sw['rounds']

            def each(key: str, scale: float = 1.0, fmt: str = '.2f', unit: str = '') -> str:
                return ', '.join(f'{_f(scale * r[key], fmt)}{unit}' for r in rounds)

            lines.append(f'| sweep rounds (median shown): efficiency with 2 workers; 2 plain '
                         f'processes | {each("parallel_efficiency_2")}; '
                         f'{each("plain_2_parallel_efficiency")} | overhead with 1 worker: '
                         f'{each("overhead_frac_1", 100, ".1f", " %")}; CPU overhead with 2: '
                         f'{each("cpu_overhead_frac_2", 100, ".1f", " %")} | load average: '
                         f'{each("load_average")} |')
    prof = result.get('profile')
    if prof:
        lines.append('')
        for node, rows in prof.items():
            lines.append(f'Profile {node} (own time): ' + '; '.join(
                f'{r["function"]} {100 * r["share"]:.0f}%' for r in rows[:6]))
    return '\n'.join(lines)


def execute(args: argparse.Namespace) -> int:
    try:
        result = run(args)
    except (RuntimeError, OSError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result, indent=2, default=str))
    else:
        print(table(result))
    return 0
