"""``eps-rt hil``: run a manoeuvre against whatever is on the bus, log it, evaluate it.

The HIL runner is the bench's supervisor (the ``SUPERVISOR`` node of ``dbc/eps.dbc``): it
sends ``EPS_TorqueReference`` from the manoeuvre's r(t) every ``reference_period_s`` on
absolute deadlines (:class:`eps_rt.timing.Ticker`), and records every frame on the bus to an
MCAP log through the logger process (:class:`eps_rt.logger.LogClient`: ``/can/rx``,
``/can/tx``, ``/eps/event``), while a service (``eps-rt run --reference can``) closes the loop
with an ECU, the simulator (``eps-sim run``) or hardware. It needs nothing but the bus: the
service and the ECU may run anywhere.

Sequence: listen ``probe_s`` for the ECU's EPS_TorqueSensor (none: a one-line error naming
what to start) and the service's EPS_ControllerStatus (another node's EPS_TorqueReference:
refused, the service would stop on two streams' counters); then, for the reference manoeuvres
of Table 2, a settle time (``settle_s``, default :data:`SETTLE_S`, event ``settle_start``) at
the manoeuvre's initial reference, ``ReferenceValid = 1``: the service arms on its first frame
and the loop settles from that activation before the manoeuvre begins, so the manoeuvre
starts from a loop that has run, not from the instant it armed (where the executor's
bumpless start once bumped the torque by up to 0.5 Nm for about 0.5 s, in the step's first
0.1 s and its figures; 15-20 mNm since it was fixed). Then t = 0
(event ``manoeuvre_start``) is the manoeuvre's first reference frame. The disturbance
manoeuvres have no settle time: a simulator whose scenario starts ``on_reference``
(``eps-sim run --scenario steer_step_20deg``) starts its disturbance clock on the first valid
reference frame, which is their t = 0. After ``duration_s`` the runner withdraws the reference
(``ReferenceValid = 0`` for ``tail_s``), so the service ramps down. A run stopped by SIGINT
(Ctrl-C), SIGTERM or SIGHUP withdraws the reference the same way, logs an ``/eps/event`` of kind
``interrupted`` (detail: ``SIGINT during sine_1hz``) and then raises
:class:`KeyboardInterrupt` (:class:`Terminated` for SIGTERM and SIGHUP) to its caller.

The log is evaluated by :mod:`eps_rt.hileval` (the same code serves ``eps-rt report`` on
a HIL log).
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from eps_rt.echo import EchoFilter, echoes_own_frames
from eps_rt.errors import BusError

SENSOR_ID, STATUS_ID, REFERENCE_ID, ANGLE_ID = 0x0A0, 0x1A0, 0x0B0, 0x3A1
SETTLE_S = 1.0
"""Default settle time of the reference manoeuvres [s]: twice the activation transient once
measured on the real-time bench (0.27-0.51 Nm, down to 15-25 mNm within about 0.5 s, from the
executor's bumpless start before 5cabd8b; 15-20 mNm throughout since)."""
MAX_SETTLE_S = 60.0


class Terminated(KeyboardInterrupt):
    """SIGTERM (or SIGHUP: the terminal or ssh session of the run closed) during a manoeuvre:
    raised like Ctrl-C's KeyboardInterrupt, so the run ends through the same withdrawal and
    the same ``interrupted`` exit of the command line."""

    def __init__(self, signal_name: str = "SIGTERM") -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


#: The signals a run withdraws its reference for; SIGHUP's default action would end the
#: runner with the reference still valid on the bus (the service tracking it until its
#: timeout) and the log unfinished.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@dataclass
class HilRun:
    """What the real-time part did."""

    manoeuvre: str
    reference_frames: int = 0
    frames_received: int = 0
    overruns: int = 0
    send_errors: int = 0
    wall_time_s: float = 0.0


def _now() -> int:
    return time.monotonic_ns()


class HilRunner:
    """Supervisor of one manoeuvre on a bus (module docstring).

    Parameters
    ----------
    bus : can.BusABC
        The bench bus (the caller owns it).
    manoeuvre : str
        A name of :data:`eps_rt.manoeuvres.MANOEUVRES`.
    log : eps_rt.logger.LogClient, optional
        Where frames and events go.
    reference_period_s : float
        Reference frame period [s] (default 1 ms: a 10 ms hold would alone cost 0.19 Nm of
        the 3 Hz sine's 0.2 Nm budget).
    spin_us : int, optional
        Busy-wait before each deadline [us]; default
        :func:`eps_rt.rt.default_spin_us` of the period.
    tail_s : float
        How long ReferenceValid = 0 is sent after the manoeuvre [s].
    settle_s : float, optional
        Settle time before t = 0 at the initial reference [s]: default :data:`SETTLE_S` for
        the reference manoeuvres of Table 2 and 0 for the disturbance ones, which refuse any
        other (their disturbance clock starts at the first valid reference frame).

    Raises
    ------
    ConfigError
        A reference period outside (0, 10] ms, or a settle time outside [0, 60] s or given
        to a disturbance manoeuvre.
    """

    def __init__(self, bus: can.BusABC, manoeuvre: str, *, log: Any = None,
                 reference_period_s: float = 0.001, spin_us: int | None = None,
                 tail_s: float = 0.1, settle_s: float | None = None) -> None:
        from eps_rt.codec import Packer
        from eps_rt.manoeuvres import get_manoeuvre

        if not 0.0 < reference_period_s <= 0.01:
            from eps_rt.errors import ConfigError

            raise ConfigError(f"reference period {reference_period_s * 1e3:g} ms outside "
                              "(0, 10] ms (the contract asks for >= 100 Hz)")
        self.manoeuvre = get_manoeuvre(manoeuvre)
        self.settle_s = settle_time(self.manoeuvre.name, settle_s)
        self.bus = bus
        self.echo = EchoFilter() if echoes_own_frames(bus) else None
        self.log = log
        self.period_ns = round(reference_period_s * 1e9)
        from eps_rt.rt import default_spin_us

        self.spin_us = default_spin_us(reference_period_s) if spin_us is None else spin_us
        self.tail_s = tail_s
        self.packer = Packer()
        self.start_ns: int | None = None
        self._stop_signal: int | None = None
        """A signal of `STOP_SIGNALS` noted by :meth:`run`'s handlers, raised at the next
        tick."""
        self.result = HilRun(manoeuvre)

    def _event(self, now_ns: int, kind: str, detail: str) -> None:
        if self.log is not None:
            t_s = 0.0 if self.start_ns is None else (now_ns - self.start_ns) * 1e-9
            self.log.event(now_ns, t_s, -1, kind, detail, "")

    def _drain(self) -> list[can.Message]:
        got = []
        recv = self.bus.recv
        while True:
            try:
                msg = recv(timeout=0.0)
            except can.CanOperationError as error:
                raise BusError(f"CAN bus failed while running the manoeuvre: {error}") from error
            if msg is None:
                return got
            if self.echo is not None and self.echo.is_echo(msg):
                continue
            now = _now()
            if self.log is not None:
                self.log.frame(now, msg, False)
            got.append(msg)

    def probe(self, listen_s: float = 0.5) -> dict[str, int]:
        """Listen without sending; count frames per ID; raise if no ECU is on the bus.

        Raises
        ------
        BusError
            No EPS_TorqueSensor frame within ``listen_s``; or EPS_TorqueReference frames
            from another node (a second supervisor: the service would take both streams
            and stop on their mixed AliveCounters).
        """
        counts: dict[int, int] = {}
        end = time.monotonic() + listen_s
        while time.monotonic() < end:
            for msg in self._drain():
                counts[msg.arbitration_id] = counts.get(msg.arbitration_id, 0) + 1
            time.sleep(0.001)
        self.result.frames_received += sum(counts.values())
        if SENSOR_ID not in counts:
            if STATUS_ID in counts:     # the service is there: only the ECU is missing
                raise BusError(f"no EPS_TorqueSensor on the bus within {listen_s:g} s, though "
                               f"the service's EPS_ControllerStatus is: start the ECU or the "
                               f"simulator (eps-sim run)")
            raise BusError(f"no EPS_TorqueSensor on the bus within {listen_s:g} s: start the "
                           "ECU or the simulator (eps-sim run) and the service "
                           "(eps-rt run --reference can)")
        if REFERENCE_ID in counts:   # this runner has sent none yet (its echoes are skipped)
            raise BusError(f"another node sends EPS_TorqueReference on the bus "
                           f"({counts[REFERENCE_ID]} frames within {listen_s:g} s, before this "
                           f"runner sent any): the service would take two references and stop "
                           f"on their mixed counters (E2E_ERRORS); stop the other supervisor "
                           f"(eps-sim run --scenario step_1nm_reference publishes its own: give "
                           f"the simulator another scenario)")
        return counts

    def _send(self, value_nm: float, valid: int) -> None:
        msg = self.packer.pack("EPS_TorqueReference",
                               {"SteeringTorqueReference": value_nm, "ReferenceValid": valid})
        try:
            self.bus.send(msg, timeout=0)
        except can.CanOperationError:
            self.result.send_errors += 1
            return
        if self.echo is not None:
            self.echo.sent(msg)
        if self.log is not None:
            msg.timestamp = time.time()
            self.log.frame(_now(), msg, True)
        self.result.reference_frames += 1

    def run(self, progress: Callable[[str], None] | None = None) -> HilRun:
        """Send the manoeuvre in real time; drain and log everything received.

        Raises
        ------
        KeyboardInterrupt
            SIGINT during the manoeuvre (:class:`Terminated`: SIGTERM, handled while this
            runs on the main thread), after the reference was withdrawn and the
            ``interrupted`` event logged.
        """
        main = threading.current_thread() is threading.main_thread()
        self._stop_signal = None

        def note(signum: int, frame: Any) -> None:
            # only noted: raised at the next tick (_check_stop). Raised here, the exception
            # could leave python-can's virtual-bus queue with its lock held, and the withdraw
            # of _interrupted (and every other user of that bus) waited for it for ever
            self._stop_signal = signum

        previous = {sig: signal.signal(sig, note) for sig in STOP_SIGNALS} if main else {}
        try:
            return self._run(progress)
        except KeyboardInterrupt as stop:
            self._interrupted(stop.signal_name if isinstance(stop, Terminated) else "SIGINT",
                              main)
            raise
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, signal.SIG_DFL if handler is None else handler)

    def _check_stop(self) -> None:
        """Raise the signal noted since the last tick: SIGINT as KeyboardInterrupt, SIGTERM and
        SIGHUP as :class:`Terminated`."""
        signum = self._stop_signal
        if signum is not None:
            self._stop_signal = None
            if signum == signal.SIGINT:
                raise KeyboardInterrupt()
            raise Terminated(signal.Signals(signum).name)

    def _interrupted(self, signal_name: str, main: bool) -> None:
        """Log the interruption and withdraw the reference (``ReferenceValid = 0`` for
        ``tail_s``, as after the manoeuvre), ignoring further SIGINT/SIGTERM meanwhile."""
        if self.start_ns is None:              # nothing sent yet: nothing to withdraw
            return
        now_ns = _now()
        m = self.manoeuvre
        self._event(now_ns, "interrupted", f"{signal_name} during {m.name}")
        held = [(sig, signal.signal(sig, signal.SIG_IGN)) for sig in STOP_SIGNALS] if main else []
        try:
            period_s = self.period_ns * 1e-9
            for _ in range(max(1, round(self.tail_s / period_s))):
                self._send(0.0, 0)
                self.result.frames_received += len(self._drain())
                time.sleep(period_s)
        finally:
            for sig, handler in held:
                signal.signal(sig, signal.SIG_DFL if handler is None else handler)

    def _run(self, progress: Callable[[str], None] | None) -> HilRun:
        from eps_rt.timing import Ticker

        m = self.manoeuvre
        dt_s = self.period_ns * 1e-9
        n_ref = math.floor(m.duration_s / dt_s + 1e-9) + 1
        n_tail = max(1, round(self.tail_s / dt_s))
        n_settle = round(self.settle_s / dt_s)
        reference = np.clip(m.reference_nm(np.arange(n_ref) * dt_s), -10.0, 10.0)
        ticker = Ticker(self.period_ns, spin_ns=self.spin_us * 1000)
        wall0 = time.monotonic()
        next_progress = wall0 + 5.0
        first, started, ended = None, False, False
        while True:
            tick = ticker.wait()
            self._check_stop()
            if first is None:          # the settle time starts at this deadline, t = 0
                first = tick.index + n_settle   # n_settle deadlines later, however late
                self.start_ns = tick.deadline_ns + n_settle * self.period_ns  # the wake-up
                if n_settle:
                    self._event(tick.deadline_ns, "settle_start",
                                f"{m.name}: {self.settle_s:g} s at {reference[0]:g} Nm")
            else:
                self.result.overruns += tick.missed
            k = tick.index - first     # grid index: a missed deadline skips its sample
            if k >= n_ref + n_tail:
                break
            if k >= 0 and not started:
                started = True
                self._event(self.start_ns, "manoeuvre_start", m.name)
            if k < 0:
                self._send(float(reference[0]), 1)
            elif k < n_ref:
                self._send(float(reference[k]), 1)
            else:
                if not ended:
                    ended = True
                    self._event(self.start_ns + n_ref * self.period_ns, "manoeuvre_end",
                                m.name)
                self._send(0.0, 0)
            self.result.frames_received += len(self._drain())
            if progress is not None and time.monotonic() >= next_progress:
                next_progress += 5.0
                progress(f"{m.name}: settling, {-k * dt_s:.1f} s to t = 0" if k < 0 else
                         f"{m.name}: {k * dt_s:.1f} of {m.duration_s:g} s")
        end = time.monotonic() + 0.05
        while time.monotonic() < end:          # the last answers
            self._check_stop()
            self.result.frames_received += len(self._drain())
            time.sleep(0.001)
        self.result.wall_time_s = time.monotonic() - wall0
        return self.result



def settle_time(manoeuvre: str, settle_s: float | None) -> float:
    """The settle time of ``manoeuvre`` [s] (`HilRunner`'s ``settle_s``), checked."""
    from eps_rt.errors import ConfigError
    from eps_rt.manoeuvres import TABLE2_MANOEUVRES

    tracking = manoeuvre in TABLE2_MANOEUVRES
    if settle_s is None:
        return SETTLE_S if tracking else 0.0
    if not (math.isfinite(settle_s) and 0.0 <= settle_s <= MAX_SETTLE_S):
        raise ConfigError(f"--settle {settle_s:g}: must be within 0..{MAX_SETTLE_S:g} s")
    if settle_s and not tracking:
        raise ConfigError(f"--settle with {manoeuvre}: its disturbance comes from the ECU's "
                          "scenario, whose clock starts at the first valid reference frame "
                          "(on_reference), so a settle time would put the disturbance before "
                          "t = 0; the reference manoeuvres take it: "
                          + ", ".join(TABLE2_MANOEUVRES))
    return float(settle_s)


def open_hil_log(path: str | Path, manoeuvre: str, settings: dict[str, Any]) -> Any:
    """The logger process for a HIL run: frames and events, ``eps_rt`` metadata."""
    from eps_rt import mcaplog
    from eps_rt.logger import LogClient
    from eps_rt.resources import dbc_path

    metadata = mcaplog.build_metadata(
        {"hil": settings}, controller_name="", controller_sha256="",
        dbc_sha256=mcaplog.sha256_file(dbc_path()),
        extra={"source": "eps-rt hil", "hil.manoeuvre": manoeuvre})
    return LogClient(path, metadata, attachments=[
        (mcaplog.ATTACHMENT_DBC, "text/plain", str(dbc_path()))])
