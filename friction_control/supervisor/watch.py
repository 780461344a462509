"""The watch: every channel a run can be changed or spoiled through, heard within a bookkeeping
period or a diagnostics period (about a second), each finding an :class:`Event` named by its
source and stamped with the run's sim time.

Channels: the graph (a stranger publishing one of the loop's topics aborts the run; one
publishing ``/diagnostics`` has its messages recorded: named), ``/parameter_events`` (any
change of a pipeline node's parameters once the plant steps: the supervisor makes none), the
controller's lifecycle transitions once the plant steps, the nodes' own counts on
``/diagnostics`` (the force zeroed for want of commands, conflicting, dropped or unanswered
samples and commands, stamps from the future, estimator resets, lockstep timeouts, wake-up
misses), and in realtime when each sample and each answer left (the deadline figures,
:class:`Deadlines`, held against :data:`REALTIME_BOUND`).

Each kind of event has a severity (:data:`KINDS`): ``abort`` ends the run at once,
``failure`` fails it after its metrics, ``degrading`` makes its result not the scenario's
unless accepted by name (``--allow``), ``note`` is only listed.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, NamedTuple, Sequence

import numpy as np

from friction_control.supervisor.collector import News, Recording, Transition

SEVERITIES = ('abort', 'failure', 'degrading', 'note')


class Kind(NamedTuple):
    """A kind of event: its name, severity (one of :data:`SEVERITIES`) and meaning."""

    name: str
    severity: str
    meaning: str


KINDS: dict[str, Kind] = {k.name: k for k in (
    Kind('foreign_publisher', 'abort', 'another node publishes one of the loop topics: its '
         'samples or commands would mix with those of the run'),
    Kind('node_exit', 'abort', 'a node failed, or ended before the run was done'),
    Kind('stall', 'abort', 'the plant published nothing for too long'),
    Kind('recording_failure', 'failure', 'the recorder stopped on a failed write: the bag is '
         'incomplete'),
    Kind('recording_gaps', 'failure', 'the finished bag lacks messages the pipeline '
         'published (a recorder that fell behind, or matched a publisher late)'),
    Kind('foreign_diagnostics', 'degrading', 'another node publishes /diagnostics: its '
         'messages go into the bag'),
    Kind('parameter_change', 'degrading', 'a parameter of a pipeline node changed during the '
         'run (the supervisor changes none)'),
    Kind('lifecycle_transition', 'degrading', 'the controller changed lifecycle state during '
         'the run'),
    Kind('force_zeroed', 'degrading', 'the plant set the force to zero for want of valid '
         'commands (command_timeout_s)'),
    Kind('conflicting_commands', 'degrading', 'two sources answered one sample differently: '
         'the plant held the force at zero'),
    Kind('conflicting_samples', 'degrading', 'two different samples with one stamp: the '
         'controller answered none meanwhile'),
    Kind('dropped_commands', 'degrading', 'the plant dropped malformed or implausible '
         'commands'),
    Kind('dropped_samples', 'degrading', 'the controller dropped malformed samples'),
    Kind('future_stamps', 'degrading', 'messages stamped in the future were rejected'),
    Kind('unanswered_samples', 'degrading', 'the controller left samples unanswered'),
    Kind('late_samples', 'degrading', 'the controller dropped samples held up too long '
         '(a backlog after a stall)'),
    Kind('estimator_resets', 'degrading', 'the controller re-initialised its estimator after '
         'a gap in the samples'),
    Kind('estimator_faults', 'degrading', 'a plugin estimator broke the interface (raised, '
         'returned NaN or no estimate): the controller answered those samples with zero '
         'force'),
    Kind('lockstep_timeouts', 'degrading', 'the lockstep plant stepped on without an answer: '
         'the run no longer reproduces simulate'),
    Kind('realtime_bound', 'degrading', 'the realtime deadlines did not hold the bound that '
         'keeps a realtime result meaningful'),
    Kind('late_answers', 'note', 'answers sent later than one sample period after their '
         'sample (within the bound they cost little)'),
    Kind('wakeup_misses', 'note', 'the realtime sampler woke up more than Delta/2 late'),
    Kind('teardown_fault', 'note', 'a node ended its run and every reader had its data, '
         'then its teardown hung and its watchdog ended it (exit 1, stacks in its log)'),
    Kind('missed_samples', 'note', 'samples this supervisor did not receive (the metrics are '
         'computed from the rest)'),
)}
"""Every kind of event the watch reports."""
DEGRADING = tuple(k.name for k in KINDS.values() if k.severity == 'degrading')
"""The kinds a user may accept by name (``run --allow KIND``)."""

PLANT_COUNTS = {'command_timeouts': 'force_zeroed', 'conflicting_commands':
                'conflicting_commands', 'dropped_commands': 'dropped_commands',
                'future_commands': 'future_stamps', 'lockstep_timeouts': 'lockstep_timeouts',
                'wakeup_misses': 'wakeup_misses'}
"""The plant's ``/diagnostics`` counts and the kind of event their growth is."""
CONTROLLER_COUNTS = {'dropped_samples': 'dropped_samples', 'unanswered_samples':
                     'unanswered_samples', 'conflicting_samples': 'conflicting_samples',
                     'estimator_resets': 'estimator_resets', 'late_samples': 'late_samples',
                     'estimator_faults': 'estimator_faults',
                     'future_stamped_samples':
                     'future_stamps', 'future_stamped_references': 'future_stamps'}
"""The controller's ``/diagnostics`` counts and the kind of event their growth is."""
NODE_COUNTS = {'plant': PLANT_COUNTS, 'controller': CONTROLLER_COUNTS}
QOS_OVERRIDES = 'qos_overrides.'
"""rclpy declares a read-only parameter under this prefix for each QoS setting a publisher or
subscription lets be overridden, as it creates it: no change of the node's behaviour."""


@dataclass(frozen=True)
class Event:
    """Something that happened to a run, named by its source, at a sim time."""

    kind: str
    sim_time_s: float | None
    """The run's time (s) of the newest sample when it was heard; None before sample 0."""
    source: str
    detail: str

    @property
    def severity(self) -> str:
        """The severity of its kind (:data:`KINDS`)."""
        return KINDS[self.kind].severity

    def line(self) -> str:
        """``parameter_change at t = 12.34 s: /controller: force_limit_n changed to 5e-324``."""
        when = 'before sample 0' if self.sim_time_s is None else f't = {self.sim_time_s:.2f} s'
        return f'{self.kind} at {when}: {self.source}: {self.detail}'

    def as_dict(self) -> dict[str, Any]:
        """The event as ``health`` in ``--json`` lists it."""
        return {'kind': self.kind, 'severity': self.severity, 'sim_time_s': self.sim_time_s,
                'source': self.source, 'detail': self.detail}


class RunError(RuntimeError):
    """The run failed (an ``abort`` event); the message says which node and why."""


class MissedStart(RunError):
    """The collector missed the start of the run (the run may be retried)."""


# -- realtime deadlines ----------------------------------------------------------------------
class Bound(NamedTuple):
    """The realtime deadlines a run must keep for its result to mean what the quiet run's
    does (chosen from ``benchmarks/realtime_validity.py``: docs/reliability.md)."""

    answer_p99: float
    """p99 of the answer latency (answer sent after its sample's scheduled time), in
    sample periods."""
    late_fraction: float
    """Most answers later than one period, as a fraction of the samples."""
    unanswered_fraction: float
    """Most samples without an answer, as a fraction of the samples."""

    def as_dict(self) -> dict[str, float]:
        """The bound as ``health.realtime_bound.bound`` shows it."""
        return dict(self._asdict())


REALTIME_BOUND = Bound(answer_p99=2.0, late_fraction=0.03, unanswered_fraction=0.001)
"""The bound every realtime run is held against. Measured side by side in two runs of
``benchmarks/realtime_validity.py`` (docs/reliability.md, Realtime validity): with at most 3 %
of the answers later than Delta (p99 at most 1.63 Delta) the RMS tracking error stayed within
1.2 times the quiet run's; from 4 to 10 % it was 1.05 to 1.61 times, from 13 % on 1.57 to 2.4
times, and a stall that let the plant zero the force 27 times."""


@dataclass
class Deadlines:
    """The realtime deadline figures of a run: when each answer left against its sample's
    scheduled time (the answer latency; late beyond one period), when each sample left (the
    departure lateness), and the plant's own wake-up figures, all in sample periods."""

    samples: int = 0
    answered: int = 0
    late: int = 0
    answer_latency: dict[str, float] = field(default_factory=dict)
    departure_lateness: dict[str, float] = field(default_factory=dict)
    wakeups: dict[str, float] = field(default_factory=dict)

    @classmethod
    def of(cls, rec: Recording, period_ns: int,
           wakeups: Mapping[str, float] | None = None) -> 'Deadlines':
        """The figures of the recording's samples (those with a send time)."""
        stamps = sorted(s for s in rec.truth if s in rec.sample_sent_ns)
        latency = np.array([rec.answer_sent_ns[s] - s for s in stamps
                            if s in rec.answer_sent_ns], dtype=float) / period_ns
        departure = np.array([rec.sample_sent_ns[s] - s for s in stamps],
                             dtype=float) / period_ns
        return cls(samples=len(stamps), answered=int(latency.size),
                   late=int(np.sum(latency > 1.0)), answer_latency=summary(latency),
                   departure_lateness=summary(departure), wakeups=dict(wakeups or {}))

    def unanswered(self) -> int:
        """Samples the controller sent no answer to (as the collector heard it)."""
        return self.samples - self.answered

    def beyond(self, bound: Bound) -> list[str]:
        """What of ``bound`` these figures break (empty: it held)."""
        if not self.samples:
            return ['no sample with a send time']
        broken = []
        p99 = self.answer_latency.get('p99', math.inf)
        if not p99 <= bound.answer_p99:
            broken.append(f'answer latency p99 {p99:.3g} Delta > {bound.answer_p99:g}')
        if self.late > bound.late_fraction * self.samples:
            broken.append(f'{self.late} of {self.samples} answers later than Delta '
                          f'(> {100 * bound.late_fraction:g} %)')
        if self.unanswered() > bound.unanswered_fraction * self.samples:
            broken.append(f'{self.unanswered()} of {self.samples} samples unanswered '
                          f'(> {100 * bound.unanswered_fraction:g} %)')
        return broken

    def line(self) -> str:
        """The figures in one line: answer latency p50/p99/max, late and unanswered answers,
        the sampler's wake-up p99 and misses."""
        a = self.answer_latency
        text = (f'answers p50 {a.get("p50", math.nan):.3f}, p99 {a.get("p99", math.nan):.3f}, '
                f'max {a.get("max", math.nan):.3f} Delta; {self.late} late (> Delta), '
                f'{self.unanswered()} unanswered of {self.samples}')
        if self.wakeups.get('count'):
            text += (f'; wake-ups p99 {self.wakeups["p99"]:.3f} Delta, '
                     f'{int(self.wakeups["misses"])} misses')
        return text

    def as_dict(self) -> dict[str, Any]:
        """The figures as ``health.deadlines`` shows them."""
        return {'samples': self.samples, 'answered': self.answered,
                'late_answers': self.late, 'unanswered': self.unanswered(),
                'answer_latency_of_period': self.answer_latency,
                'departure_lateness_of_period': self.departure_lateness,
                'wakeup_lateness_of_period': self.wakeups}


def summary(values: np.ndarray) -> dict[str, float]:
    """mean, p50, p99 and max of ``values`` (empty for none)."""
    if values.size == 0:
        return {}
    return {'mean': float(values.mean()), 'p50': float(np.median(values)),
            'p99': float(np.percentile(values, 99)), 'max': float(values.max())}


# -- the watch -------------------------------------------------------------------------------
@dataclass
class Health:
    """What the watch found: every event, the nodes' last counts, and the deadlines."""

    events: list[Event] = field(default_factory=list)
    node_counts: dict[str, dict[str, int]] = field(default_factory=dict)
    deadlines: Deadlines | None = None
    bound: Bound | None = None
    diagnostics: dict[str, int] = field(default_factory=lambda: {
        'messages': 0, 'bytes': 0, 'oversized': 0})

    def counts(self) -> dict[str, int]:
        """Events per kind."""
        out: dict[str, int] = {}
        for event in self.events:
            out[event.kind] = out.get(event.kind, 0) + 1
        return out

    def of(self, *severities: str) -> list[Event]:
        """The events of these severities, in the order they came."""
        return [e for e in self.events if e.severity in severities]

    def bound_held(self) -> bool | None:
        """Whether the realtime bound held (None: not a realtime run)."""
        if self.deadlines is None or self.bound is None:
            return None
        return not self.deadlines.beyond(self.bound)

    def as_dict(self) -> dict[str, Any]:
        """The ``health`` section of ``run --json``."""
        out: dict[str, Any] = {'events': [e.as_dict() for e in self.events],
                               'counts': self.counts(), 'node_counts': self.node_counts,
                               'diagnostics': dict(self.diagnostics)}
        if self.deadlines is not None:
            out['deadlines'] = self.deadlines.as_dict()
            out['realtime_bound'] = {'bound': self.bound.as_dict() if self.bound else None,
                                     'held': self.bound_held(),
                                     'broken': (self.deadlines.beyond(self.bound)
                                                if self.bound else [])}
        return out


class Watch:
    """Turns what the collector heard and what the graph shows into :class:`Event`\\ s.

    :param pipeline: the names of the run's nodes (``plant``, ``controller``, ...).
    :param sim_time: the run's sim time now (s), None before sample 0.
    :param report: called with each event as it is found (a warning line for the user).
    """

    def __init__(self, pipeline: Sequence[str], sim_time: Callable[[], float | None],
                 report: Callable[[Event], None] = lambda event: None) -> None:
        self.pipeline = tuple(pipeline)
        self.health = Health()
        self.stepping = False
        """Whether the plant steps: from then on, a parameter change or transition is news."""
        self._sim_time = sim_time
        self._report = report
        self._foreign_diagnostics: set[str] = set()
        self._answers_checked = 0
        self._transitions: dict[str, tuple[str, str]] = {}
        self._late = 0

    def add(self, kind: str, source: str, detail: str) -> Event:
        """Record an event of ``kind`` now; raise :class:`RunError` for an ``abort``."""
        event = Event(kind, self._sim_time(), source, detail)
        self.health.events.append(event)
        self._report(event)
        if event.severity == 'abort':
            raise RunError(f'{event.source}: {event.detail}')
        return event

    def hear(self, news: News) -> None:
        """Take what the collector heard since the last call."""
        diag = self.health.diagnostics
        diag['messages'] += news.diagnostics_messages
        diag['bytes'] += news.diagnostics_bytes
        diag['oversized'] += news.oversized_diagnostics
        own = {f'/{name}' for name in self.pipeline}
        if self.stepping:
            for change in news.parameter_changes:
                if change.node in own and not change.name.startswith(QOS_OVERRIDES):
                    self.add('parameter_change', change.node,
                             f'{change.name} {change.what}'
                             + (f' to {change.value}' if change.what != 'deleted' else ''))
            for t in news.transitions:
                self._transition(t)
        for status in news.statuses:
            if status.node in NODE_COUNTS and status.node in self.pipeline:
                self._counts(status.node, status.values)

    def _transition(self, step: Transition) -> None:
        """One event per transition, once it reached its next primary state: ``deactivating:
        active -> inactive``."""
        if not step.goal_is_primary:
            self._transitions[step.node] = (step.start, step.goal)
            return
        start, via = self._transitions.pop(step.node, (step.start, 'transition'))
        self.add('lifecycle_transition', f'/{step.node}', f'{via}: {start} -> {step.goal}')

    def _counts(self, node: str, values: Mapping[str, str]) -> None:
        """Events for each of a node's counts that grew since its last report."""
        last = self.health.node_counts.setdefault(node, {})
        for key, kind in NODE_COUNTS[node].items():
            try:
                now = int(values[key])
            except (KeyError, ValueError):
                continue
            grown = now - last.get(key, 0)
            last[key] = now
            if grown > 0:
                self.add(kind, f'/{node}', f'{grown} more {key.replace("_", " ")} '
                                           f'({now} in all)')

    def foreign_diagnostics(self, names: Iterable[str]) -> None:
        """Name the publishers of ``/diagnostics`` outside the pipeline, once each."""
        new = sorted(set(names) - self._foreign_diagnostics)
        if new:
            self._foreign_diagnostics |= set(new)
            bytes_ = self.health.diagnostics['bytes']
            self.add('foreign_diagnostics', ', '.join(new),
                     f'publishes /diagnostics beside the pipeline (recorded with the run; '
                     f'{bytes_ / 2 ** 20:.1f} MB of /diagnostics so far)')

    def late_answers(self, rec: Recording, period_ns: int) -> None:
        """A note for the answers sent later than one period since the last call (those
        decoded since: the recording's dicts keep their insertion order)."""
        fresh = itertools.islice(rec.answer_sent_ns.items(), self._answers_checked, None)
        late = sum(1 for s, sent in fresh if sent - s > period_ns)
        self._answers_checked = len(rec.answer_sent_ns)
        if late:
            self._late += late
            self.add('late_answers', '/controller',
                     f'{late} more answers sent later than Delta after their sample '
                     f'({self._late} in all)')

    def settle_counts(self, node: str, final: Mapping[str, int]) -> None:
        """Reconcile a node's counts with its final figures (its done line): what its last
        reports did not show yet becomes events now."""
        self._counts(node, {k: str(v) for k, v in final.items()})
