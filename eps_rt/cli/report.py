"""`eps-rt report`: requirement figures, timing statistics, timeline and plots of a log."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _report(args: argparse.Namespace) -> int:
    from eps_rt.errors import ConfigError
    from eps_rt.report import print_progress, report_log

    if args.t_start is not None and args.scenario is None:
        raise ConfigError("--t-start is the start of the --scenario manoeuvre; give --scenario "
                          "too (without it the manoeuvres are found in the log)")
    if args.scenario is not None:
        from eps_rt.manoeuvres import get_manoeuvre

        get_manoeuvre(args.scenario)  # a misspelt name: refused now, not after reading the log
    log = Path(args.log)
    out = Path(args.out) if args.out else log.with_name(log.stem + "_report")
    path, data = report_log(log, out, scenario=args.scenario, t_start_s=args.t_start,
                            csv_dir=args.csv, progress=print_progress)
    print(path, file=sys.stdout)
    if not args.check:
        return 0
    from eps_rt.reportcheck import check

    verdict = check(data)
    print(verdict.line, file=sys.stdout)
    return verdict.exit_status


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    from eps_rt.cli import path_arg

    parser = subparsers.add_parser(
        "report", help="requirement metrics, timing statistics and plots of a log",
        description="Write a markdown report with PNG plots of an eps-rt MCAP log: the "
                    "paper's Table 2 and the disturbance figures of every manoeuvre found in "
                    "the log (from its manoeuvre events or metadata, or --scenario), lateness "
                    "and compute time p50/p99/p99.9/max [us], E2E error counts, the state and "
                    "fault timeline. A truncated log is read up to its last complete chunk "
                    "and the report says how much was recovered. A manoeuvre whose window "
                    "lost cycle records to the logger (gaps in the cycle numbers: a full "
                    "ring) is incomplete: its figures are shown, not judged. Exit status 0 "
                    "(with --check: every judged Table 2 target met), 1 an error "
                    "(unreadable log, bad value), 2 a malformed command line; with --check "
                    "also 3 a judged target missed, 4 nothing judged (no complete manoeuvre "
                    "with a Table 2 target), 5 an incomplete log (a manoeuvre with Table 2 "
                    "targets cut short, interrupted, or with cycle records dropped in its "
                    "window, or a truncated file that is not a converted recording of bus "
                    "frames only, which is 4; and no judged target missed).")
    parser.add_argument("log", type=path_arg, help="eps-rt MCAP log (.mcap)")
    parser.add_argument("--out", metavar="DIR", type=path_arg,
                        help="folder for report.md and the plots (default: LOG_report/)")
    parser.add_argument("--scenario", metavar="NAME",
                        help="evaluate the log as this manoeuvre (e.g. step_1nm, sine_1hz, "
                             "frequency_response) instead of detecting them")
    parser.add_argument("--t-start", type=float, metavar="S",
                        help="with --scenario: manoeuvre start [s since service start] "
                             "(default: the first ACTIVE cycle)")
    parser.add_argument("--csv", metavar="DIR", type=path_arg,
                        help="also export every topic as CSV into DIR")
    parser.add_argument("--check", action="store_true",
                        help="gate on the requirements: after the report print one 'check:' "
                             "line and exit 3 when a judged Table 2 target is missed; else 5 "
                             "(incomplete log) when a manoeuvre with Table 2 targets is not "
                             "judged because its record is incomplete: cut short or "
                             "interrupted, or cycle records the logger dropped in its window "
                             "(its peak may be in the hole), also when that leaves nothing "
                             "judged, or when the file is truncated (its writer did not "
                             "finish: the session may have run more than it holds; not a "
                             "converted recording of bus frames only, 4); else 4 when nothing "
                             "could be judged (no manoeuvre with "
                             "a Table 2 target found, one not evaluated or, in a HIL log, an "
                             "invalid run), 0 when every judged target is met. Records "
                             "dropped outside those windows are counted at the end of the "
                             "line and do not change the status")
    parser.set_defaults(func=_report)
