"""Safety state machine of the service: INIT, ACTIVE, DEGRADED, SAFE_STOP, FAULT.

Pure logic on integers and flags (no clock, no bus): one :meth:`SafetyMonitor.update` per loop
cycle with the ages of the newest valid samples in cycles and the faults the I/O layer saw, so
the same decisions are re-made bit for bit when a log is replayed (``eps_rt.core``).

States (values as ``EPS_ControllerStatus.State``):

=========== ============================================================== ================
state       meaning                                                        command
=========== ============================================================== ================
INIT        waiting for fresh torque, rotor velocity and reference         0 Nm, inactive
ACTIVE      closed loop, every input fresh                                 controller, active
DEGRADED    closed loop on held samples: a sample older than               controller, active
            ``stale_ticks``, an E2E reject, a bus error, a sensor status
            other than OK, all below their stop thresholds
SAFE_STOP   stopping: ramp the last command to 0 within ``ramp_time_s``     ramp, inactive
FAULT       latched stop (a ``latch`` fault), left only by a restart        ramp, inactive
=========== ============================================================== ================

Transitions (checked in this order each cycle):

============================ ============================================================ ==========
from                         condition                                                    to
============================ ============================================================ ==========
any but FAULT                a fault in ``latch`` (default NaN value, bus-off, internal)  FAULT
INIT, ACTIVE, DEGRADED       stop fault: torque or velocity older than ``timeout_ticks``, SAFE_STOP
                             reference older than ``reference_timeout_ticks`` or
                             withdrawn, ``e2e_max_rejects`` E2E rejects or
                             ``bus_max_errors`` bus errors within ``window_ticks``, a NaN
                             input, ``max_consecutive_overruns`` (0: off), shutdown
INIT                         every input fresh (age <= ``stale_ticks``), no fault         ACTIVE
ACTIVE                       a soft anomaly (see DEGRADED)                                DEGRADED
DEGRADED                     no anomaly for ``degraded_recover_ticks``                    ACTIVE
SAFE_STOP                    ``recovery == "auto"``, ramp finished, no fault for          INIT
                             ``recovery_ticks``, not a shutdown
============================ ============================================================ ==========

A sensor's health (``TorqueSensorStatus``/``RotorVelocityStatus`` not OK) makes its sample
unusable: it does not refresh the sample (the age grows into a timeout) and raises
SENSOR_STATUS as a soft anomaly. ``FaultCode`` on CAN is the first fault latched since the last
recovery (:func:`fault_code`).
"""

from __future__ import annotations

import collections
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from eps_rt.errors import ConfigError


class State(IntEnum):
    """Service state (the ``State`` signal of EPS_ControllerStatus)."""

    INIT = 0
    ACTIVE = 1
    DEGRADED = 2
    SAFE_STOP = 3
    FAULT = 4


_INIT, _ACTIVE, _DEGRADED, _SAFE_STOP, _FAULT = (State.INIT, State.ACTIVE, State.DEGRADED,
                                               State.SAFE_STOP, State.FAULT)
"""Module constants: enum member lookup through the class costs ~0.4 us in Python 3.11."""

class Fault(IntFlag):
    """Fault bits; bit ``k`` is FaultCode ``k + 1`` of the DBC (INTERNAL is code 255)."""

    NONE = 0
    SENSOR_TIMEOUT = 1 << 0
    REFERENCE_TIMEOUT = 1 << 1
    E2E_ERRORS = 1 << 2
    SENSOR_STATUS = 1 << 3
    NAN_VALUE = 1 << 4
    BUS_ERROR = 1 << 5
    BUS_OFF = 1 << 6
    TX_BUFFER_FULL = 1 << 7
    LOOP_OVERRUN = 1 << 8
    SHUTDOWN = 1 << 9
    INTERNAL = 1 << 10


def fault_code(fault: Fault | int) -> int:
    """FaultCode (DBC value table) of the lowest set bit of ``fault``; 0 for none."""
    fault = int(fault)
    if fault == 0:
        return 0
    bit = (fault & -fault).bit_length() - 1
    return 255 if bit == 10 else bit + 1


def fault_names(fault: Fault | int) -> str:
    """``"SENSOR_TIMEOUT|E2E_ERRORS"``-style names of the set bits ("" for none)."""
    return "|".join(f.name for f in Fault if f and int(fault) & f)  # type: ignore[misc]


def parse_faults(names: list[str] | tuple[str, ...], key: str) -> Fault:
    """Fault bits from names (config ``safety.latch``); ConfigError names the bad one."""
    out = Fault.NONE
    for name in names:
        try:
            out |= Fault[str(name).upper()]
        except KeyError:
            known = ", ".join(f.name.lower() for f in Fault if f)  # type: ignore[union-attr]
            raise ConfigError(f"{key}: unknown fault {name!r} (known: {known})") from None
    return out


_NON_SOFT = Fault.SHUTDOWN | Fault.NAN_VALUE | Fault.INTERNAL


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the state machine, in loop cycles (ticks) unless named otherwise.

    Attributes
    ----------
    stale_ticks : int
        A sample older than this is stale: DEGRADED (and INIT will not start).
    timeout_ticks : int
        A torque or velocity sample older than this stops: SAFE_STOP.
    reference_timeout_ticks : int
        A CAN reference older than this stops (built-in profiles never age).
    window_ticks : int
        Sliding window for counting E2E rejects and bus errors.
    e2e_max_rejects, bus_max_errors : int
        Rejects / bus errors within the window that stop (fewer: DEGRADED).
    max_consecutive_overruns : int
        Missed deadlines in a row that stop; 0 disables. Summed over consecutive cycles
        that overran, each counting the deadlines it skipped (the gap in the cycle index),
        so one 100 ms stall at 1 kHz is 100.
    degraded_recover_ticks : int
        Anomaly-free cycles to go from DEGRADED back to ACTIVE.
    ramp_time_s : float
        Time to ramp the command from the torque limit to 0 [s]; a smaller command ramps
        at the same slope, so it reaches 0 sooner.
    recovery : {"never", "auto"}
        Whether SAFE_STOP may re-arm (through INIT) once the faults have cleared.
    recovery_ticks : int
        Fault-free cycles before an automatic re-arm.
    latch : Fault
        Faults that go to FAULT (latched) instead of SAFE_STOP.
    """

    stale_ticks: int = 3
    timeout_ticks: int = 10
    reference_timeout_ticks: int = 50
    window_ticks: int = 100
    e2e_max_rejects: int = 5
    bus_max_errors: int = 3
    max_consecutive_overruns: int = 0
    degraded_recover_ticks: int = 10
    ramp_time_s: float = 0.1
    recovery: str = "never"
    recovery_ticks: int = 1000
    latch: Fault = Fault.NAN_VALUE | Fault.BUS_OFF | Fault.INTERNAL

    def __post_init__(self) -> None:
        for name in ("stale_ticks", "timeout_ticks", "reference_timeout_ticks", "window_ticks",
                     "e2e_max_rejects", "bus_max_errors", "degraded_recover_ticks",
                     "recovery_ticks"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"safety.{name} = {value!r}: must be an integer >= 1")
        if self.stale_ticks > self.timeout_ticks:
            raise ConfigError(f"safety.stale_ticks = {self.stale_ticks} exceeds "
                              f"safety.timeout_ticks = {self.timeout_ticks}")
        if not isinstance(self.max_consecutive_overruns, int) or self.max_consecutive_overruns < 0:
            raise ConfigError(f"safety.max_consecutive_overruns = "
                              f"{self.max_consecutive_overruns!r}: must be an integer >= 0")
        if not self.ramp_time_s > 0.0:
            raise ConfigError(f"safety.ramp_time_s = {self.ramp_time_s!r}: must be > 0 s")
        if self.recovery not in ("never", "auto"):
            raise ConfigError(f"safety.recovery = {self.recovery!r}: choose never or auto")


@dataclass(slots=True)
class SafetyInputs:
    """What the monitor sees in one cycle.

    Attributes
    ----------
    torque_age_ticks, velocity_age_ticks, reference_age_ticks : int
        Cycles since the newest valid (and status-OK) sample; -1 when there was none yet.
    reference_valid : bool
        False when the supervisor withdrew the reference (ReferenceValid = 0).
    input_faults : int
        Fault bits the I/O layer saw this cycle (BUS_ERROR, BUS_OFF, TX_BUFFER_FULL,
        SENSOR_STATUS, LOOP_OVERRUN, SHUTDOWN, NAN_VALUE).
    rx_rejected : int
        Frames of subscribed messages the codec rejected this cycle (E2E, DLC, range).
    """

    torque_age_ticks: int
    velocity_age_ticks: int
    reference_age_ticks: int
    reference_valid: bool
    input_faults: int
    rx_rejected: int


class _WindowCount:
    """Events within the last ``window`` cycles (one deque entry per event cycle)."""

    __slots__ = ("_cycles", "_window")

    def __init__(self, window: int) -> None:
        self._window = window
        self._cycles: collections.deque[int] = collections.deque()

    def add(self, cycle: int, count: int) -> int:
        for _ in range(min(count, 64)):
            self._cycles.append(cycle)
        while self._cycles and self._cycles[0] <= cycle - self._window:
            self._cycles.popleft()
        return len(self._cycles)

    def clear(self) -> None:
        self._cycles.clear()


class SafetyMonitor:
    """The state machine; one :meth:`update` per cycle, before the controller runs.

    Parameters
    ----------
    config : SafetyConfig
        Thresholds.
    """

    def __init__(self, config: SafetyConfig) -> None:
        self.config = config
        self.state = _INIT
        self.faults = 0
        """Fault bits (int): what caused the current stop (latched until re-arm), or the
        current anomalies in DEGRADED."""
        self.first_fault = 0
        """The first stop fault since start or the last re-arm (one bit, int)."""
        self._latch = int(config.latch)
        self._e2e = _WindowCount(config.window_ticks)
        self._bus = _WindowCount(config.window_ticks)
        self._clean_ticks = 0
        self._overruns_in_row = 0
        """Deadlines missed by the overrunning cycles in a row (each cycle's index gap)."""
        self._last_cycle = -1
        self._shutdown = False

    def update(self, cycle: int, inputs: SafetyInputs,
               ramp_done: bool) -> tuple[State, State, int]:
        """Advance one cycle.

        Parameters
        ----------
        cycle : int
            Cycle number (for the sliding windows).
        inputs : SafetyInputs
            This cycle's observations.
        ramp_done : bool
            True when the stop ramp has reached 0 Nm (needed for a re-arm).

        Returns
        -------
        previous, state : State
            State before and after this cycle's transition.
        stop : int
            The stop (or latch) fault bits found this cycle (0 if none).
        """
        cfg = self.config
        previous = self.state
        soft, stop = self._classify(cycle, inputs)
        if self.state is _FAULT:
            self.faults |= stop
            return previous, self.state, stop
        if stop & self._latch:
            self._enter(_FAULT, stop)
        elif stop and self.state is not _SAFE_STOP:
            self._enter(_SAFE_STOP, stop)
        elif self.state is _SAFE_STOP:
            self.faults |= stop
            clean = not stop and not soft
            self._clean_ticks = self._clean_ticks + 1 if clean else 0
            if (cfg.recovery == "auto" and ramp_done and not self.faults & _SHUTDOWN
                    and self._clean_ticks >= cfg.recovery_ticks):
                self.state = _INIT
                self.faults = 0
                self.first_fault = 0
                self._e2e.clear()
                self._bus.clear()
        elif self.state is _INIT:
            if not soft and self._fresh(inputs):
                self.state = _ACTIVE
                self._clean_ticks = 0
        elif soft:
            self.state = _DEGRADED
            self.faults = soft
            self._clean_ticks = 0
        elif self.state is _DEGRADED:
            self._clean_ticks += 1
            if self._clean_ticks >= cfg.degraded_recover_ticks:
                self.state = _ACTIVE
                self.faults = 0
        return previous, self.state, stop

    def _enter(self, state: State, stop: int) -> None:
        if self.state not in (_SAFE_STOP, _FAULT):
            self.faults = 0
        self.state = state
        self.faults |= stop
        if not self.first_fault:
            self.first_fault = stop & -stop
        self._clean_ticks = 0

    def request_stop(self) -> None:
        """Shutdown (SIGINT/SIGTERM): the next update stops, whatever the inputs."""
        self._shutdown = True

    @property
    def shutdown_requested(self) -> bool:
        """:meth:`request_stop` was called."""
        return self._shutdown

    def force(self, stop: int) -> State:
        """Stop now for a fault found after :meth:`update` (NaN controller output)."""
        stop = int(stop)
        if self.state is _FAULT:
            self.faults |= stop
        elif stop & self._latch:
            self._enter(_FAULT, stop)
        else:
            self._enter(_SAFE_STOP, stop)
        return self.state

    def _fresh(self, inputs: SafetyInputs) -> bool:
        stale = self.config.stale_ticks
        return (0 <= inputs.torque_age_ticks <= stale and 0 <= inputs.velocity_age_ticks <= stale
                and 0 <= inputs.reference_age_ticks <= stale and inputs.reference_valid)

    def _classify(self, cycle: int, inputs: SafetyInputs) -> tuple[int, int]:
        """(soft anomalies, stop faults) of this cycle (plain ints on the hot path)."""
        cfg = self.config
        io = inputs.input_faults
        stop = io & _NON_SOFT_INT
        soft = 0
        if self._shutdown:
            stop |= _SHUTDOWN
        if io & _BUS_OFF:
            stop |= _BUS_OFF
        if io & _SENSOR_STATUS:
            soft |= _SENSOR_STATUS
        bus = io & _BUS_ANY
        if bus or self._bus._cycles:
            if self._bus.add(cycle, 1 if bus else 0) >= cfg.bus_max_errors:
                stop |= bus or _BUS_ERROR
            else:
                soft |= bus
        rejected = inputs.rx_rejected
        if rejected or self._e2e._cycles:
            if self._e2e.add(cycle, rejected) >= cfg.e2e_max_rejects:
                stop |= _E2E
            elif rejected:
                soft |= _E2E
        if io & _OVERRUN:               # the deadlines this cycle skipped: its index's gap
            last = self._last_cycle
            self._overruns_in_row += cycle - last - 1 if 0 <= last < cycle - 1 else 1
            if 0 < cfg.max_consecutive_overruns <= self._overruns_in_row:
                stop |= _OVERRUN
        else:
            self._overruns_in_row = 0
        self._last_cycle = cycle
        if self.state is not _INIT:     # INIT waits for inputs: missing ones are no fault
            a_t, a_v = inputs.torque_age_ticks, inputs.velocity_age_ticks
            if a_t < 0 or a_v < 0 or a_t > cfg.timeout_ticks or a_v > cfg.timeout_ticks:
                stop |= _TIMEOUT
            elif a_t > cfg.stale_ticks or a_v > cfg.stale_ticks:
                soft |= _TIMEOUT
            ref_age = inputs.reference_age_ticks
            if (not inputs.reference_valid or ref_age < 0
                    or ref_age > cfg.reference_timeout_ticks):
                stop |= _REF_TIMEOUT
        return soft, stop


_NON_SOFT_INT = int(_NON_SOFT)
_SHUTDOWN, _BUS_OFF, _SENSOR_STATUS = int(Fault.SHUTDOWN), int(Fault.BUS_OFF), \
    int(Fault.SENSOR_STATUS)
_BUS_ERROR, _BUS_ANY = int(Fault.BUS_ERROR), int(Fault.BUS_ERROR | Fault.TX_BUFFER_FULL)
_E2E, _OVERRUN = int(Fault.E2E_ERRORS), int(Fault.LOOP_OVERRUN)
_TIMEOUT, _REF_TIMEOUT = int(Fault.SENSOR_TIMEOUT), int(Fault.REFERENCE_TIMEOUT)


class TorqueRamp:
    """Stop ramp: from the last command to 0 Nm at ``torque_limit_nm / ramp_time_s``.

    The slope is fixed by the configured limit and time, so any command reaches 0 within
    ``ramp_time_s``; the config check guarantees the slope is within the rate limit.
    """

    __slots__ = ("step_nm",)

    def __init__(self, torque_limit_nm: float, ramp_time_s: float, dt_s: float) -> None:
        self.step_nm = torque_limit_nm / ramp_time_s * dt_s
        """Largest change per cycle [Nm]."""

    def next(self, previous_nm: float, periods: int = 1) -> float:
        """The command of the ramp ``periods`` loop periods after ``previous_nm`` [Nm].

        A cycle that runs late (deadlines missed since the last one) ramps by the periods
        elapsed, so the ramp's time is wall time: the command reaches 0 within
        ``ramp_time_s`` however many cycles ran, as long as the caller's rate clamp (one
        cycle's ``rate_limit_nm_per_s * dt``, whatever the periods) lets the step through,
        i.e. ``periods <= rate_limit_nm_per_s * ramp_time_s / torque_limit_nm`` (25 at the
        defaults); a longer gap, or a rate limit at the ramp's own slope, ramps slower.
        """
        step = self.step_nm * periods if periods > 1 else self.step_nm
        if previous_nm > step:
            return previous_nm - step
        if previous_nm < -step:
            return previous_nm + step
        return 0.0
