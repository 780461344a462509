"""Salvage: an unfinished (e.g. SIGKILLed) bag's readable prefix rewritten as a finished bag.

Imports no rclpy. A killed recorder leaves an MCAP file without summary or footer, possibly
ending in a torn chunk; the record-framing readers here walk the file record by record (chunks
opened, sizes and CRCs checked) up to the first torn record, and :func:`salvage` copies every
whole record before it into a new file through
:class:`~friction_control.recording.writer.BagWriter`, which writes the indexes, summary and
``rosbag2`` metadata a finished bag has.
"""

from __future__ import annotations

import dataclasses
import io
import os
import shutil
import struct
import zlib
from pathlib import Path
from typing import BinaryIO, Iterator, Mapping

import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (Attachment, Channel, Chunk, DataEnd, Footer, Header, McapRecord, Message,
                          Metadata, Schema)

from friction_control.recording.schemas import MessageDefinition
from friction_control.recording.writer import BagWriter

__all__ = [
    'SalvageReport',
    'salvage',
]

_MCAP_MAGIC = b'\x89MCAP0\r\n'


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
            # A crash while the writer replaced metadata.yaml can leave its temporary file.
            (source / 'metadata.yaml.tmp').unlink(missing_ok=True)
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
