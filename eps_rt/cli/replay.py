"""`eps-rt replay`: offline re-execution of a log, open-loop comparison, or frames to a bus."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

MIN_SPEED = 1e-3
"""Slowest --to-bus time scale: a second of log takes at most 1000 s."""


EXIT_EXACT, EXIT_DIFFERS, EXIT_INCOMPLETE = 0, 3, 4
"""Exit status of a re-execution: every logged cycle reproduced; a difference (or a log whose
attached controller is not the one it names), also one that the log's other executor
behaviour explains (the commands still differ; the output says why in one line);
reproduced up to records the logger dropped, the cycles after them unchecked. 1 is an error
(unreadable log, bad value); 2 a malformed command line."""


def exit_code(result: Any) -> int:
    """The exit status of a re-execution's :class:`~eps_rt.replay.ReplayResult`."""
    if not result.exact:
        return EXIT_DIFFERS
    return EXIT_EXACT if result.complete else EXIT_INCOMPLETE


def _progress_cycles(done: int, total: int) -> None:
    print(f"  {done} of {total} cycles", file=sys.stderr, flush=True)


def _progress_read(done: int, total: int) -> None:
    print(f"  read {done / 1e6:.0f} of {total / 1e6:.0f} MB", file=sys.stderr, flush=True)


def _progress_play(played_s: float, total_s: float, sent: int) -> None:
    print(f"  {played_s:.0f} of {total_s:.0f} s, {sent} frames", file=sys.stderr, flush=True)


def _to_bus(args: argparse.Namespace) -> int:
    from eps_rt.canbus import check_network_isolation, open_bus, resolved_bus_config
    from eps_rt.errors import ConfigError
    from eps_rt.playback import load_frames, parse_id_filter, play

    if args.controller or args.out:
        raise ConfigError("--controller and --out compare controllers offline; they do not go "
                          "with --to-bus, which sends the logged frames as they are")
    filters = [parse_id_filter(text) for text in args.filter or []]
    speed = 1.0 if args.speed is None else args.speed
    if not (speed >= 0.0 and math.isfinite(speed)):   # inf: "must be >= 0" said nothing
        raise ConfigError(f"--speed {speed:g}: must be a finite number >= 0 (0: back to back)")
    if 0.0 < speed < MIN_SPEED:  # 1e-300 would wait for ever between two frames
        raise ConfigError(f"--speed {speed:g}: must be 0 (back to back) or >= {MIN_SPEED:g}")
    if args.frames is not None and Path(args.log).suffix.lower() != ".mcap":
        # load_frames ignores it there: '--frames tx' of a .asc played its one stream as is
        raise ConfigError(f"--frames chooses the topics of an MCAP log; {args.log} is a "
                          f"python-can log, one stream of frames, played as it is")
    check_network_isolation(resolved_bus_config(args).get("interface"))
    frames = load_frames(args.log, args.frames or "rx", progress=_progress_read)
    print(f"{len(frames)} frames from {args.log}", file=sys.stderr, flush=True)
    if filters and not any(f.matches(m.arbitration_id) for m in frames for f in filters):
        # a mistyped ID sent nothing and exited 0 ('sent 0 frames ... (2004 filtered out)')
        ids = sorted({m.arbitration_id for m in frames})
        shown = ", ".join(f"{i:03x}" for i in ids[:12]) + (", ..." if len(ids) > 12 else "")
        raise ConfigError(f"--filter {' '.join(args.filter)} matches none of the "
                          f"{len(frames)} frames (their IDs: {shown})")
    with open_bus(args) as bus:
        result = play(bus, frames, speed=speed, filters=filters, restamp=args.restamp,
                      progress=_progress_play, realtime=not args.no_rt)
    for setting, reason in result.rt_refused.items():
        print(f"warning: real-time setting {setting} refused: {reason}", file=sys.stderr)
    print(result.describe())
    return 0


def _reexecute(args: argparse.Namespace) -> int:
    from eps_rt.artifact import load_artifact
    from eps_rt.errors import ArtifactError, ConfigError
    from eps_rt.export import check_output_folder
    from eps_rt.logread import read_log
    from eps_rt.replay import REPLAY_FIELDS, log_config, reexecute, write_comparison

    bus_only = [flag for flag, given in (
        ("--frames", args.frames is not None), ("--speed", args.speed is not None),
        ("--filter", bool(args.filter)), ("--restamp", args.restamp), ("--no-rt", args.no_rt),
        *((flag, getattr(args, dest, None) not in (None, False)) for dest, flag in (
            ("interface", "-i/--interface"), ("channel", "-c/--channel"),
            ("bitrate", "-b/--bitrate"), ("fd", "--fd"), ("data_bitrate", "--data-bitrate"),
            ("timing", "--timing"), ("bus_kwargs", "--bus-kwargs")))) if given]
    if bus_only:
        raise ConfigError(f"{', '.join(bus_only)} only with --to-bus (without it, replay "
                          f"re-executes the log offline)")
    if args.out and not args.controller:
        raise ConfigError("--out names the folder of a --controller comparison; without "
                          "--controller replay writes nothing")
    out = None
    if args.controller:  # a misspelt name or a broken file: refused before reading the log
        named = load_artifact(args.controller)
        log_path = Path(args.log)
        out = Path(args.out) if args.out else log_path.with_name(
            f"{log_path.stem}_vs_{named.name}")
        # and a folder that cannot be made: refused before the re-execution, not after it
        check_output_folder(out, "comparison folder")
    print(f"  reading {args.log}", file=sys.stderr, flush=True)
    log = read_log(args.log, ["/eps/cycle", "/eps/event"], fields={"/eps/cycle": REPLAY_FIELDS},
                   progress=_progress_read)
    if not log.recovery.complete:
        print(f"warning: {log.recovery.describe()}", file=sys.stderr)
    # the other controller must run at the logged loop rate, as the service would refuse it
    other = None
    if args.controller:
        rate_hz = log_config(log).rate_hz
        try:
            other = load_artifact(args.controller, expected_dt_s=1.0 / rate_hz)
        except ArtifactError as error:
            if "loop period" not in str(error):
                raise
            # 'the loop period' alone read as this machine's or the artifact's own
            raise ArtifactError(f"{error}: {args.log} was recorded at {rate_hz:g} Hz, and "
                                f"the comparison runs on its logged cycles") from None
    result = reexecute(log, other, progress=_progress_cycles)
    if other is None:
        print(result.describe())
        return exit_code(result)
    assert out is not None
    path = write_comparison(log, result, out)
    d = result.command_nm - result.logged_command_nm
    k = int(abs(d).argmax()) if d.size else 0
    print(f"open loop (the plant never saw these commands): {other.name} on the inputs logged "
          f"with {log.info.get('controller.name', '?')}, {result.cycles} cycles; "
          f"max |difference| {abs(d[k]) if d.size else 0.0:.4f} Nm at cycle {k}, "
          f"RMS {float((d**2).mean() ** 0.5) if d.size else 0.0:.4f} Nm")
    if not result.complete:
        why = (f"{result.missing_records} cycle records missing after it (dropped by the "
               f"logger)" if result.missing_records else
               "the next record's cycle number does not increase (a log out of order or "
               "edited, no record dropped)")
        print(f"warning: compared up to cycle {result.gap_at_cycle} only: {why}",
              file=sys.stderr)
    print(path)
    return 0


def _replay(args: argparse.Namespace) -> int:
    if args.to_bus:
        return _to_bus(args)
    return _reexecute(args)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    import can.cli

    from eps_rt.cli import path_arg

    parser = subparsers.add_parser(
        "replay", help="re-execute a logged session offline, or put its frames on a bus",
        description="Re-execute a log offline: the logged inputs of every cycle go through the "
                    "service's own control core with the controller attached to the log; the "
                    "commands must reproduce the logged ones bit for bit (exit 0), otherwise "
                    "the first differing cycle is shown (exit 3); records the logger dropped "
                    "end the re-execution there (exit 4: reproduced as far as it went, the "
                    "rest unchecked). A log recorded by another executor behaviour (metadata "
                    "executor.behaviour; absent in logs from before it was logged) gets one "
                    "line saying so beside the difference, and whether that explains it (a "
                    "difference from the first activation on for behaviours 1-4, the bumpless "
                    "start; only in a stop ramp whose cycles ran after missed deadlines for "
                    "5); it still exits 3, since the commands differ. --controller OTHER "
                    "computes "
                    "what another controller would have commanded on the same inputs (open "
                    "loop) and writes a comparison. --to-bus sends the logged frames on a CAN "
                    "bus with their original timing instead (also .asc/.blf/.csv/.log files).")
    parser.add_argument("log", type=path_arg,
                        help="eps-rt MCAP log (or, with --to-bus, a python-can log)")
    parser.add_argument("--controller", metavar="NAME|PATH", type=path_arg,
                        help="open-loop comparison with this artifact instead of re-execution")
    parser.add_argument("--out", metavar="DIR", type=path_arg,
                        help="with --controller: folder of the comparison "
                             "(default: LOG_vs_NAME/)")
    bus = parser.add_argument_group("to a bus")
    bus.add_argument("--to-bus", action="store_true",
                     help="send the logged frames on a CAN bus with their original timing")
    bus.add_argument("--frames", choices=("rx", "tx", "both"),
                     help="which logged frames: /can/rx (default), /can/tx or both merged")
    bus.add_argument("--speed", type=float, metavar="FACTOR",
                     help="time scale, 0.001 or more: 2 plays twice as fast; 0 sends back to "
                          "back (default 1)")
    bus.add_argument("--filter", action="append", metavar="ID[:MASK]",
                     help="send only frames with (id & MASK) == (ID & MASK), hex; repeatable")
    bus.add_argument("--restamp", action="store_true",
                     help="re-encode DBC frames with fresh AliveCounters and CRCs "
                          "(default: exactly as logged)")
    bus.add_argument("--no-rt", action="store_true",
                     help="send from an ordinary thread (default: SCHED_FIFO priority 40, "
                          "below eps-rt run's loop, and mlockall where the OS allows, which "
                          "keeps frames within tens of microseconds of their instants on a "
                          "loaded PC)")
    can.cli.add_bus_arguments(parser, group_title="bus (python-can)")
    parser.set_defaults(func=_replay)
