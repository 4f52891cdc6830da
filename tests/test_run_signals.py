"""`eps-rt run` stopped by a signal during its start-up, before the loop's own handlers.

The start is held deterministically: ``--log`` names a FIFO, so the log writer blocks in
opening its file and the service waits for the writer's "ready". (The loop's SIGINT and
SIGTERM, ramp and exit 0, are tests/test_run_cli.py's.)
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def _held_writer(proc: subprocess.Popen, timeout_s: float = 60.0) -> int:
    """The pid of ``proc``'s log writer once it is blocked opening the FIFO."""
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()[1]
        for pid in children.read_text().split():
            with contextlib.suppress(OSError):
                if Path(f"/proc/{pid}/wchan").read_text().strip() == "wait_for_partner":
                    return int(pid)
        time.sleep(0.05)
    raise AssertionError("the log writer never blocked on the FIFO")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_during_the_start_up_is_interrupted_and_leaves_no_writer(
        tmp_path: Path, sig: int) -> None:
    """Before: SIGTERM here killed the service (-15) and left its writer behind, blocked,
    reparented to init; SIGINT ended it (130) and left the writer behind too. Now SIGTERM,
    a stop asked for (systemctl stop), exits 0 (130 would mark the unit failed), SIGINT
    130, and neither leaves a writer."""
    fifo = tmp_path / "held.mcap"
    os.mkfifo(fifo)
    proc = subprocess.Popen([sys.executable, "-m", "eps_rt.cli", "run", "-i", "virtual",
                             "-c", "start-up", "--no-rt", "--log", str(fifo)],
                            stderr=subprocess.PIPE, text=True)
    writer = None
    try:
        writer = _held_writer(proc)
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=60)
        if sig == signal.SIGTERM:                        # a stop asked for: clean, exit 0
            assert proc.returncode == 0, stderr
            assert stderr.strip().splitlines()[-1] == ("stopped by SIGTERM during the "
                                                       "start-up: nothing was sent")
        else:
            assert proc.returncode == 130, stderr
            assert stderr.strip().splitlines()[-1] == "interrupted"
        assert "Traceback" not in stderr
        assert not Path(f"/proc/{writer}").exists()      # killed and reaped by the service
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if writer is not None and Path(f"/proc/{writer}").exists():
            with contextlib.suppress(OSError):
                os.kill(writer, signal.SIGKILL)      # the old code's orphan
