"""`eps-sim run`: the simulated EPS ECU on a CAN bus (real time, or ``--lockstep``)."""

from __future__ import annotations

import argparse
import json
import signal
import sys

MIN_RATE_HZ, MAX_RATE_HZ = 100.0, 10_000.0
"""Accepted --rate: the DBC's sensor frames are 1 kHz; beyond 10 kHz no plant keeps real time
here; below 100 Hz the sensor frames are further apart than the service's 10-cycle sensor
timeout at its 1 kHz."""

DESCRIPTION = """\
Behave like the EPS hardware on a python-can bus: receive EPS_MotorTorqueCmd, run the plant
model through its PT1 motor, send EPS_TorqueSensor and EPS_RotorVelocity every period (with
AliveCounter, CRC, sensor noise and quantisation) and EPS_RackForce, EPS_SteeringAngle and
EPS_VehicleSpeed every 10 ms. Without a valid command for --command-timeout-ms, or with
ControlActive = 0, the motor torque request is 0 Nm. The bus is chosen as in python-can's
tools (-i/-c/-b, CAN_INTERFACE/CAN_CHANNEL, python-can's config file)."""

EPILOG = """\
scenarios: a .toml file, a shipped name (hold, steer_step_20deg, rack_force_500n,
sine_steering_0.5hz_80kph, road_profile, step_1nm_reference, sensor_faults) or a manoeuvre
name of eps_rt.manoeuvres (step_1nm, sine_1hz, ...).
faults: KIND[:key=value,...] with KIND one of drop, delay, duplicate, reorder, corrupt_crc,
freeze_counter, stuck_sensor, out_of_range, wrong_dlc, bus_silence; keys rate (> 0, <= 1),
window=START-END or start/end (s of scenario time), messages=A+B (not for bus_silence: it
silences all), delay_ms (delay; rounded up to whole periods: the ECU sends at its period),
value (stuck_sensor, out_of_range), dlc (wrong_dlc).
example: eps-sim run -i socketcan -c vcan0 --scenario steer_step_20deg --fault drop:rate=0.01
exit status: 0 when the run ended (--duration, the scenario's end, or Ctrl-C/SIGINT or
SIGTERM: the summary printed, the log closed); 1: an error (a bad value, a bus that cannot be
opened), one line; 2: a malformed command line; during the start-up, before the first period,
SIGINT exits 130 ('interrupted') and SIGTERM 0 ('stopped by SIGTERM during the start-up').
"""


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    from can.cli import add_bus_arguments

    from eps_rt.cli import path_arg
    from eps_rt.rt import add_rt_arguments

    parser = subparsers.add_parser(
        "run", help="the simulated EPS ECU on a CAN bus (real time or --lockstep)",
        description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(parser)
    sim = parser.add_argument_group("simulation")
    sim.add_argument("--scenario", default="hold", metavar="NAME|FILE", type=path_arg,
                     help="driver, road and reference scenario (default: hold)")
    sim.add_argument("--publish-reference", action="store_true",
                     help="for a manoeuvre scenario: also publish its reference as "
                          "EPS_TorqueReference")
    sim.add_argument("--model", choices=("nonlinear", "detailed", "linear"), default="nonlinear",
                     help="plant: nonlinear four-mass with friction (default), detailed "
                          "six-coordinate, or linear four-mass")
    sim.add_argument("--params", default=None, metavar="FILE.toml", type=path_arg,
                     help="plant parameter set (default: the shipped eps_default.toml)")
    sim.add_argument("--rate", type=float, default=1000.0, metavar="HZ",
                     help="ECU rate: sensor frames and plant steps per second [Hz], "
                          "100..10000 (1000)")
    sim.add_argument("--duration", type=float, default=None, metavar="S",
                     help="stop after this much simulation time [s] (default: until SIGINT, "
                          "or the scenario's end with --until-scenario-end)")
    sim.add_argument("--until-scenario-end", action="store_true",
                     help="stop when the scenario has run through its duration_s")
    sim.add_argument("--lockstep", action="store_true",
                     help="advance one period per received EPS_MotorTorqueCmd instead of the "
                          "wall clock (deterministic closed loops, faster than real time)")
    sim.add_argument("--lockstep-timeout-ms", type=float, default=None, metavar="MS",
                     help="--lockstep: advance without a command after this wall time [ms] "
                          "(1000)")
    ecu = parser.add_argument_group("ECU behaviour and sensors")
    ecu.add_argument("--command-timeout-ms", type=float, default=20.0, metavar="MS",
                     help="no valid command for this long: motor torque 0 [ms] (20)")
    ecu.add_argument("--torque-noise", type=float, default=0.005, metavar="NM",
                     help="torque sensor noise, 1 sigma [Nm] (0.005)")
    ecu.add_argument("--torque-resolution", type=float, default=0.005, metavar="NM",
                     help="torque sensor quantisation step [Nm] (0.005)")
    ecu.add_argument("--velocity-noise", type=float, default=0.05, metavar="RADPS",
                     help="rotor velocity noise, 1 sigma [rad/s] (0.05)")
    ecu.add_argument("--velocity-resolution", type=float, default=0.01, metavar="RADPS",
                     help="rotor velocity quantisation step [rad/s] (0.01)")
    ecu.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (0)")
    ecu.add_argument("--fault", action="append", default=[], metavar="SPEC",
                     help="inject a fault (repeatable), see below")
    ecu.add_argument("--fault-seed", type=int, default=0, help="seed of the fault draws (0)")
    out = parser.add_argument_group("output and real time")
    out.add_argument("--log", default=None, metavar="FILE.mcap", type=path_arg,
                     help="log the plant's true state to /sim/state")
    out.add_argument("--log-every", type=int, default=None, metavar="N",
                     help="with --log: log every N-th period (1)")
    out.add_argument("--summary-json", default=None, metavar="FILE", type=path_arg,
                     help="write the run's summary (timing, counters) as JSON")
    add_rt_arguments(out)
    out.add_argument("--spin-us", type=int, default=None, metavar="US",
                     help="busy-wait before each deadline [us] (-1, the default: 45 %% of the "
                          "period, at most 450: eps_rt.rt.default_spin_us)")
    parser.set_defaults(func=_run)


def _progress(text: str) -> None:
    print(f"eps-sim: {text}", file=sys.stderr, flush=True)


def _run(args: argparse.Namespace) -> int:
    import math

    from bench_sim.ecu import EcuConfig, SimulatedEcu, make_plant
    from bench_sim.faultspec import parse_fault
    from bench_sim.runner import SimStateLog, percentile_text, run_lockstep, run_realtime
    from bench_sim.scenarios import load_scenario
    from eps_rt.canbus import describe_bus, open_bus
    from eps_rt.cli import check_output_file
    from eps_rt.errors import ConfigError
    from eps_rt.rt import check_fifo_spin, enter_realtime, rt_cpu, spin_us_argument

    # flags of the other mode were taken and never used (the real-time spin in lockstep, the
    # lockstep wait in real time), as --rt with --lockstep is refused
    if args.lockstep and args.spin_us is not None:
        raise ConfigError(f"--spin-us {args.spin_us} with --lockstep: the lockstep simulator "
                          "keeps no deadlines (it waits for each command), so it spins before "
                          "none")
    if not args.lockstep and args.lockstep_timeout_ms is not None:
        raise ConfigError(f"--lockstep-timeout-ms {args.lockstep_timeout_ms:g} without "
                          "--lockstep: the real-time simulator waits for no command")
    if args.lockstep_timeout_ms is None:
        args.lockstep_timeout_ms = 1000.0
    for flag, value in (("--rate", args.rate), ("--command-timeout-ms", args.command_timeout_ms),
                        ("--lockstep-timeout-ms", args.lockstep_timeout_ms)):
        if not (math.isfinite(value) and value > 0):   # a NaN wait spun the lockstep loop
            raise ConfigError(f"{flag} {value}: must be > 0 (and finite)")
    if not MIN_RATE_HZ <= args.rate <= MAX_RATE_HZ:
        raise ConfigError(f"--rate {args.rate:g} Hz: must be within {MIN_RATE_HZ:g}.."
                          f"{MAX_RATE_HZ:g} Hz (sensor frames and plant steps per second)")
    for flag, value in (("--torque-noise", args.torque_noise),
                        ("--torque-resolution", args.torque_resolution),
                        ("--velocity-noise", args.velocity_noise),
                        ("--velocity-resolution", args.velocity_resolution)):
        if not (math.isfinite(value) and value >= 0):  # EcuConfig named its field, not the flag
            raise ConfigError(f"{flag} {value}: must be >= 0 (and finite)")
    if args.command_timeout_ms < 1000.0 / args.rate - 1e-9:
        raise ConfigError(f"--command-timeout-ms {args.command_timeout_ms:g}: shorter than one "
                          f"period ({1000.0 / args.rate:g} ms at --rate {args.rate:g}): no "
                          f"command would ever act")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration {args.duration}: must be > 0 s (and finite)")
    args.spin_us = spin_us_argument(args.spin_us, 1.0 / args.rate)
    for flag, value in (("--seed", args.seed), ("--fault-seed", args.fault_seed)):
        if value < 0:
            raise ConfigError(f"{flag} {value}: must be >= 0")
    cpu = rt_cpu(args)
    if args.rt and args.lockstep:
        raise ConfigError("--rt with --lockstep: the lockstep simulator keeps no deadlines (it "
                          "waits for each command); real-time settings are for real time")
    if args.rt:
        check_fifo_spin(args.spin_us, 1.0 / args.rate)
    if args.log_every is not None and args.log_every < 1:
        raise ConfigError(f"--log-every {args.log_every}: must be >= 1 (every N-th period)")
    if args.log_every is not None and not args.log:   # taken and never used
        raise ConfigError(f"--log-every {args.log_every} without --log: there is no log to "
                          "thin (give --log FILE.mcap)")
    args.log_every = 1 if args.log_every is None else args.log_every
    for flag, path in (("--log", args.log), ("--summary-json", args.summary_json)):
        if path:
            check_output_file(path, flag)
    scenario = load_scenario(args.scenario, publish_reference=args.publish_reference)
    if args.publish_reference and scenario.reference is None:
        from bench_sim.scenarios import builtin_scenarios
        from eps_rt.manoeuvres import MANOEUVRES

        shipped = builtin_scenarios().get(args.scenario)
        if shipped is not None and args.scenario in MANOEUVRES:
            # 'it is for manoeuvre names' misled here: the name is one, but the shipped file
            # of that name is what runs
            raise ConfigError(
                f"--publish-reference: {args.scenario!r} runs the shipped scenario file "
                f"{shipped.name} (it takes the name before the manoeuvre), which has no "
                f"[reference] to publish; give a file with a [reference] table, or a manoeuvre "
                f"without a shipped file ("
                f"{', '.join(m for m in MANOEUVRES if m not in builtin_scenarios())})")
        raise ConfigError(f"--publish-reference: scenario {args.scenario!r} has no reference "
                          "to publish (it is for manoeuvre names; a file gives [reference])")
    if args.until_scenario_end and scenario.duration_s is None and args.duration is None:
        raise ConfigError(f"--until-scenario-end: scenario {scenario.name!r} has no duration_s, "
                          f"so it never ends and the run would not stop; give --duration S "
                          f"(or a duration_s in the scenario file)")
    faults = tuple(parse_fault(text) for text in args.fault)
    config = EcuConfig(rate_hz=args.rate, command_timeout_s=args.command_timeout_ms / 1000.0,
                       torque_noise_nm=args.torque_noise,
                       torque_resolution_nm=args.torque_resolution,
                       velocity_noise_radps=args.velocity_noise,
                       velocity_resolution_radps=args.velocity_resolution, seed=args.seed)
    ecu = SimulatedEcu(make_plant(args.model, params_path=args.params), scenario, config,
                       faults=faults, fault_seed=args.fault_seed)
    stopping = {"flag": False}

    def on_signal(signum: int, frame: object) -> None:
        stopping["flag"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    log = SimStateLog(args.log, every=args.log_every,
                      background=not args.lockstep) if args.log else None
    try:
        bus = open_bus(args)  # refuses udp_multicast on the host's network
    except BaseException:
        if log is not None:
            log.close()
        raise
    rt = None
    try:
        if args.rt:
            rt = enter_realtime(args.spin_us, cpu, _progress)
        _progress(f"{'lockstep' if args.lockstep else 'real time'} at {args.rate:g} Hz on "
                  f"{describe_bus(bus, args)}, scenario {scenario.name}, model {args.model}"
                  + (f", {len(faults) + len(scenario.faults)} fault(s)"
                     if faults or scenario.faults else ""))
        if scenario.start == "on_reference":  # else a bench waits on a silent simulator
            _progress(f"scenario {scenario.name} starts with the first valid "
                      f"EPS_TorqueReference on the bus (eps-rt hil); until then its signals "
                      f"hold their values at t = 0")
        common = {"duration_s": args.duration, "until_scenario_end": args.until_scenario_end,
                  "stop": lambda: stopping["flag"], "log": log, "progress": _progress}
        if args.lockstep:
            result = run_lockstep(ecu, bus, wait_timeout_s=args.lockstep_timeout_ms / 1000.0,
                                  **common)
        else:
            result = run_realtime(ecu, bus, spin_us=args.spin_us, **common)
    finally:
        if rt is not None:
            rt.restore()
        bus.shutdown()
        if log is not None:
            log.close()
    summary = result.summary()
    _progress(f"stopped after {result.periods} periods ({result.sim_time_s:.3f} s simulated, "
              f"{result.wall_time_s:.1f} s wall), {summary['commands_valid']} valid commands, "
              f"{summary['command_timeout_periods']} periods without one")
    if result.mode == "realtime":
        _progress(f"send lateness {percentile_text(result.send_lateness)}; "
                  f"overruns {result.overruns}")
    if summary["faults_injected"]:
        _progress(f"faults injected: {summary['faults_injected']}")
    if log is not None:
        _progress(f"log: {args.log}, {log.records} records (/sim/state, /eps/event)")
    if args.summary_json:
        try:
            with open(args.summary_json, "w") as handle:
                json.dump(summary, handle, indent=2, default=float)
        except OSError as error:
            raise ConfigError(f"--summary-json {args.summary_json}: {error.strerror}") from None
        _progress(f"summary: {args.summary_json}")
    return 0
