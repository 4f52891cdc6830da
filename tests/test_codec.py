"""The CAN contract (dbc/eps.dbc) and the E2E codec: packer, parser, health counters."""

from __future__ import annotations

import math
from pathlib import Path

import can
import cantools
import pytest
from crccheck.crc import Crc8SaeJ1850
from hypothesis import example, given, settings
from hypothesis import strategies as st

from eps_rt.codec import (
    CAN_ERR_BUSOFF,
    CodecError,
    Packer,
    Parser,
    load_dbc,
)
from eps_rt.resources import dbc_path

REPO_DBC = Path(__file__).resolve().parent.parent / "dbc" / "eps.dbc"
CONTRACT = {
    "EPS_TorqueSensor": {"TorsionBarTorque", "TorqueSensorStatus"},
    "EPS_RotorVelocity": {"RotorVelocity", "RotorVelocityStatus"},
    "EPS_MotorTorqueCmd": {"MotorTorqueRequest", "ControlActive"},
    "EPS_TorqueReference": {"SteeringTorqueReference", "ReferenceValid"},
    "EPS_ControllerStatus": {"State", "FaultCode", "LoopOverruns"},
}
SENSOR = "EPS_TorqueSensor"
CMD = "EPS_MotorTorqueCmd"


def _sealed(frame_id: int, payload: bytes) -> bytes:
    """Payload with byte 0 set to the CRC per DESIGN.md, computed with crccheck."""
    body = bytes(payload[1:])
    crc = Crc8SaeJ1850.calc(bytes([frame_id & 0xFF, frame_id >> 8]) + body)
    return bytes([crc]) + body


def _sensor_payload(counter: int, torque_raw: int, status: int = 0) -> bytes:
    """EPS_TorqueSensor laid out by hand: byte1 = counter | status << 4, bytes 2-3 int16 LE."""
    return _sealed(
        0x0A0, bytes([0, counter | status << 4]) + torque_raw.to_bytes(2, "little", signed=True)
    )


def _frame(payload: bytes, frame_id: int = 0x0A0, **kwargs: object) -> can.Message:
    return can.Message(arbitration_id=frame_id, is_extended_id=False, data=payload, **kwargs)


# --- the DBC ----------------------------------------------------------------------------------


def test_dbc_is_shipped_and_is_the_repository_file() -> None:
    assert dbc_path().resolve() == REPO_DBC.resolve()
    assert load_dbc() is load_dbc(REPO_DBC)  # cached per resolved path


def test_dbc_loads_with_strict_checks_and_has_the_contract() -> None:
    db = cantools.database.load_file(REPO_DBC, strict=True)
    for name, signals in CONTRACT.items():
        message = db.get_message_by_name(name)
        assert not message.is_extended_frame
        assert {s.name for s in message.signals} == signals | {"AliveCounter", "CRC"}
    for message in db.messages:
        crc = message.get_signal_by_name("CRC")
        counter = message.get_signal_by_name("AliveCounter")
        assert (crc.start, crc.length) == (0, 8)
        assert (counter.start, counter.length) == (8, 4)
        assert message.comment
        for signal in message.signals:
            assert signal.comment, f"{message.name}.{signal.name} has no comment"
            assert signal.minimum is not None and signal.maximum is not None
    # the simulator's own messages
    assert {"EPS_RackForce", "EPS_SteeringAngle", "EPS_VehicleSpeed"} <= {
        m.name for m in db.messages
    }
    assert db.get_message_by_name("EPS_RackForce").get_signal_by_name("RackForce").unit == "N"


def test_priorities_sensor_and_command_frames_win_arbitration() -> None:
    db = load_dbc()
    fast = [db.get_message_by_name(n).frame_id for n in ("EPS_TorqueSensor",
                                                         "EPS_RotorVelocity",
                                                         "EPS_MotorTorqueCmd")]
    others = [m.frame_id for m in db.messages if m.frame_id not in fast]
    assert max(fast) < min(others)


def test_scalings_an_eps_engineer_expects() -> None:
    db = load_dbc()
    torque = db.get_message_by_name(SENSOR).get_signal_by_name("TorsionBarTorque")
    assert torque.unit == "Nm" and torque.scale <= 0.01 and torque.maximum >= 20
    velocity = db.get_message_by_name("EPS_RotorVelocity").get_signal_by_name("RotorVelocity")
    assert velocity.unit == "rad/s" and velocity.maximum >= 300
    request = db.get_message_by_name(CMD).get_signal_by_name("MotorTorqueRequest")
    assert request.unit == "Nm" and request.minimum == -10 and request.maximum == 10
    state = db.get_message_by_name("EPS_ControllerStatus").get_signal_by_name("State")
    assert dict(state.choices) == {0: "INIT", 1: "ACTIVE", 2: "DEGRADED", 3: "SAFE_STOP",
                                   4: "FAULT"}


def test_load_dbc_rejects_a_message_without_e2e_signals(tmp_path: Path) -> None:
    bad = tmp_path / "bad.dbc"
    bad.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n'
        'BO_ 256 NoE2E: 2 A\n SG_ Value : 0|16@1+ (1,0) [0|100] "" A\n'
    )
    with pytest.raises(CodecError, match="NoE2E: missing E2E signal"):
        load_dbc(bad)
    with pytest.raises(CodecError, match="cannot read DBC"):
        load_dbc(tmp_path / "missing.dbc")


# --- packer -----------------------------------------------------------------------------------


def test_pack_lays_out_bytes_as_the_dbc_says() -> None:
    msg = Packer().pack(CMD, {"MotorTorqueRequest": 1.5, "ControlActive": 1})
    assert (msg.arbitration_id, msg.is_extended_id, msg.dlc) == (0x0A4, False, 4)
    # byte1: counter 0 | ControlActive << 4; bytes 2-3: 1500 mNm = 0x05DC little-endian
    body = bytes([0x10, 0xDC, 0x05])
    assert bytes(msg.data) == bytes([Crc8SaeJ1850.calc(bytes([0xA4, 0x00]) + body)]) + body


def test_pack_counter_rolls_per_message_and_wraps() -> None:
    packer = Packer()
    counters = [packer.pack(CMD, {"MotorTorqueRequest": 0.0, "ControlActive": 0}).data[1] & 0xF
                for _ in range(20)]
    assert counters == [*range(16), 0, 1, 2, 3]
    other = packer.pack(SENSOR, {"TorsionBarTorque": 0.0, "TorqueSensorStatus": 0})
    assert other.data[1] & 0xF == 0  # each message has its own counter
    assert packer.next_counter(CMD) == 4
    fixed = packer.pack(CMD, {"MotorTorqueRequest": 0.0, "ControlActive": 0}, counter=9)
    assert fixed.data[1] & 0xF == 9 and packer.next_counter(CMD) == 4


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"MotorTorqueRequest": 10.5, "ControlActive": 1},
         r"EPS_MotorTorqueCmd.MotorTorqueRequest = 10.5 outside its DBC range \[-10, 10\]"),
        ({"MotorTorqueRequest": math.nan, "ControlActive": 1}, "MotorTorqueRequest = nan"),
        ({"MotorTorqueRequest": -math.inf, "ControlActive": 1}, "MotorTorqueRequest = -inf"),
        ({"MotorTorqueRequest": 1.0, "ControlActive": 2}, "ControlActive = 2 outside"),
        ({"MotorTorqueRequest": "1.0", "ControlActive": 1}, "MotorTorqueRequest = '1.0' is not a"),
        ({"MotorTorqueRequest": 1.0}, "missing signal value.*ControlActive"),
        ({"MotorTorqueRequest": 1.0, "ControlActive": 1, "AliveCounter": 3},
         "AliveCounter is filled by the packer"),
        ({"MotorTorqueRequest": 1.0, "ControlActive": 1, "Torque": 3}, "unknown signal.*Torque"),
        # as many values as signals, one under a wrong name: was a KeyError 'ControlActive'
        ({"MotorTorqueRequest": 1.0, "Torque": 1},
         r"EPS_MotorTorqueCmd: missing signal value\(s\) ControlActive$"),
        # the CRC is the packer's as the counter is, not a signal the DBC lacks
        ({"MotorTorqueRequest": 1.0, "ControlActive": 1, "CRC": 0x5A},
         r"EPS_MotorTorqueCmd: CRC is filled by the packer$"),
    ],
)
def test_pack_refuses_bad_values_naming_them(values: dict, message: str) -> None:
    packer = Packer()
    with pytest.raises(CodecError, match=message):
        packer.pack(CMD, values)
    assert packer.next_counter(CMD) == 0  # a refused frame does not use up a counter


def test_a_numpy_bool_packs_like_a_python_bool() -> None:
    """A flag computed with numpy (``np.bool_``, e.g. ``active = speed > 0``) is a 0/1 as
    Python's bool is; it was refused as 'ControlActive = np.True_ is not a number'."""
    import numpy as np

    packer = Packer()
    for flag in (True, False):
        expected = packer.pack(CMD, {"MotorTorqueRequest": 0.5, "ControlActive": flag},
                               counter=3).data
        got = packer.pack(CMD, {"MotorTorqueRequest": 0.5, "ControlActive": np.bool_(flag)},
                          counter=3).data
        assert bytes(got) == bytes(expected)
        assert got[1] == 3 | flag << 4                    # ControlActive is bit 12
    assert packer.pack(CMD, {"MotorTorqueRequest": np.bool_(True), "ControlActive": 0},
                       counter=0).data[2:4] == (1000).to_bytes(2, "little")   # 1.0 Nm


def test_pack_unknown_message() -> None:
    with pytest.raises(CodecError, match="unknown CAN message 'EPS_Nope'"):
        Packer().pack("EPS_Nope", {})
    # the counter of a message the DBC lacks: the same CodecError, not a KeyError
    with pytest.raises(CodecError, match=r"^unknown CAN message 'EPS_Nope' \(not in the DBC\)$"):
        Packer().next_counter("EPS_Nope")
    with pytest.raises(CodecError, match=r"^unknown CAN message 'EPS_Nope' \(not in the DBC\)$"):
        Packer().frame_id("EPS_Nope")
    assert Packer().frame_id(CMD) == 0x0A4


# --- round trip over a real python-can virtual bus --------------------------------------------


def test_round_trip_over_virtual_bus() -> None:
    packer = Packer()
    parser = Parser(messages=[SENSOR, CMD, "EPS_ControllerStatus"])
    sent = [
        (SENSOR, {"TorsionBarTorque": -19.999, "TorqueSensorStatus": 2}),
        (CMD, {"MotorTorqueRequest": 3.14159, "ControlActive": 1}),
        ("EPS_ControllerStatus", {"State": 3, "FaultCode": 1, "LoopOverruns": 65535}),
    ] * 20
    with can.Bus(interface="virtual", channel="codec-rt", receive_own_messages=False) as tx, \
         can.Bus(interface="virtual", channel="codec-rt") as rx:
        for name, values in sent:
            tx.send(packer.pack(name, values))
        received = []
        for t_ns in range(len(sent)):
            msg = rx.recv(timeout=1.0)
            assert msg is not None
            received.append(parser.feed(msg, t_ns))
    assert all(frame is not None for frame in received)
    for (name, values), frame in zip(sent, received, strict=True):
        assert frame.name == name
        for signal, value in values.items():
            assert frame.values[signal] == pytest.approx(value, abs=0.0005)  # half an LSB
    assert parser.health[CMD].valid == 20 and parser.health[CMD].rejected == 0
    assert [f.counter for f in received if f.name == CMD] == [*range(16), 0, 1, 2, 3]


@settings(max_examples=60, deadline=None)
@given(
    torque_nm=st.floats(-20, 20),
    velocity_radps=st.floats(-300, 300),
)
def test_any_in_range_value_round_trips_within_half_an_lsb(
    torque_nm: float, velocity_radps: float
) -> None:
    packer, parser = Packer(), Parser()
    a = parser.feed(packer.pack(SENSOR, {"TorsionBarTorque": torque_nm,
                                         "TorqueSensorStatus": 0}), 1)
    b = parser.feed(packer.pack("EPS_RotorVelocity", {"RotorVelocity": velocity_radps,
                                                      "RotorVelocityStatus": 0}), 1)
    assert abs(a.values["TorsionBarTorque"] - torque_nm) <= 0.0005 + 1e-12
    assert abs(b.values["RotorVelocity"] - velocity_radps) <= 0.005 + 1e-12


def test_every_signal_round_trips_at_both_ends_of_its_range() -> None:
    db = load_dbc()
    packer, parser = Packer(db), Parser(db)
    for message in db.messages:
        signals = [s for s in message.signals if s.name not in ("CRC", "AliveCounter")]
        for end in ("minimum", "maximum"):
            values = {s.name: float(getattr(s, end)) for s in signals}
            frame = parser.feed(packer.pack(message.name, values), 0)
            assert frame is not None, f"{message.name} at its {end}"
            assert frame.values == pytest.approx(values, abs=1e-9)


# --- parser: every bad frame kind is rejected and counted --------------------------------------


def _primed_parser(**kwargs: object) -> Parser:
    parser = Parser(messages=[SENSOR], **kwargs)
    assert parser.feed(_frame(_sensor_payload(0, 1000)), 10) is not None
    return parser


def test_valid_hand_built_frame_decodes_to_physical_values() -> None:
    parser = Parser(messages=[SENSOR])
    frame = parser.feed(_frame(_sensor_payload(7, -1234, status=2)), 42)
    assert frame.values == {"TorsionBarTorque": pytest.approx(-1.234), "TorqueSensorStatus": 2}
    assert (frame.counter, frame.t_ns, frame.lost_frames) == (7, 42, 0)
    # the health record says when the last valid frame came, and a rejected one moves nothing
    assert parser.health[SENSOR].last_valid_t_ns == 42
    assert parser.feed(_frame(_sensor_payload(7, -1234, status=2)), 43) is None   # a repeat
    assert parser.health[SENSOR].as_dict()["last_valid_t_ns"] == 42


@pytest.mark.parametrize(
    ("kind", "msg"),
    [
        ("crc_errors", _frame(bytes([_sensor_payload(1, 1000)[0] ^ 0x01])
                              + _sensor_payload(1, 1000)[1:])),
        ("crc_errors", _frame(_sensor_payload(1, 1000)[:3] + bytes([0x04]))),  # payload bit flip
        ("dlc_errors", _frame(_sensor_payload(1, 1000) + b"\x00")),
        ("dlc_errors", _frame(_sensor_payload(1, 1000)[:3])),
        # the right 4 bytes, but a DLC field that says 5 (python-can builds it with check=False)
        ("dlc_errors", can.Message(arbitration_id=0x0A0, is_extended_id=False,
                                   data=_sensor_payload(1, 1000), dlc=5, check=False)),
        ("counter_repeats", _frame(_sensor_payload(0, 2000))),
        ("counter_jumps", _frame(_sensor_payload(3, 2000))),
        ("range_errors", _frame(_sensor_payload(1, 20001))),  # 20.001 Nm > 20 Nm
        ("range_errors", _frame(_sensor_payload(1, 1000, status=4))),  # status code not in table
        ("remote_frames", _frame(b"", is_remote_frame=True, dlc=4)),
        # the right ID, length, counter and CRC, but a CAN FD frame of a classic message
        ("format_errors", _frame(_sensor_payload(1, 1000), is_fd=True)),
    ],
)
def test_bad_frame_is_rejected_counted_and_never_surfaces(kind: str, msg: can.Message) -> None:
    parser = _primed_parser()
    assert parser.feed(msg, 20) is None
    health = parser.health[SENSOR]
    assert getattr(health, kind) == 1
    assert (health.rejected, health.consecutive_rejects, health.valid) == (1, 1, 1)
    latest = parser.latest(SENSOR)
    assert (latest.t_ns, latest.values["TorsionBarTorque"]) == (10, pytest.approx(1.0))


def test_counter_jump_resyncs_and_counts_lost_frames() -> None:
    parser = _primed_parser()
    assert parser.feed(_frame(_sensor_payload(4, 10)), 20) is None  # 3 frames lost: rejected
    frame = parser.feed(_frame(_sensor_payload(5, 10)), 21)  # in sequence again: accepted
    assert frame is not None and frame.lost_frames == 0
    health = parser.health[SENSOR]
    assert (health.counter_jumps, health.lost_frames, health.consecutive_rejects) == (1, 3, 0)


def test_tolerated_counter_jump_is_accepted_and_counted() -> None:
    parser = _primed_parser(max_counter_jump=3)
    frame = parser.feed(_frame(_sensor_payload(3, 10)), 20)  # wraps fine too: 0 -> 3
    assert frame is not None and frame.lost_frames == 2
    assert parser.feed(_frame(_sensor_payload(8, 10)), 21) is None  # 4 lost > tolerance
    health = parser.health[SENSOR]
    assert (health.counter_jumps, health.lost_frames, health.valid) == (1, 6, 2)


def test_counter_wraps_from_15_to_0() -> None:
    parser = Parser(messages=[SENSOR])
    assert parser.feed(_frame(_sensor_payload(15, 0)), 1) is not None
    assert parser.feed(_frame(_sensor_payload(0, 0)), 2) is not None
    assert parser.health[SENSOR].rejected == 0


def test_error_unknown_extended_and_ignored_frames_are_counted_on_the_bus() -> None:
    parser = Parser(messages=[SENSOR])
    assert parser.feed(can.Message(is_error_frame=True, arbitration_id=0x004), 5) is None
    assert parser.feed(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF), 6) is None
    assert parser.feed(_frame(_sensor_payload(0, 0), frame_id=0x123), 7) is None
    assert parser.feed(can.Message(arbitration_id=0x0A0, is_extended_id=True,
                                   data=_sensor_payload(0, 0)), 8) is None
    cmd = Packer().pack(CMD, {"MotorTorqueRequest": 0.0, "ControlActive": 0})
    assert parser.feed(cmd, 9) is None
    bus = parser.bus_health
    assert (bus.error_frames, bus.bus_off_frames, bus.last_error_t_ns) == (2, 1, 6)
    assert bus.unknown_ids == {0x123: 1, 0x0A0 | 1 << 31: 1} and bus.unknown_frames == 2
    assert bus.ignored == 1
    assert parser.health[SENSOR].frames == 0 and parser.latest(SENSOR) is None


def test_age_freshness_and_can_valid() -> None:
    packer = Packer()
    parser = Parser(messages=[SENSOR, "EPS_TorqueReference"],
                    timeouts_ns={"EPS_TorqueReference": 50_000_000})
    assert parser.timeouts_ns[SENSOR] == 10_000_000  # 10 x the DBC's 1 ms cycle time
    assert not parser.can_valid(0) and parser.age_ns(SENSOR, 0) is None
    parser.feed(packer.pack(SENSOR, {"TorsionBarTorque": 0.5, "TorqueSensorStatus": 0}), 1_000)
    parser.feed(packer.pack("EPS_TorqueReference",
                            {"SteeringTorqueReference": 1.0, "ReferenceValid": 1}), 2_000)
    assert parser.age_ns(SENSOR, 3_001_000) == 3_000_000
    assert parser.can_valid(10_001_000)
    assert not parser.can_valid(10_001_001)  # sensor older than 10 ms
    assert parser.is_fresh("EPS_TorqueReference", 50_002_000)
    parser.reset()  # forgets samples and counters, keeps statistics
    assert parser.latest(SENSOR) is None and parser.health[SENSOR].valid == 1


def test_parser_refuses_unknown_subscriptions() -> None:
    with pytest.raises(CodecError, match="EPS_Nope"):
        Parser(messages=["EPS_Nope"])
    with pytest.raises(CodecError, match="max_counter_jump"):
        Parser(max_counter_jump=16)
    # 0 would reject every frame after the first as a counter jump: refused, not a dead parser
    with pytest.raises(CodecError, match=r"^max_counter_jump = 0 outside \[1, 15\]$"):
        Parser(max_counter_jump=0)
    # a timeout for a message the parser does not receive (a typo, a missing subscription)
    # would be silently without effect
    with pytest.raises(CodecError, match=r"^timeout given for unsubscribed message\(s\) "
                                         r"EPS_MotorTorqueCmd$"):
        Parser(messages=[SENSOR], timeouts_ns={CMD: 5_000_000})
    with pytest.raises(CodecError, match="not subscribed"):
        Parser(messages=[SENSOR]).latest(CMD)


_LENGTHS = {m.frame_id: m.length for m in load_dbc().messages}


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0x0A0, 0x0A1, 0x0A4, 0x0B0, 0x7FF]),
                          st.binary(min_size=0, max_size=8),
                          st.sampled_from(["raw", "sealed", "fitted"])), max_size=40))
@example([(0x0A0, bytes([0, 0x00, 0x10, 0x27]), "fitted"),        # 10 Nm: valid
          (0x0A0, bytes([0, 0x01, 0x30, 0x75]), "fitted"),        # 30 Nm: out of range
          (0x0A1, bytes([0, 0x05, 0x00, 0x01]), "fitted")])       # 2.56 rad/s: valid
def test_random_frame_streams_never_yield_invalid_values(frames: list) -> None:
    """Whatever arrives, a decoded frame has the DBC's length, the design CRC and values
    inside the DBC ranges. A third of the frames carry a correct CRC, a third also the
    message's length ("fitted"): random bytes of a random length almost never pass the DLC
    check, so without those the checks below would hardly ever run (about 1 % of frames)."""
    db = load_dbc()
    parser = Parser()
    decoded_frames = 0
    for t_ns, (frame_id, raw, kind) in enumerate(frames):
        if kind == "fitted" and frame_id in _LENGTHS:
            raw = (raw + bytes(8))[:_LENGTHS[frame_id]]
        data = _sealed(frame_id, raw) if kind != "raw" and raw else raw
        decoded = parser.feed(_frame(data, frame_id=frame_id), t_ns)
        if decoded is None:
            continue
        decoded_frames += 1
        message = db.get_message_by_frame_id(frame_id)
        assert len(data) == message.length
        assert data[0] == Crc8SaeJ1850.calc(bytes([frame_id & 0xFF, frame_id >> 8]) + data[1:])
        for signal in message.signals:
            if signal.name in decoded.values:
                assert signal.minimum <= decoded.values[signal.name] <= signal.maximum
    total = sum(h.valid + h.rejected for h in parser.health.values())
    assert total + parser.bus_health.unknown_frames == len(frames)
    assert decoded_frames == sum(h.valid for h in parser.health.values())


_COPY_KINDS = {"crc": "crc_errors", "dlc": "dlc_errors", "remote": "remote_frames"}
_SENDER_EVENTS = st.lists(
    st.tuples(
        st.sampled_from(["good", "good", "good", "out_of_range"]),
        st.integers(0, 3),  # frames lost on the wire before this one (0 mostly)
        st.lists(st.sampled_from(["crc", "dlc", "remote"]), max_size=2),  # corrupted copies
    ),
    min_size=1,
    max_size=60,
)


@settings(max_examples=100, deadline=None)
@given(events=_SENDER_EVENTS, first_counter=st.integers(0, 15))
def test_health_counts_match_an_independent_model_of_the_stream(
    events: list, first_counter: int
) -> None:
    """A sender with a rolling counter; frames lost, corrupted copies injected, bad values.

    Expected counts follow from the documented policy alone: corrupted copies are rejected
    before the counter check; after lost frames the next frame is a counter jump (rejected,
    re-synchronising); otherwise an out-of-range value is a range error and the rest valid.
    """
    parser = Parser(messages=[SENSOR])
    counter = first_counter
    expected = dict.fromkeys(["valid", "crc_errors", "dlc_errors", "remote_frames",
                              "counter_jumps", "lost_frames", "range_errors"], 0)
    seen_any = False
    t_ns = 0
    for kind, lost, copies in events:
        counter = (counter + lost) % 16  # the sender ran on while frames were lost
        raw = 25_000 if kind == "out_of_range" else 1_234  # 25 Nm > 20 Nm
        payload = _sensor_payload(counter, raw)
        for copy in copies:
            t_ns += 1
            if copy == "crc":
                bad = bytearray(payload)
                bad[2] ^= 0x10
                assert parser.feed(_frame(bytes(bad)), t_ns) is None
            elif copy == "dlc":
                assert parser.feed(_frame(payload[:3]), t_ns) is None
            else:
                assert parser.feed(_frame(b"", is_remote_frame=True, dlc=4), t_ns) is None
            expected[_COPY_KINDS[copy]] += 1
        t_ns += 1
        frame = parser.feed(_frame(payload), t_ns)
        if seen_any and lost:
            expected["counter_jumps"] += 1
            expected["lost_frames"] += lost
            assert frame is None
        elif kind == "out_of_range":
            expected["range_errors"] += 1
            assert frame is None
        else:
            expected["valid"] += 1
            assert frame is not None and frame.counter == counter
        seen_any = True
        counter = (counter + 1) % 16
    health = parser.health[SENSOR]
    assert {key: getattr(health, key) for key in expected} == expected
    assert health.rejected == health.frames - health.valid
    assert health.counter_repeats == 0


def test_reset_counters_restarts_every_rolling_counter_at_0() -> None:
    """A sender restart: every message's next frame carries AliveCounter 0 again."""
    packer = Packer()
    for _ in range(5):
        packer.pack(CMD, {"MotorTorqueRequest": 0.0, "ControlActive": 0})
    packer.pack(SENSOR, {"TorsionBarTorque": 0.0, "TorqueSensorStatus": 0})
    assert (packer.next_counter(CMD), packer.next_counter(SENSOR)) == (5, 1)
    packer.reset_counters()
    assert (packer.next_counter(CMD), packer.next_counter(SENSOR)) == (0, 0)
    assert packer.pack(CMD, {"MotorTorqueRequest": 0.0, "ControlActive": 0}).data[1] & 0xF == 0


def test_a_message_without_a_cycle_time_times_out_after_100_ms(tmp_path: Path) -> None:
    """Parser's default timeout: 10 x GenMsgCycleTime, 100 ms where the DBC gives none
    (the reference's 10 ms cycle line taken out of a copy of the shipped DBC)."""
    line = 'BA_ "GenMsgCycleTime" BO_ 176 10;\n'
    text = dbc_path().read_text()
    assert line in text
    path = tmp_path / "no_cycle.dbc"
    path.write_text(text.replace(line, ""))
    parser = Parser(load_dbc(path), messages=["EPS_TorqueReference", SENSOR])
    assert parser.timeouts_ns == {"EPS_TorqueReference": 100_000_000, SENSOR: 10_000_000}
    assert Parser(messages=["EPS_TorqueReference"]).timeouts_ns == {
        "EPS_TorqueReference": 100_000_000}                       # 10 x its 10 ms


def test_a_counter_in_the_high_nibble_of_its_byte_is_read_there(tmp_path: Path) -> None:
    """A user DBC may put the AliveCounter in bits 12-15 (status in 8-11): the parser reads it
    there. Reading the low nibble instead took the constant status for the counter, and every
    frame after the first was a repeat."""
    text = dbc_path().read_text()
    lines = (' SG_ AliveCounter : 8|4@1+ (1,0) [0|15] "" EPS_RT\n'
             ' SG_ TorqueSensorStatus : 12|4@1+ (1,0) [0|3] "" EPS_RT\n')
    assert lines in text
    path = tmp_path / "high_counter.dbc"
    path.write_text(text.replace(lines, ' SG_ AliveCounter : 12|4@1+ (1,0) [0|15] "" EPS_RT\n'
                                        ' SG_ TorqueSensorStatus : 8|4@1+ (1,0) [0|3] "" EPS_RT\n'))
    db = load_dbc(path)
    packer, parser = Packer(db), Parser(db, messages=[SENSOR])
    frames = [packer.pack(SENSOR, {"TorsionBarTorque": 0.5, "TorqueSensorStatus": 2})
              for _ in range(18)]
    assert [f.data[1] for f in frames] == [c << 4 | 2 for c in [*range(16), 0, 1]]
    decoded = [parser.feed(f, t) for t, f in enumerate(frames)]
    assert [d.counter for d in decoded] == [*range(16), 0, 1]
    health = parser.health[SENSOR]
    assert (health.valid, health.rejected, health.counter_repeats) == (18, 0, 0)
    # a repeated counter there is still a repeat, and a jump a jump
    assert parser.feed(frames[17], 18) is None
    assert parser.feed(packer.pack(SENSOR, {"TorsionBarTorque": 0.5, "TorqueSensorStatus": 2},
                                   counter=5), 19) is None
    assert (health.counter_repeats, health.counter_jumps, health.lost_frames) == (1, 1, 3)


def test_a_parser_that_subscribes_to_nothing_is_refused(tmp_path: Path) -> None:
    """Parser(messages=[]) subscribed to nothing, and its can_valid() (all() of no message) was
    True for ever: a receiver that had never heard a frame called its inputs valid. A DBC
    without messages made the same parser by default. Both are refused, as a ValueError."""
    with pytest.raises(ValueError, match=r"^a Parser needs at least one message to subscribe "
                                         r"to \(messages is empty\): with none, can_valid\(\) "
                                         r"is always True$"):
        Parser(messages=[])
    with pytest.raises(CodecError, match=r"\(messages is empty\)"):
        Parser(messages=iter(()))
    empty = tmp_path / "empty.dbc"
    empty.write_text('VERSION ""\n\nBU_: ECU\n')
    with pytest.raises(CodecError, match=r"^a Parser needs at least one message to subscribe "
                                         r"to \(the DBC has none\)"):
        Parser(load_dbc(empty))
    # one message is enough, and it is not valid before its first frame
    parser = Parser(messages=[SENSOR])
    assert parser.messages == (SENSOR,) and not parser.can_valid(0)
