"""Command line: ``friction-control <command> ...`` (or ``python -m friction_control``).

Each command lives in its own module exposing ``configure_parser(parser)`` and
``execute(args) -> int``; this file only dispatches, importing the module a command needs
(so ``simulate`` never imports rclpy), finds the package's own scenario and study files by
name (:func:`find_config`), and ends quietly when the reader of its output leaves
(``| head``).
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from friction_control.sim.parameters import NODE_NAMES

if TYPE_CHECKING:
    from friction_control.sim.scenario import Scenario

DESCRIPTION = ('A motion stage with friction (Coulomb, Stribeck, viscous, position-dependent '
               'load) and its on-line force-balance friction estimator: offline runs, ROS 2 '
               'pipelines recorded to MCAP, reports, comparisons and parameter studies. The '
               f'nodes themselves: ros2 run friction_control {{{",".join(NODE_NAMES)}}}.')
"""What ``--help`` tells a user (the module docstring above is for who reads the code)."""

COMMANDS = {
    'simulate': ('friction_control.commands.simulate', 'run a scenario offline, without ROS'),
    'run': ('friction_control.commands.run', 'run plant, controller and reference as ROS 2 '
            'processes'),
    'report': ('friction_control.commands.report', 'metrics and figures from an MCAP recording'),
    'replay': ('friction_control.commands.replay', 'how another estimator would have estimated '
               'the disturbance on a recording, offline'),
    'compare': ('friction_control.commands.compare', 'compare estimators and baselines offline'),
    'identify': ('friction_control.commands.identify', 'the friction model from a recording, as '
                 'the parameter file the controller takes'),
    'bench': ('friction_control.commands.bench', 'benchmarks: lockstep throughput, realtime '
              'timing, offline speed'),
    'sweep': ('friction_control.commands.sweep', 'a parameter study on Dask: resumable, '
              'results table, summary, figures'),
}


PACKAGE = 'friction_control'
CONSOLE_SCRIPT = 'friction-control'
"""The command pip installs (setup.py); ``python -m friction_control`` is the same."""


def config_dirs() -> list[Path]:
    """Where the package's own ``config/`` is: the source tree it runs from (a clone, an
    editable install), the share directory of a pip install into this Python's prefix, and
    the ament index's (a colcon workspace that is sourced)."""
    dirs = [Path(__file__).resolve().parents[2] / 'config',
            Path(sys.prefix) / 'share' / PACKAGE / 'config']
    if os.environ.get('AMENT_PREFIX_PATH'):
        try:
            from ament_index_python.packages import get_package_share_directory
            dirs.append(Path(get_package_share_directory(PACKAGE)) / 'config')
        except (ImportError, LookupError, OSError):  # PackageNotFoundError is a KeyError
            pass
    return list(dict.fromkeys(d for d in dirs if d.is_dir()))


def find_config(argument: str, folder: str = '') -> str:
    """``argument`` if it names a file or folder; else, a bare name (``paper_fig3_full_state``,
    ``suite``), the package's own one of that name in ``config/<folder>`` (with or without
    ``.yaml``), so that the shipped scenarios run from any directory. Unchanged when there is
    none (the command then says it cannot read it)."""
    path = Path(argument)
    if path.exists() or len(path.parts) != 1:
        return argument
    for base in config_dirs():
        for candidate in (base / folder / argument, base / folder / f'{argument}.yaml'):
            if candidate.exists():
                return str(candidate)
    return argument


def shipped_names(folder: str = '') -> list[str]:
    """The names :func:`find_config` knows in ``config/<folder>``."""
    dirs = config_dirs()
    return sorted({p.stem for p in (dirs[0] / folder).glob('*.yaml')}) if dirs else []


def output_folder_error(path: str | None) -> str | None:
    """Make the folder an output file goes into (as ``report`` makes its ``--out``), before
    the work, so that a missing folder costs nothing; why not, or None."""
    if not path:
        return None
    try:
        Path(path).resolve().parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f'{path}: cannot make its folder: {exc.strerror}'
    return None


def add_scenario_arguments(parser: argparse.ArgumentParser, optional: bool = False) -> None:
    """The arguments every scenario command shares: the file, duration, metric window, JSON
    (``optional``: the file may be left out, for an option that needs none)."""
    parser.add_argument('scenario', nargs='?' if optional else None,
                        help='scenario file (ROS 2 parameter YAML), e.g. '
                        'config/paper_fig3_full_state.yaml, or the name of a shipped one '
                        '(paper_fig3_full_state), found from any directory')
    parser.add_argument('--duration', type=float, default=None,
                        help="simulated time (s); default the scenario's duration_s")
    parser.add_argument('--window-start', type=float, default=None,
                        help='start of the metric window (s); default 20 s')
    parser.add_argument('--json', action='store_true', help='print metrics as JSON')


def load_scenario(args: argparse.Namespace) -> 'Scenario | None':
    """The scenario named by ``args``, checked with ``--duration``; None after printing why."""
    from friction_control.sim.scenario import Scenario, ScenarioError
    args.scenario = find_config(args.scenario)
    try:
        scenario = Scenario.from_file(args.scenario)
    except ScenarioError as exc:
        print(f'error: {exc}', file=sys.stderr)
        if not Path(args.scenario).exists() and shipped_names():
            print(f'(the shipped scenarios, by name from any directory: '
                  f'{", ".join(shipped_names())})', file=sys.stderr)
        return None
    if args.duration is not None and not args.duration > 0.0:
        print(f'error: --duration must be > 0 s, got {args.duration}', file=sys.stderr)
        return None
    return scenario


def program_name() -> str:
    """How the user called the command line: ``friction-control`` or ``python -m ...``."""
    return CONSOLE_SCRIPT if Path(sys.argv[0]).name == CONSOLE_SCRIPT else f'python -m {PACKAGE}'


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, object]]:
    parser = argparse.ArgumentParser(prog=program_name(), description=DESCRIPTION)
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    modules: dict[str, object] = {}
    for name, (module_name, help_text) in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue  # command not part of this build
        modules[name] = module
        module.configure_parser(sub.add_parser(name, help=help_text,  # type: ignore[attr-defined]
                                               description=help_text))
    return parser, modules


EXIT_INTERRUPTED = 130
"""The exit status of a command stopped by Ctrl-C (128 + SIGINT)."""
EXIT_BROKEN_PIPE = 141
"""The exit status of a command whose output's reader left (128 + SIGPIPE, as a shell reports
a Unix tool ended by it)."""


def main(argv: list[str] | None = None) -> int:
    try:
        parser, modules = build_parser()
        args = parser.parse_args(argv)  # --help prints too
        code = int(modules[args.command].execute(args) or 0)  # type: ignore[attr-defined]
        sys.stdout.flush()
    except BrokenPipeError:
        # ``... | head`` read what it wanted and left: end quietly, as Unix tools do, with
        # stdout on /dev/null so that the interpreter's last flush does not fail again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt:
        # Ctrl-C where a command does not handle it itself (simulate, compare, an import):
        # the shell's status for it, without a traceback
        print('interrupted', file=sys.stderr)
        return EXIT_INTERRUPTED
    return code


if __name__ == '__main__':
    sys.exit(main())
