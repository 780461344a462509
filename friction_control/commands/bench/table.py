"""``bench``'s figures as one Markdown table (what goes into docs/benchmarks.md): a header with
the machine, then the rows of each part that ran, each part's rows made by a function of its
own."""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from friction_control.commands.bench.main_job import MAIN_JOB_SCENARIO
from friction_control.commands.bench.realtime import REALTIME_GOAL
from friction_control.sim.speed import OFFLINE_LEVELS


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


def offline_rows(off: dict[str, Any]) -> list[str]:
    """The offline rows: steps/s, cost growth, each plant method and the compiled loop."""
    lines: list[str] = []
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
    return lines


def main_job_rows(job: dict[str, Any]) -> list[str]:
    """The main job's row: ``run ... --out`` against ``simulate``."""
    lines: list[str] = []
    lines.append(f'| main job (`run {MAIN_JOB_SCENARIO} --out ...`, '
                 f'{job["duration_s"]:g} s), command start to exit | '
                 f'{_f(job["run_wall_s"])} s wall, {_f(job["run_realtime_factor"], ".2f")}x '
                 f'faster than real time | simulate {_f(job["simulate_wall_s"])} s | '
                 f'{_f(job["run_over_simulate"], ".2f")}x; metrics '
                 + ('equal to those of simulate |' if job['equal_to_simulate'] else
                    f'differ: {", ".join(job["differing_metrics"])} |'))
    return lines


def lockstep_rows(ls: dict[str, Any]) -> list[str]:
    """The lockstep rows: the pipeline against the ping-pong and the bare loop, unpinned
    and pinned, CPU per sample, and every round when there were several."""
    lines: list[str] = []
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
    return lines


def realtime_rows(rt: dict[str, Any]) -> list[str]:
    """The realtime rows: wake-ups, departures, period, command latency, losses, CPU, RSS
    and tracking."""
    lines: list[str] = []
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
    return lines


def sweep_rows(sw: dict[str, Any]) -> list[str]:
    """The sweep rows: the serial loop, 1 and 2 local Dask workers, 2 external ones, 2 plain
    processes, warm-up and start-up and, when there were several, every round."""
    lines: list[str] = []
    runs = ', '.join(_f(s['points_per_s'], '.3g') for s in sw['serial'])
    one, two = sw['workers_1'], sw['workers_2']
    lines.append(f'| sweep points/s, plain serial loop ({sw["points"]} points of '
                 f'{sw["duration_s"]:g} s, engine {sw.get("engine", "?")}, simulate '
                 f'{_f(1e3 * one["simulate_s_per_point"])} ms each; load average '
                 f'{_f(sw["load_average"], ".2f")}) | '
                 f'{_f(sw["serial_points_per_s"])} | before and after: {runs} | |')

    def dask_row(label: str, run: dict[str, Any]) -> str:
        base = 'serial loop' if run['workers'] == 1 else f'{run["workers"]} x serial loop'
        return (f'| sweep points/s, {label} | {_f(run["points_per_s"])} | {base} | '
                f'efficiency {_f(run["parallel_efficiency"], ".2f")}, with the warm-up '
                f'{_f(run["efficiency_with_warm_up"], ".2f")}; overhead '
                f'{_f(100 * run["overhead_frac"], ".1f")} % of simulate per point, CPU '
                f'{_f(100 * run["cpu_overhead_frac"], ".1f")} % |')
    lines.append(dask_row('local Dask cluster, 1 worker', one))
    lines.append(dask_row('local Dask cluster, 2 workers', two))
    if 'external_2' in sw:
        lines.append(dask_row('external Dask cluster (`dask scheduler`, 2 `dask worker`)',
                              sw['external_2']))
    plain = sw['plain_2']
    lines.append(f'| same points on 2 plain processes (multiprocessing, no Dask): what the '
                 f'cores give | {_f(plain["points_per_s"])} | 2 x serial loop | efficiency '
                 f'{_f(plain["parallel_efficiency"], ".2f")}; CPU '
                 f'{_f(100 * plain["cpu_overhead_frac"], ".1f")} %; Dask 2 workers / '
                 f'this: {_f(two["ratio_to_plain_2"], ".2f")} |')
    warm = ', '.join(_f(sw[w]['warm_up_s']) for w in ('workers_1', 'workers_2', 'external_2')
                     if w in sw)
    lines.append(f'| warm-up (s): a fresh process; the workers of each cluster above | '
                 f'{_f(plain["fresh_warm_up_s"])}; {warm} | in "with the warm-up" only | |')
    lines.append(f'| local cluster start-up (s), 1 and 2 workers | '
                 f'{_f(one["startup_s"])}, {_f(two["startup_s"])} | not in the rates | |')
    if len(sw.get('rounds', ())) > 1:
        rounds = sw['rounds']

        def each(key: str, scale: float = 1.0, fmt: str = '.2f', unit: str = '') -> str:
            return ', '.join(f'{_f(scale * r[key], fmt)}{unit}' for r in rounds if key in r)

        lines.append(f'| sweep rounds (median shown): efficiency with 2 workers, local; '
                     f'external; 2 plain processes | '
                     f'{each("parallel_efficiency_workers_2")}; '
                     f'{each("parallel_efficiency_external_2")}; '
                     f'{each("plain_2_parallel_efficiency")} | with the warm-up: '
                     f'{each("efficiency_with_warm_up_workers_2")}; '
                     f'{each("efficiency_with_warm_up_external_2")}; CPU overhead with 2: '
                     f'{each("cpu_overhead_frac_workers_2", 100, ".1f", " %")} | load '
                     f'average: {each("load_average")} |')
    return lines


def engines_rows(en: dict[str, Any]) -> list[str]:
    """The engines rows: each command's wall time on the compiled engine against the Python
    path, the ratio against its goal; the suite's identification share beside it."""
    names = {'suite': '`compare config/suite --suite`',
             'estimators_study': '`sweep estimators_delta_noise --serial`'}
    lines = []
    for key, label in names.items():
        row = en[key]
        extra = ''
        if key == 'suite':
            extra = (f'; of it, identifying the friction laws (the same code on both engines) '
                     f'{_f(row["identification_s"])} s; the same table on both: '
                     f'{"yes" if row["same_table"] else "NO"}')
        rounds = ', '.join(_f(r, '.1f') for r in row['ratios'])
        lines.append(f'| {label}{" (quick)" if en["duration_s"] else ""}, compiled engine, '
                     f'wall s | {_f(min(row["compiled_s"]))}{extra} | Python path: '
                     f'{_f(min(row["python_s"]))} s | {_f(row["ratio"], ".1f")} (rounds: '
                     f'{rounds}; goal {row["goal"]:g}: {"met" if row["met"] else "not met"}) |')
    return lines


def profile_rows(prof: dict[str, Any]) -> list[str]:
    """The profile lines: the functions with most own time per node."""
    lines = ['']
    for node, rows in prof.items():
        lines.append(f'Profile {node} (own time): ' + '; '.join(
            f'{r["function"]} {100 * r["share"]:.0f}%' for r in rows[:6]))
    return lines


def table(result: dict[str, Any]) -> str:
    """The figures as a Markdown table (what goes into the README)."""
    m = result['machine']
    lines = [f'Machine: {m["nproc"]} x {m["cpu_model"]}, Python {m["python"]}, kernel '
             f'{m["kernel"]}; scenario {result["scenario"]}'
             f'{" (quick)" if result["quick"] else ""}.', '',
             '| figure | value | baseline (same run) | ratio |', '|---|---|---|---|']
    if result.get('offline'):
        lines += offline_rows(result['offline'])
    if result.get('main_job'):
        lines += main_job_rows(result['main_job'])
    if result.get('lockstep'):
        lines += lockstep_rows(result['lockstep'])
    if result.get('realtime'):
        lines += realtime_rows(result['realtime'])
    for row in result.get('realtime_setups', ()):
        lines.append(setup_line(row))
    if result.get('sweep'):
        lines += sweep_rows(result['sweep'])
    if result.get('engines'):
        lines += engines_rows(result['engines'])
    if result.get('profile'):
        lines += profile_rows(result['profile'])
    return '\n'.join(lines)
