"""Reading a recording back: MCAP decoding and the join by header stamp into columns.

A recording (a bare ``.mcap`` file or a rosbag2 directory with ``metadata.yaml``) is decoded
with the MCAP reader and mcap-ros2-support's CDR decoder, using the message definitions stored
in the file, and joined by header stamp into one row per encoder sample, with the columns of
:data:`friction_control.sim.metrics.COLUMNS`:

* ``t`` from the encoder stamps: sim time as recorded when the run had a ``/clock``
  (lockstep), else seconds since the first encoder stamp (realtime);
* ``x_meas``, ``v_meas`` from ``/encoder`` (``v_meas`` NaN when no velocity is measured),
  the stage joint's where it carries several (a ros2_control ``/joint_states``: the joint
  the commands name, or the one given);
* ``tau2`` from the ``/force_command`` whose stamp is that of sample k (the command answering
  it; unstamped ``Float64MultiArray`` commands: the ``tau2`` of ``/controller/state``, the
  force the controller sent), ``psi_hat`` from ``/controller/state`` with that stamp. A
  sample left unanswered keeps the previous value (what the plant went on applying) and is
  counted in the notes; with no command topic at all the run is open loop, ``tau2 = 0``;
* ``x, v, tau1, psi, friction, applied, psi_mean, stuck_time`` from ``/plant/ground_truth``
  (looked up by joint name); a recording without it (``ros2 bag record /encoder
  /force_command /reference``, a real stage) has them NaN, every encoder sample kept, and
  :attr:`Recording.ground_truth` False: what needs them is not measured;
* ``y, yd, ydd`` from the newest ``/reference`` valid at or before ``t_k``, extrapolated to
  ``t_k`` with constant acceleration. In lockstep the reference is stamped ``t_k`` and this is
  exact; in realtime it may be older, and the notes say for how many samples and by how much.

The metrics of these columns are :func:`friction_control.sim.metrics.compute_metrics`, so a
lockstep recording gives the numbers ``simulate`` gives; the figures are drawn by
:mod:`friction_control.recording.figures`. mcap is imported inside the functions, so the CLI
stays fast.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from friction_control.interface import (CLOCK_TOPIC, COMMAND_TOPIC, ENCODER_TOPIC,
                                        REFERENCE_TOPIC)
from friction_control.interface import CONTROLLER_STATE_TOPIC as STATE_TOPIC
from friction_control.interface import GROUND_TRUTH_TOPIC as TRUTH_TOPIC
from friction_control.interface import RECORDED_TOPICS as TOPICS
from friction_control.sim.metrics import COLUMNS

TRUTH_FIELDS = {'x': 'x', 'v': 'v', 'friction': 'friction', 'tau1': 'tau1', 'psi': 'psi',
                'applied': 'applied_force', 'psi_mean': 'psi_mean',
                'stuck_time': 'stuck_time'}
"""Column name -> joint name in ``/plant/ground_truth``."""

MCAP_MAGIC = b'\x89MCAP0\r\n'
JITTER_TOLERANCE_NS = 1000
"""Stamps deviating from a regular grid by more than this (1 us) make a run realtime."""
OTHER_CLOCK_S = 86_400.0
"""Stamps further than this (a day) from the publish times are on another clock than the
publishers' system clock: sim time (a lockstep run recorded without ``/clock``)."""
GROUND_TRUTH_METRICS = ('rms_tracking_error_m', 'max_tracking_error_m',
                        'rms_estimation_error_n', 'max_estimation_error_n', 'stuck_fraction')
"""The metrics of :func:`~friction_control.sim.metrics.compute_metrics` that need the plant's
ground truth (its true position, psi and stiction); the measured tracking error
(:func:`measured_metrics`) and the force statistics need only the measured topics."""


class RecordingError(RuntimeError):
    """A recording that cannot be read or joined; the message says why."""


def sim_time_stamps(stamps_ns: np.ndarray, publish_ns: np.ndarray) -> bool:
    """Whether the stamps are on another clock than the publish times (further than
    :data:`OTHER_CLOCK_S` from them): sim time. The publish times (DDS source timestamps)
    are always the system clock; a realtime plant stamps with it too."""
    if not len(stamps_ns):
        return False
    offset = np.median((np.asarray(publish_ns) - np.asarray(stamps_ns)).astype(float))
    return bool(abs(offset) > OTHER_CLOCK_S * 1e9)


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
    def sim_time_stamps(self) -> bool:
        """Whether the stamps are sim time though no ``/clock`` was recorded
        (:func:`sim_time_stamps`)."""
        return not self.has_clock and sim_time_stamps(self.stamps_ns, self.encoder_publish_ns)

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
        """Realtime run: stamps on the system clock (no ``/clock`` recorded, and no sim-time
        stamps), or stamps off the regular grid."""
        return not (self.has_clock or self.sim_time_stamps) or self.irregular

    def stats(self) -> dict[str, Any]:
        """Summary numbers for the metrics JSON, each key with its unit: jitter and schedule
        deviation in sample periods (``_periods``) and in ms, latencies in ms."""
        out: dict[str, Any] = {
            'mode': 'realtime' if self.realtime else 'lockstep',
            'clock_recorded': self.has_clock,
            **({'sim_time_stamps': True} if self.sim_time_stamps else {}),
            'nominal_period_s': self.nominal_period_ns / 1e9,
            'missed_slots': self.missed_slots,
        }
        if not self.realtime:
            # Publish times are wall clock and log times the recorder's sim time: neither
            # measures anything against sim-time stamps. Lockstep has no timing to report.
            return out
        for name, values in (('period_jitter', self.period_jitter),
                             ('schedule_deviation', self.schedule_deviation)):
            if values.size:  # in sample periods (0.01: a hundredth of Delta), and in ms
                out[f'{name}_rms_periods'] = float(np.sqrt(np.mean(values ** 2)))
                out[f'{name}_max_abs_periods'] = float(np.max(np.abs(values)))
                ms = values * self.nominal_period_ns / 1e6
                out[f'{name}_ms_rms'] = float(np.sqrt(np.mean(ms ** 2)))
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
    ground_truth: bool = True
    """Whether ``/plant/ground_truth`` was recorded (else its columns are NaN)."""
    parameter_changes: list['ParameterChange'] = field(default_factory=list)
    """Parameters set while the run ran (``ros2 param set``), from ``/parameter_events``
    where the recording holds it, on the columns' time axis."""

    def plot_columns(self) -> dict[str, np.ndarray]:
        """The columns with held values blanked (NaN), so figures show gaps, not guesses."""
        cols = dict(self.columns)
        for name, present in self.recorded.items():
            cols[name] = np.where(present, cols[name], math.nan)
        return cols


def measured_metrics(columns: Mapping[str, np.ndarray],
                     window_start: float | None = None) -> dict[str, float]:
    """The tracking error of the measured position, ``x_meas - y``, over the metric window of
    :func:`~friction_control.sim.metrics.compute_metrics`: what a recording without ground
    truth tells of tracking (it includes the encoder's noise and quantisation)."""
    from friction_control.sim.metrics import compute_metrics

    measured = compute_metrics({**columns, 'x': columns['x_meas']}, window_start)
    return {'rms_measured_tracking_error_m': measured['rms_tracking_error_m'],
            'max_measured_tracking_error_m': measured['max_tracking_error_m']}


PARAMETER_EVENTS_TOPIC = '/parameter_events'
"""Where every ROS node announces its parameter changes (rcl_interfaces/ParameterEvent);
``ros2 bag record -a`` records it, the package's recorder when it is in its ``topics``."""


@dataclass(frozen=True)
class ParameterChange:
    """One parameter set on a running node: when (s, on the columns' ``t``), which, to what."""

    t_s: float
    node: str
    name: str
    value: Any

    def label(self) -> str:
        value = f'{self.value:g}' if isinstance(self.value, float) else str(self.value)
        return f'{self.name} := {value}'


def _parameter_value(value: Any) -> Any:
    """An rcl_interfaces/ParameterValue as a Python value (its ``type`` says which field)."""
    fields = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
              5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
              8: 'double_array_value', 9: 'string_array_value'}
    name = fields.get(int(value.type))
    if name is None:
        return None
    got = getattr(value, name)
    return list(got) if name.endswith('_array_value') else got


def parameter_changes(events: Sequence['_Msg'], t0_ns: int, has_clock: bool,
                      t_end_s: float) -> tuple[list[ParameterChange], int]:
    """The changed parameters of ``/parameter_events`` messages (not the declarations a node
    announces at start), placed by their log time on the columns' time axis: sim time with
    ``/clock`` (the recorder's log times are sim time then), else time since the first
    encoder stamp. Returns them and how many fell outside the run."""
    out: list[ParameterChange] = []
    outside = 0
    for item in events:
        t = item.log_ns / 1e9 if has_clock else (item.log_ns - t0_ns) / 1e9
        for p in getattr(item.msg, 'changed_parameters', []):
            if not 0.0 <= t <= t_end_s:
                outside += 1
                continue
            out.append(ParameterChange(t, str(item.msg.node), str(p.name),
                                       _parameter_value(p.value)))
    return out, outside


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
        raise RecordingError(f'{path}: no such recording (expected a .mcap file or a bag '
                             f'directory)')
    meta = path / 'metadata.yaml'
    if meta.is_file():
        import yaml
        try:
            info = (yaml.safe_load(meta.read_text()) or {})['rosbag2_bagfile_information']
        except (yaml.YAMLError, KeyError, TypeError) as exc:
            raise RecordingError(f'{meta}: not a rosbag2 metadata file: {exc}') from None
        storage = info.get('storage_identifier', 'mcap')
        if storage != 'mcap':
            raise RecordingError(f'{path}: storage {storage!r}; only MCAP bags can be reported')
        files = [path / p for p in info.get('relative_file_paths') or []]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise RecordingError(f'{path}: metadata.yaml lists missing files {missing}')
        if files:
            return files
    files = sorted(path.glob('*.mcap'))
    if not files:
        raise RecordingError(f'{path}: bag directory without .mcap files')
    return files


def _iter_file(path: Path, topics: Sequence[str], notes: list[str]) -> Iterator[tuple[str, _Msg]]:
    """Decoded messages of one file; an unfinished file is streamed up to where it ends."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, SeekingReader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, 'rb') as stream:
        if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(f'{path}: not an MCAP file (no MCAP magic at its start)')
        stream.seek(0)
        try:
            reader = SeekingReader(stream, decoder_factories=[DecoderFactory()])
            reader.get_summary()
        except (McapError, EOFError, ValueError, OSError, struct.error):
            # No footer: a recorder that was killed. Read the whole chunks that are there.
            stream.seek(0)
            reader = NonSeekingReader(stream, decoder_factories=[DecoderFactory()])
            notes.append(f'{path.name} was not finished (no summary): read up to where it '
                         f'ends; friction_control.recording.salvage.salvage() can repair it')
        count = 0
        try:
            for _schema, channel, message, decoded in reader.iter_decoded_messages(
                    topics=list(topics), log_time_order=False):
                count += 1
                yield channel.topic, _Msg(message.log_time, message.publish_time, decoded)
        except (McapError, EOFError, ValueError, struct.error) as exc:
            if isinstance(reader, SeekingReader):
                raise RecordingError(f'{path}: cannot read: {exc}') from exc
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


def topic_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic of a finished recording, from its files' summary statistics (no
    message is read): what ``run`` holds against what the pipeline published.

    :raises RecordingError: for a file without a summary (an unfinished one: salvage it).
    """
    from mcap.exceptions import McapError
    from mcap.reader import SeekingReader

    counts: dict[str, int] = {}
    for file in mcap_files(path):
        with open(file, 'rb') as stream:
            try:
                summary = SeekingReader(stream).get_summary()
            except (McapError, EOFError, ValueError, OSError, struct.error) as exc:
                raise RecordingError(f'{file}: no summary ({exc}): not finished') from None
            if summary is None or summary.statistics is None:
                raise RecordingError(f'{file}: no summary statistics: not finished')
            for channel_id, count in summary.statistics.channel_message_counts.items():
                topic = summary.channels[channel_id].topic
                counts[topic] = counts.get(topic, 0) + count
    return counts


def _stamp_ns(msg: Any) -> int:
    """Header stamp in integer nanoseconds."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _named(msg: Any, names: Iterable[str], topic: str,
           field: str = 'position') -> dict[str, float]:
    """Values of a JointState's ``field`` by joint name (NaN for absent names)."""
    index = {n: i for i, n in enumerate(msg.name)}
    values = list(getattr(msg, field))
    out = {}
    for name in names:
        i = index.get(name)
        out[name] = float(values[i]) if i is not None and i < len(values) else math.nan
    return out


def _first(values: Sequence[float]) -> float:
    return float(values[0]) if len(values) else math.nan


def _joint_value(msg: Any, field: str, joint: str | None) -> float:
    """``joint``'s entry of a JointState's ``field`` (NaN where absent); ``joint`` None: the
    only entry."""
    if joint is None:
        return _first(getattr(msg, field))
    return _named(msg, [joint], ENCODER_TOPIC, field)[joint]


def stage_joint(encoder: Sequence[_Msg], commands: Sequence[_Msg],
                joint: str | None = None) -> tuple[str | None, str | None]:
    """The stage's joint in ``/encoder`` and, where it was a guess, a note saying so.

    ``joint`` when given (it must be there); None when every sample carries one joint (the
    package's own); else the joint the stamped commands name (the controller's
    ``joint_name``), as a ros2_control stage's ``/joint_states`` carries several; with
    unstamped commands (which name no joint), the first sample's first joint, noted.

    :raises RecordingError: for a ``joint`` the samples lack.
    """
    names: set[str] = set()
    for item in encoder:
        names.update(item.msg.name)
    if joint is not None:
        if joint not in names:
            raise RecordingError(f'{ENCODER_TOPIC} has no joint {joint!r} (its joints: '
                                 f'{sorted(names)})')
        return joint, None
    if len(names) <= 1:
        return None, None
    named = [n for c in commands if hasattr(c.msg, 'name') for n in c.msg.name]
    if named and named[0] in names:
        return named[0], None
    first = encoder[0].msg.name[0]
    return first, (f'{ENCODER_TOPIC} carries the joints {sorted(names)} and no stamped '
                   f'{COMMAND_TOPIC} names the stage: x_meas and v_meas are taken from '
                   f'{first!r}, the first one (report --joint says which it is)')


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
         nominal_period_s: float | None = None, joint: str | None = None) -> Recording:
    """Join decoded messages by header stamp into :data:`COLUMNS` (see the module doc);
    ``x_meas`` and ``v_meas`` are the stage joint's (:func:`stage_joint`)."""
    notes: list[str] = []
    counts = {t: len(v) for t, v in messages.items() if v}
    encoder, dup = _by_stamp(messages.get(ENCODER_TOPIC, []))
    if dup:
        notes.append(f'{dup} {ENCODER_TOPIC} messages repeated a stamp and were ignored')
    truth, _ = _by_stamp(messages.get(TRUTH_TOPIC, []))
    if not encoder:
        raise RecordingError(f'{source}: no {ENCODER_TOPIC} messages: nothing to report on')
    stamps = sorted(encoder)
    if not truth:
        notes.append(f'no {TRUTH_TOPIC} recorded (a real stage, or only the measured topics '
                     f'recorded): the true position, psi and stiction are unknown, so '
                     f'{", ".join(GROUND_TRUTH_METRICS)} need it; the tracking error is the '
                     f"measured one, x_meas - y (it includes the encoder's noise)")
    else:
        no_truth = [s for s in stamps if s not in truth]
        if no_truth:
            notes.append(f'{len(no_truth)} encoder samples without ground truth were left out')
            stamps = [s for s in stamps if s in truth]
    if not stamps:
        raise RecordingError(f'{source}: no encoder sample has ground truth with the same stamp')
    stamps_ns = np.array(stamps, dtype=np.int64)
    n = len(stamps)
    has_clock = bool(messages.get(CLOCK_TOPIC))
    log_ns = np.array([encoder[s].log_ns for s in stamps], dtype=np.int64)
    pub_ns = np.array([encoder[s].publish_ns or encoder[s].log_ns for s in stamps],
                      dtype=np.int64)
    sim_time = not has_clock and sim_time_stamps(stamps_ns, pub_ns)
    if has_clock or sim_time:
        t = stamps_ns / 1e9
        if sim_time:
            notes.append(f'no {CLOCK_TOPIC} recorded, but the stamps are sim time (they lie '
                         f'{(pub_ns[0] - stamps_ns[0]) / 1e9:.3g} s before the publish '
                         f"times): t is the stamps' time, no timing figures")
    else:
        t = (stamps_ns - stamps_ns[0]) / 1e9
        notes.append(f'no {CLOCK_TOPIC}: t is time since the first encoder stamp '
                     f'({stamps_ns[0]} ns)')
    cols: dict[str, np.ndarray] = {'t': t}
    stage, guessed = stage_joint([encoder[s] for s in stamps],
                                 messages.get(COMMAND_TOPIC, []), joint)
    if guessed:
        notes.append(guessed)
    cols['x_meas'] = np.array([_joint_value(encoder[s].msg, 'position', stage) for s in stamps])
    cols['v_meas'] = np.array([_joint_value(encoder[s].msg, 'velocity', stage) for s in stamps])
    if truth:
        gt = [_named(truth[s].msg, TRUTH_FIELDS.values(), TRUTH_TOPIC) for s in stamps]
        for col, name in TRUTH_FIELDS.items():
            cols[col] = np.array([row[name] for row in gt])
            if np.all(np.isnan(cols[col])):
                notes.append(f'{TRUTH_TOPIC} has no {name!r}')
    else:
        for col in TRUTH_FIELDS:
            cols[col] = np.full(n, math.nan)

    recorded: dict[str, np.ndarray] = {}
    commands = messages.get(COMMAND_TOPIC, [])
    latency = np.array([], dtype=np.int64)
    if commands and not hasattr(commands[0].msg, 'header'):
        # std_msgs/Float64MultiArray (command_interface float64_multi_array): no stamp says
        # which sample a command answers; the controller's state, stamped, holds the tau2 it
        # sent for each.
        by_stamp, _ = _by_stamp(messages.get(STATE_TOPIC, []))
        tau2, recorded['tau2'] = _held(
            {s: _named(m.msg, ['tau2'], STATE_TOPIC)['tau2'] for s, m in by_stamp.items()},
            stamps, 0.0)
        notes.append(f'{COMMAND_TOPIC} is unstamped ({type(commands[0].msg).__name__}): tau2 '
                     f"is the controller's from {STATE_TOPIC}, no command latency")
    elif commands:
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

    if nominal_period_s is not None:
        period = int(round(nominal_period_s * 1e9))
    else:
        period = nominal_period_ns(stamps_ns)
    if period <= 0:
        raise RecordingError(f'{source}: encoder stamps do not advance')
    timing = Timing(stamps_ns=stamps_ns, encoder_publish_ns=pub_ns, encoder_log_ns=log_ns,
                    command_latency_ns=latency,
                    has_clock=has_clock, nominal_period_ns=period)
    columns = {name: np.asarray(cols[name], dtype=float) for name in COLUMNS}
    return Recording(source=source, columns=columns, timing=timing, topics=counts, notes=notes,
                     recorded=recorded, ground_truth=bool(truth))


def read_recording(path: str | Path, nominal_period_s: float | None = None,
                   joint: str | None = None) -> Recording:
    """Decode and join a recording (``.mcap`` file or bag directory); ``joint`` names the
    stage's joint where ``/encoder`` carries several (default: the one the commands name)."""
    notes: list[str] = []
    messages = read_messages(path, (*TOPICS, PARAMETER_EVENTS_TOPIC), notes)
    events = messages.pop(PARAMETER_EVENTS_TOPIC)
    recording = join(messages, source=str(path), nominal_period_s=nominal_period_s,
                     joint=joint)
    recording.truncated = bool(notes)
    recording.notes[:0] = notes
    t = recording.columns['t']
    changes, outside = parameter_changes(events, int(recording.timing.stamps_ns[0]),
                                         recording.timing.has_clock, float(t[-1]))
    recording.parameter_changes = changes
    if outside:
        recording.notes.append(f'{outside} parameter change(s) on {PARAMETER_EVENTS_TOPIC} '
                               f'fell outside the run (another clock?) and are not marked')
    return recording


def detect_kind(columns: Mapping[str, np.ndarray]) -> str:
    """``closed_loop`` when a controller acted (a finite estimate or a nonzero command)."""
    psi_hat = np.asarray(columns['psi_hat'], dtype=float)
    tau2 = np.asarray(columns['tau2'], dtype=float)
    if np.any(np.isfinite(psi_hat)) or np.any(np.nan_to_num(tau2) != 0.0):
        return 'closed_loop'
    return 'open_loop'


MEASUREMENT_TOPICS = (ENCODER_TOPIC, '/joint_states')
"""Where the stage's samples may be: the package's ``/encoder`` or, on a ros2_control stage
recorded with ``ros2 bag record``, a joint_state_broadcaster's ``/joint_states``."""


def read_measurements(path: str | Path, joint: str | None = None, topic: str | None = None
                      ) -> tuple[dict[str, np.ndarray], list[str]]:
    """What a controller measured, without ground truth: the columns identification needs
    (``t``, ``x_meas``, ``v_meas``, ``applied``) and notes on how they were read.

    The samples are the JointStates of ``topic`` (default: ``/encoder``, else
    ``/joint_states``), the stage's joint picked as :func:`stage_joint` picks it. ``applied``
    at sample k is the force over the interval before it: the sample's own effort where it
    reports one (the package's plant, a joint with an effort state interface), else the
    command answering sample k-1 (``/force_command`` stamped, else ``/controller/state``'s
    ``tau2``), held over the interval as the actuator is assumed to hold it. ``t`` is time
    since the first sample. A package bag or a ``ros2 bag record`` bag, bare MCAP or directory.

    :raises RecordingError: when there are no samples or no force to balance against.
    """
    notes: list[str] = []
    topics = [topic] if topic else list(MEASUREMENT_TOPICS)
    messages = read_messages(path, [*topics, COMMAND_TOPIC, STATE_TOPIC], notes)
    found = next((t for t in topics if messages.get(t)), None)
    if found is None:
        raise RecordingError(f'{path}: no samples on {" or ".join(topics)} (--topic names '
                             f'another)')
    samples, dup = _by_stamp(messages[found])
    if dup:
        notes.append(f'{dup} {found} messages repeated a stamp and were ignored')
    stamps = sorted(samples)
    stage, guessed = stage_joint([samples[s] for s in stamps], messages[COMMAND_TOPIC], joint)
    if guessed:
        notes.append(guessed)
    stamps_ns = np.array(stamps, dtype=np.int64)
    cols = {'t': (stamps_ns - stamps_ns[0]) / 1e9,
            'x_meas': np.array([_joint_value(samples[s].msg, 'position', stage)
                                for s in stamps]),
            'v_meas': np.array([_joint_value(samples[s].msg, 'velocity', stage)
                                for s in stamps])}
    effort = np.array([_joint_value(samples[s].msg, 'effort', stage) for s in stamps])
    if np.count_nonzero(np.isfinite(effort[1:])) > 0.5 * (len(stamps) - 1):
        cols['applied'] = effort
        notes.append(f'applied force: the effort each {found} sample reports')
        return cols, notes
    commands: dict[int, float] = {}
    for item in messages[COMMAND_TOPIC]:
        if hasattr(item.msg, 'header') and item.msg.effort:
            commands[_stamp_ns(item.msg)] = _joint_value(item.msg, 'effort', stage)
    source = COMMAND_TOPIC
    if not commands:
        for item in messages[STATE_TOPIC]:
            commands[_stamp_ns(item.msg)] = _named(item.msg, ['tau2'], STATE_TOPIC)['tau2']
        source = f'{STATE_TOPIC} tau2'
    if not commands:
        raise RecordingError(f'{path}: {found} reports no effort and no command was recorded '
                             f'({COMMAND_TOPIC}, {STATE_TOPIC}): no force to balance')
    applied = np.full(len(stamps), math.nan)
    applied[1:] = [commands.get(s, math.nan) for s in stamps[:-1]]
    cols['applied'] = applied
    notes.append(f'applied force: the command answering the sample before ({source}), held '
                 f'over the interval: exact only for an actuator that delivers it at once')
    return cols, notes
