"""Reading eps-rt logs: complete, truncated (cut or killed writer), foreign and corrupt files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import breakup_chunk
from mcap.writer import Writer

from eps_rt.errors import LogError
from eps_rt.logread import iter_messages, read_log
from eps_rt.mcaplog import LogWriter, build_metadata, frame_record

N_CYCLES = 3000


def _cycle(k: int) -> dict:
    return {"cycle": k, "t": k * 1e-3, "lateness_us": (k % 17) * 0.37,
            "compute_us": 20.0 + k % 5, "torque_ref_nm": None if k == 0 else 0.1 * k / 7,
            "torque_nm": np.sin(k * 0.01).item(), "rotor_velocity_radps": -k / 3.0,
            "motor_torque_cmd_nm": 1.0 / (k + 3), "state": "ACTIVE" if k else "INIT",
            "faults": k % 3}


def _write(path: Path, n: int = N_CYCLES, chunk_size: int = 20_000) -> list[dict]:
    rows = [_cycle(k) for k in range(n)]
    with LogWriter(path, chunk_size=chunk_size, flush_interval_s=3600.0) as log:
        log.add_metadata("eps_rt", build_metadata({"service": {"rate_hz": 1000.0}},
                                                  controller_name="pid",
                                                  controller_sha256="00" * 32))
        log.add_attachment("controller.json", "application/json", b'{"name": "pid"}')
        for k, row in enumerate(rows):
            t_ns = 10**9 + k * 10**6
            log.write("/can/rx", t_ns, frame_record(t_ns * 1e-9, 0xA0, bytes([k % 256, 1])))
            log.write("/eps/cycle", t_ns, row)
    return rows


@pytest.fixture(scope="module")
def complete_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict]]:
    path = tmp_path_factory.mktemp("logread") / "complete.mcap"
    return path, _write(path)


def test_complete_log_reads_every_field_exactly(complete_log: tuple[Path, list[dict]]) -> None:
    path, rows = complete_log
    log = read_log(path)
    assert log.recovery.complete
    assert log.recovery.messages == 2 * N_CYCLES
    cycles = log.table("/eps/cycle")
    assert len(cycles) == N_CYCLES
    assert cycles["cycle"].dtype == np.int64
    assert np.array_equal(cycles["cycle"], np.arange(N_CYCLES))
    # JSON doubles round-trip bit for bit; null becomes NaN
    expected = np.array([r["motor_torque_cmd_nm"] for r in rows])
    assert np.array_equal(cycles["motor_torque_cmd_nm"].view(np.int64), expected.view(np.int64))
    assert np.isnan(cycles["torque_ref_nm"][0]) and cycles["torque_ref_nm"][7] == 0.1 * 7 / 7
    assert list(cycles["state"][:2]) == ["INIT", "ACTIVE"]
    assert np.array_equal(cycles.log_time_ns, 10**9 + np.arange(N_CYCLES) * 10**6)
    assert log.info["controller.name"] == "pid"
    assert log.config == {"service": {"rate_hz": 1000.0}}
    assert log.attachments["controller.json"] == b'{"name": "pid"}'
    assert log.message_counts["/can/rx"] == N_CYCLES
    rx = log.table("/can/rx")
    assert rx["data"][5] == "0501" and rx["id"][0] == 0xA0


def test_topic_selection_decodes_only_those_but_counts_all(
        complete_log: tuple[Path, list[dict]]) -> None:
    path, _ = complete_log
    log = read_log(path, ["/eps/cycle"])
    assert set(log.tables) == {"/eps/cycle"}
    assert log.message_counts["/can/rx"] == N_CYCLES
    with pytest.raises(LogError, match="no /can/rx messages"):
        log.table("/can/rx")
    streamed = list(iter_messages(path, ["/can/rx"]))
    assert len(streamed) == N_CYCLES and streamed[3][2]["data"] == "0301"


def _messages_in_chunks_before(path: Path, cut: int) -> int:
    """Oracle from mcap's own reader: messages of the chunks that end before ``cut``."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        total = 0
        for index in summary.chunk_indexes:
            if index.chunk_start_offset + index.chunk_length <= cut:
                f.seek(index.chunk_start_offset + 9)
                chunk = Chunk.read(ReadDataStream(f))
                total += sum(1 for r in breakup_chunk(chunk) if type(r).__name__ == "Message")
    return total


@pytest.mark.parametrize("fraction", [0.25, 0.5, 0.9])
def test_truncated_file_is_read_to_its_last_complete_chunk(
        complete_log: tuple[Path, list[dict]], tmp_path: Path, fraction: float) -> None:
    path, rows = complete_log
    data = path.read_bytes()
    cut = int(len(data) * fraction)
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes(data[:cut])
    log = read_log(truncated)
    expected = _messages_in_chunks_before(path, cut)
    assert expected > 0
    assert not log.recovery.complete
    assert log.recovery.messages == expected
    assert log.recovery.file_bytes == cut and log.recovery.recovered_bytes <= cut
    cycles = log.table("/eps/cycle")
    # what is recovered is an exact prefix of what was written
    n = len(cycles)
    assert np.array_equal(cycles["cycle"], np.arange(n))
    assert np.array_equal(cycles["motor_torque_cmd_nm"],
                          [r["motor_torque_cmd_nm"] for r in rows[:n]])
    assert log.info["controller.name"] == "pid"     # metadata precedes the chunks
    text = log.recovery.describe()
    assert text.startswith("truncated") and f"recovered {expected} messages" in text


def test_log_of_a_killed_writer_is_recovered(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import sys, time
        from eps_rt.mcaplog import LogWriter, build_metadata
        log = LogWriter({str(path)!r}, flush_interval_s=0.05)
        log.add_metadata("eps_rt", build_metadata({{}}, controller_name="x",
                                                  controller_sha256="0"))
        k = 0
        while True:
            log.write("/eps/cycle", k * 10**6, {{"cycle": k, "t": k * 1e-3}})
            k += 1
            if k == 200:
                print("going", flush=True)
            time.sleep(0.0002)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "going"
        time.sleep(0.4)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    log = read_log(path)
    assert not log.recovery.complete
    cycles = log.table("/eps/cycle")
    assert len(cycles) >= 200
    assert np.array_equal(cycles["cycle"], np.arange(len(cycles)))


@pytest.mark.parametrize("index", ["ALL", "CHUNK", "NONE"])
def test_logs_from_writers_with_fewer_indexes(tmp_path: Path, index: str) -> None:
    from mcap.writer import IndexType

    path = tmp_path / "fewer.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, index_types=getattr(IndexType, index), chunk_size=300)
        writer.start()
        writer.add_metadata("eps_rt", {"config": "{}"})
        schema = writer.register_schema("c", "jsonschema", b"{}")
        cycle = writer.register_channel("/eps/cycle", "json", schema)
        rx = writer.register_channel("/can/rx", "json", schema)
        for k in range(100):
            writer.add_message(rx, k, json.dumps({"id": k}).encode(), k)
            writer.add_message(cycle, k, json.dumps({"cycle": k}).encode(), k)
        writer.finish()
    log = read_log(path, ["/eps/cycle"])
    assert log.recovery.complete
    assert log.table("/eps/cycle")["cycle"].tolist() == list(range(100))
    assert log.message_counts == {"/eps/cycle": 100, "/can/rx": 100}


def test_foreign_and_corrupt_files_are_one_line_errors(tmp_path: Path,
                                                       complete_log: tuple[Path, list]) -> None:
    png = tmp_path / "picture.mcap"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(LogError, match=r"not an MCAP file \(a PNG image\)"):
        read_log(png)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogError, match="not an MCAP file"):
        read_log(empty)
    with pytest.raises(LogError, match="cannot open log"):
        read_log(tmp_path / "missing.mcap")
    # a valid MCAP from another program: no eps_rt metadata
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="someone-else 1.0")
        schema = writer.register_schema("x", "jsonschema", b"{}")
        channel = writer.register_channel("/x", "json", schema)
        writer.add_message(channel, 1, json.dumps({"a": 1}).encode(), 1)
        writer.finish()
    with pytest.raises(LogError, match=r"not an eps-rt log.*someone-else 1\.0"):
        read_log(other)
    # the simulator's own log (eps-sim run --log), given to report or replay by mistake: it
    # said 'not an eps-rt log ... (written by 'eps-rt')', which contradicts itself
    from bench_sim.ecu import SimulatedEcu, make_plant
    from bench_sim.runner import SimStateLog

    sim_path = tmp_path / "sim.mcap"
    sim_log, ecu = SimStateLog(sim_path), SimulatedEcu(make_plant())
    sim_log.period(ecu, 1)
    sim_log.close()
    with pytest.raises(LogError, match=r"sim\.mcap is a simulator log \(eps-sim run --log"):
        read_log(sim_path)
    # a complete eps-rt log with damaged bytes inside a chunk
    data = bytearray(complete_log[0].read_bytes())
    middle = len(data) // 3
    data[middle:middle + 64] = bytes(64)
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    with pytest.raises(LogError, match="corrupt") as info:
        read_log(damaged)
    assert "\n" not in str(info.value)


def test_console_script_prints_one_line_for_bad_logs(tmp_path: Path) -> None:
    png = tmp_path / "photo.mcap"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    for command in (["report", str(png)], ["replay", str(png)]):
        out = subprocess.run([sys.executable, "-m", "eps_rt.cli", *command],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 1
        assert "Traceback" not in out.stderr
        lines = out.stderr.strip().splitlines()      # progress lines may come first
        assert lines[-1] == f"error: {png} is not an MCAP file (a PNG image)"
        assert sum(line.startswith("error:") for line in lines) == 1


def test_messages_that_are_empty_objects_are_a_one_line_error(tmp_path: Path) -> None:
    """``{}`` records (or none of the kept fields) made the column builder call
    ``operator.itemgetter()`` with no key: a TypeError traceback from replay and report."""
    path = tmp_path / "empty_objects.mcap"
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="x",
                                                  controller_sha256="00" * 32))
        for k in range(5):
            log.write("/eps/cycle", 10**9 + k, {})
    table = read_log(path).table("/eps/cycle")
    assert len(table) == 5 and table.fields == ()
    with pytest.raises(LogError, match="has no field 'cycle'"):
        table["cycle"]
    assert len(read_log(path, fields={"/eps/cycle": ["t"]}).table("/eps/cycle")) == 5
    for command in (["replay", str(path)], ["report", str(path), "--out",
                                            str(tmp_path / "r")]):
        out = subprocess.run([sys.executable, "-m", "eps_rt.cli", *command],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr
        assert out.stderr.strip().splitlines()[-1].startswith("error: ")


def test_a_log_killed_before_its_metadata_says_so(complete_log: tuple[Path, list],
                                                  tmp_path: Path) -> None:
    """A writer killed as it started leaves the magic and part of the header: that file is
    an eps-rt log cut short, not "an MCAP file but not an eps-rt log (written by 'eps-rt')"."""
    data = complete_log[0].read_bytes()
    header_end = 8 + 9 + int.from_bytes(data[9:17], "little")   # magic, then the header record
    for n, readable in ((8, 8), (header_end + 20, header_end)):
        cut = tmp_path / f"cut{n}.mcap"
        cut.write_bytes(data[:n])
        with pytest.raises(LogError, match=rf"truncated after {readable} bytes, before its "
                                           rf"'eps_rt' metadata record"):
            read_log(cut)


def test_recovery_says_what_a_killed_writer_lost(complete_log: tuple[Path, list],
                                                tmp_path: Path) -> None:
    """A file cut after its last complete chunk read "N of N bytes (100.0 %); the rest was
    lost": what was lost is the open chunk in the writer's memory, not bytes of the file."""
    path, _ = complete_log
    with open(path, "rb") as f:
        ends = sorted(c.chunk_start_offset + c.chunk_length + c.message_index_length
                      for c in make_reader(f).get_summary().chunk_indexes)
    data = path.read_bytes()
    at_boundary = tmp_path / "boundary.mcap"
    at_boundary.write_bytes(data[:ends[3]])
    text = read_log(at_boundary).recovery.describe()
    assert "the file ends after its last complete chunk" in text and "100.0 %" not in text
    mid = tmp_path / "mid.mcap"
    mid.write_bytes(data[:ends[3] + 1000])
    text = read_log(mid).recovery.describe()
    assert "the last 1000 of" in text and "an incomplete record, were lost" in text


def test_iter_messages_interleaves_topics_in_log_time(complete_log: tuple[Path, list]) -> None:
    """Each cycle's frame and record share a log time, frame first: the stream must hold them
    as logged, not every /can/rx of a chunk before its /eps/cycle records."""
    path, _ = complete_log
    stream = list(iter_messages(path))
    times = [t for _, t, _ in stream]
    assert times == sorted(times) and len(stream) == 2 * N_CYCLES
    assert [topic for topic, _, _ in stream[:6]] == ["/can/rx", "/eps/cycle"] * 3
    assert [r["cycle"] for topic, _, r in stream if topic == "/eps/cycle"] == list(
        range(N_CYCLES))


def _records_at(data: bytes, opcode: int) -> list[int]:
    """Offsets of every top-level record ``opcode`` (after the magic, until the footer)."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        op, length = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
        if op == opcode:
            out.append(pos)
        if op == 0x02:
            break
        pos += 9 + length
    return out


def _put_u64(data: bytearray, at: int, value: int) -> None:
    data[at:at + 8] = value.to_bytes(8, "little")


def test_damaged_indexes_and_records_are_one_line_errors(tmp_path: Path) -> None:
    """Damaged length and offset fields came out of the mcap parser and numpy as
    OverflowError, MemoryError, IndexError, OSError or UnicodeDecodeError tracebacks (23 of
    500 random corruptions of a small log did; none does now)."""
    import random

    from eps_rt.errors import EpsRtError
    from eps_rt.replay import reexecute
    from eps_rt.synthlog import pi_artifact_bytes, write_lockstep_log

    path = tmp_path / "small.mcap"
    write_lockstep_log(path, pi_artifact_bytes(), lambda t: 1.0 if t >= 0.1 else 0.0, 400,
                       chunk_size=8000, frames=True)
    data = path.read_bytes()
    index = _records_at(data, 0x08)[0]        # chunk index: times, start offset, chunk length
    attachment_index = _records_at(data, 0x0A)[0]
    chunk = _records_at(data, 0x06)[0]        # chunk: times, sizes, crc, compression string
    message_index = _records_at(data, 0x07)[0]  # channel id, entries (time, offset)
    damages = {
        "chunk length": (index + 9 + 24, 2**62),
        "chunk offset": (index + 9 + 16, 2**63 + 5),
        "attachment offset": (attachment_index + 9, 2**63 + 7),
        "message offset": (message_index + 9 + 2 + 4 + 8, 2**63 + 11),
    }
    for what, (at, value) in damages.items():
        damaged = bytearray(data)
        _put_u64(damaged, at, value)
        bad = tmp_path / "damaged.mcap"
        bad.write_bytes(bytes(damaged))
        try:
            reexecute(read_log(bad))
        except EpsRtError as error:     # LogError, or ArtifactError for a damaged attachment
            assert "\n" not in str(error), what
    damaged = bytearray(data)
    damaged[chunk + 9 + 28 + 4:chunk + 9 + 28 + 8] = b"\xff\xfe\xb5\x00"  # "zstd" not UTF-8
    (tmp_path / "damaged.mcap").write_bytes(bytes(damaged))
    with pytest.raises(LogError, match=r"corrupt chunk record at byte \d+"):
        read_log(tmp_path / "damaged.mcap")
    rng = random.Random(20261213)
    for _ in range(300):
        damaged = bytearray(data)
        for _ in range(rng.randint(1, 4)):
            damaged[rng.randrange(len(damaged))] = rng.randrange(256)
        (tmp_path / "damaged.mcap").write_bytes(bytes(damaged))
        try:
            reexecute(read_log(tmp_path / "damaged.mcap"))
        except EpsRtError:
            pass


def test_reading_reports_progress_in_bytes(complete_log: tuple[Path, list[dict]],
                                           tmp_path: Path) -> None:
    """read_log told nothing while it read: an hour of 1 kHz log (some 460 MB) took about a
    minute of 'reading X' and nothing else in eps-rt report and replay. Now a progress call
    after the chunks (every 5 s of wall time; here after every chunk), in bytes, rising to
    the end of the last chunk, for a complete file (indexed) and a truncated one (walked)."""
    path, _ = complete_log
    with path.open("rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    assert len(chunks) > 3
    size = path.stat().st_size
    calls: list[tuple[int, int]] = []
    read_log(path, progress=lambda done, total: calls.append((done, total)),
             progress_every_s=0.0)
    assert [done for done, _ in calls] == [c.chunk_start_offset + c.chunk_length
                                           for c in chunks]
    assert {total for _, total in calls} == {size}
    cut = tmp_path / "cut.mcap"
    end = chunks[2].chunk_start_offset + chunks[2].chunk_length
    cut.write_bytes(path.read_bytes()[:end + 10])
    calls.clear()
    log = read_log(cut, progress=lambda done, total: calls.append((done, total)),
                   progress_every_s=0.0)
    assert not log.recovery.complete and log.recovery.chunks == 3
    assert [done for done, _ in calls] == [c.chunk_start_offset + c.chunk_length
                                           for c in chunks[:3]]
    assert {total for _, total in calls} == {end + 10}


def test_records_missing_by_hand() -> None:
    """Cycle numbers 0 1 2 5 6 7 7 8: 2 records missing before cycle 5, and the repeated 7
    is out of order (-1). With overruns that rose by 2 at cycle 5 (deadlines the loop
    skipped), 0 are missing there; an overrun count that falls (a forged or reset counter)
    explains no jump, so the 1 missing record before cycle 9 stays."""
    from eps_rt.logread import records_missing

    cycles = np.array([0, 1, 2, 5, 6, 7, 7, 8])
    assert records_missing(cycles).tolist() == [0, 0, 0, 2, 0, 0, -1, 0]
    overruns = np.array([0, 0, 0, 2, 2, 2, 2, 2])
    assert records_missing(cycles, overruns).tolist() == [0, 0, 0, 0, 0, 0, -1, 0]
    assert records_missing(np.array([0, 1, 3]), np.array([0, 5, 0])).tolist() == [0, 0, 1]
    assert records_missing(np.array([4, 7])).tolist() == [0, 2]
    assert records_missing(np.array([4])).tolist() == [0]


def _raw_log(f) -> tuple[Writer, int, int]:
    """mcap's own writer started on ``f`` with the ``eps_rt`` metadata and a json
    ``/eps/cycle`` channel: (writer, schema id, channel id), for logs eps-rt would not write."""
    writer = Writer(f)
    writer.start(library="someone")
    writer.add_metadata("eps_rt", {"config": "{}"})
    schema = writer.register_schema("c", "jsonschema", b"{}")
    return writer, schema, writer.register_channel("/eps/cycle", "json", schema)


@pytest.mark.parametrize("encoding", ["cbor", "protobuf"])
def test_a_topic_in_another_encoding_is_refused(tmp_path: Path, encoding: str) -> None:
    """A channel in another encoding than the json eps-rt writes is a one-line error naming
    it, not a topic left out of the tables without a word."""
    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        writer, schema, cycle = _raw_log(f)
        other = writer.register_channel("/eps/extra", encoding, schema)
        writer.add_message(cycle, 1, json.dumps({"cycle": 0}).encode(), 1)
        writer.add_message(other, 1, b"\xa0", 1)
        writer.finish()
    with pytest.raises(LogError, match=rf"topic /eps/extra is encoded as '{encoding}'"):
        read_log(path)


def test_a_field_absent_from_a_whole_block_is_nan_there(tmp_path: Path) -> None:
    """A field that only the last 100 of 12000 records carry (past the first 8192-row block
    of the column builder: small chunks, so it is not one batch) is NaN in the records
    without it, not 0."""
    path = tmp_path / "late_field.mcap"
    n = 12000
    with LogWriter(path, chunk_size=20_000, flush_interval_s=3600.0) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="x",
                                                  controller_sha256="00" * 32))
        for k in range(n):
            row = {"cycle": k} if k < n - 100 else {"cycle": k, "x": k + 0.5}
            log.write("/eps/cycle", 10**9 + k * 10**6, row)
    table = read_log(path).table("/eps/cycle")
    assert table["cycle"].tolist() == list(range(n))
    x = table["x"]
    assert x.dtype.kind == "f" and np.isnan(x[:n - 100]).all()
    assert x[n - 100:].tolist() == [k + 0.5 for k in range(n - 100, n)]


def test_check_numeric_refuses_a_string_among_numbers_and_nulls(tmp_path: Path) -> None:
    """numbers, nulls and a string in one field make an object column: still not numbers."""
    path = tmp_path / "mixed.mcap"
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="x",
                                                  controller_sha256="00" * 32))
        for k, value in enumerate([1.5, None, "lots", 2.0]):
            log.write("/eps/cycle", 10**9 + k, {"cycle": k, "t": value})
    table = read_log(path).table("/eps/cycle")
    assert table["t"].dtype == object
    with pytest.raises(LogError, match=r"/eps/cycle field 't' holds 'lots', not a number"):
        table.check_numeric(("cycle", "t"), "mixed.mcap")


def test_two_objects_in_one_message_are_refused(tmp_path: Path) -> None:
    """A payload holding two JSON objects (parsed as one array with the others, three
    rows against two log times) is refused: that message is no JSON object."""
    path = tmp_path / "two.mcap"
    with open(path, "wb") as f:
        writer, _, cycle = _raw_log(f)
        writer.add_message(cycle, 1, b'{"cycle": 0}', 1)
        writer.add_message(cycle, 2, b'{"cycle": 1},{"cycle": 2}', 2)
        writer.finish()
    with pytest.raises(LogError, match="/eps/cycle message 1 of a chunk is not JSON"):
        read_log(path)


def test_a_negative_writer_drop_count_is_refused(tmp_path: Path) -> None:
    from eps_rt.mcaplog import DROPS_METADATA_NAME

    path = tmp_path / "drops.mcap"
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="x",
                                                  controller_sha256="00" * 32))
        log.write("/eps/cycle", 10**9, {"cycle": 0})
        log.add_metadata(DROPS_METADATA_NAME, {"cycles": "-1", "frames": "0"})
    with pytest.raises(LogError, match="holds a negative count"):
        _ = read_log(path).writer_drops


def test_recovery_gives_the_log_time_span_in_seconds(complete_log: tuple[Path, list],
                                                     tmp_path: Path) -> None:
    """The log's messages are 1 ms apart from t = 1 s: the complete file spans
    (N_CYCLES - 1) ms; a prefix cut after its first chunks spans its own cycles."""
    path, _ = complete_log
    log = read_log(path)
    assert log.recovery.duration_s == pytest.approx((N_CYCLES - 1) * 1e-3)
    assert f"{(N_CYCLES - 1) * 1e-3:.3f} s" in log.recovery.describe()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:path.stat().st_size // 2])
    part = read_log(cut)
    n = len(part.table("/eps/cycle"))
    assert not part.recovery.complete and 0 < n < N_CYCLES
    assert part.recovery.duration_s == pytest.approx((n - 1) * 1e-3)


@pytest.mark.parametrize("truncate", [False, True])
def test_an_uncompressed_chunk_with_a_changed_byte_fails_its_crc(tmp_path: Path,
                                                                 truncate: bool) -> None:
    """Without compression only the chunk's CRC tells a changed digit (1.25 -> 1.75) from
    the logged value: read by the index and walked (no footer) alike."""
    path = tmp_path / "plain.mcap"
    with LogWriter(path, compression="none", chunk_size=2000, flush_interval_s=3600.0) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="x",
                                                  controller_sha256="00" * 32))
        for k in range(400):
            log.write("/eps/cycle", 10**9 + k * 10**6,
                      {"cycle": k, "v": 1.25 if k == 50 else float(k)})
    data = path.read_bytes()
    assert data.count(b"1.25") == 1
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(data.replace(b"1.25", b"1.75")[:len(data) - (200 if truncate else 0)])
    assert read_log(path).table("/eps/cycle")["v"][50] == 1.25
    with pytest.raises(LogError, match=r"corrupt chunk at byte \d+ \(CRC mismatch\)"):
        read_log(damaged)


@pytest.mark.parametrize("truncate", [False, True])
def test_log_time_is_the_messages_log_time_not_its_publish_time(tmp_path: Path,
                                                                 truncate: bool) -> None:
    """Another writer's publish times (here 5 ms before each log time) are not the log
    times, read by the index and walked alike."""
    path = tmp_path / "times.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=300)
        writer.start(library="someone")
        writer.add_metadata("eps_rt", {"config": "{}"})
        schema = writer.register_schema("c", "jsonschema", b"{}")
        cycle = writer.register_channel("/eps/cycle", "json", schema)
        for k in range(100):
            log_ns = 10**9 + k * 10**6
            writer.add_message(cycle, log_ns, json.dumps({"cycle": k}).encode(),
                               log_ns - 5 * 10**6)
        writer.finish()
    if truncate:
        path.write_bytes(path.read_bytes()[:path.stat().st_size * 3 // 4])
    table = read_log(path).table("/eps/cycle")
    n = len(table)
    assert n > 10 and table["cycle"].tolist() == list(range(n))
    assert table.log_time_ns.tolist() == [10**9 + k * 10**6 for k in range(n)]
