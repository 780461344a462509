"""MCAP bag writer that readers take for a ``ros2 bag record -s mcap`` bag (Jazzy).

This module does not import rclpy, so bags can be written, checked and salvaged offline. It
reproduces what rosbag2's MCAP storage plugin writes (see ``ROSBAG2_MCAP.md``):

* header profile ``ros2``; one schema per type named ``pkg/msg/Type`` with encoding ``ros2msg``
  and the text rosbag2's ``LocalMessageDefinitionSource`` builds (the ``.msg`` file followed by
  every nested dependency once, depth-first pre-order, alphabetical within a level);
* channels with message encoding ``cdr`` and exactly the metadata keys
  ``offered_qos_profiles`` (rosbag2's YAML list) and ``topic_type_hash`` (``RIHS01_...``);
* messages with log time = receive time, publish time = source timestamp, sequence 0;
* a ``rosbag2`` metadata record (``serialized_metadata``) at open and again at close, and, for a
  bag directory, a version-9 ``metadata.yaml`` beside ``<name>_0.mcap``;
* chunked, indexed files with a summary, chunks uncompressed or zstd, and a periodic flush so a
  killed recorder loses at most one flush period; :func:`salvage` rewrites the readable prefix of
  such a truncated file into a finished one.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import re
import shutil
import struct
import sys
import threading
import time
import zlib
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator, Mapping, Sequence

import mcap
import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (Attachment, Channel, Chunk, DataEnd, Footer, Header, McapRecord, Message,
                          Metadata, Schema)
from mcap.writer import CompressionType, IndexType, Writer

__all__ = [
    'BAG_METADATA_VERSION',
    'BagWriter',
    'COMPRESSIONS',
    'DEFAULT_CHUNK_SIZE',
    'INFINITE_DURATION',
    'MessageDefinition',
    'MessageDefinitionSource',
    'OfferedQos',
    'SalvageReport',
    'SequenceTracker',
    'TopicStats',
    'parse_msg_dependencies',
    'qos_profiles_to_yaml',
    'salvage',
]

#: ``metadata.yaml`` version written by rosbag2 on Jazzy.
BAG_METADATA_VERSION = 9
#: rosbag2's default MCAP chunk size in bytes.
DEFAULT_CHUNK_SIZE = 786432
#: Supported chunk compressions (parameter values).
COMPRESSIONS = ('none', 'zstd')
#: rmw's infinite duration split as rosbag2 writes it: (sec, nsec).
INFINITE_DURATION = (9223372036, 854775807)
#: Free-form library string of the MCAP header (no reader checks it).
LIBRARY = f'friction_control bag writer (mcap-python {mcap.__version__})'

_MCAP_MAGIC = b'\x89MCAP0\r\n'
_DELIMITER = '=' * 80 + '\n'
# rosbag2's MSG_FIELD_TYPE_REGEX: the type of every field line (comments cannot match, '#' is
# not in the class); applied to the whole text, not line by line, exactly like rosbag2.
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
# rosbag2's PRIMITIVE_TYPES (wstring, time and duration are not in rosbag2's list either).
_PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string'})
_ROS_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_NAME = re.compile(rf'^({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})$')
_MAX_RECURSION_DEPTH = 50
# rmw reports this when the middleware has no publication sequence numbers.
_SEQUENCE_UNSUPPORTED = 2 ** 64 - 1


def parse_msg_dependencies(text: str, package: str) -> list[str]:
    """Return the non-primitive field types of a ``.msg`` text as rosbag2 finds them.

    :param text: The ``.msg`` file content.
    :param package: Package of the message, used for bare type names (``Foo`` -> ``pkg/Foo``).
    :returns: Sorted, de-duplicated ``pkg/Type`` names (``std::set`` order in rosbag2).
    """
    dependencies = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVE_TYPES:
            continue
        dependencies.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(dependencies)


@dataclasses.dataclass(frozen=True)
class MessageDefinition:
    """A schema as stored in MCAP: encoding (``ros2msg``, ``ros2idl`` or ``''``) and text."""

    encoding: str
    text: str


class MessageDefinitionSource:
    """Builds complete message definitions and type hashes from installed interface files.

    Mirrors rosbag2's ``LocalMessageDefinitionSource``: files are looked up as
    ``share/<pkg>/msg/<Type>.msg`` (falling back to ``.idl``), either below the given install
    prefixes or through the ament index (``AMENT_PREFIX_PATH``).
    """

    def __init__(self, prefixes: Sequence[str | os.PathLike[str]] | None = None) -> None:
        """Create a source.

        :param prefixes: Install prefixes to search, in order; ``None`` uses the ament index.
        """
        self._prefixes = None if prefixes is None else [Path(p) for p in prefixes]
        self._files: dict[tuple[str, str, str], str | None] = {}
        self._definitions: dict[str, MessageDefinition] = {}

    def _share_directory(self, package: str) -> Path | None:
        """Return ``share/<package>`` of the first prefix that has it, or ``None``.

        Without explicit prefixes the ament index is asked; when it cannot be searched
        (``AMENT_PREFIX_PATH`` unset, as the pip wheels leave it) this Python's own prefix is.
        """
        if self._prefixes is not None:
            for prefix in self._prefixes:
                candidate = prefix / 'share' / package
                if candidate.is_dir():
                    return candidate
            return None
        try:
            from ament_index_python.packages import (get_package_share_directory,
                                                     PackageNotFoundError)
            return Path(get_package_share_directory(package))
        except (ImportError, OSError):
            self._prefixes = [Path(sys.prefix)]
            return self._share_directory(package)
        except (PackageNotFoundError, ValueError, LookupError):
            return None

    def _read(self, package: str, namespace: str, name: str, extension: str) -> str | None:
        """Return the text of ``share/<package>/<namespace>/<name><extension>`` or ``None``."""
        key = (package, namespace, name + extension)
        if key not in self._files:
            share = self._share_directory(package)
            path = None if share is None else share / namespace / (name + extension)
            if path is not None and path.is_file():
                self._files[key] = path.read_text(encoding='utf-8')
            else:
                self._files[key] = None
        return self._files[key]

    @staticmethod
    def _split(type_name: str) -> tuple[str, str, str]:
        """Split ``pkg/Type`` or ``pkg/msg/Type`` into (package, namespace, name)."""
        match = _TYPE_NAME.match(type_name)
        if match is None:
            raise ValueError(f'not a ROS interface type name: {type_name!r}')
        package, namespace, name = match.groups()
        return package, namespace or 'msg', name

    def _full_text(self, root: str, extension: str) -> str:
        """Concatenate ``root`` and its dependencies as rosbag2 does; KeyError if a file lacks."""
        seen: set[str] = set()
        idl = extension == '.idl'

        def append_recursive(type_name: str, depth: int) -> str:
            if depth <= 0:
                raise RecursionError(f'definition of {root} nests too deeply')
            package, namespace, name = self._split(type_name)
            text = self._read(package, namespace, name, extension)
            if text is None:
                raise KeyError(type_name)
            if idl:
                dependencies = sorted(set(_IDL_INCLUDE.findall(text)))
            else:
                dependencies = parse_msg_dependencies(text, package)
            result = text
            for dependency in dependencies:
                if dependency not in seen:
                    seen.add(dependency)
                    kind = 'IDL' if idl else 'MSG'
                    result += '\n' + _DELIMITER + f'{kind}: {dependency}\n'
                    result += append_recursive(dependency, depth - 1)
            return result

        text = append_recursive(root, _MAX_RECURSION_DEPTH)
        return _DELIMITER + f'IDL: {root}\n' + text if idl else text

    def definition(self, type_name: str) -> MessageDefinition:
        """Return the complete definition of ``pkg/msg/Type``.

        ``.msg`` first, then ``.idl``; when neither is installed the encoding is ``''`` with an
        empty text (what readers accept; rosbag2's ``unknown`` is refused by rosbags).

        :param type_name: Full type name, e.g. ``sensor_msgs/msg/JointState``.
        """
        if type_name not in self._definitions:
            try:
                definition = MessageDefinition('ros2msg', self._full_text(type_name, '.msg'))
            except (KeyError, ValueError, RecursionError):
                try:
                    definition = MessageDefinition('ros2idl', self._full_text(type_name, '.idl'))
                except (KeyError, ValueError, RecursionError):
                    definition = MessageDefinition('', '')
            self._definitions[type_name] = definition
        return self._definitions[type_name]

    def type_hash(self, type_name: str) -> str:
        """Return the ``RIHS01_...`` hash from ``share/<pkg>/msg/<Type>.json``, or ``''``.

        :param type_name: Full type name, e.g. ``sensor_msgs/msg/JointState``.
        """
        try:
            package, namespace, name = self._split(type_name)
        except ValueError:
            return ''
        text = self._read(package, namespace, name, '.json')
        if text is None:
            return ''
        try:
            hashes = json.loads(text).get('type_hashes', [])
        except (ValueError, AttributeError):
            return ''
        full_name = f'{package}/{namespace}/{name}'
        for entry in hashes:
            if isinstance(entry, dict) and entry.get('type_name') == full_name:
                return str(entry.get('hash_string', ''))
        return ''


@dataclasses.dataclass(frozen=True)
class OfferedQos:
    """One publisher's offered QoS, in rosbag2's field order with rmw strings as values.

    Durations are ``(sec, nsec)``; publishers seen through discovery report ``history`` as
    ``unknown`` and ``depth`` 0, which rosbag2 records as they are.
    """

    history: str = 'unknown'
    depth: int = 0
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline: tuple[int, int] = INFINITE_DURATION
    lifespan: tuple[int, int] = INFINITE_DURATION
    liveliness: str = 'automatic'
    liveliness_lease_duration: tuple[int, int] = INFINITE_DURATION
    avoid_ros_namespace_conventions: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Return the mapping rosbag2 serializes, keys in rosbag2's order."""
        def duration(value: tuple[int, int]) -> dict[str, int]:
            return {'sec': int(value[0]), 'nsec': int(value[1])}

        return {
            'history': self.history,
            'depth': int(self.depth),
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': duration(self.deadline),
            'lifespan': duration(self.lifespan),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': duration(self.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(self.avoid_ros_namespace_conventions),
        }


def _dump_yaml(data: Any) -> str:
    """Block-style YAML with keys in insertion order (as yaml-cpp emits rosbag2's nodes)."""
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False)


def qos_profiles_to_yaml(profiles: Sequence[OfferedQos]) -> str:
    """Serialize offered QoS profiles as the ``offered_qos_profiles`` channel metadata value.

    :param profiles: One entry per publisher.
    :returns: A YAML block list (``[]`` when empty), without a trailing newline.
    """
    if not profiles:
        return '[]'
    return _dump_yaml([profile.to_dict() for profile in profiles]).rstrip('\n')


class SequenceTracker:
    """Counts messages lost on one topic from ``publication_sequence_number`` per publisher.

    Each publisher (DDS writer, i.e. gid) numbers its messages 1, 2, 3, ...; a jump means lost
    messages. rclpy's message info carries the sequence number but not the publisher gid, so the
    publishers are inferred: a number continues the stream whose last number is the largest one
    below it, and a number no stream precedes starts a new stream (a new publisher). With one
    publisher per topic the count is exact; with several it is exact unless messages are lost
    while their numbers cross. Messages sent before the first one received are not counted
    (volatile subscribers never see them, as with rosbag2).
    """

    def __init__(self) -> None:
        """Start with no publishers and no gaps."""
        self._last: list[int] = []
        self.missing = 0
        self.gap_events = 0

    @property
    def publishers(self) -> int:
        """Number of publisher streams seen so far."""
        return len(self._last)

    def observe(self, sequence_number: int | None) -> int:
        """Account for one received message and return how many were missed just before it.

        :param sequence_number: The message's publication sequence number; ``None`` (or rmw's
            "unsupported" value) is ignored.
        """
        if sequence_number is None or sequence_number >= _SEQUENCE_UNSUPPORTED:
            return 0
        best = -1
        for index, last in enumerate(self._last):
            if last < sequence_number and (best < 0 or last > self._last[best]):
                best = index
        if best < 0:
            self._last.append(sequence_number)
            return 0
        missed = sequence_number - self._last[best] - 1
        self._last[best] = sequence_number
        if missed > 0:
            self.missing += missed
            self.gap_events += 1
        return missed


@dataclasses.dataclass
class TopicStats:
    """Per-topic counters for tests and logging."""

    type_name: str
    message_count: int = 0
    missing: int = 0
    gap_events: int = 0
    publishers: int = 0


@dataclasses.dataclass
class _Topic:
    """What the writer keeps per topic: channel, metadata and counters."""

    name: str
    type_name: str
    channel_id: int
    qos_yaml: str
    qos_list: list[Any]
    type_hash: str
    tracker: SequenceTracker = dataclasses.field(default_factory=SequenceTracker)
    message_count: int = 0


def _resolve_output(output: Path, file_name: str | None) -> tuple[Path, Path | None]:
    """Return (mcap file, bag directory or None) for an output path."""
    if output.suffix == '.mcap' and not output.is_dir():
        return output, None
    return output / (file_name or f'{output.name}_0.mcap'), output


def _write_text_atomically(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` so a crash leaves either the old or the new file."""
    temporary = path.with_name(path.name + '.tmp')
    temporary.write_text(text, encoding='utf-8')
    os.replace(temporary, path)


class BagWriter:
    """Writes one rosbag2-compatible MCAP file (bare ``.mcap`` or a bag directory).

    Thread-safe. Topics are added with :meth:`add_topic` (schema and channel), messages with
    :meth:`write`; :meth:`close` writes the summary, the final ``rosbag2`` metadata record and
    ``metadata.yaml``. Everything written is flushed to the operating system at least every
    ``flush_period_s`` (checked on each write; a timer should call :meth:`flush` or
    :meth:`flush_if_due` to cover quiet periods), so a killed process leaves a readable prefix
    that :func:`salvage` can finish.
    """

    def __init__(
        self,
        output: str | os.PathLike[str],
        *,
        compression: str = 'none',
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_period_s: float | None = 1.0,
        definitions: MessageDefinitionSource | None = None,
        ros_distro: str | None = None,
        overwrite: bool = False,
        file_name: str | None = None,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        """Open the output and write the header and the opening metadata record.

        :param output: A path ending in ``.mcap`` for a bare file; any other path is a bag
            directory holding ``<name>_0.mcap`` and ``metadata.yaml``.
        :param compression: ``'none'`` or ``'zstd'`` (per chunk).
        :param chunk_size: Uncompressed bytes after which a chunk is closed.
        :param flush_period_s: Longest time data stays buffered in this process; ``None`` or 0
            flushes only on close.
        :param definitions: Where schemas and type hashes come from (default: ament index).
        :param ros_distro: Recorded in the bag metadata (default ``$ROS_DISTRO`` or ``jazzy``).
        :param overwrite: Replace an existing file instead of raising ``FileExistsError``.
        :param file_name: MCAP file name inside a bag directory (default ``<name>_0.mcap``).
        :param monotonic: Clock for the flush period, injectable for tests.
        """
        if compression not in COMPRESSIONS:
            raise ValueError(f'compression must be one of {COMPRESSIONS}, got {compression!r}')
        if not hasattr(Writer, 'flush'):
            raise ImportError('the periodic flush needs mcap >= 1.6 (mcap.writer.Writer.flush)')
        self._mcap_path, self._bag_directory = _resolve_output(Path(output), file_name)
        if not overwrite:
            for existing in (self._mcap_path, self._metadata_path):
                if existing is not None and existing.exists():
                    raise FileExistsError(f'{existing} exists')
        self._mcap_path.parent.mkdir(parents=True, exist_ok=True)
        self._compression = compression
        self._definitions = definitions or MessageDefinitionSource()
        self._ros_distro = ros_distro or os.environ.get('ROS_DISTRO') or 'jazzy'
        self._flush_period_s = flush_period_s or 0.0
        self._monotonic = monotonic
        self._lock = threading.RLock()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._message_count = 0
        self._closed = False
        self._stream: BinaryIO = open(self._mcap_path, 'wb')
        self._writer = Writer(
            self._stream,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD if compression == 'zstd' else CompressionType.NONE,
            index_types=IndexType.ALL,
            repeat_channels=True,
            repeat_schemas=True,
            use_chunking=True,
            use_statistics=True,
            use_summary_offsets=True,
        )
        self._writer.start(profile='ros2', library=LIBRARY)
        self._add_bag_metadata_record()
        if self._bag_directory is not None:
            self._write_metadata_yaml()
        self._flush_locked()

    @property
    def _metadata_path(self) -> Path | None:
        return None if self._bag_directory is None else self._bag_directory / 'metadata.yaml'

    @property
    def mcap_path(self) -> Path:
        """The MCAP file being written."""
        return self._mcap_path

    @property
    def bag_directory(self) -> Path | None:
        """The bag directory, or ``None`` for a bare ``.mcap`` file."""
        return self._bag_directory

    @property
    def compression(self) -> str:
        """Chunk compression, ``'none'`` or ``'zstd'``."""
        return self._compression

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has finished the file."""
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far, all topics."""
        return self._message_count

    def has_topic(self, topic: str) -> bool:
        """Whether ``topic`` has a channel."""
        return topic in self._topics

    def stats(self) -> dict[str, TopicStats]:
        """Return a snapshot of the per-topic message and gap counters."""
        with self._lock:
            return {
                name: TopicStats(
                    type_name=topic.type_name,
                    message_count=topic.message_count,
                    missing=topic.tracker.missing,
                    gap_events=topic.tracker.gap_events,
                    publishers=topic.tracker.publishers,
                )
                for name, topic in self._topics.items()
            }

    def add_topic(
        self,
        topic: str,
        type_name: str,
        *,
        offered_qos_profiles: Sequence[OfferedQos] | str = (),
        type_hash: str | None = None,
        definition: MessageDefinition | None = None,
    ) -> None:
        """Register a topic's schema (once per type) and channel; a repeated call is a no-op.

        :param topic: Fully qualified topic name.
        :param type_name: ``pkg/msg/Type``.
        :param offered_qos_profiles: The publishers' QoS, or an already serialized YAML list.
        :param type_hash: ``RIHS01_...``; ``None`` looks it up in ``share/<pkg>/msg/<T>.json``.
        :param definition: Schema to store; ``None`` builds it from the interface files.
        :raises ValueError: If the topic is already registered with another type.
        """
        with self._lock:
            self._check_open()
            existing = self._topics.get(topic)
            if existing is not None:
                if existing.type_name != type_name:
                    raise ValueError(
                        f'{topic} is recorded as {existing.type_name}, not {type_name}')
                return
            if isinstance(offered_qos_profiles, str):
                qos_yaml = offered_qos_profiles
                qos_list = yaml.safe_load(qos_yaml) or []
            else:
                qos_yaml = qos_profiles_to_yaml(offered_qos_profiles)
                qos_list = [profile.to_dict() for profile in offered_qos_profiles]
            if type_hash is None:
                type_hash = self._definitions.type_hash(type_name)
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                if definition is None:
                    definition = self._definitions.definition(type_name)
                schema_id = self._writer.register_schema(
                    name=type_name, encoding=definition.encoding,
                    data=definition.text.encode('utf-8'))
                self._schemas[type_name] = schema_id
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding='cdr', schema_id=schema_id,
                metadata={'offered_qos_profiles': qos_yaml, 'topic_type_hash': type_hash})
            self._topics[topic] = _Topic(
                name=topic, type_name=type_name, channel_id=channel_id, qos_yaml=qos_yaml,
                qos_list=qos_list, type_hash=type_hash)

    def write(
        self,
        topic: str,
        data: bytes,
        *,
        log_time_ns: int,
        publish_time_ns: int,
        publication_sequence_number: int | None = None,
    ) -> None:
        """Append one serialized (CDR) message.

        :param topic: A topic registered with :meth:`add_topic`.
        :param data: The CDR bytes exactly as received.
        :param log_time_ns: Receive time (the recorder's clock, sim time under use_sim_time).
        :param publish_time_ns: The publisher's source timestamp.
        :param publication_sequence_number: For gap detection; ``None`` skips it.
        :raises KeyError: If the topic has no channel.
        """
        with self._lock:
            self._check_open()
            entry = self._topics[topic]
            self._writer.add_message(
                channel_id=entry.channel_id, log_time=int(log_time_ns), data=bytes(data),
                publish_time=int(publish_time_ns), sequence=0)
            entry.message_count += 1
            entry.tracker.observe(publication_sequence_number)
            self._message_count += 1
            log_time_ns = int(log_time_ns)
            self._start_ns = log_time_ns if self._start_ns is None else min(
                self._start_ns, log_time_ns)
            self._end_ns = log_time_ns if self._end_ns is None else max(self._end_ns, log_time_ns)
            self._flush_if_due_locked()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a Metadata record; the name ``rosbag2`` is reserved for the bag metadata.

        :param name: Record name.
        :param data: String key-value pairs.
        """
        if name == 'rosbag2':
            raise ValueError('the rosbag2 metadata record is written by the bag writer')
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name, dict(data))

    def add_attachment(self, attachment: Attachment) -> None:
        """Write an Attachment record (e.g. one carried over by :func:`salvage`).

        :param attachment: The record to copy.
        """
        with self._lock:
            self._check_open()
            self._writer.add_attachment(
                attachment.create_time, attachment.log_time, attachment.name,
                attachment.media_type, attachment.data)

    def flush(self) -> None:
        """Close the current chunk and hand everything written so far to the operating system."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def flush_if_due(self) -> bool:
        """Flush when the flush period has elapsed since the last flush; return whether it did."""
        with self._lock:
            if self._closed:
                return False
            return self._flush_if_due_locked()

    def close(self) -> None:
        """Finish the file: final metadata record, summary, footer; then ``metadata.yaml``.

        Idempotent.
        """
        with self._lock:
            if self._closed:
                return
            try:
                self._add_bag_metadata_record()
                self._writer.finish()
                self._stream.flush()
                os.fsync(self._stream.fileno())
            finally:
                self._stream.close()
                self._closed = True
            if self._bag_directory is not None:
                self._write_metadata_yaml()

    def __enter__(self) -> 'BagWriter':
        """Use as a context manager that closes the bag."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Close the bag, also on errors."""
        self.close()

    def metadata(self) -> dict[str, Any]:
        """Build the bag information rosbag2 stores (``rosbag2_bagfile_information``) now."""
        with self._lock:
            start = self._start_ns or 0
            duration = 0 if self._start_ns is None else self._end_ns - self._start_ns
            file_name = self._mcap_path.name
            return {'rosbag2_bagfile_information': {
                'version': BAG_METADATA_VERSION,
                'storage_identifier': 'mcap',
                'duration': {'nanoseconds': duration},
                'starting_time': {'nanoseconds_since_epoch': start},
                'message_count': self._message_count,
                'topics_with_message_count': [
                    {
                        'topic_metadata': {
                            'name': topic.name,
                            'type': topic.type_name,
                            'serialization_format': 'cdr',
                            'offered_qos_profiles': topic.qos_list,
                            'type_description_hash': topic.type_hash,
                        },
                        'message_count': topic.message_count,
                    }
                    for topic in self._topics.values()
                ],
                # rosbag2's own (file/message) compression; MCAP chunk compression is not it.
                'compression_format': '',
                'compression_mode': '',
                'relative_file_paths': [file_name],
                'files': [{
                    'path': file_name,
                    'starting_time': {'nanoseconds_since_epoch': start},
                    'duration': {'nanoseconds': duration},
                    'message_count': self._message_count,
                }],
                'custom_data': {},
                'ros_distro': self._ros_distro,
            }}

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f'bag {self._mcap_path} is closed')

    def _add_bag_metadata_record(self) -> None:
        self._writer.add_metadata(
            'rosbag2', {'serialized_metadata': _dump_yaml(self.metadata())})

    def _write_metadata_yaml(self) -> None:
        _write_text_atomically(self._metadata_path, _dump_yaml(self.metadata()))

    def _flush_locked(self) -> None:
        self._writer.flush()
        self._last_flush = self._monotonic()

    def _flush_if_due_locked(self) -> bool:
        if self._flush_period_s > 0 and (
                self._monotonic() - self._last_flush >= self._flush_period_s):
            self._flush_locked()
            return True
        return False


@dataclasses.dataclass
class SalvageReport:
    """What :func:`salvage` recovered."""

    output: Path
    message_count: int
    topics: dict[str, int]
    was_finished: bool
    bytes_dropped: int


class _Truncated(Exception):
    """The readable prefix ends here."""


def _decompress(chunk: Chunk) -> bytes:
    """Return a chunk's records, checking size and CRC so a torn chunk is rejected."""
    if chunk.compression == '':
        data = chunk.data
    elif chunk.compression == 'zstd':
        import zstandard
        data = zstandard.ZstdDecompressor().decompress(
            chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == 'lz4':
        import lz4.frame
        data = lz4.frame.decompress(chunk.data)
    else:
        raise _Truncated(f'unsupported chunk compression {chunk.compression!r}')
    if len(data) != chunk.uncompressed_size:
        raise _Truncated('chunk size mismatch')
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Truncated('chunk CRC mismatch')
    return data


_RECORD_TYPES: Mapping[int, type] = {
    Opcode.HEADER: Header,
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.MESSAGE: Message,
    Opcode.CHUNK: Chunk,
    Opcode.METADATA: Metadata,
    Opcode.ATTACHMENT: Attachment,
    Opcode.DATA_END: DataEnd,
    Opcode.FOOTER: Footer,
}


def _framed_records(stream: BinaryIO, size: int) -> Iterator[tuple[int, McapRecord | None]]:
    """Yield (end offset, record) for each whole record; stop at the first torn one."""
    while True:
        start = stream.tell()
        if start + 9 > size:
            return
        opcode, length = struct.unpack('<BQ', stream.read(9))
        if opcode == 0 or start + 9 + length > size:  # 0x00 is no record: zero-filled tail
            return
        body = stream.read(length)
        record_type = _RECORD_TYPES.get(opcode)
        if record_type is None:  # indexes, statistics and unknown records are rebuilt
            yield stream.tell(), None
            continue
        try:
            body_stream = ReadDataStream(io.BytesIO(body))
            if record_type is Message:
                record = Message.read(body_stream, length)
            else:
                record = record_type.read(body_stream)
        except Exception:  # noqa: B902 - any parse failure means the data ends here
            return
        yield stream.tell(), record


class _PrefixReader:
    """Iterates the records of an MCAP file's readable prefix, chunks opened.

    After iteration, :attr:`end` is the offset just past the last whole record and
    :attr:`finished` tells whether the data section ended properly (DataEnd or Footer seen).
    """

    def __init__(self, path: Path) -> None:
        """Prepare to read ``path``.

        :param path: The MCAP file.
        """
        self.path = path
        self.end = 8
        self.finished = False

    def __iter__(self) -> Iterator[McapRecord]:
        """Yield the schema, channel, message, metadata and attachment records in file order."""
        size = self.path.stat().st_size
        with open(self.path, 'rb') as stream:
            if stream.read(8) != _MCAP_MAGIC:
                raise ValueError(f'{self.path} is not an MCAP file')
            for end, record in _framed_records(stream, size):
                if isinstance(record, Chunk):
                    try:
                        data = _decompress(record)
                    except Exception:  # noqa: B902 - a torn or corrupt chunk ends the prefix
                        return
                    inner = list(_framed_records(io.BytesIO(data), len(data)))
                    if (inner[-1][0] if inner else 0) != len(data):  # records fill the chunk
                        return
                    self.end = end
                    for _, inner_record in inner:
                        if inner_record is not None:
                            yield inner_record
                    continue
                self.end = end
                if isinstance(record, (DataEnd, Footer)):
                    self.finished = True
                    return
                if record is not None:
                    yield record


def _bag_file(path: Path) -> Path:
    """Return the single MCAP file of a bag directory (from metadata.yaml when it parses)."""
    names: list[str] = []
    try:
        info = yaml.safe_load((path / 'metadata.yaml').read_text(encoding='utf-8'))
        names = list(info['rosbag2_bagfile_information']['relative_file_paths'])
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        pass
    candidates = [path / Path(name).name for name in names if (path / Path(name).name).is_file()]
    if not candidates:
        candidates = sorted(path.glob('*.mcap'))
    if len(candidates) != 1:
        raise ValueError(f'{path}: expected one .mcap file, found {len(candidates)}')
    return candidates[0]


def salvage(
    path: str | os.PathLike[str],
    output: str | os.PathLike[str] | None = None,
    *,
    compression: str | None = None,
) -> SalvageReport:
    """Rewrite the readable prefix of an unfinished (e.g. SIGKILLed) bag into a finished one.

    Every whole record before the cut is kept (schemas, channels with their metadata, messages
    with their times, attachments, non-``rosbag2`` metadata); a torn last chunk is dropped. The
    result has indexes, a summary, fresh ``rosbag2`` metadata and, for a directory, a new
    ``metadata.yaml``. A finished input is simply rewritten.

    :param path: A ``.mcap`` file or a bag directory holding one.
    :param output: Where to write (same conventions as :class:`BagWriter`); ``None`` replaces
        the input in place, atomically.
    :param compression: ``'none'`` or ``'zstd'``; ``None`` keeps the input's chunk compression.
    :returns: What was recovered.
    """
    source = Path(path)
    source_file = _bag_file(source) if source.is_dir() else source
    in_place = output is None
    if in_place:
        if source.is_dir():
            staging = source.with_name(source.name + '.salvage-tmp')
            if staging.exists():
                shutil.rmtree(staging)
            target = staging
        else:
            staging = None
            target = source.with_name(source.stem + '.salvage-tmp.mcap')
            if target.exists():
                target.unlink()
    else:
        staging = None
        target = Path(output)

    if compression is None:
        compression = _first_chunk_compression(source_file)
    source_size = source_file.stat().st_size
    prefix = _PrefixReader(source_file)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: dict[str, int] = {}
    file_name = source_file.name if (in_place and source.is_dir()) else None
    writer = BagWriter(target, compression=compression, flush_period_s=None,
                       overwrite=not in_place, file_name=file_name)
    try:
        for record in prefix:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    continue
                if not writer.has_topic(channel.topic):
                    _add_salvaged_topic(writer, channel, schemas.get(channel.schema_id))
                writer.write(channel.topic, record.data, log_time_ns=record.log_time,
                             publish_time_ns=record.publish_time)
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
            elif isinstance(record, Attachment):
                writer.add_attachment(record)
            elif isinstance(record, Metadata) and record.name != 'rosbag2':
                writer.add_metadata(record.name, dict(record.metadata))
    finally:
        writer.close()

    result_path = writer.bag_directory or writer.mcap_path
    if in_place:
        if staging is not None:
            os.replace(staging / source_file.name, source_file)
            os.replace(staging / 'metadata.yaml', source / 'metadata.yaml')
            shutil.rmtree(staging)
        else:
            os.replace(target, source)
        result_path = source
    return SalvageReport(
        output=result_path,
        message_count=sum(counts.values()),
        topics=counts,
        was_finished=prefix.finished,
        bytes_dropped=source_size - prefix.end,
    )


def _add_salvaged_topic(writer: BagWriter, channel: Channel, schema: Schema | None) -> None:
    """Register a channel read back from a file, keeping its schema and metadata verbatim."""
    writer.add_topic(
        channel.topic,
        schema.name if schema else '',
        offered_qos_profiles=channel.metadata.get('offered_qos_profiles', '[]'),
        type_hash=channel.metadata.get('topic_type_hash', ''),
        definition=MessageDefinition(
            schema.encoding if schema else '',
            schema.data.decode('utf-8') if schema else ''))


def _first_chunk_compression(path: Path) -> str:
    """Return ``'zstd'`` if the file's first chunk is zstd-compressed, else ``'none'``."""
    size = path.stat().st_size
    with open(path, 'rb') as stream:
        stream.read(8)
        for _, record in _framed_records(stream, size):
            if isinstance(record, Chunk):
                return 'zstd' if record.compression == 'zstd' else 'none'
    return 'none'
