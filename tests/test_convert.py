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
