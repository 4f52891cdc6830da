"""bench_sim.faultspec: what a fault spec accepts and refuses, and what it hits.

Written for hand mutations of faultspec.py that test_faults let through (helper-68): window
edges of the checks, the bounds of dlc and rate, the raw field a value is sent in, the
defaults (delay 5 ms, both sensor messages), the value signal of each message, and
bus_silence on every message the ECU sends. Expected values come from the DBC
(dbc/eps.dbc) and the documented rules, counted by hand, not from the implementation."""

from __future__ import annotations

import can
import pytest

from bench_sim.faults import FaultInjector
from bench_sim.faultspec import FaultSpec, fault_from_mapping, parse_fault, specs_from_list
from eps_rt.codec import Packer, Parser
from eps_rt.errors import ConfigError

PERIOD_S = 0.001


def _refusal(text: str) -> str:
    with pytest.raises(ConfigError) as info:
        parse_fault(text)
    message = str(info.value)
    assert "\n" not in message
    return message


# ---------------------------------------------------------------- what is refused

@pytest.mark.parametrize(("text", "line"), [
    # scenario time counts from 0: -0.5 is before the start as -2 is
    ("drop:start=-0.5,end=1", "fault drop: window start -0.5 s is before the scenario's start "
                              "(scenario time counts from 0)"),
    # [1, 1) holds no instant: it would be logged as a fault window and hit nothing
    ("drop:window=1-1", "fault drop: window [1.0, 1.0) is empty"),
    ("delay:delay_ms=-1", "fault delay: delay_s = -0.001 must be >= 0"),
    ("drop:rate=1.5", "fault drop: rate = 1.5 outside (0, 1]"),
    ("drop:messages=", "fault drop: no message named"),
    ("wrong_dlc:dlc=9", "fault wrong_dlc: dlc = 9 outside 0..8"),
])
def test_a_fault_outside_its_documented_range_is_refused(text: str, line: str) -> None:
    assert _refusal(text) == f"--fault {text!r}: {line}"


def test_end_given_beside_a_window_is_refused_as_a_second_setting() -> None:
    assert _refusal("drop:window=1-2,end=3") == ("--fault 'drop:window=1-2,end=3': end sets "
                                                 "t_end_s a second time")


@pytest.mark.parametrize(("key", "value"), [("rate", True), ("t_end_s", False), ("dlc", True)])
def test_a_bool_in_a_scenario_fault_is_no_number(key: str, value: bool) -> None:
    # TOML's true is Python's True, an int: rate = true was a rate of 1, dlc = true a dlc of 1
    kind = "wrong_dlc" if key == "dlc" else "drop"
    with pytest.raises(ConfigError) as info:
        fault_from_mapping({"kind": kind, key: value}, "s.toml faults[0]")
    what = "an integer" if key == "dlc" else "a number"
    assert str(info.value) == f"s.toml faults[0]: '{key}' must be {what}, got {value!r}"


@pytest.mark.parametrize("dlc", [0, 8])
def test_wrong_dlc_takes_every_length_a_classic_frame_may_have(dlc: int) -> None:
    # 0..8 (inclusive both ends): an empty frame, and one padded to 8 bytes
    assert parse_fault(f"wrong_dlc:dlc={dlc}").dlc == dlc


def test_a_scenario_fault_may_name_one_message_as_a_string() -> None:
    spec = fault_from_mapping({"kind": "drop", "messages": "EPS_RackForce"}, "s.toml")
    assert spec.messages == ("EPS_RackForce",)


def test_the_limits_of_the_dbc_range_are_inside_it() -> None:
    # TorsionBarTorque's DBC range is [-20, 20] Nm, both ends valid: stuck_sensor may send
    # 20, out_of_range may not (its frames would be valid)
    assert parse_fault("stuck_sensor:messages=EPS_TorqueSensor,value=20").value == 20.0
    assert parse_fault("stuck_sensor:messages=EPS_TorqueSensor,value=-20").value == -20.0
    text = "out_of_range:messages=EPS_TorqueSensor,value=20"
    assert _refusal(text) == (f"--fault {text!r}: out_of_range value = 20 is inside the DBC "
                              "range [-20, 20] of EPS_TorqueSensor.TorsionBarTorque "
                              "(stuck_sensor sends such values)")


def test_an_out_of_range_value_the_raw_field_rounds_into_the_range_names_the_signed_field(
        ) -> None:
    # 20.0004 Nm in 1 mNm steps is sent as 20.000, inside [-20, 20]; the 16-bit signed field
    # holds -32768 .. 32767 mNm
    text = "out_of_range:messages=EPS_TorqueSensor,value=20.0004"
    assert _refusal(text) == (
        f"--fault {text!r}: out_of_range value = 20.0004 is sent as 20 in "
        "EPS_TorqueSensor.TorsionBarTorque (its raw field holds -32.768 to 32.767 in steps of "
        "0.001), inside the DBC range [-20, 20]: the frames would be valid")


@pytest.mark.parametrize(("specs", "words"), [
    # at a rate too: which delay a frame hit by both gets would depend on the list order
    ([{"kind": "delay", "rate": 0.5, "delay_s": 0.002},
      {"kind": "delay", "delay_s": 0.010, "t_start_s": 1.0, "t_end_s": 2.0}],
     "two delay faults on EPS_TorqueSensor overlap in [1, 2) s (delay_s 0.002 and 0.01;"),
    ([{"kind": "stuck_sensor", "rate": 0.5, "value": 1.0},
      {"kind": "stuck_sensor", "rate": 0.5, "value": 2.0, "t_start_s": 3.0}],
     "two stuck_sensor faults on EPS_TorqueSensor overlap in [3, inf) s (value 1.0 and 2.0;"),
])
def test_overlapping_faults_at_a_rate_with_different_settings_are_refused(specs, words) -> None:
    with pytest.raises(ConfigError) as info:
        specs_from_list(specs, "s.toml")
    assert str(info.value).startswith(f"s.toml: faults[0] and faults[1]: {words}")


# ---------------------------------------------------------------- defaults

SENT_BY_THE_ECU = {
    "EPS_TorqueSensor": {"TorsionBarTorque": 0.5, "TorqueSensorStatus": 0},
    "EPS_RotorVelocity": {"RotorVelocity": 10.0, "RotorVelocityStatus": 0},
    "EPS_RackForce": {"RackForce": 100.0},
    "EPS_SteeringAngle": {"SteeringWheelAngle": 0.2, "SteeringWheelVelocity": 1.0},
    "EPS_VehicleSpeed": {"VehicleSpeed": 50.0},
    "EPS_TorqueReference": {"SteeringTorqueReference": 1.0, "ReferenceValid": 1},
}


def test_a_fault_without_messages_hits_the_two_sensor_messages_only() -> None:
    injector, packer = FaultInjector((FaultSpec("drop"),)), Packer()
    sent = {name: len(injector.transmit(name, values, 0.0, packer))
            for name, values in SENT_BY_THE_ECU.items()}
    assert sent == {"EPS_TorqueSensor": 0, "EPS_RotorVelocity": 0, "EPS_RackForce": 1,
                    "EPS_SteeringAngle": 1, "EPS_VehicleSpeed": 1, "EPS_TorqueReference": 1}
    assert injector.counts["drop"] == 2


def test_bus_silence_silences_every_message_the_ecu_sends() -> None:
    """bus_silence ignores messages (it may not name any): in its window the ECU sends no
    frame of any of its six messages, before and after it every one."""
    injector, packer = FaultInjector((FaultSpec("bus_silence", t_start_s=0.002,
                                                t_end_s=0.004),)), Packer()
    sent = []
    for k in range(6):
        names = [name for name, values in SENT_BY_THE_ECU.items()
                 for _ in injector.transmit(name, values, k * PERIOD_S, packer)]
        sent.append(len(names))
    assert sent == [6, 6, 0, 0, 6, 6]
    assert injector.counts["bus_silence"] == 12


def test_the_default_delay_is_5_ms() -> None:
    # frame 10 held 5 periods of 1 ms: out after frame 15, before frame 16
    injector, packer = FaultInjector((parse_fault("delay:window=0.010-0.011"),)), Packer()
    counters = []
    for k in range(20):
        t_s = k * PERIOD_S
        frames = injector.transmit("EPS_TorqueSensor", SENT_BY_THE_ECU["EPS_TorqueSensor"], t_s,
                                   packer) + injector.due(t_s)
        counters += [m.data[1] & 0x0F for m in frames]
    assert counters == [*range(10), 11, 12, 13, 14, 15, 10, 0, 1, 2, 3]


# ---------------------------------------------------------------- the value signal of each message

VALUE_OF = {"EPS_TorqueSensor": ("TorsionBarTorque", 1.5),
            "EPS_RotorVelocity": ("RotorVelocity", -25.0),
            "EPS_RackForce": ("RackForce", 2000.0),
            "EPS_SteeringAngle": ("SteeringWheelAngle", -1.25),
            "EPS_VehicleSpeed": ("VehicleSpeed", 120.0),
            "EPS_TorqueReference": ("SteeringTorqueReference", -2.0)}
"""The value signal stuck_sensor and out_of_range act on (the README's list), and a stuck
value inside its DBC range."""


@pytest.mark.parametrize("name", list(VALUE_OF))
def test_stuck_sensor_freezes_the_value_signal_of_each_message(name: str) -> None:
    signal, stuck = VALUE_OF[name]
    injector, packer = FaultInjector((FaultSpec("stuck_sensor", (name,), value=stuck,
                                                t_start_s=0.002, t_end_s=0.004),)), Packer()
    parser = Parser(messages=[name])
    got = []
    for k in range(6):
        values = dict(SENT_BY_THE_ECU[name])
        values[signal] = values[signal] * (1 + 0.1 * k) if values[signal] else 0.1 * k
        for frame in injector.transmit(name, values, k * PERIOD_S, packer):
            decoded = parser.feed(frame, k)
            assert decoded is not None           # valid frames: nothing to see for E2E
            got.append((round(decoded.values[signal], 6),
                        {s: decoded.values[s] for s in SENT_BY_THE_ECU[name] if s != signal}))
    assert [v for v, _ in got[2:4]] == [stuck, stuck]
    assert stuck not in [v for v, _ in got[:2] + got[4:]]
    # the other signals go on as sent
    assert all(rest == {s: pytest.approx(SENT_BY_THE_ECU[name][s]) for s in rest}
               for _, rest in got)
    assert injector.counts["stuck_sensor"] == 2


@pytest.mark.parametrize("name", list(VALUE_OF))
def test_out_of_range_hits_the_value_signal_of_each_message(name: str) -> None:
    """Default value 1.5 x the DBC maximum of the message's value signal (20 Nm: 30 Nm,
    300 rad/s: 450, 30000 N: 45000, 15 rad: 22.5, 300 km/h: 450, 10 Nm: 15): range errors
    with valid E2E, every frame of the window."""
    injector, packer = FaultInjector((FaultSpec("out_of_range", (name,)),)), Packer()
    parser = Parser(messages=[name])
    for k in range(5):
        for frame in injector.transmit(name, SENT_BY_THE_ECU[name], k * PERIOD_S, packer):
            assert parser.feed(frame, k) is None
    health = parser.health[name]
    assert health.range_errors == 5 and health.crc_errors == 0 and health.counter_repeats == 0
    assert injector.counts["out_of_range"] == 5


# ---------------------------------------------------------------- the raw field of out_of_range

def _torque_raw(value: float) -> int:
    injector = FaultInjector((FaultSpec("out_of_range", ("EPS_TorqueSensor",), value=value),))
    (frame,) = injector.transmit("EPS_TorqueSensor", SENT_BY_THE_ECU["EPS_TorqueSensor"], 0.0,
                                 Packer())
    parser = Parser(messages=["EPS_TorqueSensor"])
    assert parser.feed(frame, 0) is None and parser.health["EPS_TorqueSensor"].range_errors == 1
    return int.from_bytes(frame.data[2:4], "little", signed=True)


@pytest.mark.parametrize(("value", "raw"), [
    (100.0, 32767),       # beyond the 16-bit signed field: saturated at its top, 32.767 Nm
    (-100.0, -32768),     # and at its bottom, -32.768 Nm (not wrapped into a valid value)
    (25.0006, 25001),     # rounded to the nearest 1 mNm step, not truncated
    (-25.0006, -25001),
])
def test_out_of_range_is_sent_as_the_nearest_raw_value_the_field_holds(value: float,
                                                                       raw: int) -> None:
    assert _torque_raw(value) == raw


def test_an_out_of_range_speed_that_rounds_above_the_range_is_sent() -> None:
    # 300.006 km/h in 0.01 km/h steps is 300.01, above the DBC maximum 300 (300.004 would
    # be 300.00, refused): accepted, and sent as raw 30001
    spec = parse_fault("out_of_range:messages=EPS_VehicleSpeed,value=300.006")
    injector, packer = FaultInjector((spec,)), Packer()
    (frame,) = injector.transmit("EPS_VehicleSpeed", {"VehicleSpeed": 50.0}, 0.0, packer)
    assert int.from_bytes(frame.data[2:4], "little") == 30001
    parser = Parser(messages=["EPS_VehicleSpeed"])
    assert parser.feed(frame, 0) is None
    assert parser.health["EPS_VehicleSpeed"].range_errors == 1


def test_bus_silence_on_a_virtual_bus_receives_nothing_in_its_window() -> None:
    """A bus_silence from the command line and its frames on a real virtual bus: nothing
    received in the window, every frame outside it (the hand count above, via python-can)."""
    injector, packer = FaultInjector((parse_fault("bus_silence:window=0.002-0.004"),)), Packer()
    with can.Bus(interface="virtual", channel="faultspec", receive_own_messages=False) as tx, \
            can.Bus(interface="virtual", channel="faultspec") as rx:
        for k in range(6):
            for name, values in SENT_BY_THE_ECU.items():
                for frame in injector.transmit(name, values, k * PERIOD_S, packer):
                    tx.send(frame)
        got = []
        while (msg := rx.recv(timeout=0.0)) is not None:
            got.append(msg.arbitration_id)
    assert len(got) == 4 * 6
    assert sorted(set(got)) == [0x0A0, 0x0A1, 0x0B0, 0x3A0, 0x3A1, 0x3A2]


HUGE = 10 ** 400                # TOML loads an integer of any length


@pytest.mark.parametrize(("key", "line"), [
    ("rate", "'rate' = an integer of 401 digits, beyond the float64 range"),
    ("t_end_s", "'t_end_s' = an integer of 401 digits, beyond the float64 range"),
])
def test_a_huge_integer_in_a_fault_table_is_refused_in_one_line(key: str, line: str) -> None:
    """A 400-digit rate or window end in a scenario's [[faults]] ended eps-sim run in an
    OverflowError traceback (math.isnan, float()); a 400-digit dlc was echoed in full."""
    with pytest.raises(ConfigError) as caught:
        fault_from_mapping({"kind": "drop", key: HUGE}, "s.toml faults[0]")
    assert str(caught.value) == f"s.toml faults[0]: {line}"
    with pytest.raises(ConfigError) as caught:
        fault_from_mapping({"kind": "wrong_dlc", "dlc": HUGE}, "s.toml faults[0]")
    assert str(caught.value) == ("s.toml faults[0]: fault wrong_dlc: dlc = an integer of 401 "
                                 "digits outside 0..8")


@pytest.mark.parametrize(("window", "start", "end"), [
    ("1e-3-2e-3", 1e-3, 2e-3), ("0.5-1", 0.5, 1.0), ("1E-1-2", 0.1, 2.0), ("2-3e+0", 2.0, 3.0),
])
def test_a_window_splits_at_the_dash_between_its_numbers(window: str, start: float,
                                                         end: float) -> None:
    """window=START-END was split at its first '-', so an exponent's sign (1e-3-2e-3)
    was taken for the dash between the numbers: "'1e-3-2e-3' is not a number"."""
    spec = parse_fault(f"drop:window={window}")
    assert (spec.t_start_s, spec.t_end_s) == (start, end)
