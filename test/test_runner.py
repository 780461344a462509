"""``python -m friction_control run``: each node its own process, as ``ros2 run`` starts it."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from friction_control.commands.bench import plant_rate
from friction_control.sim.metrics import COLUMNS, compute_metrics
from friction_control.sim.scenario import Scenario
from friction_control.sim.simulation import simulate

from conftest import REPO, scenario_path

RUN_TIMEOUT_S = 300  # bound on a hung run, never a timing assertion


def run(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'friction_control', 'run', *args], env=env,
                          cwd=REPO, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)


def run_against_simulate(path: Path, duration: float, args: list[str], env: dict[str, str]
                         ) -> tuple[subprocess.CompletedProcess, dict[str, np.ndarray]]:
    """``run`` the scenario; assert it received and answered every sample and that its metrics
    are ``simulate``'s; return the process and the offline columns."""
    proc = run([str(path), '--duration', str(duration), '--json', *args], env)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout)
    want = simulate(Scenario.from_file(path), duration=duration)
    assert metrics['samples_received'] == len(want['t']) and metrics['unanswered_samples'] == 0
    for key, value in compute_metrics(want).items():
        if isinstance(value, float):
            assert metrics[key] == pytest.approx(value, abs=1e-9), key
    return proc, want


def test_run_as_processes_equals_simulate(tmp_path: Path, node_env: dict[str, str]) -> None:
    path = scenario_path('paper_fig3_position_only')
    duration = 6.0
    csv = tmp_path / 'run.csv'
    proc, want = run_against_simulate(
        path, duration, ['--trajectory', str(csv), '--log-dir', str(tmp_path / 'logs')],
        node_env)
    n = len(want['t'])
    assert json.loads(proc.stdout)['mode'] == 'lockstep'
    data = np.genfromtxt(csv, delimiter=',', names=True)
    assert list(data.dtype.names) == list(COLUMNS)
    for name in COLUMNS:
        np.testing.assert_allclose(data[name], want[name], rtol=0, atol=1e-9,
                                   equal_nan=True, err_msg=name)
    logs = tmp_path / 'logs'
    # The plant's done line carries the stepping rate the bench reads.
    samples, wall, rate = plant_rate((logs / 'plant.log').read_text())
    assert samples == n and wall > 0 and rate == pytest.approx((n - 1) / wall, rel=0.01)
    assert {'plant.log', 'controller.log', 'reference.log'} <= {p.name for p in logs.iterdir()}
    assert 'Traceback' not in proc.stderr


def test_a_node_that_dies_fails_the_run(tmp_path: Path, node_env: dict[str, str]) -> None:
    """A CPU this machine lacks passes the offline check (a list of CPU numbers) but the node
    refuses it when it pins itself."""
    text = scenario_path('paper_fig3_full_state').read_text().replace(
        '    g1: 2.0\n', '    g1: 2.0\n    cpu_affinity: [999]\n')
    assert 'cpu_affinity: [999]' in text
    path = tmp_path / 'missing_cpu.yaml'
    path.write_text(text)
    proc = run([str(path), '--duration', '2', '--log-dir', str(tmp_path / 'logs')], node_env)
    assert proc.returncode == 1, proc.stderr
    assert 'node controller exited with code 2' in proc.stderr, proc.stderr
    assert 'cpu_affinity [999]: CPU [999] not available' in proc.stderr  # tail of its log


def test_a_bad_scenario_is_rejected_before_starting(tmp_path: Path,
                                                    node_env: dict[str, str]) -> None:
    path = tmp_path / 'bad.yaml'
    path.write_text('controller:\n  ros__parameters:\n    gain_one: 2.0\n')
    proc = run([str(path)], node_env)
    assert proc.returncode == 2
    assert 'unknown parameter controller.ros__parameters.gain_one' in proc.stderr


def test_out_starts_the_recorder(tmp_path: Path, node_env: dict[str, str]) -> None:
    out = tmp_path / 'runs' / 'short.mcap'
    proc = run([str(scenario_path('paper_fig3_full_state')), '--duration', '1', '--json',
                '--out', str(out)], node_env)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout)
    assert metrics['output'] == str(out)
    assert out.stat().st_size > 0
    assert (tmp_path / 'runs' / 'short.logs' / 'recorder.log').exists()
    # Issue 13, item 7: every node, the recorder too, exited 0 by itself (exit_at_end).
    assert metrics['exit_codes'] == {'recorder': 0, 'reference': 0, 'controller': 0,
                                     'plant': 0}, proc.stderr
    assert metrics['stopped_by_signal'] == [], proc.stderr


@pytest.mark.skipif(len(__import__('os').sched_getaffinity(0)) < 2
                    if hasattr(__import__('os'), 'sched_getaffinity') else True,
                    reason='--pin needs Linux and at least two CPUs to separate')
def test_pinned_run_records_everything_and_equals_simulate(tmp_path: Path,
                                                           node_env: dict[str, str]) -> None:
    """run --pin: loop nodes on one CPU, recorder and collector on the others; same numbers,
    every sample in the bag and in the collector (the plant waits for both readers)."""
    from friction_control.commands.rigs.pipeline import recorded
    from friction_control.nodes.timing import loop_placement
    path = scenario_path('paper_fig3_full_state')
    duration = 20.0
    out = tmp_path / 'pinned.mcap'
    proc, want = run_against_simulate(
        path, duration, ['--pin', '--out', str(out), '--log-dir', str(tmp_path / 'logs')],
        node_env)
    n = len(want['t'])
    counts = recorded(out)['#count']
    assert all(counts[t] == n for t in ('/encoder', '/plant/ground_truth', '/force_command',
                                        '/reference', '/controller/state', '/clock')), counts
    placement = loop_placement()
    for name in ('plant', 'controller', 'reference', 'recorder'):
        log = (tmp_path / 'logs' / f'{name}.log').read_text()
        assert f'process pinned to CPU {placement[name]}' in log, name
    assert 'Traceback' not in proc.stderr
