"""Every console script answers --help and turns bad input into a one-line error."""

import subprocess
import sys

import pytest

from bench_sim.cli import SUBCOMMANDS as SIM_COMMANDS
from controllers.cli import SUBCOMMANDS as DESIGN_COMMANDS
from eps_rt.cli import SUBCOMMANDS as RT_COMMANDS

CASES = ([("eps_rt.cli", c) for c in RT_COMMANDS]
         + [("bench_sim.cli", c) for c in SIM_COMMANDS]
         + [("controllers.cli", c) for c in DESIGN_COMMANDS])


@pytest.mark.parametrize(("module", "command"), CASES)
def test_every_subcommand_has_help(module: str, command: str) -> None:
    out = subprocess.run([sys.executable, "-m", module, command, "--help"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "usage:" in out.stdout
    assert command in out.stdout


@pytest.mark.parametrize("module", ["eps_rt.cli", "bench_sim.cli", "controllers.cli"])
def test_unknown_subcommand_is_rejected(module: str) -> None:
    out = subprocess.run([sys.executable, "-m", module, "no-such-command"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "invalid choice" in out.stderr
    assert "Traceback" not in out.stderr
