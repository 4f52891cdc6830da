"""`eps-rt hil` (placeholder until implemented)."""

import argparse

from eps_rt.errors import EpsRtError


def _not_yet(args: argparse.Namespace) -> int:
    raise EpsRtError("'eps-rt hil' is not implemented yet")


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("hil", help="(not implemented yet)")
    parser.set_defaults(func=_not_yet)
