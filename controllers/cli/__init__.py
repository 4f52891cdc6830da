"""Command line of the design toolchain: ``eps-design SUBCOMMAND``."""

from __future__ import annotations

import sys

from eps_rt.cli import build_parser, run_main

SUBCOMMANDS = ("build", "compare")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser("eps-design", "Synthesise, reduce, discretise and compare controllers.",
                          "controllers.cli", SUBCOMMANDS)
    return run_main(parser, argv)


if __name__ == "__main__":
    sys.exit(main())
