"""`eps-rt demo`: simulator and service on an in-process virtual bus, every manoeuvre."""

from __future__ import annotations

import argparse
import sys

DESCRIPTION = """\
Run the simulated EPS (nonlinear four-mass plant with friction, sensor noise) and the
torque-control service on an in-process python-can virtual bus, in lockstep, through every
requirement manoeuvre (step_1nm, sine_0.2hz, sine_1hz, sine_3hz, frequency_response,
steer_step_20deg, rack_force_500n, sine_steering_0.5hz_80kph). Writes one MCAP log
(demo.mcap, Foxglove opens it) and a report (report.md with PNG plots, the same as
'eps-rt report demo.mcap') into a new folder, and prints the requirement table. Exit status
0 whenever the session ran, whatever its figures (to gate on them: 'eps-rt report --check
demo.mcap', 3 for a miss); 1 an error (a bad name, controller or folder: nothing is left
behind); 2 a malformed command line; 130 interrupted (Ctrl-C). The service's settings come
from EPS_RT_CONFIG and EPS_RT_<SECTION>_<KEY> as for 'eps-rt run' (rate, limits, safety,
controller); the reference, logging and real-time settings are the demo's own."""


def _say(text: str) -> None:
    print(f"eps-rt demo: {text}", file=sys.stderr, flush=True)


def _run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from eps_rt.demo import run_demo
    from eps_rt.errors import ConfigError
    from eps_rt.evaluation import all_passed, format_table

    if args.seed < 0:
        raise ConfigError(f"--seed {args.seed}: must be >= 0")
    result = run_demo(Path(args.out) if args.out else None, controller=args.controller,
                      manoeuvres=args.manoeuvre or None, model=args.model, seed=args.seed,
                      frames=args.frames, progress=_say)
    print(format_table(result.figures, style="plain"))
    verdict = "every target met" if all_passed(result.figures) else "TARGETS MISSED (see FAIL)"
    print(f"\n{verdict}; {result.session.cycles} cycles in {result.wall_time_s:.1f} s")
    print(f"log:    {result.log_path}")
    print(f"report: {result.report_path}")
    print(f"folder: {result.folder}")
    return 0


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    from eps_rt.cli import path_arg

    parser = subparsers.add_parser(
        "demo", help="simulator + service in one process through every manoeuvre",
        description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", metavar="DIR", type=path_arg,
                        help="output folder (default: a new eps-rt-demo-DATE-TIME here)")
    parser.add_argument("--controller", metavar="NAME|PATH",
                        help="controller artifact (default: service.controller of the "
                             "config, as for eps-rt run: the one controllers/artifacts/DEFAULT "
                             "names unless EPS_RT_CONFIG or the environment says otherwise)")
    parser.add_argument("--manoeuvre", action="append", metavar="NAME",
                        help="run only this manoeuvre (repeatable; default: all)")
    parser.add_argument("--model", choices=("nonlinear", "detailed", "linear"),
                        default="nonlinear", help="simulator plant model (nonlinear)")
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise seed (0)")
    parser.add_argument("--frames", action="store_true",
                        help="also log every CAN frame (/can/rx, /can/tx; slower)")
    parser.set_defaults(func=_run)
