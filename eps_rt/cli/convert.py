"""`eps-rt convert` (placeholder until implemented)."""

import argparse

from eps_rt.errors import EpsRtError


def _not_yet(args: argparse.Namespace) -> int:
    raise EpsRtError("'eps-rt convert' is not implemented yet")


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("convert", help="(not implemented yet)")
    parser.set_defaults(func=_not_yet)
