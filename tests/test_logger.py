"""Logger: shared-memory rings, the writer process, drops instead of waiting, killed processes."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader

from eps_rt.errors import LogError
from eps_rt.logger import CYCLE_FIELDS, LogClient, Ring


def _messages(path: Path) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out


def _cycle_values(k: int) -> tuple:
    # log_time, cycle, t, lateness, compute, ref, torque, velocity, ages(3), input_faults,
    # rx_rejected, ref_valid, active, state, pad, controller, command, faults, overruns, drops
    return (1_000_000 * k, k, k * 1e-3, 1.5, 20.25, math.sin(k) / 3, 0.1 * k, math.nan,
            0, 1, -1, 0, 0, 1, 1, 1, 0, 0.7 / 3, 1 / 3, 0, 0, 0)


def test_ring_wraps_and_drops_when_full(tmp_path: Path) -> None:
    path = str(tmp_path / "ring")
    producer = Ring(path, CYCLE_FIELDS, 8, create=True)
    consumer = Ring(path, CYCLE_FIELDS, 8, create=False)
    for k in range(6):
        assert producer.push(*_cycle_values(k))
    assert list(consumer.pop_all()["cycle"]) == list(range(6))
    for k in range(6, 20):                      # 8 fit, 6 are dropped
        producer.push(*_cycle_values(k))
    assert producer.drops == 6
    rows = consumer.pop_all()
    assert list(rows["cycle"]) == list(range(6, 14))     # wrapped around the end
    assert rows["torque_ref_nm"][0] == math.sin(6) / 3    # doubles stay bit-exact
    assert consumer.pop_all().size == 0 and producer.written == 14


def test_writer_process_logs_every_topic_exactly(tmp_path: Path) -> None:
    path = tmp_path / "log.mcap"
    artifact = tmp_path / "controller.json"
    artifact.write_text('{"name": "x"}')
    log = LogClient(path, {"config": "{}"}, attachments=[("controller.json", "application/json",
                                                          str(artifact))],
                    extra_topics={"/sim/state": ["t", "torque_nm"]})
    msg = can.Message(arbitration_id=0xA0, data=b"\x12\x34\x00\x00", is_extended_id=False,
                      timestamp=5.25)                      # trailing zero bytes are data too
    err = can.Message(arbitration_id=0x40, is_error_frame=True, dlc=8, data=bytes(8))
    for k in range(300):
        log.frame(1_000_000 * k, msg, tx=False)
        log.cycle(*_cycle_values(k))
    log.frame(400_000_000, err, tx=False)
    log.frame(400_000_001, msg, tx=True)
    log.event(500_000_000, 0.5, 500, "state", "ACTIVE -> SAFE_STOP (SENSOR_TIMEOUT)", "SAFE_STOP")
    log.floats("/sim/state", 600_000_000, [0.6, -0.25])
    assert log.close() == 0
    assert log.drops == 0 and log.written == 300 + 300 + 2 + 1 + 1
    topics = _messages(path)
    assert len(topics["/eps/cycle"]) == 300 and len(topics["/can/rx"]) == 301
    c = topics["/eps/cycle"][7]
    assert c["torque_ref_nm"] == math.sin(7) / 3 and c["motor_torque_cmd_nm"] == 1 / 3
    assert c["rotor_velocity_radps"] is None and c["reference_age_ticks"] is None
    assert c["state"] == "ACTIVE" and c["control_active"] is True
    assert topics["/can/rx"][0]["data"] == "12340000"
    assert topics["/can/rx"][-1]["error_frame"] is True and topics["/can/rx"][-1]["id"] == 0x40
    assert topics["/can/tx"] == [{"timestamp": 5.25, "id": 0xA0, "extended": False, "fd": False,
                                  "brs": False, "error_frame": False, "remote_frame": False,
                                  "dlc": 4, "data": "12340000"}]
    assert topics["/eps/event"][0]["detail"] == "ACTIVE -> SAFE_STOP (SENSOR_TIMEOUT)"
    assert topics["/sim/state"] == [{"t": 0.6, "torque_nm": -0.25}]
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert [a.data for a in reader.iter_attachments()] == [b'{"name": "x"}']
    assert not list(Path("/dev/shm").glob(f"eps-rt-log-{os.getpid()}-*"))


def test_killed_writer_does_not_stop_the_producer(tmp_path: Path) -> None:
    log = LogClient(tmp_path / "k.mcap", ring_cycles=256)
    log.process.send_signal(signal.SIGKILL)
    log.process.wait(timeout=10)
    assert not log.alive()
    pushed = sum(log.cycle(*_cycle_values(k)) for k in range(1000))
    assert pushed == 256 and log.drops == 744          # the ring fills, then drops, no wait
    assert log.close() == -signal.SIGKILL


def test_orphaned_writer_completes_the_file(tmp_path: Path) -> None:
    """The loop's process dies with SIGKILL: the writer drains what reached the ring."""
    path = tmp_path / "orphan.mcap"
    script = textwrap.dedent(f"""
        import os, signal
        from eps_rt.logger import LogClient
        log = LogClient({str(path)!r})
        for k in range(2000):
            log.cycle(k * 1000000, k, k * 1e-3, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0,
                      1, 1, 1, 0, 0.0, 0.0, 0, 0, 0)
        print(log.process.pid, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == -signal.SIGKILL
    writer_pid = int(proc.stdout.split()[0])
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and os.path.exists(f"/proc/{writer_pid}"):
        time.sleep(0.05)
    cycles = _messages(path)["/eps/cycle"]                # make_reader: summary written
    assert [c["cycle"] for c in cycles] == list(range(2000))


def test_writer_that_cannot_create_the_file_fails_before_the_loop(tmp_path: Path) -> None:
    with pytest.raises(LogError, match=r"did not start: .*cannot create log file"):
        LogClient(tmp_path / "no" / "such" / "dir" / "x.mcap")


def test_frame_dtype_round_trips_fd_payloads(tmp_path: Path) -> None:
    log = LogClient(tmp_path / "fd.mcap")
    data = bytes(np.arange(64, dtype=np.uint8))
    log.frame(1, can.Message(arbitration_id=0x1ABCDE, data=data, is_fd=True,
                             bitrate_switch=True, is_extended_id=True), tx=False)
    assert log.close() == 0
    (rx,) = _messages(tmp_path / "fd.mcap")["/can/rx"]
    assert rx["data"] == data.hex() and rx["fd"] and rx["brs"] and rx["extended"]
    assert rx["dlc"] == 64 and rx["id"] == 0x1ABCDE
