"""The command line as a user meets it first (issue 32, items 4 and 5): installed into the
README's venv as ``friction-control`` and runnable from any directory, the shipped scenarios
found by name, ``python -m friction_control`` the same, output folders made, and a reader that
leaves (``| head``) ending the command without a traceback.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from friction_control.commands.cli import EXIT_BROKEN_PIPE, EXIT_INTERRUPTED, find_config

from conftest import REPO

pytestmark = pytest.mark.processes

CONSOLE_SCRIPT = Path(sys.executable).with_name('friction-control')
TIMEOUT_S = 120


def elsewhere_env() -> dict[str, str]:
    """The user's environment in another directory: no PYTHONPATH naming the source tree."""
    env = dict(os.environ)
    env.pop('PYTHONPATH', None)
    return env


def test_the_console_script_runs_a_shipped_scenario_by_name_from_any_directory(
        tmp_path: Path) -> None:
    assert CONSOLE_SCRIPT.is_file(), (f"{CONSOLE_SCRIPT} missing: the README's venv installs "
                                      f'the package (requirements.txt: -e .)')
    trajectory = tmp_path / 'new' / 'folder' / 'fig3.csv'  # a folder that does not exist yet
    proc = subprocess.run([str(CONSOLE_SCRIPT), 'simulate', 'paper_fig3_full_state',
                           '--duration', '2', '--window-start', '1', '--json',
                           '--trajectory', str(trajectory)],
                          cwd=tmp_path, env=elsewhere_env(), capture_output=True, text=True,
                          timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout)
    assert metrics['samples'] == 101 and metrics['scenario'].endswith(
        'config/paper_fig3_full_state.yaml'), metrics
    assert trajectory.is_file() and trajectory.read_text().startswith('t,')
    usage = subprocess.run([str(CONSOLE_SCRIPT), '--help'], cwd=tmp_path, env=elsewhere_env(),
                           capture_output=True, text=True, timeout=TIMEOUT_S)
    assert usage.returncode == 0 and usage.stdout.startswith('usage: friction-control'), usage


def test_python_m_works_from_any_directory_too(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, '-m', 'friction_control', 'simulate',
                           'paper_fig3_position_only.yaml', '--duration', '1', '--window-start',
                           '0.5', '--json'], cwd=tmp_path, env=elsewhere_env(),
                          capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['samples'] == 51


def test_an_unknown_name_lists_the_shipped_scenarios(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, '-m', 'friction_control', 'simulate', 'paper_fig9'],
                          cwd=tmp_path, env=elsewhere_env(), capture_output=True, text=True,
                          timeout=TIMEOUT_S)
    assert proc.returncode == 2 and 'cannot read scenario file' in proc.stderr, proc.stderr
    assert 'paper_fig3_full_state' in proc.stderr and 'Traceback' not in proc.stderr


def test_names_are_found_in_their_folder_and_paths_stay_paths(tmp_path: Path) -> None:
    assert find_config('suite') == str(REPO / 'config' / 'suite')
    assert find_config('estimators_delta_noise', 'studies') == str(
        REPO / 'config' / 'studies' / 'estimators_delta_noise.yaml')
    assert find_config('config/ideal_control.yaml') == 'config/ideal_control.yaml'
    own = tmp_path / 'ideal_control.yaml'
    own.write_text('')
    os.chdir(tmp_path)
    try:  # a file of that name in the working directory is the user's, not the package's
        assert find_config('ideal_control.yaml') == 'ideal_control.yaml'
    finally:
        os.chdir(REPO)


@pytest.mark.parametrize('command', [
    ['simulate', 'paper_fig3_full_state', '--duration', '1', '--window-start', '0.5'],
    ['compare', 'paper_fig3_full_state', '--estimators', 'ideal', '--duration', '1',
     '--window-start', '0.5'],
])
def test_a_reader_that_leaves_ends_the_command_quietly(tmp_path: Path,
                                                       command: list[str]) -> None:
    """``friction-control ... | head``: the pipe closes before the command writes; it ends
    with 128 + SIGPIPE and no BrokenPipeError traceback."""
    proc = subprocess.Popen([sys.executable, '-m', 'friction_control', *command], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader left before the first line
    err = proc.stderr.read()
    code = proc.wait(timeout=TIMEOUT_S)
    assert code == EXIT_BROKEN_PIPE, (code, err)
    assert 'Traceback' not in err and 'BrokenPipeError' not in err, err


def test_a_ctrl_c_ends_a_command_with_130_and_no_traceback() -> None:
    """Ctrl-C in a command that has no handling of its own (a long ``simulate`` on the
    Python engine): 128 + SIGINT, one word on stderr, no KeyboardInterrupt traceback."""
    import signal
    import time
    proc = subprocess.Popen([sys.executable, '-m', 'friction_control', 'simulate',
                             'paper_fig3_full_state', '--duration', '3000', '--engine',
                             'python'], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == EXIT_INTERRUPTED, (proc.returncode, err)
    assert err.strip().endswith('interrupted') and 'Traceback' not in err, err


def test_compare_makes_the_folder_of_its_figure(tmp_path: Path) -> None:
    figure = tmp_path / 'figures' / 'compare.png'
    proc = subprocess.run([sys.executable, '-m', 'friction_control', 'compare',
                           'paper_fig3_full_state', '--estimators', 'ideal', 'pd', '--duration',
                           '2', '--window-start', '1', '--figure', str(figure)], cwd=REPO,
                          capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    assert figure.is_file() and figure.stat().st_size > 0
