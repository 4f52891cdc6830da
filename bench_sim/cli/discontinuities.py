"""`eps-sim discontinuities`: steering-torque discontinuities of the detailed model (paper 3.2)."""

from __future__ import annotations

import argparse
import datetime as dt
import math
import sys
from pathlib import Path

from eps_rt.errors import ConfigError

SAMPLE_PERIOD_S = 1e-3
"""Sampling of the study (``bench_sim.analysis.simulate_detailed``'s default period)."""


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from error
    if not (value > 0.0 and math.isfinite(value)):   # inf: an endless run or a NaN report
        raise argparse.ArgumentTypeError(f"must be > 0 and finite, got {text}")
    return value


def _run(args: argparse.Namespace) -> int:
    from bench_sim.analysis import Excitation, stderr_progress, write_discontinuity_report
    from bench_sim.params import load_params

    p = load_params(args.params)
    nyquist_hz = 0.5 / SAMPLE_PERIOD_S
    if not args.frequency_hz < nyquist_hz:
        raise ConfigError(f"--frequency-hz {args.frequency_hz:g}: must be below {nyquist_hz:g} "
                          f"Hz, the Nyquist frequency of the study's "
                          f"{SAMPLE_PERIOD_S * 1e3:g} ms sampling")
    if args.duration_s * args.frequency_hz < 2.0:
        raise ConfigError(f"--duration-s {args.duration_s:g} at --frequency-hz "
                          f"{args.frequency_hz:g} is under two periods; the first is settling")
    out = Path(args.out) if args.out else Path(
        f"discontinuities-{dt.datetime.now().strftime('%Y%m%d-%H%M%S')}")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out '{out}' exists and is not a directory")
    exc = Excitation(args.amplitude_nm, args.frequency_hz, args.duration_s)
    try:
        write_discontinuity_report(p, out, exc, stderr_progress)
    except OSError as error:
        raise ConfigError(f"cannot write the report into '{out}': {error.strerror}") from error
    print((out / "summary.md").read_text())
    print(f"wrote {out}/summary.md, effects_time.png, effects_hysteresis.png, "
          f"backlash_sweep.png", file=sys.stderr)
    return 0


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "discontinuities", help="detailed-model study: which nonlinear effect changes the "
                                "steering torque how much (PNG plots + summary)",
        description="Paper section 3.2: a motor-torque sine on the detailed model with one "
                    "nonlinear effect on at a time (friction, backlash, rack torsion, ball-nut "
                    "bearing, belt), and the backlash swept from 50 % to 250 % of nominal. "
                    "Writes effects_time.png, effects_hysteresis.png, backlash_sweep.png and "
                    "summary.md.")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="output folder (default: a new ./discontinuities-YYYYmmdd-HHMMSS)")
    parser.add_argument("--params", metavar="FILE", default=None,
                        help="parameter set TOML (default: bench_sim/data/eps_default.toml)")
    parser.add_argument("--amplitude-nm", type=_positive, default=0.5,
                        help="motor torque amplitude [Nm] (default 0.5)")
    parser.add_argument("--frequency-hz", type=_positive, default=0.5,
                        help="excitation frequency [Hz] (default 0.5)")
    parser.add_argument("--duration-s", type=_positive, default=4.0,
                        help="simulated time per run [s] (default 4)")
    parser.set_defaults(func=_run)
