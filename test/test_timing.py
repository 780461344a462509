"""Loop timing statistics (rttest's figures) and the timer-slack helper, without ROS."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from friction_control.timing import LatenessStats, parse_summary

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
    code = ('import os; from friction_control.timing import tighten_timer_slack as t; '
            'before = open("/proc/self/timerslack_ns").read().strip(); ok = t(7); '
            'print(before, ok, open("/proc/self/timerslack_ns").read().strip())')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, cwd=REPO).stdout.split()
    assert out[1:] == ['True', '7'] and out[0] != '7'
