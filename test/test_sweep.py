"""``sweep``: the study model (expansion, seeds, validation), a point against ``simulate``, the
journal, the outputs, and the execution on a real Dask engine: a ``dask scheduler`` with two
``dask worker`` processes on 127.0.0.1 against a serial run point for point, a worker killed
mid-study, a sweep interrupted (Ctrl-C, or killed with its cluster) and resumed.

Every process a test starts binds to 127.0.0.1 only, has no dashboard, and is killed in
``finally``; every wait is bounded. Timings are never asserted.
"""
from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest
import yaml

from friction_control.commands import sweep
from friction_control.commands.cli import main
from friction_control.sim.scenario import Scenario
from friction_control.sim.study import points as study_points
from friction_control.sim.study import (METRICS, Study, StudyError, aggregate, code_version,
                                        derive_seed, run_point, scenario_document, summarise)

from conftest import CONFIG, REPO

pytestmark = pytest.mark.processes

DASK = Path(sys.executable).with_name('dask')
WAIT_S = 120.0  # bound on every wait; never a timing assertion
BASE = str(CONFIG / 'paper_fig3_full_state.yaml')
IGNORED = ('wall_time_s', 'point')
"""Columns that may differ between two runs of the same point (the wall clock)."""


def study_dict(**changes: Any) -> dict[str, Any]:
    """A small study: 3 estimators x 2 sample periods x 4 seeds = 24 points of 30 s."""
    data: dict[str, Any] = {
        'name': 'small',
        'scenario': BASE,
        'window_start_s': 10.0,
        'set': {'shared.duration_s': 30.0, 'plant.encoder.position_noise_m': 1.0e-6,
                'plant.encoder.velocity_noise_m_s': 1.0e-4},
        'axes': [{'name': 'estimator',
                  'cases': {'force_balance': {'controller.estimator': 'force_balance'},
                            'eso': {'controller.estimator': 'eso'},
                            'predictive': {'controller.estimator': 'predictive'}}},
                 {'parameter': 'shared.sample_period_s', 'values': [0.005, 0.01]}],
        'seeds': {'replicates': 4, 'parameters': ['plant.encoder.seed']},
        'metrics': ['rms_tracking_error_m', 'control_total_variation_n', 'wall_time_s'],
        'summary': {'metric': 'rms_tracking_error_m', 'by': 'estimator'},
        'figures': [{'name': 'map', 'metrics': ['rms_tracking_error_m'],
                     'x': 'shared.sample_period_s', 'y': 'estimator', 'log': True}],
    }
    data.update(changes)
    return data


def write_study(path: Path, **changes: Any) -> Path:
    path.write_text(yaml.safe_dump(study_dict(**changes), sort_keys=False))
    return path


def comparable(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {r['point_id']: {k: v for k, v in r.items() if k not in IGNORED} for r in rows}


# -- the study model ---------------------------------------------------------------------------
def test_axes_expand_in_order_with_grids_and_cases() -> None:
    study = Study.from_dict(study_dict(axes=[
        {'name': 'law', 'cases': {'paper': {}, 'pd': {'controller.law': 'pd'}}},
        {'parameter': 'shared.sample_period_s',
         'grid': {'start': 0.001, 'stop': 0.1, 'num': 3, 'scale': 'log'}},
        {'parameter': 'controller.g1', 'grid': {'start': 1.0, 'stop': 3.0, 'num': 3}}],
        seeds=None, summary=None, figures=None))
    points = study.points()
    assert study.size == len(points) == 2 * 3 * 3
    assert [p.index for p in points] == list(range(18))
    periods = [p.assignments['shared.sample_period_s'] for p in points]
    assert periods[:9:3] == pytest.approx([0.001, 0.01, 0.1])
    assert [p.assignments['controller.g1'] for p in points[:3]] == [1.0, 2.0, 3.0]
    # a case that sets nothing runs the base value, and the row says which
    assert points[0].labels['law'] == 'paper' and points[9].labels['law'] == 'pd'
    assert points[0].assignments['controller.law'] == 'force_balance'
    assert points[9].assignments['controller.law'] == 'pd'
    assert len({p.point_id for p in points}) == 18


def test_seeds_derive_from_the_point_never_from_the_run() -> None:
    study = Study.from_dict(study_dict())
    points = study.points()
    again = Study.from_dict(study_dict()).points()
    assert [p.point_id for p in points] == [p.point_id for p in again]
    seed = {(p.labels['estimator'], p.assignments['shared.sample_period_s'],
             p.labels['replicate']): p.assignments['plant.encoder.seed'] for p in points}
    # common random numbers: a replicate has one noise realisation across the other axes
    for replicate in range(4):
        assert len({s for (_, _, r), s in seed.items() if r == replicate}) == 1
    assert len({s for (_, _, r), s in seed.items()}) == 4
    assert seed[('eso', 0.01, 2)] == derive_seed('plant.encoder.seed', 2)
    # independent seeds: every point draws its own
    own = Study.from_dict(study_dict(seeds={'replicates': 4, 'independent': True,
                                            'parameters': ['plant.encoder.seed']})).points()
    assert len({p.assignments['plant.encoder.seed'] for p in own}) == len(own)
    # a point keeps its id (and so its result) when an axis gains a value, in any order
    grown = study_dict()
    grown['axes'][1]['values'] = [0.02, 0.01, 0.005]
    ids = {p.point_id for p in Study.from_dict(grown).points()}
    assert {p.point_id for p in points} < ids
    # ... and loses it when the base changes
    changed = study_dict()
    changed['set'] = dict(changed['set'], **{'controller.g1': 3.0})
    changed_ids = {p.point_id for p in Study.from_dict(changed).points()}
    assert not {p.point_id for p in points} & changed_ids


@pytest.mark.parametrize('sampler', ['random', 'latin_hypercube'])
def test_sampled_axes_are_reproducible_and_in_range(sampler: str) -> None:
    def axis(seed: int) -> dict[str, Any]:
        return {'name': 'mismatch', 'sample': sampler, 'count': 10, 'seed': seed,
                'parameters': {'controller.model.beta1_n': {'low': 0.5, 'high': 1.5},
                               'controller.eso.bandwidth_rad_s': {'low': 10.0, 'high': 1000.0,
                                                                  'scale': 'log'}}}

    def samples(seed: int) -> list[tuple[float, float]]:
        s = Study.from_dict(study_dict(axes=[axis(seed)], seeds=None, summary=None,
                                       figures=None))
        return [(p.assignments['controller.model.beta1_n'],
                 p.assignments['controller.eso.bandwidth_rad_s']) for p in s.points()]

    first = samples(7)
    assert first == samples(7) and first != samples(8)
    assert all(0.5 <= b <= 1.5 and 10.0 <= w <= 1000.0 for b, w in first)
    if sampler == 'latin_hypercube':  # one sample in each tenth of each range (log for w)
        assert sorted(int((b - 0.5) / 0.1) for b, _ in first) == list(range(10))
        assert sorted(int(math.log10(w / 10.0) / 0.2) for _, w in first) == list(range(10))


BAD = [
    ({'axes': [{'parameter': 'controller.no_such', 'values': [1]}]},
     'unknown parameter controller.no_such'),
    ({'axes': [{'parameter': 'recorder.output', 'values': ['x']}]}, 'section must be one of'),
    ({'axes': [{'parameter': 'shared.sample_period_s', 'values': [0.01, 5.0]}]},
     'sample_period_s: must be <= 1.0'),
    ({'axes': [{'parameter': 'plant.encoder.position_noise_m', 'values': ['1e-6']}]},
     'a number in quotes is a string'),
    ({'axes': [{'parameter': 'controller.estimator', 'values': ['luenberger']}]},
     "must be one of ['force_balance'"),
    ({'axes': [{'parameter': 'controller.g1', 'values': [1.0, 1.0]}]}, 'has a value twice'),
    # a /** parameter under a node's name reaches that node alone under ROS: never renamed
    ({'axes': [{'parameter': 'plant.mass_kg', 'values': [1.0, 3.0]}]},
     'plant.mass_kg: mass_kg is a /** parameter, which every node reads: address it as '
     'shared.mass_kg'),
    ({'axes': [{'parameter': 'controller.g1', 'values': [1.0]},
               {'name': 'x', 'cases': {'a': {'controller.g1': 2.0}}}]},
     'controller.g1 is set by both'),
    ({'axes': [{'parameter': 'controller.estimator', 'grid': {'start': 0, 'stop': 1,
                                                              'num': 2}}]},
     'not a real-valued parameter'),
    ({'axes': [{'cases': {'a': {}}}]}, 'needs a name'),
    ({'axes': []}, 'non-empty list of axes'),
    ({'seeds': {'replicates': 2, 'parameters': ['controller.g1']}}, 'not a seed parameter'),
    ({'seeds': {'replicates': 0, 'parameters': ['plant.encoder.seed']}}, 'replicates'),
    ({'metrics': ['rms_error']}, 'metrics: a non-empty list from'),
    ({'summary': {'metric': 'stuck_fraction', 'by': 'estimator'}}, 'not a kept metric'),
    ({'summary': {'metric': 'rms_tracking_error_m', 'by': 'nothing'}}, 'is not an axis'),
    ({'figures': [{'name': 'f', 'metric': 'rms_tracking_error_m', 'x': 'estimator',
                   'y': 'estimator'}]}, 'must be different axes'),
    ({'scenario': 'no_such.yaml'}, 'cannot read scenario file'),
    ({'speed': 'fast'}, "unknown key 'speed'"),
    ({'axes': [{'parameter': 'controller.g1', 'grid': {'start': 1.0, 'stop': 2.0,
                                                       'num': 1001}},
               {'parameter': 'controller.g2', 'grid': {'start': 1.0, 'stop': 2.0,
                                                       'num': 1001}}]},
     'at most 1000000'),
]


@pytest.mark.parametrize('changes,message', BAD, ids=[m for _, m in BAD])
def test_a_bad_study_fails_naming_the_key(changes: dict[str, Any], message: str) -> None:
    data = study_dict(**changes)
    if 'axes' in changes:
        data.update(summary=None, figures=None)
    with pytest.raises(StudyError) as info:
        Study.from_dict(data, source='bad.yaml')
    assert message in str(info.value) and 'bad.yaml' in str(info.value)


def test_metrics_are_what_simulate_prints_and_a_point_is_a_simulate_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The point's scenario, written out as a scenario file and given to ``simulate``,
    prints exactly the point's metrics: one implementation of every numeric step."""
    path = write_study(tmp_path / 'short.yaml', window_start_s=4.0,
                       set={'shared.duration_s': 12.0, 'plant.encoder.position_noise_m': 1.0e-6})
    study = Study.from_file(path)
    point = study.points()[7]
    row = run_point(study.task(point, code_version()))
    assert row['status'] == 'ok', row
    scenario = tmp_path / 'point.yaml'
    scenario.write_text(yaml.safe_dump(scenario_document(study.point_scenario(point))))
    capsys.readouterr()
    assert main(['simulate', str(scenario), '--json', '--window-start', '4']) == 0
    printed = json.loads(capsys.readouterr().out)
    assert set(printed) - {'scenario', 'engine'} == set(METRICS)
    for name in METRICS:
        if name != 'wall_time_s':
            assert row[name] == printed[name], name
    # the document is the scenario: read back, it has the same values
    assert Scenario.from_file(scenario).values == study.point_scenario(point).values
    # --show-point prints that same file, by id or by number
    for which in (point.point_id, '7'):
        assert main(['sweep', str(path), '--show-point', which]) == 0
        assert yaml.safe_load(capsys.readouterr().out) == yaml.safe_load(scenario.read_text())


def test_a_failing_point_is_recorded_with_its_reason(
        monkeypatch: pytest.MonkeyPatch) -> None:
    study = Study.from_dict(study_dict(axes=[{'name': 'case', 'cases': {
        'fine': {},
        'no_velocity_sensor': {'shared.measure_velocity': False},
        'unstable': {'controller.g1': 2000.0, 'controller.g2': 1.0e6,
                     'shared.sample_period_s': 0.02}}}],
        seeds=None, summary=None, figures=None, set={'shared.duration_s': 12.0}))
    rows = [run_point(study.task(p, code_version())) for p in study.points()]
    assert [r['status'] for r in rows] == ['ok', 'failed', 'unstable']
    assert 'full_state but measure_velocity is false' in rows[1]['error']
    assert rows[2]['error'].startswith('CommandDivergedError: the loop diverged: ')
    # a diverged loop is the point's result: final, also when the failed ones are retried
    assert sweep.is_final(rows[2], retry_failed=True)
    assert not sweep.is_final(rows[1], retry_failed=True)
    # a metric that comes out NaN fails the point too, and says which
    real = study_points.compute_metrics

    def nan_metrics(*args: Any, **kwargs: Any) -> dict[str, Any]:
        return dict(real(*args, **kwargs), rms_tracking_error_m=math.nan)

    monkeypatch.setattr(study_points, 'compute_metrics', nan_metrics)
    nan_row = run_point(study.task(study.points()[0], code_version()))
    assert nan_row['status'] == 'failed'
    assert nan_row['error'] == 'non-finite metrics: rms_tracking_error_m=nan'
    # a worker with other code does not compute, and its row is not final
    other = run_point(study.task(study.points()[0], 'other'))
    assert other['status'] == 'lost' and not sweep.is_final(other)


def test_journal_skips_a_torn_line_and_appends_on_a_new_one(tmp_path: Path) -> None:
    path = tmp_path / 'points.jsonl'
    journal = sweep.Journal(path)
    journal.append({'point_id': 'a', 'status': 'ok'})
    journal.close()
    with path.open('a') as f:
        f.write('{"point_id": "b", "sta')  # the driver killed mid-write
    journal = sweep.Journal(path)
    assert set(journal.read()) == {'a'} and journal.skipped == 1
    journal.append({'point_id': 'c', 'status': 'failed'})
    journal.append({'point_id': 'a', 'status': 'lost'})  # a later row replaces an earlier
    journal.close()
    rows = sweep.Journal(path).read()
    assert {k: v['status'] for k, v in rows.items()} == {'a': 'lost', 'c': 'failed'}


def test_summary_ranks_per_cell_and_never_averages_survivors() -> None:
    study = Study.from_dict(study_dict())
    rows = []
    for p in study.points():
        error = {'force_balance': 3.0, 'eso': 1.0, 'predictive': 2.0}[p.labels['estimator']]
        failed = p.labels['estimator'] == 'eso' and p.assignments['shared.sample_period_s'] == 0.01
        rows.append({'status': 'failed' if failed and p.labels['replicate'] == 3 else 'ok',
                     'rms_tracking_error_m': error * p.assignments['shared.sample_period_s'],
                     **p.labels, **p.assignments})
    means = aggregate(rows, 'rms_tracking_error_m', ('estimator', 'shared.sample_period_s'))
    assert means[('eso', 0.005)] == pytest.approx(0.005)
    assert math.isnan(means[('eso', 0.01)])  # one of four replicates failed
    summary = {r['shared.sample_period_s']: r for r in summarise(study, rows)}
    assert summary[0.005]['best'] == 'eso' and summary[0.005]['runner_up'] == 'predictive'
    assert summary[0.01]['best'] == 'predictive' and summary[0.01]['unranked'] == 'eso'
    text = sweep.summary_text(study, list(summary.values()))
    assert 'cells won: eso 1/2, predictive 1/2' in text


def test_progress_shows_done_rate_and_eta() -> None:
    stream = io.StringIO()
    bar = sweep.Progress(10, 4, stream=stream, interval_s=0.0)
    bar.started -= 2.0
    bar.update('ok')
    bar.update('failed')
    bar.update('lost')
    line = stream.getvalue().splitlines()[-1]
    assert line.startswith('sweep: 6/10 points (60 %), 1.5 points/s, ETA 3 s')
    assert line.endswith('1 failed, 1 lost')


def test_batches_hold_half_a_second_of_points_and_shrink_to_an_even_share() -> None:
    batcher = sweep.Batcher()
    assert batcher.size(1000, 4) == 1  # nothing measured yet: a point's cost is unknown
    batcher.measured([{'wall_time_s': 0.02}, {'wall_time_s': 0.03}, {'wall_time_s': None},
                      {'status': 'failed'}, {'wall_time_s': math.nan}])
    assert batcher.size(1000, 4) == int(sweep.TARGET_BATCH_S / 0.025) == 20
    assert batcher.size(41, 4) == 11  # the last 41 over 4 slots: ceil(41 / 4)
    assert batcher.size(3, 4) == 1
    batcher.measured([{'wall_time_s': 1e-6}] * 1000)  # tiny points: capped
    assert batcher.size(10 ** 6, 4) == sweep.MAX_BATCH
    slow = sweep.Batcher()
    slow.measured([{'wall_time_s': 5.0}])  # a point longer than a batch: one at a time
    assert slow.size(1000, 4) == 1


# -- a whole sweep, serially -------------------------------------------------------------------
@pytest.fixture(scope='module')
def serial(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """The small study run serially in this process: the reference, by point id."""
    out = tmp_path_factory.mktemp('serial')
    study = Study.from_dict(study_dict())
    outcome = sweep.run_sweep(study, out, runner='serial', progress=False, log=lambda _: None)
    assert outcome.complete and outcome.count('ok') == 24
    sweep.write_outputs(study, outcome, out, 'parquet', figures=False)
    return comparable(sweep.read_table(out / 'results.parquet'))


def test_serial_sweep_writes_table_summary_and_figure_and_resumes_to_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        serial: dict[str, dict[str, Any]]) -> None:
    path = write_study(tmp_path / 'small.yaml')
    out = tmp_path / 'out'
    assert main(['sweep', str(path), '--out', str(out), '--serial', '--no-progress',
                 '--format', 'csv']) == 0
    text = capsys.readouterr().out
    assert 'sweep small: 24 ok, 0 unstable, 0 failed, 0 lost, 0 missing of 24 points' in text
    assert 'cells won:' in text
    rows = sweep.read_table(out / 'results.csv')
    assert len(rows) == 24 and [int(r['point']) for r in rows] == list(range(24))
    assert list(rows[0])[:6] == ['point', 'point_id', 'status', 'error', 'estimator',
                                 'replicate']
    assert {'controller.estimator', 'shared.sample_period_s', 'plant.encoder.seed',
            'rms_tracking_error_m', 'control_total_variation_n'} <= set(rows[0])
    for row in rows:  # CSV is text: the values print as the Parquet reference's
        ref = serial[row['point_id']]
        assert float(row['rms_tracking_error_m']) == ref['rms_tracking_error_m']
    assert (out / 'summary.csv').is_file() and (out / 'map.png').stat().st_size > 0
    assert main(['sweep', str(path), '--out', str(out), '--serial', '--no-progress']) == 0
    captured = capsys.readouterr()
    assert '24 already in' in captured.err and 'computed 0' in captured.out
    assert comparable(sweep.read_table(out / 'results.parquet')) == serial


def test_a_second_sweep_on_the_same_output_is_refused(tmp_path: Path) -> None:
    with sweep.locked(tmp_path):
        with pytest.raises(sweep.SweepError, match='another sweep is writing here'):
            with sweep.locked(tmp_path):
                pass


# -- on a real Dask engine ---------------------------------------------------------------------
def wait_until(what: str, ready: Callable[[], bool], timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not ready():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout_s:g} s waiting for {what}')
        time.sleep(0.05)


def env() -> dict[str, str]:
    e = dict(os.environ)
    e['PYTHONPATH'] = os.pathsep.join(filter(None, [str(REPO), e.get('PYTHONPATH')]))
    return e


def kill(proc: subprocess.Popen[bytes], sig: int = signal.SIGKILL) -> None:
    """Signal the process group ``proc`` leads (its nanny's worker too) and reap it."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=30)


@contextlib.contextmanager
def processes(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen[bytes]]]:
    """Start processes (each its own group, output in tmp_path); all killed on exit."""
    started: list[subprocess.Popen[bytes]] = []

    def start(name: str, *argv: str) -> subprocess.Popen[bytes]:
        log = (tmp_path / f'{name}.log').open('wb')
        proc = subprocess.Popen(list(argv), cwd=tmp_path, env=env(), stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
        log.close()
        started.append(proc)
        return proc

    try:
        yield start
    finally:
        for proc in reversed(started):
            kill(proc)


def dask_cluster(start: Callable[..., subprocess.Popen[bytes]], tmp_path: Path,
                 workers: int = 2) -> tuple[str, list[subprocess.Popen[bytes]]]:
    """A ``dask scheduler`` and ``workers`` single-threaded ``dask worker`` processes, all on
    127.0.0.1 with no dashboard; their address once every worker has joined."""
    if not DASK.exists():
        pytest.skip(f'dask not installed next to {sys.executable}')
    info = tmp_path / 'scheduler.json'
    loopback = ['--host', '127.0.0.1', '--no-dashboard', '--dashboard-address', '127.0.0.1:0']
    start('scheduler', str(DASK), 'scheduler', '--port', '0', '--scheduler-file', str(info),
          *loopback)
    wait_until('the scheduler file', lambda: info.exists() and info.stat().st_size > 0)
    address = json.loads(info.read_text())['address']
    assert address.startswith('tcp://127.0.0.1:'), address
    procs = [start(f'worker{i}', str(DASK), 'worker', address, '--nworkers', '1',
                   '--nthreads', '1', '--name', f'w{i}', '--death-timeout', '60',
                   '--local-directory', str(tmp_path / f'w{i}'), *loopback)
             for i in range(workers)]
    from distributed import Client
    with Client(address, timeout=60, set_as_default=False) as client:
        client.wait_for_workers(workers, timeout=WAIT_S)
    return address, procs


def journal_rows(out: Path) -> list[str]:
    path = out / sweep.JOURNAL
    return path.read_text().splitlines() if path.exists() else []


def sweep_argv(path: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, '-m', 'friction_control', 'sweep', str(path), '--out', str(out),
            '--no-progress', *extra]


def test_the_local_cluster_listens_on_loopback_only() -> None:
    psutil = pytest.importorskip('psutil')
    with sweep.dask_client(None, 2) as client:
        client.wait_for_workers(2, timeout=WAIT_S)
        me = psutil.Process()
        listening = [(p.pid, c.laddr) for p in [me, *me.children(recursive=True)]
                     for c in p.net_connections(kind='inet')
                     if c.status == psutil.CONN_LISTEN]
    # the scheduler, its HTTP routes (no dashboard) and two nannies here; each worker's two
    assert len(listening) >= 4
    assert all(addr.ip == '127.0.0.1' for _, addr in listening), listening
    assert all(addr.port != 8787 for _, addr in listening), listening


@contextlib.contextmanager
def swept_on_a_cluster(tmp_path: Path) -> Iterator[
        tuple[Path, str, list[subprocess.Popen[bytes]], subprocess.Popen[bytes]]]:
    """The small study swept on a Dask scheduler with two workers, each its own process: the
    output directory, the scheduler's address, the workers and the running sweep; every
    process is killed on leaving."""
    path = write_study(tmp_path / 'small.yaml')
    out = tmp_path / 'out'
    with processes(tmp_path) as start:
        address, workers = dask_cluster(start, tmp_path)
        proc = start('sweep', *sweep_argv(path, out, '--scheduler', address))
        yield out, address, workers, proc


def numba_loaded() -> bool:
    return 'numba' in sys.modules


@pytest.mark.parametrize('engine', ['compiled', 'python'])
def test_workers_warm_up_on_the_studys_engine_before_any_point(engine: str) -> None:
    """Before the first batch every worker of the cluster runs a point of the study for two
    samples: on the compiled engine that imports numba and loads the loop in all workers at
    once (not inside a point, whose time would then mislead the batch sizes); on the Python
    engine numba stays out."""
    study = Study.from_dict(study_dict(engine=engine, seeds=None))
    task = study.task(study.points()[0], code_version())
    with sweep.dask_client(None, 2) as client:
        client.wait_for_workers(2, timeout=WAIT_S)
        assert not any(client.run(numba_loaded).values())
        assert sweep.warm_workers(client, task) > 0
        loaded = client.run(numba_loaded)
    assert len(loaded) == 2 and all(v == (engine == 'compiled') for v in loaded.values())
    broken = dataclasses.replace(task, assignments={'controller.g1': -1.0})
    assert study_points.warm_up(broken) >= 0  # the point's own row says what is wrong


def trim_threshold() -> str | None:
    return os.environ.get('MALLOC_TRIM_THRESHOLD_')


def test_local_workers_start_without_the_nannys_malloc_trim_threshold() -> None:
    """Dask's nanny would start each worker with MALLOC_TRIM_THRESHOLD_=65536, which makes
    glibc map and fault in every large array afresh (points 10-20 % slower); the local
    cluster's workers start without it, and with Dask's other settings of theirs."""
    import dask
    assert dask.config.get(f'{sweep.cluster.PRE_SPAWN_ENVIRON}.MALLOC_TRIM_THRESHOLD_')
    with sweep.dask_client(None, 1) as client:
        client.wait_for_workers(1, timeout=WAIT_S)
        seen = client.run(trim_threshold)
        threads = client.run(lambda: os.environ.get('OMP_NUM_THREADS'))
    assert list(seen.values()) == [os.environ.get('MALLOC_TRIM_THRESHOLD_')], seen
    assert list(threads.values()) == ['1'], threads


def test_scheduler_and_two_workers_give_the_serial_table(
        tmp_path: Path, serial: dict[str, dict[str, Any]]) -> None:
    with swept_on_a_cluster(tmp_path) as (out, address, _, proc):
        assert proc.wait(timeout=WAIT_S) == 0, (tmp_path / 'sweep.log').read_text()
    log = (tmp_path / 'sweep.log').read_text()
    assert f'to compute on the Dask scheduler {address}' in log
    assert comparable(sweep.read_table(out / 'results.parquet')) == serial
    # both workers took part
    for name in ('worker0', 'worker1'):
        assert 'Starting established connection' in (tmp_path / f'{name}.log').read_text()


def test_a_worker_killed_mid_study_loses_no_point(
        tmp_path: Path, serial: dict[str, dict[str, Any]]) -> None:
    with swept_on_a_cluster(tmp_path) as (out, _, workers, proc):
        wait_until('three finished points', lambda: len(journal_rows(out)) >= 3
                   or proc.poll() is not None)
        assert proc.poll() is None and len(journal_rows(out)) < 24, 'study ended too soon'
        kill(workers[1])  # the worker and its nanny, SIGKILL: its running point is lost
        assert proc.wait(timeout=WAIT_S) == 0, (tmp_path / 'sweep.log').read_text()
        removed = [line for line in (tmp_path / 'scheduler.log').read_text().splitlines()
                   if 'Remove worker' in line]  # read while w0 still runs
    assert len(removed) == 1 and 'name: w1' in removed[0], removed  # w1 gone mid-study
    ids = [json.loads(line)['point_id'] for line in journal_rows(out)]
    assert len(ids) == len(set(ids)) == 24  # every point once
    assert comparable(sweep.read_table(out / 'results.parquet')) == serial


@pytest.mark.parametrize('how', ['ctrl_c', 'killed'])
def test_an_interrupted_sweep_resumes_computing_only_the_missing(
        tmp_path: Path, how: str, serial: dict[str, dict[str, Any]]) -> None:
    """Ctrl-C (SIGINT to the driver: the partial table is written, exit 130), or the driver
    and its local cluster killed at once (SIGKILL): the same command then computes only the
    points the journal lacks."""
    path = write_study(tmp_path / 'small.yaml')
    out = tmp_path / 'out'
    with processes(tmp_path) as start:
        proc = start('first', *sweep_argv(path, out, '--workers', '2'))
        wait_until('three finished points', lambda: len(journal_rows(out)) >= 3
                   or proc.poll() is not None)
        assert proc.poll() is None, (tmp_path / 'first.log').read_text()
        if how == 'ctrl_c':
            os.kill(proc.pid, signal.SIGINT)
            assert proc.wait(timeout=WAIT_S) == sweep.EXIT_INTERRUPTED, (
                tmp_path / 'first.log').read_text()
        else:
            kill(proc)
        finished = [line for line in journal_rows(out) if line.endswith('}')]
        done = len({json.loads(line)['point_id'] for line in finished})
        assert 3 <= done < 24
        if how == 'ctrl_c':
            partial = sweep.read_table(out / 'results.parquet')
            assert len(partial) == done and all(r['status'] == 'ok' for r in partial)
        second = start('second', *sweep_argv(path, out, '--workers', '2'))
        assert second.wait(timeout=WAIT_S) == 0, (tmp_path / 'second.log').read_text()
    log = (tmp_path / 'second.log').read_text()
    assert f'24 points, {done} already in {out}, {24 - done} to compute' in log
    assert f'computed {24 - done} in' in log
    ids = [json.loads(line)['point_id'] for line in journal_rows(out) if line.endswith('}')]
    assert len(ids) == len(set(ids)) == 24  # nothing computed twice
    assert comparable(sweep.read_table(out / 'results.parquet')) == serial


def test_a_study_file_ships_and_loads() -> None:
    paths = sorted((CONFIG / 'studies').glob('*.yaml'))
    assert paths
    for path in paths:
        assert path.read_text().startswith('#'), f'{path.name}: begin with what it asks'
        study = Study.from_file(path)
        assert study.size > 0 and study.figures and study.summary
        data = copy.deepcopy(yaml.safe_load(path.read_text()))
        assert data['name'] == path.stem


def test_the_sweep_bench_measures_every_way_and_prints_them(tmp_path: Path) -> None:
    """``bench``'s sweep section on a tiny study: every way runs every point and the table
    shows them (the figures themselves are the bench's to print, never asserted)."""
    from friction_control.commands.bench import common, sweep, table
    study = Study.from_dict(study_dict(set={'shared.duration_s': 2.0}, window_start_s=None,
                                       axes=[{'parameter': 'controller.g1',
                                              'values': [1.5, 2.5]}],
                                       seeds=None, summary=None, figures=None))
    result = sweep.sweep_round(study, tmp_path)
    for key in ('workers_1', 'workers_2', 'external_2', 'plain_2'):
        assert result[key]['points_per_s'] > 0 and 'parallel_efficiency' in result[key]
    for key in sweep.WAYS:  # every Dask way warmed its workers before the points
        assert result[key]['warm_up_s'] > 0 and result[key]['efficiency_with_warm_up'] > 0
    assert result['external_2']['workers'] == 2
    assert len(result['serial']) == 2
    result.update(points=2, duration_s=2.0, rounds=[])
    text = table.table({'machine': common.machine(), 'scenario': 'x', 'quick': True,
                        'sweep': result})
    assert 'local Dask cluster, 2 workers' in text and '2 plain processes' in text
    assert 'external Dask cluster' in text and 'with the warm-up' in text


def test_figure_labels_say_only_what_was_averaged_and_log_ticks_are_plain_numbers(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """One replicate is no mean over replicates, and a log axis over 1.5-3 reads 2, not
    2x10^0 (issue 32)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    study = Study.from_dict(study_dict(
        axes=[{'parameter': 'controller.g1', 'values': [1.5, 2.0, 2.5, 3.0]}], seeds=None,
        summary=None, figures=[{'name': 'g1', 'metric': 'rms_tracking_error_m',
                                'x': 'controller.g1', 'log': True}]))
    rows = [{**p.labels, 'controller.g1': p.assignments['controller.g1'], 'status': 'ok',
             'rms_tracking_error_m': 1.5 + 0.5 * p.index} for p in study.points()]
    drawn: list[Any] = []
    monkeypatch.setattr(plt, 'close', lambda fig: drawn.append(fig))
    sweep.write_figure(study, study.figures[0], rows, tmp_path / 'g1.png')
    fig = drawn[0]
    fig.canvas.draw()
    assert 'replicate' not in fig._suptitle.get_text(), fig._suptitle.get_text()
    ax = fig.axes[0]
    labels = [t.get_text() for t in [*ax.get_yticklabels(), *ax.get_yticklabels(minor=True),
                                     *ax.get_xticklabels(), *ax.get_xticklabels(minor=True)]]
    assert '2' in labels and not any('times' in t or '^' in t for t in labels), labels
    plt.close(fig)


def test_a_ctrl_c_right_after_a_row_is_journaled_keeps_it_in_the_partial_table(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C landing just after a point's row reached the journal, before the driver took it
    in (seen in CI: 5 points journaled, 4 in the partial table): the interrupted sweep's rows
    are the journal's, every one of them."""
    from friction_control.commands.sweep import journal as journal_module

    study = Study.from_file(write_study(tmp_path / 'small.yaml'))
    appended = journal_module.Journal.append

    def append_then_interrupt(self: Any, row: Any) -> None:
        appended(self, row)
        if len(self.read()) == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(journal_module.Journal, 'append', append_then_interrupt)
    out = tmp_path / 'out'
    outcome = journal_module.run_sweep(study, out, runner='serial', progress=False,
                                       log=lambda text: None)
    assert outcome.interrupted
    journaled = journal_module.Journal(out / sweep.JOURNAL).read()
    assert len(journaled) == 3
    assert {r['point_id'] for r in outcome.rows} == set(journaled)
