"""eps_rt.mcapscan on MCAP files of known contents, written with the mcap library's Writer.

Ten messages alternate /can/rx and /can/tx (rx0, tx0, rx1, ...), message k at log time
1 s + k ms and a publish time 7 ns later, with a chunk size of 1 byte: the writer closes a
chunk after every message, so chunk k holds message k and what a cut file keeps is known by
counting. The tests find the records' offsets with their own walk of the MCAP framing
(8-byte magic, then opcode u8 and length u64 per record), not with the module's.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

from eps_rt.errors import LogError
from eps_rt.logread import read_log

N = 10
T0_NS = 10**9
LIBRARY = "h67-hand-writer"


def _payload(k: int) -> bytes:
    return json.dumps({"id": 0x100 + k, "k": k}).encode()


def _write(path: Path, **options) -> Path:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=options.pop("chunk_size", 1), **options)
        writer.start(library=LIBRARY)
        writer.add_metadata("eps_rt", {"config": "{}"})
        rx_schema = writer.register_schema("can_rx_schema", "jsonschema", b"{}")
        tx_schema = writer.register_schema("can_tx_schema", "jsonschema", b"{}")
        rx = writer.register_channel("/can/rx", "json", rx_schema)
        tx = writer.register_channel("/can/tx", "json", tx_schema)
        for k in range(N):
            writer.add_message(rx if k % 2 == 0 else tx, T0_NS + k * 10**6, _payload(k),
                               T0_NS + k * 10**6 + 7)
        writer.finish()
    return path


def _records(path: Path) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of every record of the file, by the MCAP framing."""
    data = path.read_bytes()
    out, pos = [], 8
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        out.append((opcode, pos, pos + 9 + length))
        pos += 9 + length
    return out


def _chunks(path: Path) -> list[tuple[int, int]]:
    return [(start, end) for opcode, start, end in _records(path) if opcode == 0x06]


def _cut(src: Path, dst: Path, size: int) -> Path:
    dst.write_bytes(src.read_bytes()[:size])
    return dst


def _rx(log) -> list[tuple[int, int]]:
    table = log.table("/can/rx")
    return list(zip(table.log_time_ns.tolist(), table["k"].tolist(), strict=True))


def test_a_complete_file_of_one_message_chunks(tmp_path: Path) -> None:
    path = _write(tmp_path / "full.mcap")
    assert len(_chunks(path)) == N
    log = read_log(path, ["/can/rx"])
    assert _rx(log) == [(T0_NS + k * 10**6, k) for k in range(0, N, 2)]
    assert log.message_counts == {"/can/rx": 5, "/can/tx": 5}
    assert log.library == LIBRARY
    assert log.schemas == {"/can/rx": "can_rx_schema", "/can/tx": "can_tx_schema"}
    rec = read_log(path).recovery
    assert (rec.complete, rec.messages, rec.first_log_time_ns, rec.last_log_time_ns) == (
        True, 10, T0_NS, T0_NS + 9 * 10**6)
    assert rec.describe() == "complete: 10 messages in 10 chunks, 0.009 s"
    # a read of one topic skips the other's 5 chunks; the line is still the file's: before,
    # 'complete: 10 messages in 5 chunks' (the messages of the file, the chunks read)
    assert log.recovery.describe() == "complete: 10 messages in 10 chunks, 0.009 s"
    fewer = _write(tmp_path / "fewer.mcap", chunk_size=200)
    n_chunks = len(_chunks(fewer))
    assert 1 < n_chunks < N
    assert read_log(fewer).recovery.describe() == (
        f"complete: 10 messages in {n_chunks} chunks, 0.009 s")


def test_a_file_cut_at_the_end_of_a_chunk_keeps_that_chunk(tmp_path: Path) -> None:
    """Cut right after chunk 4 (messages rx0 tx0 rx1 tx1 rx2): five messages, none lost."""
    full = _write(tmp_path / "full.mcap")
    end = _chunks(full)[4][1]
    log = read_log(_cut(full, tmp_path / "cut.mcap", end), ["/can/rx"])
    assert _rx(log) == [(T0_NS, 0), (T0_NS + 2 * 10**6, 2), (T0_NS + 4 * 10**6, 4)]
    assert log.message_counts == {"/can/rx": 3, "/can/tx": 2}
    assert log.library == LIBRARY
    assert log.schemas == {"/can/rx": "can_rx_schema", "/can/tx": "can_tx_schema"}
    rec = log.recovery
    assert (rec.complete, rec.file_bytes, rec.recovered_bytes, rec.chunks, rec.messages) == (
        False, end, end, 5, 5)
    assert (rec.first_log_time_ns, rec.last_log_time_ns) == (T0_NS, T0_NS + 4 * 10**6)
    assert rec.describe() == (
        "truncated (no footer): recovered 5 messages in 5 complete chunks, 0.004 s; the file "
        "ends after its last complete chunk, and what the writer had not yet closed in a "
        "chunk (at most its flush interval) is not in it")


def test_a_file_cut_inside_a_chunk_says_how_many_bytes_were_lost(tmp_path: Path) -> None:
    """Cut 5 bytes into chunk 3: chunks 0-2 (rx0 tx0 rx1) kept; lost = 5 bytes plus what lies
    between the end of chunk 2 and the start of chunk 3 (its message index records)."""
    full = _write(tmp_path / "full.mcap")
    chunks = _chunks(full)
    size = chunks[3][0] + 5
    log = read_log(_cut(full, tmp_path / "cut.mcap", size), ["/can/tx"])
    table = log.table("/can/tx")
    assert table["k"].tolist() == [1] and log.message_counts == {"/can/rx": 2, "/can/tx": 1}
    rec = log.recovery
    assert (rec.recovered_bytes, rec.chunks, rec.messages) == (chunks[3][0], 3, 3)
    assert f"the last 5 of {size} bytes, an incomplete record, were lost" in rec.describe()
    assert "recovered 3 messages in 3 complete chunks, 0.002 s" in rec.describe()


def test_progress_is_told_after_every_chunk_read(tmp_path: Path) -> None:
    """progress_every_s=0: once per chunk read. All topics: 10 chunks; /can/rx only: its 5
    (the others are skipped by their message indexes); a cut file: its 4 whole chunks."""
    full = _write(tmp_path / "full.mcap")
    chunk_ends = [end for _, end in _chunks(full)]
    for topics, expected in ((None, 10), (["/can/rx"], 5)):
        calls: list[tuple[int, int]] = []
        read_log(full, topics, progress=lambda *a, calls=calls: calls.append(a),
                 progress_every_s=0.0)
        assert len(calls) == expected
        assert all(total == full.stat().st_size for _, total in calls)
        assert [done for done, _ in calls] == sorted(done for done, _ in calls)
    cut = _cut(full, tmp_path / "cut.mcap", chunk_ends[3])
    calls = []
    read_log(cut, progress=lambda *a: calls.append(a), progress_every_s=0.0)
    assert calls == [(end, chunk_ends[3]) for end in chunk_ends[:4]]


def test_an_unchunked_file_is_read_message_by_message(tmp_path: Path) -> None:
    path = _write(tmp_path / "flat.mcap", use_chunking=False)
    assert not _chunks(path) and sum(op == 0x05 for op, _, _ in _records(path)) == N
    log = read_log(path)
    assert _rx(log) == [(T0_NS + k * 10**6, k) for k in range(0, N, 2)]
    assert log.table("/can/tx")["id"].tolist() == [0x100 + k for k in range(1, N, 2)]
    assert log.message_counts == {"/can/rx": 5, "/can/tx": 5}
    rec = log.recovery
    assert (rec.complete, rec.recovered_bytes, rec.file_bytes, rec.chunks, rec.messages) == (
        True, path.stat().st_size, path.stat().st_size, 0, 10)
    assert rec.duration_s == pytest.approx(0.009, abs=1e-12)


def test_a_complete_file_without_statistics_counts_what_it_reads(tmp_path: Path) -> None:
    """No statistics record: the counts of the topics read come from the chunks."""
    path = _write(tmp_path / "nostats.mcap", use_statistics=False)
    log = read_log(path)
    assert log.message_counts == {"/can/rx": 5, "/can/tx": 5}
    assert log.recovery.complete and log.recovery.chunks == 10


def test_a_complete_file_without_a_metadata_index_is_walked_whole(tmp_path: Path) -> None:
    from mcap.writer import IndexType

    path = _write(tmp_path / "nometa.mcap", index_types=IndexType.CHUNK | IndexType.MESSAGE)
    log = read_log(path, ["/can/rx"])
    assert log.info == {"config": "{}"} and log.library == LIBRARY
    rec = log.recovery
    assert rec.complete and rec.recovered_bytes == rec.file_bytes == path.stat().st_size
    assert _rx(log)[-1] == (T0_NS + 8 * 10**6, 8)


@pytest.mark.parametrize(("head", "what"), [
    (b"\x89MCAP1\r\n" + bytes(40), "it starts with 89 4d 43 41 50 31 0d 0a"),
    (b"abc", "it starts with 61 62 63"),
    (b"", "empty"),
])
def test_a_file_without_the_mcap_magic_is_named_by_its_first_bytes(tmp_path: Path, head: bytes,
                                                                   what: str) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(head)
    with pytest.raises(LogError, match=rf"x.mcap is not an MCAP file \({what}\)$"):
        read_log(path)


def test_a_chunk_of_an_unknown_compression_is_named_as_such(tmp_path: Path) -> None:
    """A file cut before its first chunk, then a chunk record compressed with 'bz2' (no MCAP
    writer's): refused naming the compression, not as a corrupt chunk."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import Chunk

    full = _write(tmp_path / "full.mcap")
    prefix = full.read_bytes()[:_chunks(full)[0][0]]
    builder = RecordBuilder()
    Chunk(compression="bz2", data=b"\x00" * 16, message_end_time=T0_NS,
          message_start_time=T0_NS, uncompressed_crc=0, uncompressed_size=16).write(builder)
    path = tmp_path / "bz2.mcap"
    path.write_bytes(prefix + builder.end())
    with pytest.raises(LogError, match=rf"bz2.mcap: chunk at byte {len(prefix)} uses "
                                       rf"unsupported compression 'bz2'$"):
        read_log(path)


def _crafted(tmp_path: Path, name: str, records: bytes, start_ns: int = 0, end_ns: int = 0,
             then: bytes = b"") -> Path:
    """The file's header and metadata (everything before its first chunk), one hand-made
    uncompressed chunk holding ``records``, then ``then``: a file without a footer."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import Chunk

    full = _write(tmp_path / "full.mcap")
    prefix = full.read_bytes()[:_chunks(full)[0][0]]
    builder = RecordBuilder()
    Chunk(compression="", data=records, message_end_time=end_ns, message_start_time=start_ns,
          uncompressed_crc=0, uncompressed_size=len(records)).write(builder)
    path = tmp_path / name
    path.write_bytes(prefix + builder.end() + then)
    return path


def _channel_records(channel_id: int = 1, topic: str = "/can/rx") -> bytes:
    from mcap.data_stream import RecordBuilder
    from mcap.records import Channel, Schema

    builder = RecordBuilder()
    Schema(id=1, name="can_rx_schema", encoding="jsonschema", data=b"{}").write(builder)
    Channel(id=channel_id, schema_id=1, topic=topic, message_encoding="json",
            metadata={}).write(builder)
    return builder.end()


def test_a_chunk_of_channels_only_adds_no_time_to_the_span(tmp_path: Path) -> None:
    """A chunk with the channel records and no message (its message times 0), then the
    original chunks 0-4: the span is that of the five messages, 1.000-1.004 s."""
    full = _write(tmp_path / "full.mcap")
    chunks = _chunks(full)
    rest = full.read_bytes()[chunks[0][0]:chunks[4][1]]
    path = _crafted(tmp_path, "channels.mcap", _channel_records(), then=rest)
    rec = read_log(path).recovery
    assert (rec.chunks, rec.messages) == (6, 5)
    assert (rec.first_log_time_ns, rec.last_log_time_ns) == (T0_NS, T0_NS + 4 * 10**6)


def test_a_message_record_too_short_for_its_header_is_a_corrupt_chunk(tmp_path: Path) -> None:
    """A message record needs 22 bytes (channel, sequence, log and publish time) before its
    data; one of 21 is refused naming the chunk."""
    short = struct.pack("<BQ", 0x05, 21) + struct.pack("<HIQ", 1, 0, T0_NS) + b"\x00" * 7
    path = _crafted(tmp_path, "short.mcap", _channel_records() + short, T0_NS, T0_NS)
    offset = _chunks(path)[0][0]
    with pytest.raises(LogError, match=rf"short.mcap: corrupt chunk at byte {offset} "
                                       rf"\(record length\)$"):
        read_log(path)


def test_a_message_on_a_channel_never_defined_is_refused(tmp_path: Path) -> None:
    message = (struct.pack("<BQ", 0x05, 22 + 2) + struct.pack("<HIQQ", 9, 0, T0_NS, T0_NS)
               + b"{}")
    path = _crafted(tmp_path, "unknown.mcap", _channel_records() + message, T0_NS, T0_NS)
    with pytest.raises(LogError, match=r"unknown.mcap: message on unknown channel 9$"):
        read_log(path, ["/can/rx"])


def test_a_file_without_message_indexes_reads_every_chunk_of_a_topic(tmp_path: Path) -> None:
    """Chunk and metadata indexes but no message indexes: which chunk holds /can/rx is not
    known, so every chunk is read (none skipped for lack of a message index)."""
    from mcap.writer import IndexType

    path = _write(tmp_path / "nomessageindex.mcap",
                  index_types=IndexType.CHUNK | IndexType.METADATA | IndexType.ATTACHMENT)
    log = read_log(path, ["/can/rx"])
    assert _rx(log) == [(T0_NS + k * 10**6, k) for k in range(0, N, 2)]
    assert log.message_counts == {"/can/rx": 5, "/can/tx": 5}


def test_a_device_is_refused_before_it_is_opened() -> None:
    """/dev/null (a FIFO would block open() until a writer came) is no log."""
    with pytest.raises(LogError, match=r"^cannot open log /dev/null: a device, FIFO or socket, "
                                       r"not a regular file$"):
        read_log("/dev/null")
