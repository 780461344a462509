"""Loop timing as rttest reports it: how late each wake-up came against the schedule t0 + k T;
and where the loop runs.

:class:`LatenessStats` keeps running figures in constant memory (Welford's mean and variance,
a fixed histogram for percentiles), so a realtime plant can keep them for hours and report
them when it stops; the figures are fractions of the period, the way ros2/demos'
pendulum_control judges jitter. :func:`tighten_timer_slack`, :func:`pin_process` and
:func:`loop_placement` are the OS settings a loop needs (timer slack, CPU affinity);
:func:`set_realtime_priority` (SCHED_FIFO for the calling thread) and :func:`lock_memory`
(``mlockall`` after a heap pre-fault) are the real-time setup rttest gives pendulum_control,
each refused with a ``ValueError`` naming the cause when the OS does not allow it, and
:func:`thread_scheduling` and :func:`memory_locked_kb` read back what holds. No ROS here.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import errno
import functools
import math
import os
import re
import resource
import sys
import threading
from dataclasses import dataclass
from typing import Iterable, NamedTuple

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


# -- real-time setup ---------------------------------------------------------------------------
MAX_REALTIME_PRIORITY = 98
"""Highest SCHED_FIFO priority a node takes: 99 is left to the kernel's own per-CPU threads
(watchdog, migration), as real-time Linux guides advise."""
SETUP_MESSAGE = 'real-time setup: '
"""Starts the line a node logs with what :func:`realtime_setup` (or its parts) applied."""
CAP_IPC_LOCK = 14
"""linux/capability.h: lock memory beyond RLIMIT_MEMLOCK."""
CAP_SYS_NICE = 23
"""linux/capability.h: real-time policies beyond RLIMIT_RTPRIO."""
MCL_CURRENT, MCL_FUTURE = 1, 2
"""sys/mman.h: ``mlockall`` flags, every page mapped now, and every page mapped later."""
M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4
"""malloc.h: ``mallopt`` options, glibc's heap trimming and its use of mmap for large blocks."""
DEFAULT_TRIM_THRESHOLD, DEFAULT_MMAP_MAX = 128 * 1024, 65536
"""glibc's defaults of those two (malloc/malloc.c), which :func:`unlock_memory` gives back."""
PREFAULT_HEAP_BYTES = 8 * 1024 * 1024
"""Heap :func:`lock_memory` allocates, touches and frees once memory is locked: it then stays
in glibc's heap, resident, for later allocations (rttest pre-faults the same way)."""
PR_SET_NAME = 15
"""``prctl`` option (linux/prctl.h): the calling thread's name, as ``ps -L`` and ``top -H``
show it (at most 15 bytes)."""


@functools.lru_cache(maxsize=None)
def _libc() -> ctypes.CDLL:
    """The C library with errno kept, and the signatures this module calls."""
    libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
    libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    libc.free.restype, libc.free.argtypes = None, [ctypes.c_void_p]
    libc.mallopt.restype, libc.mallopt.argtypes = ctypes.c_int, [ctypes.c_int, ctypes.c_int]
    libc.mlockall.restype, libc.mlockall.argtypes = ctypes.c_int, [ctypes.c_int]
    libc.munlockall.restype, libc.munlockall.argtypes = ctypes.c_int, []
    return libc


def set_thread_name(name: str) -> bool:
    """Name the calling thread for the OS (``ps -L``, ``top -H``, /proc/<pid>/task/<tid>/comm),
    truncated to 15 bytes; Python 3.11 names its threads only for itself. Whether it was set
    (False off Linux)."""
    if not sys.platform.startswith('linux'):
        return False
    try:
        return _libc().prctl(PR_SET_NAME, name.encode()[:15], 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


@dataclass(frozen=True)
class Scheduling:
    """A thread's scheduling policy and static priority (0 outside the real-time policies).

    :param reset_on_fork: ``SCHED_RESET_ON_FORK``: threads and processes it starts get
        SCHED_OTHER, not its policy.
    """

    policy: int
    priority: int = 0
    reset_on_fork: bool = False

    @property
    def name(self) -> str:
        """``SCHED_FIFO``, ``SCHED_OTHER``, ... (the number for one this module does not know)."""
        for name in ('SCHED_OTHER', 'SCHED_FIFO', 'SCHED_RR', 'SCHED_BATCH', 'SCHED_IDLE'):
            if getattr(os, name, None) == self.policy:
                return name
        return f'policy {self.policy}'

    @property
    def realtime(self) -> bool:
        """Whether the policy is a real-time one (SCHED_FIFO or SCHED_RR)."""
        return self.policy in {getattr(os, 'SCHED_FIFO', -1), getattr(os, 'SCHED_RR', -1)}

    def __str__(self) -> str:
        return f'{self.name} priority {self.priority}' if self.realtime else self.name


def thread_scheduling(tid: int = 0) -> Scheduling:
    """The scheduling of thread ``tid``: 0 the calling thread, else any thread of any process
    by its id (``/proc/<pid>/task/<tid>``). Linux only.

    :raises ProcessLookupError: if no such thread exists.
    """
    raw = os.sched_getscheduler(tid)
    flag = getattr(os, 'SCHED_RESET_ON_FORK', 0)
    return Scheduling(raw & ~flag, os.sched_getparam(tid).sched_priority, bool(raw & flag))


def _has_capability(bit: int) -> bool:
    """Whether the calling thread holds capability ``bit`` in its effective set (/proc; root
    is assumed to where /proc does not say)."""
    try:
        with open('/proc/thread-self/status') as f:
            for line in f:
                if line.startswith('CapEff:'):
                    return bool(int(line.split()[1], 16) >> bit & 1)
    except (OSError, ValueError):
        pass
    return os.geteuid() == 0


def _who() -> str:
    uid = os.geteuid()
    return 'root' if uid == 0 else f'uid {uid}, not root'


def _grant(capability: str) -> str:
    """How to give this process ``capability``: it is root without it (dropped), or not root."""
    if os.geteuid() == 0:
        return f'give it {capability} back (it was dropped from this root process)'
    return f'run it as root, give it {capability}'


def _limit(value: int, scale: int = 1, unit: str = '') -> str:
    """An rlimit as ``ulimit`` shows it: ``unlimited`` or the number (divided by ``scale``)."""
    if value == resource.RLIM_INFINITY:
        return 'unlimited'
    return f'{value // scale}{unit}'


def _cgroup_rt_runtime_us() -> int | None:
    """``cpu.rt_runtime_us`` of this process's cgroup (cgroup v1 with real-time group
    scheduling), or None where there is none: 0 there refuses real-time policies even to
    root."""
    try:
        with open('/proc/self/cgroup') as f:
            for line in f:
                _, controllers, path = line.rstrip('\n').split(':', 2)
                if 'cpu' in controllers.split(','):
                    for mount in ('cpu', 'cpu,cpuacct'):
                        target = f'/sys/fs/cgroup/{mount}{path}/cpu.rt_runtime_us'
                        if os.path.exists(target):
                            with open(target) as value:
                                return int(value.read())
    except (OSError, ValueError):
        pass
    return None


def _fifo_refusal(priority: int) -> str:
    """Why the kernel answered EPERM to SCHED_FIFO at ``priority``, as far as this process can
    tell, and what would allow it."""
    head = f'realtime_priority {priority}: SCHED_FIFO refused (EPERM): this process ({_who()})'
    soft = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    too_low = soft != resource.RLIM_INFINITY and soft < priority
    if not _has_capability(CAP_SYS_NICE) and too_low:
        return (f'{head} lacks CAP_SYS_NICE and its RLIMIT_RTPRIO is {_limit(soft)} '
                f'(ulimit -r), below {priority}; {_grant("CAP_SYS_NICE")}, or '
                f'raise its rtprio limit to {priority} or more (rtprio in '
                f'/etc/security/limits.conf, LimitRTPRIO= of a systemd service)')
    runtime = _cgroup_rt_runtime_us()
    budget = (f' (cpu.rt_runtime_us is {runtime})' if runtime is not None
              else ' (cpu.rt_runtime_us 0 under cgroup v1, e.g. a container started without '
              '--cpu-rt-runtime)')
    allowed = ('has CAP_SYS_NICE' if _has_capability(CAP_SYS_NICE)
               else f'has RLIMIT_RTPRIO {_limit(soft)}')
    return (f'{head} {allowed}, yet the kernel refused: its cgroup grants no real-time '
            f'runtime{budget}')


def set_realtime_priority(priority: int) -> Scheduling:
    """Put the calling thread, and only it, under SCHED_FIFO at ``priority``; return its
    scheduling before, for :func:`restore_scheduling`.

    ``sched_setscheduler(0, ...)`` acts on the calling thread on Linux (the other threads of
    the process, DDS's among them, keep theirs). ``SCHED_RESET_ON_FORK`` is set with it, so
    that a thread or process this one starts runs SCHED_OTHER instead of inheriting the
    priority.

    :raises ValueError: if ``priority`` is outside 1..:data:`MAX_REALTIME_PRIORITY`, or the
        OS refuses, naming the cause (no root, no CAP_SYS_NICE and RLIMIT_RTPRIO too low; a
        cgroup without real-time runtime) and what would allow it.
    """
    if isinstance(priority, bool) or not 1 <= priority <= MAX_REALTIME_PRIORITY:
        raise ValueError(f'realtime_priority {priority!r}: must be in 1..'
                         f'{MAX_REALTIME_PRIORITY}')
    if not hasattr(os, 'sched_setscheduler'):
        raise ValueError(f'realtime_priority {priority}: needs Linux (sched_setscheduler)')
    before = thread_scheduling()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK,
                              os.sched_param(priority))
    except PermissionError:
        raise ValueError(_fifo_refusal(priority)) from None
    except OSError as exc:
        raise ValueError(f'realtime_priority {priority}: SCHED_FIFO refused '
                         f'({errno.errorcode.get(exc.errno, exc.errno)}): {exc.strerror}'
                         ) from None
    return before


def restore_scheduling(previous: Scheduling) -> None:
    """Give the calling thread ``previous`` back (what :func:`set_realtime_priority` returned).

    Lowering a thread's priority needs no privilege; clearing ``SCHED_RESET_ON_FORK`` does,
    so without it the flag stays set (it only keeps the thread's children at SCHED_OTHER).
    """
    flag = os.SCHED_RESET_ON_FORK
    try:
        os.sched_setscheduler(0, previous.policy | (flag if previous.reset_on_fork else 0),
                              os.sched_param(previous.priority))
    except PermissionError:
        os.sched_setscheduler(0, previous.policy | flag, os.sched_param(previous.priority))


def proc_status_kb(field: str, pid: int | str = 'self') -> int:
    """A ``kB`` field of ``/proc/<pid>/status`` (``VmLck``, ``VmSize``, ``VmRSS``...); 0 when
    the field is absent."""
    with open(f'/proc/{pid}/status') as f:
        for line in f:
            if line.startswith(f'{field}:'):
                return int(line.split()[1])
    return 0


def memory_locked_kb(pid: int | str = 'self') -> int:
    """Memory locked in RAM of process ``pid`` (``VmLck`` of /proc/<pid>/status, kB)."""
    return proc_status_kb('VmLck', pid)


@dataclass(frozen=True)
class MemoryLock:
    """What :func:`lock_memory` did.

    :param locked_kb: ``VmLck`` right after it (kB).
    :param prefaulted_bytes: heap allocated, touched and freed after the lock.
    :param limit_bytes: RLIMIT_MEMLOCK, where it binds (no CAP_IPC_LOCK and not unlimited):
        a later mapping beyond it fails; None where nothing binds.
    """

    locked_kb: int
    prefaulted_bytes: int
    limit_bytes: int | None = None

    def __str__(self) -> str:
        text = (f'memory locked (mlockall, current and future pages; VmLck '
                f'{self.locked_kb / 1024:.0f} MB), heap pre-faulted '
                f'{self.prefaulted_bytes / 2 ** 20:g} MB')
        if self.limit_bytes is not None:
            text += (f'; RLIMIT_MEMLOCK {self.limit_bytes / 2 ** 20:g} MB binds: a later '
                     f'allocation beyond it fails')
        return text


def _mlock_refusal(code: int) -> str:
    """Why ``mlockall`` failed with errno ``code`` and what would allow it."""
    head = (f'lock_memory: mlockall refused ({errno.errorcode.get(code, code)}): this process '
            f'({_who()})')
    soft = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
    fix = (f'{_grant("CAP_IPC_LOCK")}, or raise its memlock limit (memlock in '
           f'/etc/security/limits.conf, LimitMEMLOCK= of a systemd service)')
    if _has_capability(CAP_IPC_LOCK):
        return f'{head} has CAP_IPC_LOCK, yet the kernel refused: {os.strerror(code)}'
    if code == errno.EPERM:
        return f'{head} lacks CAP_IPC_LOCK and its RLIMIT_MEMLOCK is 0 (ulimit -l); {fix}'
    if code == errno.ENOMEM:
        mapped = proc_status_kb('VmSize') / 1024
        return (f'{head} lacks CAP_IPC_LOCK and maps {mapped:.0f} MB (VmSize), more than its '
                f'RLIMIT_MEMLOCK of {_limit(soft, 1024, " kB")} (ulimit -l) lets it lock; '
                f'{fix}')
    return f'{head}: {os.strerror(code)}'


def lock_memory(prefault_bytes: int = PREFAULT_HEAP_BYTES) -> MemoryLock:
    """Lock every page of this process in RAM, those mapped now and those mapped later
    (``mlockall(MCL_CURRENT | MCL_FUTURE)``), then pre-fault ``prefault_bytes`` of heap, as
    rttest does for pendulum_control: so that the loop takes no page fault later.

    After the lock, glibc is told never to give heap back to the kernel nor to serve large
    blocks by mmap (``mallopt``), and a block of ``prefault_bytes`` is allocated, touched and
    freed: it stays in the heap, resident, for the allocations to come. Every thread's stack
    is a mapping of its own that the lock makes resident whole (8 MB each by default: RSS
    grows by that per thread); the main thread's stack is locked as far as it has grown.

    :raises ValueError: when the OS refuses, naming the cause (RLIMIT_MEMLOCK below what the
        process maps, without root or CAP_IPC_LOCK) and what would allow it.
    """
    if not sys.platform.startswith('linux'):
        raise ValueError('lock_memory: needs Linux (mlockall)')
    libc = _libc()
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        raise ValueError(_mlock_refusal(ctypes.get_errno()))
    libc.mallopt(M_TRIM_THRESHOLD, -1)
    libc.mallopt(M_MMAP_MAX, 0)
    if prefault_bytes > 0:
        block = libc.malloc(prefault_bytes)
        if block:
            ctypes.memset(block, 1, prefault_bytes)
            libc.free(block)
        else:
            prefault_bytes = 0
    soft = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
    binds = not _has_capability(CAP_IPC_LOCK) and soft != resource.RLIM_INFINITY
    return MemoryLock(memory_locked_kb(), prefault_bytes, soft if binds else None)


def unlock_memory() -> None:
    """Undo :func:`lock_memory`: ``munlockall``, and glibc's heap trimming and mmap of large
    blocks back at their defaults (a cleaned-up node keeps no resident pages it no longer
    needs)."""
    libc = _libc()
    libc.munlockall()
    libc.mallopt(M_TRIM_THRESHOLD, DEFAULT_TRIM_THRESHOLD)
    libc.mallopt(M_MMAP_MAX, DEFAULT_MMAP_MAX)


class RealtimeSetup(NamedTuple):
    """What :func:`realtime_setup` did to the calling thread and the process, so that
    :func:`undo_realtime_setup` can give both back."""

    text: str
    """What now holds, for one log line ('' when nothing was asked)."""
    scheduling: Scheduling | None
    """The thread's scheduling before (None: left alone)."""
    locked: bool
    """Whether memory was locked."""


def realtime_setup(priority: int, lock: bool) -> RealtimeSetup:
    """The real-time setup of a node's loop thread, called on that thread: with ``lock``,
    :func:`lock_memory`; with ``priority`` > 0, :func:`set_realtime_priority` for the calling
    thread. All or nothing: when the priority is refused after the lock, the lock is undone
    before the error goes on.

    :raises ValueError: if the OS refuses either (the message names the cause).
    """
    parts = []
    scheduling = None
    if lock:
        parts.append(str(lock_memory()))
    if priority:
        try:
            scheduling = set_realtime_priority(priority)
        except ValueError:
            if lock:
                unlock_memory()
            raise
        parts.append(f'{thread_scheduling()} for thread {threading.get_native_id()}')
    return RealtimeSetup('; '.join(parts), scheduling, lock)


def undo_realtime_setup(setup: RealtimeSetup) -> str:
    """Give back what ``setup`` changed: the calling thread's scheduling (call it on the
    thread :func:`realtime_setup` ran on) and the memory lock. What was undone, for a log
    line ('' when nothing)."""
    parts = []
    if setup.scheduling is not None:
        restore_scheduling(setup.scheduling)
        parts.append(f'thread {threading.get_native_id()} back to {thread_scheduling()}')
    if setup.locked:
        unlock_memory()
        parts.append('memory unlocked (munlockall)')
    return '; '.join(parts)
