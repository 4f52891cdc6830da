"""The README's command lines and the figures it quotes from them match the commands of today."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from eps_rt.cli import build_parser

README = Path(__file__).resolve().parents[1] / "README.md"
PROGRAMS = {"eps-rt": ("eps_rt.cli", ("demo", "run", "hil", "replay", "report", "convert",
                                      "bench")),
            "eps-sim": ("bench_sim.cli", ("run", "modes", "discontinuities")),
            "eps-design": ("controllers.cli", ("build", "compare"))}


def _readme_commands() -> list[str]:
    """Every ``eps-rt``/``eps-sim``/``eps-design`` line of the README's ``sh`` blocks, with
    its ``\\`` continuation lines joined and its ``#`` comment removed."""
    commands = []
    for block in re.findall(r"```sh\n(.*?)```", README.read_text(), flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if words and words[0] in PROGRAMS:
                commands.append(" ".join(words))
    return commands


def test_the_readme_shows_every_subcommand() -> None:
    shown = {tuple(c.split()[:2]) for c in _readme_commands()}
    for program, (_, subcommands) in PROGRAMS.items():
        for sub in subcommands:
            assert (program, sub) in shown, f"{program} {sub} is in no README example"


@pytest.mark.parametrize("command", _readme_commands())
def test_every_readme_command_line_parses(command: str) -> None:
    program, *argv = shlex.split(command)
    package, subcommands = PROGRAMS[program]
    parser = build_parser(program, "", package, subcommands)
    args = parser.parse_args(argv)  # an unknown flag or choice exits 2 here
    assert args.command == argv[0]


def test_the_demo_duration_the_readme_quotes_is_the_demos() -> None:
    # the README said 39.5 s; `eps-rt demo` prints "45.6 s simulated in lockstep"
    from eps_rt.demo import Timeline
    from eps_rt.manoeuvres import MANOEUVRES

    quoted = re.findall(r"`sine_steering_0\.5hz_80kph`; ([\d.]+) s simulated",
                        README.read_text())
    assert len(quoted) == 1
    assert float(quoted[0]) == round(Timeline(list(MANOEUVRES)).duration_s, 1)
