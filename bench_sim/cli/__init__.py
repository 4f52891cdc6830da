"""Command line of the simulator: ``eps-sim SUBCOMMAND`` (one module per subcommand)."""

from __future__ import annotations

import sys

from eps_rt.cli import cli_main

SUBCOMMANDS = ("run", "modes", "discontinuities")


def main(argv: list[str] | None = None) -> int:
    return cli_main("eps-sim", "Simulated EPS ECU and plant-model analyses.",
                    "bench_sim.cli", SUBCOMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
