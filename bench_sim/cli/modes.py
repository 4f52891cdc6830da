"""`eps-sim modes`: natural frequencies and mode shapes of the linear models (paper 3.1)."""

from __future__ import annotations

import argparse
import json


def _run(args: argparse.Namespace) -> int:
    from bench_sim.analysis import damped_poles, format_mode_tables, mode_tables
    from bench_sim.params import load_params

    p = load_params(args.params)
    if args.json:
        doc = {"params": p.name, "undamped_free": {}, "damped_poles": damped_poles(p)}
        for table in mode_tables(p):
            doc["undamped_free"][table.model] = {
                "coords": table.coords, "freqs_hz": table.freqs_hz.tolist(),
                "shapes": table.shapes.T.tolist(),
                "rack_equivalent": table.rack_equivalent.T.tolist(),
                "kinetic_share": table.kinetic_share.T.tolist()}
        print(json.dumps(doc, indent=2))
    else:
        print(format_mode_tables(p))
    return 0


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "modes", help="natural frequencies [Hz] and mode shapes of the four- and three-mass models",
        description="Undamped natural frequencies [Hz] and mode shapes of the free linear "
                    "four-mass and three-mass oscillators (driver arm and tyre off, paper "
                    "section 3.1), then the damped poles with driver arm, tyre and PT1 motor.")
    parser.add_argument("--params", metavar="FILE", default=None,
                        help="parameter set TOML (default: bench_sim/data/eps_default.toml)")
    parser.add_argument("--json", action="store_true",
                        help="print JSON (shapes listed per mode) instead of the table")
    parser.set_defaults(func=_run)
