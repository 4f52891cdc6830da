"""The simulated EPS ECU: a plant model behind the CAN contract, as the hardware behaves.

:class:`SimulatedEcu` is pure (no bus, no clock): the caller feeds it received frames
(:meth:`~SimulatedEcu.receive`), takes the frames it sends (:meth:`~SimulatedEcu.frames`) and
advances it one ECU period at a time (:meth:`~SimulatedEcu.advance`). The same object runs in
real time (:func:`bench_sim.runner.run_realtime`), in lockstep with a service on another
process, and inside ``eps-rt demo``.

One ECU period k, from ``t_k`` to ``t_{k+1}``:

1. at ``t_k`` the sensor frames sampled from the plant state ``x(t_k)`` go out
   (``EPS_TorqueSensor``, ``EPS_RotorVelocity``; every ``aux_period_s`` also
   ``EPS_RackForce``, ``EPS_SteeringAngle``, ``EPS_VehicleSpeed``; the scenario's
   ``EPS_TorqueReference`` every ``reference_period_s``, 1 ms when the scenario gives none
   or one period of an ECU slower than 1 kHz), through the fault injector;
2. during the period the service's command for those samples arrives (:meth:`receive`);
3. :meth:`advance` integrates ``[t_k, t_{k+1}]`` with the *latched* command (a zero-order hold)
   through the plant's PT1 motor, and the scenario's driver angle and rack force at ``t_k``;
   :meth:`latch` makes the newest valid ``EPS_MotorTorqueCmd`` received so far the latched
   one. In lockstep the order is receive, advance, latch; in real time the commands received
   during period k-1 are drained at ``t_k`` and latched before advancing. Either way the command
   computed from the samples of ``t_k`` acts from ``t_{k+1}``: one period of computation
   delay, as the service's design models it, and the same closed loop in both modes.

ECU behaviour (the fallback of a real EPS when its torque interface is lost): the motor torque
request is 0 Nm when the newest valid command is older than ``command_timeout_s`` (or there was
none), or when its ``ControlActive`` is 0. Frames that fail the E2E checks (CRC, counter, DLC,
range) are not commands; the codec's parser counts them. A command's age counts from the
period it is received in: in lockstep the period it answers (it acts one period old), in real
time the period it is drained in (it acts at age 0), so the same loss of commands times out
one period earlier in lockstep; ``command_timeout_s`` must be at least one period.

Sensors: torque and rotor velocity get Gaussian noise of ``*_noise_*`` (1 sigma) and are then
quantised to ``*_resolution_*`` (an ADC step), then clipped to the DBC range (a sensor
saturates, it does not send garbage). Noise levels and resolutions are assumptions of a
typical torsion-bar torque sensor and resolver, configurable in :class:`EcuConfig`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import can
import numpy as np

from bench_sim.faults import FaultInjector
from bench_sim.faultspec import FaultSpec, check_overlaps
from bench_sim.scenarios import DEFAULT_REFERENCE_PERIOD_S, Scenario, hold_scenario
from eps_rt.codec import Packer, Parser, load_dbc
from eps_rt.errors import ConfigError, ModelError
from eps_rt.timing import next_slot_start

MODELS = ("nonlinear", "detailed", "linear")
SENT_MESSAGES = ("EPS_TorqueSensor", "EPS_RotorVelocity", "EPS_RackForce", "EPS_SteeringAngle",
                 "EPS_VehicleSpeed")
"""What the ECU sends (and EPS_TorqueReference when its scenario publishes one)."""
SENSOR_STATUS_OK = 0


@dataclass(frozen=True)
class EcuConfig:
    """Settings of the simulated ECU (``eps-sim run`` flags).

    Attributes
    ----------
    rate_hz : float
        ECU period's rate: sensor frames per second and plant steps per second [Hz].
    command_timeout_s : float
        Longest time without a valid command before the motor torque request falls to 0 [s].
    aux_period_s : float
        Period of EPS_RackForce, EPS_SteeringAngle and EPS_VehicleSpeed [s].
    torque_noise_nm : float
        1-sigma noise of the torque sensor [Nm].
    torque_resolution_nm : float
        Quantisation step of the torque sensor [Nm] (0: only the DBC's 1 mNm).
    velocity_noise_radps : float
        1-sigma noise of the rotor velocity [rad/s].
    velocity_resolution_radps : float
        Quantisation step of the rotor velocity [rad/s] (0: only the DBC's 0.01 rad/s).
    seed : int
        Seed of the sensor noise.
    """

    rate_hz: float = 1000.0
    command_timeout_s: float = 0.02
    aux_period_s: float = 0.01
    torque_noise_nm: float = 0.005
    torque_resolution_nm: float = 0.005
    velocity_noise_radps: float = 0.05
    velocity_resolution_radps: float = 0.01
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("rate_hz", "command_timeout_s", "aux_period_s"):
            value = getattr(self, name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ConfigError(f"ECU {name} = {value!r} must be a positive number")
        if self.command_timeout_s < 1.0 / self.rate_hz - 1e-12:
            # a command is one period old when it acts (lockstep stamps it with the period
            # it answers): a shorter timeout would refuse every command
            raise ConfigError(f"ECU command_timeout_s = {self.command_timeout_s!r} is shorter "
                              f"than one period ({1.0 / self.rate_hz:g} s at {self.rate_hz:g} "
                              "Hz): no command would ever act")
        for name in ("torque_noise_nm", "torque_resolution_nm", "velocity_noise_radps",
                     "velocity_resolution_radps"):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ConfigError(f"ECU {name} = {value!r} must be >= 0")

    @property
    def period_s(self) -> float:
        """ECU period [s]."""
        return 1.0 / self.rate_hz


def make_plant(model: str = "nonlinear", *, params_path: str | None = None,
               friction: bool = True) -> Any:
    """The plant of ``eps-sim run --model``: ``nonlinear`` four-mass (default), ``detailed``
    six-coordinate, or ``linear`` (the four-mass model without friction, stepped exactly by
    :class:`bench_sim.zohplant.ZohLinearPlant`: no numba, no integration error).

    Raises
    ------
    ConfigError
        Unknown model name.
    """
    from bench_sim.params import load_params

    if model not in MODELS:
        raise ConfigError(f"unknown plant model {model!r} (choose from {', '.join(MODELS)})")
    params = load_params(params_path)
    if model == "detailed":
        try:
            from bench_sim.detailed import DetailedPlant
        except ImportError as error:
            raise ModelError(f"the detailed model is not available: {error}") from None
        return DetailedPlant(params)
    if model == "linear" or not friction:
        from bench_sim.zohplant import ZohLinearPlant

        return ZohLinearPlant(params)
    from bench_sim.nonlinear import FourMassPlant

    return FourMassPlant(params, friction=True)


@dataclass
class EcuStats:
    """Counters of one ECU run."""

    periods: int = 0
    commands_valid: int = 0
    commands_inactive: int = 0
    """Valid commands with ControlActive = 0."""
    timeout_periods: int = 0
    """Periods run with the request forced to 0 because the newest valid command was too old
    (or there was none yet)."""
    frames_sent: int = 0
    max_abs_motor_torque_req_nm: float = 0.0
    fault_counts: dict[str, int] = field(default_factory=dict)


class SimulatedEcu:
    """A plant behind the CAN contract; see the module docstring for one period.

    Parameters
    ----------
    plant : bench_sim.nonlinear.Plant
        Any plant with ``reset``, ``advance`` and the measurement properties.
    scenario : Scenario, optional
        Driver, road and reference; default :func:`bench_sim.scenarios.hold_scenario`.
    config : EcuConfig, optional
    faults : iterable of FaultSpec, optional
        Extra faults on top of the scenario's own.
    fault_seed : int
        Seed of the fault draws.
    """

    def __init__(self, plant: Any, scenario: Scenario | None = None,
                 config: EcuConfig | None = None, *, faults: tuple[FaultSpec, ...] = (),
                 fault_seed: int = 0) -> None:
        self.plant = plant
        self.scenario = scenario or hold_scenario()
        self.config = config or EcuConfig()
        self._db = load_dbc()
        self._fault_specs = (*self.scenario.faults, *faults)
        sent = {*SENT_MESSAGES, *(("EPS_TorqueReference",) if self.scenario.reference else ())}
        for spec in self._fault_specs:      # a fault on a message never sent would never hit
            unsent = [n for n in spec.messages if n not in sent]
            if unsent and spec.kind != "bus_silence":
                raise ConfigError(f"fault {spec.kind}: this ECU does not send {unsent[0]}"
                                  + (" (its scenario publishes no reference)"
                                     if unsent[0] == "EPS_TorqueReference" else "")
                                  + f"; it sends {', '.join(sorted(sent))}")
        check_overlaps(self._fault_specs,
                       [*(f"scenario {self.scenario.name} faults[{k}]"
                          for k in range(len(self.scenario.faults))),
                        *(f"extra fault {k} ({spec.kind})" for k, spec in enumerate(faults))],
                       "faults")
        given = self.scenario.reference_period_s
        # no period given: 1 ms, or every period of a slower ECU (as it always was)
        self._reference_period_s = (max(DEFAULT_REFERENCE_PERIOD_S, self.config.period_s)
                                    if given is None else given)
        if (self.scenario.reference is not None and given is not None
                and given < self.config.period_s - 1e-12):
            # it went out once per period, silently slower than asked
            raise ConfigError(
                f"scenario {self.scenario.name}: [reference] period_s = "
                f"{self.scenario.reference_period_s:g} s is shorter than the ECU period "
                f"({self.config.period_s:g} s at {self.config.rate_hz:g} Hz), which sends "
                f"at most one reference frame per period: give a longer period_s or a rate "
                f"of at least {1.0 / self.scenario.reference_period_s:g} Hz")
        self._fault_seed = fault_seed
        self._limits = {
            (msg.name, sig.name): (float(sig.minimum), float(sig.maximum))
            for msg in self._db.messages for sig in msg.signals
            if sig.minimum is not None and sig.maximum is not None}
        # one throw-away step loads the plant's compiled kernels now, not in the first
        # real-time period (numba's cache load or compilation takes 0.1-1 s)
        self.plant.advance(self.config.period_s, 0.0, 0.0, 0.0)
        self.reset()

    # ---------------------------------------------------------------- lifecycle
    def reset(self) -> None:
        """Plant at rest, time 0, no command, counters and fault state afresh."""
        self.plant.reset()
        cfg = self.config
        self.period_index = 0
        self.packer = Packer(self._db)
        self.parser = Parser(self._db, ["EPS_MotorTorqueCmd", "EPS_TorqueReference"])
        self.faults = FaultInjector(self._fault_specs, seed=self._fault_seed, db=self._db)
        self._rng = np.random.default_rng(cfg.seed)
        self._aux_every = _periods_per_slot(cfg.aux_period_s, cfg.rate_hz)
        self._ref_every = _periods_per_slot(self._reference_period_s, cfg.rate_hz)
        self._next_aux_k = 0            # first period index of the next slot without them
        self._next_ref_k = 0
        self._command_nm = 0.0          # latched: applied by advance()
        self._command_active = False
        self._command_t_s: float | None = None
        self._rx_command: tuple[float, bool, float] | None = None   # newest received
        self._applied_nm = 0.0
        # the period in which the scenario clock started: scenario time is counted in whole
        # periods, (k - start) * period, so a fault window or a step lands on the same
        # frame whenever the scenario starts (t_k - t_start would carry the float error of
        # two large instants, moving edges by a frame)
        self._scenario_start_index: int | None = (0 if self.scenario.start == "immediate"
                                                  else None)
        self.stats = EcuStats()

    @property
    def period_s(self) -> float:
        """ECU period [s]."""
        return self.config.period_s

    @property
    def t_s(self) -> float:
        """Simulation time of the current period's start, ``t_k`` [s]."""
        return self.period_index * self.config.period_s

    @property
    def scenario_t_s(self) -> float | None:
        """Scenario time at ``t_k`` [s]; None while an ``on_reference`` start waits."""
        if self._scenario_start_index is None:
            return None
        return (self.period_index - self._scenario_start_index) * self.config.period_s

    def start_scenario(self) -> None:
        """Start the scenario clock now (``on_reference`` scenarios, or a caller's trigger)."""
        if self._scenario_start_index is None:
            self._scenario_start_index = self.period_index

    # ---------------------------------------------------------------- receive
    def receive(self, msg: can.Message) -> None:
        """Feed one received frame (commands; a supervisor's reference starts the scenario).

        It is stamped with the current simulation time ``t_k``, so in lockstep the command
        of period k counts as received in period k.
        """
        t_ns = round(self.t_s * 1e9)
        frame = self.parser.feed(msg, t_ns)
        if frame is None:
            return
        if frame.name == "EPS_MotorTorqueCmd":
            active = bool(frame.values["ControlActive"])
            self._rx_command = (float(frame.values["MotorTorqueRequest"]), active, self.t_s)
            self.stats.commands_valid += 1
            if not active:
                self.stats.commands_inactive += 1
        elif frame.name == "EPS_TorqueReference" and frame.values["ReferenceValid"]:
            self.start_scenario()

    def latch(self) -> None:
        """Make the newest valid command received so far the one :meth:`advance` applies."""
        if self._rx_command is not None:
            self._command_nm, self._command_active, self._command_t_s = self._rx_command
            self._rx_command = None

    def motor_torque_request_nm(self) -> float:
        """The request the ECU applies this period [Nm] (0 on timeout or ControlActive 0)."""
        age = None if self._command_t_s is None else self.t_s - self._command_t_s
        if age is None or age > self.config.command_timeout_s + 1e-12:
            return 0.0
        return self._command_nm if self._command_active else 0.0

    @property
    def command_timed_out(self) -> bool:
        """True if no valid command is younger than ``command_timeout_s``."""
        return (self._command_t_s is None
                or self.t_s - self._command_t_s > self.config.command_timeout_s + 1e-12)

    # ---------------------------------------------------------------- transmit
    def _sensor(self, value: float, noise: float, resolution: float, key: tuple[str, str]
                ) -> float:
        if noise > 0.0:
            value += noise * self._rng.standard_normal()
        if resolution > 0.0:
            value = resolution * round(value / resolution)
        lo, hi = self._limits[key]
        return min(max(value, lo), hi)

    def _clip(self, key: tuple[str, str], value: float) -> float:
        lo, hi = self._limits[key]
        return min(max(value, lo), hi)

    def sensor_values(self) -> tuple[float, float]:
        """Measured torsion-bar torque [Nm] and rotor velocity [rad/s] at ``t_k`` (noise,
        quantisation and saturation applied; draws noise, so call once per period)."""
        cfg = self.config
        torque = self._sensor(self.plant.torque_nm, cfg.torque_noise_nm,
                              cfg.torque_resolution_nm, ("EPS_TorqueSensor", "TorsionBarTorque"))
        velocity = self._sensor(self.plant.rotor_velocity_radps, cfg.velocity_noise_radps,
                                cfg.velocity_resolution_radps,
                                ("EPS_RotorVelocity", "RotorVelocity"))
        return torque, velocity

    def frames(self) -> list[can.Message]:
        """Every frame the ECU sends at ``t_k`` (call once per period, before :meth:`advance`)."""
        ts = self.scenario_t_s
        fault_t = -1.0 if ts is None else ts
        torque, velocity = self.sensor_values()
        send = self.faults.transmit
        out = send("EPS_TorqueSensor",
                   {"TorsionBarTorque": torque, "TorqueSensorStatus": SENSOR_STATUS_OK},
                   fault_t, self.packer)
        out += send("EPS_RotorVelocity",
                    {"RotorVelocity": velocity, "RotorVelocityStatus": SENSOR_STATUS_OK},
                    fault_t, self.packer)
        # the slower messages go out once per slot of their period, at its first period
        # the ECU runs: in real time a missed deadline advances several periods at once,
        # and an index divisible by the period was then skipped with its frames
        k = self.period_index
        if k >= self._next_aux_k:
            self._next_aux_k = next_slot_start(k, self._aux_every)
            plant = self.plant
            out += send("EPS_RackForce", {"RackForce": self._clip(
                ("EPS_RackForce", "RackForce"), round(plant.rack_load_force_n))},
                fault_t, self.packer)
            state = plant.true_state()
            out += send("EPS_SteeringAngle", {
                "SteeringWheelAngle": self._clip(("EPS_SteeringAngle", "SteeringWheelAngle"),
                                                 plant.steering_angle_rad),
                "SteeringWheelVelocity": self._clip(
                    ("EPS_SteeringAngle", "SteeringWheelVelocity"),
                    float(state.get("steering_velocity_radps", 0.0)))}, fault_t, self.packer)
            out += send("EPS_VehicleSpeed", {"VehicleSpeed": self.scenario.vehicle_speed_kph},
                        fault_t, self.packer)
        if self.scenario.reference is not None and k >= self._next_ref_k:
            self._next_ref_k = next_slot_start(k, self._ref_every)
            ref = self.scenario.reference_nm(0.0 if ts is None else ts)
            out += send("EPS_TorqueReference",
                        {"SteeringTorqueReference": self._clip(
                            ("EPS_TorqueReference", "SteeringTorqueReference"), ref),
                         "ReferenceValid": 1}, fault_t, self.packer)
        out += self.faults.due(fault_t)
        self.stats.frames_sent += len(out)
        return out

    # ---------------------------------------------------------------- advance
    def advance(self, periods: int = 1) -> None:
        """Advance the plant ``periods`` ECU periods with the newest valid command held.

        More than one period is for a real-time loop that missed deadlines: the physics
        went on meanwhile.
        """
        for _ in range(max(1, periods)):
            request = self.motor_torque_request_nm()
            if self.command_timed_out:
                self.stats.timeout_periods += 1
            self._applied_nm = request
            self.stats.max_abs_motor_torque_req_nm = max(
                self.stats.max_abs_motor_torque_req_nm, abs(request))
            ts = self.scenario_t_s
            t_scn = 0.0 if ts is None else ts
            self.plant.advance(self.config.period_s, request,
                               self.scenario.driver_angle_rad(t_scn),
                               self.scenario.rack_force_n(t_scn))
            self.period_index += 1
            self.stats.periods += 1
        self.stats.fault_counts = {k: v for k, v in self.faults.counts.items() if v}

    @property
    def finished(self) -> bool:
        """True once a scenario with a duration has run through it."""
        ts = self.scenario_t_s
        return (self.scenario.duration_s is not None and ts is not None
                and ts >= self.scenario.duration_s - 1e-12)

    def state_record(self) -> dict[str, Any]:
        """The ``/sim/state`` record at ``t_k``: the plant's true state, the ECU's inputs."""
        record = {k: (float(v) if isinstance(v, float | np.floating) else v)
                  for k, v in self.plant.true_state().items()}
        ts = self.scenario_t_s
        record.update({
            "t": self.t_s,
            "scenario_t_s": ts,
            "motor_torque_req_nm": self._applied_nm,
            "command_nm": self._command_nm,
            "command_active": self._command_active,
            "command_timed_out": self.command_timed_out,
            "driver_angle_cmd_rad": self.scenario.driver_angle_rad(0.0 if ts is None else ts),
            "rack_force_cmd_n": self.scenario.rack_force_n(0.0 if ts is None else ts),
        })
        return record


def _periods_per_slot(slot_s: float, rate_hz: float) -> Fraction:
    """ECU periods per slot of a slower message, an exact fraction at least 1: 12.5 for
    10 ms at 1250 Hz, so the message keeps its period at an ECU rate that is no multiple of
    it (rounded to whole periods it went out every 12: 104 Hz); the slots are
    :func:`eps_rt.timing.next_slot_start`'s."""
    periods = (Fraction(slot_s).limit_denominator(1_000_000)
               * Fraction(rate_hz).limit_denominator(1_000_000))
    return max(periods, Fraction(1))
