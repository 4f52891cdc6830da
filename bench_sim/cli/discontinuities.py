"""`eps-sim discontinuities` (placeholder until implemented)."""

import argparse

from eps_rt.errors import EpsRtError


def _not_yet(args: argparse.Namespace) -> int:
    raise EpsRtError("'eps-sim discontinuities' is not implemented yet")


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("discontinuities", help="(not implemented yet)")
    parser.set_defaults(func=_not_yet)
