"""Command line of the simulator: ``eps-sim SUBCOMMAND`` (one module per subcommand)."""

from __future__ import annotations

import sys

from eps_rt.cli import build_parser, run_main

SUBCOMMANDS = ("run", "modes", "discontinuities")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser("eps-sim", "Simulated EPS ECU and plant-model analyses.",
                          "bench_sim.cli", SUBCOMMANDS)
    return run_main(parser, argv)


if __name__ == "__main__":
    sys.exit(main())
