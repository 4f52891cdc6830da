"""eps-rt convert: python-can's log formats and candump logs into eps-rt MCAP logs."""

from __future__ import annotations

import gzip
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from eps_rt.convert import convert_log
from eps_rt.errors import LogError
from eps_rt.logread import read_log


def _frames() -> list[can.Message]:
    out = []
    for k in range(30):
        extended = k % 5 == 4
        out.append(can.Message(timestamp=1_700_000_000.0 + k * 0.0125,
                               arbitration_id=0x1ABCDE0 + k if extended else 0xA0 + k % 3,
                               is_extended_id=extended, data=bytes(range(k % 9)),
                               channel=0))
    return out


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".csv", ".log"])
def test_python_can_formats_convert_frame_for_frame(tmp_path: Path, suffix: str) -> None:
    frames = _frames()
    source = tmp_path / f"session{suffix}"
    with can.Logger(str(source)) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    result = convert_log(source, tmp_path / "out.mcap")
    assert result.frames == len(frames)
    log = read_log(result.output)
    assert log.info["source_format"] == suffix
    rx = log.table("/can/rx")
    assert rx["id"].tolist() == [m.arbitration_id for m in frames]
    assert rx["extended"].tolist() == [m.is_extended_id for m in frames]
    assert rx["data"].tolist() == [bytes(m.data).hex() for m in frames]
    assert rx["dlc"].tolist() == [m.dlc for m in frames]
    # .asc stores times relative to its start; spacing is kept by every format (to 1 us)
    spacing = np.diff(rx["timestamp"])
    assert np.allclose(spacing, 0.0125, atol=1e-6)
    assert np.array_equal(np.diff(rx.log_time_ns) > 0, np.ones(len(frames) - 1, bool))


def test_candump_log_lines(tmp_path: Path) -> None:
    source = tmp_path / "candump-2026-12-13.log"
    source.write_text("(1765620000.000100) vcan0 0A0#0102030405060708\n"
                      "(1765620000.001100) vcan0 1ABCDEF0#DEADBEEF\n"
                      "(1765620000.002100) vcan0 0A1#R\n")
    result = convert_log(source, tmp_path / "dump.mcap")
    rx = read_log(result.output).table("/can/rx")
    assert rx["id"].tolist() == [0xA0, 0x1ABCDEF0, 0xA1]
    assert rx["extended"].tolist() == [False, True, False]
    assert rx["remote_frame"].tolist() == [False, False, True]
    assert rx["data"].tolist() == ["0102030405060708", "deadbeef", ""]
    assert rx["timestamp"][1] == pytest.approx(1765620000.0011, abs=1e-6)
    assert result.duration_s == pytest.approx(0.002, abs=1e-6)


def test_bad_inputs_are_one_line_errors(tmp_path: Path) -> None:
    bad = tmp_path / "broken.log"
    bad.write_text("this is not a candump log\n")
    with pytest.raises(LogError, match=r"not a readable \.log log after 0 frames"):
        convert_log(bad, tmp_path / "x.mcap")
    assert not (tmp_path / "x.mcap").exists()
    text = tmp_path / "notes.txt"
    text.write_text("x")
    with pytest.raises(LogError, match=r"unknown log format '\.txt'"):
        convert_log(text, tmp_path / "y.mcap")
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "convert", str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith(f"error: {bad}: not a readable .log log after 0 frames (")


def _backward_frames() -> list[can.Message]:
    """Four frames; the third is 1 ms earlier than the second (a merged or edited file)."""
    times_s = [1_765_620_000.0001, 1_765_620_000.0021, 1_765_620_000.0011, 1_765_620_000.0031]
    return [can.Message(timestamp=t, arbitration_id=0xA0 + k, is_extended_id=False,
                        data=bytes([k]), channel=0) for k, t in enumerate(times_s)]


@pytest.mark.parametrize("suffix", [".blf", ".csv", ".log"])
def test_backward_timestamps_are_refused_not_reordered(tmp_path: Path, suffix: str) -> None:
    source = tmp_path / f"merged{suffix}"
    with can.Logger(str(source)) as writer:
        for msg in _backward_frames():
            writer.on_message_received(msg)
    output = tmp_path / "out.mcap"
    with pytest.raises(LogError) as info:
        convert_log(source, output)
    assert str(info.value) == (f"{source}: timestamps go backwards: frame 2 at "
                               f"1765620000.001100 s is earlier than frame 1 at "
                               f"1765620000.002100 s (frames counted from 0; frames are not "
                               f"reordered)")
    assert not output.exists()


def test_asc_backward_times_and_relative_times(tmp_path: Path) -> None:
    header = ("date Sun Dec 13 10:00:00.000 am 2026\nbase hex  timestamps {kind}\n"
              "internal events logged\nBegin Triggerblock Sun Dec 13 10:00:00.000 am 2026\n")
    lines = ("   0.010000 1  0A0             Rx   d 1 01\n"
             "   0.005000 1  0A1             Rx   d 1 02\nEnd TriggerBlock\n")
    source = tmp_path / "trace.asc"
    source.write_text(header.format(kind="absolute") + lines)
    with pytest.raises(LogError, match=r"frame 1 at 0.005000 s is earlier than frame 0 at "
                                       r"0.010000 s"):
        convert_log(source, tmp_path / "a.mcap")
    # with 'relative' each time is relative to the previous event: 0.010 then 0.015 s, but
    # python-can's reader would give 0.010 then 0.005 s
    source.write_text(header.format(kind="relative") + lines)
    with pytest.raises(LogError, match=r"'timestamps relative' .* is not supported"):
        convert_log(source, tmp_path / "r.mcap")
    assert not (tmp_path / "a.mcap").exists() and not (tmp_path / "r.mcap").exists()


def test_equal_timestamps_are_kept_in_file_order(tmp_path: Path) -> None:
    source = tmp_path / "burst.log"
    source.write_text("(1765620000.000100) vcan0 0A1#01\n(1765620000.000100) vcan0 0A0#02\n"
                      "(1765620000.000100) vcan0 0A2#03\n")
    rx = read_log(convert_log(source, tmp_path / "burst.mcap").output).table("/can/rx")
    assert rx["id"].tolist() == [0xA1, 0xA0, 0xA2]


# -- lines python-can's readers pass over are counted as skipped ------------------------------

_ASC_HEADER = ("date Sun Dec 13 10:00:00.000 am 2026\nbase hex  timestamps absolute\n"
               "internal events logged\n// version 13.0.0\n"
               "Begin Triggerblock Sun Dec 13 10:00:00.000 am 2026\n"
               "   0.000000 Start of measurement\n")


@pytest.mark.parametrize("name", ["vector.asc", "vector.asc.gz"])
def test_asc_lines_the_reader_passes_over_are_counted(tmp_path: Path, name: str) -> None:
    """Four frames (one an error frame); a statistics line, a chip status line, a J1939
    line and two garbage lines are events the .asc reader passes over: 5 skipped. The
    header, comments, trigger block and start of measurement are the file's structure."""
    body = ("   0.001000 1  0A0             Rx   d 2 01 02\n"
            "   0.001500 1  Statistic: D 1 R 0 XD 0 XR 0 E 0 O 0 B 0.10%\n"
            "   0.002000 CAN 1 Status:chip status error active\n"
            "   0.003000 1  0A1             Rx   d 1 03\n"
            "this line is garbage\n"
            "   0.004000 1  ErrorFrame\n"
            "// a comment in the body\n"
            "\n"
            "   0.005000 1  1ABCDEF0x       Rx   d 1 04\n"
            "   0.006000 1  J1939TP FEE3p 6 0 0 - Rx d 23 A0 0F A6 60 3B D1 B3\n"
            "so is this one\n"
            "End TriggerBlock\n")
    source = tmp_path / name
    text = _ASC_HEADER + body
    if name.endswith(".gz"):
        with gzip.open(source, "wt") as file:
            file.write(text)
    else:
        source.write_text(text)
    result = convert_log(source, tmp_path / "out.mcap")
    assert (result.frames, result.error_frames, result.skipped) == (4, 1, 5)
    rx = read_log(result.output).table("/can/rx")
    assert rx["id"].tolist()[:2] == [0xA0, 0xA1] and rx["id"].tolist()[3] == 0x1ABCDEF0
    assert result.summary_line() == (f"{result.output}: 4 frames on /can/rx (1 error "
                                     f"frames), 0.004 s; 5 lines skipped by the .asc reader")


def test_asc_frame_right_after_a_short_header_is_counted_as_skipped(tmp_path: Path) -> None:
    """python-can reads the header up to its first line that is no header line, and drops
    that line: without 'internal events logged' (or a trigger block) that is a frame."""
    source = tmp_path / "short_header.asc"
    source.write_text("date Sun Dec 13 10:00:00.000 am 2026\nbase hex  timestamps absolute\n"
                      "   0.001000 1  0A0             Rx   d 1 01\n"
                      "   0.002000 1  0A1             Rx   d 1 02\n"
                      "   0.003000 1  0A2             Rx   d 1 03\n")
    result = convert_log(source, tmp_path / "out.mcap")
    assert read_log(result.output).table("/can/rx")["id"].tolist() == [0xA1, 0xA2]
    assert result.skipped == 1


def _write_python_can(path: Path, frames: list[can.Message]) -> None:
    with can.Logger(str(path)) as writer:
        for msg in frames:
            writer.on_message_received(msg)


def test_csv_first_line_is_skipped_only_when_it_is_a_row(tmp_path: Path) -> None:
    """The .csv reader skips the first line unread as its header: with python-can's header
    nothing is lost; a file without one loses its first frame, and that is 1 skipped."""
    frames = _frames()[:10]
    with_header = tmp_path / "python_can.csv"
    _write_python_can(with_header, frames)
    result = convert_log(with_header, tmp_path / "a.mcap")
    assert (result.frames, result.skipped) == (10, 0)
    rows = with_header.read_text().splitlines()
    headerless = tmp_path / "headerless.csv"
    headerless.write_text("\n".join(rows[1:]) + "\n")
    result = convert_log(headerless, tmp_path / "b.mcap")
    assert (result.frames, result.skipped) == (9, 1)
    assert read_log(result.output).table("/can/rx")["id"].tolist() == [
        m.arbitration_id for m in frames[1:]]
    # any other line the .csv reader does not understand is an error, not a skip
    garbage = tmp_path / "garbage.csv"
    garbage.write_text("\n".join([*rows[:4], "not,a,row", *rows[4:]]) + "\n")
    with pytest.raises(LogError, match=r"not a readable \.csv log after 3 frames"):
        convert_log(garbage, tmp_path / "c.mcap")


def test_candump_lines_are_frames_or_errors(tmp_path: Path) -> None:
    """The candump reader skips only empty lines: empty lines are no skipped frames, and a
    line it does not understand is an error naming how far it got."""
    lines = ["(1765620000.000100) vcan0 0A0#01", "", "(1765620000.001100) vcan0 0A1#02",
             "   ", "(1765620000.002100) vcan0 0A2#03"]
    source = tmp_path / "candump.log"
    source.write_text("\n".join(lines) + "\n\n")
    result = convert_log(source, tmp_path / "a.mcap")
    assert (result.frames, result.skipped) == (3, 0)
    assert result.summary_line().endswith("; 0 lines skipped by the .log reader")
    source.write_text("\n".join([*lines, "# recorded on bench 3", lines[0]]) + "\n")
    with pytest.raises(LogError, match=r"not a readable \.log log after 3 frames"):
        convert_log(source, tmp_path / "b.mcap")


def test_trc_lines_the_reader_passes_over_are_counted(tmp_path: Path) -> None:
    """A PEAK .trc 2.1 (python-can's writer) with an error-frame line, a status line and a
    short line added: the reader passes over all three (types other than data frames, too
    few columns); comment lines (';') are the file's structure."""
    source = tmp_path / "peak.trc"
    _write_python_can(source, _frames()[:6])
    lines = source.read_text().splitlines()
    lines[-3:-3] = ["      90        22.000 ER  1     00A0 Rx -  2    00 01",
                    "; a comment",
                    "      91        23.000 ST  1     00A0 Rx -  2    00 01",
                    "garbage"]
    source.write_text("\n".join(lines) + "\n")
    result = convert_log(source, tmp_path / "out.mcap")
    assert (result.frames, result.skipped) == (6, 3)
    assert result.summary_line().endswith("; 3 lines skipped by the .trc reader")
    only_garbage = tmp_path / "garbage.trc"
    only_garbage.write_text(";$FILEVERSION=1.1\n;$STARTTIME=45244.9\nno frame here\n")
    with pytest.raises(LogError, match=r"no CAN frames in it"):
        convert_log(only_garbage, tmp_path / "g.mcap")


def test_blf_objects_of_other_types_are_counted(tmp_path: Path) -> None:
    """Two objects of types the .blf reader ignores (an application text, a global marker)
    among 5 frames: 2 objects skipped, from the header's object count. A header that counts
    no objects (a recording that was killed) leaves the number unknown, and says so."""
    from can.io.blf import BLFWriter

    source = tmp_path / "vector.blf"
    writer = BLFWriter(str(source))
    frames = _frames()[:5]
    for k, msg in enumerate(frames):
        writer.on_message_received(msg)
        if k in (1, 3):
            # APP_TEXT (65) and GLOBAL_MARKER (96): objects python-can does not read
            writer._add_object(65 if k == 1 else 96, bytes(48), msg.timestamp)
    writer.stop()
    result = convert_log(source, tmp_path / "a.mcap")
    assert (result.frames, result.skipped) == (5, 2)
    assert result.summary_line().endswith("; 2 objects skipped by the .blf reader")
    data = bytearray(source.read_bytes())
    data[32:36] = bytes(4)     # the header's object count: after signature, size, 8 version
    #                            bytes, file size and uncompressed size (4 + 4 + 8 + 8 + 8)
    killed = tmp_path / "killed.blf"
    killed.write_bytes(bytes(data))
    result = convert_log(killed, tmp_path / "b.mcap")
    assert (result.frames, result.skipped) == (5, None)
    assert result.summary_line().endswith("; skipped objects not known")


@pytest.mark.parametrize("stamp", ["nan", "1e400"])
def test_a_timestamp_that_is_no_time_is_refused_and_leaves_no_output(tmp_path: Path,
                                                                     stamp: str) -> None:
    source = tmp_path / "bad.log"
    source.write_text(f"(1765620000.000100) vcan0 0A0#01\n({stamp}) vcan0 0A1#02\n")
    output = tmp_path / "bad.mcap"
    with pytest.raises(LogError) as info:
        convert_log(source, output)
    value = float(stamp)
    assert str(info.value) == f"{source}: frame 1: timestamp {value!r} is not a finite time"
    assert not output.exists()


def test_asc_classic_frames_on_a_can_fd_channel_stay_classic(tmp_path: Path) -> None:
    """A Vector tool logs every frame of a CAN FD channel as a ``CANFD`` line; EDL (bit 12 of
    its Flags) tells a CAN FD frame from a classic one. python-can's reader makes them all FD,
    and the parser refuses a CAN FD frame of a classic DBC message: the sensor frames below
    (classic, EDL clear, with and without a symbolic name) must stay classic and be valid in
    the report, the one FD frame (EDL set) stays FD."""
    from eps_rt.codec import Packer
    from eps_rt.convert import read_foreign_frames
    from eps_rt.report import analyse

    packer = Packer()
    lines = ["date Mon Dec 14 01:00:00.000 am 2026", "base hex  timestamps absolute",
             "internal events logged", "// version 13.0.0",
             "Begin TriggerBlock Mon Dec 14 01:00:00.000 am 2026",
             "   0.000000 Start of measurement"]
    for k in range(20):
        fid, data = packer.pack_data("EPS_TorqueSensor", {"TorsionBarTorque": 0.01 * k,
                                                          "TorqueSensorStatus": 0})
        name = "EPS_TorqueSensor  " if k % 2 else ""
        lines.append(f"   {0.001 * (k + 1):.6f} CANFD   1 Rx        {fid:x}  {name}0 0 4  4 "
                     f"{data.hex(' ')}   102000  68   0 0 0 0 0 0")
    lines.append("   0.030000 CANFD   1 Rx        123  Other  1 0 8  8 01 02 03 04 05 06 07 08"
                 "   52000  70   3000 0 0 0 0 0")
    lines.append("End TriggerBlock")
    source = tmp_path / "fd_channel.asc"
    source.write_text("\n".join(lines) + "\n")
    frames = list(read_foreign_frames(source))
    assert [m.is_fd for m in frames] == [False] * 20 + [True]
    assert frames[-1].bitrate_switch and not frames[0].bitrate_switch
    out = tmp_path / "fd_channel.mcap"
    convert_log(source, out)
    health = analyse(read_log(out)).e2e["EPS_TorqueSensor"]
    assert (health["frames"], health["valid"], health["format_errors"]) == (20, 20, 0)


def test_a_cut_blf_says_it_is_truncated_not_that_objects_were_skipped(tmp_path: Path) -> None:
    """A finished .blf cut in half (a copy that broke off): python-can's reader stops where
    the file ends without a word, and the header's object count (all 400) made the lost
    frames read '... objects skipped by the .blf reader'. The header's file size tells: the
    summary says the file is truncated and where; the whole file still counts 0 skipped."""
    from can.io.blf import BLFWriter

    source = tmp_path / "session.blf"
    writer = BLFWriter(str(source), max_container_size=1024)
    for k in range(400):
        writer.on_message_received(can.Message(timestamp=1_700_000_000.0 + k * 0.001,
                                               arbitration_id=0xA0, is_extended_id=False,
                                               data=bytes([k % 256, 0, 0, 0]), channel=0))
    writer.stop()
    whole = convert_log(source, tmp_path / "whole.mcap")
    assert (whole.frames, whole.skipped) == (400, 0)
    size = source.stat().st_size
    cut = tmp_path / "cut.blf"
    cut.write_bytes(source.read_bytes()[:size // 2])
    result = convert_log(cut, tmp_path / "cut.mcap")
    assert 0 < result.frames < 400
    assert result.summary_line().endswith(
        f"; the file is truncated ({size // 2} of the {size} bytes its header gives): the "
        f"objects after byte {size // 2} are lost")
    assert "skipped by" not in result.summary_line()
    assert (result.skipped, result.truncated) == (None, (size // 2, size))
    assert whole.truncated is None


def test_a_csv_frame_of_more_than_8_bytes_is_can_fd(tmp_path: Path) -> None:
    """python-can's .csv has no FD column, so its reader returns a CAN FD frame of 12 bytes
    as a classic one: convert wrote it so, and 'replay --to-bus' of the .csv or of the
    converted log refused it ('12 data bytes, more than a classic CAN frame carries'). No
    classic frame carries more than 8 bytes: it is read as CAN FD; 8 bytes stay classic."""
    from eps_rt.cli import main
    from eps_rt.playback import load_frames

    source = tmp_path / "fd.csv"
    with can.Logger(str(source)) as writer:
        for k, size in enumerate((8, 12, 64)):
            writer.on_message_received(can.Message(
                timestamp=1_700_000_000.0 + k * 0.001, arbitration_id=0x124,
                is_extended_id=False, is_fd=size > 8, data=bytes(range(size))))
    output = tmp_path / "fd.mcap"
    result = convert_log(source, output)
    assert result.frames == 3
    table = read_log(output, ["/can/rx"]).table("/can/rx")
    assert list(table["fd"]) == [False, True, True]
    assert list(table["dlc"]) == [8, 12, 64]
    for path in (source, output):
        assert [m.is_fd for m in load_frames(path)] == [False, True, True]
        assert main(["replay", str(path), "--to-bus", "-i", "virtual", "-c", "qa-fd-csv",
                     "--speed", "0", "--no-rt"]) == 0


def test_candump_times_are_the_mcap_log_times_in_ns(tmp_path: Path) -> None:
    """Each frame's MCAP log time is its candump timestamp in ns (to the 1 us of the
    line), read back with mcap's own reader."""
    from mcap.reader import make_reader

    source = tmp_path / "candump.log"
    source.write_text("(1765620000.000100) vcan0 0A0#01\n"
                      "(1765620000.001100) vcan0 0A1#02\n"
                      "(1765620002.500000) vcan0 0A2#03\n")
    convert_log(source, tmp_path / "dump.mcap")
    with open(tmp_path / "dump.mcap", "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages()]
    expected = [1_765_620_000_000_100_000, 1_765_620_000_001_100_000, 1_765_620_002_500_000_000]
    assert len(times) == 3
    assert all(abs(t - e) < 1000 for t, e in zip(times, expected, strict=True)), times
