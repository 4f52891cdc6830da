"""The receive side of a service cycle (eps_rt.servicerx): which frames make a sample, the age
of a sample, and what a frame or a receive that is no sample raises. A Service and a scripted
ECU on python-can's virtual bus, stepped together, with the real codec and dbc/eps.dbc.

The expected states come from the documented rules (eps_rt.safety's tables at the default
thresholds: stale_ticks 3, timeout_ticks 10, a 50 ms CAN reference timeout, 3 bus errors in
the window stop; the DBC: only a status of OK may be used for control), not from a run."""

from __future__ import annotations

import can
import pytest
from can.interfaces.virtual import VirtualBus

from eps_rt.codec import CAN_ERR_BUSOFF
from eps_rt.config import load_config
from eps_rt.peer import ScriptedEcu
from eps_rt.safety import Fault, State
from eps_rt.service import Service

NS = 1_000_000
CAN_ERR_CRTL = 0x004
"""SocketCAN's controller-problem error class (linux/can/error.h)."""
_channel = iter(range(1_000_000))
SENSOR, VELOCITY, REFERENCE = "EPS_TorqueSensor", "EPS_RotorVelocity", "EPS_TorqueReference"


def config(**given):
    base = {"service.reference": "step", "limits.torque_limit_nm": 4.0,
            "limits.rate_limit_nm_per_s": 1000.0}
    base.update(given)
    return load_config(base, env={})


class Rig:
    """Service and scripted ECU on one virtual channel; ``send`` chooses what the ECU sends."""

    def __init__(self, artifact, cfg=None, bus_class=None) -> None:
        channel = f"rx-{next(_channel)}"
        self.bus = (bus_class or VirtualBus)(channel=channel)
        self.peer_bus = can.Bus(interface="virtual", channel=channel)
        self.ecu = ScriptedEcu(self.peer_bus)
        self.service = Service(cfg or config(), self.bus, artifact)
        self.k = 0
        self.reference = None
        """SteeringTorqueReference sent each cycle (None: no reference frame)."""

    def pack(self, name: str, **values):
        return self.ecu.packer.pack(name, values)

    def send(self, torque: bool = True, velocity: bool = True) -> None:
        ecu = self.ecu
        if torque:
            self.peer_bus.send(self.pack(SENSOR, TorsionBarTorque=round(ecu.torque_nm, 3),
                                         TorqueSensorStatus=0))
        if velocity:
            self.peer_bus.send(self.pack(VELOCITY, RotorVelocity=round(ecu.velocity_radps, 2),
                                         RotorVelocityStatus=0))
        if self.reference is not None:
            self.peer_bus.send(self.pack(REFERENCE, SteeringTorqueReference=self.reference,
                                         ReferenceValid=1))

    def cycle(self):
        record = self.service.cycle(self.k * NS)
        self.ecu.receive()
        self.ecu.advance()
        self.k += 1
        return record

    def step(self, n: int = 1, **send):
        record = None
        for _ in range(n):
            self.send(**send)
            record = self.cycle()
        return record

    def close(self) -> None:
        self.bus.shutdown()
        self.peer_bus.shutdown()


@pytest.fixture
def rig(pi_test_artifact):
    r = Rig(pi_test_artifact)
    yield r
    r.close()


# 1-3 cycles old: fresh; 4-10: stale (DEGRADED); 11: beyond timeout_ticks (SAFE_STOP)
SENSOR_AGES = [State.ACTIVE] * 3 + [State.DEGRADED] * 7 + [State.SAFE_STOP]


@pytest.mark.parametrize("missing", ["torque", "velocity"])
def test_a_sensor_sample_ages_one_cycle_per_cycle_from_the_cycle_it_came_in(
        rig: Rig, missing: str) -> None:
    """The ECU stops sending one of the two sensor messages: the sample kept is 1 cycle old in
    the first cycle without it, so it is fresh for 3 cycles, stale (DEGRADED) from the 4th
    and a timeout in the 11th, the other message arriving all along."""
    assert rig.step(200).state is State.ACTIVE
    kept = SENSOR if missing == "torque" else VELOCITY
    # the codec keeps the receive time the cycle gave, its wake-up in ns (cycle 199: 199 ms)
    assert rig.service.parser.health[kept].last_valid_t_ns == 199 * NS
    states = [rig.step(1, **{missing: False}).state for _ in SENSOR_AGES]
    assert states == SENSOR_AGES
    assert rig.service.core.monitor.first_fault == Fault.SENSOR_TIMEOUT


def test_a_can_reference_ages_from_the_cycle_it_came_in(pi_test_artifact) -> None:
    """--reference can: with the reference frames stopped, the last one is 50 cycles old in
    the 50th cycle without it (no fault: 50 ms is the timeout) and 51 in the 51st, which
    stops with REFERENCE_TIMEOUT."""
    rig = Rig(pi_test_artifact, config(**{"service.reference": "can"}))
    try:
        rig.reference = 0.5
        assert rig.step(200).state is State.ACTIVE
        rig.reference = None
        states = [rig.step(1).state for _ in range(51)]
        assert states == [State.ACTIVE] * 50 + [State.SAFE_STOP]
        assert rig.service.core.monitor.first_fault == Fault.REFERENCE_TIMEOUT
    finally:
        rig.close()


def test_a_withdrawn_reference_stops_in_the_cycle_its_frame_comes(pi_test_artifact) -> None:
    """ReferenceValid 0 (the supervisor withdraws the reference) stops at once, not when the
    last valid reference times out 50 cycles later."""
    rig = Rig(pi_test_artifact, config(**{"service.reference": "can"}))
    try:
        rig.reference = 0.5
        assert rig.step(200).state is State.ACTIVE
        rig.reference = None
        rig.peer_bus.send(rig.pack(REFERENCE, SteeringTorqueReference=0.5, ReferenceValid=0))
        record = rig.step(1)
        assert record.state is State.SAFE_STOP and not record.control_active
        assert rig.service.core.monitor.first_fault == Fault.REFERENCE_TIMEOUT
    finally:
        rig.close()


@pytest.mark.parametrize("status", [1, 2, 3])                     # INIT, DEGRADED, FAULT
@pytest.mark.parametrize("message", [SENSOR, VELOCITY])
def test_a_sensor_status_other_than_ok_is_no_sample_and_an_anomaly(
        rig: Rig, message: str, status: int) -> None:
    """Every status but OK (the DBC: only OK may be used for control), on either sensor
    message, with the other one arriving OK: its value is not taken, its sample keeps its
    age, and the cycle sees SENSOR_STATUS (DEGRADED) though the other message was fine. Sent
    on, the sample ages into a timeout: the 11th such cycle stops (SENSOR_TIMEOUT)."""
    rig.step(200)
    torque = message == SENSOR
    before = rig.step(1)
    held = before.torque_nm if torque else before.rotor_velocity_radps
    if torque:
        bad = {"TorsionBarTorque": 15.0, "TorqueSensorStatus": status}
    else:
        bad = {"RotorVelocity": 250.0, "RotorVelocityStatus": status}
    states = []
    for age in range(1, 12):
        rig.peer_bus.send(rig.pack(message, **bad))
        record = rig.step(1, torque=not torque, velocity=torque)
        states.append(record.state)
        if age == 1:
            assert (record.torque_nm if torque else record.rotor_velocity_radps) == held
            assert rig.service.core.monitor.faults == Fault.SENSOR_STATUS
    assert states == [State.DEGRADED] * 10 + [State.SAFE_STOP]
    assert rig.service.core.monitor.first_fault == Fault.SENSOR_TIMEOUT


def test_a_bus_off_error_frame_latches_whatever_other_class_bits_it_has(rig: Rig) -> None:
    """A SocketCAN error frame carries its classes as bits of the ID: one that reports bus-off
    together with a controller problem is a bus-off all the same (FAULT, BUS_OFF)."""
    rig.step(200)
    rig.peer_bus.send(can.Message(arbitration_id=CAN_ERR_BUSOFF | CAN_ERR_CRTL,
                                  is_error_frame=True, dlc=8, data=bytes(8)))
    record = rig.step(1)
    assert record.state is State.FAULT
    assert rig.service.core.monitor.first_fault == Fault.BUS_OFF
    assert rig.service.error_frames == 1
    assert rig.service.parser.bus_health.bus_off_frames == 1      # the codec saw it too


class FailingReceiveBus(VirtualBus):
    """A virtual bus whose next ``fail`` receives raise CanOperationError (sends work)."""

    fail = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.fail > 0:
            self.fail -= 1
            raise can.CanOperationError("receive failed")
        return super().recv(timeout)


def test_a_receive_error_ends_the_drain_and_is_a_bus_error(pi_test_artifact) -> None:
    """A receive that raises is one rx error and a BUS_ERROR for the cycle, and ends that
    cycle's drain (a receive that keeps failing must not keep the cycle). With 1000 failures
    queued, each cycle counts one: the first is DEGRADED on BUS_ERROR, the third error in the
    window stops (bus_max_errors 3)."""
    rig = Rig(pi_test_artifact, bus_class=FailingReceiveBus)
    try:
        assert rig.step(200).state is State.ACTIVE
        rig.bus.fail = 1000
        record = rig.step(1)
        assert rig.service.rx_errors == 1
        assert record.state is State.DEGRADED
        assert rig.service.core.monitor.faults == Fault.BUS_ERROR
        assert [rig.step(1).state for _ in range(2)] == [State.DEGRADED, State.SAFE_STOP]
        assert rig.service.rx_errors == 3
        assert rig.service.core.monitor.first_fault == Fault.BUS_ERROR
    finally:
        rig.close()


def test_a_failing_receive_before_the_loop_is_left_to_the_first_drain(pi_test_artifact) -> None:
    """discard_backlog stops at a receive error without raising (its comment: the first
    cycle's drain reports it): 0 frames dropped, and the first cycle counts the error."""
    rig = Rig(pi_test_artifact, bus_class=FailingReceiveBus)
    try:
        rig.send()
        rig.bus.fail = 2
        assert rig.service.discard_backlog() == 0
        assert rig.service.rx_errors == 0
        rig.cycle()
        assert rig.service.rx_errors == 1
    finally:
        rig.close()
