"""SIGTERM during ``eps-rt hil``'s probe stops it as Ctrl-C does, and leaves no handler behind.

Before, only HilRunner.run handled SIGTERM: one during the probe (systemctl stop, a bench
script's timeout) ended the process by the signal's default action (-15), and the log the
probe had started stayed behind, though a run that never started leaves no log.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from eps_rt.cli import main as eps_rt_main

# the real probe on a real virtual bus, SIGTERM delivered as it begins (no clock raced)
_SCRIPT = """
import os, signal, sys
import eps_rt.hil
from eps_rt.cli import main

probe = eps_rt.hil.HilRunner.probe

def probe_terminated(self, listen_s=0.5):
    os.kill(os.getpid(), getattr(signal, os.environ["HIL_TEST_SIGNAL"]))
    return probe(self, listen_s)

eps_rt.hil.HilRunner.probe = probe_terminated
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP"])
def test_sigterm_in_the_probe_is_the_interruption_and_leaves_no_log(tmp_path: Path,
                                                                    name: str) -> None:
    # SIGHUP (a closed terminal or ssh session) too: its default action left the log behind
    log = tmp_path / "hil.mcap"
    out = subprocess.run([sys.executable, "-c", _SCRIPT, "hil", "step_1nm", "-i", "virtual",
                          "-c", f"hil-term-{uuid.uuid4().hex}", "--probe", "0.2",
                          "--log", str(log)], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "HIL_TEST_SIGNAL": name})
    assert out.returncode == 130, (out.returncode, out.stderr)
    assert out.stderr.strip().splitlines()[-1] == "interrupted"
    assert "Traceback" not in out.stderr
    assert not log.exists()


def test_the_sigterm_handler_is_restored_after_the_command(tmp_path: Path) -> None:
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGHUP)}
    code = eps_rt_main(["hil", "step_1nm", "-i", "virtual", "-c",
                        f"hil-term-{uuid.uuid4().hex}", "--probe", "0.05",
                        "--log", str(tmp_path / "hil.mcap")])
    assert code == 1                       # nothing on the bus
    assert {sig: signal.getsignal(sig) for sig in before} == before
