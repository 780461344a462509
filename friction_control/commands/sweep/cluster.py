"""``sweep``'s execution: the points serially, or on Dask distributed in sized batches.

The same code drives an in-process ``LocalCluster`` (one single-threaded worker process per
core, on 127.0.0.1, no dashboard) and a cluster the user started (``--scheduler``): the workers
are checked to run this driver's code, points travel in batches of about half a second of
simulate each (:class:`Batcher`), and results are yielded as each batch arrives.
"""
from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
import time
from typing import Any, Iterator, Mapping, Sequence

from friction_control.sim.study import PointTask, code_version, run_point, warm_up

CONNECT_TIMEOUT_S = 30.0
"""Bound on reaching a scheduler and on its first worker joining."""
CLOSE_TIMEOUT_S = 20.0
LOOPBACK = '127.0.0.1'
PRE_SPAWN_ENVIRON = 'distributed.nanny.pre-spawn-environ'
LOCAL_CLUSTER_CONFIG = {
    # no dashboard to show them: no statistical profiler (it samples the workers' stacks every
    # 10 ms), the system monitor's history every 5 s instead of 0.5 s
    'distributed.worker.profile.enabled': False,
    'distributed.admin.system-monitor.interval': '5s',
    # the blocked-event-loop watchdog (warns after 3 s) twice a second, not 50 times
    'distributed.admin.tick.interval': '500ms',
    # a point needs a few MB: the memory limits are far, a look every second is enough
    'distributed.worker.memory.monitor-interval': '1s',
    # Ctrl-C reaches the workers too (one process group): dask_setup below
    'distributed.worker.preload': ['friction_control.commands.sweep.cluster'],
    # glibc's own trimming, not the 64 KiB Dask's nanny sets: MALLOC_TRIM_THRESHOLD_ also
    # turns off glibc's adaptive mmap threshold, so every array above 128 KiB (a point's
    # rows) is mapped and its pages faulted in afresh; points ran 10-20 % slower in a worker
    # than in a plain process (docs/studies.md: the same for a cluster of one's own)
    f'{PRE_SPAWN_ENVIRON}.MALLOC_TRIM_THRESHOLD_': None,
}
"""Dask settings of the local cluster: its periodic housekeeping cost 32 ms of CPU per second
in the driver and 19 in each worker on this machine (12 and 5 with these), CPU the points
would otherwise get."""


class SweepError(RuntimeError):
    """The study could not run (no scheduler, workers with other code, output in use)."""


Results = Iterator[tuple[PointTask, dict[str, Any]]]


def serial_results(tasks: Sequence[PointTask]) -> Results:
    """The points one after the other in this process (no Dask)."""
    for task in tasks:
        yield task, run_point(task)


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A Dask client of ``scheduler``, or of an in-process LocalCluster of ``workers``
    single-threaded worker processes (default: one per core) on 127.0.0.1, no dashboard."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise SweepError(f'Dask distributed is not installed ({exc}): pip install -r '
                         f'requirements.txt, or run with --serial') from None
    cluster = None
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise SweepError(f'cannot reach the Dask scheduler {scheduler}: {exc}') from None
        else:
            import dask
            # The scheduler's HTTP routes (health, metrics; no dashboard) on a free loopback
            # port, not on 8787.
            with dask.config.set(LOCAL_CLUSTER_CONFIG):
                cluster = LocalCluster(
                    n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                    processes=True, host=LOOPBACK, scheduler_port=0, dashboard_address=None,
                    scheduler_kwargs={'dashboard_address': f'{LOOPBACK}:0'},
                    silence_logs=logging.ERROR)
                client = Client(cluster, set_as_default=False)
    except BaseException:
        if cluster is not None:
            cluster.close(timeout=CLOSE_TIMEOUT_S)
        raise
    try:
        yield client
    finally:
        with contextlib.suppress(Exception):
            client.close(timeout=CLOSE_TIMEOUT_S)
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close(timeout=CLOSE_TIMEOUT_S)


def dask_setup(worker: Any) -> None:
    """Preloaded into each worker of the local cluster: Ctrl-C is the driver's to handle (it
    cancels the points and closes the cluster), so a worker ignores SIGINT instead of dying
    on it with a traceback of its own."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def check_workers(client: Any, code: str) -> int:
    """Wait (bounded) for a worker; every worker must run this code. Returns their count."""
    try:
        client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as exc:
        raise SweepError(f'no Dask worker joined within {CONNECT_TIMEOUT_S:g} s: {exc}') from None
    try:
        versions = client.run(code_version)
    except Exception as exc:
        raise SweepError(f'the Dask workers cannot run friction_control ({type(exc).__name__}: '
                         f'{exc}): install the package on every worker') from None
    other = {w: v for w, v in versions.items() if v != code}
    if other:
        raise SweepError(f'workers run other friction_control code than this driver '
                         f'({code}): {other}; install the same version everywhere')
    return len(versions)


def warm_workers(client: Any, task: PointTask) -> float:
    """Every worker runs :func:`~friction_control.sim.study.warm_up` on ``task`` (a point of
    the study) at once, before any batch: on the compiled engine each loads the loop (or
    compiles it) now, not inside its first point. The wall seconds it took. A worker that
    cannot (gone meanwhile) is left to the batches, which say what becomes of its points."""
    started = time.perf_counter()
    client.run(warm_up, task, on_error='ignore')
    return time.perf_counter() - started


def cluster_cpu(client: Any) -> dict[str, float]:
    """CPU seconds so far of this process and of every worker, by worker address."""
    return {'driver': time.process_time(), **client.run(time.process_time)}


TARGET_BATCH_S = 0.5
"""Points go to the workers in batches of about this much simulate time each: Dask costs a few
milliseconds per task on this machine (a scheduler round trip, the result's transfer), more
than 10 % of a 30 s point; a batch of 0.5 s makes that well under 1 %, and a killed worker or
Ctrl-C still loses at most one batch per worker."""
MAX_BATCH = 1024
"""A bound for very cheap points only: the batch's time is what :data:`TARGET_BATCH_S` holds.
(At 64, batches of the compiled engine's 2-5 ms points took 0.1-0.3 s, where the few ms Dask
costs per task came to several per cent.)"""
BATCHES_PER_SLOT = 2
"""Batches in flight per worker thread: one running, one waiting on the worker."""
SLOTS_REFRESH_S = 1.0


def run_batch(tasks: Sequence[PointTask]) -> list[dict[str, Any]]:
    """A batch of points on one worker, one :func:`run_point` row per point."""
    return [run_point(task) for task in tasks]


class Batcher:
    """Sizes the next batch from the points measured so far.

    The first batches hold one point each (the points' cost is unknown); then a batch holds
    about :data:`TARGET_BATCH_S` of the mean point's own time, at most :data:`MAX_BATCH`
    points, and never more than an even share of what remains over the in-flight slots (so
    that the last batches end together instead of leaving workers idle).
    """

    def __init__(self) -> None:
        self.points = 0
        self.seconds = 0.0

    def measured(self, rows: Sequence[Mapping[str, Any]]) -> None:
        for row in rows:
            took = row.get('wall_time_s')
            if isinstance(took, float) and math.isfinite(took) and took > 0:
                self.points += 1
                self.seconds += took

    def size(self, remaining: int, in_flight_slots: int) -> int:
        if not self.points:
            return 1
        wanted = int(TARGET_BATCH_S / (self.seconds / self.points))
        share = math.ceil(remaining / max(1, in_flight_slots))
        return max(1, min(wanted, MAX_BATCH, share))


def dask_results(client: Any, tasks: Sequence[PointTask]) -> Results:
    """The points on the cluster in batches (:class:`Batcher`), yielded as each batch finishes;
    unfinished batches cancelled on exit.

    Batches are handed out as results come back, :data:`BATCHES_PER_SLOT` per worker thread
    (counted again every second: workers may join or leave). A batch whose execution fails
    (its worker died too often: ``KilledWorker``) yields a ``lost`` row for each of its
    points; one cancelled under us (the scheduler went away) yields nothing: its points are
    simply missing.
    """
    from dask.distributed import as_completed
    if not tasks:
        return
    queue = list(reversed(tasks))
    batcher = Batcher()
    batches: dict[str, tuple[Any, list[PointTask]]] = {}
    running = as_completed(loop=client.loop)
    slots, counted = 1, -math.inf

    def fill() -> None:
        nonlocal slots, counted
        if time.monotonic() - counted >= SLOTS_REFRESH_S:
            with contextlib.suppress(Exception):
                slots = max(1, sum(client.nthreads().values()))
            counted = time.monotonic()
        in_flight = BATCHES_PER_SLOT * slots
        while queue and len(batches) < in_flight:
            size = batcher.size(len(queue), in_flight)
            batch = [queue.pop() for _ in range(min(size, len(queue)))]
            key = f'friction-control-points-{batch[0].point_id}-{len(batch)}'
            future = client.submit(run_batch, batch, key=key, pure=False)
            batches[key] = future, batch
            running.add(future)

    try:
        fill()
        for future in running:
            _, batch = batches.pop(future.key)
            if not future.cancelled():
                try:
                    rows = future.result()
                except Exception as exc:
                    error = f'{type(exc).__name__}: {exc}'
                    rows = [{'point_id': t.point_id, 'status': 'lost', 'error': error,
                             'code': None} for t in batch]
                future.release()
                batcher.measured(rows)
                for task, row in zip(batch, rows):
                    yield task, row
            fill()
    finally:
        if batches:
            with contextlib.suppress(Exception):
                client.cancel([future for future, _ in batches.values()])
