"""``report``: metrics and figures from an MCAP recording, or from simulated columns.

A recording (a bare ``.mcap`` file or a rosbag2 directory with ``metadata.yaml``) is decoded
with the MCAP reader and mcap-ros2-support's CDR decoder, using the message definitions stored
in the file, and joined by header stamp into one row per encoder sample, with the columns of
:data:`friction_control.sim.metrics.COLUMNS`:

* ``t`` from the encoder stamps: sim time as recorded when the run had a ``/clock``
  (lockstep), else seconds since the first encoder stamp (realtime);
* ``x_meas``, ``v_meas`` from ``/encoder`` (``v_meas`` NaN when no velocity is measured);
* ``tau2`` from the ``/force_command`` whose stamp is that of sample k (the command answering
  it), ``psi_hat`` from ``/controller/state`` with that stamp. A sample left unanswered keeps
  the previous value (what the plant went on applying) and is counted in the notes; with no
  command topic at all the run is open loop, ``tau2 = 0``;
* ``x, v, tau1, psi, friction, applied, psi_mean, stuck_time`` from ``/plant/ground_truth``
  (looked up by joint name);
* ``y, yd, ydd`` from the newest ``/reference`` valid at or before ``t_k``, extrapolated to
  ``t_k`` with constant acceleration. In lockstep the reference is stamped ``t_k`` and this is
  exact; in realtime it may be older, and the notes say for how many samples and by how much.

The metrics are :func:`friction_control.sim.metrics.compute_metrics` of those columns, so a
lockstep recording gives the numbers ``simulate`` gives. The figures come from
:func:`figures_from_columns`, which serves a recording and an offline simulation alike.
Heavy imports (mcap, matplotlib) happen inside the functions, so the CLI stays fast.
"""
from __future__ import annotations

import argparse
import json
import math
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from friction_control.sim.metrics import COLUMNS, compute_metrics, format_metrics

from friction_control.interface import (CLOCK_TOPIC, COMMAND_TOPIC, ENCODER_TOPIC,
                                        REFERENCE_TOPIC)
from friction_control.interface import CONTROLLER_STATE_TOPIC as STATE_TOPIC
from friction_control.interface import GROUND_TRUTH_TOPIC as TRUTH_TOPIC
from friction_control.interface import RECORDED_TOPICS as TOPICS

TRUTH_FIELDS = {'x': 'x', 'v': 'v', 'friction': 'friction', 'tau1': 'tau1', 'psi': 'psi',
                'applied': 'applied_force', 'psi_mean': 'psi_mean',
                'stuck_time': 'stuck_time'}
"""Column name -> joint name in ``/plant/ground_truth``."""

KINDS = ('auto', 'open_loop', 'closed_loop')
FIGURE_DPI = 110
FIGURE_SIZE = (6.0, 4.0)
MCAP_MAGIC = b'\x89MCAP0\r\n'
JITTER_TOLERANCE_NS = 1000
"""Stamps deviating from a regular grid by more than this (1 us) make a run realtime."""


class ReportError(RuntimeError):
    """A recording that cannot be reported on; the message says why."""


# -- reading ------------------------------------------------------------------------------
@dataclass
class Timing:
    """Sample timing of a recording, for the realtime histograms.

    The plant stamps sample k with its schedule time t_0 + k Delta (plant time), so in a
    realtime run the stamps are regular and the jitter is in *when* each sample was actually
    published: the encoder message's source timestamp, which the recorder stores as the MCAP
    publish time (the receive time where a writer left it 0). Recordings whose stamps are
    themselves irregular show that too, since then the publish times follow the stamps.

    :param stamps_ns: encoder stamps, sorted.
    :param encoder_publish_ns: when each encoder sample was published (source timestamp).
    :param encoder_log_ns: when the recorder received each encoder sample.
    :param command_latency_ns: force_command log time minus the stamp of the sample it
        answers, one per answered sample.
    :param has_clock: whether ``/clock`` was recorded (lockstep).
    :param nominal_period_ns: the period Delta the schedule is measured against.
    """

    stamps_ns: np.ndarray
    encoder_publish_ns: np.ndarray
    encoder_log_ns: np.ndarray
    command_latency_ns: np.ndarray
    has_clock: bool
    nominal_period_ns: int

    @property
    def _slots(self) -> tuple[np.ndarray, float]:
        """Schedule slot k of each stamp and the origin t_0 - (first stamp), in ns.

        Everything is taken relative to the first stamp in integers first: epoch times in
        float64 would lose 256 ns.

        ``k`` is the nearest slot, so a skipped sample does not shift the rest; ``t_0`` is
        the first stamp moved by the median offset of the stamps from their slots (zero for a
        plant's regular stamps), so one late first stamp does not shift them all.
        """
        period = self.nominal_period_ns
        rel = (self.stamps_ns - self.stamps_ns[0]).astype(float)
        offset = float(np.median(rel - np.rint(rel / period) * period))
        slots = np.rint((rel - offset) / period)
        return slots, offset

    @property
    def period_jitter(self) -> np.ndarray:
        """(p_k - p_{k-1} - Delta) / Delta of the publish times p_k, in periods."""
        return (np.diff(self.encoder_publish_ns) - self.nominal_period_ns) / self.nominal_period_ns

    @property
    def schedule_deviation(self) -> np.ndarray:
        """(p_k - (t_0 + k Delta)) / Delta: publish time against the absolute schedule."""
        slots, origin = self._slots
        rel = (self.encoder_publish_ns - self.stamps_ns[0]).astype(float) - origin
        return (rel - slots * self.nominal_period_ns) / self.nominal_period_ns

    @property
    def missed_slots(self) -> int:
        """Schedule slots between the first and last sample that have no sample."""
        if len(self.stamps_ns) < 2:
            return 0
        slots, _ = self._slots
        return max(0, int(slots[-1] - slots[0]) + 1 - len(np.unique(slots)))

    @property
    def irregular(self) -> bool:
        """Whether any stamp is off the regular grid by more than 1 us."""
        if len(self.stamps_ns) < 3:
            return False
        slots, origin = self._slots
        rel = (self.stamps_ns - self.stamps_ns[0]).astype(float) - origin
        dev = np.abs(rel - slots * self.nominal_period_ns)
        return bool(np.max(dev) > JITTER_TOLERANCE_NS)

    @property
    def realtime(self) -> bool:
        """Realtime run: no ``/clock`` recorded, or stamps off the regular grid."""
        return not self.has_clock or self.irregular

    def stats(self) -> dict[str, Any]:
        """Summary numbers for the metrics JSON (periods as fractions, latencies in ms)."""
        out: dict[str, Any] = {
            'mode': 'realtime' if self.realtime else 'lockstep',
            'clock_recorded': self.has_clock,
            'nominal_period_s': self.nominal_period_ns / 1e9,
            'missed_slots': self.missed_slots,
        }
        if not self.realtime:
            # Publish times are wall clock and log times the recorder's sim time: neither
            # measures anything against sim-time stamps. Lockstep has no timing to report.
            return out
        for name, values in (('period_jitter', self.period_jitter),
                             ('schedule_deviation', self.schedule_deviation)):
            if values.size:
                out[f'{name}_rms'] = float(np.sqrt(np.mean(values ** 2)))
                out[f'{name}_max_abs'] = float(np.max(np.abs(values)))
        for name, values in (('command_latency', self.command_latency_ns),
                             ('encoder_latency', self.encoder_log_ns - self.stamps_ns)):
            if values.size:
                ms = values / 1e6
                out[f'{name}_ms_median'] = float(np.median(ms))
                out[f'{name}_ms_p99'] = float(np.percentile(ms, 99))
                out[f'{name}_ms_max'] = float(np.max(ms))
        return out


@dataclass
class Recording:
    """A recording joined into columns, with its timing and what the join had to assume."""

    source: str
    columns: dict[str, np.ndarray]
    timing: Timing
    topics: dict[str, int]
    notes: list[str] = field(default_factory=list)
    truncated: bool = False
    recorded: dict[str, np.ndarray] = field(default_factory=dict)
    """Per held column (tau2, psi_hat): which samples had a message (False = held)."""

    def plot_columns(self) -> dict[str, np.ndarray]:
        """The columns with held values blanked (NaN), so figures show gaps, not guesses."""
        cols = dict(self.columns)
        for name, present in self.recorded.items():
            cols[name] = np.where(present, cols[name], math.nan)
        return cols


@dataclass(frozen=True)
class _Msg:
    """One decoded message with the times the recorder stored."""

    log_ns: int
    publish_ns: int
    msg: Any


def mcap_files(path: str | Path) -> list[Path]:
    """The MCAP file(s) of a recording: a ``.mcap`` file, or a bag directory's files.

    A bag directory lists its files in ``metadata.yaml`` (``relative_file_paths``); without
    one, every ``*.mcap`` in the directory is read, in name order.
    """
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise ReportError(f'{path}: no such recording (expected a .mcap file or a bag '
                          f'directory)')
    meta = path / 'metadata.yaml'
    if meta.is_file():
        import yaml
        try:
            info = (yaml.safe_load(meta.read_text()) or {})['rosbag2_bagfile_information']
        except (yaml.YAMLError, KeyError, TypeError) as exc:
            raise ReportError(f'{meta}: not a rosbag2 metadata file: {exc}') from None
        storage = info.get('storage_identifier', 'mcap')
        if storage != 'mcap':
            raise ReportError(f'{path}: storage {storage!r}; only MCAP bags can be reported')
        files = [path / p for p in info.get('relative_file_paths') or []]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise ReportError(f'{path}: metadata.yaml lists missing files {missing}')
        if files:
            return files
    files = sorted(path.glob('*.mcap'))
    if not files:
        raise ReportError(f'{path}: bag directory without .mcap files')
    return files


def _iter_file(path: Path, topics: Sequence[str], notes: list[str]) -> Iterator[tuple[str, _Msg]]:
    """Decoded messages of one file; an unfinished file is streamed up to where it ends."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, SeekingReader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, 'rb') as stream:
        if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ReportError(f'{path}: not an MCAP file (no MCAP magic at its start)')
        stream.seek(0)
        try:
            reader = SeekingReader(stream, decoder_factories=[DecoderFactory()])
            reader.get_summary()
        except (McapError, EOFError, ValueError, OSError, struct.error):
            # No footer: a recorder that was killed. Read the whole chunks that are there.
            stream.seek(0)
            reader = NonSeekingReader(stream, decoder_factories=[DecoderFactory()])
            notes.append(f'{path.name} was not finished (no summary): read up to where it '
                         f'ends; bag.salvage() can repair it')
        count = 0
        try:
            for _schema, channel, message, decoded in reader.iter_decoded_messages(
                    topics=list(topics), log_time_order=False):
                count += 1
                yield channel.topic, _Msg(message.log_time, message.publish_time, decoded)
        except (McapError, EOFError, ValueError, struct.error) as exc:
            if isinstance(reader, SeekingReader):
                raise ReportError(f'{path}: cannot read: {exc}') from exc
            notes.append(f'{path.name}: stopped at a truncated record after {count} messages')


def read_messages(path: str | Path, topics: Sequence[str] = TOPICS,
                  notes: list[str] | None = None) -> dict[str, list[_Msg]]:
    """Every decoded message of the given topics, per topic, in file order."""
    notes = [] if notes is None else notes
    out: dict[str, list[_Msg]] = {t: [] for t in topics}
    for file in mcap_files(path):
        for topic, item in _iter_file(file, topics, notes):
            out[topic].append(item)
    return out


def _stamp_ns(msg: Any) -> int:
    """Header stamp in integer nanoseconds."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _named(msg: Any, names: Iterable[str], topic: str) -> dict[str, float]:
    """Values of a JointState's ``position`` by joint name (NaN for absent names)."""
    index = {n: i for i, n in enumerate(msg.name)}
    values = list(msg.position)
    out = {}
    for name in names:
        i = index.get(name)
        out[name] = float(values[i]) if i is not None and i < len(values) else math.nan
    return out


def _first(values: Sequence[float]) -> float:
    return float(values[0]) if len(values) else math.nan


def _by_stamp(items: list[_Msg]) -> tuple[dict[int, _Msg], int]:
    """Messages keyed by header stamp (first one wins) and how many duplicates were dropped."""
    out: dict[int, _Msg] = {}
    dup = 0
    for item in items:
        key = _stamp_ns(item.msg)
        if key in out:
            dup += 1
        else:
            out[key] = item
    return out, dup


def _reference_columns(items: list[_Msg], stamps_ns: np.ndarray,
                       notes: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """y, y', y'' at each stamp: newest reference valid at or before it, extrapolated."""
    n = len(stamps_ns)
    if not items:
        notes.append(f"no {REFERENCE_TOPIC} recorded: y = y' = y'' = 0")
        return np.zeros(n), np.zeros(n), np.zeros(n)
    rows = []
    for item in items:
        msg = item.msg
        if not msg.points:
            continue
        point = msg.points[0]
        valid_ns = (_stamp_ns(msg) + int(point.time_from_start.sec) * 1_000_000_000
                    + int(point.time_from_start.nanosec))
        rows.append((valid_ns, _first(point.positions), _first(point.velocities),
                     _first(point.accelerations)))
    if not rows:
        notes.append(f'{REFERENCE_TOPIC} has no trajectory points: y = 0')
        return np.zeros(n), np.zeros(n), np.zeros(n)
    rows.sort(key=lambda r: r[0])
    ref_ns = np.array([r[0] for r in rows], dtype=np.int64)
    vals = np.array([r[1:] for r in rows], dtype=float)
    vals[:, 1:] = np.nan_to_num(vals[:, 1:])  # absent derivatives: hold y
    idx = np.searchsorted(ref_ns, stamps_ns, side='right') - 1
    before = idx < 0
    idx = np.clip(idx, 0, None)
    dt = (stamps_ns - ref_ns[idx]) / 1e9  # negative only for samples before any reference
    y0, yd0, ydd0 = vals[idx, 0], vals[idx, 1], vals[idx, 2]
    y = y0 + yd0 * dt + 0.5 * ydd0 * dt * dt
    yd = yd0 + ydd0 * dt
    y = np.where(dt == 0.0, y0, y)  # bit-exact when the stamps agree (lockstep)
    yd = np.where(dt == 0.0, yd0, yd)
    moved = np.count_nonzero(dt != 0.0)
    if moved:
        notes.append(f'reference extrapolated to t_k (constant acceleration) for {moved} of '
                     f'{n} samples, by up to {np.max(np.abs(dt)) * 1e3:.3g} ms'
                     + (f'; {np.count_nonzero(before)} samples precede the first reference'
                        if np.any(before) else ''))
    return y, yd, ydd0.copy()


def _held(values: dict[int, float], stamps: Sequence[int], initial: float) -> tuple[
        np.ndarray, np.ndarray]:
    """Value per stamp, holding the previous one where a stamp has none; which were there."""
    out = np.empty(len(stamps))
    present = np.zeros(len(stamps), dtype=bool)
    last = initial
    for i, s in enumerate(stamps):
        value = values.get(s)
        if value is not None:
            last = value
            present[i] = True
        out[i] = last
    return out, present


def nominal_period_ns(stamps_ns: np.ndarray) -> int:
    """The period the stamps follow: slope of a line through (k, t_k), to the microsecond.

    The median difference of jittered stamps is a poor estimate and would make the schedule
    seem to drift; the slope over the whole run, with k the nearest slot (so skipped samples
    count), is good to nanoseconds, and a timer's period is a whole number of microseconds.
    Regular (lockstep) stamps give their exact difference.
    """
    if len(stamps_ns) < 2:
        return 1
    diffs = np.diff(stamps_ns)
    first = int(np.median(diffs))
    if first <= 0 or np.all(diffs == diffs[0]):
        return first
    rel = (stamps_ns - stamps_ns[0]).astype(float)
    # First fit against the sample index, then re-assign slots with that period and refit
    # (a few skipped samples barely move the first fit; re-slotting removes their effect).
    slope = float(np.polyfit(np.arange(len(rel), dtype=float), rel, 1)[0])
    for _ in range(3):
        if not slope > 0.0:
            return first
        slots = np.rint(rel / slope)
        slope = float(np.polyfit(slots, rel, 1)[0])
    return max(1, int(round(slope / 1000.0)) * 1000)


def join(messages: Mapping[str, list[_Msg]], source: str = '<messages>',
         nominal_period_s: float | None = None) -> Recording:
    """Join decoded messages by header stamp into :data:`COLUMNS` (see the module doc)."""
    notes: list[str] = []
    counts = {t: len(v) for t, v in messages.items() if v}
    encoder, dup = _by_stamp(messages.get(ENCODER_TOPIC, []))
    if dup:
        notes.append(f'{dup} {ENCODER_TOPIC} messages repeated a stamp and were ignored')
    truth, _ = _by_stamp(messages.get(TRUTH_TOPIC, []))
    if not encoder:
        raise ReportError(f'{source}: no {ENCODER_TOPIC} messages: nothing to report on')
    if not truth:
        raise ReportError(f'{source}: no {TRUTH_TOPIC} messages: the report needs the '
                          f"plant's ground truth")
    stamps = sorted(encoder)
    no_truth = [s for s in stamps if s not in truth]
    if no_truth:
        notes.append(f'{len(no_truth)} encoder samples without ground truth were left out')
        stamps = [s for s in stamps if s in truth]
    if not stamps:
        raise ReportError(f'{source}: no encoder sample has ground truth with the same stamp')
    stamps_ns = np.array(stamps, dtype=np.int64)
    n = len(stamps)
    has_clock = bool(messages.get(CLOCK_TOPIC))
    if has_clock:
        t = stamps_ns / 1e9
    else:
        t = (stamps_ns - stamps_ns[0]) / 1e9
        notes.append(f'no {CLOCK_TOPIC}: t is time since the first encoder stamp '
                     f'({stamps_ns[0]} ns)')
    cols: dict[str, np.ndarray] = {'t': t}
    cols['x_meas'] = np.array([_first(encoder[s].msg.position) for s in stamps])
    cols['v_meas'] = np.array([_first(encoder[s].msg.velocity) for s in stamps])
    gt = [_named(truth[s].msg, TRUTH_FIELDS.values(), TRUTH_TOPIC) for s in stamps]
    for col, name in TRUTH_FIELDS.items():
        cols[col] = np.array([row[name] for row in gt])
        if np.all(np.isnan(cols[col])):
            notes.append(f'{TRUTH_TOPIC} has no {name!r}')

    recorded: dict[str, np.ndarray] = {}
    commands = messages.get(COMMAND_TOPIC, [])
    latency = np.array([], dtype=np.int64)
    if commands:
        by_stamp, dup = _by_stamp(commands)
        tau2, recorded['tau2'] = _held({s: _first(m.msg.effort) for s, m in by_stamp.items()},
                                       stamps, 0.0)
        holds = int(np.count_nonzero(~recorded['tau2']))
        if holds:
            notes.append(f'{holds} of {n} samples had no {COMMAND_TOPIC} answering them: '
                         f'the previous command is held (what the plant kept applying)')
        if dup:
            notes.append(f'{dup} extra commands answering an already answered sample ignored')
        wanted = set(stamps)
        latency = np.array([m.log_ns - s for s, m in sorted(by_stamp.items()) if s in wanted],
                           dtype=np.int64)
    else:
        tau2 = np.zeros(n)
        notes.append(f'no {COMMAND_TOPIC} recorded: open loop, tau2 = 0')
    cols['tau2'] = tau2
    states = messages.get(STATE_TOPIC, [])
    if states:
        by_stamp, _ = _by_stamp(states)
        psi = {s: _named(m.msg, ['psi_hat'], STATE_TOPIC)['psi_hat'] for s, m in by_stamp.items()}
        cols['psi_hat'], recorded['psi_hat'] = _held(psi, stamps, math.nan)
        holds = int(np.count_nonzero(~recorded['psi_hat']))
        if holds:
            notes.append(f'{holds} of {n} samples had no {STATE_TOPIC}: previous psi_hat held')
    else:
        cols['psi_hat'] = np.full(n, math.nan)
    cols['y'], cols['yd'], cols['ydd'] = _reference_columns(
        messages.get(REFERENCE_TOPIC, []), stamps_ns, notes)

    log_ns = np.array([encoder[s].log_ns for s in stamps], dtype=np.int64)
    pub_ns = np.array([encoder[s].publish_ns or encoder[s].log_ns for s in stamps],
                      dtype=np.int64)
    if nominal_period_s is not None:
        period = int(round(nominal_period_s * 1e9))
    else:
        period = nominal_period_ns(stamps_ns)
    if period <= 0:
        raise ReportError(f'{source}: encoder stamps do not advance')
    timing = Timing(stamps_ns=stamps_ns, encoder_publish_ns=pub_ns, encoder_log_ns=log_ns,
                    command_latency_ns=latency,
                    has_clock=has_clock, nominal_period_ns=period)
    columns = {name: np.asarray(cols[name], dtype=float) for name in COLUMNS}
    return Recording(source=source, columns=columns, timing=timing, topics=counts, notes=notes,
                     recorded=recorded)


def read_recording(path: str | Path, nominal_period_s: float | None = None) -> Recording:
    """Decode and join a recording (``.mcap`` file or bag directory)."""
    notes: list[str] = []
    messages = read_messages(path, TOPICS, notes)
    recording = join(messages, source=str(path), nominal_period_s=nominal_period_s)
    recording.truncated = bool(notes)
    recording.notes[:0] = notes
    return recording


# -- figures ------------------------------------------------------------------------------
def detect_kind(columns: Mapping[str, np.ndarray]) -> str:
    """``closed_loop`` when a controller acted (a finite estimate or a nonzero command)."""
    psi_hat = np.asarray(columns['psi_hat'], dtype=float)
    tau2 = np.asarray(columns['tau2'], dtype=float)
    if np.any(np.isfinite(psi_hat)) or np.any(np.nan_to_num(tau2) != 0.0):
        return 'closed_loop'
    return 'open_loop'


def _pyplot() -> Any:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _save(fig: Any, path: Path, dpi: int) -> Path:
    """Write a PNG quantised to a 256-colour palette: same look, a fraction of the bytes."""
    import io

    from PIL import Image

    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format='png', dpi=dpi)
    _pyplot().close(fig)
    buffer.seek(0)
    with Image.open(buffer) as image:
        image.convert('RGB').quantize(colors=256).save(path, format='PNG', optimize=True)
    return path


def plot_phase_portrait(columns: Mapping[str, np.ndarray], path: Path,
                        dpi: int = FIGURE_DPI, title: str | None = None) -> Path:
    """Fig. 2: the (x, x') portrait, with the paper's sets on x' = 0 marked from the data.

    Sticking samples (stuck_time > 0) lie on the sticking set R = {x' = 0, x > gamma*};
    gamma* is estimated as the leftmost sticking position, and left of it lies the switching
    set S, which trajectories cross. The sliding band B is the fan of slow arcs below R along
    which the stage slips towards lower normal load between stiction periods.
    """
    plt = _pyplot()
    x, v = np.asarray(columns['x']), np.asarray(columns['v'])
    t = np.asarray(columns['t'])
    stuck = np.asarray(columns['stuck_time']) > 0.0
    fig, ax = plt.subplots(figsize=FIGURE_SIZE)
    ax.plot(x, v, color='tab:blue', lw=0.35, label="trajectory (x, x')")
    ax.axhline(0.0, color='0.5', lw=0.6, zorder=1)
    if np.any(stuck):
        xs = np.unique(np.round(x[stuck], 3))
        gamma = float(xs.min())
        ax.plot(xs, np.zeros_like(xs), ls='none', marker='|', ms=6, mew=0.7,
                color='tab:red', zorder=3,
                label=f'sticking set R (stuck samples, {np.mean(stuck):.0%} of all)')
        ax.axvline(gamma, color='tab:red', ls=':', lw=1.0, zorder=2,
                   label=rf'$\gamma^* \approx {gamma:.2f}$ m (R right, S left)')
        left = float(np.min(x))
        ax.plot([left, gamma], [0.0, 0.0], color='tab:green', lw=2.5, zorder=2,
                solid_capstyle='butt', label="switching set S (crossed, x' = 0)")
        # Sliding band: slow negative arcs above R, between stiction periods.
        band = (~stuck) & (v < 0.0) & (v > -0.25) & (x > gamma)
        if np.any(band):
            bx, bv = float(np.median(x[band])), float(np.median(v[band]))
            ax.annotate('sliding band B', xy=(bx, bv), xytext=(bx - 0.15, -0.75 * abs(
                float(np.min(v)))), fontsize=9, ha='center',
                arrowprops={'arrowstyle': '->', 'color': 'k', 'lw': 0.8})
    ax.set_xlabel('position x (m)')
    ax.set_ylabel("velocity x' (m/s)")
    ax.set_title(title or rf'Phase portrait, open loop ($\tau_2 = 0$), {t[-1] - t[0]:.0f} s')
    ax.legend(loc='upper left', fontsize=7.5, framealpha=0.9)
    ax.grid(True, lw=0.3, alpha=0.5)
    return _save(fig, path, dpi)


def plot_open_loop_time(columns: Mapping[str, np.ndarray], path: Path,
                        dpi: int = FIGURE_DPI, span_s: float = 60.0) -> Path:
    """Open loop over the last ``span_s``: x, x' and tau1, stuck intervals shaded."""
    plt = _pyplot()
    t = np.asarray(columns['t'])
    sel = t >= t[-1] - span_s
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=FIGURE_SIZE, sharex=True)
    ax1.plot(t[sel], columns['x'][sel], lw=0.9, label='x (m)')
    ax1.plot(t[sel], columns['v'][sel], lw=0.9, label="x' (m/s)")
    stuck = np.asarray(columns['stuck_time'])[sel] > 0.0
    ax1.fill_between(t[sel], 0, 1, where=stuck, transform=ax1.get_xaxis_transform(),
                     color='tab:red', alpha=0.15, lw=0, label='stuck')
    ax1.set_ylabel("x (m), x' (m/s)")
    ax1.set_title('Open loop: stick-slip motion')
    ax1.legend(loc='upper right', fontsize=8, ncol=3)
    ax2.plot(t[sel], columns['tau1'][sel], lw=0.9, color='tab:green',
             label=r'external $\tau_1$')
    ax2.plot(t[sel], columns['friction'][sel], lw=0.9, color='tab:purple',
             label=r'friction $\mathcal{F}$')
    ax2.set_xlabel('time t (s)')
    ax2.set_ylabel('force (N)')
    ax2.legend(loc='upper right', fontsize=8, ncol=2)
    for ax in (ax1, ax2):
        ax.grid(True, lw=0.3, alpha=0.5)
    return _save(fig, path, dpi)


def plot_tracking(columns: Mapping[str, np.ndarray], path: Path, dpi: int = FIGURE_DPI,
                  title: str | None = None) -> Path:
    """Fig. 3: the controlled position x1 against y(t), and the tracking error."""
    plt = _pyplot()
    t = np.asarray(columns['t'])
    x, y = np.asarray(columns['x']), np.asarray(columns['y'])
    err = x - y
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=FIGURE_SIZE, sharex=True,
                                   gridspec_kw={'height_ratios': [3, 2]})
    ax1.plot(t, y, color='k', lw=1.6, ls='--', label='reference $y(t)$', zorder=3)
    ax1.plot(t, x, color='tab:blue', lw=1.0, label='controlled $x_1(t)$')
    ax1.set_ylabel('position (m)')
    ax1.set_title(title or 'Controlled position and tracking error')
    ax1.legend(loc='upper right', fontsize=8, ncol=2, framealpha=0.9)
    lo, hi = ax1.get_ylim()
    ax1.set_ylim(lo, hi + 0.3 * (hi - lo))
    mag = np.abs(err)
    floor = max(float(np.nanmax(mag)) * 1e-9, 1e-15) if mag.size else 1e-15
    ax2.semilogy(t, np.maximum(mag, floor), color='tab:red', lw=0.8, label='$|x_1 - y|$')
    ax2.set_xlabel('time t (s)')
    ax2.set_ylabel('|error| (m)')
    ax2.legend(loc='upper right', fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(True, lw=0.3, alpha=0.5)
    return _save(fig, path, dpi)


def plot_estimate(columns: Mapping[str, np.ndarray], path: Path, dpi: int = FIGURE_DPI,
                  title: str | None = None) -> Path:
    """Fig. 4: the estimate psi_hat against the true psi, and the applied force tau2.

    Top: psi_hat follows psi after a transient (eq. 11). Bottom: tau2 against -psi, since
    tau2 = -psi_hat + alpha x1 + v and, once x1 = y, alpha x1 + v = alpha y + y'' (zero for
    the paper's y = sin t with alpha = 1): tau2 counteracts psi.
    """
    plt = _pyplot()
    t = np.asarray(columns['t'])
    psi, psi_hat = np.asarray(columns['psi']), np.asarray(columns['psi_hat'])
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=FIGURE_SIZE, sharex=True)
    ax1.plot(t, psi, color='0.6', lw=2.4, label=r'true $\psi = \tau_1 - \mathcal{F}$')
    if np.any(np.isfinite(psi_hat)):
        ax1.plot(t, psi_hat, color='tab:orange', lw=0.9,
                 label=r'estimate $\bar\psi_k$ (eq. 10)')
    ax1.set_ylabel('force (N)')
    ax1.set_title(title or r'Estimated friction $\bar\psi_k$ and applied force $\tau_2$')
    ax2.plot(t, -psi, color='0.6', lw=2.4, label=r'$-\psi$ (true)')
    ax2.plot(t, columns['tau2'], color='tab:blue', lw=0.9, label=r'applied force $\tau_2$')
    ax2.set_xlabel('time t (s)')
    ax2.set_ylabel('force (N)')
    for ax in (ax1, ax2):
        ax.legend(loc='upper right', fontsize=7.5, ncol=2, framealpha=0.9)
        ax.grid(True, lw=0.3, alpha=0.5)
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, hi + 0.35 * (hi - lo))  # room for the legend
    return _save(fig, path, dpi)


def plot_jitter(timing: Timing, path: Path, dpi: int = FIGURE_DPI) -> Path:
    """Sample-period jitter and lateness against t_0 + k Delta, in fractions of the period.

    ``p_k`` is when sample k was really published (see :class:`Timing`).
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=FIGURE_SIZE)
    per, sched = timing.period_jitter, timing.schedule_deviation
    both = np.concatenate([per, sched]) if per.size else sched
    lim = max(float(np.max(np.abs(both))) if both.size else 0.0, 1e-6)
    bins = np.linspace(-lim, lim, 81)
    ax.hist(per, bins=bins, alpha=0.6, label=r'period: $p_k - p_{k-1} - \Delta$')
    ax.hist(sched, bins=bins, alpha=0.6, label=r'schedule: $p_k - (t_0 + k\Delta)$')
    ax.set_yscale('log')
    ax.set_xlabel(rf'deviation / $\Delta$ ($\Delta$ = {timing.nominal_period_ns / 1e6:g} ms;'
                  r' $p_k$ = encoder publish time)')
    ax.set_ylabel('samples')
    ax.set_title(f'Sample timing jitter ({len(timing.stamps_ns)} samples, '
                 f'{timing.missed_slots} missed slots)')
    ax.legend(loc='upper right', fontsize=8)
    ax.grid(True, lw=0.3, alpha=0.5)
    return _save(fig, path, dpi)


def plot_latency(timing: Timing, path: Path, dpi: int = FIGURE_DPI) -> Path:
    """Command latency: force_command receive time minus the stamp of the sample answered."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=FIGURE_SIZE)
    ms = timing.command_latency_ns / 1e6
    ax.hist(ms, bins=80, color='tab:purple', alpha=0.8, label='command latency')
    if ms.size:
        for q, ls in ((50, '--'), (99, ':')):
            value = float(np.percentile(ms, q))
            ax.axvline(value, color='k', ls=ls, lw=1.0, label=f'p{q} = {value:.3g} ms')
    ax.axvline(timing.nominal_period_ns / 1e6, color='tab:red', lw=1.0,
               label=rf'$\Delta$ = {timing.nominal_period_ns / 1e6:g} ms')
    ax.set_yscale('log')
    ax.set_xlabel('latency (ms): command log time - encoder stamp')
    ax.set_ylabel('commands')
    ax.set_title(f'Command latency ({ms.size} commands)')
    ax.legend(loc='upper right', fontsize=8)
    ax.grid(True, lw=0.3, alpha=0.5)
    return _save(fig, path, dpi)


FIGURE_NAMES = {
    'phase_portrait': 'fig2_phase_portrait.png',
    'open_loop_time': 'open_loop_time.png',
    'tracking': 'fig3_tracking.png',
    'estimate': 'fig4_estimate.png',
    'jitter': 'timing_jitter.png',
    'latency': 'command_latency.png',
}


def figures_from_columns(columns: Mapping[str, np.ndarray], out_dir: str | Path,
                         kind: str = 'auto', timing: Timing | None = None, *,
                         dpi: int = FIGURE_DPI) -> dict[str, Path]:
    """Write the figures of a run given as columns (a recording's or ``simulate()``'s).

    Open loop: the phase portrait (Fig. 2) and a time series; closed loop: tracking (Fig. 3)
    and estimate (Fig. 4). With the timing of a realtime recording, the jitter and latency
    histograms too. Returns figure name -> file.
    """
    if kind not in KINDS:
        raise ValueError(f'kind must be one of {KINDS}, got {kind!r}')
    if kind == 'auto':
        kind = detect_kind(columns)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cols = {k: np.asarray(v, dtype=float) for k, v in columns.items()}
    written: dict[str, Path] = {}

    def target(name: str) -> Path:
        return out / FIGURE_NAMES[name]

    if kind == 'open_loop':
        written['phase_portrait'] = plot_phase_portrait(cols, target('phase_portrait'), dpi)
        written['open_loop_time'] = plot_open_loop_time(cols, target('open_loop_time'), dpi)
    else:
        written['tracking'] = plot_tracking(cols, target('tracking'), dpi)
        written['estimate'] = plot_estimate(cols, target('estimate'), dpi)
    if timing is not None and timing.realtime and len(timing.stamps_ns) > 2:
        written['jitter'] = plot_jitter(timing, target('jitter'), dpi)
        if timing.command_latency_ns.size:
            written['latency'] = plot_latency(timing, target('latency'), dpi)
    return written


# -- the command --------------------------------------------------------------------------
def _json_safe(value: Any) -> Any:
    """NaN/inf -> None, so the file is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def default_out_dir(path: str | Path) -> Path:
    """``runs/NAME.mcap`` -> ``runs/NAME_report``; a bag directory ``D`` -> ``D_report``."""
    path = Path(path)
    stem = path.stem if path.suffix == '.mcap' else path.name
    return path.parent / f'{stem}_report'


def report(path: str | Path, out_dir: str | Path | None = None,
           window_start: float | None = None, kind: str = 'auto',
           nominal_period_s: float | None = None, dpi: int = FIGURE_DPI) -> dict[str, Any]:
    """Read a recording, write ``metrics.json`` and the figures; return the metrics dict.

    The top-level metric keys are exactly those of :func:`compute_metrics`, so they compare
    one to one with ``simulate --json``; ``timing``, ``topics``, ``notes`` and ``figures``
    say how the recording was read.
    """
    recording = read_recording(path, nominal_period_s=nominal_period_s)
    out = Path(out_dir) if out_dir is not None else default_out_dir(path)
    metrics: dict[str, Any] = compute_metrics(recording.columns, window_start)
    kind = detect_kind(recording.columns) if kind == 'auto' else kind
    figures = figures_from_columns(recording.plot_columns(), out, kind, recording.timing,
                                   dpi=dpi)
    metrics.update({
        'recording': str(path),
        'kind': kind,
        'timing': recording.timing.stats(),
        'topics': recording.topics,
        'notes': recording.notes,
        'figures': {name: str(p) for name, p in figures.items()},
        'metrics_file': str(out / 'metrics.json'),
    })
    (out / 'metrics.json').write_text(json.dumps(_json_safe(metrics), indent=2) + '\n')
    return metrics


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('recording', help='MCAP recording: runs/NAME.mcap or a bag directory '
                        'with metadata.yaml')
    parser.add_argument('--out', metavar='DIR', default=None,
                        help='where metrics.json and the PNG figures go; default '
                        'NAME_report beside the recording')
    parser.add_argument('--window-start', type=float, default=None,
                        help='start of the metric window (s); default 20 s')
    parser.add_argument('--kind', choices=KINDS, default='auto',
                        help='which figures: open_loop (Fig. 2) or closed_loop (Figs. 3, 4); '
                        'default from the data')
    parser.add_argument('--period', type=float, default=None, metavar='S',
                        help='nominal sample period for the jitter histogram; default '
                        'fitted to the encoder stamps (to 1 us)')
    parser.add_argument('--json', action='store_true', help='print the metrics as JSON')


def execute(args: argparse.Namespace) -> int:
    try:
        metrics = report(args.recording, args.out, args.window_start, args.kind, args.period)
    except (ReportError, ValueError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(_json_safe(metrics), indent=2))
        return 0
    shown = {k: v for k, v in metrics.items()
             if k not in ('timing', 'topics', 'notes', 'figures', 'metrics_file')}
    print(format_metrics(shown))
    print(format_metrics({f'timing.{k}': v for k, v in metrics['timing'].items()}))
    for note in metrics['notes']:
        print(f'note: {note}')
    for path in [*metrics['figures'].values(), metrics['metrics_file']]:
        print(f'wrote {path}')
    return 0
