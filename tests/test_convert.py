"""eps-rt convert: python-can's log formats and candump logs into eps-rt MCAP logs."""

from __future__ import annotations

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
