"""The service: one fixed-rate cycle of CAN I/O around the pure :class:`~eps_rt.core.ControlCore`.

Each :meth:`Service.cycle`:

1. drains the receive queue without blocking (``bus.recv(timeout=0)``), drops the bus's
   echoes of the service's own frames (udp_multicast, :mod:`eps_rt.echo`), hands every frame
   to the logger, checks it with the codec's :class:`~eps_rt.codec.Parser` and keeps the newest
   valid, status-OK sample of torque, rotor velocity and CAN reference with the cycle it came
   in (its age in cycles); error frames (bus-off), ``CanOperationError`` and the previous
   cycle's failed sends become fault bits;
2. takes the reference (CAN, or a built-in profile started at the first ACTIVE cycle);
3. runs the core (safety state, controller, limits, stop ramp);
4. sends EPS_MotorTorqueCmd with ``send(timeout=0)`` (a full transmit queue is a fault, never
   a wait) and EPS_ControllerStatus once per ``rate / status_rate_hz`` cycles (a fraction:
   the first cycle of each slot, so 100 Hz at any loop rate);
5. pushes the cycle record and any events into the logger's shared-memory rings.

:meth:`Service.cycle` takes the time from its caller, so the simulator can drive the service
in lockstep on python-can's virtual bus (``eps-rt demo``); :meth:`Service.run` is the
real-time loop (:mod:`eps_rt.loop`). Console messages (state changes, refused real-time
settings) go through a reporter thread, never written from the loop itself.

This module holds the cycle itself, the send side and stopping. The other parts of
:class:`Service` are base classes in their own modules, so the cycle reads their state as its
own attributes (no lookup or call added to the 1 kHz path): the receive side (step 1: drain,
echo filter, samples, backlog) is :mod:`eps_rt.servicerx`; the run's statistics (lateness,
compute, phase accounting, state counts, `Service.summary`) are :mod:`eps_rt.servicestats`;
events, the console reporter and the once-per-status-period housekeeping (progress line,
log-drop events, a dead log writer) are :mod:`eps_rt.serviceevents`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import can

from eps_rt.codec import Packer, Parser, load_dbc
from eps_rt.config import Config
from eps_rt.core import (  # noqa: F401 (build_core: API)
    COMMAND_MESSAGE,
    COMMAND_SIGNAL,
    ControlCore,
    CoreInputs,
    build_core,
)
from eps_rt.logger import open_log  # noqa: F401 (re-exported: the service's API)
from eps_rt.references import CanReference, Profile, parse_reference
from eps_rt.safety import Fault, State, fault_code, fault_names
from eps_rt.serviceevents import Housekeeping, Reporter
from eps_rt.servicerx import REFERENCE, SENSOR, VELOCITY, ReceiveSide
from eps_rt.servicestats import (  # noqa: F401 (PHASES re-exported: the summary's phases)
    CONTROL,
    ENCODE,
    LOG,
    PHASES,
    SEND,
    RunStatistics,
)
from eps_rt.timing import next_slot_start

_thread_time_ns = time.thread_time_ns

STATUS = "EPS_ControllerStatus"
_pc = time.perf_counter_ns
_ACTIVE, _SAFE_STOP, _FAULT = State.ACTIVE, State.SAFE_STOP, State.FAULT
ENOBUFS = 105


@dataclass(slots=True)
class CycleRecord:
    """What one cycle did (returned by :meth:`Service.cycle`; the log has the full record).

    Attributes
    ----------
    cycle : int
        Grid index of the cycle.
    t_s : float
        Scheduled time since start [s].
    torque_ref_nm, torque_nm, rotor_velocity_radps : float
        Inputs as used (NaN: none).
    motor_torque_cmd_nm : float
        Command sent [Nm].
    control_active : bool
        ControlActive sent.
    state : State
        Safety state after the cycle.
    faults : int
        Fault bits.
    compute_us : float
        Time spent in the cycle [µs], from the wake-up to the log hand-off of its record.
    """

    cycle: int
    t_s: float
    torque_ref_nm: float
    torque_nm: float
    rotor_velocity_radps: float
    motor_torque_cmd_nm: float
    control_active: bool
    state: State
    faults: int
    compute_us: float


class Service(ReceiveSide, RunStatistics, Housekeeping):
    """The EPS torque-control service on one CAN bus.

    Parameters
    ----------
    config : Config
        Effective configuration (:func:`eps_rt.config.load_config`).
    bus : can.BusABC
        An open python-can bus (the caller owns and shuts it down).
    artifact : Artifact
        Validated controller (``eps_rt.artifact.load_artifact``).
    reference : Profile or CanReference, optional
        Default: parsed from ``service.reference``.
    log : LogClient, optional
        Logger rings (:class:`eps_rt.logger.LogClient`); None logs nothing.
    reporter : Reporter, optional
        Console messages; default a quiet one (library use).
    start_ns : int, optional
        Monotonic time of cycle 0 [ns]; default the first :meth:`cycle`'s ``now_ns``.
    progress_s : float
        Print a status line through ``reporter`` this often [s]; 0 never.

    Raises
    ------
    ConfigError, ArtifactError
        Inconsistent limits or an artifact whose dt is not the loop period.
    """

    def __init__(self, config: Config, bus: can.BusABC, artifact: Any,
                 reference: Profile | CanReference | None = None, *, log: Any = None,
                 reporter: Reporter | None = None, start_ns: int | None = None,
                 progress_s: float = 0.0) -> None:
        from eps_rt.errors import ArtifactError

        self.config = config
        self.bus = bus
        self.artifact = artifact
        if abs(artifact.dt_s - config.dt_s) > 1e-9 * config.dt_s:
            raise ArtifactError(f"controller {artifact.name}: dt = {artifact.dt_s:g} s but the "
                                f"loop runs at {config.rate_hz:g} Hz (dt = {config.dt_s:g} s)")
        db = load_dbc(config["service.dbc"] or None)
        self.packer = Packer(db)
        self._overruns_max = int(min(self.packer.sendable_range(STATUS, "LoopOverruns")[1],
                                     65535.0))
        """Where the status frame's LoopOverruns saturates: 65535, or below where the DBC's
        signal ends (a user DBC with fewer bits), since the packer refuses a larger value."""
        self.core = build_core(config, artifact)
        self.executor = self.core.executor
        self.reference = (reference if reference is not None
                          else parse_reference(config["service.reference"], config.dt_s))
        # EPS_TorqueReference only where the reference comes from CAN: with a built-in
        # profile another node's broken reference frames must not count toward the E2E stop
        parser = Parser(db, messages=[SENSOR, VELOCITY]
                        + ([REFERENCE] if self.reference.is_can else []))
        self.log = log
        self.period_ns = config.period_ns
        self.start_ns = start_ns
        status_period = Fraction(config.rate_hz) / Fraction(config["service.status_rate_hz"])
        self._status_period_k = status_period
        """Cycles per status slot as an exact fraction (`eps_rt.timing.next_slot_start`):
        12.5 at 1250 Hz, so the status frame keeps its rate (100 Hz) at a loop rate that is no
        multiple of it; a whole number of cycles (rounded) sent 104.2 Hz there."""
        self.status_every = max(1, round(status_period))
        """Cycles per status slot, rounded (the progress line's period is a whole number)."""
        self._next_status_k = 0
        """First grid index of the next status slot: the status frame (and housekeeping) is
        due at the first cycle at or after it, so a loop that skips grid indices (overruns,
        ``--sync`` behind a slower ECU) still sends one per slot."""
        self._init_housekeeping(reporter, progress_s)
        self.log_frames = bool(config["log.frames"]) and log is not None
        self._init_statistics()
        self.tx_errors = 0
        self._init_receive(parser)
        self._pending_faults = 0          # from last cycle's sends, for this cycle's core
        self._active_k = -1
        self._rejected_total = 0
        self.last: CycleRecord | None = None
        self._stop_calls = 0                # stop() calls: a later one may abort the ramp
        self._first_stop_ns = 0
        self._stop_requested = False
        self._abort = False

    # -- send side ------------------------------------------------------------------------
    def _send(self, msg: can.Message, now_ns: int, timeout_s: float = 0.0) -> int:
        """Send (without waiting in the loop); the fault bits of a failure (next cycle)."""
        msg.timestamp = time.time()
        phase_ns = self.phase_ns
        t_ns = _pc()
        try:
            self.bus.send(msg, timeout=timeout_s)
        except can.CanOperationError as error:
            phase_ns[SEND] += _pc() - t_ns      # a failed send is still time in send
            self.tx_errors += 1
            text = str(error).lower()
            full = "buffer full" in text or getattr(error, "error_code", None) == ENOBUFS
            return int(Fault.TX_BUFFER_FULL if full else Fault.BUS_ERROR)
        except can.CanError:
            phase_ns[SEND] += _pc() - t_ns
            self.tx_errors += 1
            return int(Fault.BUS_ERROR)
        if self.echo is not None:
            self.echo.sent(msg)
        t1_ns = _pc()
        phase_ns[SEND] += t1_ns - t_ns
        if self.log_frames:
            self.log.frame(now_ns, msg, True)
            phase_ns[LOG] += _pc() - t1_ns
        return 0

    # -- one cycle --------------------------------------------------------------------------
    def cycle(self, now_ns: int, index: int | None = None, deadline_ns: int | None = None,
              missed: int = 0) -> CycleRecord:
        """Run one cycle at time ``now_ns`` (monotonic ns, or the simulator's clock).

        Parameters
        ----------
        now_ns : int
            Wake-up time [ns].
        index : int, optional
            Grid index of the deadline; default from ``now_ns`` and the start.
        deadline_ns : int, optional
            The deadline [ns] (lateness = ``now_ns - deadline_ns``); default ``now_ns``.
        missed : int
            Deadlines skipped before this one (overruns).
        """
        t0, c0 = time.perf_counter_ns(), _thread_time_ns()
        if self.start_ns is None:
            self.start_ns = now_ns
        if index is None:
            index = max(self.last.cycle + 1 if self.last else 0,
                        round((now_ns - self.start_ns) / self.period_ns))
        if deadline_ns is None:
            deadline_ns = now_ns
        k = index
        self.overruns += missed
        faults = self._pending_faults | (Fault.LOOP_OVERRUN if missed else 0)
        faults |= self._drain(k, now_ns)
        phase_ns = self.phase_ns
        t1_ns = _pc()
        rejected = sum(h.rejected for h in self.parser.health.values())
        rx_rejected, self._rejected_total = rejected - self._rejected_total, rejected
        ref = self.reference
        if ref.is_can:
            r, ref_age, ref_valid = self._ref, (k - self._ref_k if self._ref_k >= 0 else -1), \
                self._ref_valid
        else:
            r = ref.at_tick(k - self._active_k if self._active_k >= 0 else 0)
            ref_age, ref_valid = 0, True
        inputs = CoreInputs(
            r, self._torque, self._velocity,
            k - self._torque_k if self._torque_k >= 0 else -1,
            k - self._velocity_k if self._velocity_k >= 0 else -1,
            ref_age, ref_valid, int(faults), rx_rejected)
        out = self.core.step(k, inputs)
        t2_ns = _pc()
        phase_ns[CONTROL] += t2_ns - t1_ns
        if out.state is not out.previous_state:
            if out.state is _ACTIVE and self._active_k < 0:
                self._active_k = k
            why = fault_names(out.stop or out.faults)
            self.event("state", f"{out.previous_state.name} -> {out.state.name}"
                       + (f" ({why})" if why else ""), k, now_ns)
            t2_ns = _pc()                         # (the rare event is no cycle's encode)
        u = out.motor_torque_cmd_nm
        cmd = self.packer.pack(COMMAND_MESSAGE, {COMMAND_SIGNAL: u,
                                         "ControlActive": 1 if out.control_active else 0})
        phase_ns[ENCODE] += _pc() - t2_ns
        sent_faults = self._send(cmd, now_ns)
        if k >= self._next_status_k:
            self._next_status_k = next_slot_start(k, self._status_period_k)
            sent_faults |= self._send_status(now_ns)
            self._housekeeping(k, now_ns)
        self._pending_faults = sent_faults
        t_s = (deadline_ns - self.start_ns) * 1e-9
        lateness_ns = now_ns - deadline_ns
        # the logged compute_us cannot contain its own record's hand-off; the statistics
        # (summary, eps-rt bench) do: receive to log hand-off, as issue 4 defines the cycle
        t3_ns = time.perf_counter_ns()
        compute_ns = t3_ns - t0
        if self.log is not None:
            self.log.cycle(now_ns, k, t_s, lateness_ns * 1e-3, compute_ns * 1e-3, r,
                           inputs.torque_nm, inputs.rotor_velocity_radps,
                           inputs.torque_age_ticks, inputs.velocity_age_ticks, ref_age,
                           inputs.input_faults, rx_rejected, ref_valid, out.control_active,
                           int(out.state), 0, out.controller_torque_nm, u, out.faults,
                           self.overruns, self.log.drops)
            t4_ns = time.perf_counter_ns()
            phase_ns[LOG] += t4_ns - t3_ns
            compute_ns = t4_ns - t0
        self.compute_cpu.add(_thread_time_ns() - c0)
        self.lateness.add(lateness_ns)
        self.compute.add(compute_ns)
        self.cycles += 1
        self.state_cycles[out.state] += 1
        record = CycleRecord(k, t_s, r, inputs.torque_nm, inputs.rotor_velocity_radps, u,
                             out.control_active, out.state, out.faults, compute_ns * 1e-3)
        self.last = record
        return record

    def _send_status(self, now_ns: int, timeout_s: float = 0.0) -> int:
        monitor = self.core.monitor
        t_ns = _pc()
        msg = self.packer.pack(STATUS, {"State": int(monitor.state),
                                        "FaultCode": fault_code(monitor.first_fault),
                                        "LoopOverruns": min(self.overruns, self._overruns_max)})
        self.phase_ns[ENCODE] += _pc() - t_ns
        return self._send(msg, now_ns, timeout_s)

    # -- stopping ---------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Begin the shutdown: ramp to 0 Nm with ControlActive = 0, then stop."""
        self.core.request_stop()

    @property
    def stopped(self) -> bool:
        """The shutdown ramp has finished: stopped, 0 Nm commanded."""
        core = self.core
        return (core.monitor.shutdown_requested and core.command_nm == 0.0
                and core.state in (_SAFE_STOP, _FAULT))

    def send_zero(self, timeout_s: float = 0.05) -> None:
        """A last zero-torque command with ControlActive = 0 (and a status frame).

        Called after the loop, so it may wait: each send waits up to ``timeout_s`` for room
        in a full transmit queue (SocketCAN's holds 10 frames) instead of losing the frame.
        """
        now_ns = time.monotonic_ns()
        # after the loop: its encode and send (up to 2 timeout_s waiting for a full queue) are
        # no cycle's compute, so they stay out of the phases `summary` divides by the cycles
        phases = list(self.phase_ns)
        try:
            self._send(self.packer.pack(COMMAND_MESSAGE, {COMMAND_SIGNAL: 0.0,
                                                          "ControlActive": 0}),
                       now_ns, timeout_s)
            self._send_status(now_ns, timeout_s)
        finally:
            self.phase_ns[:] = phases

    def run(self, *, duration_s: float | None = None, realtime: Any = None) -> dict[str, Any]:
        """The real-time loop until :meth:`stop` (or ``duration_s``); see :mod:`eps_rt.loop`."""
        from eps_rt.loop import run_loop

        return run_loop(self, duration_s=duration_s, realtime=realtime)

    def stop(self) -> None:
        """Ask :meth:`run` to stop (signal handlers call this; a later call aborts).

        A second call aborts the ramp (the loop ends at once, still sending the zero
        command) only when it comes ``safety.ramp_time_s`` or more after the first, i.e.
        when the ramp should have ended but has not (a ``--sync`` loop waiting for a silent
        ECU): one Ctrl-C often arrives twice, from the terminal to the process group and
        forwarded by a wrapper, and must not cut the ramp short. Only calls count: a stop
        the loop began itself (``duration_s``) is not a first call.
        """
        now_ns = time.monotonic_ns()
        self._stop_calls += 1
        self._stop_requested = True
        if self._stop_calls == 1:
            self._first_stop_ns = now_ns
        elif now_ns - self._first_stop_ns >= self.config["safety.ramp_time_s"] * 1e9:
            self._abort = True
