"""Record-level reading of MCAP files for :mod:`eps_rt.logread`: chunks, indexes, truncation.

A complete file is read through mcap's ``SeekingReader`` (summary, chunk index, metadata and
attachment indexes) and only the chunks of the wanted channels are decompressed; inside a
chunk, the message indexes point straight at the wanted messages. A file without a footer (a
killed writer) is walked record by record from the start up to the last complete record.
Messages are handed on in batches of raw JSON bytes per topic and chunk; decoding them is
:mod:`eps_rt.logread`'s business.
"""

from __future__ import annotations

import io
import struct
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from eps_rt.errors import SPECIAL_FILE, LogError, is_special_file

MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_FOOTER, _OP_ATTACHMENT, _OP_METADATA = 0x02, 0x09, 0x0C
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_KNOWN_MAGIC = {b"\x89PNG": "a PNG image", b"%PDF": "a PDF document", b"PK\x03\x04": "a zip file",
                b"\x1f\x8b": "a gzip file", b"\x28\xb5\x2f\xfd": "a zstd file",
                b"date ": "a Vector ASC log: use eps-rt convert",
                b"LOGG": "a Vector BLF log: use eps-rt convert"}


@dataclass(frozen=True)
class Recovery:
    """How much of a log could be read.

    Attributes
    ----------
    complete : bool
        The file has its footer (the writer closed it).
    file_bytes, recovered_bytes : int
        Size of the file and offset of the end of the last complete record read [bytes].
    chunks, messages : int
        Chunks and messages (all topics) of the file as its statistics give them, for a
        complete file that has them; else those of the chunks read.
    first_log_time_ns, last_log_time_ns : int or None
        Log-time span of the recovered messages [ns, monotonic].
    """

    complete: bool
    file_bytes: int
    recovered_bytes: int
    chunks: int
    messages: int
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None

    @property
    def duration_s(self) -> float:
        """Log-time span of the recovered messages [s] (0 when empty)."""
        if self.first_log_time_ns is None or self.last_log_time_ns is None:
            return 0.0
        return (self.last_log_time_ns - self.first_log_time_ns) * 1e-9

    def describe(self) -> str:
        """One line for humans: complete, or how much of a truncated file was recovered."""
        if self.complete:
            return (f"complete: {self.messages} messages in {self.chunks} chunks, "
                    f"{self.duration_s:.3f} s")
        lost = self.file_bytes - self.recovered_bytes
        where = (f"the last {lost} of {self.file_bytes} bytes, an incomplete record, were lost"
                 if lost else "the file ends after its last complete chunk")
        return (f"truncated (no footer): recovered {self.messages} messages in {self.chunks} "
                f"complete chunks, {self.duration_s:.3f} s; {where}, and what the writer had "
                f"not yet closed in a chunk (at most its flush interval) is not in it")



def _decompress(path: Path, offset: int, chunk: Any) -> bytes:
    """Uncompressed records of a chunk, CRC-checked; LogError naming the offset if corrupt."""
    try:
        if chunk.compression == "zstd":
            import zstandard
            data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
        elif chunk.compression == "lz4":
            import lz4.frame
            data = lz4.frame.decompress(chunk.data)
        elif chunk.compression == "":
            data = chunk.data
        else:
            raise LogError(f"{path}: chunk at byte {offset} uses unsupported compression "
                           f"{chunk.compression!r}")
    except LogError:
        raise
    except Exception as error:  # zstd/lz4 raise their own error types on corrupt data
        raise LogError(f"{path}: corrupt chunk at byte {offset} ({error})") from error
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise LogError(f"{path}: corrupt chunk at byte {offset} (CRC mismatch)")
    return data


def _read_body(opcode: int, body: bytes, path: Path | None = None, offset: int = -1) -> Any:
    """The record object of a record body; LogError naming the file and offset if corrupt
    (mcap's parsers raise anything from struct.error to UnicodeDecodeError and MemoryError
    on damaged lengths)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Attachment, Channel, Chunk, Metadata, Schema

    kind = {_OP_SCHEMA: Schema, _OP_CHANNEL: Channel, _OP_CHUNK: Chunk,
            _OP_ATTACHMENT: Attachment, _OP_METADATA: Metadata}[opcode]
    try:
        return kind.read(ReadDataStream(io.BytesIO(body)))
    except Exception as error:  # any parser failure
        raise LogError(f"{path}: corrupt {kind.__name__.lower()} record at byte {offset} "
                       f"({type(error).__name__})") from error


class ScanState:
    """Shared state of one read: channels, wanted channel ids, per-message callback."""

    def __init__(self, path: Path, topics: set[str] | None,
                 on_batch: Callable[[str, list[int], list[bytes]], None]) -> None:
        self.path = path
        self.topics = topics
        self.on_batch = on_batch
        self.channel_topic: dict[int, str] = {}
        self.channel_schema: dict[int, int] = {}
        self.schema_names: dict[int, str] = {}
        self.wanted: dict[int, str] = {}
        self.foreign: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self.chunks = 0
        self.messages = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None

    def channel(self, channel: Any) -> None:
        self.channel_topic[channel.id] = channel.topic
        self.channel_schema[channel.id] = channel.schema_id
        self.counts.setdefault(channel.topic, 0)
        if channel.message_encoding != "json":
            self.foreign[channel.topic] = channel.message_encoding
        elif self.topics is None or channel.topic in self.topics:
            self.wanted[channel.id] = channel.topic

    def message(self, data: bytes, start: int, end: int) -> None:
        """A message outside any chunk (unchunked files)."""
        channel_id, _seq, log_time, _pub = _MESSAGE_HEAD.unpack_from(data, start)
        topic = self.channel_topic.get(channel_id)
        if topic is None:
            raise LogError(f"{self.path}: message on unknown channel {channel_id}")
        self.counts[topic] += 1
        self.messages += 1
        self._span(log_time, log_time)
        if channel_id in self.wanted:
            self.on_batch(topic, [log_time], [bytes(data[start + _MESSAGE_HEAD.size:end])])

    def _span(self, first_ns: int, last_ns: int) -> None:
        if self.first_ns is None or first_ns < self.first_ns:
            self.first_ns = first_ns
        if self.last_ns is None or last_ns > self.last_ns:
            self.last_ns = last_ns

    def chunk(self, offset: int, chunk: Any) -> None:
        """Split a chunk; hand the wanted messages to ``on_batch`` topic by topic."""
        data = _decompress(self.path, offset, chunk)
        pos, size = 0, len(data)
        head, message_head = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
        wanted, counts = self.wanted, self.counts
        batches: dict[int, tuple[list[int], list[bytes]]] = {}
        n = 0
        while pos < size:
            if pos + 9 > size:
                raise LogError(f"{self.path}: corrupt chunk at byte {offset} (record header)")
            opcode, length = head(data, pos)
            start = pos + 9
            pos = start + length
            if pos > size or (opcode == _OP_MESSAGE and length < 22):
                raise LogError(f"{self.path}: corrupt chunk at byte {offset} (record length)")
            if opcode == _OP_MESSAGE:
                channel_id, _seq, log_time, _pub = message_head(data, start)
                n += 1
                if channel_id in wanted:
                    batch = batches.get(channel_id)
                    if batch is None:
                        batch = batches[channel_id] = ([], [])
                    batch[0].append(log_time)
                    batch[1].append(data[start + 22:pos])
                elif channel_id not in self.channel_topic:
                    raise LogError(f"{self.path}: message on unknown channel {channel_id}")
                else:
                    counts[self.channel_topic[channel_id]] += 1
            elif opcode == _OP_CHANNEL:
                self.channel(_read_body(opcode, data[start:pos], self.path, offset))
                wanted = self.wanted
            elif opcode == _OP_SCHEMA:
                schema = _read_body(opcode, data[start:pos], self.path, offset)
                self.schema_names[schema.id] = schema.name
        for channel_id, (times, payloads) in batches.items():
            topic = wanted[channel_id]
            counts[topic] += len(times)
            self.on_batch(topic, times, payloads)
        self.messages += n
        if n:
            self._span(chunk.message_start_time, chunk.message_end_time)
        self.chunks += 1


    def chunk_indexed(self, offset: int, chunk: Any, index_block: bytes, block_start: int,
                      index_offsets: dict[int, int]) -> bool:
        """Pick the wanted messages of a chunk by its message indexes, without walking the
        other messages. Returns False (nothing handed on) if the indexes do not fit the chunk,
        so the caller falls back to :meth:`chunk`."""
        data = _decompress(self.path, offset, chunk)
        buf = np.frombuffer(data, dtype=np.uint8)
        size = len(data)
        lanes = np.arange(8)
        picked = []
        for channel_id, topic in self.wanted.items():
            at = index_offsets.get(channel_id)
            if at is None:
                continue
            pos = at - block_start
            if pos < 0 or pos + 15 > len(index_block) or index_block[pos] != 0x07:
                return False
            (channel, n_bytes) = struct.unpack_from("<HI", index_block, pos + 9)
            if channel != channel_id or pos + 15 + n_bytes > len(index_block):
                return False
            entries = np.frombuffer(index_block, dtype="<u8", count=n_bytes // 16 * 2,
                                    offset=pos + 15).reshape(-1, 2)
            if entries.size == 0:
                continue
            if int(entries[:, 1].max()) + 31 > size:      # before the cast to int64
                return False
            offs = np.sort(entries[:, 1]).astype(np.int64)
            if offs[-1] + 31 > size or not np.all(buf[offs] == _OP_MESSAGE):
                return False
            lengths = buf[offs[:, None] + 1 + lanes].copy().view("<u8")[:, 0].astype(np.int64)
            times = buf[offs[:, None] + 15 + lanes].copy().view("<u8")[:, 0]
            ends = offs + 9 + lengths
            if ends[-1] > size or np.any(ends > np.append(offs[1:], size)):
                return False
            picked.append((topic, times.tolist(), (offs + 31).tolist(), ends.tolist()))
        for topic, times, starts, ends in picked:
            self.counts[topic] += len(times)
            self.on_batch(topic, times, [data[a:b] for a, b in zip(starts, ends, strict=True)])
        self.chunks += 1
        return True


def scan(path: Path, topics: set[str] | None,
          on_batch: Callable[[str, list[int], list[bytes]], None],
          progress: Callable[[int, int], None] | None = None, progress_every_s: float = 5.0
          ) -> tuple[ScanState, Recovery, dict[str, dict[str, str]], dict[str, bytes], str]:
    """Read ``path``; return reader state, recovery, metadata, attachments, header library.

    ``progress(bytes_read, file_bytes)`` is called after a chunk at most every
    ``progress_every_s`` of wall time (a log of an hour takes a minute to read).
    """
    from mcap.reader import SeekingReader

    if is_special_file(path):
        raise LogError(f"cannot open log {path}: {SPECIAL_FILE}")
    try:
        stream = open(path, "rb")
    except OSError as error:
        raise LogError(f"cannot open log {path}: {error.strerror}") from error
    with stream:
        file_bytes = stream.seek(0, io.SEEK_END)
        stream.seek(0)
        head = stream.read(16)
        if not head.startswith(MCAP_MAGIC):
            what = next((name for magic, name in _KNOWN_MAGIC.items() if head.startswith(magic)),
                        None)
            if what is None:
                what = "empty" if not head else f"it starts with {head[:8].hex(' ')}"
            raise LogError(f"{path} is not an MCAP file ({what})")
        reader = ScanState(path, topics, on_batch)
        next_report = time.monotonic() + progress_every_s

        def tick(done: int) -> None:
            nonlocal next_report
            if progress is not None and time.monotonic() >= next_report:
                next_report = time.monotonic() + progress_every_s
                progress(done, file_bytes)

        metadata: dict[str, dict[str, str]] = {}
        attachments: dict[str, bytes] = {}
        library = ""
        summary = None
        try:
            stream.seek(0)
            seeking = SeekingReader(stream)
            summary = seeking.get_summary()
            library = seeking.get_header().library
        except Exception:  # damaged summary: walk
            summary = None
        # Seek only with a full index: without a metadata index (an MCAP written with
        # fewer index types) the metadata records are found by walking the file.
        if summary is not None and summary.chunk_indexes and summary.metadata_indexes:
            try:
                metadata = {m.name: dict(m.metadata) for m in seeking.iter_metadata()}
                attachments = {a.name: bytes(a.data) for a in seeking.iter_attachments()}
            except Exception as error:  # mcap raises many kinds
                raise LogError(f"{path}: corrupt metadata or attachment "
                               f"({type(error).__name__}: {str(error)[:80]})") from error
            for schema in summary.schemas.values():
                reader.schema_names[schema.id] = schema.name
            for channel in summary.channels.values():
                reader.channel(channel)
            indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
            for index in indexes:
                if (topics is not None and index.message_index_offsets
                        and not set(index.message_index_offsets) & set(reader.wanted)):
                    # none of the wanted channels in this chunk (its message indexes say so;
                    # a chunk without them is read); the counts come from the statistics
                    continue
                if not (len(MCAP_MAGIC) <= index.chunk_start_offset and index.chunk_start_offset
                        + index.chunk_length + index.message_index_length <= file_bytes):
                    raise LogError(f"{path}: corrupt chunk index (a chunk at byte "
                                   f"{index.chunk_start_offset} of {index.chunk_length} bytes, "
                                   f"in a file of {file_bytes})")
                stream.seek(index.chunk_start_offset)
                raw = stream.read(index.chunk_length + index.message_index_length)
                if len(raw) < index.chunk_length or raw[0] != _OP_CHUNK:
                    raise LogError(f"{path}: chunk index points at byte "
                                   f"{index.chunk_start_offset}, which is no chunk")
                chunk = _read_body(_OP_CHUNK, raw[9:index.chunk_length], path,
                                   index.chunk_start_offset)
                block_start = index.chunk_start_offset + index.chunk_length
                if not (index.message_index_offsets and reader.chunk_indexed(
                        index.chunk_start_offset, chunk, raw[index.chunk_length:], block_start,
                        index.message_index_offsets)):
                    reader.chunk(index.chunk_start_offset, chunk)
                tick(block_start)
            stats = summary.statistics
            if stats is not None:
                for cid, n in stats.channel_message_counts.items():
                    if cid in reader.channel_topic:
                        reader.counts[reader.channel_topic[cid]] = n
            # with statistics, the file's chunks and messages (as the counts per topic), not
            # the chunks of the topics read beside every message of the file
            recovery = Recovery(True, file_bytes, file_bytes,
                                stats.chunk_count if stats else reader.chunks,
                                stats.message_count if stats else reader.messages,
                                stats.message_start_time if stats else reader.first_ns,
                                stats.message_end_time if stats else reader.last_ns)
            return reader, recovery, metadata, attachments, library
        recovered, complete, library = _walk(path, stream, file_bytes, reader, metadata,
                                             attachments, tick)
    recovery = Recovery(complete, file_bytes, recovered, reader.chunks, reader.messages,
                        reader.first_ns, reader.last_ns)
    return reader, recovery, metadata, attachments, library


def _walk(path: Path, stream: Any, file_bytes: int, reader: ScanState,
          metadata: dict[str, dict[str, str]], attachments: dict[str, bytes],
          tick: Callable[[int], None]) -> tuple[int, bool, str]:
    """Sequential read from the start up to the last complete record (no footer needed)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Header

    pos = len(MCAP_MAGIC)
    library = ""
    while True:
        stream.seek(pos)
        head = stream.read(9)
        if len(head) < 9:
            return pos, False, library
        opcode, length = _RECORD_HEAD.unpack(head)
        end = pos + 9 + length
        if end > file_bytes:
            return pos, False, library
        if opcode == _OP_FOOTER:
            return file_bytes, True, library
        if opcode in (_OP_CHUNK, _OP_CHANNEL, _OP_SCHEMA, _OP_ATTACHMENT, _OP_METADATA, 0x01):
            body = stream.read(length)
            try:
                if opcode == 0x01:
                    library = Header.read(ReadDataStream(io.BytesIO(body))).library
                    record = None
                else:
                    record = _read_body(opcode, body, path, pos)
            except LogError:
                raise
            except Exception as error:  # malformed header body
                raise LogError(f"{path}: corrupt record (opcode 0x{opcode:02x}) at byte {pos} "
                               f"({error})") from error
            if opcode == _OP_CHUNK:
                reader.chunk(pos, record)
                tick(end)
            elif opcode == _OP_CHANNEL:
                reader.channel(record)
            elif opcode == _OP_SCHEMA:
                reader.schema_names[record.id] = record.name
            elif opcode == _OP_METADATA:
                metadata[record.name] = dict(record.metadata)
            elif opcode == _OP_ATTACHMENT:
                attachments[record.name] = bytes(record.data)
        elif opcode == _OP_MESSAGE:
            reader.message(stream.read(length), 0, length)
        pos = end
