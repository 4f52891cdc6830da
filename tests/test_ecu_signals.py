"""The simulated ECU's frames, counters and state record against hand-computed answers.

Each test here was written for a hand mutation of bench_sim/ecu.py that test_ecu let through
(a sign of an aux frame's signal, a step of the driver angle a period late, a
ReferenceValid = 0 frame starting the scenario, counters that did not count)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import can
import pytest

from bench_sim.ecu import EcuConfig, SimulatedEcu, make_plant
from bench_sim.nonlinear import FourMassPlant
from bench_sim.scenarios import scenario_from_mapping
from bench_sim.zohplant import ZohLinearPlant
from eps_rt.codec import Packer, Parser
from eps_rt.errors import ConfigError

QUIET = EcuConfig(torque_noise_nm=0.0, torque_resolution_nm=0.0, velocity_noise_radps=0.0,
                  velocity_resolution_radps=0.0)
AUX = ["EPS_TorqueSensor", "EPS_RotorVelocity", "EPS_RackForce", "EPS_SteeringAngle",
       "EPS_VehicleSpeed", "EPS_TorqueReference"]


def _scenario(**tables) -> object:
    return scenario_from_mapping({"name": "t", **tables}, "test")


def _cmd(packer: Packer, torque_nm: float, active: int = 1) -> can.Message:
    return packer.pack("EPS_MotorTorqueCmd",
                       {"MotorTorqueRequest": torque_nm, "ControlActive": active})


def _run(ecu: SimulatedEcu, periods: int, command=None, parser: Parser | None = None) -> None:
    """Lockstep order: frames, the answer received, advance, latch."""
    for _ in range(periods):
        for frame in ecu.frames():
            if parser is not None:
                parser.feed(frame, ecu.period_index)
        if command is not None:
            ecu.receive(command(ecu.period_index))
        ecu.advance()
        ecu.latch()


def test_the_rack_force_frame_carries_the_scenarios_force_with_its_sign() -> None:
    """+500 N pushes the rack towards -x; the load the frame reports is the force plus the
    tyre's spring and damper on the rack's small motion (paper's F_load, eq. 6), 10 ms in."""
    ecu = SimulatedEcu(make_plant(), _scenario(rack_force={"kind": "constant", "value": 500.0}),
                       QUIET)
    parser = Parser(messages=AUX)
    _run(ecu, 10, parser=parser)
    for frame in ecu.frames():          # period 10: the second aux slot
        parser.feed(frame, 10)
    p, state = ecu.plant.params, ecu.plant.true_state()
    x, v = state["rack_position_m"], state["rack_velocity_mps"]
    assert x < 0.0
    load = 500.0 + p.c_tyre_n_per_m * x + p.b_tyre_ns_per_m * v
    assert 450.0 < load < 500.0
    assert parser.latest("EPS_RackForce").values["RackForce"] == round(load)


def test_the_steering_angle_frame_carries_the_wheels_angle_and_velocity() -> None:
    """A driver stepping +20 deg turns the wheel positive; the frame's velocity is the slope
    of its own angles (a difference over 10 ms, checked independently of the plant)."""
    ecu = SimulatedEcu(make_plant(), _scenario(driver_angle={
        "kind": "step", "amplitude": 20.0, "unit": "deg", "t_step_s": 0.0, "rise_s": 0.2}),
        QUIET)
    parser = Parser(messages=AUX)
    angles, rates = [], []
    for _ in range(30):
        _run(ecu, 10, parser=parser)
        frame = parser.latest("EPS_SteeringAngle").values
        angles.append(frame["SteeringWheelAngle"])
        rates.append(frame["SteeringWheelVelocity"])
    assert angles[-1] > math.radians(5.0)
    assert angles[-1] == pytest.approx(ecu.plant.true_state()["steering_angle_rad"], abs=0.01)
    # mid-rise (0.1 s): the central difference of the 10 ms angle frames
    slope = (angles[10] - angles[8]) / 0.02
    assert slope > 0.5
    assert rates[9] == pytest.approx(slope, rel=0.1)


def test_a_driver_step_acts_in_the_period_that_starts_at_its_time() -> None:
    """A sharp step at 5 ms: periods 0..4 integrate with 0 rad, period 5 with the full angle."""
    ecu = SimulatedEcu(make_plant(), _scenario(driver_angle={
        "kind": "step", "amplitude": 0.1, "t_step_s": 0.005}), QUIET)
    held = []
    for _ in range(7):
        ecu.frames()
        ecu.advance()
        held.append(ecu.plant.true_state()["driver_angle_rad"])
    assert held == [0.0] * 5 + [0.1, 0.1]


def test_a_reference_with_reference_valid_zero_does_not_start_the_scenario() -> None:
    ecu = SimulatedEcu(make_plant(), _scenario(start="on_reference"), QUIET)
    packer = Packer()
    invalid = packer.pack("EPS_TorqueReference",
                          {"SteeringTorqueReference": 0.0, "ReferenceValid": 0})
    _run(ecu, 5, command=lambda k: invalid)
    assert ecu.scenario_t_s is None
    valid = packer.pack("EPS_TorqueReference",
                        {"SteeringTorqueReference": 0.0, "ReferenceValid": 1})
    _run(ecu, 1, command=lambda k: valid)
    assert ecu.scenario_t_s == pytest.approx(0.001)


def test_a_scenario_is_finished_after_exactly_its_duration() -> None:
    ecu = SimulatedEcu(make_plant(), _scenario(duration_s=0.05), QUIET)
    periods = 0
    while not ecu.finished:
        ecu.frames()
        ecu.advance()
        periods += 1
        assert periods < 100
    assert periods == 50


def _commanded_periods(ecu: SimulatedEcu, periods: int, commanded: int) -> Iterator[int]:
    """Step ``ecu`` through ``periods`` periods (send, 0.5 Nm command received in the first
    ``commanded`` of them, advance, latch), yielding each period's index after its latch."""
    packer = Packer()
    for k in range(periods):
        ecu.frames()
        if k < commanded:
            ecu.receive(_cmd(packer, 0.5))
        ecu.advance()
        ecu.latch()
        yield k


def test_the_timeout_counter_counts_the_periods_without_a_young_command() -> None:
    """Commands in periods 0..9, 5 ms timeout: period 0 has none yet, periods 15..29 time out
    (test_ecu checks the applied request; this the counter the simulator's summary reports)."""
    ecu = SimulatedEcu(make_plant(), config=EcuConfig(command_timeout_s=0.005))
    for k in _commanded_periods(ecu, 30, commanded=10):
        assert ecu.command_timed_out == (k >= 14)
    assert ecu.stats.timeout_periods == 1 + 15


def test_the_largest_request_counts_a_negative_one_by_its_magnitude() -> None:
    ecu = SimulatedEcu(make_plant(), config=QUIET)
    packer = Packer()
    _run(ecu, 5, command=lambda k: _cmd(packer, -1.5))
    assert ecu.stats.max_abs_motor_torque_req_nm == 1.5


def test_the_state_record_holds_the_applied_request_not_the_received_command() -> None:
    """A 2 Nm command with ControlActive = 0: 0 Nm applied, 2 Nm received."""
    ecu = SimulatedEcu(make_plant(), config=QUIET)
    packer = Packer()
    _run(ecu, 3, command=lambda k: _cmd(packer, 2.0, active=0))
    ecu.frames()
    ecu.advance()
    record = ecu.state_record()
    assert record["motor_torque_req_nm"] == 0.0
    assert record["command_nm"] == 2.0 and record["command_active"] is False


def test_frames_sent_counts_every_frame() -> None:
    """10 periods at 1 kHz: 2 sensor frames each, and the 3 aux frames once (10 ms)."""
    ecu = SimulatedEcu(make_plant(), config=QUIET)
    sent = 0
    for _ in range(10):
        sent += len(ecu.frames())
        ecu.advance()
    assert sent == 23
    assert ecu.stats.frames_sent == 23


@pytest.mark.parametrize("name", ["torque_noise_nm", "torque_resolution_nm",
                                  "velocity_noise_radps", "velocity_resolution_radps"])
def test_an_infinite_sensor_setting_is_refused(name: str) -> None:
    with pytest.raises(ConfigError, match=rf"ECU {name} = inf must be >= 0"):
        EcuConfig(**{name: math.inf})


def test_make_plant_gives_friction_only_to_the_nonlinear_model() -> None:
    """0.05 Nm on the rotor from rest for 50 ms: the nonlinear model's rotor Coulomb friction
    opposes it (a friction torque at the rotor), the linear model has none."""
    nonlinear, linear = make_plant("nonlinear"), make_plant("linear")
    assert isinstance(nonlinear, FourMassPlant) and isinstance(linear, ZohLinearPlant)
    assert isinstance(make_plant(friction=False), ZohLinearPlant)
    for plant in (nonlinear, linear):
        for _ in range(50):
            plant.advance(1e-3, 0.05, 0.0, 0.0)
    assert nonlinear.friction_forces()["rotor_friction_nm"] < 0.0
    assert nonlinear.rotor_velocity_radps < 0.5 * linear.rotor_velocity_radps


def test_the_default_sensors_have_the_documented_noise_and_steps() -> None:
    """README: 5 mNm and 0.05 rad/s of noise (1 sigma), quantised to 5 mNm and 0.01 rad/s;
    quantisation adds step^2 / 12 to the variance. Plant at rest: the truth is 0."""
    import numpy as np

    ecu = SimulatedEcu(make_plant())
    samples = np.array([ecu.sensor_values() for _ in range(4000)])
    torque, velocity = samples[:, 0], samples[:, 1]
    assert np.allclose(torque / 0.005, np.round(torque / 0.005))
    assert np.allclose(velocity / 0.01, np.round(velocity / 0.01))
    # the step is 0.01, not a multiple of it: odd multiples occur
    assert np.any(np.round(velocity / 0.01).astype(int) % 2 == 1)
    assert np.std(torque) == pytest.approx(math.sqrt(0.005**2 + 0.005**2 / 12), rel=0.06)
    assert np.std(velocity) == pytest.approx(math.sqrt(0.05**2 + 0.01**2 / 12), rel=0.06)


def test_the_default_command_timeout_is_20_ms() -> None:
    """The last command in period 9 acts while its age is <= 20 ms: through period 29."""
    ecu = SimulatedEcu(make_plant())
    applied = [ecu.state_record()["motor_torque_req_nm"]
               for _ in _commanded_periods(ecu, 40, commanded=10)]
    assert applied[1:30] == [0.5] * 29
    assert applied[30:] == [0.0] * 10


def test_the_vehicle_speed_frame_carries_the_scenarios_speed() -> None:
    ecu = SimulatedEcu(make_plant(), _scenario(vehicle_speed_kph=80.0), QUIET)
    parser = Parser(messages=AUX)
    _run(ecu, 1, parser=parser)
    assert parser.latest("EPS_VehicleSpeed").values["VehicleSpeed"] == pytest.approx(80.0)


def test_a_fault_window_from_t0_waits_for_an_on_reference_start() -> None:
    """A drop in [0, 5 ms) of scenario time: nothing is dropped while the scenario waits,
    then exactly the 5 periods from the start."""
    ecu = SimulatedEcu(make_plant(), _scenario(start="on_reference", faults=[
        {"kind": "drop", "messages": ["EPS_TorqueSensor"], "t_start_s": 0.0,
         "t_end_s": 0.005}]), QUIET)
    sent = []
    for k in range(20):
        if k == 10:
            ecu.start_scenario()
        sent.append(sum(m.arbitration_id == Packer().frame_id("EPS_TorqueSensor")
                        for m in ecu.frames()))
        ecu.advance()
    assert sent == [1] * 10 + [0] * 5 + [1] * 5


def test_an_infinite_ecu_rate_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"ECU rate_hz = inf must be a positive number"):
        EcuConfig(rate_hz=math.inf)


def test_a_rack_load_beyond_the_dbc_range_is_sent_saturated() -> None:
    """1 MN on the rack: EPS_RackForce saturates at the DBC's 30000 N, a valid frame."""
    ecu = SimulatedEcu(make_plant(), _scenario(rack_force={"kind": "constant",
                                                           "value": 1.0e6}), QUIET)
    parser = Parser(messages=AUX)
    _run(ecu, 11, parser=parser)
    assert parser.latest("EPS_RackForce").values["RackForce"] == 30000
    assert parser.health["EPS_RackForce"].rejected == 0
