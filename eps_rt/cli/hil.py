"""`eps-rt hil SCENARIO`: run a manoeuvre against the bus, log it, evaluate the requirements."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Any

EXIT_MISSED = 3
"""Exit status when the run was valid but a target was missed (1: an error, 2: usage)."""
EXIT_INVALID = 4
"""Exit status when the run was made but is invalid (every note of
`eps_rt.hileval.HilSeries`: the service not active, a stall, log records dropped, ...): a
bench script retries it, where an error (1) needs the set-up fixed."""

DESCRIPTION = """\
Act as the bench supervisor: send the manoeuvre's steering-torque reference as
EPS_TorqueReference (1 kHz by default) to a service running with '--reference can', record
every frame on the bus to an MCAP log, and evaluate the requirements (the paper's Table 2, or
--goals) from that log with the same code as the design toolchain and 'eps-rt report'. The
ECU is whatever is on the bus: hardware, or the simulator (eps-sim run; for the disturbance
manoeuvres start it with the matching scenario, e.g. --scenario steer_step_20deg, whose clock
starts on the first reference frame). Before the reference manoeuvres the runner holds
their initial reference for --settle s, so the loop settles from the service's activation
before t = 0. Exit status 0: every target met; 3: a target missed;
4: the run is invalid (service not active or silent, a stall of the bus or the runner,
records the log writer dropped, a disturbance manoeuvre whose steering-angle step the bench
did not perform); 1: the run could not be made (nothing on the bus, a bad value); 2: a
malformed command line; 130: interrupted (SIGINT, SIGTERM or SIGHUP: the reference withdrawn,
the log holds the run so far)."""


def _say(text: str) -> None:
    try:
        print(f"eps-rt hil: {text}", file=sys.stderr, flush=True)
    except OSError:     # the terminal is gone (SIGHUP): the run and its log go on regardless
        pass


def _run(args: argparse.Namespace) -> int:
    import math
    import time
    from pathlib import Path

    from eps_rt.errors import ConfigError
    from eps_rt.hil import settle_time
    from eps_rt.manoeuvres import get_manoeuvre
    from eps_rt.rt import check_fifo_spin, rt_cpu, spin_us_argument

    m = get_manoeuvre(args.scenario)
    if not (math.isfinite(args.probe) and args.probe > 0):
        raise ConfigError(f"--probe {args.probe}: must be > 0 s (and finite)")
    if not 100.0 <= args.reference_rate <= 10_000.0:
        raise ConfigError(f"--reference-rate {args.reference_rate:g} Hz: must be within "
                          f"100 Hz..10 kHz (a reference period of 0.1..10 ms)")
    settle_s = settle_time(m.name, args.settle)          # refused before the bus opens
    args.spin_us = spin_us_argument(args.spin_us, 1.0 / args.reference_rate)
    cpu = rt_cpu(args)
    if args.rt:
        check_fifo_spin(args.spin_us, 1.0 / args.reference_rate, "reference period")
    log_path = Path(args.log or f"hil-{m.name}-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    settings = {"manoeuvre": m.name, "reference_rate_hz": args.reference_rate,
                "settle_s": settle_s,
                "requirements": "goals" if args.goals else "table2"}
    # SIGTERM before the runner's own handlers are up (the log writer's start, the probe)
    # stops the command as Ctrl-C does there: the bus shut, the log closed and, with no run
    # made, removed, exit 130 as the help says; its default action ended the process (-15)
    # and left the probe's log behind
    # (SIGHUP, a closed terminal or ssh session, likewise)
    main = threading.current_thread() is threading.main_thread()
    previous = ({sig: signal.signal(sig, _terminated) for sig in (signal.SIGTERM, signal.SIGHUP)}
                if main else {})
    try:
        return _run_on_bus(args, m, log_path, settings, settle_s, cpu)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)


def _terminated(signum: int, frame: object) -> None:
    from eps_rt.hil import Terminated

    raise Terminated(signal.Signals(signum).name)


def _run_on_bus(args: argparse.Namespace, m: Any, log_path: Any, settings: dict[str, Any],
                settle_s: float, cpu: Any) -> int:
    from eps_rt.canbus import describe_bus, open_bus
    from eps_rt.errors import EpsRtError
    from eps_rt.evaluation import GOALS, TABLE2, all_passed, format_table
    from eps_rt.hil import HilRunner, open_hil_log
    from eps_rt.hileval import drops_note, evaluate_log, settle_text
    from eps_rt.rt import enter_realtime

    bus = open_bus(args)
    try:
        log = open_hil_log(log_path, m.name, settings)
    except BaseException:
        bus.shutdown()
        raise
    rt = None
    ran = False         # a probe that finds no ECU leaves no log: no run was made
    try:
        runner = HilRunner(bus, m.name, log=log, reference_period_s=1.0 / args.reference_rate,
                           spin_us=args.spin_us, settle_s=settle_s)
        counts = runner.probe(args.probe)
        ran = True
        if 0x1A0 not in counts:
            _say("warning: no EPS_ControllerStatus heard: is the service running?")
        _say(f"{m.name}: {m.description} ({m.duration_s:g} s"
             + (f", after {settle_s:g} s of settling at its initial reference" if settle_s
                else "") + f") on {describe_bus(bus, args)}")
        if args.rt:
            rt = enter_realtime(args.spin_us, cpu, _say)
        try:
            result = runner.run(progress=_say)
        except KeyboardInterrupt:       # SIGINT or SIGTERM: the log is closed below, complete
            _say(f"interrupted: the log {log_path} holds the run up to here "
                 f"(`eps-rt report {log_path}`)")
            raise
    finally:
        if rt is not None:
            rt.restore()
        bus.shutdown()
        code = log.close()
        drops = log.drops               # after close: a dead writer's lost records count
        if not ran:
            log_path.unlink(missing_ok=True)
    if code != 0:
        raise EpsRtError(f"log writer exited with {code}: {log.error_output().strip()}")
    _say(f"sent {result.reference_frames} reference frames, received "
         f"{result.frames_received} frames, {result.overruns} missed periods; log {log_path}")
    figures, series = evaluate_log(log_path, m.name, requirements=GOALS if args.goals
                                   else TABLE2)
    if drops and not series.log_drops:   # the log's own count is missing: a dead writer's
        series.notes.append(drops_note(drops))
    # an invalid run's figures are shown, but a pass beside 'invalid run:' read as a result
    print(format_table(figures, style="plain", judged=not series.notes))
    if settled := settle_text(series):
        print(settled)
    for note in series.notes:
        print(f"invalid run: {note}")
    if series.rejected_torque_frames:
        print(f"{series.rejected_torque_frames} EPS_TorqueSensor frames rejected by the codec")
    print(f"log: {log_path}")
    if series.notes:
        return EXIT_INVALID
    return 0 if all_passed(figures) else EXIT_MISSED


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    import can.cli

    from eps_rt.cli import path_arg
    from eps_rt.manoeuvres import MANOEUVRES
    from eps_rt.rt import add_rt_arguments

    parser = subparsers.add_parser(
        "hil", help="run a manoeuvre against whatever is on the bus and evaluate it",
        description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenario", metavar="SCENARIO", choices=list(MANOEUVRES),
                        help="manoeuvre: " + ", ".join(MANOEUVRES))
    parser.add_argument("--log", metavar="FILE.mcap", type=path_arg,
                        help="MCAP log (default hil-SCENARIO-DATE-TIME.mcap here)")
    parser.add_argument("--reference-rate", type=float, default=1000.0, metavar="HZ",
                        help="EPS_TorqueReference rate [Hz], 100..10000 (1000)")
    parser.add_argument("--goals", action="store_true",
                        help="evaluate against the tighter goals instead of Table 2")
    parser.add_argument("--settle", type=float, default=None, metavar="S",
                        help="reference manoeuvres: hold the initial reference this long "
                             "before t = 0 so the loop settles from the service's activation "
                             "[s] (default 1.0 for step_1nm, the sines and frequency_response; "
                             "the disturbance manoeuvres take none: the ECU's scenario clock "
                             "starts at the first valid reference)")
    parser.add_argument("--probe", type=float, default=0.5, metavar="S",
                        help="listen this long for the ECU before starting [s] (0.5)")
    parser.add_argument("--spin-us", type=int, default=None, metavar="US",
                        help="busy-wait before each reference deadline [us] (-1, the default: "
                             "45 %% of the reference period, at most 450: "
                             "eps_rt.rt.default_spin_us)")
    add_rt_arguments(parser, "while the manoeuvre runs")
    can.cli.add_bus_arguments(parser)
    parser.set_defaults(func=_run)
