"""``run``: the scenario through ROS 2, each node in its own process, then the metrics and a
verdict you can trust.

``python -m friction_control run config/x.yaml [--mode lockstep|realtime] [--duration S]
[--out runs/NAME.mcap] [--recorder node|rosbag2] [--window-start S] [--json]
[--allow KIND ...]`` starts plant, controller and reference exactly as ``ros2 run`` would,
in an isolated domain (``ROS_DOMAIN_ID``, else one locked for the run,
:mod:`friction_control.supervisor.domains`) with localhost-only discovery, through the
supervisor's phases (:class:`~friction_control.supervisor.launcher.
ProcessLauncher`: settle, start, collect, drain, exit), and prints the same metrics as
``simulate``, a ``health`` section (every event the watch found, by name and sim time; in
realtime the deadline figures and whether they held the bound) and the verdict. It exits 0
only when the result is the scenario's (the codes: :mod:`friction_control.supervisor.verdict`).
With ``--out`` and the recorder installed, a fourth process records the run into that file:
the recorder node (``--recorder node``, the default), or with ``--recorder rosbag2`` the real
``ros2 bag record -s mcap`` into the bag directory ``--out DIR``, where rosbag2 is installed
(``requirements-rosbag2.txt``); either is a reader the plant waits for before its sample 0,
and either is stopped last.
Node output goes to ``<log dir>/<node>.log``; the log directory is printed (``<out>.logs/``
with ``--out``, else a fresh temporary directory). SIGINT and SIGTERM stop the nodes (the
recorder last, finishing its bag) and exit 130 and 143.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path
from types import FrameType
from typing import Any, Callable

from friction_control.commands.cli import add_scenario_arguments, load_scenario
from friction_control.sim.metrics import compute_metrics, format_metrics
from friction_control.sim.scenario import Scenario
from friction_control.sim.simulation import write_trajectory_csv
from friction_control.supervisor.domains import RUN_DOMAINS, DomainError, domain_for_run
from friction_control.supervisor.launcher import RECORDERS, Launched, ProcessLauncher
from friction_control.supervisor.processes import fifo_refusal, realtime_priorities
from friction_control.supervisor.verdict import (EXIT_FAILED, EXIT_REFUSED, Verdict, judge,
                                                 signal_exit_code)
from friction_control.supervisor.watch import DEGRADING, Event, MissedStart, RunError

ATTEMPTS = 3
"""Runs tried when the plant starts stepping but none of its samples reach the collector
(each retry is reported on stderr and in the metrics: ``attempts``, ``missed_starts``)."""
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""The signals that stop a run: its nodes are stopped, the recorder last."""


# -- the command line ------------------------------------------------------------------------
def configure_parser(parser: argparse.ArgumentParser) -> None:
    """The options of ``run``."""
    add_scenario_arguments(parser)
    parser.add_argument('--mode', choices=('lockstep', 'realtime'), default=None,
                        help="timing mode; default the scenario's timing_mode")
    parser.add_argument('--out', metavar='FILE.mcap|DIR', default=None,
                        help='record the run into this file (the recorder node: a bare '
                        '.mcap file, or a bag directory for a path without .mcap) or, with '
                        '--recorder rosbag2, into this new bag directory')
    parser.add_argument('--recorder', choices=RECORDERS, default='node',
                        help="what records --out: the package's recorder node (default; "
                        'needs nothing beyond pip) or the real ros2 bag record -s mcap '
                        '(rosbag2 installed: requirements-rosbag2.txt)')
    parser.add_argument('--trajectory', metavar='FILE.csv',
                        help='write one row per sample, as simulate --trajectory does')
    parser.add_argument('--pin', action='store_true',
                        help='pin plant, controller and reference to one CPU and the recorder '
                        '(and this command) to the others (cpu_affinity); for lockstep: it '
                        'avoids cross-CPU wake-ups (faster); in realtime jitter is worse')
    parser.add_argument('--log-dir', default=None,
                        help='directory for the node logs; default <out>.logs, or without '
                        '--out a temporary directory, removed after a passing run and kept '
                        '(and named) after any other')
    parser.add_argument('--no-fifo', action='store_true',
                        help='realtime: leave the plant and the controller at normal '
                        'scheduling (by default, where the OS permits it, their loop threads '
                        'run under SCHED_FIFO unless the scenario sets realtime_priority)')
    parser.add_argument('--allow', metavar='KIND', action='append', default=[],
                        choices=DEGRADING,
                        help='exit 0 even though events of this kind made the result not the '
                        "scenario's (repeatable; the events are still listed): "
                        + ', '.join(DEGRADING))
    parser.add_argument('--allow-timeouts', action='store_true',
                        help='the same as --allow lockstep_timeouts: exit 0 even if the '
                        'lockstep plant timed out waiting for a command (the run then no '
                        'longer reproduces simulate)')


def rosbag2_refusal(recorder: str, out: str | None) -> str | None:
    """Why ``--recorder rosbag2`` cannot record ``--out`` here, or None (also for the recorder
    node): it needs an output, a new directory (rosbag2 writes ``DIR/DIR_0.mcap`` and
    ``metadata.yaml`` and refuses an existing folder), and rosbag2 installed with its MCAP
    storage plugin."""
    if recorder != 'rosbag2':
        return None
    if not out:
        return '--recorder rosbag2 records into --out DIR; give one'
    if Path(out).suffix == '.mcap':
        return (f'--out {out}: ros2 bag record writes a bag directory (DIR/DIR_0.mcap and '
                f'DIR/metadata.yaml), not a bare .mcap file; give a directory path without '
                f'.mcap, or the recorder node (--recorder node) for a bare file')
    if Path(out).exists() or Path(out).is_symlink():
        return f'--out {out}: exists; ros2 bag record records into a new directory'
    from friction_control.recording.rosbag2_record import rosbag2_missing
    missing = rosbag2_missing()
    if missing is not None:
        return (f'--recorder rosbag2: {missing}; without rosbag2 the recorder node '
                f'(--recorder node, the default) records the same topics')
    return None


def recorder_available() -> bool:
    """Whether the recorder node is part of this build (``--out`` needs it)."""
    try:
        return importlib.util.find_spec('friction_control.nodes.recorder_node') is not None
    except ImportError:
        return False


# -- the output ------------------------------------------------------------------------------
def output_refusal(out: str | None) -> str | None:
    """Why ``--out`` cannot be written, or None: an existing file or non-empty directory is
    never written over or among (rosbag2 refuses an existing output folder too), so that
    :func:`remove_output` only ever removes what this run's recorder wrote; a folder that
    cannot be made or written in is refused with the system's reason."""
    if not out:
        return None
    path = Path(out)
    if path.is_dir():
        if any(path.iterdir()):
            return f'--out {out}: a directory that is not empty; give a new path'
        return writable_refusal('--out', path)
    if path.exists() or path.is_symlink():
        return f'--out {out}: exists; nothing is overwritten, give a new path'
    return writable_refusal('--out', path.parent)


def writable_refusal(option: str, directory: Path) -> str | None:
    """Why files cannot be made in ``directory`` (created if missing), or None: tried with a
    file made and removed there, so that read-only file systems and paths through a file
    are caught before any node starts."""
    if directory.exists() and not directory.is_dir():
        return f'{option}: cannot write in {directory}: a file, not a directory'
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as exc:
        return f'{option}: cannot write in {directory}: {exc.strerror or exc}'
    return None


def log_directory(args: argparse.Namespace) -> Path:
    """Where the node logs go: ``--log-dir``, ``<out>.logs`` or a fresh temporary
    directory."""
    if args.log_dir:
        return Path(args.log_dir)
    if args.out:
        return Path(str(Path(args.out).with_suffix('')) + '.logs')
    return Path(tempfile.mkdtemp(prefix='friction_control_run_'))


def remove_output(out: str | None, recorder: str = 'node') -> None:
    """Delete what a failed attempt's recorder wrote, so the next attempt starts clean: the
    bare file, or a bag directory's files (the directory stays, empty, for the next attempt;
    rosbag2's, which it made itself and would refuse to record into, goes too).
    :func:`output_refusal` saw to it before the run that nothing else is at ``out``."""
    if not out:
        return
    path = Path(out)
    if recorder == 'rosbag2' and path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.is_dir():
        for child in path.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    elif path.exists():
        path.unlink()


# -- signals ---------------------------------------------------------------------------------
class StopSignals:
    """SIGINT and SIGTERM noted while the run is under way, instead of raising: the launch in
    progress is told (:meth:`~friction_control.supervisor.launcher.Launcher.interrupt`), stops
    its nodes and ends; the command then exits 128 + the signal. Ctrl-C in a terminal reaches
    the whole process group, the nodes too, which then end by themselves: that is the stop,
    not a failure."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.launcher: ProcessLauncher | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> 'StopSignals':
        for sig in STOP_SIGNALS:
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum
        if self.launcher is not None:
            self.launcher.interrupt(signum)


# -- the run ---------------------------------------------------------------------------------
def execute(args: argparse.Namespace) -> int:
    """Check what can be checked before any node starts (exit 2 with the reason), claim a
    domain, run; the verdict's exit code."""
    scenario = load_scenario(args)
    if scenario is None:
        return EXIT_REFUSED
    duration = scenario.duration if args.duration is None else args.duration
    if args.out and args.recorder == 'node' and not recorder_available():
        print('error: --out needs the recorder node (friction_control.nodes.recorder_node), '
              'which is not installed', file=sys.stderr)
        return EXIT_REFUSED
    refusal = output_refusal(args.out) or rosbag2_refusal(args.recorder, args.out)
    if refusal is not None:
        print(f'error: {refusal}', file=sys.stderr)
        return EXIT_REFUSED
    temporary = not (args.log_dir or args.out)
    log_dir = log_directory(args)
    made = temporary or not log_dir.exists()  # an empty directory made here goes again
    refusal = writable_refusal('log directory', log_dir)
    if refusal is not None:
        print(f'error: {refusal}', file=sys.stderr)
        tidy_log_directory(log_dir, temporary, passed=False, made=made)
        return EXIT_REFUSED
    code = EXIT_FAILED
    mode = args.mode or scenario.values['shared']['timing_mode']
    # ROS_DOMAIN_ID set: the caller's domain (a test's is locked by its session). Unset: one
    # of RUN_DOMAINS locked for the whole run, retries included, so that no other run or test
    # session on this host can take it meanwhile. Either way no other pipeline of the package
    # on this host may use it (its pipeline lock).
    try:
        claim = domain_for_run(RUN_DOMAINS)
        domain_id = claim.domain_id
    except DomainError as exc:
        print(f'error: {exc}', file=sys.stderr)
        tidy_log_directory(log_dir, temporary, passed=False, made=made)
        return EXIT_REFUSED
    try:
        with StopSignals() as signals:
            code = run_in_domain(args, scenario, mode, duration, domain_id, log_dir, signals)
            return code
    finally:
        claim.release()
        tidy_log_directory(log_dir, temporary, passed=code == 0, made=made)


def tidy_log_directory(log_dir: Path, temporary: bool, passed: bool, made: bool) -> None:
    """After the run: a temporary log directory (no ``--out``, no ``--log-dir``) is removed
    when the run passed and kept, and named, when it did not; a log directory this run made
    and left empty (a run refused before its nodes started) is removed."""
    try:
        if temporary and passed:
            shutil.rmtree(log_dir, ignore_errors=True)
        elif made and log_dir.is_dir() and not any(log_dir.iterdir()):
            log_dir.rmdir()
        elif temporary:
            print(f'run: node logs kept in {log_dir}', file=sys.stderr)
    except OSError as exc:
        print(f'warning: could not tidy the log directory {log_dir}: {exc}', file=sys.stderr)


def placement_for(args: argparse.Namespace, mode: str) -> dict[str, list[int]]:
    """The CPUs per node of ``--pin`` (empty without it), said on stderr."""
    if not args.pin:
        return {}
    from friction_control.nodes.timing import loop_placement
    placement = loop_placement()
    if placement and mode == 'realtime':
        print('warning: --pin in realtime: the sampler shares its CPU with controller and '
              'reference, its wake-ups come later (see the README); meant for lockstep',
              file=sys.stderr)
    if placement:
        print(f'run: plant, controller and reference on CPU {placement["plant"]}, '
              f'recorder and collector on CPU {placement["recorder"]}', file=sys.stderr)
    else:
        print('run: --pin: only one CPU available, nothing to pin', file=sys.stderr)
    return placement


def realtime_setup(args: argparse.Namespace, scenario: Scenario, mode: str
                   ) -> dict[str, dict[str, Any]]:
    """The SCHED_FIFO priorities a realtime run gives its plant and controller where the
    scenario sets none and the OS permits it (not with ``--no-fifo``), said on stderr: under
    load from other processes they keep the quiet run's result (docs/reliability.md)."""
    if mode != 'realtime' or args.no_fifo:
        return {}
    overrides = realtime_priorities(scenario.values)
    if not overrides:
        return {}
    refusal = fifo_refusal()
    if refusal is not None:
        print(f'run: normal scheduling, SCHED_FIFO not permitted ({refusal}); the realtime '
              f'bound says whether the deadlines held', file=sys.stderr)
        return {}
    print('run: SCHED_FIFO for ' + ', '.join(
        f'the {name} (priority {v["realtime_priority"]})' for name, v in overrides.items())
        + ' (--no-fifo: normal scheduling)', file=sys.stderr)
    return overrides


def warn(event: Event) -> None:
    """An event as the watch finds it, on stderr."""
    print(f'{"note" if event.severity == "note" else "warning"}: {event.line()}',
          file=sys.stderr)


def launch(args: argparse.Namespace, scenario: Scenario, mode: str, duration: float,
           domain_id: int, log_dir: Path, signals: StopSignals,
           report: Callable[[Event], None] = warn) -> tuple[Launched, int, list[str]]:
    """The run, tried up to :data:`ATTEMPTS` times while the collector misses its start; the
    launch, the attempts made and the missed starts.

    :raises RunError: when the run fails (the last attempt's missed start included).
    """
    placement = placement_for(args, mode)
    overrides = realtime_setup(args, scenario, mode)
    missed_starts: list[str] = []
    for attempt in range(1, ATTEMPTS + 1):
        launcher = ProcessLauncher(scenario, args.scenario, mode=mode, duration=duration,
                                   domain_id=domain_id, log_dir=log_dir, out=args.out,
                                   recorder=args.recorder,
                                   placement=placement, overrides=overrides, report=report)
        signals.launcher = launcher
        if signals.signum is not None:
            launcher.interrupt(signals.signum)
        try:
            return launcher.run(), attempt, missed_starts
        except MissedStart as exc:
            if attempt == ATTEMPTS or signals.signum is not None:
                raise RunError(f'attempt {attempt} of {ATTEMPTS}: {exc}; giving up') from None
            missed_starts.append(str(exc))
            print(f'warning: attempt {attempt} of {ATTEMPTS}: {exc}; starting again',
                  file=sys.stderr)
            remove_output(args.out, args.recorder)
    raise AssertionError('unreachable: the last attempt returns or raises')


def run_in_domain(args: argparse.Namespace, scenario: Scenario, mode: str, duration: float,
                  domain_id: int, log_dir: Path, signals: StopSignals) -> int:
    """The run of :func:`execute` in ``domain_id`` (claimed by the caller); the exit code."""
    print(f'run: {mode}, {duration:g} s of {args.scenario} in ROS domain {domain_id}; node '
          f'logs in {log_dir}', file=sys.stderr)
    started = time.perf_counter()
    try:
        launched, attempt, missed_starts = launch(args, scenario, mode, duration, domain_id,
                                                  log_dir, signals)
    except RunError as exc:
        if signals.signum is not None:
            return interrupted_exit(signals.signum, None, args)
        print(f'error: {exc}', file=sys.stderr)
        return EXIT_FAILED
    if launched.interrupted is not None:
        return interrupted_exit(launched.interrupted, launched, args)
    if missed_starts:
        # Loud, once more after the run: a start-up that works only on a retry is a fault to
        # look into, not a success to scroll past.
        print(f'warning: RETRIED: the run needed {attempt} attempts ({len(missed_starts)} '
              f'missed start(s), see "missed_starts" in the metrics)', file=sys.stderr)
    rec, exits = launched.recording, launched.exits
    elapsed = time.perf_counter() - started
    columns = rec.columns(0 if mode == 'lockstep' else None)
    try:
        metrics: dict[str, Any] = compute_metrics(columns, args.window_start)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return EXIT_REFUSED
    allowed = set(args.allow) | ({'lockstep_timeouts'} if args.allow_timeouts else set())
    verdict = judge(launched.health, allowed)
    metrics.update({'scenario': args.scenario, 'mode': mode, 'samples_received':
                    len(rec.truth), 'unanswered_samples': rec.unanswered(),
                    'domain_id': domain_id, 'log_dir': str(log_dir), 'attempts': attempt,
                    'missed_starts': missed_starts,
                    'wall_time_s': elapsed, 'exit_codes': exits.codes,
                    'lockstep_timeouts': exits.lockstep_timeouts,
                    'recording_failure': exits.recording_failure,
                    'recording_missing': exits.recording_missing,
                    'stopped_by_signal': exits.signalled,
                    'verdict': {'code': verdict.code, 'summary': verdict.summary,
                                'accepted': verdict.accepted},
                    'health': launched.health.as_dict()})
    if args.out:
        metrics['output'] = args.out
        metrics['recorder'] = args.recorder
    if args.trajectory:
        write_trajectory_csv(columns, args.trajectory)
    print(json.dumps(metrics, indent=2) if args.json else format_metrics(text_metrics(metrics)))
    say_verdict(launched, verdict, log_dir, elapsed)
    if signals.signum is not None:  # a stop signal while the metrics were computed
        return signal_exit_code(signals.signum)
    return verdict.code


def text_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """The metrics as the text table shows them: the health section as its event counts and
    whether the realtime bound held."""
    shown = {k: v for k, v in metrics.items() if k not in ('health', 'verdict')}
    health = metrics['health']
    shown['events'] = ', '.join(f'{k} {n}' for k, n in sorted(health['counts'].items())) or \
        'none'
    if 'realtime_bound' in health:
        shown['realtime_bound_held'] = health['realtime_bound']['held']
    shown['verdict'] = metrics['verdict']['summary']
    return shown


def say_verdict(launched: Launched, verdict: Verdict, log_dir: Path, elapsed: float) -> None:
    """The run's done line on stderr: samples, wall time, the realtime deadlines against their
    bound, and the verdict; for lockstep timeouts, why they matter."""
    exits, health = launched.exits, launched.health
    if exits.recording_failure is not None:
        print(f'error: the recording is incomplete: {exits.recording_failure}', file=sys.stderr)
    timeouts = health.counts().get('lockstep_timeouts')
    if timeouts and exits.lockstep_timeouts:
        accepted = 'lockstep_timeouts' in verdict.accepted
        # A lockstep plant that stepped on without an answer integrated a stale force: the
        # run no longer reproduces simulate, whatever its metrics look like.
        print(f'{"warning" if accepted else "error"}: the plant timed out '
              f'{exits.lockstep_timeouts} times waiting for a command (lockstep_timeout_s): '
              f'this run does not reproduce simulate (see {log_dir}/plant.log)'
              + ('' if accepted else '; --allow-timeouts to accept it'), file=sys.stderr)
    line = (f'run: done: {len(launched.recording.truth)} of {launched.samples_expected} '
            f'samples in {elapsed:.1f} s')
    if health.deadlines is not None:
        held = health.bound_held()
        line += (f'; realtime bound {"held" if held else "NOT held"}: '
                 f'{health.deadlines.line()}')
    print(f'{line}; {verdict.summary}', file=sys.stderr)


def interrupted_exit(signum: int, launched: Launched | None, args: argparse.Namespace) -> int:
    """Say truly how far an interrupted run came and how its nodes ended; 128 + the signal."""
    name = signal.Signals(signum).name
    if launched is None:
        print(f'run: interrupted by {name} before the run started; every node started was '
              f'stopped', file=sys.stderr)
        return signal_exit_code(signum)
    truth = launched.recording.truth
    when = ('before sample 0' if launched.sim_time_s is None
            else f'at t = {launched.sim_time_s:.2f} s')
    codes = launched.exits.codes
    line = (f'run: interrupted by {name} in the {launched.phase} phase {when} '
            f'({len(truth)} of {launched.samples_expected} samples received); nodes stopped, '
            f'exit codes {codes}')
    if args.out and 'recorder' in codes:
        line += (f'; the recording {args.out} is finished, up to the stop' if codes['recorder']
                 == 0 else f'; the recorder exited with code {codes["recorder"]}')
    print(line, file=sys.stderr)
    return signal_exit_code(signum)
