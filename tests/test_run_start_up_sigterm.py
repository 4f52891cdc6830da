"""A SIGTERM in ``eps-rt run``'s first moments ends it as a stop asked for, not as a kill.

Before, the SIGTERM handler of the start-up was set in the run handler, after the parser had
imported numpy and python-can (about 0.3 s here): a ``systemctl stop`` or a script's timeout
in that window killed the process (-15, a failed unit) where half a second later it gave
"stopped by SIGTERM during the start-up: nothing was sent" and exit 0. The signal is sent here
by the process itself at the start of the parser's build, so the test does not race a clock.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

_SELF_TERM = """
import importlib, os, signal, sys
import eps_rt.cli as cli
build = cli.build_parser
def build_after_sigterm(*args):
    os.kill(os.getpid(), signal.SIGTERM)
    return build(*args)
cli.build_parser = build_after_sigterm
prog, module = sys.argv[1:3]
sys.argv = [prog, *sys.argv[3:]]
sys.exit(importlib.import_module(module).main())
"""


def _run(*words: str, prog: str = "eps-rt") -> subprocess.CompletedProcess:
    module = {"eps-rt": "eps_rt.cli", "eps-sim": "bench_sim.cli"}[prog]
    return subprocess.run([sys.executable, "-c", _SELF_TERM, prog, module, *words],
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("words", [("run", "-i", "virtual", "-c", "qa-term", "--no-rt"),
                                   ("--debug", "run", "--print-config")])
def test_sigterm_while_the_parser_is_built_is_a_clean_stop(words: tuple[str, ...]) -> None:
    out = _run(*words)
    assert out.returncode == 0, out
    assert out.stderr.strip() == "stopped by SIGTERM during the start-up: nothing was sent"
    assert out.stdout == ""


def test_other_commands_keep_the_default_action_of_sigterm() -> None:
    # only run has a start-up to unwind; a report killed while starting stays killed
    out = _run("report", "x.mcap")
    assert out.returncode == -15


def test_eps_sim_run_too() -> None:
    """eps-sim run, the ECU of a bench PC's unit, had the same window (-15 before 0.3 s)."""
    out = _run("run", "-i", "virtual", "-c", "qa-term-sim", "--duration", "1", prog="eps-sim")
    assert out.returncode == 0, out
    assert out.stderr.strip() == "stopped by SIGTERM during the start-up: nothing was sent"
    assert _run("modes", prog="eps-sim").returncode == -15
