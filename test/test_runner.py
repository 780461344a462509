"""``python -m friction_control run``: each node its own process, as ``ros2 run`` starts it."""
from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pytest

from friction_control.commands import run as runner
from friction_control.supervisor import domains
from friction_control.supervisor.collector import Recording
from friction_control.supervisor.launcher import Launched, NodeExits
from friction_control.supervisor.watch import Health, MissedStart
from friction_control.supervisor.node_logs import plant_rate, plant_warmed_up_rate
from friction_control.commands.cli import main
from friction_control.supervisor.domains import (claim_domain, DomainError, RUN_DOMAINS,
                                                 TEST_DOMAINS)
from friction_control.nodes.configured_node import UNKNOWN_NODE
from friction_control.nodes.plant_node import DONE_MESSAGE, STEPPING_MESSAGE, WARMED_UP_AFTER
from friction_control.sim.metrics import COLUMNS, compute_metrics
from friction_control.sim.scenario import Scenario
from friction_control.sim.simulation import simulate

from conftest import log_line_time, node_pid, REPO, scenario_path

pytestmark = pytest.mark.processes

RUN_TIMEOUT_S = 300  # bound on a hung run, never a timing assertion


def run(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'friction_control', 'run', *args], env=env,
                          cwd=REPO, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)


def run_against_simulate(path: Path, duration: float, args: list[str], env: dict[str, str]
                         ) -> tuple[subprocess.CompletedProcess, dict[str, np.ndarray]]:
    """``run`` the scenario; assert it started at the first attempt, received and answered
    every sample and that its metrics are ``simulate``'s; return the process and the offline
    columns."""
    proc = run([str(path), '--duration', str(duration), '--json', *args], env)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout)
    assert metrics['attempts'] == 1 and metrics['missed_starts'] == [], proc.stderr
    assert metrics['domain_id'] == int(env['ROS_DOMAIN_ID'])
    assert metrics['lockstep_timeouts'] == 0, proc.stderr
    want = simulate(Scenario.from_file(path), duration=duration)
    assert metrics['samples_received'] == len(want['t']) and metrics['unanswered_samples'] == 0
    for key, value in compute_metrics(want).items():
        if isinstance(value, float):
            assert metrics[key] == pytest.approx(value, abs=1e-9), key
    return proc, want


def test_run_as_processes_equals_simulate(tmp_path: Path, node_env: dict[str, str]) -> None:
    # written with numbers only ROS's reading of a parameter file takes as numbers (1e-2,
    # 1e-05: strings to YAML 1.1): run, its nodes and simulate read them alike
    text = scenario_path('paper_fig3_position_only').read_text().replace(
        'sample_period_s: 0.01', 'sample_period_s: 1e-2').replace(
        '      sine_frequency_rad_s: 1.25\n',
        '      sine_frequency_rad_s: 1.25\n    encoder:\n      position_noise_m: 1e-05\n')
    assert 'sample_period_s: 1e-2' in text and 'position_noise_m: 1e-05' in text
    path = tmp_path / 'ros_numerals.yaml'
    path.write_text(text)
    duration = 6.0
    csv = tmp_path / 'run.csv'
    began = time.monotonic()
    proc, want = run_against_simulate(
        path, duration, ['--trajectory', str(csv), '--log-dir', str(tmp_path / 'logs')],
        node_env)
    elapsed = time.monotonic() - began
    n = len(want['t'])
    assert json.loads(proc.stdout)['mode'] == 'lockstep'
    data = np.genfromtxt(csv, delimiter=',', names=True)
    assert list(data.dtype.names) == list(COLUMNS)
    for name in COLUMNS:
        np.testing.assert_allclose(data[name], want[name], rtol=0, atol=1e-9,
                                   equal_nan=True, err_msg=name)
    logs = tmp_path / 'logs'
    # The plant's done line carries the stepping rate the bench reads: its sample count is
    # simulate's; its steady-clock span lies inside the test's own clock around run, and the
    # span its rate implies is the one between the stamps rcutils put on the plant's log lines
    # at the first sample and after the last (another clock, other code): the plant reads its
    # clock a few lines before each of the two, so only a stall of the machine in those
    # microseconds could part them by more than the tolerance.
    log = (logs / 'plant.log').read_text()
    samples, wall, rate = plant_rate(log)
    assert samples == n and 0 < wall <= elapsed, (samples, wall, elapsed)
    assert rate >= (n - 1) / elapsed, (rate, n, elapsed)
    logged = log_line_time(log, DONE_MESSAGE) - log_line_time(log, STEPPING_MESSAGE)
    assert abs((n - 1) / rate - logged) <= 0.05 * logged + 0.05, (rate, n, logged)
    # and the rate after the warm-up, what bench sets against its baselines: its span is a
    # part of the whole one
    warm = plant_warmed_up_rate(log)
    assert warm is not None and 0 < (n - 1 - WARMED_UP_AFTER) / warm <= wall, (warm, wall)
    assert {'plant.log', 'controller.log', 'reference.log'} <= {p.name for p in logs.iterdir()}
    # each node's lines once: rcl's own log file (python3_<pid>_*.log) is not written
    assert {p.name for p in logs.iterdir()} == {'plant.log', 'controller.log', 'reference.log'}
    assert 'Traceback' not in proc.stderr


def test_a_temporary_log_directory_goes_after_a_passing_run(tmp_path: Path,
                                                            node_env: dict[str, str]) -> None:
    """Without --out and --log-dir the logs go to a temporary directory: gone after a
    passing run, so that runs leave no litter in the temporary folder (but for the domain
    lock files every run and test session on the host shares, which stay)."""
    from friction_control.supervisor.domains import LOCK_DIR
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    proc = run([str(scenario_path('paper_fig3_full_state')), '--duration', '0.5'],
               {**node_env, 'TMPDIR': str(tmp)})
    assert proc.returncode == 0, proc.stderr
    assert f'node logs in {tmp}/friction_control_run_' in proc.stderr
    assert [p.name for p in tmp.iterdir()] == [LOCK_DIR.name], proc.stderr


def test_a_node_that_dies_fails_the_run(tmp_path: Path, node_env: dict[str, str]) -> None:
    """A CPU this machine lacks passes the offline check (a list of CPU numbers) but the node
    refuses it when it pins itself."""
    text = scenario_path('paper_fig3_full_state').read_text().replace(
        '    g1: 2.0\n', '    g1: 2.0\n    cpu_affinity: [999]\n')
    assert 'cpu_affinity: [999]' in text
    path = tmp_path / 'missing_cpu.yaml'
    path.write_text(text)
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    proc = run([str(path), '--duration', '2'], {**node_env, 'TMPDIR': str(tmp)})
    assert proc.returncode == 1, proc.stderr
    assert 'node controller exited with code 2' in proc.stderr, proc.stderr
    assert 'cpu_affinity [999]: CPU [999] not available' in proc.stderr  # tail of its log
    # a failed run keeps its temporary logs, and says where
    kept = re.search(r'run: node logs kept in (\S+)', proc.stderr)
    assert kept, proc.stderr
    assert (Path(kept.group(1)) / 'controller.log').exists() and Path(kept.group(1)).parent == tmp


def test_a_refused_run_leaves_no_empty_log_directory(tmp_path: Path,
                                                     node_env: dict[str, str]) -> None:
    """Refused before any node starts, after its log directory was made (here: a domain id
    Fast DDS refuses): the empty directory goes again, with or without --out."""
    out = tmp_path / 'runs' / 'short.mcap'
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    env = {**node_env, 'ROS_DOMAIN_ID': '250', 'TMPDIR': str(tmp)}
    for args in (['--out', str(out)], []):
        proc = run([str(scenario_path('paper_fig3_full_state')), '--duration', '1', *args], env)
        assert proc.returncode == 2, proc.stderr
        assert 'ROS_DOMAIN_ID' in proc.stderr, proc.stderr
    assert not out.exists() and not (tmp_path / 'runs' / 'short.logs').exists()
    assert list(tmp.iterdir()) == []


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
    assert metrics['attempts'] == 1 and metrics['missed_starts'] == [], proc.stderr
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


# -- retries and domains, in process: the launcher replaced, no DDS ---------------------------
def fake_recording(path: Path, duration: float) -> Recording:
    """What a lockstep run of ``path`` delivers: simulate()'s samples, stamped."""
    cols = simulate(Scenario.from_file(path), duration=duration)
    rec = Recording()
    for k, t in enumerate(cols['t']):
        stamp = int(round(t * 1e9))
        rec.truth[stamp] = {key: float(cols[col][k]) for col, key in (
            ('x', 'x'), ('v', 'v'), ('tau1', 'tau1'), ('applied', 'applied_force'),
            ('friction', 'friction'), ('psi', 'psi'), ('psi_mean', 'psi_mean'),
            ('stuck_time', 'stuck_time'))}
        rec.state[stamp] = {'y': float(cols['y'][k]), 'psi_hat': float(cols['psi_hat'][k])}
        rec.command[stamp] = float(cols['tau2'][k])
    return rec


def run_in_process(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: Any,
                   missed: int, extra: Sequence[str] = ()) -> tuple[int, list[int], str, str]:
    """``main(['run', ...])`` with the launcher missing the start ``missed`` times, then
    delivering; its code, the domain of each attempt, stdout and stderr."""
    path = scenario_path('paper_fig3_full_state')
    used: list[int] = []

    class FakeLauncher:
        def __init__(self, scenario: Any, scenario_file: str, **kwargs: Any) -> None:
            self.domain_id = kwargs['domain_id']

        def interrupt(self, signum: int) -> None:
            raise AssertionError('no signal in these tests')

        def run(self) -> Launched:
            used.append(self.domain_id)
            # The domain is held (locked) while the run uses it: nobody else can claim it.
            with pytest.raises(DomainError):
                claim_domain(range(self.domain_id, self.domain_id + 1))
            if len(used) <= missed:
                raise MissedStart(f'start {len(used)} missed')
            rec = fake_recording(path, 1.0)
            return Launched(rec, Health(), NodeExits(codes={'plant': 0}), len(rec.truth))

    monkeypatch.setattr(runner, 'ProcessLauncher', FakeLauncher)
    code = main(['run', str(path), '--duration', '1', '--json', '--log-dir',
                 str(tmp_path / 'logs'), *extra])
    out, err = capsys.readouterr()
    return code, used, out, err


def test_a_retried_start_is_reported_loudly(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                            capsys: Any, domain_id: int) -> None:
    """Two missed starts: run succeeds at the third attempt, says so on stderr after each
    attempt and once more at the end, and the metrics carry the attempts and why."""
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    code, used, out, err = run_in_process(monkeypatch, tmp_path, capsys, missed=2)
    assert code == 0, err
    assert used == [domain_id] * 3
    metrics = json.loads(out)
    assert metrics['attempts'] == 3
    assert metrics['missed_starts'] == ['start 1 missed', 'start 2 missed']
    assert 'warning: attempt 1 of 3: start 1 missed; starting again' in err
    assert 'warning: attempt 2 of 3: start 2 missed; starting again' in err
    assert 'warning: RETRIED: the run needed 3 attempts (2 missed start(s)' in err
    # A first-attempt start says nothing of retries.
    code, _, out, err = run_in_process(monkeypatch, tmp_path, capsys, missed=0)
    assert code == 0 and json.loads(out)['attempts'] == 1 and 'RETRIED' not in err


def test_a_start_missed_every_time_fails_the_run(monkeypatch: pytest.MonkeyPatch,
                                                 tmp_path: Path, capsys: Any,
                                                 domain_id: int) -> None:
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    code, used, out, err = run_in_process(monkeypatch, tmp_path, capsys, missed=3)
    assert code == 1 and out == '' and len(used) == 3
    assert 'error: attempt 3 of 3: start 3 missed; giving up' in err


def test_run_claims_a_locked_domain_of_its_own(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                               capsys: Any) -> None:
    """ROS_DOMAIN_ID unset: run locks one of RUN_DOMAINS for the whole run (retries in the
    same one; the fake checks it is locked), never one another claimant holds, and gives it
    back at the end. Its own lock directory: holding the whole range in the real one would
    turn away the runs of anyone else on this machine."""
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    monkeypatch.setattr(domains, 'LOCK_DIR', tmp_path / 'locks')
    held = [claim_domain(RUN_DOMAINS, start=i) for i in range(len(RUN_DOMAINS) - 1)]
    try:
        free = (set(RUN_DOMAINS) - {c.domain_id for c in held}).pop()
        code, used, out, err = run_in_process(monkeypatch, tmp_path, capsys, missed=1)
        assert code == 0, err
        assert used == [free, free] and json.loads(out)['domain_id'] == free
        claim_domain(range(free, free + 1)).release()  # released after the run
        # With every id of the range held, run refuses to start rather than share one.
        last = claim_domain(range(free, free + 1))
        code, used, out, err = run_in_process(monkeypatch, tmp_path, capsys, missed=0)
        last.release()
        assert code == 2 and used == [] and 'no free ROS domain id in 100..200' in err
    finally:
        for claim in held:
            claim.release()


@pytest.mark.parametrize('value, message', [
    ('233', '233 is outside 0..232'), ('-1', '-1 is outside 0..232'),
    ('seven', "a domain id is an integer in 0..232, got 'seven'")])
def test_a_bad_ros_domain_id_is_refused(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                        capsys: Any, value: str, message: str) -> None:
    monkeypatch.setenv('ROS_DOMAIN_ID', value)
    code, used, out, err = run_in_process(monkeypatch, tmp_path, capsys, missed=0)
    assert code == 2 and used == [] and f'error: ROS_DOMAIN_ID: {message}' in err


def test_domain_claims_exclude_each_other_across_processes(tmp_path: Path) -> None:
    """A lock another process holds is skipped; the test and run ranges are disjoint and
    within what Fast DDS accepts."""
    ids = range(TEST_DOMAINS.start, TEST_DOMAINS.start + 2)
    holder = subprocess.Popen(
        [sys.executable, '-c', 'import sys; from pathlib import Path; '
         'from friction_control.supervisor.domains import claim_domain; '
         f'c = claim_domain(range({ids[0]}, {ids[0] + 1}), lock_dir=Path({str(tmp_path)!r})); '
         'print(c.domain_id, flush=True); sys.stdin.read()'],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=REPO,
        env={**os.environ, 'PYTHONPATH': str(REPO)})
    try:
        assert holder.stdout.readline().strip() == str(ids[0])
        with claim_domain(ids, lock_dir=tmp_path) as claim:
            assert claim.domain_id == ids[1]
            with pytest.raises(DomainError, match='no free ROS domain id'):
                claim_domain(ids, lock_dir=tmp_path)
    finally:
        holder.communicate(timeout=30)
    with claim_domain(ids, lock_dir=tmp_path) as claim:  # the holder's is free again
        assert claim.domain_id == ids[0]
    assert not set(TEST_DOMAINS) & set(RUN_DOMAINS) and max(RUN_DOMAINS) <= 232
    with pytest.raises(DomainError, match='not within 0..232'):
        claim_domain(range(230, 240), lock_dir=tmp_path)


def test_domain_for_run_takes_the_callers_id_or_claims_one(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """``run``, ``bench`` and the soak script take the caller's ``ROS_DOMAIN_ID`` as given
    (checked), else hold a claimed one: nobody else on this host gets it meanwhile. Either
    way a pipeline holds the id's pipeline lock: a second pipeline on it is refused, naming
    the holder; a test session's claim of the id is another lock, and ``bench`` (whose main
    job is a ``run`` of its own) takes none."""
    from friction_control.supervisor.domains import (BENCH_DOMAINS, claim_pipeline,
                                                     domain_for_run)
    monkeypatch.setattr(domains, 'LOCK_DIR', tmp_path / 'locks')
    refused = rf'ROS domain 7: another pipeline on this host \(pid {os.getpid()}\) is using it'
    with domain_for_run(BENCH_DOMAINS, {'ROS_DOMAIN_ID': '7'}) as given:
        assert given.domain_id == 7
        with pytest.raises(DomainError, match=refused):
            domain_for_run(BENCH_DOMAINS, {'ROS_DOMAIN_ID': '7'})
        claim_domain(range(7, 8)).release()
        domain_for_run(BENCH_DOMAINS, {'ROS_DOMAIN_ID': '7'}, pipeline=False).release()
    domain_for_run(BENCH_DOMAINS, {'ROS_DOMAIN_ID': '7'}).release()  # given back
    with pytest.raises(DomainError, match='outside 0..232'):
        domain_for_run(BENCH_DOMAINS, {'ROS_DOMAIN_ID': '300'})
    claim = domain_for_run(BENCH_DOMAINS, {})
    domain_id = claim.domain_id
    assert domain_id in BENCH_DOMAINS
    with claim:
        with pytest.raises(DomainError, match='no free ROS domain id'):
            claim_domain(range(domain_id, domain_id + 1))
        with pytest.raises(DomainError, match='another pipeline on this host'):
            claim_pipeline(domain_id)
    claim_domain(range(domain_id, domain_id + 1)).release()  # given back
    claim_pipeline(domain_id).close()


@pytest.mark.parametrize('kind', ['file', 'directory'])
def test_out_never_writes_over_or_among_existing_files(kind: str, tmp_path: Path,
                                                       node_env: dict[str, str]) -> None:
    """``--out`` naming an existing file or a non-empty directory is refused before any node
    starts (exit 2, naming it), and the user's files are left as they were."""
    users = tmp_path / 'mine.txt'
    users.write_text('keep me')
    out = users if kind == 'file' else tmp_path
    proc = run([str(scenario_path('paper_fig3_full_state')), '--duration', '0.2', '--out',
                str(out)], node_env)
    assert proc.returncode == 2, proc.stderr
    assert f'--out {out}:' in proc.stderr and 'node logs' not in proc.stderr, proc.stderr
    assert users.read_text() == 'keep me' and sorted(tmp_path.iterdir()) == [users]


def test_a_retry_removes_only_what_the_recorder_wrote(tmp_path: Path) -> None:
    """Between attempts the bag's files go; the (empty) directory the user gave stays, and a
    bare file goes (``output_refusal`` made sure nothing else was there)."""
    from friction_control.commands.run import output_refusal, remove_output
    bag = tmp_path / 'bag'
    bag.mkdir()
    assert output_refusal(str(bag)) is None  # empty: taken
    (bag / 'bag_0.mcap').write_bytes(b'x')
    (bag / 'metadata.yaml').write_text('y')
    assert 'not empty' in output_refusal(str(bag))
    remove_output(str(bag))
    assert bag.is_dir() and not any(bag.iterdir())
    bare = tmp_path / 'run.mcap'
    bare.write_bytes(b'x')
    remove_output(str(bare))
    assert not bare.exists() and sorted(tmp_path.iterdir()) == [bag]


def stepping_run(path: str, mode: str, duration: float, log_dir: Path,
                 env: dict[str, str]) -> subprocess.Popen:
    """``run --json`` of ``path`` started in the background, returned once its plant logs that
    it steps (bounded: 60 s)."""
    proc = subprocess.Popen(
        [sys.executable, '-m', 'friction_control', 'run', path, '--mode', mode, '--duration',
         str(duration), '--json', '--log-dir', str(log_dir)],
        env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    plant_log = log_dir / 'plant.log'
    deadline = time.monotonic() + 60.0
    while not (plant_log.exists() and 'stepping' in plant_log.read_text(errors='replace')):
        if proc.poll() is not None or time.monotonic() >= deadline:
            proc.kill()
            out, err = proc.communicate()
            raise AssertionError(f'run never stepped: {err}')
        time.sleep(0.1)
    return proc


def test_a_second_pipeline_on_the_same_domain_is_refused(tmp_path: Path,
                                                         node_env: dict[str, str]) -> None:
    """Two ``run`` commands with one exported ROS_DOMAIN_ID: the second finds the first's
    pipeline lock on the domain and is refused before it starts a node (exit 2, naming the
    first's pid); the first is not disturbed and reports its own results. (It used to rely
    on hearing the first's publishers: once in fifteen suite runs its collector heard none.
    A pipeline not started by the package is still heard from the graph.)"""
    path = str(scenario_path('paper_fig3_full_state'))
    first = stepping_run(path, 'realtime', 8.0, tmp_path / 'first', node_env)
    try:
        second = run([path, '--mode', 'realtime', '--duration', '8', '--log-dir',
                      str(tmp_path / 'second')], node_env)
        assert second.returncode == 2, second.stderr
        assert (f'ROS domain {node_env["ROS_DOMAIN_ID"]}: another pipeline on this host (pid '
                f'{first.pid})') in second.stderr, second.stderr
        assert 'another pipeline or a stranger shares this domain' in second.stderr
        assert not (tmp_path / 'second' / 'plant.log').exists(), 'the second started nodes'
        out, err = first.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if first.poll() is None:
            first.kill()
    metrics = json.loads(out)
    assert metrics['unanswered_samples'] == 0 and metrics['samples_received'] == 801
    # Undisturbed: no event of the watch but its notes, and (on a loaded shared machine,
    # the second run's start beside it) perhaps the realtime bound, which says so: exit 3.
    kinds = {e['kind'] for e in metrics['health']['events'] if e['severity'] != 'note'}
    assert kinds <= {'realtime_bound'}, metrics['health']['events']
    assert first.returncode == (3 if kinds else 0), err


@pytest.mark.parametrize('mode', ['realtime', 'lockstep'])
def test_a_second_controller_joining_mid_run_fails_the_run(tmp_path: Path, mode: str,
                                                           node_env: dict[str, str]) -> None:
    """A second controller process (same node name, same scenario file) started on the run's
    domain while the run steps: ``run`` names both publishers of /force_command and exits 1
    instead of reporting metrics mixed from two controllers' commands."""
    path = str(scenario_path('paper_fig3_full_state'))
    first = stepping_run(path, mode, 600.0 if mode == 'lockstep' else 60.0, tmp_path / 'run',
                         node_env)
    second = None
    try:
        with open(tmp_path / 'second.log', 'w') as log:
            second = subprocess.Popen(
                [sys.executable, '-m', 'friction_control.nodes.controller_node', '--ros-args',
                 '--params-file', path, '-p', f'timing_mode:={mode}',
                 '-p', f'use_sim_time:={"true" if mode == "lockstep" else "false"}'],
                env=node_env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
        out, err = first.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        for proc in (first, second):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    assert first.returncode == 1, err
    found = re.search(f'ROS domain {node_env["ROS_DOMAIN_ID"]}: 2 publishers on '
                      r'/force_command \((.*?)\), one expected', err)
    assert found, err
    # the second's node name may not have reached the graph yet when run counts its publisher
    assert sorted(found.group(1).split(', ')) in (['/controller', '/controller'],
                                                  ['/controller', UNKNOWN_NODE]), err
    assert 'another pipeline or a stranger shares this domain' in err
    assert not out.strip(), 'metrics reported for a run with two controllers'


LOCKSTEP_TIMEOUT_LOGGED = re.compile(r'no command for t = [\d.]+ s within [\d.]+ s \(wall\)')
"""The plant's warning on a lockstep timeout, logged (at most once a second) as it counts one."""


def stop_controller_until_the_plant_times_out(proc: subprocess.Popen, log_dir: Path) -> None:
    """Stop the controller of ``run`` ``proc`` (SIGSTOP) as soon as its plant steps, and
    continue it (SIGCONT) once the plant logs a lockstep timeout: a stopped controller answers
    nothing, so the plant, stepping, must time out; the stop ends at its first timeout (or at
    once, should an earlier one be logged already), a sample or two later. Returns early should
    the run end first (the test then fails on the counts it reports)."""
    plant_log = log_dir / 'plant.log'
    deadline = time.monotonic() + RUN_TIMEOUT_S

    def log() -> str:
        return plant_log.read_text(errors='replace') if plant_log.exists() else ''

    while STEPPING_MESSAGE not in log():
        if proc.poll() is not None or time.monotonic() >= deadline:
            return
        time.sleep(0.002)
    controller = node_pid(proc.pid, 'controller')
    os.kill(controller, signal.SIGSTOP)
    try:
        while not LOCKSTEP_TIMEOUT_LOGGED.search(log()):
            if proc.poll() is not None or time.monotonic() >= deadline:
                return
            time.sleep(0.001)
    finally:
        with contextlib.suppress(ProcessLookupError):  # gone with its run
            os.kill(controller, signal.SIGCONT)


RECORDER_STOP_S = 4.0
"""How long the recorder is stopped (SIGSTOP): more lockstep samples than a publisher keeps."""


def test_a_bag_short_of_what_the_pipeline_published_fails_the_run(
        tmp_path: Path, node_env: dict[str, str]) -> None:
    """The recorder stopped (SIGSTOP) for 4 s from the plant's first sample of a lockstep run
    of 3001 samples: its DDS readers acknowledge nothing meanwhile, so the publishers'
    1000-deep histories overwrite what it never got; the bag it finishes is valid but short.
    ``run`` counts the bag against what the pipeline published and fails (exit 1) with one
    ``recording_gaps`` event naming the topics; ``recording_missing`` is the bag's shortfall
    (before: exit 0, ok, the loss said only in the recorder's log)."""
    from friction_control.recording.reader import topic_counts
    out, logs = tmp_path / 'short.mcap', tmp_path / 'logs'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'friction_control', 'run',
         str(scenario_path('paper_fig3_full_state')), '--duration', '30', '--out', str(out),
         '--json', '--log-dir', str(logs)], env=node_env, cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        plant_log, deadline = logs / 'plant.log', time.monotonic() + RUN_TIMEOUT_S
        while not (plant_log.exists() and STEPPING_MESSAGE in plant_log.read_text(
                errors='replace')):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.002)
        recorder = node_pid(proc.pid, 'recorder')
        os.kill(recorder, signal.SIGSTOP)
        try:
            time.sleep(RECORDER_STOP_S)
        finally:
            os.kill(recorder, signal.SIGCONT)
        stdout, err = proc.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1, err[-4000:]
    metrics = json.loads(stdout)
    counts = topic_counts(out)
    missing = metrics['recording_missing']
    assert missing.get('/encoder', 0) > 0, (missing, counts, err[-4000:])
    assert missing['/encoder'] == 3001 - counts['/encoder']
    assert {t for t, n in missing.items() if n} == set(missing)
    gaps = [e for e in metrics['health']['events'] if e['kind'] == 'recording_gaps']
    assert len(gaps) == 1 and gaps[0]['severity'] == 'failure', metrics['health']
    assert f'{missing["/encoder"]} of 3001 /encoder messages' in gaps[0]['detail']
    assert 'recording_gaps' in err


def test_lockstep_timeouts_fail_the_run_unless_allowed(tmp_path: Path,
                                                       node_env: dict[str, str]) -> None:
    """A lockstep run whose plant timed out waiting for a command does not reproduce
    simulate: it says so and exits 3 (degraded; 0 with --allow-timeouts), its metrics and its
    health count them. The timeouts are made certain: the run's controller is stopped
    (SIGSTOP) from the plant's first sample until the plant has timed out, 200 samples before
    the end (lockstep_timeout_s at its least, 1 ms, keeps the stop short). The stop is to cost
    nothing but lockstep timeouts: command_timeout_s is off (a stop longer than it would also
    zero the force, another verdict kind), and no other kind but notes may show."""
    import yaml
    values = yaml.safe_load(scenario_path('paper_fig3_full_state').read_text())
    values['plant']['ros__parameters'].update(lockstep_timeout_s=0.001, command_timeout_s=0.0)
    path = tmp_path / 'impatient.yaml'
    path.write_text(yaml.safe_dump(values))
    for extra in ([], ['--allow-timeouts']):
        logs = tmp_path / f'logs{len(extra)}'
        proc = subprocess.Popen(
            [sys.executable, '-m', 'friction_control', 'run', str(path), '--duration', '2',
             '--json', '--log-dir', str(logs), *extra], env=node_env, cwd=REPO,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            stop_controller_until_the_plant_times_out(proc, logs)
            out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        plant_log = (logs / 'plant.log').read_text(errors='replace')
        metrics = json.loads(out)
        timeouts = metrics['lockstep_timeouts']
        assert isinstance(timeouts, int) and timeouts >= 1, (err, plant_log[-2000:])
        events = [e for e in metrics['health']['events'] if e['kind'] == 'lockstep_timeouts']
        assert sum(int(e['detail'].split()[0]) for e in events) == timeouts, events
        assert {e['kind'] for e in metrics['health']['events']
                if e['severity'] != 'note'} == {'lockstep_timeouts'}, metrics['health']
        said = f'the plant timed out {timeouts} times waiting for a command'
        if extra:
            assert proc.returncode == 0, err
            assert metrics['verdict']['accepted'] == ['lockstep_timeouts']
            assert f'warning: {said}' in err and 'does not reproduce simulate' in err
        else:
            assert proc.returncode == 3, err
            assert metrics['verdict']['summary'].startswith('degraded: lockstep_timeouts (')
            assert f'error: {said}' in err and 'does not reproduce simulate' in err
            assert '--allow-timeouts to accept it' in err


def test_the_plants_lockstep_timeouts_are_read_from_its_done_line() -> None:
    from friction_control.supervisor.node_logs import lockstep_timeouts
    log = (f'[INFO] [1.0] [plant]: {DONE_MESSAGE}101 samples to t = 1 s in 0.2 s wall (500.0 '
           'samples/s); 0 malformed commands dropped, 17 lockstep timeouts\n')
    assert lockstep_timeouts(log) == 17
    assert lockstep_timeouts('[INFO] [1.0] [plant]: peers matched: stepping\n') is None
