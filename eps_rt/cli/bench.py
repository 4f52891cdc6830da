"""`eps-rt bench`: can this PC hold the loop rate? Timing and per-cycle cost, with baselines."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from eps_rt.config import Config

MIN_CYCLES = 100
"""Fewest deadlines a phase may have: a p99 of fewer is no percentile."""

STOP_SIGNALS = ("SIGTERM", "SIGHUP")
"""Signals that stop the bench as Ctrl-C does; it exits 128 + the signal's number (143, 129:
what a shell reports for a process the signal ended)."""


class _Terminated(BaseException):
    """A stop signal during the phases (SIGTERM: ``timeout``, a cancelled CI job, ``kill``;
    SIGHUP: the bench PC's ssh session dropped), raised in the main thread so that every
    phase's ``finally`` runs, as on Ctrl-C. Python's default action ended the bench at once
    and left the peer, ``eps-rt run`` (sending torque commands), the C loop, the network
    namespace and the temp folder behind."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _on_stop_signal(signum: int, frame: object) -> None:
    import signal

    for name in STOP_SIGNALS:       # a second one must not cut the clean-up short
        signal.signal(getattr(signal, name), signal.SIG_IGN)
    raise _Terminated(signum)


def _source(settings: Config, key: str, flag: str) -> str:
    """Where the bench's ``key`` came from, in words: the flag, ``service.rate_hz of FILE``,
    the environment variable, or ``default``."""
    source = settings.sources[key]
    if source == "flag":
        return flag
    if source.startswith("file "):
        return f"{key} of {source.removeprefix('file ')}"
    return source.removeprefix("env ")


def _controller_used(settings: Config, controller: str) -> str:
    """The controller benched and where it came from: ``pid (--controller)``, and for the
    default the artifact it names, ``hinf_modified (the default: controllers/artifacts/
    DEFAULT)``."""
    source = _source(settings, "service.controller", "--controller")
    if controller != "default":
        return f"{controller} ({source})"
    from eps_rt.resources import default_controller_name

    name = default_controller_name()
    if source == "default":
        return f"{name} (the default: controllers/artifacts/DEFAULT)"
    return f"{name} (default, from {source})"


def _no_result(status: int, error: str) -> None:
    """``--json``'s object for a bench with no result (bad input or a phase that could not
    run: 1; stopped: 129, 130, 143): the status and the one-line error, so that a CI job
    reading stdout gets JSON on every way out, not an empty stdout."""
    print(json.dumps({"exit_status": status, "error": error}, indent=1), flush=True)


def _asks_json(words: list[str]) -> bool:
    """``--json`` (or an abbreviation argparse takes for it, ``--js``; ``--json=x`` too) is
    among the bench's words, before any ``--``."""
    for word in words:
        if word == "--":
            return False
        flag = word.split("=", 1)[0]
        if len(flag) >= 3 and "--json".startswith(flag):
            return True
    return False


class _BenchParser(argparse.ArgumentParser):
    """bench's parser: with ``--json`` anywhere on its command line, a malformed one prints
    :func:`_no_result` (status 2, argparse's one-line message) on stdout too; argparse's
    usage and error stay on stderr and it exits 2. Before, argparse exited before the bench
    ran and a CI job reading stdout as JSON got an empty string. Words it does not know
    (``--foo``) it refuses itself, as bench's (they were left to the top-level parser,
    which refused them after bench's parse, as ``eps-rt: error: unrecognized arguments``)."""

    _json = False

    def parse_known_args(self, args=None, namespace=None):
        words = sys.argv[1:] if args is None else list(args)
        self._json = _asks_json(words)
        namespace, extras = super().parse_known_args(words, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return namespace, extras

    def error(self, message: str):
        if self._json:
            _no_result(2, message)
        super().error(message)


def _run(args: argparse.Namespace) -> int:
    """The bench; with ``--json`` a run that ends with no result prints :func:`_no_result`
    too (the error line goes to stderr as without ``--json``)."""
    if not args.json:
        return _bench(args)
    from eps_rt.errors import EpsRtError

    try:
        return _bench(args)
    except EpsRtError as error:         # the CLI's handler prints 'error: ...' and exits 1
        _no_result(1, str(error))
        raise
    except KeyboardInterrupt:           # the CLI's handler prints 'interrupted', exits 130
        _no_result(130, "interrupted")
        raise


def _bench(args: argparse.Namespace) -> int:
    import math
    from pathlib import Path

    from eps_rt.artifact import load_artifact
    from eps_rt.bench import run_bench, service_config
    from eps_rt.benchbus import check_bus, check_real_bus
    from eps_rt.benchphase import PHASES
    from eps_rt.benchreport import format_table, target_line, verdict
    from eps_rt.cli import check_output_file
    from eps_rt.errors import ConfigError

    phases = tuple(p.strip() for p in args.phases.split(",") if p.strip())
    bad = [p for p in phases if p not in PHASES]
    if bad:
        raise ConfigError(f"--phases: unknown phase {bad[0]!r} (choose from {', '.join(PHASES)})")
    if not phases:
        raise ConfigError(f"--phases {args.phases!r}: no phase named (choose from "
                          f"{', '.join(PHASES)})")
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise ConfigError(f"--duration {args.duration}: must be > 0 s (and finite)")
    if args.rate is not None and not 500 <= args.rate <= 2000:
        raise ConfigError(f"--rate {args.rate}: must be within 500..2000 Hz")
    if args.controller is not None and not args.controller.strip():
        raise ConfigError(f"--controller {args.controller!r}: name an artifact or give a path")
    # the rate and controller the service phases run: the flags where given, else what
    # `eps-rt run --config FILE` takes (the file, EPS_RT_SERVICE_*, $EPS_RT_CONFIG); a bad
    # file is refused now with its one-line reason, not by the first phase's service
    settings = service_config(args.config, args.rate, args.controller)
    rate, controller = settings.rate_hz, settings["service.controller"]
    if args.duration * rate < MIN_CYCLES:     # else a table of nan and a nan verdict
        raise ConfigError(f"--duration {args.duration:g}: a phase needs at least {MIN_CYCLES} "
                          f"cycles for a p99 ({MIN_CYCLES / rate:g} s at {rate:g} Hz)")
    if not 0 <= args.peer_priority <= 99:
        raise ConfigError(f"--peer-priority {args.peer_priority}: must be within 0..99")
    if args.plot:
        check_output_file(args.plot, "--plot")
        if Path(args.plot).suffix.lower() != ".png":    # else matplotlib refuses it at the end
            raise ConfigError(f"--plot {args.plot}: must end in .png (the picture is a PNG)")
    check_bus(args.interface, args.channel)
    if args.interface is not None:
        from can.interfaces import VALID_INTERFACES

        if args.interface not in VALID_INTERFACES:  # else refused by the first service phase
            raise ConfigError(f"-i {args.interface}: not a python-can interface (choose from "
                              f"{', '.join(sorted(VALID_INTERFACES))})")
    check_real_bus(args.interface, args.channel, args.real_bus)
    # a missing or bad artifact: refused now, not by the service of the first phase minutes
    # later (a misspelt name once benched a stand-in PI instead, with a note on stderr);
    # only the service phases run one: without them the default is not checked ('--phases
    # sleep,c --rate 1250' was refused on the 1 ms DEFAULT), a controller named still is
    service = any(p in ("service", "service_nolog") for p in phases)
    if controller != "default" or service:
        load_artifact(controller, expected_dt_s=1.0 / rate)
    used = (f"{rate:g} Hz ({_source(settings, 'service.rate_hz', '--rate')})"
            + (f", controller {_controller_used(settings, controller)}" if service else ""))

    def say(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    import signal

    previous = {name: signal.signal(getattr(signal, name), _on_stop_signal)
                for name in STOP_SIGNALS        # one ignored stays so: `nohup eps-rt bench`
                if signal.getsignal(getattr(signal, name)) is not signal.SIG_IGN}
    try:
        results = run_bench(duration_s=args.duration, rate_hz=rate, phases=phases,
                            controller=controller, peer=args.peer,
                            plot=args.plot or None, say=say,
                            peer_priority=args.peer_priority, interface=args.interface,
                            channel=args.channel, config=args.config,
                            intro=f"bench: {used}")
    except _Terminated as stop:
        message = (f"stopped by {signal.Signals(stop.signum).name} before the bench ended: no "
                   f"result (the phase's processes were stopped and its files removed)")
        print(f"error: {message}", file=sys.stderr)
        if args.json:
            _no_result(128 + stop.signum, message)
        return 128 + stop.signum
    finally:
        for name, handler in previous.items():
            signal.signal(getattr(signal, name), handler)
    status, verdict_line = verdict(results)
    results["verdict"] = verdict_line
    results["exit_status"] = status
    results["rate_hz_from"] = _source(settings, "service.rate_hz", "--rate")
    results["controller_from"] = _source(settings, "service.controller", "--controller")
    if args.json:
        print(json.dumps(results, indent=1))
        return status
    load0, load1 = results["load_average_start"][0], results["load_average_end"][0]
    print(f"eps-rt bench: {used}, {args.duration:g} s per phase, "
          f"{results['cpus']} CPUs, load average {load0:.2f} -> {load1:.2f}, bus "
          f"{results['bus']}")
    print(format_table(results["rows"]))
    print("(lateness, compute in us; steal: CPU time taken by the hypervisor in the phase)")
    for row in results["rows"]:
        for note in row["notes"]:
            print(f"  {row['phase']}: {note}")
    for name, value in results["ratios"].items():
        print(f"ratio {name}: {value:.3g}")   # 1 us over 406 us is 0.00246, not 0.00
    by_phase = {row["phase"]: row for row in results["rows"]}
    for key, (value, target, met) in results["targets"].items():
        print(target_line(key, value, target, met, by_phase["service"]))
    for key, (value, target, met) in results.get("sim_targets", {}).items():
        print(target_line(key, value, target, met, by_phase["sim"],
                          name="simulator's send lateness p99") + " (the peer's, not judged)")
    if results.get("host_floor"):
        print(results["host_floor"])
    if "plot" in results:
        print(f"distributions: {results['plot']}")
    print(verdict_line)
    return status


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    from eps_rt.cli import path_arg

    parser = subparsers.add_parser(
        "bench", help="can this PC hold the loop rate? timing and per-cycle cost",
        description="Measure wake-up lateness, missed deadlines, per-cycle compute and log "
                    "drops of `eps-rt run` in a closed loop with the simulator in another "
                    "process (udp_multicast in a private network namespace, which needs "
                    "root; or the bus of -i/-c, such as socketcan vcan0 on a bench PC), "
                    "with logging on and off, against a plain Python time.sleep loop and a C "
                    "clock_nanosleep loop compiled here with cc. Each phase runs for "
                    "--duration seconds, one after the other (five phases of 60 s: about "
                    "5 minutes). Prints a table, one line per target (service phase: "
                    "wake-up lateness p99 <= 50 us and p99.9 <= 500 us, missed deadlines <= "
                    "1e-4, per-cycle compute p99 <= 100 us, no log record dropped) and a "
                    "verdict. Exit status: 0 every target met (or no service phase run), 3 a "
                    "target missed, 1 bad input or a phase that could not run, 2 a malformed "
                    "command line, 130 Ctrl-C, 143 SIGTERM, 129 SIGHUP (each phase's processes "
                    "stopped either way).")
    parser.__class__ = _BenchParser     # add_parser makes the top-level's class
    parser.add_argument("-i", "--interface", default=None, metavar="IF",
                        help="python-can interface of the closed-loop phases, e.g. socketcan "
                             "(default: udp_multicast in a private network namespace); the "
                             "bench brings its own simulated ECU, so use a bus with no ECU "
                             "or service on it (vcan0), not the bench's live one")
    parser.add_argument("-c", "--channel", default=None, metavar="CH",
                        help="its channel, e.g. vcan0 or can0 (with -i)")
    parser.add_argument("--real-bus", action="store_true",
                        help="-i/-c is a real CAN bus (can0, a pcan or kvaser channel) with no "
                             "ECU on it: the bench sends motor-torque commands there; without "
                             "this only socketcan vcan*/vxcan* are accepted")
    parser.add_argument("--duration", type=float, default=60.0, metavar="S",
                        help="seconds per phase [s] (60)")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="loop rate [Hz] (default: the service.rate_hz eps-rt run would "
                             "take: of --config, EPS_RT_SERVICE_RATE_HZ or $EPS_RT_CONFIG, "
                             "else 1000); the rate used and where it came from are printed")
    parser.add_argument("--phases", default="service,service_nolog,sleep,c,c_rt",
                        help="comma-separated subset of service, service_nolog, sleep, c, c_rt")
    parser.add_argument("--controller", default=None, metavar="NAME|PATH",
                        help="controller artifact of the service phases (default: the "
                             "service.controller eps-rt run would take: of --config, "
                             "EPS_RT_SERVICE_CONTROLLER or $EPS_RT_CONFIG, else the one "
                             "controllers/artifacts/DEFAULT names); its dt must be 1/--rate; "
                             "printed with the rate")
    parser.add_argument("--config", default=None, metavar="FILE.toml", type=path_arg,
                        help="run config of the service phases (`eps-rt run --config`), e.g. "
                             "the bench PC's [rt] settings: spin_us, cpu, priority (its cpu "
                             "pins the C loops too, and the C loop with real-time settings "
                             "takes its sched_fifo, priority, mlockall and timer_slack_ns, as "
                             "the environment's EPS_RT_RT_* give them), and its "
                             "service.rate_hz and service.controller where --rate and "
                             "--controller are not given; the bench's own reference, "
                             "duration, log (--log or none) and bus win over the file")
    parser.add_argument("--peer", choices=("auto", "sim", "scripted"), default="auto",
                        help="closed-loop peer: eps-sim run (auto when bench_sim is "
                             "installed) or the scripted eps_rt.peer")
    parser.add_argument("--peer-priority", type=int, default=40, metavar="0-99",
                        help="SCHED_FIFO priority of the peer, which stands in for the ECU "
                             "hardware (0: normal scheduling) (40)")
    parser.add_argument("--plot", default="eps-rt-bench.png", metavar="FILE.png",
                        help="PNG of the lateness and compute distributions: share of cycles "
                             "at least x us late (or long), with the targets marked "
                             "(eps-rt-bench.png; '' for none)")
    parser.add_argument("--json", action="store_true",
                        help="print the results as JSON (the exit status is the same): "
                             "rate_hz, duration_s, controller, bus, cpus, load_average_start, "
                             "load_average_end, rows (one per phase: phase, label, cycles, "
                             "p50_us, p99_us, p999_us, max_us, missed, missed_ratio, "
                             "compute_p50_us, compute_p99_us, log_drops, steal, "
                             "load_average, notes; lateness and compute in us), ratios, "
                             "targets and sim_targets (each key: [value, target, met]), "
                             "host_floor, plot, verdict, exit_status, rate_hz_from and "
                             "controller_from (where the rate and controller came from: "
                             "--rate, service.rate_hz of FILE, EPS_RT_SERVICE_RATE_HZ, "
                             "default); a bench with no result (status 1, 129, 130, 143; 2 a "
                             "malformed command line) prints only exit_status and error, "
                             "the one-line error")
    parser.set_defaults(func=_run)
