"""``sweep``'s journal and resume: every finished point appended as it arrives, and a run
that computes only the points the journal lacks.

``DIR/points.jsonl`` holds one JSON row per finished point, flushed at once and fsynced every
second, so Ctrl-C, a killed worker or a killed driver loses no finished point; a lock keeps two
sweeps from writing one journal. :func:`run_sweep` reads the journal, hands the missing points
to the execution (:mod:`~friction_control.commands.sweep.cluster`) and journals what comes
back.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any, Callable, Iterator, Mapping

from friction_control.commands.sweep.cluster import (SweepError, check_workers, cluster_cpu,
                                                     dask_client, dask_results, serial_results,
                                                     warm_workers)
from friction_control.commands.sweep.progress import Progress
from friction_control.sim.study import FINAL, Point, Study, code_version

JOURNAL = 'points.jsonl'
LOCK = '.lock'
FSYNC_PERIOD_S = 1.0


class Journal:
    """Finished points, one JSON object per line, appended as they arrive.

    Each row is flushed to the operating system at once (a killed driver loses nothing it
    has written) and fsynced at most :data:`FSYNC_PERIOD_S` later and on close. A torn last
    line (the driver killed while writing it) is skipped on reading, and the next row starts
    on a line of its own.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.skipped = 0
        self._file: IO[str] | None = None
        self._synced = time.monotonic()

    def read(self) -> dict[str, dict[str, Any]]:
        """Rows by point id; a later row of a point replaces an earlier one."""
        rows: dict[str, dict[str, Any]] = {}
        self.skipped = 0
        if not self.path.exists():
            return rows
        with self.path.open() as f:
            for line in f:
                if not line.strip():
                    continue
                try:
                    row = json.loads(line)
                    rows[row['point_id']] = row
                except (ValueError, KeyError, TypeError):
                    self.skipped += 1
        return rows

    def append(self, row: Mapping[str, Any]) -> None:
        if self._file is None:
            torn = self.path.exists() and self.path.stat().st_size > 0 and not (
                self.path.read_bytes()[-1:] == b'\n')
            self._file = self.path.open('a')
            if torn:
                self._file.write('\n')
        self._file.write(json.dumps(row) + '\n')
        self._file.flush()
        if time.monotonic() - self._synced >= FSYNC_PERIOD_S:
            os.fsync(self._file.fileno())
            self._synced = time.monotonic()

    def close(self) -> None:
        if self._file is not None:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            self._file = None


@contextlib.contextmanager
def locked(out: Path) -> Iterator[None]:
    """Hold ``out``'s lock: two sweeps writing one journal would interleave their rows."""
    out.mkdir(parents=True, exist_ok=True)
    handle = (out / LOCK).open('w')
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        raise SweepError(f'{out}: another sweep is writing here (its lock is held)') from None
    try:
        yield
    finally:
        handle.close()


@contextlib.contextmanager
def interrupt_on_sigterm() -> Iterator[None]:
    """SIGTERM acts as Ctrl-C while the study runs, so a terminated sweep writes its table."""
    def handler(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt
    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@dataclass
class Outcome:
    """What a sweep did, and the rows of the study's points it has (by point order)."""

    total: int
    already: int
    computed: int = 0
    interrupted: bool = False
    rows: list[dict[str, Any]] = field(default_factory=list)
    stale: int = 0
    skipped_lines: int = 0
    workers: int = 0
    wall_s: float = 0.0
    warm_s: float = 0.0
    """The workers' warm-up before the first point (on the compiled engine, loading or
    compiling the loop: :func:`~friction_control.commands.sweep.cluster.warm_workers`)."""
    compute_s: float = 0.0
    """From the first point handed out (the cluster up, checked and warm) to the last
    result."""
    cpu_s: float | None = None
    """CPU time of the driver (client, and the scheduler of a local cluster) and the workers
    over ``compute_s``; None when workers came or went meanwhile (or serially)."""

    def count(self, status: str) -> int:
        return sum(1 for r in self.rows if r['status'] == status)

    @property
    def complete(self) -> bool:
        return sum(self.count(status) for status in FINAL) == self.total


def is_final(row: Mapping[str, Any] | None, retry_failed: bool = False) -> bool:
    """A journal row that answers its point: ``ok`` or ``unstable``, or ``failed`` unless
    retrying those."""
    return row is not None and (row['status'] in ('ok', 'unstable')
                                or (row['status'] == 'failed' and not retry_failed))


def full_row(study: Study, point: Point, result: Mapping[str, Any]) -> dict[str, Any]:
    """A journal row: the point's labels and parameter values, then what the worker said."""
    row: dict[str, Any] = {'point_id': point.point_id, 'status': result['status'],
                           'error': result.get('error')}
    row.update(point.labels)
    row.update({c: point.assignments[c] for c in study.parameter_columns})
    row.update({k: v for k, v in result.items() if k not in row})
    return row


def run_sweep(study: Study, out: Path, *, runner: str = 'dask', scheduler: str | None = None,
              workers: int | None = None, retry_failed: bool = False,
              progress: bool = True, stream: IO[str] | None = None,
              log: Callable[[str], None] | None = None) -> Outcome:
    """Run the study's missing points into ``out`` and return what there is.

    :param runner: ``'dask'`` (``scheduler`` or a LocalCluster of ``workers``) or ``'serial'``.
    """
    say = log or (lambda text: print(text, file=stream or sys.stderr, flush=True))
    points = study.points()
    by_id = {p.point_id: p for p in points}
    with locked(out):
        journal = Journal(out / JOURNAL)
        rows = journal.read()
        todo = [p for p in points if not is_final(rows.get(p.point_id), retry_failed)]
        outcome = Outcome(total=len(points), already=len(points) - len(todo),
                          stale=len(set(rows) - set(by_id)), skipped_lines=journal.skipped)
        if outcome.skipped_lines:
            say(f'sweep: {journal.path}: skipped {outcome.skipped_lines} unreadable line(s) '
                f'(a row torn by a killed driver; its point is computed again)')
        code = code_version()
        tasks = [study.task(p, code) for p in todo]
        where = ('this process, serially' if runner == 'serial' else
                 f'the Dask scheduler {scheduler}' if scheduler else
                 f'a local Dask cluster of {workers or os.cpu_count() or 1} worker processes')
        say(f'sweep {study.name}: {len(points)} points, {outcome.already} already in {out}, '
            + (f'{len(todo)} to compute on {where}, engine {study.engine}' if todo
               else 'nothing to compute'))
        bar = Progress(len(points), outcome.already, stream=stream, enabled=progress)
        started = time.monotonic()
        try:
            with interrupt_on_sigterm(), contextlib.ExitStack() as stack:
                if runner == 'serial':
                    results = serial_results(tasks)
                elif tasks:
                    client = stack.enter_context(dask_client(scheduler, workers))
                    outcome.workers = check_workers(client, code)
                    outcome.warm_s = warm_workers(client, tasks[0])
                    cpu_before = cluster_cpu(client)
                    bar.started = time.monotonic()
                    results = dask_results(client, tasks)
                else:
                    results = iter(())
                stack.callback(getattr(results, 'close', lambda: None))
                for task, result in results:
                    row = full_row(study, by_id[task.point_id], result)
                    journal.append(row)
                    rows[task.point_id] = row
                    outcome.computed += 1
                    bar.update(row['status'])
                if runner != 'serial' and tasks:
                    cpu_after = cluster_cpu(client)
                    if cpu_after.keys() == cpu_before.keys():
                        outcome.cpu_s = sum(cpu_after[k] - cpu_before[k] for k in cpu_before)
        except KeyboardInterrupt:
            outcome.interrupted = True
        finally:
            journal.close()
            outcome.wall_s = time.monotonic() - started
            outcome.compute_s = time.monotonic() - bar.started
            if bar.computed:
                bar.close()
        if outcome.interrupted:
            # The journal on disk is what the next run resumes from, so the partial table
            # holds exactly its rows: a Ctrl-C between a row's append and its entry here
            # left one point journaled but missing from the table (seen in CI).
            rows = Journal(journal.path).read()
        outcome.rows = [dict(rows[p.point_id], point=p.index) for p in points
                        if p.point_id in rows]
    return outcome
