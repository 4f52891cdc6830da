"""Every console script answers --help and turns bad input into a one-line error."""

import os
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


# Ctrl-C while a console script is still starting: the subcommands' modules (and python-can,
# numpy with them) are being imported for the parser. The real SIGINT is sent to the process
# itself at the moment the last subcommand's module is imported, so the test is deterministic.
CTRL_C_DURING_START = """
import importlib, os, signal, sys
import {package} as cli
import eps_rt.cli as base
real = importlib.import_module
def import_module(name, *args):
    if name.endswith(".{last}"):
        os.kill(os.getpid(), signal.SIGINT)
    return real(name, *args)
base.importlib.import_module = import_module
sys.exit(cli.main(["{last}", "--help"]))
"""


@pytest.mark.parametrize(("module", "commands"), [("eps_rt.cli", RT_COMMANDS),
                                                  ("bench_sim.cli", SIM_COMMANDS),
                                                  ("controllers.cli", DESIGN_COMMANDS)])
def test_ctrl_c_while_the_command_starts_is_interrupted_not_a_traceback(
        module: str, commands: tuple[str, ...]) -> None:
    # before: the KeyboardInterrupt came out of build_parser as a traceback (exit 1)
    code = CTRL_C_DURING_START.format(package=module, last=commands[-1])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.stderr == "interrupted\n"
    assert out.returncode == 130
    assert out.stdout == ""


@pytest.mark.parametrize(("command", "words"), [
    ("run", ["Exit status 0 when the loop ran and stopped", "1 an error before the loop",
             "or a --summary-json the stopped run could not write",
             "130 SIGINT during the start-up",
             # every other default was in its help; --progress's 10 s was not
             "print a status line every S seconds (10; 0: never)"]),
    ("demo", ["Exit status 0 whenever the session ran", "report --check demo.mcap",
              "1 an error"]),
    ("convert", ["Exit status 0 converted", "1 an error", "2 a malformed command line"]),
    ("report", ["a truncated file that is not a converted recording of bus frames only, "
                "which is 4"]),
])
def test_help_states_the_exit_status(command: str, words: list[str]) -> None:
    """A CI pipeline reads the exit status from --help: run, demo and convert said none
    (README had them), and report's --help said an incomplete log (5) was 'a truncated file
    but a converted recording of bus frames only', the opposite of what it does (4)."""
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", command, "--help"],
                         capture_output=True, text=True, timeout=60,
                         env={**os.environ, "COLUMNS": "2000"})
    assert out.returncode == 0, out.stderr
    text = " ".join(out.stdout.split())
    for word in words:
        assert word in text, (command, word)
