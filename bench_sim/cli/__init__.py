"""Command line of the simulator: ``eps-sim SUBCOMMAND`` (one module per subcommand)."""

from __future__ import annotations

import sys

from eps_rt.cli import cli_main, stop_start_of

SUBCOMMANDS = ("run", "modes", "discontinuities")


def main(argv: list[str] | None = None) -> int:
    stop_start_of("run", argv)   # a SIGTERM before run's own handlers: exit 0, not -15
    return cli_main("eps-sim", "Simulated EPS ECU and plant-model analyses.",
                    "bench_sim.cli", SUBCOMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
