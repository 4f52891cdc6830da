"""Tests on a real SocketCAN vcan0 (inside the VM of deploy/vm/, or on a bench PC)."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import can
import pytest

pytestmark = pytest.mark.socketcan

CHANNEL = "vcan0"


def _have_vcan0() -> bool:
    return Path(f"/sys/class/net/{CHANNEL}").exists()


@pytest.fixture(autouse=True)
def _need_vcan0() -> None:
    if not _have_vcan0():
        pytest.skip(f"no {CHANNEL} here (run deploy/vm/run_socketcan_tests.py)")


def test_python_can_frames_reach_candump(tmp_path: Path) -> None:
    if shutil.which("candump") is None:
        pytest.skip("candump not installed (apt-get install can-utils)")
    log = tmp_path / "dump.log"
    with open(log, "w") as out:
        dump = subprocess.Popen(["candump", "-L", CHANNEL], stdout=out)
    try:
        with can.Bus(interface="socketcan", channel=CHANNEL, receive_own_messages=False) as tx, \
                can.Bus(interface="socketcan", channel=CHANNEL) as rx:
            time.sleep(0.5)
            sent = [can.Message(arbitration_id=0x123, data=bytes([i, 0xAA, 0x55]),
                                is_extended_id=False) for i in range(5)]
            for message in sent:
                tx.send(message)
            got = [rx.recv(timeout=2.0) for _ in sent]
            time.sleep(0.5)
    finally:
        dump.terminate()
        dump.wait(timeout=5)
    assert [m.data for m in got if m is not None] == [m.data for m in sent]
    assert all(m.arbitration_id == 0x123 for m in got)
    lines = log.read_text().split()
    frames = [w for w in lines if w.startswith("123#")]
    assert frames == [f"123#{i:02X}AA55" for i in range(5)]
