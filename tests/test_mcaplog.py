"""MCAP log contract: schemas, writer, chunks closed by time, killed writers, clean close."""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import platform
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from eps_rt import mcaplog
from eps_rt.errors import LogError
from eps_rt.mcaplog import LogWriter


def _records(path: Path) -> list[tuple[str, int, dict]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [(ch.topic, msg.log_time, json.loads(msg.data))
                for _, ch, msg in reader.iter_messages(log_time_order=False)]


def _stream_messages(path: Path) -> list[Message]:
    """Messages of a possibly truncated file, read with mcap's StreamReader to its end."""
    out = []
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Message):
                    out.append(record)
        except EndOfFile:
            pass
    return out


def _cycle(i: int) -> dict:
    return {"cycle": i, "t": i * 1e-3, "lateness_us": 3.5, "compute_us": 20.0,
            "torque_ref_nm": 1.0, "torque_nm": float("nan"), "rotor_velocity_radps": 0.5,
            "motor_torque_cmd_nm": 0.25, "state": "ACTIVE", "faults": 0}


def test_every_topic_round_trips_with_schema_metadata_and_attachments(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    msg = can.Message(timestamp=12.5, arbitration_id=0x101, data=b"\x01\xab\xff",
                      is_extended_id=False)
    with LogWriter(path) as log:
        log.add_metadata(mcaplog.METADATA_NAME, mcaplog.build_metadata(
            {"rate_hz": 1000, "torque_limit_nm": 4.0}, controller_name="pid",
            controller_sha256="ab" * 32, dbc_sha256="cd" * 32))
        log.add_attachment(mcaplog.ATTACHMENT_CONTROLLER, "application/json", b'{"a": 1}')
        log.add_attachment(mcaplog.ATTACHMENT_DBC, "text/plain", b"VERSION \"\"")
        log.write(mcaplog.TOPIC_CAN_RX, 100, mcaplog.message_to_record(msg))
        log.write(mcaplog.TOPIC_CAN_TX, 101, mcaplog.frame_record(12.6, 0x200, b"\x00" * 8))
        log.write(mcaplog.TOPIC_CYCLE, 102, _cycle(0))
        log.write(mcaplog.TOPIC_EVENT, 103, {"t": 0.0, "kind": "state", "detail": "INIT"})
        log.write(mcaplog.TOPIC_SIM_STATE, 104, {"t": 0.0, "torque_nm": 0.1})
    records = _records(path)
    assert [r[0] for r in records] == list(mcaplog.TOPICS)
    assert [r[1] for r in records] == [100, 101, 102, 103, 104]
    rx = records[0][2]
    assert rx == {"timestamp": 12.5, "id": 0x101, "extended": False, "fd": False,
                  "brs": False, "error_frame": False, "remote_frame": False, "dlc": 3,
                  "data": "01abff"}
    assert records[2][2]["torque_nm"] is None          # NaN is not JSON: written as null
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {ch.topic: json.loads(summary.schemas[ch.schema_id].data)
                   for ch in summary.channels.values()}
        assert all(summary.schemas[ch.schema_id].encoding == "jsonschema"
                   for ch in summary.channels.values())
        assert all(ch.message_encoding == "json" for ch in summary.channels.values())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    assert schemas == mcaplog.TOPICS
    assert json.loads(meta["eps_rt"]["config"]) == {"rate_hz": 1000, "torque_limit_nm": 4.0}
    assert meta["eps_rt"]["controller.sha256"] == "ab" * 32
    assert "version.python-can" in meta["eps_rt"]
    assert attachments == {"controller.json": b'{"a": 1}', "eps.dbc": b"VERSION \"\""}


def test_required_fields_of_the_contract_are_in_the_schemas() -> None:
    assert set(mcaplog.CYCLE_SCHEMA["required"]) >= {
        "cycle", "t", "lateness_us", "compute_us", "torque_ref_nm", "torque_nm",
        "rotor_velocity_radps", "motor_torque_cmd_nm", "state", "faults"}
    assert set(mcaplog.FRAME_SCHEMA["required"]) == {
        "timestamp", "id", "extended", "fd", "dlc", "data"}
    assert set(mcaplog.EVENT_SCHEMA["required"]) == {"t", "kind", "detail"}


def test_chunk_closes_by_time_not_only_by_size(tmp_path: Path) -> None:
    now = [0]
    path = tmp_path / "t.mcap"
    log = LogWriter(path, chunk_size=1 << 30, flush_interval_s=1.0, clock=lambda: now[0])
    for i in range(10):                       # 10 records, 0.3 s apart: flushes at 1.2, 2.4
        now[0] = int(i * 0.3e9)
        log.write(mcaplog.TOPIC_CYCLE, now[0], _cycle(i))
    assert log.chunks_closed == 2
    size_before_close = path.stat().st_size
    seen = [json.loads(m.data)["cycle"] for m in _stream_messages(path)]  # readable while open
    assert seen == list(range(9))            # 9th record (t=2.4 s) closed the 2nd chunk
    log.close()
    assert path.stat().st_size > size_before_close
    assert [r[2]["cycle"] for r in _records(path)] == list(range(10))


def test_every_chunk_close_is_reported_and_the_size_trigger_holds(tmp_path: Path) -> None:
    """The logger process counts a record as safe in the file when on_flush says its chunk
    is closed, so every chunk close, by size as well as by time, must pass through on_flush
    (mcap's own size trigger closed chunks unseen, in the middle of a batch)."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader, breakup_chunk

    now = [0]
    reported: list[int] = []
    path = tmp_path / "s.mcap"
    log = LogWriter(path, chunk_size=20_000, flush_interval_s=1.0, clock=lambda: now[0],
                    on_flush=lambda: reported.append(log.message_count))
    for i in range(1000):                    # about 450 bytes a pair, no time trigger
        log.write(mcaplog.TOPIC_CYCLE, i, _cycle(i))
        log.write_encoded(mcaplog.TOPIC_EVENT, i,
                          b'{"t":0.0,"kind":"x","detail":"' + b"y" * 200 + b'"}')
    log.close()
    with open(path, "rb") as f:
        sizes = [sum(isinstance(m, Message) for m in breakup_chunk(r))
                 for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(sizes) >= 20 and sum(sizes) == 2000
    assert len(reported) == len(sizes)      # one report per chunk, the last one by close()
    assert reported == list(itertools.accumulate(sizes))


def test_unknown_topic_and_compression_are_rejected(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="compression 'gzip'"):
        LogWriter(tmp_path / "x.mcap", compression="gzip")
    with LogWriter(tmp_path / "y.mcap") as log, pytest.raises(LogError, match="/nope"):
        log.write("/nope", 0, {})
    with pytest.raises(LogError, match="cannot create log file"):
        LogWriter(tmp_path / "no" / "dir" / "z.mcap")


def test_sigkill_loses_at_most_the_open_chunk(tmp_path: Path) -> None:
    """A writer killed with SIGKILL leaves a footer-less file readable to its last chunk."""
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import sys, time
        from eps_rt import mcaplog
        log = mcaplog.LogWriter({str(path)!r}, flush_interval_s=0.2)
        t0 = time.monotonic_ns(); i = 0
        while True:
            now = time.monotonic_ns()
            log.write("/eps/cycle", now, {{"cycle": i, "t": (now - t0) / 1e9,
                "lateness_us": 0.0, "compute_us": 0.0, "torque_ref_nm": 0.0, "torque_nm": 0.0,
                "rotor_velocity_radps": 0.0, "motor_torque_cmd_nm": 0.0, "state": "ACTIVE",
                "faults": 0}})
            if i == 0:
                print("started", flush=True)
            i += 1
            time.sleep(0.001)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "started"
    time.sleep(1.5)
    t_kill_ns = time.monotonic_ns()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    with open(path, "rb") as f:
        with pytest.raises(Exception):       # noqa: B017 (mcap raises several kinds here)
            make_reader(f).get_summary().statistics  # noqa: B018
    times = [m.log_time for m in _stream_messages(path)]
    with open(path, "rb") as f:
        n_nonseeking = 0
        with pytest.raises(EndOfFile):          # the truncated end is reported, after the data
            for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                n_nonseeking += 1
    assert len(times) == n_nonseeking > 100
    assert times == sorted(times)
    assert (t_kill_ns - times[-1]) / 1e9 <= 1.0


def test_attachments_are_on_the_messages_clock(tmp_path: Path) -> None:
    """log_time of an attachment is the messages' monotonic clock, create_time the wall
    clock: a viewer puts the controller and DBC at the start of the recording, not decades
    away from it."""
    import time

    from mcap.reader import make_reader

    path = tmp_path / "a.mcap"
    t0_ns = time.monotonic_ns()
    with LogWriter(path) as log:
        log.write("/eps/event", t0_ns, {"t": 0.0, "kind": "start", "detail": "x"})
        log.add_attachment("eps.dbc", "text/plain", b"VERSION \"\"\n")
    wall_ns = time.time_ns()
    with open(path, "rb") as f:
        (att,) = list(make_reader(f).iter_attachments())
    assert 0 <= att.log_time - t0_ns < 5e9
    assert abs(att.create_time - wall_ns) < 60e9


def test_both_encoders_write_non_finite_floats_as_null_and_doubles_exactly(
        monkeypatch) -> None:
    """encode_record uses orjson when installed, else the json module: both must give null
    for NaN and +-inf (nested too) and the same doubles (only orjson's path ran here)."""
    import math

    record = {"t": 0.1 + 0.2, "torque_nm": math.nan, "x": [math.inf, -math.inf, 1 / 3],
              "nested": {"v": -math.inf, "w": 5e-324}, "n": 7, "s": "ACTIVE"}
    expected = {"t": 0.1 + 0.2, "torque_nm": None, "x": [None, None, 1 / 3],
                "nested": {"v": None, "w": 5e-324}, "n": 7, "s": "ACTIVE"}
    fast = mcaplog.encode_record(record)
    monkeypatch.setattr(mcaplog, "_orjson", None)      # a machine without orjson
    plain = mcaplog.encode_record(record)
    assert json.loads(fast) == expected and json.loads(plain) == expected


def test_a_can_fd_message_keeps_its_flags_in_the_record() -> None:
    msg = can.Message(timestamp=3.0, arbitration_id=0x1ABCDE0, is_extended_id=True,
                      is_fd=True, bitrate_switch=True, data=bytes(range(12)))
    record = mcaplog.message_to_record(msg)
    assert record == {"timestamp": 3.0, "id": 0x1ABCDE0, "extended": True, "fd": True,
                      "brs": True, "error_frame": False, "remote_frame": False, "dlc": 12,
                      "data": bytes(range(12)).hex()}


def test_a_remote_frame_keeps_its_flag_and_its_dlc_without_data() -> None:
    """A remote frame carries a DLC and no payload: the record says remote_frame and keeps the
    DLC of 4 the frame asked for, not the 0 bytes of its data."""
    msg = can.Message(timestamp=1.5, arbitration_id=0x0A0, is_extended_id=False,
                      is_remote_frame=True, dlc=4)
    record = mcaplog.message_to_record(msg)
    assert record == {"timestamp": 1.5, "id": 0x0A0, "extended": False, "fd": False,
                      "brs": False, "error_frame": False, "remote_frame": True, "dlc": 4,
                      "data": ""}


def test_each_frame_flag_lands_in_its_own_field() -> None:
    """extended and fd, error and remote each set alone: a record that swapped two flags
    passed the tests whose frames set both or neither."""
    record = mcaplog.frame_record(1.0, 0x1234567, b"\x01", extended=True)
    assert (record["extended"], record["fd"], record["brs"]) == (True, False, False)
    record = mcaplog.frame_record(1.0, 0x123, b"\x01", fd=True)
    assert (record["extended"], record["fd"], record["brs"]) == (False, True, False)
    msg = can.Message(timestamp=2.0, arbitration_id=0x1ABCDE0, is_extended_id=True,
                      is_fd=False, data=b"\x05\x06")
    assert mcaplog.message_to_record(msg) == {
        "timestamp": 2.0, "id": 0x1ABCDE0, "extended": True, "fd": False, "brs": False,
        "error_frame": False, "remote_frame": False, "dlc": 2, "data": "0506"}
    record = mcaplog.frame_record(1.0, 0x40, bytes(8), error_frame=True)
    assert (record["error_frame"], record["remote_frame"]) == (True, False)


def test_the_file_names_each_topics_schema_once_by_its_title(tmp_path: Path) -> None:
    """The schemas as a reader sees them in the file (not compared with mcaplog.TOPICS, which
    a wrong mapping would change too): /can/rx and /can/tx share one eps_rt.CanFrame schema,
    each topic is one channel, even when registered twice."""
    path = tmp_path / "s.mcap"
    with LogWriter(path) as log:
        rx = log.topics.index(mcaplog.TOPIC_CAN_RX)
        assert log.add_topic(mcaplog.TOPIC_CAN_RX, mcaplog.FRAME_SCHEMA) == log.add_topic(
            mcaplog.TOPIC_CAN_RX, mcaplog.FRAME_SCHEMA)
        assert log.topics.index(mcaplog.TOPIC_CAN_RX) == rx and len(log.topics) == 5
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {ch.topic: ch for ch in summary.channels.values()}
    assert len(summary.channels) == 5 and len(summary.schemas) == 4
    names = {topic: summary.schemas[ch.schema_id].name for topic, ch in channels.items()}
    assert names == {"/can/rx": "eps_rt.CanFrame", "/can/tx": "eps_rt.CanFrame",
                     "/eps/cycle": "eps_rt.Cycle", "/eps/event": "eps_rt.Event",
                     "/sim/state": "eps_rt.SimState"}
    assert channels["/can/rx"].schema_id == channels["/can/tx"].schema_id
    tx = json.loads(summary.schemas[channels["/can/tx"].schema_id].data)
    assert tx["title"] == "eps_rt.CanFrame" and set(tx["required"]) == {
        "timestamp", "id", "extended", "fd", "dlc", "data"}


def test_publish_time_sequence_and_attachment_time_are_written_as_given(
        tmp_path: Path) -> None:
    path = tmp_path / "p.mcap"
    with LogWriter(path) as log:
        log.write(mcaplog.TOPIC_EVENT, 10, {"t": 0.0, "kind": "a", "detail": ""})
        log.write(mcaplog.TOPIC_EVENT, 20, {"t": 0.0, "kind": "b", "detail": ""},
                  publish_time_ns=99)
        log.write_encoded(mcaplog.TOPIC_EVENT, 30, b'{"t":0.0,"kind":"c","detail":""}')
        log.add_attachment("eps.dbc", "text/plain", b"VERSION \"\"\n", log_time_ns=123)
    with open(path, "rb") as f:
        reader = make_reader(f)
        messages = [(m.log_time, m.publish_time, m.sequence)
                    for _, _, m in reader.iter_messages(log_time_order=False)]
        (attachment,) = list(reader.iter_attachments())
    assert messages == [(10, 10, 0), (20, 99, 1), (30, 30, 2)]
    assert attachment.log_time == 123


def test_a_flush_of_a_single_message_puts_it_in_the_file(tmp_path: Path) -> None:
    """on_flush tells the logger process that every record written is in the file: so a
    flush with one message pending must close its chunk, readable before close."""
    path = tmp_path / "one.mcap"
    reported: list[int] = []
    log = LogWriter(path, flush_interval_s=3600.0, clock=lambda: 0,
                    on_flush=lambda: reported.append(log.message_count))
    log.write(mcaplog.TOPIC_CYCLE, 5, _cycle(0))
    assert log.chunks_closed == 0 and _stream_messages(path) == []
    log.flush()
    assert log.chunks_closed == 1 and reported == [1]
    assert [json.loads(m.data)["cycle"] for m in _stream_messages(path)] == [0]
    log.close()


def test_a_second_close_changes_nothing(tmp_path: Path) -> None:
    """close() inside ``with LogWriter(...)`` is closed again by the with: no error, no
    second summary appended to a stream the writer does not own, on_flush not told twice."""
    import io

    calls: list[int] = []
    stream = io.BytesIO()
    log = LogWriter(stream, on_flush=lambda: calls.append(1))
    log.write(mcaplog.TOPIC_EVENT, 1, {"t": 0.0, "kind": "a", "detail": ""})
    log.close()
    size, count = len(stream.getvalue()), len(calls)
    log.close()
    assert len(stream.getvalue()) == size and len(calls) == count and not stream.closed
    path = tmp_path / "twice.mcap"
    with LogWriter(path) as log:
        log.write(mcaplog.TOPIC_EVENT, 1, {"t": 0.0, "kind": "a", "detail": ""})
        log.close()
    assert [r[2]["kind"] for r in _records(path)] == ["a"]


def test_metadata_is_strict_json_in_utc_with_every_library_version(tmp_path: Path) -> None:
    """The config is JSON that any reader parses (no NaN or Infinity tokens: null), the
    versions name every library the log's content depends on, start_wall_time is UTC as
    its Z says, in any local time zone; the drops record is found under its name on disk."""
    def strict(token: str) -> None:
        raise ValueError(f"not JSON: {token}")

    meta = mcaplog.build_metadata({"limits": {"torque_nm": math.inf, "x": math.nan}},
                                  controller_name="pid", controller_sha256="ab" * 32)
    assert json.loads(meta["config"], parse_constant=strict) == {
        "limits": {"torque_nm": None, "x": None}}
    assert meta["host"] == platform.node()
    assert meta["clock"] == "log_time = time.monotonic_ns()"
    assert {k for k in meta if k.startswith("version.")} == {
        "version.python", "version.eps-rt", "version.python-can", "version.cantools",
        "version.mcap", "version.numpy"}
    script = ("import datetime, time\n"
              "from eps_rt import mcaplog\n"
              "stamp = mcaplog.build_metadata({}, controller_name='', controller_sha256='')"
              "['start_wall_time']\n"
              "when = datetime.datetime.strptime(stamp, '%Y-%m-%dT%H:%M:%SZ').replace("
              "tzinfo=datetime.timezone.utc)\n"
              "print(abs((datetime.datetime.now(datetime.timezone.utc) - when)"
              ".total_seconds()) < 3600)\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=60, env={**os.environ, "TZ": "JST-9"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "True"                  # 9 h off when local time is written
    from eps_rt.logread import read_log

    path = tmp_path / "d.mcap"
    with LogWriter(path) as log:
        log.write(mcaplog.TOPIC_EVENT, 1, {"t": 0.0, "kind": "a", "detail": ""})
        log.add_metadata("eps_rt.log_drops", {"cycles": "3", "frames": "0"})
    assert read_log(path, require_eps_rt=False).writer_drops == {"cycles": 3, "frames": 0}


def test_values_orjson_refuses_are_written_by_the_json_module() -> None:
    """numpy doubles (a simulator's state), int keys and integers beyond 64 bits make orjson
    raise TypeError; the record is then the json module's, NaN as null as always."""
    import numpy as np

    record = {"t": np.float64(1 / 3), "x": np.float64("nan"), 1: "a", "big": 2**70}
    assert json.loads(mcaplog.encode_record(record)) == {"t": 1 / 3, "x": None, "1": "a",
                                                         "big": 2**70}


@pytest.mark.parametrize(("compression", "in_file"), [("zstd", "zstd"), ("lz4", "lz4"),
                                                       ("none", "")])
def test_chunks_are_compressed_as_asked(tmp_path: Path, compression: str,
                                        in_file: str) -> None:
    """log.compression of the service config reaches every chunk of the file."""
    from mcap.records import Chunk

    path = tmp_path / f"{compression}.mcap"
    with LogWriter(path, compression=compression) as log:
        for i in range(3):
            log.write(mcaplog.TOPIC_CYCLE, i, _cycle(i))
            log.flush()
    with open(path, "rb") as f:
        chunks = [r.compression for r in StreamReader(f, emit_chunks=True).records
                  if isinstance(r, Chunk)]
    assert chunks == [in_file] * 3
    assert [r[2]["cycle"] for r in _records(path)] == [0, 1, 2]


def test_metadata_values_are_written_as_text_and_the_file_is_let_go(tmp_path: Path) -> None:
    """MCAP metadata is str -> str: a count given as an int is its decimal text. After close
    the process holds no descriptor of the file (eps-rt convert of many logs in one
    process; a writer that kept them open leaked one per log)."""
    path = tmp_path / "m.mcap"
    with LogWriter(path) as log:
        log.add_metadata("counts", {"cycles": 3, 7: 1.5})
    with open(path, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta == {"counts": {"cycles": "3", "7": "1.5"}}
    fds = Path("/proc/self/fd")
    if fds.is_dir():
        open_files = []
        for fd in fds.iterdir():
            with contextlib.suppress(OSError):
                open_files.append(os.readlink(fd))
        assert str(path) not in open_files


def test_every_record_the_writer_process_logs_fits_its_schema_in_the_file(
        tmp_path: Path) -> None:
    """The logger's records against the schemas its file carries (types, required fields):
    a cycle whose ages are "none yet" (null), NaN values (null), an event and frames. A
    schema that said integer where the writer logs null did not match its own records."""
    from eps_rt.logger import LogClient

    kinds = {"number": (int, float), "integer": (int,), "boolean": (bool,), "string": (str,),
             "null": (type(None),), "array": (list,), "object": (dict,)}

    def fits(value: object, schema: dict) -> bool:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        return any(isinstance(value, kinds[t]) and not (isinstance(value, bool)
                                                        and t in ("number", "integer"))
                   for t in types)

    path = tmp_path / "w.mcap"
    log = LogClient(path, {"config": "{}"})
    log.cycle(1_000_000, 0, 0.0, 1.5, 20.25, math.nan, math.nan, math.nan, -1, -1, -1, 0, 0,
              0, 0, 0, 0, math.nan, 0.0, 0, 0, 0)
    log.cycle(2_000_000, 1, 1e-3, 1.0, 19.5, 0.5, 0.25, 2.0, 0, 1, 0, 0, 0, 1, 1, 1, 0, 0.2,
              0.2, 0, 0, 0)
    log.frame(3_000_000, can.Message(arbitration_id=0x10, data=b"\x01"), tx=False)
    log.frame(3_000_001, can.Message(arbitration_id=0x11, data=b"\x02"), tx=True)
    log.event(4_000_000, 0.004, 1, "state", "INIT -> ACTIVE", "ACTIVE")
    assert log.close() == 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        seen = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            record, spec = json.loads(message.data), json.loads(schema.data)
            assert set(spec["required"]) <= set(record), (channel.topic, record)
            for name, value in record.items():
                if name in spec["properties"]:
                    assert fits(value, spec["properties"][name]), (channel.topic, name, value)
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    assert seen == {"/eps/cycle": 2, "/can/rx": 1, "/can/tx": 1, "/eps/event": 1}
    assert {ch.topic for ch in summary.channels.values()} == set(mcaplog.SERVICE_TOPICS)


def test_tuples_are_cleaned_of_non_finite_floats_too() -> None:
    """The config of the metadata always goes through _clean (NaN and inf to null): a tuple
    in it, as a list, is JSON any reader parses."""
    def strict(token: str) -> None:
        raise ValueError(f"not JSON: {token}")

    meta = mcaplog.build_metadata({"bounds": (math.inf, -1.0, math.nan)},
                                  controller_name="pid", controller_sha256="")
    assert json.loads(meta["config"], parse_constant=strict) == {"bounds": [None, -1.0, None]}


def test_a_missing_attachment_is_a_one_line_error(tmp_path: Path) -> None:
    missing = tmp_path / "controller.json"
    with LogWriter(tmp_path / "a.mcap") as log, pytest.raises(LogError) as caught:
        log.attach_file("controller.json", missing, "application/json")
    assert str(caught.value) == f"cannot attach {missing}: No such file or directory"


def test_the_controller_hash_is_sha256_of_the_file_bytes(tmp_path: Path) -> None:
    """'controller.sha256' of the metadata is what sha256sum prints for the artifact."""
    path = tmp_path / "abc"
    path.write_bytes(b"abc")
    assert mcaplog.sha256_file(path) == (
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad")


def test_poll_uses_the_time_it_is_given(tmp_path: Path) -> None:
    log = LogWriter(tmp_path / "p.mcap", flush_interval_s=1.0, clock=lambda: 0)
    log.write(mcaplog.TOPIC_CYCLE, 0, _cycle(0))
    assert not log.poll(now_ns=999_999_999) and log.chunks_closed == 0
    assert log.poll(now_ns=1_000_000_000) and log.chunks_closed == 1
    log.close()
