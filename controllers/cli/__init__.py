"""Command line of the design toolchain: ``eps-design SUBCOMMAND``."""

from __future__ import annotations

import sys

from eps_rt.cli import cli_main

SUBCOMMANDS = ("build", "compare")


def main(argv: list[str] | None = None) -> int:
    return cli_main("eps-design", "Synthesise, reduce, discretise and compare controllers.",
                    "controllers.cli", SUBCOMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
