"""`eps-rt run`: the torque-control service on a CAN bus until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any

FLAGS: dict[str, str] = {
    "controller": "service.controller", "rate": "service.rate_hz",
    "reference": "service.reference", "log": "service.log", "duration": "service.duration_s",
    "sync": "service.sync", "torque_limit": "limits.torque_limit_nm",
    "rate_limit": "limits.rate_limit_nm_per_s", "ramp_time": "safety.ramp_time_s",
    "recovery": "safety.recovery", "priority": "rt.priority", "cpu": "rt.cpu",
    "spin_us": "rt.spin_us",
}
"""Flag dest -> config key (every other key: ``--set SECTION.KEY=VALUE``)."""
BUS_FLAGS = {"interface": "-i/--interface", "channel": "-c/--channel",
             "bitrate": "-b/--bitrate", "fd": "--fd"}
"""The ``[bus]`` keys of the config file and python-can's flags that set them."""


def _given(args: argparse.Namespace) -> dict[str, Any]:
    from eps_rt.config import BUS_ENV, KEYS
    from eps_rt.errors import ConfigError

    given: dict[str, Any] = {key: getattr(args, dest) for dest, key in FLAGS.items()}
    if not args.sync:
        given["service.sync"] = None
    # the flag that set each key, so a --set of the same key is a conflict, not a silent
    # override ('--rate 500 --set service.rate_hz=2000' ran at 2000 Hz; '--no-rt --set
    # rt.sched_fifo=true' under SCHED_FIFO)
    set_by = {key: "--" + dest.replace("_", "-") for dest, key in FLAGS.items()
              if given[key] is not None}
    if args.no_rt and args.rt_required:  # nothing would be applied, so nothing refused
        raise ConfigError("--rt-required with --no-rt: --no-rt turns every real-time setting "
                          "off, so none could be refused and the run would have none of them; "
                          "give one of the two")
    ignored = [flag for flag, value in (("--cpu", args.cpu), ("--priority", args.priority))
               if value is not None]
    if args.no_rt and ignored:  # --no-rt would drop them without a word
        raise ConfigError(f"{' and '.join(ignored)} with --no-rt: --no-rt turns pinning and "
                          f"SCHED_FIFO off, so {' and '.join(ignored)} would be ignored; give "
                          f"one of the two")
    if args.no_rt:
        off = {"rt.sched_fifo": False, "rt.cpu": -2, "rt.mlockall": False,
               "rt.timer_slack_ns": 0, "rt.gc_freeze": False}
        given.update(off)
        set_by.update(dict.fromkeys(off, "--no-rt"))
    if args.rt_required:
        given["rt.required"] = ["all"]
        set_by["rt.required"] = "--rt-required"
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--set {item!r}: write SECTION.KEY=VALUE")
        if key.strip() in set_by:
            raise ConfigError(f"--set {key.strip()}: {set_by[key.strip()]} sets it too; give "
                              f"one of the two")
        if key.strip() in {f"bus.{k}" for k in BUS_FLAGS}:
            raise ConfigError(f"--set {key.strip()}: the bus is python-can's: give "
                              f"{BUS_FLAGS[key.strip()[4:]]} (or [bus] in the config file, "
                              f"or {BUS_ENV[key.strip()[4:]]})")
        if key.strip() not in KEYS:
            raise ConfigError(f"--set: unknown config key {key.strip()!r}")
        given[key.strip()] = value
        set_by[key.strip()] = f"an earlier --set {key.strip()}"
    return given


def _run(args: argparse.Namespace) -> int:
    import math
    import signal
    import time

    from eps_rt.artifact import designed_limits, load_artifact
    from eps_rt.canbus import (
        check_network_isolation,
        describe_bus,
        open_bus,
        resolved_bus_config,
    )
    from eps_rt.cli import check_output_file
    from eps_rt.config import load_config, take_designed_limits
    from eps_rt.core import build_core
    from eps_rt.errors import ConfigError
    from eps_rt.references import parse_reference
    from eps_rt.rt import loop_cpu
    from eps_rt.service import Reporter, Service, open_log

    # SIGTERM before the loop's own handlers (a stop during the start-up: systemctl stop, a
    # bench script's timeout) unwinds the start as SIGINT does, the log writer stopped and
    # its file finished, and exits 0 (a stop asked for; systemd counts 130 as a failure):
    # eps_rt.cli.main set that handler (stop_start_of) before the parser's imports
    bus_given = {k: getattr(args, k) for k in ("interface", "channel", "bitrate", "fd")
                 if hasattr(args, k)}
    config = load_config(_given(args), file=args.config, bus_given=bus_given)
    # the controller and the reference are checked before --print-config too, so that a
    # dry run says what the run would refuse (both read files only, no bus)
    artifact = load_artifact(config["service.controller"], expected_dt_s=config.dt_s)
    # the limits it was designed at, where the config leaves them at the defaults
    config, warnings = take_designed_limits(
        config, designed_limits(artifact.design, artifact.source),
        f"{artifact.name} ({artifact.source})")
    for warning in warnings:
        print(f"warning: {warning}", file=sys.stderr)
    reference = parse_reference(config["service.reference"], config.dt_s)
    # the executor's own checks (an integrator the output does not see), before the dry run's
    # answer and before the log file exists
    build_core(config, artifact)
    if args.print_config:
        print(json.dumps({**config.as_dict(), "bus": _bus_to_print(args, config)}, indent=2,
                         sort_keys=True))
        return 0
    if not (math.isfinite(args.progress) and args.progress >= 0):
        raise ConfigError(f"--progress {args.progress}: must be >= 0 s (0: never)")
    if args.summary_json:
        check_output_file(args.summary_json, "--summary-json")
    # a bad interface name, or udp_multicast on the host's network: refused before the log
    check_network_isolation(resolved_bus_config(args, **config.bus).get("interface"))
    reporter = Reporter(quiet=args.quiet)
    stopped_by: list[int] = []
    log = None
    log_path = config["service.log"].replace(
        "{time}", time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()))
    if log_path:
        log = open_log(config, artifact, log_path,
                       avoid_cpu=loop_cpu(config["rt.cpu"]) if config["rt.sched_fifo"] or
                       config["rt.cpu"] != -2 else None)
    try:
        bus = open_bus(args, **config.bus)
        with bus:
            service = Service(config, bus, artifact, reference, log=log, reporter=reporter,
                              progress_s=args.progress)

            def on_signal(signum: int, frame: Any) -> None:
                stopped_by.append(signum)
                service.stop()

            # SIGHUP (the terminal or ssh session of a bench run closed) too: its default
            # action ended the service mid-command, no zero command, the log unfinished
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                signal.signal(sig, on_signal)
            reporter.say(f"eps-rt: running {artifact.name} ({artifact.source}, sha256 "
                         f"{artifact.sha256[:16]}) at {config.rate_hz:g} Hz on "
                         f"{describe_bus(bus, args, **config.bus)}, reference {reference.name}"
                         f", limits {config['limits.torque_limit_nm']:g} Nm and "
                         f"{config['limits.rate_limit_nm_per_s']:g} Nm/s"
                         + (f", log {log_path}" if log else ""))
            summary = service.run()
    finally:
        reporter.close()
        if log is not None:
            code = log.close()
            if code != 0:
                print(f"warning: log writer exited with {code}: {log.error_output().strip()}",
                      file=sys.stderr)
    if log is not None:
        # after close: a writer that died in the run's last second counts its lost records
        summary["log_drops"] = log.drops

    def console(write: Callable[[], None]) -> None:
        """After SIGHUP the terminal is gone: the summary has nowhere to go (--summary-json
        still has it), which is no error of the run."""
        try:
            write()
        except OSError:
            if signal.SIGHUP not in stopped_by:
                raise

    console(lambda: _print_summary(summary, log))
    if args.summary_json:
        summary["lateness_histogram_us"] = service.lateness.histogram()
        summary["compute_histogram_us"] = service.compute.histogram()
        summary["compute_cpu_histogram_us"] = service.compute_cpu.histogram()
        try:
            with open(args.summary_json, "w") as f:
                json.dump(summary, f, indent=1)
        except OSError as error:
            raise ConfigError(f"--summary-json {args.summary_json}: {error.strerror}") from None
        console(lambda: print(f"summary: {args.summary_json}", file=sys.stderr))
    return 0


def _bus_to_print(args: argparse.Namespace, config: Any) -> dict[str, Any]:
    """The bus python-can will open: flags, then CAN_* variables, then ``[bus]`` of the config
    file, then python-can's config file; ``interface`` null where none names one."""
    from eps_rt.canbus import NO_INTERFACE, resolved_bus_config
    from eps_rt.errors import BusError

    try:
        resolved = resolved_bus_config(args, **config.bus)
    except BusError as error:
        if str(error) != NO_INTERFACE:
            raise
        resolved = {"interface": None}
    return {key: resolved.get(key) for key in ("interface", "channel", "bitrate", "fd")
            if key == "interface" or resolved.get(key) is not None}


def phases_line(phases: dict[str, float] | None) -> str:
    """``compute mean per cycle: receive 45.1, ... us`` (`eps_rt.service.PHASES`)."""
    if not phases:
        return "compute mean per cycle: no cycles"
    return "compute mean per cycle: " + ", ".join(
        f"{name} {value:.1f}" for name, value in phases.items()) + " us"


def rt_line(summary: dict[str, Any]) -> str:
    """``real-time: sched_fifo (priority 49), affinity (CPU 1), ...; spin 450 us``: what was
    applied, with the priority and CPU it took, the spin, and what the OS refused."""
    detail = {"sched_fifo": summary.get("rt_priority"), "affinity": summary.get("rt_cpu")}
    label = {"sched_fifo": "priority", "affinity": "CPU"}
    applied = [f"{name} ({label[name]} {detail[name]})" if detail.get(name) is not None
               else name for name in summary["rt_applied"]]
    spin = summary.get("spin_us")
    return ("real-time: " + (", ".join(applied) or "none")
            + (f"; spin {spin} us" if spin is not None else "")
            + "".join(f"; {k} refused" for k in summary["rt_refused"]))


def _print_summary(summary: dict[str, Any], log: Any) -> None:
    late, comp = summary["lateness"], summary["compute"]
    lines = [
        f"cycles {summary['cycles']}, overruns {summary['overruns']}, final state "
        f"{summary['state']}" + (f" ({summary['faults']})" if summary["faults"] else ""),
        f"lateness p50 {late['p50_us']:.0f} us, p99 {late['p99_us']:.0f} us, max "
        f"{late['max_us']:.0f} us; compute p99 {comp['p99_us']:.0f} us (CPU time "
        f"{summary['compute_cpu']['p99_us']:.0f} us)",
        phases_line(summary.get("compute_phases_us")),
        rt_line(summary),
    ]
    for name, health in summary["rx"].items():
        lines.append(f"rx {name}: {health['valid']} valid, {health['rejected']} rejected")
    if "sync_fallbacks" in summary:
        lines.append(f"sync: {summary['sync_fallbacks']} of {summary['cycles']} cycles on the "
                     f"clock (no EPS_TorqueSensor in time), deadline grid moved "
                     f"{summary['sync_grid_moved_us']:+.1f} us onto the ECU's phase")
    if summary.get("own_echoes"):
        lines.append(f"own frames the bus handed back (not logged as rx): "
                     f"{summary['own_echoes']}")
    if log is not None:
        lines.append(f"log: {log.path}, {summary.get('log_drops', 0)} records dropped")
    print("\n".join(lines), file=sys.stderr)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    import can.cli

    from eps_rt.cli import path_arg

    parser = subparsers.add_parser(
        "run", help="run the torque-control service on a CAN bus",
        description="Run the EPS steering-torque control service: a fixed-rate loop on the "
                    "bus given by -i/-c (python-can; CAN_INTERFACE/CAN_CHANNEL and "
                    "python-can's config file work too) until SIGINT/SIGTERM, which ramp the "
                    "command to 0 Nm with ControlActive=0. Config keys: flags, then "
                    "EPS_RT_<SECTION>_<KEY>, then --config FILE.toml, then defaults "
                    "(deploy/eps-rt.example.toml lists them all). Exit status 0 when the "
                    "loop ran and stopped (SIGINT, SIGTERM or --duration, whatever its final "
                    "state: the closing summary names it), also for SIGTERM during the "
                    "start-up (nothing sent); 1 an error before the loop (bad config, "
                    "reference, artifact or bus: nothing sent), or a --summary-json the "
                    "stopped run could not write; 2 a malformed command line; "
                    "130 SIGINT during the start-up.")
    parser.add_argument("--config", metavar="FILE.toml", type=path_arg,
                        help="TOML config file")
    parser.add_argument("--controller", metavar="NAME|PATH",
                        help="controller artifact (default: the one controllers/artifacts/DEFAULT "
                             "names)")
    parser.add_argument("--rate", type=float, metavar="HZ", help="loop rate [Hz] (1000)")
    parser.add_argument("--reference", metavar="SPEC",
                        help="can | step[:A] | sine:F[:A] | chirp[:F0:F1:T[:A]] | manoeuvre | "
                             "FILE.csv (default can)")
    parser.add_argument("--log", metavar="FILE.mcap",
                        help="write an MCAP log ({time} in the name: UTC start time)")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="stop after S seconds; 0, the default, runs until SIGINT/SIGTERM")
    parser.add_argument("--sync", action="store_true",
                        help="tick on EPS_TorqueSensor arrival (clock as fallback)")
    parser.add_argument("--torque-limit", type=float, metavar="NM",
                        help="largest |motor torque command| [Nm] (4)")
    parser.add_argument("--rate-limit", type=float, metavar="NM_PER_S",
                        help="largest |d command/dt| [Nm/s] (1000)")
    parser.add_argument("--ramp-time", type=float, metavar="S",
                        help="stop ramp from the torque limit to 0 [s] (0.1)")
    parser.add_argument("--recovery", choices=("never", "auto"),
                        help="re-arm after a SAFE_STOP once faults cleared (never)")
    parser.add_argument("--no-rt", action="store_true",
                        help="no real-time settings (SCHED_FIFO, affinity, mlockall, ...)")
    parser.add_argument("--rt-required", action="store_true",
                        help="refuse to start if any real-time setting is refused (not with "
                             "--no-rt)")
    parser.add_argument("--priority", type=int, metavar="1-99", help="SCHED_FIFO priority (49)")
    parser.add_argument("--cpu", type=int, metavar="N",
                        help="pin the loop to CPU N (-1: last CPU, -2: no pinning)")
    parser.add_argument("--spin-us", type=int, metavar="US",
                        help="busy-wait before each deadline [us] (-1, the default: 45 %% of "
                             "the period, at most 450: eps_rt.rt.default_spin_us)")
    parser.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                        help="set any config key (repeatable)")
    parser.add_argument("--progress", type=float, default=10.0, metavar="S",
                        help="print a status line every S seconds (10; 0: never)")
    parser.add_argument("--quiet", action="store_true",
                        help="no start, state and progress lines (the closing summary of "
                             "cycles, timing and frames is still printed)")
    parser.add_argument("--summary-json", metavar="FILE", type=path_arg,
                        help="write the run's counters and timing histograms as JSON")
    parser.add_argument("--print-config", action="store_true",
                        help="print the effective config as JSON and exit (0; 1 if the "
                             "run would refuse it: a bad setting, controller or reference)")
    can.cli.add_bus_arguments(parser)
    parser.set_defaults(func=_run)
