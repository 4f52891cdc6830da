"""Running the simulated ECU on a python-can bus: real time, or lockstep with the service.

- :func:`run_realtime`: absolute deadlines of the monotonic clock (``eps_rt.timing.Ticker``,
  sleep then spin). At each deadline the frames sampled at the end of the previous period go
  out first (so the send instant is the deadline plus the send cost only), then the commands
  received meanwhile are fed in and the plant advances one period. Missed deadlines advance
  the plant by as many periods (the physics does not wait) and are counted, but never past
  ``duration_s`` or, with ``until_scenario_end``, the scenario's end.
- :func:`run_lockstep`: the simulator advances one period each time it has received the
  command for that period (an ``EPS_MotorTorqueCmd`` frame, valid or not: a rejected command is
  also the service's answer; but a byte-for-byte copy of the previous period's command, a
  duplicate, is not), so a closed loop is paced by the service and deterministic. If
  no command arrives within ``wait_timeout_s`` of wall time, it advances anyway (counted) so a
  silent service shows up as the ECU's command timeout rather than a hang; a command that
  arrives after that counts for the next period, so from then on the loop has one period
  more of delay (the count says so: the run is no longer the deterministic one).

Both stop after ``duration_s`` of simulation time, when the scenario has run through its
duration (``until_scenario_end``), or when ``stop()`` returns True (SIGINT/SIGTERM). The plant's
true state goes to ``/sim/state`` through :class:`SimStateLog` when asked.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from bench_sim.ecu import SimulatedEcu
from eps_rt.errors import BusError, LogError
from eps_rt.timing import LatencyStats, Ticker

COMMAND_ID = 0x0A4
"""Frame ID of EPS_MotorTorqueCmd (dbc/eps.dbc); checked against the DBC at import of the CLI."""


PARENT_POLL_S = 0.2
"""How often the simulator's log writer looks whether the simulator still runs [s]."""


def _writer_process(path: str, queue: Any, parent_pid: int) -> None:
    """Write the batches of ``queue`` until None; or, once ``parent_pid`` is gone (the
    simulator SIGKILLed), what is left in the queue, and finish the file. A plain
    ``queue.get()`` waited for ever then: this process's own copy of the queue's pipe keeps
    it open, so the parent's death never ends the wait."""
    import queue as queues

    from eps_rt.mcaplog import SIMULATOR_TOPICS, TOPIC_EVENT, TOPIC_SIM_STATE, LogWriter, topics_of

    try:
        log_writer = LogWriter(path, topics_of(SIMULATOR_TOPICS))
    except LogError as error:  # one line from the child too; the parent reports the exit code
        print(f"error: {error}", file=sys.stderr, flush=True)
        raise SystemExit(1) from None
    orphaned = False
    with log_writer as log:
        while True:
            try:
                batch = queue.get(timeout=0.0 if orphaned else PARENT_POLL_S)
            except queues.Empty:
                if orphaned:
                    break           # the parent's last batches are written
                orphaned = os.getppid() != parent_pid
                continue
            if batch is None:
                break
            for topic, t_ns, data in batch:
                log.write_encoded(TOPIC_SIM_STATE if topic == "s" else TOPIC_EVENT, t_ns, data)


class SimStateLog:
    """``/sim/state`` (and ``/eps/event``) records of the simulator into an MCAP file.

    Parameters
    ----------
    path : str or Path
        The MCAP file to create.
    every : int
        Log every ``every``-th period (1: each).
    background : bool
        Write in a child process (real time: chunk compression blocks for milliseconds and
        must not stall the ECU loop), fed in batches; else write in this process.
    """

    def __init__(self, path: str | Path, every: int = 1, background: bool = False) -> None:
        from eps_rt.mcaplog import SIMULATOR_TOPICS, LogWriter, encode_record, topics_of

        self._encode = encode_record
        self.every = max(1, int(every))
        self.path = Path(path)
        self.records = 0
        self._batch: list[tuple[str, int, bytes]] = []
        self._started = False
        self._faults_on: set[int] = set()
        self._next_state_index = 0
        """First period index of the next ``every``-period slot without a state record."""
        if background:
            ctx = multiprocessing.get_context("spawn")
            self._queue = ctx.Queue()
            self._proc = ctx.Process(target=_writer_process,
                                     args=(str(path), self._queue, os.getpid()), daemon=True)
            self._proc.start()
            self._writer = None
        else:
            self._queue = None
            self._proc = None
            self._writer = LogWriter(path, topics_of(SIMULATOR_TOPICS))

    def track(self, ecu: SimulatedEcu, t_ns: int) -> None:
        """``/eps/event`` records of what changed at this period: ``scenario_start`` (an
        ``on_reference`` scenario started), ``fault_on``/``fault_off`` (a fault's window
        opened or closed; a rate applies inside it), so a log says when each fault was
        injected."""
        ts = ecu.scenario_t_s
        if ts is not None and not self._started:
            self._started = True
            self.event(t_ns, "scenario_start", ecu.scenario.name, ecu.t_s)
        fault_t = -1.0 if ts is None else ts
        for index, spec in enumerate(ecu.faults.specs):
            on = spec.active(fault_t)
            if on == (index in self._faults_on):
                continue
            where = "every message" if spec.kind == "bus_silence" else "+".join(spec.messages)
            if on:
                self._faults_on.add(index)
                self.event(t_ns, "fault_on", f"{spec.kind} on {where}, rate {spec.rate:g}",
                           ecu.t_s)
            else:
                self._faults_on.discard(index)
                self.event(t_ns, "fault_off", f"{spec.kind} on {where}: "
                           f"{ecu.faults.counts[spec.kind]} {spec.kind} hits so far", ecu.t_s)

    def state(self, t_ns: int, record: dict[str, Any]) -> None:
        """Queue one ``/sim/state`` record."""
        self._add("s", t_ns, record)

    def period(self, ecu: SimulatedEcu, t_ns: int) -> None:
        """The records of the period the ECU is at: its events (:meth:`track`) and, once per
        slot of ``every`` periods, its state. A slot counts, not an index divisible by
        ``every``: in real time a missed deadline advances the plant by several periods at
        once, and an index test lost every slot whose multiple was skipped (41 of 50 records
        of a loaded 0.5 s run at ``--log-every 10``)."""
        self.track(ecu, t_ns)
        if ecu.period_index >= self._next_state_index:
            self._next_state_index = (ecu.period_index // self.every + 1) * self.every
            self.state(t_ns, ecu.state_record())

    def event(self, t_ns: int, kind: str, detail: str, t_s: float) -> None:
        """Queue one ``/eps/event`` record of the simulator (faults injected, start, stop)."""
        self._add("e", t_ns, {"t": t_s, "kind": kind, "detail": detail, "cycle": -1})

    def _add(self, topic: str, t_ns: int, record: dict[str, Any]) -> None:
        self.records += 1
        data = self._encode(record)
        if self._writer is not None:
            from eps_rt.mcaplog import TOPIC_EVENT, TOPIC_SIM_STATE

            self._writer.write_encoded(TOPIC_SIM_STATE if topic == "s" else TOPIC_EVENT,
                                       t_ns, data)
            return
        self._batch.append((topic, t_ns, data))
        if len(self._batch) >= 50:
            self.flush()

    def flush(self) -> None:
        """Hand the queued batch to the writer process."""
        if self._queue is not None and self._batch:
            self._queue.put(self._batch)
            self._batch = []

    def close(self) -> None:
        """Write everything, finish the file (summary and index)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._proc is not None:
            self.flush()
            self._queue.put(None)
            self._proc.join(timeout=30)
            if self._proc.exitcode != 0:
                raise LogError(f"simulator log writer for {self.path} failed "
                               f"(exit code {self._proc.exitcode})")
            self._proc = None


@dataclass
class RunResult:
    """What one run did: periods, timing (real time) and the ECU's counters."""

    mode: str
    periods: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    overruns: int = 0
    lockstep_wait_timeouts: int = 0
    lockstep_duplicates: int = 0
    """Command frames that repeated the previous period's bytes (not counted as a period's
    command in lockstep)."""
    send_errors: int = 0
    recv_errors: int = 0
    wake_lateness: LatencyStats = field(default_factory=LatencyStats)
    """Wake-up minus deadline [us bins]."""
    send_lateness: LatencyStats = field(default_factory=LatencyStats)
    """Return of the EPS_TorqueSensor send minus its deadline [us bins]: the send period's
    jitter as the bus sees it."""
    stats: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """Plain numbers for printing and JSON."""
        out: dict[str, Any] = {"mode": self.mode, "periods": self.periods,
                               "sim_time_s": round(self.sim_time_s, 6),
                               "wall_time_s": round(self.wall_time_s, 3),
                               "overruns": self.overruns, "send_errors": self.send_errors,
                               "recv_errors": self.recv_errors}
        if self.mode == "lockstep":
            out["lockstep_wait_timeouts"] = self.lockstep_wait_timeouts
            out["lockstep_duplicates"] = self.lockstep_duplicates
        if self.wake_lateness.n:
            out["wake_lateness_us"] = self.wake_lateness.summary()
            out["send_lateness_us"] = self.send_lateness.summary()
            out["send_lateness_histogram_us"] = self.send_lateness.histogram()
        out.update(self.stats)
        return out


def _send_all(bus: can.BusABC, frames: list[can.Message], result: RunResult) -> None:
    for frame in frames:
        try:
            bus.send(frame)
        except can.CanOperationError as error:
            result.send_errors += 1
            if result.send_errors == 1 or result.send_errors % 1000 == 0:
                import sys

                print(f"eps-sim: send failed ({result.send_errors} so far): {error}",
                      file=sys.stderr)


def _recv(bus: can.BusABC, timeout_s: float, result: RunResult) -> can.Message | None:
    """``bus.recv``; an interface that fails (SocketCAN: ENETDOWN when it goes down) is
    counted and waited out, as an ECU rides out a bus problem, instead of ending the run."""
    try:
        return bus.recv(timeout=timeout_s)
    except can.CanOperationError as error:
        result.recv_errors += 1
        if result.recv_errors == 1 or result.recv_errors % 1000 == 0:
            import sys

            print(f"eps-sim: receive failed ({result.recv_errors} so far): {error}",
                  file=sys.stderr)
        time.sleep(0.001 if timeout_s <= 0.0 else min(timeout_s, 0.01))
        return None


def _should_stop(ecu: SimulatedEcu, duration_s: float | None, until_scenario_end: bool,
                 stop: Callable[[], bool] | None) -> bool:
    if duration_s is not None and ecu.t_s >= duration_s - 1e-12:
        return True
    if until_scenario_end and ecu.finished:
        return True
    return stop is not None and stop()


def _periods_left(ecu: SimulatedEcu, duration_s: float | None,
                  until_scenario_end: bool) -> int:
    """How many periods a late wake-up may advance the plant by without running past the
    requested duration or the scenario's end (at least 1; a large number when neither
    bounds it)."""
    left = 1 << 62
    if duration_s is not None:
        left = round((duration_s - ecu.t_s) / ecu.period_s)
    ts, end = ecu.scenario_t_s, ecu.scenario.duration_s
    if until_scenario_end and ts is not None and end is not None:
        left = min(left, round((end - ts) / ecu.period_s))
    return max(1, left)


def _log_period(ecu: SimulatedEcu, log: SimStateLog | None, t_ns: int) -> None:
    if log is not None:
        log.period(ecu, t_ns)


def _finish(ecu: SimulatedEcu, result: RunResult, started: float) -> RunResult:
    result.periods = ecu.period_index
    result.sim_time_s = ecu.t_s
    result.wall_time_s = time.monotonic() - started
    s = ecu.stats
    result.stats = {"commands_valid": s.commands_valid,
                    "commands_inactive": s.commands_inactive,
                    "command_timeout_periods": s.timeout_periods,
                    "frames_sent": s.frames_sent,
                    "max_abs_motor_torque_req_nm": s.max_abs_motor_torque_req_nm,
                    "command_rx_health": ecu.parser.health["EPS_MotorTorqueCmd"].as_dict(),
                    "faults_injected": dict(s.fault_counts)}
    return result


def run_realtime(ecu: SimulatedEcu, bus: can.BusABC, *, duration_s: float | None = None,
                 until_scenario_end: bool = False, spin_us: int | None = None,
                 stop: Callable[[], bool] | None = None, log: SimStateLog | None = None,
                 progress: Callable[[str], None] | None = None) -> RunResult:
    """Run the ECU on ``bus`` against the wall clock (see the module docstring).

    Parameters
    ----------
    ecu : SimulatedEcu
    bus : can.BusABC
        Any python-can bus; the caller owns it (and its real-time settings).
    duration_s : float, optional
        Simulation time to run [s]; None: until ``stop`` or the scenario end.
    spin_us : int, optional
        Busy-wait before each deadline [us]; default
        :func:`eps_rt.rt.default_spin_us` of the period.
    progress : callable, optional
        Receives a one-line status about every 5 s.
    """
    result = RunResult("realtime")
    period_ns = round(ecu.period_s * 1e9)
    if spin_us is None:
        from eps_rt.rt import default_spin_us

        spin_us = default_spin_us(ecu.period_s)
    ticker = Ticker(period_ns, spin_ns=spin_us * 1000)
    pending = ecu.frames()
    started = time.monotonic()
    next_progress = started + 5.0
    monotonic_ns = time.monotonic_ns
    next_flush_index = 50       # hand the batch over every 50 periods, skipped ones included
    try:
        while not _should_stop(ecu, duration_s, until_scenario_end, stop):
            tick = ticker.wait()
            result.wake_lateness.add(tick.lateness_ns)
            if pending:
                _send_all(bus, pending[:1], result)
                result.send_lateness.add(monotonic_ns() - tick.deadline_ns)
                _send_all(bus, pending[1:], result)
            while (msg := _recv(bus, 0.0, result)) is not None:
                ecu.receive(msg)
            ecu.latch()
            _log_period(ecu, log, tick.wake_ns)
            periods = min(1 + tick.missed, _periods_left(ecu, duration_s, until_scenario_end))
            ecu.advance(periods)
            result.overruns += tick.missed
            pending = ecu.frames()
            if log is not None and ecu.period_index >= next_flush_index:
                next_flush_index = (ecu.period_index // 50 + 1) * 50
                log.flush()
            if progress is not None and tick.wake_ns * 1e-9 >= next_progress:
                next_progress += 5.0
                progress(f"t = {ecu.t_s:.1f} s, overruns {result.overruns}, "
                         f"commands {ecu.stats.commands_valid}")
    except can.CanError as error:
        raise BusError(f"CAN bus failed: {error}") from error
    return _finish(ecu, result, started)


def run_lockstep(ecu: SimulatedEcu, bus: can.BusABC, *, duration_s: float | None = None,
                 until_scenario_end: bool = False, wait_timeout_s: float = 1.0,
                 stop: Callable[[], bool] | None = None, log: SimStateLog | None = None,
                 progress: Callable[[str], None] | None = None) -> RunResult:
    """Run the ECU on ``bus`` one period per received command (see the module docstring).

    Parameters
    ----------
    wait_timeout_s : float
        Wall time to wait for a period's command before advancing without it [s].
    """
    result = RunResult("lockstep")
    started = time.monotonic()
    last_command: bytes | None = None
    next_progress = started + 5.0
    try:
        while not _should_stop(ecu, duration_s, until_scenario_end, stop):
            # the period's records carry the time its frames went out (as in real time, the
            # wake), not the time its command came back: a fault_on logged after the service
            # had reacted to the frames it describes misled whoever lined the logs up
            period_ns = time.monotonic_ns()
            _send_all(bus, ecu.frames(), result)
            deadline = time.monotonic() + wait_timeout_s
            got_command = False
            while not got_command:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    result.lockstep_wait_timeouts += 1
                    break
                msg = _recv(bus, min(remaining, 0.1), result)
                if msg is None:
                    if stop is not None and stop():
                        break
                    continue
                ecu.receive(msg)
                if (msg.arbitration_id == COMMAND_ID and not msg.is_extended_id
                        and not msg.is_error_frame):
                    payload = bytes(msg.data)
                    # a copy of the previous period's command (same counter, same bytes) is
                    # not this period's answer: counting it would step the plant twice
                    got_command = payload != last_command
                    if got_command:
                        last_command = payload
                    else:
                        result.lockstep_duplicates += 1
            while (msg := _recv(bus, 0.0, result)) is not None:   # came with it
                ecu.receive(msg)
            _log_period(ecu, log, period_ns)
            ecu.advance()
            ecu.latch()
            if progress is not None and time.monotonic() >= next_progress:
                next_progress += 5.0
                progress(f"t = {ecu.t_s:.1f} s (lockstep), commands {ecu.stats.commands_valid}")
    except can.CanOperationError as error:
        raise BusError(f"CAN bus failed: {error}") from error
    return _finish(ecu, result, started)


def percentile_text(stats: LatencyStats) -> str:
    """``p50 / p99 / p99.9 / max`` in microseconds, one line."""
    s = stats.summary()
    if not s["n"]:
        return "no samples"
    return (f"p50 {s['p50_us']:.0f} / p99 {s['p99_us']:.0f} / p99.9 {s['p999_us']:.0f} / "
            f"max {s['max_us']:.0f} us over {s['n']} periods")

