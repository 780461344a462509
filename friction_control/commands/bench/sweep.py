"""``bench``'s sweep part: points/s of a study on a local Dask cluster of 1 and of 2 workers,
on an external cluster (a ``dask scheduler`` and 2 ``dask worker`` processes) and on 2 plain
processes, against a plain serial loop of the same points in the same round."""
from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator

SWEEP_WORKERS = (1, 2)
SWEEP_ROUNDS = 3
"""Full bench: serial loop, 1 and 2 workers, serial loop again, this many times; the round
with the median parallel efficiency is reported (as the lockstep rounds, for the drift)."""
DASK = Path(sys.executable).parent / 'dask'
"""Dask's command line, beside this interpreter: the external cluster's processes."""
EXTERNAL_WAIT_S = 60.0
WORKER_CONFIG = """\
# no MALLOC_TRIM_THRESHOLD_ for the workers (docs/studies.md, On a cluster)
distributed:
  nanny:
    pre-spawn-environ:
      MALLOC_TRIM_THRESHOLD_: null
"""
"""The Dask configuration file docs/studies.md gives for the workers of a cluster."""


def run_points(tasks: list[Any]) -> tuple[float, float, float]:
    """Run points one after the other (a worker of the plain parallel baseline), after this
    process's warm-up (:func:`~friction_control.sim.study.warm_up`: numba's import and the
    compiled loop's load); the warm-up's wall seconds and the points' wall and CPU seconds."""
    from friction_control.sim.study import run_point, warm_up
    warm = warm_up(tasks[0])
    started, cpu = time.perf_counter(), time.process_time()
    for task in tasks:
        run_point(task)
    return warm, time.perf_counter() - started, time.process_time() - cpu


def plain_parallel(tasks: list[Any], processes: int) -> dict[str, Any]:
    """The points split over ``processes`` plain processes (multiprocessing, no Dask): what
    this machine's cores give in parallel at all, with nothing between the points; and the
    warm-up of a fresh process (``fresh_warm_up_s``: what a serial run pays once)."""
    import multiprocessing
    with multiprocessing.get_context('spawn').Pool(processes) as pool:
        # imports, warm-up and a first point: not in the rate
        warm = pool.map(run_points, [tasks[:1]] * processes)
        started = time.perf_counter()
        parts = pool.map(run_points, [tasks[i::processes] for i in range(processes)])
        wall = time.perf_counter() - started
    return {'wall_s': wall, 'points_per_s': len(tasks) / wall,
            'cpu_s_per_point': sum(cpu for _, _, cpu in parts) / len(tasks),
            'fresh_warm_up_s': max(w for w, _, _ in warm)}


@contextlib.contextmanager
def external_cluster(workers: int, log_dir: Path) -> Iterator[str]:
    """A ``dask scheduler`` and ``workers`` single-threaded ``dask worker`` processes on
    127.0.0.1 (no dashboard), started as a user starts them; the scheduler's address once
    every worker has joined. Dask's own settings but the one docs/studies.md recommends for
    a cluster of one's own (:data:`WORKER_CONFIG`, in a file ``DASK_CONFIG`` names)."""
    from dask.distributed import Client
    if not DASK.exists():
        raise RuntimeError(f'sweep bench: no {DASK} for the external cluster')
    log_dir.mkdir(parents=True, exist_ok=True)
    info = log_dir / 'scheduler.json'
    info.unlink(missing_ok=True)
    loopback = ['--host', '127.0.0.1', '--no-dashboard', '--dashboard-address', '127.0.0.1:0']
    procs: list[subprocess.Popen[bytes]] = []
    config = log_dir / 'dask-config'
    config.mkdir(exist_ok=True)
    (config / 'friction_control.yaml').write_text(WORKER_CONFIG)
    env = dict(os.environ, DASK_CONFIG=str(config))

    def start(name: str, *argv: str) -> None:
        with open(log_dir / f'{name}.log', 'wb') as log:
            procs.append(subprocess.Popen([str(DASK), *argv], stdout=log,
                                          stderr=subprocess.STDOUT, env=env))
    try:
        start('scheduler', 'scheduler', '--port', '0', '--scheduler-file', str(info),
              *loopback)
        deadline = time.monotonic() + EXTERNAL_WAIT_S
        while not (info.exists() and info.stat().st_size > 0):
            if time.monotonic() > deadline or procs[0].poll() is not None:
                raise RuntimeError(f'sweep bench: the dask scheduler did not start: '
                                   f'{(log_dir / "scheduler.log").read_text()[-2000:]}')
            time.sleep(0.1)
        address = json.loads(info.read_text())['address']
        for i in range(workers):
            start(f'worker{i}', 'worker', address, '--nworkers', '1', '--nthreads', '1',
                  '--name', f'w{i}', '--death-timeout', '60',
                  '--local-directory', str(log_dir / f'w{i}'), *loopback)
        with Client(address, timeout=EXTERNAL_WAIT_S, set_as_default=False) as client:
            client.wait_for_workers(workers, timeout=EXTERNAL_WAIT_S)
        yield address
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


WAYS = ('workers_1', 'workers_2', 'external_2')
"""The Dask ways of a round: a local cluster of 1 and of 2 workers, an external one of 2."""


def sweep_round(study: Any, log_dir: Path, *, external: bool = True) -> dict[str, Any]:
    """One round of :func:`bench_sweep`: the serial loop, ``sweep`` on a local cluster of 1 and
    of 2 workers and (``external``) on an external cluster of 2, the same points on 2 plain
    processes, the serial loop again; rates against the two loops' mean.

    Each sweep's workers warm up before the first point (``warm_up_s``: on the compiled
    engine, numba's import and the loop's load); the rates are over the points, and
    ``efficiency_with_warm_up`` counts it on both sides: a serial run's one warm-up in a
    fresh process and the points, against the workers' warm-up and the points.
    """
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

    def swept(way: str, **where: Any) -> dict[str, Any]:
        target = log_dir / way
        if (target / 'points.jsonl').exists():  # the journal of the round before
            (target / 'points.jsonl').unlink()
        outcome = run_sweep(study, target, progress=False, log=lambda _: None, **where)
        if not outcome.complete or outcome.count('ok') != count:
            raise RuntimeError(f'sweep bench: {way} computed {outcome.count("ok")} of '
                               f'{count} points')
        own = sum(r['wall_time_s'] for r in outcome.rows)
        workers = outcome.workers
        return {
            'workers': workers, 'points_per_s': count / outcome.compute_s,
            'compute_s': outcome.compute_s, 'warm_up_s': outcome.warm_s,
            'startup_s': outcome.wall_s - outcome.compute_s - outcome.warm_s,
            'simulate_s_per_point': own / count,
            # the workers' time per point beyond simulate, against simulate's own time
            'overhead_frac': (workers * outcome.compute_s - own) / own,
            'cpu_s_per_point': (outcome.cpu_s / count if outcome.cpu_s is not None
                                else float('nan'))}

    out: dict[str, Any] = {'load_average': os.getloadavg()[0], 'serial': [serial_loop()]}
    for workers in SWEEP_WORKERS:
        out[f'workers_{workers}'] = swept(f'workers_{workers}', workers=workers)
    if external:
        with external_cluster(2, log_dir / 'external_cluster') as address:
            out['external_2'] = swept('external_2', scheduler=address)
    out['plain_2'] = plain_parallel(tasks, 2)
    out['serial'].append(serial_loop())
    serial = sum(s['points_per_s'] for s in out['serial']) / len(out['serial'])
    out['serial_points_per_s'] = serial
    serial_cpu = sum(s['cpu_s_per_point'] for s in out['serial']) / len(out['serial'])
    fresh = out['plain_2']['fresh_warm_up_s']
    for way in WAYS:
        if way not in out:
            continue
        run = out[way]
        run['speed_up'] = run['points_per_s'] / serial
        run['parallel_efficiency'] = run['points_per_s'] / (run['workers'] * serial)
        run['efficiency_with_warm_up'] = (fresh + count / serial) / (
            run['workers'] * (run['warm_up_s'] + run['compute_s']))
        # CPU (driver, scheduler, workers) per point beyond the serial loop's: what Dask costs,
        # whatever else the machine runs; on idle cores the efficiency is about 1 / (1 + it)
        run['cpu_overhead_frac'] = run['cpu_s_per_point'] / serial_cpu - 1.0
    plain = out['plain_2']
    plain['parallel_efficiency'] = plain['points_per_s'] / (2 * serial)
    plain['cpu_overhead_frac'] = plain['cpu_s_per_point'] / serial_cpu - 1.0
    out['workers_2']['ratio_to_plain_2'] = out['workers_2']['points_per_s'] / plain['points_per_s']
    return out


ROUND_KEYS = ('parallel_efficiency', 'efficiency_with_warm_up', 'overhead_frac',
              'cpu_overhead_frac', 'warm_up_s')


def bench_sweep(scenario_path: str, *, quick: bool, log_dir: Path) -> dict[str, Any]:
    """Points/s of one study on Dask against a plain serial loop of
    :func:`~friction_control.sim.study.run_point` in the same run (:func:`sweep_round`,
    :data:`SWEEP_ROUNDS` times), on the engine a study runs by default (the compiled one where
    numba is installed). The points are alike (the friction level varies a little): 2048 of
    30 s, a few ms each on the compiled engine, about 10 s of simulate in all, so that the
    cluster's fixed latency (the first batch out and the last one back) and each worker's
    warm-up weigh little against the per-point cost the goal is about (quick: 16 of 10 s,
    one round)."""
    from friction_control.sim.study import Study
    count, duration = (16, 10.0) if quick else (2048, 30.0)
    study = Study.from_dict({
        'name': 'bench_sweep', 'scenario': str(Path(scenario_path).resolve()),
        'set': {'shared.duration_s': duration},
        'axes': [{'parameter': 'shared.friction.beta1_n',
                  'grid': {'start': 0.9, 'stop': 1.1, 'num': count}}],
        'metrics': ['rms_tracking_error_m', 'wall_time_s']}, source='bench')
    rounds = [sweep_round(study, log_dir) for _ in range(1 if quick else SWEEP_ROUNDS)]
    ranked = sorted(rounds, key=lambda r: r['workers_2']['parallel_efficiency'])
    out = dict(ranked[len(ranked) // 2], points=count, duration_s=duration,
               engine=study.engine)
    out['rounds'] = [{'load_average': r['load_average'],
                      'serial_points_per_s': r['serial_points_per_s'],
                      **{f'{k}_{way}': r[way][k] for way in WAYS if way in r
                         for k in ROUND_KEYS},
                      'plain_2_parallel_efficiency': r['plain_2']['parallel_efficiency'],
                      'ratio_to_plain_2': r['workers_2']['ratio_to_plain_2']}
                     for r in rounds]
    return out
