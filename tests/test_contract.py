"""Conformance of the CAN contract (dbc/eps.dbc) and the E2E codec with DESIGN.md.

An independent review: the expected values below are written from DESIGN.md's text (its CAN
message table and E2E sentence) and from the CRC catalogue, never from the DBC or the code.
DESIGN.md leaves frame IDs, layouts and scalings to the DBC ("documented in the DBC"), so for
those the test checks what the DBC promises in its own words (its general comment and the
resolutions its signal comments state) and that the numbers are consistent: every signal
inside the DLC, every range representable in its bits and a whole number of LSBs.

The CRC here is a bit-at-a-time shift register built from the catalogue parameters (width 8,
poly 0x1D, init 0xFF, refin/refout false, xorout 0xFF), checked against the catalogue check
value and AUTOSAR's published CRC-8 vectors; frames are laid out by hand from the DBC's
documented layout (CRC byte 0, AliveCounter bits 8-11, Intel, two's complement).
"""

from __future__ import annotations

import itertools
import math
import re

import can
import cantools
import numpy as np
import pytest

from eps_rt.codec import CodecError, Packer, Parser, load_dbc

# --- DESIGN.md, "CAN messages (dbc/eps.dbc)" ------------------------------------------------
LOOP_RATE_HZ = 1000.0
"""DESIGN.md: ``eps-rt run --rate HZ (default 1000)``; "loop rate" messages run at it."""
ROLE_NODE = {"ECU": "EPS_ECU", "service": "EPS_RT", "supervisor": "SUPERVISOR"}
"""DESIGN.md names roles; the DBC names nodes. The one assumption of this table."""
DESIGN_MESSAGES = {
    # name: (sender role, receiver role or "bus", rate rule, {signal: unit or None})
    "EPS_TorqueSensor": ("ECU", "service", ("==", LOOP_RATE_HZ),
                         {"TorsionBarTorque": "Nm", "TorqueSensorStatus": None}),
    "EPS_RotorVelocity": ("ECU", "service", ("==", LOOP_RATE_HZ),
                          {"RotorVelocity": "rad/s", "RotorVelocityStatus": None}),
    "EPS_MotorTorqueCmd": ("service", "ECU", ("==", LOOP_RATE_HZ),
                           {"MotorTorqueRequest": "Nm", "ControlActive": None}),
    "EPS_TorqueReference": ("supervisor", "service", (">=", 100.0),
                            {"SteeringTorqueReference": "Nm", "ReferenceValid": None}),
    "EPS_ControllerStatus": ("service", "bus", ("==", 100.0),
                             {"State": None, "FaultCode": None, "LoopOverruns": None}),
}
SIMULATOR_EXTRAS = {"rack force": "N", "steering angle": "rad", "vehicle speed": "km/h"}
"""DESIGN.md: "The simulator may add messages of its own (rack force, steering angle, vehicle
speed) in the same DBC"; the units are the SI-or-customary ones an EPS engineer expects."""
STATES = ["INIT", "ACTIVE", "DEGRADED", "SAFE_STOP", "FAULT"]
"""Issue 4's state machine, the State signal of EPS_ControllerStatus."""

# --- the CRC catalogue: CRC-8/SAE-J1850 ------------------------------------------------------
WIDTH, POLY, INIT, XOROUT, CHECK = 8, 0x1D, 0xFF, 0xFF, 0x4B


def crc8_bitwise(data: bytes) -> int:
    """CRC-8/SAE-J1850 one bit at a time from the catalogue parameters (refin/refout false)."""
    register = INIT
    for byte in data:
        for bit in range(7, -1, -1):                     # MSB first: not reflected
            feedback = ((register >> 7) & 1) ^ ((byte >> bit) & 1)
            register = (register << 1) & 0xFF
            if feedback:
                register ^= POLY
    return register ^ XOROUT


def e2e(frame_id: int, payload: bytes) -> int:
    """DESIGN.md: the ID as two bytes little-endian, then every payload byte except the CRC
    byte (byte 0 by the DBC's documented layout)."""
    return crc8_bitwise(bytes([frame_id & 0xFF, frame_id >> 8]) + payload[1:])


def seal(frame_id: int, payload: bytes) -> bytes:
    return bytes([e2e(frame_id, payload)]) + payload[1:]


def frame(frame_id: int, data: bytes, **kwargs: object) -> can.Message:
    return can.Message(arbitration_id=frame_id, is_extended_id=False, data=data, check=False,
                       **kwargs)


@pytest.fixture(scope="module")
def db() -> cantools.database.Database:
    return load_dbc()


def hand_frame(message: cantools.database.can.Message, counter: int,
               raw: dict[str, int] | None = None) -> bytes:
    """A frame of ``message`` laid out by hand: raw values at their start bits (Intel, two's
    complement), counter in bits 8-11, CRC in byte 0; unnamed signals 0."""
    word = counter << 8
    for signal in message.signals:
        if signal.name in ("CRC", "AliveCounter"):
            continue
        value = (raw or {}).get(signal.name, 0)
        word |= (value & ((1 << signal.length) - 1)) << signal.start
    return seal(message.frame_id, word.to_bytes(message.length, "little"))


def value_signals(message: cantools.database.can.Message) -> list:
    return [s for s in message.signals if s.name not in ("CRC", "AliveCounter")]


# === 1. the DBC against DESIGN.md's table ===================================================

def test_crc_reference_implementation_matches_the_catalogue() -> None:
    assert crc8_bitwise(b"123456789") == CHECK
    # AUTOSAR SWS CRC Library, CRC8 (SAE-J1850) published results
    for hex_data, expected in [("00000000", 0x59), ("F20183", 0x37), ("0FAA0055", 0x79),
                               ("00FF5511", 0xB8), ("33225 5AABBCCDDEEFF", 0xCB),
                               ("926B55", 0x8C), ("FFFFFFFF", 0x74)]:
        assert crc8_bitwise(bytes.fromhex(hex_data.replace(" ", ""))) == expected
    assert WIDTH == 8


@pytest.mark.parametrize("name", list(DESIGN_MESSAGES))
def test_every_design_message_is_in_the_dbc_as_the_table_says(db, name: str) -> None:
    sender, receiver, (rule, rate_hz), signals = DESIGN_MESSAGES[name]
    message = db.get_message_by_name(name)
    assert message.senders == [ROLE_NODE[sender]]
    receivers = set(message.receivers)
    if receiver == "bus":           # "service -> bus": everyone else may listen
        assert receivers and ROLE_NODE[sender] not in receivers
    else:
        assert receivers == {ROLE_NODE[receiver]}
    cycle_ms = message.dbc.attributes["GenMsgCycleTime"].value
    assert cycle_ms == message.cycle_time
    if rule == "==":
        assert cycle_ms == pytest.approx(1000.0 / rate_hz)
    else:                            # ">= 100 Hz": a period of at most 10 ms
        assert 0 < cycle_ms <= 1000.0 / rate_hz
    assert {s.name for s in message.signals} == set(signals) | {"AliveCounter", "CRC"}
    for signal_name, unit in signals.items():
        assert (message.get_signal_by_name(signal_name).unit or None) == unit, signal_name
    # standard 11-bit ID, classic CAN (DESIGN.md: the ID goes into the CRC as two bytes)
    assert not message.is_extended_frame and not message.is_fd
    assert 0 <= message.frame_id <= 0x7FF and message.length <= 8


def test_every_message_carries_a_4_bit_counter_and_a_crc_byte(db) -> None:
    assert len(db.messages) == len(DESIGN_MESSAGES) + len(SIMULATOR_EXTRAS)
    for message in db.messages:
        crc = message.get_signal_by_name("CRC")
        counter = message.get_signal_by_name("AliveCounter")
        # DBC general comment: "byte 0 is CRC ...; bits 8-11 are AliveCounter"
        assert (crc.start, crc.length, crc.is_signed) == (0, 8, False), message.name
        assert (crc.minimum, crc.maximum, crc.scale, crc.offset) == (0, 255, 1, 0)
        assert (counter.start, counter.length, counter.is_signed) == (8, 4, False)
        assert (counter.minimum, counter.maximum, counter.scale, counter.offset) == (0, 15, 1, 0)
        assert set(crc.receivers) == set(counter.receivers) == set(message.receivers)


def test_the_simulators_own_messages_are_there(db) -> None:
    sent_by_bench = [m for m in db.messages if m.name not in DESIGN_MESSAGES]
    units = {s.unit for m in sent_by_bench for s in value_signals(m)}
    assert set(SIMULATOR_EXTRAS.values()) <= units
    words = " ".join(m.name.lower() for m in sent_by_bench)
    assert {"rackforce", "steeringangle", "vehiclespeed"} <= set(words.replace("eps_", "").split())
    for message in sent_by_bench:
        assert message.senders == ["EPS_BENCH"] and message.cycle_time > 0
        # the simulator's frames must never outrank the control frames (lower ID wins)
        assert message.frame_id > max(db.get_message_by_name(n).frame_id
                                      for n in DESIGN_MESSAGES)


_RESOLUTION = re.compile(r"resolution ([0-9.]+) (mNm|mrad|Nm|N|rad/s|km/h)")
_PER_UNIT = {"mNm": 1e-3, "mrad": 1e-3, "Nm": 1.0, "N": 1.0, "rad/s": 1.0, "km/h": 1.0}


def test_signal_layout_is_consistent_and_as_the_dbc_documents_it(db) -> None:
    for message in db.messages:
        assert message.comment, message.name
        bits: set[int] = set()
        for signal in message.signals:
            where = f"{message.name}.{signal.name}"
            assert signal.comment, where
            # "Intel byte order, signed values two's complement"
            assert signal.byte_order == "little_endian", where
            assert signal.offset == 0 and signal.conversion.is_float is False, where
            own = set(range(signal.start, signal.start + signal.length))
            assert not bits & own and max(own) < 8 * message.length, where
            bits |= own
            # the range is a whole number of LSBs and representable in the signal's bits
            raw_min, raw_max = signal.minimum / signal.scale, signal.maximum / signal.scale
            assert raw_min == pytest.approx(round(raw_min), abs=1e-9), where
            assert raw_max == pytest.approx(round(raw_max), abs=1e-9), where
            lo, hi = ((-(1 << signal.length - 1), (1 << signal.length - 1) - 1)
                      if signal.is_signed else (0, (1 << signal.length) - 1))
            assert lo <= round(raw_min) < round(raw_max) <= hi, where
            if signal.minimum < 0:
                assert signal.is_signed, where
            # the resolution a comment states is the factor
            stated = _RESOLUTION.search(signal.comment)
            if stated:
                assert signal.scale == pytest.approx(
                    float(stated.group(1)) * _PER_UNIT[stated.group(2)]), where
        # "E2E CRC ... over ID bytes (LE) and payload bytes 1..N": N is the last byte
        crc_comment = message.get_signal_by_name("CRC").comment
        assert crc_comment.endswith(f"payload bytes 1..{message.length - 1}."), message.name
    # value tables: the five states of issue 4 in order; status OK = 0 (the only usable)
    status = db.get_message_by_name("EPS_ControllerStatus")
    assert [status.get_signal_by_name("State").choices[k] for k in range(5)] == STATES
    assert status.get_signal_by_name("State").maximum == len(STATES) - 1
    for name, signal_name in [("EPS_TorqueSensor", "TorqueSensorStatus"),
                              ("EPS_RotorVelocity", "RotorVelocityStatus")]:
        signal = db.get_message_by_name(name).get_signal_by_name(signal_name)
        assert signal.choices[0] == "OK" and set(signal.choices) == set(
            range(int(signal.maximum) + 1))


def test_the_dbc_general_comment_states_the_design_e2e_rule() -> None:
    from eps_rt.resources import dbc_path

    text = dbc_path().read_text()
    (general,) = re.findall(r'^CM_ "(.*?)";', text, flags=re.M | re.S)
    assert "CRC-8/SAE-J1850, poly 0x1D, init 0xFF, xorout 0xFF" in general
    assert "over the frame ID as two bytes little-endian then every payload byte except the " \
           "CRC byte" in general
    assert "+1 per frame modulo 16" in general


# === 2. E2E: hand-computed frames against the packer and the parser =========================

def test_hand_computed_frames_equal_what_the_packer_emits(db) -> None:
    packer = Packer()
    # EPS_MotorTorqueCmd 0x0A4, 1.5 Nm = 1500 mNm = 0x05DC, ControlActive=1 (bit 12), counter 0:
    # CRC over A4 00 10 DC 05
    body = bytes([0x10, 0xDC, 0x05])
    crc = crc8_bitwise(bytes([0xA4, 0x00]) + body)
    msg = packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": 1.5, "ControlActive": 1})
    assert bytes(msg.data) == bytes([crc]) + body
    assert (msg.arbitration_id, msg.dlc, msg.is_extended_id) == (0x0A4, 4, False)
    # EPS_ControllerStatus 0x1A0: the high ID byte is 0x01, so the ID's byte order matters.
    # counter 0, State FAULT=4 (bits 12-15), FaultCode 9, LoopOverruns 0x1234
    body = bytes([0x40, 0x09, 0x34, 0x12])
    msg = packer.pack("EPS_ControllerStatus", {"State": 4, "FaultCode": 9, "LoopOverruns": 0x1234})
    assert bytes(msg.data) == bytes([crc8_bitwise(bytes([0xA0, 0x01]) + body)]) + body
    assert msg.data[0] != crc8_bitwise(bytes([0x01, 0xA0]) + body)   # big-endian ID differs
    # EPS_TorqueSensor: -1.234 Nm = -1234 = 0xFB2E, status DEGRADED=2, counter 1 and 2
    for counter in (1, 2):
        packer_msg = packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": -1.234,
                                                      "TorqueSensorStatus": 2},
                                 counter=counter)
        body = bytes([counter | 2 << 4, 0x2E, 0xFB])
        assert bytes(packer_msg.data) == bytes([crc8_bitwise(b"\xa0\x00" + body)]) + body


def test_packer_counter_runs_0_to_15_and_wraps_per_message() -> None:
    packer = Packer()
    counters = [packer.pack("EPS_RotorVelocity", {"RotorVelocity": 0.0,
                                                  "RotorVelocityStatus": 0}).data[1] & 0x0F
                for _ in range(40)]
    assert counters == [k % 16 for k in range(40)]
    # another message's counter is its own
    assert packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.0,
                                            "TorqueSensorStatus": 0}).data[1] & 0x0F == 0


def test_every_packed_message_carries_the_design_crc(db) -> None:
    packer = Packer()
    for message in db.messages:
        for _ in range(17):
            values = {s.name: s.maximum for s in value_signals(message)}
            data = packer.pack(message.name, values).data
            assert data[0] == e2e(message.frame_id, bytes(data)), message.name


def test_parser_accepts_hand_built_frames_of_every_message(db) -> None:
    parser = Parser()
    for message in db.messages:
        raw = {s.name: round(s.maximum / s.scale) for s in value_signals(message)}
        got = parser.feed(frame(message.frame_id, hand_frame(message, 9, raw)), 5)
        assert got is not None and got.counter == 9, message.name
        for signal in value_signals(message):
            assert got.values[signal.name] == signal.maximum, (message.name, signal.name)


def test_every_single_bit_flip_of_a_frame_is_rejected(db) -> None:
    """Every bit of the payload (the CRC byte too) and every bit of the 11-bit ID, which the
    CRC covers: a CRC-8 with this polynomial detects every single-bit error."""
    for message in db.messages:
        raw = {s.name: round(s.maximum / s.scale) // 3 for s in value_signals(message)}
        good = hand_frame(message, 3, raw)
        for bit in range(8 * message.length):
            parser = Parser()
            bad = bytearray(good)
            bad[bit // 8] ^= 1 << bit % 8
            assert parser.feed(frame(message.frame_id, bytes(bad)), 1) is None, (message.name, bit)
            assert parser.health[message.name].crc_errors == 1
            assert parser.latest(message.name) is None
        for bit in range(11):
            parser = Parser()
            assert parser.feed(frame(message.frame_id ^ 1 << bit, good), 1) is None
            assert all(h.valid == 0 for h in parser.health.values()), (message.name, bit)
        assert Parser().feed(frame(message.frame_id, good), 1) is not None


# === 3. receive rules ==========================================================================

SENSOR = "EPS_TorqueSensor"


@pytest.fixture()
def sensor(db) -> cantools.database.can.Message:
    return db.get_message_by_name(SENSOR)


def test_wrong_dlc_is_counted_per_message_and_never_surfaces(db) -> None:
    for message in db.messages:
        parser = Parser()
        good = hand_frame(message, 0)
        wrong = [good[:n] for n in range(message.length)] + [good + b"\x00" * n
                                                           for n in range(1, 9 - message.length)]
        for data in wrong:
            assert parser.feed(frame(message.frame_id, data), 1) is None
        health = parser.health[message.name]
        assert (health.dlc_errors, health.rejected, health.valid) == (len(wrong), len(wrong), 0)
        assert parser.latest(message.name) is None
        # the counter was not consumed by the bad frames: counter 0 is still a first frame
        assert parser.feed(frame(message.frame_id, good), 2) is not None


def test_unknown_ids_are_counted_per_id_and_touch_no_message(db) -> None:
    parser = Parser()
    known = {m.frame_id for m in db.messages}
    unknown = [i for i in (0x000, 0x0A2, 0x123, 0x7FF) if i not in known]
    for count, frame_id in enumerate(unknown, start=1):
        for _ in range(count):
            assert parser.feed(frame(frame_id, seal(frame_id, bytes(4))), 1) is None
    assert parser.bus_health.unknown_ids == {i: n for n, i in enumerate(unknown, start=1)}
    assert all(h.frames == 0 for h in parser.health.values())


def test_a_counter_that_does_not_advance_counts_every_repeated_frame(sensor) -> None:
    parser = Parser(messages=[SENSOR])
    assert parser.feed(frame(0x0A0, hand_frame(sensor, 5, {"TorsionBarTorque": 100})), 1)
    for k in range(4):  # a stuck sender: new values, the same counter
        data = hand_frame(sensor, 5, {"TorsionBarTorque": 200 + k})
        assert parser.feed(frame(0x0A0, data), 2 + k) is None
    health = parser.health[SENSOR]
    assert (health.counter_repeats, health.rejected, health.consecutive_rejects) == (4, 4, 4)
    assert parser.latest(SENSOR).values["TorsionBarTorque"] == pytest.approx(0.1)
    assert parser.feed(frame(0x0A0, hand_frame(sensor, 6, {"TorsionBarTorque": 300})), 9)


@pytest.mark.parametrize("delta", range(2, 16))
def test_any_counter_jump_is_one_rejection_then_the_next_in_sequence_passes(sensor,
                                                                           delta: int) -> None:
    parser = Parser(messages=[SENSOR])
    assert parser.feed(frame(0x0A0, hand_frame(sensor, 14)), 1) is not None
    jumped = (14 + delta) % 16
    assert parser.feed(frame(0x0A0, hand_frame(sensor, jumped, {"TorsionBarTorque": 7})), 2) \
        is None
    got = parser.feed(frame(0x0A0, hand_frame(sensor, (jumped + 1) % 16,
                                              {"TorsionBarTorque": 8})), 3)
    assert got is not None and got.values["TorsionBarTorque"] == pytest.approx(0.008)
    health = parser.health[SENSOR]
    assert (health.counter_jumps, health.rejected, health.valid) == (1, 1, 2)


def test_first_frame_accepts_any_counter_and_a_frame_after_silence_is_checked(sensor) -> None:
    """The first frame of a message has no predecessor: any counter passes. The parser keeps
    its counter history across a silence (it knows no clock), so a sender that restarts its
    counter costs exactly one rejected frame (a jump), and one that resumes in sequence none;
    `Parser.reset` makes the next frame a first frame again."""
    for first in range(16):
        assert Parser(messages=[SENSOR]).feed(frame(0x0A0, hand_frame(sensor, first)), 0)
    parser = Parser(messages=[SENSOR])
    assert parser.feed(frame(0x0A0, hand_frame(sensor, 7)), 0)
    assert parser.feed(frame(0x0A0, hand_frame(sensor, 0)), 10**9) is None   # restarted: 7 -> 0
    assert parser.feed(frame(0x0A0, hand_frame(sensor, 1)), 10**9 + 1)
    assert parser.feed(frame(0x0A0, hand_frame(sensor, 2)), 3 * 10**9)       # resumed
    parser.reset()
    assert parser.feed(frame(0x0A0, hand_frame(sensor, 11)), 4 * 10**9)
    assert parser.health[SENSOR].counter_jumps == 1


def test_values_outside_the_dbc_range_are_counted_per_message_and_never_surface(db) -> None:
    for message in db.messages:
        for signal in value_signals(message):
            raw_min = round(signal.minimum / signal.scale)
            raw_max = round(signal.maximum / signal.scale)
            top = (1 << signal.length - 1) - 1 if signal.is_signed else (1 << signal.length) - 1
            bottom = -(1 << signal.length - 1) if signal.is_signed else 0
            beyond = [r for r in (raw_max + 1, top, raw_min - 1, bottom)
                      if bottom <= r <= top and not raw_min <= r <= raw_max]
            parser = Parser(messages=[message.name])
            for counter, raw in enumerate(beyond):
                data = hand_frame(message, counter, {signal.name: raw})
                assert parser.feed(frame(message.frame_id, data), counter) is None
            health = parser.health[message.name]
            assert health.range_errors == len(beyond), (message.name, signal.name)
            assert parser.latest(message.name) is None
            # a range error consumes its counter (the frame was intact): the next one passes
            at_max = hand_frame(message, len(beyond), {signal.name: raw_max})
            got = parser.feed(frame(message.frame_id, at_max), 99)
            assert got is not None and got.values[signal.name] == signal.maximum
    # the full-width ones have no raw value beyond their range: nothing to reject
    status = db.get_message_by_name("EPS_ControllerStatus")
    assert status.get_signal_by_name("LoopOverruns").maximum == 65535


# === 4. scaling edge cases ====================================================================

def _defaults(message: cantools.database.can.Message) -> dict[str, float]:
    return {s.name: max(s.minimum, 0) for s in value_signals(message)}


def test_exact_limits_pack_and_decode_to_the_same_numbers(db) -> None:
    packer, parser = Packer(), Parser()
    for message in db.messages:
        for signal in value_signals(message):
            for limit in (signal.minimum, signal.maximum):
                values = _defaults(message) | {signal.name: limit}
                data = packer.pack(message.name, values).data
                raw = int.from_bytes(data, "little") >> signal.start & ((1 << signal.length) - 1)
                if signal.is_signed and raw >> signal.length - 1:
                    raw -= 1 << signal.length
                assert raw == round(limit / signal.scale), (message.name, signal.name, limit)
                parser.reset()
                got = parser.feed(frame(message.frame_id, bytes(data)), 1)
                assert got is not None and got.values[signal.name] == limit


def test_one_lsb_or_half_an_lsb_beyond_a_limit_is_refused_never_clamped(db) -> None:
    packer = Packer()
    for message in db.messages:
        for signal in value_signals(message):
            for limit, sign in ((signal.maximum, 1), (signal.minimum, -1)):
                for beyond in (signal.scale, signal.scale / 2, signal.scale * 1e-6):
                    values = _defaults(message) | {signal.name: limit + sign * beyond}
                    with pytest.raises(CodecError, match=re.escape(signal.name)):
                        packer.pack(message.name, values)
    assert packer.next_counter("EPS_MotorTorqueCmd") == 0     # a refused frame uses no counter


def _request_raw(value: float) -> int:
    data = Packer().pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": value,
                                                "ControlActive": 1}).data
    return int.from_bytes(data[2:4], "little", signed=True)


def test_the_commanded_torque_is_rounded_to_the_nearest_mnm_not_truncated() -> None:
    assert _request_raw(1.2344) == 1234
    assert _request_raw(1.2346) == 1235          # truncation would give 1234
    assert _request_raw(-1.2346) == -1235        # truncation toward zero would give -1234
    assert _request_raw(-1.2344) == -1234        # floor would give -1235
    assert _request_raw(9.9996) == 10000         # inside the range, rounds onto the limit
    assert _request_raw(-9.9996) == -10000
    for value in np.linspace(-10.0, 10.0, 2001) + 0.00037:
        if abs(value) <= 10.0:
            assert abs(_request_raw(float(value)) * 1e-3 - value) <= 0.5e-3 + 1e-12


def test_negative_zero_is_zero_on_the_bus() -> None:
    packer = Packer()
    minus = packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": -0.0, "ControlActive": 0},
                        counter=3).data
    plus = packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": 0.0, "ControlActive": 0},
                       counter=3).data
    assert bytes(minus) == bytes(plus)
    assert minus[2:4] == b"\x00\x00"
    got = Parser().feed(frame(0x0A4, bytes(minus)), 1)
    assert got is not None and got.values["MotorTorqueRequest"] == 0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, np.nan, np.float32("nan"),
                                 np.float64("inf")])
def test_non_finite_values_are_refused_naming_the_signal(bad: float) -> None:
    packer = Packer()
    with pytest.raises(CodecError, match=r"EPS_MotorTorqueCmd\.MotorTorqueRequest"):
        packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": bad, "ControlActive": 1})
    assert packer.next_counter("EPS_MotorTorqueCmd") == 0


@pytest.mark.parametrize("value", [np.float32(1.5), np.float64(1.5), np.int64(1), np.int16(1),
                                   1, True])
def test_numpy_and_integer_scalars_pack_like_the_float(value: object) -> None:
    """A controller computed with numpy hands numpy scalars on; they are numbers too."""
    expected = Packer().pack("EPS_MotorTorqueCmd",
                             {"MotorTorqueRequest": float(value), "ControlActive": 1}).data
    got = Packer().pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": value,
                                              "ControlActive": np.int64(1)}).data
    assert bytes(got) == bytes(expected)


@pytest.mark.parametrize("bad", ["1.5", None, 1 + 0j, np.array([1.5, 2.0]), [1.5]])
def test_values_that_are_not_numbers_are_a_codec_error(bad: object) -> None:
    with pytest.raises(CodecError, match=r"MotorTorqueRequest = .* is not a number"):
        Packer().pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": bad, "ControlActive": 1})


@pytest.mark.parametrize("counter", [1.5, 2.0, "3", 16, -1])
def test_an_explicit_counter_must_be_an_integer_0_to_15(counter: object) -> None:
    with pytest.raises(CodecError, match="AliveCounter"):
        Packer().pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": 0.0, "ControlActive": 1},
                      counter=counter)


def test_an_explicit_numpy_counter_is_used_as_given() -> None:
    data = Packer().pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": 0.0, "ControlActive": 1},
                         counter=np.int64(11)).data
    assert data[1] & 0x0F == 11 and data[0] == e2e(0x0A4, bytes(data))


def test_every_single_bit_flip_changes_the_crc_over_a_counter_and_value_sweep(db) -> None:
    """A denser check on one message: every payload of a counter sweep, each bit flipped."""
    message = db.get_message_by_name("EPS_MotorTorqueCmd")
    for counter, raw in itertools.product(range(16), (-10000, -1, 0, 1, 4321, 10000)):
        good = hand_frame(message, counter, {"MotorTorqueRequest": raw, "ControlActive": 1})
        for bit in range(32):
            bad = bytearray(good)
            bad[bit // 8] ^= 1 << bit % 8
            assert e2e(0x0A4, bytes(bad)) != bad[0]


def test_the_status_frame_speaks_the_dbc_value_tables(db) -> None:
    """What the service puts into State and FaultCode means what the DBC's tables say."""
    from eps_rt.safety import Fault, State, fault_code

    status = db.get_message_by_name("EPS_ControllerStatus")
    states = status.get_signal_by_name("State").choices
    assert {int(s): s.name for s in State} == {k: str(v) for k, v in states.items()}
    codes = status.get_signal_by_name("FaultCode").choices
    for fault in Fault:
        if fault:
            assert str(codes[fault_code(fault)]) == fault.name
    assert str(codes[fault_code(Fault.NONE)]) == "NONE"
    # the first (lowest) fault of several is the one reported
    assert fault_code(Fault.BUS_OFF | Fault.E2E_ERRORS) == 3


def test_a_reordered_pair_costs_three_rejections_and_counts_as_16_lost(sensor) -> None:
    """Counters 0, 2, 1, 3, 4 (frames 1 and 2 swapped): 2 is a jump of 2, 1 a jump of 15 and
    3 a jump of 2; the 4-bit counter cannot tell late from lost, so 1 + 14 + 1 count as lost."""
    parser = Parser(messages=[SENSOR])
    accepted = [parser.feed(frame(0x0A0, hand_frame(sensor, c)), t) is not None
                for t, c in enumerate([0, 2, 1, 3, 4])]
    assert accepted == [True, False, False, False, True]
    health = parser.health[SENSOR]
    assert (health.counter_jumps, health.lost_frames, health.counter_repeats) == (3, 16, 0)
