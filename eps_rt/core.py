"""The pure per-cycle computation of the service: safety state, controller, limits.

:class:`ControlCore` turns one cycle's decoded inputs (:class:`CoreInputs`: the newest valid
samples with their ages in cycles, the reference, the faults the I/O layer saw) into the
command (:class:`CoreOutput`). It holds no clock and does no I/O, so the same object runs in
the live loop (:mod:`eps_rt.service`), in a lockstep simulation and on a replayed log, where
feeding the ``/eps/cycle`` records' inputs back in reproduces ``motor_torque_cmd_nm`` bit for
bit (``eps-rt replay``).

Order within a cycle:

1. NaN check of the inputs that exist (a NaN value is the fault NAN_VALUE).
2. :meth:`eps_rt.safety.SafetyMonitor.update`: the state transition of this cycle.
3. On entering ACTIVE (from INIT), a bumpless ``executor.reset`` at the current command.
4. ACTIVE or DEGRADED: ``executor.step`` (its own saturation, anti-windup and rate limit);
   a non-finite output, or a step the executor had to hold (an overflow inside it:
   ``nonfinite_steps`` grew), forces the stop (NAN_VALUE, latched by default).
   INIT, SAFE_STOP, FAULT: the stop ramp :class:`eps_rt.safety.TorqueRamp` from the last
   command to 0 Nm; ``control_active`` is 0.
5. A final clamp to ``+-torque_limit_nm`` and ``+-rate_limit_nm_per_s * dt_s`` around the last
   command, whatever the executor did: the bound the property tests check. With
   ``resolution_nm`` (the service passes MotorTorqueRequest's DBC scale, 1 mNm) the clamp works
   on that grid: the value sent is the value clamped, so the bus's rounding cannot carry it past
   a limit that is not a multiple of the resolution, nor a step past the rate limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

from eps_rt.errors import ConfigError
from eps_rt.safety import Fault, SafetyConfig, SafetyInputs, SafetyMonitor, State, TorqueRamp

_ACTIVE, _DEGRADED = State.ACTIVE, State.DEGRADED   # member lookups are slow in 3.11
_RUNNING = (_ACTIVE, _DEGRADED)
_NAN_VALUE = int(Fault.NAN_VALUE)


class Executor(Protocol):
    """What the core needs of ``eps_rt.executor.ControllerExecutor``."""

    def reset(self, torque_ref_nm: float, torque_nm: float, rotor_velocity_radps: float,
              motor_torque_nm: float = 0.0) -> None: ...

    def step(self, torque_ref_nm: float, torque_nm: float,
             rotor_velocity_radps: float) -> float: ...

    nonfinite_steps: int
    """Steps that were safe holds (a non-finite input, output or state inside the step)."""


@dataclass(slots=True)
class CoreInputs:
    """One cycle's inputs, as logged in ``/eps/cycle`` (NaN where a value does not exist).

    Attributes
    ----------
    torque_ref_nm : float
        Reference steering torque [Nm].
    torque_nm : float
        Newest valid torsion-bar torque [Nm].
    rotor_velocity_radps : float
        Newest valid rotor velocity [rad/s].
    torque_age_ticks, velocity_age_ticks, reference_age_ticks : int
        Cycles since each sample arrived (0: this cycle); -1: none yet.
    reference_valid : bool
        ReferenceValid of the newest CAN reference (True for built-in profiles).
    input_faults : int
        :class:`eps_rt.safety.Fault` bits seen by the I/O layer this cycle.
    rx_rejected : int
        Frames the codec rejected this cycle.
    """

    torque_ref_nm: float
    torque_nm: float
    rotor_velocity_radps: float
    torque_age_ticks: int
    velocity_age_ticks: int
    reference_age_ticks: int
    reference_valid: bool = True
    input_faults: int = 0
    rx_rejected: int = 0


@dataclass(slots=True)
class CoreOutput:
    """One cycle's result.

    Attributes
    ----------
    motor_torque_cmd_nm : float
        Command to send [Nm], within the torque and rate limits.
    control_active : bool
        ControlActive to send.
    controller_torque_nm : float
        Executor output [Nm] (NaN when the controller did not run).
    state, previous_state : State
        State after and before this cycle.
    faults : int
        Latched or current fault bits.
    stop : int
        Fault bits that caused a stop this cycle (0 if none).
    """

    motor_torque_cmd_nm: float
    control_active: bool
    controller_torque_nm: float
    state: State
    previous_state: State
    faults: int
    stop: int


COMMAND_MESSAGE, COMMAND_SIGNAL = "EPS_MotorTorqueCmd", "MotorTorqueRequest"
"""The DBC signal that carries the command (its scale is the command's resolution)."""


class ControlCore:
    """Safety state machine + controller executor + limits: the command of one cycle.

    Parameters
    ----------
    executor : ControllerExecutor
        The controller, constructed with the same ``torque_limit_nm`` and
        ``rate_limit_nm_per_s``.
    dt_s : float
        Loop period [s].
    torque_limit_nm : float
        Largest commanded |motor torque| [Nm].
    rate_limit_nm_per_s : float
        Largest |d command / dt| [Nm/s].
    safety : SafetyConfig
        State machine thresholds and the stop ramp time.
    resolution_nm : float, optional
        Resolution of the command on the bus [Nm]: commands are multiples of it, inside the
        limits (each limit rounded down onto the grid). None: no grid (pure computation).

    Raises
    ------
    ConfigError
        If the stop ramp (``torque_limit_nm / ramp_time_s``) would be steeper than the rate
        limit, a limit is not positive, or the per-cycle rate step is below the resolution.
    """

    def __init__(self, executor: Executor, *, dt_s: float, torque_limit_nm: float,
                 rate_limit_nm_per_s: float, safety: SafetyConfig,
                 resolution_nm: float | None = None) -> None:
        if not (torque_limit_nm > 0 and math.isfinite(torque_limit_nm)):
            raise ConfigError(f"limits.torque_limit_nm = {torque_limit_nm!r}: must be > 0")
        if not (rate_limit_nm_per_s > 0 and math.isfinite(rate_limit_nm_per_s)):
            raise ConfigError(f"limits.rate_limit_nm_per_s = {rate_limit_nm_per_s!r}: "
                              f"must be > 0")
        slope = torque_limit_nm / safety.ramp_time_s
        if slope > rate_limit_nm_per_s:
            raise ConfigError(
                f"safety.ramp_time_s = {safety.ramp_time_s} s needs a slope of {slope:g} Nm/s, "
                f"above limits.rate_limit_nm_per_s = {rate_limit_nm_per_s:g}")
        self.executor = executor
        self.dt_s = dt_s
        self.torque_limit_nm = float(torque_limit_nm)
        self.rate_limit_nm_per_s = float(rate_limit_nm_per_s)
        self.max_step_nm = self.rate_limit_nm_per_s * dt_s
        self.resolution_nm = resolution_nm
        if resolution_nm is not None:
            # the limits in whole resolution steps (the 1e-9 keeps 4.0 / 0.001 at 4000)
            self._limit_steps = math.floor(self.torque_limit_nm / resolution_nm + 1e-9)
            self._max_steps = math.floor(self.max_step_nm / resolution_nm + 1e-9)
            if self._max_steps < 1:
                raise ConfigError(
                    f"limits.rate_limit_nm_per_s = {rate_limit_nm_per_s:g}: one cycle's step "
                    f"({self.max_step_nm:g} Nm) is below the command resolution "
                    f"{resolution_nm:g} Nm, so the command could never move")
        self.monitor = SafetyMonitor(safety)
        self.ramp = TorqueRamp(self.torque_limit_nm, safety.ramp_time_s, dt_s)
        self.command_nm = 0.0
        """Last command [Nm]."""
        self._last_cycle: int | None = None
        """Grid index of the last step (the stop ramp counts the periods since)."""

    @property
    def state(self) -> State:
        """Current safety state."""
        return self.monitor.state

    def request_stop(self) -> None:
        """Shutdown: ramp to 0 and stay stopped (SIGINT/SIGTERM)."""
        self.monitor.request_stop()

    def step(self, cycle: int, inputs: CoreInputs) -> CoreOutput:
        """Compute the command of cycle ``cycle`` (grid index of the deadline)."""
        r, y, w = inputs.torque_ref_nm, inputs.torque_nm, inputs.rotor_velocity_radps
        faults = inputs.input_faults
        if ((inputs.torque_age_ticks >= 0 and not math.isfinite(y))
                or (inputs.velocity_age_ticks >= 0 and not math.isfinite(w))
                or (inputs.reference_age_ticks >= 0 and not math.isfinite(r))):
            faults |= _NAN_VALUE
        previous, state, stop = self.monitor.update(
            cycle,
            SafetyInputs(inputs.torque_age_ticks, inputs.velocity_age_ticks,
                         inputs.reference_age_ticks, inputs.reference_valid, faults,
                         inputs.rx_rejected),
            ramp_done=self.command_nm == 0.0)
        last = self.command_nm
        # periods since the last cycle: > 1 after missed deadlines (the stop ramp is wall time)
        periods = 1 if self._last_cycle is None else max(1, cycle - self._last_cycle)
        self._last_cycle = cycle
        u_controller = math.nan
        if state in _RUNNING:
            if previous not in _RUNNING:
                self.executor.reset(r, y, w, motor_torque_nm=last)
            executor = self.executor
            held = executor.nonfinite_steps
            u_controller = executor.step(r, y, w)
            # the executor never returns a non-finite command: an overflow inside it (finite
            # inputs, inf output or state) is a safe hold it counts, a NaN for the safety layer
            if math.isfinite(u_controller) and executor.nonfinite_steps == held:
                u = u_controller
            else:
                u_controller = math.nan
                stop |= _NAN_VALUE
                state = self.monitor.force(_NAN_VALUE)
                u = self.ramp.next(last, periods)
        else:
            u = self.ramp.next(last, periods)
        # Final clamp, whatever the executor returned: the guarantee of the service.
        if not math.isfinite(u):                  # never: the executor and ramp are finite
            u = last
        if self.resolution_nm is None:
            limit = self.torque_limit_nm
            u = limit if u > limit else -limit if u < -limit else u
            hi, lo = last + self.max_step_nm, last - self.max_step_nm
            u = hi if u > hi else lo if u < lo else u
        else:
            q = self.resolution_nm
            n, n_last = round(u / q), round(last / q)
            n_lim, n_step = self._limit_steps, self._max_steps
            n = n_lim if n > n_lim else -n_lim if n < -n_lim else n
            hi, lo = n_last + n_step, n_last - n_step
            u = (hi if n > hi else lo if n < lo else n) * q
        self.command_nm = u
        return CoreOutput(u, state in _RUNNING, u_controller, state, previous,
                          self.monitor.faults, stop)


def command_signal(dbc: str | None = None) -> Any:
    """The ``MotorTorqueRequest`` signal (cantools) of the DBC the service sends with.

    ``dbc``: ``service.dbc`` (None or '' for the shipped one). Its resolution is the core's
    clamp grid, its range the limit a config may ask for.
    """
    from eps_rt.dbc import load_dbc

    return load_dbc(dbc or None).get_message_by_name(COMMAND_MESSAGE).get_signal_by_name(
        COMMAND_SIGNAL)


def build_core(config: Any, artifact: Any) -> ControlCore:
    """The core exactly as the service builds it (replay re-creates it from a log's config).

    Parameters
    ----------
    config : Config
        Limits, loop rate and safety thresholds.
    artifact : Artifact
        The controller.

    Raises
    ------
    ArtifactError
        The executor cannot run ``artifact`` (its anti-windup observer: an integrator the
        output does not see); the message names the artifact's file. ``eps-rt run`` and
        ``eps-rt demo`` build the core once before their output exists, so they refuse such
        an artifact before a log or a folder is made.
    """
    from eps_rt.errors import ArtifactError
    from eps_rt.executor import ControllerExecutor

    try:
        executor = ControllerExecutor(artifact,
                                      torque_limit_nm=config["limits.torque_limit_nm"],
                                      rate_limit_nm_per_s=config["limits.rate_limit_nm_per_s"])
    except ArtifactError as error:
        raise ArtifactError(f"{artifact.source}: {error}") from None
    request = command_signal(config["service.dbc"])
    return ControlCore(executor, dt_s=config.dt_s,
                       torque_limit_nm=config["limits.torque_limit_nm"],
                       rate_limit_nm_per_s=config["limits.rate_limit_nm_per_s"],
                       safety=config.safety(), resolution_nm=float(request.scale))
