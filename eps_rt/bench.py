"""``eps-rt bench``: can this PC hold the loop rate? Lateness and per-cycle cost, with baselines.

Phases, each for ``duration_s`` at the loop rate, one after the other in the same run, so
they see the same machine (a hypervisor's rare multi-ms stalls hit all of them alike):

``service``
    ``eps-rt run`` (the real console script, default real-time settings, logging on) in a
    closed loop with the simulator in another process (``eps-sim run``; or the scripted peer
    ``python -m eps_rt.peer`` when ``bench_sim`` is not installed or ``--peer scripted``),
    over python-can's ``udp_multicast`` inside a network namespace the benchmark creates
    (loopback only: never the host's network), or on the bus given with ``-i/-c`` (a bench
    PC's ``socketcan`` ``vcan0``, or the CAN adapter itself: the stack the service will run on;
    a bus that may be real needs ``--real-bus``, :func:`eps_rt.benchbus.check_real_bus`).
``service_nolog``
    The same without ``--log``: the logger's cost on jitter as a ratio.
``sleep``
    A plain Python loop of ``time.sleep`` to absolute deadlines (no real-time settings).
``c``, ``c_rt``
    A C loop on absolute ``clock_nanosleep`` compiled here with ``cc``: plain, and with the
    service phases' real-time settings (by default SCHED_FIFO 49, mlockall and a 1 ns timer
    slack; a ``--config``'s ``[rt]`` priority, CPU, mlockall and timer slack): what
    cyclictest would show.

Lateness is wake-up time minus deadline; a deadline missed entirely counts as missed.
Targets (issue 4, 1 kHz): lateness p99 <= 50 us and p99.9 <= 500 us, missed <= 1e-4,
compute p99 <= 100 us, no log record dropped. The simulator of the ``service`` phase reports
its own send lateness (return of its EPS_TorqueSensor send minus the deadline) as the row
``sim``: target (issue 5) p99 <= 200 us.

This module runs the phases. What their results say (targets, verdict and exit status, the
host's floor, the table and the picture) is :mod:`eps_rt.benchreport`; where the closed-loop
phases run is :mod:`eps_rt.benchbus`; the ``sleep`` and C loops
and the host's load and steal probes are :mod:`eps_rt.benchhost`; the phase names, their
result record and :class:`~eps_rt.benchphase.BenchError` are :mod:`eps_rt.benchphase`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from eps_rt.benchbus import MULTICAST_GROUP, DirectBus, NetNamespace, bus_args
from eps_rt.benchhost import (
    build_c_loop,
    c_loop,
    c_loop_settings,
    cpu_times,
    load_average,
    sleep_loop,
    steal_fraction,
)
from eps_rt.benchphase import LABELS, BenchError, PhaseResult
from eps_rt.benchreport import SIM_TARGETS, host_floor, plot_distributions, targets_check
from eps_rt.config import Config
from eps_rt.timing import LatencyStats


def _peer_command(peer: str, duration_s: float, priority: int,
                  summary_path: Path, bus: list[str], rate_hz: float = 1000.0
                  ) -> tuple[list[str], str]:
    # chrt as a normal user fails and the peer would never start: only where root
    fifo = priority > 0 and shutil.which("chrt") is not None and os.geteuid() == 0
    chrt = ["chrt", "-f", str(priority)] if fifo else []
    cmd, label = _peer_argv(peer, duration_s, bus, summary_path, rate_hz)
    return [*chrt, *cmd], label + (f", SCHED_FIFO {priority}" if chrt else
                                   ", normal scheduling (not root)" if priority > 0 else "")


def _peer_argv(peer: str, duration_s: float, bus: list[str],
               summary_path: Path, rate_hz: float = 1000.0) -> tuple[list[str], str]:
    """The peer's command line: it sends its sensor frames at the service's rate (a 500 Hz
    bench with a 1 kHz peer handed the service two frames of each kind per cycle)."""
    rate = ["--rate", f"{rate_hz:g}"]
    if peer in ("auto", "sim"):
        import importlib.util

        if importlib.util.find_spec("bench_sim.cli.run") is not None:
            return ([sys.executable, "-m", "bench_sim.cli", "run", *bus, *rate, "--scenario",
                     "hold", "--duration", str(duration_s + 30), "--summary-json",
                     str(summary_path)],
                    "eps-sim run (nonlinear plant)")
        if peer == "sim":
            raise BenchError("--peer sim: bench_sim is not installed")
    return ([sys.executable, "-m", "eps_rt.peer", *bus, *rate, "--duration",
             str(duration_s + 30)],
            "scripted peer (eps_rt.peer)")


START_MARGIN_S = 120.0
"""Wall time a service phase may take beyond its ``--duration`` [s]: imports, arming and the
log's close on a slow host take seconds; a run still going after this has hung."""


STOP_TIMEOUT_S = 10.0
"""How long a phase's processes get after SIGINT before SIGKILL [s] (the service's stop
ramp, its zero command and the log's close)."""


def wait_service(proc: subprocess.Popen, duration_s: float, limit_s: float,
                 progress: Callable[[float], None] | None = None) -> None:
    """Wait for the service process, reporting progress every 5 s against ``duration_s``.

    Raises
    ------
    BenchError
        It is still running ``limit_s`` seconds after the start (the caller stops it).
    """
    start = time.monotonic()
    next_report = start + 5.0
    while proc.poll() is None:
        time.sleep(0.2)
        now = time.monotonic()
        if now - start > limit_s:
            raise BenchError(f"eps-rt run did not end {limit_s:.0f} s after its start "
                             f"(--duration {duration_s:g} s): it hangs; stopped")
        if progress is not None and now >= next_report:
            progress(min(1.0, (now - start) / (duration_s + 2)))
            next_report += 5.0


def service_phase(ns: NetNamespace | DirectBus, *, controller: str, duration_s: float,
                  rate_hz: float, log: bool, peer: str, workdir: Path, peer_priority: int = 40,
                  progress: Callable[[float], None] | None = None,
                  config: str | None = None) -> PhaseResult:
    """``eps-rt run`` against the peer in the namespace or on the bus; its ``--summary-json``.

    ``config``: a TOML run config passed on as ``--config`` (the flags above win over it).
    """
    name = "service" if log else "service_nolog"
    summary_path = workdir / f"{name}.json"
    peer_summary_path = workdir / f"{name}_peer.json"
    bus = bus_args(ns)
    peer_cmd, peer_label = _peer_command(peer, duration_s, peer_priority, peer_summary_path,
                                         bus, rate_hz)
    # stderr to files, not pipes: nobody reads a pipe while the phase runs, and the peer's
    # progress line every 5 s would fill one (64 KiB) and block it in a long phase
    peer_err_path = workdir / f"{name}_peer.stderr"
    with peer_err_path.open("w") as peer_err:
        peer_proc = ns.popen(peer_cmd, stdout=subprocess.DEVNULL, stderr=peer_err, text=True)
    cmd = [sys.executable, "-m", "eps_rt.cli", "run", *bus,
           "--controller", controller, "--rate", str(rate_hz),
           "--reference", "sine:1:0.5", "--duration", str(duration_s), "--quiet",
           "--recovery", "auto",                # a stalled peer must not end the closed loop
           "--progress", "0", "--summary-json", str(summary_path)]
    if log:
        cmd += ["--log", str(workdir / "bench.mcap")]
    else:       # not the service.log of --config or EPS_RT_SERVICE_LOG: no log at all
        cmd += ["--set", "service.log="]
    if config:
        cmd += ["--config", str(Path(config).resolve())]
    try:
        time.sleep(1.0)                                      # the peer's imports
        check_peer_alive(peer_proc, peer_label, peer_err_path)
        service_err_path = workdir / f"{name}.stderr"
        with service_err_path.open("w") as service_err:
            service = ns.popen(cmd, stdout=subprocess.DEVNULL, stderr=service_err, text=True)
        wait_service(service, duration_s, duration_s + START_MARGIN_S, progress)
        if service.returncode:
            stderr = service_err_path.read_text(errors="replace").strip()
            raise BenchError(f"eps-rt run failed ({service.returncode}): "
                             f"{stderr.splitlines()[-1] if stderr else ''}")
        # a peer that died mid-phase left the loop open for the rest of it: the figures
        # would be partly an idle service's, which check_loop_closed cannot see
        check_peer_alive(peer_proc, peer_label, peer_err_path,
                         when=f"during the {name} phase, so the loop was open for part of it")
    finally:
        ns.stop_all(STOP_TIMEOUT_S)                          # also on Ctrl-C: no orphans
    data = json.loads(summary_path.read_text())
    check_loop_closed(name, data, peer_label, peer_err_path)
    result = PhaseResult(
        name, LatencyStats.from_histogram(data["lateness_histogram_us"],
                                          data["lateness"]["max_us"]),
        int(data["overruns"]),
        compute=LatencyStats.from_histogram(data["compute_histogram_us"],
                                            data["compute"]["max_us"]),
        log_drops=data.get("log_drops") if log else None)
    cpu = data.get("compute_cpu")
    if cpu:
        result.notes.append(f"compute as CPU time (the thread's clock: time preempted left "
                            f"out) p50/p99/p99.9 {cpu['p50_us']:.0f}/"
                            f"{cpu['p99_us']:.0f}/{cpu['p999_us']:.0f} us")
    from eps_rt.cli.run import phases_line, rt_line  # the lines eps-rt run prints

    if data.get("compute_phases_us"):
        result.notes.append(phases_line(data["compute_phases_us"]))
    result.notes.append(f"bus: {' '.join(bus[1::2])}; peer: {peer_label}; final state "
                        f"{data['state']}"
                        + (f" ({data['faults']})" if data["faults"] else ""))
    states = ", ".join(f"{k} {v}" for k, v in data.get("state_cycles", {}).items() if v)
    result.notes.append(f"cycles per state: {states}")
    rx = data["rx"].get("EPS_TorqueSensor", {})
    result.notes.append(f"sensor frames valid {rx.get('valid', 0)}, rejected "
                        f"{rx.get('rejected', 0)}")
    result.notes.append(rt_line(data))
    if peer_summary_path.exists():
        result.peer = peer_result(json.loads(peer_summary_path.read_text()))
    return result


def _last_line(path: Path) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return lines[-1].strip() if lines else ""


def check_peer_alive(proc: subprocess.Popen, label: str, stderr_path: Path,
                     when: str = "before eps-rt run started") -> None:
    """Refuse a phase whose peer has exited (BenchError naming the peer, its status and the
    last line it wrote): before the service starts, or ``when`` it should still run (the
    peer is given 30 s beyond the phase, so any exit before its end is a failure)."""
    if proc.poll() is not None:
        raise BenchError(f"the peer ({label}) exited ({proc.returncode}) {when}: "
                         f"{_last_line(stderr_path) or 'no error output'}")


def check_loop_closed(name: str, summary: dict[str, Any], label: str,
                      stderr_path: Path) -> None:
    """Refuse a phase whose closed loop never closed: no valid EPS_TorqueSensor frame reached
    the service (the peer died, or never reached the bus). Its lateness and compute are those
    of an idle service, which a fast PC meets, so judging them would pass a bench that
    measured nothing (BenchError naming the peer and the last line it wrote)."""
    rx = summary.get("rx", {}).get("EPS_TorqueSensor", {})
    if rx.get("valid", 0) > 0:
        return
    raise BenchError(f"{name}: no valid EPS_TorqueSensor frame reached eps-rt run, so the loop "
                     f"never closed and its figures are an idle service's (peer {label}: "
                     f"{_last_line(stderr_path) or 'no error output'})")


def peer_result(summary: dict[str, Any]) -> PhaseResult | None:
    """The simulator's send lateness from its ``--summary-json`` (row ``sim``), or None.

    Its lateness is the return of each EPS_TorqueSensor send minus that period's deadline
    [us bins]: the send period's jitter as the bus sees it; ``missed`` its overruns.
    """
    send = summary.get("send_lateness_us")
    histogram = summary.get("send_lateness_histogram_us")
    if not send or not histogram:
        return None
    result = PhaseResult("sim", LatencyStats.from_histogram(histogram, send["max_us"]),
                         int(summary.get("overruns", 0)))
    result.notes.append(f"wake lateness p99 {summary['wake_lateness_us']['p99_us']:.0f} us; "
                        f"{summary.get('commands_valid', 0)} valid commands")
    return result


def service_config(config: str | None = None, rate_hz: float | None = None,
                   controller: str | None = None) -> Config:
    """The run config the service phases take: ``config`` (else ``$EPS_RT_CONFIG``) and the
    environment (``EPS_RT_*``, which the phases inherit), as ``eps-rt run --config`` resolves
    them. ``rate_hz`` and ``controller``, where not None, are the bench's ``--rate`` and
    ``--controller``, which the phases are given as flags and so win; the config is checked
    at that rate (a spin valid at 500 Hz is refused at 1000). Unset, the file's (or the
    environment's) ``service.rate_hz`` and ``service.controller`` are those benched."""
    from eps_rt.config import load_config

    return load_config({"service.rate_hz": rate_hz, "service.controller": controller},
                       file=config)


def c_loop_cpu(config: str | None = None, rate_hz: float | None = None) -> int:
    """The CPU the C loops are pinned to: the service phases' loop CPU, so that the rows
    compare loops on the same CPU; -1 (not pinned) where the service does not pin.

    The service takes ``rt.cpu`` from :func:`service_config` (``config``, else
    ``$EPS_RT_CONFIG``, and ``EPS_RT_RT_CPU``), with or without a ``config``; -1 is the last
    allowed CPU (:func:`eps_rt.rt.loop_cpu`). A bench PC's config naming an isolated CPU
    (``rt.cpu = 3`` with ``isolcpus=3``) puts the C loops there too, not on the last allowed
    one.
    """
    return _settings_cpu(service_config(config, rate_hz))


def _settings_cpu(settings: Config) -> int:
    """:func:`c_loop_cpu` of an already resolved service config."""
    from eps_rt.rt import loop_cpu

    cpu = loop_cpu(settings["rt.cpu"])
    return -1 if cpu is None else cpu


def c_rt_settings(settings: Config, cpu: int, refused: str = "") -> str:
    """What the ``c_rt`` loop ran with, for the ``host:`` line: the service's real-time
    settings it was given (SCHED_FIFO priority, CPU, mlockall, timer slack), those the OS
    refused it (``refused``: the C loop's own list), and the one it does not take, the spin
    (the C loop only sleeps: its lateness is the wake-up the service's spin must cover)."""
    text = c_loop_settings(settings.rt(), cpu)
    if refused:
        text += f"; refused: {refused}"
    spin = settings["rt.spin_us"]
    return text + (f"; it does not spin, the service spins {spin} us before each deadline"
                   if spin else "")


def run_bench(*, duration_s: float, rate_hz: float, phases: tuple[str, ...], controller: str,
              peer: str, plot: str | None, say: Callable[[str], None],
              peer_priority: int = 40, interface: str | None = None,
              channel: str | None = None, config: str | None = None,
              intro: str = "") -> dict[str, Any]:
    """Run the phases; the results dict (rows, ratios, targets, load).

    ``intro``: a line said before the first phase (``eps-rt bench``: the rate and controller
    and where they came from), once everything that can be refused before it was.

    ``config``: TOML run config of the service phases (``eps-rt run --config``).

    ``interface``/``channel``: the closed-loop phases run on that python-can bus directly
    (e.g. ``socketcan``/``vcan0``); default udp_multicast in a private network namespace.
    """
    period_ns = round(1e9 / rate_hz)
    load_start = load_average()
    results: list[PhaseResult] = []
    settings = service_config(config, rate_hz)       # what the service phases run with
    cpu = _settings_cpu(settings)                      # (the config read once, not twice)
    floor_settings = ""
    with tempfile.TemporaryDirectory(prefix="eps-rt-bench-") as tmp:
        workdir = Path(tmp)
        ns = None
        # built first: no cc (or a cc that fails) is said before the service phases' minutes
        binary = build_c_loop(workdir) if {"c", "c_rt"} & set(phases) else None
        if intro:
            say(intro)
        try:
            for phase in phases:
                say(f"bench: {LABELS[phase]} for {duration_s:g} s ...")

                def progress(fraction: float, phase: str = phase) -> None:
                    say(f"bench:   {phase} {100 * fraction:.0f} %")

                before = cpu_times()
                if phase in ("service", "service_nolog"):
                    ns = ns or (DirectBus(interface, channel or "") if interface
                                else NetNamespace())
                    result = service_phase(ns, controller=controller, duration_s=duration_s,
                                           rate_hz=rate_hz, log=phase == "service", peer=peer,
                                           workdir=workdir, peer_priority=peer_priority,
                                           progress=progress, config=config)
                elif phase == "sleep":
                    result = sleep_loop(period_ns, duration_s, progress)
                else:
                    assert binary is not None
                    # c_rt: the service's effective real-time settings, so that the
                    # host line's 'the same settings' holds for a config's [rt] too
                    result = c_loop(binary, period_ns, duration_s,
                                    settings.rt() if phase == "c_rt" else None, cpu, progress)
                    if phase == "c_rt" and result.settings is not None:
                        floor_settings = c_rt_settings(settings, cpu,
                                                       ", ".join(result.settings["refused"]))
                result.steal = steal_fraction(before, cpu_times())
                result.load = load_average()[0]
                results.append(result)
                if phase == "service" and result.peer is not None:
                    result.peer.steal, result.peer.load = result.steal, result.load
                    results.append(result.peer)
        finally:
            if ns is not None:
                ns.close()
    load_end = load_average()
    rows = [r.row() for r in results]
    by = {r["phase"]: r for r in rows}
    ratios = {}
    if "service" in by and "c" in by and by["c"]["p99_us"]:
        ratios["service_p99_over_c_p99"] = by["service"]["p99_us"] / by["c"]["p99_us"]
    if "service" in by and "service_nolog" in by and by["service_nolog"]["p99_us"]:
        ratios["logging_on_over_off_p99"] = (by["service"]["p99_us"]
                                             / by["service_nolog"]["p99_us"])
    if "service" in by and "sleep" in by and by["sleep"]["p99_us"]:
        ratios["service_p99_over_sleep_p99"] = by["service"]["p99_us"] / by["sleep"]["p99_us"]
    out = {"rate_hz": rate_hz, "duration_s": duration_s, "controller": controller,
           "bus": f"{interface} {channel}" if interface else
           f"udp_multicast {MULTICAST_GROUP} (private network namespace)",
           "load_average_start": load_start, "load_average_end": load_end,
           "cpus": os.cpu_count(), "rows": rows, "ratios": ratios,
           "targets": {k: list(v) for k, v in targets_check(by["service"]).items()}
           if "service" in by else {},
           "sim_targets": {k: list(v) for k, v in targets_check(by["sim"], SIM_TARGETS).items()}
           if "sim" in by else {},
           "host_floor": host_floor(by, floor_settings)}
    if plot:
        plot_distributions(results, plot, f"eps-rt bench, {rate_hz:g} Hz, {duration_s:g} s "
                                          f"per phase, load average {load_start[0]:.1f} at "
                                          f"the start")
        out["plot"] = plot
    return out
