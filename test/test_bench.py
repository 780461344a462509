"""``bench`` on a tiny scale: the ceilings and both lockstep placements run and say something
checkable (complete recordings, consistent ratios). The figures themselves are the bench's
to print, never asserted here: timings on this machine are noise."""
from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import pytest

from friction_control.commands import bench
from friction_control.commands.rigs.bare_loop import run_bare_loop
from friction_control.interface import (CLOCK_TOPIC, COMMAND_TOPIC, CONTROLLER_STATE_TOPIC,
                                        ENCODER_TOPIC, GROUND_TRUTH_TOPIC, REFERENCE_TOPIC)
from friction_control.commands.rigs.pingpong import run_processes, run_ring
from friction_control.nodes.timing import loop_placement

from conftest import scenario_path


def test_pingpong_pinned_completes_and_reports_its_cpu(domain_id: int) -> None:
    cpus = sorted(os.sched_getaffinity(0))[:1] if hasattr(os, 'sched_getaffinity') else []
    result = run_ring(hops=2, count=100, warmup=20, domain_id=domain_id, executor='events',
                      cpus=cpus, timeout_s=60.0)
    assert result.ok, result.figures
    figures = result.figures
    assert figures['round_trips'] == 100 and figures['round_trips_per_s'] > 0
    assert len(figures['cpu_s_per_member']) == 2 and figures['cpu_us_per_round_trip'] > 0
    assert figures['rtt_p50_us'] <= figures['rtt_p99_us']


def test_measuring_processes_report_or_are_killed() -> None:
    """The first process's last JSON line is the figures, the others' are collected; one that
    never ends is killed and reported as an error, and nothing is left running."""
    env = dict(os.environ)

    def prints(text: str, sleep_s: float = 0.0) -> list[str]:
        return [sys.executable, '-c', f'import time; time.sleep({sleep_s}); print({text!r})']

    figures, others, codes = run_processes(
        [(prints('{"rate": 5}', 0.2), env), (prints('{"cpu_s": 1.5}'), env),
         ([sys.executable, '-c', 'pass'], env)], timeout_s=30.0)
    assert figures == {'rate': 5} and others == [{'cpu_s': 1.5}, None] and codes == [0, 0, 0]
    figures, others, codes = run_processes([(prints('{}', 60.0), env)], timeout_s=0.5,
                                           margin_s=0.5)
    assert 'killed' in figures['error'] and codes and codes[0] != 0


@pytest.mark.parametrize('pinned', [False, True])
def test_the_bare_loop_carries_the_pipelines_traffic(domain_id: int, pinned: bool) -> None:
    """Every sample puts a message on each of the pipeline's six topics (the recorder takes
    them all), and each role reports its CPU."""
    placement = loop_placement() if pinned else None
    if pinned and not placement:
        pytest.skip('pinned placement needs two CPUs')
    result = run_bare_loop(count=100, warmup=20, domain_id=domain_id, timeout_s=60.0,
                           placement=placement)
    assert result.ok, (result.figures, result.exit_codes)
    figures = result.figures
    assert figures['samples'] == 100 and figures['samples_per_s'] > 0
    assert set(figures['cpu_us_per_sample']) == {'plant', 'controller', 'reference', 'recorder'}
    assert all(v > 0 for v in figures['cpu_us_per_sample'].values()), figures
    samples = 20 + 100 + 1  # 0 .. warmup + count
    taken = figures['recorded_per_topic']
    for topic in (ENCODER_TOPIC, CLOCK_TOPIC, GROUND_TRUTH_TOPIC, REFERENCE_TOPIC,
                  COMMAND_TOPIC, CONTROLLER_STATE_TOPIC):
        assert taken[topic] >= samples, (topic, taken)


@pytest.mark.skipif(not loop_placement(), reason='pinned placement needs two CPUs')
def test_a_lockstep_round_records_every_sample_both_ways(tmp_path: Path,
                                                         domain_id: int) -> None:
    duration = 2.0
    r = bench.lockstep_round(str(scenario_path('paper_fig3_full_state')), quick=True,
                             duration=duration, domain_id=domain_id, log_dir=tmp_path)
    samples = round(duration / 0.01) + 1
    for key in ('pipeline', 'pinned'):
        run = r[key]
        assert run['samples'] == samples, key
        assert all(c == 0 for c in run['exit_codes'].values()), (key, run['exit_codes'])
        counts = run['recorded_per_topic']
        for topic in ('/encoder', '/clock', '/plant/ground_truth', '/reference',
                      '/force_command', '/controller/state'):
            assert counts[topic] == samples, (key, topic, counts)
        assert set(run['cpu_us_per_sample']) == set(bench.NODES)
    assert r['placement'] == loop_placement()
    single = r['ceiling']['pingpong']['round_trips_per_s']
    assert r['ratio_to_pingpong'] == pytest.approx(r['pipeline']['samples_per_s'] / single)
    assert r['pinned_speed_up'] == pytest.approx(
        r['pinned']['samples_per_s'] / r['pipeline']['samples_per_s'])
    assert all(math.isfinite(v) and v > 0 for k, v in r.items() if 'ratio' in k)
    text = bench.table({'machine': bench.machine(), 'scenario': 'x', 'quick': True,
                        'lockstep': r})
    assert 'lockstep samples/s pinned' in text and 'pinned to one CPU' in text
    assert 'against the bare loop pinned' in text
    bare = r['ceiling']['bare_loop']['samples_per_s']
    assert r['ratio_to_bare_loop'] == pytest.approx(r['pipeline']['samples_per_s'] / bare)
