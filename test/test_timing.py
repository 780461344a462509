"""Loop timing statistics (rttest's figures) and the timer-slack helper, without ROS."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from friction_control.nodes.timing import LatenessStats, parse_summary

from conftest import REPO

PERIOD_NS = 10_000_000


def test_running_figures_equal_numpy_on_the_same_samples() -> None:
    rng = np.random.default_rng(3)
    values = rng.gamma(2.0, 150_000.0, size=5000).astype(np.int64) - 20_000  # a few early
    stats = LatenessStats(PERIOD_NS)
    for v in values:
        stats.add(int(v))
    s = stats.summary()
    assert s['count'] == values.size
    assert s['mean'] == pytest.approx(values.mean() / PERIOD_NS, rel=1e-12)
    assert s['std'] == pytest.approx(values.std() / PERIOD_NS, rel=1e-9)
    assert s['min'] == values.min() / PERIOD_NS and s['max'] == values.max() / PERIOD_NS
    bin_frac = 1.0 / 1000
    for q, key in ((50, 'p50'), (99, 'p99')):
        exact = np.percentile(values, q, method='higher') / PERIOD_NS
        assert exact - 1e-12 <= s[key] <= exact + bin_frac, key


def test_misses_are_wakeups_later_than_half_a_period() -> None:
    stats = LatenessStats(PERIOD_NS)
    for v in (0, PERIOD_NS // 2, PERIOD_NS // 2 + 1, 3 * PERIOD_NS, 50 * PERIOD_NS):
        stats.add(v)
    s = stats.summary()
    assert s['misses'] == 3
    assert s['max'] == 50.0 and stats.percentile(100) == 50 * PERIOD_NS  # overflow bin


def test_empty_statistics_say_so() -> None:
    stats = LatenessStats(PERIOD_NS)
    assert stats.summary() == {'count': 0, 'misses': 0}
    assert stats.format() == 'no wake-ups' and parse_summary(stats.format()) == {}
    with pytest.raises(ValueError, match='positive'):
        LatenessStats(0)


def test_the_log_line_parses_back() -> None:
    stats = LatenessStats(PERIOD_NS)
    for v in (100_000, 250_000, 6_000_000):
        stats.add(v)
    line = f'[plant] done: 4 samples; wake-up lateness ...: {stats.format()}'
    parsed = parse_summary(line)
    s = stats.summary()
    assert parsed['count'] == 3 and parsed['misses'] == 1
    for key in ('mean', 'std', 'min', 'p50', 'p99', 'max'):
        assert parsed[key] == pytest.approx(s[key], abs=5e-5), key


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='prctl is Linux only')
def test_timer_slack_is_set_for_the_calling_thread() -> None:
    """/proc/<pid>/timerslack_ns shows the main thread's slack: set it in a child process."""
    code = ('import os; from friction_control.nodes.timing import tighten_timer_slack as t; '
            'before = open("/proc/self/timerslack_ns").read().strip(); ok = t(7); '
            'print(before, ok, open("/proc/self/timerslack_ns").read().strip())')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, cwd=REPO).stdout.split()
    assert out[1:] == ['True', '7'] and out[0] != '7'


# -- placement ---------------------------------------------------------------------------------
PIN_CHILD = """
import json, os, sys, threading
from friction_control.nodes.timing import pin_process

def masks():
    return [sorted(os.sched_getaffinity(int(t))) for t in os.listdir('/proc/self/task')]

started, stop = threading.Event(), threading.Event()
early = threading.Thread(target=lambda: (started.set(), stop.wait()))
early.start()
started.wait()  # a thread that exists before the pinning
original = sorted(os.sched_getaffinity(0))
try:
    pinned = pin_process(json.loads(sys.argv[1]))
except ValueError as exc:
    print(json.dumps({'error': str(exc)}))
    stop.set()
    sys.exit(0)
later = []
late = threading.Thread(target=lambda: later.append(sorted(os.sched_getaffinity(0))))
late.start()
late.join()
threads = masks()
pin_process(original, allowed=original)
restored = sorted(set(map(tuple, masks())))
stop.set()
early.join()
print(json.dumps({'pinned': pinned, 'threads': threads, 'later': later[0],
                  'restored': [list(r) for r in restored], 'original': original}))
"""


def pin_child(cpus: list[int]) -> dict:
    """Pin a child process (never this one: it would slow the rest of the suite)."""
    import json
    out = subprocess.run([sys.executable, '-c', PIN_CHILD, json.dumps(cpus)], cwd=REPO,
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out)


@pytest.mark.skipif(not hasattr(__import__('os'), 'sched_setaffinity'), reason='Linux only')
def test_pinning_covers_every_thread_and_can_be_undone() -> None:
    import os
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[-1]
    got = pin_child([cpu, cpu])
    assert got['pinned'] == [cpu]
    assert len(got['threads']) >= 2 and all(t == [cpu] for t in got['threads'])
    assert got['later'] == [cpu]  # threads started afterwards inherit it
    assert got['restored'] == [got['original']]
    assert pin_child([])['pinned'] == []  # empty: placement left alone
    if len(got['original']) > 1:
        assert got['original'] != [cpu]


@pytest.mark.skipif(not hasattr(__import__('os'), 'sched_setaffinity'), reason='Linux only')
def test_pinning_to_an_unavailable_cpu_says_which_are_available() -> None:
    import os
    allowed = sorted(os.sched_getaffinity(0))
    error = pin_child([max(allowed) + 1000])['error']
    assert f'CPU [{max(allowed) + 1000}] not available' in error and str(allowed) in error


def test_loop_placement_puts_the_loop_on_one_cpu_and_the_recorder_beside_it() -> None:
    from friction_control.nodes.timing import loop_placement
    assert loop_placement([3, 1]) == {'plant': [1], 'controller': [1], 'reference': [1],
                                      'recorder': [3]}
    assert loop_placement(range(4))['recorder'] == [1, 2, 3]
    assert loop_placement([5]) == {}  # one CPU: nothing to separate
