"""``sweep``: a parameter study (a file of config/studies/) as a job on Dask distributed.

Each point of the study (:mod:`friction_control.sim.study`) is one offline ``simulate`` of the
core, run by :func:`friction_control.sim.study.run_point` on a Dask worker: by default on an
in-process ``LocalCluster`` of one single-threaded worker process per core (nothing to start),
with ``--scheduler tcp://host:8786`` on a cluster the user started (``dask scheduler``,
``dask worker``); the same code drives both. ``--serial`` runs the points one after the other
in this process, without Dask: the reference the parallel runs are checked against.

Points travel in batches of about half a second of simulate each (:class:`Batcher`: Dask's
per-task cost, a few milliseconds, would otherwise be a tenth of a short point).
Long studies behave: a progress line (points done, rate, ETA); every finished point appended
to ``DIR/points.jsonl`` the moment its batch arrives (flushed at once, fsynced every second), so
Ctrl-C, a killed worker or a killed driver loses no finished point; running the same command
again computes only the points the journal lacks; a point that fails is recorded with its
reason and the study goes on. At the end (or on Ctrl-C) the table of the study's points is
written (``results.parquet``, or ``results.csv`` with ``--format csv``), with ``summary.csv``
and the study's figures. Exit status: 0 when every point has its result (unstable and failed
points included: they are results), 3 when some are missing or lost (run again), 130 when
interrupted, 2 for a bad study, 1 when the execution could not start.

This module is the command (its options, ``--show-point``, ``--dry-run``, the report); the
rest is one idea per module: :mod:`~friction_control.commands.sweep.cluster` (the points
serially or on Dask, in batches), :mod:`~friction_control.commands.sweep.journal` (the journal
and the resuming run on it), :mod:`~friction_control.commands.sweep.progress` (the progress
line) and :mod:`~friction_control.commands.sweep.outputs` (the table, summary and figures).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from friction_control.commands.cli import find_config
from friction_control.commands.sweep.cluster import (BATCHES_PER_SLOT, MAX_BATCH, TARGET_BATCH_S,
                                                     Batcher, SweepError, check_workers,
                                                     dask_client, dask_results, dask_setup,
                                                     run_batch, serial_results, warm_workers)
from friction_control.commands.sweep.journal import (JOURNAL, Journal, Outcome, full_row,
                                                     is_final, locked, run_sweep)
from friction_control.commands.sweep.outputs import (FORMATS, SUMMARY, label_text, read_table,
                                                     summary_text, table_columns, write_figure,
                                                     write_outputs, write_table)
from friction_control.commands.sweep.progress import Progress, duration_text
from friction_control.sim.study import REPLICATE, Study, StudyError, scenario_document, summarise
from friction_control.control.plugins import registry
from friction_control.sim.simulation import PLUGIN_ENGINE_NOTE

__all__ = [
    'BATCHES_PER_SLOT', 'DEFAULT_OUT', 'EXIT_INCOMPLETE', 'EXIT_INTERRUPTED', 'FORMATS',
    'JOURNAL', 'MAX_BATCH', 'SUMMARY', 'TARGET_BATCH_S', 'Batcher', 'Journal', 'Outcome',
    'Progress', 'SweepError', 'check_workers', 'configure_parser', 'dask_client',
    'dask_results', 'dask_setup', 'dry_run', 'duration_text', 'execute', 'full_row',
    'is_final', 'label_text', 'locked', 'read_table', 'run_batch', 'run_sweep',
    'serial_results', 'show_point', 'summary_text', 'table_columns', 'write_figure',
    'warm_workers', 'write_outputs', 'write_table',
]

DEFAULT_OUT = Path('runs') / 'sweeps'
EXIT_INCOMPLETE = 3
EXIT_INTERRUPTED = 130


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('study', help='study file, e.g. '
                        'config/studies/estimators_delta_noise.yaml (format: docs/studies.md), '
                        'or the name of a shipped one (estimators_delta_noise)')
    parser.add_argument('--out', metavar='DIR', default=None,
                        help=f'results, journal and figures (default {DEFAULT_OUT}/<name>); '
                        'running again with the same DIR resumes')
    where = parser.add_mutually_exclusive_group()
    where.add_argument('--scheduler', metavar='ADDRESS', default=None,
                       help='an existing Dask scheduler, e.g. tcp://host:8786 (default: a '
                       'local cluster on 127.0.0.1)')
    where.add_argument('--workers', type=int, default=None, metavar='N',
                       help='worker processes of the local cluster (default: one per core)')
    where.add_argument('--serial', action='store_true',
                       help='no Dask: the points one after the other in this process')
    parser.add_argument('--format', choices=FORMATS, default='parquet',
                        help='results table: Parquet (default) or CSV')
    parser.add_argument('--retry-failed', action='store_true',
                        help='compute again the points recorded as failed')
    parser.add_argument('--dry-run', action='store_true',
                        help='print the axes and how many points are left, compute nothing')
    parser.add_argument('--show-point', metavar='POINT', default=None,
                        help='print the scenario file of a point (its number or id): '
                        'simulate on it computes the row of that point')
    parser.add_argument('--no-progress', action='store_true', help='no progress line')


def show_point(study: Study, which: str) -> int:
    import yaml
    points = study.points()
    match = [p for p in points if p.point_id == which or str(p.index) == which]
    if not match:
        print(f'error: no point {which!r}: numbers 0..{len(points) - 1} or an id',
              file=sys.stderr)
        return 2
    point = match[0]
    scenario = study.point_scenario(point)
    print(f'# {study.name} point {point.index} ({point.point_id}): '
          + ', '.join(f'{k}={label_text(v)}' for k, v in point.labels.items()))
    if study.window_start is not None:
        print(f'# simulate it with --window-start {study.window_start:g}')
    print(yaml.safe_dump(scenario_document(scenario), sort_keys=False), end='')
    return 0


def plugin_note(study: Study) -> str:
    """What a study on the compiled engine runs on the Python engine: the points of
    estimators other packages register (empty when none)."""
    if study.engine != 'compiled':
        return ''
    found = registry()
    base = study.base.values['controller']['estimator']
    names = sorted({found.resolve(p.assignments.get('controller.estimator', base)) or ''
                    for p in study.points()} & set(found.external))
    if not names:
        return ''
    return (f'the points of {", ".join(names)} (a plugin estimator) run on the Python '
            f'engine: {PLUGIN_ENGINE_NOTE.split(": ", 1)[1]}')


def dry_run(study: Study, out: Path) -> int:
    rows = Journal(out / JOURNAL).read()
    points = study.points()
    done = sum(1 for p in points if is_final(rows.get(p.point_id)))
    print(f'study {study.name}: base {study.scenario_path}, {len(points)} points'
          f', engine {study.engine}')
    for axis in study.axes:
        labels = ', '.join(label_text(label) for label, _ in axis.entries[:8])
        more = f', ... ({len(axis)})' if len(axis) > 8 else ''
        print(f'  {axis.name} ({axis.kind}): {labels}{more}')
    if study.seeds.replicates > 1 or study.seeds.parameters:
        print(f'  {REPLICATE}: {study.seeds.replicates}, seeds {list(study.seeds.parameters)}'
              f'{" (independent)" if study.seeds.independent else ""}')
    print(f'{done} done in {out}, {len(points) - done} to compute')
    return 0


def execute(args: argparse.Namespace) -> int:
    try:
        study = Study.from_file(find_config(args.study, 'studies'))
    except StudyError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f'error: --workers must be >= 1, got {args.workers}', file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else DEFAULT_OUT / study.name
    if args.show_point is not None:
        try:
            return show_point(study, args.show_point)
        except ValueError as exc:  # StudyError, or the point's ScenarioError
            print(f'error: {exc}', file=sys.stderr)
            return 2
    note = plugin_note(study)
    if note:
        print(f'note: {note}', file=sys.stderr)
    if args.dry_run:
        return dry_run(study, out)
    try:
        outcome = run_sweep(study, out, runner='serial' if args.serial else 'dask',
                            scheduler=args.scheduler, workers=args.workers,
                            retry_failed=args.retry_failed, progress=not args.no_progress)
    except (SweepError, OSError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    try:
        written = write_outputs(study, outcome, out, args.format,
                                figures=not outcome.interrupted)
    except KeyboardInterrupt:
        print('sweep: interrupted while writing the table; the journal has every point',
              file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:
        print(f'error: writing the results in {out}: {exc}; the journal {out / JOURNAL} has '
              f'every point', file=sys.stderr)
        return 1
    failed, lost = outcome.count('failed'), outcome.count('lost')
    unstable = outcome.count('unstable')
    missing = outcome.total - len(outcome.rows)
    print(f'sweep {study.name}: {outcome.count("ok")} ok, {unstable} unstable, {failed} failed, '
          f'{lost} lost, '
          f'{missing} missing of {outcome.total} points; computed {outcome.computed} in '
          f'{duration_text(outcome.wall_s)}')
    if outcome.stale:
        print(f'({outcome.stale} rows of {out / JOURNAL} belong to other versions of the study: '
              f'kept there, not in the table)')
    text = summary_text(study, summarise(study, outcome.rows))
    if text:
        print(text)
    for path in written:
        print(f'wrote {path}')
    for status in ('unstable', 'failed'):
        reasons: dict[str, int] = {}
        for row in outcome.rows:
            if row['status'] == status:
                reasons[str(row['error'])] = reasons.get(str(row['error']), 0) + 1
        for reason, n in sorted(reasons.items(), key=lambda kv: -kv[1])[:5]:
            print(f'{status} x{n}: {reason}')
    if outcome.interrupted:
        print('sweep: interrupted; run the same command again to compute the rest',
              file=sys.stderr)
        return EXIT_INTERRUPTED
    if not outcome.complete:
        print('sweep: some points are missing or lost; run the same command again to compute '
              'them', file=sys.stderr)
        return EXIT_INCOMPLETE
    return 0
