"""Loop timing as rttest reports it: how late each wake-up came against the schedule t0 + k T;
and where the loop runs.

:class:`LatenessStats` keeps running figures in constant memory (Welford's mean and variance,
a fixed histogram for percentiles), so a realtime plant can keep them for hours and report
them when it stops; the figures are fractions of the period, the way ros2/demos'
pendulum_control judges jitter. :func:`tighten_timer_slack`, :func:`pin_process` and
:func:`loop_placement` are the OS settings a loop needs (timer slack, CPU affinity). No ROS
here.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import math
import os
import re
import sys
from typing import Iterable

PR_SET_TIMERSLACK = 29
"""``prctl`` option (linux/prctl.h): the calling thread's timer slack in ns."""


def tighten_timer_slack(slack_ns: int = 1) -> bool:
    """Set the calling thread's timer slack (Linux; default 50 us), so its sleeps end on time.

    Linux may delay a sleeper's wake-up by up to its timer slack to batch wake-ups; for a
    thread that sleeps to a 10 ms sample schedule that is half a percent of the period given
    away for nothing. Needs no privileges. Returns whether it was set (False elsewhere).
    """
    if not sys.platform.startswith('linux'):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
        return libc.prctl(PR_SET_TIMERSLACK, int(slack_ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


PIN_PASSES = 5
"""Most passes over ``/proc/self/task`` by :func:`pin_process`."""


def pin_process(cpus: Iterable[int], *, allowed: Iterable[int] | None = None) -> list[int]:
    """Restrict this process, every thread it has (DDS threads too) and every thread it will
    start to ``cpus``; return them sorted. Empty: leave the placement alone, return [].

    ``sched_setaffinity`` acts on one thread, and a ROS process has a dozen by the time its
    parameters are known, so each thread in ``/proc/self/task`` is set (threads started later
    inherit the setting). Linux only.

    :param allowed: the CPUs that may be asked for; default those this thread may use now
        (give the earlier set to undo a pinning).
    :raises ValueError: naming the CPUs this process may use, if ``cpus`` asks for others.
    """
    wanted = sorted(set(int(c) for c in cpus))
    if not wanted:
        return []
    if not hasattr(os, 'sched_setaffinity'):
        raise ValueError('cpu_affinity needs Linux (sched_setaffinity)')
    allowed = sorted(os.sched_getaffinity(0) if allowed is None else allowed)
    outside = [c for c in wanted if c not in allowed]
    if outside:
        raise ValueError(f'cpu_affinity {wanted}: CPU {outside} not available to this process '
                         f'(it may run on {allowed})')
    done: set[int] = set()
    for _ in range(PIN_PASSES):  # again while threads appear: one started meanwhile by a
        try:                     # thread not yet pinned would keep the old mask
            threads = {int(t) for t in os.listdir('/proc/self/task')}
        except OSError:
            threads = {0}
        if threads <= done:
            break
        for tid in threads - done:
            try:
                os.sched_setaffinity(tid, wanted)
            except ProcessLookupError:
                pass  # the thread ended meanwhile
        done |= threads
    return wanted


def loop_placement(allowed: Iterable[int] | None = None) -> dict[str, list[int]]:
    """The lockstep placement ``run --pin`` and the bench use: plant, controller and reference
    share the first CPU this process may use, the recorder gets the rest (empty when only one
    CPU is available: pinning then changes nothing).

    The lockstep loop is a chain of wake-ups (sample, command, sample, ...) that never runs
    two links at once, so one CPU loses it no parallelism, and a wake-up on the same CPU is
    much cheaper than one across CPUs (measured: a ping-pong is 3x faster on one CPU of a
    2-vCPU VM); the recorder only consumes and runs beside it.
    """
    cpus = sorted(os.sched_getaffinity(0) if allowed is None else allowed)
    if len(cpus) < 2:
        return {}
    loop = [cpus[0]]
    return {'plant': loop, 'controller': loop, 'reference': loop, 'recorder': cpus[1:]}


SUMMARY_KEYS = ('mean', 'std', 'min', 'p50', 'p99', 'max')
"""Figures of :meth:`LatenessStats.summary` given as fractions of the period."""


class LatenessStats:
    """Running statistics of a periodic loop's wake-up lateness.

    :param period_ns: the loop period T (ns); figures are reported as fractions of it.
    :param bins_per_period: histogram resolution, bins per period (percentiles are exact to
        ``1 / bins_per_period`` of a period).
    :param max_periods: lateness beyond this many periods lands in one overflow bin (the
        percentile then reads as the true maximum).
    """

    def __init__(self, period_ns: int, *, bins_per_period: int = 1000,
                 max_periods: int = 10) -> None:
        if period_ns <= 0:
            raise ValueError(f'period must be positive, got {period_ns} ns')
        self.period_ns = int(period_ns)
        self.count = 0
        self.misses = 0
        """Wake-ups later than half a period."""
        self._mean = 0.0
        self._m2 = 0.0
        self._min = math.inf
        self._max = -math.inf
        self._bin_ns = self.period_ns / bins_per_period
        self._hist = [0] * (bins_per_period * max_periods + 1)

    def add(self, lateness_ns: int) -> None:
        """Record one wake-up ``lateness_ns`` after its scheduled time (negative: early)."""
        x = float(lateness_ns)
        self.count += 1
        delta = x - self._mean
        self._mean += delta / self.count
        self._m2 += delta * (x - self._mean)
        self._min = min(self._min, x)
        self._max = max(self._max, x)
        if 2 * lateness_ns > self.period_ns:
            self.misses += 1
        index = min(len(self._hist) - 1, max(0, int(x / self._bin_ns)))
        self._hist[index] += 1

    def percentile(self, q: float) -> float:
        """The ``q`` (0..100) percentile in ns: the upper edge of the bin holding it, or the
        maximum when that is smaller (or the value overflowed the histogram)."""
        if self.count == 0:
            return math.nan
        rank = max(1, math.ceil(q / 100.0 * self.count))
        seen = 0
        for index, n in enumerate(self._hist):
            seen += n
            if seen >= rank:
                if index == len(self._hist) - 1:
                    return self._max
                return min(self._max, (index + 1) * self._bin_ns)
        return self._max

    def summary(self) -> dict[str, float]:
        """Count, misses, and mean, std, min, p50, p99, max as fractions of the period."""
        if self.count == 0:
            return {'count': 0, 'misses': 0}
        std = math.sqrt(self._m2 / self.count)
        ns = {'mean': self._mean, 'std': std, 'min': self._min, 'p50': self.percentile(50),
              'p99': self.percentile(99), 'max': self._max}
        out: dict[str, float] = {'count': self.count, 'misses': self.misses}
        out.update({k: v / self.period_ns for k, v in ns.items()})
        return out

    def format(self) -> str:
        """One line for a log: ``mean 0.0123 std ... max ...; 0 misses in 6000``."""
        s = self.summary()
        if not s['count']:
            return 'no wake-ups'
        figures = ' '.join(f'{k} {s[k]:.4f}' for k in SUMMARY_KEYS)
        return f'{figures}; {s["misses"]} misses in {s["count"]}'


def parse_summary(text: str) -> dict[str, float]:
    """The figures of a :meth:`LatenessStats.format` line found in ``text`` (empty if none)."""
    pattern = ' '.join(rf'{k} (-?[\d.]+|nan|inf)' for k in SUMMARY_KEYS)
    match = re.search(pattern + r'; (\d+) misses in (\d+)', text)
    if match is None:
        return {}
    values = [float(v) for v in match.groups()]
    out = dict(zip(SUMMARY_KEYS, values[:len(SUMMARY_KEYS)]))
    out['misses'], out['count'] = int(values[-2]), int(values[-1])
    return out
