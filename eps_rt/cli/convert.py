"""`eps-rt convert`: logs of other CAN tools (.asc, .blf, .csv, candump .log) into MCAP."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _convert(args: argparse.Namespace) -> int:
    from eps_rt.convert import convert_log, print_progress
    from eps_rt.errors import ConfigError

    source = Path(args.log)
    output = Path(args.output) if args.output else source.with_suffix(".mcap")
    if output.resolve() == source.resolve():
        output = source.with_name(source.name + ".mcap")
    if not args.output and output.exists() and source.is_file():
        # session.blf beside the service's own session.mcap: the default name would replace
        # the service log; an explicit -o is the user's choice
        raise ConfigError(f"{output} exists already (the default output name for {source}): "
                          f"give -o FILE.mcap, or -o {output} to replace it")
    topic = "/can/tx" if args.tx else "/can/rx"
    result = convert_log(source, output, topic=topic, progress=print_progress)
    print(result.summary_line(), file=sys.stdout)
    return 0


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    from eps_rt.cli import path_arg

    parser = subparsers.add_parser(
        "convert", help="convert a foreign CAN log (.asc .blf .csv .log .trc) into MCAP",
        description="Convert a CAN log of another tool into an eps-rt MCAP log: every frame "
                    "goes onto /can/rx with its original timestamp [s]. Reads python-can's "
                    "formats by suffix: Vector .asc and .blf, python-can .csv, candump -l "
                    ".log, PEAK .trc (also .gz compressed). Timestamps that go backwards are "
                    "refused, not reordered. Exit status 0 converted (the summary line says "
                    "what the reader passed over, or that a .blf is truncated); 1 an error (a "
                    "missing, unreadable or frameless log, backwards timestamps, a default "
                    "output that exists, an output that cannot be written: no output is "
                    "left); 2 a malformed "
                    "command line.")
    parser.add_argument("log", type=path_arg, help="input log file")
    parser.add_argument("-o", "--output", metavar="FILE.mcap", type=path_arg,
                        help="output MCAP file (default: the input name with .mcap, which "
                             "must not exist yet; -o replaces an existing file)")
    parser.add_argument("--tx", action="store_true",
                        help="write the frames to /can/tx instead of /can/rx")
    parser.set_defaults(func=_convert)
