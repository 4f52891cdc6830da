"""Boot the qemu VM of deploy/vm/ and run the ``socketcan`` tests on its real vcan0.

Skipped when qemu or a Debian kernel is missing, unless ``EPS_RT_REQUIRE_VM=1`` (set by
.ci/run), which turns a VM that cannot run into a failure.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.vm, pytest.mark.slow]

REPO = Path(__file__).resolve().parent.parent
RUNNER = REPO / "deploy" / "vm" / "run_socketcan_tests.py"
EXIT_VM_FAILED = 75            # the runner's: the VM could not run (never a pytest status)
VM_TIMEOUT_S = 900
"""The emulated guest is slow, and slower still on a loaded host: about 2-4 min here."""
SOCKETCAN_TESTS = (
    "test_python_can_frames_reach_candump",
    "test_echoes_own_frames_tells_what_vcan0_hands_back[False]",
    "test_echoes_own_frames_tells_what_vcan0_hands_back[True]",
    "test_capture_has_valid_e2e_and_advancing_counters",
    "test_commands_stay_within_the_torque_limit_and_the_loop_closes",
    "test_injected_bad_frames_are_rejected_and_counted_without_stopping",
    "test_interface_down_brings_the_service_to_safe_stop",
    "test_bench_closes_the_loop_on_vcan0",
)
"""Every test of test_socketcan.py, by its pytest id: each must pass in the VM."""


def _vm_missing() -> str | None:
    if os.environ.get("EPS_RT_IN_VM"):
        return "already inside the VM"
    if shutil.which("qemu-system-x86_64") is None:
        return "qemu-system-x86_64 not installed"
    if not list(Path("/boot").glob("vmlinuz-*")):
        return "no Debian kernel in /boot (linux-image-amd64)"
    if shutil.which("mkinitramfs") is None:
        return "mkinitramfs not installed (initramfs-tools)"
    return None


@pytest.mark.timeout(VM_TIMEOUT_S + 120)     # the runner's own limit, then its subprocess's
def test_socketcan_suite_passes_inside_the_vm(tmp_path: Path) -> None:
    reason = _vm_missing()
    if reason and os.environ.get("EPS_RT_IN_VM"):
        pytest.skip(reason)
    if reason:
        if os.environ.get("EPS_RT_REQUIRE_VM") == "1":
            pytest.fail(f"EPS_RT_REQUIRE_VM=1 but the VM cannot run: {reason}")
        pytest.skip(reason)
    console = tmp_path / "console.log"
    out = subprocess.run([sys.executable, str(RUNNER), "--timeout", str(VM_TIMEOUT_S),
                          "--console-log", str(console)],
                         capture_output=True, text=True, timeout=VM_TIMEOUT_S + 60)
    report = f"stdout:\n{out.stdout}\nstderr:\n{out.stderr}"
    if out.returncode == EXIT_VM_FAILED and os.environ.get("EPS_RT_REQUIRE_VM") != "1":
        pytest.skip(f"the VM could not run here: {out.stderr.strip()[-300:]}")
    assert out.returncode == 0, report
    summary = re.search(r"(\d+) passed", out.stdout)
    assert summary is not None and int(summary.group(1)) >= 1, report
    assert not re.search(r"\d+ (failed|error)", out.stdout), report
    # every socketcan test ran for real on vcan0, none skipped for a missing interface
    assert "SKIPPED" not in out.stdout, report
    # each test of the session on vcan0 ran and passed (a run that collected only some of
    # them must not pass)
    for name in SOCKETCAN_TESTS:
        assert f"PASSED tests/test_socketcan.py::{name}" in out.stdout, (name, report)
